"""Compiled (numba) kernels of the fielded mixers (allocators.fielded, allocators.fielded_pinv):
ArduSub's two frames, PX4's sequential desaturation and the project's 6-DOF generalisation of it, on
the problem's box (``uuv-thruster-manager`` runs on compiled_tables.pinv_clip).

The mixers' numpy methods stay the readable reference (and the fallback without numba, with
``ALLOCBENCH_JIT=0``, and for T200 thrusters, where the ArduSub mixer also returns its PWM); the
kernels do the same arithmetic in the same order, except that dot products are summed left to right
instead of by BLAS (last-bit differences; tests/test_fielded.py checks both agree to 1e-12). They
follow allocators.compiled_tables' conventions: explicit signatures, the caller's output array,
return value 0 (closed form, no iterations). Imported lazily by allocators.fielded.

Packed constants:
    ardusub_mix: table (2, R, 12), R = max(n, 3):
        table[0, i] = factor row A_i (6, reverse folded in) | f_min | f_max | |f_min| | coupling | 0 | 0
        table[1, 0] = gain_pos (6) | gain_neg (6);  table[1, 1] = axis rows (6) | axis signs (6)
        table[1, 2, :3] = thrust_expo | fv_coupling | frame (0 VECTORED_6DOF, 1 VECTORED)
    px4_sequential:  M (n, 17) = [N (normalised mix, tau's column order) | a_min | a_max | c | s (6) | f_min | f_max]
                     (actuator limits a = f / c, unit c, the setpoint scales s repeated on every row)
    sequential_6dof: M (n, 8) = [T | f_min | f_max]
"""

from __future__ import annotations

import math

from numba import njit

from ..dynamics.kernel_options import INLINE, KERNEL
from .compiled_tables import _clip

_OPT = KERNEL
_V = "float64[::1]"
_M = "float64[:, ::1]"
_T = "float64[:, :, ::1]"

VECTORED_6DOF, VECTORED = 0.0, 1.0
_FLT_EPSILON = 1.1920929e-07  # the 6-DOF generalisation's "this thruster cannot help" threshold
_BEFORE_YAW = (2, 0, 1, 3, 4)
_AFTER_YAW = (5, 2, 0, 1)
_PX4_WEAK, _PX4_YAW_MARGIN = 0.2, 0.15
_X, _Y, _Z, _ROLL, _PITCH, _YAW = 0, 1, 2, 3, 4, 5


@njit(**INLINE)
def _thrust_curve(t, expo):
    """|t| through the firmware's thrust curve (identity for expo 0), sign kept (fielded.thrust_curve)."""
    if expo == 0.0:
        return t
    a = abs(t)
    x = ((expo - 1.0) + math.sqrt(max((1.0 - expo) ** 2 + 4.0 * expo * a, 0.0))) / (2.0 * expo)
    x = _clip(x, 0.0, 1.0)
    if t > 0.0:
        return x
    if t < 0.0:
        return -x
    return 0.0 * x if t == 0.0 else t  # np.sign: 0 for +-0, NaN for NaN


@njit(f"int64({_T}, {_V}, {_V})", **_OPT)
def ardusub_mix(table, tau, out):
    """ArduSub's mixer (fielded._ArduSubMixer.solve on the box): u = firmware inputs of tau, t = mix(u),
    x = thrust curve(t), f = x f_max (x > 0) or x |f_min|, clipped to the box."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    P, A = table[1], table[0]
    expo, fv, frame = P[2, 0], P[2, 1], P[2, 2]
    u0, u1, u2, u3, u4, u5 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for j in range(6):
        d = P[1, 6 + j] * tau[int(P[1, j])]
        gain = P[0, j] if d > 0 else P[0, 6 + j]
        u = d / gain if gain > 0 else 0.0
        if j == 0:
            u0 = u
        elif j == 1:
            u1 = u
        elif j == 2:
            u2 = u
        elif j == 3:
            u3 = min(1.0, max(-1.0, u))
        elif j == 4:
            u4 = u
        else:
            u5 = u
    if frame == VECTORED_6DOF:
        # each group divided by max(1, max_i |group_i|); a NaN in a group makes that max NaN, and
        # max(1.0, NaN) is 1.0 (Python's max, as the numpy method uses it)
        big_r, big_y, nan_r, nan_y = 1.0, 1.0, False, False
        for i in range(n):
            rpt = A[i, 0] * u0 + A[i, 1] * u1 + A[i, 3] * u3
            yfl = A[i, 2] * u2 + A[i, 4] * u4 + A[i, 5] * u5
            out[i] = rpt
            nan_r |= rpt != rpt
            nan_y |= yfl != yfl
            big_r = max(big_r, abs(rpt))
            big_y = max(big_y, abs(yfl))
        big_r = 1.0 if nan_r else big_r
        big_y = 1.0 if nan_y else big_y
        for i in range(n):
            yfl = A[i, 2] * u2 + A[i, 4] * u4 + A[i, 5] * u5
            out[i] = _clip(out[i] / big_r + yfl / big_y, -1.0, 1.0)
    else:
        limit = max(0.0, 1.0 - fv * abs(u3))
        for i in range(n):
            c = A[i, 9]
            fwd = u4
            if c != 0.0 and ((u4 < 0) == (c < 0)) and u4 != 0.0:
                fwd = min(limit, max(-limit, u4))
            s = A[i, 0] * u0 + A[i, 1] * u1 + A[i, 2] * u2 + A[i, 3] * u3 + A[i, 4] * fwd + A[i, 5] * u5
            out[i] = _clip(s, -1.0, 1.0)
    for i in range(n):
        x = _thrust_curve(out[i], expo)
        f = x * A[i, 7] if x > 0 else x * A[i, 8]
        out[i] = _clip(f, A[i, 6], A[i, 7])
    return 0


@njit(**INLINE)
def _gain(a, M, j, n, weak, margin):
    """computeDesaturationGain along d = M[:, j] against the limits M[:, 6], M[:, 7] (the upper ones raised
    by margin (max - min)), over the actuators with |d_i| >= weak: PX4's (weak 0.2, fielded_pinv.px4_gain)
    or the 6-DOF generalisation's (weak FLT_EPSILON, margin 0, fielded_pinv.desaturation_gain)."""
    k_min, k_max = 0.0, 0.0
    for i in range(n):
        d = M[i, j]
        if abs(d) < weak:
            continue
        lo, hi = M[i, 6], M[i, 7]
        if margin != 0.0:
            hi = hi + (hi - lo) * margin
        if a[i] < lo:
            k = (lo - a[i]) / d
            k_min, k_max = min(k_min, k), max(k_max, k)
        if a[i] > hi:
            k = (hi - a[i]) / d
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


@njit(**INLINE)
def _desaturate(a, M, j, n, weak, margin, increase_only):
    """desaturateActuators along M[:, j]: a += k d, then a += (k' / 2) d with k' recomputed; nothing when
    increase_only and k < 0 (fielded_pinv.px4_desaturate, SequentialDesaturation6DOFAllocator._desaturate)."""
    k = _gain(a, M, j, n, weak, margin)
    if increase_only and k < 0.0:
        return
    for i in range(n):
        a[i] += k * M[i, j]
    k = 0.5 * _gain(a, M, j, n, weak, margin)
    for i in range(n):
        a[i] += k * M[i, j]


@njit(f"int64({_M}, {_V}, {_V})", **_OPT)
def px4_sequential(M, tau, out):
    """PX4's sequential desaturation, airmode disabled, on the box (fielded_pinv.PX4SequentialAllocator)."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    u0, u1, u2 = M[0, 9] * tau[0], M[0, 10] * tau[1], M[0, 11] * tau[2]
    u3, u4, u5 = M[0, 12] * tau[3], M[0, 13] * tau[4], M[0, 14] * tau[5]
    for i in range(n):
        out[i] = M[i, _ROLL] * u3 + M[i, _PITCH] * u4 + M[i, _X] * u0 + M[i, _Y] * u1 + M[i, _Z] * u2
    _desaturate(out, M, _Z, n, _PX4_WEAK, 0.0, True)
    _desaturate(out, M, _ROLL, n, _PX4_WEAK, 0.0, False)
    _desaturate(out, M, _PITCH, n, _PX4_WEAK, 0.0, False)
    for i in range(n):
        out[i] += M[i, _YAW] * u5
    _desaturate(out, M, _YAW, n, _PX4_WEAK, _PX4_YAW_MARGIN, False)
    _desaturate(out, M, _Z, n, _PX4_WEAK, 0.0, True)
    for i in range(n):
        out[i] = _clip(_clip(out[i], M[i, 6], M[i, 7]) * M[i, 8], M[i, 15], M[i, 16])
    return 0


@njit(f"int64({_M}, {_V}, {_V})", **_OPT)
def sequential_6dof(M, tau, out):
    """The 6-DOF sequential desaturation on the box (fielded_pinv.SequentialDesaturation6DOFAllocator.solve)."""
    if tau.shape[0] != 6:
        raise ValueError("tau must have 6 entries")
    n = out.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(5):
            acc += M[i, j] * tau[j]
        out[i] = acc
    for j in _BEFORE_YAW:
        _desaturate(out, M, j, n, _FLT_EPSILON, 0.0, False)
    for i in range(n):
        out[i] += M[i, 5] * tau[5]
    for j in _AFTER_YAW:
        _desaturate(out, M, j, n, _FLT_EPSILON, 0.0, False)
    for i in range(n):
        out[i] = _clip(out[i], M[i, 6], M[i, 7])
    return 0
