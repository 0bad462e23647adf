"""The compiled hand math (synteleop/hand_kernel.py) against the numpy array code it replaced, bit for bit.

`_numpy_angles`, `_numpy_landmarks`, `_numpy_frame` and `_numpy_valid` are that array code as it was (git
8aab7f8: hand_angles._angles_in_hand_frame, the body of synthetic_hand.forward_kinematics,
hand_angles.hand_frame and check_landmarks), kept here as the
reference: the kernel claims the same operations in the same order, so every value must have the same bits,
for single frames and batches alike, on a host where numpy's sin, cos and atan2 are the C library's (as on
the AMD hosts the README's tables come from). Where numpy uses its own SIMD versions (AVX-512 builds), the
two can differ in the last bits: there each comparison runs to 1e-12 (rad or m) and its bits variant is
reported as skipped with that reason.
"""

import math

import numpy as np
import pytest

from synteleop import hand_kernel
from synteleop.hand_angles import (
    MIN_BONE_RATIO,
    MIN_PALM_WIDTH_RATIO,
    _angles_in_hand_frame,
    check_landmarks,
    hand_frame,
)
from synteleop.joints import JOINT_INDEX
from synteleop.landmarks import BONES, FINGER_CHAINS, THUMB, WRIST
from synteleop.synthetic_hand import (
    DEFAULT_GEOMETRY,
    HandGeometry,
    forward_kinematics,
    random_rotations,
    sample_postures,
)
from synteleop.vec3 import cross, dot, norm, unit

_MCP, _PIP, _DIP, _TIP = (np.array([c[k] for c in FINGER_CHAINS]) for k in range(4))


def _signed(u, v, axis):
    return np.arctan2(dot(cross(u, v), axis), dot(u, v))


def _numpy_angles(ph):
    z = np.zeros(ph.shape[:-2] + (3,))
    z[..., 2] = 1.0
    out = np.empty(ph.shape[:-2] + (20,))
    wrist = ph[..., WRIST : WRIST + 1, :]
    y_f = unit(ph[..., _MCP, :] - wrist)
    x_f = unit(cross(y_f, np.broadcast_to(z[..., None, :], y_f.shape)))
    z_f = cross(x_f, y_f)
    p, q, r = (ph[..., b, :] - ph[..., a, :] for a, b in ((_MCP, _PIP), (_PIP, _DIP), (_DIP, _TIP)))
    px, py = dot(p, x_f), dot(p, y_f)
    in_plane = np.hypot(px, py)
    cos_mcp = in_plane / norm(p)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis_proj = np.nan_to_num((py[..., None] * x_f - px[..., None] * y_f) / in_plane[..., None])
    p_hat, q_hat, r_hat = unit(p), unit(q), unit(r)
    hinge = cross(p_hat, q_hat) + cross(q_hat, r_hat)
    axis = (cos_mcp**2)[..., None] * axis_proj + norm(hinge)[..., None] * hinge
    axis = unit(axis - dot(axis, z_f)[..., None] * z_f)
    abd = np.arctan2(-dot(axis, y_f), dot(axis, x_f))
    rest = np.cos(abd)[..., None] * y_f + np.sin(abd)[..., None] * x_f
    fingers = np.stack([_signed(rest, p, axis), _signed(p, q, axis), _signed(q, r, axis), abd], axis=-1)
    out[..., 4:] = fingers.reshape(fingers.shape[:-2] + (16,))
    idx = ph[..., 5, :] - ph[..., WRIST, :]
    idx[..., 2] = 0.0
    y_t = unit(idx)
    x_t = unit(cross(y_t, z))
    m = ph[..., THUMB[1], :] - ph[..., THUMB[0], :]
    mx, my = dot(m, x_t), dot(m, y_t)
    out[..., 0] = np.arctan2(-mx, my)
    out[..., 1] = np.arctan2(m[..., 2], np.hypot(mx, my))
    m_hat = unit(m)
    z_t = cross(unit(cross(m_hat, z)), m_hat)
    prox = ph[..., THUMB[2], :] - ph[..., THUMB[1], :]
    dist = ph[..., THUMB[3], :] - ph[..., THUMB[2], :]
    out[..., 2] = _signed(m, prox, z_t)
    out[..., 3] = _signed(prox, dist, z_t)
    return out


def _rotate(u, axis, angle):
    return u * np.cos(angle)[..., None] + cross(axis, u) * np.sin(angle)[..., None]


def _numpy_landmarks(q, geometry=DEFAULT_GEOMETRY):
    batch = q.shape[:-1]
    z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), batch + (3,))
    palm = geometry.palm_points()
    finger_bones, thumb_bones = geometry.bone_lengths()
    out = np.zeros(batch + (21, 3))
    out[..., WRIST, :] = palm[0]
    out[..., THUMB[0], :] = palm[1]
    for f, chain in enumerate(FINGER_CHAINS):
        mcp, pip, dip, abd = (q[..., 4 + 4 * f + k] for k in range(4))
        mcp_point = palm[2 + f]
        y_f = np.broadcast_to(unit(mcp_point - palm[0]), batch + (3,))
        x_f = unit(cross(y_f, z))
        z_f = cross(x_f, y_f)
        ca, sa, cm, sm = np.cos(abd), np.sin(abd), np.cos(mcp), np.sin(mcp)
        p = (sa * cm)[..., None] * x_f + (ca * cm)[..., None] * y_f + sm[..., None] * z_f
        axis = ca[..., None] * x_f - sa[..., None] * y_f
        out[..., chain[0], :] = mcp_point
        out[..., chain[1], :] = mcp_point + finger_bones[f, 0] * p
        out[..., chain[2], :] = out[..., chain[1], :] + finger_bones[f, 1] * _rotate(p, axis, pip)
        out[..., chain[3], :] = out[..., chain[2], :] + finger_bones[f, 2] * _rotate(p, axis, pip + dip)
    rot, abd = q[..., JOINT_INDEX["thumb_cmc_rotation"]], q[..., JOINT_INDEX["thumb_cmc_abduction"]]
    t_mcp, t_ip = q[..., JOINT_INDEX["thumb_mcp"]], q[..., JOINT_INDEX["thumb_ip"]]
    y_t = np.broadcast_to(unit(palm[2] * np.array([1.0, 1.0, 0.0]) - palm[0]), batch + (3,))
    x_t = unit(cross(y_t, z))
    m = (-np.sin(rot) * np.cos(abd))[..., None] * x_t + (np.cos(rot) * np.cos(abd))[..., None] * y_t
    m = m + np.sin(abd)[..., None] * z
    z_t = cross(unit(cross(m, z)), m)
    out[..., THUMB[1], :] = palm[1] + thumb_bones[0] * m
    out[..., THUMB[2], :] = out[..., THUMB[1], :] + thumb_bones[1] * _rotate(m, z_t, t_mcp)
    out[..., THUMB[3], :] = out[..., THUMB[2], :] + thumb_bones[2] * _rotate(m, z_t, t_mcp + t_ip)
    return out


def _numpy_frame(points):
    y = unit(points[..., 9, :] - points[..., WRIST, :])
    x = points[..., 5, :] - points[..., 9, :]
    x = unit(x - dot(x, y)[..., None] * y)
    return np.stack([x, y, cross(x, y)], axis=-1)


def _numpy_valid(points):
    parent, child = np.array([a for a, _ in BONES]), np.array([b for _, b in BONES])
    finite = np.isfinite(points).all(axis=(-1, -2))
    safe = np.where(finite[..., None, None], points, 0.0)
    y = safe[..., 9, :] - safe[..., WRIST, :]
    length = norm(y)
    with np.errstate(invalid="ignore", divide="ignore"):
        y_hat = y / length[..., None]
        x = safe[..., 5, :] - safe[..., 9, :]
        width = norm(x - dot(x, y_hat)[..., None] * y_hat)
        bones = norm(safe[..., child, :] - safe[..., parent, :]).min(axis=-1)
        ok = (length > 0) & (width > MIN_PALM_WIDTH_RATIO * length) & (bones > MIN_BONE_RATIO * length)
    return finite & ok


def _landmarks(n: int, noise_m: float, seed: int) -> np.ndarray:
    """Valid landmarks (m, 21, 3) in H: rendered postures (random rotations, noise), then their hand frame."""
    rng = np.random.default_rng(seed)
    points = forward_kinematics(sample_postures(rng, n), rotation=random_rotations(rng, n))
    points = points + rng.normal(scale=noise_m, size=points.shape)
    points = points[check_landmarks(points)]
    return np.einsum("nki,nij->nkj", points - points[:, WRIST : WRIST + 1], hand_frame(points))


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def _numpy_is_the_c_library() -> bool:
    """Whether this host's numpy sin, cos and atan2 give the C library's (Python math's) bits, at the array
    lengths the reference uses and beyond."""
    rng = np.random.default_rng(7)
    x, y = rng.normal(scale=3.0, size=1000), rng.normal(size=1000)
    for n in (1, 3, 4, 5, 8, 16, 1000):
        a, b = x[:n], y[:n]
        for got, want in ((np.sin(a), map(math.sin, a)), (np.cos(a), map(math.cos, a)),
                          (np.arctan2(a, b), map(math.atan2, a, b))):  # fmt: skip
            if not np.array_equal(got, np.fromiter(want, float, n)):
                return False
    return True


NUMPY_IS_LIBM = _numpy_is_the_c_library()
CLOSE = 1e-12  # rad or m, where the bits may differ


@pytest.fixture(params=["bits", "close"])
def agree(request):
    """agree(got, want): the same bits ("bits"; skipped where numpy is not the C library) or within CLOSE."""
    if request.param == "bits":
        if not NUMPY_IS_LIBM:
            pytest.skip("this host's numpy sin/cos/atan2 are not the C library's: bits compared only to 1e-12")
        return _same_bits
    return lambda got, want: got.shape == want.shape and np.allclose(got, want, rtol=0.0, atol=CLOSE)


@pytest.mark.parametrize("noise_m", [0.0, 0.002, 0.02])
def test_single_frames_agree_with_the_array_code(noise_m, agree):
    ph = _landmarks(400, noise_m, seed=1)
    assert len(ph) > 300
    mismatched = [i for i, frame in enumerate(ph) if not agree(_angles_in_hand_frame(frame), _numpy_angles(frame))]
    assert mismatched == []


def test_batches_agree_with_the_array_code_and_keep_their_shape(agree):
    ph = _landmarks(300, 0.005, seed=2)
    assert agree(_angles_in_hand_frame(ph), _numpy_angles(ph))
    grid = ph[:24].reshape(4, 6, 21, 3)
    assert agree(_angles_in_hand_frame(grid), _numpy_angles(grid))


def test_a_straight_finger_over_its_mcp_takes_the_hinge_axis_like_the_array_code(agree):
    # p along the palm normal: no projection on the palm (0 / 0 -> 0 in both), the hinge alone gives the axis.
    ph = _landmarks(20, 0.0, seed=3)
    for index, chain in ((0, FINGER_CHAINS[0]), (1, FINGER_CHAINS[1])):
        frame = ph[index].copy()
        frame[chain[0], 2] = 0.0  # the MCP in the palm plane: y_f has no z, so p . y_f = p . x_f = 0 exactly
        frame[chain[1]] = frame[chain[0]] + np.array([0.0, 0.0, 0.03])
        got, want = _angles_in_hand_frame(frame), _numpy_angles(frame)
        assert np.isfinite(got).all()
        assert agree(got, want)


def test_division_by_zero_follows_ieee_not_python():
    # Degenerate input never reaches the kernel (check_landmarks), but if it did it must not raise.
    out = np.empty(20)
    hand_kernel.angles(np.zeros((21, 3)), out)
    assert np.isnan(out).all()


@pytest.mark.parametrize(
    "geometry", [DEFAULT_GEOMETRY, HandGeometry(hand_length=0.16, finger_fan=(0.2, 0.05, -0.1, -0.3))]
)
def test_forward_kinematics_agrees_with_the_array_code(geometry, agree):
    rng = np.random.default_rng(4)
    q = np.concatenate([sample_postures(rng, 300), rng.normal(scale=2.0, size=(100, 20))])
    singles = [
        i for i, row in enumerate(q) if not agree(forward_kinematics(row, geometry), _numpy_landmarks(row, geometry))
    ]
    assert singles == []
    assert agree(forward_kinematics(q, geometry), _numpy_landmarks(q, geometry))
    grid = q[:24].reshape(3, 8, 20)
    assert agree(forward_kinematics(grid, geometry), _numpy_landmarks(grid, geometry))


def _frames_and_edge_cases(seed: int) -> np.ndarray:
    """Rendered frames (rotated, noisy) plus the degenerate ones check_landmarks must reject: NaN, inf, a
    collinear palm, a zero-length bone, all at the same point; and frames right at the palm-width threshold."""
    rng = np.random.default_rng(seed)
    points = forward_kinematics(sample_postures(rng, 200), rotation=random_rotations(rng, 200))
    points = points + rng.normal(scale=0.003, size=points.shape)
    bad = points[:6].copy()
    bad[0, 3, 1] = np.nan
    bad[1, 7, 2] = np.inf
    bad[2, 5] = 0.5 * (bad[2, WRIST] + bad[2, 9])  # index MCP on the wrist-middle MCP line
    bad[3, 8] = bad[3, 7]  # a zero-length bone
    bad[4] = 0.0
    edge = points[6:40].copy()
    line = edge[:, 9] - edge[:, WRIST]
    side = np.cross(line, rng.normal(size=line.shape))
    side /= np.linalg.norm(side, axis=-1, keepdims=True)
    ratio = MIN_PALM_WIDTH_RATIO * (1.0 + rng.normal(scale=1e-3, size=(len(edge), 1)))
    edge[:, 5] = edge[:, 9] - 0.3 * line + ratio * np.linalg.norm(line, axis=-1, keepdims=True) * side
    return np.concatenate([points, bad, edge])


def test_check_landmarks_and_hand_frame_have_the_array_codes_results():
    # Only products, sums, quotients and square roots (correctly rounded everywhere): the same bits on any host.
    points = _frames_and_edge_cases(5)
    want = _numpy_valid(points)
    assert not want[200:205].any() and want[:200].all() and 0 < want[206:].sum() < len(want) - 206
    assert np.array_equal(check_landmarks(points), want)
    assert [bool(check_landmarks(p)) for p in points] == list(want)
    good = points[want]
    assert _same_bits(hand_frame(good), _numpy_frame(good))
    assert all(_same_bits(hand_frame(p), _numpy_frame(p)) for p in good)
    grid = good[:12].reshape(3, 4, 21, 3)
    assert _same_bits(hand_frame(grid), _numpy_frame(grid))
    assert np.array_equal(check_landmarks(points[:12].reshape(3, 4, 21, 3)), want[:12].reshape(3, 4))
