"""`synteleop synergies`: fit a synergy basis to joint-angle data, inspect conventions.

    synteleop synergies fit PATH [--variable NAME] [--columns ...] [--convert west-hogan]
                            [--center-per-subject] [--no-center] [--name N] [--out basis.json]
                            [--plot vaf.png] [--json]
    synteleop synergies convention [PATH]
    synteleop synergies fit-logs LOG... [--results results.json] [--hold-out OBJ[,OBJ]]
                                 [--conditions all] [--origin open|mean|zero] [--name N] [--out FILE]

`fit-logs` fits task synergies in the Allegro's joint space
(synteleop/task_synergies.py) from `synteleop experiment` trial logs: each
lifted trial's grasp posture is its last ALLEGRO_COMMAND at or before the
rise start of the experiment trajectory (rise_start, 7.3 s: the hand has
closed and held for 3 s, the arm has not moved yet, so the posture is the
one that went on to lift). Success comes from the results.json beside the
logs (in the logs' folder or its parent, or --results); trials that did not
lift, raised, are of a held-out object or of another condition (default:
all DOF only, whose postures are not confined to the human synergies) are
left out, and the counts per object are printed. The basis file (same
format as the other bases) records the logs, the command, the date and n.

`fit` prints the VAF per synergy (with --json one JSON object with keys vaf,
cumulative_vaf, num_samples, num_joints), and writes the basis and a
VAF/loadings plot when asked. The project's default basis
(synteleop/data/default_synergies.json) is regenerated bit for bit by the
command stored in its provenance (DEFAULT_BASIS_ARGS below).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from synteleop import joints, shared
from synteleop.arrays_io import load_table, stack_subjects
from synteleop.data import data_path
from synteleop.synergies import DEFAULT_BASIS_FILE, SynergyBasis, fit_synergies
from synteleop.task_synergies import ORIGINS, fit_task_synergies, posture_at, select_trials

DEFAULT_BASIS_PATH = data_path(DEFAULT_BASIS_FILE)
DEFAULT_BASIS_SOURCE = "X_R2G_bySubject.mat"
# The arguments after `synteleop synergies fit <shared>/data/synergies/west_hogan_2024/X_R2G_bySubject.mat`.
DEFAULT_BASIS_ARGS = ["--convert", "west-hogan", "--center-per-subject", "--name", "west_hogan_r2g"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    fit = sub.add_parser("fit", help="fit synergies by SVD and print the VAF")
    fit.add_argument("path", help=".mat, .npz, .npy or .csv with an (n, d) or (n, d, subjects) array")
    fit.add_argument("--variable", help="variable name inside a .mat/.npz file")
    fit.add_argument("--columns", help="comma-separated column indices to keep (after --convert)")
    fit.add_argument(
        "--convert",
        choices=["west-hogan"],
        help="west-hogan: keep the 20 finger/thumb columns of the West & Hogan data "
        "and convert them to our angle order and signs",
    )
    fit.add_argument("--no-center", action="store_true", help="SVD of the raw data (through the origin)")
    fit.add_argument(
        "--center-per-subject",
        action="store_true",
        help="with a subject axis: remove each subject's mean before pooling (the pooled mean is stored)",
    )
    fit.add_argument("--subject", type=int, help="use only this subject (index on the third axis)")
    fit.add_argument("--name", default=None, help="name recorded in the basis provenance")
    fit.add_argument("--out", help="write the basis (JSON)")
    fit.add_argument("--plot", help="write a VAF and loadings plot (PNG)")
    fit.add_argument("--json", action="store_true", help="print one JSON object")
    logs = sub.add_parser("fit-logs", help="fit Allegro task synergies from the successful trials of experiment logs")
    logs.add_argument("logs", nargs="+", metavar="LOG", help="trial logs (.lcmlog) written by synteleop experiment")
    logs.add_argument("--results", help="the experiment's results.json (default: beside the logs)")
    logs.add_argument("--hold-out", default="", metavar="OBJ[,OBJ]", help="objects left out of the fit")
    logs.add_argument("--conditions", default="all", help="comma-separated trial conditions to fit (default: all)")
    logs.add_argument(
        "--origin", default="open", choices=ORIGINS,
        help="point the subspace passes through: open (the open-hand command, default), mean (the mean grasp) "
             "or zero (see synteleop/task_synergies.py)",
    )  # fmt: skip
    logs.add_argument("--name", default="allegro_task_synergies", help="name recorded in the basis provenance")
    logs.add_argument("--out", help="write the basis (JSON)")
    conv = sub.add_parser("convention", help="print the correlations behind the West & Hogan sign conversion")
    conv.add_argument("path", nargs="?", help="X_R2G_bySubject.mat (default: from the shared folder)")


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "fit":
            return _fit(args)
        if args.action == "fit-logs":
            return _fit_logs(args)
        return _convention(args)
    except (FileNotFoundError, ValueError) as exc:
        print(f"synteleop synergies: error: {exc}", file=sys.stderr)
        return 2


def fit_from_args(args: argparse.Namespace) -> SynergyBasis:
    """The basis `synteleop synergies fit` builds for these arguments."""
    path = Path(args.path)
    raw = load_table(path, args.variable)
    if raw.ndim == 3 and args.subject is not None:
        raw = raw[:, :, args.subject]
    names: tuple[str, ...] | None = None
    if args.convert == "west-hogan":
        raw = (
            np.moveaxis(joints.west_hogan_to_ours(np.moveaxis(raw, 1, -1)), -1, 1)
            if raw.ndim == 3
            else joints.west_hogan_to_ours(raw)
        )
        names = joints.HUMAN_JOINT_NAMES
    if args.columns:
        cols = [int(c) for c in args.columns.split(",")]
        raw = raw[:, cols, ...] if raw.ndim == 3 else raw[:, cols]
        names = tuple(names[c] for c in cols) if names else tuple(f"q{c}" for c in cols)
    grand_mean = stack_subjects(raw).mean(axis=0)
    X = stack_subjects(raw, center_each=args.center_per_subject)
    provenance = {
        "name": args.name or path.stem,
        "source_file": path.name,
        "source_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "command": "synteleop synergies fit " + " ".join(_arg_words(args)),
    }
    if path.name.startswith(("X_R2G", "X_Manipulation")):
        provenance["citation"] = (
            "West & Hogan, Kinematic Hand Synergies Differ Between Reach-and-Grasp and "
            f"Functional Object Manipulation; data DOI {shared.WEST_HOGAN_DOI}"
        )
    basis = fit_synergies(X, names, center=not args.no_center and not args.center_per_subject, provenance=provenance)
    if args.center_per_subject:
        basis = SynergyBasis(
            basis.joint_names, grand_mean, basis.V, basis.vaf, True, basis.num_samples, basis.provenance
        )
    return basis


def _arg_words(args: argparse.Namespace) -> list[str]:
    words = [Path(args.path).name]
    for flag in ("variable", "columns", "convert", "subject", "name"):
        value = getattr(args, flag)
        if value is not None:
            words += [f"--{flag.replace('_', '-')}", str(value)]
    for flag in ("no_center", "center_per_subject"):
        if getattr(args, flag):
            words.append(f"--{flag.replace('_', '-')}")
    return words


def _fit(args: argparse.Namespace) -> int:
    basis = fit_from_args(args)
    if args.out:
        basis.save(args.out)
    if args.plot:
        plot_basis(basis, args.plot)
    if args.json:
        print(json.dumps({
            "vaf": basis.vaf.tolist(),
            "cumulative_vaf": basis.cumulative_vaf.tolist(),
            "num_samples": basis.num_samples,
            "num_joints": basis.num_joints,
        }))  # fmt: skip
    else:
        print(f"{basis.num_samples} samples x {basis.num_joints} joints, centred={basis.centered}")
        for i, (v, c) in enumerate(zip(basis.vaf, basis.cumulative_vaf, strict=True), start=1):
            print(f"  synergy {i:2d}: VAF {v:6.3f}  cumulative {c:6.3f}")
        if args.out:
            print(f"wrote {args.out}")
        if args.plot:
            print(f"wrote {args.plot}")
    return 0


def _convention(args: argparse.Namespace) -> int:
    path = Path(args.path) if args.path else shared.west_hogan_file(DEFAULT_BASIS_SOURCE)
    if path is None:
        raise FileNotFoundError(f"{DEFAULT_BASIS_SOURCE} not found in {shared.shared_dir()}")
    x = load_table(path)
    flex_cols = [4, 5, 8, 9, 12, 13, 16, 17]  # MCP and PIP of the four fingers
    probe = [0, 1, 2, 3, 7, 11, 15, 19]
    print("correlation of each raw column with the mean raw finger MCP/PIP angle, per subject")
    print("(raw flexion is negative, so a negative correlation means: rises as the hand closes)")
    print("column    " + " ".join(f"s{s:<5d}" for s in range(x.shape[2])))
    for j in probe:
        row = [np.corrcoef(x[:, j, s], x[:, flex_cols, s].mean(axis=1))[0, 1] for s in range(x.shape[2])]
        print(f"{joints.WEST_HOGAN_COLUMN_NAMES[j]:<9s} " + " ".join(f"{c:+.2f} " for c in row))
    return 0


def plot_basis(basis: SynergyBasis, path: str | Path, k: int = 4) -> None:
    """VAF bars with the cumulative curve, and the loadings of the first k synergies."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = min(k, basis.V.shape[1])
    fig, axes = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1, 1.6]})
    n = np.arange(1, len(basis.vaf) + 1)
    axes[0].bar(n, basis.vaf, color="tab:blue", label="VAF")
    axes[0].plot(n, basis.cumulative_vaf, "o-", color="tab:orange", label="cumulative")
    axes[0].axhline(0.9, color="grey", lw=0.8, ls="--")
    axes[0].set_xlabel("synergy")
    axes[0].set_ylabel("variance accounted for")
    axes[0].set_ylim(0, 1.02)
    axes[0].legend()
    axes[0].set_title(basis.provenance.get("name", "synergies"))
    im = axes[1].imshow(basis.V[:, :k], aspect="auto", cmap="RdBu_r", vmin=-0.7, vmax=0.7)
    axes[1].set_yticks(range(basis.num_joints), basis.joint_names, fontsize=7)
    axes[1].set_xticks(range(k), [f"S{i + 1} ({basis.vaf[i]:.0%})" for i in range(k)])
    axes[1].set_title("loadings")
    fig.colorbar(im, ax=axes[1])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def default_basis_command(shared_file: Path) -> list[str]:
    """The exact argument list that regenerates the default basis from `shared_file`."""
    return ["fit", str(shared_file), *DEFAULT_BASIS_ARGS]


# fit-logs -----------------------------------------------------------------------------------------


def allegro_commands(log: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(utimes [s] (m,), targets (m, 16) [rad], joint_0..joint_15) of a log's ALLEGRO_COMMAND messages."""
    from synteleop.channels import Channels
    from synteleop.tools.logio import Decoder, iter_events

    channel = Channels().allegro_command
    decoder = Decoder()
    times, targets = [], []
    for event in iter_events(log):
        if event.channel == channel:
            msg = decoder.decode(event)
            if msg is not None and msg.num_joints == 16:
                times.append(msg.utime * 1e-6)
                targets.append(msg.joint_position)
    if not times:
        raise ValueError(f"{log}: no {channel} messages")
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], np.asarray(targets, dtype=float)[order]


def results_for(logs: list[Path], results: str | None) -> Path:
    """The results.json to read: --results, else the one in the first log's folder or its parent."""
    if results:
        return Path(results)
    for folder in (logs[0].parent, logs[0].parent.parent):
        if (folder / "results.json").is_file():
            return folder / "results.json"
    raise FileNotFoundError(f"no results.json beside {logs[0]} (in its folder or the parent); pass --results")


def trial_rows(logs: list[Path], results: Path) -> list[dict]:
    """The results rows of the given logs (matched by file name), each with its "path"."""
    by_name = {Path(r["log"]).name: r for r in json.loads(results.read_text())["trials"] if r.get("log")}
    missing = [p.name for p in logs if p.name not in by_name]
    if missing:
        raise ValueError(f"{len(missing)} logs have no row in {results}, e.g. {missing[0]}")
    return [dict(by_name[p.name], path=str(p)) for p in logs]


def _fit_logs(args: argparse.Namespace) -> int:
    from synteleop.robot import ALLEGRO_JOINT_NAMES
    from synteleop.sim.arm_plan import protocol_trajectory

    logs = [Path(p) for p in args.logs]
    for p in logs:
        if not p.is_file():
            raise FileNotFoundError(f"no such log: {p}")
    results = results_for(logs, args.results)
    hold_out = [o.strip() for o in args.hold_out.split(",") if o.strip()]
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    used, counts = select_trials(trial_rows(logs, results), hold_out=hold_out, conditions=conditions)
    if len(used) < 2:
        raise ValueError(f"{len(used)} lifted trials to fit (need >= 2); per object: {counts}")
    t_grasp = protocol_trajectory().rise_start
    commands = [allegro_commands(r["path"]) for r in used]
    postures = np.array([posture_at(t, q, t_grasp) for t, q in commands]).reshape(-1, len(ALLEGRO_JOINT_NAMES))
    origin = _origin(args.origin, [q[0] for _, q in commands])
    provenance = {
        "name": args.name,
        "source": "synteleop experiment trial logs: the Allegro command at the rise start of each lifted trial",
        "command": "synteleop synergies fit-logs " + " ".join(_fit_logs_words(args)),
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "n": len(used),
        "grasp_time_s": t_grasp,
        "origin": args.origin,
        "conditions": conditions,
        "hold_out": hold_out,
        "results": str(results),
        "results_sha256": hashlib.sha256(results.read_bytes()).hexdigest(),
        "per_object": counts,
        "logs": [{"log": Path(r["path"]).name, **{k: r[k] for k in ("object", "condition", "trial")}} for r in used],
        "fit": "synteleop.task_synergies.fit_task_synergies",
    }
    basis = fit_task_synergies(postures, ALLEGRO_JOINT_NAMES, origin, provenance=provenance)
    print(f"grasp posture: last Allegro command at or before t = {t_grasp:g} s (rise start); origin {args.origin}")
    print(f"{'object':16s} {'trials':>6s} {'lifted':>6s} {'used':>5s}")
    for obj, c in counts.items():
        print(f"{obj:16s} {c['trials']:6d} {c['lifted']:6d} {c['used']:5d}")
    print(f"held out: {', '.join(hold_out) or 'none'}; {basis.num_samples} grasps x {basis.num_joints} joints")
    for i, (v, c) in enumerate(zip(basis.vaf[:6], basis.cumulative_vaf[:6], strict=True), start=1):
        print(f"  synergy {i:2d}: VAF {v:6.3f}  cumulative {c:6.3f}")
    if args.out:
        basis.save(args.out)
        print(f"wrote {args.out} ({basis.basis_id})")
    return 0


def _origin(kind: str, open_commands: list[np.ndarray]) -> np.ndarray | None:
    """The fit's origin (16,) [rad]: the logs' first command (the open hand, the same in every log), the
    zero posture, or None (the mean grasp)."""
    if kind == "mean":
        return None
    if kind == "zero":
        return np.zeros(16)
    spread = float(np.ptp(np.array(open_commands), axis=0).max())
    if spread > 1e-6:
        raise ValueError(f"the logs' open-hand commands differ by up to {spread:.3g} rad (different maps?)")
    return np.asarray(open_commands[0], dtype=float)


def _logs_words(logs: list[str]) -> list[str]:
    """The logs as given, or FOLDER/*.lcmlog when they are every log of one folder (what a shell's glob
    expanded): a sweep's 250 paths need not be spelled out in the provenance, which lists the logs used."""
    paths = [Path(p) for p in logs]
    folders = {p.parent for p in paths}
    if len(folders) == 1:
        folder = folders.pop()
        if sorted(p.name for p in paths) == sorted(q.name for q in folder.glob("*.lcmlog")):
            return [str(folder / "*.lcmlog")]
    return [str(p) for p in paths]


def _fit_logs_words(args: argparse.Namespace) -> list[str]:
    words = _logs_words(args.logs)
    for flag in ("results", "hold_out", "conditions", "origin", "name", "out"):
        value = getattr(args, flag)
        if value:
            words += [f"--{flag.replace('_', '-')}", str(value)]
    return words
