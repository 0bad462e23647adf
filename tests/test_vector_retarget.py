"""The vector / DexPilot retargeter: kinematics against Drake, recovery of known Allegro postures, each cost term."""

import dataclasses
import os
import sys

import numpy as np
import pytest

from synteleop import vector_kernel as kernel
from synteleop.hand_angles import InvalidLandmarksError
from synteleop.landmarks import mirror_x
from synteleop.vector_retarget import (
    HUMAN_MIDS,
    HUMAN_TIPS,
    P_MID,
    P_SPHERE,
    P_TIP,
    THUMB,
    AllegroKinematics,
    VectorRetargetConfig,
    VectorRetargeter,
    human_points,
    load_retarget_config,
    make_retargeter,
    read_allegro_chains,
    robot_frame_rotation,
)

from .conftest import require_shared


@pytest.fixture(scope="module")
def chains(drake_models_dir):
    return read_allegro_chains()


def _retargeter(chains, **fields) -> VectorRetargeter:
    return VectorRetargeter(VectorRetargetConfig(**fields), chains.lower, chains.upper, chains=chains)


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def landmarks_from_robot(points_r: np.ndarray, rng=None) -> np.ndarray:
    """Camera-frame landmarks (21, 3) whose `human_points` are points_r (21, 3) in R (wrist at 0), rotated and moved."""
    p_h = points_r @ robot_frame_rotation()  # p_H = R_RH^T p_R, as rows
    if rng is None:
        return p_h
    return p_h @ _rotation(rng).T + rng.normal(scale=0.1, size=3)


def posture_landmarks(chains, q: np.ndarray, scaling: float = 1.6, rng=None) -> np.ndarray:
    """Landmarks whose scaled fingertip and intermediate vectors are exactly the Allegro's at q."""
    pts = AllegroKinematics(chains).points(q)
    p = np.zeros((21, 3))
    # Palm points that make the hand frame H coincide with R's axes (MCPs in the plane x_R = 0).
    p[9] = (0.0, 0.0, 0.06)
    p[5] = (0.0, 0.02, 0.058)
    p[13] = (0.0, -0.02, 0.058)
    p[17] = (0.0, -0.04, 0.05)
    p[1], p[2] = (0.01, 0.02, 0.02), (0.02, 0.03, 0.04)
    for mcp, pip in ((5, 6), (9, 10), (13, 14), (17, 18)):
        p[pip] = p[mcp] + (0.01, 0.0, 0.02)
    p[19], p[20] = p[18] + (0.01, 0.0, 0.02), p[18] + (0.02, 0.0, 0.04)
    for c in range(4):
        p[HUMAN_TIPS[c]] = pts[c, P_TIP] / scaling
        p[HUMAN_MIDS[c]] = pts[c, P_MID] / scaling
    return landmarks_from_robot(p, rng)


# The PIP of each finger and the thumb's MCP (joint_14), whose "elbow" branch the points leave open.
BRANCH_JOINTS = [2, 6, 10, 14]


def clear_random_posture(chains, rng, margin: float = 0.006, inset: float = 0.15) -> np.ndarray:
    """Random collision-free posture inside the limits, the branch joints flexed by >= 0.3 rad.

    Tip and intermediate points fix a chain up to the two "elbow" branches of its middle joint (flexed or
    hyperextended by the same angle); with the branch joint flexed by 0.3 rad the mirror branch is beyond
    its lower limit (-0.17 / -0.19 rad), so the posture is the only solution within the limits.
    """
    rt = _retargeter(chains)
    lower = chains.lower + inset
    lower[BRANCH_JOINTS] = 0.3
    while True:
        q = rng.uniform(lower, chains.upper - inset)
        if rt.collision_clearance(q).min() > margin:
            return q


def real_frames(n: int) -> np.ndarray:
    """World landmarks of the detected frames among the real video's first n: from the npz that
    $SYNTELEOP_VIDEO_LANDMARKS names (synteleop angles VIDEO --save-landmarks PATH), else tracked now."""
    from synteleop.tracking import TrackResult, track_video

    path = os.environ.get("SYNTELEOP_VIDEO_LANDMARKS")
    if path and os.path.exists(path):
        track = TrackResult.load(path)
        return track.world[:n][track.detected[:n]]
    track = track_video(require_shared("media/human_hand_video.mp4"), max_frames=n)
    return track.world[track.detected]


# Kinematics ------------------------------------------------------------------------------------------


def test_numpy_forward_kinematics_matches_drake(chains):
    from pydrake.multibody.plant import MultibodyPlant

    from synteleop.drake_models import ALLEGRO_RIGHT_SDF, make_parser

    plant = MultibodyPlant(0.0)
    make_parser(plant).AddModels(url=ALLEGRO_RIGHT_SDF)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("hand_root"))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    root = plant.GetFrameByName("hand_root")
    kin = AllegroKinematics(chains)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(chains.lower, chains.upper)
        for i in range(16):
            plant.GetJointByName(f"joint_{i}").set_angle(context, q[i])
        ours = kin.points(q)
        for c in range(4):
            for p, link in enumerate(chains.point_link):
                frame = plant.GetJointByName(f"joint_{4 * c + link}").frame_on_child()
                drake = plant.CalcPointsPositions(context, frame, chains.points[c, p][:, None], root)[:, 0]
                assert np.abs(drake - ours[c, p]).max() < 1e-9


def test_fingertips_are_the_tip_spheres_distal_ends(chains):
    # dex-urdf's link_*_tip frames sit 0.0387 m (fingers) and 0.0543 m (thumb) from the distal joint.
    assert np.allclose(chains.points[:3, P_TIP], (0.0, 0.0, 0.0387), atol=1e-9)
    assert np.allclose(chains.points[THUMB, P_TIP], (0.0, 0.0, 0.0543), atol=1e-9)
    assert np.allclose(chains.radii[:, P_SPHERE], 0.012)


def test_jacobians_match_finite_differences(chains):
    kin = AllegroKinematics(chains)
    q = np.random.default_rng(2).uniform(chains.lower, chains.upper)
    _, J = kin.points_and_jacobians(q)
    J = J.reshape(-1, 3, 16)
    h = 1e-6
    for j in range(16):
        dq = np.zeros(16)
        dq[j] = h
        numeric = (kin.points(q + dq) - kin.points(q - dq)).reshape(-1, 3) / (2 * h)
        assert np.abs(J[:, :, j] - numeric).max() < 1e-7


def test_kernel_kinematics_match_the_numpy_kinematics(chains):
    # The compiled solver's points and Jacobian columns w_k x (p - o_k) of every point, against AllegroKinematics.
    rt = _retargeter(chains)
    kin = rt.kin
    model = rt._model
    n = kin.num_points
    P, O, W = np.empty((4, n, 3)), np.empty((4, 4, 3)), np.empty((4, 4, 3))
    cols = np.empty((4, 3))
    rng = np.random.default_rng(13)
    for _ in range(10):
        q = rng.uniform(chains.lower, chains.upper)
        pts, J = kin.points_and_jacobians(q)
        J = J.reshape(4, n, 3, 16)
        kernel.forward(q, *model[:5], P, O, W)
        assert np.abs(P - pts.reshape(4, n, 3)).max() < 1e-12
        for c in range(4):
            for i in range(n):
                kernel.point_jacobian(P, O, W, c, i, chains.point_link[i], cols)
                assert np.abs(cols.T - J[c, i, :, 4 * c : 4 * c + 4]).max() < 1e-12


@pytest.mark.parametrize(
    "fields",
    [{}, {"intermediate_weight": 0.7}, {"method": "dexpilot", "pair_weight": 0.2}],
    ids=["vector", "intermediate", "dexpilot"],
)
def test_newton_hessian_and_gradient_match_finite_differences(chains, fields):
    # Half gradient and half Hessian of E (no distance rows active: margin and penalty off, pinch off).
    rt = _retargeter(chains, collision_weight=0.0, collision_margin_m=0.0, **fields)
    rng = np.random.default_rng(11)
    for _ in range(3):
        hp = human_points(posture_landmarks(chains, rng.uniform(chains.lower, chains.upper), scaling=1.3))
        frame = rt.targets(hp)
        q = rng.uniform(chains.lower + 0.1, chains.upper - 0.1)
        q_prev = q + rng.normal(scale=0.05, size=16)

        def half_cost(x, frame=frame, q_prev=q_prev):
            return 0.5 * rt.evaluate(x, frame, q_prev)[0]

        _, H, _, g, coupled, _ = rt.evaluate(q, frame, q_prev)
        assert coupled == ("pair_weight" in fields)
        h = 1e-5
        eye = np.eye(16) * h
        g_num = np.array([(half_cost(q + e) - half_cost(q - e)) / (2 * h) for e in eye])
        H_num = np.array(
            [
                [
                    (half_cost(q + a + b) - half_cost(q + a - b) - half_cost(q - a + b) + half_cost(q - a - b))
                    / (4 * h * h)
                    for b in eye
                ]
                for a in eye
            ]
        )
        assert np.abs(g - g_num).max() < 1e-5 * np.abs(g_num).max()
        # The smoothness term's Hessian (smooth_weight I) is in the damping, not in H.
        H_num -= rt.config.smooth_weight * np.eye(16)
        assert np.abs(H - H_num).max() < 1e-4 * np.abs(H_num).max()


def test_huber_cost_and_its_reweighted_gradient_agree(chains):
    # Huber rows are solved by reweighting; the cost E is the Huber function, whose half gradient is the
    # reweighted residuals' J^T e (the Hessian is the reweighted Gauss-Newton one, not E's).
    delta = 0.01
    rt = _retargeter(chains, collision_weight=0.0, collision_margin_m=0.0, huber_delta_m=delta, newton=False)
    plain = _retargeter(chains, collision_weight=0.0, collision_margin_m=0.0, newton=False)
    rng = np.random.default_rng(18)
    for _ in range(3):
        hp = human_points(posture_landmarks(chains, rng.uniform(chains.lower, chains.upper), scaling=1.3))
        frame = rt.targets(hp)
        q = rng.uniform(chains.lower + 0.1, chains.upper - 0.1)
        r = np.linalg.norm(rt.kin.points(q)[:, P_TIP] - frame[0][:, 0], axis=1)
        assert (r > delta).any() and rt.evaluate(q, frame)[0] == pytest.approx(
            np.where(r <= delta, r**2, 2 * delta * r - delta**2).sum(), rel=1e-12
        )
        assert plain.evaluate(q, frame)[0] == pytest.approx((r**2).sum(), rel=1e-12)
        g = rt.evaluate(q, frame)[3]
        h = 1e-6
        g_num = np.array(
            [(rt.evaluate(q + e, frame)[0] - rt.evaluate(q - e, frame)[0]) / (4 * h) for e in np.eye(16) * h]
        )
        assert np.abs(g - g_num).max() < 1e-5 * np.abs(g_num).max()


def test_non_finite_human_points_raise_and_keep_the_previous_solution(chains):
    rt = _retargeter(chains)
    rng = np.random.default_rng(19)
    q = rt(posture_landmarks(chains, rng.uniform(chains.lower, chains.upper)))
    hp = human_points(posture_landmarks(chains, rng.uniform(chains.lower, chains.upper)))
    hp[8, 1] = np.nan
    with pytest.raises(InvalidLandmarksError):
        rt.solve(hp)
    with pytest.raises(InvalidLandmarksError):
        rt.solve(np.zeros((20, 3)))
    assert np.array_equal(rt.q_prev, q)


def test_gradient_with_pinch_and_collision_rows_matches_finite_differences(chains):
    # The distance rows (pinch, collision penalty) enter the Hessian as Gauss-Newton terms; the gradient is exact.
    rt = _retargeter(chains, pinch_weight=2.0)
    rng = np.random.default_rng(14)
    checked = 0
    while checked < 3:
        q = rng.uniform(chains.lower, chains.upper)
        clear = rt.collision_clearance(q) - rt.config.collision_margin_m
        if not (clear.min() > 0 and (clear < kernel.PENALTY_BUFFER_M).any()):
            continue  # want pairs inside the penalty buffer, none inside the margin
        hp = human_points(posture_landmarks(chains, q))
        hp[HUMAN_TIPS[0]] = hp[HUMAN_TIPS[THUMB]] + 0.01  # a closing human pinch
        frame = rt.targets(hp)
        assert frame[4].size > 0
        _, _, _, g, coupled, violated = rt.evaluate(q, frame)
        assert coupled and not violated
        h = 1e-7
        g_num = np.array(
            [(rt.evaluate(q + e, frame)[0] - rt.evaluate(q - e, frame)[0]) / (4 * h) for e in np.eye(16) * h]
        )
        assert np.abs(g - g_num).max() < 1e-4 * np.abs(g_num).max()
        checked += 1


def _projected_newton_reference(H, g, shift, q, lower, upper):
    """numpy reference: (H + shift I) x = -g over the free joints; a joint at a bound is frozen if its gradient
    points outwards, then (up to three rounds) if its step does."""
    side = (q >= upper).astype(float) - (q <= lower)
    frozen = side * g < 0
    for _ in range(3):
        x = np.zeros(16)
        free = np.flatnonzero(~frozen)
        if free.size:
            x[free] = np.linalg.solve((H + shift * np.eye(16))[np.ix_(free, free)], -g[free])
        out = (side * x > 0) & ~frozen
        if not out.any():
            break
        frozen |= out
    return x


def test_block_and_dense_steps_are_the_projected_newton_step(chains):
    # Where every chain block is positive definite the closed-form 4 x 4 solves give the 16 x 16 step, with the
    # same joints frozen at the bounds; the dense solve (coupled frames) gives it too.
    rt = _retargeter(chains, collision_weight=0.0, collision_margin_m=0.0)
    rng = np.random.default_rng(12)
    checked = 0
    x_block, x_dense = np.empty(16), np.empty(16)
    while checked < 10:
        hp = human_points(posture_landmarks(chains, rng.uniform(chains.lower, chains.upper)))
        q = np.clip(rng.uniform(chains.lower - 0.3, chains.upper + 0.3), chains.lower, chains.upper)
        _, H, H_gn, g, coupled, _ = rt.evaluate(q, rt.targets(hp))
        assert not coupled
        shift = 1e-3
        if np.linalg.eigvalsh(H + shift * np.eye(16)).min() <= 0:
            continue
        checked += 1
        reference = _projected_newton_reference(H, g, shift, q, chains.lower, chains.upper)
        kernel.block_step(q, H, H_gn, g, shift, chains.lower, chains.upper, x_block)
        kernel.dense_step(q, H.copy(), g, shift, chains.lower, chains.upper, x_dense)
        assert np.abs(x_block - reference).max() < 1e-9
        assert np.abs(x_dense - reference).max() < 1e-9


def test_block_step_falls_back_to_gauss_newton_on_an_indefinite_block(chains):
    # Far from the targets the Newton block can be indefinite; the step is then the Gauss-Newton block's.
    rt = _retargeter(chains, collision_weight=0.0, collision_margin_m=0.0)
    rng = np.random.default_rng(15)
    lower, upper = chains.lower - 1.0, chains.upper + 1.0  # no joint at a bound
    x = np.empty(16)
    for _ in range(200):
        hp = human_points(posture_landmarks(chains, rng.uniform(chains.lower, chains.upper)))
        q = rng.uniform(chains.lower, chains.upper)
        _, H, H_gn, g, _, _ = rt.evaluate(q, rt.targets(hp))
        shift = 1e-4
        bad = [c for c in range(4) if np.linalg.eigvalsh(H[4 * c : 4 * c + 4, 4 * c : 4 * c + 4]).min() + shift <= 0]
        if bad:
            break
    else:
        pytest.fail("no indefinite Newton block found")
    kernel.block_step(q, H, H_gn, g, shift, lower, upper, x)
    for c in range(4):
        s = slice(4 * c, 4 * c + 4)
        block = H_gn[s, s] if c in bad else H[s, s]
        assert np.abs(x[s] - np.linalg.solve(block + shift * np.eye(4), -g[s])).max() < 1e-9


# Recovery of known postures ---------------------------------------------------------------------------


def test_known_allegro_postures_are_recovered(chains):
    # Exact data (zero residual): fingertip and intermediate vectors fix all 4 joints of each chain. From a
    # cold start the damping decays and nothing pulls elsewhere, so the solver lands on the posture itself;
    # 1e-4 rad is two orders above the solver's step tolerance and far below any physical meaning.
    rt = _retargeter(
        chains, intermediate_weight=1.0, first_iterations=200, step_tolerance_rad=1e-9, gradient_tolerance=0.0
    )
    rng = np.random.default_rng(3)
    for _ in range(6):
        q_true = clear_random_posture(chains, rng)
        rt.reset()
        q = rt(posture_landmarks(chains, q_true, rng=rng), "right")
        assert np.abs(q - q_true).max() < 1e-4
        # Warm: the same frame again stays there.
        assert np.abs(rt(posture_landmarks(chains, q_true, rng=rng), "right") - q_true).max() < 1e-4


def test_left_hand_is_mirrored_onto_the_right_allegro(chains):
    rng = np.random.default_rng(4)
    q_true = clear_random_posture(chains, rng)
    lm = posture_landmarks(chains, q_true, rng=rng)
    right = _retargeter(chains, intermediate_weight=1.0)(lm, "right")
    left = _retargeter(chains, intermediate_weight=1.0)(mirror_x(lm), "left")
    assert np.abs(right - left).max() < 1e-9


def test_hand_frame_rotation_is_a_proper_rotation():
    R = robot_frame_rotation()
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    # fingers (+y_H) -> +z_R, palmar (+z_H) -> +x_R, radial/thumb side (+x_H) -> +y_R
    assert np.allclose(R @ (0, 1, 0), (0, 0, 1)) and np.allclose(R @ (0, 0, 1), (1, 0, 0))


# Terms ----------------------------------------------------------------------------------------------


def test_limits_are_respected(chains):
    rng = np.random.default_rng(5)
    lower = chains.lower + 0.2 * (chains.upper - chains.lower)
    upper = chains.upper - 0.2 * (chains.upper - chains.lower)
    for fields in ({}, {"method": "dexpilot", "pair_weight": 0.2, "pinch_weight": 2.0}, {"synergies": 2}):
        rt = VectorRetargeter(VectorRetargetConfig(**fields), lower, upper, chains=chains)
        for _ in range(20):
            q_true = rng.uniform(chains.lower, chains.upper)
            lm = posture_landmarks(chains, q_true, scaling=rng.uniform(0.5, 3.0), rng=rng)
            q = rt(lm, "right")
            assert np.all(q >= lower) and np.all(q <= upper)


def test_bigger_smoothness_weight_gives_a_smaller_change(chains):
    rng = np.random.default_rng(6)
    a = posture_landmarks(chains, clear_random_posture(chains, rng))
    b = posture_landmarks(chains, clear_random_posture(chains, rng))
    changes = []
    for weight in (1e-5, 1e-3, 1e-1):
        rt = _retargeter(chains, smooth_weight=weight, max_iterations=20, step_tolerance_rad=1e-8)
        qa = rt(a)
        changes.append(np.linalg.norm(rt(b) - qa))
    assert changes[0] > changes[1] > changes[2]


def _pinched_frame(chains, gap_m: float) -> np.ndarray:
    """A posture whose human thumb tip is gap_m from the index tip (unscaled), in R."""
    q = np.array(chains.lower + 0.5 * (chains.upper - chains.lower))
    lm = posture_landmarks(chains, q)
    hp = human_points(lm)
    direction = np.array([1.0, 0.0, 0.0])
    hp[4] = hp[8] + gap_m * direction
    return landmarks_from_robot(hp)


def _tip_sphere_distance(rt, q, finger: int = 0) -> float:
    pts = rt.kin.points(q)
    return float(np.linalg.norm(pts[THUMB, P_SPHERE] - pts[finger, P_SPHERE]))


def test_pinch_term_pulls_thumb_and_index_tips_together(chains):
    lm = _pinched_frame(chains, 0.01)  # well below pinch_on_m
    base = dict(method="dexpilot", pair_weight=0.2, first_iterations=100)
    without = _retargeter(chains, **base, pinch_weight=0.0)
    with_pinch = _retargeter(chains, **base, pinch_weight=2.0)
    d_without = _tip_sphere_distance(without, without(lm))
    d_with = _tip_sphere_distance(with_pinch, with_pinch(lm))
    assert d_with < d_without - 0.005
    # ... to touching (plus the margin), never through each other.
    floor = 2 * 0.012 + with_pinch.config.collision_margin_m
    assert floor - 1e-5 <= d_with < floor + 0.01


def test_pinch_is_off_when_the_human_tips_are_apart(chains):
    lm = _pinched_frame(chains, 0.08)  # beyond pinch_off_m
    base = dict(method="dexpilot", pair_weight=0.2, first_iterations=100)
    q0 = _retargeter(chains, **base, pinch_weight=0.0)(lm)
    q1 = _retargeter(chains, **base, pinch_weight=2.0)(lm)
    assert np.abs(q0 - q1).max() < 1e-9


def test_collision_margin_is_respected_when_the_targets_collide(chains):
    # Thumb tip target inside the index finger's middle link: the solution stops at the margin.
    rng = np.random.default_rng(7)
    for margin in (0.001, 0.005):
        rt = _retargeter(chains, collision_margin_m=margin, first_iterations=60)
        for _ in range(5):
            q_true = rng.uniform(chains.lower, chains.upper)
            pts = rt.kin.points(q_true)
            lm = posture_landmarks(chains, q_true)
            hp = human_points(lm)
            hp[4] = pts[0, 7] / 1.6  # a sphere centre of the index's middle link
            q = rt(landmarks_from_robot(hp))
            assert rt.collision_clearance(q).min() >= margin - 1e-5


def test_margin_corrections_clear_penetrating_postures(chains):
    # From postures where fingers overlap, the linearised corrections reach the margin within the limits; the
    # bisection fallback returns a clear point of the segment next to one that is not (its last halving).
    margin = 0.002
    rt = _retargeter(chains, collision_margin_m=margin)
    rng = np.random.default_rng(17)
    tol = 1e-6
    corrected = 0
    q_clear = clear_random_posture(chains, rng)
    while corrected < 10:
        q = rng.uniform(chains.lower, chains.upper)
        depth = -(rt.collision_clearance(q) - margin).min()
        if not 0.0005 < depth < 0.006:
            continue
        q_new, ok = kernel.enforce_margin(q, rt._model, rt.config.max_step_rad, 6, tol)
        if not ok:
            continue
        corrected += 1
        assert (rt.collision_clearance(q_new) >= margin - tol).all()
        assert np.all(q_new >= chains.lower) and np.all(q_new <= chains.upper)
        q_back = kernel.backtrack(q_clear, q, rt._model, 12, tol)
        t = np.linalg.norm(q_back - q_clear) / np.linalg.norm(q - q_clear)
        assert (rt.collision_clearance(q_back) >= margin - tol).all()
        assert np.abs(q_back - (q_clear + t * (q - q_clear))).max() < 1e-12  # on the segment
        beyond = q_clear + min(t + 2.0**-12, 1.0) * (q - q_clear)
        assert (rt.collision_clearance(beyond) < margin - tol).any()


def _margin_round_reference(rt, q, tol):
    """numpy reference of one correction round: the pairs within 2 tol of the margin or closer, joints at a
    bound that the correction pushes outwards held, least-norm step Ja^T (Ja Ja^T + 1e-10 I)^-1 e."""
    pts, JF = rt.kin.points_and_jacobians(q)
    ia, ib = rt._cia, rt._cib
    diff = pts[ia] - pts[ib]
    dist = np.linalg.norm(diff, axis=1)
    viol = rt._col_min - dist
    act = viol + 2 * tol > 0
    u = diff[act] / dist[act, None]
    Ja = np.einsum("ik,ikj->ij", u, (JF[ia[act]] - JF[ib[act]]).reshape(-1, 3, 16))
    grad = Ja.T @ np.maximum(viol[act], 0.0)
    d = q - 0.5 * (rt.lower + rt.upper)
    held = (np.abs(d) >= 0.5 * (rt.upper - rt.lower) - 1e-12) & (d * grad > 0)
    Ja[:, held] = 0.0
    step = Ja.T @ np.linalg.solve(Ja @ Ja.T + 1e-10 * np.eye(Ja.shape[0]), viol[act] + 2 * tol)
    largest = np.abs(step).max()
    if largest > rt.config.max_step_rad:
        step *= rt.config.max_step_rad / largest
    return np.clip(q + step, rt.lower, rt.upper), held


def test_margin_correction_round_matches_a_numpy_reference_at_the_bounds(chains):
    rt = _retargeter(chains, collision_margin_m=0.002)
    rng = np.random.default_rng(20)
    checked = held_seen = 0
    while checked < 10:
        q = rng.uniform(chains.lower, chains.upper)
        at = rng.random(16) < 0.4
        q[at] = np.where(rng.random(at.sum()) < 0.5, chains.lower[at], chains.upper[at])
        depth = -(rt.collision_clearance(q) - 0.002).min()
        if not 0.0005 < depth < 0.006:
            continue
        reference, held = _margin_round_reference(rt, q, 1e-6)
        ours, _ = kernel.enforce_margin(q, rt._model, rt.config.max_step_rad, 1, 1e-6)
        assert np.abs(ours - reference).max() < 1e-6
        checked += 1
        held_seen += held.any()
    assert held_seen > 0  # the held-joint rule was exercised


def test_collision_spheres_cover_the_drake_collision_boxes(chains):
    # Clear spheres mean clear finger geometry: Drake's signed distances between fingers are >= 0.
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from synteleop.drake_models import ALLEGRO_RIGHT_SDF, make_parser

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    make_parser(plant).AddModels(url=ALLEGRO_RIGHT_SDF)
    plant.WeldFrames(plant.world_frame(), plant.GetBodyByName("hand_root").body_frame())
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(context)
    finger = {}
    for c in range(4):
        for j in range(4):
            if c == THUMB and j == 0:
                continue  # the thumb's base box is not modelled
            for gid in plant.GetCollisionGeometriesForBody(plant.GetJointByName(f"joint_{4 * c + j}").child_body()):
                finger[gid] = c
    rt = _retargeter(chains, collision_margin_m=0.0)
    rng = np.random.default_rng(8)
    checked = 0
    while checked < 40:
        q = rng.uniform(chains.lower, chains.upper)
        if rt.collision_clearance(q).min() < 0:
            continue
        checked += 1
        for i in range(16):
            plant.GetJointByName(f"joint_{i}").set_angle(pc, q[i])
        query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.01):
            a, b = finger.get(pair.id_A), finger.get(pair.id_B)
            if a is not None and b is not None and a != b:
                assert pair.distance >= -1e-9


@pytest.mark.shared
def test_real_video_solutions_keep_the_margin(chains):
    frames = real_frames(200)
    for name in ("vector", "dexpilot"):
        rt = make_retargeter(name, chains.lower, chains.upper)
        margin = rt.config.collision_margin_m
        worst = min(rt.collision_clearance(rt(f)).min() for f in frames)
        assert worst >= margin - 1e-5


# Input, configs, synergies -----------------------------------------------------------------------------


def test_bad_input_raises(chains):
    rt = _retargeter(chains)
    good = posture_landmarks(chains, 0.5 * (chains.lower + chains.upper))
    nan = good.copy()
    nan[3, 1] = np.nan
    collinear = good.copy()
    collinear[5] = 0.5 * collinear[9]
    for bad in (nan, good[:20], good.ravel(), collinear, np.full((21, 3), np.inf), [["a"] * 3] * 21):
        with pytest.raises(InvalidLandmarksError):
            rt(bad, "right")
    with pytest.raises(ValueError):
        rt(good, "both")
    # A failed call leaves the warm start untouched.
    assert rt.q_prev is None


@pytest.mark.parametrize("name", ["vector", "dexpilot"])
def test_packaged_configs_load_strictly(name, tmp_path, chains):
    config = load_retarget_config(None, name)
    assert config.method == name
    rt = make_retargeter(name, chains.lower, chains.upper)
    assert rt.config == config
    from importlib import resources

    text = resources.files("synteleop.config").joinpath(f"retarget_{name}.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text + "no_such_key: 1\n")
    with pytest.raises(Exception, match="no_such_key"):
        load_retarget_config(str(bad))
    bad.write_text(text.replace(f"method: {name}", "method: nearest"))
    with pytest.raises(ValueError, match="method"):
        load_retarget_config(str(bad))


def test_factory_rejects_unknown_names(chains):
    with pytest.raises(ValueError):
        make_retargeter("direct", chains.lower, chains.upper)
    rt = make_retargeter("vector", chains.lower, chains.upper, synergies=2)
    assert rt.config.synergies == 2


def test_synergy_space_with_two_synergies(chains):
    rt = _retargeter(chains, synergies=2, intermediate_weight=1.0, first_iterations=200, step_tolerance_rad=1e-10)
    assert rt.basis.num_joints == 16 and rt.basis.provenance["name"] == "allegro_vector_real_video"
    V, mean = rt.basis.V[:, :2], rt.basis.mean
    rng = np.random.default_rng(9)
    recovered = 0
    for _ in range(20):
        c_true = rng.normal(scale=0.3, size=2)
        q_true = mean + V @ c_true
        if np.any(q_true <= chains.lower + 0.02) or np.any(q_true >= chains.upper - 0.02):
            continue
        rt.reset()
        q = rt(posture_landmarks(chains, q_true))
        assert rt.coefficients.shape == (2,)
        assert np.allclose(q, np.clip(mean + V @ rt.coefficients, chains.lower, chains.upper))
        assert np.abs(q - q_true).max() < 1e-4
        recovered += 1
    assert recovered >= 3


def test_bench_reports_a_skip_without_the_peer(chains, monkeypatch):
    from synteleop.tools.retarget_bench import retarget_vs_dex

    monkeypatch.setitem(sys.modules, "dex_retargeting", None)  # as in .venv, where the peer is not installed

    rng = np.random.default_rng(10)
    frames = np.array([posture_landmarks(chains, clear_random_posture(chains, rng), rng=rng) for _ in range(5)])
    result = retarget_vs_dex(frames, repeats=1, penetration=False)
    assert result["dex"].startswith("skipped: dex-retargeting not installed")
    # Our rows only: no peer rows, no ratios (timings are bench figures, not asserted).
    ours = ["ours_vector", "ours_dexpilot"] + [f"ours_vector_k{k}" for k in range(1, 5)]
    assert set(result) == {"frames", "frames_rejected_invalid", "scaling", "dex", *ours}
    assert result["frames"] == 5 and result["frames_rejected_invalid"] == 0
    for key in ours:
        assert set(result[key]) == {"median_ms", "p99_ms", "tip_vector_error_m"}, key
    # The frames are reachable Allegro postures: all 16 DOF fit their fingertip vectors to millimetres (measured
    # 1.3 mm vector, 4.9 mm DexPilot with its pinch term; the real video gives 39 mm), and k synergies no better.
    assert result["ours_vector"]["tip_vector_error_m"] < 0.003
    assert result["ours_dexpilot"]["tip_vector_error_m"] < 0.01
    for k in range(1, 5):
        assert result[f"ours_vector_k{k}"]["tip_vector_error_m"] > result["ours_vector"]["tip_vector_error_m"]


def test_config_dataclass_validates():
    with pytest.raises(ValueError):
        VectorRetargetConfig(scaling=0.0)
    with pytest.raises(ValueError):
        VectorRetargetConfig(pinch_on_m=0.06, pinch_off_m=0.05)
    config = dataclasses.replace(VectorRetargetConfig(), method="dexpilot")
    assert config.method == "dexpilot"


def test_warm_up_compiles_the_signatures_the_retargeter_uses(chains):
    # `make install` runs kernel.warm_up so that no process waits for numba; a call with other argument types
    # would compile a new specialisation (seconds) at run time.
    kernel.warm_up()
    entry_points = (kernel.solve, kernel.solve_synergy, kernel.frame_targets, kernel.enforce_margin)
    before = [len(f.signatures) for f in entry_points]
    rng = np.random.default_rng(16)
    for name, fields in (("vector", {}), ("dexpilot", {}), ("vector", {"synergies": 2})):
        rt = make_retargeter(name, chains.lower, chains.upper, **fields)
        for _ in range(3):
            rt(posture_landmarks(chains, rng.uniform(chains.lower, chains.upper), rng=rng))
    assert [len(f.signatures) for f in entry_points] == before
