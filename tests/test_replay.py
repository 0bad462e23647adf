"""Replay of the golden logs: deterministic, byte-identical, reproducing what was recorded; robust reading."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

from synteleop.channels import Channels
from synteleop.retarget_core import RetargetConfig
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


def golden_sim_channels(recorded) -> list[str]:
    """The SIM_OUT channels a golden log has; only CONTACT_SUMMARY may be missing (the goldens predate it)."""
    present, absent = replay.recorded_channels(recorded, replay.SIM_OUT)
    assert set(absent) <= {replay.CONTACT_SUMMARY}, absent
    return present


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
    # The golden logs were recorded on another CPU: within replay.CROSS_HOST_TOLERANCE (its comment says why).
    assert_same_streams(recorded, result.events, replay.RETARGET_OUT, tolerances=replay.CROSS_HOST_TOLERANCE)


def test_a_changed_map_constant_fails_the_golden_comparison(drake_models_dir, tmp_path):
    """The cross-host tolerance still catches a real change: one gain of the map 1 + 1e-6 instead of 1."""
    path = golden("postures.lcmlog")
    recorded, _ = logio.read_log(path)
    published = (resources.files("synteleop.config") / "allegro_map.yaml").read_text()
    changed = tmp_path / "map.yaml"
    changed.write_text(
        published.replace("joint_1:  {source: index_mcp, gain: 1.0,", "joint_1:  {source: index_mcp, gain: 1.000001,")
    )
    assert changed.read_text() != published
    result = replay.replay_file(path, "retarget", retarget_config=RetargetConfig(map_file=str(changed)))
    (command,) = replay.compare_events(
        recorded, result.events, [replay.ALLEGRO_COMMAND], tolerances=replay.CROSS_HOST_TOLERANCE
    )
    assert command.matched > 0 and not command.ok, command.describe()
    assert [d.field for d in command.diffs] == ["joint_position"], command.describe()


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


# Another CPU's code paths on this one: glibc's and OpenBLAS's FMA, AVX2 and AVX-512 kernels masked. Every host
# of this project's machines (Intel Xeon, AMD EPYC) has FMA, so the replay then takes other paths than natively.
OTHER_CPU_PATHS = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX512F,-AVX512DQ,-AVX512VL,-AVX2,-FMA",
                   "OPENBLAS_CORETYPE": "Sandybridge"}  # fmt: skip


@pytest.mark.slow
def test_sim_replay_of_the_cube_grasp_matches_the_recording_on_other_cpu_paths(drake_models_dir, tmp_path):
    path = golden("cube_grasp.lcmlog")
    recorded, _ = logio.read_log(path)
    native = replay.replay_file(path, "sim", tmp_path / "native.lcmlog")
    channels = golden_sim_channels(recorded)
    comparisons = assert_same_streams(recorded, native.events, channels, tolerances=replay.CROSS_HOST_TOLERANCE)
    other = tmp_path / "other.lcmlog"
    argv = [sys.executable, "-m", "synteleop.cli", "replay", str(path), "--through", "sim", "--out", str(other),
            "--compare", "--cross-host", "--json"]  # fmt: skip
    run = subprocess.run(argv, env={**os.environ, **OTHER_CPU_PATHS}, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    compare = summary["compare"]
    assert set(compare) == set(channels) and all(c["ok"] for c in compare.values()), compare
    # A channel the recording lacks is named as not compared, never listed as passed.
    assert summary["not_compared"] == [c for c in replay.SIM_OUT if c not in channels]
    for channel in summary["not_compared"]:
        assert f"{channel}: not in the recorded log, not compared" in run.stdout
    # The tolerance was exercised: at least one of the two replays differs from the recording in its last bits
    # (here, on the recording's Intel host, the masked one: libm's FMA paths; on another host the native one).
    native_max = max(c.max_error for c in comparisons)
    assert max(native_max, *(c["max_error"] for c in compare.values())) > 0.0, (native_max, compare)
    # The log is not trivial: the cube was lifted.
    decoder = logio.Decoder()
    z = [decoder.decode(e).position[0][2] for e in native.events if e.channel == replay.OBJECT_STATE]
    assert z[-1] - z[0] > 0.15


@pytest.mark.slow
def test_a_1e6_rad_change_of_one_joint_target_fails_the_golden_comparison(drake_models_dir):
    """One Allegro target of one command, mid-grasp, moved by 1e-6 rad: the status comparison catches it."""
    from drake import lcmt_allegro_command

    events, _ = logio.read_log(golden("cube_grasp.lcmlog"))
    commands = [i for i, e in enumerate(events) if e.channel == replay.ALLEGRO_COMMAND]
    i = commands[len(commands) // 2]
    msg = lcmt_allegro_command.decode(events[i].data)
    msg.joint_position = [q + (1e-6 if j == 1 else 0.0) for j, q in enumerate(msg.joint_position)]
    events[i] = logio.Event(events[i].timestamp, events[i].channel, msg.encode())
    out, _ = replay.replay_events(events, "sim", decoder=logio.Decoder())
    comparisons = {c.channel: c for c in replay.compare_events(events, out, replay.SIM_OUT,
                                                               tolerances=replay.CROSS_HOST_TOLERANCE)}  # fmt: skip
    hand = comparisons[replay.ALLEGRO_STATUS]
    assert hand.matched > 0 and not hand.ok, hand.describe()
    moved = {d.field: d.max_error for d in hand.diffs}
    assert moved["joint_position_commanded"] == pytest.approx(1e-6, rel=1e-6), hand.describe()
    assert moved["joint_position_measured"] > 100 * replay.CROSS_HOST_TOLERANCE[replay.ALLEGRO_STATUS], hand.describe()


@pytest.mark.slow
def test_pipeline_replay_of_the_cube_grasp_reproduces_everything(drake_models_dir, tmp_path):
    path = golden("cube_grasp.lcmlog")
    recorded, _ = logio.read_log(path)
    outs = [tmp_path / "a.lcmlog", tmp_path / "b.lcmlog"]
    for out in outs:
        result = replay.replay_file(path, "pipeline", out)
        assert result.sim_time_s == pytest.approx(8.5)
        channels = list(replay.RETARGET_OUT) + golden_sim_channels(recorded)
        assert_same_streams(recorded, result.events, channels, tolerances=replay.CROSS_HOST_TOLERANCE)
    # On one host, twice the same bytes (tolerance 0).
    assert outs[0].read_bytes() == outs[1].read_bytes()


def test_every_sim_status_channel_has_its_diagram_port(drake_models_dir):
    """What replay_sim and the golden recorder sample: one diagram output port per SIM_OUT channel."""
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.server import build_simulation
    from synteleop_lcm import contact_summary_t

    server = build_simulation(load_sim_config(replay.DEFAULT_SIM_CONFIG))
    ports = replay.status_output_ports(server)
    assert list(ports) == list(replay.SIM_OUT)
    msg = ports[replay.CONTACT_SUMMARY].Eval(server.context)
    assert isinstance(msg, contact_summary_t) and list(msg.object) == ["cube"]
    assert Channels().types()[replay.CONTACT_SUMMARY] == "synteleop_lcm.contact_summary_t"


def test_compare_names_a_channel_the_recording_lacks(drake_models_dir, tmp_path, capsys):
    """An old log without one of the stage's outputs: the others are compared, the missing one is reported as
    not compared (printed and in the JSON), never as passed."""
    from synteleop import cli

    events, _ = logio.read_log(golden("postures.lcmlog"))
    old = logio.write_log(tmp_path / "old.lcmlog", [e for e in events if e.channel != replay.SYNERGY_STATE])
    assert cli.main(["replay", str(old), "--through", "retarget", "--compare", "--cross-host", "--json"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads(printed.strip().splitlines()[-1])
    assert summary["not_compared"] == [replay.SYNERGY_STATE]
    assert set(summary["compare"]) == {replay.ALLEGRO_COMMAND, replay.HAND_ANGLES}
    assert all(c["ok"] for c in summary["compare"].values()), summary
    assert "SYNERGY_STATE: not in the recorded log, not compared" in printed


def _contact_events(forces: list[float]) -> list:
    """CONTACT_SUMMARY events, one per thumb force [N] (index 0.5 N), every 10 ms."""
    from synteleop.sim.lcm_interface import contact_summary_message
    from synteleop.sim.measures import HandContacts

    events = []
    for i, thumb in enumerate(forces):
        contacts = {"cube": HandContacts(("link_15", "link_3"), {"index": 0.5, "thumb": thumb})}
        events.append(
            logio.Event(10_000 * i, replay.CONTACT_SUMMARY, contact_summary_message(10_000 * i, contacts).encode())
        )
    return events


def test_a_changed_contact_summary_fails_the_comparison():
    recorded = _contact_events([1.0, 1.2, 1.4, 1.6])
    (same,) = replay.compare_events(recorded, _contact_events([1.0, 1.2, 1.4 + 1e-12, 1.6]), [replay.CONTACT_SUMMARY],
                                    tolerances=replay.CROSS_HOST_TOLERANCE)  # fmt: skip
    assert same.ok and same.matched == 4, same.describe()
    (changed,) = replay.compare_events(recorded, _contact_events([1.0, 1.2, 1.4 + 1e-6, 1.6]), [replay.CONTACT_SUMMARY],
                                       tolerances=replay.CROSS_HOST_TOLERANCE)  # fmt: skip
    assert not changed.ok, changed.describe()
    assert {d.field for d in changed.diffs} == {"normal_force", "total_normal_force"}, changed.describe()
    assert changed.diffs[0].first_index == 2
    (lost,) = replay.compare_events(recorded, [], [replay.CONTACT_SUMMARY])
    assert not lost.ok and lost.missing == 4


@pytest.mark.slow
def test_a_log_with_contact_summary_is_compared_on_it(drake_models_dir, tmp_path, capsys):
    """The golden cube grasp with CONTACT_SUMMARY added at its status times (what a re-recording writes): the
    replay compares that channel too, a 1e-6 N change of one force fails, and the grasp is in it."""
    from synteleop import cli

    recorded, _ = logio.read_log(golden("cube_grasp.lcmlog"))
    first = replay.replay_file(golden("cube_grasp.lcmlog"), "sim")
    status_times = {e.timestamp for e in recorded if e.channel == replay.OBJECT_STATE}
    contacts = [e for e in first.events if e.channel == replay.CONTACT_SUMMARY and e.timestamp in status_times]
    assert len(contacts) == len(status_times)
    new = logio.write_log(tmp_path / "new.lcmlog", replay.merge_events(recorded, contacts))
    out = tmp_path / "out.lcmlog"
    argv = ["replay", str(new), "--through", "sim", "--out", str(out), "--compare", "--cross-host", "--json"]
    assert cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["not_compared"] == [] and set(summary["compare"]) == set(replay.SIM_OUT)
    assert summary["compare"][replay.CONTACT_SUMMARY]["ok"], summary

    decoder = logio.Decoder()
    messages = [decoder.decode(e) for e in contacts]
    last = messages[-1]
    assert last.grasped[0] and "thumb" in last.digits[0] and last.total_normal_force[0] > 1.0, last.digits
    assert not messages[0].grasped[0] and messages[0].num_digits[0] == 0

    # One force of one message moved by 1e-6 N: the comparison catches it.
    i = next(k for k, m in enumerate(messages) if m.total_normal_force[0] > 1.0)
    thumb = list(messages[i].normal_force[0])
    thumb[3] += 1e-6
    messages[i].normal_force = [thumb]
    changed = [logio.Event(e.timestamp, e.channel, m.encode()) for e, m in zip(contacts, messages, strict=True)]
    replayed, _ = logio.read_log(out)
    (comparison,) = replay.compare_events(changed, replayed, [replay.CONTACT_SUMMARY],
                                          tolerances=replay.CROSS_HOST_TOLERANCE)  # fmt: skip
    assert not comparison.ok and [d.field for d in comparison.diffs] == ["normal_force"], comparison.describe()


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
