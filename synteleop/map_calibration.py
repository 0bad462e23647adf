"""A calibrated human-to-Allegro map, fitted per joint from paired canonical postures.

Pure numpy. Five canonical grasps (open, power, precision pinch, tripod,
lateral) are given twice: as the recorded human hands make them and as the
Allegro makes them (config/map_calibration.yaml). For each Allegro joint the
fit gives the line
value = gain * human[source] + offset with the smallest squared error over the
five pairs (least squares), from the same human joint as the published map (the
anatomical correspondence) when that glove channel is a reliable grasp signal:
it closes (ends more flexed than it starts) in at least `min_closing_share` of
the recorded movements. The glove's thumb IP closes in only 31 % of them and
its thumb MCP in 74 %; an Allegro joint whose published source fails takes the
best-fitting reliable joint of the same digit instead. Abduction joints the
published map holds constant stay constant. Each fitted line holds at the most
closed of its five Allegro values (a ceiling): the glove's weak distal joints
need gains of 2-3.7, so an operator closing further than any calibrated grasp
would otherwise drive every finger joint to its limit, a fist with no room
inside (README, "The calibrated map").

The human side comes from the West & Hogan glove data (DOI
10.5281/zenodo.14532969), so the map is calibrated to the hands that operate
it: "open" is the median first sample of all recorded movements (re-zeroed as
the operator plays them); each grasp is the median final posture of the
`nearest` recorded movements whose final posture is closest to that grasp's
prototype (synthetic_hand postures), in joint angles scaled by their spread
over all final postures.

The sequenced map (`--map sequenced`) keeps the calibrated fingers and drives
the Allegro thumb through two stages as one reliable human channel (the CMC
abduction) closes from its open value to its median grasp value: over the
first half the Allegro thumb tucks (flexes under the palm), over the second it
turns into opposition; each joint holds its end value beyond its stage (a
ceiling). The calibrated thumb moves all its joints at once, and in the trial
traces its long, still extended thumb lands on the table beside the object
and stays there (the table's friction holds its rotation), so it never meets
the object's near face. The two stages are the scripted top grasp's (tuck,
then turn in), which the table does not stop.

The coupled map (`--map coupled`) is the sequenced map with the thumb's channel
read as `coupled_synergies` synergies of the packaged basis rebuild it from all
20 angles (a weighted sum, JointRule.weights): the thumb then follows the
whole hand's closing, not the glove's CMC abduction alone.
"""

import dataclasses

import numpy as np

from synteleop.robot import ALLEGRO_JOINT_NAMES, ALLEGRO_THUMB_JOINTS

from .allegro_map import JointRule
from .joints import HUMAN_JOINT_NAMES, JOINT_INDEX

GRASPS = ("open", "power", "pinch", "tripod", "lateral")


def canonical_human(movements: np.ndarray, prototypes: dict[str, np.ndarray], nearest: int = 10) -> dict:
    """Human canonical postures (20,) [rad] from re-zeroed movements (n, samples, 20); see the module doc."""
    starts, ends = movements[:, 0], movements[:, -1]
    spread = ends.std(axis=0)
    spread[spread < 1e-9] = 1.0
    out = {"open": np.median(starts, axis=0)}
    for name in GRASPS[1:]:
        distance = np.linalg.norm((ends - prototypes[name]) / spread, axis=1)
        out[name] = np.median(ends[np.argsort(distance)[:nearest]], axis=0)
    return out


def fit_rule(source: str | None, human: np.ndarray, allegro: np.ndarray, constant: float) -> tuple[JointRule, float]:
    """(rule, RMS error [rad]) of one Allegro joint: the least-squares line from human[:, source] over the
    paired grasps, human (grasps, 20), allegro (grasps,) [rad], held at most at the most closed of the
    paired Allegro values (its ceiling: the line is not carried past the postures it was fitted to); a
    None source keeps the constant."""
    if source is None:
        return JointRule(source=None, gain=0.0, offset=float(constant)), 0.0
    x = human[:, JOINT_INDEX[source]]
    design = np.stack([x, np.ones_like(x)], axis=1)
    (gain, offset), *_ = np.linalg.lstsq(design, allegro, rcond=None)
    rms = float(np.sqrt(np.mean((design @ [gain, offset] - allegro) ** 2)))
    return JointRule(source=source, gain=float(gain), offset=float(offset), ceiling=float(np.max(allegro))), rms


def closing_share(movements: np.ndarray) -> dict[str, float]:
    """Per human joint, the share of recorded movements (n, samples, 20) that end more flexed than they start."""
    share = (movements[:, -1] > movements[:, 0]).mean(axis=0)
    return {name: float(v) for name, v in zip(HUMAN_JOINT_NAMES, share, strict=True)}


def digit_joints(source: str) -> tuple[str, ...]:
    """The human joints of the digit `source` belongs to that close it: the thumb's four, a finger's flexions."""
    digit = source.split("_")[0]
    if digit == "thumb":
        return tuple(n for n in HUMAN_JOINT_NAMES if n.startswith("thumb_"))
    return tuple(f"{digit}_{j}" for j in ("mcp", "pip", "dip"))


def fit_map(
    human: dict, allegro: dict, published: dict[str, JointRule], share: dict[str, float], min_share: float
) -> dict[str, tuple[JointRule, float]]:
    """Rules and RMS errors for all 16 Allegro joints; human/allegro: {grasp: (20,) / (16,)} [rad].

    Each joint keeps the published map's human source (the anatomical correspondence) when that glove
    channel closes in at least `min_share` of the recorded movements (`share`); otherwise it takes the
    best-fitting such channel of the same digit."""
    h = np.array([human[g] for g in GRASPS])
    a = np.array([allegro[g] for g in GRASPS])
    out = {}
    for i, name in enumerate(ALLEGRO_JOINT_NAMES):
        source = published[name].source
        if source is None or share[source] >= min_share:
            out[name] = fit_rule(source, h, a[:, i], published[name].offset)
            continue
        reliable = [n for n in digit_joints(source) if share[n] >= min_share]
        if not reliable:
            raise ValueError(f"{name}: no glove channel of {source}'s digit closes in {min_share:.0%} of movements")
        out[name] = min((fit_rule(n, h, a[:, i], 0.0) for n in reliable), key=lambda rule_rms: rule_rms[1])
    return out


def sequenced_thumb(
    source: str, open_h: float, grasp_h: float, open_a: dict, tuck: dict, opposed: dict, weights=None
) -> dict[str, JointRule]:
    """Rules for the Allegro thumb joints from one human channel [rad]: over its first half-way from open_h
    to grasp_h each joint moves from open_a to tuck, over the second half from tuck to opposed. Each joint
    moves in one of the two stages only; it is held at the stage's end values by a floor and a ceiling.
    `weights` ({human joint: weight}): the rules read that weighted sum of the angles as the channel."""
    mid = 0.5 * (open_h + grasp_h)
    rules = {}
    for name in ALLEGRO_THUMB_JOINTS:
        a0, a1, a2 = open_a.get(name, 0.0), tuck.get(name, 0.0), opposed.get(name, 0.0)
        if a1 != a0 and a2 != a1:
            raise ValueError(f"{name}: a thumb joint moves in one stage only (open {a0}, tuck {a1}, opposed {a2})")
        (x0, y0), (x1, y1) = ((open_h, a0), (mid, a1)) if a2 == a1 else ((mid, a1), (grasp_h, a2))
        gain = (y1 - y0) / (x1 - x0)
        rules[name] = JointRule(source, gain, y0 - gain * x0, floor=min(y0, y1), ceiling=max(y0, y1),
                                weights=dict(weights or {}))  # fmt: skip
    return rules


@dataclasses.dataclass
class SequencedThumb:
    """The sequenced map's thumb: the human channel that drives it and the Allegro's tuck and opposed
    postures [rad] (thumb joints; the open posture is the open grasp's)."""

    source: str = "thumb_cmc_abduction"
    tuck: dict[str, float] = dataclasses.field(default_factory=dict)
    opposed: dict[str, float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class GraspPair:
    """One canonical grasp: the human prototype that finds it in the data, and the Allegro's posture [rad].
    Joints left out are 0; the open grasp's human side is the data's first samples (no prototype)."""

    human_prototype: dict[str, float] = dataclasses.field(default_factory=dict)
    allegro: dict[str, float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class CalibrationConfig:
    """The paired canonical postures (config/map_calibration.yaml)."""

    nearest: int = 10
    # A glove channel drives an Allegro joint only if it closes in at least this share of recorded movements.
    min_closing_share: float = 0.85
    grasps: dict[str, GraspPair] = dataclasses.field(default_factory=dict)
    sequenced_thumb: SequencedThumb = dataclasses.field(default_factory=SequencedThumb)
    # The coupled map's thumb reads its channel as this many synergies of the packaged basis rebuild it.
    coupled_synergies: int = 2

    def validate(self) -> None:
        if sorted(self.grasps) != sorted(GRASPS):
            raise ValueError(f"grasps must be exactly {list(GRASPS)}, got {sorted(self.grasps)}")
        for name, pair in self.grasps.items():
            unknown = sorted(set(pair.human_prototype) - set(HUMAN_JOINT_NAMES)) + sorted(
                set(pair.allegro) - set(ALLEGRO_JOINT_NAMES)
            )
            if unknown:
                raise ValueError(f"grasp {name}: unknown joints {unknown}")
        if not 1 <= self.coupled_synergies <= len(HUMAN_JOINT_NAMES):
            raise ValueError(f"coupled_synergies must be in 1..{len(HUMAN_JOINT_NAMES)}, got {self.coupled_synergies}")
        if self.nearest < 1:
            raise ValueError(f"nearest must be >= 1, got {self.nearest}")
        thumb = self.sequenced_thumb
        if thumb.source not in HUMAN_JOINT_NAMES:
            raise ValueError(f"sequenced_thumb.source: unknown human joint {thumb.source!r}")
        unknown = sorted((set(thumb.tuck) | set(thumb.opposed)) - set(ALLEGRO_THUMB_JOINTS))
        if unknown:
            raise ValueError(f"sequenced_thumb: not thumb joints {unknown}; use {list(ALLEGRO_THUMB_JOINTS)}")

    def prototypes(self) -> dict[str, np.ndarray]:
        return {g: _vector(self.grasps[g].human_prototype, HUMAN_JOINT_NAMES) for g in GRASPS[1:]}

    def allegro_postures(self) -> dict[str, np.ndarray]:
        return {g: _vector(self.grasps[g].allegro, ALLEGRO_JOINT_NAMES) for g in GRASPS}


def _vector(values: dict[str, float], names: tuple[str, ...]) -> np.ndarray:
    return np.array([float(values.get(n, 0.0)) for n in names])
