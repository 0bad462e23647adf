"""One camera: its intrinsics (YAML), the hand's pose from MediaPipe's landmarks (solvePnP), and the gated, filtered
wrist pose per frame.

Frames as in hand_pose.py: C is the camera (OpenCV: x right, y down, z
forward), H the README's hand frame, W MediaPipe's world-landmark frame.
The perspective-n-point solve matches the world landmarks [m] to the image
landmarks [px] (`cv2.SOLVEPNP_SQPNP`, then `cv2.solvePnPRefineLM`), so the
depth rests on MediaPipe's average hand size; `WristPoseConfig.scale` (a
per-user factor on the world landmarks) scales the depth with it.
"""

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .config import ConfigError, load_config
from .hand_pose import FilterParams, GateBounds, PalmTemplate, PoseFilter, PoseGate
from .landmarks import NUM_LANDMARKS, WRIST

# Default horizontal field of view [deg] when no intrinsics file is given: 60 degrees, about that of common
# 720p/1080p USB webcams (e.g. Logitech C920: 70.4 degrees diagonal, about 60 horizontal at 16:9, from its
# data sheet). At 640 px wide this gives fx = 554 px.
DEFAULT_HFOV_DEG = 60.0


@dataclass
class CameraIntrinsics:
    """A pinhole camera: image size [px], focal lengths and principal point [px], OpenCV distortion
    (k1, k2, p1, p2[, k3]; empty for none)."""

    width: int = 0
    height: int = 0
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    dist: list[float] = field(default_factory=list)

    def validate(self) -> None:
        for key in ("width", "height", "fx", "fy", "cx", "cy"):
            if not getattr(self, key) > 0:
                raise ValueError(f"{key} is missing or not positive ({getattr(self, key)})")
        if len(self.dist) not in (0, 4, 5, 8, 12, 14):
            raise ValueError(f"dist must have 0, 4, 5, 8, 12 or 14 coefficients (OpenCV order), got {len(self.dist)}")

    def camera_matrix(self) -> np.ndarray:
        """The 3x3 matrix K [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        return np.array(self.dist, dtype=float)


def load_intrinsics(path: str | Path) -> CameraIntrinsics:
    """Intrinsics from a YAML file with width, height, fx, fy, cx, cy and optional dist; a ConfigError otherwise."""
    if not Path(path).is_file():
        raise ConfigError(f"{path}: no such intrinsics file")
    return load_config(CameraIntrinsics, path)


def save_intrinsics(intr: CameraIntrinsics, path: str | Path) -> None:
    """Write `intr` as the YAML `load_intrinsics` reads."""
    lines = [f"width: {int(intr.width)}", f"height: {int(intr.height)}"]
    lines += [f"{k}: {float(getattr(intr, k))!r}" for k in ("fx", "fy", "cx", "cy")]
    lines.append(f"dist: [{', '.join(repr(float(d)) for d in intr.dist)}]")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines) + "\n")


def default_intrinsics(width: int, height: int, hfov_deg: float = DEFAULT_HFOV_DEG) -> CameraIntrinsics:
    """Square pixels, the principal point at the image centre, no distortion, `hfov_deg` horizontal field of view."""
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    return CameraIntrinsics(width, height, f, f, width / 2.0, height / 2.0, [])


def check_image_size(intrinsics: CameraIntrinsics, width: int, height: int) -> None:
    """ConfigError unless the intrinsics were made for images of width x height [px]: the solve scales the
    normalised image landmarks by the intrinsics' size, so a calibration of another size gives wrong poses."""
    if (intrinsics.width, intrinsics.height) != (width, height):
        raise ConfigError(f"intrinsics are for {intrinsics.width}x{intrinsics.height}, the input is {width}x{height}")


class PoseSolveError(ValueError):
    """The perspective-n-point solve gave no pose."""


def solve_hand_pose(
    world: np.ndarray, image_norm: np.ndarray, intrinsics: CameraIntrinsics, R_WH: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """(R_CH (3, 3), p_CH (3,) [m], RMS reprojection error [px]) of world landmarks (21, 3) [m] seen at image_norm
    (21, 3) (x / width, y / height). R_WH is H in W (default: `hand_pose.hand_frame(world)`)."""
    from .hand_pose import hand_frame

    obj = np.ascontiguousarray(world, dtype=np.float64).reshape(NUM_LANDMARKS, 1, 3)
    img = np.ascontiguousarray(image_norm[:, :2] * (intrinsics.width, intrinsics.height), dtype=np.float64)
    img = img.reshape(NUM_LANDMARKS, 1, 2)
    K, dist = intrinsics.camera_matrix(), intrinsics.dist_coeffs()
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            raise PoseSolveError("solvePnP found no pose")
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    except cv2.error as exc:
        raise PoseSolveError(f"solvePnP failed: {str(exc).strip().splitlines()[-1]}") from None
    projected, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=-1))))
    R_pnp = cv2.Rodrigues(rvec)[0]
    R_WH = hand_frame(world) if R_WH is None else R_WH
    return R_pnp @ R_WH, R_pnp @ world[WRIST] + tvec.ravel(), rms


@dataclass
class WristPoseConfig:
    """`WristPoseEstimator`'s settings: rejection bounds, filter parameters, per-user scale."""

    gate: GateBounds = field(default_factory=GateBounds)
    filter: FilterParams = field(default_factory=FilterParams)
    scale: float = 1.0  # factor on MediaPipe's world landmarks (its average hand -> this user's); depth scales with it
    reset_after_gap_s: float = 0.5  # a gap without an accepted pose longer than this restarts the gate and filter

    def validate(self) -> None:
        if self.scale <= 0:
            raise ValueError(f"scale must be positive, got {self.scale}")


@dataclass
class PoseEstimate:
    """One frame's wrist pose: p_CH (3,) [m] and R_CH (3, 3) filtered (NaN when not valid), and the estimator's
    counters so far: num_valid frames with a pose, num_rejected frames without one (no_hand included)."""

    valid: bool
    reason: str  # "" when valid, else one of hand_pose.REASONS
    p_CH: np.ndarray
    R_CH: np.ndarray
    quality: float  # 1 at no reprojection error, 0 at the gate's bound
    reprojection_px: float  # RMS over the 21 landmarks (NaN when not solved)
    num_valid: int
    num_rejected: int
    solve_ms: float = 0.0  # time of this update (checks, solve and filter) [ms]


class WristPoseEstimator:
    """MediaPipe landmarks per frame -> the gated, filtered wrist pose in the camera frame."""

    def __init__(self, intrinsics: CameraIntrinsics, config: WristPoseConfig | None = None):
        self.intrinsics = intrinsics
        self.config = config or WristPoseConfig()
        self.gate = PoseGate(self.config.gate)
        self.filter = PoseFilter(self.config.filter)
        self.template = PalmTemplate()
        self.num_valid = 0
        self.num_rejected = 0
        self.rejected_by_reason = {}
        self._last_accepted_t = None

    def update(self, t_s: float, world: np.ndarray | None, image_norm: np.ndarray | None) -> PoseEstimate:
        """The estimate for the frame captured at t_s [s] with world (21, 3) [m] and image_norm (21, 3) landmarks
        (None or all NaN: no hand)."""
        start = time.perf_counter()
        if self._last_accepted_t is not None and t_s - self._last_accepted_t > self.config.reset_after_gap_s:
            self._restart()
        reason, reprojection, pose = self._solve(t_s, world, image_norm)
        if reason:
            estimate = self._reject(reason, reprojection)
        else:
            estimate = self._accept(t_s, reprojection, *pose)
        estimate.solve_ms = (time.perf_counter() - start) * 1e3
        return estimate

    def _restart(self) -> None:
        self.gate.reset()
        self.filter.reset()
        self.template.reset()
        self._last_accepted_t = None

    def _solve(self, t_s, world, image_norm):
        """(reason, reprojection_px, (R_CH, p_CH, scaled world)) of one frame before filtering."""
        nan = math.nan
        if world is None or image_norm is None:
            return "no_hand", nan, None
        world = np.asarray(world, dtype=float) * self.config.scale
        image_norm = np.asarray(image_norm, dtype=float)
        if world.shape != (NUM_LANDMARKS, 3) or image_norm.shape != (NUM_LANDMARKS, 3):
            return "solve_failed", nan, None
        finite = np.isfinite(world).all() and np.isfinite(image_norm[:, :2]).all()
        if not finite:
            empty = not np.isfinite(world).any() and not np.isfinite(image_norm).any()
            return ("no_hand" if empty else "solve_failed"), nan, None
        image_px = image_norm[:, :2] * (self.intrinsics.width, self.intrinsics.height)
        reason = self.gate.check_input(world, image_px)
        if reason:
            return reason, nan, None
        R_WH = self.template.frame(world)
        try:
            R_CH, p_CH, reprojection = solve_hand_pose(world, image_norm, self.intrinsics, R_WH)
        except PoseSolveError:
            return "solve_failed", nan, None
        if not (np.isfinite(R_CH).all() and np.isfinite(p_CH).all()) or p_CH[2] <= 0:
            return "solve_failed", reprojection, None
        reason = self.gate.check_pose(t_s, p_CH, R_CH, reprojection)
        return reason, reprojection, (R_CH, p_CH, world)

    def _reject(self, reason: str, reprojection: float) -> PoseEstimate:
        self.num_rejected += 1
        self.rejected_by_reason[reason] = self.rejected_by_reason.get(reason, 0) + 1
        nan3 = np.full(3, np.nan)
        return PoseEstimate(False, reason, nan3, np.full((3, 3), np.nan), 0.0, reprojection, self.num_valid,
                            self.num_rejected)  # fmt: skip

    def _accept(self, t_s, reprojection, R_CH, p_CH, world) -> PoseEstimate:
        if self.gate.reacquired:
            self.filter.reset()
        self.template.update(world)
        p_f, R_f = self.filter(t_s, p_CH, R_CH)
        self.num_valid += 1
        self._last_accepted_t = t_s
        quality = float(np.clip(1.0 - reprojection / self.config.gate.max_reprojection_px, 0.0, 1.0))
        return PoseEstimate(True, "", p_f, R_f, quality, reprojection, self.num_valid, self.num_rejected)
