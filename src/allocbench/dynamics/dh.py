"""DH-based recursive Newton-Euler inverse dynamics with six virtual joints (the paper's model).

The vehicle is the last link of a serial chain that starts at the inertial (NED) frame: three
prismatic joints along inertial Z, X, Y, then three revolute joints (yaw, pitch, roll: Fossen's zyx
order). Links 1-5 are massless; link 6 is the vehicle. Standard DH:

    ^{i-1}A_i = Rot_z(theta_i) Trans_z(d_i) Trans_x(a_i) Rot_x(alpha_i),  joint i acts along/about z_{i-1}.

Frame 6 is not the body frame: R_nb = R_0^6 R_6b with the constant "tool" rotation R_6B.
Joint coordinates q = [z, x, y, psi, theta, phi] (a permutation of eta).

Forward recursion (Luh-Walker-Paul; link i quantities in frame i, p*_i = [a_i, d_i s(alpha_i), d_i c(alpha_i)]):

    revolute:  w_i = R_i^T (w_{i-1} + z0 qd_i),   wd_i = R_i^T (wd_{i-1} + z0 qdd_i + w_{i-1} x z0 qd_i)
               v_i = R_i^T v_{i-1} + w_i x p*_i,  vd_i = R_i^T vd_{i-1} + wd_i x p*_i + w_i x (w_i x p*_i)
    prismatic: w_i = R_i^T w_{i-1},               wd_i = R_i^T wd_{i-1}
               v_i = R_i^T (v_{i-1} + z0 qd_i) + w_i x p*_i
               vd_i = R_i^T (vd_{i-1} + z0 qdd_i) + wd_i x p*_i + 2 w_i x (R_i^T z0 qd_i) + w_i x (w_i x p*_i)

with w_0 = wd_0 = v_0 = vd_0 = 0 (no gravity trick: g(eta) is added explicitly). vd_i is the classical
acceleration of origin i; Fossen's nu_dot = [a_b - w_b x v_b; wd_b].

Backward recursion (massless links 1..5), moments about o_{i-1}:

    f_i = R_{i+1} f_{i+1},   n_i = R_{i+1} (n_{i+1} + (R_{i+1}^T p*_i) x f_{i+1})
    tau_i = n_i . (R_i^T z0) (revolute),   tau_i = f_i . (R_i^T z0) (prismatic)

Validity. The chain's joints are Euler angles: q_dot, q_ddot come from eta_dot = T(Theta) omega, and
T(Theta) has 1/cos(theta) entries, singular at theta = +-90 deg (pitch straight up or down), where yaw and
roll share one axis. The plant integrates a quaternion and has no singularity. Away from it the two
models agree to rounding: the DH body wrench equals the Fossen form (hydro.body_wrench_fossen) to 5e-14 N
up to 89 deg pitch; closer, cancellation in the 1/cos terms grows the error, to 1.4e-9 N at 1e-4 rad from
the singularity, 4e-5 N at 1e-6 rad and 0.14 N at 1e-8 rad (BlueROV2 Heavy, |nu|, |nu_dot| < 1). The flight
loop's divergence test ends a flight whose pitch passes 85 deg (sim.loop.DIVERGENCE_PITCH_RAD, "near the
Euler singularity"): that is the guard that keeps the controller's model where it is exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.rotations import cross, euler_rate_matrix, euler_rate_matrix_dot, rot_zyx
from ..model.scenario import Vehicle
from . import compiled
from .hydro import ZERO3, current_body, damping_force, restoring_force

PRISMATIC = "P"
REVOLUTE = "R"


@dataclass(frozen=True)
class DHJoint:
    """One standard-DH row. Prismatic: d = q + d_offset; revolute: theta = q + theta_offset."""

    kind: str
    theta_offset: float
    d_offset: float
    a: float
    alpha: float


HALF_PI = 0.5 * math.pi

# dynamics.md section 1.1, table (b): Fossen zyx.
DH_TABLE: tuple[DHJoint, ...] = (
    DHJoint(PRISMATIC, HALF_PI, 0.0, 0.0, HALF_PI),  # q1 = z (inertial Z)
    DHJoint(PRISMATIC, HALF_PI, 0.0, 0.0, HALF_PI),  # q2 = x (inertial X)
    DHJoint(PRISMATIC, HALF_PI, 0.0, 0.0, HALF_PI),  # q3 = y (inertial Y)
    DHJoint(REVOLUTE, 0.0, 0.0, 0.0, -HALF_PI),  # q4 = psi
    DHJoint(REVOLUTE, HALF_PI, 0.0, 0.0, HALF_PI),  # q5 = theta
    DHJoint(REVOLUTE, 0.0, 0.0, 0.0, 0.0),  # q6 = phi
)

# Body axes in frame 6: x_b = z_6, y_b = y_6, z_b = -x_6.
R_6B = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
R_6B.setflags(write=False)

# q = eta[ETA_INDEX]:  [z, x, y, psi, theta, phi]
ETA_INDEX = np.array([2, 0, 1, 5, 4, 3])
ETA_INDEX.setflags(write=False)

Z0 = np.array([0.0, 0.0, 1.0])
Z0.setflags(write=False)


def joint_coordinates(eta) -> np.ndarray:
    """q = [z, x, y, psi, theta, phi] from eta = [x, y, z, phi, theta, psi]."""
    return np.asarray(eta, dtype=float)[ETA_INDEX]


def joint_rates(eta, nu, nu_dot) -> tuple[np.ndarray, np.ndarray]:
    """(q_dot, q_ddot) from eta_dot = J(eta) nu, eta_ddot = J(eta) nu_dot + J_dot nu, J = diag(R, T).

    J_dot = diag(R S(omega), T_dot) with T_dot evaluated at (phi_dot, theta_dot) = (T omega)[:2].
    """
    eta, nu, nu_dot = (np.asarray(a, dtype=float) for a in (eta, nu, nu_dot))
    phi, theta, psi = eta[3:]
    R = rot_zyx(phi, theta, psi)
    T = euler_rate_matrix(phi, theta)
    v, omega = nu[:3], nu[3:]
    euler_dot = T @ omega
    T_dot = euler_rate_matrix_dot(phi, theta, euler_dot[0], euler_dot[1])
    eta_dot = np.concatenate((R @ v, euler_dot))
    eta_ddot = np.concatenate((R @ (nu_dot[:3] + cross(omega, v)), T @ nu_dot[3:] + T_dot @ omega))
    return eta_dot[ETA_INDEX], eta_ddot[ETA_INDEX]


def link_transforms(q, table=DH_TABLE) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """([^{i-1}R_i], [p*_i]) for i = 1..n; p*_i = origin of frame i w.r.t. frame i-1, in frame i."""
    rotations, offsets = [], []
    for joint, qi in zip(table, q):
        if joint.kind == PRISMATIC:
            theta, d = joint.theta_offset, qi + joint.d_offset
        else:
            theta, d = qi + joint.theta_offset, joint.d_offset
        ct, st = math.cos(theta), math.sin(theta)
        ca, sa = math.cos(joint.alpha), math.sin(joint.alpha)
        rotations.append(np.array([[ct, -st * ca, st * sa], [st, ct * ca, -ct * sa], [0.0, sa, ca]]))
        offsets.append(np.array([joint.a, d * sa, d * ca]))
    return rotations, offsets


def forward_kinematics(q, table=DH_TABLE) -> tuple[np.ndarray, np.ndarray]:
    """(R_nb, p_ned): R_nb = R_0^n R_6B and the NED position of the origin of the last frame (CO)."""
    R, p = np.eye(3), np.zeros(3)
    for R_i, p_star in zip(*link_transforms(q, table)):
        R = R @ R_i
        p = p + R @ p_star
    return R @ R_6B, p


@dataclass(frozen=True, eq=False)
class ForwardRecursion:
    """Per-link kinematics (frame i, i = 1..6) and the vehicle's body-frame motion."""

    rotations: list  # ^{i-1}R_i
    offsets: list  # p*_i
    omega: list
    omega_dot: list
    v: list
    v_dot: list  # classical acceleration of origin i
    R_nb: np.ndarray
    nu: np.ndarray
    nu_dot: np.ndarray  # Fossen's: [a_b - omega_b x v_b; omega_dot_b]
    accel_body: np.ndarray  # a_b, classical acceleration of CO in body axes


def _propagate(table, rotations, offsets, q_dot, q_ddot):
    """Outward LWP recursion; returns lists omega, omega_dot, v, v_dot (frame i)."""
    w, wd, v, vd = ZERO3, ZERO3, ZERO3, ZERO3
    out = ([], [], [], [])
    for joint, R_i, p, qd, qdd in zip(table, rotations, offsets, q_dot, q_ddot):
        Rt = R_i.T
        if joint.kind == REVOLUTE:
            w_new = Rt @ (w + Z0 * qd)
            wd = Rt @ (wd + Z0 * qdd + cross(w, Z0 * qd))
            w = w_new
            v = Rt @ v + cross(w, p)
            vd = Rt @ vd + cross(wd, p) + cross(w, cross(w, p))
        else:
            w, wd = Rt @ w, Rt @ wd
            v = Rt @ (v + Z0 * qd) + cross(w, p)
            vd = Rt @ (vd + Z0 * qdd) + cross(wd, p) + 2.0 * cross(w, Rt @ Z0 * qd) + cross(w, cross(w, p))
        for lst, val in zip(out, (w, wd, v, vd)):
            lst.append(val)
    return out


def forward_recursion(q, q_dot, q_ddot, table=DH_TABLE) -> ForwardRecursion:
    """Forward Newton-Euler recursion over the DH chain, plus nu, nu_dot of the vehicle (body axes)."""
    rotations, offsets = link_transforms(q, table)
    omega, omega_dot, v, v_dot = _propagate(table, rotations, offsets, q_dot, q_ddot)
    R_0_6 = np.eye(3)
    for R_i in rotations:
        R_0_6 = R_0_6 @ R_i
    Rt = R_6B.T
    w_b, wd_b, v_b, a_b = Rt @ omega[-1], Rt @ omega_dot[-1], Rt @ v[-1], Rt @ v_dot[-1]
    return ForwardRecursion(
        rotations=rotations,
        offsets=offsets,
        omega=omega,
        omega_dot=omega_dot,
        v=v,
        v_dot=v_dot,
        R_nb=R_0_6 @ R_6B,
        nu=np.concatenate((v_b, w_b)),
        nu_dot=np.concatenate((a_b - cross(w_b, v_b), wd_b)),
        accel_body=a_b,
    )


def body_jacobian(q, table=DH_TABLE) -> np.ndarray:
    """J_b (6, n) with nu = J_b q_dot; column k = nu from the recursion with q_dot = e_k, q_ddot = 0."""
    n = len(table)
    rotations, offsets = link_transforms(q, table)
    J = np.empty((6, n))
    zero, Rt = np.zeros(n), R_6B.T
    for k in range(n):
        omega, _, v, _ = _propagate(table, rotations, offsets, np.eye(n)[k], zero)
        J[:3, k], J[3:, k] = Rt @ v[-1], Rt @ omega[-1]
    return J


def backward_recursion(rotations, offsets, f_6, n_6, table=DH_TABLE) -> tuple[np.ndarray, list, list]:
    """Inward force recursion over the massless links n-1..1 (n = 6 for the vehicle chain).

    f_6, n_6: wrench transmitted into the last link (its frame; moment about o_{n-1} = CO).
    Returns (tau_q (n,), [f_1..f_n], [n_1..n_n]) with f_i, n_i in frame i, n_i about o_{i-1}.
    """
    forces, moments = [np.asarray(f_6, dtype=float)], [np.asarray(n_6, dtype=float)]
    for i in range(len(table) - 2, -1, -1):  # links n-1..1 (0-based n-2..0)
        R_next, f, n = rotations[i + 1], forces[0], moments[0]
        forces.insert(0, R_next @ f)
        moments.insert(0, R_next @ (n + cross(R_next.T @ offsets[i], f)))
    tau_q = np.empty(len(table))
    for i, joint in enumerate(table):
        axis = rotations[i].T @ Z0  # joint axis z_{i-1} in frame i
        tau_q[i] = (moments[i] if joint.kind == REVOLUTE else forces[i]) @ axis
    return tau_q, forces, moments


def _spatial_bias(M, nu) -> np.ndarray:
    """nu x* (M nu) = [omega x p1; v x p1 + omega x p2], (p1; p2) = M nu (Featherstone's bias force)."""
    p = M @ nu
    v, w = nu[:3], nu[3:]
    return np.concatenate((cross(w, p[:3]), cross(v, p[:3]) + cross(w, p[3:])))


def vehicle_loads(vehicle: Vehicle, R_nb, nu, nu_dot, accel_body, current_ned) -> np.ndarray:
    """Link-6 Newton-Euler loads: the body wrench [f_b; n_b] about CO, body axes.

    Rigid body (CG at r_g, I_g about CG):  a_cg = a_b + wd x r_g + w x (w x r_g),
        F_RB = m a_cg,  N_RB = I_g wd + w x (I_g w),  f_b = F_RB + ..., n_b = N_RB + r_g x F_RB + ...
    Hydrodynamics and hydrostatics:  M_A nu_r_dot + nu_r x* (M_A nu_r) + D(nu_r) nu_r + g(R_nb).
    """
    w, wd = nu[3:], nu_dot[3:]
    r_g, I_g = vehicle.center_of_gravity, vehicle.inertia
    a_cg = accel_body + cross(wd, r_g) + cross(w, cross(w, r_g))
    F_rb = vehicle.mass * a_cg
    N_rb = I_g @ wd + cross(w, I_g @ w) + cross(r_g, F_rb)

    v_c = current_body(R_nb, current_ned)
    nu_r = nu - np.concatenate((v_c, ZERO3))
    nu_r_dot = nu_dot + np.concatenate((cross(w, v_c), ZERO3))
    M_A = vehicle.added_mass
    tau_hyd = M_A @ nu_r_dot + _spatial_bias(M_A, nu_r) + damping_force(vehicle, nu_r) + restoring_force(vehicle, R_nb)
    return np.concatenate((F_rb, N_rb)) + tau_hyd


@dataclass(frozen=True, eq=False)
class InverseDynamics:
    """Result of the DH Newton-Euler inverse dynamics."""

    body_wrench: np.ndarray  # tau_b = [f_b; n_b], body axes, about CO: what the thrusters must produce
    joint_forces: np.ndarray  # tau_q = J_b^T tau_b: [F_Z, F_X, F_Y, moments about the yaw, pitch, roll axes]
    nu: np.ndarray  # recovered by the forward recursion
    nu_dot: np.ndarray


def inverse_dynamics(vehicle: Vehicle, eta, nu, nu_dot, current_ned=(0.0, 0.0, 0.0)) -> InverseDynamics:
    """Body wrench and joint forces producing nu_dot at (eta, nu), by the DH forward/backward recursion."""
    q = joint_coordinates(eta)
    q_dot, q_ddot = joint_rates(eta, nu, nu_dot)
    fwd = forward_recursion(q, q_dot, q_ddot)
    tau_b = vehicle_loads(vehicle, fwd.R_nb, fwd.nu, fwd.nu_dot, fwd.accel_body, current_ned)
    tau_q, _, _ = backward_recursion(fwd.rotations, fwd.offsets, R_6B @ tau_b[:3], R_6B @ tau_b[3:])
    return InverseDynamics(body_wrench=tau_b, joint_forces=tau_q, nu=fwd.nu, nu_dot=fwd.nu_dot)


def body_wrench(vehicle: Vehicle, eta, nu, nu_dot, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """tau_b (6,): the DH Newton-Euler body wrench about CO that produces nu_dot at (eta, nu).

    Runs the compiled kernel (dynamics.kernels: the same recursion over the same DH table, packed as
    data); body_wrench_reference is this module's numpy implementation it is tested against."""
    return compiled.body_wrench(vehicle, eta, nu, nu_dot, current_ned)


def body_wrench_reference(vehicle: Vehicle, eta, nu, nu_dot, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """body_wrench by the numpy recursion above (inverse_dynamics)."""
    return inverse_dynamics(vehicle, eta, nu, nu_dot, current_ned).body_wrench
