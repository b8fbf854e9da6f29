"""Compiled (numba) batch kernels of the ADMM allocators: many demands at once in vector lanes.

    admm_paper_lanes / admm_paper_lanes8 -- the paper's iteration rearranged for throughput (u = K^T lambda
                                            carried instead of lambda; equal to compiled_admm.admm_paper to
                                            rounding), 8 demands advanced together, _GROUPS x 8 in flight
    admm_box_batch                       -- admm-box's arithmetic per lane, bit-identical to
                                            compiled_admm.admm_box from the cold state

The per-call kernels and the inline helpers these share (workspace constants, polish test) are in
allocators.compiled_admm; conventions, lazy import and caching as in allocators.compiled_tables.
Long on purpose: _admm_lanes and admm_box_batch are single numba loops over the lanes (splitting them
costs speed). numba's cache is keyed on this file: after editing compiled_admm's or compiled_tables'
helpers, touch this file too.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit

from ..dynamics.kernel_options import INLINE
from . import layouts
from .compiled_admm import _box_constants, _box_polish
from .compiled_tables import _I, _M, _OPT, _T, _V, _clip, _dot6, _map_row

# the lane-parallel kernels need LLVM's SLP vectoriser (see compiled_tables); on while this module
# compiles, restored at its end
_SLP_SAVED = numba.config.SLP_VECTORIZE
numba.config.SLP_VECTORIZE = 1

_admm_lanes_layout = njit(**INLINE)(layouts.admm_lanes_layout)
# admm_paper_lanes(8) may fuse a * b + c into one FMA (LLVM's `contract`): equal to the per-call
# admm_paper to rounding only (compiled_tables), never bit-identical
_CONTRACT = _OPT | dict(fastmath={"contract"})


# --------------------------------------------------------------------------- batch paper ADMM

_LANES = 8  # demands advanced together, written out eight-wide below (2 x 256-bit vectors)
_GROUPS = 4  # lanes in flight = _LANES * _GROUPS (measured per demand: 8 x 2 0.308 us,
# 8 x 4 0.311 us, 8 x 8 0.315 us, 4 x 8 0.39 us)


@njit(**INLINE)
def _get8(X, i, b):
    """X[i, b:b + 8] as eight scalars."""
    return X[i, b], X[i, b + 1], X[i, b + 2], X[i, b + 3], X[i, b + 4], X[i, b + 5], X[i, b + 6], X[i, b + 7]


@njit(**INLINE)
def _put8(Y, i, b, x0, x1, x2, x3, x4, x5, x6, x7):
    """Y[i, b:b + 8] = x0..x7."""
    Y[i, b] = x0
    Y[i, b + 1] = x1
    Y[i, b + 2] = x2
    Y[i, b + 3] = x3
    Y[i, b + 4] = x4
    Y[i, b + 5] = x5
    Y[i, b + 6] = x6
    Y[i, b + 7] = x7


@njit(**INLINE)
def _two_rows_times_lanes(M, G, i, X, o, rows, b):
    """(sum_k M[i, k] X[o + k, b + l], sum_k G[i, k] X[o + k, b + l]) for the 8 lanes l: two
    output rows from one pass over the lanes' vectors."""
    m0 = m1 = m2 = m3 = m4 = m5 = m6 = m7 = 0.0
    g0 = g1 = g2 = g3 = g4 = g5 = g6 = g7 = 0.0
    for k in range(rows):
        m = M[i, k]
        g = G[i, k]
        x0, x1, x2, x3, x4, x5, x6, x7 = _get8(X, o + k, b)
        m0 += m * x0
        m1 += m * x1
        m2 += m * x2
        m3 += m * x3
        m4 += m * x4
        m5 += m * x5
        m6 += m * x6
        m7 += m * x7
        g0 += g * x0
        g1 += g * x1
        g2 += g * x2
        g3 += g * x3
        g4 += g * x4
        g5 += g * x5
        g6 += g * x6
        g7 += g * x7
    return (m0, m1, m2, m3, m4, m5, m6, m7), (g0, g1, g2, g3, g4, g5, g6, g7)


@njit(**INLINE)
def _offsets8(AE, taus, r, c):
    """sum_j AE[j, c + l] taus[r, j] for l = 0..7: eight entries of [A tau, E tau]."""
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    for j in range(6):
        t = taus[r, j]
        s0 += AE[j, c] * t
        s1 += AE[j, c + 1] * t
        s2 += AE[j, c + 2] * t
        s3 += AE[j, c + 3] * t
        s4 += AE[j, c + 4] * t
        s5 += AE[j, c + 5] * t
        s6 += AE[j, c + 6] * t
        s7 += AE[j, c + 7] * t
    return s0, s1, s2, s3, s4, s5, s6, s7


@njit(**INLINE)
def _lane_update(qy, gy, a, f, v, u, e, lo, hi, two_rho2, rho2):
    """Row i of one lane (see admm_paper_lanes): f' = a + (Q^-1 y)_i, v' = f' + v - clip(v),
    u' = u + e + (G y)_i, y'_i = 2 rho2 clip(v') - rho2 v' + u'; also (f' - f)^2 and f'^2."""
    x = a + qy
    d = x - f
    w = x + v - _clip(v, lo, hi)
    z = u + e + gy
    return x, w, z, two_rho2 * _clip(w, lo, hi) - rho2 * w + z, d * d, x * x


@njit(**INLINE)
def _admm_lanes(ws, taus, F, its, n):
    """The body of admm_paper_lanes / admm_paper_lanes8 (n = the thruster count)."""
    L = _admm_lanes_layout(n)
    rho2, tol, max_it = ws[L.rho2], ws[L.tol], int(ws[L.max_it])
    P = L.p
    Qi = ws[L.qi : L.qi + n * n].reshape((n, n))
    G = ws[L.g : L.g + n * n].reshape((n, n))
    AE = ws[L.ae : L.ae + 6 * P].reshape((6, P))
    lo = ws[L.lo : L.lo + n]
    hi = ws[L.hi : L.hi + n]
    N = taus.shape[0]
    B = _LANES * _GROUPS
    two_rho2 = 2.0 * rho2
    tol2 = tol * tol
    a = np.zeros((n, B))  # per lane: a = A tau, e = E tau (constant)
    e = np.zeros((n, B))
    f = np.zeros((n, B))  # state f, v (s = clip(v)), u = K^T lambda
    v = np.zeros((n, B))
    u = np.zeros((n, B))
    y = np.zeros((2 * n, B))  # y of this sweep in rows p.., the next one's in q..
    d2 = np.zeros((1, B))  # ||f' - f||^2 and ||f'||^2 of this sweep
    nf2 = np.zeros((1, B))
    prev2 = np.zeros(B)  # ||f||^2 before this sweep
    ae = np.zeros(P)
    k = np.zeros(B, np.int64)
    row = np.full(B, -1, np.int64)  # demand in each lane, -1 = free
    nxt = 0
    active = 0
    free = True
    sweep = 0
    while True:
        p = (sweep & 1) * n
        if free:  # the next demands into the free lanes
            free = False
            for b in range(B):
                if row[b] >= 0:
                    continue
                while nxt < N:
                    r = nxt
                    nxt += 1
                    for c in range(0, P, 8):
                        ae[c], ae[c + 1], ae[c + 2], ae[c + 3], ae[c + 4], ae[c + 5], ae[c + 6], ae[c + 7] = _offsets8(
                            AE, taus, r, c
                        )
                    sq = 0.0
                    for i in range(n):  # the cold first iteration: y = 0, so f = v = a, u = e
                        ai = ae[i]
                        a[i, b] = ai
                        e[i, b] = ae[n + i]
                        f[i, b] = ai
                        v[i, b] = ai
                        u[i, b] = ae[n + i]
                        y[p + i, b] = two_rho2 * _clip(ai, lo[i], hi[i]) - rho2 * ai + ae[n + i]
                        sq += ai * ai
                    if sq == 0.0 or max_it <= 1:  # step test of iteration 1 (||f^0|| = 0)
                        for i in range(n):
                            F[r, i] = _clip(ae[i], lo[i], hi[i])
                        its[r] = 1 if sq == 0.0 else -1
                        continue
                    row[b] = r
                    k[b] = 1
                    prev2[b] = sq
                    active += 1
                    break
            if active == 0:
                break
        q = n - p
        sweep += 1
        for b in range(B):
            d2[0, b] = 0.0
            nf2[0, b] = 0.0
        for g in range(_GROUPS):
            b = _LANES * g
            for i in range(n):
                # (all loads of a lane group before its stores: the arrays may alias as far as LLVM
                # knows, and a store between the loads stops the SLP vectoriser)
                qy, gy = _two_rows_times_lanes(Qi, G, i, y, p, n, b)
                lo_i, hi_i = lo[i], hi[i]
                a8, f8, v8, u8, e8 = _get8(a, i, b), _get8(f, i, b), _get8(v, i, b), _get8(u, i, b), _get8(e, i, b)
                D, S = _get8(d2, 0, b), _get8(nf2, 0, b)
                x0, w0, z0, y0, dd0, xx0 = _lane_update(
                    qy[0], gy[0], a8[0], f8[0], v8[0], u8[0], e8[0], lo_i, hi_i, two_rho2, rho2
                )
                x1, w1, z1, y1, dd1, xx1 = _lane_update(
                    qy[1], gy[1], a8[1], f8[1], v8[1], u8[1], e8[1], lo_i, hi_i, two_rho2, rho2
                )
                x2, w2, z2, y2, dd2, xx2 = _lane_update(
                    qy[2], gy[2], a8[2], f8[2], v8[2], u8[2], e8[2], lo_i, hi_i, two_rho2, rho2
                )
                x3, w3, z3, y3, dd3, xx3 = _lane_update(
                    qy[3], gy[3], a8[3], f8[3], v8[3], u8[3], e8[3], lo_i, hi_i, two_rho2, rho2
                )
                x4, w4, z4, y4, dd4, xx4 = _lane_update(
                    qy[4], gy[4], a8[4], f8[4], v8[4], u8[4], e8[4], lo_i, hi_i, two_rho2, rho2
                )
                x5, w5, z5, y5, dd5, xx5 = _lane_update(
                    qy[5], gy[5], a8[5], f8[5], v8[5], u8[5], e8[5], lo_i, hi_i, two_rho2, rho2
                )
                x6, w6, z6, y6, dd6, xx6 = _lane_update(
                    qy[6], gy[6], a8[6], f8[6], v8[6], u8[6], e8[6], lo_i, hi_i, two_rho2, rho2
                )
                x7, w7, z7, y7, dd7, xx7 = _lane_update(
                    qy[7], gy[7], a8[7], f8[7], v8[7], u8[7], e8[7], lo_i, hi_i, two_rho2, rho2
                )
                _put8(f, i, b, x0, x1, x2, x3, x4, x5, x6, x7)
                _put8(v, i, b, w0, w1, w2, w3, w4, w5, w6, w7)
                _put8(u, i, b, z0, z1, z2, z3, z4, z5, z6, z7)
                _put8(y, q + i, b, y0, y1, y2, y3, y4, y5, y6, y7)
                _put8(
                    d2,
                    0,
                    b,
                    D[0] + dd0,
                    D[1] + dd1,
                    D[2] + dd2,
                    D[3] + dd3,
                    D[4] + dd4,
                    D[5] + dd5,
                    D[6] + dd6,
                    D[7] + dd7,
                )
                _put8(
                    nf2,
                    0,
                    b,
                    S[0] + xx0,
                    S[1] + xx1,
                    S[2] + xx2,
                    S[3] + xx3,
                    S[4] + xx4,
                    S[5] + xx5,
                    S[6] + xx6,
                    S[7] + xx7,
                )
        for b in range(B):  # step test; finished lanes written out and freed
            r = row[b]
            if r < 0:
                continue
            k[b] += 1
            converged = d2[0, b] <= tol2 * prev2[b]
            if converged or k[b] >= max_it:
                for i in range(n):
                    F[r, i] = _clip(v[i, b], lo[i], hi[i])
                its[r] = k[b] if converged else -k[b]
                row[b] = -1
                active -= 1
                free = True
            else:
                prev2[b] = nf2[0, b]


@njit(f"void({_V}, {_M}, {_M}, {_I})", **_CONTRACT)
def admm_paper_lanes(ws, taus, F, its):
    """The paper's ADMM (admm_paper) on independent demands, each from the cold start, in
    _LANES * _GROUPS lanes that advance one iteration per sweep (structure of arrays; a finished
    lane takes the next demand).  The iteration is admm_paper's rearranged for throughput:

        y = 2 rho2 s - rho2 v + u,   f' = a + Q^-1 y,   u' = u + e + G y,
        v' = f' + v - s,             s' = clip(v'),     stop if ||f' - f||^2 <= tol^2 ||f||^2,

    with u = K^T lambda carried instead of lambda (u' = u + rho1 K^T (tau - K f')), so
    G = -rho1 K^T K Q^-1, a = A tau, e = rho1 K^T (tau - K a) = E tau.  Two n x n products per
    iteration share one pass over y (128 multiply-adds for n = 8 instead of admm_paper's 160),
    the cold first iteration (y = 0: f = v = a, u = e) is done when the demand is loaded, and
    multiply-adds may be fused.  Same iterates in exact arithmetic: the answers agree with
    admm_paper to rounding and the iteration counts are equal (tests/test_allocator_kernels.py).

    ws: layouts.admm_lanes_layout (admm.ADMMAllocator._batch_ws)."""
    _admm_lanes(ws, taus, F, its, F.shape[1])


@njit(f"void({_V}, {_M}, {_M}, {_I})", **_CONTRACT)
def admm_paper_lanes8(ws, taus, F, its):
    """admm_paper_lanes for exactly 8 thrusters: the thruster count is a compile-time constant,
    so the products are unrolled (measured 0.42 -> 0.31 us per demand; same bits as
    admm_paper_lanes)."""
    if F.shape[1] != 8:
        raise ValueError("admm_paper_lanes8 needs 8 thrusters")
    _admm_lanes(ws, taus, F, its, 8)


# --------------------------------------------------------------------------- batch admm-box


@njit(**INLINE)
def _row_times_lanes(M, i, X, rows, b):
    """sum_k M[i, k] X[k, b + l] for the 8 lanes l, each summed in index order."""
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 0.0
    for k in range(rows):
        m = M[i, k]
        x0, x1, x2, x3, x4, x5, x6, x7 = _get8(X, k, b)
        a0 += m * x0
        a1 += m * x1
        a2 += m * x2
        a3 += m * x3
        a4 += m * x4
        a5 += m * x5
        a6 += m * x6
        a7 += m * x7
    return a0, a1, a2, a3, a4, a5, a6, a7


@njit(**INLINE)
def _box_lane(acc, c, z, u, rho, alpha, beta, lo, hi, p):
    """Row i of one lane (see admm_box_batch): x = rho (M (z - u))_i + c_i, v = alpha x + (1 - alpha) z + u,
    and the lane's working-set digit times p = 3^i."""
    x = rho * acc + c
    v = alpha * x + beta * z + u
    return x, v, (v < lo) * p + (v > hi) * (2.0 * p)


@njit(**INLINE)
def _box_step(x, v, z, lo, hi, rho, eps):
    """z' = clip(v), u' = v - z', and whether |x - z'| <= eps and rho |z' - z| <= eps (1.0 / 0.0)."""
    zn = _clip(v, lo, hi)
    return zn, v - zn, 1.0 if abs(x - zn) <= eps else 0.0, 1.0 if rho * abs(zn - z) <= eps else 0.0


@njit(f"void({_T}, {_V}, {_V}, int64, {_M}, {_M}, {_I})", **_OPT)
def admm_box_batch(table, ws, ws0, state, taus, F, its):
    """admm_box on independent demands, each from the cold state (z = u = 0), in _LANES * _GROUPS
    lanes that advance one iteration per sweep (a finished lane takes the next demand).  Each lane
    does admm_box's arithmetic in its order -- the products and updates eight lanes at a time, the
    polish attempt (`_box_polish`) per lane -- so row k is bit-identical to admm_box from the cold
    state.  ws: admm_box's workspace, of which only the constants are read (ws0 and state, the
    other batch loops' cold template, are not needed: every lane starts from z = u = 0)."""
    n = F.shape[1]
    rho, alpha, eps, max_it, check, polish, M, C, lo, hi, pthr = _box_constants(ws, n)
    beta = 1.0 - alpha
    N = taus.shape[0]
    B = _LANES * _GROUPS
    c = np.zeros((n, B))
    z = np.zeros((n, B))
    u = np.zeros((n, B))
    d = np.zeros((n, B))  # z - u
    x = np.zeros((n, B))
    v = np.zeros((n, B))
    code = np.zeros((1, B))  # working set of v (ternary, as a float)
    ok = np.zeros((2, B))  # step test parts: all |x - z| <= eps, all rho |dz| <= eps
    last = np.full(B, -1.0)
    k = np.zeros(B, np.int64)
    due = np.zeros(B, np.int64)  # next iteration with a step test
    row = np.full(B, -1, np.int64)
    nxt = 0
    active = 0
    free = True
    while True:
        if free:
            free = False
            for b in range(B):
                if row[b] >= 0 or nxt >= N:
                    continue
                r = nxt
                nxt += 1
                t = taus[r]
                for i in range(n):
                    c[i, b] = _dot6(C, i, t)
                    z[i, b] = 0.0
                    u[i, b] = 0.0
                    d[i, b] = 0.0
                last[b] = -1.0
                k[b] = 0
                due[b] = check
                row[b] = r
                active += 1
            if active == 0:
                break
        for b in range(B):
            code[0, b] = 0.0
            ok[0, b] = 1.0
            ok[1, b] = 1.0
        for g in range(_GROUPS):
            b = _LANES * g
            p = 1.0
            for i in range(n):
                s = _row_times_lanes(M, i, d, n, b)
                lo_i, hi_i = lo[i], hi[i]
                c8, z8, u8, q8 = _get8(c, i, b), _get8(z, i, b), _get8(u, i, b), _get8(code, 0, b)
                x0, v0, e0 = _box_lane(s[0], c8[0], z8[0], u8[0], rho, alpha, beta, lo_i, hi_i, p)
                x1, v1, e1 = _box_lane(s[1], c8[1], z8[1], u8[1], rho, alpha, beta, lo_i, hi_i, p)
                x2, v2, e2 = _box_lane(s[2], c8[2], z8[2], u8[2], rho, alpha, beta, lo_i, hi_i, p)
                x3, v3, e3 = _box_lane(s[3], c8[3], z8[3], u8[3], rho, alpha, beta, lo_i, hi_i, p)
                x4, v4, e4 = _box_lane(s[4], c8[4], z8[4], u8[4], rho, alpha, beta, lo_i, hi_i, p)
                x5, v5, e5 = _box_lane(s[5], c8[5], z8[5], u8[5], rho, alpha, beta, lo_i, hi_i, p)
                x6, v6, e6 = _box_lane(s[6], c8[6], z8[6], u8[6], rho, alpha, beta, lo_i, hi_i, p)
                x7, v7, e7 = _box_lane(s[7], c8[7], z8[7], u8[7], rho, alpha, beta, lo_i, hi_i, p)
                _put8(x, i, b, x0, x1, x2, x3, x4, x5, x6, x7)
                _put8(v, i, b, v0, v1, v2, v3, v4, v5, v6, v7)
                _put8(
                    code,
                    0,
                    b,
                    q8[0] + e0,
                    q8[1] + e1,
                    q8[2] + e2,
                    q8[3] + e3,
                    q8[4] + e4,
                    q8[5] + e5,
                    q8[6] + e6,
                    q8[7] + e7,
                )
                p *= 3.0
        for g in range(_GROUPS):
            b = _LANES * g
            for i in range(n):
                lo_i, hi_i = lo[i], hi[i]
                x8, v8, z8 = _get8(x, i, b), _get8(v, i, b), _get8(z, i, b)
                A, Z = _get8(ok, 0, b), _get8(ok, 1, b)
                z0, u0, a0, s0 = _box_step(x8[0], v8[0], z8[0], lo_i, hi_i, rho, eps)
                z1, u1, a1, s1 = _box_step(x8[1], v8[1], z8[1], lo_i, hi_i, rho, eps)
                z2, u2, a2, s2 = _box_step(x8[2], v8[2], z8[2], lo_i, hi_i, rho, eps)
                z3, u3, a3, s3 = _box_step(x8[3], v8[3], z8[3], lo_i, hi_i, rho, eps)
                z4, u4, a4, s4 = _box_step(x8[4], v8[4], z8[4], lo_i, hi_i, rho, eps)
                z5, u5, a5, s5 = _box_step(x8[5], v8[5], z8[5], lo_i, hi_i, rho, eps)
                z6, u6, a6, s6 = _box_step(x8[6], v8[6], z8[6], lo_i, hi_i, rho, eps)
                z7, u7, a7, s7 = _box_step(x8[7], v8[7], z8[7], lo_i, hi_i, rho, eps)
                _put8(z, i, b, z0, z1, z2, z3, z4, z5, z6, z7)
                _put8(u, i, b, u0, u1, u2, u3, u4, u5, u6, u7)
                _put8(d, i, b, z0 - u0, z1 - u1, z2 - u2, z3 - u3, z4 - u4, z5 - u5, z6 - u6, z7 - u7)
                _put8(ok, 0, b, A[0] * a0, A[1] * a1, A[2] * a2, A[3] * a3, A[4] * a4, A[5] * a5, A[6] * a6, A[7] * a7)
                _put8(ok, 1, b, Z[0] * s0, Z[1] * s1, Z[2] * s2, Z[3] * s3, Z[4] * s4, Z[5] * s5, Z[6] * s6, Z[7] * s7)
        for b in range(B):  # per lane: polish attempt when the working set changed,
            r = row[b]  # else the step test every check-th iteration, and the cap
            if r < 0:
                continue
            k[b] += 1
            if polish and code[0, b] != last[b]:
                last[b] = code[0, b]
                R = table[int(code[0, b])]
                if _box_polish(R, taus[r], pthr, n):
                    for i in range(n):
                        F[r, i] = _clip(_map_row(R, i, taus[r]), lo[i], hi[i])
                    its[r] = k[b]
                    row[b] = -1
                    active -= 1
                    free = True
                    continue
            solved = False
            if k[b] == due[b]:  # (a counter: an integer modulo per lane is slow)
                due[b] += check
                solved = ok[0, b] * ok[1, b] != 0.0
            if solved or k[b] >= max_it:
                for i in range(n):
                    F[r, i] = z[i, b]
                its[r] = k[b] if solved else -k[b]
                row[b] = -1
                active -= 1
                free = True


numba.config.SLP_VECTORIZE = _SLP_SAVED
