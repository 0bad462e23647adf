"""Drake simulation server process: iiwa + Allegro + objects, paced to wall time.

Channels in: IIWA_COMMAND (lcmt_iiwa_command), ALLEGRO_COMMAND
(lcmt_allegro_command); invalid commands are rejected or clamped by the
simulation's receivers, counted and logged, and never reach the plant.
HAND_LANDMARKS is read for the latency measurement only (undecodable ones are
counted as HAND_LANDMARKS_rejected_decode).
Channels out: IIWA_STATUS (200 Hz), ALLEGRO_STATUS (~333 Hz), OBJECT_STATE
(100 Hz), CONTACT_SUMMARY (100 Hz, hand-object contacts), SYNTELEOP_STATUS (heartbeat with the receivers' counters, the
command latency, and `<channel>_received` / `<channel>_received_bad`: every
command that arrived and every bad one, counted on arrival).

Latency: the ALLEGRO_COMMAND utime is the utime (publish time) of the
HAND_LANDMARKS message it answers, so receipt time minus utime is the
landmarks-publish -> command-receipt latency; receipt is the moment the
simulation's own receive thread takes the command (sim.lcm_interface.
LcmReceiveThread), and it is reported in the heartbeat and in --summary. The
same thread reads HAND_LANDMARKS (publish utime -> camera-frame capture utime), and the
Allegro receiver reports the moment each command becomes the plant's joint
target, which gives `applied_latency_ms`: camera-frame capture -> target
applied in the plant, and landmarks publish -> applied.

Real time: after each paced chunk of CHUNK_S sim seconds the simulation's lag behind the wall clock
(wall time since start x the real-time rate, minus sim time since start) is taken; its largest value is
the heartbeat's `behind_max_ms` and the summary's `behind_max_s` (at sim time `behind_max_at_s`, None if
it never fell behind), and `kept_realtime` is whether it
stayed within KEPT_REALTIME_S (None when unpaced, --realtime-rate 0).

    synteleop sim [--config sim/scene.yaml] [--meshcat on|off] [--duration S] [--summary out.json]
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import time
from pathlib import Path

import numpy as np

from synteleop.channels import message_utime

from .runtime import (
    ProcessRuntime,
    add_common_arguments,
    add_latency_sample,
    channels_of,
    latency_ms,
    latency_stats,
    now_utime,
    setup_logging,
)

log = logging.getLogger("synteleop.sim")
CHUNK_S = 0.05  # sim time advanced per paced step [s]
# The simulation kept real time if it was never further behind the wall clock than this [s] (two chunks).
KEPT_REALTIME_S = 2 * CHUNK_S
CAPTURE_MEMORY = 300  # landmarks frames remembered for the capture -> applied latency (10 s at 30 fps)


class CommandLatency:
    """Receipt time minus utime of every command on a channel [ms], fed by the simulation's receive thread.

    It also checks every message that arrives on `count_channels` ({channel: (lcm type, joints)}):
    `received` counts them all and `received_bad` those that do not decode or do not carry
    `joints` finite positions. The simulation's receivers take only the newest message per
    channel at each tick, so these are the counts of everything sent, including messages superseded
    before a tick (which then never reached the plant either).
    """

    def __init__(self, channel: str, max_samples: int = 200_000, count_channels=None, landmarks_channel=None):
        # Landmarks publish utime -> capture utime, the newest CAPTURE_MEMORY frames.
        self.capture_of: collections.OrderedDict[int, int] = collections.OrderedDict()
        self.applied_from_publish: list[float] = []
        self.applied_from_capture: list[float] = []
        self.landmarks_rejected_decode = 0
        self._check = dict(count_channels or {})
        self.received: dict[str, int] = dict.fromkeys((channel, *self._check), 0)
        self.received_bad: dict[str, int] = dict.fromkeys(self._check, 0)
        self.listeners = {other: self._count for other in self._check}
        self.listeners[channel] = self._on
        if landmarks_channel:
            self.listeners[landmarks_channel] = self._on_landmarks
        self.samples: list[float] = []
        self.rejected = 0
        self._max = max_samples

    def _count(self, channel, data: bytes, _received_utime: int = 0) -> None:
        self.received[channel] += 1
        if channel in self._check:
            message_type, joints = self._check[channel]
            try:
                msg = message_type.decode(data)
                good = msg.num_joints == joints and np.isfinite(np.asarray(msg.joint_position, float)).all()
            except Exception:  # noqa: BLE001 - undecodable: bad
                good = False
            if not good:
                self.received_bad[channel] += 1

    def _on(self, channel, data: bytes, received: int) -> None:
        self._count(channel, data)
        if len(data) < 16:
            self.rejected += 1
            return
        if not add_latency_sample(self.samples, received, message_utime(data), self._max):
            self.rejected += 1

    def _on_landmarks(self, _channel, data: bytes, _received_utime: int) -> None:
        from synteleop_lcm import hand_landmarks_t

        try:
            msg = hand_landmarks_t.decode(data)
        except Exception:  # noqa: BLE001 - undecodable landmarks only lose their latency sample
            self.landmarks_rejected_decode += 1
            return
        self.capture_of[int(msg.utime)] = int(msg.capture_utime)
        while len(self.capture_of) > CAPTURE_MEMORY:
            self.capture_of.popitem(last=False)

    def on_applied(self, utime: int) -> None:
        """Called by the Allegro receiver when the command stamped `utime` becomes the plant's target."""
        now = now_utime()
        if len(self.applied_from_publish) >= self._max:
            return
        from_publish = latency_ms(now, utime)
        if from_publish is not None:
            self.applied_from_publish.append(from_publish)
            capture = self.capture_of.get(utime)
            if capture is not None and 0 < capture <= utime:
                self.applied_from_capture.append((now - capture) / 1e3)

    def applied_summary(self) -> dict:
        """{"from_publish": {median, p99, max, count}, "from_capture": {...}} [ms]."""
        return {
            "from_publish": latency_stats(self.applied_from_publish),
            "from_capture": latency_stats(self.applied_from_capture),
        }

    def summary(self) -> dict:
        return latency_stats(self.samples)


def object_summary(server, initial_z: dict[str, float]) -> dict:
    """Height change of each object [m], its distance to the palm centre [m] now, and the lift verdict of
    sim.measures.lifted on that one distance (a live run does not know when its rise started)."""
    from synteleop.sim import measures

    out = {}
    palm = measures.palm_center_W(server.frame_pose("hand_root"))
    for name in server.handles.object_bodies:
        p = server.object_pose(name).translation()
        z0 = initial_z[name]
        rise = float(p[2] - z0)
        distance = float(np.linalg.norm(p - palm))
        out[name] = {"rise_m": rise, "palm_distance_m": distance, "lifted": measures.lifted(rise, [distance])}
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--meshcat", choices=["on", "off"], default="on", help="Meshcat visualization (off: faster)")
    parser.add_argument("--no-meshcat", dest="meshcat", action="store_const", const="off", help="same as --meshcat off")
    parser.add_argument("--meshcat-port", type=int, default=0, help="Meshcat port (0: the first free from 7000)")
    parser.add_argument("--realtime-rate", type=float, default=1.0, help="sim seconds per wall second")
    parser.add_argument("--summary", help="write a JSON summary (objects, latency, counters) here at exit")
    add_common_arguments(parser)


def bus_channels(scene_channels, args: argparse.Namespace):
    """The channels of every process (--channels); ConfigError when the scene's lcm.channels names others."""
    from synteleop.channels import Channels
    from synteleop.config import ConfigError
    from synteleop.sim.config import DEFAULT_CONFIG_PATH

    channels = channels_of(args)
    if scene_channels not in (Channels(), channels):
        raise ConfigError(
            f"{args.config or DEFAULT_CONFIG_PATH}: lcm.channels names other channels than the other processes use "
            f"({args.channels or 'the defaults'}); rename channels in one file given to every process "
            "(--channels FILE or SYNTELEOP_CHANNELS)"
        )
    return channels


def run(args: argparse.Namespace) -> int:
    from pydrake.lcm import DrakeLcm

    from synteleop.sim.config import load_sim_config
    from synteleop.sim.server import build_simulation

    setup_logging(args.log_level)
    config = load_sim_config(args.config)
    config.lcm.channels = bus_channels(config.lcm.channels, args)
    meshcat = None
    if args.meshcat == "on":
        from pydrake.geometry import Meshcat, MeshcatParams

        params = MeshcatParams()
        params.host = "localhost"
        params.port = args.meshcat_port or None
        meshcat = Meshcat(params)
    latency = _command_latency(config.lcm.channels)
    server = build_simulation(
        config, lcm=DrakeLcm(args.lcm_url), meshcat=meshcat, command_source="lcm", listeners=latency.listeners
    )
    try:
        return _serve(args, config, server, latency)
    finally:
        server.close()


def _serve(args: argparse.Namespace, config, server, latency: CommandLatency) -> int:
    """Run the built simulation paced until stopped; heartbeat, counters and the --summary at the end."""
    meshcat = server.meshcat
    initial_z = {n: float(server.object_pose(n).translation()[2]) for n in server.handles.object_bodies}
    if meshcat is not None:
        print(f"sim: Meshcat at {meshcat.web_url()}", flush=True)
    print(f"sim: built in {server.build_time_s:.2f} s, listening on {args.lcm_url}", flush=True)
    rt = ProcessRuntime("sim", args.lcm_url, channels=config.lcm.channels, duration=args.duration)
    server.allegro_receiver.on_accept = latency.on_applied
    rt.state = "running"
    # Drake paces from its statistics' start: restart them here, so the time spent starting up after the build
    # is neither raced through at the start nor hides a later lag.
    server.simulator.ResetStatistics()
    wall_start, sim_start, behind_max, behind_max_at = time.perf_counter(), server.time, 0.0, None
    try:
        while rt.running:
            server.run_paced(CHUNK_S, args.realtime_rate)
            behind = (time.perf_counter() - wall_start) * args.realtime_rate - (server.time - sim_start)
            if behind > behind_max:
                behind_max, behind_max_at = behind, server.time
            _publish_counters(rt, server, latency)
            rt.counters["behind_max_ms"] = int(behind_max * 1e3)
            rt.heartbeat()
    finally:
        wall = time.perf_counter() - wall_start
        summary = {
            "sim_time_s": server.time,
            "wall_time_s": wall,
            "realtime_factor": server.time / wall if wall > 0 else None,
            "behind_max_s": behind_max,
            "behind_max_at_s": behind_max_at,
            "kept_realtime": behind_max <= KEPT_REALTIME_S if args.realtime_rate > 0 else None,
            "objects": object_summary(server, initial_z),
            "latency_ms": latency.summary(),
            "applied_latency_ms": latency.applied_summary(),
            "receivers": _jsonable(server.counters()),
        }
        rt.state = "stopped"
        _publish_counters(rt, server, latency)
        rt.heartbeat(force=True)
        if args.summary:
            Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
            Path(args.summary).write_text(json.dumps(summary, indent=1) + "\n")
        log.info("sim: %.1f s simulated in %.1f s; objects %s", server.time, wall, summary["objects"])
    return 0


def _command_latency(channels) -> CommandLatency:
    """The latency and arrival counts of the commands (and landmarks) the simulation receives."""
    from drake import lcmt_allegro_command, lcmt_iiwa_command

    from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES

    return CommandLatency(
        channels.allegro_command,
        count_channels={
            channels.iiwa_command: (lcmt_iiwa_command, len(IIWA_JOINT_NAMES)),
            channels.allegro_command: (lcmt_allegro_command, len(ALLEGRO_JOINT_NAMES)),
        },
        landmarks_channel=channels.hand_landmarks,
    )


def _publish_counters(rt: ProcessRuntime, server, latency: CommandLatency) -> None:
    for robot, counters in server.counters().items():
        if isinstance(counters, dict):
            for key, value in counters.items():
                if isinstance(value, int | np.integer):
                    rt.counters[f"{robot}_{key}"] = int(value)
        elif isinstance(counters, int | np.integer):
            rt.counters[robot] = int(counters)
    for channel, n in list(latency.received.items()):
        rt.counters[f"{channel}_received"] = n
    for channel, n in list(latency.received_bad.items()):
        rt.counters[f"{channel}_received_bad"] = n
    # The heartbeat's latency figures are over the newest 1000 samples (bounded work per 50 ms chunk);
    # the --summary at exit is over all of them.
    stats = latency_stats(latency.samples[-1000:])
    if stats["count"]:
        rt.counters["latency_median_us"] = int(stats["median"] * 1e3)
        rt.counters["latency_p99_us"] = int(stats["p99"] * 1e3)
    rt.counters[f"{rt.channels.hand_landmarks}_rejected_decode"] = latency.landmarks_rejected_decode
    capture = latency_stats(latency.applied_from_capture[-1000:])
    # How many capture -> applied samples there are: a reader tells a fresh median from an old one.
    rt.counters["capture_to_applied_samples"] = len(latency.applied_from_capture)
    if capture["count"]:
        rt.counters["capture_to_applied_median_us"] = int(capture["median"] * 1e3)
        rt.counters["capture_to_applied_p99_us"] = int(capture["p99"] * 1e3)


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.integer | np.floating):
        return value.item()
    return value
