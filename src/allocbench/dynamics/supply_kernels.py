"""Compiled T200 stage of the closed loop: per-step PWM candidates, bounds, inverse, bus voltage.

The twin of model.t200 (T200Curves.inverse_table / thrust / current) on the raw 1 us tables, for one
voltage per control step without building an InverseTable (~0.6 ms) each step:

    t200_candidates  -- the inverse's candidate PWMs at supply v and resolution r (the records of the
                        thrust outward from 1500 us, sorted by thrust) and the midpoints between them
    t200_bounds      -- per-step bounds: attainable range at v (T200 units) or the box (ideal units),
                        cut by the box and by the rate limit [f_prev - r dt, f_prev + r dt]
    t200_deliver     -- f_cmd -> PWM (nearest candidate, or the allocator's own PWM quantised), then the
                        bus voltage V = V_oc - R sum_i I_i(PWM_i, V) solved exactly (the current is
                        piecewise linear in V between the measured sheets: one linear equation on the
                        sheet interval holding the root, scanned down from V_oc), then the thrust and
                        current each PWM gives at V

Tables are (801, 6): rows PWM 1100..1900 us, columns the sheets 10, 12, ..., 20 V (model.t200).
Without numba the same functions run as Python (slow, same numbers).
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency

    def njit(**_kw):
        return lambda f: f


_OPTS = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
PWM_MIN, PWM_STOP, PWM_MAX = 1100, 1500, 1900
V_LOW, V_STEP, N_SHEETS = 10.0, 2.0, 6
BROWN_OUT = -1.0  # t200_deliver's verdict when no voltage >= V_LOW satisfies the battery equation


@njit(**_OPTS)
def _weights(v):
    """(j, w): X(v) = (1 - w) X[:, j] + w X[:, j + 1], v in [10, 20] V (model.t200.voltage_weights)."""
    j = min(int(math.floor((v - V_LOW) / V_STEP)), N_SHEETS - 2)
    return j, (v - (V_LOW + V_STEP * j)) / V_STEP


@njit(**_OPTS)
def t200_candidates(v, resolution, thrust_table, cand_pwm, cand_thrust, mids):
    """Fill the candidates at v (cand_pwm / cand_thrust, thrust strictly increasing) and the m - 1
    midpoints between neighbours (a tie goes to the PWM nearer 1500); returns m."""
    j, w = _weights(v)
    k_max = int(math.ceil((PWM_STOP - PWM_MIN) / resolution))
    # reverse records, outward from 1500 us (stored from the most negative thrust inward, see below)
    n_rev = 0
    low = 0.0
    for k in range(1, k_max + 1):
        p = int(max(PWM_STOP - k * resolution, PWM_MIN))
        f = (1.0 - w) * thrust_table[p - PWM_MIN, j] + w * thrust_table[p - PWM_MIN, j + 1]
        if f < low:
            low = f
            cand_pwm[n_rev] = p
            cand_thrust[n_rev] = f
            n_rev += 1
        if p == PWM_MIN:
            break
    for a in range(n_rev // 2):
        b = n_rev - 1 - a
        cand_pwm[a], cand_pwm[b] = cand_pwm[b], cand_pwm[a]
        cand_thrust[a], cand_thrust[b] = cand_thrust[b], cand_thrust[a]
    m = n_rev
    cand_pwm[m] = PWM_STOP
    cand_thrust[m] = 0.0
    m += 1
    high = 0.0
    for k in range(1, k_max + 1):
        p = int(min(PWM_STOP + k * resolution, PWM_MAX))
        f = (1.0 - w) * thrust_table[p - PWM_MIN, j] + w * thrust_table[p - PWM_MIN, j + 1]
        if f > high:
            high = f
            cand_pwm[m] = p
            cand_thrust[m] = f
            m += 1
        if p == PWM_MAX:
            break
    for i in range(m - 1):
        mids[i] = 0.5 * (cand_thrust[i] + cand_thrust[i + 1])
    return m


@njit(**_OPTS)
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


@njit(**_OPTS)
def t200_bounds(is_t200, f_low, f_high, box_lo, box_hi, rate_dt, f_prev, lo_out, hi_out):
    """Per thruster: [a_lo, a_hi] = [f_low, f_high] (the candidates' extremes at this step's voltage) cut
    by the box for a T200, the box for an ideal unit; then, where rate_dt > 0, the rate box
    [f_prev - rate_dt, f_prev + rate_dt] clipped into [a_lo, a_hi] (never empty)."""
    for i in range(is_t200.shape[0]):
        a_lo, a_hi = box_lo[i], box_hi[i]
        if is_t200[i] != 0.0:
            a_lo = max(a_lo, f_low)
            a_hi = min(a_hi, f_high)
        if rate_dt[i] > 0.0:
            lo_out[i] = min(max(f_prev[i] - rate_dt[i], a_lo), a_hi)
            hi_out[i] = min(max(f_prev[i] + rate_dt[i], a_lo), a_hi)
        else:
            lo_out[i] = a_lo
            hi_out[i] = a_hi


@njit(**_OPTS)
def t200_deliver(
    f_cmd, pwm_in, is_t200, resolution, cand_pwm, cand_thrust, mids, m, v_oc, resistance,
    thrust_table, current_table, pwm_out, f_out, i_out,
):  # fmt: skip
    """T200 units: PWM = pwm_in quantised to 1500 + k resolution in [1100, 1900] where pwm_in is finite
    (the allocator's own command), else the candidate nearest to f_cmd; bus voltage V from
    V = V_oc - R sum I(PWM, V); f_out, i_out = thrust and current of each PWM at V. Ideal units:
    pwm NaN, f_out = f_cmd, i_out = 0. Returns V, or BROWN_OUT (outputs then untouched) when even
    V = 10 V leaves V_oc - R sum I(PWM, 10) below 10 V."""
    n = f_cmd.shape[0]
    for i in range(n):
        if is_t200[i] == 0.0:
            pwm_out[i] = math.nan
        elif math.isfinite(pwm_in[i]):
            q = PWM_STOP + resolution * math.floor((pwm_in[i] - PWM_STOP) / resolution + 0.5)
            pwm_out[i] = min(max(q, PWM_MIN), PWM_MAX)
        else:
            pwm_out[i] = cand_pwm[_nearest(f_cmd[i], mids, m)]
    volts = v_oc
    if resistance > 0.0:
        # g(V) = V + R S(V) - V_oc is linear on each sheet interval and g(V_oc) >= 0: scan down to the root
        top = v_oc
        while True:
            j = max(int(math.ceil((top - V_LOW) / V_STEP)) - 1, 0)
            bottom = V_LOW + V_STEP * j
            w_lo, w_hi = (bottom - bottom) / V_STEP, (top - bottom) / V_STEP
            s_lo, s_hi = 0.0, 0.0
            for i in range(n):
                if is_t200[i] != 0.0:
                    r = int(pwm_out[i]) - PWM_MIN
                    a, b = current_table[r, j], current_table[r, j + 1]
                    s_lo += (1.0 - w_lo) * a + w_lo * b
                    s_hi += (1.0 - w_hi) * a + w_hi * b
            g_lo = bottom + resistance * s_lo - v_oc
            g_hi = top + resistance * s_hi - v_oc
            if g_lo <= 0.0:
                volts = top if g_hi == g_lo else bottom + (top - bottom) * (-g_lo) / (g_hi - g_lo)
                break
            if j == 0:
                return BROWN_OUT
            top = bottom
    j, w = _weights(volts)
    for i in range(n):
        if is_t200[i] == 0.0:
            f_out[i] = f_cmd[i]
            i_out[i] = 0.0
        else:
            r = int(pwm_out[i]) - PWM_MIN
            f_out[i] = (1.0 - w) * thrust_table[r, j] + w * thrust_table[r, j + 1]
            i_out[i] = (1.0 - w) * current_table[r, j] + w * current_table[r, j + 1]
    return volts


def scratch(rows: int = 801) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate buffers (pwm, thrust, midpoints) for t200_candidates."""
    return np.zeros(rows), np.zeros(rows), np.zeros(rows)
