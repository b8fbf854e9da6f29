"""Compiled (numba) kernels of ``power-optimal``, both on the problem's 6-D dual and warm-started
from the previous step: ``power_pwl``, an exact active-set method for piecewise-linear power terms
(below), and ``power_law_newton``, Newton's method for the smooth power law (its docstring); and
``lower_hull``, the T200 envelope's hull.

Problem (per step):  min_f  sum_i phi_i(f_i) + w ||K f - tau||^2,  lo <= f <= hi,  phi_i convex
piecewise linear.  In the box, phi_i has vertices V_i0 = lo_i < ... < V_im = hi_i and segment
slopes S_i1 < ... < S_im (segment k joins V_i,k-1 and V_ik; equal neighbouring slopes merged).

Dual (Fenchel, y = 2w (K f - tau), u = K^T y, g = -u):
    min_y  G(y) = tau^T y + ||y||^2 / (4w) + sum_i h_i(u_i),   h_i(u) = max_{f in box} (-u f - phi_i(f)),
strongly convex, so y* (the optimal residual times 2w) is unique.  For g_i = -u_i strictly
between S_ij and S_i,j+1 the thruster sits at vertex j (f_i = V_ij); at g_i = S_ij exactly ("pinned"
at the kink of segment j) f_i may be anywhere in [V_i,j-1, V_ij] and is the multiplier of the
equality u_i = -S_ij.  Optimality: every pinned f_i inside its segment.

Iteration (a primal active-set method on G, whose "constraints" are the kinks):
1. with the pinned set A and the vertices of the others, solve the equality-constrained
   problem (EQP): 2w K_A^T K_A f_A = 2w K_A^T r0 - S_A,  r0 = tau - sum_{i not in A} k_i V_i,j_i;
   its minimiser y_e = 2w (K_A f_A - r0);
2. exact line search on G along d = y_e - y (piecewise quadratic): phi'(t) = -c1 (1 - t) in the
   first piece, c1 = ||d||^2 / (2w), and crossing a kink of thruster i (rate delta_i = k_i^T d)
   moves f_i to the next vertex and raises phi' by delta_i (V_old - V_new) > 0.  The search stops at
   the root of phi' inside a piece, or at a kink where phi' changes sign, which pins that thruster;
3. at the EQP minimiser (root in the first piece): if a pinned f_i leaves its segment by more
   than 1e-9 (1 + |V|), unpin the worst one at the vertex it leaves towards; otherwise done.

Every kink added has delta_i != 0 while K_A^T d = 0, so K_A keeps full column rank (|A| <= 6);
a thruster whose k_i lies in span(K_A) (on the BlueROV2 Heavy, any four vertical or four horizontal
thrusters are dependent) keeps u_i along d exactly, so its rate is set to 0 rather than rounding
noise, which would cross or pin a dependent kink.  A near-singular K_A^T K_A (pivot below 1e-12
of its diagonal) or MAX_ITERATIONS outer iterations return minus the iteration count, and the
allocator then solves with Clarabel.

Layout: the power terms on the whole line as ``bp`` (n, B) interior breakpoints (increasing,
``nb[i]`` used) and ``sl`` (n, B + 1) slopes (sl[i, k] left of bp[i, k], sl[i, nb[i]] right of the
last; end segments extended).  ``y`` (6,) is the warm-start state, read and written.  Conventions as
in allocators.compiled_tables (explicit signature, on-disk cache, iteration count returned).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..dynamics.kernel_options import INLINE, KERNEL_RAISING

_OPT = KERNEL_RAISING
_V = "float64[::1]"
_M = "float64[:, ::1]"

MAX_ITERATIONS = 200  # outer iterations (EQP solves); each line search may cross any number of kinks


@njit(**INLINE)
def _finite_start(tau, y):
    """False if tau has a non-finite entry (the kernel then fails: the step goes to Clarabel); a
    non-finite warm start y is reset to 0."""
    ok = True
    for r in range(6):
        ok = ok and np.isfinite(y[r])
    if not ok:
        for r in range(6):
            y[r] = 0.0
    for r in range(6):
        if not np.isfinite(tau[r]):
            return False
    return True


@njit(**INLINE)
def _box_pieces(bp, sl, nb, lo, hi, V, S, m):
    """Vertices V[i, 0..m_i] and slopes S[i, 1..m_i] of phi_i restricted to [lo_i, hi_i]."""
    n = lo.shape[0]
    for i in range(n):
        a, b = lo[i], hi[i]
        V[i, 0] = a
        k = 0
        while k < nb[i] and bp[i, k] <= a:
            k += 1
        c = 0
        if b > a:
            s_cur = sl[i, k]
            while k < nb[i] and bp[i, k] < b:
                s_next = sl[i, k + 1]
                if s_next != s_cur:  # a kink (equal slopes: the segment goes on)
                    c += 1
                    V[i, c] = bp[i, k]
                    S[i, c] = s_cur
                    s_cur = s_next
                k += 1
            c += 1
            V[i, c] = b
            S[i, c] = s_cur
        m[i] = c


@njit(**INLINE)
def _vertex(S, i, mi, g):
    """The vertex j of thruster i optimal at g = -u: the number of slopes S[i, 1..m_i] below g."""
    j = 0
    while j < mi and S[i, j + 1] < g:
        j += 1
    return j


@njit(**INLINE)
def _cholesky_solve(M, b, na):
    """b = M^-1 b for the SPD M[:na, :na] (lower triangle read), M's lower triangle overwritten by
    its Cholesky factor L; False if a pivot falls below 1e-12 of its diagonal entry (singular)."""
    for a in range(na):
        diag = M[a, a]
        for c in range(a):
            diag -= M[a, c] * M[a, c]
        if not diag > 1e-12 * M[a, a]:
            return False
        M[a, a] = np.sqrt(diag)
        for r in range(a + 1, na):
            acc = M[r, a]
            for c in range(a):
                acc -= M[r, c] * M[a, c]
            M[r, a] = acc / M[a, a]
    for a in range(na):
        acc = b[a]
        for c in range(a):
            acc -= M[a, c] * b[c]
        b[a] = acc / M[a, a]
    for a in range(na - 1, -1, -1):
        acc = b[a]
        for c in range(a + 1, na):
            acc -= M[c, a] * b[c]
        b[a] = acc / M[a, a]
    return True


@njit(**INLINE)
def _eqp(K, w, tau, V, S, j, pin, idx, na, fA, ye, M):
    """Solve the EQP of the pinned set idx[:na]: f_A into fA, y_e into ye; False if K_A^T K_A is
    numerically singular."""
    n = K.shape[1]
    r0 = np.empty(6)
    for r in range(6):
        r0[r] = tau[r]
    for i in range(n):
        if pin[i] == 0:
            v = V[i, j[i]]
            for r in range(6):
                r0[r] -= K[r, i] * v
    for a in range(na):
        ia = idx[a]
        acc = 0.0
        for r in range(6):
            acc += K[r, ia] * r0[r]
        fA[a] = acc - S[ia, pin[ia]] / (2.0 * w)
        for b in range(a + 1):
            acc = 0.0
            for r in range(6):
                acc += K[r, ia] * K[r, idx[b]]
            M[a, b] = acc
    if not _cholesky_solve(M, fA, na):
        return False
    for r in range(6):
        acc = -r0[r]
        for a in range(na):
            acc += K[r, idx[a]] * fA[a]
        ye[r] = 2.0 * w * acc
    return True


@njit(**INLINE)
def _next_kink(S, m, j, g0, delta, i):
    """Step t at which g_i = g0_i - t delta_i reaches the next kink of vertex j_i (inf if none)."""
    if delta > 0.0 and j[i] >= 1:
        return max((g0[i] - S[i, j[i]]) / delta, 0.0)
    if delta < 0.0 and j[i] < m[i]:
        return max((g0[i] - S[i, j[i] + 1]) / delta, 0.0)
    return np.inf


@njit(**INLINE)
def _in_span(K, M, idx, na, i):
    """Whether k_i lies in span(K_A) (squared distance below 1e-11 ||k_i||^2), with M holding the
    Cholesky factor L of K_A^T K_A: distance^2 = ||k_i||^2 - ||L^-1 K_A^T k_i||^2."""
    z = np.empty(6)
    kk = 0.0
    for r in range(6):
        kk += K[r, i] * K[r, i]
    dist = kk
    for a in range(na):
        acc = 0.0
        for r in range(6):
            acc += K[r, idx[a]] * K[r, i]
        for c in range(a):
            acc -= M[a, c] * z[c]
        z[a] = acc / M[a, a]
        dist -= z[a] * z[a]
    return dist <= 1e-11 * kk


@njit(**INLINE)
def _line_search(K, w, y, ye, V, S, m, j, pin, g0, dl, tk, M, idx, na):
    """Exact minimisation of G along d = ye - y (step 2); moves y and the vertices j, may pin one
    thruster. Returns 1 if it ended at the EQP minimiser (no kink crossed, none pinned), else 0."""
    n = K.shape[1]
    d = np.empty(6)
    c1 = 0.0
    for r in range(6):
        d[r] = ye[r] - y[r]
        c1 += d[r] * d[r]
    c1 /= 2.0 * w
    if c1 == 0.0:
        return 1
    for i in range(n):
        acc = 0.0
        scale = 0.0
        for r in range(6):
            acc += K[r, i] * d[r]
            scale += abs(K[r, i] * d[r])
        # a thruster whose k_i is in span(K_A) keeps u_i (K_A^T d = 0): its rate is rounding
        dl[i] = acc if abs(acc) > 1e-13 * scale and not (pin[i] == 0 and _in_span(K, M, idx, na, i)) else 0.0
        g = 0.0
        for r in range(6):
            g -= K[r, i] * y[r]
        g0[i] = g
        tk[i] = _next_kink(S, m, j, g0, dl[i], i) if pin[i] == 0 else np.inf
    t, D, crossed = 0.0, -c1, 0
    while True:
        ib, tb = -1, np.inf
        for i in range(n):
            if tk[i] < tb:
                ib, tb = i, tk[i]
        t_root = t - D / c1
        if ib < 0 or t_root <= tb:
            if crossed == 0:
                for r in range(6):
                    y[r] = ye[r]
                return 1
            t = t_root
            break
        D += c1 * (tb - t)
        t = tb
        jo = j[ib]
        jn = jo - 1 if dl[ib] > 0.0 else jo + 1
        D += dl[ib] * (V[ib, jo] - V[ib, jn])
        if D >= 0.0:  # the minimum is at this kink: pin thruster ib on the segment it crosses
            pin[ib] = jo if dl[ib] > 0.0 else jo + 1
            break
        j[ib] = jn
        crossed += 1
        tk[ib] = _next_kink(S, m, j, g0, dl[ib], ib)
    for r in range(6):
        y[r] += t * d[r]
    return 0


@njit(f"int64({_M}, float64, {_M}, {_M}, int64[::1], {_V}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def power_pwl(K, w, bp, sl, nb, lo, hi, tau, y, out):
    """out = argmin sum_i phi_i(f_i) + w ||K f - tau||^2 in [lo, hi] (module docstring); y the dual
    warm start, updated.  Returns the outer iteration count, negative if it failed."""
    n = K.shape[1]
    B = bp.shape[1] + 2
    V, S = np.empty((n, B)), np.empty((n, B))
    m, j, pin, idx = np.empty(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64), np.empty(n, np.int64)
    g0, dl, tk, fA = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    ye, M = np.empty(6), np.empty((6, 6))
    if not _finite_start(tau, y):
        return -1
    _box_pieces(bp, sl, nb, lo, hi, V, S, m)
    for i in range(n):
        g = 0.0
        for r in range(6):
            g -= K[r, i] * y[r]
        j[i] = _vertex(S, i, m[i], g)
    for it in range(1, MAX_ITERATIONS + 1):
        na = 0
        for i in range(n):
            if pin[i] != 0:
                idx[na] = i
                na += 1
        if na > 6 or not _eqp(K, w, tau, V, S, j, pin, idx, na, fA, ye, M):
            return -it
        if _line_search(K, w, y, ye, V, S, m, j, pin, g0, dl, tk, M, idx, na) == 0:
            continue
        worst, ia = 0.0, -1  # at the EQP minimiser: is every pinned thrust inside its segment?
        for a in range(na):
            i, p = idx[a], pin[idx[a]]
            below, above = V[i, p - 1] - fA[a], fA[a] - V[i, p]
            excess = max(below, above) / (1.0 + abs(V[i, p - 1]) + abs(V[i, p]))
            if excess > 1e-9 and excess > worst:
                worst, ia = excess, a
        if ia < 0:
            for i in range(n):
                out[i] = V[i, j[i]]
            for a in range(na):
                i, p = idx[a], pin[idx[a]]
                out[i] = min(max(fA[a], V[i, p - 1]), V[i, p])
            return it
        i, p = idx[ia], pin[idx[ia]]
        j[i] = p if fA[ia] > V[i, p] else p - 1
        pin[i] = 0
    return -MAX_ITERATIONS


@njit(f"int64({_V}, {_V}, int64[::1], int64[::1])", **_OPT)
def lower_hull(x, y, order, hull):
    """model.t200._lower_hull compiled: the indices of the lower convex hull of the points (x, y)
    visited in `order` (np.lexsort((y, x))) by Andrew's monotone chain with the same cross-product
    test, written to hull[:count]; returns count."""
    count = 0
    for i in order:
        while count >= 2:
            a, b = hull[count - 2], hull[count - 1]
            if (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a]) > 0:
                break
            count -= 1
        hull[count] = i
        count += 1
    return count


@njit(**INLINE)
def _law_point(K, a, cf, cr, lo, hi, y, f, dfdg):
    """At the dual point y, per thruster: g = -k_i^T y, f_i = F_i(g) = the minimiser of
    P_i(f) - g f in the box, sign(g) (|g| / (a c_+-))^(1 / (a - 1)) clipped, and dF_i/dg =
    F / ((a - 1) g) inside the box (0 at g = 0 and when clipped)."""
    for i in range(K.shape[1]):
        g = 0.0
        for r in range(6):
            g -= K[r, i] * y[r]
        x = 0.0 if g == 0.0 else (abs(g) / (a * (cf if g > 0.0 else cr))) ** (1.0 / (a - 1.0))
        x = x if g > 0.0 else -x
        d = 0.0 if g == 0.0 else x / ((a - 1.0) * g)
        if x <= lo[i]:
            x, d = lo[i], 0.0
        if x >= hi[i]:
            x, d = hi[i], 0.0
        f[i], dfdg[i] = x, d


@njit(**INLINE)
def _law_gradient(K, w, tau, y, f, grad):
    """grad G(y) = tau + y / (2w) - K f into grad; returns ||K f - tau||^2."""
    res2 = 0.0
    for r in range(6):
        acc = 0.0
        for i in range(K.shape[1]):
            acc += K[r, i] * f[i]
        grad[r] = tau[r] + y[r] / (2.0 * w) - acc
        res2 += (acc - tau[r]) * (acc - tau[r])
    return res2


@njit(**INLINE)
def _law_slope(K, w, a, cf, cr, lo, hi, tau, y, p, t, yt, f, dfdg, grad):
    """phi'(t) = p . grad G(y + t p)."""
    for r in range(6):
        yt[r] = y[r] + t * p[r]
    _law_point(K, a, cf, cr, lo, hi, yt, f, dfdg)
    _law_gradient(K, w, tau, yt, f, grad)
    s = 0.0
    for r in range(6):
        s += p[r] * grad[r]
    return s


@njit(**INLINE)
def _law_line_search(K, w, a, cf, cr, lo, hi, tau, y, p, s0, yt, f, dfdg, grad):
    """The step t minimising G(y + t p) (phi' increasing, phi'(0) = s0 < 0): t doubled from 1 until
    phi' >= 0 (at most 60 times), then Illinois regula falsi until |phi'| <= 1e-9 |s0| or the
    bracket is 1e-13 of t; the end with the smaller |phi'|."""
    ta, sa, tb = 0.0, s0, 1.0
    sb = _law_slope(K, w, a, cf, cr, lo, hi, tau, y, p, tb, yt, f, dfdg, grad)
    k = 0
    while sb < 0.0 and k < 60:
        ta, sa, tb = tb, sb, 2.0 * tb
        sb = _law_slope(K, w, a, cf, cr, lo, hi, tau, y, p, tb, yt, f, dfdg, grad)
        k += 1
    side = 0
    for _ in range(100):
        if sb <= 0.0 or tb - ta <= 1e-13 * tb:
            break
        tm = (ta * sb - tb * sa) / (sb - sa)
        sm = _law_slope(K, w, a, cf, cr, lo, hi, tau, y, p, tm, yt, f, dfdg, grad)
        if abs(sm) <= 1e-9 * -s0:
            return tm
        if sm < 0.0:
            ta, sa = tm, sm
            if side == -1:
                sb *= 0.5
            side = -1
        else:
            tb, sb = tm, sm
            if side == 1:
                sa *= 0.5
            side = 1
    return ta if -sa < sb else tb


@njit(f"int64({_M}, float64, float64, float64, float64, {_V}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def power_law_newton(K, w, a, cf, cr, lo, hi, tau, y, out):
    """out = argmin sum_i c_+- |f_i|^a + w ||K f - tau||^2 in [lo, hi] (a > 1, c_+- > 0) by Newton's
    method on the same dual G, warm-started from y (updated); returns the iteration count,
    negative after MAX_ITERATIONS.

    h_i(u) = max_f (g f - P_i(f)) is C^1 with h_i' = -F_i; its curvature dF/dg stays finite at g = 0
    for a <= 2, where the primal P'' is infinite (the kink of the power fit at f = 0 is harmless in
    the dual). Hessian I / (2w) + K diag(dF/dg) K^T (positive definite), step by exact line search
    (a saturated thruster's narrow unsaturated range of g makes G nearly piecewise linear, which
    stalls Armijo backtracking). f = F(-K^T y) is feasible and its duality gap is exactly
    w ||grad G||^2 = ||y - 2w (K f - tau)||^2 / (4w): the kernel stops when every entry of
    y - 2w (K f - tau) is below 1e-9 max(1, |y|_inf), which also makes the optimality conditions
    of f hold to that (g = -k_i^T y is then 2w k_i^T (tau - K f) to 1e-9 of |y|)."""
    n = K.shape[1]
    f, dfdg, grad, p, yt, H = np.empty(n), np.empty(n), np.empty(6), np.empty(6), np.empty(6), np.empty((6, 6))
    if not _finite_start(tau, y):
        return -1
    for it in range(1, MAX_ITERATIONS + 1):
        _law_point(K, a, cf, cr, lo, hi, y, f, dfdg)
        _law_gradient(K, w, tau, y, f, grad)
        gap, scale, s0 = 0.0, 1.0, 0.0
        for r in range(6):
            gap, scale = max(gap, abs(2.0 * w * grad[r])), max(scale, abs(y[r]))
            p[r] = -grad[r]
            for c in range(r + 1):
                acc = 1.0 / (2.0 * w) if r == c else 0.0
                for i in range(n):
                    acc += K[r, i] * dfdg[i] * K[c, i]
                H[r, c] = acc
        if gap <= 1e-9 * scale:  # y = 2w (K f - tau) to 1e-9
            for i in range(n):
                out[i] = f[i]
            return it
        if not _cholesky_solve(H, p, 6):
            return -it
        for r in range(6):
            s0 += grad[r] * p[r]
        t = _law_line_search(K, w, a, cf, cr, lo, hi, tau, y, p, s0, yt, f, dfdg, grad)
        for r in range(6):
            y[r] += t * p[r]
    return -MAX_ITERATIONS
