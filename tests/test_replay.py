"""Replay of the golden logs: deterministic, byte-identical, reproducing what was recorded; robust reading."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from synteleop.tools import logio, replay

GOLDEN = Path(__file__).resolve().parent / "golden"
RETARGET_LOGS = ["postures.lcmlog", "video_landmarks.lcmlog"]


def golden(name: str) -> Path:
    """A committed golden log (missing is a failure: they are part of the repository)."""
    path = GOLDEN / name
    assert path.exists(), f"{path} is missing (re-record: synteleop replay --record-golden tests/golden)"
    return path


def assert_same_streams(expected, actual, channels, **kwargs):
    comparisons = replay.compare_events(expected, actual, channels, **kwargs)
    assert all(c.matched > 0 for c in comparisons), "\n".join(c.describe() for c in comparisons)
    assert all(c.ok for c in comparisons), "\n".join(c.describe() for c in comparisons)
    return comparisons


def test_golden_set_is_small():
    sizes = {p.name: p.stat().st_size for p in GOLDEN.glob("*.lcmlog")}
    assert {"postures.lcmlog", "cube_grasp.lcmlog"} <= set(sizes)
    assert sum(sizes.values()) < 1.5e6, sizes
    for name in sizes:
        events, report = logio.read_log(GOLDEN / name)
        assert report.clean and events, (name, report)


@pytest.mark.parametrize("name", RETARGET_LOGS)
def test_retarget_replay_reproduces_the_recorded_streams(drake_models_dir, name):
    path = golden(name)
    recorded, _ = logio.read_log(path)
    result = replay.replay_file(path, "retarget")
    assert not result.problems()
    # The golden logs may have been recorded on another CPU: numpy's BLAS kernels and libm pick code paths by
    # CPU, so the last bits of a float64 can differ (up to 3.2e-15 measured between two x86-64 hosts). Any
    # change of behaviour is far larger than 1e-12; on one machine replays are bit-identical (the test below).
    assert_same_streams(
        recorded, result.events, replay.RETARGET_OUT, tolerances=dict.fromkeys(replay.RETARGET_OUT, 1e-12)
    )


@pytest.mark.parametrize("name", RETARGET_LOGS)
def test_retarget_replay_twice_gives_identical_bytes(drake_models_dir, tmp_path, name):
    from synteleop import cli

    path = golden(name)
    outs = [tmp_path / "a.lcmlog", tmp_path / "b.lcmlog"]
    for out in outs:
        assert cli.main(["replay", str(path), "--through", "retarget", "--out", str(out)]) == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()
    assert outs[0].stat().st_size > 10_000


def test_postures_log_exercises_mode_change_and_tracking_loss(drake_models_dir):
    result = replay.replay_file(golden("postures.lcmlog"), "retarget")
    counters = result.counters
    assert counters["mode_changes"] == 1
    assert counters["state_tracking"] > 50 and counters["state_holding"] > 0 and counters["state_easing"] > 0
    decoder = logio.Decoder()
    ks = {decoder.decode(e).k for e in result.events if e.channel == replay.SYNERGY_STATE}
    assert ks == {0, 2}


@pytest.mark.slow
def test_sim_replay_of_the_cube_grasp_is_bit_identical_and_reproducible(drake_models_dir, tmp_path):
    from synteleop import cli

    path = golden("cube_grasp.lcmlog")
    recorded, _ = logio.read_log(path)
    outs = [tmp_path / "a.lcmlog", tmp_path / "b.lcmlog"]
    for out in outs:
        assert cli.main(["replay", str(path), "--through", "sim", "--out", str(out)]) == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()
    replayed, report = logio.read_log(outs[0])
    assert report.clean
    # Tolerance 0: the same commands at the same sim times give bit-identical status.
    assert_same_streams(recorded, replayed, replay.SIM_OUT)
    # The log is not trivial: the cube was lifted.
    decoder = logio.Decoder()
    z = [decoder.decode(e).position[0][2] for e in replayed if e.channel == replay.OBJECT_STATE]
    assert z[-1] - z[0] > 0.15


@pytest.mark.slow
def test_pipeline_replay_of_the_cube_grasp_reproduces_everything(drake_models_dir, tmp_path):
    path = golden("cube_grasp.lcmlog")
    recorded, _ = logio.read_log(path)
    outs = [tmp_path / "a.lcmlog", tmp_path / "b.lcmlog"]
    for out in outs:
        result = replay.replay_file(path, "pipeline", out)
        assert result.sim_time_s == pytest.approx(8.5)
        assert_same_streams(recorded, result.events, replay.RETARGET_OUT + replay.SIM_OUT)
    assert outs[0].read_bytes() == outs[1].read_bytes()


def _event_bytes(timestamp: int, channel: str, data: bytes, number: int = 0) -> bytes:
    ch = channel.encode()
    return struct.pack(">IqqII", logio.SYNC, number, timestamp, len(ch), len(data)) + ch + data


def test_damaged_log_is_reported_and_skipped_never_fatal(drake_models_dir, tmp_path, capsys):
    from synteleop import cli

    path = golden("postures.lcmlog")
    events, _ = logio.read_log(path)
    landmarks = [e for e in events if e.channel in (replay.LANDMARKS, replay.MODE)]
    bad = landmarks[10]
    damaged = bytearray()
    for i, event in enumerate(landmarks):
        if event is bad:
            # A message that fails to decode: the right fingerprint, then too few bytes.
            damaged += _event_bytes(event.timestamp, event.channel, event.data[:40], i)
            # An unknown channel with a type nobody knows.
            damaged += _event_bytes(event.timestamp, "SOMEONE_ELSES", b"\x01" * 8 + b"payload", i)
            # Bytes that are no event at all (a damaged header), then the stream resumes.
            damaged += b"\x00garbage\x00" * 3
            continue
        damaged += logio.encode_events([event])
    # A truncated tail: the last event cut in the middle.
    last = _event_bytes(events[-1].timestamp, replay.LANDMARKS, landmarks[0].data)
    damaged += last[: len(last) // 2]
    damaged_path = tmp_path / "damaged.lcmlog"
    damaged_path.write_bytes(bytes(damaged))

    got, report = logio.read_log(damaged_path)
    assert report.truncated_tail_bytes == len(last) // 2
    assert report.skipped_bytes == len(b"\x00garbage\x00") * 3
    assert len(got) == len(landmarks) + 1

    out = tmp_path / "out.lcmlog"
    assert cli.main(["replay", str(damaged_path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "truncated tail" in printed and "damaged data" in printed
    assert "HAND_LANDMARKS: 1 events skipped (decode error)" in printed
    assert "SOMEONE_ELSES: 1 events skipped (unknown type)" in printed
    # Every other landmarks message was retargeted.
    n_landmarks = sum(e.channel == replay.LANDMARKS for e in landmarks)
    replayed, _ = logio.read_log(out)
    assert sum(e.channel == replay.ALLEGRO_COMMAND for e in replayed) == n_landmarks - 1


def test_lcm_eventlog_reads_what_we_write(tmp_path):
    import lcm

    events, _ = logio.read_log(golden("postures.lcmlog"))
    path = logio.write_log(tmp_path / "copy.lcmlog", events)
    assert path.read_bytes() == golden("postures.lcmlog").read_bytes()
    log = lcm.EventLog(str(path), "r")
    try:
        read = [(e.timestamp, e.channel, e.data) for e in log]
    finally:
        log.close()
    assert read == [(e.timestamp, e.channel, e.data) for e in events]


@pytest.mark.slow
def test_realtime_replay_through_the_retarget_process(drake_models_dir, tmp_path, lcm_url):
    """The real process and lcm-logplayer (a 3 s log, about 7 s): what it published equals the deterministic replay."""
    path = golden("video_landmarks.lcmlog")
    out = tmp_path / "realtime.lcmlog"
    result = replay.replay_realtime(path, "retarget", out, speed=1.0, url=lcm_url, timeout_s=60.0)
    assert result["player_exit_code"] == 0, result
    live, report = logio.read_log(out)
    commands = [e for e in live if e.channel == replay.ALLEGRO_COMMAND]
    inputs, _ = logio.read_log(path)
    n_landmarks = sum(e.channel == replay.LANDMARKS for e in inputs)
    assert len(commands) > 0.8 * n_landmarks, (len(commands), n_landmarks)
    # The live process may drop a stale message; replaying exactly the landmarks it answered
    # reproduces its commands bit for bit (HAND_ANGLES/SYNERGY_STATE except their wall-clock utime).
    answered = [e for e in inputs if e.channel in (replay.LANDMARKS, replay.MODE)] + commands
    expected, _ = replay.replay_retarget(answered, logio.Decoder(), only_answered=True)
    assert_same_streams(expected, live, replay.RETARGET_OUT)
