"""`synteleop mode` against the real retargeting service, without one, and with bad requests; the status rows'
staleness rules of the operator page (processes/operator_panel.py) on a fake clock."""

from __future__ import annotations

import pytest

from synteleop.channels import Channels
from synteleop.cli import main
from synteleop.processes import operator_panel as panel
from synteleop.processes.teleop_mode import differences, mode_request
from synteleop.tools.page_shot import Child, synteleop
from synteleop_lcm import hand_landmarks_t, process_status_t, synergy_state_t, teleop_mode_t

from .conftest import BackgroundLcm, wait_until

MODE, MODE_APPLIED = Channels().teleop_mode, Channels().teleop_mode_applied


class ModeListener(BackgroundLcm):
    """Every TELEOP_MODE and TELEOP_MODE_APPLIED on the test's bus, from a background LCM handle."""

    def __init__(self, lcm_url: str):
        super().__init__(lcm_url)
        self.received = {MODE: [], MODE_APPLIED: []}
        for channel in self.received:
            self._lcm.subscribe(channel, lambda c, data: self.received[c].append(teleop_mode_t.decode(data)))
        self.start()


@pytest.fixture
def listener(lcm_url):
    bus = ModeListener(lcm_url)
    yield bus
    bus.close()


def _mode(capsys, lcm_url, *args) -> tuple[int, str, str]:
    code = main(["mode", "--lcm-url", lcm_url, *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_mode_command_reports_what_the_service_applied(lcm_url, listener, drake_models_dir, capsys):
    import os

    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    service = Child("retarget", synteleop("retarget", "--lcm-url", lcm_url), env)
    try:
        assert wait_until(lambda: listener.received[MODE_APPLIED], 60), "the service never announced its mode"
        code, out, err = _mode(capsys, lcm_url, "--k", "2")
        assert code == 0, err
        assert "applied: direct k=2 linear, map published, running" in out
        assert "no frames" in out  # no tracker runs: no SYNERGY_STATE, and the command says so
        (request,) = listener.received[MODE]
        unchanged = teleop_mode_t.UNCHANGED
        assert (request.k, request.projection, request.retargeter, request.map_variant, request.pause) == (
            2, unchanged, "", "", unchanged)  # fmt: skip

        code, out, err = _mode(capsys, lcm_url, "--retargeter", "vector", "--projection", "centred", "--map",
                               "calibrated")  # fmt: skip
        assert code == 0, err
        assert "applied: vector k=2 centred, map calibrated, running" in out
        code, out, err = _mode(capsys, lcm_url, "--pause")
        assert code == 0 and "applied: vector k=2 centred, map calibrated, PAUSED" in out, (out, err)
        code, out, err = _mode(capsys, lcm_url)  # a request that changes nothing: the mode in use
        assert code == 0 and "PAUSED" in out and len(listener.received[MODE]) == 4
        print(out.strip())
    finally:
        service.stop()
    assert service.proc.returncode == 0, "".join(service.lines[-20:])


def test_mode_command_without_a_service_fails_clearly(lcm_url, listener, capsys):
    code, out, err = _mode(capsys, lcm_url, "--k", "2", "--timeout", "0.5")
    assert code == 1 and out == ""
    assert "no retarget service answered on TELEOP_MODE_APPLIED within 0.5 s" in err
    assert len(listener.received[MODE]) == 1, "the request was sent once"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--k", "5"], "k must be one of 0..4, got 5"),
        (["--k", "-1"], "k must be one of 0..4, got -1"),
        (["--retargeter", "gripper"], "retargeter must be one of"),
        (["--projection", "diagonal"], "projection must be one of"),
        (["--map", "no_such_map.yaml"], "not a named map"),
        (["--k", "2", "--timeout", "0"], "--timeout must be > 0 s, got 0.0"),
    ],
)
def test_bad_requests_are_one_line_and_send_nothing(lcm_url, listener, capsys, args, message):
    code, out, err = _mode(capsys, lcm_url, *args)
    assert code == 2 and out == ""
    assert err.startswith("synteleop mode: ") and message in err and err.count("\n") == 1, err
    assert wait_until(lambda: listener.received[MODE], 0.3) is False, "a bad request was sent"


def test_mode_request_and_differences():
    assert differences(mode_request(k=3), mode_request(k=3)) == []
    applied = mode_request(k=1, projection="linear", retargeter="direct", map_variant="published", pause=False)
    assert differences(mode_request(k=3, pause=True), applied) == ["k: asked 3, applied 1", "pause: asked 1, applied 0"]
    assert differences(mode_request(), applied) == []
    with pytest.raises(ValueError, match="above the basis' 3 synergies"):
        mode_request(k=4, basis_size=3)


class FakeRuntime:
    """What StatusSources needs of a ProcessRuntime: subscribe, decode, count."""

    def __init__(self):
        self.handlers, self.counts = {}, {}
        self.lcm = self
        self.channels = Channels(hand_landmarks="L", synergy_state="S", teleop_mode="M", teleop_mode_applied="A",
                                 contact_summary="C", iiwa_status="I", process_status="P")  # fmt: skip

    def subscribe(self, channel, handler):
        self.handlers[channel] = handler

    def decode(self, message_type, data, channel):
        try:
            return message_type.decode(data)
        except Exception:  # noqa: BLE001
            self.count(f"{channel}_rejected_decode")
            return None

    def count(self, key, n=1, warn=None):
        self.counts[key] = self.counts.get(key, 0) + n


def _sources():
    clock = [100.0]
    rt = FakeRuntime()
    return panel.StatusSources(rt, clock=lambda: clock[0]), rt, clock


def test_status_rows_show_fresh_values_and_no_data_once_stale():
    sources, rt, clock = _sources()
    assert all(row.endswith("no data") for row in panel.status_rows(sources, clock[0]))
    for i in range(40):  # 2 s of IIWA_STATUS at sim time twice wall time
        clock[0] = 100.0 + 0.05 * i
        rt.handlers["I"]("I", bytes(8) + int(1e5 * i).to_bytes(8, "big") + bytes(8))
    landmarks = hand_landmarks_t()
    landmarks.tracking_state, landmarks.score = hand_landmarks_t.TRACKING, 0.9
    rt.handlers["L"]("L", landmarks.encode())
    synergy = synergy_state_t()
    synergy.k, synergy.projection = 2, synergy_state_t.CENTRED
    rt.handlers["S"]("S", synergy.encode())
    applied = mode_request(k=0, projection="linear", retargeter="vector", map_variant="calibrated", pause=False)
    rt.handlers["A"]("A", applied.encode())
    status = process_status_t()
    status.process, status.counter_names, status.counter_values = "sim", ["capture_to_applied_samples",
                                                                          "capture_to_applied_median_us"], [5, 41_600]  # fmt: skip
    status.num_counters = 2
    rt.handlers["P"]("P", status.encode())
    rows = panel.status_rows(sources, clock[0])
    assert rows[:4] == ["tracking: ok (score 0.90)", "mode: vector k=2 centred, map calibrated, running",
                        "sim real-time factor: 2.00", "latency capture->applied: 42 ms"], rows  # fmt: skip
    clock[0] += 1.5  # landmarks, SYNERGY_STATE and IIWA_STATUS are stale; the applied mode and heartbeat are not
    rows = panel.status_rows(sources, clock[0])
    assert rows[:3] == ["tracking: no data", "mode: vector k=0 linear, map calibrated, running",
                        "sim real-time factor: no data"], rows  # fmt: skip
    clock[0] += 2.0  # the sim's samples stopped growing 3.5 s ago
    assert panel.status_rows(sources, clock[0])[3] == "latency capture->applied: no data"
    rt.handlers["L"]("L", b"\x00garbage")
    rt.handlers["I"]("I", b"short")
    assert rt.counts == {"L_rejected_decode": 1, "I_rejected_short": 1}


def test_contact_row():
    from synteleop_lcm import contact_summary_t

    msg = contact_summary_t()
    msg.num_objects, msg.object, msg.num_digits = 2, ["cube", "ball"], [2, 0]
    msg.digits, msg.total_normal_force = ["index thumb", ""], [3.25, 0.0]
    msg.touching, msg.normal_force, msg.grasped = [[False] * 5] * 2, [[0.0] * 5] * 2, [True, False]
    assert panel.contact_row(msg) == "contact: index thumb on cube, 3.2 N"
    msg.num_digits = [0, 0]
    assert panel.contact_row(msg) == "contact: none"
    assert panel.contact_row(None) == "contact: no data"


def test_mode_takes_only_its_own_options():
    """No --config, --duration or --log-level: options that would do nothing are not offered."""
    import argparse

    from synteleop.tools import mode

    parser = argparse.ArgumentParser()
    mode.add_arguments(parser)
    options = {o for a in parser._actions for o in a.option_strings}
    assert {"--k", "--lcm-url", "--timeout"} <= options
    assert not options & {"--config", "--duration", "--log-level"}


def test_page_shot_size_is_checked_by_the_parser():
    import argparse

    from synteleop.tools.page_shot import window_size

    assert window_size("1400x1000") == (1400, 1000)
    for bad in ("abc", "1400", "10x10", "1400x1000x3", "-5x100"):
        with pytest.raises(argparse.ArgumentTypeError, match="WIDTHxHEIGHT"):
            window_size(bad)
