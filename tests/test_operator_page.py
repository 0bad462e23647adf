"""The arm's operator page in a real browser: headless Chromium over the DevTools protocol.

`synteleop arm` (slider mode) serves the page (Drake Meshcat, localhost). The
test opens it in headless Chromium, checks the page's DOM (the six pose
sliders and the IK status button) and Meshcat's scene tree (the iiwa and the
Allegro hand), takes a screenshot that must not be blank, then drags the x
slider with real mouse events and waits for an IIWA_COMMAND whose joints
changed.

Chromium is Debian's `chromium` package (.ci/run installs it); without it the
test skips. The DevTools protocol is spoken over a websocket on 127.0.0.1 with
the small client below (standard library only: no extra dependency).
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.request
from urllib.parse import urlparse

import numpy as np
import pytest

from .conftest import require_program

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-extensions",
    "--window-size=1280,800",
]
SLIDERS = ("x", "y", "z", "roll", "pitch", "yaw")


def chromium_executable() -> str:
    return shutil.which("chromium-browser") or require_program("chromium", "chromium")


class WebSocket:
    """A minimal RFC 6455 client (text frames, masking, fragmentation, ping): enough for DevTools."""

    def __init__(self, url: str, timeout: float = 15.0):
        u = urlparse(url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        request = (
            f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("websocket closed during the handshake")
            head += chunk
        head, self._buf = head.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise ConnectionError(f"websocket handshake refused: {head.decode(errors='replace')}")

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise ConnectionError("websocket closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def send(self, payload: str | bytes, opcode: int = 1) -> None:
        data = payload.encode() if isinstance(payload, str) else payload
        n = len(data)
        if n < 126:
            header = bytes([0x80 | opcode, 0x80 | n])
        elif n < 1 << 16:
            header = bytes([0x80 | opcode, 0x80 | 126]) + struct.pack(">H", n)
        else:
            header = bytes([0x80 | opcode, 0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        masked = (np.frombuffer(data, np.uint8) ^ np.resize(np.frombuffer(mask, np.uint8), n)).tobytes()
        self.sock.sendall(header + mask + masked)

    def recv(self) -> str:
        message = b""
        while True:
            b0, b1 = self._read(2)
            opcode, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask is not None:
                payload = (np.frombuffer(payload, np.uint8) ^ np.resize(np.frombuffer(mask, np.uint8), n)).tobytes()
            if opcode == 9:  # ping
                self.send(payload, opcode=10)
                continue
            if opcode == 8:
                raise ConnectionError("websocket closed by the browser")
            message += payload
            if b0 & 0x80:
                return message.decode()

    def close(self) -> None:
        self.sock.close()


class DevTools:
    """One page target of a Chromium started with --remote-debugging-port (commands only; events ignored)."""

    def __init__(self, port: int):
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10))
        page = next(t for t in targets if t["type"] == "page")
        self.ws = WebSocket(page["webSocketDebuggerUrl"])
        self._id = 0

    def call(self, method: str, **params):
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv())
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page script failed: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        value = None
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.2)
        raise AssertionError(f"timed out after {timeout} s waiting for {what} (last value {value!r})")


def _stop(proc: subprocess.Popen, sig_timeout: float = 5.0) -> None:
    """Stop one process we started, by PID: terminate, then kill."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=sig_timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@pytest.fixture
def browser(tmp_path):
    exe = chromium_executable()
    profile = tmp_path / "chromium-profile"
    proc = subprocess.Popen(
        [exe, *CHROMIUM_FLAGS, "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"],
        stdout=subprocess.DEVNULL,
        stderr=(tmp_path / "chromium.log").open("w"),
        start_new_session=True,
    )
    devtools = None
    try:
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"chromium did not start: {(tmp_path / 'chromium.log').read_text()[-2000:]}")
            time.sleep(0.1)
        devtools = DevTools(int(port_file.read_text().split()[0]))
        yield devtools
    finally:
        if devtools is not None:
            devtools.ws.close()
        _stop(proc)


@pytest.fixture
def arm_page(lcm_url, drake_models_dir, tmp_path):
    """`synteleop arm` in slider mode; yields (process, page URL)."""
    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    env.pop("SYNTELEOP_HEADLESS", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "synteleop.cli", "arm", "--lcm-url", lcm_url, "--duration", "120"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
    )
    lines: list[str] = []
    found = threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if "operator page at" in line:
                found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if not found.wait(60):
            pytest.fail("arm printed no operator page URL within 60 s:\n" + "".join(lines[-40:]))
        url = next(line for line in lines if "operator page at" in line).split("operator page at", 1)[1].strip()
        assert urlparse(url).hostname in ("localhost", "127.0.0.1"), f"page not bound to localhost: {url}"
        yield proc, url
        assert proc.poll() is None, "arm died during the test:\n" + "".join(lines[-40:])
    finally:
        _stop(proc)
        reader.join(timeout=5)
        (tmp_path / "arm.log").write_text("".join(lines))


class CommandListener:
    """The latest IIWA_COMMAND joint positions, from a background LCM handle."""

    def __init__(self, lcm_url: str):
        import lcm
        from drake import lcmt_iiwa_command

        self._lcm = lcm.LCM(lcm_url)
        self._type = lcmt_iiwa_command
        self.count = 0
        self.latest: np.ndarray | None = None
        self._lcm.subscribe("IIWA_COMMAND", self._on)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _on(self, _channel, data):
        self.latest = np.array(self._type.decode(data).joint_position)
        self.count += 1

    def _loop(self):
        while not self._stop.is_set():
            self._lcm.handle_timeout(50)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)


PAGE_STATE = """JSON.stringify((() => {
  const names = Array.from(document.querySelectorAll('.dg li.cr .property-name')).map(e => e.innerText.trim());
  const status = document.getElementById('status-message');
  const walk = (node, prefix) => Object.entries(node.children || {}).flatMap(
      ([k, child]) => [prefix + k, ...walk(child, prefix + k + '/')]);
  return {names, connected: !!status && getComputedStyle(status).display === 'none',
          tree: (typeof viewer === 'undefined') ? [] : walk(viewer.scene_tree, '/')};
})())"""

SLIDER_GEOMETRY = """JSON.stringify((() => {
  const li = Array.from(document.querySelectorAll('.dg li.cr.number')).find(
      e => e.querySelector('.property-name').innerText.trim() === %s);
  const slider = li.querySelector('.slider');
  const r = slider.getBoundingClientRect();
  return {left: r.left, width: r.width, top: r.top, height: r.height,
          value: parseFloat(li.querySelector('input').value)};
})())"""

OPEN_CONTROLS = """JSON.stringify((() => {
  const b = Array.from(document.querySelectorAll('.dg.main .close-button')).find(
      e => e.innerText.trim() === 'Open Controls');
  if (!b) return null;
  const r = b.getBoundingClientRect();
  return {x: r.left + r.width / 2, y: r.top + r.height / 2};
})())"""


def test_operator_page_in_headless_chromium(arm_page, browser, lcm_url, tmp_path):
    import cv2

    from synteleop.processes.arm import OperatorPage

    arm, url = arm_page
    listener = CommandListener(lcm_url)
    try:
        browser.call("Page.enable")
        browser.call("Page.navigate", url=url)
        state_js = PAGE_STATE
        browser.wait_for(
            f"(() => {{ const s = JSON.parse({state_js}); return s.connected && "
            "['x','y','z','roll','pitch','yaw'].every(n => s.names.includes(n)) && "
            "s.tree.some(p => p.endsWith('iiwa14/iiwa_link_7')) && "
            "s.tree.some(p => p.endsWith('allegro_hand_right/link_15')); })()",
            timeout=45,
            what="the connected page with its sliders and robot",
        )
        state = json.loads(browser.evaluate(PAGE_STATE))
        for name in SLIDERS:
            assert name in state["names"], f"slider {name} missing: {state['names']}"
        assert any(n.startswith("IK status") for n in state["names"]), "no IK status button"
        iiwa_links = {m.group(1) for p in state["tree"] if (m := re.search(r"/iiwa14/(iiwa_link_\d+)$", p))}
        hand_links = {m.group(1) for p in state["tree"] if (m := re.search(r"/allegro_hand_right/(link_\d+)$", p))}
        assert iiwa_links == {f"iiwa_link_{i}" for i in range(8)}
        assert hand_links == {f"link_{i}" for i in range(16)}
        links = iiwa_links | hand_links

        # A non-blank screenshot: the rendered scene has structure, not one flat colour.
        time.sleep(1.0)  # let three.js render the scene once more
        shot = base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])
        (tmp_path / "operator_page.png").write_bytes(shot)
        image = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape[0] >= 400 and image.shape[1] >= 600
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        scene = gray[:, : int(gray.shape[1] * 0.7)]  # the 3D view, left of the controls
        assert float(scene.std()) > 5.0, f"screenshot looks blank (std {scene.std():.2f})"
        assert len(np.unique(scene)) > 32, "screenshot has almost no distinct grey levels"
        b, g, r = (image[:, :, i].astype(int) for i in range(3))
        orange = int(np.count_nonzero((r > 170) & (g > 60) & (g < 170) & (b < 90)))  # the iiwa's orange links
        assert orange > 30, f"no orange iiwa link in the screenshot ({orange} pixels)"

        # Commands flow before the slider moves.
        deadline = time.monotonic() + 20
        while listener.count < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert listener.count >= 20, "no IIWA_COMMAND from the arm"
        q_before = listener.latest.copy()

        # The operator opens the controls panel (dat.GUI starts with it closed) ...
        button = json.loads(browser.evaluate(OPEN_CONTROLS))
        if button is not None:
            click = {"x": button["x"], "y": button["y"], "button": "left", "clickCount": 1}
            browser.call("Input.dispatchMouseEvent", type="mousePressed", **click)
            browser.call("Input.dispatchMouseEvent", type="mouseReleased", **click)
        # ... and drags the x slider by +5 cm with real mouse events.
        geom, deadline = None, time.monotonic() + 10
        while time.monotonic() < deadline:  # wait until the controls' layout is settled
            previous, geom = geom, json.loads(browser.evaluate(SLIDER_GEOMETRY % json.dumps("x")))
            if geom == previous:
                break
            time.sleep(0.3)
        assert geom["width"] > 20 and geom["height"] > 5 and 0 < geom["top"] < 800 - geom["height"], geom
        lo, hi = next((lo, hi) for name, lo, hi, _ in OperatorPage.SLIDERS if name == "x")
        fraction = lambda v: (v - lo) / (hi - lo)  # noqa: E731
        y = geom["top"] + geom["height"] / 2
        x0 = geom["left"] + geom["width"] * fraction(geom["value"])
        x1 = geom["left"] + geom["width"] * fraction(geom["value"] + 0.05)
        mouse = {"button": "left", "clickCount": 1}
        hit = browser.evaluate(f"document.elementFromPoint({x0}, {y}).className")
        assert "slider" in hit, f"the point to press is on {hit!r}, not the x slider"
        browser.call("Input.dispatchMouseEvent", type="mouseMoved", x=x0, y=y)
        browser.call("Input.dispatchMouseEvent", type="mousePressed", x=x0, y=y, **mouse)
        for k in range(1, 11):
            xk = x0 + (x1 - x0) * k / 10
            browser.call("Input.dispatchMouseEvent", type="mouseMoved", x=xk, y=y, button="left", buttons=1)
        browser.call("Input.dispatchMouseEvent", type="mouseReleased", x=x1, y=y, **mouse)
        moved = json.loads(browser.evaluate(SLIDER_GEOMETRY % json.dumps("x")))
        # dat.GUI maps the pointer to its own inner width and rounds to the 5 mm step: about +5 cm.
        assert 0.02 <= moved["value"] - geom["value"] <= 0.08, (geom, moved)

        deadline = time.monotonic() + 15
        change = 0.0
        while time.monotonic() < deadline:
            change = float(np.abs(listener.latest - q_before).max())
            if change > 1e-3:
                break
            time.sleep(0.05)
        assert change > 1e-3, "IIWA_COMMAND did not change after the slider moved"
        assert np.isfinite(listener.latest).all()
        print(
            f"operator page: sliders {SLIDERS}, {len(links)} robot links, screenshot std {scene.std():.1f}, "
            f"{orange} orange pixels; "
            f"x slider {geom['value']:.3f} -> {moved['value']:.3f} m: IIWA_COMMAND max joint change {change:.4f} rad"
        )
    finally:
        listener.close()
    assert arm.poll() is None
