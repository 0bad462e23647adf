"""Real human reach-and-grasp trajectories (West & Hogan) as scripts for the synthetic operator.

The reach-and-grasp file X_R2G_bySubject.mat (DOI 10.5281/zenodo.14532969)
holds, per subject, 4000 samples = 20 movements of 200 time-normalised samples
each (the hand starts open, closes on the object, holds). One movement becomes
a script t -> 20 angles [rad]:
- converted to our order and signs (joints.west_hogan_to_ours);
- re-zeroed where the glove's zero is not ours: the thumb CMC rotation and all
  abductions are shifted so that the movement's first sample equals our open
  hand (synthetic_hand.POSTURES["open"]); flexion keeps the glove's values,
  which are anatomical (0 = straight);
- time-scaled: the first sample is held until close_at_s, the 200 samples are
  played over grasp_s seconds, the last one is held afterwards.

Also the landmark-noise model fitted to MediaPipe on the real video
(`fit_jitter`): per landmark and axis, sigma of white noise estimated from
second differences of the world landmarks, sigma = 1.4826 MAD(d2) / sqrt(6).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from importlib import resources

import numpy as np

from .joints import HUMAN_JOINT_NAMES, JOINT_INDEX, west_hogan_to_ours
from .landmarks import INDEX, THUMB
from .synthetic_hand import POSTURES, forward_kinematics

SAMPLES_PER_MOVEMENT = 200
REZERO = np.array(["rotation" in n or "abduction" in n for n in HUMAN_JOINT_NAMES])
JITTER_FILE = "mediapipe_jitter.json"


def split_movements(x_subject: np.ndarray) -> np.ndarray:
    """(4000, 23) samples of one subject -> (20, 200, 20) movements in our convention."""
    n = x_subject.shape[0] // SAMPLES_PER_MOVEMENT
    ours = west_hogan_to_ours(x_subject[: n * SAMPLES_PER_MOVEMENT])
    return ours.reshape(n, SAMPLES_PER_MOVEMENT, -1)


def rezero(movement: np.ndarray) -> np.ndarray:
    """Shift the glove-zeroed joints so the movement starts at our open hand."""
    out = movement.copy()
    out[:, REZERO] += POSTURES["open"][REZERO] - movement[0, REZERO]
    return out


def movement_script(
    movement: np.ndarray, close_at_s: float, grasp_s: float = 2.0, amplitude: float = 1.0
) -> Callable[[float], np.ndarray]:
    """Script t [s] -> angles [rad] playing one (200, 20) movement from close_at_s over grasp_s.

    amplitude scales every joint's excursion from the movement's first sample (1: as recorded; 1.5:
    an operator who closes half as far again, as a person watching the robot's fingers might).
    """
    moves = rezero(np.asarray(movement, dtype=float))
    moves = moves[:1] + float(amplitude) * (moves - moves[:1])
    phase = np.linspace(0.0, 1.0, moves.shape[0])

    def script(t: float) -> np.ndarray:
        s = np.clip((t - close_at_s) / grasp_s, 0.0, 1.0)
        return np.array([np.interp(s, phase, moves[:, j]) for j in range(moves.shape[1])])

    return script


def load_movements(path) -> np.ndarray:
    """All movements of all subjects, (subjects, 20, 200, 20) [rad], our convention."""
    from .arrays_io import load_table

    x = load_table(path)
    return np.stack([split_movements(x[:, :, s]) for s in range(x.shape[2])])


def human_ranges(movements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint (lower, upper) [rad] of (..., 200, 20) movements re-zeroed as the operator plays them:
    the glove data's range over all subjects, movements and samples."""
    moves = np.asarray(movements, dtype=float).reshape(-1, SAMPLES_PER_MOVEMENT, movements.shape[-1])
    angles = np.concatenate([rezero(m) for m in moves])
    return angles.min(axis=0), angles.max(axis=0)


def final_apertures(movements: np.ndarray) -> np.ndarray:
    """(..., 200, 20) movements -> (...) grip apertures [m]: the thumb tip to index tip distance of the
    synthetic hand (its default geometry) at each movement's last sample, re-zeroed as the operator plays it."""
    moves = np.asarray(movements, dtype=float)
    last = np.stack([rezero(m)[-1] for m in moves.reshape(-1, *moves.shape[-2:])])
    tips = forward_kinematics(last)
    return np.linalg.norm(tips[:, THUMB[-1]] - tips[:, INDEX[-1]], axis=-1).reshape(moves.shape[:-2])


def thumb_turns(movements: np.ndarray) -> np.ndarray:
    """(..., 200, 20) movements -> (...) how far [rad] the thumb turns toward opposition: its CMC rotation at the
    last sample minus at the first (the glove's opposition angle; re-zeroing shifts both alike)."""
    rotation = np.asarray(movements, dtype=float)[..., JOINT_INDEX["thumb_cmc_rotation"]]
    return rotation[..., -1] - rotation[..., 0]


def fit_jitter(world: np.ndarray) -> np.ndarray:
    """Per-landmark, per-axis noise sigma (21, 3) [m] of world landmarks (n, 21, 3) of a tracked video."""
    w = world[np.isfinite(world).all(axis=(1, 2))]
    d2 = w[2:] - 2.0 * w[1:-1] + w[:-2]
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return 1.4826 * mad / np.sqrt(6.0)


def default_jitter() -> np.ndarray:
    """The committed jitter table (21, 3) [m] (see data/mediapipe_jitter.json for its provenance)."""
    data = json.loads(resources.files("synteleop.data").joinpath(JITTER_FILE).read_text())
    return np.asarray(data["sigma_m"], dtype=float)
