"""Compiled (numba) kernels of the table-driven classic allocators (pinv, pinv-scaled,
pinv-redistributed, wls): one per-call kernel and one batch loop each, and the conventions that the
ADMM kernels (allocators.compiled_admm) share.

Imported lazily: the allocator modules call `_common.compiled_kernels()` in their constructors
(never at import), so `import allocbench` and `allocbench --help` do not import numba.  The first
process on a machine compiles the kernels (explicit signatures, so all of them at the first import
of these modules); later processes load them from numba's on-disk cache (`cache=True`, in
allocators/__pycache__ or NUMBA_CACHE_DIR).

The readable numpy implementation of each kernel stays in its allocator class
(`_solve_numpy`), used when numba is unavailable, when ``ALLOCBENCH_JIT=0``, or when a
precomputed table is missing (more than 8 thrusters); tests/test_allocator_kernels.py checks that
both agree to 1e-12.  The kernels do the same arithmetic in the same order, except that dot
products are summed left to right instead of by BLAS (last-bit differences).

Conventions (chosen for the per-call overhead, which dominates at these sizes):

- every kernel takes at most four arrays: constant data (and, where stated, the warm-start state)
  in one float64 workspace ``ws`` laid out by allocators.layouts (used by kernel and class alike),
  a precomputed table where the method needs one, the demand ``tau`` (6,) and the caller's fresh thrust
  array ``out`` (n,);
- the return value is the iteration count, negative if the iteration cap was hit
  (status ``max_iterations``); 0 for the closed-form methods;
- explicit signatures (C-contiguous float64 arrays): any other argument type raises TypeError in
  the dispatcher, and the allocator retries with a float64 copy (never a silent recompile inside a
  timed call);
- ternary active-set codes: thruster i contributes digit d_i * 3^i, d_i = 0 free, 1 at f_min, 2 at
  f_max; ``table[code]`` is the affine map of that working set (see active_set.ActiveSetCache).

Batch loops (``*_batch``) solve each row of ``taus`` (N, 6) independently from the cold state:
before each row the state part ``ws[state:]`` is copied from the cold template ``ws0``; they call
the same per-call kernel, so a batch row is bit-identical to ``reset(); solve(tau)``.  The two
ADMMs run many demands at once in vector lanes instead: ``admm_box_batch`` with admm_box's
arithmetic (bit-identical too), ``admm_paper_lanes`` with the paper's iteration rearranged for
throughput (equal to the per-call kernel to rounding).

numba options: dynamics.kernel_options (KERNEL_RAISING for the entry points, INLINE for the helpers);
their cache is stamped with the hash of every kernel source, so an edit to allocators.layouts or to a
helper here recompiles compiled_admm, compiled_admm_lanes, compiled_fielded and the lockstep kernels too.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

from ..dynamics.kernel_options import INLINE, KERNEL_RAISING
from . import layouts

_OPT = KERNEL_RAISING

# numba leaves LLVM's SLP (straight-line) vectoriser off by default; the lane-parallel ADMM kernels
# need it (4 independent accumulators -> one vector). Switched on while this module compiles,
# restored at its end; it does not change results (no reassociation, no FMA contraction).
_SLP_SAVED = numba.config.SLP_VECTORIZE
numba.config.SLP_VECTORIZE = 1

_V = "float64[::1]"
_M = "float64[:, ::1]"
_T = "float64[:, :, ::1]"
_I = "int64[::1]"

# the workspace layouts (allocators.layouts), compiled: offsets derived from n inside each kernel
_redistributed_layout = njit(**INLINE)(layouts.redistributed_layout)
_wls_layout = njit(**INLINE)(layouts.wls_layout)
_admm_lanes_layout = njit(**INLINE)(layouts.admm_lanes_layout)
_admm_box_layout = njit(**INLINE)(layouts.admm_box_layout)
# --------------------------------------------------------------------------- shared helpers


@njit(**INLINE)
def _clip(x, lo, hi):
    """x clipped to [lo, hi] (NaN stays NaN)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@njit(**INLINE)
def _dot6(M, i, tau):
    """sum_j M[i, j] tau[j] over j = 0..5, in index order."""
    acc = 0.0
    for j in range(6):
        acc += M[i, j] * tau[j]
    return acc


@njit(**INLINE)
def _map_row(R, i, tau):
    """Row i of an affine map R (., 7) at [tau; 1]: sum_j R[i, j] tau[j] + R[i, 6]."""
    return _dot6(R, i, tau) + R[i, 6]


# --------------------------------------------------------------------------- pseudoinverse family


@njit(f"int64({_M}, {_V}, {_V})", **_OPT)
def pinv_clip(M, tau, out):
    """out = clip(T tau);  M (n, 8) = [T | f_min | f_max]."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    for i in range(n):
        out[i] = _clip(_dot6(M, i, tau), M[i, 6], M[i, 7])
    return 0


@njit(f"int64({_M}, {_V}, {_V})", **_OPT)
def pinv_scaled(M, tau, out):
    """M (3n, 8): rows [T; T / f_max; T / f_min] in columns 0-5, f_min / f_max in columns 6 / 7
    of the first n rows.  out = clip(s T tau), s = 1 / max(1, max utilisation)."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    for i in range(n):
        out[i] = _dot6(M, i, tau)
    u = -math.inf  # = util[util.argmax()]: the first NaN, else the max
    for i in range(n, 3 * n):
        acc = _dot6(M, i, tau)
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
        out[i] = _clip(out[i], M[i, 6], M[i, 7])
    return 0


@njit(f"int64({_T}, {_V}, {_V}, {_V})", **_OPT)
def pinv_redistributed(table, ws, tau, out):
    """table (3^n, 2n, 7): [f; -f] = R [tau; 1] per saturated set;  ws: layouts.redistributed_layout.

    Solve, hold every violator at the bound it crossed, re-solve, at most n + 1 times."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    L = _redistributed_layout(n)
    lo = ws[L.lo : L.lo + n]
    hi = ws[L.hi : L.hi + n]
    f = ws[L.f : L.f + n]
    code = 0
    it = 0
    for it in range(1, n + 2):
        R = table[code]
        for i in range(n):
            f[i] = _map_row(R, i, tau)
        add = 0
        p = 1
        for i in range(n):
            if f[i] < lo[i]:
                add += p
            elif f[i] > hi[i]:
                add += 2 * p
            p *= 3
        if add == 0:
            break
        code += add  # violators are free (held rows are exact bounds)
    for i in range(n):
        out[i] = _clip(f[i], lo[i], hi[i])
    return it


# --------------------------------------------------------------------------- active-set WLS


@njit(**INLINE)
def _map_row_b(R, i, tau, b):
    """Row i of a general map R (., 6 + n) at [tau; b] (the per-step bounds below)."""
    acc = _dot6(R, i, tau)
    for j in range(b.shape[0]):
        acc += R[i, 6 + j] * b[j]
    return acc


@njit(**INLINE)
def _wls_run(table, ws, tau, out, lo, hi, b, general):
    """The active-set loop of wls / wls_bounds from the state in ws; `general` (a constant of each
    caller): the table holds general maps evaluated at [tau; b], b kept equal to the held values."""
    n = out.shape[0]
    L = _wls_layout(n)
    ntol = ws[L.ntol]
    max_it = int(ws[L.max_it])
    f = ws[L.f : L.f + n]
    code = int(ws[L.code])
    fc = ws[L.fc : L.fc + n]
    lam = ws[L.lam : L.lam + n]
    for it in range(1, max_it + 1):
        R = table[code]
        infeasible = False
        for i in range(n):
            acc = _map_row_b(R, i, tau, b) if general else _map_row(R, i, tau)
            fc[i] = acc
            if acc < lo[i] or acc > hi[i]:
                infeasible = True
        dual_bad = False
        for i in range(n):
            acc = _map_row_b(R, 2 * n + i, tau, b) if general else _map_row(R, 2 * n + i, tau)
            lam[i] = acc
            if acc < ntol:
                dual_bad = True
        if not infeasible and not dual_bad:
            for i in range(n):
                f[i] = fc[i]
                out[i] = fc[i]
            ws[L.code] = code
            return it
        if infeasible:  # step towards f_c until a bound blocks; hold it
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
                f[i] = _clip(f[i] + alpha * (fc[i] - f[i]), lo[i], hi[i])
            f[jb] = hi[jb] if jup else lo[jb]
            if general:
                b[jb] = f[jb]
            code += (2 if jup else 1) * 3**jb
        else:  # feasible; release the most negative multiplier
            jm = 0
            for i in range(n):
                f[i] = fc[i]
            for i in range(1, n):
                if lam[i] < lam[jm]:
                    jm = i
            p = 3**jm
            code -= ((code // p) % 3) * p
            if general:
                b[jm] = 0.0
    ws[L.code] = code
    for i in range(n):
        out[i] = _clip(f[i], lo[i], hi[i])
    return -max_it


@njit(f"int64({_T}, {_V}, {_V}, {_V})", **_OPT)
def wls(table, ws, tau, out):
    """Härkegård's active set (active_set.WLSAllocator) with the maps of all 3^n working sets.

    table (3^n, 3n, 7): [f_c; -f_c; lambda] = R [tau; 1].
    ws: layouts.wls_layout, state (warm start) = f and code."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    L = _wls_layout(n)
    lo = ws[L.lo : L.lo + n]
    return _wls_run(table, ws, tau, out, lo, ws[L.hi : L.hi + n], lo, False)


# --------------------------------------------------------------------------- per-step bounds
#
# The same methods on the general maps (allocators._common: (3^n, rows, 6 + n), R @ [tau; b] with b_i
# the value held thruster i is held at, 0 if free), with the step's bounds lo, hi passed as arrays (the
# workspace keeps the box). b follows the working set as it changes.


@njit(f"int64({_M}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def pinv_clip_bounds(M, tau, lo, hi, out):
    """pinv_clip with the step's bounds: out = clip(T tau, lo, hi), M as pinv_clip's."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    for i in range(out.shape[0]):
        out[i] = _clip(_dot6(M, i, tau), lo[i], hi[i])
    return 0


@njit(f"int64({_M}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def pinv_scaled_bounds(M, tau, lo, hi, out):
    """pinv_scaled with the step's bounds: s = 1 / max(1, max_i |f0_i| / bound_i) over the thrusters
    whose [lo_i, hi_i] holds 0 (bound hi_i for f0_i > 0, -lo_i for f0_i < 0; a bound 0 gives s = 0),
    out = clip(s f0, lo, hi); M as pinv_scaled's (its first n rows, columns 0-5: T)."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    u = 0.0
    for i in range(n):
        f = _dot6(M, i, tau)
        out[i] = f
        if lo[i] <= 0.0 <= hi[i] and f != 0.0:
            bound = hi[i] if f > 0.0 else -lo[i]
            if bound <= 0.0:
                u = math.inf
            elif abs(f) / bound > u:
                u = abs(f) / bound
    s = 1.0 if u <= 1.0 else (0.0 if u == math.inf else 1.0 / u)
    for i in range(n):
        out[i] = _clip(out[i] * s, lo[i], hi[i])
    return 0


@njit(f"int64({_T}, {_V}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def pinv_redistributed_bounds(table, ws, tau, lo, hi, out):
    """pinv_redistributed on the general maps (3^n, 2n, 6 + n) with the step's bounds lo, hi."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    L = _redistributed_layout(n)
    f = ws[L.f : L.f + n]
    b = np.zeros(n)
    code = 0
    it = 0
    for it in range(1, n + 2):
        R = table[code]
        for i in range(n):
            f[i] = _map_row_b(R, i, tau, b)
        add = 0
        p = 1
        for i in range(n):
            if f[i] < lo[i]:
                add += p
                b[i] = lo[i]
            elif f[i] > hi[i]:
                add += 2 * p
                b[i] = hi[i]
            p *= 3
        if add == 0:
            break
        code += add
    for i in range(n):
        out[i] = _clip(f[i], lo[i], hi[i])
    return it


@njit(f"int64({_T}, {_V}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def wls_bounds(table, ws, tau, lo, hi, out):
    """wls on the general maps (3^n, 3n, 6 + n) with the step's bounds lo, hi.  The warm point is
    first made feasible for them: held thrusters onto their (new) bound values, the others clipped."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    L = _wls_layout(n)
    f = ws[L.f : L.f + n]
    code = int(ws[L.code])
    b = np.zeros(n)
    p = 1
    for i in range(n):
        d = (code // p) % 3
        if d == 1:
            b[i] = lo[i]
            f[i] = lo[i]
        elif d == 2:
            b[i] = hi[i]
            f[i] = hi[i]
        else:
            f[i] = _clip(f[i], lo[i], hi[i])
        p *= 3
    return _wls_run(table, ws, tau, out, lo, hi, b, True)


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


numba.config.SLP_VECTORIZE = _SLP_SAVED
