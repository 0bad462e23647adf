"""The arm follows the hand (`synteleop arm --source wrist`): the mapping's rules, the diff IK, the real process
over LCM, and replay determinism.

Frames: C camera (x right, y down, z forward), H hand, W world, E the grasp frame G the arm drives. The
scripted wrist paths are hand positions in C [m] at 30 frames a second.
"""

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from synteleop.wrist_teleop import (
    ClutchGesture,
    GestureConfig,
    HandPose,
    WristConfig,
    WristMapper,
    rotation_matrix,
    rotation_vector,
)

from .conftest import stop_process, wait_until

US = 1_000_000
P_WE0 = np.array([0.55, 0.0, 0.3])
P_CH0 = np.array([0.0, 0.0, 0.6])
R_WC = np.asarray(WristConfig().R_WC).reshape(3, 3)


def mapper(**fields) -> WristMapper:
    return WristMapper(WristConfig(**fields), P_WE0, np.eye(3))


def pose(t_s: float, p_CH=P_CH0, R_CH=None, valid=True) -> HandPose:
    return HandPose(int(round(t_s * US)), valid, np.asarray(p_CH, float), np.eye(3) if R_CH is None else R_CH)


def run(m: WristMapper, t0: float, seconds: float, p_CH, R_CH=None) -> np.ndarray:
    """Feed one fixed pose at 100 Hz for `seconds` from t0 [s]; the last target position."""
    for k in range(int(round(seconds * 100))):
        t = t0 + k * 0.01
        m.on_pose(pose(t, p_CH, R_CH))
        p, _ = m.step(int(round(t * US)))
    return p


# --- the mapping's rules -------------------------------------------------------------------------------


def test_engaging_and_disengaging_keep_the_target_still():
    m = mapper()
    far = P_CH0 + [0.2, -0.1, 0.1]  # the hand is nowhere near where the anchor will be
    assert np.array_equal(run(m, 0.0, 0.5, far), P_WE0)  # free: still
    m.set_engaged(True)
    assert np.array_equal(run(m, 0.5, 0.5, far), P_WE0)  # engaged on a still hand: still
    m.set_engaged(False)
    assert np.array_equal(run(m, 1.0, 0.5, far + 0.1), P_WE0)  # free again: the hand moves, the robot does not
    assert m.toggles == 2


def test_every_engage_re_anchors():
    m = mapper(start_engaged=True)
    run(m, 0.0, 0.1, P_CH0)
    p1 = run(m, 0.1, 1.0, P_CH0 + [0.0, -0.1, 0.0])  # hand up 10 cm
    np.testing.assert_allclose(p1, P_WE0 + [0, 0, 0.1], atol=1e-12)
    m.set_engaged(False)
    run(m, 1.1, 0.5, P_CH0 + [0.0, 0.1, 0.0])  # free: the hand goes back down 20 cm
    m.set_engaged(True)
    assert np.array_equal(run(m, 1.6, 0.1, P_CH0 + [0.0, 0.1, 0.0]), p1)
    p2 = run(m, 1.7, 1.0, P_CH0 + [0.0, 0.05, 0.0])  # from the new anchor, the hand up 5 cm
    np.testing.assert_allclose(p2, p1 + [0, 0, 0.05], atol=1e-12)


def test_default_camera_rotation_moves_the_robot_with_the_hand():
    """Camera facing the operator: the operator's right is -x_C (image left), up is -y_C, towards the camera -z_C."""
    for d_C, d_W in (([-0.05, 0, 0], [0, 0.05, 0]), ([0, -0.05, 0], [0, 0, 0.05]), ([0, 0, -0.05], [-0.05, 0, 0])):
        m = mapper(start_engaged=True)
        np.testing.assert_allclose(run(m, 0.0, 1.0, P_CH0 + d_C) - P_WE0, 0.0, atol=1e-12)  # anchored here
        np.testing.assert_allclose(run(m, 1.0, 1.0, P_CH0 + 2 * np.asarray(d_C)) - P_WE0, d_W, atol=1e-12)


@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_scaling(scale):
    m = mapper(start_engaged=True, scale=scale)
    run(m, 0.0, 0.1, P_CH0)
    d_C = np.array([0.03, -0.04, 0.02])
    np.testing.assert_allclose(run(m, 0.1, 1.5, P_CH0 + d_C) - P_WE0, scale * R_WC @ d_C, atol=1e-12)


def test_the_workspace_box_clips_the_target():
    m = mapper(start_engaged=True, box_upper=[0.8, 0.45, 0.4])
    run(m, 0.0, 0.1, P_CH0)
    p = run(m, 0.1, 3.0, P_CH0 + [0.0, -0.5, 0.0])  # 50 cm up, the box's top is 10 cm above
    np.testing.assert_allclose(p, [0.55, 0.0, 0.4], atol=1e-12)


def test_the_rate_limit_bounds_every_step():
    m = mapper(start_engaged=True, max_speed=0.2)
    run(m, 0.0, 0.1, P_CH0)
    previous, steps = P_WE0, []
    for k in range(30):
        m.on_pose(pose(0.1 + k * 0.01, P_CH0 + [0.0, -0.3, 0.0]))
        p, _ = m.step(int(round((0.1 + k * 0.01) * US)))
        steps.append(np.linalg.norm(p - previous))
        previous = p
    np.testing.assert_allclose(steps, 0.2 * 0.01, rtol=1e-9)  # far from the target: exactly the limit


def test_invalid_stale_and_lost_poses_hold_and_the_return_re_anchors():
    m = mapper(start_engaged=True, stale_after=0.25)
    run(m, 0.0, 0.1, P_CH0)
    held = run(m, 0.1, 0.5, P_CH0 + [0, -0.05, 0])  # up 5 cm
    m.on_pose(pose(0.6, P_CH0 + [0, -0.2, 0], valid=False))  # invalid: the pose is dropped
    p, _ = m.step(int(0.61 * US))
    assert np.array_equal(p, held) and m.status == "hold: no pose"
    assert not m.on_pose(pose(0.62, [np.nan, 0, 0.6]))  # unusable numbers: dropped too
    m.on_pose(pose(0.7, P_CH0 + [0, -0.2, 0]))
    p, _ = m.step(int(0.7 * US + 0.26 * US))  # a good pose, but 0.26 s old at the tick
    assert np.array_equal(p, held) and m.status == "hold: stale pose"
    # The pose comes back 15 cm higher: no jump, the motion continues from there.
    assert np.array_equal(run(m, 1.0, 0.3, P_CH0 + [0, -0.2, 0]), held) and m.status == "following"
    np.testing.assert_allclose(run(m, 1.3, 0.5, P_CH0 + [0, -0.23, 0]), held + [0, 0, 0.03], atol=1e-12)


def test_orientation_is_held_by_default_and_follows_when_asked():
    turn = rotation_matrix([0.0, 0.0, 0.5])  # the hand turns 0.5 rad about z_C
    m = mapper(start_engaged=True)
    run(m, 0.0, 0.1, P_CH0)
    run(m, 0.1, 1.0, P_CH0, turn)
    assert np.array_equal(m.R_WE, np.eye(3))
    m = mapper(start_engaged=True, orientation="follow", max_angular_speed=1.0)
    run(m, 0.0, 0.1, P_CH0)
    m.on_pose(pose(0.1, P_CH0, turn))
    m.step(int(0.1 * US))
    np.testing.assert_allclose(np.linalg.norm(rotation_vector(m.R_WE)), 0.01, rtol=1e-9)  # rate-limited
    run(m, 0.11, 1.0, P_CH0, turn)
    np.testing.assert_allclose(m.R_WE, R_WC @ turn @ R_WC.T, atol=1e-12)  # the turn, in W: about -x_W


def hand_landmarks(thumb_little_m: float) -> np.ndarray:
    """World landmarks [m] with a 9 cm wrist to middle-MCP length and the thumb and little tips this far apart."""
    x = np.zeros((21, 3))
    x[:, 1] = np.linspace(0.0, 0.15, 21)
    x[9] = [0.0, 0.09, 0.0]
    x[4] = [-0.5 * thumb_little_m, 0.1, 0.03]
    x[20] = [0.5 * thumb_little_m, 0.1, 0.03]
    return x


def test_the_gesture_toggles_once_per_touch_with_hysteresis_and_a_refractory_time():
    g = ClutchGesture(GestureConfig(touch_ratio=0.25, release_ratio=0.6, hold_frames=6, refractory=2.0))
    touch, between, open_ = hand_landmarks(0.02), hand_landmarks(0.045), hand_landmarks(0.09)
    frame = iter(range(10_000))

    def feed(x, n):
        return [g.update(next(frame) * US // 30, x) for _ in range(n)]

    assert feed(open_, 10) == [False] * 10
    assert feed(touch, 5) == [False] * 5  # shorter than hold_frames: nothing
    assert feed(open_, 1) == [False]
    assert feed(touch, 6) == [False] * 5 + [True]  # held for 6 frames: one toggle
    assert not any(feed(touch, 30))  # still touching: no second toggle
    assert not any(feed(between, 3) + feed(touch, 10))  # opened only to the hysteresis band: no toggle
    assert not any(feed(open_, 1) + feed(touch, 10))  # released, touched again within 2 s: refractory
    feed(open_, 60)
    assert feed(touch, 6)[-1]  # after the refractory time: toggles again
    assert not any(feed(None, 1))  # a lost hand is no touch


# --- the differential IK ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def diff_ik(drake_models_dir):
    from synteleop.processes.arm import ArmConfig
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.controllers import make_control_plant
    from synteleop.sim.wrist_follow import WristDiffIK

    return WristDiffIK(make_control_plant(load_sim_config(None)), ArmConfig().p_HG, 0.01)


def circle(t: np.ndarray, radius: float = 0.1, period_s: float = 4.0) -> np.ndarray:
    """A circle in the y-z plane of W about the start [m]: (len(t), 3) offsets."""
    a = 2 * np.pi * t / period_s
    return np.stack([0.0 * a, radius * np.sin(a), radius * (1 - np.cos(a))], axis=1)


def test_diff_ik_follows_a_reachable_path(diff_ik):
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop.sim.wrist_follow import SOLVED

    q, v = DEFAULT_SEED.copy(), np.zeros(7)
    R0, p0 = diff_ik.pose_of(q)
    errors, statuses = [], set()
    for p in p0 + circle(np.arange(400) * 0.01):  # 4 s, 0.16 m/s
        q, v, status = diff_ik.step(q, v, p, R0)
        statuses.add(status)
        R, p_now = diff_ik.pose_of(q)
        errors.append(np.linalg.norm(p_now - p))
    print(f"diff IK on a 10 cm circle: max position error {max(errors) * 1e3:.4f} mm, statuses {statuses}")
    assert statuses == {SOLVED}
    assert max(errors) < 1e-3
    assert np.linalg.norm(rotation_vector(R @ R0.T)) < 1e-3


def test_diff_ik_respects_the_joint_limits(diff_ik):
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop.sim.wrist_follow import STUCK

    q, v = DEFAULT_SEED.copy(), np.zeros(7)
    R0, p0 = diff_ik.pose_of(q)
    q_all, statuses = [], []
    for k in range(400):  # the target walks towards the base at 0.2 m/s: the elbow (joint 4) runs into its limit
        q, v, status = diff_ik.step(q, v, p0 + [-0.002 * k, 0.0, 0.0], R0)
        q_all.append(q)
        statuses.append(status)
        assert np.all(v <= diff_ik.v_max + 1e-9) and np.all(v >= diff_ik.v_min - 1e-9)
    q_all = np.array(q_all)
    margins = np.minimum(q_all - diff_ik.lower, diff_ik.upper - q_all)
    print(f"joint-limit margin over the run: {margins.min():.2e} rad (joint {np.argmin(margins.min(0)) + 1}), "
          f"{statuses.count(STUCK)} of 400 steps stuck")  # fmt: skip
    assert margins.min() >= 0.0
    assert margins[:, 3].min() < 1e-6  # it did push joint 4 to its limit
    assert statuses[-1] == STUCK  # and then held there


def test_diff_ik_holds_at_unreachable_and_singular_targets(diff_ik):
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop.sim.wrist_follow import SOLVED

    for q0, offset in ((DEFAULT_SEED, [3.0, 0.0, 0.0]), (np.zeros(7), [0.0, 0.0, 0.5]), (np.zeros(7), [0.2, 0, 0])):
        q, v = np.array(q0, float), np.zeros(7)
        R0, p0 = diff_ik.pose_of(q)
        statuses = []
        for _ in range(200):
            q, v, status = diff_ik.step(q, v, p0 + offset, R0)
            statuses.append(status)
            assert np.isfinite(q).all() and np.isfinite(v).all()
        assert np.all(q >= diff_ik.lower) and np.all(q <= diff_ik.upper)
        if offset[2] == 0.5:  # straight up from the stretched arm: no motion at all, held
            assert SOLVED not in statuses and np.array_equal(q, q0)


def test_position_only_ik_leaves_the_orientation_free(diff_ik):
    """wrist_ik_rows: position: the three translational rows only; the orientation target is ignored."""
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop.sim.wrist_follow import SOLVED, WristDiffIK

    ik = WristDiffIK(diff_ik.plant, diff_ik.p_HG, 0.01, rows="position")
    q, v = DEFAULT_SEED.copy(), np.zeros(7)
    R0, p0 = ik.pose_of(q)
    turned = rotation_matrix([0.0, 0.0, 1.0]) @ R0  # asks for a 1 rad turn that the rows do not see
    errors = []
    for p in p0 + circle(np.arange(200) * 0.01):
        q, v, status = ik.step(q, v, p, turned)
        assert status == SOLVED
        errors.append(np.linalg.norm(ik.pose_of(q)[1] - p))
    R, _ = ik.pose_of(q)
    angle_to_turned = np.linalg.norm(rotation_vector(turned @ R.T))
    print(f"position-only IK: max position error {max(errors) * 1e3:.4f} mm, {angle_to_turned:.3f} rad from the turn")
    assert max(errors) < 1e-3 and angle_to_turned > 0.5
    with pytest.raises(ValueError):
        WristDiffIK(diff_ik.plant, diff_ik.p_HG, 0.01, rows="angles")


# --- the real process over LCM, and replay ---------------------------------------------------------------


def wrist_path(n: int, fps: float = 30.0) -> np.ndarray:
    """(n, 3) hand positions in C [m]: a 6 cm circle in the image plane at 0.6 m, after a still second."""
    t = np.maximum(np.arange(n) / fps - 1.0, 0.0)
    a = 2 * np.pi * t / 4.0
    return P_CH0 + np.stack([0.06 * np.sin(a), -0.06 * (1 - np.cos(a)), 0.0 * a], axis=1)


def hand_pose_message(utime: int, p_CH, valid: bool = True, frame: int = 0):
    from synteleop_lcm import hand_pose_t

    msg = hand_pose_t()
    msg.utime = msg.capture_utime = int(utime)
    msg.frame_index = frame
    msg.valid = valid
    msg.reject_reason = "" if valid else "no_hand"
    msg.quality = 1.0 if valid else 0.0
    msg.p_CH = [float(v) for v in p_CH]
    msg.R_CH = np.eye(3).tolist()
    return msg


def iiwa_status_message(q):
    from drake import lcmt_iiwa_status

    msg = lcmt_iiwa_status()
    msg.utime = int(time.time() * US)
    msg.num_joints = 7
    zeros = [0.0] * 7
    msg.joint_position_measured = msg.joint_position_commanded = msg.joint_position_ipo = [float(v) for v in q]
    msg.joint_velocity_estimated = msg.joint_torque_measured = zeros
    msg.joint_torque_commanded = msg.joint_torque_external = zeros
    return msg


def follower_for(config_text: str, q0):
    from synteleop.config import load_config
    from synteleop.processes.arm import ArmConfig, make_follower
    from synteleop.sim.config import load_sim_config

    return make_follower(load_config(ArmConfig, text=config_text), load_sim_config(None), q0)


ENGAGED_HALF_SCALE = "wrist:\n  start_engaged: true\n  scale: 0.5\n"


def start_wrist_arm(tmp_path, lcm_url: str, drake_models_dir, q0):
    """`synteleop arm --source wrist --headless` (engaged, half scale) and an ArmBus feeding it q0: (Popen, bus)."""
    config = tmp_path / "arm.yaml"
    config.write_text(ENGAGED_HALF_SCALE)
    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    argv = [sys.executable, "-m", "synteleop.cli", "arm", "--source", "wrist", "--headless", "--lcm-url", lcm_url,
            "--config", str(config), "--duration", "90", "--wait-timeout", "60"]  # fmt: skip
    bus = ArmBus(lcm_url, q0)
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True), bus


def test_a_replay_gives_the_same_arm_commands(drake_models_dir):
    """The same HAND_POSE/HAND_LANDMARKS bytes through the process's handlers give bit-identical joint targets
    (message time drives everything); a changed message changes them."""
    from synteleop.processes.arm import handle_hand_pose, handle_landmarks
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop_lcm import hand_landmarks_t, hand_pose_t

    def messages(bump: float = 0.0):
        out = []
        for k, p in enumerate(wrist_path(150)):
            utime = 1_700_000_000_000_000 + k * 33_333
            lm = hand_landmarks_t()
            lm.utime = lm.capture_utime = utime
            lm.tracking_state = hand_landmarks_t.TRACKING
            lm.world_landmarks = hand_landmarks(0.02 if 10 <= k < 20 else 0.09).tolist()  # the gesture engages
            lm.image_landmarks = np.zeros((21, 3)).tolist()
            lm.source = "test"
            out.append(("lm", lm.encode()))
            p = p + (bump if k == 100 else 0.0)
            out.append(("pose", hand_pose_message(utime, p, valid=k % 37 != 5, frame=k).encode()))
        return out

    def replay(sequence):
        follower = follower_for("wrist:\n  scale: 0.5\n", DEFAULT_SEED)
        follower.keep_history = True
        for kind, data in sequence:
            if kind == "lm":
                handle_landmarks(follower, hand_landmarks_t.decode(data))
            else:
                handle_hand_pose(follower, hand_pose_t.decode(data))
        return np.array([q for _, q in follower.history]), follower

    a, fa = replay(messages())
    b, _ = replay(messages())
    c, _ = replay(messages(bump=0.01))
    print(f"replay: {len(a)} ticks, {fa.counters}, arm moved {np.abs(a - a[0]).max():.4f} rad")
    assert fa.counters.gesture_toggles == 1 and fa.mapper.engaged
    assert np.abs(a - a[0]).max() > 0.02  # it did follow
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_a_gap_in_the_poses_holds_and_the_next_pose_re_anchors(drake_models_dir):
    """A 2 s gap in HAND_POSE while the hand moves 20 cm: no jump when the poses come back; a pose captured
    longer ago than stale_after holds."""
    from synteleop.sim.arm_plan import DEFAULT_SEED

    follower = follower_for(ENGAGED_HALF_SCALE, DEFAULT_SEED)
    t0 = 1_000_000_000
    for k in range(30):
        follower.on_hand_pose(t0 + k * 33_333, True, P_CH0, np.eye(3))
    before, ticks = follower.ik.pose_of(follower.q)[1], follower.counters.ticks
    t1 = t0 + 29 * 33_333 + 2 * US
    follower.on_hand_pose(t1, True, P_CH0 + [0.0, -0.2, 0.0], np.eye(3))
    assert np.linalg.norm(follower.ik.pose_of(follower.q)[1] - before) < 1e-9
    # Of the gap's 200 ticks only the last 0.25 s (stale_after) run, and they hold.
    assert follower.counters.holds == 25 and follower.counters.ticks - ticks == 26
    for k in range(1, 31):
        follower.on_hand_pose(t1 + k * 33_333, True, P_CH0 + [0.0, -0.22, 0.0], np.eye(3))
    np.testing.assert_allclose(follower.ik.pose_of(follower.q)[1], before + [0, 0, 0.01], atol=1e-6)
    late = t1 + 31 * 33_333
    follower.on_hand_pose(late, True, P_CH0, np.eye(3), capture_utime=late - US)
    assert follower.counters.stale == 1 and follower.mapper.status == "hold: no pose"


class ArmBus:
    """Feeds IIWA_STATUS at 100 Hz and records IIWA_COMMAND (receive time) and the arm's heartbeats."""

    def __init__(self, lcm_url: str, q0):
        import lcm
        from drake import lcmt_iiwa_command

        from synteleop.channels import Channels
        from synteleop_lcm import process_status_t

        self.channels = Channels()
        self.lc = lcm.LCM(lcm_url)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.poses: list[tuple[float, int]] = []  # (receive time, frame index) of every HAND_POSE on the bus
        self.counters: dict[str, int] = {}
        self.q0 = q0
        self._stop = threading.Event()

        def on_command(_, data):
            self.commands.append((time.monotonic(), np.array(lcmt_iiwa_command.decode(data).joint_position)))

        def on_status(_, data):
            msg = process_status_t.decode(data)
            if msg.process == "arm":
                self.counters = dict(zip(msg.counter_names, msg.counter_values, strict=True))

        def on_pose(_, data):
            from synteleop_lcm import hand_pose_t

            try:
                self.poses.append((time.monotonic(), hand_pose_t.decode(data).frame_index))
            except ValueError:  # the bad bytes some tests send on purpose
                pass

        self.lc.subscribe(self.channels.iiwa_command, on_command)
        self.lc.subscribe(self.channels.process_status, on_status)
        self.lc.subscribe(self.channels.hand_pose, on_pose)
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self):
        next_status = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_status:
                self.lc.publish(self.channels.iiwa_status, iiwa_status_message(self.q0).encode())
                next_status = time.monotonic() + 0.01
            self.lc.handle_timeout(5)

    def publish_pose(self, msg) -> None:
        self.lc.publish(self.channels.hand_pose, msg.encode())

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)


def test_the_arm_process_follows_a_wrist_path_over_lcm(tmp_path, lcm_url, drake_models_dir):
    """`synteleop arm --source wrist` (clutch engaged from its config, scale 0.5): by forward kinematics of its
    IIWA_COMMANDs the end effector follows the scaled path, no IK failure, and every command is one of the
    joint targets of the same messages replayed offline."""
    from synteleop.processes.arm import handle_hand_pose
    from synteleop.sim.arm_plan import DEFAULT_SEED

    proc, bus = start_wrist_arm(tmp_path, lcm_url, drake_models_dir, DEFAULT_SEED)
    path, sent = wrist_path(5 * 30), []
    try:
        assert wait_until(lambda: "wrist_ticks" in bus.counters, 60), bus.counters
        start = time.monotonic()
        for k, p in enumerate(path):
            msg = hand_pose_message(int(time.time() * US), p, frame=k)
            bus.publish_pose(msg)
            sent.append(msg)
            time.sleep(max(0.0, start + (k + 1) / 30 - time.monotonic()))
        assert wait_until(lambda: bus.counters.get("wrist_poses", 0) == len(path), 10), bus.counters
        done = time.monotonic()
        assert wait_until(lambda: bus.commands and bus.commands[-1][0] > done + 0.2, 10)
    finally:
        bus.close()
        stop_process(proc)
    counters = bus.counters
    offline = follower_for(ENGAGED_HALF_SCALE, DEFAULT_SEED)
    offline.keep_history = True
    for msg in sent:
        handle_hand_pose(offline, msg)
    ticks = {q.tobytes() for _, q in offline.history} | {DEFAULT_SEED.tobytes()}
    commands = np.array([q for _, q in bus.commands])
    p_WE0 = offline.ik.pose_of(DEFAULT_SEED)[1]
    scaled = p_WE0 + 0.5 * (path - path[0]) @ R_WC.T
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(scaled[:-1], scaled[1:], strict=True)])
    fk = np.array([offline.ik.pose_of(q)[1] for q in commands[::5]])
    to_path = np.min(np.linalg.norm(fk[:, None, :] - dense[None, :, :], axis=2), axis=1)
    final = np.linalg.norm(offline.ik.pose_of(commands[-1])[1] - scaled[-1])
    travel = np.ptp(fk, axis=0)
    print(f"arm over LCM: {len(commands)} commands, {counters}; end effector to the scaled path: max "
          f"{to_path.max() * 1e6:.3f} um, median {np.median(to_path) * 1e6:.3f} um; final {final * 1e6:.3f} um; "
          f"travel {np.round(travel, 4).tolist()} m")  # fmt: skip
    assert counters["ik_failures"] == 0 and counters["wrist_invalid"] == 0 and counters["wrist_holds"] == 0
    assert travel[1] > 0.055 and travel[2] > 0.055  # it moved: 6 cm (half the 12 cm circle) along y_W and z_W
    assert to_path.max() < 2e-3
    assert final < 1e-3
    assert all(q.tobytes() in ticks for q in commands)  # the process's follower ran in message time
    assert proc.returncode is not None


# --- the clutch's inputs, the source flag, synteleop up --------------------------------------------------


def test_no_grasp_of_the_synthetic_operator_touches_thumb_to_little_finger():
    """The gesture's premise: every scripted posture and grasp keeps the thumb tip off the little tip."""
    from synteleop.synthetic_operator import SCRIPT_NAMES, SyntheticOperator, make_script

    touch = GestureConfig().touch_ratio
    lowest = {}
    for name in SCRIPT_NAMES:
        frames = SyntheticOperator(make_script(name, close_at_s=1.0)).frames(np.arange(0.0, 20.0, 1 / 30))
        lowest[name] = min(ClutchGesture.ratio(f.world) for f in frames)
    print("lowest thumb-little ratio per script:", {k: round(v, 3) for k, v in lowest.items()}, "touch:", touch)
    assert min(lowest.values()) > 1.5 * touch


class FakeMeshcat:
    def __init__(self):
        self.clicks = 0

    def GetButtonClicks(self, name):  # noqa: N802 - Meshcat's name
        return self.clicks


def test_the_page_button_toggles_the_clutch_once_per_click(drake_models_dir):
    from types import SimpleNamespace

    from synteleop.processes.arm import _poll_clutch, wrist_rows
    from synteleop.sim.arm_plan import DEFAULT_SEED

    follower = follower_for("wrist: {}\n", DEFAULT_SEED)
    page = SimpleNamespace(meshcat=FakeMeshcat())
    clicks = _poll_clutch(page, follower, 0)
    assert not follower.mapper.engaged and "clutch: free" in wrist_rows(follower)[0]
    page.meshcat.clicks = 1
    clicks = _poll_clutch(page, follower, clicks)
    assert follower.mapper.engaged and "clutch: ENGAGED" in wrist_rows(follower)[0]
    assert _poll_clutch(page, follower, clicks) == 1 and follower.mapper.engaged  # no new click: unchanged
    page.meshcat.clicks = 2
    _poll_clutch(page, follower, clicks)
    assert not follower.mapper.engaged and follower.mapper.toggles == 2


def test_the_source_flag_keeps_sliders_the_default_and_scripted_working():
    import argparse

    from synteleop.processes.arm import add_arguments, source_of

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert source_of(parser.parse_args([])) == "sliders"
    assert source_of(parser.parse_args(["--scripted"])) == "script"
    assert source_of(parser.parse_args(["--source", "wrist"])) == "wrist"
    with pytest.raises(SystemExit):
        source_of(parser.parse_args(["--scripted", "--source", "wrist"]))


def test_up_selects_the_arm_source_of_the_teleop_group(capsys):
    from synteleop import cli

    assert cli.main(["up", "--dry-run", "teleop"]) == 0
    assert "arm --lcm-url 'udpm://239.255.76.67:7667?ttl=0' --source sliders" in capsys.readouterr().out
    assert cli.main(["up", "--dry-run", "teleop", "--set", "ARM_SOURCE=wrist"]) == 0
    assert "--source wrist" in capsys.readouterr().out


def test_the_wrist_arm_survives_bad_messages_and_resynchronises(tmp_path, lcm_url, drake_models_dir):
    """Undecodable bytes, NaN or non-rotation poses, NaN landmarks and a pose from the far future: the process
    counts them, keeps publishing finite commands, and the still hand never moves the engaged arm."""
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop_lcm import hand_landmarks_t

    proc, bus = start_wrist_arm(tmp_path, lcm_url, drake_models_dir, DEFAULT_SEED)
    channels = bus.channels
    try:
        assert wait_until(lambda: "wrist_ticks" in bus.counters, 60), bus.counters
        rng = np.random.default_rng(0)
        now = int(time.time() * US)
        for _ in range(20):
            bus.lc.publish(channels.hand_pose, rng.bytes(int(rng.integers(0, 400))))
            bus.lc.publish(channels.hand_landmarks, rng.bytes(int(rng.integers(0, 1200))))
        nan_pose = hand_pose_message(now, [np.nan, 0.0, 0.6])
        bad_rotation = hand_pose_message(now + 1, P_CH0)
        bad_rotation.R_CH = (2 * np.eye(3)).tolist()
        lm = hand_landmarks_t()
        lm.utime, lm.tracking_state, lm.source = now, hand_landmarks_t.TRACKING, "test"
        lm.world_landmarks = np.full((21, 3), np.nan).tolist()
        lm.image_landmarks = np.zeros((21, 3)).tolist()
        for msg in (nan_pose, bad_rotation):
            bus.publish_pose(msg)
        bus.lc.publish(channels.hand_landmarks, lm.encode())
        bus.publish_pose(hand_pose_message(now + 3_000 * US, P_CH0))  # from 50 min in the future
        for k in range(45):  # then the right time again: held, until the clock resynchronises
            bus.publish_pose(hand_pose_message(int(time.time() * US), P_CH0, frame=k))
            time.sleep(1 / 30)
        assert wait_until(lambda: bus.counters.get("wrist_poses", 0) == 48, 10), bus.counters
        done = time.monotonic()
        assert wait_until(lambda: bus.commands and bus.commands[-1][0] > done + 1.2, 10)  # a fresh heartbeat
        assert proc.poll() is None
    finally:
        bus.close()
        stop_process(proc)
    c = bus.counters
    print("bad messages:", {k: v for k, v in c.items() if k != "commands"})
    assert c["HAND_POSE_rejected_decode"] > 0 and c["HAND_LANDMARKS_rejected_decode"] > 0
    assert c["wrist_invalid"] == 2 and c["wrist_resyncs"] == 1 and c["wrist_stale"] >= 29
    commands = np.array([q for _, q in bus.commands])
    assert np.isfinite(commands).all()
    assert np.abs(commands - DEFAULT_SEED).max() < 1e-9


def test_the_simulated_arm_follows_a_wrist_path(tmp_path, lcm_url, drake_models_dir):
    """`synteleop sim` and `synteleop arm --source wrist` over LCM: by forward kinematics of the simulation's
    measured joints (IIWA_STATUS), the end effector follows the scaled wrist path; no IK failure."""
    import lcm
    from drake import lcmt_iiwa_status

    from synteleop.channels import Channels
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop.tools.page_shot import Child, synteleop

    config = tmp_path / "arm.yaml"
    config.write_text(ENGAGED_HALF_SCALE)
    channels = Channels()
    lc = lcm.LCM(lcm_url)
    measured, counters = [], {}

    def on_status(_, data):
        msg = lcmt_iiwa_status.decode(data)
        measured.append((time.monotonic(), np.array(msg.joint_position_measured), msg.utime))

    def on_heartbeat(_, data):
        from synteleop_lcm import process_status_t

        msg = process_status_t.decode(data)
        counters[msg.process] = dict(zip(msg.counter_names, msg.counter_values, strict=True))

    lc.subscribe(channels.iiwa_status, on_status)
    lc.subscribe(channels.process_status, on_heartbeat)
    stop = threading.Event()

    def handle():
        while not stop.is_set():
            lc.handle_timeout(20)

    thread = threading.Thread(target=handle, daemon=True)
    thread.start()
    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    url = ["--lcm-url", lcm_url]
    children = []
    path = wrist_path(7 * 30)
    try:
        children.append(Child("sim", synteleop("sim", *url, "--meshcat", "off"), env))
        children.append(Child("arm", synteleop("arm", "--source", "wrist", "--headless", *url, "--config",
                                               str(config), "--wait-timeout", "170"), env))  # fmt: skip
        assert wait_until(lambda: "wrist_ticks" in counters.get("arm", {}), 180), [c.lines[-5:] for c in children]
        start = time.monotonic()
        for k, p in enumerate(path):
            lc.publish(channels.hand_pose, hand_pose_message(int(time.time() * US), p, frame=k).encode())
            time.sleep(max(0.0, start + (k + 1) / 30 - time.monotonic()))
        done = time.monotonic()
        assert wait_until(lambda: measured[-1][0] > done + 2.0, 30)
        assert wait_until(lambda: counters["arm"].get("wrist_poses", 0) == len(path), 5), counters["arm"]
    finally:
        for child in reversed(children):
            child.stop()
        stop.set()
        thread.join(timeout=2)
    follower = follower_for(ENGAGED_HALF_SCALE, DEFAULT_SEED)
    p_WE0 = follower.ik.pose_of(DEFAULT_SEED)[1]
    scaled = p_WE0 + 0.5 * (path - path[0]) @ R_WC.T
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(scaled[:-1], scaled[1:], strict=True)])
    during = [q for t, q, _ in measured if start <= t <= done + 2.0]
    fk = np.array([follower.ik.pose_of(q)[1] for q in during[:: max(1, len(during) // 300)]])
    to_path = np.min(np.linalg.norm(fk[:, None, :] - dense[None, :, :], axis=2), axis=1)
    final = np.linalg.norm(follower.ik.pose_of(measured[-1][1])[1] - scaled[-1])
    travel = np.ptp(fk, axis=0)
    rtf = (measured[-1][2] - measured[0][2]) / US / (measured[-1][0] - measured[0][0])
    print(f"simulated arm: {len(during)} IIWA_STATUS, sim real-time factor {rtf:.2f}; "
          f"end effector to the scaled path: max {to_path.max() * 1e3:.2f} "
          f"mm, median {np.median(to_path) * 1e3:.2f} mm; final {final * 1e3:.2f} mm; travel "
          f"{np.round(travel, 4).tolist()} m; arm {counters['arm']}")  # fmt: skip
    assert counters["arm"]["ik_failures"] == 0
    assert travel[1] > 0.04 and travel[2] > 0.04  # it moved (6 cm; a slow simulation skips some of the path)
    assert to_path.max() < 0.01 and final < 0.005


# The centre of the Clutch button on the page, as JSON {x, y} [CSS px].
CLUTCH_RECT_JS = """(() => { const n = [...document.querySelectorAll('.property-name')]
  .find(e => e.textContent.startsWith('Clutch')); if (!n) return null;
  const r = n.getBoundingClientRect(); return JSON.stringify({x: r.left + r.width / 2, y: r.top + r.height / 2}); })()"""


def test_the_page_clutch_button_and_key_toggle_the_wrist_arm(tmp_path, lcm_url, drake_models_dir, browser):
    """On the wrist arm's real page (headless Chromium), a mouse click on the Clutch button engages the clutch
    and a press of its key K frees it: the row says so each time and the heartbeat counts both toggles."""
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop.tools.page_shot import Child, page_url, synteleop

    from .test_operator_page import _arm_env, _press, _rows

    bus = ArmBus(lcm_url, DEFAULT_SEED)
    arm = Child("arm", synteleop("arm", "--source", "wrist", "--lcm-url", lcm_url, "--duration", "120"),
                _arm_env(drake_models_dir))  # fmt: skip
    try:
        url = page_url(arm, 90)
        browser.call("Page.enable")
        browser.call("Page.navigate", url=url)
        assert wait_until(lambda: any(r.startswith("clutch: free") for r in _rows(browser)), 45), _rows(browser)
        assert bus.counters.get("clutch_toggles") == 0
        rect = json.loads(browser.evaluate(CLUTCH_RECT_JS) or "null")
        assert rect, "no Clutch button on the page"
        hit = browser.evaluate(f"document.elementFromPoint({rect['x']}, {rect['y']}).textContent")
        assert hit.startswith("Clutch"), f"the point to click is on {hit!r}"
        for kind in ("mousePressed", "mouseReleased"):
            browser.call("Input.dispatchMouseEvent", type=kind, x=rect["x"], y=rect["y"], button="left", clickCount=1)
        assert wait_until(lambda: any(r.startswith("clutch: ENGAGED") for r in _rows(browser)), 30), _rows(browser)
        assert wait_until(lambda: bus.counters.get("clutch_toggles") == 1, 5), bus.counters
        _press(browser, "KeyK", "k")  # the button's key frees it again
        assert wait_until(lambda: any(r.startswith("clutch: free") for r in _rows(browser)), 30), _rows(browser)
        assert wait_until(lambda: bus.counters.get("clutch_toggles") == 2, 5), bus.counters
        print("wrist page rows:", [r for r in _rows(browser) if r.startswith(("clutch", "wrist"))])
    finally:
        arm.stop()
        bus.close()


def test_the_tracker_drives_the_arm_over_lcm(tmp_path, lcm_url, drake_models_dir):
    """`synteleop tracker --synthetic open --wrist-path sweep --noise-mm 2` (the synthetic hand rendered through the
    pinhole with 2 mm of landmark noise, about 2 px in the image, its pose solved from the landmarks) drives
    `synteleop arm --source wrist` over LCM. By forward kinematics of each command, the end effector is within
    5 mm median and 1 cm at worst of the true wrist path at half scale, at the frame of the newest pose received
    before the command (1.65 and 3.87 mm measured), and back to rest within 1 cm (3.5 mm), without IK failures;
    every usable pose is answered by a command (the arm's summary)."""
    from synteleop.sim.arm_plan import DEFAULT_SEED
    from synteleop.synthetic_operator import make_wrist_path
    from synteleop.tools.page_shot import Child, synteleop

    config = tmp_path / "arm.yaml"
    config.write_text(ENGAGED_HALF_SCALE)
    summary = tmp_path / "arm_summary.json"
    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir))
    frames = 240  # one 8 s loop of the sweep, from rest to rest
    bus = ArmBus(lcm_url, DEFAULT_SEED)
    arm = Child("arm", synteleop("arm", "--source", "wrist", "--headless", "--lcm-url", lcm_url, "--config",
                                 str(config), "--summary", str(summary)), env)  # fmt: skip
    try:
        assert wait_until(lambda: "wrist_ticks" in bus.counters, 60), arm.lines[-5:]
        tracker = subprocess.run(synteleop("tracker", "--synthetic", "open", "--wrist-path", "sweep", "--dropout",
                                           "0", "--noise-mm", "2", "--max-frames", str(frames), "--lcm-url", lcm_url),
                                 env=env, capture_output=True, text=True, timeout=120)  # fmt: skip
        assert tracker.returncode == 0, tracker.stdout[-2000:] + tracker.stderr[-2000:]
        assert wait_until(lambda: bus.counters.get("wrist_poses", 0) == frames, 10), bus.counters
        time.sleep(0.5)
    finally:
        arm.stop()
        bus.close()
    result = json.loads(summary.read_text())
    counters, latency = result["counters"], result["wrist_latency_ms"]
    follower = follower_for(ENGAGED_HALF_SCALE, DEFAULT_SEED)
    p_WE0 = follower.ik.pose_of(DEFAULT_SEED)[1]
    path = make_wrist_path("sweep")
    # Each command against the true wrist at the frame of the newest pose received before it (scaled, in W).
    pose_times, pose_frames = np.array([t for t, _ in bus.poses]), np.array([k for _, k in bus.poses])
    answered = [(np.searchsorted(pose_times, t) - 1, q) for t, q in bus.commands if t > pose_times[0]]
    p_WE = np.array([follower.ik.pose_of(q)[1] for _, q in answered])
    truth = np.array([path(pose_frames[i] / 30)[1] for i, _ in answered])
    expected = p_WE0 + 0.5 * (truth - path(0.0)[1]) @ R_WC.T
    error = np.linalg.norm(p_WE - expected, axis=1)
    travel = p_WE.max(axis=0) - p_WE.min(axis=0)
    final = np.linalg.norm(p_WE[-1] - p_WE0)
    print(
        f"tracker -> arm: {len(p_WE)} commands after the first pose; to the scaled true wrist of the newest pose "
        f"before each: median {np.median(error) * 1e3:.2f} mm, max {error.max() * 1e3:.2f} mm; final "
        f"{final * 1e3:.2f} mm; travel {np.round(travel, 4).tolist()} m; capture -> command "
        f"{latency['from_capture']}; counters {counters}"
    )
    assert counters["ik_failures"] == 0 and counters["wrist_invalid"] == 0
    assert latency["from_capture"]["count"] >= frames - counters["wrist_stale"] - 1
    assert len(bus.poses) == frames and travel.max() > 0.07  # the 16 cm left-right sweep at half scale
    assert np.median(error) < 0.005 and error.max() < 0.01 and final < 0.01
