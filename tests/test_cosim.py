"""The co-simulation end to end: four processes + lcm-logger through `synteleop up`, and the real video."""

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from .conftest import require_shared

RATES_HZ = {  # expected message rates (sim time ~ wall time when paced): (low, high)
    "IIWA_STATUS": (120, 220),
    "ALLEGRO_STATUS": (200, 360),
    "OBJECT_STATE": (60, 110),
    "IIWA_COMMAND": (80, 110),
    "HAND_LANDMARKS": (25, 32),
    "ALLEGRO_COMMAND": (20, 32),
}


def _port(lcm_url: str) -> int:
    return int(lcm_url.split(":")[-1].split("?")[0])


def _decode_log(path):
    """channel -> list of (timestamp us, decoded message); fails on any undecodable event."""
    import lcm
    from drake import lcmt_allegro_command, lcmt_allegro_status, lcmt_iiwa_command, lcmt_iiwa_status

    from synteleop_lcm import hand_angles_t, hand_landmarks_t, object_state_t, process_status_t, synergy_state_t

    types = {"IIWA_COMMAND": lcmt_iiwa_command, "IIWA_STATUS": lcmt_iiwa_status, "ALLEGRO_COMMAND": lcmt_allegro_command,
             "ALLEGRO_STATUS": lcmt_allegro_status, "OBJECT_STATE": object_state_t, "HAND_LANDMARKS": hand_landmarks_t,
             "HAND_ANGLES": hand_angles_t, "SYNERGY_STATE": synergy_state_t, "SYNTELEOP_STATUS": process_status_t}  # fmt: skip
    out = {}
    for event in lcm.EventLog(str(path), "r"):
        if event.channel in types:
            out.setdefault(event.channel, []).append((event.timestamp, types[event.channel].decode(event.data)))
    return out


@pytest.mark.slow
def test_scripted_grasp_through_synteleop_up(tmp_path, lcm_url, drake_models_dir):
    """`synteleop demo` = `synteleop up --script demo`: every channel valid, at rate; the cube lifted; clean stop."""
    cmd = [sys.executable, "-m", "synteleop.cli", "demo", "--meshcat", "off", "--lcm-port", str(_port(lcm_url)),
           "--out", str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        output, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 0, output[-3000:]
    result = json.loads(output.strip().splitlines()[-1])
    assert result["lifted"] is True, output[-3000:]
    assert "killed" not in output.lower(), output[-3000:]
    assert "arm-scripted: exited 0" in output
    for name in ("sim", "retarget", "tracker-synthetic", "logger"):
        assert f"{name}: stopped (exited with code 0)" in output, name
    messages = _decode_log(result["log"])
    for channel, (low, high) in RATES_HZ.items():
        events = messages[channel]
        stamps = np.array([t for t, _ in events]) / 1e6
        # Rate over the middle of the run (the ends include start-up and shutdown).
        inner = stamps[(stamps > stamps[0] + 2) & (stamps < stamps[-1] - 1)]
        rate = (len(inner) - 1) / (inner[-1] - inner[0])
        assert low <= rate <= high, f"{channel}: {rate:.1f} Hz not in [{low}, {high}]"
    for _, msg in messages["ALLEGRO_COMMAND"]:
        assert msg.num_joints == 16 and np.isfinite(msg.joint_position).all()
    for _, msg in messages["ALLEGRO_STATUS"]:
        assert np.isfinite(msg.joint_position_measured).all()
    assert result["latency_ms"]["median"] is not None and result["latency_ms"]["median"] < 50
    # Every applied command is one the sim received; capture precedes publish, so its latency is the larger.
    applied = result["applied_latency_ms"]
    n_commands = len(messages["ALLEGRO_COMMAND"])
    assert 0.5 * n_commands <= applied["from_publish"]["count"] <= n_commands
    assert applied["from_capture"]["count"] >= 0.9 * applied["from_publish"]["count"]
    assert 0.0 <= applied["from_publish"]["median"] <= applied["from_capture"]["median"] + 1.0 < 100.0


@pytest.mark.slow
def test_real_video_through_tracker_and_retarget(lcm_url, drake_models_dir):
    """The real video through tracker and retargeter: every ALLEGRO_COMMAND finite and within limits."""
    import lcm
    from drake import lcmt_allegro_command

    from synteleop.allegro_map import allegro_limits_from_model

    video = require_shared("media/human_hand_video.mp4")
    limits = allegro_limits_from_model()
    commands = []
    lc = lcm.LCM(lcm_url)
    lc.subscribe("ALLEGRO_COMMAND", lambda _c, data: commands.append(lcmt_allegro_command.decode(data)))
    stop = threading.Event()
    listener = threading.Thread(target=lambda: [lc.handle_timeout(50) for _ in iter(stop.is_set, True)], daemon=True)
    listener.start()
    base = [sys.executable, "-m", "synteleop.cli"]
    retarget = subprocess.Popen([*base, "retarget", "--lcm-url", lcm_url], stderr=subprocess.DEVNULL)
    tracker = None
    try:
        time.sleep(6)  # the retargeting service loads the basis and the Drake model
        frames = 240
        tracker = subprocess.run([*base, "tracker", "--video", str(video), "--lcm-url", lcm_url, "--max-frames", str(frames)],
                                 timeout=120, capture_output=True, text=True)  # fmt: skip
        assert tracker.returncode == 0, tracker.stderr[-2000:]
        time.sleep(1.0)
    finally:
        for p in (retarget,):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        stop.set()
        listener.join(5)
    assert retarget.returncode == 0
    assert len(commands) >= 0.95 * frames, len(commands)
    q = np.array([c.joint_position for c in commands])
    assert q.shape[1] == 16 and np.isfinite(q).all()
    assert np.all(q >= limits.lower - 1e-12) and np.all(q <= limits.upper + 1e-12)
    # The hand moves in the video, so the fingers' targets do too.
    assert np.ptp(q[:, 2]) > 0.5
