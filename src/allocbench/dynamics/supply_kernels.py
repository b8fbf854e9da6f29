"""Compiled T200 stage of the closed loop (sim.supply): per-step candidates, bounds, inverse, bus voltage.

The twin of model.t200 (T200Curves.inverse_table / thrust / current) on the raw 1 us tables, for a new
voltage every control step without building an InverseTable (~0.6 ms) each time. One call per step:

    supply_step(k, ...)  -- step k: f_cmd -> PWM (the allocator's own PWM quantised to 1500 + k r while its
                            thrust at the present voltage lies in the step's bounds, else the candidate
                            nearest to f_cmd, or to that thrust clipped into the bounds), bus voltage
                            V = V_oc - R sum_i I_i(PWM_i, V) solved exactly (the current is piecewise linear
                            in V between the measured sheets: one linear equation on the sheet interval
                            holding the root, scanned down from V_oc), thrust and current of each PWM at V;
                            then the candidates at V and the bounds of step k + 1
    supply_start(...)    -- the candidates at the no-load supply and the bounds of step 0

Candidates at v: the records of the thrust outward from 1500 us on the grid 1500 + k r (running max
forward, running min in reverse), sorted by thrust, and the midpoints between neighbours (nearest
candidate; a tie goes to the PWM nearer 1500). Bounds per thruster: the candidates' extremes (T200) or
the box (ideal), cut by the box, then by the rate box [f_prev - r dt, f_prev + r dt] clipped into them.

Packed buffers (float64, C order; built by sim.supply):
    units  (4, n)        UNIT_T200 (1.0 = T200), UNIT_LO, UNIT_HI (the box), UNIT_RATE (r dt, 0 = none)
    tables (2, 6, 801)   thrust, current: [sheet 10, 12, ..., 20 V, PWM - 1100]
    work   (4, 801)      WORK_COL (thrust at v), WORK_PWM, WORK_THRUST (candidates), WORK_MIDS
    state  (12 + 2 m,)   STATE_VOC, STATE_R, STATE_RES, STATE_M, STATE_V (present), STATE_LOW, STATE_HIGH,
                         STATE_OUT (1.0 once the ESCs cut out), STATE_SOC, STATE_CAP (full charge, A s;
                         0: no charge modelled), STATE_DT, STATE_NOCV (m), STATE_OCV.. (m SoC, m volts)
    rec    (steps, 5, n) REC_LO, REC_HI (bounds), REC_PWM, REC_I, REC_F (delivered thrust)
    charge (steps,)      the state of charge at the end of each step (written when STATE_CAP > 0)

The charge: step k draws Q = sum_i I_i dt at the pack's V_oc(SoC_k); SoC_k+1 = SoC_k - Q / STATE_CAP and
V_oc follows it (linear between the breakpoints, model.battery). When Q reaches the charge left
SoC_k STATE_CAP, the pack empties within the step: it supplies the share s = (charge left) / Q of the
period, so the step's T200 thrust and current are s times those of its PWM (their averages over the
period), SoC = 0, and the ESCs cut out for the rest of the flight as on a brown-out.
(the indices live in dynamics.layout, which does not import numba). Imported by sim.supply only for a
flight with per-step bounds.
"""

from __future__ import annotations

import math

from numba import njit

from .kernel_options import HELPER, KERNEL
from .layout import (
    REC_F,
    REC_HI,
    REC_I,
    REC_LO,
    REC_PWM,
    STATE_CAP,
    STATE_DT,
    STATE_HIGH,
    STATE_LOW,
    STATE_M,
    STATE_NOCV,
    STATE_OCV,
    STATE_OUT,
    STATE_R,
    STATE_RES,
    STATE_SOC,
    STATE_V,
    STATE_VOC,
    SUPPLY_BROWN_OUT,
    SUPPLY_EMPTY,
    UNIT_HI,
    UNIT_LO,
    UNIT_RATE,
    UNIT_T200,
    WORK_COL,
    WORK_MIDS,
    WORK_PWM,
    WORK_THRUST,
)

PWM_MIN, PWM_STOP, PWM_MAX = 1100, 1500, 1900
V_LOW, V_STEP, N_SHEETS = 10.0, 2.0, 6
_kernel = njit(**KERNEL)
_helper = njit(**HELPER)


@_helper
def _weights(v):
    """(j, w): X(v) = (1 - w) X[j] + w X[j + 1], v in [10, 20] V (model.t200.voltage_weights)."""
    j = min(int(math.floor((v - V_LOW) / V_STEP)), N_SHEETS - 2)
    return j, (v - (V_LOW + V_STEP * j)) / V_STEP


@_helper
def _candidates(state, tables, work):
    """The candidates at state[STATE_V] (see the module docstring); their extremes into STATE_LOW / HIGH."""
    if state[STATE_OUT] != 0.0:
        state[STATE_LOW] = state[STATE_HIGH] = 0.0
        return
    j, w = _weights(state[STATE_V])
    a, b = tables[0, j], tables[0, j + 1]
    col, cand_pwm, cand_f, mids = work[WORK_COL], work[WORK_PWM], work[WORK_THRUST], work[WORK_MIDS]
    for p in range(PWM_MAX - PWM_MIN + 1):
        col[p] = (1.0 - w) * a[p] + w * b[p]
    res = int(state[STATE_RES])
    k_max = (PWM_STOP - PWM_MIN + res - 1) // res
    n_rev = 0
    low = 0.0
    for k in range(1, k_max + 1):
        p = max(PWM_STOP - PWM_MIN - k * res, 0)
        if col[p] < low:
            low = col[p]
            cand_pwm[n_rev] = p + PWM_MIN
            cand_f[n_rev] = low
            n_rev += 1
    for q in range(n_rev // 2):  # the reverse records, most negative first
        r = n_rev - 1 - q
        cand_pwm[q], cand_pwm[r] = cand_pwm[r], cand_pwm[q]
        cand_f[q], cand_f[r] = cand_f[r], cand_f[q]
    m = n_rev
    cand_pwm[m] = PWM_STOP
    cand_f[m] = 0.0
    m += 1
    high = 0.0
    for k in range(1, k_max + 1):
        p = min(PWM_STOP - PWM_MIN + k * res, PWM_MAX - PWM_MIN)
        if col[p] > high:
            high = col[p]
            cand_pwm[m] = p + PWM_MIN
            cand_f[m] = high
            m += 1
    for i in range(m - 1):
        mids[i] = 0.5 * (cand_f[i] + cand_f[i + 1])
    state[STATE_M] = m
    state[STATE_LOW] = cand_f[0]
    state[STATE_HIGH] = cand_f[m - 1]


@_helper
def _nearest(f, mids, m):
    """Index of the candidate nearest to f: the number of midpoints below f (at or below a negative one)."""
    lo, hi = 0, m - 1
    while lo < hi:
        mid = (lo + hi) // 2
        b = mids[mid]
        if b < f or (b < 0.0 and b == f):
            lo = mid + 1
        else:
            hi = mid
    return lo


@_helper
def _bounds(units, state, f_prev, lo, hi):
    for i in range(units.shape[1]):
        a_lo, a_hi = units[UNIT_LO, i], units[UNIT_HI, i]
        if units[UNIT_T200, i] != 0.0:
            a_lo = max(a_lo, state[STATE_LOW])
            a_hi = min(a_hi, state[STATE_HIGH])
        r = units[UNIT_RATE, i]
        if r > 0.0:
            lo[i] = min(max(f_prev[i] - r, a_lo), a_hi)
            hi[i] = min(max(f_prev[i] + r, a_lo), a_hi)
        else:
            lo[i] = a_lo
            hi[i] = a_hi


@_helper
def _bus_voltage(units, state, tables, pwm):
    """V solving V = V_oc - R sum_i I_i(pwm_i, V) for V >= 10 V, or -1.0 when none does."""
    v_oc, resistance = state[STATE_VOC], state[STATE_R]
    if resistance == 0.0:
        return v_oc
    top = v_oc  # g(V) = V + R S(V) - V_oc is linear on each sheet interval and g(V_oc) >= 0
    while True:
        j = max(int(math.ceil((top - V_LOW) / V_STEP)) - 1, 0)
        bottom = V_LOW + V_STEP * j
        w_hi = (top - bottom) / V_STEP
        s_lo, s_hi = 0.0, 0.0
        for i in range(units.shape[1]):
            if units[UNIT_T200, i] != 0.0:
                r = int(pwm[i]) - PWM_MIN
                a, b = tables[1, j, r], tables[1, j + 1, r]
                s_lo += a
                s_hi += (1.0 - w_hi) * a + w_hi * b
        g_lo = bottom + resistance * s_lo - v_oc
        g_hi = top + resistance * s_hi - v_oc
        if g_lo <= 0.0:
            return top if g_hi == g_lo else bottom + (top - bottom) * (-g_lo) / (g_hi - g_lo)
        if j == 0:
            return -1.0
        top = bottom


@_helper
def _ocv(state, soc):
    """V_oc at `soc`, linear between the breakpoints in state (np.interp's formula)."""
    m = int(state[STATE_NOCV])
    j = 0
    while j < m - 2 and soc >= state[STATE_OCV + j + 1]:
        j += 1
    x0, x1 = state[STATE_OCV + j], state[STATE_OCV + j + 1]
    y0, y1 = state[STATE_OCV + m + j], state[STATE_OCV + m + j + 1]
    return (y1 - y0) / (x1 - x0) * (soc - x0) + y0


@_helper
def _draw(units, state, row):
    """The step's charge out of the pack (module docstring): SUPPLY_EMPTY when it empties it, else 0."""
    n = units.shape[1]
    q = 0.0
    for i in range(n):
        q += row[REC_I, i]
    q *= state[STATE_DT]
    left = state[STATE_SOC] * state[STATE_CAP]
    if q < left:
        state[STATE_SOC] = (left - q) / state[STATE_CAP]
        state[STATE_VOC] = _ocv(state, state[STATE_SOC])
        return 0
    share = left / q if q > 0.0 else 0.0
    for i in range(n):
        if units[UNIT_T200, i] != 0.0:
            row[REC_F, i] *= share
            row[REC_I, i] *= share
    state[STATE_SOC] = 0.0
    state[STATE_VOC] = _ocv(state, 0.0)
    state[STATE_OUT] = 1.0
    return SUPPLY_EMPTY


@_kernel
def supply_start(units, tables, work, state, f_prev, rec):
    """Candidates at state[STATE_V] and the bounds of step 0 (f_prev: the initial command). A flight
    without T200s has STATE_VOC = NaN: only the bounds are computed, each step."""
    if math.isfinite(state[STATE_VOC]):
        _candidates(state, tables, work)
    _bounds(units, state, f_prev, rec[0, REC_LO], rec[0, REC_HI])


@_kernel
def supply_step(k, f_cmd, pwm_in, units, tables, work, state, rec, bus, charge):
    """Step k (module docstring): rec[k] PWM, current, delivered thrust; bus[k]; charge[k]; state[STATE_V] = V;
    the bounds of step k + 1 into rec[k + 1]. Returns SUPPLY_BROWN_OUT when the ESCs cut out at this step
    because no V >= 10 V solves the battery equation, SUPPLY_EMPTY when the pack empties in it (from then on
    PWM 1500, no thrust or current, V = V_oc, bounds [0, 0]), else 0. Ideal units: PWM NaN, current 0,
    delivered = f_cmd."""
    n = f_cmd.shape[0]
    row = rec[k]
    pwm = row[REC_PWM]
    res = state[STATE_RES]
    m = int(state[STATE_M])
    mids, cand_pwm, col = work[WORK_MIDS], work[WORK_PWM], work[WORK_COL]
    out = state[STATE_OUT] != 0.0
    for i in range(n):
        if units[UNIT_T200, i] == 0.0:
            pwm[i] = math.nan
        elif out:
            pwm[i] = PWM_STOP
        elif math.isfinite(pwm_in[i]):
            q = min(max(PWM_STOP + res * math.floor((pwm_in[i] - PWM_STOP) / res + 0.5), PWM_MIN), PWM_MAX)
            f_q = col[int(q) - PWM_MIN]
            if row[REC_LO, i] <= f_q <= row[REC_HI, i]:
                pwm[i] = q
            else:  # the own PWM leaves the step's bounds: the PWM of its thrust clipped into them
                pwm[i] = cand_pwm[_nearest(min(max(f_q, row[REC_LO, i]), row[REC_HI, i]), mids, m)]
        else:
            pwm[i] = cand_pwm[_nearest(f_cmd[i], mids, m)]
    cut = 0
    volts = state[STATE_VOC]
    if not math.isfinite(volts):  # no T200
        for i in range(n):
            row[REC_F, i] = f_cmd[i]
            row[REC_I, i] = 0.0
        if k + 1 < rec.shape[0]:
            _bounds(units, state, f_cmd, rec[k + 1, REC_LO], rec[k + 1, REC_HI])
        return 0
    if not out:
        volts = _bus_voltage(units, state, tables, pwm)
        if volts < 0.0:
            cut = SUPPLY_BROWN_OUT
            out = True
            state[STATE_OUT] = 1.0
            volts = state[STATE_VOC]
    j, w = _weights(volts)
    for i in range(n):
        if units[UNIT_T200, i] == 0.0:
            row[REC_F, i] = f_cmd[i]
            row[REC_I, i] = 0.0
        elif out:
            pwm[i] = PWM_STOP
            row[REC_F, i] = 0.0
            row[REC_I, i] = 0.0
        else:
            r = int(pwm[i]) - PWM_MIN
            row[REC_F, i] = (1.0 - w) * tables[0, j, r] + w * tables[0, j + 1, r]
            row[REC_I, i] = (1.0 - w) * tables[1, j, r] + w * tables[1, j + 1, r]
    if state[STATE_CAP] > 0.0:
        if not out:
            cut = _draw(units, state, row)
        charge[k] = state[STATE_SOC]
    bus[k] = volts
    if volts != state[STATE_V] or cut:
        state[STATE_V] = volts
        _candidates(state, tables, work)
    if k + 1 < rec.shape[0]:
        _bounds(units, state, f_cmd, rec[k + 1, REC_LO], rec[k + 1, REC_HI])
    return cut
