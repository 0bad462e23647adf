"""Arm poses -> iiwa joint targets with Drake's InverseKinematics, and the published arm trajectory.

Frames: W world (z up, iiwa base at the origin), H the Allegro `hand_root`,
G the grasp frame, fixed in H at `p_HG` (where the object's centre sits at
the grasp). "Palm down" is R_WH with x_H (palmar normal) = -z_W, y_H = +y_W,
z_H (fingers) = +x_W. Positions in metres, angles in radians, times in seconds.

The published trajectory (`ScriptedTrajectory`): G starts high above the
object, descends to a pre-grasp and to the grasp, holds while the operator
grasps, then rises. Its joint targets are solved once, at knots along the
path, and interpolated in joint space, so it is a pure function of time.

Approaches (`TrajectoryConfig.approach`):
  top   palm down (R_WH_PALM_DOWN, turned about z_W by `top_yaw`: top_rotation); G descends
        straight onto the object.
  side  palm vertical beside the object, as one grasps a bottle (R_WH_SIDE):
        the hand sits on the object's +y_W side, palmar normal x_H = -y_W
        towards the object, thumb up (y_H = +z_W: the Allegro thumb sits on
        the +y_H edge of the palm and sticks out 0.17 m along +y_H when open,
        so thumb down would drive it into the table), fingers z_H = -x_W
        (towards the robot). Of the sides the arm could come from, this one
        reaches every preset within +-1 cm with the widest joint-limit
        margin along the path (0.40-0.44 rad; from -y_W 0.09-0.14 rad;
        from the robot's side, -x_W, the IK fails at the grasp or within
        2 cm above the pre-grasp).
        Path: the start is start_height above the pre-grasp, G descends
        beside the object to the pre-grasp (pre_grasp_height back along the
        palmar normal, at the grasp height), approaches horizontally, holds,
        and rises straight up by lift_height, as the top approach does.
        Where the object sits in H is `side_center_in_hand` (from the
        object's visible bounding box).
  auto  `choose_approach`: side for tall objects, top for the others.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from synteleop.robot import HAND_FRAME, IIWA_JOINT_NAMES

R_WH_PALM_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
DEFAULT_SEED = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0])
APPROACHES = ("top", "side", "auto")
# Side grasp: columns x_H = -y_W (palmar normal, towards the object), y_H = +z_W (thumb up), z_H = -x_W.
R_WH_SIDE = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# The open Allegro hand's collision geometry in H [m] (sim/scene.py's model): the palm's front
# face, the outer edge of the ring finger (the lowest point of the hand in the side grasp) and the
# distal edge of the palm, where the fingers' bases sit (closed, they curl over z_H 0.095-0.145).
PALM_FACE_X = 0.0111
HAND_LOW_Y = -0.0714
FINGER_BASE_Z = 0.095
SIDE_GAP = 0.003  # palm face to the object's bounding box at the side grasp [m]
TABLE_MARGIN = 0.01  # lowest hand point above the object's support plane at the side grasp [m]
TALL_RATIO = 1.2  # auto: side when height > TALL_RATIO * the narrowest horizontal extent


class ArmIKError(RuntimeError):
    """No arm configuration reaches the pose within tolerance."""


class ArmIK:
    """Drake InverseKinematics for the pose of G on a robot-only plant (iiwa + Allegro)."""

    def __init__(self, plant, p_HG=(0.0, 0.0, 0.0), *, position_tolerance: float = 1e-3, angle_tolerance: float = 1e-2):
        self.plant = plant
        self.p_HG = np.asarray(p_HG, dtype=float)
        self.position_tolerance = position_tolerance
        self.angle_tolerance = angle_tolerance
        self.frame_H = plant.GetFrameByName(HAND_FRAME)
        self._joints = [plant.GetJointByName(n) for n in IIWA_JOINT_NAMES]
        self._arm_index = np.array([j.position_start() for j in self._joints])
        self.lower = np.array([j.position_lower_limits()[0] for j in self._joints])
        self.upper = np.array([j.position_upper_limits()[0] for j in self._joints])
        self._velocity_index = np.array([j.velocity_start() for j in self._joints])
        self._context = plant.CreateDefaultContext()
        self._dls_context = plant.CreateDefaultContext()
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
            # SNOPT can stall from a poor seed (the lying mustard's grasp from DEFAULT_SEED): seed it
            # with a damped-least-squares solution started from the arm's standard posture.
            fallback = full_seed.copy()
            fallback[self._arm_index] = self._damped_least_squares(np.asarray(R_WG), p, DEFAULT_SEED)
            result = Solve(ik.prog(), fallback)
        if not result.is_success():
            raise ArmIKError(f"IK failed for p_WG={np.round(p, 3).tolist()} ({result.get_solver_id().name()})")
        return result.GetSolution(q)[self._arm_index]

    def _damped_least_squares(self, R_WG, p_WG, seed, iterations: int = 300, tol: float = 1e-6) -> np.ndarray:
        """Arm joints [rad] from damped-least-squares steps on G's pose error, inside the joint limits."""
        from pydrake.math import RigidTransform, RotationMatrix
        from pydrake.multibody.tree import JacobianWrtVariable

        plant, context, world = self.plant, self._dls_context, self.plant.world_frame()
        X_target, X_HG = RigidTransform(RotationMatrix(R_WG), p_WG), RigidTransform(self.p_HG)
        q = np.clip(np.asarray(seed, float).copy(), self.lower, self.upper)
        for _ in range(iterations):
            for joint, value in zip(self._joints, q, strict=True):
                joint.set_angle(context, float(value))
            X = plant.CalcRelativeTransform(context, world, self.frame_H) @ X_HG
            dR = (X_target.rotation() @ X.rotation().inverse()).ToAngleAxis()
            err = np.concatenate([dR.axis() * dR.angle(), X_target.translation() - X.translation()])
            if float(np.linalg.norm(err)) < tol:
                break
            J = plant.CalcJacobianSpatialVelocity(
                context, JacobianWrtVariable.kQDot, self.frame_H, self.p_HG, world, world
            )[:, self._velocity_index]
            step = J.T @ np.linalg.solve(J @ J.T + 1e-3 * np.eye(6), err)
            q = np.clip(q + np.clip(step, -0.2, 0.2), self.lower, self.upper)
        return q

    def pose_of(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_WG, p_WG) for arm joints q_arm [rad]."""
        positions = self.plant.GetPositions(self._context).copy()
        positions[self._arm_index] = q_arm
        self.plant.SetPositions(self._context, positions)
        X_WH = self.plant.CalcRelativeTransform(self._context, self.plant.world_frame(), self.frame_H)
        return X_WH.rotation().matrix(), X_WH @ self.p_HG


def top_rotation(yaw: float) -> np.ndarray:
    """R_WH of the top grasp: the palm-down hand turned by yaw [rad] about z_W (0: fingers along +x_W)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_WH_PALM_DOWN


def side_center_in_hand(size) -> np.ndarray:
    """Where the centre of the object's bounding box sits in H at a side grasp [m].

    size: the visible bounding box's extents along x_W, y_W, z_W [m], the object resting
    on its support plane. One rule for every object:
      x_H: the box's near face SIDE_GAP in front of the palm face;
      y_H (up): the box centre level with the middle finger (y_H = 0), lowered for low
           objects so that the ring finger's outer edge stays TABLE_MARGIN above the box's
           bottom face, i.e. above the table;
      z_H (along the fingers): the box centre on the fingers' bases, so the closing fingers
           wrap its far half (as the top presets' centres, z_H 0.082-0.105, sit).
    """
    extent_H = np.abs(R_WH_SIDE.T) @ np.asarray(size, dtype=float)
    x = PALM_FACE_X + SIDE_GAP + 0.5 * extent_H[0]
    y = min(0.0, 0.5 * extent_H[1] + HAND_LOW_Y - TABLE_MARGIN)
    return np.array([x, y, FINGER_BASE_Z])


def choose_approach(size) -> str:
    """The approach for an object: side if tall (height > TALL_RATIO x its narrowest horizontal extent), else top.

    size: the visible bounding box's extents along x_W, y_W, z_W [m]. A standing bottle is
    tall; a sphere or a cube (height = width) and a bottle lying down flat are not.
    """
    sx, sy, sz = (float(v) for v in size)
    return "side" if sz > TALL_RATIO * min(sx, sy) else "top"


@dataclass
class TrajectoryConfig:
    """The published arm trajectory. Heights of G above the object centre [m], durations [s]."""

    # "top" (palm down), "side" (palm beside the object) or "auto" (choose_approach); see the module doc.
    approach: str = "top"
    # The published start is 0.8 m above the object; with the palm down this arm reaches
    # about 0.65 m above a table-top object (sim/README.md), so the default is 0.6 m.
    # Side approach: the start is this high above the pre-grasp.
    start_height: float = 0.6
    # Top: pre-grasp height above the grasp [m]; side: distance back along the palmar normal [m].
    pre_grasp_height: float = 0.06
    lift_height: float = 0.2
    wait_s: float = 2.0  # at the start
    descend_s: float = 5.0  # start -> pre-grasp
    approach_s: float = 1.5  # pre-grasp -> grasp
    hold_s: float = 4.5  # at the grasp, while the operator closes the hand
    rise_s: float = 4.0  # grasp -> grasp + lift_height
    knot_spacing: float = 0.02  # IK knots along the path [m]
    object_xyz: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.04])  # object centre in W [m]
    # Top approach: the palm-down hand turned about z_W by this much [rad] (top_rotation).
    top_yaw: float = 0.0
    # The object's visible bounding box (side and auto only): extents along x_W, y_W, z_W [m] and
    # its centre minus object_xyz in W [m] (with_object_box of sim.scene.visible_box).
    object_size: list[float] = field(default_factory=list)
    object_box_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self) -> None:
        """Raise ValueError for an unknown approach or a malformed bounding box (an empty size is allowed)."""
        if self.approach not in APPROACHES:
            raise ValueError(f"approach must be one of {list(APPROACHES)}, got {self.approach!r}")
        if not np.isfinite(self.top_yaw):
            raise ValueError(f"top_yaw must be a finite angle [rad], got {self.top_yaw}")
        if len(self.object_box_offset) != 3 or not np.isfinite(self.object_box_offset).all():
            raise ValueError(f"object_box_offset must be 3 finite values [m], got {self.object_box_offset}")
        size = np.asarray(self.object_size, dtype=float)
        if size.size and (size.shape != (3,) or not (np.isfinite(size) & (size > 0)).all()):
            raise ValueError(f"object_size must be empty or 3 positive extents [m], got {self.object_size}")

    def with_object_box(self, lo, hi) -> "TrajectoryConfig":
        """This config with the object's bounding box [lo, hi] [m] (W axes, relative to object_xyz)."""
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        return replace(self, object_size=(hi - lo).tolist(), object_box_offset=(0.5 * (lo + hi)).tolist())

    def chosen_approach(self) -> str:
        """The approach to fly, "top" or "side" ("auto" resolved by choose_approach); raises ValueError."""
        self.validate()
        if self.approach != "top" and not self.object_size:
            raise ValueError(f"approach {self.approach!r} needs object_size, the object's bounding box [m]")
        return choose_approach(self.object_size) if self.approach == "auto" else self.approach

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


def protocol_trajectory() -> TrajectoryConfig:
    """The published protocol's arm path as the experiment and sim-check fly it (object_xyz still to set):
    G starts 0.6 m above the object (the highest the arm reaches palm down), descends 3 s, approaches
    1 s, holds 3 s while the hand closes and rises 0.2 m in 2.5 s."""
    return TrajectoryConfig(wait_s=0.3, descend_s=3.0, approach_s=1.0, hold_s=3.0, rise_s=2.5)


def _smoothstep(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


class ScriptedTrajectory:
    """q_arm(t) [rad] of the published trajectory (top or side approach), solved once with ArmIK."""

    def __init__(self, ik: ArmIK, config: TrajectoryConfig, seed: np.ndarray = DEFAULT_SEED):
        self.config = config
        self.approach = config.chosen_approach()
        c = config
        times = np.cumsum([0.0, c.wait_s, c.descend_s, c.approach_s, c.hold_s, c.rise_s])
        self._segment_times = times
        if self.approach == "top":
            self._solve_top(ik, seed)
        else:
            self._solve_side(ik, seed)

    def _solve_top(self, ik: ArmIK, seed: np.ndarray) -> None:
        """Palm down; the path coordinate is the height of G above the object centre [m]."""
        c = self.config
        obj = np.asarray(c.object_xyz, dtype=float)
        heights = [c.start_height, c.start_height, c.pre_grasp_height, 0.0, 0.0, c.lift_height]
        self._segment_values = np.array(heights)
        # Solve at the grasp first, then walk up and down from it, seeding each knot with its neighbour.
        span = max(c.start_height, c.lift_height)
        knot_heights = np.unique(np.round(np.concatenate([np.arange(0.0, span + 1e-9, c.knot_spacing), heights]), 6))
        solutions = {}
        R_WH = top_rotation(c.top_yaw)
        q = ik.solve(R_WH, obj, seed)
        for h in knot_heights:
            q = ik.solve(R_WH, obj + [0.0, 0.0, h], q)
            solutions[h] = q
        self._knots = np.array(sorted(solutions))
        self._q = np.array([solutions[h] for h in self._knots])

    def _solve_side(self, ik: ArmIK, seed: np.ndarray) -> None:
        """Palm beside the object; the path coordinate is the arc length along start-pre-grasp-grasp-lift [m]."""
        c = self.config
        box_center = np.add(c.object_xyz, c.object_box_offset)
        # G's position at the grasp, with the box centre at side_center_in_hand whatever ik.p_HG is.
        grasp = box_center + R_WH_SIDE @ (ik.p_HG - side_center_in_hand(c.object_size))
        pre = grasp - c.pre_grasp_height * R_WH_SIDE[:, 0]
        up = np.array([0.0, 0.0, 1.0])
        self._waypoints = np.array([pre + c.start_height * up, pre, grasp, grasp + c.lift_height * up])
        s_pre, s_grasp = c.start_height, c.start_height + c.pre_grasp_height
        s_end = s_grasp + c.lift_height
        self._segment_values = np.array([0.0, 0.0, s_pre, s_grasp, s_grasp, s_end])
        spaced = np.arange(0.0, s_end + 1e-9, c.knot_spacing)
        grid = np.unique(np.round(np.concatenate([spaced, self._segment_values]), 6))
        # Solve at the grasp first, then walk back to the start and on to the lift, seeding with the neighbour.
        q_grasp = self._side_knot(ik, grasp, seed, "grasp")
        solutions = {}
        for knots in (grid[grid <= s_grasp][::-1], grid[grid > s_grasp]):
            q = q_grasp
            for s in knots:
                q = self._side_knot(ik, self._point(s), q, self._phase(s))
                solutions[s] = q
        self._knots = np.array(sorted(solutions))
        self._q = np.array([solutions[s] for s in self._knots])

    def _side_knot(self, ik: ArmIK, p_WG: np.ndarray, seed: np.ndarray, phase: str) -> np.ndarray:
        try:
            return ik.solve(R_WH_SIDE, p_WG, seed)
        except ArmIKError as exc:
            obj = np.round(self.config.object_xyz, 3).tolist()
            raise ArmIKError(f"side approach unreachable at the {phase} (object at {obj}): {exc}") from None

    def _phase(self, s: float) -> str:
        boundaries = self._segment_values[[2, 3]]
        return "descent" if s < boundaries[0] else "approach" if s <= boundaries[1] else "rise"

    def _point(self, s: float) -> np.ndarray:
        """G's position in W [m] at path coordinate s [m] (side approach)."""
        w = self._waypoints
        lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(w, axis=0), axis=1))])
        i = int(np.clip(np.searchsorted(lengths, s, side="right") - 1, 0, len(w) - 2))
        frac = (s - lengths[i]) / max(lengths[i + 1] - lengths[i], 1e-12)
        return w[i] + (w[i + 1] - w[i]) * np.clip(frac, 0.0, 1.0)

    def _coordinate(self, t: float) -> float:
        """Path coordinate at time t [m]: the height of G (top) or its arc length along the path (side)."""
        times, heights = self._segment_times, self._segment_values
        i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
        s = _smoothstep((t - times[i]) / max(times[i + 1] - times[i], 1e-9))
        return float(heights[i] + (heights[i + 1] - heights[i]) * s)

    def height(self, t: float) -> float:
        """Height of G above its grasp position at time t [m] (top: above the object centre)."""
        if self.approach == "top":
            return self._coordinate(t)
        return float(self._point(self._coordinate(t))[2] - self._waypoints[2][2])

    def target(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R_WH, p_WG) the path asks for at time t; the joint targets interpolate between knots."""
        if self.approach == "top":
            p_WG = np.asarray(self.config.object_xyz, dtype=float) + [0.0, 0.0, self._coordinate(t)]
            return top_rotation(self.config.top_yaw), p_WG
        return R_WH_SIDE, self._point(self._coordinate(t))

    def __call__(self, t: float) -> np.ndarray:
        h = self._coordinate(t)
        return np.array([np.interp(h, self._knots, self._q[:, j]) for j in range(self._q.shape[1])])
