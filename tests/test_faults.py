"""The pipeline under faults: a flood on HAND_LANDMARKS, and SIGKILLed processes under `synteleop up`.

No wall-clock figure is asserted (latencies and respawn times are printed; speeds belong in `synteleop bench`):
the tests wait on events (a heartbeat, a message, a PID change) with generous timeouts.
"""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest

from synteleop.processes.tracker import landmarks_message
from synteleop.synthetic_operator import SyntheticOperator, make_script

from .conftest import stop_process, wait_until


class Listener:
    """Collects ALLEGRO_COMMAND receipt times and utimes, and the retarget heartbeat counters."""

    def __init__(self, lcm_url):
        import lcm
        from drake import lcmt_allegro_command

        from synteleop_lcm import process_status_t

        self.commands, self.counters, self.pids, self.beats = [], {}, {}, 0
        self._lcm = lcm.LCM(lcm_url)
        self._lcm.subscribe(
            "ALLEGRO_COMMAND", lambda _c, d: self.commands.append((time.time(), lcmt_allegro_command.decode(d).utime))
        )
        self._lcm.subscribe("SYNTELEOP_STATUS", self._on_status)
        self._types = process_status_t
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _on_status(self, _c, data):
        msg = self._types.decode(data)
        self.counters[msg.process] = dict(zip(msg.counter_names, msg.counter_values, strict=True))
        self.pids[msg.process] = msg.pid
        self.beats += 1

    def _loop(self):
        while not self._stop.is_set():
            self._lcm.handle_timeout(20)

    def close(self):
        self._stop.set()
        self._thread.join(5)


def test_only_the_newest_waiting_landmarks_are_processed(lcm_url, drake_models_dir):
    """The retargeting service's loop, in process: 10 waiting messages give one command, for the newest, and 9
    stale drops; nothing is left behind (the next step has nothing to do). (10: the kernel's default receive
    buffer holds about 30 of these datagrams.)"""
    import lcm
    from drake import lcmt_allegro_command

    from synteleop.processes.retarget import RetargetProcess, build_core
    from synteleop.processes.runtime import ProcessRuntime
    from synteleop.retarget_core import RetargetConfig

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rt = ProcessRuntime("retarget", lcm_url)
    finally:
        for sig, handler in handlers.items():  # ProcessRuntime installs its own; give pytest back its Ctrl-C
            signal.signal(sig, handler)
    service = RetargetProcess(rt, build_core(RetargetConfig()), publish_extras=False)
    listener = lcm.LCM(lcm_url)
    commands = []
    listener.subscribe("ALLEGRO_COMMAND", lambda _c, d: commands.append(lcmt_allegro_command.decode(d).utime))
    frame = SyntheticOperator(make_script("open")).frame(0.0)
    sender = lcm.LCM(lcm_url)
    for i in range(10):
        sender.publish(
            "HAND_LANDMARKS",
            landmarks_message(i, 1_000 + i, world=frame.world, image=frame.image, utime=1_000 + i).encode(),
        )

    def received() -> int:
        rt.drain(0.05)
        return rt.counters["landmarks_dropped_stale"] + (service._pending is not None)

    assert wait_until(lambda: received() >= 10, poll=0.0), received()
    assert service.process_pending() is not None
    assert service.process_pending() is None  # no backlog
    assert wait_until(lambda: listener.handle_timeout(100) >= 0 and bool(commands), poll=0.0)
    listener.handle_timeout(200)  # a second command, if one was (wrongly) sent
    assert commands == [1_009]
    assert rt.counters["commands"] == 1 and rt.counters["landmarks_dropped_stale"] == 9


def test_the_service_reports_its_share_of_the_latency_and_ignores_foreign_stamps(lcm_url, drake_models_dir):
    """In process: each landmarks message gives one receipt sample, each command one landmarks -> command sample
    (no earlier than the receipt); a stamp a minute old (a replayed log's) or from the future gives none."""
    import lcm

    from synteleop.processes.retarget import RetargetProcess, build_core
    from synteleop.processes.runtime import ProcessRuntime, now_utime
    from synteleop.retarget_core import RetargetConfig

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rt = ProcessRuntime("retarget", lcm_url)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    service = RetargetProcess(rt, build_core(RetargetConfig()), publish_extras=False)
    frame = SyntheticOperator(make_script("open")).frame(0.0)
    sender = lcm.LCM(lcm_url)
    stamps = []
    for i, offset_us in enumerate((0, 0, -120_000_000, 0, 3_600_000_000)):
        stamp = now_utime() + offset_us
        stamps.append(stamp)
        sender.publish("HAND_LANDMARKS", landmarks_message(i, stamp, world=frame.world, image=frame.image,
                                                           utime=stamp).encode())  # fmt: skip
        assert wait_until(lambda: rt.drain(0.05) > 0 or service._pending is not None, poll=0.0)
        assert service.process_pending() is not None
    summary = service.summary()
    receipt, command = summary["landmarks_receipt_ms"], summary["landmarks_to_command_ms"]
    assert receipt["count"] == 3 and command["count"] == 3, summary
    assert summary["counters"]["commands"] == 5
    assert 0.0 <= receipt["median"] <= command["median"] and receipt["max"] <= command["max"] < 60_000


def test_the_service_writes_its_summary_at_exit(lcm_url, drake_models_dir, tmp_path):
    """`synteleop retarget --summary FILE` writes the counters and both latencies when its --duration ends."""
    import json

    import lcm

    from synteleop.processes.runtime import now_utime

    out = tmp_path / "retarget_summary.json"
    proc = subprocess.Popen([sys.executable, "-m", "synteleop.cli", "retarget", "--lcm-url", lcm_url,
                             "--duration", "4", "--summary", str(out)])  # fmt: skip
    try:
        sender, frame = lcm.LCM(lcm_url), SyntheticOperator(make_script("open")).frame(0.0)
        deadline = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < deadline:
            stamp = now_utime()
            sender.publish("HAND_LANDMARKS", landmarks_message(0, stamp, world=frame.world, image=frame.image,
                                                               utime=stamp).encode())  # fmt: skip
            time.sleep(1 / 30)
        assert proc.wait(timeout=10) == 0
    finally:
        stop_process(proc)
    summary = json.loads(out.read_text())
    commands = summary["counters"]["commands"]
    assert commands > 0 and summary["landmarks_to_command_ms"]["count"] == commands, summary
    assert summary["landmarks_receipt_ms"]["count"] >= commands


def _tail(path, n=40) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-n:]) if path.exists() else ""


@pytest.mark.slow
def test_flood_on_landmarks_is_dropped_bounded_and_leaves_no_backlog(lcm_url, drake_models_dir, request):
    """10x the nominal 30 Hz on HAND_LANDMARKS: stale messages dropped and counted, memory and latency bounded."""
    import lcm

    seconds = 30.0 if request.config.getoption("--long") else 8.0
    listener = Listener(lcm_url)
    retarget = subprocess.Popen([sys.executable, "-m", "synteleop.cli", "retarget", "--lcm-url", lcm_url],
                                stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        lc = lcm.LCM(lcm_url)
        frames = [SyntheticOperator(make_script("tour", period_s=1.0)).frame(i / 30.0) for i in range(60)]
        assert wait_until(lambda: "retarget" in listener.counters), "the retargeting service never sent a heartbeat"
        proc = psutil.Process(retarget.pid)
        rss_before = proc.memory_info().rss
        start, n = time.time(), 0
        while time.time() - start < seconds:
            msg = landmarks_message(n, int(time.time() * 1e6), world=frames[n % 60].world, image=frames[n % 60].image)
            lc.publish("HAND_LANDMARKS", msg.encode())
            n += 1
            time.sleep(max(0.0, start + n / 300.0 - time.time()))
        flood_end = time.time()
        rss_after = proc.memory_info().rss
        # After the flood: a fresh message is answered.
        probe_utime = int(time.time() * 1e6)
        lc.publish(
            "HAND_LANDMARKS",
            landmarks_message(n, probe_utime, world=frames[0].world, image=frames[0].image, utime=probe_utime).encode(),
        )
        t_probe = time.time()
        wait_until(lambda: any(u == probe_utime for _, u in listener.commands))
        answered = [t for t, u in listener.commands if u == probe_utime]
        # A heartbeat sent after the answer carries the final counters.
        beats = listener.beats
        wait_until(lambda: listener.beats > beats + 1)
        counters = listener.counters["retarget"]
    finally:
        stop_process(retarget)
        listener.close()
    assert retarget.returncode == 0
    assert answered, "no answer to a fresh message after the flood"
    flood = [(t, u) for t, u in listener.commands if t <= flood_end]
    latency_ms = np.array([t * 1e3 - u / 1e3 for t, u in flood])
    # Every message was answered or counted as a stale drop (UDP may lose a few under the flood).
    assert counters.get("landmarks_dropped_stale", 0) + counters.get("commands", 0) >= 0.9 * n
    assert rss_after - rss_before < 50e6, (rss_before, rss_after)
    print(f"flood: {n} msgs in {seconds:.0f} s; commands {counters.get('commands')}, dropped stale "
          f"{counters.get('landmarks_dropped_stale', 0)}; latency median {np.median(latency_ms):.1f} ms p99 "
          f"{np.percentile(latency_ms, 99):.1f} ms; fresh message answered in {answered[0] - t_probe:.3f} s; "
          f"RSS {rss_before / 1e6:.1f} -> {rss_after / 1e6:.1f} MB")  # fmt: skip


PIPELINE_YAML = """
variables:
  LCM_URL: "{lcm_url}"
commands:
  - name: sim
    exec: ["${{PYTHON}}", "-m", "synteleop.cli", "sim", "--lcm-url", "${{LCM_URL}}", "--meshcat", "off",
           "--summary", "{summary}"]
    auto_respawn: true
  - name: retarget
    exec: ["${{PYTHON}}", "-m", "synteleop.cli", "retarget", "--lcm-url", "${{LCM_URL}}"]
    auto_respawn: true
  - name: tracker
    exec: ["${{PYTHON}}", "-m", "synteleop.cli", "tracker", "--lcm-url", "${{LCM_URL}}", "--synthetic", "tour"]
    auto_respawn: true
  - name: arm
    exec: ["${{PYTHON}}", "-m", "synteleop.cli", "arm", "--lcm-url", "${{LCM_URL}}"]
    auto_respawn: true
groups:
  - name: pipeline
    commands: []
    include: [sim, retarget, tracker, arm]
default: [pipeline]
"""


class BusRecorder(Listener):
    """Listener plus arrival times of IIWA_COMMAND and ALLEGRO_STATUS (with the measured hand posture)."""

    def __init__(self, lcm_url):
        super().__init__(lcm_url)
        from drake import lcmt_allegro_status

        self.iiwa_times, self.status = [], []
        self._lcm.subscribe("IIWA_COMMAND", lambda _c, _d: self.iiwa_times.append(time.time()))
        self._lcm.subscribe("ALLEGRO_STATUS", lambda _c, d: self.status.append(
            (time.time(), np.array(lcmt_allegro_status.decode(d).joint_position_measured))))  # fmt: skip


def _after(times, t0):
    return sum(1 for t in list(times) if t > t0)


def _respawned_pid(up_pid: int, name: str, old: int, timeout: float) -> tuple[int | None, float]:
    """(pid of the new `synteleop <name>` child of `up`, seconds from now until it appeared)."""
    start = time.time()
    while time.time() - start < timeout:
        for child in psutil.Process(up_pid).children():
            try:
                words = child.cmdline()
            except psutil.Error:
                continue
            if child.pid != old and name in words:
                return child.pid, time.time() - start
        time.sleep(0.01)
    return None, time.time() - start


@pytest.mark.slow
def test_each_killed_process_is_respawned_and_the_pipeline_resumes(lcm_url, drake_models_dir, tmp_path):
    """SIGKILL tracker, retarget, arm and sim in turn under `synteleop up`, during a running pipeline.

    Each is respawned and comes back on the bus; the flow it feeds resumes. While the tracker or the
    retargeting service is down the simulation's watchdog holds the hand (posture steady, watchdog counted):
    each is frozen (SIGSTOP) first, so the outage lasts until the watchdog has tripped and the held posture has
    been seen, however fast a respawn is, then SIGKILLed. While the simulation is down the other three keep
    running (same PIDs) and the new simulation receives their commands. Respawn times are printed, not asserted
    (the supervisor's back-off is tested in test_procman.py).
    """
    config = tmp_path / "procman.yaml"
    config.write_text(PIPELINE_YAML.format(lcm_url=lcm_url, summary=tmp_path / "sim_summary.json"))
    bus = BusRecorder(lcm_url)
    # The manager's (and its children's) output goes to a file: an undrained pipe would fill and block them.
    up_log = tmp_path / "up.log"
    with up_log.open("w") as out:
        up = subprocess.Popen([sys.executable, "-m", "synteleop.cli", "up", "--config", str(config), "pipeline"],
                              stdout=out, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    names = ("tracker", "retarget", "arm", "sim")
    report = {}
    frozen = []  # a SIGSTOPped process not yet SIGKILLed

    def kill_and_check(name: str) -> dict:
        old = bus.pids[name]
        others = {n: bus.pids[n] for n in names if n != name}
        entry = {}
        if name in ("tracker", "retarget"):
            # No ALLEGRO_COMMAND while it is down: the watchdog trips, is counted, and holds the hand.
            watchdog_before = bus.counters["sim"].get("allegro_watchdog_timeouts", 0)
            frozen.append(old)
            os.kill(old, signal.SIGSTOP)
            tripped = wait_until(lambda: bus.counters["sim"].get("allegro_watchdog_timeouts", 0) > watchdog_before)
            assert tripped, (name, bus.counters["sim"])
            t_trip = time.time()
            assert wait_until(lambda: _after([t for t, _ in list(bus.status)], t_trip) >= 50), name
            assert _after([t for t, _ in list(bus.commands)], t_trip) == 0, f"{name}: commands while it was down"
            held = np.array([q for t, q in list(bus.status) if t > t_trip])
            drift = float(np.max(np.abs(held - held[0])))
            entry["held_posture_drift_rad"] = round(drift, 4)
            assert drift < 0.05, (name, drift)
        psutil.Process(old).kill()
        frozen.clear()
        killed = time.time()
        new, respawn_s = _respawned_pid(up.pid, name, old, timeout=60)
        assert new is not None, f"{name} was not respawned\n" + _tail(up_log)
        assert wait_until(lambda: bus.pids.get(name) == new, 120), (
            f"{name}: the new process never sent a heartbeat\n" + _tail(up_log)
        )
        back = time.time()
        entry.update(respawn_s=round(respawn_s, 3), back_on_bus_s=round(back - killed, 2))
        # The flow downstream of the killed process resumes.
        flow = {"tracker": bus.commands, "retarget": bus.commands, "arm": bus.iiwa_times, "sim": bus.status}[name]

        def resumed() -> int:
            return _after([x[0] if isinstance(x, tuple) else x for x in list(flow)], back)

        assert wait_until(lambda: resumed() > 30), (name, resumed())
        if name == "sim":
            # The others kept running (no restart) and the new simulation hears them.
            assert {n: bus.pids[n] for n in others} == others

            def heard() -> bool:
                received = bus.counters["sim"]
                return bus.pids["sim"] == new and min(received.get("ALLEGRO_COMMAND_received", 0),
                                                      received.get("IIWA_COMMAND_received", 0)) > 30  # fmt: skip

            assert wait_until(heard), bus.counters["sim"]
            entry["new_sim_received"] = {k: bus.counters["sim"][k] for k in ("ALLEGRO_COMMAND_received",
                                                                              "IIWA_COMMAND_received")}  # fmt: skip
        return entry

    try:
        assert wait_until(lambda: set(names) <= set(bus.pids), 180), f"not all processes came up: {sorted(bus.pids)}"
        # The whole pipeline flows: commands reach the simulation and it reports back.
        assert wait_until(lambda: len(bus.commands) > 30 and len(bus.status) > 30 and len(bus.iiwa_times) > 30)
        for name in names:
            report[name] = kill_and_check(name)
    finally:
        for pid in frozen:
            try:
                os.kill(pid, signal.SIGCONT)  # so that the stop below can end it
            except ProcessLookupError:
                pass
        stop_process(up, timeout=30)
        bus.close()
    print(f"kill/respawn: {report}")
