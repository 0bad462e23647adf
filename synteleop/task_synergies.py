"""Task synergies: a synergy basis fitted in the Allegro's own joint space from successful grasps.

Input: one grasp posture per successful teleoperated trial, the 16 Allegro
joint targets [rad] in ALLEGRO_JOINT_NAMES order (joint_0..joint_15); the
functions take the joint names and do no I/O. The
basis is stored as a synteleop.synergies.SynergyBasis (the same JSON as the
human and the vector retargeter's Allegro bases), so `RetargetCore` (synergy
space "allegro") and `VectorRetargeter` both load it and both project as
q_syn = mean + V_k V_k^T (q - mean).

`mean` is the point the subspace passes through (the origin of the fit):
- origin "open" (the default of `synteleop synergies fit-logs`): the open-hand
  command. The SVD is of the grasps minus the open hand, not mean-removed, so
  synergy 1 is the dominant open-to-grasp direction, the open hand is
  reproduced exactly for every k, and k synergies span the closing motion
  plus the k - 1 largest variations of the grasps about it;
- origin "mean": the mean grasp (ordinary PCA). k synergies then describe how
  the grasps differ from one another; the open hand is not in that affine
  subspace, so with a small k the hand cannot open before the grasp;
- origin "zero": through the joint-space origin (the published linear
  projection's convention).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from .synergies import SynergyBasis, canonical_signs

ORIGINS = ("open", "mean", "zero")


def fit_task_synergies(
    postures: np.ndarray,
    joint_names: Sequence[str],
    origin: np.ndarray | None = None,
    *,
    provenance: dict | None = None,
) -> SynergyBasis:
    """Basis of grasp postures (n, d) [rad] about `origin` (d,) [rad]; None: about their mean.

    The stored `mean` is the origin; VAF is the share of the summed squared
    deviations from it per synergy. `centered` is True for every origin
    except the zero vector (projection about `mean`, not through zero).
    """
    X = np.asarray(postures, dtype=float)
    if X.ndim != 2 or X.shape[1] != len(joint_names) or X.shape[0] < 2:
        raise ValueError(f"need postures of shape (n >= 2, {len(joint_names)}), got {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError("postures contain NaN or inf")
    o = X.mean(axis=0) if origin is None else np.asarray(origin, dtype=float)
    if o.shape != (X.shape[1],):
        raise ValueError(f"origin has shape {o.shape}, need ({X.shape[1]},)")
    _, s, vt = np.linalg.svd(X - o, full_matrices=False)
    energy = s**2
    if energy.sum() <= 0:
        raise ValueError("the postures do not vary about the origin: nothing to fit")
    return SynergyBasis(
        joint_names=tuple(joint_names),
        mean=o,
        V=canonical_signs(vt.T),
        vaf=energy / energy.sum(),
        centered=bool(np.any(o != 0)),
        num_samples=X.shape[0],
        provenance=dict(provenance or {}),
    )


def select_trials(
    trials: Iterable[dict], *, hold_out: Sequence[str] = (), conditions: Sequence[str] | None = None
) -> tuple[list[dict], dict[str, dict[str, int]]]:
    """The trial rows to fit (lifted, no error, not a held-out object, condition in `conditions`
    when given) and per-object counts {object: {"trials", "lifted", "used"}} of the candidates."""
    used, counts = [], {}
    for row in trials:
        obj = str(row["object"])
        if obj in hold_out or (conditions is not None and str(row["condition"]) not in conditions):
            continue
        c = counts.setdefault(obj, {"trials": 0, "lifted": 0, "used": 0})
        c["trials"] += 1
        ok = bool(row.get("lifted")) and not row.get("error")
        c["lifted"] += bool(row.get("lifted"))
        if ok:
            c["used"] += 1
            used.append(row)
    return used, counts


def posture_at(times: np.ndarray, postures: np.ndarray, t: float) -> np.ndarray:
    """The last posture (d,) commanded at or before t [s] (times (m,) [s], increasing; postures (m, d))."""
    i = int(np.searchsorted(np.asarray(times, dtype=float), t + 1e-9, side="right")) - 1
    if i < 0:
        raise ValueError(f"no command at or before t = {t} s")
    return np.asarray(postures[i], dtype=float)
