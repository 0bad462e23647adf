"""The hand's pose -> the end effector's target: the clutch, scaling, workspace box, rate limits, hold rules.

Frames: C the camera (OpenCV: x right, y down, z forward), H the hand (origin at the wrist, +y to the
middle MCP, +x towards the index MCP), W the world (z up, iiwa base at the origin), E the arm's end
effector (the grasp frame G of sim/arm_plan.py). Positions in metres, angles in radians, times in
microseconds of message time (never the wall clock), so a replay gives the same targets.

While the clutch is engaged, p_WE = p_WE_anchor + scale * R_WC (p_CH - p_CH_anchor), clipped to the
workspace box and rate-limited. The anchors are taken on every engage and whenever a pose comes back
after a hold, so neither moves the robot. The default R_WC: the operator faces the robot across the
table, the camera between them looking at the operator (along +x_W). Moving the hand to the operator's
right, up, or towards the camera moves the end effector the same way in the world: +y_W, +z_W, -x_W.

The clutch gesture (`ClutchGesture`): the thumb tip touching the little-finger tip, which no grasp of
the task makes (the thumb opposes the index and middle fingers in pinches and power grasps). Pure
numpy, no I/O.
"""

# No `from __future__ import annotations`: the config dataclasses are loaded from YAML.

import dataclasses as dc

import numpy as np

# Camera axes in W (columns of R_WC): x_C = -y_W (image right is the operator's left), y_C = -z_W, z_C = +x_W.
DEFAULT_R_WC = (0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
ORIENTATION_MODES = ("hold", "follow")
THUMB_TIP, LITTLE_TIP, WRIST, MIDDLE_MCP = 4, 20, 0, 9


@dc.dataclass
class GestureConfig:
    """The clutch gesture: thumb tip to little-finger tip, in units of the wrist-to-middle-MCP length."""

    # Touching below this distance ratio, released above release_ratio (hysteresis).
    touch_ratio: float = 0.25
    release_ratio: float = 0.6
    # Consecutive touching frames that toggle the clutch.
    hold_frames: int = 6
    # No second toggle within this time of a toggle [s].
    refractory: float = 1.0


@dc.dataclass
class WristConfig:
    """The hand -> end-effector mapping of `synteleop arm --source wrist`."""

    # Camera-to-world rotation R_WC, row-major (its columns are the camera's axes in W).
    R_WC: list[float] = dc.field(default_factory=lambda: list(DEFAULT_R_WC))
    # End-effector displacement per hand displacement [m/m].
    scale: float = 1.0
    # The workspace box of E's position in W [m].
    box_lower: list[float] = dc.field(default_factory=lambda: [0.3, -0.45, 0.08])
    box_upper: list[float] = dc.field(default_factory=lambda: [0.8, 0.45, 0.7])
    # Rate limits of the target [m/s], [rad/s].
    max_speed: float = 0.3
    max_angular_speed: float = 1.0
    # "hold": E keeps the orientation it had at the anchor (the safe default); "follow": it turns with the hand.
    orientation: str = "hold"
    # A pose older than this, by message time, holds the arm [s].
    stale_after: float = 0.25
    # Start with the clutch engaged (tests, scripted runs); the operator engages it otherwise.
    start_engaged: bool = False
    # Use the thumb-to-little-finger gesture as a clutch toggle (the page's Clutch button always works).
    gesture_enabled: bool = True
    gesture: GestureConfig = dc.field(default_factory=GestureConfig)

    def validate(self) -> None:
        """Raise ValueError for a bad rotation, box, scale, limit or mode."""
        R = np.asarray(self.R_WC, float)
        if R.shape != (9,) or not np.allclose(R.reshape(3, 3) @ R.reshape(3, 3).T, np.eye(3), atol=1e-6):
            raise ValueError("R_WC must be 9 numbers of a rotation matrix, row-major")
        if np.linalg.det(R.reshape(3, 3)) < 0:
            raise ValueError("R_WC must be a proper rotation (det +1)")
        lo, hi = np.asarray(self.box_lower, float), np.asarray(self.box_upper, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError("box_lower and box_upper must be 3 numbers each, lower < upper [m]")
        if not (self.scale > 0 and self.max_speed > 0 and self.max_angular_speed > 0 and self.stale_after > 0):
            raise ValueError("scale, max_speed, max_angular_speed and stale_after must be positive")
        if self.orientation not in ORIENTATION_MODES:
            raise ValueError(f"orientation must be one of {ORIENTATION_MODES}, not {self.orientation!r}")
        g = self.gesture
        if not (0 < g.touch_ratio < g.release_ratio) or g.hold_frames < 1 or g.refractory < 0:
            raise ValueError("gesture: need 0 < touch_ratio < release_ratio, hold_frames >= 1, refractory >= 0")


def is_rotation(R: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether R is a finite 3x3 proper rotation matrix."""
    R = np.asarray(R, float)
    return (
        R.shape == (3, 3)
        and bool(np.isfinite(R).all())
        and np.allclose(R @ R.T, np.eye(3), atol=tol)
        and np.linalg.det(R) > 0
    )


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """The axis * angle [rad] of rotation R (angle in [0, pi])."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    if np.pi - angle < 1e-6:
        axis = np.sqrt(np.clip((np.diag(R) + 1.0) / 2.0, 0.0, None))
        axis = axis * np.where(w >= 0, 1.0, -1.0) if np.any(np.abs(w) > 1e-12) else axis
        return angle * axis / np.linalg.norm(axis)
    return angle * w / (2.0 * np.sin(angle))


def rotation_matrix(v: np.ndarray) -> np.ndarray:
    """The rotation of axis * angle v [rad] (Rodrigues)."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = np.asarray(v, float) / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def limit_step(p_from: np.ndarray, p_to: np.ndarray, max_step: float) -> np.ndarray:
    """p_to, or the point max_step [m] from p_from towards it."""
    d = p_to - p_from
    n = float(np.linalg.norm(d))
    return p_to if n <= max_step else p_from + d * (max_step / n)


def limit_rotation(R_from: np.ndarray, R_to: np.ndarray, max_angle: float) -> np.ndarray:
    """R_to, or the rotation max_angle [rad] from R_from towards it."""
    v = rotation_vector(R_to @ R_from.T)
    n = float(np.linalg.norm(v))
    return R_to if n <= max_angle else rotation_matrix(v * (max_angle / n)) @ R_from


@dc.dataclass
class HandPose:
    """One HAND_POSE sample: message time [us], validity, p_CH [m], R_CH."""

    utime: int
    valid: bool
    p_CH: np.ndarray
    R_CH: np.ndarray


class WristMapper:
    """The clutch state machine and the end effector's target (p_WE, R_WE), one `step` per control tick."""

    def __init__(self, config: WristConfig, p_WE: np.ndarray, R_WE: np.ndarray, period: float = 0.01):
        config.validate()
        self.config, self.period = config, period
        self.R_WC = np.asarray(config.R_WC, float).reshape(3, 3)
        self.lower, self.upper = np.asarray(config.box_lower, float), np.asarray(config.box_upper, float)
        self.p_WE, self.R_WE = np.asarray(p_WE, float).copy(), np.asarray(R_WE, float).copy()
        self.engaged = False
        self.pose: HandPose | None = None
        self.anchor: tuple | None = None
        self.status = "free"
        self.toggles = 0
        if config.start_engaged:
            self.set_engaged(True)

    def set_engaged(self, engaged: bool) -> None:
        """Engage or free the clutch; either way the target stays where it is and the next pose re-anchors."""
        if engaged != self.engaged:
            self.toggles += 1
        self.engaged, self.anchor = engaged, None

    def toggle(self) -> None:
        self.set_engaged(not self.engaged)

    def on_pose(self, pose: HandPose) -> bool:
        """Take a pose; an invalid or unusable one drops the current pose (the arm holds). True if usable."""
        usable = (
            pose.valid
            and np.asarray(pose.p_CH).shape == (3,)
            and bool(np.isfinite(pose.p_CH).all())
            and is_rotation(pose.R_CH)
        )
        if self.pose is not None and usable and pose.utime <= self.pose.utime:
            return False  # out of order: never step back in message time
        self.pose = pose if usable else None
        return usable

    def step(self, utime: int) -> tuple[np.ndarray, np.ndarray]:
        """The target (p_WE [m], R_WE) at message time utime [us]; `status` says free, hold or following."""
        pose = self.pose
        if not self.engaged:
            self.status = "free"
        elif pose is None or utime - pose.utime > self.config.stale_after * 1e6:
            self.status = "hold: no pose" if pose is None else "hold: stale pose"
            self.anchor = None
        else:
            if self.anchor is None:
                self.anchor = (pose.p_CH.copy(), pose.R_CH.copy(), self.p_WE.copy(), self.R_WE.copy())
            self._follow(pose)
            self.status = "following"
        return self.p_WE.copy(), self.R_WE.copy()

    def _follow(self, pose: HandPose) -> None:
        p_CH0, R_CH0, p_WE0, R_WE0 = self.anchor
        c = self.config
        p = np.clip(p_WE0 + c.scale * self.R_WC @ (pose.p_CH - p_CH0), self.lower, self.upper)
        self.p_WE = limit_step(self.p_WE, p, c.max_speed * self.period)
        if c.orientation == "follow":
            R = self.R_WC @ pose.R_CH @ R_CH0.T @ self.R_WC.T @ R_WE0
            self.R_WE = limit_rotation(self.R_WE, R, c.max_angular_speed * self.period)


class ClutchGesture:
    """Thumb tip touching the little-finger tip for `hold_frames` frames toggles; then it must open past
    `release_ratio` and the refractory time must pass before the next toggle."""

    def __init__(self, config: GestureConfig):
        self.config = config
        self.frames = 0
        self.armed = True
        self.last_toggle_utime: int | None = None

    @staticmethod
    def ratio(world_landmarks: np.ndarray) -> float:
        """Thumb-tip to little-tip distance over the wrist to middle-MCP length (NaN if degenerate)."""
        x = np.asarray(world_landmarks, float)
        if x.shape != (21, 3) or not np.isfinite(x).all():
            return float("nan")
        size = np.linalg.norm(x[MIDDLE_MCP] - x[WRIST])
        if size < 1e-6:
            return float("nan")
        return float(np.linalg.norm(x[THUMB_TIP] - x[LITTLE_TIP]) / size)

    def update(self, utime: int, world_landmarks: np.ndarray | None) -> bool:
        """Take one frame (None: no hand); True when it toggles the clutch."""
        c = self.config
        r = float("nan") if world_landmarks is None else self.ratio(world_landmarks)
        if not np.isfinite(r) or r > c.release_ratio:
            self.frames, self.armed = 0, True
            return False
        if r >= c.touch_ratio or not self.armed:
            self.frames = 0
            return False
        self.frames += 1
        recent = self.last_toggle_utime is not None and utime - self.last_toggle_utime < c.refractory * 1e6
        if self.frames < c.hold_frames or recent:
            return False
        self.frames, self.armed, self.last_toggle_utime = 0, False, utime
        return True
