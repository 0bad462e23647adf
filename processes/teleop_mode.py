"""The run-time mode of the retargeting service: requests (TELEOP_MODE) and what it applied (TELEOP_MODE_APPLIED).

A request changes the fields it sets and leaves the rest at teleop_mode_t's
UNCHANGED values. The service answers every request, and repeats once a
second, with a teleop_mode_t on TELEOP_MODE_APPLIED whose every field is set:
the k, projection, retargeter, map variant and pause it really runs with
(SYNERGY_STATE carries k and the projection only, and only while frames flow).
Both the operator page (processes/arm.py) and `synteleop mode` build their
requests here.
"""

from __future__ import annotations

from synteleop.allegro_map import NAMED_MAPS
from synteleop.retarget_core import RETARGETERS
from synteleop.synergies import PROJECTION_MODES
from synteleop_lcm import teleop_mode_t

# The k an operator switches between: 0 (all DOF) and 1..4 synergies, the experiment's conditions.
K_CHOICES = tuple(range(5))
# Named map variants (a map YAML path is accepted too).
MAP_VARIANTS = tuple(NAMED_MAPS)
PROJECTION_CODES = {"linear": teleop_mode_t.LINEAR, "centred": teleop_mode_t.CENTRED}


def mode_request(
    *,
    k: int | None = None,
    projection: str | None = None,
    retargeter: str | None = None,
    map_variant: str | None = None,
    pause: bool | None = None,
    basis_size: int | None = None,
    utime: int = 0,
) -> teleop_mode_t:
    """A TELEOP_MODE request changing only the given fields; ValueError for a bad one.

    k must be in K_CHOICES and at most basis_size (the synergies of the basis, when known).
    """
    if k is not None:
        if k not in K_CHOICES:
            raise ValueError(f"k must be one of {K_CHOICES[0]}..{K_CHOICES[-1]}, got {k}")
        if basis_size is not None and k > basis_size:
            raise ValueError(f"k = {k} is above the basis' {basis_size} synergies")
    if projection is not None and projection not in PROJECTION_CODES:
        raise ValueError(f"projection must be one of {PROJECTION_MODES}, got {projection!r}")
    if retargeter is not None and retargeter not in RETARGETERS:
        raise ValueError(f"retargeter must be one of {RETARGETERS}, got {retargeter!r}")
    if map_variant is not None and not map_variant.strip():
        raise ValueError("the map variant is empty")
    msg = teleop_mode_t()
    msg.utime = int(utime)
    msg.k = teleop_mode_t.UNCHANGED if k is None else int(k)
    msg.projection = teleop_mode_t.UNCHANGED if projection is None else PROJECTION_CODES[projection]
    msg.retargeter = retargeter or ""
    msg.map_variant = map_variant or ""
    msg.pause = teleop_mode_t.UNCHANGED if pause is None else int(bool(pause))
    return msg


def is_empty(msg: teleop_mode_t) -> bool:
    """True when the request changes nothing."""
    unchanged = teleop_mode_t.UNCHANGED
    return (msg.k, msg.projection, msg.pause) == (unchanged,) * 3 and not msg.retargeter and not msg.map_variant


def applied_message(core, utime: int) -> teleop_mode_t:
    """TELEOP_MODE_APPLIED: every field as the RetargetCore `core` runs now."""
    msg = teleop_mode_t()
    msg.utime = int(utime)
    msg.k = int(core.projector.k)
    msg.projection = PROJECTION_CODES[core.projector.mode]
    msg.retargeter = core.config.retargeter
    msg.map_variant = core.map_variant
    msg.pause = int(bool(core.paused))
    return msg


def projection_name(code: int) -> str:
    """The name ("linear", "centred") of a teleop_mode_t or synergy_state_t projection code; "?" if unknown."""
    return next((name for name, c in PROJECTION_CODES.items() if c == code), "?")


def describe(msg: teleop_mode_t, k: int | None = None, projection: int | None = None) -> str:
    """One line of an applied mode, e.g. "vector k=2 linear, map published, running" (k, projection: shown
    instead of the message's)."""
    k = msg.k if k is None else k
    projection = msg.projection if projection is None else projection
    state = "PAUSED" if msg.pause == 1 else "running"
    return f"{msg.retargeter} k={k} {projection_name(projection)}, map {msg.map_variant}, {state}"


def differences(request: teleop_mode_t, applied: teleop_mode_t) -> list[str]:
    """The requested fields the applied mode does not show, e.g. ["k: asked 3, applied 1"]."""
    out = []
    unchanged = teleop_mode_t.UNCHANGED
    pairs = (("k", request.k, applied.k, unchanged), ("projection", request.projection, applied.projection, unchanged),
             ("retargeter", request.retargeter, applied.retargeter, ""),
             ("map", request.map_variant, applied.map_variant, ""), ("pause", request.pause, applied.pause, unchanged))  # fmt: skip
    for name, asked, got, none in pairs:
        if asked != none and asked != got:
            out.append(f"{name}: asked {asked}, applied {got}")
    return out
