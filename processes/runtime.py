"""What every LCM process shares: the LCM handle, clean shutdown, counters, heartbeat, config.

A process is a thin shell: it decodes messages with `decode`, which counts
and logs what it rejects instead of raising, and runs a loop that stops on
SIGINT/SIGTERM or when its bounded-run limit (--duration, seconds) is reached.
Once a second it publishes a `process_status_t` heartbeat on SYNTELEOP_STATUS
with its counters, so rejections are visible on the bus (lcm-spy, logs). The
channel names of every process are `runtime.channels` (synteleop.channels:
`--channels FILE`, default the file named by SYNTELEOP_CHANNELS, else the
default names).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import time
from collections import Counter
from typing import Any

import lcm
import numpy as np

from synteleop.channels import ENV_VAR, Channels, default_channels_file, load_channels, message_utime
from synteleop.lcm_url import DEFAULT_LCM_URL
from synteleop_lcm import process_status_t

log = logging.getLogger("synteleop.processes")


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--lcm-url",
        default=os.environ.get("LCM_DEFAULT_URL", DEFAULT_LCM_URL),
        help="LCM provider URL (default: host-local multicast, ttl=0)",
    )
    add_channels_argument(parser)
    parser.add_argument(
        "--config", type=lambda path: path or None, help='YAML config file (unknown keys are errors; "" = the defaults)'
    )
    parser.add_argument("--duration", type=float, help="stop after this many seconds (bounded run)")
    parser.add_argument("--log-level", default="INFO", help="logging level")


def add_channels_argument(parser: argparse.ArgumentParser) -> None:
    """--channels FILE: the channel names (synteleop.channels), the same file for every process."""
    parser.add_argument(
        "--channels",
        default=default_channels_file(),
        help=f"YAML file of channel names (synteleop.channels.Channels; default ${ENV_VAR}, else the default names)",
    )


def channels_of(args: argparse.Namespace) -> Channels:
    """The channels of a process or tool parsed with add_channels_argument."""
    return load_channels(args.channels)


def now_utime() -> int:
    """Wall-clock time [microseconds]."""
    return int(time.time() * 1e6)


# A latency [ms] outside [0, LATENCY_WINDOW_MS) is not one: a replayed log's stamp, another host's clock.
LATENCY_WINDOW_MS = 60_000.0


def latency_ms(now: int, utime: int) -> float | None:
    """now - utime (both wall-clock utimes [us]) in ms, or None when outside [0, LATENCY_WINDOW_MS)."""
    value = (int(now) - int(utime)) / 1e3
    return value if 0.0 <= value < LATENCY_WINDOW_MS else None


def add_latency_sample(samples: list[float], now: int, utime: int, max_samples: int) -> bool:
    """Append latency_ms(now, utime) to samples, unless it is None or samples holds max_samples already;
    whether it was appended."""
    latency = latency_ms(now, utime)
    if latency is None or len(samples) >= max_samples:
        return False
    samples.append(latency)
    return True


def latency_stats(samples) -> dict:
    """{"median", "p99", "max", "count"} of latency samples [ms] (None for each figure when there are none)."""
    if len(samples) == 0:
        return {"median": None, "p99": None, "max": None, "count": 0}
    a = np.asarray(samples, float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "count": int(a.size)}  # fmt: skip


# How long a process waiting on the simulation's clock lets it stand still before giving up [s].
SIM_CLOCK_STALL_S = 60.0


class SimClock:
    """The simulation's time [s], from the utime of its IIWA_STATUS messages (None before the first).

    `wait_for(t)` handles the process's messages until that time is reached. It gives up and returns None
    when the process is asked to stop, or, with `failure` saying why, when the clock has not moved for
    `stall_s` of wall time since it last moved (or since the clock was made: the simulation died or never
    started), or when it went back (the simulation restarted: what follows its old clock cannot go on)."""

    def __init__(self, rt: ProcessRuntime, stall_s: float = SIM_CLOCK_STALL_S):
        self.rt, self.stall_s = rt, stall_s
        self.t: float | None = None
        self.failure = ""
        self._moved = time.monotonic()
        rt.lcm.subscribe(rt.channels.iiwa_status, self._on_status)

    def _on_status(self, _channel: str, data: bytes) -> None:
        utime = message_utime(data)
        if utime is None or utime < 0:
            return
        t = utime * 1e-6
        if self.t is not None and t < self.t:
            self.failure = f"the simulation's clock went back from {self.t:.3f} s to {t:.3f} s (a restart?)"
        if t != self.t:
            self._moved = time.monotonic()
        self.t = t

    def wait_for(self, t: float | None) -> float | None:
        """The simulation's time once it reaches t [s] (any time when None); None if the wait gave up."""
        while self.rt.running and not self.failure:
            if self.t is not None and (t is None or self.t >= t):
                return self.t
            if time.monotonic() - self._moved > self.stall_s:
                self.failure = f"the simulation's clock stood still for {self.stall_s:g} s"
                break
            self.rt.drain(0.05)
            self.rt.heartbeat()
        return None


class ProcessRuntime:
    """LCM handle, stop flag, counters and heartbeat of one process."""

    def __init__(
        self,
        name: str,
        lcm_url: str,
        *,
        channels: Channels | None = None,
        duration: float | None = None,
        heartbeat_period: float = 1.0,
    ):
        self.name = name
        self.channels = channels or Channels()
        self.lcm = lcm.LCM(lcm_url)
        self.lcm_url = lcm_url
        self.counters: Counter[str] = Counter()
        self.state = "starting"
        self.stop_requested = False
        self._deadline = None if duration is None else time.monotonic() + duration
        self._heartbeat_period = heartbeat_period
        self._next_heartbeat = 0.0
        self._warned: set[str] = set()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum, _frame) -> None:
        log.info("%s: %s received, stopping", self.name, signal.Signals(signum).name)
        self.stop_requested = True

    @property
    def running(self) -> bool:
        if self._deadline is not None and time.monotonic() >= self._deadline:
            return False
        return not self.stop_requested

    def count(self, key: str, n: int = 1, *, warn: str | None = None) -> None:
        """Count an event; log `warn` the first time and then every 1000th time it happens."""
        self.counters[key] += n
        if warn is not None and (key not in self._warned or self.counters[key] % 1000 == 0):
            self._warned.add(key)
            log.warning("%s: %s (%s so far: %d)", self.name, warn, key, self.counters[key])

    def decode(self, message_type, data: bytes, channel: str) -> Any | None:
        """Decoded message, or None (counted as `<channel>_rejected_decode`) for bytes that do not decode."""
        try:
            return message_type.decode(data)
        except Exception as exc:  # noqa: BLE001 - any decoding failure is bad input, never fatal
            self.count(f"{channel}_rejected_decode", warn=f"undecodable message on {channel}: {exc}")
            return None

    def heartbeat(self, force: bool = False) -> None:
        """Publish the status message when a period has passed (or now with force)."""
        t = time.monotonic()
        if not force and t < self._next_heartbeat:
            return
        self._next_heartbeat = t + self._heartbeat_period
        msg = process_status_t()
        msg.utime = now_utime()
        msg.process = self.name
        msg.pid = os.getpid()
        msg.state = self.state
        items = sorted(self.counters.items())
        msg.num_counters = len(items)
        msg.counter_names = [k for k, _ in items]
        msg.counter_values = [int(v) for _, v in items]
        self.lcm.publish(self.channels.process_status, msg.encode())

    def drain(self, timeout_s: float, max_busy_s: float = 0.1) -> int:
        """Handle pending messages, waiting up to timeout_s for the first. Returns how many.

        Returns after max_busy_s [s] of handling even when more are waiting, so a flood of
        input cannot starve the caller's loop (its processing and heartbeat).
        """
        handled = 0
        wait_ms = max(0, int(timeout_s * 1000))
        busy_until = float("inf")
        while handled < 10_000 and time.monotonic() < busy_until:
            try:
                if self.lcm.handle_timeout(wait_ms) <= 0:
                    break
            except OSError as exc:
                # A signal interrupted the wait, or the socket hiccuped: not fatal. LCM reports both as -1;
                # sleep(0) runs a pending signal handler first, so a stop request's own signal is not counted.
                time.sleep(0)
                if not self.stop_requested:
                    self.count("lcm_handle_errors")
                    if self.counters["lcm_handle_errors"] == 1:
                        log.warning("%s: LCM handle failed (counted): %r", self.name, exc)
                break
            if handled == 0:
                busy_until = time.monotonic() + max_busy_s
            handled += 1
            wait_ms = 0
        return handled

    def spin_until(self, deadline: float) -> None:
        """Handle messages as they come until time.monotonic() reaches deadline (or a stop request)."""
        while not self.stop_requested:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self.drain(remaining)


def setup_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, str(level).upper(), logging.INFO), format="%(levelname)s %(name)s: %(message)s"
    )
