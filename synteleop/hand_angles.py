"""21 hand landmarks -> 20 human joint angles (radians); the per-frame math is compiled in hand_kernel.

Hand frame H (the published method): origin at the wrist landmark, +y from the
wrist to the middle MCP, +x from the middle MCP towards the index MCP
(orthogonalised against y), z = x cross y. For a right hand z points out of
the palm (palmar side), the direction in which the fingers flex. A left hand is
mirrored (x -> -x) first, so both hands give the same angles for the same
posture.

Fingers (index, middle, ring, little). Each has a metacarpal direction y_f
(wrist -> MCP, in H), x_f = unit(y_f cross z), z_f = x_f cross y_f. The
proximal phalanx p (MCP -> PIP) is p = Rz(-abd) Rx(mcp) y_f in that frame:
MCP flexion is its elevation towards z_f, abduction its angle about z_f
(positive radial, towards the thumb). PIP and DIP are the signed angles between
successive bones about the flexion axis Rz(-abd) x_f. That axis is fused from
the phalanx's projection on the palm and the PIP/DIP hinge axis, so abduction
stays defined when the MCP is flexed near 90 degrees.

Thumb. The reference direction y_t is the index metacarpal projected onto the
palm plane, x_t = unit(y_t cross z). The metacarpal m (CMC -> MCP) is
m = (-sin r cos a, cos r cos a, sin a) in (x_t, y_t, z): r is the CMC
rotation (in the palm plane, across the palm towards the little finger
positive; about -0.4 rad with the thumb spread), a the CMC (palmar)
abduction (out of the palm plane towards the palmar side, positive). Thumb MCP and IP are
signed angles between successive bones about z_t = unit(m cross z) cross m,
the palm normal carried along by the CMC; positive flexes the thumb across the
palm.

synthetic_hand.py implements the exact inverse (forward kinematics).
"""

from __future__ import annotations

import numpy as np

from . import hand_kernel
from .joints import NUM_HUMAN_JOINTS
from .landmarks import NUM_LANDMARKS, WRIST, mirror_x

# A palm whose index MCP lies within this fraction of the wrist-middle MCP
# distance from that line is treated as collinear (no hand frame).
MIN_PALM_WIDTH_RATIO = 0.02
# A bone shorter than this fraction of the wrist-middle MCP distance is degenerate.
MIN_BONE_RATIO = 1e-3


class InvalidLandmarksError(ValueError):
    """The landmarks cannot give joint angles (shape, non-finite, degenerate palm)."""


def hand_frame(points: np.ndarray) -> np.ndarray:
    """Rotation R_CH (..., 3, 3) whose columns are the hand frame's x, y, z in the input frame."""
    points = np.ascontiguousarray(points, dtype=float)
    if points.ndim == 2:
        R = np.empty((3, 3))
        hand_kernel.hand_frame(points, R)
        return R
    flat = points.reshape(-1, NUM_LANDMARKS, 3)
    R = np.empty((flat.shape[0], 3, 3))
    hand_kernel.hand_frame_batch(flat, R)
    return R.reshape(points.shape[:-2] + (3, 3))


def check_landmarks(points: np.ndarray) -> np.ndarray:
    """Per-frame validity (...,) of landmark arrays (..., 21, 3): finite, non-degenerate palm and bones."""
    points = np.ascontiguousarray(points, dtype=float)
    if points.ndim == 2:
        return np.bool_(hand_kernel.valid(points, MIN_PALM_WIDTH_RATIO, MIN_BONE_RATIO))
    flat = points.reshape(-1, NUM_LANDMARKS, 3)
    ok = np.empty(flat.shape[0], dtype=bool)
    hand_kernel.valid_batch(flat, MIN_PALM_WIDTH_RATIO, MIN_BONE_RATIO, ok)
    return ok.reshape(points.shape[:-2])


def _angles_in_hand_frame(ph: np.ndarray) -> np.ndarray:
    """Angles (..., 20) from valid right-hand landmarks ph (..., 21, 3) expressed in H (hand_kernel)."""
    ph = np.ascontiguousarray(ph, dtype=float)
    if ph.ndim == 2:
        out = np.empty(NUM_HUMAN_JOINTS)
        hand_kernel.angles(ph, out)
        return out
    flat = ph.reshape(-1, ph.shape[-2], 3)
    out = np.empty((flat.shape[0], NUM_HUMAN_JOINTS))
    hand_kernel.angles_batch(flat, out)
    return out.reshape(ph.shape[:-2] + (NUM_HUMAN_JOINTS,))


def landmarks_to_angles_batch(landmarks: np.ndarray, handedness: str = "right") -> tuple[np.ndarray, np.ndarray]:
    """Landmarks (n, 21, 3) -> (angles (n, 20) in radians, valid (n,) bool).

    Works on world landmarks (metres) and on image landmarks scaled by
    `landmarks.image_to_metric`. Rows that are not valid (non-finite values,
    collinear palm points, zero-length bones) are NaN in `angles`.
    """
    points = _checked_array(landmarks, batch=True)
    if _normalise_handedness(handedness) == "left":
        points = mirror_x(points)
    valid = check_landmarks(points)
    angles = np.full((points.shape[0], NUM_HUMAN_JOINTS), np.nan)
    if valid.any():
        good = points[valid]
        origin = good[:, WRIST : WRIST + 1, :]
        ph = np.einsum("nki,nij->nkj", good - origin, hand_frame(good))
        angles[valid] = _angles_in_hand_frame(ph)
    return angles, valid


def landmarks_to_angles(landmarks: np.ndarray, handedness: str = "right") -> np.ndarray:
    """One frame of landmarks (21, 3) -> 20 angles (radians, order of joints.HUMAN_JOINT_NAMES).

    Raises InvalidLandmarksError on a wrong shape, non-finite values or a
    degenerate palm (wrist, index MCP and middle MCP collinear) or bone.
    """
    points = _checked_array(landmarks, batch=False)
    if _normalise_handedness(handedness) == "left":
        points = mirror_x(points)
    if not check_landmarks(points):
        if not np.isfinite(points).all():
            raise InvalidLandmarksError("landmarks contain NaN or inf")
        raise InvalidLandmarksError(
            "degenerate hand: wrist, index MCP and middle MCP are (nearly) collinear or a bone has zero length"
        )
    ph = (points - points[WRIST]) @ hand_frame(points)
    return _angles_in_hand_frame(ph)


def _checked_array(landmarks: np.ndarray, *, batch: bool) -> np.ndarray:
    try:
        points = np.asarray(landmarks, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidLandmarksError(f"landmarks are not numeric: {exc}") from None
    want = "(n, 21, 3)" if batch else "(21, 3)"
    if points.shape[-2:] != (NUM_LANDMARKS, 3) or points.ndim != (3 if batch else 2):
        raise InvalidLandmarksError(f"landmarks must have shape {want}, got {points.shape}")
    return points


def _normalise_handedness(handedness: str) -> str:
    value = str(handedness).strip().lower()
    if value not in ("right", "left"):
        raise ValueError(f"handedness must be 'right' or 'left', got {handedness!r}")
    return value
