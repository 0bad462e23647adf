"""`synteleop calibrate-map`: fit the calibrated human-to-Allegro map and plot it.

    synteleop calibrate-map [--pairs config/map_calibration.yaml] [--out synteleop/config/allegro_map_calibrated.yaml]
                            [--out-sequenced synteleop/config/allegro_map_sequenced.yaml]
                            [--out-coupled synteleop/config/allegro_map_coupled.yaml] [--plot docs/map_calibration.png]

Reads the paired canonical postures (synteleop.map_calibration), finds the
human side in the West & Hogan reach-and-grasp data (X_R2G_bySubject.mat in
the shared folder), fits each Allegro joint's rule and writes the map YAML
(with the fit data and this command in its header) and a plot of each Allegro
joint's human source range (all recorded samples) against its Allegro range.
It also writes the sequenced map (`--map sequenced`): the calibrated fingers and
the two-stage thumb of synteleop.map_calibration.sequenced_thumb, between the
source channel's median first and median final recorded values; and that map
refitted for k = 1..4 synergies (allegro_map_sequenced_k1.yaml ..., beside it),
where the thumb's stages lie between the same medians of the recorded movements
projected onto k synergies of the packaged basis: through k synergies the thumb
channel arrives compressed (at k = 2 its median final value is 0.157 rad, below
the all-DOF map's tuck-to-opposition breakpoint), so the all-DOF stages would
never turn the thumb in. And the coupled map (`--map coupled`, with its refits
allegro_map_coupled_k1.yaml ...): the sequenced map whose thumb reads its
channel as `coupled_synergies` synergies of the packaged basis rebuild it from
all 20 angles (JointRule.weights).
"""

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

PAIRS_FILE = "map_calibration.yaml"
MAP_FILE = "allegro_map_calibrated.yaml"
SEQUENCED_FILE = "allegro_map_sequenced.yaml"
COUPLED_FILE = "allegro_map_coupled.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pairs", help=f"paired canonical postures (default: the packaged {PAIRS_FILE})")
    parser.add_argument("--out", help=f"map YAML to write (default: the packaged {MAP_FILE})")
    parser.add_argument("--out-sequenced", help=f"sequenced map YAML to write (default: the packaged {SEQUENCED_FILE})")
    parser.add_argument("--out-coupled", help=f"coupled map YAML to write (default: the packaged {COUPLED_FILE})")
    parser.add_argument("--plot", default="docs/map_calibration.png", help="plot to write ('' for none)")


def run(args: argparse.Namespace) -> int:
    from synteleop import shared
    from synteleop.allegro_map import SYNERGY_COUNTS, load_map_rules, per_synergy_file
    from synteleop.config import load_config, packaged
    from synteleop.human_grasps import load_movements, rezero
    from synteleop.joints import HUMAN_JOINT_NAMES, JOINT_INDEX
    from synteleop.map_calibration import CalibrationConfig, canonical_human, closing_share, fit_map
    from synteleop.synergies import default_basis

    config = load_config(CalibrationConfig, args.pairs or packaged(PAIRS_FILE))
    path = shared.west_hogan_file("X_R2G_bySubject.mat")
    if path is None:
        print("synteleop calibrate-map: needs X_R2G_bySubject.mat in the shared folder", file=sys.stderr)
        return 2
    movements = load_movements(str(path))
    moves = np.stack([rezero(m) for m in movements.reshape(-1, *movements.shape[2:])])
    human = canonical_human(moves, config.prototypes(), config.nearest)
    allegro = config.allegro_postures()
    published = load_map_rules()
    share = closing_share(moves)
    fitted = fit_map(human, allegro, published, share, config.min_closing_share)
    out = Path(args.out) if args.out else packaged(MAP_FILE)
    kept = _kept_rules(out, fitted)
    unchanged = kept is not None and all(kept[n].ceiling == r.ceiling for n, (r, _) in fitted.items())
    if kept is not None:  # the file's gains and offsets, which other CPUs refit differently in the last bits
        fitted = {n: (dataclasses.replace(kept[n], ceiling=r.ceiling), rms) for n, (r, rms) in fitted.items()}
    if unchanged:
        print(f"kept {out}: the refit agrees with it within {SAME_RAD:g} (other CPUs differ in the last bits)")
    else:
        out.write_text(_yaml(fitted, human, allegro, config.nearest))
        print(f"wrote {out}" + (" (its gains and offsets kept, within the refit's last bits)" if kept else ""))
    for name, (rule, rms) in fitted.items():
        print(
            f"  {name:9s} <- {str(rule.source):20s} gain {rule.gain:7.3f} offset {rule.offset:7.3f} rms {rms:.3f} rad"
        )
    sequenced = Path(args.out_sequenced) if args.out_sequenced else packaged(MAP_FILE).with_name(SEQUENCED_FILE)
    coupled = Path(args.out_coupled) if args.out_coupled else packaged(MAP_FILE).with_name(COUPLED_FILE)
    basis = default_basis()
    V = basis.V[:, : config.coupled_synergies]
    row = V[JOINT_INDEX[config.sequenced_thumb.source]] @ V.T  # the channel's row of V V^T
    weights = dict(zip(HUMAN_JOINT_NAMES, row.tolist(), strict=True))
    for path, family in (
        (sequenced, _Family("sequenced", None, 0)),
        (coupled, _Family("coupled", weights, config.coupled_synergies)),
    ):
        for k in (0, *SYNERGY_COUNTS):
            out_k = Path(per_synergy_file(path, k)) if k else path
            projected = basis.projector(k, "linear").reconstruct(moves) if k else moves
            out_k.write_text(_sequenced_yaml(fitted, config, projected, allegro["open"], family, k, basis.basis_id))
            print(f"wrote {out_k}")
    if args.plot:
        _plot(Path(args.plot), fitted, moves, human, allegro)
        print(f"wrote {args.plot}")
    return 0


SAME_RAD = 1e-12


def _kept_rules(path: Path, fitted: dict) -> dict | None:
    """The map at path, read once, if it has the fitted rules' sources and, within SAME_RAD, their gains and
    offsets; else None (it is then rewritten)."""
    from synteleop.allegro_map import load_map_rules

    if not path.exists():
        return None
    old = load_map_rules(path)
    same = all(
        old[name].source == rule.source
        and abs(old[name].gain - rule.gain) <= SAME_RAD
        and abs(old[name].offset - rule.offset) <= SAME_RAD
        for name, (rule, _) in fitted.items()
    )
    return old if same else None


def _yaml(fitted: dict, human: dict, allegro: dict, nearest: int) -> str:
    from synteleop.joints import HUMAN_JOINT_NAMES
    from synteleop.map_calibration import GRASPS

    lines = [
        "# The calibrated human-to-Allegro map (`--map calibrated`). GENERATED by `synteleop calibrate-map`",
        "# from config/map_calibration.yaml and the West & Hogan reach-and-grasp data (DOI 10.5281/zenodo.14532969);",
        "# do not edit by hand. Same format as allegro_map.yaml. Each rule is the least-squares line over the five",
        "# canonical grasps below, from the published map's human joint, or, where that glove channel closes in",
        "# fewer than min_closing_share of the recorded movements, the best-fitting reliable joint of the same digit;",
        "# its ceiling is the most closed of the five Allegro values (the line is not carried past its fit data).",
        f"# Human side (the {nearest} recorded final postures nearest each prototype, median) [rad]:",
    ]
    for g in GRASPS:
        values = ", ".join(f"{n} {v:.3f}" for n, v in zip(HUMAN_JOINT_NAMES, human[g], strict=True))
        lines.append(f"#   {g}: {values}")
    lines.append("# Allegro side [rad] (joint_0..15):")
    for g in GRASPS:
        lines.append(f"#   {g}: " + " ".join(f"{v:.2f}" for v in allegro[g]))
    lines.append("joints:")
    lines += [_rule_line(name, rule, rms) for name, (rule, rms) in fitted.items()]
    return "\n".join(lines) + "\n"


def _rule_line(name: str, rule, rms: float | None = None) -> str:
    """One rule of a map YAML; floor, ceiling and weights when set, the fit's RMS error [rad] as a comment."""
    source = "null" if rule.source is None else rule.source
    bounds = "".join(f", {k}: {getattr(rule, k)!r}" for k in ("floor", "ceiling") if np.isfinite(getattr(rule, k)))
    weights = ", ".join(f"{j}: {w!r}" for j, w in rule.weights.items())
    bounds += f", weights: {{{weights}}}" if rule.weights else ""
    comment = "" if rms is None else f"  # rms {rms:.3f}"
    return f"  {name}: {{source: {source}, gain: {rule.gain!r}, offset: {rule.offset!r}{bounds}}}{comment}"


class _Family(NamedTuple):
    """A sequenced map's name, the weights its thumb reads its channel with (None: the channel itself) and
    how many synergies those weights rebuild it from (0: none)."""

    name: str
    weights: dict | None
    synergies: int


def _sequenced_yaml(fitted: dict, config, moves: np.ndarray, allegro_open: np.ndarray, family: _Family, k=0,
                    basis_id="") -> str:  # fmt: skip
    """A sequenced map: the calibrated finger rules, the thumb of map_calibration.sequenced_thumb between the
    medians of the thumb's input (its channel, or the family's weighted sum) in `moves` (for k > 0: the
    recorded movements as k synergies of basis_id pass them)."""
    from synteleop.joints import HUMAN_JOINT_NAMES, JOINT_INDEX
    from synteleop.map_calibration import sequenced_thumb
    from synteleop.robot import ALLEGRO_JOINT_NAMES, ALLEGRO_THUMB_JOINTS

    thumb = config.sequenced_thumb
    if family.weights:
        column = moves @ np.array([family.weights.get(j, 0.0) for j in HUMAN_JOINT_NAMES])
    else:
        column = moves[:, :, JOINT_INDEX[thumb.source]]
    open_h, grasp_h = float(np.median(column[:, 0])), float(np.median(column[:, -1]))
    open_a = dict(zip(ALLEGRO_JOINT_NAMES, allegro_open.tolist(), strict=True))
    rules = sequenced_thumb(thumb.source, open_h, grasp_h, open_a, thumb.tuck, thumb.opposed, family.weights)
    recorded = "recorded" if not k else f"{k}-synergy"
    channel = thumb.source if not family.weights else f"{thumb.source} as {family.synergies} synergies rebuild it"
    lines = [
        f"# The {family.name} human-to-Allegro map (`--map {family.name}`). GENERATED by `synteleop calibrate-map` from",
        "# config/map_calibration.yaml and the West & Hogan reach-and-grasp data (DOI 10.5281/zenodo.14532969);",
        "# do not edit by hand. joint_0..11: the calibrated map's rules. The thumb (joint_12..15), from the human",
        f"# {channel}: from its median first {recorded} value ({open_h:.3f} rad) half-way to its median final",
        f"# value ({grasp_h:.3f} rad) the Allegro thumb tucks, over the second half it turns into opposition;",
        "# each joint holds its stage's end value (floor, ceiling). Tuck and opposed postures [rad]:",
        "#   tuck: " + " ".join(f"{n} {thumb.tuck.get(n, 0.0):.3f}" for n in ALLEGRO_THUMB_JOINTS),
        "#   opposed: " + " ".join(f"{n} {thumb.opposed.get(n, 0.0):.3f}" for n in ALLEGRO_THUMB_JOINTS),
        *(
            [
                f"# The thumb's weights: the {thumb.source} row of V V^T, V the first {family.synergies} synergies of",
                f"# the packaged basis {basis_id} (linear projection).",
            ]
            if family.weights
            else []
        ),
        *(
            [
                f"# {k}-synergy values: the recorded movements projected onto {k} synergies of the packaged basis",
                f"# {basis_id} (linear projection); the retargeting core uses this file in place of the {family.name}",
                f"# map at k = {k} with that basis and projection.",
            ]
            if k
            else []
        ),
        "joints:",
    ]
    for name, (rule, rms) in fitted.items():
        lines.append(_rule_line(name, rules[name]) if name in rules else _rule_line(name, rule, rms))
    return "\n".join(lines) + "\n"


def _plot(path: Path, fitted: dict, moves: np.ndarray, human: dict, allegro: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from synteleop.allegro_map import ALLEGRO_JOINT_ROLES, allegro_limits_from_model
    from synteleop.joints import JOINT_INDEX
    from synteleop.map_calibration import GRASPS

    limits = allegro_limits_from_model()
    fig, axes = plt.subplots(4, 4, figsize=(13, 11))
    samples = moves.reshape(-1, moves.shape[-1])
    for i, (ax, (name, (rule, _))) in enumerate(zip(axes.flat, fitted.items(), strict=True)):
        ax.axhspan(limits.lower[i], limits.upper[i], color="0.9", label="Allegro range")
        if rule.source is not None:
            x = samples[:, JOINT_INDEX[rule.source]]
            lo, hi = np.percentile(x, [0.5, 99.5])
            grid = np.linspace(lo, hi, 50)
            line = np.clip(rule.gain * grid + rule.offset, rule.floor, rule.ceiling)  # JointRule's value
            ax.plot(grid, np.clip(line, limits.lower[i], limits.upper[i]), "C0")
            ax.axvspan(x.min(), x.max(), color="C1", alpha=0.12, label="human range (glove, all samples)")
            ax.set_xlabel(f"human {rule.source} [rad]", fontsize=8)
            for g, marker in zip(GRASPS, "osP^v", strict=True):
                ax.plot(human[g][JOINT_INDEX[rule.source]], allegro[g][i], marker, color="k", ms=5, label=g)
        ax.set_title(f"{name} ({ALLEGRO_JOINT_ROLES[name]})", fontsize=9)
        ax.set_ylabel("Allegro [rad]", fontsize=8)
    axes.flat[1].legend(fontsize=6)
    fig.suptitle("calibrated map: human source range vs Allegro range per joint")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
