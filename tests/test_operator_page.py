"""The arm's operator page in a real browser: headless Chromium over the DevTools protocol.

`synteleop arm` (slider mode) serves the page (Drake Meshcat, localhost). The
first test opens it in headless Chromium, checks that the controls panel is
open as the page loads, the page's DOM (the six pose sliders, the mode
buttons, the status rows) and Meshcat's scene tree (the iiwa and the Allegro
hand), takes a screenshot that must not be blank and in which the robot is
large (the camera frames the table and the hand), then drags the x slider
with real mouse events and waits for an IIWA_COMMAND whose joints changed.
The second runs the real retargeting service fed by synthetic landmarks from
the test: the key "2" on the page publishes TELEOP_MODE k = 2 (nothing else
changed), and the SYNERGY_STATE and ALLEGRO_COMMAND that follow are k = 2,
which the page's mode row then shows; when the landmarks stop, the tracking
row says "no data".

Chromium is Debian's `chromium` package (.ci/run installs it); without it the
tests skip. The DevTools client is synteleop/tools/headless_chromium.py
(standard library only: no extra dependency).
"""

from __future__ import annotations

import base64
import json
import os
import re
import threading
import time
from urllib.parse import urlparse

import numpy as np
import pytest

from synteleop.channels import Channels
from synteleop.processes.operator_panel import MODE_BUTTONS
from synteleop.tools.page_shot import PANEL_LABELS_JS, Child, page_url, status_rows, synteleop

from .conftest import BackgroundLcm, wait_until

SLIDERS = ("x", "y", "z", "roll", "pitch", "yaw")
_C = Channels()
LANDMARKS, SYNERGY, COMMAND = _C.hand_landmarks, _C.synergy_state, _C.allegro_command
MODE, MODE_APPLIED = _C.teleop_mode, _C.teleop_mode_applied


def _arm_env(drake_models_dir) -> dict:
    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    env.pop("SYNTELEOP_HEADLESS", None)
    return env


@pytest.fixture
def arm_page(lcm_url, drake_models_dir, tmp_path):
    """`synteleop arm` in slider mode; yields (process, page URL)."""
    arm = Child("arm", synteleop("arm", "--lcm-url", lcm_url, "--duration", "120"), _arm_env(drake_models_dir))
    try:
        try:
            url = page_url(arm)
        except RuntimeError as exc:
            pytest.fail(str(exc))
        assert urlparse(url).hostname in ("localhost", "127.0.0.1"), f"page not bound to localhost: {url}"
        yield arm.proc, url
        assert arm.proc.poll() is None, "arm died during the test:\n" + "".join(arm.lines[-40:])
    finally:
        arm.stop()
        (tmp_path / "arm.log").write_text("".join(arm.lines))


class CommandListener(BackgroundLcm):
    """The latest IIWA_COMMAND joint positions, from a background LCM handle."""

    def __init__(self, lcm_url: str):
        from drake import lcmt_iiwa_command

        super().__init__(lcm_url)
        self._type = lcmt_iiwa_command
        self.count = 0
        self.latest: np.ndarray | None = None
        self._lcm.subscribe("IIWA_COMMAND", self._on)
        self.start()

    def _on(self, _channel, data):
        self.latest = np.array(self._type.decode(data).joint_position)
        self.count += 1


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

PANEL_BUTTON = (
    "(() => { const b = document.querySelector('.dg.main .close-button'); return b && b.innerText.trim(); })()"
)
# The camera frames the table and the hand. In the 1280x800 window's screenshot, Drake's default view had 383
# orange iiwa pixels and its table covered 0.8 % of the 3-D view; framed, 3008 and 15 %.
MIN_ORANGE_PIXELS = 1500
MIN_TABLE_FRACTION = 0.05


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
        assert any(n.startswith("IK status") for n in state["names"]), "no IK status row"
        # The controls panel is open as the page loads (dat.GUI's button then reads "Close Controls").
        assert browser.evaluate(PANEL_BUTTON) == "Close Controls", "the controls panel is collapsed"
        for label, _, _ in MODE_BUTTONS:
            assert label in state["names"], f"mode button {label!r} missing"
        rows = status_rows(state["names"])
        assert [r.split(":")[0] for r in rows] == ["tracking", "mode", "sim real-time factor",
                                                   "latency capture->applied", "contact", "IK status"], rows  # fmt: skip
        assert all(r.endswith("no data") for r in rows[:5]), f"nothing runs, yet a status row has data: {rows}"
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
        assert orange > MIN_ORANGE_PIXELS, f"the robot is small or missing in the screenshot ({orange} orange pixels)"
        view = (slice(None), slice(0, scene.shape[1]))
        table = (abs(r - 190) < 40) & (abs(g - 160) < 40) & (abs(b - 125) < 40) & (r > g) & (g > b)  # its tan top
        assert table[view].mean() > MIN_TABLE_FRACTION, f"the table covers {table[view].mean():.1%} of the view"

        # Commands flow before the slider moves.
        deadline = time.monotonic() + 20
        while listener.count < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert listener.count >= 20, "no IIWA_COMMAND from the arm"
        q_before = listener.latest.copy()

        # The operator drags the x slider by +5 cm with real mouse events.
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
            f"{orange} orange pixels, table {table[view].mean():.1%} of the view; "
            f"x slider {geom['value']:.3f} -> {moved['value']:.3f} m: IIWA_COMMAND max joint change {change:.4f} rad"
        )
    finally:
        listener.close()
    assert arm.poll() is None


class Bus:
    """The test's own LCM handle: synthetic landmarks out at 30 Hz (while `landmarks_on`), and every
    TELEOP_MODE, TELEOP_MODE_APPLIED, SYNERGY_STATE and ALLEGRO_COMMAND in, with their receipt order."""

    def __init__(self, lcm_url: str, script: str = "power"):
        import lcm
        from drake import lcmt_allegro_command

        from synteleop.synthetic_operator import SyntheticOperator, make_script
        from synteleop_lcm import synergy_state_t, teleop_mode_t

        self._lcm, self._landmarks = lcm.LCM(lcm_url), LANDMARKS
        self._operator = SyntheticOperator(make_script(script))
        self.received: dict[str, list] = {MODE: [], MODE_APPLIED: [], SYNERGY: [], COMMAND: []}
        types = {MODE: teleop_mode_t, MODE_APPLIED: teleop_mode_t, SYNERGY: synergy_state_t,
                 COMMAND: lcmt_allegro_command}  # fmt: skip
        for channel, cls in types.items():
            self._lcm.subscribe(channel, lambda c, data, cls=cls: self.received[c].append(cls.decode(data)))
        self.landmarks_on = threading.Event()
        self.landmarks_on.set()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._receive, self._publish)]
        for thread in self._threads:
            thread.start()

    def _receive(self):
        while not self._stop.is_set():
            self._lcm.handle_timeout(50)

    def _publish(self):
        from synteleop.processes.runtime import now_utime
        from synteleop.processes.tracker import landmarks_message

        start, index = time.monotonic(), 0
        while not self._stop.wait(1 / 30):
            if self.landmarks_on.is_set():
                frame = self._operator.frame(time.monotonic() - start)
                stamp = now_utime()
                msg = landmarks_message(index, stamp, world=frame.world, image=frame.image, size=(640, 480),
                                        utime=stamp, source="synthetic:test")  # fmt: skip
                self._lcm.publish(self._landmarks, msg.encode())
                index += 1

    def close(self):
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2)


# Focus the z slider's number box (dat.GUI) and select its text, keeping the text to restore.
FOCUS_Z_BOX_JS = """(() => {
  for (const row of document.querySelectorAll('.dg li')) {
    const name = row.querySelector('.property-name');
    const box = row.querySelector('input[type=text]');
    if (name && box && name.textContent === 'z') { window.__zText = box.value; box.focus(); box.select(); return true; }
  }
  return false; })()"""
# Put the text back before leaving the box, so dat.GUI sees no change and the arm does not move.
RESTORE_Z_BOX_JS = "(() => { const box = document.activeElement; box.value = window.__zText; box.blur(); })()"


def _press(browser, code: str, key: str) -> None:
    """A real key press (keydown, keyup) on the page."""
    for kind in ("keyDown", "keyUp"):
        browser.call("Input.dispatchKeyEvent", type=kind, code=code, key=key, text=key if kind == "keyDown" else "")


def _rows(browser) -> list[str]:
    return status_rows(json.loads(browser.evaluate(PANEL_LABELS_JS) or "[]"))


def test_key_press_switches_k_and_the_commands_follow(arm_page, browser, lcm_url, drake_models_dir, tmp_path):
    from synteleop_lcm import teleop_mode_t

    arm, url = arm_page
    service = Child("retarget", synteleop("retarget", "--lcm-url", lcm_url), _arm_env(drake_models_dir))
    bus = Bus(lcm_url)
    try:
        # The service runs k = 0 (all DOF) on the test's landmarks, and the page shows it.
        assert wait_until(lambda: any(s.k == 0 for s in bus.received[SYNERGY]), 60), "no SYNERGY_STATE k = 0"
        browser.call("Page.enable")
        browser.call("Page.navigate", url=url)
        browser.wait_for(f"(() => {{ const n = {PANEL_LABELS_JS}; return n && n.includes('mode: direct k=0'); }})()",
                         timeout=45, what="the page's mode row with k=0")  # fmt: skip
        assert wait_until(lambda: any(r.startswith("tracking: ok") for r in _rows(browser)), 30), _rows(browser)
        assert bus.received[MODE] == [], "a TELEOP_MODE before any key was pressed"

        # Keys typed into a slider's number box edit the number and switch nothing.
        assert browser.evaluate(FOCUS_Z_BOX_JS), "no number box for the z slider"
        _press(browser, "Digit3", "3")
        time.sleep(1.5)
        assert browser.evaluate("document.activeElement.value") == "3", "the key did not reach the number box"
        browser.evaluate(RESTORE_Z_BOX_JS)
        assert bus.received[MODE] == [], "typing into a slider's box sent a TELEOP_MODE"

        _press(browser, "Digit2", "2")
        assert wait_until(lambda: bus.received[MODE], 30), "no TELEOP_MODE after the key press"
        (request,) = bus.received[MODE]
        unchanged = teleop_mode_t.UNCHANGED
        assert (request.k, request.projection, request.retargeter, request.map_variant, request.pause) == (
            2, unchanged, "", "", unchanged), "the request must change k only"  # fmt: skip
        assert wait_until(lambda: any(a.k == 2 for a in bus.received[MODE_APPLIED]), 30), "the service did not apply"

        # Every SYNERGY_STATE after the first k = 2 one is k = 2, and so are the commands that answer them.
        assert wait_until(lambda: sum(s.k == 2 for s in bus.received[SYNERGY]) >= 20, 60), "no frames at k = 2"
        states = list(bus.received[SYNERGY])
        first = next(i for i, s in enumerate(states) if s.k == 2)
        after = states[first:]
        assert all(s.k == 2 and s.num_coefficients == 2 for s in after), [s.k for s in after]
        k_of = {s.landmarks_utime: s.k for s in states}
        answered = [
            k_of[c.utime] for c in bus.received[COMMAND] if c.utime in k_of and c.utime >= after[0].landmarks_utime
        ]
        assert len(answered) >= 10 and set(answered) == {2}, answered
        browser.wait_for(f"(() => {{ const n = {PANEL_LABELS_JS}; return n && n.includes('mode: direct k=2'); }})()",
                         timeout=30, what="the page's mode row with k=2")  # fmt: skip

        # A silent source is "no data", never its old value.
        # The row turns after STALE_S (1 s) and the panel's next rewrite; the bound allows a loaded CI host
        # (5 s was missed once there, the row showing "no data" just after).
        bus.landmarks_on.clear()
        assert wait_until(lambda: "tracking: no data" in _rows(browser), 20), _rows(browser)
        print(f"key 2 -> TELEOP_MODE k={request.k}; {len(after)} SYNERGY_STATE and {len(answered)} ALLEGRO_COMMAND "
              f"at k=2 after it; page rows {_rows(browser)}")  # fmt: skip
    finally:
        bus.close()
        service.stop()
        (tmp_path / "retarget.log").write_text("".join(service.lines))
    assert arm.poll() is None
