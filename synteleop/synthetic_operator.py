"""A scripted human operator: joint-angle trajectories rendered as MediaPipe-like landmarks.

Scripts are functions of time t [s] -> 20 human angles [rad]. The hand is
rendered by synthetic_hand.forward_kinematics in front of a virtual camera
(palm towards it, fingers up), giving both world landmarks [m] (origin at the
hand's centroid, camera axes, like MediaPipe's) and image-normalised
landmarks, optionally with Gaussian landmark noise and random tracking
dropouts. Deterministic for a given seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .synthetic_hand import POSTURES, forward_kinematics, project_to_image

# Hand frame H -> camera frame: fingers up (camera -y), palm towards the camera (-z).
R_CAMERA_HAND = np.diag([1.0, -1.0, -1.0])
HAND_DISTANCE_M = 0.5
# The wrist's resting position in the camera frame [m].
P_CAMERA_WRIST = np.array([0.0, 0.05, HAND_DISTANCE_M])
IMAGE_SIZE = (640, 480)
FOCAL_PX = 600.0

# A wrist path: script time t [s] -> (R_CH (3, 3), p_CH (3,) [m]), the hand frame in the camera frame.
WristPath = Callable[[float], tuple[np.ndarray, np.ndarray]]
WRIST_PATH_NAMES = ("still", "sweep")


def make_wrist_path(name: str, period_s: float = 8.0) -> WristPath:
    """A named wrist path in the camera frame.

    - `still`: the resting pose (R_CAMERA_HAND at P_CAMERA_WRIST), the tracker's default;
    - `sweep`: from rest, a smooth loop 8 cm left-right, 5 cm up-down and 10 cm in depth
      (camera x, y, z), one loop per period_s, the hand turning up to 15 degrees about the
      camera's y axis with it; it starts and ends each loop at rest.
    """
    if name == "still":
        return lambda t: (R_CAMERA_HAND.copy(), P_CAMERA_WRIST.copy())
    if name == "sweep":

        def sweep(t: float) -> tuple[np.ndarray, np.ndarray]:
            phase = 2.0 * np.pi * max(t, 0.0) / period_s
            offset = np.array([0.08 * np.sin(phase), -0.05 * np.sin(2.0 * phase), 0.05 * (1.0 - np.cos(phase))])
            yaw = np.radians(15.0) * np.sin(phase)
            c, s = np.cos(yaw), np.sin(yaw)
            turn = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
            return turn @ R_CAMERA_HAND, P_CAMERA_WRIST + offset

        return sweep
    raise ValueError(f"unknown wrist path {name!r}; use one of {list(WRIST_PATH_NAMES)}")


def _smoothstep(s: np.ndarray | float) -> np.ndarray | float:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def blend_script(
    keyframes: list[tuple[float, str | np.ndarray]], transition_s: float = 1.0
) -> Callable[[float], np.ndarray]:
    """Hold each (start time [s], posture) keyframe and blend into the next over transition_s seconds."""
    times = [t for t, _ in keyframes]
    poses = [POSTURES[p] if isinstance(p, str) else np.asarray(p, dtype=float) for _, p in keyframes]

    def script(t: float) -> np.ndarray:
        i = int(np.searchsorted(times, t, side="right")) - 1
        if i <= 0:
            return poses[0].copy()
        s = _smoothstep((t - times[i]) / transition_s)
        return poses[i - 1] + (poses[i] - poses[i - 1]) * s

    return script


SCRIPT_NAMES = (*POSTURES, "power_grasp", "pinch_grasp", "top_grasp", "tour")


def make_script(name: str, close_at_s: float = 8.0, period_s: float = 3.0) -> Callable[[float], np.ndarray]:
    """A named script: a posture held (open, fist, peace, power, pinch), a grasp, or a tour.

    - `open`, `fist`, `peace`, `power`, `pinch`: hold that posture;
    - `power_grasp`, `pinch_grasp`: open until close_at_s, then close (1 s) and hold;
    - `top_grasp`: open until close_at_s, then thumb tuck, opposition and finger hook (0.75 s each);
    - `tour`: cycle open -> fist -> peace -> power -> pinch, period_s per posture.
    """
    if name in POSTURES:
        return blend_script([(0.0, name)])
    if name in ("power_grasp", "pinch_grasp"):
        return blend_script([(0.0, "open"), (close_at_s, name.split("_")[0])])
    if name == "top_grasp":
        steps = [
            (0.0, "open"),
            (close_at_s, "thumb_tuck"),
            (close_at_s + 0.75, "top_thumb"),
            (close_at_s + 1.5, "top_close"),
        ]
        return blend_script(steps, transition_s=0.75)
    if name == "tour":
        order = ["open", "fist", "open", "peace", "open", "power", "open", "pinch"]
        frames = [(i * period_s, p) for i, p in enumerate(order * 50)]
        return blend_script(frames, transition_s=min(1.0, period_s / 2))
    raise ValueError(f"unknown script {name!r}; use one of {sorted(SCRIPT_NAMES)}")


@dataclass(frozen=True)
class RenderedFrame:
    world: np.ndarray  # (21, 3) [m], origin at the centroid, camera axes
    image: np.ndarray  # (21, 3) normalised
    tracking: bool


class SyntheticOperator:
    """Frames of a scripted hand with optional noise and dropout (probability per frame).

    noise_m: sigma [m] of Gaussian noise on every landmark coordinate, a scalar or a
    (21, 3) table (see human_grasps.fit_jitter).
    """

    def __init__(
        self,
        script: Callable[[float], np.ndarray],
        *,
        noise_m: float = 0.0,
        dropout: float = 0.0,
        seed: int = 0,
        wrist: WristPath | None = None,
    ):
        self.script = script
        self.wrist = wrist  # None: the resting pose
        self.noise_m = np.asarray(noise_m, dtype=float)
        self.dropout = float(dropout)
        self.rng = np.random.default_rng(seed)

    def frames(self, times) -> list[RenderedFrame]:
        """frame(t) for each t of `times` in order, the hand rendered in one batch [m]; the noise and
        dropout draws are those of calling frame() at the same times in the same order."""
        angles = np.array([self.script(float(t)) for t in times])
        if self.wrist is None:
            cameras = forward_kinematics(angles, rotation=R_CAMERA_HAND, translation=P_CAMERA_WRIST)
        else:
            poses = [self.wrist(float(t)) for t in times]
            rotations = np.array([R for R, _ in poses]).reshape(len(poses), 3, 3)
            translations = np.array([p for _, p in poses]).reshape(len(poses), 3)
            cameras = forward_kinematics(angles, rotation=rotations, translation=translations)
        return [self._render(camera) for camera in cameras]

    def frame(self, t: float) -> RenderedFrame:
        R_CH, p_CH = (R_CAMERA_HAND, P_CAMERA_WRIST) if self.wrist is None else self.wrist(t)
        camera = forward_kinematics(self.script(t), rotation=R_CH, translation=p_CH)
        return self._render(camera)

    def _render(self, camera: np.ndarray) -> RenderedFrame:
        if np.any(self.noise_m > 0):
            camera = camera + self.rng.normal(0.0, self.noise_m, camera.shape)
        lost = self.dropout > 0 and self.rng.random() < self.dropout
        image = project_to_image(camera, *IMAGE_SIZE, FOCAL_PX)
        return RenderedFrame(world=camera - camera.mean(axis=0), image=image, tracking=not lost)
