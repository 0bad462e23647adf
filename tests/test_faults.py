"""The pipeline under faults: a flood on HAND_LANDMARKS, and SIGKILLed processes under `synteleop up`."""

import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest

from synteleop.processes.tracker import landmarks_message
from synteleop.synthetic_operator import SyntheticOperator, make_script


class Listener:
    """Collects ALLEGRO_COMMAND receipt times and utimes, and the retarget heartbeat counters."""

    def __init__(self, lcm_url):
        import lcm
        from drake import lcmt_allegro_command

        from synteleop_lcm import process_status_t

        self.commands, self.counters, self.pids = [], {}, {}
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

    def _loop(self):
        while not self._stop.is_set():
            self._lcm.handle_timeout(20)

    def close(self):
        self._stop.set()
        self._thread.join(5)


def _tail(path, n=40) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-n:]) if path.exists() else ""


def _stop(proc, timeout=10):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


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
        deadline = time.time() + 60
        while "retarget" not in listener.counters and time.time() < deadline:
            time.sleep(0.2)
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
        time.sleep(1.5)
        # After the flood: one fresh message is answered at once (no backlog).
        probe_utime = int(time.time() * 1e6)
        lc.publish(
            "HAND_LANDMARKS",
            landmarks_message(n, probe_utime, world=frames[0].world, image=frames[0].image, utime=probe_utime).encode(),
        )
        t_probe = time.time()
        while time.time() - t_probe < 2.0 and not any(u == probe_utime for _, u in listener.commands):
            time.sleep(0.01)
        answered = [t for t, u in listener.commands if u == probe_utime]
        time.sleep(1.2)  # one more heartbeat with the final counters
        counters = listener.counters["retarget"]
    finally:
        _stop(retarget)
        listener.close()
    assert retarget.returncode == 0
    assert answered and answered[0] - t_probe < 0.5, "a message after the flood waited behind a backlog"
    flood = [(t, u) for t, u in listener.commands if t <= flood_end]
    latency_ms = np.array([t * 1e3 - u / 1e3 for t, u in flood])
    assert np.median(latency_ms) < 100 and np.percentile(latency_ms, 99) < 500, np.percentile(latency_ms, [50, 99])
    assert counters.get("landmarks_dropped_stale", 0) + counters.get("commands", 0) >= 0.9 * n
    assert rss_after - rss_before < 50e6, (rss_before, rss_after)
    print(f"flood: {n} msgs in {seconds:.0f} s; commands {counters.get('commands')}, dropped stale "
          f"{counters.get('landmarks_dropped_stale', 0)}; latency median {np.median(latency_ms):.1f} ms p99 "
          f"{np.percentile(latency_ms, 99):.1f} ms; RSS {rss_before / 1e6:.1f} -> {rss_after / 1e6:.1f} MB")  # fmt: skip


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

    Each is respawned within 2 s and comes back on the bus; the flow it feeds resumes. While the
    tracker or the retargeting service is down the simulation's watchdog holds the hand (posture
    steady, watchdog counted); while the simulation is down the other three keep running (same
    PIDs) and the new simulation receives their commands.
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
    try:
        deadline = time.time() + 120
        while not set(names) <= set(bus.pids) and time.time() < deadline:
            time.sleep(0.2)
        assert set(names) <= set(bus.pids), f"not all processes came up: {sorted(bus.pids)}"
        time.sleep(3.0)
        for name in names:
            old = bus.pids[name]
            others = {n: bus.pids[n] for n in names if n != name}
            watchdog_before = bus.counters.get("sim", {}).get("allegro_watchdog_timeouts", 0)
            psutil.Process(old).kill()
            killed = time.time()
            new, respawn_s = _respawned_pid(up.pid, name, old, timeout=30)
            assert new is not None, f"{name} was not respawned"
            while bus.pids.get(name) != new and time.time() - killed < 90:
                time.sleep(0.1)
            assert bus.pids.get(name) == new, f"{name}: the new process never sent a heartbeat\n" + _tail(up_log)
            back = time.time()
            time.sleep(3.0)
            entry = {"respawn_s": round(respawn_s, 3), "back_on_bus_s": round(back - killed, 2)}
            # The flow downstream of the killed process resumes.
            flows = {"tracker": bus.commands, "retarget": bus.commands, "arm": bus.iiwa_times, "sim": bus.status}
            resumed = _after([x[0] if isinstance(x, tuple) else x for x in flows[name]], back)
            entry["resumed_messages_3s"] = resumed
            assert resumed > 30, (name, resumed)
            if name in ("tracker", "retarget"):
                # No ALLEGRO_COMMAND during the outage (after the last one in flight): the watchdog holds.
                first_new = min([t for t, _ in list(bus.commands) if t > killed + 0.3], default=back)
                # From 1 s after the kill: the last command has been reached and the watchdog (0.5 s) holds.
                outage = [q for t, q in list(bus.status) if killed + 1.0 < t < min(back, first_new)]
                if len(outage) > 2:
                    drift = float(np.max(np.abs(np.array(outage) - outage[0])))
                    entry["held_posture_drift_rad"] = round(drift, 4)
                    assert drift < 0.05, (name, drift)
                    assert bus.counters["sim"]["allegro_watchdog_timeouts"] > watchdog_before, name
            if name == "sim":
                # The others kept running (no restart) and the new simulation hears them.
                assert {n: bus.pids[n] for n in others} == others
                received = bus.counters["sim"]
                entry["new_sim_received"] = {k: received[k] for k in ("ALLEGRO_COMMAND_received",
                                                                      "IIWA_COMMAND_received")}  # fmt: skip
                assert received["ALLEGRO_COMMAND_received"] > 30 and received["IIWA_COMMAND_received"] > 30
            report[name] = entry
    finally:
        _stop(up, timeout=30)
        bus.close()
    print(f"kill/respawn: {report}")
    assert all(entry["respawn_s"] < 2.0 for entry in report.values()), report
