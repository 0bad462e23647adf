"""The operator page's status rows and mode buttons (Drake Meshcat controls).

Status: Meshcat has no text widget, so each status row is a button whose label
is the text ("tracking: ok"); clicking one does nothing. When a row's text
changes, the rows are deleted and added again in order (DeleteButton /
AddButton: Drake has no rename), at most every `StatusPanel.period` seconds;
they sit below the sliders and mode buttons, so only they move. Buttons,
unlike 3-D text (Drake has none) or a slider (a number, no "no data"), show
any short text, in the panel the operator already looks at, and cost one
message each per change; the 100 Hz IK loop only pays for building a few
strings. Every source has a time-out: a source silent for longer shows
"no data", never an old value. Ages are receipt times on this process's
monotonic clock, so a replayed log's time stamps do not matter.

Mode: buttons with keyboard shortcuts (MODE_BUTTONS, the one place the keys are
defined) publish a TELEOP_MODE request changing one field; what the service
applied comes back on TELEOP_MODE_APPLIED and SYNERGY_STATE, and is what the
"mode" row shows.
"""

from __future__ import annotations

import collections
import time

from synteleop.channels import message_utime
from synteleop_lcm import contact_summary_t, hand_landmarks_t, process_status_t, synergy_state_t, teleop_mode_t

from .teleop_mode import describe, mode_request, projection_name

NO_DATA = "no data"
# A source silent for longer than this is "no data" [s]. The applied mode is repeated once a second and the
# heartbeats come once a second; the other sources flow at 30-333 Hz.
STALE_S = {"landmarks": 1.0, "synergy": 1.0, "applied": 3.0, "contacts": 1.0, "iiwa": 1.0, "sim": 3.0}
RTF_WINDOW_S = 3.0  # the real-time factor is measured over this much wall time [s]

# (label, keycode, request fields): the page's mode buttons, in their order on the page.
MODE_BUTTONS: tuple[tuple[str, str, dict], ...] = (
    ("k = 0: all DOF [0]", "Digit0", {"k": 0}),
    *((f"k = {k} synergies [{k}]" if k > 1 else "k = 1 synergy [1]", f"Digit{k}", {"k": k}) for k in range(1, 5)),
    ("projection linear [L]", "KeyL", {"projection": "linear"}),
    ("projection centred [C]", "KeyC", {"projection": "centred"}),
    ("retargeter direct [D]", "KeyD", {"retargeter": "direct"}),
    ("retargeter vector [V]", "KeyV", {"retargeter": "vector"}),
    ("retargeter dexpilot [X]", "KeyX", {"retargeter": "dexpilot"}),
    ("map published [M]", "KeyM", {"map_variant": "published"}),
    ("map calibrated [N]", "KeyN", {"map_variant": "calibrated"}),
    ("map sequenced [T]", "KeyT", {"map_variant": "sequenced"}),
    ("map coupled [Y]", "KeyY", {"map_variant": "coupled"}),
    ("pause [Space]", "Space", {"pause": True}),
    ("resume [Enter]", "Enter", {"pause": False}),
)


class StatusSources:
    """The newest message of every status source and when it arrived (bad messages counted, ignored)."""

    def __init__(self, rt, clock=time.monotonic):
        """Subscribes on rt.lcm to the status channels of rt.channels."""
        self.rt, self.clock = rt, clock
        channels = rt.channels
        self.latest: dict[str, tuple[float, object]] = {}
        self.iiwa = collections.deque()  # (receipt [s], sim utime [us]) over RTF_WINDOW_S
        self.latency_samples = (None, 0)  # (receipt [s] when the sim's sample count last grew, count)
        for channel, handler in ((channels.hand_landmarks, self._on_landmarks),
                                 (channels.synergy_state, self._on_synergy),
                                 (channels.teleop_mode_applied, self._on_applied),
                                 (channels.contact_summary, self._on_contacts),
                                 (channels.iiwa_status, self._on_iiwa),
                                 (channels.process_status, self._on_status)):  # fmt: skip
            rt.lcm.subscribe(channel, handler)

    def _keep(self, key: str, msg_type, channel: str, data: bytes):
        msg = self.rt.decode(msg_type, data, channel)
        if msg is not None:
            self.latest[key] = (self.clock(), msg)
        return msg

    def _on_landmarks(self, channel, data):
        self._keep("landmarks", hand_landmarks_t, channel, data)

    def _on_synergy(self, channel, data):
        self._keep("synergy", synergy_state_t, channel, data)

    def _on_applied(self, channel, data):
        self._keep("applied", teleop_mode_t, channel, data)

    def _on_contacts(self, channel, data):
        self._keep("contacts", contact_summary_t, channel, data)

    def _on_iiwa(self, channel, data):
        # lcm messages start with an 8-byte fingerprint, then utime (int64, big-endian): sim time [us].
        if len(data) < 16:
            self.rt.count(f"{channel}_rejected_short", warn=f"{channel} message of {len(data)} bytes")
            return
        now = self.clock()
        self.iiwa.append((now, message_utime(data)))
        while self.iiwa and self.iiwa[0][0] < now - RTF_WINDOW_S:
            self.iiwa.popleft()

    def _on_status(self, channel, data):
        msg = self.rt.decode(process_status_t, data, channel)
        if msg is None or msg.process != "sim":
            return
        now = self.clock()
        self.latest["sim"] = (now, msg)
        counters = dict(zip(msg.counter_names, msg.counter_values, strict=False))
        count = counters.get("capture_to_applied_samples", 0)
        if count > self.latency_samples[1]:
            self.latency_samples = (now, count)

    def fresh(self, key: str, now: float):
        """The newest message of `key` if it is younger than STALE_S[key], else None."""
        t, msg = self.latest.get(key, (None, None))
        return msg if t is not None and now - t <= STALE_S[key] else None

    def realtime_factor(self, now: float) -> float | None:
        """Sim seconds per wall second over the newest IIWA_STATUS messages, or None when stale or too few."""
        if len(self.iiwa) < 2 or now - self.iiwa[-1][0] > STALE_S["iiwa"]:
            return None
        (t0, u0), (t1, u1) = self.iiwa[0], self.iiwa[-1]
        if t1 - t0 < 0.5 or u1 < u0:
            return None
        return (u1 - u0) * 1e-6 / (t1 - t0)


def tracking_row(landmarks) -> str:
    if landmarks is None:
        return f"tracking: {NO_DATA}"
    if landmarks.tracking_state == hand_landmarks_t.TRACKING:
        return f"tracking: ok (score {landmarks.score:.2f})"
    return "tracking: LOST"


def mode_row(synergy, applied) -> str:
    """The mode the service applied: k and projection of the newest frame (SYNERGY_STATE) when frames flow,
    else of TELEOP_MODE_APPLIED; retargeter, map and pause from TELEOP_MODE_APPLIED."""
    if synergy is None and applied is None:
        return f"mode: {NO_DATA}"
    if applied is None:
        return f"mode: k={synergy.k} {projection_name(synergy.projection)} (retargeter: {NO_DATA})"
    if synergy is not None:
        return f"mode: {describe(applied, synergy.k, synergy.projection)}"
    return f"mode: {describe(applied)}"


def rtf_row(rtf: float | None) -> str:
    return f"sim real-time factor: {NO_DATA}" if rtf is None else f"sim real-time factor: {rtf:.2f}"


def latency_row(sim, samples_since: float | None, now: float) -> str:
    """Capture -> applied median [ms] of the simulation's heartbeat, while its samples keep coming."""
    if sim is None or samples_since is None or now - samples_since > STALE_S["sim"]:
        return f"latency capture->applied: {NO_DATA}"
    counters = dict(zip(sim.counter_names, sim.counter_values, strict=False))
    median = counters.get("capture_to_applied_median_us")
    if median is None:
        return f"latency capture->applied: {NO_DATA}"
    return f"latency capture->applied: {median / 1e3:.0f} ms"


def contact_row(contacts) -> str:
    """Which digits touch which object, and their total normal force [N]."""
    if contacts is None:
        return f"contact: {NO_DATA}"
    parts = [f"{digits} on {name}, {force:.1f} N"
             for name, n, digits, force in zip(contacts.object, contacts.num_digits, contacts.digits,
                                               contacts.total_normal_force, strict=False) if n > 0]  # fmt: skip
    return "contact: " + ("; ".join(parts) if parts else "none")


def status_rows(sources: StatusSources, now: float) -> list[str]:
    """The status rows (without the IK row) from the sources' fresh messages."""
    return [
        tracking_row(sources.fresh("landmarks", now)),
        mode_row(sources.fresh("synergy", now), sources.fresh("applied", now)),
        rtf_row(sources.realtime_factor(now)),
        latency_row(sources.fresh("sim", now), sources.latency_samples[0], now),
        contact_row(sources.fresh("contacts", now)),
    ]


class StatusPanel:
    """Rows of text as label-only Meshcat buttons, rewritten when their text changes (at most every period s)."""

    def __init__(self, meshcat, period: float = 0.25):
        self.meshcat, self.period = meshcat, period
        self.shown: list[str] = []
        self._next = 0.0

    def show(self, rows: list[str], now: float, force: bool = False) -> bool:
        """Show `rows` (unique texts); returns whether the page was rewritten."""
        if (not force and now < self._next) or rows == self.shown:
            return False
        self._next = now + self.period
        for label in self.shown:
            self.meshcat.DeleteButton(label)
        for label in rows:
            self.meshcat.AddButton(label)
        self.shown = list(rows)
        return True


class ModeButtons:
    """The mode buttons on the page; `poll` turns new clicks (and key presses) into TELEOP_MODE requests."""

    def __init__(self, meshcat, basis_size: int | None = None):
        self.meshcat, self.basis_size = meshcat, basis_size
        self.clicks = {}
        for label, keycode, _ in MODE_BUTTONS:
            meshcat.AddButton(label, keycode)
            self.clicks[label] = 0

    def poll(self, utime: int) -> list[teleop_mode_t]:
        requests = []
        for label, _, fields in MODE_BUTTONS:
            clicks = self.meshcat.GetButtonClicks(label)
            if clicks > self.clicks[label]:
                self.clicks[label] = clicks
                requests.append(mode_request(**fields, basis_size=self.basis_size, utime=utime))
        return requests
