"""Reference trajectories and the computed-torque controller on the DH Newton–Euler model.

A reference gives eta_d(t), eta_d'(t), eta_d''(t) analytically. Every kind starts from rest:
the circle/helix runs on a warped time s(t) whose rate s' rises from 0 to 1 over `ramp_time`
with the quintic smoothstep sigma(x) = 10x^3 - 15x^4 + 6x^5 (x = t / ramp_time), so position,
velocity and acceleration demands are continuous at t = 0.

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

import math
from dataclasses import dataclass, replace

import numpy as np

from ..dynamics import compiled
from ..dynamics.dh import body_wrench, body_wrench_reference  # noqa: F401  (body_wrench: re-export)
from ..model.rotations import euler_rate_matrix, euler_rate_matrix_dot, rot_zyx, skew, wrap_angle
from ..model.scenario import Scenario, Trajectory, Vehicle


def _smoothstep(x: float) -> tuple[float, float, float]:
    """Quintic blend b(x) and its first two derivatives, clamped to [0, 1]."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    return (x**3 * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2, 60 * x * (1 - x) * (1 - 2 * x))


def ramped_time(t: float, ramp: float) -> tuple[float, float, float]:
    """Warped time s(t) with s' = smoothstep(t / ramp): (s, s', s'')."""
    if ramp <= 0.0:
        return t, 1.0, 0.0
    x = t / ramp
    if x >= 1.0:
        return t - 0.5 * ramp, 1.0, 0.0
    rate, drate, _ = _smoothstep(x)
    # integral of 10x^3 - 15x^4 + 6x^5 from 0 to x, times ramp
    s = ramp * x**4 * (2.5 - 3.0 * x + x * x)
    return s, rate, drate / ramp


def _ramped_times(t: np.ndarray, ramp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ramped_time at every entry of t (the same operations per element)."""
    if ramp <= 0.0:
        return t.copy(), np.ones_like(t), np.zeros_like(t)
    x = t / ramp
    inside = (x > 0.0) & (x < 1.0)
    xi = x[inside]
    s = np.where(x >= 1.0, t - 0.5 * ramp, 0.0)
    rate = np.where(x >= 1.0, 1.0, 0.0)
    drate = np.zeros_like(t)
    s[inside] = ramp * xi**4 * (2.5 - 3.0 * xi + xi * xi)
    rate[inside] = xi**3 * (10 - 15 * xi + 6 * xi * xi)
    drate[inside] = 30 * xi * xi * (1 - xi) ** 2 / ramp
    return s, rate, drate


class Reference:
    """eta_d(t) and its first two derivatives for one Trajectory (see module docstring)."""

    def __init__(self, trajectory: Trajectory):
        self.traj = trajectory
        if trajectory.kind == "waypoints":
            wp = np.array(trajectory.waypoints)
            wp[:, 3] = np.concatenate([[wp[0, 3]], wp[0, 3] + np.cumsum(wrap_angle(np.diff(wp[:, 3])))])
            self.waypoints = wp
            segments = len(wp) - 1
            self.segment_time = trajectory.segment_time or trajectory.duration / segments

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        kind = self.traj.kind
        if kind in ("helix", "circle"):
            row = self.table(np.array([float(t)]))[0]
            return row[0:6].copy(), row[6:12].copy(), row[12:18].copy()
        if kind == "waypoints":
            return self._waypoints(t)
        eta = np.zeros(6)
        eta[5] = self.traj.heading_angle
        return eta, np.zeros(6), np.zeros(6)

    def table(self, times: np.ndarray) -> np.ndarray:
        """The reference at every time of `times`: (len, 19) rows [eta_d | eta_d' | eta_d'' | t], the
        same numbers as calling the reference at each t (the same float operations, vectorised)."""
        t = np.asarray(times, dtype=float)
        out = np.zeros((t.size, 19))
        out[:, 18] = t
        eta, d, dd = out[:, 0:6], out[:, 6:12], out[:, 12:18]
        tr = self.traj
        if tr.kind in ("helix", "circle"):
            w = 2 * math.pi / tr.period
            s, sd, sdd = _ramped_times(t, tr.ramp_time)
            th, thd, thdd = w * s, w * sd, w * sdd
            R = tr.radius
            c, sn = np.cos(th), np.sin(th)
            vz = tr.vertical_speed if tr.kind == "helix" else 0.0
            eta[:, 0], eta[:, 1], eta[:, 2] = R * sn, R * (1 - c), vz * s
            d[:, 0], d[:, 1], d[:, 2] = R * c * thd, R * sn * thd, vz * sd
            dd[:, 0] = -R * sn * thd**2 + R * c * thdd
            dd[:, 1] = R * c * thd**2 + R * sn * thdd
            dd[:, 2] = vz * sdd
            if tr.heading == "tangent":
                eta[:, 5], d[:, 5], dd[:, 5] = th, thd, thdd
            else:
                eta[:, 5] = tr.heading_angle
        elif tr.kind == "waypoints":
            for i, ti in enumerate(t.tolist()):        # piecewise: per time (few thousand rows)
                out[i, :18] = np.concatenate(self._waypoints(ti))
        else:
            eta[:, 5] = tr.heading_angle
        return out

    def _waypoints(self, t: float):
        wp, T = self.waypoints, self.segment_time
        k = min(int(t // T), len(wp) - 2)
        b, bd, bdd = _smoothstep((t - k * T) / T)
        delta = wp[k + 1] - wp[k]
        eta = np.zeros(6)
        d = np.zeros(6)
        dd = np.zeros(6)
        pose = wp[k] + b * delta
        eta[[0, 1, 2, 5]] = pose
        d[[0, 1, 2, 5]] = delta * bd / T
        dd[[0, 1, 2, 5]] = delta * bdd / T**2
        return eta, d, dd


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
    return replace(vehicle, mass=vehicle.mass * f[0], inertia=vehicle.inertia * f[1],
                   added_mass=vehicle.added_mass * f[2], linear_damping=vehicle.linear_damping * f[3],
                   quadratic_damping=vehicle.quadratic_damping * f[4], buoyancy=vehicle.buoyancy * f[5])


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
    def from_scenario(cls, scenario: Scenario) -> "ComputedTorque":
        c = scenario.controller
        wn, zeta = np.asarray(c.natural_frequency), np.asarray(c.damping_ratio)
        model = perturbed_vehicle(scenario.vehicle, c.model_error, scenario.simulation.seed)
        return cls(model, scenario.current.ned, wn**2, 2 * zeta * wn, np.asarray(c.integral_gain),
                   scenario.simulation.dt)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def wrench(self, eta: np.ndarray, nu: np.ndarray, eta_d: np.ndarray, eta_d_dot: np.ndarray,
               eta_d_ddot: np.ndarray) -> np.ndarray:
        """tau_des for the current state and reference (advances the integral by dt); compiled kernel."""
        return compiled.computed_torque(self, eta, nu, eta_d, eta_d_dot, eta_d_ddot)

    def wrench_reference(self, eta: np.ndarray, nu: np.ndarray, eta_d: np.ndarray, eta_d_dot: np.ndarray,
                         eta_d_ddot: np.ndarray) -> np.ndarray:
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
