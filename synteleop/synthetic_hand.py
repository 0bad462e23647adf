"""Synthetic human hand: 20 joint angles (+ wrist pose) -> 21 landmarks (the per-frame math: hand_kernel).

The exact inverse of hand_angles.landmarks_to_angles (same frames, same
decomposition), so it is the ground truth for tests and the body of the
scripted operator.

Bone lengths are fractions of the hand length (wrist crease to the tip of the
middle finger) after Buchholz, Armstrong & Goldstein (1992), "Anthropometric
data for describing the kinematics of the human hand", Ergonomics 35(3),
261-273: thumb metacarpal/proximal/distal 0.251/0.196/0.158; index
0.374/0.265/0.143/0.097, middle 0.373/0.277/0.170/0.108, ring
0.336/0.259/0.165/0.107, little 0.295/0.206/0.117/0.093 (metacarpal,
proximal, middle, distal). The default hand length 0.19 m is about that of a
median adult man. The metacarpal heads fan out from the wrist at the angles
below and sit a carpal length (0.1 of the hand length) beyond the metacarpal
length from the wrist landmark; these palm angles are ours (chosen so the
rendered hand looks like MediaPipe's output on the real video), not Buchholz's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import hand_kernel
from .joints import JOINT_INDEX, NUM_HUMAN_JOINTS
from .landmarks import NUM_LANDMARKS, WRIST, mirror_x


@dataclass(frozen=True)
class HandGeometry:
    """Anthropometry of the synthetic hand. Lengths in metres, angles in radians."""

    hand_length: float = 0.19
    # Fractions of hand_length (Buchholz et al. 1992), per finger index/middle/ring/little:
    # (metacarpal, proximal, middle, distal).
    finger_ratios: tuple[tuple[float, float, float, float], ...] = (
        (0.374, 0.265, 0.143, 0.097),
        (0.373, 0.277, 0.170, 0.108),
        (0.336, 0.259, 0.165, 0.107),
        (0.295, 0.206, 0.117, 0.093),
    )
    thumb_ratios: tuple[float, float, float] = (0.251, 0.196, 0.158)  # metacarpal, proximal, distal
    carpal_ratio: float = 0.10  # wrist landmark to metacarpal bases
    # Directions of the wrist -> MCP lines in the palm plane, radial positive, from +y.
    finger_fan: tuple[float, ...] = (0.14, 0.0, -0.13, -0.27)
    # Palmar offset (towards +z) of the MCPs, a small palm arch, as a fraction of hand_length.
    finger_arch: tuple[float, ...] = (0.0, 0.0, 0.02, 0.045)
    # Thumb CMC landmark: distance from the wrist (fraction of hand_length) and direction.
    thumb_base_ratio: float = 0.16
    thumb_base_angle: float = 0.75

    def bone_lengths(self) -> tuple[np.ndarray, np.ndarray]:
        """(finger bones (4, 3) proximal/middle/distal [m], thumb bones (3,) [m])."""
        f = np.array(self.finger_ratios)[:, 1:] * self.hand_length
        t = np.array(self.thumb_ratios) * self.hand_length
        return f, t

    def palm_points(self) -> np.ndarray:
        """Wrist, thumb CMC and the four MCPs in the hand frame H, shape (6, 3) [m]."""
        L = self.hand_length
        pts = [np.zeros(3)]
        a = self.thumb_base_angle
        pts.append(self.thumb_base_ratio * L * np.array([np.sin(a), np.cos(a), 0.0]))
        for ratios, fan, arch in zip(self.finger_ratios, self.finger_fan, self.finger_arch, strict=True):
            d = (ratios[0] + self.carpal_ratio) * L
            pts.append(np.array([d * np.sin(fan), d * np.cos(fan), arch * L]))
        # The middle MCP lies on +y and the index MCP in the x-y plane, so the hand
        # frame computed from these landmarks is H itself.
        return np.array(pts)


DEFAULT_GEOMETRY = HandGeometry()


def _geometry_arrays(geometry: HandGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(palm_points (6, 3), finger bones (4, 3), thumb bones (3,)) [m] of a geometry, computed once each."""
    arrays = _GEOMETRY_ARRAYS.get(geometry)
    if arrays is None:
        arrays = tuple(np.ascontiguousarray(a, dtype=float) for a in (geometry.palm_points(), *geometry.bone_lengths()))
        _GEOMETRY_ARRAYS[geometry] = arrays  # private: only the kernel reads them
    return arrays


_GEOMETRY_ARRAYS: dict[HandGeometry, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def forward_kinematics(
    angles: np.ndarray,
    geometry: HandGeometry = DEFAULT_GEOMETRY,
    *,
    rotation: np.ndarray | None = None,
    translation: np.ndarray | None = None,
    handedness: str = "right",
) -> np.ndarray:
    """Landmarks (..., 21, 3) [m] of a hand with joint angles (..., 20) [rad].

    The hand frame H is placed in the output frame C by `rotation` R_CH
    (..., 3, 3; columns are H's axes) and `translation` p_CW (..., 3), the
    wrist position; identity and zero by default. A left hand is the mirror
    image (x -> -x in C) of the right hand with the same angles.
    """
    q = np.asarray(angles, dtype=float)
    if q.shape[-1] != NUM_HUMAN_JOINTS:
        raise ValueError(f"angles must have {NUM_HUMAN_JOINTS} entries, got shape {q.shape}")
    palm, finger_bones, thumb_bones = _geometry_arrays(geometry)
    if q.ndim == 1:
        out = np.empty((NUM_LANDMARKS, 3))
        hand_kernel.landmarks(np.ascontiguousarray(q), palm, finger_bones, thumb_bones, out)
    else:
        flat = np.ascontiguousarray(q.reshape(-1, NUM_HUMAN_JOINTS))
        out = np.empty((flat.shape[0], NUM_LANDMARKS, 3))
        hand_kernel.landmarks_batch(flat, palm, finger_bones, thumb_bones, out)
        out = out.reshape(q.shape[:-1] + (NUM_LANDMARKS, 3))
    if rotation is not None:
        out = np.einsum("...ij,...kj->...ki", np.asarray(rotation, dtype=float), out)
    if translation is not None:
        out = out + np.asarray(translation, dtype=float)[..., None, :]
    if str(handedness).lower() == "left":
        out = mirror_x(out)
    return out


# Plausible ranges of each angle [rad] for random postures (lower, upper).
POSTURE_RANGES: dict[str, tuple[float, float]] = {
    "thumb_cmc_rotation": (-0.9, 0.2),
    "thumb_cmc_abduction": (0.0, 1.0),
    "thumb_mcp": (-0.1, 0.9),
    "thumb_ip": (-0.2, 1.2),
    **{f"{f}_mcp": (-0.2, 1.45) for f in ("index", "middle", "ring", "little")},
    **{f"{f}_pip": (0.0, 1.7) for f in ("index", "middle", "ring", "little")},
    **{f"{f}_dip": (0.0, 1.2) for f in ("index", "middle", "ring", "little")},
    "index_abduction": (-0.1, 0.35),
    "middle_abduction": (-0.15, 0.15),
    "ring_abduction": (-0.3, 0.1),
    "little_abduction": (-0.45, 0.05),
}


def sample_postures(rng: np.random.Generator, n: int) -> np.ndarray:
    """n random postures (n, 20) [rad], uniform within POSTURE_RANGES."""
    from .joints import HUMAN_JOINT_NAMES

    lo = np.array([POSTURE_RANGES[name][0] for name in HUMAN_JOINT_NAMES])
    hi = np.array([POSTURE_RANGES[name][1] for name in HUMAN_JOINT_NAMES])
    return lo + (hi - lo) * rng.random((n, NUM_HUMAN_JOINTS))


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """n uniformly random rotation matrices (n, 3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.random(n, random_state=rng).as_matrix()


def project_to_image(points_camera: np.ndarray, width: int, height: int, focal_px: float) -> np.ndarray:
    """Camera-frame points (..., 21, 3) [m] -> MediaPipe-style image-normalised landmarks.

    Pinhole camera (x right, y down, z forward, principal point at the image
    centre). Normalised x = u / width, y = v / height; z is the depth relative to
    the wrist on the scale of x: (Z - Z_wrist) * focal / (Z_wrist * width).
    """
    p = np.asarray(points_camera, dtype=float)
    depth = p[..., 2]
    if np.any(depth <= 0):
        raise ValueError("all points must be in front of the camera (z > 0)")
    u = focal_px * p[..., 0] / depth + width / 2.0
    v = focal_px * p[..., 1] / depth + height / 2.0
    z_wrist = depth[..., WRIST : WRIST + 1]
    zr = (depth - z_wrist) * focal_px / (z_wrist * width)
    return np.stack([u / width, v / height, zr], axis=-1)


def _posture(**angles: float) -> np.ndarray:
    q = np.zeros(NUM_HUMAN_JOINTS)
    for name, value in angles.items():
        q[JOINT_INDEX[name]] = value
    return q


_CURL = {"mcp": 1.35, "pip": 1.6, "dip": 1.0}
# Named postures [rad] for scripted operators and tests.
POSTURES: dict[str, np.ndarray] = {
    "open": _posture(thumb_cmc_rotation=-0.45, thumb_cmc_abduction=0.15, index_abduction=0.12,
                     ring_abduction=-0.1, little_abduction=-0.2),
    "fist": _posture(thumb_cmc_rotation=0.1, thumb_cmc_abduction=0.55, thumb_mcp=0.6, thumb_ip=0.7,
                     **{f"{f}_{j}": v for f in ("index", "middle", "ring", "little") for j, v in _CURL.items()}),
    "peace": _posture(thumb_cmc_rotation=0.1, thumb_cmc_abduction=0.6, thumb_mcp=0.6, thumb_ip=0.6,
                      index_abduction=0.2, middle_abduction=-0.12,
                      **{f"{f}_{j}": v for f in ("ring", "little") for j, v in _CURL.items()}),
    "power": _posture(thumb_cmc_rotation=-0.1, thumb_cmc_abduction=0.75, thumb_mcp=0.45, thumb_ip=0.4,
                      **{f"{f}_{j}": v for f in ("index", "middle", "ring", "little")
                         for j, v in {"mcp": 0.95, "pip": 1.05, "dip": 0.6}.items()}),
    "pinch": _posture(thumb_cmc_rotation=-0.05, thumb_cmc_abduction=0.8, thumb_mcp=0.35, thumb_ip=0.35,
                      index_mcp=0.75, index_pip=0.75, index_dip=0.35, middle_mcp=0.3, middle_pip=0.4,
                      ring_mcp=0.25, ring_pip=0.35, little_mcp=0.2, little_pip=0.3),
}  # fmt: skip

# A grasp from above of a box-sized object, in three steps as a person does it:
# the thumb tucks across the palm, turns into opposition, then the fingers hook
# over the far side. Chosen so that, through the published Allegro map, the
# Allegro's thumb meets the object's near face and its fingertips the far face.
_TOP_THUMB = dict(thumb_cmc_rotation=1.16, thumb_mcp=0.4, thumb_ip=1.7)
POSTURES["thumb_tuck"] = _posture(thumb_cmc_abduction=0.27, **_TOP_THUMB)
POSTURES["top_thumb"] = _posture(thumb_cmc_abduction=0.53, **_TOP_THUMB)
POSTURES["top_close"] = _posture(
    thumb_cmc_abduction=0.53, **_TOP_THUMB,
    **{f"{f}_{j}": v for f in ("index", "middle", "ring", "little") for j, v in {"mcp": 1.27, "pip": 1.33, "dip": 1.19}.items()},
)  # fmt: skip


def scripted_sequence(names: list[str], seconds_each: float = 1.5, fps: float = 30.0) -> np.ndarray:
    """Angles (n, 20) [rad] that hold each named posture and blend smoothly (cosine) between them."""
    keys = [POSTURES[n] for n in names]
    per = max(2, int(round(seconds_each * fps)))
    frames = []
    for a, b in zip(keys, keys[1:] + keys[-1:], strict=True):
        hold = per // 2
        frames += [a] * hold
        s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, per - hold))
        frames += [a + (b - a) * si for si in s]
    return np.array(frames)
