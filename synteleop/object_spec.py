"""Object specs of `synteleop experiment --object SPEC`, parsed without Drake.

Grammar (lengths m, masses kg, friction dimensionless, every value finite and > 0):

    sphere_mu0.2 | sphere_mu0.8 | cube_mu0.2 | cube_mu0.8 | mustard   the five presets (sim/objects.py)
    ycb:NAME[,mu=M]                   a model drake_models/ycb/NAME.sdf (its mass and inertia;
                                      its own friction unless mu is given)
    sphere:r=R,mu=M,mass=KG           radius R
    box:x=X,y=Y,z=Z,mu=M,mass=KG      edge lengths along the body (and, resting, world) x, y, z
    cylinder:r=R,h=H,mu=M,mass=KG     radius R, length H along the body z (standing on an end)

Keys may come in any order; every key of a primitive is required. `parse_object_spec` returns an
`ObjectSpec` or raises `ObjectSpecError` with a one-line message naming the bad field.
"""

import dataclasses
import math
import zlib
from collections.abc import Iterable
from pathlib import Path

# The published protocol's objects: key -> (sim/objects.py object_preset name, mu; < 0 = the model's).
PRESETS: dict[str, tuple[str, float]] = {
    "sphere_mu0.2": ("sphere", 0.2),
    "sphere_mu0.8": ("sphere", 0.8),
    "cube_mu0.2": ("cube", 0.2),
    "cube_mu0.8": ("cube", 0.8),
    "mustard": ("mustard", -1.0),
}
# Keys of each kind, in canonical order; ycb's NAME is positional, its mu optional.
KEYS: dict[str, tuple[str, ...]] = {
    "sphere": ("r", "mu", "mass"),
    "box": ("x", "y", "z", "mu", "mass"),
    "cylinder": ("r", "h", "mu", "mass"),
    "ycb": ("mu",),
}
KINDS = ("ycb", "sphere", "box", "cylinder")


class ObjectSpecError(ValueError):
    """A spec that does not parse; the message is one line naming the bad field."""


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One parsed object spec.

    kind: "preset", "ycb", "sphere", "box" or "cylinder". `values` holds the given keys
    (sphere r, box x/y/z, cylinder r/h [m]; mu [-]; mass [kg]).
    """

    text: str
    kind: str
    name: str = ""  # preset key or ycb model name
    values: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def mu(self) -> float:
        """Coulomb friction [-]; -1 keeps a model's own (presets: as the preset says)."""
        if self.kind == "preset":
            return PRESETS[self.name][1]
        return self.values.get("mu", -1.0)

    def canonical(self) -> str:
        """The spec with its keys in KEYS order and floats as Python's repr."""
        if self.kind == "preset":
            return self.name
        head = [f"{self.kind}:{self.name}"] if self.kind == "ycb" else []
        fields = [f"{k}={self.values[k]!r}" for k in KEYS[self.kind] if k in self.values]
        if self.kind == "ycb":
            return ",".join(head + fields)
        return f"{self.kind}:" + ",".join(fields)

    @property
    def seed_index(self) -> int:
        """Stream index of the trial RNG: 0..4 for the presets (their order in PRESETS), else
        5 + zlib.crc32 of `canonical()` (UTF-8), so it never collides with a preset and the same
        object written with other key order or float spelling gets the same draws."""
        if self.kind == "preset":
            return list(PRESETS).index(self.name)
        return len(PRESETS) + zlib.crc32(self.canonical().encode())


def ycb_names(models_dir: str | Path) -> list[str]:
    """Model names (SDF stems) in `models_dir`/ycb, sorted."""
    return sorted(p.stem for p in (Path(models_dir) / "ycb").glob("*.sdf"))


def parse_object_spec(text: str, ycb_available: Iterable[str] | None = None) -> ObjectSpec:
    """Parse one spec (see the module docstring). `ycb_available`: the ycb model names to accept
    (None: any name; the scene build checks it)."""
    if text in PRESETS:
        return ObjectSpec(text, "preset", text)
    kind, sep, rest = text.partition(":")
    kind = kind.strip()
    if not sep or kind not in KINDS:
        raise ObjectSpecError(
            f"object {text!r}: unknown kind {kind!r}; give one of {list(PRESETS)} or KIND:KEY=VALUE,... "
            f"with KIND in {list(KINDS)}"
        )
    parts = [p.strip() for p in rest.split(",")]
    name = ""
    if kind == "ycb":
        name, parts = parts[0], parts[1:]
        _check_ycb_name(text, name, ycb_available)
    values = _parse_values(text, kind, parts)
    return ObjectSpec(text, kind, name, values)


def _check_ycb_name(text: str, name: str, available: Iterable[str] | None) -> None:
    if not name or "=" in name:
        raise ObjectSpecError(f"object {text!r}: ycb needs a model name first (ycb:NAME[,mu=M])")
    if available is not None and name not in set(available):
        raise ObjectSpecError(f"object {text!r}: unknown ycb model {name!r}; available: {', '.join(sorted(available))}")


def _parse_values(text: str, kind: str, parts: list[str]) -> dict[str, float]:
    """KEY=VALUE fields -> {key: value}; every value a finite number > 0, primitives need every key."""
    allowed = KEYS[kind]
    values: dict[str, float] = {}
    for part in parts:
        key, eq, raw = (s.strip() for s in part.partition("="))
        if not eq or not key:
            raise ObjectSpecError(
                f"object {text!r}: field {part!r} is not KEY=VALUE ({kind} takes {', '.join(allowed)})"
            )
        if key not in allowed:
            raise ObjectSpecError(f"object {text!r}: unknown key {key!r} for {kind} (it takes {', '.join(allowed)})")
        if key in values:
            raise ObjectSpecError(f"object {text!r}: key {key!r} given twice")
        values[key] = _positive(text, key, raw)
    missing = [k for k in allowed if k not in values] if kind != "ycb" else []
    if missing:
        raise ObjectSpecError(
            f"object {text!r}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"({kind} needs {', '.join(allowed)}; SI units: m, kg)"
        )
    return values


def _positive(text: str, key: str, raw: str) -> float:
    try:
        value = float(raw)
    except ValueError:
        raise ObjectSpecError(f"object {text!r}: {key}={raw!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise ObjectSpecError(f"object {text!r}: {key}={raw} must be a finite number > 0")
    return value
