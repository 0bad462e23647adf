"""The compiled per-frame hand math (numba, float64 scalar loops): landmarks -> angles and back.

`angles(ph, out)` fills the 20 angles [rad, HUMAN_JOINT_NAMES order] of one
frame of right-hand landmarks ph (21, 3) already expressed in the hand frame
H (the method and frames: `hand_angles`' module docstring). `angles_batch`
does the same for (n, 21, 3). `landmarks(q, palm, finger_bones,
thumb_bones, out)` is `synthetic_hand.forward_kinematics` in H: the 21
landmarks [m] of the right hand with angles q (20,) [rad] and that
geometry; `landmarks_batch` for (n, 20). `hand_frame` and `valid` are
`hand_angles.hand_frame` and `check_landmarks` for one frame (21, 3), with
their `_batch` forms.

Every value is computed with the operations, and in the order, of the numpy
array code these replace: products and differences per component, sums over
x, y, z from left to right, then sqrt, atan2, hypot, sin and cos from the C
library, with IEEE division (numba's numpy error model: x / 0 is inf or NaN,
not an exception) and no fused multiply-adds (no fastmath). Where numpy's
sin, cos and atan2 are also the C library's (this project's AMD hosts) the
results are bit-identical to that array code; a numpy built with its own
AVX-512 versions can differ in the last bits (tests/test_hand_kernel.py keeps
the array code as the reference and checks which case a host is). A call
costs a few microseconds against ~0.6 ms (angles) and ~1 ms (landmarks) for
the array code, whose time went into numpy's per-call overhead on arrays of
three numbers.
"""

import math

import numpy as np
from numba import njit

from .landmarks import BONES, FINGER_CHAINS, THUMB, WRIST

_CACHE = True
_CHAINS = np.array(FINGER_CHAINS, dtype=np.int64)  # (4, 4): MCP, PIP, DIP, tip of index..little
_THUMB = np.array(THUMB, dtype=np.int64)
_Z = np.array([0.0, 0.0, 1.0])
_BONES = np.array(BONES, dtype=np.int64)  # (20, 2): parent, child landmark


@njit(cache=_CACHE, error_model="numpy")
def _sub(a, b):
    return np.array([a[0] - b[0], a[1] - b[1], a[2] - b[2]])


@njit(cache=_CACHE, error_model="numpy")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=_CACHE, error_model="numpy")
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=_CACHE, error_model="numpy")
def _norm(v):
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


@njit(cache=_CACHE, error_model="numpy")
def _unit(v):
    n = _norm(v)
    return np.array([v[0] / n, v[1] / n, v[2] / n])


@njit(cache=_CACHE, error_model="numpy")
def _signed_angle(u, v, axis):
    """Angle from u to v about `axis` [rad, right-hand rule]."""
    return math.atan2(_dot(_cross(u, v), axis), _dot(u, v))


@njit(cache=_CACHE, error_model="numpy")
def _finite(x):
    """numpy.nan_to_num of one float: NaN -> 0, +-inf -> the largest finite float of its sign."""
    if math.isnan(x):
        return 0.0
    if math.isinf(x):
        return 1.7976931348623157e308 if x > 0 else -1.7976931348623157e308
    return x


@njit(cache=_CACHE, error_model="numpy")
def hand_frame(points, R):
    """R (3, 3) <- the hand frame H in the landmarks' frame (columns x, y, z) of one frame points (21, 3)."""
    y = _unit(_sub(points[9], points[WRIST]))
    x = _sub(points[5], points[9])
    along = _dot(x, y)
    x = _unit(np.array([x[0] - along * y[0], x[1] - along * y[1], x[2] - along * y[2]]))
    z = _cross(x, y)
    for k in range(3):
        R[k, 0], R[k, 1], R[k, 2] = x[k], y[k], z[k]


@njit(cache=_CACHE, error_model="numpy")
def hand_frame_batch(points, R):
    """R (n, 3, 3) <- `hand_frame` of each frame of points (n, 21, 3)."""
    for i in range(points.shape[0]):
        hand_frame(points[i], R[i])


@njit(cache=_CACHE, error_model="numpy")
def valid(points, min_width_ratio, min_bone_ratio):
    """Whether one frame points (21, 3) gives angles: finite; the index MCP off the wrist-middle MCP line by
    more than min_width_ratio, and every bone longer than min_bone_ratio, of the wrist-middle MCP length."""
    for i in range(points.shape[0]):
        for k in range(3):
            if not math.isfinite(points[i, k]):
                return False
    y = _sub(points[9], points[WRIST])
    length = _norm(y)
    y_hat = np.array([y[0] / length, y[1] / length, y[2] / length])
    x = _sub(points[5], points[9])
    along = _dot(x, y_hat)
    width = _norm(np.array([x[0] - along * y_hat[0], x[1] - along * y_hat[1], x[2] - along * y_hat[2]]))
    bones = math.inf
    for b in range(_BONES.shape[0]):
        bones = min(bones, _norm(_sub(points[_BONES[b, 1]], points[_BONES[b, 0]])))
    return length > 0 and width > min_width_ratio * length and bones > min_bone_ratio * length


@njit(cache=_CACHE, error_model="numpy")
def valid_batch(points, min_width_ratio, min_bone_ratio, out):
    """out (n,) <- `valid` of each frame of points (n, 21, 3)."""
    for i in range(points.shape[0]):
        out[i] = valid(points[i], min_width_ratio, min_bone_ratio)


@njit(cache=_CACHE, error_model="numpy")
def _finger(ph, chain, z):
    """(MCP, PIP, DIP, abduction) [rad] of one finger (chain: landmark indices MCP, PIP, DIP, tip)."""
    y_f = _unit(_sub(ph[chain[0]], ph[WRIST]))
    x_f = _unit(_cross(y_f, z))
    z_f = _cross(x_f, y_f)
    p = _sub(ph[chain[1]], ph[chain[0]])
    q = _sub(ph[chain[2]], ph[chain[1]])
    r = _sub(ph[chain[3]], ph[chain[2]])
    px, py = _dot(p, x_f), _dot(p, y_f)
    in_plane = np.hypot(px, py)
    cos_mcp = in_plane / _norm(p)
    # The flexion axis, fused from two estimates weighted by how well each is determined: the proximal
    # phalanx projected on the palm (good while the MCP is extended, weight cos^2 MCP) and the hinge axis of
    # the PIP and DIP (good once they bend: p x q + q x r has length ~ sin PIP + sin DIP).
    axis_proj = np.empty(3)
    for k in range(3):
        axis_proj[k] = _finite((py * x_f[k] - px * y_f[k]) / in_plane)
    p_hat, q_hat, r_hat = _unit(p), _unit(q), _unit(r)
    c1, c2 = _cross(p_hat, q_hat), _cross(q_hat, r_hat)
    hinge = np.array([c1[0] + c2[0], c1[1] + c2[1], c1[2] + c2[2]])
    w_proj, w_hinge = cos_mcp * cos_mcp, _norm(hinge)
    axis = np.empty(3)
    for k in range(3):
        axis[k] = w_proj * axis_proj[k] + w_hinge * hinge[k]
    along = _dot(axis, z_f)
    for k in range(3):
        axis[k] = axis[k] - along * z_f[k]
    axis = _unit(axis)
    abd = math.atan2(-_dot(axis, y_f), _dot(axis, x_f))  # radial +
    c, s = math.cos(abd), math.sin(abd)
    rest = np.array([c * y_f[0] + s * x_f[0], c * y_f[1] + s * x_f[1], c * y_f[2] + s * x_f[2]])
    return _signed_angle(rest, p, axis), _signed_angle(p, q, axis), _signed_angle(q, r, axis), abd


@njit(cache=_CACHE, error_model="numpy")
def angles(ph, out):
    """out (20,) [rad] <- the angles of one frame ph (21, 3) of valid right-hand landmarks in H [m]."""
    z = _Z
    for f in range(4):
        mcp, pip, dip, abd = _finger(ph, _CHAINS[f], z)
        out[4 + 4 * f] = mcp
        out[5 + 4 * f] = pip
        out[6 + 4 * f] = dip
        out[7 + 4 * f] = abd
    idx = _sub(ph[5], ph[WRIST])
    idx[2] = 0.0
    y_t = _unit(idx)
    x_t = _unit(_cross(y_t, z))
    m = _sub(ph[_THUMB[1]], ph[_THUMB[0]])
    mx, my, mz = _dot(m, x_t), _dot(m, y_t), m[2]
    out[0] = math.atan2(-mx, my)  # CMC rotation (across the palm)
    out[1] = math.atan2(mz, np.hypot(mx, my))  # CMC palmar abduction
    m_hat = _unit(m)
    z_t = _cross(_unit(_cross(m_hat, z)), m_hat)
    prox = _sub(ph[_THUMB[2]], ph[_THUMB[1]])
    dist = _sub(ph[_THUMB[3]], ph[_THUMB[2]])
    out[2] = _signed_angle(m, prox, z_t)
    out[3] = _signed_angle(prox, dist, z_t)


@njit(cache=_CACHE, error_model="numpy")
def angles_batch(ph, out):
    """out (n, 20) [rad] <- `angles` of each frame of ph (n, 21, 3)."""
    for i in range(ph.shape[0]):
        angles(ph[i], out[i])


@njit(cache=_CACHE, error_model="numpy")
def _rotate(u, axis, angle):
    """u rotated by `angle` [rad] about the unit `axis` (u perpendicular to it)."""
    c, s = math.cos(angle), math.sin(angle)
    a = _cross(axis, u)
    return np.array([u[0] * c + a[0] * s, u[1] * c + a[1] * s, u[2] * c + a[2] * s])


@njit(cache=_CACHE, error_model="numpy")
def _chain(out, start, steps, lengths, directions):
    """out[chain] <- start, then each next point the previous one plus length x direction."""
    for k in range(3):
        out[steps[0], k] = start[k]
    for b in range(3):
        for k in range(3):
            out[steps[b + 1], k] = out[steps[b], k] + lengths[b] * directions[b][k]


@njit(cache=_CACHE, error_model="numpy")
def landmarks(q, palm, finger_bones, thumb_bones, out):
    """out (21, 3) [m, H] <- the right hand with angles q (20,) [rad]; palm (6, 3) [m]: wrist, thumb CMC,
    the four MCPs; finger_bones (4, 3), thumb_bones (3,) [m] (synthetic_hand.HandGeometry)."""
    z = _Z
    out[:] = 0.0
    for k in range(3):
        out[WRIST, k] = palm[0, k]
    for f in range(4):
        mcp, pip, dip, abd = q[4 + 4 * f], q[5 + 4 * f], q[6 + 4 * f], q[7 + 4 * f]
        mcp_point = palm[2 + f]
        y_f = _unit(_sub(mcp_point, palm[0]))
        x_f = _unit(_cross(y_f, z))
        z_f = _cross(x_f, y_f)
        ca, sa, cm, sm = math.cos(abd), math.sin(abd), math.cos(mcp), math.sin(mcp)
        p, axis = np.empty(3), np.empty(3)
        for k in range(3):
            p[k] = (sa * cm) * x_f[k] + (ca * cm) * y_f[k] + sm * z_f[k]
            axis[k] = ca * x_f[k] - sa * y_f[k]
        directions = (p, _rotate(p, axis, pip), _rotate(p, axis, pip + dip))
        _chain(out, mcp_point, _CHAINS[f], finger_bones[f], directions)
    rot, abd, t_mcp, t_ip = q[0], q[1], q[2], q[3]
    y_t = _unit(np.array([palm[2, 0] * 1.0 - palm[0, 0], palm[2, 1] * 1.0 - palm[0, 1], palm[2, 2] * 0.0 - palm[0, 2]]))
    x_t = _unit(_cross(y_t, z))
    a, b, c = -math.sin(rot) * math.cos(abd), math.cos(rot) * math.cos(abd), math.sin(abd)
    m = np.empty(3)
    for k in range(3):
        m[k] = (a * x_t[k] + b * y_t[k]) + c * z[k]
    z_t = _cross(_unit(_cross(m, z)), m)
    directions = (m, _rotate(m, z_t, t_mcp), _rotate(m, z_t, t_mcp + t_ip))
    _chain(out, palm[1], _THUMB, thumb_bones, directions)


@njit(cache=_CACHE, error_model="numpy")
def landmarks_batch(q, palm, finger_bones, thumb_bones, out):
    """out (n, 21, 3) <- `landmarks` of each row of q (n, 20)."""
    for i in range(q.shape[0]):
        landmarks(q[i], palm, finger_bones, thumb_bones, out[i])


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) every entry point; `make install` runs this."""
    rng = np.random.default_rng(0)
    ph, q = rng.normal(size=(2, 21, 3)), rng.normal(size=(2, 20))
    angles(np.ascontiguousarray(ph[0]), np.empty(20))
    angles_batch(ph, np.empty((2, 20)))
    palm, fingers, thumb = rng.normal(size=(6, 3)), rng.random((4, 3)), rng.random(3)
    landmarks(np.ascontiguousarray(q[0]), palm, fingers, thumb, np.empty((21, 3)))
    landmarks_batch(q, palm, fingers, thumb, np.empty((2, 21, 3)))
    hand_frame(np.ascontiguousarray(ph[0]), np.empty((3, 3)))
    hand_frame_batch(ph, np.empty((2, 3, 3)))
    valid(np.ascontiguousarray(ph[0]), 0.02, 1e-3)
    valid_batch(ph, 0.02, 1e-3, np.empty(2, dtype=np.bool_))


if __name__ == "__main__":
    warm_up()
