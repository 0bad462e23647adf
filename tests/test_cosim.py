"""The co-simulation end to end: four processes + lcm-logger through `synteleop up`, and the real video.

No wall-clock rate or latency is asserted (those are `synteleop bench` figures): the simulation's channels are
checked in simulation time (their utimes), the command stream against the landmarks it answers, and the
processes are awaited by their heartbeats.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from synteleop.channels import Channels
from synteleop.processes.sim import KEPT_REALTIME_S

from .conftest import require_shared, stop_process, wait_until

# A stalled host: the demo's simulation process is stopped (SIGSTOP) once for STALL_S, at STALL_AFTER IIWA_STATUS
# messages (3 s of sim time at 200 Hz), so the test covers a simulation behind real time on any host. Spinners alone
# did not do that on a fast one: on 2026-12-24's AMD host the sim kept real time under them (0.01-0.10 s behind,
# 0.06 s unloaded), also with the demo niced to 15 (0.06-0.53 s).
STALL_S = 0.5
STALL_AFTER = 600
# The simulation publishes in simulation time: utime steps of exactly its period (sim/scene.yaml), in us.
SIM_PERIODS_US = {"IIWA_STATUS": 5000, "ALLEGRO_STATUS": 3000, "OBJECT_STATE": 10000, "CONTACT_SUMMARY": 10000}


def _port(lcm_url: str) -> int:
    return int(lcm_url.split(":")[-1].split("?")[0])


def _decode_log(path):
    """channel -> list of (timestamp us, decoded message); fails on any undecodable event."""
    import lcm
    from drake import lcmt_allegro_command, lcmt_allegro_status, lcmt_iiwa_command, lcmt_iiwa_status

    from synteleop_lcm import (
        contact_summary_t,
        hand_angles_t,
        hand_landmarks_t,
        hand_pose_t,
        object_state_t,
        process_status_t,
        synergy_state_t,
    )

    types = {"IIWA_COMMAND": lcmt_iiwa_command, "IIWA_STATUS": lcmt_iiwa_status, "ALLEGRO_COMMAND": lcmt_allegro_command,
             "ALLEGRO_STATUS": lcmt_allegro_status, "OBJECT_STATE": object_state_t, "HAND_LANDMARKS": hand_landmarks_t,
             "HAND_ANGLES": hand_angles_t, "SYNERGY_STATE": synergy_state_t, "SYNTELEOP_STATUS": process_status_t,
             "CONTACT_SUMMARY": contact_summary_t, "HAND_POSE": hand_pose_t}  # fmt: skip
    out = {}
    for event in lcm.EventLog(str(path), "r"):
        if event.channel in types:
            out.setdefault(event.channel, []).append((event.timestamp, types[event.channel].decode(event.data)))
    return out


@pytest.fixture
def busy_cores():
    """Every core kept busy by a spinning process at normal priority while the test runs (a loaded host)."""
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        yield len(spinners)
    finally:
        for spinner in spinners:
            stop_process(spinner)


def _descendant(root: int, needle: str) -> int | None:
    """The pid of a process below `root` whose command line holds `needle` (None if there is none yet)."""
    parents, cmdlines = {}, {}
    for proc in Path("/proc").iterdir():
        try:
            stat = (proc / "stat").read_text()
            cmdlines[int(proc.name)] = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError):
            continue
        parents[int(proc.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    for pid, cmdline in cmdlines.items():
        ancestor = parents.get(pid)
        while ancestor and ancestor != root:
            ancestor = parents.get(ancestor)
        if needle in cmdline and ancestor == root:
            return pid
    return None


def _stall_simulation(lcm_url: str, demo: subprocess.Popen, stalled: list) -> None:
    """Once the simulation has published STALL_AFTER IIWA_STATUS messages, stop its process for STALL_S (a stalled
    host) and let it go on; appends the stall's length [s] to `stalled`."""
    import lcm

    lc, seen = lcm.LCM(lcm_url), []
    lc.subscribe(Channels().iiwa_status, lambda _c, _d: seen.append(1))
    while len(seen) < STALL_AFTER and demo.poll() is None:
        lc.handle_timeout(100)
    pid = _descendant(demo.pid, "synteleop.cli sim ")
    if pid is None or demo.poll() is not None:
        return
    start = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(STALL_S)
    finally:
        os.kill(pid, signal.SIGCONT)
    stalled.append(time.monotonic() - start)


@pytest.mark.slow
def test_scripted_grasp_through_synteleop_up(tmp_path, lcm_url, drake_models_dir, busy_cores):
    """`synteleop demo` = `synteleop up --script demo`, with every core kept busy by other processes: every channel
    valid, at rate; the cube lifted (the arm and the operator follow the simulation's clock, so a slow host slows
    the run down without changing it); clean stop."""
    cmd = [sys.executable, "-m", "synteleop.cli", "demo", "--meshcat", "off", "--lcm-port", str(_port(lcm_url)),
           "--out", str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stalled = []
    staller = threading.Thread(target=_stall_simulation, args=(lcm_url, proc, stalled), daemon=True)
    staller.start()
    try:
        output, _ = proc.communicate(timeout=420)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        staller.join(10)
    assert proc.returncode == 0, output[-3000:]
    assert stalled and stalled[0] >= STALL_S, "the simulation was not stalled"
    result = json.loads(output.strip().splitlines()[-1])
    assert result["lifted"] is True, output[-3000:]
    # The stall was felt: the simulation fell behind real time, and still the cube was lifted (the arm and the
    # operator wait for its clock). The summary says it did not keep real time.
    assert result["behind_max_s"] > KEPT_REALTIME_S, (
        f"the busy cores did not slow the simulation: {result['behind_max_s']}"
    )
    assert result["kept_realtime"] is False
    assert 0.0 < result["behind_max_at_s"] <= 20.0  # the sim time of the worst lag, within the demo's 18 s
    assert "kept real time: NO" in output
    assert "killed" not in output.lower(), output[-3000:]
    assert "arm-scripted: exited 0" in output
    for name in ("sim", "retarget", "tracker-synthetic", "logger"):
        assert f"{name}: stopped (exited with code 0)" in output, name
    messages = _decode_log(result["log"])
    assert all(result["messages"][channel] == len(events) for channel, events in messages.items())
    for channel, period in SIM_PERIODS_US.items():
        utimes = np.array([msg.utime for _, msg in messages[channel]])
        steps = np.diff(utimes)
        # One message per period of simulation time (a step of several periods only if the logger lost one).
        assert np.all(steps > 0) and np.all(steps % period == 0), (channel, sorted(set(steps.tolist()))[:5])
        assert np.median(steps) == period, channel
        assert len(utimes) >= 0.95 * (1 + (utimes[-1] - utimes[0]) // period), channel
    # One ALLEGRO_COMMAND per landmarks message, stamped with its utime, in order (stale ones dropped, counted).
    landmarks = [msg.utime for _, msg in messages["HAND_LANDMARKS"]]
    commands = [msg.utime for _, msg in messages["ALLEGRO_COMMAND"]]
    assert set(commands) <= set(landmarks)
    assert commands == sorted(set(commands))
    # How many are stale depends on the host's load (89.8 % answered with a mutation run beside it), so only a
    # majority is required here; the drop rate is a `synteleop bench` figure.
    assert len(commands) >= 0.5 * len(landmarks), (len(commands), len(landmarks))
    # One HAND_POSE per landmarks frame, same utime, in order (the logger may drop a few of either on a loaded
    # host); the still synthetic wrist is found in (almost) every frame.
    poses = [msg for _, msg in messages["HAND_POSE"]]
    pose_utimes = [msg.utime for msg in poses]
    assert pose_utimes == sorted(set(pose_utimes))
    assert len(set(pose_utimes) & set(landmarks)) >= 0.95 * len(landmarks), (len(poses), len(landmarks))
    assert np.mean([msg.valid for msg in poses]) >= 0.9
    assert len(messages["IIWA_COMMAND"]) > 0
    for _, msg in messages["ALLEGRO_COMMAND"]:
        assert msg.num_joints == 16 and np.isfinite(msg.joint_position).all()
    for _, msg in messages["ALLEGRO_STATUS"]:
        assert np.isfinite(msg.joint_position_measured).all()
    # The lifted cube was held: CONTACT_SUMMARY has it grasped (two digits or more) at some point.
    contacts = [msg for _, msg in messages["CONTACT_SUMMARY"]]
    assert all(list(msg.object) == ["cube"] for msg in contacts)
    assert any(msg.grasped[0] and msg.num_digits[0] >= 2 for msg in contacts)
    # Latencies are measured (figures in `synteleop bench`); here: they exist and are causal.
    assert result["latency_ms"]["median"] >= 0.0
    # Every applied command is one the sim received, and the log holds at least 95 % of them: lcm-logger may
    # drop a few on a loaded host, as the status channels' check above allows (a CI run logged 529 of the 538
    # commands the sim applied). Capture precedes publish, so its latency is the larger.
    applied = result["applied_latency_ms"]
    n_commands = len(commands)
    assert 0.5 * n_commands <= applied["from_publish"]["count"], (n_commands, applied)
    assert n_commands >= 0.95 * applied["from_publish"]["count"], (n_commands, applied)
    assert applied["from_capture"]["count"] >= 0.9 * applied["from_publish"]["count"]
    assert 0.0 <= applied["from_publish"]["median"] <= applied["from_capture"]["median"] + 1.0


@pytest.mark.slow
def test_real_video_through_tracker_and_retarget(lcm_url, drake_models_dir):
    """The real video through tracker and retargeter: every ALLEGRO_COMMAND finite and within limits."""
    import lcm
    from drake import lcmt_allegro_command

    from synteleop.allegro_map import allegro_limits_from_model
    from synteleop_lcm import process_status_t

    video = require_shared("media/human_hand_video.mp4")
    limits = allegro_limits_from_model()
    commands, beats = [], []
    lc = lcm.LCM(lcm_url)
    lc.subscribe("ALLEGRO_COMMAND", lambda _c, data: commands.append(lcmt_allegro_command.decode(data)))

    def on_status(_c, data):
        msg = process_status_t.decode(data)
        if msg.process == "retarget":
            beats.append(dict(zip(msg.counter_names, msg.counter_values, strict=True)))

    lc.subscribe("SYNTELEOP_STATUS", on_status)
    stop = threading.Event()
    listener = threading.Thread(target=lambda: [lc.handle_timeout(50) for _ in iter(stop.is_set, True)], daemon=True)
    listener.start()
    base = [sys.executable, "-m", "synteleop.cli"]
    retarget = subprocess.Popen([*base, "retarget", "--lcm-url", lcm_url], stderr=subprocess.DEVNULL)
    tracker = None
    try:
        # The retargeting service heartbeats once it has loaded the basis and the Drake model.
        assert wait_until(lambda: bool(beats), 120), "the retargeting service never sent a heartbeat"
        frames = 240
        tracker = subprocess.run([*base, "tracker", "--video", str(video), "--lcm-url", lcm_url, "--max-frames", str(frames)],
                                 timeout=240, capture_output=True, text=True)  # fmt: skip
        assert tracker.returncode == 0, tracker.stderr[-2000:]

        # Wait until the service has accounted for every frame (answered or dropped as stale) and its answers
        # are here; if UDP lost some, the wait ends at its timeout and the count below says how many came.
        def accounted() -> bool:
            last = beats[-1]
            handled = last.get("commands", 0) + last.get("landmarks_dropped_stale", 0)
            return handled >= frames and len(commands) >= last.get("commands", 0)

        wait_until(accounted, 30)
    finally:
        stop_process(retarget)
        stop.set()
        listener.join(5)
    assert retarget.returncode == 0
    assert len(commands) >= 0.95 * frames, len(commands)
    q = np.array([c.joint_position for c in commands])
    assert q.shape[1] == 16 and np.isfinite(q).all()
    assert np.all(q >= limits.lower - 1e-12) and np.all(q <= limits.upper + 1e-12)
    # The hand moves in the video, so the fingers' targets do too.
    assert np.ptp(q[:, 2]) > 0.5
