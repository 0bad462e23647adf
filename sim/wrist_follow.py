"""The arm follows the hand: the wrist mapping's target -> Drake differential IK -> iiwa joint targets.

Frames as sim/arm_plan.py: W world, H the Allegro `hand_root`, E = G, the grasp frame at p_HG in H
(the frame the sliders and the scripted arm drive). Positions in metres, angles in radians, joint
velocities in rad/s; times in microseconds of message time.

`WristDiffIK` is one step of Drake's `DoDifferentialInverseKinematics` on the arm's 7 joints of the
robot-only control plant (the hand's joints stay put), with the model's joint position and velocity
limits: the commanded spatial velocity of E is its pose error over one period (position only when
the mapping holds the orientation free, else all six rows). A step without a solution, or stuck
(Drake's velocity scaling below its bound), holds the joints and says so.

`WristFollower` runs the mapping (synteleop.wrist_teleop) and the diff IK at 100 Hz of message time:
each HAND_POSE advances its clock to the message's utime, so the same message sequence gives the
same joint targets, whatever the wall clock does.
"""

import dataclasses as dc

import numpy as np

from synteleop.robot import HAND_FRAME, IIWA_JOINT_NAMES
from synteleop.wrist_teleop import ClutchGesture, HandPose, WristConfig, WristMapper, rotation_vector

SOLVED, NO_SOLUTION, STUCK = "solved", "no solution", "stuck"
# Consecutive poses older than the follower's clock by more than stale_after that resynchronise the clock to them.
RESYNC_AFTER = 30


class WristDiffIK:
    """One differential IK step of the arm's joints towards a pose of E."""

    def __init__(self, plant, p_HG, period: float = 0.01, *, rows: str = "pose", centering_gain: float = 0.0):
        from pydrake.multibody.inverse_kinematics import DifferentialInverseKinematicsParameters

        if rows not in ("pose", "position"):
            raise ValueError(f"rows must be 'pose' or 'position', not {rows!r}")
        self.plant, self.period, self.rows = plant, period, rows
        self.p_HG = np.asarray(p_HG, float)
        self.frame_H = plant.GetFrameByName(HAND_FRAME)
        joints = [plant.GetJointByName(n) for n in IIWA_JOINT_NAMES]
        self._q_index = np.array([j.position_start() for j in joints])
        self._v_index = np.array([j.velocity_start() for j in joints])
        self.lower = np.array([j.position_lower_limits()[0] for j in joints])
        self.upper = np.array([j.position_upper_limits()[0] for j in joints])
        self.v_max = np.array([j.velocity_upper_limits()[0] for j in joints])
        self.v_min = np.array([j.velocity_lower_limits()[0] for j in joints])
        self._context = plant.CreateDefaultContext()
        q0 = plant.GetPositions(self._context)
        plant.SetPositions(self._context, np.clip(q0, plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()))
        n = len(joints)
        self.params = DifferentialInverseKinematicsParameters(n, n)
        self.params.set_time_step(period)
        self.params.set_joint_position_limits((self.lower, self.upper))
        self.params.set_joint_velocity_limits((self.v_min, self.v_max))
        self.params.set_joint_centering_gain(centering_gain * np.eye(n))

    def set_nominal(self, q: np.ndarray) -> None:
        """The posture the null-space centering pulls towards [rad]."""
        self.params.set_nominal_joint_position(np.asarray(q, float))

    def pose_of(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_WE, p_WE [m]) for arm joints q [rad]."""
        self._set(q)
        X_WH = self.plant.CalcRelativeTransform(self._context, self.plant.world_frame(), self.frame_H)
        return X_WH.rotation().matrix(), X_WH @ self.p_HG

    def _set(self, q: np.ndarray) -> None:
        positions = self.plant.GetPositions(self._context).copy()
        positions[self._q_index] = q
        self.plant.SetPositions(self._context, positions)

    def step(
        self, q: np.ndarray, v: np.ndarray, p_WE: np.ndarray, R_WE: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, str]:
        """(q_next [rad], v_next [rad/s], status) one period towards E at (R_WE, p_WE); held on failure."""
        from pydrake.multibody.inverse_kinematics import (
            DifferentialInverseKinematicsStatus,
            DoDifferentialInverseKinematics,
        )
        from pydrake.multibody.tree import JacobianWrtVariable

        R, p = self.pose_of(q)
        world = self.plant.world_frame()
        J = self.plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, self.frame_H, self.p_HG, world, world
        )[:, self._v_index]
        V = np.concatenate([rotation_vector(np.asarray(R_WE) @ R.T), np.asarray(p_WE) - p]) / self.period
        if self.rows == "position":
            V, J = V[3:], J[3:]
        result = DoDifferentialInverseKinematics(q, v, V, J, self.params)
        v_next = result.joint_velocities
        if result.status == DifferentialInverseKinematicsStatus.kNoSolutionFound:
            return q.copy(), np.zeros_like(q), NO_SOLUTION
        if v_next is None or not np.isfinite(v_next).all():
            return q.copy(), np.zeros_like(q), NO_SOLUTION
        v_next = np.asarray(v_next, float).reshape(-1)
        if result.status == DifferentialInverseKinematicsStatus.kStuck:
            return q.copy(), np.zeros_like(q), STUCK
        q_next = np.clip(q + v_next * self.period, self.lower, self.upper)
        return q_next, v_next, SOLVED


@dc.dataclass
class FollowerCounters:
    """What the follower has seen and done since it started."""

    poses: int = 0
    invalid: int = 0
    stale: int = 0
    ticks: int = 0
    holds: int = 0
    ik_no_solution: int = 0
    ik_stuck: int = 0
    gesture_toggles: int = 0
    resyncs: int = 0

    @property
    def ik_failures(self) -> int:
        return self.ik_no_solution + self.ik_stuck


class WristFollower:
    """The clutch, mapping and diff IK at a fixed period of message time; `q` is the newest joint target."""

    def __init__(self, config: WristConfig, ik: WristDiffIK, q0: np.ndarray, *, keep_history: bool = False):
        """From arm joints q0 [rad]; keep_history records (tick utime [us], q) of every tick (replays, tests)."""
        self.config, self.ik = config, ik
        self.q = np.asarray(q0, float).copy()
        self.v = np.zeros_like(self.q)
        ik.set_nominal(self.q)
        R, p = ik.pose_of(self.q)
        self.mapper = WristMapper(config, p, R, ik.period)
        self.gesture = ClutchGesture(config.gesture)
        self.counters = FollowerCounters()
        self.ik_status = SOLVED
        self.clock: int | None = None  # the last tick [us]
        self._behind = 0
        self.history: list[tuple[int, np.ndarray]] = []
        self.keep_history = keep_history

    @property
    def period_us(self) -> int:
        return int(round(self.ik.period * 1e6))

    def on_hand_pose(self, utime: int, valid: bool, p_CH, R_CH, capture_utime: int | None = None) -> None:
        """One HAND_POSE [us, m]: the ticks before it run on the previous pose (which goes stale over a gap, so a
        pose after a gap re-anchors), then the pose is taken and the tick at its utime runs. Out-of-order,
        stale (by utime, or captured longer than `stale_after` before it) and invalid poses hold the arm."""
        utime, stale_us = int(utime), int(self.config.stale_after * 1e6)
        self.counters.poses += 1
        if self.clock is None:
            self.clock = utime - self.period_us
        self.advance_to(utime - self.period_us)
        late = capture_utime is not None and utime - int(capture_utime) > stale_us
        behind = utime < self.clock - stale_us
        self._behind = self._behind + 1 if behind else 0
        if self._behind >= RESYNC_AFTER:  # the clock ran ahead (a message from the future, a restarted source)
            self.counters.resyncs += 1
            self.clock, self._behind, self.mapper.pose, behind = utime - self.period_us, 0, None, False
        latest = self.mapper.pose
        if behind or late or (latest is not None and utime <= latest.utime):
            self.counters.stale += 1
            if late:
                self.mapper.on_pose(HandPose(utime, False, np.zeros(3), np.eye(3)))
        elif not self.mapper.on_pose(HandPose(utime, bool(valid), np.asarray(p_CH, float), np.asarray(R_CH, float))):
            self.counters.invalid += 1
        self.advance_to(utime)

    def on_landmarks(self, utime: int, world_landmarks) -> None:
        """One HAND_LANDMARKS frame for the clutch gesture (None: no hand)."""
        if self.config.gesture_enabled and self.gesture.update(int(utime), world_landmarks):
            self.counters.gesture_toggles += 1
            self.mapper.toggle()

    def advance_to(self, utime: int) -> None:
        """Run every tick of the fixed period up to message time utime [us]. Over a gap longer than
        `stale_after` the ticks that would only hold are skipped (the pose is stale for the rest)."""
        if self.clock is None:
            return
        gap = utime - self.clock - int(self.config.stale_after * 1e6)
        if gap > self.period_us:
            self.clock += (gap // self.period_us) * self.period_us
        while self.clock + self.period_us <= utime:
            self.clock += self.period_us
            self.tick(self.clock)

    def tick(self, utime: int) -> None:
        p_WE, R_WE = self.mapper.step(utime)
        self.counters.ticks += 1
        if self.mapper.status.startswith("hold"):
            self.counters.holds += 1
        q, v, status = self.ik.step(self.q, self.v, p_WE, R_WE)
        self.ik_status = status
        if status == NO_SOLUTION:
            self.counters.ik_no_solution += 1
        elif status == STUCK:
            self.counters.ik_stuck += 1
        self.q, self.v = q, v
        if self.keep_history:
            self.history.append((utime, q.copy()))
