"""Arm poses -> iiwa joint targets with Drake's InverseKinematics, and the published arm trajectory.

Frames: W world (z up, iiwa base at the origin), H the Allegro `hand_root`,
G the grasp frame, fixed in H at `p_HG` (where the object's centre sits at
the grasp). "Palm down" is R_WH with x_H (palmar normal) = -z_W, y_H = +y_W,
z_H (fingers) = +x_W. Positions in metres, angles in radians, times in seconds.

The published trajectory (`ScriptedTrajectory`): G starts high above the
object, descends to a pre-grasp and to the grasp, holds while the operator
grasps, then rises. Its joint targets are solved once, at knots along the
path, and interpolated in joint space, so it is a pure function of time.
"""

from dataclasses import dataclass, field

import numpy as np

IIWA_JOINTS = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
R_WH_PALM_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
DEFAULT_SEED = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0])


class ArmIKError(RuntimeError):
    """No arm configuration reaches the pose within tolerance."""


class ArmIK:
    """Drake InverseKinematics for the pose of G on a robot-only plant (iiwa + Allegro)."""

    def __init__(self, plant, p_HG=(0.0, 0.0, 0.0), *, position_tolerance: float = 1e-3, angle_tolerance: float = 1e-2):
        self.plant = plant
        self.p_HG = np.asarray(p_HG, dtype=float)
        self.position_tolerance = position_tolerance
        self.angle_tolerance = angle_tolerance
        self.frame_H = plant.GetFrameByName("hand_root")
        self._joints = [plant.GetJointByName(n) for n in IIWA_JOINTS]
        self._arm_index = np.array([j.position_start() for j in self._joints])
        self.lower = np.array([j.position_lower_limits()[0] for j in self._joints])
        self.upper = np.array([j.position_upper_limits()[0] for j in self._joints])
        self._context = plant.CreateDefaultContext()
        # The hand's joints stay put during IK; start them inside their limits.
        q0 = plant.GetPositions(self._context)
        plant.SetPositions(self._context, np.clip(q0, plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()))

    def solve(self, R_WG: np.ndarray, p_WG: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """Arm joints [rad] putting G at (R_WG, p_WG), closest to seed; raises ArmIKError."""
        from pydrake.math import RotationMatrix
        from pydrake.multibody.inverse_kinematics import InverseKinematics
        from pydrake.solvers import Solve

        ik = InverseKinematics(self.plant, self._context, with_joint_limits=True)
        q = ik.q()
        tol = self.position_tolerance
        p = np.asarray(p_WG, dtype=float)
        ik.AddPositionConstraint(self.frame_H, self.p_HG, self.plant.world_frame(), p - tol, p + tol)
        ik.AddOrientationConstraint(
            self.plant.world_frame(),
            RotationMatrix(np.asarray(R_WG)),
            self.frame_H,
            RotationMatrix(),
            self.angle_tolerance,
        )
        full_seed = self.plant.GetPositions(self._context).copy()
        full_seed[self._arm_index] = np.clip(seed, self.lower, self.upper)
        # The hand's joints are not the IK's business: keep them where they are.
        others = np.setdiff1d(np.arange(self.plant.num_positions()), self._arm_index)
        if others.size:
            ik.prog().AddBoundingBoxConstraint(full_seed[others], full_seed[others], q[others])
        ik.prog().AddQuadraticErrorCost(np.eye(len(self._arm_index)), full_seed[self._arm_index], q[self._arm_index])
        ik.prog().SetInitialGuess(q, full_seed)
        result = Solve(ik.prog())
        if not result.is_success():
            # SNOPT can stall from a poor seed: seed it with a damped-least-squares solution
            # (synteleop.sim.ik) started from the arm's standard posture.
            from pydrake.math import RigidTransform
            from pydrake.math import RotationMatrix as _R

            from synteleop.sim.ik import ArmIK as DlsIK

            dls = DlsIK(self.plant, RigidTransform(self.p_HG))
            q_dls, _ = dls.solve(RigidTransform(_R(np.asarray(R_WG)), p), DEFAULT_SEED)
            fallback = full_seed.copy()
            fallback[self._arm_index] = q_dls
            result = Solve(ik.prog(), fallback)
        if not result.is_success():
            raise ArmIKError(f"IK failed for p_WG={np.round(p, 3).tolist()} ({result.get_solver_id().name()})")
        return result.GetSolution(q)[self._arm_index]

    def pose_of(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_WG, p_WG) for arm joints q_arm [rad]."""
        positions = self.plant.GetPositions(self._context).copy()
        positions[self._arm_index] = q_arm
        self.plant.SetPositions(self._context, positions)
        X_WH = self.plant.CalcRelativeTransform(self._context, self.plant.world_frame(), self.frame_H)
        return X_WH.rotation().matrix(), X_WH @ self.p_HG


@dataclass
class TrajectoryConfig:
    """The published arm trajectory. Heights of G above the object centre [m], durations [s]."""

    # The published start is 0.8 m above the object; with the palm down this arm reaches
    # about 0.65 m above a table-top object (sim/README.md), so the default is 0.6 m.
    start_height: float = 0.6
    pre_grasp_height: float = 0.06
    lift_height: float = 0.2
    wait_s: float = 2.0  # at the start
    descend_s: float = 5.0  # start -> pre-grasp
    approach_s: float = 1.5  # pre-grasp -> grasp
    hold_s: float = 4.5  # at the grasp, while the operator closes the hand
    rise_s: float = 4.0  # grasp -> grasp + lift_height
    knot_spacing: float = 0.02  # IK knots along the path [m]
    object_xyz: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.04])  # object centre in W [m]

    @property
    def duration(self) -> float:
        return self.wait_s + self.descend_s + self.approach_s + self.hold_s + self.rise_s

    @property
    def rise_start(self) -> float:
        return self.wait_s + self.descend_s + self.approach_s + self.hold_s

    def phase(self, t: float) -> str:
        """The trajectory's phase at time t [s]: wait, descend, approach, hold, rise or done."""
        ends = np.cumsum([self.wait_s, self.descend_s, self.approach_s, self.hold_s, self.rise_s])
        names = ("wait", "descend", "approach", "hold", "rise")
        i = int(np.searchsorted(ends, t, side="right"))
        return names[i] if i < len(names) else "done"


def _smoothstep(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


class ScriptedTrajectory:
    """q_arm(t) [rad] of the published trajectory, solved once with ArmIK (palm down)."""

    def __init__(self, ik: ArmIK, config: TrajectoryConfig, seed: np.ndarray = DEFAULT_SEED):
        self.config = config
        c = config
        obj = np.asarray(c.object_xyz, dtype=float)
        heights = [c.start_height, c.start_height, c.pre_grasp_height, 0.0, 0.0, c.lift_height]
        times = np.cumsum([0.0, c.wait_s, c.descend_s, c.approach_s, c.hold_s, c.rise_s])
        self._segment_times, self._segment_heights = times, np.array(heights)
        # Solve at the grasp first, then walk up and down from it, seeding each knot with its neighbour.
        span = max(c.start_height, c.lift_height)
        knot_heights = np.unique(np.round(np.concatenate([np.arange(0.0, span + 1e-9, c.knot_spacing), heights]), 6))
        solutions = {}
        q = ik.solve(R_WH_PALM_DOWN, obj, seed)
        for h in knot_heights:
            q = ik.solve(R_WH_PALM_DOWN, obj + [0.0, 0.0, h], q)
            solutions[h] = q
        self._knots = np.array(sorted(solutions))
        self._q = np.array([solutions[h] for h in self._knots])

    def height(self, t: float) -> float:
        """Height of G above the object centre at time t [m]."""
        times, heights = self._segment_times, self._segment_heights
        i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
        s = _smoothstep((t - times[i]) / max(times[i + 1] - times[i], 1e-9))
        return float(heights[i] + (heights[i + 1] - heights[i]) * s)

    def __call__(self, t: float) -> np.ndarray:
        h = self.height(t)
        return np.array([np.interp(h, self._knots, self._q[:, j]) for j in range(self._q.shape[1])])
