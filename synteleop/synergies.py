"""Kinematic hand synergies: fit by SVD, store, and project postures onto k of them.

A synergy basis is the right-singular-vector matrix V (d x r) of an (n x d)
array of joint angles, mean-centred or not, with the variance accounted for
by each synergy, VAF_i = s_i^2 / sum(s^2). Columns have a deterministic sign:
the entry of largest magnitude of each column is positive.

Projection onto the first k synergies (k = 0 means all DOF, no projection):
- "linear": least squares through the origin, L = V_k^T q, q_syn = V_k L
  (the published method);
- "centred": q_syn = mean + V_k V_k^T (q - mean), L = V_k^T (q - mean).
Both are precomputed into one affine map q_syn = P q + c (no SVD per call).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PROJECTION_MODES = ("linear", "centred")


@dataclass(frozen=True)
class SynergyBasis:
    """Synergies of d joints: mean (d,) [rad], V (d, r) orthonormal columns, VAF (r,)."""

    joint_names: tuple[str, ...]
    mean: np.ndarray
    V: np.ndarray
    vaf: np.ndarray
    centered: bool
    num_samples: int
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        d = len(self.joint_names)
        if self.mean.shape != (d,) or self.V.ndim != 2 or self.V.shape[0] != d:
            raise ValueError(f"inconsistent basis: {d} joints, mean {self.mean.shape}, V {self.V.shape}")
        if self.vaf.shape != (self.V.shape[1],):
            raise ValueError(f"VAF has shape {self.vaf.shape}, V has {self.V.shape[1]} columns")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def cumulative_vaf(self) -> np.ndarray:
        return np.cumsum(self.vaf)

    @property
    def basis_id(self) -> str:
        """Short stable identifier: provenance name plus a hash of V and the mean."""
        import hashlib

        digest = hashlib.sha1(np.ascontiguousarray(self.V).tobytes() + self.mean.tobytes()).hexdigest()
        return f"{self.provenance.get('name', 'basis')}-{digest[:8]}"

    def projector(self, k: int, mode: str = "linear") -> SynergyProjector:
        return SynergyProjector(self, k, mode)

    def to_dict(self) -> dict:
        return {
            "joint_names": list(self.joint_names),
            "mean": self.mean.tolist(),
            "V": self.V.tolist(),
            "vaf": self.vaf.tolist(),
            "centered": self.centered,
            "num_samples": int(self.num_samples),
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, data: dict) -> SynergyBasis:
        return cls(
            joint_names=tuple(data["joint_names"]),
            mean=np.asarray(data["mean"], dtype=float),
            V=np.asarray(data["V"], dtype=float),
            vaf=np.asarray(data["vaf"], dtype=float),
            centered=bool(data["centered"]),
            num_samples=int(data["num_samples"]),
            provenance=dict(data.get("provenance", {})),
        )

    def save(self, path: str | Path) -> None:
        """Write the basis as JSON (floats written with repr precision: loads back bit for bit)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> SynergyBasis:
        return cls.from_dict(json.loads(Path(path).read_text()))


def canonical_signs(V: np.ndarray) -> np.ndarray:
    """V with each column's sign flipped so its largest-magnitude entry is positive."""
    idx = np.argmax(np.abs(V), axis=0)
    signs = np.sign(V[idx, np.arange(V.shape[1])])
    signs[signs == 0] = 1.0
    return V * signs


def fit_synergies(
    X: np.ndarray,
    joint_names: tuple[str, ...] | list[str] | None = None,
    *,
    center: bool = True,
    provenance: dict | None = None,
) -> SynergyBasis:
    """Fit a synergy basis to X (n, d) by SVD (mean-centred unless center=False)."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < 2 or X.shape[1] < 1:
        raise ValueError(f"X must be (n >= 2, d >= 1), got {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError("X contains NaN or inf; remove or impute those samples first")
    names = tuple(joint_names) if joint_names is not None else tuple(f"q{i}" for i in range(X.shape[1]))
    if len(names) != X.shape[1]:
        raise ValueError(f"{len(names)} joint names for {X.shape[1]} columns")
    mean = X.mean(axis=0) if center else np.zeros(X.shape[1])
    _, s, vt = np.linalg.svd(X - mean, full_matrices=False)
    energy = s**2
    return SynergyBasis(
        joint_names=names,
        mean=mean,
        V=canonical_signs(vt.T),
        vaf=energy / energy.sum(),
        centered=center,
        num_samples=X.shape[0],
        provenance=dict(provenance or {}),
    )


@dataclass(frozen=True)
class Projection:
    """Result of one projection: coefficients (k,), reconstruction (d,) [rad], residual norm [rad]."""

    coefficients: np.ndarray
    reconstruction: np.ndarray
    residual: float


class SynergyProjector:
    """Precomputed projection onto the first k synergies of a basis (k = 0: identity)."""

    def __init__(self, basis: SynergyBasis, k: int, mode: str = "linear"):
        if mode not in PROJECTION_MODES:
            raise ValueError(f"mode must be one of {PROJECTION_MODES}, got {mode!r}")
        if not 0 <= k <= basis.V.shape[1]:
            raise ValueError(f"k must be in 0..{basis.V.shape[1]}, got {k}")
        self.basis, self.k, self.mode = basis, int(k), mode
        d = basis.num_joints
        Vk = basis.V[:, :k]
        self._Vk_T = np.ascontiguousarray(Vk.T)
        self._offset = basis.mean if mode == "centred" else np.zeros(d)
        if k == 0:
            self._P = np.eye(d)
            self._c = np.zeros(d)
        else:
            self._P = Vk @ Vk.T
            self._c = self._offset - self._P @ self._offset

    def reconstruct(self, q: np.ndarray) -> np.ndarray:
        """q_syn (..., d) [rad] for postures q (..., d): the hot-path call."""
        return q @ self._P.T + self._c

    def coefficients(self, q: np.ndarray) -> np.ndarray:
        """Synergy coefficients (..., k) of q (..., d)."""
        return (q - self._offset) @ self._Vk_T.T

    def project(self, q: np.ndarray) -> Projection:
        q = np.asarray(q, dtype=float)
        rec = self.reconstruct(q)
        return Projection(self.coefficients(q), rec, float(np.linalg.norm(q - rec)))


def reconstruction_rmse(basis: SynergyBasis, X: np.ndarray, ks, mode: str = "linear") -> dict[int, float]:
    """RMS joint error [rad] of projecting the rows of X onto k synergies, for each k."""
    X = np.asarray(X, dtype=float)
    return {int(k): float(np.sqrt(np.mean((X - basis.projector(k, mode).reconstruct(X)) ** 2))) for k in ks}


DEFAULT_BASIS_FILE = "default_synergies.json"


def default_basis() -> SynergyBasis:
    """The project's default basis (West & Hogan reach-and-grasp, our 20 joints; see its provenance)."""
    from importlib import resources

    return SynergyBasis.from_dict(
        json.loads(resources.files("synteleop.data").joinpath(DEFAULT_BASIS_FILE).read_text())
    )


@functools.cache
def default_basis_id() -> str:
    """basis_id of default_basis(), read once."""
    return default_basis().basis_id
