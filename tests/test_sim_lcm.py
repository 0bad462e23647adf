"""LCM interface: bad commands rejected/clamped and counted, watchdog, status rates, OBJECT_STATE."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from drake import (
    lcmt_allegro_command,
    lcmt_allegro_status,
    lcmt_iiwa_command,
    lcmt_iiwa_status,
)

from synteleop.robot import ALLEGRO_JOINT_NAMES
from synteleop.sim.config import load_sim_config


@pytest.fixture
def config(drake_models_dir):
    config = load_sim_config()
    config.drake_models = str(drake_models_dir)
    return config


@pytest.fixture
def closing():
    """closing(server) -> server, whose receive thread is stopped when the test ends, passed or not."""
    servers = []
    yield lambda server: servers.append(server) or server
    for server in servers:
        server.close()


def _allegro(utime, q, n=None):
    msg = lcmt_allegro_command()
    msg.utime = utime
    msg.num_joints = len(q) if n is None else n
    msg.joint_position = list(q)
    return msg


def _iiwa(utime, q):
    msg = lcmt_iiwa_command()
    msg.utime = utime
    msg.num_joints = len(q)
    msg.joint_position = list(q)
    return msg


def _commanded(server):
    rx = server.allegro_receiver
    return np.array(rx.GetOutputPort("position").Eval(rx.GetMyContextFromRoot(server.context)))


def test_bad_commands_are_rejected_or_clamped_and_counted(config, caplog):
    from synteleop.sim.server import build_simulation

    config.objects = []
    server = build_simulation(config)
    good = np.full(16, 0.2)
    good[12] = 0.5
    server.advance_to(0.1, [("ALLEGRO_COMMAND", _allegro(10_000, good))])
    np.testing.assert_array_equal(_commanded(server), good)

    nan = good.copy()
    nan[3] = math.nan
    inf = good.copy()
    inf[5] = math.inf
    bad = [
        _allegro(110_000, good[:15]),  # 15 joints
        _allegro(120_000, good, n=17),  # num_joints disagrees with the array
        _allegro(130_000, nan),
        _allegro(140_000, inf),
    ]
    server.advance_to(0.2, [("ALLEGRO_COMMAND", m) for m in bad])
    np.testing.assert_array_equal(_commanded(server), good)  # none reached the targets
    counts = server.counters()["allegro"]
    assert counts["rejected"] == 4 and counts["accepted"] == 1
    assert "rejected command" in caplog.text

    far = good.copy()
    far[1] = 5.0  # joint_1 upper limit 1.61
    far[12] = -1.0  # joint_12 lower limit 0.263
    server.advance_to(0.3, [("ALLEGRO_COMMAND", _allegro(210_000, far))])
    q = _commanded(server)
    assert q[1] == pytest.approx(1.61) and q[12] == pytest.approx(0.263)
    counts = server.counters()["allegro"]
    assert counts["clamped"] == 1 and counts["accepted"] == 2
    # The simulation kept running and the plant state is finite.
    assert server.time == pytest.approx(0.3)
    assert np.isfinite(server.state()).all()


def test_watchdog_holds_measured_posture_without_jump(config):
    from synteleop.sim.server import build_simulation

    config.objects = []
    config.lcm.watchdog_timeout = 0.2
    server = build_simulation(config)
    assert server.counters()["allegro"]["mode"] == "hold_initial"
    target = np.full(16, 0.6)
    target[0] = target[4] = target[8] = 0.0
    target[12] = 1.0
    # Command a moving target for 0.3 s, then go silent with the fingers moving.
    messages = [("ALLEGRO_COMMAND", _allegro(1000 + 10_000 * k, target * (k + 1) / 30)) for k in range(30)]
    server.advance_to(0.3, messages)
    assert server.counters()["allegro"]["mode"] == "commanded"
    last = np.array(messages[-1][1].joint_position)
    np.testing.assert_array_equal(_commanded(server), last)

    server.advance_to(0.29 + 0.2 + 0.01)  # the last command arrived at 0.291 s
    counts = server.counters()["allegro"]
    assert counts["mode"] == "hold_watchdog" and counts["watchdog_timeouts"] == 1
    held = _commanded(server)
    q = server.robot_state()[7:23]
    assert np.abs(held - q).max() < 0.02  # the target is where the hand is ...
    assert np.abs(held - last).max() > 1e-4  # ... not the stale command
    server.advance_to(0.8)
    v = server.robot_state()[23 + 7 :]
    assert np.abs(v).max() < 0.5, "holding must not jerk the fingers"
    np.testing.assert_array_equal(_commanded(server), held)  # latched, not drifting

    server.advance_to(0.9, [("ALLEGRO_COMMAND", _allegro(850_000, np.full(16, 0.3)))])
    assert server.counters()["allegro"]["mode"] == "commanded"


def test_status_rates_and_object_state_over_lcm(config, lcm_url, closing):
    """LCM mode: commands in, statuses out at driver rates, read by another client between steps.

    The listener is a client of its own (lcm-python on the test's host-local URL), never a Python
    callback on the simulation's DrakeLcm: a DrakeLcm handled inside Simulator.AdvanceTo (as Drake's
    LcmInterfaceSystem did here before the receive thread) calls it without the GIL, which crashed the
    interpreter (seen on Python 3.12: a segfault allocating the message's bytes).
    """
    import lcm as lcm_py
    from pydrake.lcm import DrakeLcm

    from synteleop.sim.server import build_simulation
    from synteleop_lcm import object_state_t

    received = {"IIWA_STATUS": [], "ALLEGRO_STATUS": [], "OBJECT_STATE": []}
    decoders = {
        "IIWA_STATUS": lcmt_iiwa_status,
        "ALLEGRO_STATUS": lcmt_allegro_status,
        "OBJECT_STATE": object_state_t,
    }
    client = lcm_py.LCM(lcm_url)
    for channel, decoder in decoders.items():
        sub = client.subscribe(channel, lambda _c, data, c=channel, d=decoder: received[c].append(d.decode(data)))
        sub.set_queue_capacity(1000)
    server = closing(build_simulation(config, lcm=DrakeLcm(lcm_url), command_source="lcm"))
    q_hand = np.full(16, 0.1)
    q_hand[12] = 0.5
    client.publish("ALLEGRO_COMMAND", _allegro(5, q_hand).encode())
    client.publish("IIWA_COMMAND", _iiwa(5, server.robot_state()[:7]).encode())
    for step in range(1, 31):
        server.simulator.AdvanceTo(round(0.01 * step, 9))
        while client.handle_timeout(0) > 0:
            pass
    deadline = time.monotonic() + 1.0
    while len(received["IIWA_STATUS"]) < 61 and time.monotonic() < deadline:
        client.handle_timeout(50)
    assert server.counters()["allegro"]["accepted"] == 1
    assert server.counters()["iiwa"]["accepted"] == 1
    n_iiwa, n_allegro, n_obj = (len(received[c]) for c in decoders)
    assert 60 <= n_iiwa <= 61  # 200 Hz over 0.3 s (+ the t = 0 sample)
    assert 100 <= n_allegro <= 101  # ~333 Hz
    assert 30 <= n_obj <= 31  # 100 Hz
    last = received["ALLEGRO_STATUS"][-1]
    assert last.num_joints == 16 and list(last.joint_position_commanded) == list(q_hand)
    assert received["IIWA_STATUS"][-1].utime == pytest.approx(300_000, abs=5_000)
    obj = received["OBJECT_STATE"][-1]
    assert obj.name == ["sphere"] and obj.num_objects == 1
    assert obj.position[0][2] == pytest.approx(0.0395, abs=1e-3)
    assert np.linalg.norm(obj.quaternion[0]) == pytest.approx(1.0)
    assert len(ALLEGRO_JOINT_NAMES) == last.num_joints


def test_commands_are_taken_on_arrival_by_the_receive_thread(config, lcm_url, closing):
    """The simulation's own thread takes a command while no step runs; the receiver applies it at its tick.

    Undecodable bytes are counted and leave the current command; listeners see every message with its
    wall-clock receipt time; close() stops the thread.
    """
    import lcm as lcm_py
    from pydrake.lcm import DrakeLcm

    from synteleop.sim.server import build_simulation

    config.objects = []
    heard = []
    listeners = {"ALLEGRO_COMMAND": lambda c, d, r: heard.append((c, len(d), r)), "OTHER": lambda *a: heard.append(a)}
    server = closing(build_simulation(config, lcm=DrakeLcm(lcm_url), command_source="lcm", listeners=listeners))
    thread = server._receive._thread
    client = lcm_py.LCM(lcm_url)
    target = np.full(16, 0.3)
    sent = time.time_ns() // 1000
    client.publish("ALLEGRO_COMMAND", _allegro(7, target).encode())
    inbox = server._inbox
    deadline = time.monotonic() + 2.0
    while inbox.taken["ALLEGRO_COMMAND"] == 0 and time.monotonic() < deadline:
        time.sleep(0.001)
    assert server.time == 0.0 and inbox.taken["ALLEGRO_COMMAND"] == 1  # taken with the simulator idle
    assert inbox.latest("ALLEGRO_COMMAND").utime == 7
    assert heard and heard[0][0] == "ALLEGRO_COMMAND" and sent <= heard[0][2] <= time.time_ns() // 1000
    assert server.counters()["allegro"]["accepted"] == 0
    server.simulator.AdvanceTo(config.lcm.allegro_command_period + 1e-6)
    assert server.counters()["allegro"]["accepted"] == 1
    np.testing.assert_array_equal(_commanded(server), target)

    client.publish("ALLEGRO_COMMAND", b"garbage that is no lcmt_allegro_command")
    client.publish("OTHER", b"x")
    deadline = time.monotonic() + 2.0
    while len(heard) < 3 and time.monotonic() < deadline:
        time.sleep(0.001)
    assert server.counters()["allegro"]["rejected_decode"] == 1
    assert inbox.latest("ALLEGRO_COMMAND").utime == 7 and [h[0] for h in heard] == ["ALLEGRO_COMMAND"] * 2 + ["OTHER"]
    server.close()
    assert not thread.is_alive() and server._receive._lcm is None  # the handle (and its socket) let go


def test_paced_clock_follows_wall_time_and_queue_clock_checks_order(config, lcm_url, closing):
    from pydrake.lcm import DrakeLcm

    from synteleop.sim.server import build_simulation

    config.objects = []
    with pytest.raises(ValueError, match="udpm"):
        build_simulation(config, lcm=DrakeLcm("memq://"), command_source="lcm")
    server = closing(build_simulation(config, lcm=DrakeLcm(lcm_url), command_source="lcm"))
    wall = server.run_paced(0.3)
    assert server.time == pytest.approx(0.3)
    assert wall >= 0.29
    with pytest.raises(RuntimeError, match="queue"):
        server.apply_message("ALLEGRO_COMMAND", _allegro(1, np.zeros(16)))

    queued = build_simulation(config)
    with pytest.raises(ValueError, match="after the target time"):
        queued.advance_to(0.1, [("ALLEGRO_COMMAND", _allegro(200_000, np.full(16, 0.3)))])
    queued.advance_to(0.2)
    queued.advance_to(0.3, [("ALLEGRO_COMMAND", _allegro(100_000, np.full(16, 0.3)))])
    assert queued.counters()["late_messages"] == 1
    with pytest.raises(KeyError, match="IIWA_STATUS"):
        queued.apply_message("IIWA_STATUS", _iiwa(1, np.zeros(7)))


def test_commands_and_status_over_udp_multicast(config, lcm_url, closing):
    """The real wire: another LCM client (host-local URL, ttl=0) commands and listens."""
    import lcm as lcm_py
    from pydrake.lcm import DrakeLcm

    from synteleop.sim.server import build_simulation

    config.objects = []
    server = closing(build_simulation(config, lcm=DrakeLcm(lcm_url), command_source="lcm"))
    client = lcm_py.LCM(lcm_url)
    statuses = []
    client.subscribe("ALLEGRO_STATUS", lambda channel, data: statuses.append(lcmt_allegro_status.decode(data)))
    target = np.full(16, 0.25)
    target[12] = 0.6
    client.publish("ALLEGRO_COMMAND", _allegro(42, target).encode())
    for _ in range(40):  # 0.4 s of sim time, letting the client read between steps
        server.simulator.AdvanceTo(server.time + 0.01)
        while client.handle_timeout(0) > 0:
            pass
    assert server.counters()["allegro"]["accepted"] == 1
    assert len(statuses) >= 100
    assert list(statuses[-1].joint_position_commanded) == list(target)
