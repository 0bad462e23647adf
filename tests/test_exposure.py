"""Exposure and recording: host-local LCM by default, Meshcat on localhost, no shells, complete logs."""

import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from synteleop.processes.runtime import DEFAULT_LCM_URL
from synteleop.tools import procman, up

from .conftest import stop_group, stop_process

SHELLS = {"sh", "bash", "dash", "zsh", "ksh", "csh", "fish"}


def test_default_lcm_url_is_host_local():
    assert DEFAULT_LCM_URL.startswith("udpm://239.") and "ttl=0" in DEFAULT_LCM_URL
    config = procman.load(up.SHIPPED_CONFIG)
    assert "ttl=0" in config.variables["LCM_URL"]


def test_procman_commands_never_start_a_shell():
    config = procman.load(up.SHIPPED_CONFIG)
    launches = procman.resolve(config, environ={})
    assert launches
    for name, launch in launches.items():
        program = Path(launch.argv[0]).name
        assert program not in SHELLS, f"{name} runs a shell"
        assert not (len(launch.argv) > 1 and launch.argv[1] == "-c"), f"{name} passes a command string"
    # Text with shell syntax stays one argv item, never interpreted.
    tricky = "; rm -rf / $(id) `id` | cat"
    launch = procman.resolve(config, overrides={"CAMERA": tricky}, environ={})["tracker"]
    assert tricky in launch.argv


@pytest.mark.slow
def test_meshcat_pages_bind_to_localhost_only(lcm_url, drake_models_dir):
    arm = subprocess.Popen([sys.executable, "-m", "synteleop.cli", "arm", "--lcm-url", lcm_url],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        deadline = time.time() + 90
        line = ""
        while time.time() < deadline and "operator page at" not in line:
            line = arm.stdout.readline()
        assert "http://localhost:" in line, line
        port = int(line.rsplit(":", 1)[1].strip().strip("/"))
        listening = [c for c in psutil.Process(arm.pid).net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]
        ours = [c for c in listening if c.laddr.port == port]
        assert ours and all(c.laddr.ip in ("127.0.0.1", "::1") for c in ours), listening
    finally:
        stop_process(arm)


@pytest.mark.slow
def test_lcm_logger_keeps_every_message_at_nominal_rates(tmp_path, lcm_url):
    """Publish 5 s of the pipeline's nominal traffic; the log holds every message of every channel."""
    import lcm

    logger_bin = Path(sys.executable).parent / "lcm-logger"
    log = tmp_path / "run.lcmlog"
    logger = subprocess.Popen([str(logger_bin), f"--lcm-url={lcm_url}", "--quiet", str(log)], start_new_session=True)
    rates = {"HAND_LANDMARKS": (30, 1100), "ALLEGRO_COMMAND": (30, 300), "IIWA_COMMAND": (100, 150),
             "IIWA_STATUS": (200, 450), "ALLEGRO_STATUS": (333, 600), "OBJECT_STATE": (100, 200)}  # fmt: skip
    sent = dict.fromkeys(rates, 0)

    def logged(channel: str) -> bool:
        """Publish `channel` once; whether lcm-logger has written one to the log yet."""
        lc.publish(channel, b"sync")
        try:
            return any(event.channel == channel for event in lcm.EventLog(str(log), "r"))
        except (OSError, ValueError):  # not created yet, or a partly written last event
            return False

    def wait_logged(channel: str) -> bool:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if logged(channel):
                return True
            time.sleep(0.01)
        return False

    try:
        lc = lcm.LCM(lcm_url)
        assert wait_logged("SYNC"), "lcm-logger never logged a message"  # it is subscribed
        start = time.time()
        while time.time() - start < 5.0:
            t = time.time() - start
            for channel, (hz, size) in rates.items():
                while sent[channel] < t * hz:
                    lc.publish(channel, sent[channel].to_bytes(8, "big") + os.urandom(size))
                    sent[channel] += 1
            time.sleep(0.001)
        # lcm-logger writes an event only once later traffic arrives: keep the bus busy after the last counted
        # message (what the processes' heartbeats do in a real run) until it has logged that traffic too.
        assert wait_logged("END"), "lcm-logger stopped logging"
    finally:
        stop_group(logger)  # SIGINT: lcm-logger flushes; the group: the console script and the binary it runs
    counts = dict.fromkeys(rates, 0)
    seen = {c: set() for c in rates}
    for event in lcm.EventLog(str(log), "r"):
        if event.channel in counts:
            counts[event.channel] += 1
            seen[event.channel].add(int.from_bytes(event.data[:8], "big"))
    missing = {c: sorted(set(range(sent[c])) - seen[c])[:5] for c in rates}
    print(f"published {sent}; logged {counts}; missing {missing}")
    for channel in rates:
        assert counts[channel] == sent[channel] and len(seen[channel]) == sent[channel], (channel, missing[channel])
