"""Numba kernels of the lockstep driver (sim.lockstep): one control step of N flights (lanes) at once.

Each lane runs exactly the single-flight kernels of sim.loop's compiled loop -- dynamics.kernels
.loop_prelude / loop_advance / loop_check around the allocator's own compiled kernel
(allocators.compiled_tables / compiled_admm, chosen by allocators.lanes kind) -- on its own slices of
the stacked per-lane arrays, so a lane is bit-identical to the flight `simulate` flies; the lanes of
a step run in parallel (numba prange) when there are enough of them.

Per-lane data (N lanes, n thrusters, steps control periods):
    meta (N, 12) int64: kind | table offset, m, r, c (in tabs) | ws offset, length (in wsf) | state index |
        warm | iterations | signed | free thrusters nf  (allocators.lanes.LaneSpec, flattened)
    tabs (.,): the distinct allocator tables, flattened; wsf / coldf (.,): each lane's workspace and its
        cold copy; rows (N, steps, LOOP_COLS + 2n): the recorder rows; lo, hi, slack (N, n): the box of
        the current segment's problem (first nf entries); f_out, f_free, f_prev (N, n): kernel output, the
        checked thrust and the held command; its, status (N, steps) int64: iteration count (-1 none) and
        0 solved | 1 max_iterations | 2 failed; failed, why (N,) int64: failed steps and the loop_check code
        of the first one; alive (N,) int64: 1 while the lane flies.
"""

from __future__ import annotations

from typing import Any

from numba import njit, prange

from ..allocators.compiled_admm import admm_box, admm_paper
from ..allocators.compiled_tables import pinv_clip, pinv_redistributed, pinv_scaled, wls
from .layout import LOOP_FINE, LOOP_TALLOC
from .loop_kernels import loop_advance, loop_check, loop_prelude

_OPTS: dict[str, Any] = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_OPTS)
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
    return admm_box(table, ws, tau, out)


@njit(**_OPTS)
def solve_lanes_kernel(kind, table, ws, cold, state, warm, tau, out):
    """One lane's call: ws[state:] reset from `cold` first unless warm; returns the signed count."""
    if not warm:
        ws[state:] = cold[state:]
    return _solve(kind, table, ws, tau, out)


def _allocate(meta, tabs, wsf, coldf, rows, k, alive, lo, hi, slack, f_out, f_free, f_prev, its, status, failed, why):
    """Step k's allocator call of every live lane and its check (sim.loop._FlightState.call)."""
    for lane in prange(meta.shape[0]):
        if alive[lane] == 0:
            continue
        m = meta[lane]
        nf = m[11]
        t0 = m[1]
        table = tabs[t0 : t0 + m[2] * m[3] * m[4]].reshape((m[2], m[3], m[4]))
        ws = wsf[m[5] : m[5] + m[6]]
        if m[8] == 0:
            ws[m[7] :] = coldf[m[5] + m[7] : m[5] + m[6]]
        out = f_out[lane][:nf]
        it = _solve(m[0], table, ws, rows[lane][k][LOOP_TALLOC : LOOP_TALLOC + 6], out)
        free = f_free[lane][:nf]
        code = loop_check(out, lo[lane][:nf], hi[lane][:nf], slack[lane][:nf], free)
        if code == 0:
            for i in range(nf):
                f_prev[lane, i] = free[i]
            status[lane, k] = 1 if (m[10] != 0 and it <= 0) else 0
            its[lane, k] = abs(it) if m[9] != 0 else -1
        else:
            for i in range(nf):
                free[i] = f_prev[lane, i]
            status[lane, k] = 2
            failed[lane] += 1
            if why[lane] == 0:
                why[lane] = code


def _advance(table, tool, cparams, pparams, gains, integral, x, bank, faults, K, refs, ref_of, rows, seg, f_free,
             meta, k, position_limit, pitch_limit_sin, info, scratch, alive, codes):  # fmt: skip
    """The rest of step k and row k + 1 up to the allocator (dynamics.kernels.loop_advance) of every
    live lane; a lane whose verdict is not LOOP_FINE is retired (alive 0, its code in codes)."""
    for lane in prange(meta.shape[0]):
        if alive[lane] == 0:
            continue
        code = loop_advance(
            table,
            tool,
            cparams[lane],
            pparams[lane],
            gains[lane],
            integral[lane],
            x[lane],
            bank[lane],
            faults[lane],
            K[lane],
            refs[ref_of[lane]],
            rows[lane],
            seg[lane],
            f_free[lane][: meta[lane, 11]],
            k,
            position_limit,
            pitch_limit_sin,
            info[lane],
            scratch[lane],
        )
        codes[lane] = code
        if code != LOOP_FINE:
            alive[lane] = 0


@njit(**_OPTS)
def lanes_prelude(table, tool, cparams, gains, integral, x, refs, ref_of, rows, seg, scratch):
    """Row 0 up to the allocator of every lane (dynamics.kernels.loop_prelude)."""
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


lanes_allocate = njit(**_OPTS)(_allocate)
lanes_advance = njit(**_OPTS)(_advance)
lanes_allocate_parallel = njit(parallel=True, **_OPTS)(_allocate)
lanes_advance_parallel = njit(parallel=True, **_OPTS)(_advance)
