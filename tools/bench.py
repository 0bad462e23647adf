"""`synteleop bench [--quick] [--json]`: speed figures, printed, never asserted in tests.

Rows (each measured in this run):
- `core_us`: per-frame time of the hand-model core over the real video's
  landmarks (tracked once with MediaPipe; the synthetic hand when the video is
  absent): landmarks -> angles, projection for k = 1..4, the Allegro map,
  projection + map, and the retargeting service's whole step (RetargetCore.step). Median and p99 [us], each
  call timed separately with perf_counter_ns after a warm-up.
- `retarget_vs_dex`: optimisation retargeting vs dex-retargeting (when installed).
- `tracker_ms`: MediaPipe ms/frame, lite and full models, on the real video.
- `sim_rtf`: real-time factor of the full scene during a grasp (queue clock) at the live server's step, with and
  without Meshcat, and while the tracker, retargeting and arm processes run; and at 1 ms when the live step
  is larger.
- `sim_step_options`: the same grasp without Meshcat for Drake's contact approximations sap, similar and
  lagged at 1, 2 and 4 ms: real-time factor, the cube's rise and the lift verdict.
- `latency_ms`: HAND_LANDMARKS publish -> ALLEGRO_COMMAND receipt in the sim process and frame capture ->
  joint target applied in the plant, over 30 s at 30 Hz, with the synthetic operator and with the real
  video played as a camera; and where the first part goes: landmarks publish -> receipt in the retargeting
  service (`retarget_receipt`, the tracker -> service hop) and -> its command published (`retarget_command`).
- `filter_lag_frames`: the One Euro filter's step response and ramp lag at 30 fps.
- `wrist_pose`: the wrist pose from one camera (camera.WristPoseEstimator) on the synthetic camera
  (tools/wrist_tool.synthetic_sequence: 640x480, fx 600 px, 0.45-0.75 m, 1.5 px and 2 mm noise): cost per frame
  of the checks, solve and filter [ms], and of the solve alone; median position [m] and orientation [deg] error,
  filtered and per-frame (no gate, no filter); the pose filter's step response and ramp lag at 30 fps [frames].
- `wrist_latency_ms`: frame capture -> IIWA_COMMAND publish with `synteleop arm --source wrist` following the
  tracker's HAND_POSE (clutch engaged; the arm answers each pose at once), with the synthetic operator's sweep
  path and with MediaPipe on the real video played as a camera; median, p99 and max.
- `experiment_trials_per_min`: experiment throughput with 1 and 2 jobs, and with `--executor ray` (2 CPUs).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from synteleop import shared
from synteleop.allegro_map import AllegroMap, allegro_limits_from_model
from synteleop.hand_angles import check_landmarks, landmarks_to_angles
from synteleop.lcm_url import private_lcm_url
from synteleop.retarget_core import LandmarksSample, RetargetConfig, RetargetCore
from synteleop.synergies import default_basis


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (well under 2 minutes)")
    parser.add_argument("--json", action="store_true", help="print one JSON object keyed by row")
    parser.add_argument("--markdown", default="out/bench/bench.md", help="also write a markdown table here")
    parser.add_argument("--rows", help="comma-separated subset of rows to run (default: all)")


def _time_us(fn, inputs, repeats: int) -> dict[str, float]:
    for x in inputs[:50]:
        fn(x)
    samples = []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        for x in inputs:
            t0 = clock()
            fn(x)
            samples.append(clock() - t0)
    us = np.array(samples) / 1e3
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99))}


def benchmark_frames() -> tuple[np.ndarray, str]:
    """World landmarks (n, 21, 3) of the real video (tracked once) or of the synthetic hand."""
    video = shared.real_video()
    if video is not None:
        from synteleop.tracking import track_video

        track = track_video(video)
        return track.world[track.detected], f"real video ({track.detected.sum()} frames)"
    from synteleop.tools.demo import synthetic_track

    track = synthetic_track()
    return track.world, f"synthetic hand ({track.frames} frames)"


def core_row(frames: np.ndarray, repeats: int) -> dict:
    """Per-call times of the core; frames landmarks_to_angles rejects (NaN/inf, degenerate hand) are skipped
    for the angle, projection and map rows and counted (`frames_rejected_invalid`); the step gets them all."""
    basis = default_basis()
    amap = AllegroMap.from_yaml(None, allegro_limits_from_model())
    usable = check_landmarks(np.asarray(frames, dtype=float))
    good = list(np.asarray(frames, dtype=float)[usable])
    angles = [landmarks_to_angles(f) for f in good]
    row = {"frames_rejected_invalid": int((~usable).sum()), "angles": _time_us(landmarks_to_angles, good, repeats)}
    for k in (1, 2, 3, 4):
        proj = basis.projector(k, "linear")
        row[f"projection_k{k}"] = _time_us(proj.reconstruct, angles, repeats)
    row["allegro_map"] = _time_us(amap, angles, repeats)
    proj2 = basis.projector(2, "linear")
    row["projection_plus_map_k2"] = _time_us(lambda q: amap(proj2.reconstruct(q)), angles, repeats)
    # The retargeting service's own step (angles, projection, map, filter, rate limit, clamp), 30 fps time stamps.
    core = RetargetCore(RetargetConfig(k=2), basis, amap.limits)
    clock = iter(range(10**9))
    empty = np.zeros((21, 3))

    def step(world):
        return core.step(LandmarksSample(next(clock) / 30.0, True, world, empty, 0, 0, "right"))

    row["retarget_step_k2"] = _time_us(step, list(frames), repeats)
    return row


def tracker_row(max_frames: int) -> dict:
    """MediaPipe ms/frame for the lite (0) and full (1) models on the real video."""
    video = shared.real_video()
    if video is None:
        return {"skipped": "real video not in the shared folder"}
    from synteleop.tracking import track_video

    row = {}
    for name, complexity in (("lite", 0), ("full", 1)):
        track = track_video(video, max_frames=max_frames, model_complexity=complexity)
        ms = track.ms_per_frame
        row[name] = {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
                     "fps": float(1000.0 / np.median(ms)), "detection_rate": float(track.detected.mean())}  # fmt: skip
    return row


def _private_lcm_url() -> str:
    """A host-local multicast URL on a port of this process's own (no cross-talk with other runs)."""
    return private_lcm_url(f"bench:{os.getpid()}")


@contextlib.contextmanager
def background_processes(names: list[str], lcm_url: str, duration_s: float, out_dir: Path):
    """Run pipeline processes (tracker on the real video as a camera, retarget, arm, sim) while the block runs.

    Each is `synteleop NAME ... --duration duration_s` in its own process group; all are stopped
    (SIGINT, then SIGKILL after 5 s) when the block ends, also on an exception. Yields {name: Popen}.
    """
    video = shared.real_video()
    if "tracker" in names and video is None:
        raise FileNotFoundError("the tracker needs the real video in the shared folder")
    base = [sys.executable, "-m", "synteleop.cli"]
    common = ["--lcm-url", lcm_url, "--duration", f"{duration_s:g}", "--log-level", "WARNING"]
    argv = {
        "tracker": [*base, "tracker", "--camera", str(video), *common],
        "tracker_synthetic": [*base, "tracker", "--synthetic", "tour", *common],
        "retarget": [*base, "retarget", "--summary", str(out_dir / SUMMARY_FILES["retarget"]), *common],
        "arm": [*base, "arm", "--scripted", "--headless", *common],
        "tracker_sweep": [*base, "tracker", "--synthetic", "open", "--wrist-path", "sweep", *common],
        "arm_wrist": [
            *base,
            "arm",
            "--source",
            "wrist",
            "--headless",
            "--config",
            str(out_dir / "arm_wrist.yaml"),
            "--summary",
            str(out_dir / "arm_summary.json"),
            *common,
        ],  # fmt: skip
        "sim": [*base, "sim", "--meshcat", "off", "--summary", str(out_dir / SUMMARY_FILES["sim"]), *common],
    }
    procs = {}
    try:
        for name in names:
            log_file = open(out_dir / f"{name}.log", "w")  # noqa: SIM115 - closed with the process below
            procs[name] = (subprocess.Popen(argv[name], stdout=log_file, stderr=subprocess.STDOUT,
                                            start_new_session=True), log_file)  # fmt: skip
        yield {name: p for name, (p, _) in procs.items()}
    finally:
        for proc, _ in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for proc, log_file in procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5.0)
            log_file.close()


def sim_row(sim_seconds: float) -> dict:
    """Real-time factor of the full scene during a grasp at the live server's step (sim/scene.yaml): with and
    without Meshcat, and with the tracker (MediaPipe on the real video, as a camera), the retargeting service
    and the scripted arm running as processes at the same time (on their own LCM URL; the measured simulation
    is this process's). When the live step is not 1 ms, also without Meshcat at 1 ms (`no_meshcat_at_1ms`)."""
    import tempfile

    from synteleop.sim.config import load_sim_config
    from synteleop.tools.deterministic import run_trial

    live_step = load_sim_config().plant.time_step
    cases = [("no_meshcat", live_step, False, False), ("meshcat", live_step, True, False)]
    if shared.real_video() is not None:
        cases.append(("no_meshcat_with_other_processes", live_step, False, True))
    if live_step != 0.001:
        cases.append(("no_meshcat_at_1ms", 0.001, False, False))
    row = {}
    for label, step, with_meshcat, with_others in cases:
        config, trial = _grasp_scene(step, sim_seconds)
        meshcat = _bench_meshcat() if with_meshcat else None
        if with_others:
            with tempfile.TemporaryDirectory() as tmp:
                with background_processes(["tracker", "retarget", "arm"], _private_lcm_url(), 60.0, Path(tmp)):
                    time.sleep(3.0)  # the processes import and build (MediaPipe, Drake IK) before the clock starts
                    result = run_trial(config, trial)
        else:
            result = run_trial(config, trial, meshcat=meshcat)
        row[label] = {"realtime_factor": result["realtime_factor"], "time_step_s": step,
                      "sim_time_s": result["sim_time_s"], "lifted": result["lifted"]}  # fmt: skip
    return row


def _grasp_scene(time_step: float, sim_seconds: float):
    """(SimConfig, TrialConfig): the cube (mu 0.8) grasped from above by the scripted top grasp, at time_step."""
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.objects import object_preset
    from synteleop.tools.deterministic import TrialConfig

    config = load_sim_config()
    config.plant.time_step = time_step
    config.objects = [object_preset("cube", 0.8).object]
    trial = TrialConfig(operator_script="top_grasp", close_at_s=2.5, tail_s=0.0)
    trial.trajectory = dataclasses.replace(trial.trajectory, start_height=0.1, wait_s=0.2, descend_s=1.0,
                                           approach_s=1.0, hold_s=max(1.0, sim_seconds - 4.2), rise_s=2.0)  # fmt: skip
    return config, trial


def _bench_meshcat():
    from pydrake.geometry import Meshcat, MeshcatParams

    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


STEP_OPTIONS_S = (0.001, 0.002, 0.004)
CONTACT_APPROXIMATIONS = ("sap", "similar", "lagged")


def sim_step_options_row(sim_seconds: float) -> dict:
    """Real-time factor of the sim_rtf grasp (no Meshcat) for each of Drake's discrete contact approximations
    at each plant step of STEP_OPTIONS_S, with the cube's rise [m] and the lift verdict: the levers of the
    plant's own cost, measured side by side in one run."""
    from synteleop.tools.deterministic import run_trial

    row = {}
    for approximation in CONTACT_APPROXIMATIONS:
        for step in STEP_OPTIONS_S:
            config, trial = _grasp_scene(step, sim_seconds)
            config.plant.discrete_contact_approximation = approximation
            result = run_trial(config, trial)
            row[f"{approximation}_{step * 1e3:g}ms"] = {"realtime_factor": result["realtime_factor"],
                                                        "rise_m": result["lift_height_m"],
                                                        "lifted": result["lifted"]}  # fmt: skip
    return row


def filter_lag_row() -> dict:
    """Added lag of the retargeting service's One Euro filter at 30 fps [frames]."""
    from synteleop.filters import OneEuroFilter
    from synteleop.retarget_core import RetargetConfig

    c = RetargetConfig()
    dt = 1.0 / 30.0
    f = OneEuroFilter(c.filter_min_cutoff_hz, c.filter_beta, c.filter_d_cutoff_hz)
    t = np.arange(90) * dt
    step = np.where(t >= 1.0, 1.0, 0.0)
    out = np.array([f(np.array([x]), ti)[0] for x, ti in zip(step, t, strict=True)])
    k0 = int(np.argmax(step > 0))
    half = int(np.argmax(out >= 0.5)) - k0
    ninety = int(np.argmax(out >= 0.9)) - k0
    ramp_f = OneEuroFilter(c.filter_min_cutoff_hz, c.filter_beta, c.filter_d_cutoff_hz)
    ramp = 0.5 * t
    ramp_out = np.array([ramp_f(np.array([x]), ti)[0] for x, ti in zip(ramp, t, strict=True)])
    ramp_lag = float((ramp[-1] - ramp_out[-1]) / (0.5 * dt))
    return {"step_50pct_frames": half, "step_90pct_frames": ninety, "ramp_lag_frames": ramp_lag,
            "rest_lag_frames": f.rest_lag_samples(dt)}  # fmt: skip


def wrist_pose_row(sequences: int) -> dict:
    """The wrist pose on the synthetic camera: cost [ms], median errors, and the pose filter's lag [frames]."""
    from synteleop.camera import CameraIntrinsics, WristPoseEstimator, solve_hand_pose
    from synteleop.hand_pose import rotation_angle
    from synteleop.tools.wrist_tool import synthetic_sequence

    intr = CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0, [])
    rng = np.random.default_rng(0)
    update_ms, solve_ms, pos, rot, raw_pos, raw_rot = [], [], [], [], [], []
    for _ in range(sequences):
        seq = synthetic_sequence(rng, intr, frames=60)
        est = WristPoseEstimator(intr)
        for k in range(60):
            e = est.update(seq["t_s"][k], seq["world"][k], seq["image"][k])
            t0 = time.perf_counter()
            R, p, _ = solve_hand_pose(seq["world"][k], seq["image"][k], intr)
            solve_ms.append((time.perf_counter() - t0) * 1e3)
            update_ms.append(e.solve_ms)
            raw_pos.append(np.linalg.norm(p - seq["p_CH"][k]))
            raw_rot.append(np.degrees(rotation_angle(R, seq["R_CH"][k])))
            if k >= 10 and e.valid:
                pos.append(np.linalg.norm(e.p_CH - seq["p_CH"][k]))
                rot.append(np.degrees(rotation_angle(e.R_CH, seq["R_CH"][k])))
    med = lambda x: float(np.median(x))  # noqa: E731
    return {
        "frames": len(update_ms),
        "update_ms": {"median": med(update_ms), "p99": float(np.percentile(update_ms, 99))},
        "solve_only_ms": {"median": med(solve_ms), "p99": float(np.percentile(solve_ms, 99))},
        "filtered_error": {"position_m": med(pos), "orientation_deg": med(rot)},
        "per_frame_error": {"position_m": med(raw_pos), "orientation_deg": med(raw_rot)},
        **pose_filter_lag(),
    }


def pose_filter_lag() -> dict:
    """The pose filter at 30 fps [frames]: a 0.2 m depth step and a 0.5 rad turn (50 % and 90 % reached), and the
    lag behind a 0.3 m/s depth ramp and a 1 rad/s turn."""
    from synteleop.hand_pose import PoseFilter, exp_rotation, rotation_angle

    dt, k0 = 1.0 / 30.0, 30
    f = PoseFilter()
    step = [f(k * dt, np.array([0.0, 0.0, 0.5 if k < k0 else 0.7]), exp_rotation(np.array([0, 0, 0.5 * (k >= k0)])))
            for k in range(60)]  # fmt: skip
    depth = np.array([p[2] for p, _ in step]) - 0.5
    turn = np.array([float(rotation_angle(np.eye(3), R)) for _, R in step])
    reach = lambda x, frac, full: int(np.argmax(x >= frac * full)) - k0  # noqa: E731
    f = PoseFilter()
    ramp = [f(k * dt, np.array([0.0, 0.0, 0.5 + 0.3 * k * dt]), exp_rotation(np.array([0, 0, 1.0 * k * dt])))
            for k in range(60)]  # fmt: skip
    t_end = 59 * dt
    return {
        "step_depth_50_90pct_frames": [reach(depth, 0.5, 0.2), reach(depth, 0.9, 0.2)],
        "step_rotation_50_90pct_frames": [reach(turn, 0.5, 0.5), reach(turn, 0.9, 0.5)],
        "ramp_depth_lag_frames": float((0.5 + 0.3 * t_end - ramp[-1][0][2]) / (0.3 * dt)),
        "ramp_rotation_lag_frames": float(rotation_angle(exp_rotation(np.array([0, 0, t_end])), ramp[-1][1]) / dt),
    }


def experiment_row(trials: int, objects: tuple[str, ...]) -> dict:
    """Trials per minute of `synteleop experiment` (all DOF, logs recorded) with 1 and 2 local jobs, with 2 local
    jobs on the system allocator (SYNTELEOP_ALLOCATOR=system; the workers preload mimalloc), and with
    `--executor ray` on a Ray of 2 CPUs started for the run (its start and stop included), when Ray is installed.

    The default operator (real West & Hogan movements) when its data is there, else the scripted top
    grasp; `trials` per object, grouped by object as in a sweep (each worker builds one scene per object).
    """
    operator = "human" if shared.west_hogan_file("X_R2G_bySubject.mat") is not None else "top_grasp"
    row = {"operator": operator, "objects": list(objects)}
    runs = [("jobs_1", "local", 1, "mimalloc"), ("jobs_2", "local", 2, "mimalloc"),
            ("jobs_2_system_allocator", "local", 2, "system")]  # fmt: skip
    if importlib.util.find_spec("ray"):
        runs.append(("ray_jobs_2", "ray", 2, "mimalloc"))
    for key, executor, jobs, allocator in runs:
        rows, row[key] = _timed_trials(operator, objects, trials * jobs, jobs, executor, allocator)
        row[f"{key}_allocator"] = "/".join(sorted({r["allocator"] for r in rows}))  # what the workers really had
        errors = [r["error"] for r in rows if r["error"]]
        if errors:
            row[f"{key}_errors"] = errors[:3]
    if "ray_jobs_2" not in row:
        row["ray"] = "skipped: Ray is not installed (the cluster extra)"
    return row


def _timed_trials(operator: str, objects, per_object: int, jobs: int, executor: str, allocator: str):
    """(rows, trials per minute) of `per_object` all-DOF trials of each object, logs recorded, with
    SYNTELEOP_ALLOCATOR set to `allocator` (which the workers follow: a local pool, jobs > 1, and Ray's)."""
    import tempfile

    from synteleop.tools.allocator import ALLOCATOR_ENV, environment
    from synteleop.tools.experiment import TrialSpec, _run_all

    with environment({ALLOCATOR_ENV: allocator}), tempfile.TemporaryDirectory() as tmp:
        specs = [TrialSpec(o, "all", i, 0, operator, "pd", 0.002, 0.01, tmp, True)
                 for o in objects for i in range(per_object)]  # fmt: skip
        start = time.perf_counter()
        rows = _run_all(specs, jobs, executor)
        return rows, len(specs) / (time.perf_counter() - start) * 60.0


def latency_row(seconds: float) -> dict:
    """Latencies between processes [ms], each over `seconds` of a run of sim + retarget + tracker at 30 Hz.

    `synthetic`: the tracker's synthetic operator (the `tour` script; capture = when a frame is rendered).
    `camera`: the tracker plays the real video as a camera (MediaPipe on every frame, paced at 30 fps;
    capture = when the frame is read). Each gives HAND_LANDMARKS publish -> ALLEGRO_COMMAND receipt in the
    sim process, frame capture -> joint target applied in the plant (the Allegro receiver's output, the PD
    set-point), landmarks publish -> applied, and the paced simulation's real-time factor.
    """

    def figures(summaries: dict) -> dict:
        sim, retarget = summaries["sim"], summaries.get("retarget", {})
        applied = sim["applied_latency_ms"]
        return {"publish_to_receipt": sim["latency_ms"], "capture_to_applied": applied["from_capture"],
                "publish_to_applied": applied["from_publish"], "sim_realtime_factor": sim["realtime_factor"],
                "retarget_receipt": retarget.get("landmarks_receipt_ms"),
                "retarget_command": retarget.get("landmarks_to_command_ms")}  # fmt: skip

    trackers = {"synthetic": "tracker_synthetic", "camera": "tracker"}
    return _pipeline_row(["sim", "retarget"], trackers, "sim", seconds, figures)


def wrist_latency_row(seconds: float) -> dict:
    """Frame capture -> IIWA_COMMAND publish [ms] with the arm following the wrist (clutch engaged), each over
    `seconds` of sim + tracker + `arm --source wrist`: `synthetic` (the synthetic operator's sweep path; capture =
    when a frame is rendered) and `camera` (MediaPipe on the real video played as a camera). Also HAND_POSE publish
    -> command publish, the arm's IK failures and how many poses it answered."""

    def figures(summaries: dict) -> dict:
        latency, counters = summaries["arm_wrist"]["wrist_latency_ms"], summaries["arm_wrist"]["counters"]
        return {"capture_to_command": latency["from_capture"], "pose_to_command": latency["from_pose"],
                "ik_failures": counters.get("ik_failures", 0), "poses": counters.get("wrist_poses", 0)}  # fmt: skip

    trackers = {"synthetic": "tracker_sweep", "camera": "tracker"}
    files = {"arm_wrist.yaml": "wrist:\n  start_engaged: true\n"}
    return _pipeline_row(["sim", "arm_wrist"], trackers, "arm_wrist", seconds, figures, files)


SUMMARY_FILES = {"sim": "sim_summary.json", "arm_wrist": "arm_summary.json", "retarget": "retarget_summary.json"}


def _pipeline_row(names, trackers: dict, reporter: str, seconds: float, figures, files=None) -> dict:
    """{label: figures(summaries)} of a run of the processes `names` + trackers[label] for `seconds` each,
    `summaries` being {name: the JSON it wrote at exit} of the processes among `names` that write one
    (SUMMARY_FILES); `files` ({name: text}) are written into the run's folder first. A label whose tracker
    needs the absent real video is skipped; a missing summary of the `reporter` is an error naming its log."""
    import tempfile

    row = {}
    for label, tracker in trackers.items():
        if tracker == "tracker" and shared.real_video() is None:
            row[label] = {"skipped": "real video not in the shared folder"}
            continue
        with tempfile.TemporaryDirectory() as tmp:
            for name, text in (files or {}).items():
                (Path(tmp) / name).write_text(text)
            with background_processes([*names, tracker], _private_lcm_url(), seconds, Path(tmp)) as procs:
                for proc in procs.values():
                    proc.wait(timeout=seconds + 60.0)
            summaries = {name: json.loads((Path(tmp) / SUMMARY_FILES[name]).read_text())
                         for name in names if (Path(tmp) / SUMMARY_FILES.get(name, "-")).exists()}  # fmt: skip
            if reporter not in summaries:
                row[label] = {"error": f"no {reporter} summary: " + (Path(tmp) / f"{reporter}.log").read_text()[-500:]}
                continue
            row[label] = figures(summaries)
    return row


def retarget_row(frames: np.ndarray) -> dict:
    try:
        from synteleop.tools.retarget_bench import retarget_vs_dex
    except ImportError as exc:
        return {"skipped": f"optimisation retargeting not available: {exc}"}
    return retarget_vs_dex(frames)


def run(args: argparse.Namespace) -> int:
    only = set(args.rows.split(",")) if args.rows else None
    # MediaPipe over the whole video takes ~10 s: only when a row uses the frames.
    needs_frames = only is None or bool(only & {"core_us", "retarget_vs_dex"})
    frames, source = benchmark_frames() if needs_frames else (None, "none (rows without frames)")
    quick = args.quick
    repeats = 3 if quick else 20
    machine = (
        f"{platform.machine()} {platform.processor() or ''} python {platform.python_version()}, {os.cpu_count()} cores"
    )
    results = {"machine": machine, "date": time.strftime("%Y-%m-%d"), "input": source}
    rows = [
        ("core_us", lambda: core_row(frames, repeats)),
        ("retarget_vs_dex", lambda: retarget_row(frames)),
        ("tracker_ms", lambda: tracker_row(150 if quick else 621)),
        ("sim_rtf", lambda: sim_row(6.0 if quick else 12.0)),
        ("sim_step_options", lambda: sim_step_options_row(6.0 if quick else 12.0)),
        ("latency_ms", lambda: latency_row(10.0 if quick else 30.0)),
        ("filter_lag_frames", filter_lag_row),
        ("wrist_pose", lambda: wrist_pose_row(5 if quick else 20)),
        ("wrist_latency_ms", lambda: wrist_latency_row(10.0 if quick else 30.0)),
        (
            "experiment_trials_per_min",
            lambda: (
                experiment_row(1, ("cube_mu0.8", "mustard"))
                if quick
                else experiment_row(2, ("sphere_mu0.2", "sphere_mu0.8", "cube_mu0.2", "cube_mu0.8", "mustard"))
            ),
        ),
    ]
    for name, fn in rows:
        if only is None or name in only:
            t0 = time.perf_counter()
            try:
                results[name] = fn()
            except Exception as exc:  # noqa: BLE001 - one failing row is reported, the others still run
                results[name] = {"error": f"{type(exc).__name__}: {exc}"}
            if not args.json:
                print(f"{name}: done in {time.perf_counter() - t0:.1f} s", flush=True)
    results["ratios"] = ratios(results)
    table = markdown_table(results)
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(f"{results['date']}, {results['machine']}, input: {source}\n\n{table}\n")
    if args.json:
        print(json.dumps(results))
    else:
        print(f"input: {source}")
        print(table)
    return 0


# The issues' targets the ratios are taken against.
TARGETS = {
    "projection_plus_map_us": 20.0,  # hand core: projection + map, median
    "vector_median_ms": 0.23,  # optimisation retargeting, median per frame
    "vector_p99_ms": 1.0,
    "trials_per_min": 25.0,  # 250 trials (5 objects x 5 conditions x 10) in 10 minutes
    "wrist_pose_ms": 1.0,  # issue 17: the pose solve on top of MediaPipe, per frame
    "wrist_position_m": 0.01,  # issue 17: synthetic camera, median
    "wrist_orientation_deg": 5.0,
    "wrist_filter_lag_frames": 1.0,
}
FRAME_MS = 1000.0 / 30.0


def ratios(results: dict) -> dict:
    """Figures as ratios to their target, peer or physical limit (> 1 is worse for times, better for rates)."""

    def get(*keys):
        value = results
        for k in keys:
            if not isinstance(value, dict) or k not in value:
                return None
            value = value[k]
        return value

    out = {}
    core = get("core_us", "projection_plus_map_k2", "median")
    if core is not None:
        out["projection_plus_map_vs_20us_target"] = core / TARGETS["projection_plus_map_us"]
    for name in ("vector", "dexpilot"):
        median, p99 = (
            get("retarget_vs_dex", f"ours_{name}", "median_ms"),
            get("retarget_vs_dex", f"ours_{name}", "p99_ms"),
        )
        if median is not None and name == "vector":
            out["vector_median_vs_0.23ms_target"] = median / TARGETS["vector_median_ms"]
            out["vector_p99_vs_1ms_target"] = p99 / TARGETS["vector_p99_ms"]
        speedup = get("retarget_vs_dex", f"ratio_{name}", "median_speedup")
        if speedup is not None:
            out[f"dex_over_ours_{name}_median"] = speedup
            out[f"ours_over_dex_{name}_tip_error"] = get("retarget_vs_dex", f"ratio_{name}", "error_ratio")
    for label in ("no_meshcat", "meshcat", "no_meshcat_with_other_processes", "no_meshcat_at_1ms"):
        rtf = get("sim_rtf", label, "realtime_factor")
        if rtf is not None:
            out[f"sim_{label}_vs_realtime"] = rtf
    capture = get("latency_ms", "camera", "capture_to_applied", "median")
    if capture is not None:
        out["capture_to_applied_in_frames_at_30fps"] = capture / FRAME_MS
    wrist = get("wrist_pose", "update_ms", "median")
    if wrist is not None:
        out["wrist_pose_median_vs_1ms_target"] = wrist / TARGETS["wrist_pose_ms"]
        err = get("wrist_pose", "filtered_error")
        out["wrist_position_error_vs_1cm_target"] = err["position_m"] / TARGETS["wrist_position_m"]
        out["wrist_orientation_error_vs_5deg_target"] = err["orientation_deg"] / TARGETS["wrist_orientation_deg"]
        lag = max(get("wrist_pose", "ramp_depth_lag_frames"), get("wrist_pose", "ramp_rotation_lag_frames"))
        out["wrist_ramp_lag_vs_1frame_target"] = lag / TARGETS["wrist_filter_lag_frames"]
    for label in ("synthetic", "camera"):
        p99 = get("wrist_latency_ms", label, "capture_to_command", "p99")
        if p99 is not None:
            out[f"wrist_{label}_capture_to_command_p99_in_frames_at_30fps"] = p99 / FRAME_MS
    for jobs in ("jobs_1", "jobs_2"):
        rate = get("experiment_trials_per_min", jobs)
        if rate is not None:
            out[f"trials_per_min_{jobs}_vs_25_target"] = rate / TARGETS["trials_per_min"]
    ray_rate, local_rate = get("experiment_trials_per_min", "ray_jobs_2"), get("experiment_trials_per_min", "jobs_2")
    if ray_rate is not None and local_rate:
        out["ray_over_local_throughput_jobs_2"] = ray_rate / local_rate
    system_rate = get("experiment_trials_per_min", "jobs_2_system_allocator")
    if system_rate and local_rate:
        out["mimalloc_over_system_allocator_throughput_jobs_2"] = local_rate / system_rate
    return out


def markdown_table(results: dict) -> str:
    """One line per figure: row, figure, value(s)."""
    lines = ["| row | figure | value |", "| --- | --- | --- |"]
    for row, value in results.items():
        if row in ("machine", "date", "input"):
            continue
        if isinstance(value, dict):
            for key, v in value.items():
                lines.append(f"| {row} | {key} | {_fmt(v)} |")
        else:
            lines.append(f"| {row} | | {_fmt(value)} |")
    return "\n".join(lines)


def _fmt(v) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)
