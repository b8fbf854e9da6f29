"""Numba kernels of one closed-loop control step around the allocator call (imported lazily, like
dynamics.kernels, whose physics they run).

    loop_scratch  -- the per-flight scratch buffer of the two step kernels (numpy, allocated once)
    loop_prelude  -- row k up to the allocator: reference, computed torque, the wrench left to allocate
    loop_advance  -- the rest of step k from the allocator's thrust (thrusters, faults, RK4, divergence
                     tests, recording), then loop_prelude of row k + 1
    loop_check    -- sim.loop._ResultCheck on a float64 thrust (finite, inside the box up to the slack)

Twins of sim.loop._fly_numpy and _ResultCheck._numpy; used by sim.loop's compiled loop and, per lane,
by dynamics.lockstep_kernels. Conventions (explicit signatures, caller-provided outputs, no heap
allocation per step, numba options) as in dynamics.kernels; the physics helpers are inlined into each
kernel (kernel_options.HELPER: forceinline), so a step is one function; an edit to them recompiles it
(the cache is stamped with the hash of every kernel source, dynamics.kernel_options).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from .kernel_math import _F, _I, _M, _V, _t3, _t6, _t9
from .kernel_options import KERNEL
from .kernels import _W_COLS, _computed_torque, _eta_of, _rk4
from .layout import (
    FAULT_EFFICIENCY,
    FAULT_OFF,
    LOOP_COLS,
    LOOP_EREF,
    LOOP_ETA,
    LOOP_FINE,
    LOOP_NOT_FINITE,
    LOOP_NU,
    LOOP_PITCH,
    LOOP_POSITION,
    LOOP_T,
    LOOP_TACT,
    LOOP_TALLOC,
    LOOP_TDES,
)

# ------------------------------------------------------------------------------------- closed-loop step
# One control period of simulation.simulate around the allocator call (which stays in Python and is
# the only timed part). Readable reference: sim.loop._fly_numpy (the same loop with the numpy-level
# wrappers); tests/test_simulation.py checks both give the same flight to 1e-12.
#
# rows (steps, LOOP_COLS + 2n): one row per control step (columns: dynamics.layout.LOOP_*)
# ref (steps, 19): eta_d (6) | eta_d' (6) | eta_d'' (6) | t, the reference sampled at every step
# gains (21 + 2): current_ned (3) | kp (6) | kd (6) | ki (6) | dt | substeps
# bank (4, n): lag blend 1 - exp(-dt/T) | f_min | f_max | f_lag (state, updated in place)
# faults (m, 4): thruster index | kind (FAULT_OFF, FAULT_EFFICIENCY, FAULT_STUCK) | time | value
# seg (2n + 6): fixed command of removed thrusters (n) | 1.0 where the allocator commands (n) | offset wrench


def loop_scratch(table: np.ndarray) -> np.ndarray:
    """The scratch buffer of loop_prelude / loop_advance for this DH table (allocated once per flight):
    the DH recursion's n rows of _W_COLS (from 0), then RK4's 5 x 13 (flat, indexed in place)."""
    return np.empty(table.shape[0] * _W_COLS + 5 * 13)


@njit(types.void(_M, _M, _V, _V, _V, _V, _M, _M, _I, _V, _V), **KERNEL)
def loop_prelude(table, tool, cparams, gains, integral, x, ref, rows, k, seg, scratch):
    """Row k up to the allocator: t, eta and nu of the state x, eta_ref = the reference with its
    heading unwrapped to within pi of psi, tau_des = computed torque (advances `integral`), and
    tau_alloc = tau_des - offset wrench. No heap allocation (scratch: loop_scratch)."""
    row = rows[k]
    n = (seg.shape[0] - 6) // 2
    row[LOOP_T] = ref[k, 18]
    eta = _eta_of(x)
    nu = (x[7], x[8], x[9], x[10], x[11], x[12])
    psi_d = eta[5] + ((ref[k, 5] - eta[5] + math.pi) % (2 * math.pi) - math.pi)
    eta_d = (ref[k, 0], ref[k, 1], ref[k, 2], ref[k, 3], ref[k, 4], psi_d)
    eta_d_dot = (ref[k, 6], ref[k, 7], ref[k, 8], ref[k, 9], ref[k, 10], ref[k, 11])
    eta_d_ddot = (ref[k, 12], ref[k, 13], ref[k, 14], ref[k, 15], ref[k, 16], ref[k, 17])
    tau = row[LOOP_TDES : LOOP_TDES + 6]
    _computed_torque(
        table,
        _t9(tool),
        cparams,
        _t3(gains, 0),
        _t6(gains, 3),
        _t6(gains, 9),
        _t6(gains, 15),
        gains[21],
        integral,
        eta,
        nu,
        eta_d,
        eta_d_dot,
        eta_d_ddot,
        tau,
        scratch,  # the DH rows are its first n * _W_COLS entries
    )
    for i in range(6):
        row[LOOP_EREF + i] = eta_d[i]
        row[LOOP_ETA + i] = eta[i]
        row[LOOP_NU + i] = nu[i]
        row[LOOP_TALLOC + i] = tau[i] - seg[2 * n + i]


@njit(types.int64(_M, _M, _V, _V, _V, _V, _V, _M, _M, _M, _M, _M, _V, _V, _I, _F, _F, _V, _V), **KERNEL)
def loop_advance(
    table,
    tool,
    cparams,
    pparams,
    gains,
    integral,
    x,
    bank,
    faults,
    K,
    ref,
    rows,
    seg,
    f_free,
    k,
    position_limit,
    pitch_limit_sin,
    info,
    scratch,
):
    """The rest of step k from the allocator's f_free, then row k + 1 up to the allocator (loop_prelude,
    same seg): f_cmd = f_free expanded over the thrusters (removed ones get their fixed command), the
    lag f_lag += blend (clip(f_cmd) - f_lag), faults on the lagged thrust (off: 0, efficiency: x value,
    stuck: value, from their time), tau_act = K f_act, x <- RK4 over dt. Returns LOOP_FINE, or why the
    flight diverged (LOOP_NOT_FINITE, LOOP_POSITION with the error in info[0], LOOP_PITCH with
    sin(theta) in info[0]); row k + 1 is then not written. No heap allocation (scratch: loop_scratch)."""
    n = K.shape[1]
    row = rows[k]
    t = row[LOOP_T]
    fc = LOOP_COLS
    fa = LOOP_COLS + n
    j = 0
    for i in range(n):
        if seg[n + i] != 0.0:
            f = f_free[j]
            j += 1
        else:
            f = seg[i]
        row[fc + i] = f
        lag = bank[3, i]
        lag += bank[0, i] * (min(max(f, bank[1, i]), bank[2, i]) - lag)
        bank[3, i] = lag
        row[fa + i] = lag
    for q in range(faults.shape[0]):
        if t + 1e-12 >= faults[q, 2]:
            i = int(faults[q, 0])
            kind = faults[q, 1]
            if kind == FAULT_OFF:
                row[fa + i] = 0.0
            elif kind == FAULT_EFFICIENCY:
                row[fa + i] *= faults[q, 3]
            else:
                row[fa + i] = faults[q, 3]
    for r in range(6):
        s = 0.0
        for i in range(n):
            s += K[r, i] * row[fa + i]
        row[LOOP_TACT + r] = s
    if int(gains[22]) < 1:
        raise ValueError("substeps must be >= 1")
    tau_act, cur = _t6(row, LOOP_TACT), _t3(gains, 0)
    _rk4(pparams, x, tau_act, cur, gains[21], int(gains[22]), x, scratch, table.shape[0] * _W_COLS)
    total = 0.0
    for i in range(13):
        total += x[i]
    if not math.isfinite(total):
        return LOOP_NOT_FINITE
    dx = x[0] - row[LOOP_EREF]
    dy = x[1] - row[LOOP_EREF + 1]
    dz = x[2] - row[LOOP_EREF + 2]
    err = math.sqrt(dx * dx + dy * dy + dz * dz)
    if err > position_limit:
        info[0] = err
        return LOOP_POSITION
    s = 2.0 * (x[3] * x[5] - x[4] * x[6])  # sin(theta) of the quaternion (scalar first)
    if abs(s) > pitch_limit_sin:
        info[0] = s
        return LOOP_PITCH
    if k + 1 < rows.shape[0]:
        loop_prelude(table, tool, cparams, gains, integral, x, ref, rows, k + 1, seg, scratch)
    return LOOP_FINE


@njit(types.int64(_V, _V, _V, _V, _V), **KERNEL)
def loop_check(f, lo, hi, slack, out):
    """simulation._ResultCheck on a float64 thrust f: out = clip(f, lo, hi); returns 0 when every
    |out_i - f_i| <= slack_i, 1 when f is not finite, 2 when it leaves the box by more than the slack."""
    n = f.shape[0]
    if lo.shape[0] != n or hi.shape[0] != n or slack.shape[0] != n or out.shape[0] != n:
        raise ValueError("thrust, bounds, slack and output must have the same length")
    outside = False
    for i in range(n):
        fi = f[i]
        if not math.isfinite(fi):
            return 1
        c = min(max(fi, lo[i]), hi[i])
        out[i] = c
        if abs(c - fi) > slack[i]:
            outside = True
    return 2 if outside else 0
