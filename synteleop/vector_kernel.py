"""The compiled per-frame solve of the vector / DexPilot retargeter (numba, float64 loops, no Python objects).

`vector_retarget.VectorRetargeter` builds the arrays and calls `solve` once
per frame; the cost, its Newton model and the Levenberg-Marquardt loop are
those of `vector_retarget`'s module docstring. Frames: everything in the
Allegro's hand_root frame R [m, rad].

Model tuple (fixed): A (4, 4, 3, 3), t (4, 4, 3), axis (4, 4, 3) of the
chains (`AllegroChains`), local (4, n, 3) the chain points in their links'
frames, link (n,) the joint index of each point's link, col (m, 4) the
collision sphere pairs (chain a, point a, chain b, point b) with cmin (m,)
= r_a + r_b + margin, lower, upper (16,) [rad], swv (kv,) the square roots
of the tip and intermediate weights.

Frame tuple (per frame, `frame_targets`): Tv (4, kv, 3) the weighted
scaled human vectors, pairs (np, 2) the DexPilot tip pairs (a, b) with
weights pw (np, 2) and targets Tp (np, 3), pinch rows: finger (nr,),
sqrt weight (nr,) and target distance (nr,) [m].

Params (`PARAMS` order): Huber threshold [m], collision weight, whether
collisions are checked (0/1), Newton (0/1), smoothness weight [m^2/rad^2],
least damping, step, decrease and gradient tolerances, largest step [rad].
"""

import math

import numpy as np
from numba import njit

PARAMS = (
    "huber_delta_m",
    "collision_weight",
    "check_collisions",
    "newton",
    "smooth_weight",
    "damping",
    "step_tolerance_rad",
    "decrease_tolerance",
    "gradient_tolerance",
    "max_step_rad",
)
_HUBER, _COLW, _CHECK, _NEWTON, _WS, _DAMP, _STEP_TOL, _DEC_TOL, _GRAD_TOL, _MAX_STEP = range(10)
THUMB = 3
P_SPHERE = 2
# Levenberg-Marquardt damping factors after a kept / rejected step, and the largest damping [m^2/rad^2].
LAM_DOWN, LAM_UP, LAM_MAX = 0.3, 10.0, 1.0
# The collision penalty acts from this clearance [m] above the margin.
PENALTY_BUFFER_M = 5e-4

_CACHE = True


@njit(cache=_CACHE)
def forward(q, A, t, axis, local, link, P, O, W):
    """Chain points P (4, n, 3), joint origins O and world axes W (4, 4, 3) in R [m] at q (16,) [rad].

    Joint k of chain c: frame F = M_(k-1) (A, t), then the rotation about its
    axis (Rodrigues), M_k = F Rot(axis, q); points on link l are M_l applied
    to their local coordinates.
    """
    R = np.empty((3, 3))
    RF = np.empty((3, 3))
    Rl = np.empty((4, 3, 3))
    ol = np.empty((4, 3))
    for c in range(4):
        for i in range(3):
            for j in range(3):
                R[i, j] = 1.0 if i == j else 0.0
        o0 = o1 = o2 = 0.0
        for k in range(4):
            t0, t1, t2 = t[c, k, 0], t[c, k, 1], t[c, k, 2]
            n0 = o0 + R[0, 0] * t0 + R[0, 1] * t1 + R[0, 2] * t2
            n1 = o1 + R[1, 0] * t0 + R[1, 1] * t1 + R[1, 2] * t2
            n2 = o2 + R[2, 0] * t0 + R[2, 1] * t1 + R[2, 2] * t2
            o0, o1, o2 = n0, n1, n2
            O[c, k, 0], O[c, k, 1], O[c, k, 2] = o0, o1, o2
            for i in range(3):
                for j in range(3):
                    RF[i, j] = R[i, 0] * A[c, k, 0, j] + R[i, 1] * A[c, k, 1, j] + R[i, 2] * A[c, k, 2, j]
            ux, uy, uz = axis[c, k, 0], axis[c, k, 1], axis[c, k, 2]
            for i in range(3):
                W[c, k, i] = RF[i, 0] * ux + RF[i, 1] * uy + RF[i, 2] * uz
            sn = math.sin(q[4 * c + k])
            cs = math.cos(q[4 * c + k])
            vc = 1.0 - cs
            g00, g01, g02 = cs + vc * ux * ux, vc * ux * uy - sn * uz, vc * ux * uz + sn * uy
            g10, g11, g12 = vc * ux * uy + sn * uz, cs + vc * uy * uy, vc * uy * uz - sn * ux
            g20, g21, g22 = vc * ux * uz - sn * uy, vc * uy * uz + sn * ux, cs + vc * uz * uz
            for i in range(3):
                f0, f1, f2 = RF[i, 0], RF[i, 1], RF[i, 2]
                R[i, 0] = f0 * g00 + f1 * g10 + f2 * g20
                R[i, 1] = f0 * g01 + f1 * g11 + f2 * g21
                R[i, 2] = f0 * g02 + f1 * g12 + f2 * g22
            for i in range(3):
                for j in range(3):
                    Rl[k, i, j] = R[i, j]
            ol[k, 0], ol[k, 1], ol[k, 2] = o0, o1, o2
        for p in range(local.shape[1]):
            lk = link[p]
            x, y, z = local[c, p, 0], local[c, p, 1], local[c, p, 2]
            for i in range(3):
                P[c, p, i] = ol[lk, i] + Rl[lk, i, 0] * x + Rl[lk, i, 1] * y + Rl[lk, i, 2] * z


@njit(cache=_CACHE)
def point_jacobian(P, O, W, c, p, last, J):
    """J (4, 3) [m/rad]: dP[c, p]/dq of chain c's joints, w_k x (p - o_k) for k <= last, 0 beyond."""
    for k in range(4):
        if k > last:
            J[k, 0] = J[k, 1] = J[k, 2] = 0.0
            continue
        d0, d1, d2 = P[c, p, 0] - O[c, k, 0], P[c, p, 1] - O[c, k, 1], P[c, p, 2] - O[c, k, 2]
        w0, w1, w2 = W[c, k, 0], W[c, k, 1], W[c, k, 2]
        J[k, 0] = w1 * d2 - w2 * d1
        J[k, 1] = w2 * d0 - w0 * d2
        J[k, 2] = w0 * d1 - w1 * d0


@njit(cache=_CACHE)
def new_state(n_points, kv, n_pairs, n_pinch, n_col):
    """Work arrays of one evaluation: kinematics, weighted residuals, near collision pairs, the change from
    q_prev and info = [cost, violated, number of near pairs]."""
    return (
        np.empty((4, n_points, 3)),  # P
        np.empty((4, 4, 3)),  # O
        np.empty((4, 4, 3)),  # W
        np.empty((4, kv, 3)),  # e: chain vector residuals
        np.empty((4, kv)),  # a: their row weights
        np.empty((n_pairs, 3)),  # ep: tip pair residuals
        np.empty((n_pairs, 2)),  # pwh: pair weights (with the Huber factor)
        np.empty((n_pinch, 3)),  # pinch centre differences
        np.empty(n_pinch),  # pinch distances
        np.empty(n_pinch),  # pinch residuals
        np.empty(n_col, dtype=np.int64),  # near pairs (rows of col)
        np.empty((n_col, 3)),  # their centre differences
        np.empty(n_col),  # distances
        np.empty(n_col),  # clearances (distance - cmin)
        np.empty(16),  # d = q - q_prev
        np.zeros(3),  # info
    )


@njit(cache=_CACHE)
def state_for(model, frame):
    """`new_state` sized for a model and a frame tuple."""
    return new_state(model[3].shape[1], frame[0].shape[1], frame[1].shape[0], frame[4].shape[0], model[5].shape[0])


@njit(cache=_CACHE)
def _huber(n2, delta):
    """Reweighting factor sqrt(min(1, delta / r)) of a residual of squared length n2 = r^2 [m^2]."""
    return math.sqrt(min(1.0, delta / math.sqrt(n2 + 1e-18)))


@njit(cache=_CACHE)
def _huber_cost(n2, delta):
    """Huber cost [m^2] of a residual of squared length n2 = r^2: r^2 up to delta, 2 delta r - delta^2 beyond
    (its half gradient is the reweighted residual's, hub^2 J^T e)."""
    if n2 <= delta * delta:
        return n2
    return 2.0 * delta * math.sqrt(n2) - delta * delta


@njit(cache=_CACHE)
def evaluate(q, q_prev, has_prev, model, frame, params, st):
    """The cost E [m^2] at q (16,) [rad], filling the state st (`new_state`)."""
    A, t, axis, local, link, col, cmin, lower, upper, swv = model
    Tv, pairs, pw, Tp, pinch_f, pinch_w, pinch_t = frame
    P, O, W, e, a, ep, pwh, pdiff, pdist, pres, near, ndiff, ndist, nclear, d, info = st
    forward(q, A, t, axis, local, link, P, O, W)
    huber = params[_HUBER]
    cost = 0.0
    n_near = 0
    violated = False
    if params[_CHECK] > 0.0:
        penalty = 0.0
        for k in range(col.shape[0]):
            ca, pa, cb, pb = col[k, 0], col[k, 1], col[k, 2], col[k, 3]
            dx = P[ca, pa, 0] - P[cb, pb, 0]
            dy = P[ca, pa, 1] - P[cb, pb, 1]
            dz = P[ca, pa, 2] - P[cb, pb, 2]
            d2 = dx * dx + dy * dy + dz * dz
            thr = cmin[k] + PENALTY_BUFFER_M
            if d2 < thr * thr:
                dist = math.sqrt(d2)
                clear = dist - cmin[k]
                near[n_near] = k
                ndiff[n_near, 0], ndiff[n_near, 1], ndiff[n_near, 2] = dx, dy, dz
                ndist[n_near] = dist
                nclear[n_near] = clear
                n_near += 1
                penalty += (clear - PENALTY_BUFFER_M) ** 2
                if clear < 0.0:
                    violated = True
        if params[_COLW] > 0.0:
            cost += params[_COLW] * penalty
    kv = Tv.shape[1]
    for c in range(4):
        for j in range(kv):
            w = swv[j]
            e0 = w * P[c, j, 0] - Tv[c, j, 0]
            e1 = w * P[c, j, 1] - Tv[c, j, 1]
            e2 = w * P[c, j, 2] - Tv[c, j, 2]
            n2 = e0 * e0 + e1 * e1 + e2 * e2
            if huber > 0.0:
                hub = _huber(n2, huber)
                e0, e1, e2, n2, w = hub * e0, hub * e1, hub * e2, _huber_cost(n2, huber), hub * w
            cost += n2
            e[c, j, 0], e[c, j, 1], e[c, j, 2] = e0, e1, e2
            a[c, j] = w
    for k in range(pairs.shape[0]):
        ia, ib = pairs[k, 0], pairs[k, 1]
        wa, wb = pw[k, 0], pw[k, 1]
        e0 = wa * P[ia, 0, 0] + wb * P[ib, 0, 0] - Tp[k, 0]
        e1 = wa * P[ia, 0, 1] + wb * P[ib, 0, 1] - Tp[k, 1]
        e2 = wa * P[ia, 0, 2] + wb * P[ib, 0, 2] - Tp[k, 2]
        n2 = e0 * e0 + e1 * e1 + e2 * e2
        if huber > 0.0:
            hub = _huber(n2, huber)
            e0, e1, e2, n2, wa, wb = hub * e0, hub * e1, hub * e2, _huber_cost(n2, huber), hub * wa, hub * wb
        cost += n2
        ep[k, 0], ep[k, 1], ep[k, 2] = e0, e1, e2
        pwh[k, 0], pwh[k, 1] = wa, wb
    for r in range(pinch_f.shape[0]):
        f = pinch_f[r]
        dx = P[THUMB, P_SPHERE, 0] - P[f, P_SPHERE, 0]
        dy = P[THUMB, P_SPHERE, 1] - P[f, P_SPHERE, 1]
        dz = P[THUMB, P_SPHERE, 2] - P[f, P_SPHERE, 2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        res = pinch_w[r] * (dist - pinch_t[r])
        cost += res * res
        pdiff[r, 0], pdiff[r, 1], pdiff[r, 2] = dx, dy, dz
        pdist[r] = dist
        pres[r] = res
    if has_prev:
        s = 0.0
        for i in range(16):
            d[i] = q[i] - q_prev[i]
            s += d[i] * d[i]
        cost += params[_WS] * s
    info[0] = cost
    info[1] = 1.0 if violated else 0.0
    info[2] = n_near
    return cost


@njit(cache=_CACHE)
def _distance_row(P, O, W, link, ca, pa, cb, pb, u0, u1, u2, res, H, g, J, row):
    """Adds the Gauss-Newton terms of one distance residual res with row u . (dP_a - dP_b)/dq to H, g."""
    point_jacobian(P, O, W, ca, pa, link[pa], J)
    for k in range(4):
        row[k] = u0 * J[k, 0] + u1 * J[k, 1] + u2 * J[k, 2]
    point_jacobian(P, O, W, cb, pb, link[pb], J)
    for k in range(4):
        row[4 + k] = -(u0 * J[k, 0] + u1 * J[k, 1] + u2 * J[k, 2])
    for i in range(8):
        ii = 4 * ca + i if i < 4 else 4 * cb + i - 4
        g[ii] += row[i] * res
        for m in range(8):
            jj = 4 * ca + m if m < 4 else 4 * cb + m - 4
            H[ii, jj] += row[i] * row[m]


@njit(cache=_CACHE)
def linearise(st, has_prev, model, frame, params, newton, H, Hgn, g):
    """Half the gradient g (16,) of E and its Hessian H (16, 16) at the evaluated state st [m^2/rad,
    m^2/rad^2], without the damping: Newton (the vector residuals' exact curvature) if newton, else
    Gauss-Newton; Gauss-Newton for the distance rows. Hgn: the chain blocks' Gauss-Newton part. Returns
    whether any row couples the chains (else H is block diagonal)."""
    pairs, pwh = frame[1], st[6]
    H[:, :] = 0.0
    Hgn[:, :] = 0.0
    g[:] = 0.0
    J = np.empty((4, 3))
    Jtip = np.empty((4, 4, 3))
    _chain_rows(st, has_prev, model, frame, params, newton, H, Hgn, g, J, Jtip)
    if pairs.shape[0] > 0:
        _pair_block(pairs, pwh, Jtip, H)
    return _distance_rows(st, model, frame, params, H, g, J) or pairs.shape[0] > 0


@njit(cache=_CACHE)
def _chain_rows(st, has_prev, model, frame, params, newton, H, Hgn, g, J, Jtip):
    """Each chain's vector rows (and the pair forces on its tip) into its diagonal block; Jtip: tip Jacobians."""
    P, O, W, e, a, ep, pwh, d = st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[14]
    pairs = frame[1]
    n_pairs = pairs.shape[0]
    forces = np.zeros((4, 3))
    for k in range(n_pairs):
        ia, ib = pairs[k, 0], pairs[k, 1]
        for x in range(3):
            forces[ia, x] += pwh[k, 0] * ep[k, x]
            forces[ib, x] += pwh[k, 1] * ep[k, x]
    kv = e.shape[1]
    ws = params[_WS]
    for c in range(4):
        b = 4 * c
        for j in range(kv):
            point_jacobian(P, O, W, c, j, 3, J)
            aa = a[c, j]
            e0, e1, e2 = e[c, j, 0], e[c, j, 1], e[c, j, 2]
            f0, f1, f2 = aa * e0, aa * e1, aa * e2
            if j == 0:
                Jtip[c] = J
                if n_pairs > 0:
                    F0, F1, F2 = forces[c, 0], forces[c, 1], forces[c, 2]
                    for i in range(4):
                        g[b + i] += J[i, 0] * F0 + J[i, 1] * F1 + J[i, 2] * F2
                    f0, f1, f2 = f0 + F0, f1 + F1, f2 + F2
            s = aa * aa
            for i in range(4):
                g[b + i] += aa * (J[i, 0] * e0 + J[i, 1] * e1 + J[i, 2] * e2)
                for m in range(4):
                    v = s * (J[i, 0] * J[m, 0] + J[i, 1] * J[m, 1] + J[i, 2] * J[m, 2])
                    Hgn[b + i, b + m] += v
                    H[b + i, b + m] += v
            if newton:
                # d2p/dq_i dq_m = w_i x dp/dq_m (i <= m): the entry is (f x w_i) . J_m, mirrored.
                for i in range(4):
                    w0, w1, w2 = W[c, i, 0], W[c, i, 1], W[c, i, 2]
                    x0, x1, x2 = f1 * w2 - f2 * w1, f2 * w0 - f0 * w2, f0 * w1 - f1 * w0
                    for m in range(i, 4):
                        v = x0 * J[m, 0] + x1 * J[m, 1] + x2 * J[m, 2]
                        H[b + i, b + m] += v
                        if m != i:
                            H[b + m, b + i] += v
        if has_prev:
            for i in range(4):
                g[b + i] += ws * d[b + i]


@njit(cache=_CACHE)
def _pair_block(pairs, pwh, Jtip, H):
    """The Gauss-Newton coupling of the fingertip-pair rows between chains, added to H."""
    WtW = np.zeros((4, 4))
    for k in range(pairs.shape[0]):
        ia, ib = pairs[k, 0], pairs[k, 1]
        wa, wb = pwh[k, 0], pwh[k, 1]
        WtW[ia, ia] += wa * wa
        WtW[ib, ib] += wb * wb
        WtW[ia, ib] += wa * wb
        WtW[ib, ia] += wa * wb
    for ca in range(4):
        for cb in range(4):
            if WtW[ca, cb] == 0.0:
                continue
            for i in range(4):
                for m in range(4):
                    v = Jtip[ca, i, 0] * Jtip[cb, m, 0] + Jtip[ca, i, 1] * Jtip[cb, m, 1]
                    v += Jtip[ca, i, 2] * Jtip[cb, m, 2]
                    H[4 * ca + i, 4 * cb + m] += WtW[ca, cb] * v


@njit(cache=_CACHE)
def _distance_rows(st, model, frame, params, H, g, J):
    """The pinch and collision-margin distance rows (Gauss-Newton) into H and g; whether there were any."""
    link, col = model[4], model[5]
    pinch_f, pinch_w = frame[4], frame[5]
    P, O, W, pdiff, pdist, pres = st[0], st[1], st[2], st[7], st[8], st[9]
    near, ndiff, ndist, nclear, info = st[10], st[11], st[12], st[13], st[15]
    any_rows = False
    row = np.empty(8)
    for r in range(pinch_f.shape[0]):
        s = pinch_w[r] / max(pdist[r], 1e-12)
        _distance_row(
            P, O, W, link, THUMB, P_SPHERE, pinch_f[r], P_SPHERE,
            pdiff[r, 0] * s, pdiff[r, 1] * s, pdiff[r, 2] * s, pres[r], H, g, J, row,
        )  # fmt: skip
        any_rows = True
    if params[_COLW] > 0.0:
        sw = math.sqrt(params[_COLW])
        for n in range(int(info[2])):
            k = near[n]
            s = sw / max(ndist[n], 1e-12)
            _distance_row(
                P, O, W, link, col[k, 0], col[k, 1], col[k, 2], col[k, 3],
                ndiff[n, 0] * s, ndiff[n, 1] * s, ndiff[n, 2] * s, sw * (nclear[n] - PENALTY_BUFFER_M), H, g, J, row,
            )  # fmt: skip
            any_rows = True
    return any_rows


@njit(cache=_CACHE)
def _cholesky_solve(M, n, shift, b, x):
    """x (n,) with (M + shift I) x = b, M the leading n x n of a symmetric array; False (x undefined) if
    M + shift I is not positive definite."""
    L = np.empty((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = M[i, j] + (shift if i == j else 0.0)
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return True


@njit(cache=_CACHE)
def _solve_shifted(M, n, shift, b, x):
    """x with (M + s I) x = b, s = shift, then shift + 1e-3, shift + 1e-3 + 1e-2, ... until positive definite."""
    s, extra = shift, 1e-3
    while not _cholesky_solve(M, n, s, b, x):
        s += extra
        extra *= 10.0


@njit(cache=_CACHE)
def _freeze_outwards(side, base, n, x, frozen):
    """Freezes the free joints i < n whose step x[i] points out of their bound (side[base + i]); whether any."""
    outwards = False
    for i in range(n):
        if not frozen[i] and side[base + i] * x[i] > 0.0:
            frozen[i] = True
            outwards = True
    return outwards


@njit(cache=_CACHE)
def _frozen_system(H, g, base, n, frozen, M, b):
    """M, b: the n x n block of H at (base, base) and -g, with the frozen joints' rows and columns those of
    the identity (and b = 0 there): their step is 0."""
    for i in range(n):
        b[i] = 0.0 if frozen[i] else -g[base + i]
        for j in range(n):
            if frozen[i] or frozen[j]:
                M[i, j] = 1.0 if i == j else 0.0
            else:
                M[i, j] = H[base + i, base + j]


@njit(cache=_CACHE)
def _sides(q, lower, upper, side):
    """side (16,): +1 at the upper bound, -1 at the lower, 0 inside."""
    for i in range(16):
        side[i] = (1.0 if q[i] >= upper[i] else 0.0) - (1.0 if q[i] <= lower[i] else 0.0)


@njit(cache=_CACHE)
def block_step(q, H, Hgn, g, shift, lower, upper, x):
    """The projected Newton step x (16,) [rad] for a block-diagonal H: per chain (H_c + shift I) x_c = -g_c,
    with the chain's Gauss-Newton block Hgn_c where H_c + shift I is not positive definite (more added to its
    diagonal should that still not be); a joint at a bound whose gradient, or whose step, points outwards is
    frozen (at most three rounds)."""
    side = np.empty(16)
    _sides(q, lower, upper, side)
    M = np.empty((4, 4))
    b = np.empty(4)
    xc = np.empty(4)
    frozen = np.zeros(4, dtype=np.bool_)
    for c in range(4):
        base = 4 * c
        for i in range(4):
            frozen[i] = side[base + i] * g[base + i] < 0.0
        for _ in range(3):
            if frozen.all():
                xc[:] = 0.0
            else:
                _frozen_system(H, g, base, 4, frozen, M, b)
                if not _cholesky_solve(M, 4, shift, b, xc):
                    _frozen_system(Hgn, g, base, 4, frozen, M, b)
                    _solve_shifted(M, 4, shift, b, xc)
            if not _freeze_outwards(side, base, 4, xc, frozen):
                break
        for i in range(4):
            x[base + i] = xc[i]


@njit(cache=_CACHE)
def dense_step(q, H, g, shift, lower, upper, x):
    """The projected Newton step x (16,) [rad] with (H + shift I) x = -g over the free joints (more added to the
    diagonal, 1e-3, 1e-2, ..., until positive definite); frozen joints as in `block_step`."""
    side = np.empty(16)
    _sides(q, lower, upper, side)
    M = np.empty((16, 16))
    b = np.empty(16)
    frozen = np.empty(16, dtype=np.bool_)
    for i in range(16):
        frozen[i] = side[i] * g[i] < 0.0
    for _ in range(3):
        _frozen_system(H, g, 0, 16, frozen, M, b)
        _solve_shifted(M, 16, shift, b, x)
        if not _freeze_outwards(side, 0, 16, x, frozen):
            break


@njit(cache=_CACHE)
def predicted_decrease(H, g, x):
    """-(g . x + x^T H x / 2) [m^2]: the decrease of E the quadratic model (H, g of `linearise`) predicts."""
    lin = 0.0
    quad = 0.0
    for i in range(16):
        lin += g[i] * x[i]
        s = 0.0
        for j in range(16):
            s += H[i, j] * x[j]
        quad += x[i] * s
    return -(lin + 0.5 * quad)


@njit(cache=_CACHE)
def solve(q0, q_prev, has_prev, iterations, lam, model, frame, params):
    """Levenberg-Marquardt from q0 (16,) [rad]: at most `iterations` steps, a step kept only if it lowers E.

    Returns (q, damping for the next frame, evaluations, whether q is closer than the margin somewhere).
    """
    lower, upper = model[7], model[8]
    st_best = state_for(model, frame)
    st_cur = state_for(model, frame)
    newton = params[_NEWTON] > 0.0
    ws, damping = params[_WS], params[_DAMP]
    H = np.empty((16, 16))
    Hgn = np.empty((16, 16))
    g = np.empty(16)
    x = np.empty(16)
    q_best = q0.copy()
    q_cur = q0.copy()
    best_cost = math.inf
    have_best = False
    linear = False
    coupled = False
    it = 0
    for it in range(iterations + 1):
        cost = evaluate(q_cur, q_prev, has_prev, model, frame, params, st_cur)
        if not have_best or cost <= best_cost:
            st_best, st_cur = st_cur, st_best
            q_best, q_cur = q_cur, q_best
            best_cost = cost
            have_best = True
            linear = False
            lam = max(lam * LAM_DOWN, damping)
        else:
            lam = min(lam * LAM_UP, LAM_MAX)
        if it == iterations:
            break
        if not linear:
            coupled = linearise(st_best, has_prev, model, frame, params, newton, H, Hgn, g)
            linear = True
            if has_prev and np.abs(g).max() < params[_GRAD_TOL]:
                break  # warm and stationary enough: no step needed (after a reset it converges fully)
        if coupled:
            dense_step(q_best, H, g, ws + lam, lower, upper, x)
        else:
            block_step(q_best, H, Hgn, g, ws + lam, lower, upper, x)
        largest = np.abs(x).max()
        if largest <= params[_STEP_TOL]:
            break  # converged: the evaluated posture is kept
        if params[_DEC_TOL] > 0.0 and predicted_decrease(H, g, x) < params[_DEC_TOL]:
            break  # the step would hardly lower E (e.g. it only moves along the tip's null space)
        scale = min(1.0, params[_MAX_STEP] / largest)
        for i in range(16):
            q_cur[i] = min(max(q_best[i] + scale * x[i], lower[i]), upper[i])
    return q_best, lam, it + 1, st_best[15][1] > 0.0


@njit(cache=_CACHE)
def solve_synergy(c0, q_prev, has_prev, iterations, V, mean, model, frame, params):
    """Damped Gauss-Newton over synergy coefficients c (k,): q = clip(mean + V c, lower, upper) [rad], V (16, k).

    A clipped joint does not move with c. Each step solves (Vf^T H Vf + (smooth + damping) Vf^T Vf) x = -Vf^T
    g (Vf: V with the clipped joints' rows zeroed, H and g the Gauss-Newton model of E without smoothness,
    plus smooth_weight Vf^T (q - q_prev) in the gradient), at most max_step in any joint. Returns (q, c,
    iterations, whether q is closer than the margin somewhere).
    """
    lower, upper = model[7], model[8]
    k = V.shape[1]
    st = state_for(model, frame)
    H = np.empty((16, 16))
    Hgn = np.empty((16, 16))
    g = np.empty(16)
    Vf = np.empty((16, k))
    HV = np.empty((16, k))
    Hk = np.empty((k, k))
    gk = np.empty(k)
    x = np.empty(k)
    q = np.empty(16)
    c = c0.copy()
    ws, damping = params[_WS], params[_DAMP]
    its = 0
    for it in range(iterations):
        its = it + 1
        for i in range(16):
            raw = mean[i]
            for j in range(k):
                raw += V[i, j] * c[j]
            q[i] = min(max(raw, lower[i]), upper[i])
            free = lower[i] < raw < upper[i]
            for j in range(k):
                Vf[i, j] = V[i, j] if free else 0.0
        evaluate(q, q_prev, False, model, frame, params, st)
        linearise(st, False, model, frame, params, False, H, Hgn, g)
        for i in range(16):
            for j in range(k):
                v = 0.0
                for m in range(16):
                    v += H[i, m] * Vf[m, j]
                HV[i, j] = v
        for a in range(k):
            v = 0.0
            for i in range(16):
                v += Vf[i, a] * g[i]
                if has_prev:
                    v += ws * Vf[i, a] * (q[i] - q_prev[i])
            gk[a] = -v
            for b in range(k):
                v = 0.0
                w = 0.0
                for i in range(16):
                    v += Vf[i, a] * HV[i, b]
                    w += Vf[i, a] * Vf[i, b]
                Hk[a, b] = v + (ws + damping) * w + (1e-9 if a == b else 0.0)
        _solve_shifted(Hk, k, 0.0, gk, x)
        largest = 0.0
        for i in range(16):
            v = 0.0
            for j in range(k):
                v += Vf[i, j] * x[j]
            largest = max(largest, abs(v))
        scale = params[_MAX_STEP] / largest if largest > params[_MAX_STEP] else 1.0
        for j in range(k):
            c[j] += scale * x[j]
        if largest < params[_STEP_TOL]:
            break
    for i in range(16):
        raw = mean[i]
        for j in range(k):
            raw += V[i, j] * c[j]
        q[i] = min(max(raw, lower[i]), upper[i])
    violated = False
    if params[_CHECK] > 0.0:
        evaluate(q, q_prev, False, model, frame, params, st)
        violated = st[15][1] > 0.0
    return q, c, its, violated


@njit(cache=_CACHE)
def evaluate_and_linearise(q, q_prev, has_prev, newton, model, frame, params):
    """(E [m^2], H (16, 16), Hgn (16, 16), g (16,), coupled, violated) at q: `evaluate` then `linearise`."""
    st = state_for(model, frame)
    cost = evaluate(q, q_prev, has_prev, model, frame, params, st)
    H = np.empty((16, 16))
    Hgn = np.empty((16, 16))
    g = np.empty(16)
    coupled = linearise(st, has_prev, model, frame, params, newton, H, Hgn, g)
    return cost, H, Hgn, g, coupled, st[15][1] > 0.0


@njit(cache=_CACHE)
def frame_targets(hp, tv_idx, tv_scale, tips, tip_pairs, pair_scale, pair_sw, pinch_weight, pinch_off, pinch_slope,
                  pinch_target):  # fmt: skip
    """The frame tuple from human points hp (21, 3) in R [m] (unscaled, wrist at 0).

    tv_idx (4, kv): the landmarks of each chain's vectors, tv_scale (kv,) scaling * sqrt(weight); tips (4,)
    the fingertip landmarks; tip_pairs (np, 2) the DexPilot pairs (thumb pairs first; none: np = 0) with
    pair_scale = scaling * pair_sw; pinch_weight 0 = no pinch, else rho = clip((pinch_off - d) pinch_slope,
    0, 1) of the human thumb-finger tip distance d, and pinch_target (3,) [m] the robot's tip sphere distance.
    """
    kv = tv_idx.shape[1]
    Tv = np.empty((4, kv, 3))
    for c in range(4):
        for j in range(kv):
            for x in range(3):
                Tv[c, j, x] = hp[tv_idx[c, j], x] * tv_scale[j]
    rho = np.zeros(3)
    n_rows = 0
    if pinch_weight > 0.0:
        th = tips[THUMB]
        for f in range(3):
            dx, dy, dz = hp[th, 0] - hp[tips[f], 0], hp[th, 1] - hp[tips[f], 1], hp[th, 2] - hp[tips[f], 2]
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            rho[f] = min(max((pinch_off - dist) * pinch_slope, 0.0), 1.0)
            if rho[f] > 0.0:
                n_rows += 1
    pinch_f = np.empty(n_rows, dtype=np.int64)
    pinch_w = np.empty(n_rows)
    pinch_t = np.empty(n_rows)
    r = 0
    for f in range(3):
        if rho[f] > 0.0:
            pinch_f[r] = f
            pinch_w[r] = math.sqrt(pinch_weight * rho[f])
            pinch_t[r] = pinch_target[f]
            r += 1
    n_pairs = tip_pairs.shape[0]
    pairs = tip_pairs.copy()
    pw = np.empty((n_pairs, 2))
    Tp = np.empty((n_pairs, 3))
    for k in range(n_pairs):
        # The thumb-finger tip vectors (pairs 0-2) give way to the pinch as it comes on.
        w = math.sqrt(1.0 - rho[k]) if (k < 3 and n_rows > 0) else 1.0
        ia, ib = tips[tip_pairs[k, 0]], tips[tip_pairs[k, 1]]
        pw[k, 0], pw[k, 1] = w * pair_sw, -w * pair_sw
        for x in range(3):
            Tp[k, x] = (hp[ia, x] - hp[ib, x]) * pair_scale * w
    return Tv, pairs, pw, Tp, pinch_f, pinch_w, pinch_t


@njit(cache=_CACHE)
def is_clear(q, model, tol, P, O, W):
    """Whether every collision pair is at least cmin - tol [m] apart at q (P, O, W: work arrays)."""
    A, t, axis, local, link, col, cmin = model[:7]
    forward(q, A, t, axis, local, link, P, O, W)
    for k in range(col.shape[0]):
        ca, pa, cb, pb = col[k, 0], col[k, 1], col[k, 2], col[k, 3]
        dx = P[ca, pa, 0] - P[cb, pb, 0]
        dy = P[ca, pa, 1] - P[cb, pb, 1]
        dz = P[ca, pa, 2] - P[cb, pb, 2]
        if not dx * dx + dy * dy + dz * dz >= (cmin[k] - tol) ** 2:  # NaN counts as not clear
            return False
    return True


@njit(cache=_CACHE)
def enforce_margin(q, model, max_step, iterations, tol):
    """Minimum-norm linearised corrections of q (16,) [rad] towards every collision pair cmin apart: (q, clear).

    Each round takes the pairs closer than cmin + 2 tol, their rows u . (dP_a - dP_b)/dq (u the unit centre
    difference) with the joints at a bound that the correction would push outwards held, and the least-norm
    step that opens each pair to cmin + 2 tol (regularised by 1e-10 m^2), at most max_step [rad] in any
    joint. A posture with NaN counts as not clear.
    """
    A, t, axis, local, link, col, cmin, lower, upper = model[:9]
    n_col = col.shape[0]
    P, O, W = np.empty((4, local.shape[1], 3)), np.empty((4, 4, 3)), np.empty((4, 4, 3))
    q = q.copy()
    viol = np.empty(n_col)
    diff = np.empty((n_col, 3))
    rows = np.empty((n_col, 16))
    e = np.empty(n_col)
    J = np.empty((4, 3))
    grad = np.empty(16)
    held = np.empty(16, dtype=np.bool_)
    step = np.empty(16)
    for _ in range(iterations):
        forward(q, A, t, axis, local, link, P, O, W)
        clear = True
        for k in range(n_col):
            ca, pa, cb, pb = col[k, 0], col[k, 1], col[k, 2], col[k, 3]
            for x in range(3):
                diff[k, x] = P[ca, pa, x] - P[cb, pb, x]
            viol[k] = cmin[k] - math.sqrt(diff[k, 0] ** 2 + diff[k, 1] ** 2 + diff[k, 2] ** 2)
            clear = clear and viol[k] <= tol  # NaN counts as not clear
        if clear:
            return q, True
        n = 0
        grad[:] = 0.0
        for k in range(n_col):
            if viol[k] + 2.0 * tol <= 0.0:
                continue
            ca, pa, cb, pb = col[k, 0], col[k, 1], col[k, 2], col[k, 3]
            s = 1.0 / max(cmin[k] - viol[k], 1e-12)
            u0, u1, u2 = diff[k, 0] * s, diff[k, 1] * s, diff[k, 2] * s
            rows[n, :] = 0.0
            point_jacobian(P, O, W, ca, pa, link[pa], J)
            for j in range(4):
                rows[n, 4 * ca + j] += u0 * J[j, 0] + u1 * J[j, 1] + u2 * J[j, 2]
            point_jacobian(P, O, W, cb, pb, link[pb], J)
            for j in range(4):
                rows[n, 4 * cb + j] -= u0 * J[j, 0] + u1 * J[j, 1] + u2 * J[j, 2]
            if viol[k] > 0.0:
                for j in range(16):
                    grad[j] += rows[n, j] * viol[k]
            e[n] = viol[k] + 2.0 * tol
            n += 1
        for j in range(16):
            mid, half = 0.5 * (lower[j] + upper[j]), 0.5 * (upper[j] - lower[j]) - 1e-12
            d = q[j] - mid
            held[j] = abs(d) >= half and d * grad[j] > 0.0  # at a bound, pushed outwards
        # The rows Ja, held joints zeroed; the least-norm step Ja^T (Ja Ja^T + eps I)^-1 e is
        # (Ja^T Ja + eps I)^-1 Ja^T e: a 16 x 16 solve however many rows.
        N = np.zeros((16, 16))
        b = np.zeros(16)
        for k in range(n):
            for j in range(16):
                rows[k, j] = 0.0 if held[j] else rows[k, j]
            for i in range(16):
                r = rows[k, i]
                if r == 0.0:
                    continue
                b[i] += r * e[k]
                for j in range(16):
                    N[i, j] += r * rows[k, j]
        shift = 1e-10
        while not _cholesky_solve(N, 16, shift, b, step):
            shift *= 10.0
        largest = 0.0
        for j in range(16):
            largest = max(largest, abs(step[j]))
        scale = max_step / largest if largest > max_step else 1.0
        for j in range(16):
            q[j] = min(max(q[j] + scale * step[j], lower[j]), upper[j])
    return q, is_clear(q, model, tol, P, O, W)


@njit(cache=_CACHE)
def backtrack(q_clear, q, model, steps, tol):
    """The posture furthest along the straight path q_clear -> q (bisection, `steps` halvings) that keeps every
    collision pair cmin - tol apart; q_clear is taken to be clear."""
    P, O, W = np.empty((4, model[3].shape[1], 3)), np.empty((4, 4, 3)), np.empty((4, 4, 3))
    t_ok, t_bad = 0.0, 1.0
    for _ in range(steps):
        t = 0.5 * (t_ok + t_bad)
        if is_clear(q_clear + t * (q - q_clear), model, tol, P, O, W):
            t_ok = t
        else:
            t_bad = t
    return q_clear + t_ok * (q - q_clear)


def warm_up(n_points: int = 15, n_col: int = 40) -> None:
    """Compile (or load from numba's on-disk cache) every entry point for the argument types the retargeter
    passes, on a random model: `make install` runs this so that no process or test waits for the compiler."""
    rng = np.random.default_rng(0)
    link = np.minimum(np.arange(n_points), 3).astype(np.int64)[::-1].copy()
    col = np.array([[0, 2, 1, 2 + k % (n_points - 2)] for k in range(n_col)], dtype=np.int64)
    lower, upper = np.full(16, -0.5), np.full(16, 1.5)
    model = (
        np.tile(np.eye(3), (4, 4, 1, 1)), 0.02 * rng.normal(size=(4, 4, 3)),
        np.tile(np.array([0.0, 1.0, 0.0]), (4, 4, 1)), 0.02 * rng.normal(size=(4, n_points, 3)), link,
        col, np.full(n_col, 0.01), lower, upper, np.ones(1),
    )  # fmt: skip
    hp = 0.05 * rng.normal(size=(21, 3))
    pairs = np.array([[3, 0], [3, 1], [3, 2], [0, 1], [1, 2], [0, 2]], dtype=np.int64)
    tips = np.array([8, 12, 16, 4], dtype=np.int64)
    params = np.array([0.0, 100.0, 1.0, 1.0, 1e-4, 1e-5, 3e-3, 1e-7, 1e-4, 0.5])
    for tv_idx, tp in ((np.array([[8], [12], [16], [4]], dtype=np.int64), pairs[:0]), (tips.reshape(4, 1), pairs)):
        frame = frame_targets(hp, tv_idx, np.ones(1), tips, tp, 1.6, 1.0, 1.0, 0.05, 50.0, np.full(3, 0.03))
        q = 0.5 * (lower + upper)
        solve(q, q, True, 3, 1e-3, model, frame, params)
        _, H, Hgn, g, _, _ = evaluate_and_linearise(q, q, True, True, model, frame, params)
        x = np.empty(16)
        block_step(q, H, Hgn, g, 1.0, lower, upper, x)
        dense_step(q, H, g, 1.0, lower, upper, x)
        P, O, W, J = np.empty((4, n_points, 3)), np.empty((4, 4, 3)), np.empty((4, 4, 3)), np.empty((4, 3))
        forward(q, *model[:5], P, O, W)
        point_jacobian(P, O, W, 0, 0, 3, J)
        solve_synergy(np.zeros(2), q, True, 3, 0.1 * rng.normal(size=(16, 2)), q, model, frame, params)
        q_far, _ = enforce_margin(q, model, 0.5, 6, 1e-6)
        backtrack(q, q_far, model, 8, 1e-6)


if __name__ == "__main__":
    warm_up()
