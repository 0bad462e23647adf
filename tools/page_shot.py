"""`synteleop page-shot`: the operator page as a user first sees it, as a PNG (the README's docs/operator_page.png).

    synteleop page-shot [--out docs/operator_page.png] [--size 1400x1000] [--script power]

Starts, on an LCM URL of its own (ttl=0), the simulation (no Meshcat of its
own), the retargeting service, the synthetic operator holding `--script`
and the arm in slider mode; opens the arm's page in headless Chromium; waits
until the status rows show the tracking, the applied mode, the real-time
factor and the latency (or --timeout); saves the screenshot and prints the
rows it shows, and the simulation's own real-time factor over its run (its
--summary), to compare with the page's. Every process it started is stopped by
its PID at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from synteleop.lcm_url import host_local_url, private_lcm_url

from .headless_chromium import Chromium, chromium_path, stop_process

REPO = Path(__file__).resolve().parent.parent
PAGE_URL_MARK = "operator page at"
# The labels of the page's controls panel, in order (status rows are among them).
PANEL_LABELS_JS = (
    "JSON.stringify(Array.from(document.querySelectorAll('.dg li.cr .property-name')).map(e => e.innerText.trim()))"
)
# Resolves after two animation frames: the page has painted what its DOM holds now.
NEXT_FRAME_JS = "new Promise(done => requestAnimationFrame(() => requestAnimationFrame(() => done(true))))"
STATUS_PREFIXES = ("tracking:", "mode:", "sim real-time factor:", "latency capture->applied:", "contact:", "IK status:",
                   "clutch:", "wrist:", "wrist IK:")  # fmt: skip


class Child:
    """A process we started (own session), its output lines collected by a thread."""

    def __init__(self, name: str, argv: list[str], env: dict | None = None):
        self.name, self.lines = name, []
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                     start_new_session=True)  # fmt: skip
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    def wait_for(self, text: str, timeout: float) -> str:
        """The first output line containing `text`; RuntimeError after timeout [s] or if the process exits."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = next((line for line in list(self.lines) if text in line), None)
            if found is not None:
                return found
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise RuntimeError(f"{self.name} printed no {text!r} within {timeout} s:\n" + "".join(self.lines[-30:]))

    def stop(self) -> None:
        stop_process(self.proc)
        self._reader.join(timeout=5)


def synteleop(*args: str) -> list[str]:
    """argv of `synteleop ARGS...` with this interpreter."""
    return [sys.executable, "-m", "synteleop.cli", *args]


def page_url(arm: Child, timeout: float = 60.0) -> str:
    return arm.wait_for(PAGE_URL_MARK, timeout).split(PAGE_URL_MARK, 1)[1].strip()


def status_rows(labels: list[str]) -> list[str]:
    return [label for label in labels if label.startswith(STATUS_PREFIXES)]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "operator_page.png", help="PNG to write")
    parser.add_argument("--size", type=window_size, default="1400x1000", help="browser window WIDTHxHEIGHT [px]")
    parser.add_argument("--script", default="power", help="the synthetic operator's script (a held posture)")
    parser.add_argument("--timeout", type=float, default=90.0, help="wait this long for the status rows [s]")
    parser.add_argument("--lcm-port", type=int, default=0, help="LCM multicast port (0: a free private port)")


def window_size(text: str) -> tuple[int, int]:
    """WIDTHxHEIGHT [px], both 100..10000; argparse.ArgumentTypeError otherwise."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and 100 <= int(p) <= 10000 for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT with both in 100..10000 px")
    return int(parts[0]), int(parts[1])


def run(args: argparse.Namespace) -> int:
    width, height = args.size
    url = host_local_url(args.lcm_port) if args.lcm_port else private_lcm_url(f"page-shot:{os.getpid()}")
    env = dict(os.environ)
    env.pop("SYNTELEOP_HEADLESS", None)
    children: list[Child] = []
    browser = None
    tmp = tempfile.TemporaryDirectory(prefix="page-shot-")
    summary = Path(tmp.name) / "sim_summary.json"
    try:
        for name, argv in (("sim", synteleop("sim", "--meshcat", "off", "--lcm-url", url, "--summary", str(summary))),
                           ("retarget", synteleop("retarget", "--lcm-url", url)),
                           ("tracker", synteleop("tracker", "--synthetic", args.script, "--lcm-url", url)),
                           ("arm", synteleop("arm", "--lcm-url", url))):  # fmt: skip
            children.append(Child(name, argv, env))
        page = page_url(children[-1])
        exe = chromium_path()
        if exe is None:
            print("synteleop page-shot: no chromium on PATH (Debian package chromium)", file=sys.stderr)
            return 1
        browser = Chromium(exe, Path(tmp.name), size=(width, height))
        rows = _shoot(browser, page, args.out, args.timeout)
        if rows is None:
            print(f"synteleop page-shot: the status rows had no data within {args.timeout} s; "
                  f"{args.out} not written", file=sys.stderr)  # fmt: skip
            return 1
        browser.close()
        browser = None
        for child in reversed(children):
            child.stop()
        sim = json.loads(summary.read_text()) if summary.exists() else {}
    finally:
        if browser is not None:
            browser.close()
        for child in reversed(children):
            child.stop()
        tmp.cleanup()
    print(f"wrote {args.out} ({width}x{height}); status rows as the screenshot was taken:")
    for row in rows:
        print(f"  {row}")
    if sim.get("realtime_factor") is not None:
        print(f"the simulation's own real-time factor over its run: {sim['realtime_factor']:.2f} "
              f"({sim['sim_time_s']:.1f} s simulated in {sim['wall_time_s']:.1f} s)")  # fmt: skip
    return 0


def _shoot(browser: Chromium, page: str, out: Path, timeout: float) -> list[str] | None:
    """Open the page, wait for the status rows to have data (and the robot's meshes), save the PNG;
    None (nothing written) when the rows have no data within timeout [s]."""
    devtools = browser.devtools
    devtools.call("Page.enable")
    devtools.call("Page.navigate", url=page)
    deadline = time.monotonic() + timeout
    rows: list[str] = []
    while time.monotonic() < deadline:
        try:
            rows = status_rows(json.loads(devtools.evaluate(PANEL_LABELS_JS) or "[]"))
        except RuntimeError:
            rows = []  # the page is still loading
        if rows and all("no data" not in row for row in rows[:4]):
            break
        time.sleep(0.5)
    else:
        return None
    time.sleep(3.0)  # the meshes arrive after the controls; let three.js draw them
    for _ in range(3):  # a screenshot between two equal readings of the rows shows those rows
        before = status_rows(json.loads(devtools.evaluate(PANEL_LABELS_JS)))
        devtools.call("Runtime.evaluate", expression=NEXT_FRAME_JS, awaitPromise=True)  # paint the rows read
        shot = browser.screenshot()
        rows = status_rows(json.loads(devtools.evaluate(PANEL_LABELS_JS)))
        if rows == before:
            break
    else:
        print("synteleop page-shot: the rows changed during every screenshot; the picture's may differ a little")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(shot)
    return rows
