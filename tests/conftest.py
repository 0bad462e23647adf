"""Shared test fixtures: what a test needs from outside the repository, and per-test LCM URLs.

A test that needs something the repository does not hold (the ../shared data,
Debian's chromium or xvfb, a JDK) calls `require`, `require_shared` or
`require_program`. Locally the test is skipped with one line naming what is
missing; under CI=true it fails with that line instead, so a runner without
the data can never look green. The summary at the end counts the tests that
did not run for each missing thing.
"""

import os
import shutil
import signal
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest

from synteleop import shared
from synteleop.drake_models import ENV_VAR as DRAKE_MODELS_ENV
from synteleop.lcm_url import private_lcm_url

ON_CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")
MISSING = "missing: "
DRAKE_MODELS = "drake_models/package.xml"


def require(available: bool, what: str, how: str) -> None:
    """Skip (locally) or fail (CI=true) unless `available`; the one-line reason names `what` and `how` to get it."""
    if available:
        return
    message = f"{MISSING}{what} ({how})"
    if ON_CI:
        pytest.fail(f"CI=true and {message}", pytrace=False)
    pytest.skip(message)


def require_shared(relative: str) -> Path:
    """Path of a ../shared file; skip or fail (CI) naming it and the folder looked in."""
    path = shared.shared_path(relative)
    require(path is not None, f"../shared/{relative}", f"looked in {shared.shared_dir()}; set SYNTELEOP_SHARED")
    return path


def require_program(name: str, package: str) -> str:
    """Path of an executable on PATH; skip or fail (CI) naming it and its Debian package."""
    found = shutil.which(name)
    require(found is not None, f"program {name}", f"Debian package {package}; .ci/run installs it")
    return found


def pytest_configure(config):
    """Point Drake at ../shared/drake_models for this run when nothing else did (as `make` does).

    Done once here so that tests, and the processes they start, see one
    setting; no fixture changes the environment.
    """
    if not os.environ.get(DRAKE_MODELS_ENV):
        path = shared.shared_path(DRAKE_MODELS)
        if path is not None:
            os.environ[DRAKE_MODELS_ENV] = str(path.parent)


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """Stop a process this test started: SIGTERM, then SIGKILL after `timeout` seconds; reaped either way."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def stop_group(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> None:
    """Stop a process this test started with start_new_session=True, and all it started in turn (the
    lcm-logger console script runs the real binary as its child): `sig` to the process group, SIGKILL to it
    after `timeout` seconds if anything of it is left; the leader reaped either way (so, unlike
    guardian.stop_groups, no zombie keeps the group alive)."""
    from synteleop.tools.guardian import signal_group

    signal_group(proc.pid, sig)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        signal_group(proc.pid, signal.SIGKILL)
        proc.wait(5)
    if not wait_until(lambda: not signal_group(proc.pid, 0), timeout):
        signal_group(proc.pid, signal.SIGKILL)


def wait_until(condition, timeout: float = 60.0, poll: float = 0.05) -> bool:
    """Poll condition() until it is true (True) or `timeout` seconds pass (its last value): waits on events,
    never a fixed sleep."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(poll)
    return bool(condition())


@pytest.fixture(scope="session")
def drake_models_dir() -> Path:
    """The local drake_models folder (tests never download)."""
    value = os.environ.get(DRAKE_MODELS_ENV)
    if value:
        return Path(value)
    return require_shared(DRAKE_MODELS).parent


@pytest.fixture
def lcm_url(request) -> str:
    """A host-local (ttl=0) multicast URL on a port unique to this test and process."""
    return private_lcm_url(f"{request.node.nodeid}:{os.getpid()}")


def pytest_addoption(parser):
    parser.addoption(
        "--long",
        action="store_true",
        default=False,
        help="long mode: 10,000 fuzz messages per channel (tests/test_fuzz.py) instead of 1,000",
    )


@pytest.fixture
def fuzz_count(request) -> int:
    """Messages per channel for the fuzz tests: 1,000, or 10,000 with --long."""
    return 10_000 if request.config.getoption("--long") else 1_000


def _missing_reason(report) -> str | None:
    """The `require` line of a skipped or failed report, or None."""
    if report.skipped and isinstance(report.longrepr, tuple):
        text = str(report.longrepr[2])
    elif report.failed:
        text = str(report.longrepr)
    else:
        return None
    start = text.find(MISSING)
    return text[start + len(MISSING) :].strip().splitlines()[0] if start >= 0 else None


def pytest_terminal_summary(terminalreporter):
    """How much of the suite did not run, and for want of what."""
    reports = [r for key in ("skipped", "failed", "error") for r in terminalreporter.stats.get(key, [])]
    reasons = Counter(reason for r in reports if (reason := _missing_reason(r)) is not None)
    if not reasons:
        return
    ran = sum(len(terminalreporter.stats.get(k, [])) for k in ("passed", "failed", "skipped", "error"))
    verb = "failed (CI=true)" if ON_CI else "did not run"
    terminalreporter.write_sep("=", f"{sum(reasons.values())} of {ran} tests {verb} for want of:", yellow=True)
    for reason, n in reasons.most_common():
        terminalreporter.write_line(f"  {n:4d}  {reason}")


class BackgroundLcm:
    """An lcm-python client on `lcm_url`, handled on a daemon thread: subscribe, then start(); close() stops it."""

    def __init__(self, lcm_url: str):
        import lcm

        self._lcm = lcm.LCM(lcm_url)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def start(self):
        self._thread.start()

    def _loop(self):
        while not self._stop.is_set():
            self._lcm.handle_timeout(50)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)


def chromium_executable() -> str:
    """Debian's chromium (or a chromium-browser on PATH); a skip, or under CI=true a failure, naming it."""
    return shutil.which("chromium-browser") or require_program("chromium", "chromium")


@pytest.fixture
def browser(tmp_path):
    """A headless Chromium's DevTools session (synteleop.tools.headless_chromium), closed after the test."""
    from synteleop.tools.headless_chromium import Chromium

    try:
        chromium = Chromium(chromium_executable(), tmp_path)
    except RuntimeError as exc:
        pytest.fail(str(exc))
    try:
        yield chromium.devtools
    finally:
        chromium.close()
