"""Process building blocks without LCM traffic: message builders, spurious-hand filter, operator, arm IK."""

import time

import numpy as np
import pytest

from synteleop.processes.retarget import command_message, sample_from_message
from synteleop.processes.tracker import box_iou, drop_overlapping, landmarks_message
from synteleop.synthetic_operator import SCRIPT_NAMES, SyntheticOperator, make_script
from synteleop.tracking import Detection
from synteleop_lcm import hand_landmarks_t


def _det(x0, score):
    image = np.zeros((21, 3))
    image[:, 0] = np.linspace(x0, x0 + 0.2, 21)
    image[:, 1] = np.linspace(0.3, 0.6, 21)
    return Detection(world=np.zeros((21, 3)), image=image, handedness="right", score=score)


def test_overlapping_second_hand_is_dropped_distinct_one_kept():
    best, overlapping, apart = _det(0.1, 0.9), _det(0.12, 0.6), _det(0.6, 0.5)
    assert box_iou(best.image, overlapping.image) > 0.3
    assert drop_overlapping([best, overlapping], 0.3) == [best]
    assert drop_overlapping([best, apart], 0.3) == [best, apart]


def test_landmarks_message_round_trip_and_lost_frames():
    op = SyntheticOperator(make_script("open"))
    frame = op.frame(0.0)
    msg = landmarks_message(7, 123_000, world=frame.world, image=frame.image, size=(640, 480), utime=123_456)
    back = hand_landmarks_t.decode(msg.encode())
    s = sample_from_message(back)
    assert back.tracking_state == hand_landmarks_t.TRACKING and back.handedness == hand_landmarks_t.RIGHT
    assert s.t == pytest.approx(0.123) and s.tracking
    np.testing.assert_array_equal(s.world, frame.world)
    lost = hand_landmarks_t.decode(landmarks_message(8, 1, world=None, image=None).encode())
    assert lost.tracking_state == hand_landmarks_t.LOST and not sample_from_message(lost).tracking


def test_wrong_array_sizes_are_refused():
    msg = landmarks_message(0, 0, world=np.zeros((21, 3)), image=np.zeros((21, 3)))
    msg.world_landmarks = msg.world_landmarks[:20]
    assert sample_from_message(msg) is None


def test_command_message_has_sixteen_joints():
    msg = command_message(42, np.arange(16) * 0.1)
    assert msg.utime == 42 and msg.num_joints == 16 and msg.num_torques == 0


@pytest.mark.parametrize("name", SCRIPT_NAMES)
def test_every_script_renders_valid_hands(name):
    from synteleop.hand_angles import landmarks_to_angles

    op = SyntheticOperator(make_script(name, close_at_s=1.0))
    for t in (0.0, 1.5, 4.0):
        frame = op.frame(t)
        assert frame.tracking and np.isfinite(frame.world).all()
        np.testing.assert_allclose(landmarks_to_angles(frame.world), make_script(name, close_at_s=1.0)(t), atol=1e-9)


def test_operator_noise_and_dropout_are_seeded():
    a = SyntheticOperator(make_script("fist"), noise_m=0.002, dropout=0.3, seed=5)
    b = SyntheticOperator(make_script("fist"), noise_m=0.002, dropout=0.3, seed=5)
    fa, fb = [a.frame(i / 30) for i in range(60)], [b.frame(i / 30) for i in range(60)]
    assert all(np.array_equal(x.world, y.world) and x.tracking == y.tracking for x, y in zip(fa, fb, strict=True))
    lost = sum(not f.tracking for f in fa)
    assert 5 < lost < 35
    with pytest.raises(ValueError, match="unknown script"):
        make_script("moonwalk")


@pytest.mark.slow
def test_arm_ik_and_scripted_trajectory_reach_their_poses(drake_models_dir):
    from synteleop.sim.arm_plan import R_WH_PALM_DOWN, ArmIK, ArmIKError, ScriptedTrajectory, TrajectoryConfig
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.controllers import make_control_plant

    ik = ArmIK(make_control_plant(load_sim_config()), (0.05, 0.0, 0.082))
    config = TrajectoryConfig(object_xyz=[0.55, 0.0, 0.03])
    trajectory = ScriptedTrajectory(ik, config)
    for t, height in ((0.0, config.start_height), (config.wait_s + config.descend_s, config.pre_grasp_height),
                      (config.rise_start - 0.1, 0.0), (config.duration, config.lift_height)):  # fmt: skip
        R, p = ik.pose_of(trajectory(t))
        np.testing.assert_allclose(p, [0.55, 0.0, 0.03 + height], atol=3e-3)
        np.testing.assert_allclose(R, R_WH_PALM_DOWN, atol=2e-2)
    q = np.array([trajectory(t) for t in np.linspace(0, config.duration, 400)])
    assert np.abs(np.diff(q, axis=0)).max() < 0.05  # smooth: no jumps between 45 ms samples
    with pytest.raises(ArmIKError):
        ik.solve(R_WH_PALM_DOWN, np.array([3.0, 0.0, 0.5]), q[0])


def test_the_demo_says_whether_the_simulation_kept_real_time():
    from synteleop.tools.demo import realtime_verdict

    kept = {"behind_max_s": 0.03, "kept_realtime": True, "sim_realtime_factor": 1.0, "clock": "sim"}
    assert realtime_verdict(kept) == "kept real time: yes (never more than 0.030 s behind the wall clock)"
    late = {"behind_max_s": 4.2, "kept_realtime": False, "sim_realtime_factor": 0.61, "clock": "sim"}
    line = realtime_verdict(late)
    assert line.startswith("kept real time: NO, the simulation fell up to 4.20 s behind") and "0.61" in line
    assert "does not depend on it" in line and "the most at sim time" not in line
    assert "(the most at sim time 13.4 s)" in realtime_verdict(dict(late, behind_max_at_s=13.42))
    assert "ran ahead of the simulation" in realtime_verdict(dict(late, clock="wall"))
    assert realtime_verdict({}) == "real time: not measured (no simulation summary)"
    assert realtime_verdict(dict(kept, kept_realtime=None)).startswith("real time: not paced")


def _iiwa_status(utime: int) -> bytes:
    from drake import lcmt_iiwa_status

    msg = lcmt_iiwa_status()
    msg.utime, msg.num_joints = utime, 7
    zeros = [0.0] * 7
    msg.joint_position_measured = msg.joint_position_commanded = msg.joint_position_ipo = zeros
    msg.joint_velocity_estimated = msg.joint_torque_measured = zeros
    msg.joint_torque_commanded = msg.joint_torque_external = zeros
    return msg.encode()


def test_the_sim_clock_follows_the_status_and_gives_up_when_it_stalls_or_goes_back(lcm_url):
    """SimClock.wait_for: reached at the status utime; None with a reason when the clock stands still for
    stall_s, or when it goes back (a restarted simulation)."""
    import lcm

    from synteleop.processes.runtime import ProcessRuntime, SimClock

    rt = ProcessRuntime("clock-test", lcm_url)
    out = lcm.LCM(lcm_url)
    clock = SimClock(rt, stall_s=0.5)
    for utime in (1_000_000, 1_005_000, 1_010_000):
        out.publish(rt.channels.iiwa_status, _iiwa_status(utime))
    assert clock.wait_for(1.01) == pytest.approx(1.01)
    start = time.monotonic()
    assert clock.wait_for(2.0) is None and "stood still for 0.5 s" in clock.failure
    assert 0.4 < time.monotonic() - start < 3.0
    back = SimClock(rt, stall_s=5.0)
    out.publish(rt.channels.iiwa_status, _iiwa_status(3_000_000))
    assert back.wait_for(None) == pytest.approx(3.0)
    out.publish(rt.channels.iiwa_status, _iiwa_status(0))
    assert back.wait_for(4.0) is None and "went back from 3.000 s to 0.000 s" in back.failure


def test_the_synthetic_operator_on_the_sim_clock_starts_while_the_arm_already_commands(lcm_url):
    """`tracker --synthetic --start-on iiwa_command --clock sim` started after the arm: the start message that
    arrives during its first wait for the simulation's clock starts the script (no crash), and it plays."""
    import subprocess
    import sys
    import threading

    import lcm
    from drake import lcmt_iiwa_command

    from synteleop.channels import Channels

    channels, out, stop = Channels(), lcm.LCM(lcm_url), threading.Event()
    command = lcmt_iiwa_command()
    command.num_joints, command.joint_position = 7, [0.0] * 7

    def simulated_robot():
        utime = 0
        while not stop.is_set():
            out.publish(channels.iiwa_command, command.encode())  # the arm commands before the status
            out.publish(channels.iiwa_status, _iiwa_status(utime))
            utime += 5_000
            time.sleep(0.005)

    thread = threading.Thread(target=simulated_robot, daemon=True)
    thread.start()
    try:
        run = subprocess.run([sys.executable, "-m", "synteleop.cli", "tracker", "--synthetic", "top_grasp",
                              "--start-on", "iiwa_command", "--clock", "sim", "--max-frames", "10",
                              "--lcm-url", lcm_url], capture_output=True, text=True, timeout=120)  # fmt: skip
    finally:
        stop.set()
        thread.join(timeout=5)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "tracker: 10 frames published" in run.stderr
