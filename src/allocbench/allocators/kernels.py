"""Compiled (numba) kernels of the classic allocators: one per-call kernel and one batch loop each.

Imported lazily: the allocator modules call `active_set.compiled_kernels()` in their constructors
(never at import), so `import allocbench` and `allocbench --help` do not import numba.  The first
process on a machine compiles the kernels (explicit signatures, so all of them at the first import
of this module); later processes load them from numba's on-disk cache (`cache=True`, in
allocators/__pycache__ or NUMBA_CACHE_DIR).

The readable numpy implementation of each kernel stays in its allocator class
(`_solve_reference`), used when numba is unavailable, when ``ALLOCBENCH_JIT=0``, or when a
precomputed table is missing (more than 8 thrusters); tests/test_allocator_kernels.py checks that
both agree to 1e-12.  The kernels do the same arithmetic in the same order, except that dot
products are summed left to right instead of by BLAS (last-bit differences).

Conventions (chosen for the per-call overhead, which dominates at these sizes):

- every kernel takes at most four arrays: constant data (and, where stated, the warm-start state)
  in one float64 workspace ``ws`` laid out by the allocator class, a precomputed table where the
  method needs one, the demand ``tau`` (6,) and the caller's fresh thrust array ``out`` (n,);
- the return value is the iteration count, negative if the iteration cap was hit
  (status ``max_iterations``); 0 for the closed-form methods;
- explicit signatures (C-contiguous float64 arrays): any other argument type raises TypeError in
  the dispatcher, and the allocator retries with a float64 copy (never a silent recompile inside a
  timed call);
- ternary active-set codes: thruster i contributes digit d_i * 3^i, d_i = 0 free, 1 at f_min, 2 at
  f_max; ``table[code]`` is the affine map of that working set (see active_set.ActiveSetCache).

Batch loops (``*_batch``) solve each row of ``taus`` (N, 6) independently from the cold state:
before each row the state part ``ws[state:]`` is copied from the cold template ``ws0``; they call
the same per-call kernel, so a batch row is bit-identical to ``reset(); solve(tau)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

_OPT = dict(cache=True, nogil=True, boundscheck=False)

# numba leaves LLVM's SLP (straight-line) vectoriser off by default; the lane-parallel kernels
# need it (4 independent accumulators -> one vector). Switched on while this module compiles,
# restored at its end; it does not change results (no reassociation, no FMA contraction).
_SLP_SAVED = numba.config.SLP_VECTORIZE
numba.config.SLP_VECTORIZE = 1

_V = "float64[::1]"
_M = "float64[:, ::1]"
_T = "float64[:, :, ::1]"
_I = "int64[::1]"

# --------------------------------------------------------------------------- pseudoinverse family


@njit(f"int64({_M}, {_V}, {_V})", **_OPT)
def pinv_clip(M, tau, out):
    """out = clip(T tau);  M (n, 8) = [T | f_min | f_max]."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(6):
            acc += M[i, j] * tau[j]
        if acc < M[i, 6]:
            acc = M[i, 6]
        if acc > M[i, 7]:
            acc = M[i, 7]
        out[i] = acc
    return 0


@njit(f"int64({_M}, {_V}, {_V})", **_OPT)
def pinv_scaled(M, tau, out):
    """M (3n, 8): rows [T; T / f_max; T / f_min] in columns 0-5, f_min / f_max in columns 6 / 7
    of the first n rows.  out = clip(s T tau), s = 1 / max(1, max utilisation)."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(6):
            acc += M[i, j] * tau[j]
        out[i] = acc
    u = -math.inf                       # = util[util.argmax()]: the first NaN, else the max
    for i in range(n, 3 * n):
        acc = 0.0
        for j in range(6):
            acc += M[i, j] * tau[j]
        if acc != acc:
            u = acc
            break
        if acc > u:
            u = acc
    if u > 1.0:
        s = 1.0 / u
        for i in range(n):
            out[i] = out[i] * s
    for i in range(n):
        x = out[i]
        if x < M[i, 6]:
            x = M[i, 6]
        if x > M[i, 7]:
            x = M[i, 7]
        out[i] = x
    return 0


@njit(f"int64({_T}, {_V}, {_V}, {_V})", **_OPT)
def pinv_redistributed(table, ws, tau, out):
    """table (3^n, 2n, 7): [f; -f] = R [tau; 1] per saturated set;  ws = [f_min | f_max | f (n)].

    Solve, hold every violator at the bound it crossed, re-solve, at most n + 1 times."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    f = ws[2 * n:3 * n]
    code = 0
    it = 0
    for it in range(1, n + 2):
        R = table[code]
        for i in range(n):
            acc = 0.0
            for j in range(6):
                acc += R[i, j] * tau[j]
            f[i] = acc + R[i, 6]
        add = 0
        p = 1
        for i in range(n):
            if f[i] < ws[i]:
                add += p
            elif f[i] > ws[n + i]:
                add += 2 * p
            p *= 3
        if add == 0:
            break
        code += add                      # violators are free (held rows are exact bounds)
    for i in range(n):
        x = f[i]
        if x < ws[i]:
            x = ws[i]
        if x > ws[n + i]:
            x = ws[n + i]
        out[i] = x
    return it


# --------------------------------------------------------------------------- active-set WLS


@njit(f"int64({_T}, {_V}, {_V}, {_V})", **_OPT)
def wls(table, ws, tau, out):
    """Härkegård's active set (active_set.WLSAllocator) with the maps of all 3^n working sets.

    table (3^n, 3n, 7): [f_c; -f_c; lambda] = R [tau; 1].
    ws = [f_min (n) | f_max (n) | -tol | max_iterations | f (n) | code | f_c (n) | lambda (n)],
    state (warm start) = f and code."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    lo = ws[0:n]
    hi = ws[n:2 * n]
    ntol = ws[2 * n]
    max_it = int(ws[2 * n + 1])
    f = ws[2 * n + 2:3 * n + 2]
    code = int(ws[3 * n + 2])
    fc = ws[3 * n + 3:4 * n + 3]
    lam = ws[4 * n + 3:5 * n + 3]
    for it in range(1, max_it + 1):
        R = table[code]
        infeasible = False
        for i in range(n):
            acc = 0.0
            for j in range(6):
                acc += R[i, j] * tau[j]
            acc += R[i, 6]
            fc[i] = acc
            if acc < lo[i] or acc > hi[i]:
                infeasible = True
        dual_bad = False
        for i in range(n):
            r = 2 * n + i
            acc = 0.0
            for j in range(6):
                acc += R[r, j] * tau[j]
            acc += R[r, 6]
            lam[i] = acc
            if acc < ntol:
                dual_bad = True
        if not infeasible and not dual_bad:
            for i in range(n):
                f[i] = fc[i]
                out[i] = fc[i]
            ws[3 * n + 2] = code
            return it
        if infeasible:                   # step towards f_c until a bound blocks; hold it
            alpha = 2.0
            jb = -1
            jup = False
            for i in range(n):
                low = fc[i] < lo[i]
                up = fc[i] > hi[i]
                if low or up:
                    target = lo[i] if low else hi[i]
                    denom = fc[i] - f[i]
                    a = (target - f[i]) / denom if denom != 0.0 else 0.0
                    if a < alpha:
                        alpha = a
                        jb = i
                        jup = up
            alpha = min(max(alpha, 0.0), 1.0)
            for i in range(n):
                x = f[i] + alpha * (fc[i] - f[i])
                if x < lo[i]:
                    x = lo[i]
                if x > hi[i]:
                    x = hi[i]
                f[i] = x
            f[jb] = hi[jb] if jup else lo[jb]
            code += (2 if jup else 1) * 3 ** jb
        else:                            # feasible; release the most negative multiplier
            jm = 0
            for i in range(n):
                f[i] = fc[i]
            for i in range(1, n):
                if lam[i] < lam[jm]:
                    jm = i
            p = 3 ** jm
            code -= ((code // p) % 3) * p
    ws[3 * n + 2] = code
    for i in range(n):
        x = f[i]
        if x < lo[i]:
            x = lo[i]
        if x > hi[i]:
            x = hi[i]
        out[i] = x
    return -max_it


# --------------------------------------------------------------------------- ADMM


@njit(inline="always")
def _admm_constants(ws, n):
    """The constant part of the paper-ADMM workspace (layout in admm_paper): rho1, rho2, tol,
    max_iterations, Q^-T, K, K^T, A^T, f_min, f_max as views, and the offset of the state."""
    o = 4
    QiT = ws[o:o + n * n].reshape((n, n))
    o += n * n
    K = ws[o:o + 6 * n].reshape((6, n))
    o += 6 * n
    KT = ws[o:o + 6 * n].reshape((n, 6))
    o += 6 * n
    AT = ws[o:o + 6 * n].reshape((6, n))
    o += 6 * n
    return ws[0], ws[1], ws[2], int(ws[3]), QiT, K, KT, AT, ws[o:o + n], ws[o + n:o + 2 * n], o + 2 * n


@njit(f"int64({_V}, {_V}, {_V})", **_OPT)
def admm_paper(ws, tau, out):
    """The paper's ADMM, eqs. (7)-(11) (admm.ADMMAllocator), state [s, lambda, v, f]:

        f' = A tau + Q^-1 (2 rho2 s - rho2 v + K^T lambda),   v' = f' + v - s,   s' = clip(v'),
        lambda' = lambda + rho1 (tau - K f'),                 stop if ||f' - f|| <= tol ||f||.

    ws = [rho1, rho2, tol, max_iterations | Q^-T (n, n) | K (6, n) | K^T (n, 6) | A^T (6, n) |
          f_min | f_max | s | lambda (6) | v | f | scratch a, r, f' (n each), K f' (6)].
    Matrix-vector products are accumulated column by column (axpy form: vectorisable inner loops,
    no dependent chain of adds), each entry still summed in index order."""
    n = out.shape[0]
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    rho1, rho2, tol, max_it, QiT, K, KT, AT, lo, hi, o = _admm_constants(ws, n)
    two_rho2 = 2.0 * rho2
    s = ws[o:o + n]
    lam = ws[o + n:o + n + 6]
    v = ws[o + n + 6:o + 2 * n + 6]
    f = ws[o + 2 * n + 6:o + 3 * n + 6]
    o += 3 * n + 6
    a = ws[o:o + n]
    r = ws[o + n:o + 2 * n]
    fn = ws[o + 2 * n:o + 3 * n]
    kf = ws[o + 3 * n:o + 3 * n + 6]
    for i in range(n):
        a[i] = 0.0
    for j in range(6):
        t = tau[j]
        for i in range(n):
            a[i] += AT[j, i] * t
    nf2 = 0.0
    for i in range(n):
        nf2 += f[i] * f[i]
    norm_f = math.sqrt(nf2)
    converged = False
    k = 0
    for k in range(1, max_it + 1):
        for i in range(n):                          # r = 2 rho2 s - rho2 v + K^T lambda
            r[i] = 0.0
        for j in range(6):
            lj = lam[j]
            for i in range(n):
                r[i] += K[j, i] * lj
        for i in range(n):
            r[i] = two_rho2 * s[i] - rho2 * v[i] + r[i]
            fn[i] = 0.0
        for j in range(n):                          # f' = a + Q^-1 r
            rj = r[j]
            for i in range(n):
                fn[i] += QiT[j, i] * rj
        for j in range(6):
            kf[j] = 0.0
        d2 = 0.0
        nf2 = 0.0
        for i in range(n):
            x = a[i] + fn[i]
            fn[i] = x
            d = x - f[i]
            d2 += d * d
            nf2 += x * x
            for j in range(6):                      # K f'
                kf[j] += KT[i, j] * x
        for j in range(6):
            lam[j] = lam[j] + rho1 * (tau[j] - kf[j])
        for i in range(n):
            vi = fn[i] + v[i] - s[i]
            v[i] = vi
            if vi < lo[i]:
                vi = lo[i]
            if vi > hi[i]:
                vi = hi[i]
            s[i] = vi
            f[i] = fn[i]
        if math.sqrt(d2) <= tol * norm_f:
            converged = True
            break
        norm_f = math.sqrt(nf2)
    for i in range(n):
        out[i] = s[i]
    return k if converged else -k


@njit(f"int64({_T}, {_V}, {_V}, {_V})", **_OPT)
def admm_box(table, ws, tau, out):
    """ADMM splitting only the box, over-relaxed, with active-set polish (admm.BoxADMMAllocator):

        x = rho M (z - u) + C tau,  v = alpha x + (1 - alpha) z + u,  z' = clip(v),  u' = v - z'.

    table (3^n, 4n, 7): [f; u; -f; lambda] = map [tau; 1] per active set (polish), or (1, 1, 7)
    when polish is off.  ws = [rho, alpha, eps, max_iterations, check_interval, polish |
    M (n, n) | C (n, 6) | f_min | f_max | polish thresholds (4n) | z | u | scratch c, x, v, z_old]."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    rho = ws[0]
    alpha = ws[1]
    eps = ws[2]
    max_it = int(ws[3])
    check = int(ws[4])
    polish = ws[5] != 0.0
    o = 6
    M = ws[o:o + n * n].reshape((n, n))
    o += n * n
    C = ws[o:o + 6 * n].reshape((n, 6))
    o += 6 * n
    lo = ws[o:o + n]
    hi = ws[o + n:o + 2 * n]
    o += 2 * n
    pthr = ws[o:o + 4 * n]
    o += 4 * n
    z = ws[o:o + n]
    u = ws[o + n:o + 2 * n]
    o += 2 * n
    c = ws[o:o + n]
    x = ws[o + n:o + 2 * n]
    v = ws[o + 2 * n:o + 3 * n]
    z_old = ws[o + 3 * n:o + 4 * n]
    for i in range(n):
        acc = 0.0
        for j in range(6):
            acc += C[i, j] * tau[j]
        c[i] = acc
    last = -1
    solved = False
    k = 0
    for k in range(1, max_it + 1):
        code = 0
        p = 1
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += M[i, j] * (z[j] - u[j])
            xi = rho * acc + c[i]
            x[i] = xi
            vi = alpha * xi + (1.0 - alpha) * z[i] + u[i]
            v[i] = vi
            if vi < lo[i]:
                code += p
            elif vi > hi[i]:
                code += 2 * p
            p *= 3
        if polish and code != last:
            last = code
            R = table[code]
            ok = True
            for r in range(4 * n):
                if n <= r < 2 * n:
                    continue             # u rows: threshold -inf
                acc = 0.0
                for j in range(6):
                    acc += R[r, j] * tau[j]
                acc += R[r, 6]
                if acc < pthr[r]:
                    ok = False
                    break
            if ok:
                for i in range(n):
                    acc = 0.0
                    for j in range(6):
                        acc += R[i, j] * tau[j]
                    fi = acc + R[i, 6]
                    if fi < lo[i]:
                        fi = lo[i]
                    if fi > hi[i]:
                        fi = hi[i]
                    z[i] = fi
                    acc = 0.0
                    for j in range(6):
                        acc += R[n + i, j] * tau[j]
                    u[i] = acc + R[n + i, 6]
                solved = True
                break
        for i in range(n):
            z_old[i] = z[i]
            zi = v[i]
            if zi < lo[i]:
                zi = lo[i]
            if zi > hi[i]:
                zi = hi[i]
            z[i] = zi
            u[i] = v[i] - zi
        if k % check == 0:
            ok = True
            for i in range(n):
                if not abs(x[i] - z[i]) <= eps:
                    ok = False
                    break
            if ok:
                for i in range(n):
                    if not rho * abs(z[i] - z_old[i]) <= eps:
                        ok = False
                        break
                if ok:
                    solved = True
                    break
    for i in range(n):
        out[i] = z[i]
    return k if solved else -k


# --------------------------------------------------------------------------- batch loops


@njit(f"void({_M}, {_M}, {_M})", **_OPT)
def pinv_clip_batch(M, taus, F):
    for k in range(taus.shape[0]):
        pinv_clip(M, taus[k], F[k])


@njit(f"void({_M}, {_M}, {_M})", **_OPT)
def pinv_scaled_batch(M, taus, F):
    for k in range(taus.shape[0]):
        pinv_scaled(M, taus[k], F[k])


@njit(f"void({_T}, {_V}, {_M}, {_M}, {_I})", **_OPT)
def pinv_redistributed_batch(table, ws, taus, F, its):
    for k in range(taus.shape[0]):
        its[k] = pinv_redistributed(table, ws, taus[k], F[k])


@njit(f"void({_T}, {_V}, {_V}, int64, {_M}, {_M}, {_I})", **_OPT)
def wls_batch(table, ws, ws0, state, taus, F, its):
    for k in range(taus.shape[0]):
        ws[state:] = ws0[state:]
        its[k] = wls(table, ws, taus[k], F[k])


@njit(f"void({_V}, {_V}, int64, {_M}, {_M}, {_I})", **_OPT)
def admm_paper_batch(ws, ws0, state, taus, F, its):
    for k in range(taus.shape[0]):
        ws[state:] = ws0[state:]
        its[k] = admm_paper(ws, taus[k], F[k])


@njit(f"void({_T}, {_V}, {_V}, int64, {_M}, {_M}, {_I})", **_OPT)
def admm_box_batch(table, ws, ws0, state, taus, F, its):
    for k in range(taus.shape[0]):
        ws[state:] = ws0[state:]
        its[k] = admm_box(table, ws, taus[k], F[k])


# --------------------------------------------------------------------------- lane-parallel ADMM

_LANES = 8          # demands advanced together in registers (two 256-bit vectors of float64)
_CHUNKS = 8         # lanes in flight = _LANES * _CHUNKS (measured: 4 x 8 lanes 0.67 us per QP,
                    # 8 x 8 0.52 us, 16 x 2 0.54 us; two output rows per pass spill registers)


@njit(inline="always")
def _acc8(M, col, X, rows, b):
    """sum_k M[k, col] * X[k, b + l] for the 8 lanes l, each summed in index order."""
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 0.0
    for k in range(rows):
        m = M[k, col]
        a0 += m * X[k, b]
        a1 += m * X[k, b + 1]
        a2 += m * X[k, b + 2]
        a3 += m * X[k, b + 3]
        a4 += m * X[k, b + 4]
        a5 += m * X[k, b + 5]
        a6 += m * X[k, b + 6]
        a7 += m * X[k, b + 7]
    return a0, a1, a2, a3, a4, a5, a6, a7


@njit(inline="always")
def _put8(Y, i, b, x0, x1, x2, x3, x4, x5, x6, x7):
    """Y[i, b:b + 8] = x0..x7 (after every load of the group: see admm_paper_lanes)."""
    Y[i, b] = x0
    Y[i, b + 1] = x1
    Y[i, b + 2] = x2
    Y[i, b + 3] = x3
    Y[i, b + 4] = x4
    Y[i, b + 5] = x5
    Y[i, b + 6] = x6
    Y[i, b + 7] = x7


@njit(inline="always")
def _admm_lane_start(AT, taus, row, b, tb, a, n):
    """Load demand `row` into lane b, cold: the offset a = A tau as in admm_paper."""
    for j in range(6):
        tb[j, b] = taus[row, j]
    for i in range(n):
        a[i, b] = 0.0
    for j in range(6):
        t = tb[j, b]
        for i in range(n):
            a[i, b] += AT[j, i] * t


@njit(inline="always")
def _admm_lanes(ws, taus, F, its, n):
    """The body of admm_paper_lanes / admm_paper_lanes8 (n = the thruster count)."""
    N = taus.shape[0]
    B = _LANES * _CHUNKS
    rho1, rho2, tol, max_it, QiT, K, KT, AT, lo, hi, _ = _admm_constants(ws, n)
    two_rho2 = 2.0 * rho2
    s = np.zeros((n, B))
    v = np.zeros((n, B))
    f = np.zeros((n, B))
    fn = np.zeros((n, B))
    r = np.zeros((n, B))
    a = np.zeros((n, B))
    lam = np.zeros((6, B))
    tb = np.zeros((6, B))
    kf = np.zeros((6, B))
    d2 = np.zeros(B)
    nf2 = np.zeros(B)
    norm_f = np.zeros(B)
    kk = np.zeros(B, np.int64)
    row = np.full(B, -1, np.int64)
    nxt = 0
    active = 0
    for b in range(B):
        if nxt < N:
            row[b] = nxt
            _admm_lane_start(AT, taus, nxt, b, tb, a, n)
            nxt += 1
            active += 1
    while active > 0:
        for c in range(_CHUNKS):
            b = _LANES * c
            # (all loads of a lane group before its stores: the arrays may alias as far as LLVM
            # knows, and a store between the loads stops the SLP vectoriser)
            for i in range(n):                  # r = 2 rho2 s - rho2 v + K^T lambda
                a0, a1, a2, a3, a4, a5, a6, a7 = _acc8(K, i, lam, 6, b)
                _put8(r, i, b,
                      two_rho2 * s[i, b] - rho2 * v[i, b] + a0, two_rho2 * s[i, b + 1] - rho2 * v[i, b + 1] + a1,
                      two_rho2 * s[i, b + 2] - rho2 * v[i, b + 2] + a2, two_rho2 * s[i, b + 3] - rho2 * v[i, b + 3] + a3,
                      two_rho2 * s[i, b + 4] - rho2 * v[i, b + 4] + a4, two_rho2 * s[i, b + 5] - rho2 * v[i, b + 5] + a5,
                      two_rho2 * s[i, b + 6] - rho2 * v[i, b + 6] + a6, two_rho2 * s[i, b + 7] - rho2 * v[i, b + 7] + a7)
            for i in range(n):                  # f' = a + Q^-1 r
                a0, a1, a2, a3, a4, a5, a6, a7 = _acc8(QiT, i, r, n, b)
                _put8(fn, i, b, a[i, b] + a0, a[i, b + 1] + a1, a[i, b + 2] + a2, a[i, b + 3] + a3,
                      a[i, b + 4] + a4, a[i, b + 5] + a5, a[i, b + 6] + a6, a[i, b + 7] + a7)
            for j in range(6):                  # K f'
                a0, a1, a2, a3, a4, a5, a6, a7 = _acc8(KT, j, fn, n, b)
                _put8(kf, j, b, a0, a1, a2, a3, a4, a5, a6, a7)
        for b in range(B):
            d2[b] = 0.0
            nf2[b] = 0.0
        for i in range(n):
            for b in range(B):
                x = fn[i, b]
                d = x - f[i, b]
                d2[b] += d * d
                nf2[b] += x * x
        for j in range(6):
            for b in range(B):
                lam[j, b] = lam[j, b] + rho1 * (tb[j, b] - kf[j, b])
        for i in range(n):
            lo_i = lo[i]
            hi_i = hi[i]
            for b in range(B):
                vi = fn[i, b] + v[i, b] - s[i, b]
                v[i, b] = vi
                if vi < lo_i:
                    vi = lo_i
                if vi > hi_i:
                    vi = hi_i
                s[i, b] = vi
                f[i, b] = fn[i, b]
        for b in range(B):                      # (vectorised square roots)
            d2[b] = math.sqrt(d2[b])
            nf2[b] = math.sqrt(nf2[b])
        for b in range(B):                      # step test per lane; finished lanes refilled
            rw = row[b]
            if rw < 0:
                continue
            kk[b] += 1
            converged = d2[b] <= tol * norm_f[b]
            if converged or kk[b] >= max_it:
                for i in range(n):
                    F[rw, i] = s[i, b]
                its[rw] = kk[b] if converged else -kk[b]
                if nxt < N:
                    row[b] = nxt
                    _admm_lane_start(AT, taus, nxt, b, tb, a, n)
                    for j in range(6):
                        lam[j, b] = 0.0
                    for i in range(n):
                        s[i, b] = 0.0
                        v[i, b] = 0.0
                        f[i, b] = 0.0
                    norm_f[b] = 0.0
                    kk[b] = 0
                    nxt += 1
                else:
                    row[b] = -1                 # idle: computes on, never recorded
                    active -= 1
            else:
                norm_f[b] = nf2[b]


@njit(f"void({_V}, {_M}, {_M}, {_I})", **_OPT)
def admm_paper_lanes(ws, taus, F, its):
    """``admm_paper_batch`` with the demands interleaved: _LANES * _CHUNKS lanes (independent
    demands, cold start) advance one iteration per sweep, structure-of-arrays, so that the
    matrix-vector products run over 8 lanes at a time; a lane whose demand has finished (step
    test or cap) is refilled with the next row.  Every lane does exactly the arithmetic of
    admm_paper, in the same order: the rows are bit-identical to admm_paper_batch."""
    _admm_lanes(ws, taus, F, its, F.shape[1])


@njit(f"void({_V}, {_M}, {_M}, {_I})", **_OPT)
def admm_paper_lanes8(ws, taus, F, its):
    """admm_paper_lanes for exactly 8 thrusters: the thruster count is a compile-time constant,
    so the inner loops are unrolled (measured 0.52 -> 0.47 us per demand; same bits)."""
    if F.shape[1] != 8:
        raise ValueError("admm_paper_lanes8 needs 8 thrusters")
    _admm_lanes(ws, taus, F, its, 8)


numba.config.SLP_VECTORIZE = _SLP_SAVED
