"""Numba kernels of the lockstep driver (sim.lockstep): N flights (lanes) of one allocator stepped together.

Each lane runs exactly the single-flight kernels of sim.loop's compiled loop -- dynamics.loop_kernels
.loop_prelude / loop_advance / loop_check around the allocator's own compiled kernel
(allocators.compiled_tables / compiled_admm, chosen by allocators.lanes kind) -- on its own slices of
the stacked per-lane arrays, so a lane computes the same numbers as the flight `simulate` flies.

Two drivers over the same per-lane step:
    lanes_run(k0, k1, ...)      steps k0..k1-1 of every live lane, one lane after the other (its state,
                                workspace and parameters stay in the core's cache for the whole chunk);
                                each allocator call is timed with the CPU's cycle counter (ticks).
    lanes_allocate / lanes_advance   one step of every live lane per call (step-major; the Python driver
                                times each allocate call as a whole); used where no cycle counter is
                                available (`cycle_counter_available`).
The lanes of a call run in parallel (numba prange) in the *_parallel variants.

Per-lane data (N lanes, n thrusters, steps control periods):
    meta (N, 12) int64: kind | table offset, m, r, c (in tabs) | ws offset, length (in wsf) | state index |
        warm | iterations | signed | free thrusters nf  (allocators.lanes.LaneSpec, flattened)
    tabs (.,): the distinct allocator tables, flattened; wsf / coldf (.,): each lane's workspace and its
        cold copy; rows (N, steps, LOOP_COLS + 2n): the recorder rows; lo, hi, slack (N, n): the box of
        the current segment's problem (first nf entries); f_out, f_free, f_prev (N, n): kernel output, the
        checked thrust and the held command; its, status (N, steps) int64: iteration count (-1 none) and
        0 solved | 1 max_iterations | 2 failed; failed, why (N,) int64: failed steps and the loop_check code
        of the first one; alive (N,) int64: 1 while the lane flies; ticks (N, steps) int64: cycle-counter
        ticks of each allocator call (lanes_run); codes, stop (N,): the verdict and step of a lane retired
        by lanes_run.
"""

from __future__ import annotations

import platform
from types import FunctionType
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

from ..allocators.compiled_admm import admm_box, admm_paper
from ..allocators.compiled_fielded import ardusub_mix, px4_sequential, sequential_6dof
from ..allocators.compiled_tables import pinv_clip, pinv_redistributed, pinv_scaled, wls
from .kernel_options import HELPER, KERNEL
from .layout import LOOP_FINE, LOOP_TALLOC
from .loop_kernels import loop_advance, loop_check, loop_prelude

_NO_JIT = bool(getattr(numba.config, "DISABLE_JIT", False))  # NUMBA_DISABLE_JIT: the kernels run as Python
_NO_TICKS = np.uint64(0)  # a start tick of the counter's type where the counter is not read


def cycle_counter_available() -> bool:
    """True on x86-64 with an invariant time-stamp counter (constant and non-stop across sleep states),
    where `_ticks` reads it; elsewhere LLVM's cycle counter may trap or be 0, and the step-major driver
    (timed per step from Python) is used instead. False with NUMBA_DISABLE_JIT (the counter is a
    compiled intrinsic)."""
    if _NO_JIT or platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            flags = f.read()
    except OSError:  # not Linux: every x86-64 CPU of the last decade has an invariant TSC
        return True
    return "constant_tsc" in flags and "nonstop_tsc" in flags


if _NO_JIT:  # the kernels run as Python: no counter (cycle_counter_available is False)

    def _ticks() -> int:
        """0: there is no cycle counter in pure Python."""
        return 0

else:

    @intrinsic
    def _ticks(typingctx):
        """The CPU's cycle counter (rdtsc on x86-64, via llvm.readcyclecounter), uint64."""
        sig = types.uint64()

        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.IntType(64), [])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
            return builder.call(fn, [])

        return sig, codegen


if _NO_JIT:

    def _unowned(a: Any) -> Any:
        """a itself (pure Python has no reference counts to skip)."""
        return a

else:

    @intrinsic
    def _unowned(typingctx, a):
        """The array a without an owner: the same data, shape and strides, no meminfo. The views taken of
        it (a row, a slice: dozens per lane-step) then skip numba's atomic reference counting, like the
        arrays numba's parallel loops hand to their worker functions. Safe where the caller's reference
        keeps the memory alive for the whole kernel call and no view outlives it. Measured: without it
        the serial lane-by-lane kernel spent about half its time in NRT_incref / NRT_decref."""
        if not isinstance(a, types.Array):
            return None

        def codegen(context, builder, signature, args):
            src = context.make_array(a)(context, builder, value=args[0])
            dst = context.make_array(a)(context, builder)
            populate_array(dst, src.data, src.shape, src.strides, src.itemsize, None)
            return dst._getvalue()

        return a(a), codegen


@njit(**KERNEL)
def ticks_now():
    """The cycle counter read from Python (to calibrate ticks against perf_counter_ns)."""
    return _ticks()


@njit(**KERNEL)
def tick_overhead(reps):
    """The smallest number of ticks between two back-to-back reads (subtracted from every timed call)."""
    best = 1 << 62
    for _ in range(reps):
        a = _ticks()
        b = _ticks()
        d = int(b - a)
        if d < best:
            best = d
    return best


@njit(**KERNEL)
def _solve(kind, table, ws, tau, out):
    """The allocator kernel of `kind` (allocators.lanes) on one lane's table and workspace."""
    if kind == 0:
        return pinv_clip(table[0], tau, out)
    if kind == 1:
        return pinv_scaled(table[0], tau, out)
    if kind == 2:
        return pinv_redistributed(table, ws, tau, out)
    if kind == 3:
        return wls(table, ws, tau, out)
    if kind == 4:
        return admm_paper(ws, tau, out)
    if kind == 5:
        return admm_box(table, ws, tau, out)
    if kind == 6:
        return ardusub_mix(table, tau, out)
    if kind == 7:
        return sequential_6dof(table[0], tau, out)
    return px4_sequential(table[0], tau, out)


@njit(**KERNEL)
def solve_lanes_kernel(kind, table, ws, cold, state, warm, tau, out):
    """One lane's call: ws[state:] reset from `cold` first unless warm; returns the signed count."""
    if not warm:
        ws[state:] = cold[state:]
    return _solve(kind, table, ws, tau, out)


@njit(**HELPER)
def _lane_views(lane, meta, tabs, wsf, rows):
    """(meta row, allocator table, workspace, recorder rows) of one lane: views, no copies."""
    m = meta[lane]
    table = tabs[m[1] : m[1] + m[2] * m[3] * m[4]].reshape((m[2], m[3], m[4]))
    return m, table, wsf[m[5] : m[5] + m[6]], rows[lane]


@njit(**HELPER)
def _lane_call(lane, k, m, table, ws, coldf, tau, out, lo, hi, slack, free, prev, its, status, failed, why, timed):
    """Step k's allocator call of one lane (sim.loop._FlightState.call) and its check: the workspace reset
    to cold first unless warm, the kernel, loop_check into `free`; a checked answer becomes the held
    command, a failed one (not finite, or outside the box by more than the slack) holds the previous one
    and counts as a failed step. Returns the cycle-counter ticks of the reset + kernel if `timed` (the
    counter is read only then: where cycle_counter_available is False, reading it may trap), else 0."""
    t0 = _ticks() if timed else _NO_TICKS
    if m[8] == 0:
        ws[m[7] :] = coldf[m[5] + m[7] : m[5] + m[6]]
    it = _solve(m[0], table, ws, tau, out)
    spent = int(_ticks() - t0) if timed else 0
    code = loop_check(out, lo, hi, slack, free)
    if code == 0:
        for i in range(free.shape[0]):
            prev[i] = free[i]
        status[lane, k] = 1 if (m[10] != 0 and it <= 0) else 0
        its[lane, k] = abs(it) if m[9] != 0 else -1
    else:
        for i in range(free.shape[0]):
            free[i] = prev[i]
        status[lane, k] = 2
        failed[lane] += 1
        if why[lane] == 0:
            why[lane] = code
    return spent


def _allocate(meta, tabs, wsf, coldf, rows, k, alive, lo, hi, slack, f_out, f_free, f_prev, its, status, failed, why):
    """Step k's allocator call of every live lane and its check."""
    for lane in prange(meta.shape[0]):
        if alive[lane] == 0:
            continue
        m, table, ws, rl = _lane_views(lane, meta, tabs, wsf, rows)
        nf = m[11]
        _lane_call(
            lane, k, m, table, ws, coldf, rl[k][LOOP_TALLOC : LOOP_TALLOC + 6], f_out[lane][:nf], lo[lane][:nf],
            hi[lane][:nf], slack[lane][:nf], f_free[lane][:nf], f_prev[lane][:nf], its, status, failed, why, False,
        )  # fmt: skip


def _advance(table, tool, cparams, pparams, gains, integral, x, bank, faults, K, refs, ref_of, rows, seg, f_free,
             meta, k, position_limit, pitch_limit_sin, info, scratch, alive, codes):  # fmt: skip
    """The rest of step k and row k + 1 up to the allocator (dynamics.loop_kernels.loop_advance) of every
    live lane; a lane whose verdict is not LOOP_FINE is retired (alive 0, its code in codes)."""
    for lane in prange(meta.shape[0]):
        if alive[lane] == 0:
            continue
        code = loop_advance(
            table, tool, cparams[lane], pparams[lane], gains[lane], integral[lane], x[lane], bank[lane],
            faults[lane], K[lane], refs[ref_of[lane]], rows[lane], seg[lane], f_free[lane][: meta[lane, 11]],
            k, position_limit, pitch_limit_sin, info[lane], scratch[lane],
        )  # fmt: skip
        codes[lane] = code
        if code != LOOP_FINE:
            alive[lane] = 0


def _run(k0, k1, meta, tabs, wsf, coldf, rows, alive, lo, hi, slack, f_out, f_free, f_prev, its, status, failed,
         why, ticks, table, tool, cparams, pparams, gains, integral, x, bank, faults, K, refs, ref_of, seg,
         position_limit, pitch_limit_sin, info, scratch, codes, stop):  # fmt: skip
    """Steps k0..k1-1 of every live lane, lane by lane: per step the allocator call (_lane_call, its
    ticks into ticks[lane, k]) and loop_advance; a lane whose verdict is not LOOP_FINE is retired at that
    step (alive 0, codes = the verdict, stop = k). The same per-step operations, in the same order per
    lane, as _allocate + _advance called for k = k0..k1-1. The arrays a step reads are taken _unowned
    (the views it takes of them skip reference counting)."""
    table, tool = _unowned(table), _unowned(tool)
    for lane in prange(meta.shape[0]):
        if alive[lane] == 0:
            continue
        m, tbl, ws, rl = _lane_views(lane, meta, tabs, wsf, rows)
        nf = m[11]
        tbl, ws, rl = _unowned(tbl), _unowned(ws), _unowned(rl)
        out, free, prev = _unowned(f_out[lane][:nf]), _unowned(f_free[lane][:nf]), _unowned(f_prev[lane][:nf])
        lo_l, hi_l, slack_l = _unowned(lo[lane][:nf]), _unowned(hi[lane][:nf]), _unowned(slack[lane][:nf])
        cp, pp, gl = _unowned(cparams[lane]), _unowned(pparams[lane]), _unowned(gains[lane])
        il, xl, bl, fl = _unowned(integral[lane]), _unowned(x[lane]), _unowned(bank[lane]), _unowned(faults[lane])
        Kl, rf, sg = _unowned(K[lane]), _unowned(refs[ref_of[lane]]), _unowned(seg[lane])
        inf, sc = _unowned(info[lane]), _unowned(scratch[lane])
        for k in range(k0, k1):
            ticks[lane, k] = _lane_call(
                lane, k, m, tbl, ws, coldf, rl[k][LOOP_TALLOC : LOOP_TALLOC + 6], out, lo_l, hi_l, slack_l, free,
                prev, its, status, failed, why, True,
            )  # fmt: skip
            code = loop_advance(
                table, tool, cp, pp, gl, il, xl, bl, fl, Kl, rf, rl, sg, free, k, position_limit, pitch_limit_sin, inf,
                sc,
            )  # fmt: skip
            if code != LOOP_FINE:
                codes[lane] = code
                alive[lane] = 0
                stop[lane] = k
                break


@njit(**KERNEL)
def lanes_prelude(table, tool, cparams, gains, integral, x, refs, ref_of, rows, seg, scratch):
    """Row 0 up to the allocator of every lane (dynamics.loop_kernels.loop_prelude)."""
    for lane in range(x.shape[0]):
        loop_prelude(
            table,
            tool,
            cparams[lane],
            gains[lane],
            integral[lane],
            x[lane],
            refs[ref_of[lane]],
            rows[lane],
            0,
            seg[lane],
            scratch[lane],
        )


def _twin(fn: Any, suffix: str) -> FunctionType:
    """fn under its own qualified name. Numba's on-disk cache is keyed by a function's qualified name, line
    and signature, not by its compile flags: a serial and a parallel build of one function object would share
    one cache entry, and whichever was compiled first would be loaded for both."""
    twin = FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__)
    twin.__qualname__ = fn.__qualname__ + suffix
    return twin


lanes_allocate = njit(**KERNEL)(_allocate)
lanes_advance = njit(**KERNEL)(_advance)
lanes_run = njit(**KERNEL)(_run)
lanes_allocate_parallel = njit(parallel=True, **KERNEL)(_twin(_allocate, "_parallel"))
lanes_advance_parallel = njit(parallel=True, **KERNEL)(_twin(_advance, "_parallel"))
lanes_run_parallel = njit(parallel=True, **KERNEL)(_twin(_run, "_parallel"))
