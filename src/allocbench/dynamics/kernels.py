"""Numba kernels of the closed-loop physics (imported lazily by `compiled`; never at `import allocbench`).

Compiled twins of the readable numpy references in dh.py, hydro.py, plant.py and control.py, same
formulas and the same operation order where it matters, checked against them in tests/test_compiled.py:

    dh_inverse_dynamics  -- DH Newton-Euler forward recursion + link-6 loads (+ backward recursion)
    dh_chain             -- the bare forward / backward recursions over any DH table (for tests)
    forward_dynamics     -- Fossen: nu_dot = (M_RB + M_A)^-1 (tau - b(R, nu, U_c))
    state_derivative     -- quaternion plant x_dot
    rk4_step             -- classic RK4 with substeps and quaternion renormalisation
    eta_from_state       -- [p, zyx Euler angles of q]
    computed_torque      -- ComputedTorque.wrench: J, J_dot, J^-1 = blockdiag(R^T, T^-1), then the DH wrench

Owns the physics (hydrodynamics, the DH chain, the plant, RK4, the controller); the numba options,
argument types, tuple algebra and rotations they are built from live in dynamics.kernel_math, the
closed-loop step kernels around the allocator call (loop_scratch, loop_prelude, loop_advance,
loop_check) in dynamics.loop_kernels, which calls the internal helpers here.

Conventions:
- Every entry point has one explicit signature (C-contiguous float64 arrays, writable), so the module
  compiles (or loads from the on-disk cache, `cache=True`) once, when it is first imported, and a call with
  other argument types raises TypeError instead of compiling a new specialisation; the wrappers in
  `compiled` then convert the arguments and retry.
- Results go to caller-provided output arrays (returning a new array from numba costs more than the
  kernel itself). Inside, 3-vectors and 3x3 matrices (row-major 9-tuples) are tuples of floats kept in
  registers (6x6 matrices are read from views of the parameter vector); the public DH, RK4 and
  controller entry points allocate one scratch buffer per call; the closed-loop kernels take theirs
  from the caller (loop_scratch, once per flight) and allocate nothing per step.
- numba options: dynamics.kernel_options (KERNEL, HELPER): fastmath off; error_model="numpy" (x / 0
  gives inf/nan like numpy arrays instead of raising).
- Compile cost: ~15 s of CPU the first time on a machine (or after any kernel source changes: the cache
  is stamped with the hash of all of them, dynamics.kernel_options), ~1-2 s to load from the cache in a
  new process (mostly numba's own start-up); see compiled.warm_up().

Vehicle parameters come packed in one float64 vector (layout below, built by compiled.vehicle_params);
the DH chain as a (n, 7) table [kind, theta_offset, d_offset, a, cos alpha, sin alpha, eta index] and the
constant tool rotation R_6B (3, 3) (built by compiled.chain_arrays).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from .kernel_math import (
    _F,
    _I,
    _M,
    _V,
    _add,
    _cat,
    _cross,
    _dot,
    _euler_rate,
    _euler_rate_dot,
    _euler_rate_inverse,
    _mm,
    _mtv,
    _mv,
    _mv6,
    _rot_quat,
    _rot_zyx,
    _scale,
    _t3,
    _t6,
    _t9,
    _wrap,
)
from .kernel_options import HELPER, KERNEL
from .layout import (
    BUOYANCY,
    COORD,
    COS_ALPHA,
    D_LIN,
    D_OFFSET,
    D_QUAD,
    I_G,
    KIND,
    LINK_A,
    M_A,
    M_A_SYM,
    M_INV,
    M_RB_SYM,
    MASS,
    N_PARAMS,
    N_TABLE_COLS,
    R_B,
    R_G,
    REVOLUTE,
    SIN_ALPHA,
    THETA_OFFSET,
    WEIGHT,
)

# ------------------------------------------------------------------------------------- data layout

# Packed vehicle parameters, DH table columns, loop rows, fault kinds and verdicts: dynamics.layout
# (one definition, read here as compile-time constants).
# Per-link scratch row of the DH recursion: ^{i-1}R_i (9, row-major), p*_i (3), q, q_dot, q_ddot
_W_P, _W_Q, _W_QD, _W_QDD, _W_COLS = 9, 12, 13, 14, 15

# ------------------------------------------------------------------------------------- hydrodynamics


@njit(**HELPER)
def _damping(P, x):
    """hydro.damping_force: (linear + quadratic |x|) x, elementwise, x a 6-tuple."""
    return (
        (P[D_LIN] + P[D_QUAD] * abs(x[0])) * x[0],
        (P[D_LIN + 1] + P[D_QUAD + 1] * abs(x[1])) * x[1],
        (P[D_LIN + 2] + P[D_QUAD + 2] * abs(x[2])) * x[2],
        (P[D_LIN + 3] + P[D_QUAD + 3] * abs(x[3])) * x[3],
        (P[D_LIN + 4] + P[D_QUAD + 4] * abs(x[4])) * x[4],
        (P[D_LIN + 5] + P[D_QUAD + 5] * abs(x[5])) * x[5],
    )


@njit(**HELPER)
def _restoring(P, R):
    """hydro.restoring_force: -[f_g + f_b; r_g x f_g + r_b x f_b], down = third row of R."""
    down = (R[6], R[7], R[8])
    f_g = _scale(P[WEIGHT], down)
    f_b = _scale(-P[BUOYANCY], down)
    f = _add(f_g, f_b)
    r_g = (P[R_G], P[R_G + 1], P[R_G + 2])
    r_b = (P[R_B], P[R_B + 1], P[R_B + 2])
    m = _add(_cross(r_g, f_g), _cross(r_b, f_b))
    return (-f[0], -f[1], -f[2], -m[0], -m[1], -m[2])


@njit(**HELPER)
def _coriolis_times(P, o, nu):
    """hydro.coriolis(M, nu) @ nu for sym(M) = P[o : o + 36]: [w x a1; v x a1 + w x a2], a = sym(M) nu."""
    a = _mv6(P, o, nu)
    a1, a2 = (a[0], a[1], a[2]), (a[3], a[4], a[5])
    v, w = (nu[0], nu[1], nu[2]), (nu[3], nu[4], nu[5])
    return _cat(_cross(w, a1), _add(_cross(v, a1), _cross(w, a2)))


@njit(**HELPER)
def _fossen_bias(P, R, nu, cur):
    """hydro.body_wrench_fossen(R, nu, nu_dot = 0, U_c): C_RB nu + M_A nu_r_dot + C_A nu_r + D nu_r + g."""
    v_c = _mtv(R, cur)
    nu_r = (nu[0] - v_c[0], nu[1] - v_c[1], nu[2] - v_c[2], nu[3], nu[4], nu[5])
    t = _cross((nu[3], nu[4], nu[5]), v_c)
    nu_r_dot = (t[0], t[1], t[2], 0.0, 0.0, 0.0)
    c_rb = _coriolis_times(P, M_RB_SYM, nu)
    m_a = _mv6(P, M_A, nu_r_dot)
    c_a = _coriolis_times(P, M_A_SYM, nu_r)
    d = _damping(P, nu_r)
    g = _restoring(P, R)
    return (
        c_rb[0] + m_a[0] + c_a[0] + d[0] + g[0],
        c_rb[1] + m_a[1] + c_a[1] + d[1] + g[1],
        c_rb[2] + m_a[2] + c_a[2] + d[2] + g[2],
        c_rb[3] + m_a[3] + c_a[3] + d[3] + g[3],
        c_rb[4] + m_a[4] + c_a[4] + d[4] + g[4],
        c_rb[5] + m_a[5] + c_a[5] + d[5] + g[5],
    )


@njit(**HELPER)
def _nu_dot(P, R, nu, tau, cur):
    """plant.forward_dynamics: (M_RB + M_A)^-1 (tau - bias), all 6-tuples."""
    b = _fossen_bias(P, R, nu, cur)
    r = (tau[0] - b[0], tau[1] - b[1], tau[2] - b[2], tau[3] - b[3], tau[4] - b[4], tau[5] - b[5])
    return _mv6(P, M_INV, r)


@njit(**HELPER)
def _vehicle_loads(P, R_nb, nu, nu_dot, a_b, cur):
    """dh.vehicle_loads: link-6 rigid-body loads about CO plus hydrodynamics and hydrostatics (6-tuple)."""
    w, wd = (nu[3], nu[4], nu[5]), (nu_dot[3], nu_dot[4], nu_dot[5])
    r_g = (P[R_G], P[R_G + 1], P[R_G + 2])
    I_g = (P[I_G], P[I_G + 1], P[I_G + 2], P[I_G + 3], P[I_G + 4], P[I_G + 5], P[I_G + 6], P[I_G + 7], P[I_G + 8])
    a_cg = _add(_add(a_b, _cross(wd, r_g)), _cross(w, _cross(w, r_g)))
    F_rb = _scale(P[MASS], a_cg)
    N_rb = _add(_add(_mv(I_g, wd), _cross(w, _mv(I_g, w))), _cross(r_g, F_rb))

    v_c = _mtv(R_nb, cur)
    nu_r = (nu[0] - v_c[0], nu[1] - v_c[1], nu[2] - v_c[2], nu[3], nu[4], nu[5])
    t = _cross(w, v_c)
    nu_r_dot = (nu_dot[0] + t[0], nu_dot[1] + t[1], nu_dot[2] + t[2], nu_dot[3], nu_dot[4], nu_dot[5])
    m_a = _mv6(P, M_A, nu_r_dot)
    p = _mv6(P, M_A, nu_r)  # Featherstone bias nu_r x* (M_A nu_r), M_A as given
    p1, p2 = (p[0], p[1], p[2]), (p[3], p[4], p[5])
    v_r, w_r = (nu_r[0], nu_r[1], nu_r[2]), (nu_r[3], nu_r[4], nu_r[5])
    b = _cat(_cross(w_r, p1), _add(_cross(v_r, p1), _cross(w_r, p2)))
    d = _damping(P, nu_r)
    g = _restoring(P, R_nb)
    return (
        F_rb[0] + (m_a[0] + b[0] + d[0] + g[0]),
        F_rb[1] + (m_a[1] + b[1] + d[1] + g[1]),
        F_rb[2] + (m_a[2] + b[2] + d[2] + g[2]),
        N_rb[0] + (m_a[3] + b[3] + d[3] + g[3]),
        N_rb[1] + (m_a[4] + b[4] + d[4] + g[4]),
        N_rb[2] + (m_a[5] + b[5] + d[5] + g[5]),
    )


# ------------------------------------------------------------------------------------- DH chain


@njit(**HELPER)
def _chain_forward(table, work):
    """dh.link_transforms + dh._propagate over the chain: fills columns 0:12 of link i's scratch row (work,
    flat: row i at i * _W_COLS) with ^{i-1}R_i and p*_i (q, q_dot, q_ddot read from its columns 12:15);
    returns (R_0^n, w, wd, v, vd) of the last link (frame n)."""
    zero = (0.0, 0.0, 0.0)
    w, wd, v, vd = zero, zero, zero, zero
    R0n = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    for i in range(table.shape[0]):
        o = i * _W_COLS
        qi, qd, qdd = work[o + _W_Q], work[o + _W_QD], work[o + _W_QDD]
        revolute = table[i, KIND] == REVOLUTE
        if revolute:
            theta, d = qi + table[i, THETA_OFFSET], table[i, D_OFFSET]
        else:
            theta, d = table[i, THETA_OFFSET], qi + table[i, D_OFFSET]
        ct, st = math.cos(theta), math.sin(theta)
        ca, sa = table[i, COS_ALPHA], table[i, SIN_ALPHA]
        R = (ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca)
        p = (table[i, LINK_A], d * sa, d * ca)
        for k in range(9):
            work[o + k] = R[k]
        work[o + _W_P], work[o + _W_P + 1], work[o + _W_P + 2] = p[0], p[1], p[2]
        if revolute:
            w_new = _mtv(R, (w[0], w[1], w[2] + qd))
            c = _cross(w, (0.0, 0.0, qd))
            wd = _mtv(R, (wd[0] + c[0], wd[1] + c[1], wd[2] + qdd + c[2]))
            w = w_new
            v = _add(_mtv(R, v), _cross(w, p))
            vd = _add(_add(_mtv(R, vd), _cross(wd, p)), _cross(w, _cross(w, p)))
        else:
            w, wd = _mtv(R, w), _mtv(R, wd)
            v = _add(_mtv(R, (v[0], v[1], v[2] + qd)), _cross(w, p))
            axis = (R[6] * qd, R[7] * qd, R[8] * qd)  # (R^T z0) qd
            vd = _add(
                _add(_add(_mtv(R, (vd[0], vd[1], vd[2] + qdd)), _cross(wd, p)), _scale(2.0, _cross(w, axis))),
                _cross(w, _cross(w, p)),
            )
        R0n = _mm(R0n, R)
    return R0n, w, wd, v, vd


@njit(**HELPER)
def _chain_backward(table, work, f, m, tau_q):
    """dh.backward_recursion over massless links n-1..1: tau_q[i] = n_i . z or f_i . z (z = R_i^T z0).
    f, m: wrench transmitted into the last link (frame n, moment about o_{n-1})."""
    n = table.shape[0]
    for i in range(n - 1, -1, -1):
        o = i * _W_COLS
        if i < n - 1:
            j = o + _W_COLS  # link i + 1
            R_next = (work[j], work[j + 1], work[j + 2], work[j + 3], work[j + 4], work[j + 5], work[j + 6],
                      work[j + 7], work[j + 8])  # fmt: skip
            p = (work[o + _W_P], work[o + _W_P + 1], work[o + _W_P + 2])
            c = _cross(_mtv(R_next, p), f)
            m = _mv(R_next, _add(m, c))
            f = _mv(R_next, f)
        axis = (work[o + 6], work[o + 7], work[o + 8])
        tau_q[i] = _dot(m, axis) if table[i, KIND] == REVOLUTE else _dot(f, axis)


@njit(**HELPER)
def _joint_rates(table, eta, nu, nu_dot, work):
    """dh.joint_coordinates + dh.joint_rates: q, q_dot, q_ddot -> columns 12:15 of each link's scratch row
    (q_i = eta[table[i, COORD]])."""
    phi, theta, psi = eta[3], eta[4], eta[5]
    R = _rot_zyx(phi, theta, psi)
    T = _euler_rate(phi, theta)
    v, w = (nu[0], nu[1], nu[2]), (nu[3], nu[4], nu[5])
    euler_dot = _mv(T, w)
    T_dot = _euler_rate_dot(phi, theta, euler_dot[0], euler_dot[1])
    p_dot = _mv(R, v)
    p_ddot = _mv(R, _add((nu_dot[0], nu_dot[1], nu_dot[2]), _cross(w, v)))
    th_ddot = _add(_mv(T, (nu_dot[3], nu_dot[4], nu_dot[5])), _mv(T_dot, w))
    eta_dot = _cat(p_dot, euler_dot)
    eta_ddot = _cat(p_ddot, th_ddot)
    for i in range(table.shape[0]):
        c = int(table[i, COORD])
        o = i * _W_COLS
        work[o + _W_Q] = eta[c]
        work[o + _W_QD] = eta_dot[c]
        work[o + _W_QDD] = eta_ddot[c]


@njit(**HELPER)
def _dh_wrench(table, tool, P, eta, nu, nu_dot, cur, tau_q, work):
    """dh.inverse_dynamics: the body wrench tau_b (6-tuple); the joint forces into tau_q if it has n
    entries (skipped if it is empty). tool: R_6B as a 9-tuple; eta, nu, nu_dot 6-tuples, cur a 3-tuple;
    work: scratch (n * _W_COLS,), one row of _W_COLS per link."""
    n = table.shape[0]
    _joint_rates(table, eta, nu, nu_dot, work)
    R0n, w, wd, v, vd = _chain_forward(table, work)
    R_nb = _mm(R0n, tool)
    w_b, wd_b, v_b, a_b = _mtv(tool, w), _mtv(tool, wd), _mtv(tool, v), _mtv(tool, vd)
    c = _cross(w_b, v_b)
    nu_b = _cat(v_b, w_b)
    nu_dot_b = (a_b[0] - c[0], a_b[1] - c[1], a_b[2] - c[2], wd_b[0], wd_b[1], wd_b[2])
    tau_b = _vehicle_loads(P, R_nb, nu_b, nu_dot_b, a_b, cur)
    if tau_q.shape[0] == n:
        f6 = _mv(tool, (tau_b[0], tau_b[1], tau_b[2]))
        n6 = _mv(tool, (tau_b[3], tau_b[4], tau_b[5]))
        _chain_backward(table, work, f6, n6, tau_q)
    return tau_b


@njit(**HELPER)
def _derivative(P, x, xo, tau, cur, out, oo):
    """plant.state_derivative of the state x[xo : xo + 13] into out[oo : oo + 13]: [R(q) nu_1, 1/2 T(q) omega,
    nu_dot] (R from the normalised q, q_dot from the raw q). tau 6-tuple, cur 3-tuple."""
    q0, q1, q2, q3 = x[xo + 3], x[xo + 4], x[xo + 5], x[xo + 6]
    R = _rot_quat(q0, q1, q2, q3)
    nu = (x[xo + 7], x[xo + 8], x[xo + 9], x[xo + 10], x[xo + 11], x[xo + 12])
    nd = _nu_dot(P, R, nu, tau, cur)
    p_dot = _mv(R, (nu[0], nu[1], nu[2]))
    p, qq, r = nu[3], nu[4], nu[5]
    out[oo], out[oo + 1], out[oo + 2] = p_dot[0], p_dot[1], p_dot[2]
    out[oo + 3] = 0.5 * (-q1 * p - q2 * qq - q3 * r)
    out[oo + 4] = 0.5 * (q0 * p + q2 * r - q3 * qq)
    out[oo + 5] = 0.5 * (q0 * qq + q3 * p - q1 * r)
    out[oo + 6] = 0.5 * (q0 * r + q1 * qq - q2 * p)
    for i in range(6):
        out[oo + 7 + i] = nd[i]


# ------------------------------------------------------------------------------------- entry points


@njit(types.void(_M, _M, _V, _V, _V, _V, _V, _V, _V), **KERNEL)
def dh_inverse_dynamics(table, tool, params, eta, nu, nu_dot, cur, tau_b, tau_q):
    """DH Newton-Euler inverse dynamics -> tau_b (6,) [and tau_q (n,) unless tau_q is empty]."""
    if table.shape[1] != N_TABLE_COLS or tool.shape[0] != 3 or tool.shape[1] != 3 or params.shape[0] != N_PARAMS:
        raise ValueError("bad DH table, tool rotation or packed vehicle parameters")
    if eta.shape[0] != 6 or nu.shape[0] != 6 or nu_dot.shape[0] != 6 or tau_b.shape[0] != 6:
        raise ValueError("eta, nu, nu_dot and the body wrench must have 6 entries")
    if cur.shape[0] != 3:
        raise ValueError("current_ned must have 3 entries")
    if tau_q.shape[0] != 0 and tau_q.shape[0] != table.shape[0]:
        raise ValueError("tau_q must be empty or have one entry per joint")
    t = _dh_wrench(
        table, _t9(tool), params, _t6(eta), _t6(nu), _t6(nu_dot), _t3(cur), tau_q, np.empty(table.shape[0] * _W_COLS)
    )
    tau_b[0], tau_b[1], tau_b[2], tau_b[3], tau_b[4], tau_b[5] = t[0], t[1], t[2], t[3], t[4], t[5]


@njit(types.void(_M, _V, _V, _V, _V, _V, _V, _V), **KERNEL)
def dh_chain(table, q, q_dot, q_ddot, f_n, n_n, kin, tau_q):
    """The bare recursions over any DH chain (the table's eta-index column is ignored):
    kin (21,) = [R_0^n (9, row-major), w, wd, v, vd (frame n)] from q, q_dot, q_ddot, and the joint forces
    tau_q (n,) of the wrench (f_n, n_n) transmitted into the last link (dh.forward_recursion /
    dh.backward_recursion)."""
    n = table.shape[0]
    if table.shape[1] != N_TABLE_COLS or q.shape[0] != n or q_dot.shape[0] != n or q_ddot.shape[0] != n:
        raise ValueError("q, q_dot and q_ddot need one entry per joint")
    if f_n.shape[0] != 3 or n_n.shape[0] != 3 or kin.shape[0] != 21 or tau_q.shape[0] != n:
        raise ValueError("f_n, n_n need 3 entries, kin 21 and tau_q one per joint")
    work = np.empty(n * _W_COLS)
    for i in range(n):
        work[i * _W_COLS + _W_Q], work[i * _W_COLS + _W_QD], work[i * _W_COLS + _W_QDD] = q[i], q_dot[i], q_ddot[i]
    R0n, w, wd, v, vd = _chain_forward(table, work)
    for k in range(9):
        kin[k] = R0n[k]
    for k in range(3):
        kin[9 + k], kin[12 + k], kin[15 + k], kin[18 + k] = w[k], wd[k], v[k], vd[k]
    _chain_backward(table, work, _t3(f_n), _t3(n_n), tau_q)


@njit(types.void(_V, _M, _V, _V, _V, _V), **KERNEL)
def forward_dynamics(params, R, nu, tau, cur, out):
    """plant.forward_dynamics -> out (6,)."""
    if params.shape[0] != N_PARAMS or R.shape[0] != 3 or R.shape[1] != 3:
        raise ValueError("bad packed vehicle parameters or rotation matrix")
    if nu.shape[0] != 6 or tau.shape[0] != 6 or out.shape[0] != 6 or cur.shape[0] != 3:
        raise ValueError("nu, tau need 6 entries and current_ned 3")
    nd = _nu_dot(params, _t9(R), _t6(nu), _t6(tau), _t3(cur))
    out[0], out[1], out[2], out[3], out[4], out[5] = nd[0], nd[1], nd[2], nd[3], nd[4], nd[5]


@njit(types.void(_V, _V, _V, _V, _V), **KERNEL)
def state_derivative(params, x, tau, cur, out):
    """plant.state_derivative -> out (13,)."""
    if params.shape[0] != N_PARAMS or x.shape[0] != 13 or out.shape[0] != 13:
        raise ValueError("the state and its derivative must have 13 entries")
    if tau.shape[0] != 6 or cur.shape[0] != 3:
        raise ValueError("tau needs 6 entries and current_ned 3")
    _derivative(params, x, 0, _t6(tau), _t3(cur), out, 0)


@njit(**HELPER)
def _rk4(params, x, tau_t, cur_t, dt, substeps, out, k, ko):
    """rk4_step with tau, cur as tuples and its scratch at k[ko : ko + 65]: k1..k4, the stage state (13
    entries each); out may be x."""
    h = dt / substeps
    half, sixth = 0.5 * h, h / 6.0
    k1, k2, k3, k4, xs = ko, ko + 13, ko + 26, ko + 39, ko + 52
    for j in range(13):
        out[j] = x[j]
    for _ in range(substeps):
        _derivative(params, out, 0, tau_t, cur_t, k, k1)
        for j in range(13):
            k[xs + j] = out[j] + half * k[k1 + j]
        _derivative(params, k, xs, tau_t, cur_t, k, k2)
        for j in range(13):
            k[xs + j] = out[j] + half * k[k2 + j]
        _derivative(params, k, xs, tau_t, cur_t, k, k3)
        for j in range(13):
            k[xs + j] = out[j] + h * k[k3 + j]
        _derivative(params, k, xs, tau_t, cur_t, k, k4)
        for j in range(13):
            out[j] = out[j] + sixth * (k[k1 + j] + 2.0 * k[k2 + j] + 2.0 * k[k3 + j] + k[k4 + j])
        s = math.sqrt(out[3] * out[3] + out[4] * out[4] + out[5] * out[5] + out[6] * out[6])
        for j in range(3, 7):
            out[j] /= s


@njit(types.void(_V, _V, _V, _V, _F, _I, _V), **KERNEL)
def rk4_step(params, x, tau, cur, dt, substeps, out):
    """plant.rk4_step -> out (13,): RK4 over dt in `substeps` steps, quaternion renormalised each substep."""
    if params.shape[0] != N_PARAMS or x.shape[0] != 13 or out.shape[0] != 13:
        raise ValueError("the state must have 13 entries")
    if tau.shape[0] != 6 or cur.shape[0] != 3:
        raise ValueError("tau needs 6 entries and current_ned 3")
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    _rk4(params, x, _t6(tau), _t3(cur), dt, substeps, out, np.empty(65), 0)


@njit(**HELPER)
def _eta_of(x):
    """eta_from_state as a 6-tuple."""
    R = _rot_quat(x[3], x[4], x[5], x[6])
    return (x[0], x[1], x[2], math.atan2(R[7], R[8]), -math.asin(min(1.0, max(-1.0, R[6]))), math.atan2(R[3], R[0]))


@njit(types.void(_V, _V), **KERNEL)
def eta_from_state(x, out):
    """plant.eta_from_state -> out (6,): [x, y, z, phi, theta, psi] (zyx angles of the normalised q)."""
    if x.shape[0] < 7 or out.shape[0] != 6:
        raise ValueError("the state needs at least 7 entries [p, q]")
    e = _eta_of(x)
    out[0], out[1], out[2], out[3], out[4], out[5] = e[0], e[1], e[2], e[3], e[4], e[5]


@njit(**HELPER)
def _computed_torque(
    table, tool, params, cur, kp, kd, ki, dt, integral, eta, nu, eta_d, eta_d_dot, eta_d_ddot, tau, work
):
    """computed_torque with tool a 9-tuple, cur a 3-tuple, gains, eta, nu and the references 6-tuples,
    its DH scratch `work` (n * _W_COLS,); writes tau (6,), advances `integral` in place."""
    phi, theta, psi = eta[3], eta[4], eta[5]
    R = _rot_zyx(phi, theta, psi)
    T = _euler_rate(phi, theta)
    v, w = (nu[0], nu[1], nu[2]), (nu[3], nu[4], nu[5])
    eta_dot = _cat(_mv(R, v), _mv(T, w))
    # J' nu = [R S(w) v; T'(Theta, Theta') w]
    jdot_nu = _cat(_mv(R, _cross(w, v)), _mv(_euler_rate_dot(phi, theta, eta_dot[3], eta_dot[4]), w))
    for i in range(6):
        e = eta_d[i] - eta[i]
        if i >= 3:
            e = _wrap(e)
        e_dot = eta_d_dot[i] - eta_dot[i]
        integral[i] += e * dt
        tau[i] = eta_d_ddot[i] + kd[i] * e_dot + kp[i] * e + ki[i] * integral[i] - jdot_nu[i]
    # tau holds eta''_cmd - J' nu for now; nu'_cmd = [R^T (.)_1; T^-1 (.)_2]
    nu_dot = _cat(_mtv(R, (tau[0], tau[1], tau[2])), _mv(_euler_rate_inverse(phi, theta), (tau[3], tau[4], tau[5])))
    t = _dh_wrench(table, tool, params, eta, nu, nu_dot, cur, tau[:0], work)  # no tau_q
    tau[0], tau[1], tau[2], tau[3], tau[4], tau[5] = t[0], t[1], t[2], t[3], t[4], t[5]


@njit(types.void(_M, _M, _V, _V, _V, _V, _V, _F, _V, _V, _V, _V, _V, _V, _V), **KERNEL)
def computed_torque(table, tool, params, cur, kp, kd, ki, dt, integral, eta, nu, eta_d, eta_d_dot, eta_d_ddot, tau):
    """ComputedTorque.wrench -> tau (6,); advances `integral` in place by e dt.

    e = eta_d - eta (angles wrapped), e' = eta_d' - J nu, eta''_cmd = eta_d'' + K_d e' + K_p e + K_i int e,
    nu'_cmd = J^-1 (eta''_cmd - J' nu) with J^-1 = blockdiag(R^T, T^-1), J' nu = [R (w x v); T' w];
    tau = DH Newton-Euler body wrench at (eta, nu, nu'_cmd).
    """
    if (
        table.shape[1] != N_TABLE_COLS
        or tool.shape[0] != 3
        or tool.shape[1] != 3
        or params.shape[0] != N_PARAMS
        or cur.shape[0] != 3
    ):
        raise ValueError("bad DH table, tool rotation, packed vehicle parameters or current")
    if (
        kp.shape[0] != 6
        or kd.shape[0] != 6
        or ki.shape[0] != 6
        or integral.shape[0] != 6
        or eta.shape[0] != 6
        or nu.shape[0] != 6
        or eta_d.shape[0] != 6
        or eta_d_dot.shape[0] != 6
        or eta_d_ddot.shape[0] != 6
        or tau.shape[0] != 6
    ):
        raise ValueError("gains, integral, eta, nu, references and the wrench must have 6 entries")
    _computed_torque(
        table,
        _t9(tool),
        params,
        _t3(cur),
        _t6(kp),
        _t6(kd),
        _t6(ki),
        dt,
        integral,
        _t6(eta),
        _t6(nu),
        _t6(eta_d),
        _t6(eta_d_dot),
        _t6(eta_d_ddot),
        tau,
        np.empty(table.shape[0] * _W_COLS),
    )
