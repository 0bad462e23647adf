"""Fingertip-vector retargeting by optimisation: MediaPipe landmarks -> 16 Allegro joint angles.

Frames. C: MediaPipe world landmarks (metres, camera-like axes). H: the hand
frame of `hand_angles.hand_frame` (origin at the wrist, +y_H to the middle MCP,
+x_H towards the index MCP, +z_H out of the palm, palmar). R: the Allegro's
`hand_root` (fingers along +z_R, palmar side +x_R, thumb on +y_R). The fixed
rotation is the cyclic permutation p_R = (p_H.z, p_H.x, p_H.y): the human
finger direction goes to the Allegro's, the palm normal to the palm normal,
the radial (thumb) side to the thumb side. The human wrist landmark is placed
at the origin of R (the Allegro's wrist). Left hands are mirrored (x_C -> -x_C)
first and retargeted to the right Allegro.

Robot points. The Allegro kinematic tree is read once from Drake's model
(`allegro_hand_description_right.sdf`, hand_root welded) by joint name: for
each chain (index joint_0-3, middle 4-7, ring 8-11, thumb 12-15) the fixed pose
of each joint frame in the previous joint's frame and the joint axis. The
fingertip of a chain is the distal end of its tip collision sphere (centre +
radius along the distal link's z: 0.0387 m / 0.0543 m from the distal joint,
dex-urdf's `link_*_tip`); the intermediate point is the distal joint's origin
(DIP, thumb IP). Collision spheres: the tip sphere, and spheres that cover
each collision box of the finger links (`AllegroChains`). Forward kinematics
is plain numpy, all four chains at once; no Drake call per frame.

Human vectors (unscaled, m, in R): wrist -> fingertip h_f (landmarks 8, 12, 16,
4 for index, middle, ring, thumb), wrist -> DIP/IP h_mid_f (7, 11, 15, 3), and
tip -> tip h_ab for the DexPilot pairs (thumb-index, thumb-middle,
thumb-ring, index-middle, middle-ring, index-ring).

Cost, minimised over q in [lower, upper] (rad); every term is in m^2:

    E(q) = w_tip   sum_f  H(||p_f(q) - s h_f||)                       fingertip vectors, s = `scaling`
         + w_mid   sum_f  H(||m_f(q) - s h_mid_f||)                   intermediate vectors
         + w_pair  sum_ab (1 - rho_ab) H(||p_a - p_b - s h_ab||)       tip-tip vectors (dexpilot)
         + w_pinch sum_tf rho_tf (||c_t - c_f|| - d_pinch)^2           pinch (thumb with each finger)
         + w_col   sum_ij max(0, r_i + r_j + margin - ||c_i - c_j||)^2  collision margin (penalty)
         + w_smooth ||q - q_prev||^2                                 temporal smoothness [m^2/rad^2]

H(e) = e^2, or Huber with threshold d = `huber_delta_m` (e^2 up to d, 2 d e - d^2
beyond; solved by reweighting).
rho = clip((pinch_off - d_human) / (pinch_off - pinch_on), 0, 1) ramps with the
human's unscaled thumb-finger tip distance d_human (fully on below pinch_on_m),
so a closing human pinch pulls the robot's tip spheres (centres c, radii r) to
touching distance d_pinch = r_t + r_f + margin + 1 mm instead of following the
scaled vector. Collision pairs are the spheres of neighbouring fingers, index
with ring, and the thumb with each finger.

Solver: Newton steps (J^T J plus the vector residuals' exact curvature of the
revolute chains, d2p/dq_i dq_j = w_i x dp/dq_j; `newton: false` gives
Gauss-Newton) inside Levenberg-Marquardt (a step is kept only if it lowers E;
the damping adapts between `damping` and 1), with projected bounds (a joint at
a bound whose gradient or step points outwards is frozen), warm-started from
the previous solution; at most `max_iterations` steps per frame
(`first_iterations` after a reset), stopping once the largest step is below
`step_tolerance_rad`, half the gradient of E below `gradient_tolerance`, or
the next step's predicted decrease of E (the quadratic model) below
`decrease_tolerance` (a step that only moves a chain along the null space of
its tip, which the smoothness term alone resolves, changes E by ~1e-7 m^2).
The chains are independent unless a row couples them (tip-tip vectors, pinch,
collision penalty); without such rows the Hessian is block diagonal and each
chain's 4 x 4 system is solved by Cholesky; a chain whose Newton block is not
positive definite (near a saddle) takes its Gauss-Newton block instead.
Coupled frames solve the 16 x 16 system. The per-frame solve (kinematics,
residuals, Jacobian columns w_k x (p - o_k), Hessian, steps, the loop, the
margin corrections below) is compiled by numba (`vector_kernel`);
`AllegroKinematics` is the numpy reference of the same kinematics, used by
`collision_clearance`, `tip_vector_error` and the tests. Every sphere pair is
checked at every evaluation; the penalty acts from 0.5 mm (the buffer) above
the margin. The margin is then a floor: if any pair is closer than
r_i + r_j + margin, minimum-norm linearised corrections push it out, and if
they fail the result is the posture furthest along the straight path from the
previous solution that stays clear. Only when the previous solution was not clear either (or there
is none, after a reset) is the corrected posture returned still inside the
margin; the next frame starts from it. Spheres cover the boxes, so clear
spheres mean no finger-finger penetration of Drake's collision geometry.

Synergy space (`synergies = k > 0`): q = clip(mean + V_k c, lower, upper), V_k
the first k synergies of an Allegro basis (`data/allegro_synergies.json`,
fitted from this retargeter's joint-space solutions on the real video by
`tools/allegro_synergies_tool.py`), and the same cost is minimised over the k
coefficients c (damped Gauss-Newton, `vector_kernel.solve_synergy`).
"""

import math
from dataclasses import dataclass
from importlib import resources

import numpy as np

from . import vector_kernel as kernel
from .hand_angles import MIN_PALM_WIDTH_RATIO, InvalidLandmarksError
from .landmarks import NUM_LANDMARKS, WRIST

METHODS = ("vector", "dexpilot")
CHAIN_NAMES = ("index", "middle", "ring", "thumb")
CHAIN_JOINTS = tuple(tuple(f"joint_{4 * c + j}" for j in range(4)) for c in range(4))
# Human landmarks matched to each chain's fingertip and intermediate point.
HUMAN_TIPS = (8, 12, 16, 4)
HUMAN_MIDS = (7, 11, 15, 3)
THUMB = 3  # chain index of the thumb
# Chain pairs whose collision spheres are kept apart: neighbours and thumb-finger.
COLLISION_CHAIN_PAIRS = ((0, 1), (1, 2), (0, 2), (3, 0), (3, 1), (3, 2))
# DexPilot tip-tip vector pairs (a, b): vector from tip b to tip a; thumb pairs first.
TIP_PAIRS = ((3, 0), (3, 1), (3, 2), (0, 1), (1, 2), (0, 2))
# Points per chain: 0 the fingertip, 1 the intermediate point (distal joint origin), 2 the tip sphere's
# centre, then collision-sphere slots: SLOTS[l] on link l (joint index in the chain), distal link first.
P_TIP, P_MID, P_SPHERE = 0, 1, 2
SLOTS = {3: 3, 2: 4, 1: 4, 0: 1}
POINT_LINK = (3, 3, 3) + sum(((link,) * n for link, n in SLOTS.items()), ())
NUM_POINTS = len(POINT_LINK)
DEFAULT_BASIS_FILE = "allegro_synergies.json"
# Levenberg-Marquardt damping [m^2/rad^2] after a reset.
_LAM_RESET = 1e-3
# Margin enforcement: correction rounds, and the tolerance [m] within which a pair counts as clear.
_MARGIN_ROUNDS, _MARGIN_TOL_M = 6, 1e-6
# Hand frame from camera axes to R: columns of R_CH reordered (z, x, y).
_PERM = (2, 0, 1)


@dataclass
class VectorRetargetConfig:
    """Settings of the vector / DexPilot retargeter (cost in m^2; see the module docstring)."""

    # "vector" (wrist -> fingertip vectors) or "dexpilot" (plus tip-tip vectors and the pinch term).
    method: str = "vector"
    # Robot vector = scaling * human vector [-] (dex-retargeting's Allegro configs use 1.6).
    scaling: float = 1.6
    # Weights [-] of the wrist -> fingertip, wrist -> intermediate and tip-tip vector terms.
    tip_weight: float = 1.0
    intermediate_weight: float = 0.0
    pair_weight: float = 0.0
    # Huber threshold [m] on each weighted vector error (0 = plain least squares), solved by reweighting.
    huber_delta_m: float = 0.0
    # Pinch [-]: active below pinch_off_m, fully on below pinch_on_m (human tip distance, unscaled) [m].
    pinch_weight: float = 0.0
    pinch_on_m: float = 0.03
    pinch_off_m: float = 0.05
    # Collision margin: least clearance between spheres of different fingers [m], penalty weight [-].
    collision_margin_m: float = 0.0005
    collision_weight: float = 100.0
    # Temporal smoothness on ||q - q_prev||^2 [m^2/rad^2]; Levenberg-Marquardt damping [m^2/rad^2].
    smooth_weight: float = 1e-4
    damping: float = 1e-5
    # Solver: iterations per frame, after a reset, the step [rad] below which it stops, the largest step [rad].
    max_iterations: int = 10
    first_iterations: int = 30
    step_tolerance_rad: float = 3e-3
    max_step_rad: float = 0.5
    # ... or once the largest component of half the gradient of E is below this [m^2/rad] (0 = off).
    gradient_tolerance: float = 1e-4
    # ... or once the next step's predicted decrease of E (quadratic model) is below this [m^2] (0 = off).
    decrease_tolerance: float = 0.0
    # Newton steps (the points' curvature weighted by the vector residuals) instead of Gauss-Newton.
    newton: bool = True
    # Synergy space: 0 = all 16 joints, k > 0 = k coefficients of the Allegro basis.
    synergies: int = 0
    # Allegro synergy basis JSON; "" = the packaged synteleop/data/allegro_synergies.json.
    basis_file: str = ""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.scaling <= 0:
            raise ValueError("scaling must be positive")
        weights = (self.tip_weight, self.intermediate_weight, self.pair_weight, self.pinch_weight)
        if min(weights) < 0 or self.collision_weight < 0 or self.smooth_weight < 0 or self.damping < 0:
            raise ValueError("weights must be >= 0")
        if not 0 <= self.pinch_on_m < self.pinch_off_m:
            raise ValueError("need 0 <= pinch_on_m < pinch_off_m")
        if self.huber_delta_m < 0:
            raise ValueError("huber_delta_m must be >= 0")
        if self.collision_margin_m < 0:
            raise ValueError("collision_margin_m must be >= 0")
        if self.max_iterations < 1 or self.first_iterations < 1:
            raise ValueError("iterations must be >= 1")
        if self.max_step_rad <= 0 or self.step_tolerance_rad < 0:
            raise ValueError("max_step_rad must be > 0 and step_tolerance_rad >= 0")
        if self.synergies < 0:
            raise ValueError("synergies must be >= 0")


def load_retarget_config(filename: str | None = None, name: str = "vector") -> VectorRetargetConfig:
    """Config from YAML, loaded strictly (synteleop.config.load_config); None is the packaged retarget_<name>.yaml."""
    from .config import load_config, packaged

    return load_config(VectorRetargetConfig, filename or packaged(f"retarget_{name}.yaml"))


# Kinematics ---------------------------------------------------------------------------------------


def _skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrices (..., 3, 3) of vectors a (..., 3)."""
    z = np.zeros(a.shape[:-1])
    return np.stack(
        [
            np.stack([z, -a[..., 2], a[..., 1]], -1),
            np.stack([a[..., 2], z, -a[..., 0]], -1),
            np.stack([-a[..., 1], a[..., 0], z], -1),
        ],
        -2,
    )


@dataclass(frozen=True)
class AllegroChains:
    """Fixed kinematics of the four chains (chain c, joint k), from the Drake model, in R [m, rad].

    Joint k of chain c rotates its mobilizer frame M_ck about `axis[c, k]` (in
    F_ck = M_ck at q = 0); F_ck has rotation `A[c, k]` and origin `t[c, k]` in
    M_c(k-1) (in R for k = 0). `points[c, i]` are the chain's points in the
    frame M of link `point_link[i]`; `radii[c, i]` the collision radii (0 for
    the tip and intermediate points and unused slots). Each collision box of a
    link (half sizes hx, hy along its x, y, length 2 hz along its z) is covered
    by n = ceil(2 hz / h) spheres, h = sqrt(hx^2 + hy^2), evenly spaced on its
    axis, of radius sqrt(h^2 + (hz / n)^2): every point of the box is inside a
    sphere, so clear spheres mean clear boxes. The thumb's base box (link_12)
    is not modelled.
    """

    A: np.ndarray  # (4, 4, 3, 3)
    t: np.ndarray  # (4, 4, 3)
    axis: np.ndarray  # (4, 4, 3)
    points: np.ndarray  # (4, NUM_POINTS, 3)
    point_link: tuple[int, ...]  # (NUM_POINTS,) joint index of the link carrying each point
    radii: np.ndarray  # (4, NUM_POINTS); 0 = not a collision sphere
    lower: np.ndarray  # (16,) model limits
    upper: np.ndarray


def read_allegro_chains(models_dir: str | None = None) -> AllegroChains:
    """Read the chains' joint frames, axes, tip and collision geometry from Drake's Allegro model by name."""
    plant, inspector, root = _allegro_plant(models_dir)
    A = np.zeros((4, 4, 3, 3))
    t = np.zeros((4, 4, 3))
    axis = np.zeros((4, 4, 3))
    points = np.zeros((4, NUM_POINTS, 3))
    radii = np.zeros((4, NUM_POINTS))
    lower, upper = np.zeros(16), np.zeros(16)
    for c, names in enumerate(CHAIN_JOINTS):
        X_MC = _chain_frames(plant, root, c, names, A, t, axis, lower, upper)
        _chain_points(plant, inspector, c, names, X_MC, points, radii)
    return AllegroChains(A, t, axis, points, POINT_LINK, radii, lower, upper)


def _allegro_plant(models_dir):
    """The Allegro model alone, hand_root welded to the world: (plant, its geometry inspector, hand_root)."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from .drake_models import ALLEGRO_RIGHT_SDF, make_parser
    from .robot import HAND_FRAME

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    make_parser(plant, models_dir).AddModels(url=ALLEGRO_RIGHT_SDF)
    root = plant.GetBodyByName(HAND_FRAME)
    plant.WeldFrames(plant.world_frame(), root.body_frame())
    plant.Finalize()
    return plant, scene_graph.model_inspector(), root


def _pose_matrix(X) -> np.ndarray:
    return np.asarray(X.GetAsMatrix4())


def _chain_frames(plant, root, c, names, A, t, axis, lower, upper) -> dict:
    """Chain c's joint frames (A, t: each joint's frame in the previous mobilizer frame), axes and limits
    written in place; returns X_MC[k], the pose of link k's body in its mobilizer frame."""
    parent = root
    X_MC_prev = np.eye(4)  # pose of the previous child body C in its mobilizer frame M
    X_MC = {}
    for k, name in enumerate(names):
        joint = plant.GetJointByName(name)
        if joint.parent_body().index() != parent.index():
            raise ValueError(f"{name}: expected parent {parent.name()}, model has {joint.parent_body().name()}")
        X_PF = _pose_matrix(joint.frame_on_parent().GetFixedPoseInBodyFrame())
        X_CM = _pose_matrix(joint.frame_on_child().GetFixedPoseInBodyFrame())
        X_MprevF = X_MC_prev @ X_PF
        A[c, k] = X_MprevF[:3, :3]
        t[c, k] = X_MprevF[:3, 3]
        axis[c, k] = np.asarray(joint.revolute_axis())
        lower[4 * c + k] = joint.position_lower_limits()[0]
        upper[4 * c + k] = joint.position_upper_limits()[0]
        X_MC_prev = np.linalg.inv(X_CM)
        X_MC[k] = X_MC_prev
        parent = joint.child_body()
    return X_MC


def _collision(plant, inspector, body, kind):
    """(shape, X_BS) of the body's one collision geometry of `kind`, or (None, None)."""
    found = []
    for gid in plant.GetCollisionGeometriesForBody(body):
        shape = inspector.GetShape(gid)
        if isinstance(shape, kind):
            found.append((shape, _pose_matrix(inspector.GetPoseInFrame(gid))))
    if len(found) > 1:
        raise ValueError(f"{body.name()}: more than one {kind.__name__} collision geometry")
    return found[0] if found else (None, None)


def _chain_points(plant, inspector, c, names, X_MC, points, radii) -> None:
    """Chain c's tip point, tip sphere and the spheres covering its links' boxes, in their mobilizer
    frames, written in place."""
    from pydrake.geometry import Box, Sphere

    def in_m(k, p):
        return (X_MC[k] @ np.append(p, 1.0))[:3]

    bodies = [plant.GetJointByName(name).child_body() for name in names]
    sphere, X_CS = _collision(plant, inspector, bodies[3], Sphere)
    if sphere is None:
        raise ValueError(f"{bodies[3].name()}: no fingertip collision sphere")
    r_tip = sphere.radius()
    centre = X_CS[:3, 3]
    points[c, P_TIP] = in_m(3, centre + r_tip * X_CS[:3, 2])
    points[c, P_MID] = 0.0
    points[c, P_SPHERE] = in_m(3, centre)
    radii[c, P_SPHERE] = r_tip
    slot = 3
    for link, n_slots in SLOTS.items():
        box, X_CB = _collision(plant, inspector, bodies[link], Box)
        if box is not None and not (c == THUMB and link == 0):
            hx, hy, hz = 0.5 * box.width(), 0.5 * box.depth(), 0.5 * box.height()
            h = math.hypot(hx, hy)
            n = math.ceil(2 * hz / h)
            if n > n_slots:
                raise ValueError(f"{bodies[link].name()}: box needs {n} spheres, {n_slots} slots")
            for i in range(n):
                z = -hz + (2 * i + 1) * hz / n
                points[c, slot + i] = in_m(link, X_CB[:3, 3] + z * X_CB[:3, 2])
                radii[c, slot + i] = math.hypot(h, hz / n)
        slot += n_slots


_SIN_COS_PHASE = np.array([0.0, 0.5 * np.pi])


class AllegroKinematics:
    """Vectorised forward kinematics and point Jacobians of the four chains (numpy, no Drake per call).

    Homogeneous transforms of the mobilizer frames, T_k = T_(k-1) G_k(q_k), are
    composed for all four chains at once. G_k(q) = G0 + sin(q) G1 + (1 - cos q) G2
    (Rodrigues about the fixed axis) is one matmul; each G_k carries two extra
    columns, the joint axis (so the product also gives the axis in R) and, for
    the distal joint, the middle-link point. The products are left-multiplied
    by a row-duplicating matrix (rows x, y, z, x, y, 1), so the rotated
    components of every point and axis that the cross products of the Jacobian
    need are plain slices.
    """

    def __init__(self, chains: AllegroChains):
        self.chains = chains
        K = _skew(chains.axis)
        links = np.array(chains.point_link)
        n = links.size
        # Points grouped by link: link 3 first (multiplied by T_3), then links 2, 1, 0 (extra columns of G_(l+1)).
        groups = [np.flatnonzero(links == link) for link in (3, 2, 1, 0)]
        starts = [g[0] if g.size else n for g in groups]
        if any(not np.array_equal(g, np.arange(g.size) + st) for g, st in zip(groups, starts, strict=True)):
            raise ValueError("points must be grouped by link, distal link first")
        m = max(g.size for g in groups[1:])
        # Basis (joint k, chain c, term, 4 x (5 + m)): G = B0 + sin q B1 + (1 - cos q) B2.
        width = 5 + m
        B = np.zeros((4, 4, 3, 4, width))
        A = chains.A.transpose(1, 0, 2, 3)  # (joint, chain, 3, 3)
        B[:, :, 0, :3, :3] = A
        B[:, :, 1, :3, :3] = A @ K.transpose(1, 0, 2, 3)
        B[:, :, 2, :3, :3] = A @ (K @ K).transpose(1, 0, 2, 3)
        B[:, :, 0, :3, 3] = chains.t.transpose(1, 0, 2)
        B[:, :, 0, 3, 3] = 1.0
        B[:, :, 0, :3, 4] = (A @ chains.axis.transpose(1, 0, 2)[..., None])[..., 0]
        for link, group in zip((2, 1, 0), groups[1:], strict=True):
            B[link + 1, :, 0, :3, 5 : 5 + group.size] = chains.points[:, group].transpose(0, 2, 1)
            B[link + 1, :, 0, 3, 5 : 5 + group.size] = 1.0
        # G = (B0 + B2) + [sin q, cos q] . [B1, -B2]
        B = B.reshape(4, 4, 3, 4 * width)
        self._Bconst = (B[:, :, 0] + B[:, :, 2]).reshape(4, 4, 4, width)
        self._Bsc = np.ascontiguousarray(np.stack([B[:, :, 1], -B[:, :, 2]], axis=2))
        self._width = width
        ext = np.zeros((6, 4))
        ext[[0, 1, 2, 3, 4, 5], [0, 1, 2, 0, 1, 3]] = 1.0
        self._ext = ext
        g3 = groups[0]
        L3 = np.ones((4, 4, g3.size))
        L3[:, :3, :] = chains.points[:, g3].transpose(0, 2, 1)
        self._L3 = L3
        self._group_sizes = tuple(g.size for g in groups[1:])
        self._mask = (np.arange(4)[None, :] <= links[:, None]).astype(float)  # (point, joint)
        self._ar = np.arange(4)
        self.num_points = n

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frames Y and points P at q (16,) [rad], joint_0..joint_15, in R [m].

        Y (joint k, chain, rows x y z x y 1, 5 + m): columns [T_k | axis of joint k | points of link k - 1];
        P (chain, rows x y z x y 1, point): the chain points.
        """
        sc = np.sin(q.reshape(4, 4).T[..., None, None] + _SIN_COS_PHASE)  # (joint, chain, 1, [sin q, cos q])
        G = (sc @ self._Bsc).reshape(4, 4, 4, self._width)
        G += self._Bconst
        Y = np.empty((4, 4, 6, self._width))
        np.matmul(self._ext, G[0], out=Y[0])
        np.matmul(Y[0, :, :, :4], G[1], out=Y[1])
        np.matmul(Y[1, :, :, :4], G[2], out=Y[2])
        np.matmul(Y[2, :, :, :4], G[3], out=Y[3])
        # Link 3's points, then Y_(l+1)'s extra columns: T_l applied to link l's points.
        n2, n1, n0 = self._group_sizes
        P = np.concatenate(
            [Y[3, :, :, :4] @ self._L3, Y[3, :, :, 5 : 5 + n2], Y[2, :, :, 5 : 5 + n1], Y[1, :, :, 5 : 5 + n0]], axis=2
        )
        return Y, P

    def jacobians(self, Y: np.ndarray, P: np.ndarray, k: int | None = None) -> np.ndarray:
        """dP/dq (chain, xyz, point, joint of the chain) [m/rad] of the first k points (all: None) at the posture
        of `forward`'s Y, P."""
        O = Y[:, :, :5, 3].transpose(1, 2, 0)[:, :, None, :]  # joint origins (chain, rows, 1, joint)
        W = Y[:, :, :5, 4].transpose(1, 2, 0)[:, :, None, :]  # joint axes
        D = P[:, :5, :k, None] - O
        J = W[:, 1:4] * D[:, 2:5]  # w x (p - o)
        J -= W[:, 2:5] * D[:, 1:4]
        J *= self._mask[:k]  # a point does not move with the joints beyond its link
        return J

    def points(self, q: np.ndarray) -> np.ndarray:
        """Chain points (4, n, 3) in R [m] for joint angles q (16,) [rad], joint_0..joint_15."""
        return self.forward(q)[1][:, :3, :].transpose(0, 2, 1).copy()

    def points_and_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (4 n, 3) [m] (row = chain * n + point) and their dense Jacobians (4 n, 3 * 16) [m/rad]."""
        Y, P = self.forward(q)
        n = self.num_points
        E = np.zeros((4, 3, n, 4, 4))
        E[self._ar, :, :, self._ar, :] = self.jacobians(Y, P)
        flat_j = E.reshape(4, 3, n, 16).transpose(0, 2, 1, 3).reshape(4 * n, 48)
        return P[:, :3, :].transpose(0, 2, 1).reshape(4 * n, 3), flat_j


# Human side ---------------------------------------------------------------------------------------


def human_points(world_landmarks: np.ndarray, handedness: str = "right") -> np.ndarray:
    """Landmarks (21, 3) [m, camera axes] -> the same points (21, 3) in the Allegro frame R, wrist at 0, unscaled.

    Raises InvalidLandmarksError on a wrong shape, NaN/inf or a degenerate palm.
    """
    try:
        points = np.asarray(world_landmarks, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidLandmarksError(f"landmarks are not numeric: {exc}") from None
    if points.shape != (NUM_LANDMARKS, 3):
        raise InvalidLandmarksError(f"landmarks must have shape (21, 3), got {points.shape}")
    # A finite sum means finite entries; a non-finite one may still be an overflow of finite entries.
    if not math.isfinite(points.sum()) and not np.isfinite(points).all():
        raise InvalidLandmarksError("landmarks contain NaN or inf")
    side = handedness if handedness == "right" else (str(handedness).strip().lower() or "right")
    if side not in ("right", "left"):
        raise ValueError(f"handedness must be 'right', 'left' or '', got {handedness!r}")
    rel = points - points[WRIST]
    if side == "left":
        rel[:, 0] *= -1.0
    (m0, m1, m2), (y0, y1, y2) = rel[5].tolist(), rel[9].tolist()
    length = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    x0, x1, x2 = m0 - y0, m1 - y1, m2 - y2
    if length > 0:
        y0, y1, y2 = y0 / length, y1 / length, y2 / length
        along = x0 * y0 + x1 * y1 + x2 * y2
        x0, x1, x2 = x0 - along * y0, x1 - along * y1, x2 - along * y2
    width = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if not length > 0 or not width > MIN_PALM_WIDTH_RATIO * length:
        raise InvalidLandmarksError("degenerate hand: wrist, index MCP and middle MCP are (nearly) collinear")
    x0, x1, x2 = x0 / width, x1 / width, x2 / width
    # Columns: R's axes in C, i.e. z_H = x_H cross y_H, x_H, y_H.
    R_CR = np.array([[x1 * y2 - x2 * y1, x0, y0], [x2 * y0 - x0 * y2, x1, y1], [x0 * y1 - x1 * y0, x2, y2]])
    return rel @ R_CR


def usable_human_points(frames_world: np.ndarray, handedness: str = "right") -> tuple[np.ndarray, np.ndarray]:
    """Frames (n, 21, 3) [m, camera axes] -> (human points (m, 21, 3) in R of the usable frames, mask (n,)).

    A frame is usable when `human_points` accepts it; the others (wrong shape, NaN/inf, degenerate palm)
    are skipped, and `n - mask.sum()` is the count a caller reports.
    """
    hps, keep = [], []
    for frame in frames_world:
        try:
            hps.append(human_points(frame, handedness))
            keep.append(True)
        except InvalidLandmarksError:
            keep.append(False)
    return np.array(hps).reshape(-1, NUM_LANDMARKS, 3), np.array(keep, dtype=bool)


def robot_frame_rotation() -> np.ndarray:
    """R_RH (3, 3): p_R = R_RH p_H, the fixed rotation from the hand frame H to the Allegro frame R."""
    return np.eye(3)[list(_PERM)]


# The retargeter -----------------------------------------------------------------------------------


def load_allegro_basis(path: str | None = None):
    """The Allegro synergy basis (None or "": the packaged one)."""
    import json

    from .synergies import SynergyBasis

    if path:
        return SynergyBasis.load(path)
    return SynergyBasis.from_dict(
        json.loads(resources.files("synteleop.data").joinpath(DEFAULT_BASIS_FILE).read_text())
    )


class VectorRetargeter:
    """Stateful (previous solution) retargeter: world landmarks -> Allegro targets (16,) [rad], joint_0..15."""

    def __init__(
        self,
        config: VectorRetargetConfig,
        limits_lower: np.ndarray,
        limits_upper: np.ndarray,
        models_dir: str | None = None,
        *,
        chains: AllegroChains | None = None,
    ):
        config.validate()
        self.config = config
        self.lower = np.asarray(limits_lower, dtype=float).copy()
        self.upper = np.asarray(limits_upper, dtype=float).copy()
        if self.lower.shape != (16,) or self.upper.shape != (16,) or np.any(self.lower > self.upper):
            raise ValueError("limits must be two (16,) arrays with lower <= upper")
        self.chains = chains if chains is not None else read_allegro_chains(models_dir)
        self.kin = AllegroKinematics(self.chains)
        n = self.kin.num_points
        cfg = config
        # Chain vectors: wrist -> tip, and wrist -> intermediate point if weighted.
        kv = 2 if cfg.intermediate_weight > 0 else 1
        swv = np.sqrt([cfg.tip_weight, cfg.intermediate_weight][:kv])
        self._human_tip_idx = np.array(HUMAN_TIPS)
        # Collision pairs of spheres (chain a, point a, chain b, point b) and their least centre distance.
        r = self.chains.radii
        margin = cfg.collision_margin_m
        spheres = [np.flatnonzero(r[c] > 0) for c in range(4)]
        pairs = [(a, i, b, j) for a, b in COLLISION_CHAIN_PAIRS for i in spheres[a] for j in spheres[b]]
        col = np.array(pairs, dtype=np.int64)
        ca, pa, cb, pb = col.T
        self._cia, self._cib = ca * n + pa, cb * n + pb
        self._col_min = r[ca, pa] + r[cb, pb] + margin
        self._use_collision = cfg.collision_weight > 0 or margin > 0
        ch = self.chains
        # The kernel's model tuple (C-contiguous float64 / int64: the types `vector_kernel.warm_up` compiles).
        f64 = [np.ascontiguousarray(a, dtype=float) for a in (ch.A, ch.t, ch.axis, ch.points)]
        self._model = (
            *f64, np.array(ch.point_link, dtype=np.int64), col, self._col_min, self.lower, self.upper, swv,
        )  # fmt: skip
        params = {
            "huber_delta_m": cfg.huber_delta_m,
            "collision_weight": cfg.collision_weight,
            "check_collisions": float(self._use_collision),
            "newton": float(cfg.newton),
            "smooth_weight": cfg.smooth_weight,
            "damping": cfg.damping,
            "step_tolerance_rad": cfg.step_tolerance_rad,
            "decrease_tolerance": cfg.decrease_tolerance,
            "gradient_tolerance": cfg.gradient_tolerance,
            "max_step_rad": cfg.max_step_rad,
        }
        self._params = np.array([params[name] for name in kernel.PARAMS])
        # Per-frame targets: landmarks and scales of the chain vectors, DexPilot tip pairs, pinch.
        use_pairs = cfg.method == "dexpilot" and cfg.pair_weight > 0
        sw_pair = math.sqrt(cfg.pair_weight)
        self._target_args = (
            np.array([[HUMAN_TIPS[c], HUMAN_MIDS[c]][:kv] for c in range(4)], dtype=np.int64),
            cfg.scaling * swv,
            self._human_tip_idx.astype(np.int64),
            np.array(TIP_PAIRS if use_pairs else np.zeros((0, 2)), dtype=np.int64).reshape(-1, 2),
            cfg.scaling * sw_pair,
            sw_pair,
            cfg.pinch_weight,
            cfg.pinch_off_m,
            1.0 / (cfg.pinch_off_m - cfg.pinch_on_m),
            np.array([r[THUMB, P_SPHERE] + r[f, P_SPHERE] + margin + 1e-3 for f in range(3)]),
        )
        self._no_prev = np.zeros(16)
        # Synergy space.
        self.basis = None
        if cfg.synergies > 0:
            basis = load_allegro_basis(cfg.basis_file)
            if basis.num_joints != 16 or basis.V.shape[1] < cfg.synergies:
                raise ValueError(f"basis {basis.basis_id} has {basis.V.shape} V; need 16 joints and >= k columns")
            self.basis = basis
            self._mean = np.ascontiguousarray(basis.mean, dtype=float)
            self._V = np.ascontiguousarray(basis.V[:, : cfg.synergies], dtype=float)
        self.reset()

    # State ----------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous solution: the next call starts from the middle of the limits."""
        self.q_prev: np.ndarray | None = None
        self.coefficients: np.ndarray | None = None
        self.iterations = 0
        self._prev_clear = False
        self._lam = _LAM_RESET

    def initial_posture(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    # Targets --------------------------------------------------------------------------------------
    def targets(self, hp: np.ndarray) -> tuple:
        """The kernel's frame tuple (`vector_kernel`) from human points hp (21, 3) in R [m] (unscaled, wrist
        at 0)."""
        return kernel.frame_targets(np.ascontiguousarray(hp, dtype=float), *self._target_args)

    # The solve ------------------------------------------------------------------------------------
    def __call__(self, world_landmarks: np.ndarray, handedness: str = "right") -> np.ndarray:
        """Allegro targets (16,) [rad], joint_0..joint_15, within the limits. Raises InvalidLandmarksError."""
        return self.solve(human_points(world_landmarks, handedness))

    def solve(self, hp: np.ndarray) -> np.ndarray:
        """Retarget human points hp (21, 3) in R [m] (unscaled, wrist at 0); updates the warm start.

        Raises InvalidLandmarksError on a wrong shape or NaN/inf (the previous solution is kept)."""
        cfg = self.config
        hp = np.ascontiguousarray(hp, dtype=float)
        if hp.shape != (NUM_LANDMARKS, 3) or not math.isfinite(hp.sum()):
            raise InvalidLandmarksError(f"human points must be finite, shape (21, 3); got {hp.shape}")
        frame = self.targets(hp)
        first = self.q_prev is None
        q_prev = self.q_prev
        iterations = cfg.first_iterations if first else cfg.max_iterations
        if self.basis is None:
            # After a reset there is no previous solution to stay near: smooth_weight only damps the steps.
            q0 = self.initial_posture() if first else np.ascontiguousarray(q_prev, dtype=float)
            q, self._lam, self.iterations, violated = kernel.solve(
                q0, self._no_prev if first else q0, not first, iterations, self._lam,
                self._model, frame, self._params,
            )  # fmt: skip
        else:
            c0 = self.coefficients if self.coefficients is not None else np.zeros(self._V.shape[1])
            q_ref = self._no_prev if first else np.ascontiguousarray(q_prev, dtype=float)
            q, self.coefficients, self.iterations, violated = kernel.solve_synergy(
                c0, q_ref, not first, iterations, self._V, self._mean, self._model, frame, self._params
            )
        if violated:
            # The margin as a floor: linearised corrections, else back along the path from a clear q_prev.
            q, ok = kernel.enforce_margin(q, self._model, cfg.max_step_rad, _MARGIN_ROUNDS, _MARGIN_TOL_M)
            if not ok and self._prev_clear and q_prev is not None:
                q = kernel.backtrack(np.ascontiguousarray(q_prev, dtype=float), q, self._model, 8, _MARGIN_TOL_M)
                ok = True
            self._prev_clear = ok
        else:
            self._prev_clear = True
        self.q_prev = q
        return q.copy()

    def evaluate(self, q: np.ndarray, frame: tuple, q_prev: np.ndarray | None = None, newton: bool | None = None):
        """(E [m^2], Hessian H (16, 16) [m^2/rad^2], its chain blocks' Gauss-Newton part (no tip-pair rows),
        half the gradient (16,) [m^2/rad], whether rows couple the chains, whether q is inside the margin)
        at q for a frame's targets, as the solver sees them (Newton per the config unless given). H and the
        half Hessian of E differ by the smoothness term's smooth_weight I, which the solver adds with the
        damping."""
        newton = self.config.newton if newton is None else newton
        has_prev = q_prev is not None
        return kernel.evaluate_and_linearise(
            np.ascontiguousarray(q, dtype=float),
            self._no_prev if q_prev is None else np.ascontiguousarray(q_prev, dtype=float),
            has_prev, bool(newton), self._model, frame, self._params,
        )  # fmt: skip

    def collision_clearance(self, q: np.ndarray) -> np.ndarray:
        """Clearance [m] of every collision pair (centre distance minus both radii) at q."""
        flat = self.kin.points(q).reshape(-1, 3)
        diff = flat[self._cia] - flat[self._cib]
        return np.sqrt((diff * diff).sum(axis=1)) - (self._col_min - self.config.collision_margin_m)

    # Diagnostics ----------------------------------------------------------------------------------
    def tip_vector_error(self, q: np.ndarray, hp: np.ndarray) -> float:
        """Mean ||p_f(q) - s h_f|| [m] over the four wrist -> fingertip vectors."""
        pts = self.kin.points(q)
        target = self.config.scaling * hp[self._human_tip_idx]
        return float(np.linalg.norm(pts[:, P_TIP] - target, axis=1).mean())


def make_retargeter(
    name: str,
    limits_lower: np.ndarray,
    limits_upper: np.ndarray,
    models_dir: str | None = None,
    config_file: str | None = None,
    **overrides,
) -> VectorRetargeter:
    """A "vector" or "dexpilot" retargeter from its packaged YAML (or `config_file`), fields overridden by kwargs."""
    import dataclasses

    if name not in METHODS:
        raise ValueError(f"retargeter {name!r} is not one of {METHODS}")
    config = load_retarget_config(config_file, name)
    if overrides:
        config = dataclasses.replace(config, **overrides)
    if config.method != name:
        raise ValueError(f"config method {config.method!r} does not match retargeter {name!r}")
    return VectorRetargeter(config, limits_lower, limits_upper, models_dir)
