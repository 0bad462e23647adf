"""`synteleop log info LOG` and `synteleop log plot LOG [--channels ...] [--out PNG]`: inspect LCM logs.

info: per channel the message type, count, rate [Hz] and time span (event
timestamps, i.e. the logger's receive clock, or sim time for sim-time logs),
plus everything reading and decoding skipped: a truncated tail, damaged
bytes, unknown types, decode errors. `--json` prints the same as JSON.

plot: a PNG with one panel per selected stream, against the log's event time
[s] from its first event:
- Allegro joint targets (ALLEGRO_COMMAND, dashed) vs measured (ALLEGRO_STATUS), one panel per finger;
- iiwa joint targets (IIWA_COMMAND, dashed) vs measured (IIWA_STATUS);
- synergy coefficients (SYNERGY_STATE);
- human hand angles (HAND_ANGLES);
- object height (OBJECT_STATE, z of each object in W);
- the wrist's position in the camera frame (HAND_POSE, p_CH per axis; rejected frames marked at the foot).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from synteleop.channels import Channels
from synteleop.robot import ALLEGRO_DIGIT_JOINTS

from .logio import Decoder, read_log

# The log's channels, by their default names (synteleop.channels).
C = Channels()
PLOT_CHANNELS = (C.allegro_command, C.allegro_status, C.iiwa_command, C.iiwa_status, C.synergy_state, C.hand_angles,
                 C.object_state, C.hand_pose)  # fmt: skip
FINGERS = tuple(ALLEGRO_DIGIT_JOINTS.items())


def log_info(path) -> dict:
    """Channels, counts, rates, time span and problems of a log."""
    events, report = read_log(path)
    decoder = Decoder()
    channels: dict[str, dict] = {}
    for event in events:
        c = channels.get(event.channel)
        if c is None:
            cls = decoder.type_of(event)
            c = channels[event.channel] = {"type": cls.__name__ if cls else None, "count": 0, "bytes": 0,
                                           "first": event.timestamp, "last": event.timestamp}  # fmt: skip
        c["count"] += 1
        c["bytes"] += len(event.data)
        c["first"] = min(c["first"], event.timestamp)
        c["last"] = max(c["last"], event.timestamp)
        decoder.decode(event)
    for name, c in channels.items():
        span = (c["last"] - c["first"]) * 1e-6
        c["rate_hz"] = (c["count"] - 1) / span if span > 0 else None
        c["span_s"] = span
        c["unknown"] = decoder.stats.unknown.get(name, 0)
        c["decode_errors"] = decoder.stats.errors.get(name, 0) + decoder.stats.wrong_type.get(name, 0)
    first = min((e.timestamp for e in events), default=0)
    last = max((e.timestamp for e in events), default=0)
    return {
        "log": str(path),
        "bytes": Path(path).stat().st_size,
        "events": len(events),
        "start_utime": first,
        "end_utime": last,
        "span_s": (last - first) * 1e-6,
        "channels": dict(sorted(channels.items())),
        "truncated_tail_bytes": report.truncated_tail_bytes,
        "skipped_bytes": report.skipped_bytes,
        "unknown_events": sum(decoder.stats.unknown.values()),
        "decode_errors": sum(decoder.stats.errors.values()) + sum(decoder.stats.wrong_type.values()),
        "problems": report.problems() + decoder.stats.problems(),
    }


def print_info(info: dict) -> None:
    print(f"{info['log']}: {info['events']} events, {info['bytes']} bytes, {info['span_s']:.3f} s "
          f"(utime {info['start_utime']} .. {info['end_utime']})")  # fmt: skip
    print(f"  {'channel':<20} {'type':<22} {'count':>7} {'rate Hz':>9} {'span s':>9} {'errors':>7}")
    for name, c in info["channels"].items():
        rate = f"{c['rate_hz']:.1f}" if c["rate_hz"] else "-"
        errors = c["unknown"] + c["decode_errors"]
        print(f"  {name:<20} {c['type'] or '(unknown)':<22} {c['count']:>7} {rate:>9} {c['span_s']:>9.3f} {errors:>7}")
    print(f"  decode errors: {info['decode_errors']}, unknown-type events: {info['unknown_events']}, "
          f"truncated tail: {info['truncated_tail_bytes']} bytes, damaged: {info['skipped_bytes']} bytes")  # fmt: skip
    for problem in info["problems"]:
        print(f"  skipped: {problem}")


def streams(path, channels=PLOT_CHANNELS) -> dict[str, tuple[np.ndarray, list]]:
    """channel -> (event times [s] from the log's first event, decoded messages)."""
    events, _ = read_log(path)
    decoder = Decoder()
    t0 = events[0].timestamp if events else 0
    out: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
    for event in events:
        if event.channel in channels:
            msg = decoder.decode(event)
            if msg is not None:
                out[event.channel][0].append((event.timestamp - t0) * 1e-6)
                out[event.channel][1].append(msg)
    return {c: (np.array(t), m) for c, (t, m) in out.items()}


def plot_log(path, out_png, channels=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    wanted = tuple(channels) if channels else PLOT_CHANNELS
    unknown = set(wanted) - set(PLOT_CHANNELS)
    if unknown:
        raise ValueError(f"cannot plot {sorted(unknown)}; choose from {PLOT_CHANNELS}")
    data = streams(path, wanted)
    panels = []
    if C.allegro_command in data or C.allegro_status in data:
        panels += [("hand", finger, joints) for finger, joints in FINGERS]
    if C.iiwa_command in data or C.iiwa_status in data:
        panels.append(("arm", "iiwa", range(7)))
    for channel in (C.synergy_state, C.hand_angles, C.object_state, C.hand_pose):
        if channel in data:
            panels.append((channel, None, None))
    if not panels:
        raise ValueError(f"{path}: none of {list(wanted)} in the log")
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 2.2 * len(panels)), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (kind, label, joints) in zip(axes[:, 0], panels, strict=True):
        if kind in ("hand", "arm"):
            command, status = (
                (C.allegro_command, C.allegro_status) if kind == "hand" else (C.iiwa_command, C.iiwa_status)
            )
            prefix = "joint_" if kind == "hand" else "iiwa_joint_"
            for n, j in enumerate(joints):
                color = colors[n % len(colors)]
                name = f"{prefix}{j if kind == 'hand' else j + 1}"
                if status in data:
                    t, msgs = data[status]
                    ax.plot(t, [m.joint_position_measured[j] for m in msgs], color=color, label=f"{name} measured")
                if command in data:
                    t, msgs = data[command]
                    ax.plot(t, [m.joint_position[j] for m in msgs], "--", color=color, label=f"{name} target")
            ax.set_ylabel(f"{label} [rad]")
        elif kind == C.synergy_state:
            t, msgs = data[kind]
            width = max((m.num_coefficients for m in msgs), default=0)
            coeffs = np.full((len(msgs), max(width, 1)), np.nan)
            for i, m in enumerate(msgs):
                coeffs[i, : m.num_coefficients] = m.coefficients
            for k in range(width):
                ax.plot(t, coeffs[:, k], label=f"synergy {k + 1}")
            ax.set_ylabel("coefficient")
        elif kind == C.hand_angles:
            t, msgs = data[kind]
            names = msgs[0].joint_names if msgs else []
            a = np.array([[v if ok else np.nan for v, ok in zip(m.angles, m.valid, strict=True)] for m in msgs])
            for k in range(a.shape[1] if a.size else 0):
                ax.plot(t, a[:, k], lw=0.8, label=names[k] if k < len(names) else str(k))
            ax.set_ylabel("human angle [rad]")
        elif kind == C.object_state:
            t, msgs = data[kind]
            for k, name in enumerate(msgs[0].name if msgs else []):
                ax.plot(t, [m.position[k][2] for m in msgs], label=f"{name} z")
            ax.set_ylabel("object height [m]")
        elif kind == C.hand_pose:
            _plot_hand_pose(ax, *data[kind])
        ax.grid(alpha=0.3)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(fontsize=6, ncol=4, loc="upper left")
    axes[-1, 0].set_xlabel("time from the log's first event [s]")
    fig.suptitle(Path(path).name)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png


def _plot_hand_pose(ax, t: np.ndarray, msgs: list) -> None:
    """p_CH [m] per camera axis over time (gaps where invalid) and a tick at the foot for each rejected frame."""
    valid = np.array([bool(m.valid) for m in msgs])
    p = np.array([m.p_CH for m in msgs], dtype=float).reshape(len(msgs), 3)
    p[~valid] = np.nan
    for k, axis in enumerate("xyz"):
        ax.plot(t, p[:, k], label=f"p_CH {axis}")
    if (~valid).any():
        low = np.nanmin(p) if valid.any() else 0.0
        ax.plot(t[~valid], np.full((~valid).sum(), low), "|", color="red", label="rejected")
    ax.set_ylabel("wrist in camera [m]")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="{info,plot}")
    sub.required = True
    info = sub.add_parser("info", help="channels, message counts, rates, time span, decode errors")
    info.add_argument("log")
    info.add_argument("--json", action="store_true", help="print as JSON")
    plot = sub.add_parser("plot", help="joint targets vs measured, synergy coefficients, object height as PNG")
    plot.add_argument("log")
    plot.add_argument("--channels", nargs="+", choices=PLOT_CHANNELS, help="streams to plot (default: all present)")
    plot.add_argument("--out", help="PNG file (default: LOG with .png)")


def run(args: argparse.Namespace) -> int:
    if not Path(args.log).exists():
        print(f"log: no such file {args.log}")
        return 2
    if args.log_command == "info":
        info = log_info(args.log)
        if args.json:
            print(json.dumps(info))
        else:
            print_info(info)
        return 0
    out = args.out or str(Path(args.log).with_suffix(".png"))
    try:
        path = plot_log(args.log, out, args.channels)
    except ValueError as exc:
        print(f"log plot: {exc}")
        return 1
    print(f"wrote {path}")
    return 0
