"""`synteleop demo` (what `make demo` runs): the whole pipeline on the embedded default input.

Runs `synteleop up --script demo --headless` (procman.yaml): the Drake
simulation with one cube, the retargeting service, the scripted arm (start
above the cube, descend, hold, lift) and the synthetic operator, who grasps
the cube from above when the arm holds, all recorded with lcm-logger. Then
prints a summary and, as its last line, the same as JSON: `lifted`, `kept_realtime`
and `behind_max_s` (whether the simulation kept real time, and its largest lag behind the wall
clock [s]; processes/sim.py), `log`
(the recorded log), `messages` (channel -> count in the log), `latency_ms`
({median, p99} from HAND_LANDMARKS publish to ALLEGRO_COMMAND receipt in the
simulation process), `applied_latency_ms` (frame capture and landmarks publish ->
joint target applied in the plant). Exits 0 when the run completed (whether or not the cube
was lifted; `lifted` says that), 1 when a process failed.

`synteleop demo --hand-core` runs the hand-model core alone over the real
video (or the synthetic hand) and writes a plot, as the first version did.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from synteleop import shared
from synteleop.lcm_url import host_local_url, private_lcm_url
from synteleop.sim.config import DEMO_CONFIG_PATH


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder")
    parser.add_argument("--hand-core", action="store_true", help="only the hand-model core over the real video")
    parser.add_argument("--synthetic", action="store_true", help="with --hand-core: the synthetic hand, not the video")
    parser.add_argument("--meshcat", choices=["on", "off"], default="on", help="the simulation's Meshcat page")
    parser.add_argument("--lcm-port", type=int, help="LCM multicast port (default: a free private port)")
    parser.add_argument(
        "--clock",
        choices=["sim", "wall"],
        default="sim",
        help="the scripted arm and the synthetic operator follow the simulation's clock (default: the result does "
        "not depend on the host's speed) or the wall clock",
    )


def synthetic_track():
    """A TrackResult of the synthetic hand performing the scripted postures (world landmarks)."""
    from synteleop.synthetic_hand import forward_kinematics, scripted_sequence
    from synteleop.tracking import TrackResult

    q = scripted_sequence(["open", "fist", "open", "peace", "open", "power", "open", "pinch", "open"])
    world = forward_kinematics(q)
    n = len(q)
    return TrackResult(world, np.full_like(world, np.nan), np.ones(n, bool), np.full(n, "right"),
                       np.ones(n), np.full(n, np.nan), 0, 0, 30.0)  # fmt: skip


def log_counts(path: Path) -> tuple[Counter, int]:
    """(channel -> message count, events that failed to read) of an LCM log."""
    import lcm

    counts: Counter = Counter()
    errors = 0
    log = lcm.EventLog(str(path), "r")
    try:
        while True:
            try:
                event = log.read_next_event()
            except Exception:  # noqa: BLE001 - a truncated tail ends the log
                errors += 1
                break
            if event is None:
                break
            counts[event.channel] += 1
    finally:
        log.close()
    return counts, errors


def run_pipeline(out: Path, *, meshcat: str = "on", lcm_port: int | None = None, clock: str = "sim") -> dict:
    """Run the demo script of procman.yaml; returns the summary dict."""
    out.mkdir(parents=True, exist_ok=True)
    url = host_local_url(lcm_port) if lcm_port else private_lcm_url(f"demo:{os.getpid()}")
    log_file = out / "demo.lcmlog"
    summary_file = out / "sim_summary.json"
    for old in list(out.glob("demo.lcmlog*")) + [summary_file]:
        old.unlink(missing_ok=True)
    argv = [sys.executable, "-m", "synteleop.cli", "up", "--script", "demo", "--headless",
            "--set", f"LCM_URL={url}",
            "--set", f"SIM_CONFIG={DEMO_CONFIG_PATH}",
            "--set", f"LOG_FILE={log_file.resolve()}", "--set", f"LOG_DIR={out.resolve()}",
            "--set", f"SIM_SUMMARY={summary_file.resolve()}", "--set", f"MESHCAT={meshcat}",
            "--set", f"DEMO_CLOCK={clock}"]  # fmt: skip
    start = time.perf_counter()
    code = subprocess.call(argv)
    wall = time.perf_counter() - start
    logs = sorted(out.glob("demo.lcmlog*"))
    counts, read_errors = log_counts(logs[-1]) if logs else (Counter(), 0)
    sim = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    objects = sim.get("objects", {})
    return {
        "lifted": bool(objects) and all(o["lifted"] for o in objects.values()),
        "log": str(logs[-1]) if logs else None,
        "messages": dict(sorted(counts.items())),
        "latency_ms": {k: sim.get("latency_ms", {}).get(k) for k in ("median", "p99")},
        "applied_latency_ms": sim.get("applied_latency_ms", {}),
        "objects": objects,
        "wall_time_s": wall,
        "sim_realtime_factor": sim.get("realtime_factor"),
        "kept_realtime": sim.get("kept_realtime"),
        "clock": clock,
        "behind_max_s": sim.get("behind_max_s"),
        "behind_max_at_s": sim.get("behind_max_at_s"),
        "up_exit_code": code,
        "log_read_errors": read_errors,
    }


def realtime_verdict(result: dict) -> str:
    """One line: did the simulation keep real time, and how far behind did it fall at worst."""
    behind = result.get("behind_max_s")
    if behind is None:
        return "real time: not measured (no simulation summary)"
    if result.get("kept_realtime") is None:
        return "real time: not paced (the simulation ran as fast as it could)"
    if result.get("kept_realtime"):
        return f"kept real time: yes (never more than {behind:.3f} s behind the wall clock)"
    line = f"kept real time: NO, the simulation fell up to {behind:.2f} s behind the wall clock"
    if result.get("behind_max_at_s") is not None:
        line += f" (the most at sim time {result['behind_max_at_s']:.1f} s)"
    if result.get("sim_realtime_factor") is not None:
        line += f" (real-time factor {result['sim_realtime_factor']:.2f})"
    if result.get("clock") == "sim":
        return line + "; the arm and the operator follow the simulation's clock, so the result does not depend on it"
    return line + "; with --clock wall the arm and the operator ran ahead of the simulation"


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if args.hand_core:
        return _hand_core(out, synthetic=args.synthetic)
    result = run_pipeline(out, meshcat=args.meshcat, lcm_port=args.lcm_port, clock=args.clock)
    print()
    print("demo summary")
    for name, obj in result["objects"].items():
        print(f"  {name}: rose {obj['rise_m']:.3f} m, {obj['palm_distance_m']:.3f} m from the palm -> "
              f"{'LIFTED' if obj['lifted'] else 'not lifted'}")  # fmt: skip
    lat = result["latency_ms"]
    if lat["median"] is not None:
        print(f"  latency landmarks publish -> Allegro command receipt: median {lat['median']:.2f} ms, "
              f"p99 {lat['p99']:.2f} ms")  # fmt: skip
    applied = result["applied_latency_ms"].get("from_capture", {})
    if applied.get("median") is not None:
        print(f"  latency frame capture -> joint target applied in the plant: median {applied['median']:.2f} ms, "
              f"p99 {applied['p99']:.2f} ms")  # fmt: skip
    print(f"  log {result['log']}: " + ", ".join(f"{c} {n}" for c, n in result["messages"].items()))
    print(f"  wall time {result['wall_time_s']:.1f} s, simulation real-time factor {result['sim_realtime_factor']}")
    print(f"  {realtime_verdict(result)}")
    keys = (
        "lifted",
        "kept_realtime",
        "behind_max_s",
        "behind_max_at_s",
        "log",
        "messages",
        "latency_ms",
        "applied_latency_ms",
    )
    print(json.dumps({k: result[k] for k in keys}))
    return 0 if result["up_exit_code"] == 0 else 1


def _run_angles(words: list[str]) -> int:
    """`synteleop angles WORDS...` in this process."""
    from synteleop.tools import angles_tool

    parser = argparse.ArgumentParser(prog="synteleop angles")
    angles_tool.add_arguments(parser)
    return int(angles_tool.run(parser.parse_args(words)) or 0)


def _hand_core(out: Path, *, synthetic: bool) -> int:
    out.mkdir(parents=True, exist_ok=True)
    video = None if synthetic else shared.real_video()
    if video is not None:
        print(f"input: real hand video {video}")
        source = str(video)
    else:
        print("input: built-in synthetic hand (open, fist, peace, power, pinch)")
        source = str(out / "synthetic_landmarks.npz")
        synthetic_track().save(source)
    plot = out / "hand_core.png"
    words = [source, "--plot", str(plot)]
    if video is not None:
        words += ["--save-landmarks", str(out / "landmarks.npz")]
    code = _run_angles(words)
    if code == 0:
        print(json.dumps({"input": source, "plot": str(plot)}))
    return code
