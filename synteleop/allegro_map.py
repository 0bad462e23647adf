"""Human joint angles -> 16 Allegro joint targets (radians), the published map.

Allegro joints are addressed by their names in Drake's model
(`allegro_hand_description_right.sdf`: joint_0..3 index, 4..7 middle, 8..11
ring, 12..15 thumb); the output vector is in ALLEGRO_JOINT_NAMES order
(joint_0 ... joint_15), which is NOT the model's position order. The map's
constants live in config/allegro_map.yaml (see its header); limits come from
the Drake model (`allegro_limits_from_model`).
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .joints import HUMAN_JOINT_NAMES, JOINT_INDEX
from .robot import ALLEGRO_JOINT_NAMES

NUM_ALLEGRO_JOINTS = len(ALLEGRO_JOINT_NAMES)
# What each Allegro joint does, for plots and messages.
ALLEGRO_JOINT_ROLES: dict[str, str] = {
    **{f"joint_{4 * f + j}": f"{finger} {role}" for f, finger in enumerate(("index", "middle", "ring"))
       for j, role in enumerate(("abd", "mcp", "pip", "dip"))},
    "joint_12": "thumb rotation", "joint_13": "thumb abd", "joint_14": "thumb mcp", "joint_15": "thumb ip",
}  # fmt: skip

DEFAULT_MAP_FILE = "allegro_map.yaml"
# Named maps: `--map published` (the default), `--map calibrated`, `--map sequenced` and `--map coupled`
# (synteleop calibrate-map).
NAMED_MAPS = {
    "published": DEFAULT_MAP_FILE,
    "calibrated": "allegro_map_calibrated.yaml",
    "sequenced": "allegro_map_sequenced.yaml",
    "coupled": "allegro_map_coupled.yaml",
}
# Named maps that `synteleop calibrate-map` also refits for k synergies of the packaged basis (linear
# projection), k in SYNERGY_COUNTS: the same rules placed on the source channels as k synergies pass them
# (per_synergy_file names the file).
PER_SYNERGY_MAPS = ("sequenced", "coupled")
SYNERGY_COUNTS = (1, 2, 3, 4)


def per_synergy_file(path: str | Path, k: int) -> str:
    """Map file `path` refitted for k synergies: allegro_map_sequenced.yaml -> allegro_map_sequenced_k2.yaml."""
    p = Path(path)
    return str(p.with_name(f"{p.stem}_k{int(k)}{p.suffix}"))


@dataclass
class JointRule:
    """value = min(max(gain * x + offset, floor), ceiling), x = human[source]; source None means a constant.

    With `weights` ({human joint: weight}), x = sum of weight * human[joint] instead: an estimate of `source`
    from the other angles too (the sequenced map's coupled thumb reads its channel as 2 synergies rebuild it).
    """

    source: str | None = None
    gain: float = 1.0
    offset: float = 0.0
    floor: float = -math.inf
    ceiling: float = math.inf
    weights: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class AllegroLimits:
    """Position limits [rad] in ALLEGRO_JOINT_NAMES order."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        if self.lower.shape != (NUM_ALLEGRO_JOINTS,) or self.upper.shape != (NUM_ALLEGRO_JOINTS,):
            raise ValueError("limits must have 16 entries each")
        if not np.all(self.lower <= self.upper):
            raise ValueError("every lower limit must be <= its upper limit")


class AllegroMap:
    """Vectorised map: a gather, an affine step, a floor, a ceiling and a clamp to the limits."""

    def __init__(self, rules: dict[str, JointRule], limits: AllegroLimits):
        missing = set(ALLEGRO_JOINT_NAMES) - set(rules)
        extra = set(rules) - set(ALLEGRO_JOINT_NAMES)
        if missing or extra:
            raise ValueError(
                f"map must cover exactly joint_0..joint_15 (missing {sorted(missing)}, unknown {sorted(extra)})"
            )
        self.rules = {name: rules[name] for name in ALLEGRO_JOINT_NAMES}
        self.limits = limits
        src, gain, offset, floor, ceiling = [], [], [], [], []
        for name, rule in self.rules.items():
            unknown = [j for j in (rule.source, *rule.weights) if j is not None and j not in JOINT_INDEX]
            if unknown:
                raise ValueError(f"{name}: unknown human joint {unknown[0]!r}; use one of {HUMAN_JOINT_NAMES}")
            if rule.weights and rule.source is None:
                raise ValueError(f"{name}: weights need the source they estimate")
            src.append(JOINT_INDEX[rule.source] if rule.source is not None else 0)
            gain.append(rule.gain if rule.source is not None else 0.0)
            offset.append(rule.offset)
            floor.append(rule.floor)
            ceiling.append(rule.ceiling)
        self._src = np.array(src)
        self._gain = np.array(gain, dtype=float)
        self._offset = np.array(offset, dtype=float)
        self._floor = np.array(floor, dtype=float)
        self._ceiling = np.array(ceiling, dtype=float)
        # Rules that read a weighted sum of the human angles: their indices and (20, n) weights.
        self._weighted = np.array([i for i, r in enumerate(self.rules.values()) if r.weights], dtype=int)
        self._weights = np.array([[r.weights.get(j, 0.0) for r in self.rules.values() if r.weights]
                                  for j in HUMAN_JOINT_NAMES]).reshape(len(HUMAN_JOINT_NAMES), -1)  # fmt: skip
        # Bounds of the final clamp: the floor and ceiling where they are inside the limits, else the limits.
        self._lo = np.maximum(self._floor, limits.lower)
        self._hi = np.minimum(self._ceiling, limits.upper)
        if np.any(self._lo > self._hi):
            bad = [n for n, lo, hi in zip(ALLEGRO_JOINT_NAMES, self._lo, self._hi, strict=True) if lo > hi]
            raise ValueError(f"floor above the ceiling or the upper limit for {bad}")

    def _affine(self, human: np.ndarray) -> np.ndarray:
        value = human[..., self._src] * self._gain + self._offset
        if self._weighted.size:
            w = self._weighted
            value[..., w] = (human @ self._weights) * self._gain[w] + self._offset[w]
        return value

    def unclamped(self, human: np.ndarray) -> np.ndarray:
        """The map's formulas (floor and ceiling included) without the joint-limit clamp, (..., 16) [rad]."""
        return np.minimum(np.maximum(self._affine(human), self._floor), self._ceiling)

    def __call__(self, human: np.ndarray) -> np.ndarray:
        """Allegro targets (..., 16) [rad] for human angles (..., 20) [rad], within limits."""
        return np.clip(self._affine(human), self._lo, self._hi)

    @classmethod
    def from_yaml(cls, path: str | Path | None, limits: AllegroLimits) -> "AllegroMap":
        return cls(load_map_rules(path), limits)


@dataclass
class AllegroMapConfig:
    """The schema of an Allegro map YAML: a rule for each Allegro joint, by name."""

    joints: dict[str, JointRule] = field(default_factory=dict)


def load_map_rules(path: str | Path | None = None) -> dict[str, JointRule]:
    """Rules from a YAML file, loaded strictly (synteleop.config.load_config): None is the packaged default;
    a bare name that is not a file is the packaged map of that name, e.g. allegro_map_dip_coupled.yaml, or
    one of NAMED_MAPS (published, calibrated)."""
    from .config import load_config, packaged

    path = NAMED_MAPS.get(str(path), path) if path is not None else None
    if path is None or (not Path(path).exists() and Path(path).name == str(path)):
        path = packaged(DEFAULT_MAP_FILE if path is None else str(path))
    return load_config(AllegroMapConfig, path).joints


def allegro_limits_from_model(models_dir: str | None = None, url: str | None = None) -> AllegroLimits:
    """Joint position limits of the Allegro right hand, read from Drake's model by joint name."""
    from pydrake.multibody.plant import MultibodyPlant

    from .drake_models import ALLEGRO_RIGHT_SDF, make_parser

    plant = MultibodyPlant(0.0)
    make_parser(plant, models_dir).AddModels(url=url or ALLEGRO_RIGHT_SDF)
    plant.Finalize()
    lower, upper = [], []
    for name in ALLEGRO_JOINT_NAMES:
        joint = plant.GetJointByName(name)
        lower.append(float(joint.position_lower_limits()[0]))
        upper.append(float(joint.position_upper_limits()[0]))
    return AllegroLimits(np.array(lower), np.array(upper))
