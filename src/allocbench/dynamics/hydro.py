"""Fossen's 6-DOF body-frame model (Fossen 2021), the reference for the DH Newton-Euler model.

All vectors are body axes (FRD) about the origin CO; nu = [v; omega] = [u, v, w, p, q, r].
With a constant NED current U_c:  nu_r = nu - [R^T U_c; 0],  nu_r_dot = nu_dot + [omega x R^T U_c; 0], and

    tau = M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(R).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..model.rotations import cross, skew
from ..model.scenario import Vehicle

ZERO3 = np.zeros(3)
ZERO3.setflags(write=False)


@lru_cache(maxsize=64)
def rigid_body_mass(vehicle: Vehicle) -> np.ndarray:
    """M_RB = H(r_g)^T diag(m I3, I_g) H(r_g), H(r) = [[I, S(r)^T], [0, I]] (read-only, cached)."""
    m = vehicle.mass
    S = skew(vehicle.center_of_gravity)
    M = np.zeros((6, 6))
    M[:3, :3] = m * np.eye(3)
    M[:3, 3:] = -m * S
    M[3:, :3] = m * S
    M[3:, 3:] = vehicle.inertia - m * S @ S
    M.setflags(write=False)
    return M


def coriolis(M, nu) -> np.ndarray:
    """Fossen's m2c: C(nu) = [[0, -S(a1)], [-S(a1), -S(a2)]], [a1; a2] = sym(M) nu.

    sym(M) = (M + M^T) / 2 matters only for M_RB, whose inertia block may be asymmetric by rounding. A
    Vehicle's M_A is exactly symmetric (Vehicle rejects any other), so sym(M_A) = M_A bit for bit: the
    plant's C_A uses M_A as given, as the DH model's nu_r x* (M_A nu_r) does."""
    M = np.asarray(M)
    a = 0.5 * (M + M.T) @ nu
    S1, S2 = skew(a[:3]), skew(a[3:])
    C = np.zeros((6, 6))
    C[:3, 3:] = -S1
    C[3:, :3] = -S1
    C[3:, 3:] = -S2
    return C


def damping_force(vehicle: Vehicle, nu_r) -> np.ndarray:
    """D(nu_r) nu_r = (linear + quadratic * |nu_r|) * nu_r, elementwise."""
    nu_r = np.asarray(nu_r)
    return (vehicle.linear_damping + vehicle.quadratic_damping * np.abs(nu_r)) * nu_r


def restoring_force(vehicle: Vehicle, R) -> np.ndarray:
    """g = -[f_g + f_b; r_g x f_g + r_b x f_b], f_g = R^T [0,0,W], f_b = -R^T [0,0,B] (NED, z down)."""
    down = np.asarray(R)[2]  # R^T e_z: NED down axis in body coordinates
    f_g = vehicle.weight * down
    f_b = -vehicle.buoyancy * down
    return -np.concatenate((f_g + f_b, cross(vehicle.center_of_gravity, f_g) + cross(vehicle.center_of_buoyancy, f_b)))


def current_body(R, current_ned) -> np.ndarray:
    """v_c^b = R^T U_c: the NED current in body axes."""
    return np.asarray(R).T @ np.asarray(current_ned, dtype=float)


def body_wrench_fossen(vehicle: Vehicle, R, nu, nu_dot, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """tau = M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(R)."""
    nu = np.asarray(nu, dtype=float)
    nu_dot = np.asarray(nu_dot, dtype=float)
    v_c = current_body(R, current_ned)
    nu_r = nu - np.concatenate((v_c, ZERO3))
    nu_r_dot = nu_dot + np.concatenate((cross(nu[3:], v_c), ZERO3))
    M_RB, M_A = rigid_body_mass(vehicle), vehicle.added_mass
    return (
        M_RB @ nu_dot
        + coriolis(M_RB, nu) @ nu
        + M_A @ nu_r_dot
        + coriolis(M_A, nu_r) @ nu_r
        + damping_force(vehicle, nu_r)
        + restoring_force(vehicle, R)
    )
