"""Named sets of object specs (`synteleop experiment --object-set NAME`): the README's untuned objects.

A set is its hand-chosen `specs` followed by `draw.count` primitives drawn with
`numpy.random.default_rng(draw.seed)` (and, with `draw.ycb_models`, one YCB model and its mu
drawn first). The sets live in config/object_sets.yaml; `python -m synteleop.object_sets`
prints every set's specs. Each drawn primitive takes, in this order: its shape (uniform among
`draw.shapes`; no draw for a single shape), mu, mass, then its sizes (SI units):

    mu ~ U(0.3, 0.8) and mass ~ U(0.05, 0.2) kg, both rounded to 0.01
    sphere r ~ U(draw.sphere_r)
    box x, y, z ~ U(0.035, 0.09) m
    cylinder r ~ U(0.02, 0.045) m, h ~ U(0.04, 0.13) m     (sizes written to 1 mm)
"""

# No `from __future__ import annotations`: yaml_load_typed reads the field types at run time.
import dataclasses
from pathlib import Path

import numpy as np

from synteleop.config import ConfigError, load_config, packaged
from synteleop.object_spec import parse_object_spec

OBJECT_SETS_FILE = "object_sets.yaml"
MU_RANGE = (0.3, 0.8)
MASS_RANGE_KG = (0.05, 0.2)
BOX_SIDE_RANGE_M = (0.035, 0.09)
CYLINDER_R_RANGE_M = (0.02, 0.045)
CYLINDER_H_RANGE_M = (0.04, 0.13)
SHAPES = ("sphere", "box", "cylinder")


@dataclasses.dataclass
class ObjectDraw:
    """How a set's random primitives are drawn (see the module docstring); count 0 draws none."""

    seed: int = 0
    count: int = 0
    shapes: list[str] = dataclasses.field(default_factory=lambda: list(SHAPES))
    sphere_r: list[float] = dataclasses.field(default_factory=lambda: [0.025, 0.05])  # [m]
    # When not empty, one of these YCB models (uniform) and its mu are drawn before the primitives.
    ycb_models: list[str] = dataclasses.field(default_factory=list)

    def validate(self) -> None:
        if self.count < 0:
            raise ValueError(f"draw.count must be >= 0, got {self.count}")
        unknown = [s for s in self.shapes if s not in SHAPES]
        if not self.shapes or unknown:
            raise ValueError(f"draw.shapes must be a non-empty list from {list(SHAPES)}, got {self.shapes}")
        if len(self.sphere_r) != 2 or not 0 < self.sphere_r[0] < self.sphere_r[1]:
            raise ValueError(f"draw.sphere_r must be [low, high] with 0 < low < high [m], got {self.sphere_r}")


@dataclasses.dataclass
class ObjectSet:
    """One named set: where it comes from, its hand-chosen specs, then its drawn ones."""

    about: str = ""
    specs: list[str] = dataclasses.field(default_factory=list)
    draw: ObjectDraw = dataclasses.field(default_factory=ObjectDraw)

    def validate(self) -> None:
        self.draw.validate()
        if not self.specs and not self.draw.count:
            raise ValueError("a set needs specs or draw.count > 0")
        for text in self.specs:
            parse_object_spec(text)


@dataclasses.dataclass
class ObjectSets:
    sets: dict[str, ObjectSet] = dataclasses.field(default_factory=dict)

    def validate(self) -> None:
        for name, one in self.sets.items():
            try:
                one.validate()
            except ValueError as exc:
                raise ValueError(f"set {name!r}: {exc}") from None


def load_object_sets(path: str | Path | None = None) -> dict[str, ObjectSet]:
    """The sets of `path` (default: the packaged config/object_sets.yaml), by name."""
    return load_config(ObjectSets, path or packaged(OBJECT_SETS_FILE)).sets


def drawn_specs(draw: ObjectDraw) -> list[str]:
    """The specs `draw` describes, in draw order (see the module docstring)."""
    rng = np.random.default_rng(draw.seed)
    specs = []
    if draw.ycb_models:
        name = draw.ycb_models[int(rng.integers(len(draw.ycb_models)))]
        specs.append(f"ycb:{name},mu={_rounded(rng, MU_RANGE)}")
    for _ in range(draw.count):
        shape = draw.shapes[int(rng.integers(len(draw.shapes)))]
        mu, mass = _rounded(rng, MU_RANGE), _rounded(rng, MASS_RANGE_KG)
        sizes = _sizes(rng, shape, draw.sphere_r)
        specs.append(f"{shape}:" + ",".join(f"{k}={v:.3f}" for k, v in sizes) + f",mu={mu},mass={mass}")
    return specs


def set_specs(name: str, sets: dict[str, ObjectSet] | None = None) -> list[str]:
    """Set `name`'s specs: its hand-chosen ones, then its drawn ones; ConfigError names the known sets."""
    sets = load_object_sets() if sets is None else sets
    if name not in sets:
        raise ConfigError(f"unknown object set {name!r}; known: {', '.join(sets)} ({OBJECT_SETS_FILE})")
    one = sets[name]
    return list(one.specs) + drawn_specs(one.draw)


def _rounded(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return round(float(rng.uniform(*bounds)), 2)


def _sizes(rng: np.random.Generator, shape: str, sphere_r: list[float]) -> list[tuple[str, float]]:
    if shape == "sphere":
        return [("r", rng.uniform(*sphere_r))]
    if shape == "box":
        return [(k, rng.uniform(*BOX_SIDE_RANGE_M)) for k in "xyz"]
    return [("r", rng.uniform(*CYLINDER_R_RANGE_M)), ("h", rng.uniform(*CYLINDER_H_RANGE_M))]


def main() -> None:
    """Print every set: its name, where it comes from, and its specs as --object arguments."""
    for name, one in load_object_sets().items():
        print(f"# {name}: {' '.join(one.about.split())}")
        print(" ".join(f"--object {s}" for s in set_specs(name, {name: one})))


if __name__ == "__main__":
    main()
