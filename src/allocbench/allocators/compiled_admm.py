"""Compiled (numba) per-call kernels of the ADMM allocators: admm (the paper's iteration, also with the
bounds of one step: admm_paper_bounds) and admm-box (admm_box, admm_box_bounds); the lane-parallel
batch kernels built on the same helpers are in allocators.compiled_admm_lanes.

Conventions, lazy import and caching as in allocators.compiled_tables (whose inline helpers these
kernels use); workspaces laid out by allocators.layouts.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

from ..dynamics.kernel_options import INLINE, KERNEL_RAISING
from . import layouts
from .compiled_tables import _OPT, _T, _V, _clip, _dot6, _map_row, _map_row_b

# compiled with LLVM's SLP vectoriser on, like the lane kernels (compiled_admm_lanes) that inline these
# helpers (see compiled_tables); on while this module compiles, restored at its end
_SLP_SAVED = numba.config.SLP_VECTORIZE
numba.config.SLP_VECTORIZE = 1

_admm_paper_layout = njit(**INLINE)(layouts.admm_paper_layout)
_admm_box_layout = njit(**INLINE)(layouts.admm_box_layout)
# the builds of admm_paper, called by it only: not cached on their own (its cache holds their code), no
# Python wrapper, not inlined (each is the whole iteration)
_KERNEL = {k: v for k, v in KERNEL_RAISING.items() if k != "cache"} | dict(no_cpython_wrapper=True)

# --------------------------------------------------------------------------- ADMM


def _admm_paper_kernel(size):
    """admm_paper's iteration for `size` thrusters fixed when it compiles (0: n = len(out), any n).

    Sums are accumulated in registers and the workspace is read at flat offsets (no array views),
    each entry summed in index order; with n known to the compiler LLVM unrolls and vectorises the
    loops (2.8x faster than the general build at n = 8). Every build does the same operations in the
    same order, so all give the same numbers."""

    def kernel(ws, tau, out):
        n = size if size else out.shape[0]
        L = _admm_paper_layout(n)
        rho1, rho2, tol, max_it = ws[L.rho1], ws[L.rho2], ws[L.tol], int(ws[L.max_it])
        two_rho2 = 2.0 * rho2
        for i in range(n):  # a = A tau
            acc = 0.0
            for j in range(6):
                acc += ws[L.at + j * n + i] * tau[j]
            ws[L.a + i] = acc
        nf2 = 0.0
        for i in range(n):
            nf2 += ws[L.f + i] * ws[L.f + i]
        norm_f = math.sqrt(nf2)
        converged = False
        k = 0
        for k in range(1, max_it + 1):
            for i in range(n):  # r = 2 rho2 s - rho2 v + K^T lambda
                acc = 0.0
                for j in range(6):
                    acc += ws[L.k + j * n + i] * ws[L.lam + j]
                ws[L.r + i] = two_rho2 * ws[L.s + i] - rho2 * ws[L.v + i] + acc
            d2 = 0.0
            nf2 = 0.0
            for i in range(n):  # f' = a + Q^-1 r
                acc = 0.0
                for j in range(n):
                    acc += ws[L.qit + j * n + i] * ws[L.r + j]
                x = ws[L.a + i] + acc
                ws[L.fn + i] = x
                d = x - ws[L.f + i]
                d2 += d * d
                nf2 += x * x
            for j in range(6):  # lambda' = lambda + rho1 (tau - K f')
                acc = 0.0
                for i in range(n):
                    acc += ws[L.kt + i * 6 + j] * ws[L.fn + i]
                ws[L.lam + j] = ws[L.lam + j] + rho1 * (tau[j] - acc)
            for i in range(n):  # v' = f' + v - s, s' = clip(v')
                vi = ws[L.fn + i] + ws[L.v + i] - ws[L.s + i]
                ws[L.v + i] = vi
                ws[L.s + i] = _clip(vi, ws[L.lo + i], ws[L.hi + i])
                ws[L.f + i] = ws[L.fn + i]
            if math.sqrt(d2) <= tol * norm_f:
                converged = True
                break
            norm_f = math.sqrt(nf2)
        for i in range(n):
            out[i] = ws[L.s + i]
        return k if converged else -k

    return kernel


# builds for the thruster counts of the bundled vehicles and their degraded problems (4..8), and any n
_paper_any = njit(**_KERNEL)(_admm_paper_kernel(0))
_paper_4 = njit(**_KERNEL)(_admm_paper_kernel(4))
_paper_5 = njit(**_KERNEL)(_admm_paper_kernel(5))
_paper_6 = njit(**_KERNEL)(_admm_paper_kernel(6))
_paper_7 = njit(**_KERNEL)(_admm_paper_kernel(7))
_paper_8 = njit(**_KERNEL)(_admm_paper_kernel(8))


@njit(f"int64({_V}, {_V}, {_V})", **_OPT)
def admm_paper(ws, tau, out):
    """The paper's ADMM, eqs. (7)-(11) (admm.ADMMAllocator), state [s, lambda, v, f]:

        f' = A tau + Q^-1 (2 rho2 s - rho2 v + K^T lambda),   v' = f' + v - s,   s' = clip(v'),
        lambda' = lambda + rho1 (tau - K f'),                 stop if ||f' - f|| <= tol ||f||.

    ws: layouts.admm_paper_layout (constants | state s, lambda, v, f | scratch a, r, f');
    the iteration is _admm_paper_kernel's build for this n."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    if n == 8:
        return _paper_8(ws, tau, out)
    if n == 7:
        return _paper_7(ws, tau, out)
    if n == 6:
        return _paper_6(ws, tau, out)
    if n == 5:
        return _paper_5(ws, tau, out)
    if n == 4:
        return _paper_4(ws, tau, out)
    return _paper_any(ws, tau, out)


@njit(**INLINE)
def _box_constants(ws, n):
    """The constant part of the admm_box workspace (layouts.admm_box_layout): rho, alpha, eps,
    max_iterations, check_interval, polish, M, C, f_min, f_max, polish thresholds as views."""
    L = _admm_box_layout(n)
    M = ws[L.m : L.m + n * n].reshape((n, n))
    C = ws[L.c : L.c + 6 * n].reshape((n, 6))
    return (
        ws[L.rho],
        ws[L.alpha],
        ws[L.eps],
        int(ws[L.max_it]),
        int(ws[L.check]),
        ws[L.polish] != 0.0,
        M,
        C,
        ws[L.lo : L.lo + n],
        ws[L.hi : L.hi + n],
        ws[L.pthr : L.pthr + 4 * n],
    )


@njit(**INLINE)
def _box_polish(R, tau, pthr, n):
    """admm_box's polish test: the map R (4n, 7) of the current working set gives, at [tau; 1],
    rows [f; u; -f; lambda] none below its threshold pthr (the u rows are not tested).  A -f row is
    the negated f row, so f is tested against both bounds from its own row (the same verdict)."""
    for r in range(n):
        acc = _map_row(R, r, tau)
        if acc < pthr[r] or -acc < pthr[2 * n + r]:
            return False
    for r in range(3 * n, 4 * n):
        if _map_row(R, r, tau) < pthr[r]:
            return False
    return True


@njit(**INLINE)
def _box_polish_b(R, tau, b, pthr, n):
    """_box_polish on a general map (4n, 6 + n) at [tau; b]."""
    for r in range(n):
        acc = _map_row_b(R, r, tau, b)
        if acc < pthr[r] or -acc < pthr[2 * n + r]:
            return False
    for r in range(3 * n, 4 * n):
        if _map_row_b(R, r, tau, b) < pthr[r]:
            return False
    return True


@njit(**INLINE)
def _admm_box_run(table, ws, tau, out, lo, hi, pthr, b, general):
    """The iteration of admm_box / admm_box_bounds; `general` (a constant of each caller): the polish
    maps are general ones evaluated at [tau; b], b the guessed active set's bound values."""
    n = out.shape[0]
    rho, alpha, eps, max_it, check, polish, M, C, _, _, _ = _box_constants(ws, n)
    L = _admm_box_layout(n)
    z = ws[L.z : L.z + n]
    u = ws[L.u : L.u + n]
    c = ws[L.c_tau : L.c_tau + n]
    x = ws[L.x : L.x + n]
    v = ws[L.v : L.v + n]
    z_old = ws[L.z_old : L.z_old + n]
    for i in range(n):
        c[i] = _dot6(C, i, tau)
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
                if general:
                    b[i] = lo[i]
            elif vi > hi[i]:
                code += 2 * p
                if general:
                    b[i] = hi[i]
            elif general:
                b[i] = 0.0
            p *= 3
        if polish and code != last:
            last = code
            R = table[code]
            if _box_polish_b(R, tau, b, pthr, n) if general else _box_polish(R, tau, pthr, n):
                for i in range(n):
                    if general:
                        z[i] = _clip(_map_row_b(R, i, tau, b), lo[i], hi[i])
                        u[i] = _map_row_b(R, n + i, tau, b)
                    else:
                        z[i] = _clip(_map_row(R, i, tau), lo[i], hi[i])
                        u[i] = _map_row(R, n + i, tau)
                solved = True
                break
        for i in range(n):
            z_old[i] = z[i]
            zi = _clip(v[i], lo[i], hi[i])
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


@njit(f"int64({_T}, {_V}, {_V}, {_V})", **_OPT)
def admm_box(table, ws, tau, out):
    """ADMM splitting only the box, over-relaxed, with active-set polish (admm_box.BoxADMMAllocator):

        x = rho M (z - u) + C tau,  v = alpha x + (1 - alpha) z + u,  z' = clip(v),  u' = v - z'.

    table (3^n, 4n, 7): [f; u; -f; lambda] = map [tau; 1] per active set (polish), or (1, 1, 7)
    when polish is off.  ws: layouts.admm_box_layout (constants | state z, u | scratch c, x, v,
    z_old)."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    _, _, _, _, _, _, _, _, lo, hi, pthr = _box_constants(ws, n)
    return _admm_box_run(table, ws, tau, out, lo, hi, pthr, lo, False)


@njit(f"int64({_T}, {_V}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def admm_box_bounds(table, ws, tau, lo, hi, out):
    """admm_box with the step's bounds lo, hi (the polish thresholds of f follow them) and the
    general polish maps (3^n, 4n, 6 + n) at [tau; b], b the guessed active set's bound values."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    _, _, eps, _, _, _, _, _, _, _, box_pthr = _box_constants(ws, n)
    pthr = box_pthr.copy()
    for i in range(n):
        pthr[i] = lo[i] - eps
        pthr[2 * n + i] = -(hi[i] + eps)
    return _admm_box_run(table, ws, tau, out, lo, hi, pthr, np.zeros(n), True)


@njit(f"int64({_V}, {_V}, {_V}, {_V}, {_V})", **_OPT)
def admm_paper_bounds(ws, tau, lo, hi, out):
    """admm_paper projecting onto the step's bounds lo, hi: swapped into ws for the call."""
    n = out.shape[0]
    L = _admm_paper_layout(n)
    box = ws[L.lo : L.hi + n].copy()
    ws[L.lo : L.lo + n] = lo
    ws[L.hi : L.hi + n] = hi
    k = admm_paper(ws, tau, out)
    ws[L.lo : L.hi + n] = box
    return k


numba.config.SLP_VECTORIZE = _SLP_SAVED
