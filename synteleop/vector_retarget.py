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

H(e) = e^2, or Huber with threshold `huber_delta_m` (solved by reweighting).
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
collision penalty): then the Hessian is block diagonal and each chain's 4 x 4
system is solved in closed form (Cholesky on Python floats); a chain whose
Newton block is not positive definite (near a saddle) takes its Gauss-Newton
block instead. Coupled frames solve the 16 x 16 system. The kinematics and
the collision check of the posture a frame ends on are reused by the next
frame's first evaluation. The kinematics of a posture is numpy (all points of
all chains at once, `AllegroKinematics`); residuals, Jacobian columns
(w_k x (p - o_k) from the joint origins and axes) and the chain blocks of the
Hessian and gradient are Python floats, the coupled 16 x 16 Hessian numpy.
Collision broad phase: one matmul gives
|c_i - c_j|^2 - (r_i + r_j + margin + buffer)^2 for every sphere pair (see
`VectorRetargeter._pose`); only pairs below 0 are evaluated exactly. The
penalty acts from 0.5 mm (the buffer) above the margin. The margin is then a
hard floor: if any pair is closer than r_i + r_j + margin, minimum-norm
linearised corrections push it out, and if they fail the result is the
posture furthest along the straight path from the previous (clear) solution
that stays clear. Spheres cover the boxes, so clear spheres mean no
finger-finger penetration of Drake's collision geometry.

Synergy space (`synergies = k > 0`): q = clip(mean + V_k c, lower, upper), V_k
the first k synergies of an Allegro basis (`data/allegro_synergies.json`,
fitted from this retargeter's joint-space solutions on the real video by
`tools/allegro_synergies_tool.py`), and the same cost is minimised over the k
coefficients c (Gauss-Newton, damped).
"""

import math
from dataclasses import dataclass
from importlib import resources

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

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
# Levenberg-Marquardt damping factors after a kept / rejected step, and the largest damping [m^2/rad^2].
_LAM_DOWN, _LAM_UP, _LAM_MAX = 0.3, 10.0, 1.0
_LAM_RESET = 1e-3
# The collision penalty acts from this clearance [m] above the margin.
_PENALTY_BUFFER_M = 5e-4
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


def load_config(filename: str | None = None, name: str = "vector") -> VectorRetargetConfig:
    """Config from YAML (unknown keys are errors); None loads the packaged retarget_<name>.yaml."""
    from pydrake.common.yaml import yaml_load_typed

    if filename is None:
        filename = str(resources.files("synteleop.config").joinpath(f"retarget_{name}.yaml"))
    config = yaml_load_typed(schema=VectorRetargetConfig, filename=str(filename), defaults=VectorRetargetConfig())
    config.validate()
    return config


def _solve_spd(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """x with H x = -g for symmetric H, adding to the diagonal until H is positive definite."""
    _, x, info = _dposv(H, -g)
    shift = 1e-3
    while info != 0:
        H = H + shift * np.eye(H.shape[0])
        shift *= 10.0
        _, x, info = _dposv(H, -g)
    return x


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
    from pydrake.geometry import Box, SceneGraph, Sphere
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from .drake_models import ALLEGRO_RIGHT_SDF, make_parser

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    assert isinstance(scene_graph, SceneGraph)
    make_parser(plant, models_dir).AddModels(url=ALLEGRO_RIGHT_SDF)
    root = plant.GetBodyByName("hand_root")
    plant.WeldFrames(plant.world_frame(), root.body_frame())
    plant.Finalize()
    inspector = scene_graph.model_inspector()

    def pose_matrix(X) -> np.ndarray:
        return np.asarray(X.GetAsMatrix4())

    A = np.zeros((4, 4, 3, 3))
    t = np.zeros((4, 4, 3))
    axis = np.zeros((4, 4, 3))
    points = np.zeros((4, NUM_POINTS, 3))
    radii = np.zeros((4, NUM_POINTS))
    lower, upper = np.zeros(16), np.zeros(16)
    for c, names in enumerate(CHAIN_JOINTS):
        parent = root
        X_MC_prev = np.eye(4)  # pose of the previous child body C in its mobilizer frame M
        X_MC = {}
        for k, name in enumerate(names):
            joint = plant.GetJointByName(name)
            if joint.parent_body().index() != parent.index():
                raise ValueError(f"{name}: expected parent {parent.name()}, model has {joint.parent_body().name()}")
            X_PF = pose_matrix(joint.frame_on_parent().GetFixedPoseInBodyFrame())
            X_CM = pose_matrix(joint.frame_on_child().GetFixedPoseInBodyFrame())
            X_MprevF = X_MC_prev @ X_PF
            A[c, k] = X_MprevF[:3, :3]
            t[c, k] = X_MprevF[:3, 3]
            axis[c, k] = np.asarray(joint.revolute_axis())
            lower[4 * c + k] = joint.position_lower_limits()[0]
            upper[4 * c + k] = joint.position_upper_limits()[0]
            X_MC_prev = np.linalg.inv(X_CM)
            X_MC[k] = X_MC_prev
            parent = joint.child_body()

        def collision(body, kind):
            found = []
            for gid in plant.GetCollisionGeometriesForBody(body):
                shape = inspector.GetShape(gid)
                if isinstance(shape, kind):
                    found.append((shape, pose_matrix(inspector.GetPoseInFrame(gid))))
            if len(found) > 1:
                raise ValueError(f"{body.name()}: more than one {kind.__name__} collision geometry")
            return found[0] if found else (None, None)

        def in_m(k, p, X_MC=X_MC):
            return (X_MC[k] @ np.append(p, 1.0))[:3]

        bodies = [plant.GetJointByName(name).child_body() for name in names]
        sphere, X_CS = collision(bodies[3], Sphere)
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
            box, X_CB = collision(bodies[link], Box)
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
    return AllegroChains(A, t, axis, points, POINT_LINK, radii, lower, upper)


_SIN_COS_PHASE = np.array([0.0, 0.5 * np.pi])
# Joint pairs i <= j of a chain: the entries of the curvature computed directly (the rest mirrored).
_UPPER = np.triu(np.ones((4, 4), dtype=bool))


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

    @staticmethod
    def curvature(Y: np.ndarray, forces: np.ndarray, J: np.ndarray) -> np.ndarray:
        """Per chain sum_p f_p . d2 p / dq_i dq_j (4, 4, 4) [m^2/rad^2 per m of force].

        forces (chain, rows x y z x y, k) act on the chain's first k points, J (chain, xyz, k, joint) are those
        points' Jacobians. For revolute joints i <= j, d2 p / dq_i dq_j = w_i x dp/dq_j, so the entry is
        (f x w_i) . J_j, mirrored below the diagonal.
        """
        W = Y[:, :, :5, 4].transpose(1, 2, 0)[:, :, None, :]
        f = forces[..., None]
        X = f[:, 1:4] * W[:, 2:5]  # f x w_i, (chain, xyz, point, i)
        X -= f[:, 2:5] * W[:, 1:4]
        k = forces.shape[2]
        M = X.reshape(4, 3 * k, 4).transpose(0, 2, 1) @ J.reshape(4, 3 * k, 4)
        return np.where(_UPPER, M, M.transpose(0, 2, 1))


_SQRT = math.sqrt


def _chol4(h: list, s: float, g: list) -> list | None:
    """x (4,) with (h + s I) x = -g by a closed-form Cholesky, h a symmetric 4 x 4 nested list; None if h + s I
    is not positive definite."""
    (a00, a01, a02, a03), (_, a11, a12, a13), (_, _, a22, a23), (_, _, _, a33) = h
    g0, g1, g2, g3 = g
    a00 += s
    if a00 <= 0.0:
        return None
    l00 = math.sqrt(a00)
    l10, l20, l30 = a01 / l00, a02 / l00, a03 / l00
    d = a11 + s - l10 * l10
    if d <= 0.0:
        return None
    l11 = math.sqrt(d)
    l21, l31 = (a12 - l20 * l10) / l11, (a13 - l30 * l10) / l11
    d = a22 + s - l20 * l20 - l21 * l21
    if d <= 0.0:
        return None
    l22 = math.sqrt(d)
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    d = a33 + s - l30 * l30 - l31 * l31 - l32 * l32
    if d <= 0.0:
        return None
    l33 = math.sqrt(d)
    y0 = -g0 / l00
    y1 = (-g1 - l10 * y0) / l11
    y2 = (-g2 - l20 * y0 - l21 * y1) / l22
    y3 = (-g3 - l30 * y0 - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return [x0, x1, x2, x3]


def _spd_solve4(h: list, h_gn: list, s: float, g: list, frozen: list | None = None) -> list:
    """x (4,) with (h + s I) x = -g, x = 0 for the frozen joints. If h + s I is not positive definite (a Newton
    Hessian near a saddle) the Gauss-Newton block h_gn is used instead, with more added to its diagonal
    (1e-3, 1e-2, ...) should it still not be."""
    freeze = frozen is not None and any(frozen)
    if freeze:
        if all(frozen):
            return [0.0, 0.0, 0.0, 0.0]
        h = _freeze(h, frozen)
        g = [0.0 if f else v for v, f in zip(g, frozen, strict=True)]
    x = _chol4(h, s, g)
    if x is not None:
        return x
    if freeze:
        h_gn = _freeze(h_gn, frozen)
    x = _chol4(h_gn, s, g)
    shift = 1e-3
    while x is None:
        s += shift
        shift *= 10.0
        x = _chol4(h, s, g)
    return x


def _freeze(h: list, frozen: list) -> list:
    """h (4 x 4 nested list) with the rows and columns of the frozen joints replaced by the identity's."""
    h = [[0.0 if fi or fj else v for v, fj in zip(row, frozen, strict=True)] for row, fi in zip(h, frozen, strict=True)]
    for i in range(4):
        if frozen[i]:
            h[i][i] = 1.0
    return h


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


class _Targets:
    """One frame's weighted targets [m] (Python floats): chain vectors Tv[c][p] (3,) of the chain's first kv
    points; DexPilot pairs (a, b, w_a, w_b) with targets Tp (3,) each; pinch rows (finger, weight, target)."""

    __slots__ = ("Tv", "pairs", "Tp", "pinch")

    def __init__(self, Tv, pairs=None, Tp=None, pinch=None):
        self.Tv, self.pairs, self.Tp, self.pinch = Tv, pairs, Tp, pinch


class _Pose:
    """The target-independent part of an evaluation at q (reused by the next frame's warm start): the numpy
    kinematics (Y, P of `AllegroKinematics.forward`), as Python floats the positions of the points the cost
    uses (pts[c][i], i < _jk), once needed all points (Pl[c][i]), the joint origins and axes (OW[c][k]) and
    Jacobian columns (J[(c, i)]); the collision pairs within the penalty buffer (`near`: [(ca, pa, cb, pb,
    diff, dist, clearance)], None if none), their penalty cost [m^2], and whether any pair is inside the
    margin."""

    __slots__ = ("ql", "Y", "P", "pts", "Pl", "OW", "J", "near", "penalty", "violated", "sides")

    def __init__(self, ql, Y, P, pts):
        self.ql, self.Y, self.P, self.pts = ql, Y, P, pts
        self.J = {}
        self.Pl = self.OW = self.near = self.sides = None
        self.penalty = 0.0
        self.violated = False

    @property
    def q(self) -> np.ndarray:
        return np.array(self.ql)

    def points(self) -> list:
        """All points [c][i] (3,) as Python floats."""
        if self.Pl is None:
            self.Pl = self.P[:, :3, :].transpose(0, 2, 1).tolist()
        return self.Pl

    def joints(self) -> list:
        """Joint origins and axes [c][k] = [origin (3,), axis (3,)] in R as Python floats."""
        if self.OW is None:
            self.OW = self.Y[:, :, :3, 3:5].transpose(1, 0, 3, 2).tolist()
        return self.OW


class _Eval:
    """The cost E [m^2] at a pose for one frame's targets, with the weighted residuals it is made of:
    chain vectors e[c][p] (3,) with their row weights a[c][p], pair rows (pairs with the Huber factor in
    the weights, residuals ep), pinch rows (finger, centre difference, distance, residual, weight), d."""

    __slots__ = ("pose", "tg", "e", "a", "pairs", "ep", "pinch", "d", "cost")


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _add_scaled(H, M, s) -> None:
    """H += s M for 4 x 4 nested lists."""
    for h, m in zip(H, M, strict=True):
        for j in range(4):
            h[j] += s * m[j]


def _point_terms(cols, a: float, e, f, axes) -> tuple[list, list, list | None]:
    """One point's share of a chain's gradient and Hessian: a J^T e (4,), a^2 J^T J and, for a force f (None:
    Gauss-Newton only), the curvature sum_ij (f x w_i) . J_j of `_curvature` (4 x 4 nested lists)."""
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2), (x3, y3, z3) = cols
    e0, e1, e2 = e
    g = [
        a * (x0 * e0 + y0 * e1 + z0 * e2),
        a * (x1 * e0 + y1 * e1 + z1 * e2),
        a * (x2 * e0 + y2 * e1 + z2 * e2),
        a * (x3 * e0 + y3 * e1 + z3 * e2),
    ]
    s = a * a
    h00 = s * (x0 * x0 + y0 * y0 + z0 * z0)
    h01 = s * (x0 * x1 + y0 * y1 + z0 * z1)
    h02 = s * (x0 * x2 + y0 * y2 + z0 * z2)
    h03 = s * (x0 * x3 + y0 * y3 + z0 * z3)
    h11 = s * (x1 * x1 + y1 * y1 + z1 * z1)
    h12 = s * (x1 * x2 + y1 * y2 + z1 * z2)
    h13 = s * (x1 * x3 + y1 * y3 + z1 * z3)
    h22 = s * (x2 * x2 + y2 * y2 + z2 * z2)
    h23 = s * (x2 * x3 + y2 * y3 + z2 * z3)
    h33 = s * (x3 * x3 + y3 * y3 + z3 * z3)
    gn = [[h00, h01, h02, h03], [h01, h11, h12, h13], [h02, h12, h22, h23], [h03, h13, h23, h33]]
    if f is None:
        return g, gn, None
    f0, f1, f2 = f
    X = []
    for w in axes:
        X.append((f1 * w[2] - f2 * w[1], f2 * w[0] - f0 * w[2], f0 * w[1] - f1 * w[0]))
    (a0, b0, c0), (a1, b1, c1), (a2, b2, c2), (a3, b3, c3) = X
    m01 = a0 * x1 + b0 * y1 + c0 * z1
    m02 = a0 * x2 + b0 * y2 + c0 * z2
    m03 = a0 * x3 + b0 * y3 + c0 * z3
    m12 = a1 * x2 + b1 * y2 + c1 * z2
    m13 = a1 * x3 + b1 * y3 + c1 * z3
    m23 = a2 * x3 + b2 * y3 + c2 * z3
    n = [
        [h00 + a0 * x0 + b0 * y0 + c0 * z0, h01 + m01, h02 + m02, h03 + m03],
        [h01 + m01, h11 + a1 * x1 + b1 * y1 + c1 * z1, h12 + m12, h13 + m13],
        [h02 + m02, h12 + m12, h22 + a2 * x2 + b2 * y2 + c2 * z2, h23 + m23],
        [h03 + m03, h13 + m13, h23 + m23, h33 + a3 * x3 + b3 * y3 + c3 * z3],
    ]
    return g, gn, n


def _predicted_decrease(H, g: list, x: list) -> float:
    """-(g . x + x^T H x / 2): the decrease of E that the quadratic model (H four 4 x 4 blocks or (16, 16))
    predicts for the step x."""
    if isinstance(H, np.ndarray):
        xa = np.array(x)
        return -float(np.dot(g, xa) + 0.5 * xa @ H @ xa)
    quad = 0.0
    for c, h in enumerate(H):
        xc = x[4 * c : 4 * c + 4]
        quad += sum(xi * sum(hij * xj for hij, xj in zip(row, xc, strict=True)) for row, xi in zip(h, xc, strict=True))
    return -(sum(a * b for a, b in zip(g, x, strict=True)) + 0.5 * quad)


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
        self._lo_list, self._hi_list = self.lower.tolist(), self.upper.tolist()
        self.chains = chains if chains is not None else read_allegro_chains(models_dir)
        self.kin = AllegroKinematics(self.chains)
        n = self.kin.num_points
        cfg = config
        # Chain vectors (wrist -> tip, and wrist -> intermediate point if weighted): weights and the human
        # landmarks. The cost uses the positions of the first _jk points of each chain.
        self._kv = kv = 2 if cfg.intermediate_weight > 0 else 1
        self._jk = P_SPHERE + 1 if cfg.pinch_weight > 0 else kv
        self._swv_list = [math.sqrt(cfg.tip_weight), math.sqrt(cfg.intermediate_weight)][:kv]
        self._tv_idx_list = [[HUMAN_TIPS[c], HUMAN_MIDS[c]][:kv] for c in range(4)]
        self._tv_scale_list = [cfg.scaling * w for w in self._swv_list]
        # DexPilot tip-tip rows: tip a minus tip b, weighted.
        self._use_pairs = cfg.method == "dexpilot" and cfg.pair_weight > 0
        self._sw_pair = math.sqrt(cfg.pair_weight)
        self._tp_scale = cfg.scaling * self._sw_pair
        self._pinch_slope = 1.0 / (cfg.pinch_off_m - cfg.pinch_on_m)
        self._human_tip_idx = np.array(HUMAN_TIPS)
        # Pinch (thumb tip sphere - finger tip spheres) and collision pairs of spheres.
        r = self.chains.radii
        margin = cfg.collision_margin_m
        self._pinch_target_list = [float(r[THUMB, P_SPHERE] + r[f, P_SPHERE] + margin + 1e-3) for f in range(3)]
        spheres = [np.flatnonzero(r[c] > 0) for c in range(4)]
        pairs = [(a, i, b, j) for a, b in COLLISION_CHAIN_PAIRS for i in spheres[a] for j in spheres[b]]
        ca, pa, cb, pb = (np.array(v) for v in zip(*pairs, strict=True))
        self._cia, self._cib = ca * n + pa, cb * n + pb
        self._col_min = r[ca, pa] + r[cb, pb] + margin
        self._col_sw = math.sqrt(cfg.collision_weight)
        # Broad phase: with R_i = r_i + (margin + buffer) / 2, a_i = (p_i, |p_i|^2 - R_i^2, 1, R_i) and
        # b = M a = (-2 p, 1, |p|^2 - R^2, -2 R), a_i . b_j = |p_i - p_j|^2 - (R_i + R_j)^2 < 0 exactly for the
        # sphere pairs closer than the penalty threshold: one matmul over all spheres (chain blocks in order),
        # rows the spheres of chains 0-2, columns those of chains 1-3, -inf where the pair is not checked.
        # Those pairs are then evaluated exactly (lookups by flattened matrix index).
        sphere_c = np.concatenate([np.full(s.size, c) for c, s in enumerate(spheres)])
        sphere_p = np.concatenate(spheres)
        start = np.cumsum([0] + [s.size for s in spheres])
        self._sphere_flat = sphere_c * 6 * n + np.arange(3)[:, None] * n + sphere_p  # into P.ravel(), (3, spheres)
        R = r[sphere_c, sphere_p] + 0.5 * (margin + _PENALTY_BUFFER_M)
        self._R2 = R**2
        self._A = np.zeros((6, sphere_c.size))
        self._A[4], self._A[5] = 1.0, R
        self._M = np.zeros((6, 6))
        self._M[[0, 1, 2, 3, 4, 5], [0, 1, 2, 4, 3, 5]] = -2.0, -2.0, -2.0, 1.0, 1.0, -2.0
        self._rows, self._cols = slice(0, start[3]), slice(start[1], start[4])
        n_rows, n_cols = start[3], start[4] - start[1]
        index = {(c, p): i for i, (c, p) in enumerate(zip(sphere_c.tolist(), sphere_p.tolist(), strict=True))}
        self._near_thr = np.full((n_rows, n_cols), -np.inf)
        self._hit_info: list = [None] * (n_rows * n_cols)
        for a, i, b, j, cmin in zip(
            ca.tolist(), pa.tolist(), cb.tolist(), pb.tolist(), self._col_min.tolist(), strict=True
        ):
            if a > b:
                a, i, b, j = b, j, a, i
            si, sj = index[a, i], index[b, j]
            self._near_thr[si, sj - start[1]] = 0.0
            self._hit_info[si * n_cols + sj - start[1]] = (a, i, b, j, cmin)
        self._use_penalty = cfg.collision_weight > 0
        self._huber = cfg.huber_delta_m
        self._mid = 0.5 * (self.lower + self.upper)
        self._half = 0.5 * (self.upper - self.lower) - 1e-12  # at a bound: |q - mid| >= half
        self._use_pinch = cfg.pinch_weight > 0
        self._use_collision = cfg.collision_weight > 0 or margin > 0
        # Synergy space.
        self.basis = None
        if cfg.synergies > 0:
            basis = load_allegro_basis(cfg.basis_file)
            if basis.num_joints != 16 or basis.V.shape[1] < cfg.synergies:
                raise ValueError(f"basis {basis.basis_id} has {basis.V.shape} V; need 16 joints and >= k columns")
            self.basis = basis
            self._mean = basis.mean.copy()
            self._V = np.ascontiguousarray(basis.V[:, : cfg.synergies])
        self.reset()

    # State ----------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous solution: the next call starts from the middle of the limits."""
        self.q_prev: np.ndarray | None = None
        self.coefficients: np.ndarray | None = None
        self.iterations = 0
        self._prev_clear = False
        self._lam = _LAM_RESET
        self._warm: _Pose | None = None

    def initial_posture(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    # Targets --------------------------------------------------------------------------------------
    def targets(self, hp: np.ndarray) -> _Targets:
        """Per-frame weighted targets from human points hp (21, 3) in R [m] (unscaled, wrist at 0)."""
        h = hp.tolist()
        scales = self._tv_scale_list
        Tv = [
            [(h[k][0] * s, h[k][1] * s, h[k][2] * s) for k, s in zip(idx, scales, strict=False)]
            for idx in self._tv_idx_list
        ]
        tg = _Targets(Tv)
        pair_w = None
        if self._use_pinch:
            t = h[HUMAN_TIPS[THUMB]]
            rho = []
            for f in range(3):
                p = h[HUMAN_TIPS[f]]
                dist = _SQRT((t[0] - p[0]) ** 2 + (t[1] - p[1]) ** 2 + (t[2] - p[2]) ** 2)
                rho.append(min(max((self.config.pinch_off_m - dist) * self._pinch_slope, 0.0), 1.0))
            rows = [
                (f, _SQRT(self.config.pinch_weight * r), self._pinch_target_list[f]) for f, r in enumerate(rho) if r > 0
            ]
            if rows:
                tg.pinch = rows
                # The thumb-finger tip vectors (pairs 0-2) give way to the pinch as it comes on.
                pair_w = [_SQRT(1.0 - r) for r in rho]
        if self._use_pairs:
            s, sw = self._tp_scale, self._sw_pair
            pairs, Tp = [], []
            for k, (a, b) in enumerate(TIP_PAIRS):
                pa, pb = h[HUMAN_TIPS[a]], h[HUMAN_TIPS[b]]
                w = 1.0 if pair_w is None or k >= 3 else pair_w[k]
                pairs.append((a, b, w * sw, -w * sw))
                Tp.append(((pa[0] - pb[0]) * s * w, (pa[1] - pb[1]) * s * w, (pa[2] - pb[2]) * s * w))
            tg.pairs, tg.Tp = pairs, Tp
        return tg

    # The solve ------------------------------------------------------------------------------------
    def __call__(self, world_landmarks: np.ndarray, handedness: str = "right") -> np.ndarray:
        """Allegro targets (16,) [rad], joint_0..joint_15, within the limits. Raises InvalidLandmarksError."""
        return self.solve(human_points(world_landmarks, handedness))

    def solve(self, hp: np.ndarray) -> np.ndarray:
        """Retarget human points hp (21, 3) in R [m] (unscaled, wrist at 0); updates the warm start."""
        cfg = self.config
        tg = self.targets(hp)
        first = self.q_prev is None
        q_prev = self.q_prev
        iterations = cfg.first_iterations if first else cfg.max_iterations
        # After a reset there is no previous solution to stay near: smooth_weight only damps the steps.
        ws = cfg.smooth_weight
        if self.basis is None:
            if first:
                pose = self._pose(self.initial_posture())
            else:
                pose = self._warm if self._warm is not None else self._pose(q_prev)
            pose = self._solve_joint(pose, None if first else q_prev.tolist(), tg, ws, iterations)
            q, violated = np.array(pose.ql), pose.violated
            self._warm = pose
        else:
            c0 = self.coefficients if self.coefficients is not None else np.zeros(self._V.shape[1])
            q, self.coefficients = self._solve_synergy(c0, q_prev, tg, ws, iterations)
            violated = self._use_collision and self._pose(q).violated
        if violated:
            self._warm = None  # the corrections below move the posture
            q, ok = self._enforce_margin(q)
            if not ok and self._prev_clear and q_prev is not None:
                q = self._backtrack(q_prev, q)
                ok = True
            self._prev_clear = ok
        else:
            self._prev_clear = True
        self.q_prev = q
        return q.copy()

    def _pose(self, q) -> _Pose:
        """Kinematics at q (16,) and the collision pairs within the penalty buffer (broad phase: one matmul)."""
        if isinstance(q, np.ndarray):
            ql = q.tolist()
        else:
            ql, q = list(q), np.array(q)
        Y, P = self.kin.forward(q)
        pose = _Pose(ql, Y, P, P[:, :3, : self._jk].transpose(0, 2, 1).tolist())
        if not self._use_collision:
            return pose
        A = self._A
        np.take(P.ravel(), self._sphere_flat, out=A[:3])
        np.einsum("ij,ij->j", A[:3], A[:3], out=A[3])
        A[3] -= self._R2
        S = A[:, self._rows].T @ (self._M @ A)[:, self._cols]
        hit = np.flatnonzero(S < self._near_thr)
        if hit.size:
            pts = pose.points()
            near = []
            penalty, least = 0.0, math.inf
            info = self._hit_info
            for h in hit.tolist():
                ca, pa, cb, pb, cmin = info[h]
                a, b = pts[ca][pa], pts[cb][pb]
                diff = (a[0] - b[0], a[1] - b[1], a[2] - b[2])
                dist = _SQRT(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2])
                clear = dist - cmin
                near.append((ca, pa, cb, pb, diff, dist, clear))
                penalty += (clear - _PENALTY_BUFFER_M) ** 2
                least = min(least, clear)
            pose.near = near
            pose.violated = least < 0.0
            if self._use_penalty:
                pose.penalty = self.config.collision_weight * penalty
        return pose

    def _evaluate(self, pose: _Pose, tg: _Targets, q_prev, ws: float) -> _Eval:
        """Weighted residuals and the cost E [m^2] of the frame's targets at pose (q_prev a list or None)."""
        ev = _Eval()
        ev.pose, ev.tg = pose, tg
        huber = self._huber
        sw = self._swv_list
        cost = pose.penalty
        E, W = [], []
        for pts, Tv in zip(pose.pts, tg.Tv, strict=True):
            ec, wc = [], []
            for p, t, w in zip(pts, Tv, sw, strict=False):
                e0, e1, e2 = w * p[0] - t[0], w * p[1] - t[1], w * p[2] - t[2]
                n2 = e0 * e0 + e1 * e1 + e2 * e2
                if huber > 0:
                    hub = _SQRT(min(1.0, huber / _SQRT(n2 + 1e-18)))
                    e0, e1, e2, n2, w = hub * e0, hub * e1, hub * e2, hub * hub * n2, hub * w
                cost += n2
                ec.append((e0, e1, e2))
                wc.append(w)
            E.append(ec)
            W.append(wc)
        ev.e, ev.a = E, W
        ev.pairs = ev.ep = ev.pinch = ev.d = None
        if tg.pairs is not None:
            tips = [pts[P_TIP] for pts in pose.pts]
            pairs, ep = [], []
            for (a, b, wa, wb), t in zip(tg.pairs, tg.Tp, strict=True):
                pa, pb = tips[a], tips[b]
                e0 = wa * pa[0] + wb * pb[0] - t[0]
                e1 = wa * pa[1] + wb * pb[1] - t[1]
                e2 = wa * pa[2] + wb * pb[2] - t[2]
                n2 = e0 * e0 + e1 * e1 + e2 * e2
                if huber > 0:
                    hub = _SQRT(min(1.0, huber / _SQRT(n2 + 1e-18)))
                    e0, e1, e2, n2, wa, wb = hub * e0, hub * e1, hub * e2, hub * hub * n2, hub * wa, hub * wb
                cost += n2
                pairs.append((a, b, wa, wb))
                ep.append((e0, e1, e2))
            ev.pairs, ev.ep = pairs, ep
        if tg.pinch is not None:
            rows = []
            ct = pose.pts[THUMB][P_SPHERE]
            for f, psw, target in tg.pinch:
                cf = pose.pts[f][P_SPHERE]
                diff = (ct[0] - cf[0], ct[1] - cf[1], ct[2] - cf[2])
                dist = _SQRT(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2])
                res = psw * (dist - target)
                cost += res * res
                rows.append((f, diff, dist, res, psw))
            ev.pinch = rows
        if q_prev is not None:
            if isinstance(q_prev, np.ndarray):
                q_prev = q_prev.tolist()
            ev.d = d = [a - b for a, b in zip(pose.ql, q_prev, strict=True)]
            cost += ws * sum(x * x for x in d)
        ev.cost = cost
        return ev

    def _jac(self, pose: _Pose, c: int, i: int) -> list:
        """Jacobian columns (4 3-tuples) [m/rad] of chain c's point i at pose (cached): w_k x (p - o_k) for the
        joints k up to the point's link, 0 beyond."""
        key = (c, i)
        cols = pose.J.get(key)
        if cols is None:
            p0, p1, p2 = pose.pts[c][i] if i < self._jk else pose.points()[c][i]
            cols = []
            for o, w in pose.joints()[c][: POINT_LINK[i] + 1]:
                d0, d1, d2 = p0 - o[0], p1 - o[1], p2 - o[2]
                cols.append((w[1] * d2 - w[2] * d1, w[2] * d0 - w[0] * d2, w[0] * d1 - w[1] * d0))
            cols += [(0.0, 0.0, 0.0)] * (4 - len(cols))
            pose.J[key] = cols
        return cols

    def _distance_rows(self, ev: _Eval) -> list:
        """Gauss-Newton rows of the distance residuals (pinch, collision penalty): [(ca, row_a (4,), cb, row_b (4,),
        residual)], row = weight u . dp/dq of the two points, u the unit centre difference."""
        out = []
        pose = ev.pose
        if ev.pinch is not None:
            for f, diff, dist, res, psw in ev.pinch:
                u = (diff[0] * psw / dist, diff[1] * psw / dist, diff[2] * psw / dist)
                ra = [_dot(u, col) for col in self._jac(pose, THUMB, P_SPHERE)]
                rb = [-_dot(u, col) for col in self._jac(pose, f, P_SPHERE)]
                out.append((THUMB, ra, f, rb, res))
        if pose.near is not None and self._use_penalty:
            sw = self._col_sw
            for ca, pa, cb, pb, diff, dist, clear in pose.near:
                u = (diff[0] * sw / dist, diff[1] * sw / dist, diff[2] * sw / dist)
                ra = [_dot(u, col) for col in self._jac(pose, ca, pa)]
                rb = [-_dot(u, col) for col in self._jac(pose, cb, pb)]
                out.append((ca, ra, cb, rb, sw * (clear - _PENALTY_BUFFER_M)))
        return out

    def _linearise(self, ev: _Eval, ws: float, dense_gn: bool = False) -> tuple[list | np.ndarray, list, list | None]:
        """Hessian and gradient (16,) of E at ev (Newton: the vector residuals' exact curvature, Gauss-Newton for
        the distance rows), without the damping. When no row couples the chains: the Hessian as four 4 x 4 blocks
        (nested lists) and their Gauss-Newton parts; else (16, 16) and None. dense_gn: the Gauss-Newton Hessian
        (16, 16) and the gradient (16,) as arrays."""
        pose = ev.pose
        newton = self.config.newton and not dense_gn
        forces = None
        if ev.pairs is not None:
            forces = [[0.0, 0.0, 0.0] for _ in range(4)]
            for (a, b, wa, wb), e in zip(ev.pairs, ev.ep, strict=True):
                fa, fb = forces[a], forces[b]
                for x in range(3):
                    fa[x] += wa * e[x]
                    fb[x] += wb * e[x]
        Hb, Hb_gn, g = [], [], []
        tip_cols = []
        for c in range(4):
            axes = [w for _, w in pose.joints()[c]] if newton else None
            gc = Hgn = Hn = None
            for i, (e, a) in enumerate(zip(ev.e[c], ev.a[c], strict=True)):
                cols = self._jac(pose, c, i)
                f = None
                if newton:
                    f = (a * e[0], a * e[1], a * e[2])
                F = None
                if i == P_TIP:
                    tip_cols.append(cols)
                    if forces is not None:
                        F = forces[c]
                        if f is not None:
                            f = (f[0] + F[0], f[1] + F[1], f[2] + F[2])
                gp, hp, np_ = _point_terms(cols, a, e, f, axes)
                if F is not None:  # the pairs' gradient J^T F
                    gp = [v + _dot(col, F) for v, col in zip(gp, cols, strict=True)]
                if gc is None:
                    gc, Hgn, Hn = gp, hp, np_
                else:
                    gc = [x + y for x, y in zip(gc, gp, strict=True)]
                    _add_scaled(Hgn, hp, 1.0)
                    if Hn is not None:
                        _add_scaled(Hn, np_, 1.0)
            if ev.d is not None:
                d = ev.d[4 * c : 4 * c + 4]
                gc = [v + ws * x for v, x in zip(gc, d, strict=True)]
            g += gc
            Hb_gn.append(Hgn)
            Hb.append(Hn if Hn is not None else [row[:] for row in Hgn])
        rows = self._distance_rows(ev)
        if ev.pairs is None and not rows and not dense_gn:
            return Hb, g, Hb_gn
        # Coupled: the dense Hessian, chain blocks on the diagonal plus the coupling rows' J^T J.
        H = np.zeros((4, 4, 4, 4))
        H[self.kin._ar, :, self.kin._ar, :] = Hb_gn if dense_gn else Hb
        H = H.reshape(16, 16)
        if ev.pairs is not None:
            # Tip pair rows: sum_k (w_a J_a + w_b J_b)^T (w_a J_a + w_b J_b) = (J^T (W^T W) J) with W the pair weights.
            W = np.zeros((len(ev.pairs), 4))
            for k, (a, b, wa, wb) in enumerate(ev.pairs):
                W[k, a], W[k, b] = wa, wb
            Jt = np.array(tip_cols)  # (chain, joint, xyz)
            G = np.einsum("cix,djx->cidj", Jt, Jt).reshape(16, 16)
            WtW = W.T @ W
            H += G * np.repeat(np.repeat(WtW, 4, axis=0), 4, axis=1)
        if rows:
            Jr = np.zeros((len(rows), 4, 4))
            res = []
            for k, (ca, ra, cb, rb, r) in enumerate(rows):
                Jr[k, ca] = ra
                Jr[k, cb] = rb
                res.append(r)
            Jr = Jr.reshape(-1, 16)
            H += Jr.T @ Jr
            g = (np.array(g) + Jr.T @ np.array(res)).tolist()
        if dense_gn:
            return H, np.array(g), None
        return H, g, None

    def _newton_step(self, H: np.ndarray, g: np.ndarray, q: np.ndarray | None) -> np.ndarray:
        """Solve H x = -g, H symmetric (damped until positive definite). Joints of q at a bound whose
        gradient, or whose step, points outwards are frozen (projected Newton)."""
        if q is None:
            return _solve_spd(H, g)
        side = np.subtract(q >= self.upper, q <= self.lower, dtype=float)  # +1 at the upper bound, -1 lower
        blocked = side * g < 0.0
        for _ in range(3):
            if blocked.any():
                free = np.flatnonzero(~blocked)
                x = np.zeros(16)
                x[free] = _solve_spd(H[np.ix_(free, free)], g[free])
            else:
                x = _solve_spd(H, g)
            outwards = side * x > 0.0
            if not outwards.any():
                break
            blocked |= outwards
        return x

    def _block_step(self, pose: _Pose, Hb: list, Hb_gn: list, g: list, shift: float) -> list:
        """The projected Newton step of `_newton_step` (16,) [rad] for a block-diagonal Hessian: one closed-form
        4 x 4 solve (H_c + shift I) x_c = -g_c per chain (Hb, g nested lists), the chain's Gauss-Newton block
        Hb_gn where H_c + shift I is not positive definite."""
        if pose.sides is None:
            # +1 at the upper bound, -1 at the lower, 0 inside.
            pose.sides = [(v >= b) - (v <= a) for v, a, b in zip(pose.ql, self._lo_list, self._hi_list, strict=True)]
        x = []
        for c in range(4):
            gc = g[4 * c : 4 * c + 4]
            side = pose.sides[4 * c : 4 * c + 4]
            if not any(side):
                x += _spd_solve4(Hb[c], Hb_gn[c], shift, gc)
                continue
            blocked = [s * v < 0.0 for s, v in zip(side, gc, strict=True)]
            for _ in range(3):
                xc = _spd_solve4(Hb[c], Hb_gn[c], shift, gc, blocked)
                outwards = [s * v > 0.0 for s, v in zip(side, xc, strict=True)]
                if not any(outwards):
                    break
                blocked = [b or o for b, o in zip(blocked, outwards, strict=True)]
            x += xc
        return x

    def _solve_joint(self, pose: _Pose, q_prev, tg: _Targets, ws: float, iterations: int) -> _Pose:
        """Levenberg-Marquardt from pose: a step is kept only if it lowers the cost, else the damping grows.

        The Hessian is block diagonal (one 4 x 4 block per chain, solved in closed form) unless rows couple the
        chains (tip-tip vectors, pinch, collision penalty): then one 16 x 16 solve.
        """
        cfg = self.config
        lo, hi = self._lo_list, self._hi_list
        lam = self._lam
        best = None
        for it in range(iterations + 1):
            ev = self._evaluate(pose, tg, q_prev, ws)
            if best is None or ev.cost <= best.cost:
                best, linear = ev, None
                lam = max(lam * _LAM_DOWN, cfg.damping)
            else:
                lam = min(lam * _LAM_UP, _LAM_MAX)
            if it == iterations:
                break
            if linear is None:
                linear = self._linearise(best, ws)
                if q_prev is not None and max(map(abs, linear[1])) < cfg.gradient_tolerance:
                    break  # warm and stationary enough: no step needed (after a reset it converges fully)
            H, g, H_gn = linear
            if H_gn is not None:
                step = self._block_step(best.pose, H, H_gn, g, ws + lam)
            else:
                Hd = H.copy()
                Hd.flat[::17] += ws + lam
                step = self._newton_step(Hd, np.array(g), best.pose.q).tolist()
            largest = max(map(abs, step))
            if largest < cfg.step_tolerance_rad:
                break  # converged: the evaluated posture is kept (the next frame continues from it)
            if cfg.decrease_tolerance > 0 and _predicted_decrease(H, g, step) < cfg.decrease_tolerance:
                break  # the step would hardly lower E (e.g. it only moves along the tip's null space)
            scale = min(1.0, cfg.max_step_rad / largest)
            q = [
                min(max(a + scale * s, lo_i), hi_i) for a, s, lo_i, hi_i in zip(best.pose.ql, step, lo, hi, strict=True)
            ]
            pose = self._pose(q)
        self._lam = lam
        self.iterations = it + 1
        return best.pose

    def _solve_synergy(self, c, q_prev, tg, ws, iterations):
        """Damped Gauss-Newton over the synergy coefficients c; (q, c)."""
        cfg = self.config
        V, mean, lo, hi = self._V, self._mean, self.lower, self.upper
        for it in range(iterations):
            self.iterations = it + 1
            raw = mean + V @ c
            q = np.minimum(np.maximum(raw, lo), hi)
            Vf = V * ((raw > lo) & (raw < hi))[:, None]
            ev = self._evaluate(self._pose(q), tg, None, ws)
            H_gn, g_q, _ = self._linearise(ev, ws, dense_gn=True)
            H = Vf.T @ H_gn @ Vf + ws * (Vf.T @ Vf) + cfg.damping * (Vf.T @ Vf)
            H.flat[:: H.shape[0] + 1] += 1e-9
            g = Vf.T @ g_q
            if q_prev is not None:
                g += ws * (Vf.T @ (q - q_prev))
            step = self._newton_step(H, g, None)
            dq = Vf @ step
            largest = np.abs(dq).max()
            if largest > cfg.max_step_rad:
                step *= cfg.max_step_rad / largest
            c = c + step
            if largest < cfg.step_tolerance_rad:
                break
        q = np.minimum(np.maximum(mean + V @ c, lo), hi)
        return q, c

    def collision_clearance(self, q: np.ndarray) -> np.ndarray:
        """Clearance [m] of every collision pair (centre distance minus both radii) at q."""
        flat = self.kin.points(q).reshape(-1, 3)
        diff = flat[self._cia] - flat[self._cib]
        return np.sqrt((diff * diff).sum(axis=1)) - (self._col_min - self.config.collision_margin_m)

    def _enforce_margin(self, q: np.ndarray, iterations: int = 6, tol: float = 1e-6) -> tuple[np.ndarray, bool]:
        """Minimum-norm linearised corrections towards every pair r_i + r_j + margin apart; (q, success)."""
        lo, hi = self.lower, self.upper
        ia, ib = self._cia, self._cib
        if self._clear(q, tol):
            return q, True
        for _ in range(iterations):
            pts, JF = self.kin.points_and_jacobians(q)
            diff = pts[ia] - pts[ib]
            dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            viol = self._col_min - dist
            if viol.max() <= tol:
                return q, True
            near = np.flatnonzero(viol > -1e-3)
            u = diff[near] / np.maximum(dist[near, None], 1e-12)
            Jd = np.einsum("ik,ikj->ij", u, (JF[ia[near]] - JF[ib[near]]).reshape(-1, 3, 16))
            # Joints at a bound that the correction would push outwards do not move.
            grad = Jd.T @ np.maximum(viol[near], 0.0)
            d = q - self._mid
            Jd = Jd * ~((np.abs(d) >= self._half) & (d * grad < 0.0))
            e = viol[near] + 2 * tol
            active = e > 0
            Ja = Jd[active]
            step = Ja.T @ np.linalg.lstsq(Ja @ Ja.T + 1e-10 * np.eye(Ja.shape[0]), e[active], rcond=None)[0]
            largest = np.abs(step).max()
            if largest > self.config.max_step_rad:
                step *= self.config.max_step_rad / largest
            q = np.minimum(np.maximum(q + step, lo), hi)
        return q, self._clear(q, tol)

    def _clear(self, q: np.ndarray, tol: float = 1e-6) -> bool:
        """Every collision pair at least r_i + r_j + margin - tol apart at q."""
        flat = self.kin.points(q).reshape(-1, 3)
        diff = flat[self._cia] - flat[self._cib]
        return bool((np.einsum("ij,ij->i", diff, diff) >= (self._col_min - tol) ** 2).all())

    def _backtrack(self, q_clear: np.ndarray, q: np.ndarray, steps: int = 8) -> np.ndarray:
        """The posture furthest along q_clear -> q (bisection) that keeps every pair apart by the margin."""
        t_ok, t_bad = 0.0, 1.0
        for _ in range(steps):
            t = 0.5 * (t_ok + t_bad)
            if self._clear(q_clear + t * (q - q_clear)):
                t_ok = t
            else:
                t_bad = t
        return q_clear + t_ok * (q - q_clear)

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
    config = load_config(config_file, name)
    if overrides:
        config = dataclasses.replace(config, **overrides)
    if config.method != name:
        raise ValueError(f"config method {config.method!r} does not match retargeter {name!r}")
    return VectorRetargeter(config, limits_lower, limits_upper, models_dir)
