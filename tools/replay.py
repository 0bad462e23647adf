"""`synteleop replay LOG [--through retarget|sim|pipeline] [--out NEW_LOG]`: a recorded log through a stage.

Two ways:

- **deterministic** (default): the same process code, driven from the log in
  sim time, with no wall clock anywhere. `--through retarget` feeds every
  HAND_LANDMARKS (and TELEOP_MODE) event, in log order, to the retargeting
  process's own `RetargetProcess` (its handlers and `process_pending`, with a
  runtime that collects what it publishes instead of a socket), and writes
  ALLEGRO_COMMAND, HAND_ANGLES and SYNERGY_STATE with the input event's
  timestamp. The live process stamps HAND_ANGLES/SYNERGY_STATE utime with the
  wall clock; the replay sets it to the message's landmarks_utime (every other
  field is the process's). `--through sim` applies IIWA_COMMAND and
  ALLEGRO_COMMAND at their utime to `build_simulation(command_source="queue")`
  and writes IIWA_STATUS, ALLEGRO_STATUS, OBJECT_STATE and CONTACT_SUMMARY
  evaluated from the diagram's status senders at the times the log recorded
  them (or, with none recorded or with --status-period, on a fixed grid). `--through
  pipeline` is both: landmarks -> retarget -> sim, IIWA_COMMAND from the log.
  The same log and package versions give byte-identical output files.
- **realtime** (`--realtime [--speed S]`): real processes, as a user would run
  them: the stage's process(es) and lcm-logger on an isolated host-local LCM
  URL, the log played with `lcm-logplayer -s S -e REGEX`; the output is what
  lcm-logger recorded (wall-clock timestamps, not byte-reproducible), plus the
  processes' SYNTELEOP_STATUS heartbeats (their counters show stale drops).

Time bases for the simulation: logs written in sim time (synteleop.tools.deterministic,
this tool) have utimes from 0 and are applied as they are. A log recorded live
(utimes are wall-clock microseconds, > 1e12) is mapped to sim time relative to
its first command: t_sim = (utime - first command utime) * 1e-6 s, and the
output is shifted back by the same offset. The robot starts from the first
recorded IIWA_STATUS/ALLEGRO_STATUS (position and velocity measured) when the
log has one at or before its first command, else from the first commands;
objects start where the scene puts them, or at the first OBJECT_STATE.

`--compare` compares every output channel the recorded log has; one it does
not have (a log older than CONTACT_SUMMARY) is printed and listed in the JSON
as `not_compared`, never counted as a pass.

A truncated tail, damaged bytes, unknown channels and messages that fail to
decode are counted, reported and skipped; they never abort the replay. Logs
are read, and replayed, on the default channel names (synteleop.channels).

    synteleop replay tests/golden/cube_grasp.lcmlog --through sim --out /tmp/sim.lcmlog --compare
    synteleop replay tests/golden/postures.lcmlog --realtime --speed 1
    synteleop replay --record-golden tests/golden

The golden logs are test data of a checkout (tests/golden), not part of the
installed package: the command replays any log it is given, and
`--record-golden DIR` writes them anywhere (their simulation scene, the demo's,
is packaged).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from synteleop.channels import ENV_VAR, Channels, message_utime
from synteleop.lcm_url import private_lcm_url
from synteleop.sim.config import DEMO_CONFIG_PATH, LcmConfig

from .logio import Decoder, Event, ReadReport, read_log, write_log

log = logging.getLogger("synteleop.replay")

STAGES = ("retarget", "sim", "pipeline")
CHANNELS = Channels()
LANDMARKS, MODE = CHANNELS.hand_landmarks, CHANNELS.teleop_mode
ALLEGRO_COMMAND, IIWA_COMMAND = CHANNELS.allegro_command, CHANNELS.iiwa_command
HAND_ANGLES, SYNERGY_STATE = CHANNELS.hand_angles, CHANNELS.synergy_state
IIWA_STATUS, ALLEGRO_STATUS, OBJECT_STATE = CHANNELS.iiwa_status, CHANNELS.allegro_status, CHANNELS.object_state
CONTACT_SUMMARY = CHANNELS.contact_summary
RETARGET_OUT = (ALLEGRO_COMMAND, HAND_ANGLES, SYNERGY_STATE)
SIM_OUT = (IIWA_STATUS, ALLEGRO_STATUS, OBJECT_STATE, CONTACT_SUMMARY)
STAGE_INPUTS = {
    "retarget": (LANDMARKS, MODE),
    "sim": (IIWA_COMMAND, ALLEGRO_COMMAND),
    "pipeline": (LANDMARKS, MODE, IIWA_COMMAND),
}
STAGE_OUTPUTS = {"retarget": RETARGET_OUT, "sim": SIM_OUT, "pipeline": RETARGET_OUT + SIM_OUT}
# A comparison with a log recorded on another machine allows, per field, this max |replayed - recorded| (in the
# field's unit: rad, rad/s, N m, m, N). numpy's BLAS, libm and Drake pick CPU-specific code paths (FMA, AVX2,
# AVX-512), so the last bits differ between hosts, and a contact trial carries them along without growing them.
# Measured on the golden logs: up to 3.2e-15 in the retarget streams (two Intel hosts); in the cube grasp's status
# 4.9e-13 N m (iiwa torques, an AMD EPYC host against the Intel recording) and 4.8e-13 N m with this Intel host's
# FMA/AVX2/AVX-512 paths masked; in its CONTACT_SUMMARY 2.7e-13 N (normal forces, same masked paths against native).
# A real change is larger by far: a 1e-6 rad change of one Allegro joint target, or of
# one map constant, is caught (tests/test_replay.py). On one host replays are byte-identical, tolerance 0.
CROSS_HOST_TOLERANCE = {**dict.fromkeys(RETARGET_OUT, 1e-12), **dict.fromkeys(SIM_OUT, 1e-9)}
# utimes below this are sim time [us]; above, wall-clock time (1e12 us = 11.6 days after the epoch).
SIM_TIME_LIMIT_US = 10**12
DEFAULT_SIM_CONFIG = DEMO_CONFIG_PATH  # the golden cube grasp's scene


@dataclasses.dataclass
class ReplayResult:
    events: list[Event]
    read: ReadReport
    decoder: Decoder
    counters: Counter
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0

    def problems(self) -> list[str]:
        return self.read.problems() + self.decoder.stats.problems()


# Retargeting -----------------------------------------------------------------------------------


class _CollectingLcm:
    """What RetargetProcess needs of an lcm.LCM: subscribe and publish (collected, never sent)."""

    def __init__(self):
        self.handlers: dict[str, object] = {}
        self.published: list[tuple[str, bytes]] = []

    def subscribe(self, channel, handler):
        self.handlers[channel] = handler

    def publish(self, channel, data):
        self.published.append((channel, bytes(data)))


class _ReplayRuntime:
    """A ProcessRuntime without a socket, clock or heartbeat (the parts RetargetProcess uses)."""

    def __init__(self):
        self.lcm = _CollectingLcm()
        self.channels = CHANNELS
        self.counters: Counter = Counter()
        self.state = "replay"

    def count(self, key: str, n: int = 1, *, warn: str | None = None) -> None:
        self.counters[key] += n

    def decode(self, message_type, data: bytes, channel: str):
        try:
            return message_type.decode(data)
        except Exception:  # noqa: BLE001 - as ProcessRuntime.decode: counted, never fatal
            self.count(f"{channel}_rejected_decode")
            return None


class RetargetReplay:
    """The retargeting process's code, fed one log event at a time."""

    def __init__(self, config=None):
        from synteleop.processes.retarget import RetargetProcess, build_core
        from synteleop.retarget_core import RetargetConfig

        self.config = config or RetargetConfig()
        self.rt = _ReplayRuntime()
        self.process = RetargetProcess(self.rt, build_core(self.config))

    def feed(self, event: Event, only_utimes: set[int] | None = None) -> list[Event]:
        """Outputs (with the input's timestamp) of one HAND_LANDMARKS or TELEOP_MODE event."""
        from synteleop_lcm import hand_angles_t, synergy_state_t

        handler = self.rt.lcm.handlers.get(event.channel)
        if handler is None:
            return []
        if only_utimes is not None and event.channel == LANDMARKS:
            utime = message_utime(event.data)
            if utime not in only_utimes:
                self.rt.count("landmarks_skipped_unanswered")
                return []
        handler(event.channel, event.data)
        self.process.process_pending()
        out = []
        for channel, data in self.rt.lcm.published:
            if channel in (HAND_ANGLES, SYNERGY_STATE):
                # The live process stamps these with the wall clock; the replay uses the landmarks' utime.
                cls = hand_angles_t if channel == HAND_ANGLES else synergy_state_t
                msg = cls.decode(data)
                msg.utime = msg.landmarks_utime
                data = msg.encode()
            out.append(Event(event.timestamp, channel, data))
        self.rt.lcm.published.clear()
        return out


def replay_retarget(
    events: list[Event], decoder: Decoder, config=None, *, only_answered: bool = False
) -> tuple[list[Event], Counter]:
    """HAND_LANDMARKS/TELEOP_MODE events -> ALLEGRO_COMMAND, HAND_ANGLES, SYNERGY_STATE events.

    only_answered: feed only the landmarks the log has an ALLEGRO_COMMAND for (a live
    process drops stale landmarks; this reproduces what it really processed).
    """
    stage = RetargetReplay(config)
    only = None
    if only_answered:
        only = {m.utime for e in events if e.channel == ALLEGRO_COMMAND and (m := decoder.decode(e)) is not None}
    out: list[Event] = []
    for event in events:
        if event.channel not in (LANDMARKS, MODE):
            continue
        if decoder.decode(event) is None:  # counted by the decoder, skipped
            continue
        out.extend(stage.feed(event, only))
    return out, stage.rt.counters


# Simulation -----------------------------------------------------------------------------------


def _sim_commands(events: list[Event], decoder: Decoder, offset_us: int) -> list[tuple[str, object]]:
    commands = []
    for event in events:
        if event.channel in (IIWA_COMMAND, ALLEGRO_COMMAND):
            msg = decoder.decode(event)
            if msg is None:
                continue
            msg.utime = int(msg.utime) - offset_us
            if msg.utime < 0:
                continue
            commands.append((event.channel, msg))
    return commands


def time_offset_us(events: list[Event], decoder: Decoder, channels=(IIWA_COMMAND, ALLEGRO_COMMAND, LANDMARKS)) -> int:
    """0 for a sim-time log; the first command's (or landmarks') utime for a wall-clock log."""
    first = None
    for event in events:
        if event.channel in channels and len(event.data) >= 16:
            utime = message_utime(event.data)
            first = utime if first is None else min(first, utime)
    return first if first is not None and first >= SIM_TIME_LIMIT_US else 0


def _initial_state(server, events, decoder, offset_us, commands):
    """Set the robot (and objects) to the log's initial state; returns a description."""
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform

    from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES

    t_first = min((m.utime for _, m in commands), default=0)
    first: dict[str, object] = {}
    for event in events:
        if event.channel in SIM_OUT and event.channel not in first:
            msg = decoder.decode(event)
            if msg is not None and msg.utime - offset_us <= t_first:
                first[event.channel] = msg
    plant, ctx = server.plant, server.plant_context
    source = {}
    for status, command, names in ((IIWA_STATUS, IIWA_COMMAND, IIWA_JOINT_NAMES),
                                   (ALLEGRO_STATUS, ALLEGRO_COMMAND, ALLEGRO_JOINT_NAMES)):  # fmt: skip
        if status in first:
            q, v = first[status].joint_position_measured, first[status].joint_velocity_estimated
            source[status] = "status"
        else:
            cmd = next((m for c, m in commands if c == command), None)
            if cmd is None:
                source[status] = "scene default"
                continue
            q, v = cmd.joint_position, [0.0] * len(names)
            source[status] = "first command"
        for name, qi, vi in zip(names, q, v, strict=True):
            joint = plant.GetJointByName(name)
            joint.set_angle(ctx, float(qi))
            joint.set_angular_rate(ctx, float(vi))
    if OBJECT_STATE in first:
        msg = first[OBJECT_STATE]
        for i, name in enumerate(msg.name):
            body = server.handles.object_bodies.get(name)
            if body is None:
                continue
            X = RigidTransform(Quaternion(np.array(msg.quaternion[i])), np.array(msg.position[i]))
            now = server.object_pose(name)
            if not X.IsNearlyEqualTo(now, 1e-12):
                plant.SetFreeBodyPose(ctx, body, X)
                source[f"object {name}"] = "object state"
    server.simulator.Initialize()
    return source


def status_output_ports(server) -> dict:
    """Each SIM_OUT channel -> the diagram output port of `server` that carries its message."""
    from synteleop.sim.server import status_ports

    return {channel: server.diagram.GetOutputPort(port) for channel, port in status_ports(LcmConfig()).items()}


def replay_sim(
    events: list[Event],
    decoder: Decoder,
    sim_config=None,
    *,
    commands: list[tuple[str, object]] | None = None,
    status_period_s: float | None = None,
    tail_s: float = 0.0,
) -> tuple[list[Event], dict]:
    """Commands of the log (or `commands`, utime in sim time) through the simulation -> status events."""
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.server import build_simulation

    config = sim_config if sim_config is not None else load_sim_config(DEFAULT_SIM_CONFIG)
    offset = time_offset_us(events, decoder)
    if commands is None:
        commands = _sim_commands(events, decoder, offset)
    commands = sorted(commands, key=lambda cm: cm[1].utime)
    server = build_simulation(config, command_source="queue")
    start = _initial_state(server, events, decoder, offset, commands)

    # When to sample each status channel [us, sim time].
    recorded: dict[str, list[int]] = {c: [] for c in SIM_OUT}
    if status_period_s is None:
        for event in events:
            if event.channel in SIM_OUT and len(event.data) >= 16:
                utime = message_utime(event.data) - offset
                if utime >= 0:
                    recorded[event.channel].append(utime)
    end_us = max([m.utime for _, m in commands] + [max(v) for v in recorded.values() if v] + [0])
    end_us += int(round(tail_s * 1e6))
    lc = config.lcm
    periods = {IIWA_STATUS: lc.iiwa_status_period, ALLEGRO_STATUS: lc.allegro_status_period,
               OBJECT_STATE: lc.object_state_period, CONTACT_SUMMARY: lc.contact_summary_period}  # fmt: skip
    schedule: dict[int, list[str]] = {}
    for channel in SIM_OUT:
        times = recorded[channel]
        if not times:
            period = status_period_s or periods[channel]
            n = int(np.floor(end_us * 1e-6 / period + 1e-9)) + 1
            times = [int(round(i * period * 1e6)) for i in range(n)]
        for t in sorted(set(times)):
            schedule.setdefault(t, []).append(channel)

    ports = status_output_ports(server)
    out: list[Event] = []
    i = 0
    wall0 = time.perf_counter()
    for t_us in sorted(schedule):
        batch = []
        while i < len(commands) and commands[i][1].utime <= t_us:
            batch.append(commands[i])
            i += 1
        server.advance_to(t_us * 1e-6, batch)
        for channel in SIM_OUT:
            if channel in schedule[t_us]:
                msg = ports[channel].Eval(server.context)
                out.append(Event(t_us + offset, channel, msg.encode()))
    if i < len(commands):
        server.advance_to(commands[-1][1].utime * 1e-6, commands[i:])
    wall = time.perf_counter() - wall0
    info = {"offset_us": offset, "initial_state": start, "sim_time_s": server.time, "wall_time_s": wall,
            "commands": len(commands), "counters": server.counters()}  # fmt: skip
    return out, info


def replay_events(events: list[Event], through: str, *, decoder: Decoder, retarget_config=None, sim_config=None,
                  status_period_s: float | None = None, only_answered: bool = False) -> tuple[list[Event], dict]:  # fmt: skip
    """Deterministic replay of events through a stage; returns (output events in time order, info)."""
    if through not in STAGES:
        raise ValueError(f"through must be one of {STAGES}")
    info: dict = {}
    out: list[Event] = []
    wall0 = time.perf_counter()
    # Events of no known type (another project's channels, damaged fingerprints) are counted and dropped.
    known = []
    for event in events:
        if decoder.type_of(event) is None:
            decoder.stats.unknown[event.channel] += 1
        else:
            known.append(event)
    events = known
    if through in ("retarget", "pipeline"):
        out, counters = replay_retarget(events, decoder, retarget_config, only_answered=only_answered)
        info["retarget_counters"] = dict(sorted(counters.items()))
    if through in ("sim", "pipeline"):
        if through == "pipeline":
            offset = time_offset_us(events, decoder)
            # The retargeted commands (utime = landmarks utime) plus the log's arm commands.
            arm = [cm for cm in _sim_commands(events, decoder, offset) if cm[0] == IIWA_COMMAND]
            hand = _sim_commands(out, decoder, offset)
            commands = arm + [cm for cm in hand if cm[0] == ALLEGRO_COMMAND]
            status, sim_info = replay_sim(
                events, decoder, sim_config, commands=commands, status_period_s=status_period_s
            )
        else:
            status, sim_info = replay_sim(events, decoder, sim_config, status_period_s=status_period_s)
        info["sim"] = sim_info
        out = merge_events(out, status)
    info["wall_time_s"] = time.perf_counter() - wall0
    return out, info


def merge_events(first: list[Event], second: list[Event]) -> list[Event]:
    """Merge two time-ordered event lists by timestamp (first's events before second's at equal times)."""
    keyed = [(e.timestamp, 0, i, e) for i, e in enumerate(first)] + [
        (e.timestamp, 1, i, e) for i, e in enumerate(second)
    ]
    keyed.sort(key=lambda k: k[:3])
    return [k[3] for k in keyed]


def replay_file(path, through: str, out_path=None, **kwargs) -> ReplayResult:
    """Read a log (robustly), replay it, write the output log when out_path is given."""
    events, report = read_log(path)
    decoder = Decoder()
    out, info = replay_events(events, through, decoder=decoder, **kwargs)
    if out_path is not None:
        write_log(out_path, out)
    result = ReplayResult(out, report, decoder, Counter(info.get("retarget_counters", {})))
    result.wall_time_s = info["wall_time_s"]
    result.sim_time_s = info.get("sim", {}).get("sim_time_s", 0.0)
    result.info = info  # type: ignore[attr-defined]
    return result


# Comparison ----------------------------------------------------------------------------------


@dataclasses.dataclass
class FieldDiff:
    channel: str
    field: str
    first_index: int  # index (in the expected stream) of the first differing message
    first_utime: int
    max_error: float  # max |a - b| over all matched messages (inf for a non-numeric mismatch)
    count: int  # messages where the field differs


@dataclasses.dataclass
class ChannelComparison:
    channel: str
    expected: int
    actual: int
    matched: int
    missing: int  # expected messages with no actual message of the same utime
    extra: int
    diffs: list[FieldDiff]
    max_error: float

    @property
    def ok(self) -> bool:
        return not self.diffs and not self.missing and not self.extra

    def describe(self) -> str:
        if self.ok:
            return f"{self.channel}: {self.matched} messages identical (max error {self.max_error:.3g})"
        lines = [f"{self.channel}: expected {self.expected}, replayed {self.actual}, matched {self.matched}, "
                 f"missing {self.missing}, extra {self.extra}"]  # fmt: skip
        for d in self.diffs:
            lines.append(f"  field {d.field}: differs in {d.count} messages, first at message #{d.first_index} "
                         f"(utime {d.first_utime}), max error {d.max_error:.6g}")  # fmt: skip
        return "\n".join(lines)


def _fields(msg) -> dict[str, object]:
    return {name: getattr(msg, name) for name in msg.__slots__}


def _field_error(a, b) -> float:
    """max |a - b| for numbers / nested lists of numbers; 0 when equal, inf when not comparable."""
    if isinstance(a, str | bytes) or isinstance(b, str | bytes):
        return 0.0 if a == b else float("inf")
    try:
        xa, xb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        return 0.0 if a == b else float("inf")
    if xa.shape != xb.shape:
        return float("inf")
    if xa.size == 0:
        return 0.0
    same = (xa == xb) | (np.isnan(xa) & np.isnan(xb))
    return 0.0 if same.all() else float(np.nanmax(np.abs(xa - xb)) if not np.isnan(xa - xb).all() else np.inf)


def compare_channel(expected: list, actual: list, channel: str, *, tolerance: float = 0.0,
                    ignore: tuple[str, ...] = ()) -> ChannelComparison:  # fmt: skip
    """Match messages by utime or landmarks_utime (by order when they repeat); compare every field but `ignore`."""

    def key_list(msgs):
        # HAND_ANGLES / SYNERGY_STATE answer one landmarks message: match on it (their utime is wall clock live).
        utimes = [int(getattr(m, "landmarks_utime", m.utime)) for m in msgs]
        return utimes if len(set(utimes)) == len(utimes) else list(range(len(msgs)))

    ke, ka = key_list(expected), key_list(actual)
    by_key = dict(zip(ka, actual, strict=True))
    diffs: dict[str, FieldDiff] = {}
    matched = 0
    max_error = 0.0
    for index, (key, exp) in enumerate(zip(ke, expected, strict=True)):
        act = by_key.get(key)
        if act is None:
            continue
        matched += 1
        for name, value in _fields(exp).items():
            if name in ignore:
                continue
            err = _field_error(value, getattr(act, name))
            if err > 0.0:
                max_error = max(max_error, err)
            if err > tolerance:
                d = diffs.get(name)
                if d is None:
                    diffs[name] = FieldDiff(channel, name, index, int(exp.utime), err, 1)
                else:
                    d.max_error, d.count = max(d.max_error, err), d.count + 1
    missing = len(expected) - matched
    extra = len(actual) - matched
    return ChannelComparison(
        channel, len(expected), len(actual), matched, missing, extra, list(diffs.values()), max_error
    )


def recorded_channels(recorded: list[Event], channels) -> tuple[list[str], list[str]]:
    """(the `channels` the recording has, those it has not), each in the order given.

    A log recorded before a channel existed (the golden logs before CONTACT_SUMMARY) can only be compared on
    the others: the caller reports the absent ones as not compared, never as passed. A channel the recording
    has is compared in full; one the replay then lacks or changes fails.
    """
    present = {e.channel for e in recorded}
    return [c for c in channels if c in present], [c for c in channels if c not in present]


# Fields stamped with the wall clock by the live processes (not reproduced by a replay).
WALL_CLOCK_FIELDS = {HAND_ANGLES: ("utime",), SYNERGY_STATE: ("utime",)}


def compare_events(expected: list[Event], actual: list[Event], channels, *, tolerances: dict | None = None,
                   ignore: dict | None = None, decoder: Decoder | None = None) -> list[ChannelComparison]:  # fmt: skip
    """Compare the decoded streams of `channels` in two event lists."""
    decoder = decoder or Decoder()
    tolerances = tolerances or {}
    ignore = WALL_CLOCK_FIELDS if ignore is None else ignore
    out = []
    for channel in channels:
        exp = [m for e in expected if e.channel == channel and (m := decoder.decode(e)) is not None]
        act = [m for e in actual if e.channel == channel and (m := decoder.decode(e)) is not None]
        out.append(compare_channel(exp, act, channel, tolerance=tolerances.get(channel, 0.0),
                                   ignore=tuple(ignore.get(channel, ()))))  # fmt: skip
    return out


def compare_by_time(expected: list[Event], actual: list[Event], channel: str, *, decoder: Decoder | None = None,
                    ignore: tuple[str, ...] = ("utime",)) -> dict[str, dict]:  # fmt: skip
    """For a live (wall-clock) log: each recorded message vs the replayed one nearest in event time.

    The live simulation's status utime is its own sim clock, so messages are paired by event
    timestamp (the replay writes t_sim + the log's offset). Returns field -> {max, median, p95} of
    the per-message max |error| over the pairs (numeric fields only).
    """
    decoder = decoder or Decoder()
    exp = [(e.timestamp, m) for e in expected if e.channel == channel and (m := decoder.decode(e)) is not None]
    act = [(e.timestamp, m) for e in actual if e.channel == channel and (m := decoder.decode(e)) is not None]
    if not exp or not act:
        return {}
    t_act = np.array([t for t, _ in act])
    errors: dict[str, list[float]] = {}
    for t, msg in exp:
        i = int(np.clip(np.searchsorted(t_act, t), 1, len(t_act) - 1)) if len(t_act) > 1 else 0
        if len(t_act) > 1 and abs(t_act[i - 1] - t) <= abs(t_act[i] - t):
            i -= 1
        other = act[i][1]
        for name, value in _fields(msg).items():
            if name in ignore or isinstance(value, str):
                continue
            err = _field_error(value, getattr(other, name))
            if np.isfinite(err):
                errors.setdefault(name, []).append(err)
    return {name: {"max": float(np.max(v)), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
                   "pairs": len(v)} for name, v in errors.items()}  # fmt: skip


# Realtime (real processes) ---------------------------------------------------------------------


def _isolated_url() -> str:
    return private_lcm_url(f"replay:{os.getpid()}:{time.time_ns()}")


def _bin(name: str) -> str:
    candidate = Path(sys.executable).parent / name
    return str(candidate) if candidate.exists() else name


def _stop(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)


def _wait_for_heartbeat(url: str, process_name: str, timeout: float) -> bool:
    import lcm

    from synteleop_lcm import process_status_t

    seen = []
    lc = lcm.LCM(url)

    def on(_channel, data):
        try:
            if process_status_t.decode(data).process == process_name:
                seen.append(True)
        except Exception:  # noqa: BLE001
            pass

    sub = lc.subscribe(CHANNELS.process_status, on)
    deadline = time.monotonic() + timeout
    try:
        while not seen and time.monotonic() < deadline:
            lc.handle_timeout(100)
    finally:
        lc.unsubscribe(sub)
    return bool(seen)


END_MARKER = "SYNTELEOP_REPLAY_END"


def replay_realtime(log_path, through: str, out_path, *, speed: float = 1.0, sim_config=None,
                    url: str | None = None, timeout_s: float = 120.0) -> dict:  # fmt: skip
    """Real processes + lcm-logger on an isolated URL; the log played with lcm-logplayer."""
    url = url or _isolated_url()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, LCM_DEFAULT_URL=url)
    env.pop(ENV_VAR, None)  # the stages run on the default channel names, as the replay reads them
    py = [sys.executable, "-m", "synteleop.cli"]
    started: list[subprocess.Popen] = []
    stages = []
    if through in ("retarget", "pipeline"):
        stages.append(("retarget", py + ["retarget", "--lcm-url", url, "--log-level", "WARNING"]))
    if through in ("sim", "pipeline"):
        cfg = str(sim_config or DEFAULT_SIM_CONFIG)
        stages.append(
            ("sim", py + ["sim", "--lcm-url", url, "--config", cfg, "--meshcat", "off", "--log-level", "WARNING"])
        )
    play = "|".join(STAGE_INPUTS[through])
    record = "|".join(STAGE_OUTPUTS[through] + (CHANNELS.process_status, END_MARKER))
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            recorded = Path(tmp) / "out.lcmlog"
            for name, argv in stages:
                started.append(subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL))
                if not _wait_for_heartbeat(url, name, 60.0):
                    raise RuntimeError(f"the {name} process did not start on {url}")
            logger = subprocess.Popen([_bin("lcm-logger"), "-q", "-f", "--flush-interval", "10", "-c", f"^({record})$", "-l", url, str(recorded)],
                                      env=env)  # fmt: skip
            started.append(logger)
            time.sleep(0.3)
            player = subprocess.run([_bin("lcm-logplayer"), "-s", str(speed), "-e", f"^({play})$", "-l", url,
                                     str(log_path)], env=env, timeout=timeout_s, capture_output=True)  # fmt: skip
            # Let the stages answer the last messages and stop them (their last heartbeat is recorded).
            time.sleep(1.0)
            for proc in started[:-1]:
                _stop(proc)
            # lcm-logger writes an event only once a later one arrives: send an end marker, then stop it.
            import lcm

            marker = lcm.LCM(url)
            for _ in range(3):
                marker.publish(END_MARKER, b"end")
                time.sleep(0.1)
            _stop(logger)
            events, _report = read_log(recorded) if recorded.exists() else ([], None)
            write_log(out_path, [e for e in events if e.channel != END_MARKER])
    finally:
        for proc in reversed(started):
            _stop(proc)
    return {"url": url, "player_exit_code": player.returncode, "wall_time_s": time.perf_counter() - t0,
            "out": str(out_path)}  # fmt: skip


# Golden logs ----------------------------------------------------------------------------------


def golden_trial_config():
    """The short scripted cube grasp of tests/golden/cube_grasp.lcmlog."""
    from synteleop.sim.arm_plan import TrajectoryConfig
    from synteleop.tools.deterministic import TrialConfig

    traj = TrajectoryConfig(wait_s=0.5, descend_s=2.5, approach_s=1.0, hold_s=2.5, rise_s=1.5)
    close_at = traj.wait_s + traj.descend_s + traj.approach_s + 0.3
    return TrialConfig(operator_script="top_grasp", close_at_s=close_at, operator_fps=15.0, arm_period_s=0.02,
                       trajectory=traj, tail_s=0.5)  # fmt: skip


GOLDEN_STATUS_PERIOD_S = 0.05  # status decimated to 20 Hz in the golden sim log (size)
POSTURE_ORDER = ["open", "fist", "open", "peace", "open", "power", "open", "pinch", "open"]


def record_postures(path) -> Path:
    """Synthetic operator through the postures, a tracking loss and a TELEOP_MODE change; retargeted."""
    from synteleop.processes.tracker import landmarks_message
    from synteleop.synthetic_hand import forward_kinematics, scripted_sequence
    from synteleop_lcm import teleop_mode_t

    fps = 15.0
    q = scripted_sequence(POSTURE_ORDER, seconds_each=0.8, fps=fps)
    world = forward_kinematics(q)
    n_lost = 25  # 1.7 s of lost tracking after the postures: hold (1 s), then ease to open
    events = []
    for i in range(len(q) + n_lost):
        utime = int(round(i / fps * 1e6))
        tracking = i < len(q)
        w = world[i] if tracking else None
        image = (w[:, :] * 0.5 + 0.5) if tracking else None  # synthetic: world scaled into the image square
        msg = landmarks_message(i, utime, world=w, image=image, source="synthetic:postures", utime=utime)
        events.append(Event(utime, LANDMARKS, msg.encode()))
        if i == len(q) // 2:
            mode = teleop_mode_t()
            mode.utime = utime
            mode.k, mode.projection, mode.retargeter, mode.map_variant, mode.pause = (
                2,
                teleop_mode_t.UNCHANGED,
                "",
                "",
                -1,
            )
            events.append(Event(utime, MODE, mode.encode()))
    out, _ = replay_retarget(events, Decoder())
    return write_log(path, merge_events(events, out))


def record_cube_grasp(path) -> dict:
    """The deterministic pipeline (synteleop.tools.deterministic.run_trial) on the short cube grasp, with status."""
    from synteleop.sim.config import load_sim_config
    from synteleop.tools.deterministic import run_trial

    status = []

    def on_sample(t, server):
        t_us = int(round(t * 1e6))
        for channel, port in status_output_ports(server).items():
            status.append(Event(t_us, channel, port.Eval(server.context).encode()))

    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "trial.lcmlog"
        summary = run_trial(load_sim_config(DEFAULT_SIM_CONFIG), golden_trial_config(), log_path=raw,
                            status_period_s=GOLDEN_STATUS_PERIOD_S, on_sample=on_sample)  # fmt: skip
        events, _ = read_log(raw)
    # run_trial writes no HAND_ANGLES / SYNERGY_STATE: add the retargeting process's (its ALLEGRO_COMMAND
    # stays run_trial's own, an independent reference for the replay).
    extras, _ = replay_retarget(events, Decoder())
    extras = [e for e in extras if e.channel in (HAND_ANGLES, SYNERGY_STATE)]
    write_log(path, merge_events(merge_events(events, extras), status))
    summary.pop("trace", None)
    return summary


VIDEO_START_S, VIDEO_SECONDS = 2.0, 3.0


def record_video_landmarks(path, video) -> Path:
    """MediaPipe landmarks of a few seconds of the real video (landmarks only, no image), retargeted."""
    from synteleop.processes.tracker import landmarks_message
    from synteleop.tracking import MediaPipeHandTracker, video_frames, video_info

    width, height, fps, _count = video_info(video)
    first, last = int(VIDEO_START_S * fps), int((VIDEO_START_S + VIDEO_SECONDS) * fps)
    events = []
    with MediaPipeHandTracker(mirrored=False) as tracker:
        for index, frame in video_frames(video):
            if index >= last:
                break
            if index < first:
                continue
            found = tracker.process(frame)
            best = found[0] if found else None
            utime = int(round((index - first) / fps * 1e6))
            kwargs = dict(world=best.world, image=best.image, handedness=best.handedness, score=best.score) if best \
                else dict(world=None, image=None)  # fmt: skip
            msg = landmarks_message(index, utime, size=(width, height), source=f"video:{Path(video).name}",
                                    utime=utime, **kwargs)  # fmt: skip
            events.append(Event(utime, LANDMARKS, msg.encode()))
    out, _ = replay_retarget(events, Decoder())
    return write_log(path, merge_events(events, out))


def record_golden(directory, *, video=None) -> dict:
    from synteleop import shared

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = {}
    record_postures(directory / "postures.lcmlog")
    written["postures.lcmlog"] = {}
    written["cube_grasp.lcmlog"] = record_cube_grasp(directory / "cube_grasp.lcmlog")
    video = video or shared.real_video()
    if video is not None:
        record_video_landmarks(directory / "video_landmarks.lcmlog", video)
        written["video_landmarks.lcmlog"] = {"video": Path(video).name, "start_s": VIDEO_START_S,
                                             "seconds": VIDEO_SECONDS}  # fmt: skip
    else:
        log.warning("no real video in the shared folder: video_landmarks.lcmlog not re-recorded")
    for name in written:
        written[name]["bytes"] = (directory / name).stat().st_size
    return written


# CLI ------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", nargs="?", help="the recorded LCM log")
    parser.add_argument("--through", choices=STAGES, default="retarget", help="the stage(s) to replay through")
    parser.add_argument("--out", help="write what the stage produces to this LCM log")
    parser.add_argument("--compare", action="store_true", help="compare the output with the log's recorded streams")
    parser.add_argument(
        "--realtime", action="store_true", help="real processes and lcm-logplayer (not byte-reproducible)"
    )
    parser.add_argument("--speed", type=float, default=1.0, help="--realtime: lcm-logplayer speed multiplier (-s)")
    parser.add_argument("--lcm-url", help="--realtime: the LCM URL (default: an isolated host-local one)")
    parser.add_argument("--retarget-config", help="retargeting config YAML (default: the process's defaults)")
    parser.add_argument("--sim-config", help=f"simulation config YAML (default: {DEFAULT_SIM_CONFIG.name})")
    parser.add_argument("--status-period", type=float, help="sample every status channel at this period [s] instead "
                        "of the recorded times")  # fmt: skip
    parser.add_argument("--only-answered", action="store_true", help="retarget only the landmarks the log has a command "
                        "for (reproduces a live run that dropped stale landmarks)")  # fmt: skip
    parser.add_argument("--tolerance", type=float, default=0.0, help="--compare: allowed max |error| per field")
    parser.add_argument("--cross-host", action="store_true", help="--compare against a log recorded on another "
                        "machine: the stated per-channel CROSS_HOST_TOLERANCE (1e-12 retarget, 1e-9 simulation)")  # fmt: skip
    parser.add_argument("--record-golden", metavar="DIR", help="re-record the golden logs into DIR and exit")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    from synteleop.retarget_core import RetargetConfig

    if args.record_golden:
        written = _timed_json(lambda: record_golden(args.record_golden))
        return 0 if written else 1
    if not args.log:
        print("replay: give a LOG (or --record-golden DIR)", file=sys.stderr)
        return 2
    if args.realtime:
        if not args.out:
            print("replay --realtime needs --out", file=sys.stderr)
            return 2
        result = replay_realtime(args.log, args.through, args.out, speed=args.speed, sim_config=args.sim_config,
                                 url=args.lcm_url)  # fmt: skip
        events, report = read_log(args.out)
        result["events"] = dict(Counter(e.channel for e in events))
        print(json.dumps(result))
        return 0 if result["player_exit_code"] == 0 else 1

    from synteleop.config import load_config
    from synteleop.sim.config import load_sim_config

    retarget_config = load_config(RetargetConfig, args.retarget_config) if args.retarget_config else None
    sim_config = load_sim_config(args.sim_config or DEFAULT_SIM_CONFIG) if args.through != "retarget" else None
    result = replay_file(args.log, args.through, args.out, retarget_config=retarget_config, sim_config=sim_config,
                         status_period_s=args.status_period, only_answered=args.only_answered)  # fmt: skip
    for problem in result.problems():
        print(f"skipped: {problem}")
    counts = Counter(e.channel for e in result.events)
    print(f"replayed {args.log} through {args.through}: " + ", ".join(f"{c} {n}" for c, n in sorted(counts.items())))
    summary = {"out": args.out, "events": dict(sorted(counts.items())), "wall_time_s": result.wall_time_s,
               "problems": result.problems()}  # fmt: skip
    if result.sim_time_s:
        rate = result.sim_time_s / result.wall_time_s if result.wall_time_s > 0 else float("inf")
        print(f"simulated {result.sim_time_s:.3f} s in {result.wall_time_s:.3f} s wall: {rate:.2f} sim s per wall s")
        summary["sim_time_s"], summary["sim_s_per_wall_s"] = result.sim_time_s, rate
    code = 0
    if args.compare:
        recorded, _ = read_log(args.log)
        channels, not_recorded = recorded_channels(recorded, STAGE_OUTPUTS[args.through])
        for channel in not_recorded:
            print(f"{channel}: not in the recorded log, not compared")
        summary["not_compared"] = not_recorded
        offset = result.info.get("sim", {}).get("offset_us", 0)
        if offset:
            # A live log: the simulation's status is compared by event time (its utime is the live sim clock).
            sim_channels = [c for c in channels if c in SIM_OUT]
            channels = [c for c in channels if c not in SIM_OUT]
            summary["compare_by_time"] = {}
            for channel in sim_channels:
                stats = compare_by_time(recorded, result.events, channel)
                summary["compare_by_time"][channel] = stats
                print(f"{channel} (live log, paired by event time): " + ", ".join(
                    f"{name} max {v['max']:.4g} median {v['median']:.4g}" for name, v in stats.items()))  # fmt: skip
        tolerances = CROSS_HOST_TOLERANCE if args.cross_host else dict.fromkeys(channels, args.tolerance)
        comparisons = compare_events(recorded, result.events, channels, tolerances=tolerances)
        for comparison in comparisons:
            print(comparison.describe())
        summary["compare"] = {c.channel: {"ok": c.ok, "max_error": c.max_error} for c in comparisons}
        code = 0 if all(c.ok for c in comparisons) else 1
    if args.json:
        print(json.dumps(summary))
    return code


def _timed_json(fn):
    t0 = time.perf_counter()
    result = fn()
    print(json.dumps({"written": result, "wall_time_s": time.perf_counter() - t0}))
    return result
