"""The computed-torque controller on the DH Newton–Euler model.

Computed torque (joint space of the virtual chain = eta space):
    e = eta_d - eta (angles wrapped),  e' = eta_d' - J(eta) nu
    eta''_cmd = eta_d'' + K_d e' + K_p e + K_i int(e),   K_p = w_n^2, K_d = 2 zeta w_n
    nu'_cmd = J^-1 (eta''_cmd - J' nu)
    tau_des = DH Newton–Euler body wrench(eta, nu, nu'_cmd, current)
With a perfect model and no saturation the error obeys e'' + K_d e' + K_p e (+ K_i int e) = 0.

ComputedTorque.wrench runs one compiled numba kernel (dynamics.compiled.computed_torque: the same math,
J^-1 = blockdiag(R^T, T^-1) analytically, then the DH recursion); ComputedTorque.wrench_reference is the
numpy implementation it is tested against.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..dynamics import compiled
from ..dynamics.dh import body_wrench_reference
from ..model.rotations import euler_rate_matrix, euler_rate_matrix_dot, rot_zyx, skew, wrap_angle
from ..model.scenario import Scenario, Vehicle


def euler_jacobian(eta: np.ndarray) -> np.ndarray:
    """J(eta) = diag(R(Theta), T(Theta)), eta' = J nu."""
    J = np.zeros((6, 6))
    J[:3, :3] = rot_zyx(*eta[3:])
    J[3:, 3:] = euler_rate_matrix(eta[3], eta[4])
    return J


def euler_jacobian_dot(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """J'(eta, nu) = diag(R S(omega), T'(Theta, Theta'))."""
    J = np.zeros((6, 6))
    R = rot_zyx(*eta[3:])
    T = euler_rate_matrix(eta[3], eta[4])
    rates = T @ nu[3:]
    J[:3, :3] = R @ skew(nu[3:])
    J[3:, 3:] = euler_rate_matrix_dot(eta[3], eta[4], rates[0], rates[1])
    return J


def perturbed_vehicle(vehicle: Vehicle, relative_error: float, seed: int) -> Vehicle:
    """The controller's model: each parameter group scaled by 1 + relative_error * (±1),
    the signs drawn from `seed` (mass, inertia, added mass, both dampings, buoyancy)."""
    if relative_error == 0.0:
        return vehicle
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=6)
    f = 1.0 + relative_error * signs
    return replace(
        vehicle,
        mass=vehicle.mass * f[0],
        inertia=vehicle.inertia * f[1],
        added_mass=vehicle.added_mass * f[2],
        linear_damping=vehicle.linear_damping * f[3],
        quadratic_damping=vehicle.quadratic_damping * f[4],
        buoyancy=vehicle.buoyancy * f[5],
    )


@dataclass
class ComputedTorque:
    """Computed-torque controller (module docstring); `integral` is its only state."""

    vehicle: Vehicle
    current_ned: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    ki: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        # float64 arrays of 6 (3 for the current), writable: what the compiled kernel takes without copies
        for name in ("kp", "kd", "ki"):
            setattr(self, name, np.array(np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (6,))))
        self.current_ned = np.array(self.current_ned, dtype=float).reshape(3)
        self.integral = np.zeros(6)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> ComputedTorque:
        c = scenario.controller
        wn, zeta = np.asarray(c.natural_frequency), np.asarray(c.damping_ratio)
        model = perturbed_vehicle(scenario.vehicle, c.model_error, scenario.simulation.seed)
        return cls(
            model, scenario.current.ned, wn**2, 2 * zeta * wn, np.asarray(c.integral_gain), scenario.simulation.dt
        )

    def reset(self) -> None:
        self.integral[:] = 0.0

    def wrench(
        self, eta: np.ndarray, nu: np.ndarray, eta_d: np.ndarray, eta_d_dot: np.ndarray, eta_d_ddot: np.ndarray
    ) -> np.ndarray:
        """tau_des for the current state and reference (advances the integral by dt); compiled kernel."""
        return compiled.computed_torque(self, eta, nu, eta_d, eta_d_dot, eta_d_ddot)

    def wrench_reference(
        self, eta: np.ndarray, nu: np.ndarray, eta_d: np.ndarray, eta_d_dot: np.ndarray, eta_d_ddot: np.ndarray
    ) -> np.ndarray:
        """`wrench` in numpy (np.linalg.solve with J, numpy DH recursion): the tested reference."""
        eta, nu = np.asarray(eta, dtype=float), np.asarray(nu, dtype=float)
        J = euler_jacobian(eta)
        e = eta_d - eta
        e[3:] = wrap_angle(e[3:])
        e_dot = eta_d_dot - J @ nu
        self.integral += e * self.dt
        eta_ddot = eta_d_ddot + self.kd * e_dot + self.kp * e + self.ki * self.integral
        nu_dot = np.linalg.solve(J, eta_ddot - euler_jacobian_dot(eta, nu) @ nu)
        return body_wrench_reference(self.vehicle, eta, nu, nu_dot, self.current_ned)
