"""The wrist's 6-DoF pose from landmarks: the hand frame, rotation algebra, rejection and filtering (numpy only).

Frames: H is the README's hand frame (origin at the wrist landmark 0, +y to the
middle MCP 9, +x towards the index MCP 5, z = x cross y); W is MediaPipe's
world-landmark frame (metres, camera-aligned axes); C is the camera (OpenCV:
x right, y down, z forward). A pose is (R_CH, p_CH): R_CH's columns are H's
axes in C, p_CH the wrist in C [m]. Times are seconds, driven by the samples'
time stamps (never the wall clock), so a replayed input gives the same output.

`PoseGate` rejects (and names) frames that must not reach the arm:
- degenerate_palm: the palm's world points are near collinear
  (second/first singular value below `min_palm_width_ratio`) or the image
  points have no extent (their minor axis below `min_image_spread_px`);
- mirror_flip: R_CH is not a proper rotation, or its x axis reversed against
  the last accepted frame while y stayed within 60 degrees (the palm normal
  flipped: the two-fold ambiguity of a near-planar perspective-n-point solve);
- jump: the wrist moved more than `jump_m + max_speed_m_s * dt`, or turned
  more than `jump_rad + max_angular_speed_rad_s * dt`, since the last
  accepted frame (dt apart);
- reprojection: the solve's RMS reprojection error is above `max_reprojection_px`.
After `reacquire_frames` consecutive jump or mirror-flip rejections the next
such pose is accepted and the filter restarts from it, so a real fast move or
a turned hand is followed after that many frames rather than locked out.

`PoseFilter` is a One Euro filter (filters.OneEuroFilter) on the ray to the
wrist (x/z, y/z) and, separately, on log depth (depth noise is relative), and
a One Euro filter on the rotation: the step towards each new rotation is a
fraction alpha of its rotation vector relative to the filtered rotation, alpha
rising with the filtered angular speed.
"""

import math
from dataclasses import dataclass

import numpy as np

from .filters import OneEuroFilter
from .hand_angles import hand_frame as _hand_frame
from .landmarks import NUM_LANDMARKS, WRIST

# The palm's near-rigid landmarks: wrist and the four MCPs.
PALM = (0, 5, 9, 13, 17)
_PALM = np.array(PALM)
REASONS = ("no_hand", "degenerate_palm", "mirror_flip", "jump", "solve_failed", "reprojection")


def hand_frame(points: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) whose columns are H's x, y, z axes in the frame of `points` (..., 21, 3)."""
    points = np.asarray(points, dtype=float)
    if points.shape[-2:] != (NUM_LANDMARKS, 3):
        raise ValueError(f"expected landmarks of shape (..., 21, 3), got {points.shape}")
    return _hand_frame(points)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle [rad] of the rotation between R_a and R_b (..., 3, 3), in [0, pi]."""
    R = np.swapaxes(R_a, -1, -2) @ R_b
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) [rad] of a rotation matrix R (3, 3) (axis times angle)."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    angle = math.acos(min(max((a + e + i - 1.0) / 2.0, -1.0), 1.0))
    w = np.array([h - f, c - g, d - b])
    if angle < 1e-8:
        return 0.5 * w
    if angle > math.pi - 1e-6:
        # Near pi: the axis is the column of R + I with the largest norm.
        B = R + np.eye(3)
        axis = B[:, int(np.argmax(np.linalg.norm(B, axis=0)))]
        return angle * axis / np.linalg.norm(axis)
    return angle * w / (2.0 * math.sin(angle))


def exp_rotation(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector w (3,) [rad] (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-12:
        return np.eye(3) + K
    K /= angle
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation R (3, 3) minimising sum |R a_i - b_i|^2 over centred point sets a, b (n, 3)."""
    a = a - a.sum(axis=0) / len(a)
    b = b - b.sum(axis=0) / len(b)
    U, _, Vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def palm_width_ratio(world: np.ndarray) -> float:
    """Second over first singular value of the centred palm points of `world` (21, 3): 0 when collinear."""
    palm = world[_PALM]
    palm = palm - palm.sum(axis=0) / len(palm)
    s = np.linalg.svd(palm, compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def image_spread_px(image_px: np.ndarray) -> float:
    """Standard deviation [px] of the image points (21, 2) along their minor axis: 0 when they lie on a line."""
    u, v = (image_px - image_px.sum(axis=0) / len(image_px)).T
    n = len(u)
    a, b, c = float(u @ u) / n, float(u @ v) / n, float(v @ v) / n
    # The smaller eigenvalue of the 2x2 covariance [[a, b], [b, c]].
    return math.sqrt(max((a + c) / 2.0 - math.hypot((a - c) / 2.0, b), 0.0))


class PalmTemplate:
    """The palm's shape in H [m], averaged over the first accepted frames, and H's orientation fitted to it.

    The README's frame rests on three landmarks (the index MCP sits about 13 mm
    off the wrist-middle MCP line on an adult hand), so a few mm of landmark
    noise tilts it by degrees. Fitted (Kabsch) to the mean palm shape over all
    five palm points, the same frame is found with a fraction of that error; on
    noise-free landmarks both give the same rotation.
    """

    def __init__(self, max_frames: int = 30):
        self.max_frames = max_frames
        self.reset()

    def reset(self) -> None:
        self.shape = None
        self.count = 0

    def frame(self, world: np.ndarray) -> np.ndarray:
        """R_WH (3, 3): H's axes in the frame of `world` (21, 3), fitted to the template (the frame's own before any)."""
        if self.shape is None:
            return hand_frame(world)
        return kabsch(self.shape, world[_PALM])

    def update(self, world: np.ndarray) -> None:
        """Fold an accepted frame's palm points, in its own (noisy, unbiased) hand frame, into the mean of the first
        `max_frames` accepted frames (then the template is fixed: the palm is near rigid)."""
        if self.count >= self.max_frames:
            return
        palm_H = (world[_PALM] - world[WRIST]) @ hand_frame(world)
        self.count += 1
        self.shape = palm_H if self.shape is None else self.shape + (palm_H - self.shape) / self.count


def _det3(R: np.ndarray) -> float:
    """Determinant of a 3x3 matrix (np.linalg.det's overhead is most of its cost at this size)."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


@dataclass
class GateBounds:
    """Rejection bounds of `PoseGate` (see the module docstring)."""

    min_palm_width_ratio: float = 0.1  # palm points' second / first singular value
    min_image_spread_px: float = 2.0  # minor-axis standard deviation of the 21 image points [px]
    max_reprojection_px: float = 20.0  # RMS over the 21 landmarks [px]
    jump_m: float = 0.08  # wrist step allowed at dt = 0 [m]
    max_speed_m_s: float = 3.0  # wrist speed allowed on top [m/s]
    jump_rad: float = 0.6  # rotation step allowed at dt = 0 [rad]
    max_angular_speed_rad_s: float = 12.0  # rotation speed allowed on top [rad/s]
    reacquire_frames: int = 3  # consecutive jump / mirror-flip rejections before the next pose is accepted


class PoseGate:
    """Frame-by-frame rejection of bad poses against the last accepted one, with re-acquisition."""

    def __init__(self, bounds: GateBounds | None = None):
        self.bounds = bounds or GateBounds()
        self.reset()

    def reset(self) -> None:
        """Forget the last accepted pose (after a gap): the next good frame is accepted as it is."""
        self.last = None  # (t, p_CH, R_CH) of the last accepted frame
        self.streak = 0  # consecutive jump / mirror-flip rejections
        self.reacquired = False  # whether the last accepted pose ended such a streak

    def check_input(self, world: np.ndarray, image_px: np.ndarray) -> str:
        """Empty, or "degenerate_palm", before any solve; world (21, 3) [m], image_px (21, 2) [px]."""
        b = self.bounds
        if palm_width_ratio(world) < b.min_palm_width_ratio or image_spread_px(image_px) < b.min_image_spread_px:
            return "degenerate_palm"
        return ""

    def check_pose(self, t: float, p_CH: np.ndarray, R_CH: np.ndarray, reprojection_px: float) -> str:
        """Empty (accepted: it becomes the last pose) or the rejection reason of a solved pose at time t [s]."""
        b = self.bounds
        if not reprojection_px <= b.max_reprojection_px:
            return "reprojection"
        reason = self._against_last(t, p_CH, R_CH)
        if reason and self.streak < b.reacquire_frames:
            self.streak += 1
            return reason
        # Accepted; after a streak of rejections this is a re-acquisition (the filter restarts from it).
        self.reacquired = bool(reason)
        self.last, self.streak = (t, p_CH.copy(), R_CH.copy()), 0
        return ""

    def _against_last(self, t: float, p_CH: np.ndarray, R_CH: np.ndarray) -> str:
        if _det3(R_CH) < 0.5:
            return "mirror_flip"
        if self.last is None:
            return ""
        t0, p0, R0 = self.last
        if R_CH[:, 1] @ R0[:, 1] > 0.5 and R_CH[:, 0] @ R0[:, 0] < 0.0:
            return "mirror_flip"
        dt = max(t - t0, 0.0)
        b = self.bounds
        if np.linalg.norm(p_CH - p0) > b.jump_m + b.max_speed_m_s * dt:
            return "jump"
        if rotation_angle(R0, R_CH) > b.jump_rad + b.max_angular_speed_rad_s * dt:
            return "jump"
        return ""


@dataclass
class FilterParams:
    """One Euro parameters of `PoseFilter` (cutoffs [Hz]; beta per unit of speed: 1/rad for the ray and rotation)."""

    ray_min_cutoff_hz: float = 5.0
    ray_beta: float = 2.0
    log_depth_min_cutoff_hz: float = 3.0
    log_depth_beta: float = 6.0
    rotation_min_cutoff_hz: float = 4.0
    rotation_beta: float = 1.0
    d_cutoff_hz: float = 1.0


def _alpha(cutoff_hz: float, dt: float) -> float:
    """One Euro smoothing factor of a first-order low-pass at cutoff_hz for a sample period dt [s]."""
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff_hz * dt))


class RotationFilter:
    """One Euro filter on rotations: each step moves alpha of the way (geodesically) to the new rotation."""

    def __init__(self, min_cutoff_hz: float, beta: float, d_cutoff_hz: float):
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff_hz, beta, d_cutoff_hz
        self.reset()

    def reset(self) -> None:
        self._R, self._t, self._speed = None, None, 0.0

    def __call__(self, R: np.ndarray, t: float) -> np.ndarray:
        """Filtered rotation (3, 3) after the sample R at time t [s]."""
        if self._R is None or t <= self._t:
            if self._R is None:
                self._R, self._t = R.copy(), t
            return self._R.copy()
        dt = t - self._t
        w = rotvec(self._R.T @ R)
        self._speed += _alpha(self.d_cutoff, dt) * (np.linalg.norm(w) / dt - self._speed)
        a = _alpha(self.min_cutoff + self.beta * self._speed, dt)
        self._R = self._R @ exp_rotation(a * w)
        self._t = t
        return self._R.copy()


class PoseFilter:
    """Bounded-lag smoothing of accepted poses: ray and log depth of p_CH, and R_CH (see the module docstring)."""

    def __init__(self, params: FilterParams | None = None):
        p = self.params = params or FilterParams()
        self._ray = OneEuroFilter(p.ray_min_cutoff_hz, p.ray_beta, p.d_cutoff_hz)
        self._depth = OneEuroFilter(p.log_depth_min_cutoff_hz, p.log_depth_beta, p.d_cutoff_hz)
        self._rotation = RotationFilter(p.rotation_min_cutoff_hz, p.rotation_beta, p.d_cutoff_hz)

    def reset(self) -> None:
        self._ray.reset()
        self._depth.reset()
        self._rotation.reset()

    def __call__(self, t: float, p_CH: np.ndarray, R_CH: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_CH (3,) [m], R_CH (3, 3)) filtered, after the accepted pose at time t [s]; p_CH[2] must be > 0."""
        ray = self._ray(p_CH[:2] / p_CH[2], t)
        depth = math.exp(float(self._depth(np.array([math.log(p_CH[2])]), t)[0]))
        return np.array([ray[0] * depth, ray[1] * depth, depth]), self._rotation(R_CH, t)
