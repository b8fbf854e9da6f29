"""Simulation plant: Fossen's body-frame model with a quaternion attitude, fixed-step RK4.

State x (13,) = [p_ned (3), q (4, unit, scalar first), nu (6)];
p_ned_dot = R(q) nu_1,  q_dot = 1/2 T(q) omega,  (M_RB + M_A) nu_dot = tau - b(R, nu, U_c),
where b is everything in hydro.body_wrench_fossen except the mass-matrix term.

`rk4_step` and `eta_from_state` (called every control step by the closed loop) run compiled numba kernels
(dynamics.compiled / dynamics.kernels); `rk4_step_reference` and `eta_from_state_reference` are the
readable numpy implementations they are tested against. `forward_dynamics` and `state_derivative` are
the numpy references (compiled twins: compiled.forward_dynamics, compiled.state_derivative).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..model.rotations import euler_from_quat, quat_from_euler, quat_rate, rot_from_quat
from ..model.scenario import Vehicle
from . import compiled
from .hydro import body_wrench_fossen, rigid_body_mass

ZERO6 = np.zeros(6)
ZERO6.setflags(write=False)


@lru_cache(maxsize=64)
def mass_matrix_inverse(vehicle: Vehicle) -> np.ndarray:
    """(M_RB + M_A)^{-1} (read-only, cached per vehicle)."""
    M_inv = np.linalg.inv(rigid_body_mass(vehicle) + vehicle.added_mass)
    M_inv.setflags(write=False)
    return M_inv


def state_from_eta(eta, nu) -> np.ndarray:
    """x = [x, y, z, quaternion(phi, theta, psi), nu]."""
    eta = np.asarray(eta, dtype=float)
    return np.concatenate((eta[:3], quat_from_euler(*eta[3:]), np.asarray(nu, dtype=float)))


def eta_from_state(x) -> np.ndarray:
    """eta = [x, y, z, phi, theta, psi] with zyx Euler angles from the quaternion (compiled kernel)."""
    return compiled.eta_from_state(x)


def eta_from_state_reference(x) -> np.ndarray:
    """eta = [x, y, z, phi, theta, psi] with zyx Euler angles from the quaternion (numpy reference)."""
    x = np.asarray(x)
    return np.concatenate((x[:3], euler_from_quat(x[3:7])))


def forward_dynamics(vehicle: Vehicle, R, nu, tau, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """nu_dot = (M_RB + M_A)^{-1} (tau - body_wrench_fossen(R, nu, nu_dot=0, U_c))."""
    bias = body_wrench_fossen(vehicle, R, nu, ZERO6, current_ned)
    return mass_matrix_inverse(vehicle) @ (np.asarray(tau, dtype=float) - bias)


def state_derivative(vehicle: Vehicle, x, tau, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """x_dot = [R(q) nu_1, 1/2 T(q) omega, nu_dot] (R from the normalised quaternion)."""
    x = np.asarray(x, dtype=float)
    q, nu = x[3:7], x[7:]
    R = rot_from_quat(q)
    nu_dot = forward_dynamics(vehicle, R, nu, tau, current_ned)
    return np.concatenate((R @ nu[:3], quat_rate(q, nu[3:]), nu_dot))


def rk4_step(vehicle: Vehicle, x, tau, current_ned, dt: float, substeps: int = 1) -> np.ndarray:
    """Classic RK4 over dt in `substeps` equal steps, tau and current held constant;
    the quaternion is renormalised after each substep (compiled kernel; returns a new array)."""
    return compiled.rk4_step(vehicle, x, tau, current_ned, dt, substeps)


def rk4_step_reference(vehicle: Vehicle, x, tau, current_ned, dt: float, substeps: int = 1) -> np.ndarray:
    """rk4_step in numpy (the reference the compiled kernel is tested against)."""
    x = np.array(x, dtype=float)
    h = dt / substeps
    for _ in range(substeps):
        k1 = state_derivative(vehicle, x, tau, current_ned)
        k2 = state_derivative(vehicle, x + 0.5 * h * k1, tau, current_ned)
        k3 = state_derivative(vehicle, x + 0.5 * h * k2, tau, current_ned)
        k4 = state_derivative(vehicle, x + h * k3, tau, current_ned)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        x[3:7] /= np.linalg.norm(x[3:7])
    return x
