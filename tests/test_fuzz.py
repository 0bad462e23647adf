"""Bad input on every subscribed channel of every process: counted, never fatal, never reaching the plant.

The real processes run on a test-unique host-local URL: `synteleop sim
--meshcat off`, `retarget`, `arm` (slider mode: its Meshcat operator page is a
web server, no display needed) and `tracker --synthetic ... --start-on
iiwa_command`. Each subscribed channel gets a deterministic (seeded) mix of
bad messages, interleaved with valid ones, at a bounded rate:

    random      random bytes of random length
    truncated   a valid message cut short
    fingerprint a valid body behind another type's (or a random) fingerprint
    nonfinite   the right type with NaN / +-inf / +-1e308 in its float fields
    size        the right fingerprint with wrong array sizes (num_joints, num_objects),
                a header that disagrees with the body, negative or huge counts
    values      the right type with out-of-range enums, integers and strings

Channels: retarget HAND_LANDMARKS, TELEOP_MODE; sim IIWA_COMMAND,
ALLEGRO_COMMAND, HAND_LANDMARKS (latency only); arm IIWA_STATUS, ALLEGRO_STATUS, OBJECT_STATE; tracker its
--start-on channel (IIWA_COMMAND). 1,000 messages per channel by default,
10,000 with `pytest --long`.

Pass: every process is alive and still sends its heartbeat (SYNTELEOP_STATUS)
with rejection counters > 0 for the channels it decodes; every IIWA_STATUS /
ALLEGRO_STATUS the simulation published has a finite joint_position_commanded
within the joint limits read from the model by joint name. The status
messages this test itself sends (fuzz for the arm) carry a negative utime and
are told apart from the simulation's (sim time >= 0).
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from .conftest import stop_process

SEED = 20260814
RATE_HZ = 100.0  # per channel: 7 channels -> 700 messages/s on the bus at most
VALID_FRACTION = 0.25
# Longest tolerated silence of a heartbeat during the fuzz [s]. ProcessRuntime.drain handles up to
# 10,000 queued messages before the loop gets back to its heartbeat, and a TELEOP_MODE that reloads
# the map costs ~25 ms, so under this flood the retarget's heartbeat was measured ~2-5 s late.
MAX_HEARTBEAT_GAP_S = 10.0
KINDS = ("random", "truncated", "fingerprint", "nonfinite", "size", "values")
SUBSCRIPTIONS = {
    "retarget": ("HAND_LANDMARKS", "TELEOP_MODE"),
    "sim": ("IIWA_COMMAND", "ALLEGRO_COMMAND", "HAND_LANDMARKS"),
    "arm": ("IIWA_STATUS", "ALLEGRO_STATUS", "OBJECT_STATE"),
    "tracker": ("IIWA_COMMAND",),
}
BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 1e300, -0.0, 5e-324)
BAD_INT64 = (0, -1, 2**63 - 1, -(2**63), 2**53 + 1, 2**62 + 3)


# Malformed Allegro map files named by TELEOP_MODE.map_variant (they crashed the retarget
# before b9da31c; the first fuzz run of this file found it, with the arm's quaternion overflow).
MALFORMED_MAPS = ("joints: [unclosed\n", "joints: 5\n", "joints:\n  joint_0: 3\n", "@@@ :\n\t- x: [\n")


# --- message makers --------------------------------------------------------------------------


def _types():
    from drake import lcmt_allegro_command, lcmt_allegro_status, lcmt_iiwa_command, lcmt_iiwa_status

    from synteleop_lcm import hand_landmarks_t, object_state_t, teleop_mode_t

    return {
        "HAND_LANDMARKS": hand_landmarks_t,
        "TELEOP_MODE": teleop_mode_t,
        "IIWA_COMMAND": lcmt_iiwa_command,
        "ALLEGRO_COMMAND": lcmt_allegro_command,
        "IIWA_STATUS": lcmt_iiwa_status,
        "ALLEGRO_STATUS": lcmt_allegro_status,
        "OBJECT_STATE": object_state_t,
    }


STATUS_FIELDS = {
    "IIWA_STATUS": (
        "joint_position_measured",
        "joint_velocity_estimated",
        "joint_position_commanded",
        "joint_position_ipo",
        "joint_torque_measured",
        "joint_torque_commanded",
        "joint_torque_external",
    ),
    "ALLEGRO_STATUS": (
        "joint_position_measured",
        "joint_velocity_estimated",
        "joint_position_commanded",
        "joint_torque_commanded",
    ),
}
JOINTS = {"IIWA_COMMAND": 7, "ALLEGRO_COMMAND": 16, "IIWA_STATUS": 7, "ALLEGRO_STATUS": 16}


class Fuzzer:
    """Deterministic mix of valid and bad messages per channel (one numpy Generator per channel)."""

    def __init__(self, seed: int, landmark_frames: list, malformed_maps: list[str] = ()):
        self.malformed_maps = list(malformed_maps)
        self.types = _types()
        self.frames = landmark_frames
        self.rngs = {ch: np.random.default_rng([seed, i]) for i, ch in enumerate(self.types)}
        self.sent: dict[str, Counter] = defaultdict(Counter)
        self._serial = 0
        fingerprints = {ch: t._get_packed_fingerprint() for ch, t in self.types.items()}
        # Other types' fingerprints that differ from this channel's (the two command types share one).
        self.foreign = {ch: sorted({f for f in fingerprints.values() if f != fp}) for ch, fp in fingerprints.items()}

    def _utime(self, channel: str) -> int:
        self._serial += 1
        # Status fuzz is marked with a negative utime (the simulation's statuses have sim time >= 0).
        return -self._serial if channel in STATUS_FIELDS else int(time.time() * 1e6) + self._serial

    def valid(self, channel: str, rng) -> object:
        t = self.types[channel]
        msg = t()
        if channel == "HAND_LANDMARKS":
            from synteleop.processes.tracker import landmarks_message
            from synteleop.synthetic_operator import IMAGE_SIZE

            frame = self.frames[int(rng.integers(len(self.frames)))]
            stamp = self._utime(channel)
            return landmarks_message(0, stamp, world=frame.world, image=frame.image, size=IMAGE_SIZE, utime=stamp)
        if channel == "TELEOP_MODE":
            msg.utime = self._utime(channel)
            msg.k = int(rng.choice([-1, 0, 1, 2, 3, 4]))
            msg.projection = int(rng.choice([-1, 0, 1]))
            msg.retargeter = str(rng.choice(["", "direct"]))
            msg.map_variant = str(rng.choice(["", "published"]))
            msg.pause = int(rng.choice([-1, 0]))
            return msg
        if channel in ("IIWA_COMMAND", "ALLEGRO_COMMAND"):
            n = JOINTS[channel]
            msg.utime = self._utime(channel)
            msg.num_joints = n
            msg.joint_position = list(rng.uniform(-0.3, 0.3, n) + (0.6 if channel == "ALLEGRO_COMMAND" else 0.0))
            msg.num_torques = 0
            msg.joint_torque = []
            return msg
        if channel in STATUS_FIELDS:
            n = JOINTS[channel]
            msg.utime = self._utime(channel)
            msg.num_joints = n
            for field in STATUS_FIELDS[channel]:
                setattr(msg, field, list(rng.uniform(-0.5, 0.5, n)))
            return msg
        if channel == "OBJECT_STATE":
            msg.utime = self._utime(channel)
            msg.num_objects = 1
            msg.name = ["sphere"]
            msg.position = [list(rng.uniform(-0.5, 0.5, 3))]
            q = rng.normal(size=4)
            msg.quaternion = [list(q / np.linalg.norm(q))]
            msg.linear_velocity = [[0.0, 0.0, 0.0]]
            msg.angular_velocity = [[0.0, 0.0, 0.0]]
            return msg
        raise KeyError(channel)

    def _bad_floats(self, rng, n: int) -> list[float]:
        """n floats, at least one of them NaN, inf or huge."""
        values = list(rng.uniform(-1, 1, n))
        for i in rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False):
            values[int(i)] = float(rng.choice(BAD_FLOATS))
        if all(math.isfinite(v) and abs(v) < 1e100 for v in values):
            values[0] = math.nan
        return values

    def nonfinite(self, channel: str, rng) -> bytes:
        msg = self.valid(channel, rng)
        if channel == "HAND_LANDMARKS":
            for field in ("world_landmarks", "image_landmarks"):
                if rng.random() < 0.7:
                    flat = np.array(getattr(msg, field), float).ravel()
                    flat[: len(flat)] = np.where(rng.random(flat.size) < 0.3, self._bad_floats(rng, flat.size), flat)
                    setattr(msg, field, flat.reshape(21, 3).tolist())
            if rng.random() < 0.3:
                msg.score = float(rng.choice(BAD_FLOATS[:3]))
            msg.world_landmarks[int(rng.integers(21))][int(rng.integers(3))] = float(rng.choice(BAD_FLOATS[:5]))
        elif channel == "TELEOP_MODE":
            msg.utime = int(rng.choice(BAD_INT64))  # no float field: extreme integers instead
        elif channel in JOINTS and channel not in STATUS_FIELDS:
            msg.joint_position = self._bad_floats(rng, msg.num_joints)
        elif channel in STATUS_FIELDS:
            for field in rng.choice(STATUS_FIELDS[channel], size=int(rng.integers(1, 4)), replace=False):
                setattr(msg, str(field), self._bad_floats(rng, msg.num_joints))
            msg.joint_position_measured = self._bad_floats(rng, msg.num_joints)
        elif channel == "OBJECT_STATE":
            field = str(rng.choice(["position", "quaternion", "linear_velocity", "angular_velocity"]))
            width = 4 if field == "quaternion" else 3
            values = self._bad_floats(rng, width)
            setattr(msg, field, [values])
        return msg.encode()

    def size(self, channel: str, rng) -> bytes:
        t = self.types[channel]
        fp = t._get_packed_fingerprint()
        if channel in JOINTS:
            n = JOINTS[channel]
            choice = rng.integers(4)
            if choice == 0:  # consistent message with the wrong joint count
                msg = self.valid(channel, rng)
                m = int(rng.choice([0, 1, n - 1, n + 1, 2 * n, 23, 16 if n == 7 else 7]))
                msg.num_joints = m
                if channel in STATUS_FIELDS:
                    for field in STATUS_FIELDS[channel]:
                        setattr(msg, field, list(rng.uniform(-0.5, 0.5, m)))
                else:
                    msg.joint_position = list(rng.uniform(-0.5, 0.5, m))
                return msg.encode()
            utime = self._utime(channel)
            if choice == 1:  # header count larger than the body
                m = int(rng.integers(1, n))
                return fp + struct.pack(">qi", utime, n) + struct.pack(f">{m}d", *rng.uniform(-1, 1, m))
            if choice == 2:  # negative or huge count
                count = int(rng.choice([-1, -n, -(2**31), 2**31 - 1, 2**28]))
                return fp + struct.pack(">qi", utime, count) + rng.bytes(int(rng.integers(0, 64)))
            # array count agrees, torques disagree (or vice versa) with random trailing bytes
            data = self.valid(channel, rng).encode()
            if channel in STATUS_FIELDS:
                return data + rng.bytes(int(rng.integers(1, 40)))  # trailing junk: decodes, and is valid
            return data[:-4] + struct.pack(">i", int(rng.choice([3, -3, 2**31 - 1])))  # num_torques, no torques
        if channel == "OBJECT_STATE":
            choice = rng.integers(3)
            utime = self._utime(channel)
            if choice == 0:  # many unknown objects
                msg = self.valid(channel, rng)
                m = int(rng.integers(0, 6))
                msg.num_objects = m
                msg.name = [f"obj{i}" for i in range(m)]
                msg.position = rng.uniform(-1, 1, (m, 3)).tolist()
                msg.quaternion = rng.normal(size=(m, 4)).tolist()
                msg.linear_velocity = np.zeros((m, 3)).tolist()
                msg.angular_velocity = np.zeros((m, 3)).tolist()
                return msg.encode()
            count = int(rng.choice([-1, 2**31 - 1, 3]))
            return fp + struct.pack(">qi", utime, count) + rng.bytes(int(rng.integers(0, 100)))
        # Fixed-size or string-only types: bytes removed from / inserted into the middle.
        data = self.valid(channel, rng).encode()
        cut = int(rng.integers(8, len(data)))
        if rng.random() < 0.5:
            return data[:cut] + data[cut + 8 * int(rng.integers(1, 6)) :]
        return data[:cut] + rng.bytes(8 * int(rng.integers(1, 6))) + data[cut:]

    def values(self, channel: str, rng) -> bytes:
        msg = self.valid(channel, rng)
        if channel == "HAND_LANDMARKS":
            which = rng.integers(6)
            if which == 0:
                msg.tracking_state = int(rng.integers(-128, 128))
            elif which == 1:
                msg.handedness = int(rng.integers(-128, 128))
            elif which == 2:
                msg.image_width, msg.image_height = int(rng.choice([0, -1, 2**31 - 1])), int(rng.choice([0, -480]))
            elif which == 3:
                msg.capture_utime = int(rng.choice(BAD_INT64))
            elif which == 4:  # degenerate hands, still "tracking"
                pts = np.zeros((21, 3)) if rng.random() < 0.5 else np.outer(np.linspace(0, 0.2, 21), [1.0, 0.0, 0.0])
                msg.world_landmarks = pts.tolist()
                msg.image_landmarks = pts.tolist()
            else:
                msg.source = "".join(chr(int(c)) for c in rng.integers(1, 0x2FF, int(rng.integers(0, 300))))
        elif channel == "TELEOP_MODE":
            which = rng.integers(5)
            if which == 0:
                msg.k = int(rng.choice([-128, -2, 5, 20, 21, 100, 127]))
            elif which == 1:
                msg.projection = int(rng.choice([-128, -2, 2, 3, 127]))
            elif which == 2:
                msg.pause = int(rng.choice([-128, -2, 2, 127]))
            elif which == 3:
                msg.retargeter = str(rng.choice(["dexpilot2", "DIRECT", " ", "vector\x00", "x" * 300]))
            else:
                # Strings that are not map files, and malformed map files.
                names = ["/nonexistent/map.yaml", "/", "no such file", "map\x00.yaml"]
                msg.map_variant = str(rng.choice(names + self.malformed_maps))
        elif channel in JOINTS and channel not in STATUS_FIELDS:
            which = rng.integers(3)
            if which == 0:  # huge but finite: clamped into the limits
                msg.joint_position = list(rng.choice([-1e6, 1e6, -50.0, 50.0, 1e300], msg.num_joints))
            elif which == 1:
                msg.utime = int(rng.choice(BAD_INT64))
            else:
                msg.num_torques = 3
                msg.joint_torque = [1e308, math.nan, -math.inf]
        elif channel in STATUS_FIELDS:
            for field in STATUS_FIELDS[channel]:
                setattr(msg, field, list(rng.choice([-1e6, 1e6, 1e300, -1e300, 50.0], msg.num_joints)))
        elif channel == "OBJECT_STATE":
            which = rng.integers(3)
            if which == 0:
                msg.quaternion = [[0.0, 0.0, 0.0, 0.0]]
            elif which == 1:
                msg.quaternion = [[1e308, -1e308, 0.0, 1e308]]  # finite, but its norm overflows
            else:
                msg.position = [[1e300, -1e300, 1e300]]
                msg.name = [str(rng.choice(["sphere", "", "table", "iiwa14", "x" * 1000]))]
        return msg.encode()

    def bad(self, channel: str, rng) -> tuple[str, bytes]:
        kind = str(rng.choice(KINDS))
        if kind == "random":
            return kind, rng.bytes(int(rng.integers(0, 400)))
        if kind == "truncated":
            data = self.valid(channel, rng).encode()
            return kind, data[: int(rng.integers(0, len(data)))]
        if kind == "fingerprint":
            data = self.valid(channel, rng).encode()
            foreign = self.foreign[channel]
            fp = foreign[int(rng.integers(len(foreign)))] if rng.random() < 0.5 else rng.bytes(8)
            return kind, fp + data[8:]
        return kind, getattr(self, kind)(channel, rng)

    def next(self, channel: str) -> bytes:
        rng = self.rngs[channel]
        if rng.random() < VALID_FRACTION:
            self.sent[channel]["valid"] += 1
            return self.valid(channel, rng).encode()
        kind, data = self.bad(channel, rng)
        self.sent[channel][kind] += 1
        return data


# --- the bus monitor ------------------------------------------------------------------------


class Monitor:
    """Heartbeats of our processes and the simulation's own status messages, on a background thread."""

    def __init__(self, lcm_url: str, pids: dict[str, int]):
        import lcm
        from drake import lcmt_allegro_status, lcmt_iiwa_status

        from synteleop_lcm import process_status_t

        self._lcm = lcm.LCM(lcm_url)
        self._status_t = process_status_t
        self._robot_status = {"IIWA_STATUS": lcmt_iiwa_status, "ALLEGRO_STATUS": lcmt_allegro_status}
        self.pids = pids
        self.heartbeats: dict[str, list[float]] = defaultdict(list)
        self.counters: dict[str, dict[str, int]] = {}
        self.states: dict[str, str] = {}
        self.commanded: dict[str, list[np.ndarray]] = defaultdict(list)
        self.measured: dict[str, list[np.ndarray]] = defaultdict(list)
        self.bad_sim_status: list[str] = []
        self._lock = threading.Lock()
        self._lcm.subscribe("SYNTELEOP_STATUS", self._on_status)
        for channel in self._robot_status:
            self._lcm.subscribe(channel, self._on_robot)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="monitor", daemon=True)
        self._thread.start()

    def _on_status(self, _channel, data):
        msg = self._status_t.decode(data)
        name = next((n for n, pid in self.pids.items() if pid == msg.pid), None)
        if name is None:
            return
        with self._lock:
            self.heartbeats[name].append(time.monotonic())
            self.counters[name] = dict(zip(msg.counter_names, msg.counter_values, strict=True))
            self.states[name] = msg.state

    def _on_robot(self, channel, data):
        try:
            msg = self._robot_status[channel].decode(data)
        except Exception:  # noqa: BLE001 - our own fuzz on the same channel
            return
        if msg.utime < 0:
            return  # our own fuzz (marked), not the simulation's
        n = JOINTS[channel]
        if msg.num_joints != n:
            self.bad_sim_status.append(f"{channel} num_joints={msg.num_joints} utime={msg.utime}")
            return
        with self._lock:
            self.commanded[channel].append(np.array(msg.joint_position_commanded))
            self.measured[channel].append(np.array(msg.joint_position_measured))

    def _loop(self):
        while not self._stop.is_set():
            self._lcm.handle_timeout(50)

    def beats_after(self, name: str, t: float) -> int:
        """Heartbeats of `name` received after monotonic time t."""
        with self._lock:
            return sum(1 for b in self.heartbeats.get(name, []) if b > t)

    def wait_until(self, condition, timeout: float = 60.0) -> bool:
        """Wait until condition() (True) or timeout seconds pass (False)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            time.sleep(0.05)
        return bool(condition())

    def wait_for(self, names, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if all(self.heartbeats.get(n) for n in names):
                    return
            time.sleep(0.1)
        missing = [n for n in names if not self.heartbeats.get(n)]
        raise AssertionError(f"no heartbeat within {timeout} s from {missing}")

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)


# --- the processes --------------------------------------------------------------------------


@pytest.fixture
def processes(lcm_url, drake_models_dir, tmp_path):
    """sim, retarget, arm (sliders + page) and tracker on the test's URL; stopped by PID at the end."""
    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    env.pop("SYNTELEOP_HEADLESS", None)
    cli = [sys.executable, "-m", "synteleop.cli"]
    commands = {
        "sim": [*cli, "sim", "--meshcat", "off", "--summary", str(tmp_path / "sim_summary.json")],
        "retarget": [*cli, "retarget"],
        "arm": [*cli, "arm"],
        "tracker": [*cli, "tracker", "--synthetic", "power", "--start-on", "iiwa_command"],
    }
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    try:
        for name, argv in commands.items():
            logs[name] = (tmp_path / f"{name}.log").open("w")
            procs[name] = subprocess.Popen(
                [*argv, "--lcm-url", lcm_url, "--duration", "900"],
                stdout=logs[name],
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        yield procs
    finally:
        for proc in procs.values():
            stop_process(proc)
        for f in logs.values():
            f.close()


def _limits():
    from synteleop.allegro_map import allegro_limits_from_model
    from synteleop.robot import IIWA_JOINT_NAMES
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.controllers import make_control_plant
    from synteleop.sim.scene import joint_limits

    allegro = allegro_limits_from_model()
    iiwa_lo, iiwa_hi = joint_limits(make_control_plant(load_sim_config()), IIWA_JOINT_NAMES)
    return {"IIWA_STATUS": (iiwa_lo, iiwa_hi), "ALLEGRO_STATUS": (allegro.lower, allegro.upper)}


def _landmark_frames() -> list:
    from synteleop.synthetic_operator import SyntheticOperator, make_script

    op = SyntheticOperator(make_script("power"), seed=1)
    return [f for f in (op.frame(t) for t in np.linspace(0.0, 6.0, 40)) if f.tracking]


def _tail(path: Path, n: int = 30) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-n:]) if path.exists() else ""


EXPECTED_REJECTIONS = {
    "retarget": ("HAND_LANDMARKS_rejected_decode", "TELEOP_MODE_rejected_decode", "mode_rejected"),
    "sim": (
        "iiwa_rejected_decode",
        "allegro_rejected_decode",
        "iiwa_rejected",
        "allegro_rejected",
        "IIWA_COMMAND_received_bad",
        "ALLEGRO_COMMAND_received_bad",
        "HAND_LANDMARKS_rejected_decode",
    ),
    "arm": ("IIWA_STATUS_rejected_decode", "ALLEGRO_STATUS_rejected_decode", "OBJECT_STATE_rejected_decode"),
}


def test_fuzz_every_subscribed_channel(processes, lcm_url, fuzz_count, tmp_path):
    import lcm

    limits = _limits()
    maps = []
    for i, text in enumerate(MALFORMED_MAPS):
        maps.append(tmp_path / f"malformed_map_{i}.yaml")
        maps[-1].write_text(text)
    fuzzer = Fuzzer(SEED, _landmark_frames(), [str(m) for m in maps])
    monitor = Monitor(lcm_url, {name: p.pid for name, p in processes.items()})
    try:
        monitor.wait_for(processes, timeout=90)
        # Wait until the arm's commands reach the simulation (the arm is the slowest to start).
        assert monitor.wait_until(lambda: monitor.counters.get("sim", {}).get("IIWA_COMMAND_received", 0) > 0), (
            "the arm's commands never reached the simulation"
        )
        bus = lcm.LCM(lcm_url)
        channels = list(fuzzer.types)
        period = 1.0 / RATE_HZ
        start = time.monotonic()
        heartbeat_gaps = {n: 0.0 for n in processes}
        for i in range(fuzz_count):
            for channel in channels:
                bus.publish(channel, fuzzer.next(channel))
            delay = start + (i + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if i % 200 == 0:
                dead = {n: p.returncode for n, p in processes.items() if p.poll() is not None}
                assert not dead, f"died during the fuzz: {dead}\n" + "\n".join(
                    f"--- {n}\n{_tail(tmp_path / f'{n}.log')}" for n in dead
                )
        fuzz_end = time.monotonic()
        fuzz_wall = fuzz_end - start
        # The last counters: two heartbeats of every process after the fuzz (the first may predate its last drain).
        monitor.wait_until(lambda: all(monitor.beats_after(n, fuzz_end) >= 2 for n in processes))
        now = time.monotonic()
        with monitor._lock:
            for name in processes:
                beats = [b for b in monitor.heartbeats[name] if b >= start]
                heartbeat_gaps[name] = max(np.diff([start, *beats, now])) if beats else math.inf
            counters = {n: dict(c) for n, c in monitor.counters.items()}
            commanded = {ch: np.array(v) for ch, v in monitor.commanded.items()}
            measured = {ch: np.array(v) for ch, v in monitor.measured.items()}
    finally:
        monitor.close()

    report = [f"fuzz: {fuzz_count} messages per channel in {fuzz_wall:.1f} s (seed {SEED})"]
    for channel in channels:
        sent = fuzzer.sent[channel]
        report.append(
            f"  {channel:16s} sent {sum(sent.values()):6d}: " + ", ".join(f"{k} {v}" for k, v in sorted(sent.items()))
        )
    for name in processes:
        rejections = {k: v for k, v in counters.get(name, {}).items() if "reject" in k or "clamp" in k}
        report.append(f"  {name:9s} alive={processes[name].poll() is None} max heartbeat gap {heartbeat_gaps[name]:.1f} s "
                      f"{rejections}")  # fmt: skip
    sim = counters.get("sim", {})
    for channel, robot in (("IIWA_COMMAND", "iiwa"), ("ALLEGRO_COMMAND", "allegro")):
        seen = sum(sim.get(f"{robot}_{k}", 0) for k in ("accepted", "rejected", "rejected_decode"))
        received = sim.get(f"{channel}_received", 0)
        ours_bad = sum(v for k, v in fuzzer.sent[channel].items() if k != "valid")
        report.append(
            f"  sim {channel}: received {received} (ours {sum(fuzzer.sent[channel].values())}, the rest from the "
            f"arm/retarget), received_bad {sim.get(f'{channel}_received_bad', 0)} (bad of ours {ours_bad}), "
            f"in the diagram: rejected_decode {sim.get(f'{robot}_rejected_decode', 0)}, rejected "
            f"{sim.get(f'{robot}_rejected', 0)}, clamped {sim.get(f'{robot}_clamped', 0)}, accepted "
            f"{sim.get(f'{robot}_accepted', 0)}, superseded unseen within a step {received - seen}"
        )
    excursions = {}
    for channel, (lo, hi) in limits.items():
        q = commanded.get(channel, np.zeros((0, len(lo))))
        finite = bool(np.isfinite(q).all())
        excursion = float(np.max(np.maximum(lo - q, q - hi), initial=0.0)) if finite else math.inf
        excursions[channel] = (q.shape[0], finite, excursion)
        m = measured.get(channel, np.zeros((0, len(lo))))
        report.append(f"  sim {channel}: {q.shape[0]} messages, commanded finite={finite}, max excursion beyond limits "
                      f"{excursion:.3g} rad, max |commanded| {np.abs(q).max(initial=0):.3f} rad, "
                      f"measured finite={bool(np.isfinite(m).all())}")  # fmt: skip
    text = "\n".join(report)
    print(text)
    (tmp_path / "fuzz_report.txt").write_text(text + "\n")

    for name, proc in processes.items():
        assert proc.poll() is None, f"{name} died (exit {proc.returncode}):\n{_tail(tmp_path / f'{name}.log')}\n{text}"
        # The heartbeat (1 Hz) may lag while a process works through a burst (retarget: up to ~5 s on
        # 2 loaded cores, see MAX_HEARTBEAT_GAP_S); it must never stop.
        assert heartbeat_gaps[name] < MAX_HEARTBEAT_GAP_S, (
            f"{name}: no heartbeat for {heartbeat_gaps[name]:.1f} s\n{text}"
        )
        assert monitor.heartbeats[name][-1] > fuzz_end, f"{name}: no heartbeat after the fuzz\n{text}"
    for name, keys in EXPECTED_REJECTIONS.items():
        for key in keys:
            assert counters[name].get(key, 0) > 0, f"{name}: no {key} counted\n{text}"
    assert not monitor.bad_sim_status, monitor.bad_sim_status[:5]
    for channel, (n, finite, excursion) in excursions.items():
        assert n > 100, f"too few {channel} messages from the simulation ({n})"
        assert finite, f"non-finite joint_position_commanded on {channel}"
        assert excursion == 0.0, f"{channel}: commanded {excursion} rad beyond the joint limits"


# --- what the fuzz found in processes this file does not own -----------------------------------


def _start(name: str, argv: list[str], lcm_url: str, env: dict, tmp_path: Path) -> subprocess.Popen:
    log = (tmp_path / f"{name}.log").open("w")
    return subprocess.Popen(
        [sys.executable, "-m", "synteleop.cli", *argv, "--lcm-url", lcm_url, "--duration", "120"],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        start_new_session=True,
    )


def _survives(name, argv, messages, lcm_url, drake_models_dir, tmp_path) -> dict[str, int]:
    """Start one process, send (channel, bytes) messages a few times, return its last counters; fails if it dies."""
    import lcm

    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    env.pop("SYNTELEOP_HEADLESS", None)
    proc = _start(name, argv, lcm_url, env, tmp_path)
    try:
        monitor = Monitor(lcm_url, {name: proc.pid})
        try:
            monitor.wait_for([name], timeout=90)
            bus = lcm.LCM(lcm_url)
            for _ in range(5):
                for channel, data in messages:
                    bus.publish(channel, data)
                time.sleep(0.2)  # pacing, not synchronisation: five bursts, none overflowing a receive buffer
            sent = time.monotonic()
            # Two heartbeats after the last message: the second carries counters that include its handling.
            assert monitor.wait_until(lambda: monitor.beats_after(name, sent) >= 2 or proc.poll() is not None)
            assert proc.poll() is None, f"{name} died (exit {proc.returncode}):\n{_tail(tmp_path / f'{name}.log')}"
            with monitor._lock:
                return dict(monitor.counters[name])
        finally:
            monitor.close()
    finally:
        stop_process(proc)


def test_arm_survives_overflowing_object_quaternions(lcm_url, drake_models_dir, tmp_path):
    """Found by the first fuzz run: q / norm(q) with a norm that overflows killed the arm (fixed in b9da31c)."""
    from synteleop_lcm import object_state_t

    messages = []
    for q in ([1e308, 1e308, -1e308, 1e308], [1e200, 0.0, 0.0, 0.0], [5e-324, 0.0, 0.0, 0.0]):
        objects = object_state_t()
        objects.utime, objects.num_objects, objects.name = 1, 1, ["sphere"]
        objects.position, objects.quaternion = [[0.6, 0.0, 0.04]], [q]
        objects.linear_velocity = objects.angular_velocity = [[0.0, 0.0, 0.0]]
        messages.append(("OBJECT_STATE", objects.encode()))
    _survives("arm", ["arm"], messages, lcm_url, drake_models_dir, tmp_path)


def test_arm_counts_bad_status_values(lcm_url, drake_models_dir, tmp_path):
    from drake import lcmt_allegro_status, lcmt_iiwa_status

    from synteleop_lcm import object_state_t

    objects = object_state_t()
    objects.utime, objects.num_objects, objects.name = 1, 1, ["sphere"]
    objects.position, objects.quaternion = [[math.nan, 0.0, 0.04]], [[1.0, 0.0, 0.0, 0.0]]
    objects.linear_velocity = objects.angular_velocity = [[0.0, 0.0, 0.0]]
    iiwa = lcmt_iiwa_status()
    iiwa.utime, iiwa.num_joints = -1, 7
    for field in STATUS_FIELDS["IIWA_STATUS"]:
        setattr(iiwa, field, [math.nan] * 7)
    allegro = lcmt_allegro_status()
    allegro.utime, allegro.num_joints = -1, 15
    for field in STATUS_FIELDS["ALLEGRO_STATUS"]:
        setattr(allegro, field, [0.1] * 15)
    messages = [
        ("OBJECT_STATE", objects.encode()),
        ("IIWA_STATUS", iiwa.encode()),
        ("ALLEGRO_STATUS", allegro.encode()),
    ]
    counters = _survives("arm", ["arm"], messages, lcm_url, drake_models_dir, tmp_path)
    for channel in ("OBJECT_STATE", "IIWA_STATUS", "ALLEGRO_STATUS"):
        assert counters.get(f"{channel}_rejected_invalid", 0) > 0, counters


def test_arm_page_survives_bad_status_sources(lcm_url, drake_models_dir, tmp_path):
    """The operator page's status sources (processes/operator_panel.py): undecodable messages are counted, and
    decodable ones with absurd values (NaN forces, unknown codes, ragged arrays, huge counters) never fail a row."""
    from synteleop_lcm import contact_summary_t, process_status_t, synergy_state_t, teleop_mode_t

    contacts = contact_summary_t()
    contacts.digit_names = ["index", "middle", "ring", "thumb", "palm"]
    contacts.num_objects, contacts.object, contacts.num_digits = 2, ["sphere", "\x00" * 40], [5, -3]
    contacts.digits, contacts.total_normal_force = ["index thumb", "%s {0}"], [math.nan, -math.inf]
    contacts.touching, contacts.normal_force, contacts.grasped = [[True] * 5] * 2, [[math.inf] * 5] * 2, [True, False]
    synergy = synergy_state_t()
    synergy.k, synergy.projection, synergy.num_coefficients, synergy.coefficients = -128, 99, 0, []
    synergy.residual, synergy.basis_id = math.nan, ""
    applied = teleop_mode_t()
    applied.k, applied.projection, applied.pause, applied.retargeter, applied.map_variant = 127, -5, 7, "{}", "%d"
    sim = process_status_t()
    sim.process, sim.state, sim.num_counters = "sim", "running", 2
    sim.counter_names, sim.counter_values = ["capture_to_applied_samples", "capture_to_applied_median_us"], [
        2**62, -(2**63)]  # fmt: skip
    bad = [os.urandom(40), b"", b"\x00" * 7]
    messages = [("CONTACT_SUMMARY", contacts.encode()), ("SYNERGY_STATE", synergy.encode()),
                ("TELEOP_MODE_APPLIED", applied.encode()), ("SYNTELEOP_STATUS", sim.encode()),
                ("IIWA_STATUS", b"short")]  # fmt: skip
    for channel in ("CONTACT_SUMMARY", "SYNERGY_STATE", "TELEOP_MODE_APPLIED", "HAND_LANDMARKS"):
        messages += [(channel, data) for data in bad]
    counters = _survives("arm", ["arm"], messages, lcm_url, drake_models_dir, tmp_path)
    for channel in ("CONTACT_SUMMARY", "SYNERGY_STATE", "TELEOP_MODE_APPLIED", "HAND_LANDMARKS"):
        assert counters.get(f"{channel}_rejected_decode", 0) > 0, counters
    assert counters.get("IIWA_STATUS_rejected_short", 0) > 0, counters
    assert counters.get("draw_errors", 0) == 0, counters


def test_retarget_survives_a_malformed_map_file(lcm_url, drake_models_dir, tmp_path):
    """Found by the first fuzz run: a malformed map file killed the retarget (fixed in b9da31c)."""
    from synteleop_lcm import teleop_mode_t

    messages = []
    for i, text in enumerate(MALFORMED_MAPS):
        path = tmp_path / f"bad_map_{i}.yaml"
        path.write_text(text)
        msg = teleop_mode_t()
        msg.utime, msg.k, msg.projection, msg.pause = 1 + i, teleop_mode_t.UNCHANGED, teleop_mode_t.UNCHANGED, -1
        msg.retargeter, msg.map_variant = "", str(path)
        messages.append(("TELEOP_MODE", msg.encode()))
    counters = _survives("retarget", ["retarget"], messages, lcm_url, drake_models_dir, tmp_path)
    assert counters.get("mode_rejected", 0) >= 4, counters
