"""Cost of one closed-loop control step: `allocbench.simulate` vs a plain-numpy loop of the same physics.

(a) `numpy_loop`: a self-contained plain-numpy closed loop written here (no numba, no allocbench
    physics): quaternion state, Fossen body-frame model with (M_RB + M_A)^-1 precomputed, RK4 with the
    scenario's substeps, helix reference with the same start ramp, PD + model feed-forward (computed
    torque on the Fossen model, J solved with np.linalg.solve), pinv + clip allocation, first-order
    thruster lag, per-step recording into preallocated arrays. Written the way a careful numpy
    programmer would (small vectors built from floats, no np.cross on 3-vectors, nothing recomputed).
(b) `ab.simulate(scenario, "pinv", optimality=False)` (the optimality pass against the exact QP
    reference is post-processing, not the loop), after `allocbench.dynamics.warm_up()`.
(c) both timed as total wall time / steps, interleaved, median of --repeats runs; ratio a / b.

    python benchmarks/bench_simulation.py                  # the steady-current helix, 5 repeats
    python benchmarks/bench_simulation.py --components     # + per-call cost of each dynamics function
    python benchmarks/bench_simulation.py --profile        # + cProfile of one ab.simulate run

If "pinv" is not registered, (b) uses the plug-in `PinvClip` defined below ("<this module>:PinvClip").
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import math
import pstats
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import allocbench as ab
from allocbench.allocators.base import Allocation

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = ROOT / "scenarios" / "bluerov2_heavy_circle_current.toml"


class PinvClip:
    """Fallback plug-in allocator: f = clip(pinv(K) tau) (H = I)."""

    name = "pinv-clip-bench"

    def __init__(self, problem, tolerance="default"):
        self.T = np.linalg.pinv(problem.K)
        self.lo, self.hi = np.array(problem.f_min), np.array(problem.f_max)

    def solve(self, tau):
        return Allocation(np.clip(self.T @ tau, self.lo, self.hi), None, "solved")

    def reset(self):
        pass


# ------------------------------------------------------------------------------------- (a) plain numpy


def _cross(a, b):
    a1, a2, a3 = a.tolist()
    b1, b2, b3 = b.tolist()
    return np.array([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1])


class NumpyLoop:
    """The closed loop in plain numpy (see module docstring); `run()` returns the eta history."""

    def __init__(self, sc):
        v = sc.vehicle
        if sc.trajectory.kind not in ("helix", "circle"):
            raise ValueError("the numpy loop implements the helix / circle reference only")
        if sc.faults:
            raise ValueError("the numpy loop has no faults")
        m, rg, Ig = v.mass, np.array(v.center_of_gravity), np.array(v.inertia)
        S = np.array([[0, -rg[2], rg[1]], [rg[2], 0, -rg[0]], [-rg[1], rg[0], 0]])
        M_RB = np.block([[m * np.eye(3), -m * S], [m * S, Ig - m * S @ S]])
        self.M_RB, self.M_A = M_RB, np.array(v.added_mass)
        self.M = M_RB + self.M_A
        self.M_inv = np.linalg.inv(self.M)
        self.M_RB_sym, self.M_A_sym = 0.5 * (M_RB + M_RB.T), 0.5 * (self.M_A + self.M_A.T)
        self.lin, self.quad = np.array(v.linear_damping), np.array(v.quadratic_damping)
        self.W, self.B = v.weight, v.buoyancy
        self.rg, self.rb = rg, np.array(v.center_of_buoyancy)
        K = ab.allocation_problem(sc).K
        self.K, self.K_pinv = K, np.linalg.pinv(K)
        self.f_min = np.array([u.min_thrust for u in sc.thrusters.units])
        self.f_max = np.array([u.max_thrust for u in sc.thrusters.units])
        tc = np.array([u.time_constant for u in sc.thrusters.units])
        self.dt, self.substeps = sc.simulation.dt, sc.simulation.substeps
        self.blend = np.where(tc > 0, -np.expm1(-self.dt / np.where(tc > 0, tc, 1.0)), 1.0)
        c = sc.controller
        wn, zeta = np.asarray(c.natural_frequency, float), np.asarray(c.damping_ratio, float)
        self.kp, self.kd = wn**2, 2 * zeta * wn
        self.ki, self.integral = np.asarray(c.integral_gain, float), np.zeros(6)
        self.U_c = np.array(sc.current.ned)
        self.traj = sc.trajectory
        self.steps = sc.simulation.steps(sc.trajectory.duration)

    # -- reference: helix with the quintic start ramp (control.Reference)
    def reference(self, t):
        tr = self.traj
        w = 2 * math.pi / tr.period
        ramp = tr.ramp_time
        if ramp <= 0.0:
            s, sd, sdd = t, 1.0, 0.0
        elif t >= ramp:
            s, sd, sdd = t - 0.5 * ramp, 1.0, 0.0
        else:
            x = t / ramp
            s = ramp * x**4 * (2.5 - 3.0 * x + x * x)
            sd = x**3 * (10 - 15 * x + 6 * x * x)
            sdd = 30 * x * x * (1 - x) ** 2 / ramp
        th, thd, thdd = w * s, w * sd, w * sdd
        R, c, sn = tr.radius, math.cos(th), math.sin(th)
        vz = tr.vertical_speed if tr.kind == "helix" else 0.0
        eta = np.array([R * sn, R * (1 - c), vz * s, 0.0, 0.0, 0.0])
        d = np.array([R * c * thd, R * sn * thd, vz * sd, 0.0, 0.0, 0.0])
        dd = np.array([-R * sn * thd**2 + R * c * thdd, R * c * thd**2 + R * sn * thdd, vz * sdd, 0.0, 0.0, 0.0])
        if tr.heading == "tangent":
            eta[5], d[5], dd[5] = th, thd, thdd
        else:
            eta[5] = tr.heading_angle
        return eta, d, dd

    # -- Fossen model
    @staticmethod
    def coriolis_times(Msym, nu):
        a = Msym @ nu
        v, w, a1, a2 = nu[:3], nu[3:], a[:3], a[3:]
        return np.concatenate((_cross(w, a1), _cross(v, a1) + _cross(w, a2)))

    def bias(self, R, nu, nu_r, nu_r_dot):
        """C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(R)."""
        down = R[2]
        f_g, f_b = self.W * down, -self.B * down
        g = -np.concatenate((f_g + f_b, _cross(self.rg, f_g) + _cross(self.rb, f_b)))
        return (
            self.coriolis_times(self.M_RB_sym, nu)
            + self.M_A @ nu_r_dot
            + self.coriolis_times(self.M_A_sym, nu_r)
            + (self.lin + self.quad * np.abs(nu_r)) * nu_r
            + g
        )

    def relative(self, R, nu):
        v_c = R.T @ self.U_c
        nu_r = nu.copy()
        nu_r[:3] -= v_c
        nu_r_dot = np.zeros(6)
        nu_r_dot[:3] = _cross(nu[3:], v_c)
        return nu_r, nu_r_dot

    @staticmethod
    def rot_quat(q):
        e0, e1, e2, e3 = (q / math.sqrt(q @ q)).tolist()
        return np.array(
            [
                [1 - 2 * (e2 * e2 + e3 * e3), 2 * (e1 * e2 - e3 * e0), 2 * (e1 * e3 + e2 * e0)],
                [2 * (e1 * e2 + e3 * e0), 1 - 2 * (e1 * e1 + e3 * e3), 2 * (e2 * e3 - e1 * e0)],
                [2 * (e1 * e3 - e2 * e0), 2 * (e2 * e3 + e1 * e0), 1 - 2 * (e1 * e1 + e2 * e2)],
            ]
        )

    def derivative(self, x, tau):
        q, nu = x[3:7], x[7:]
        R = self.rot_quat(q)
        nu_r, nu_r_dot = self.relative(R, nu)
        nu_dot = self.M_inv @ (tau - self.bias(R, nu, nu_r, nu_r_dot))
        e0, e1, e2, e3 = q.tolist()
        p, qq, r = nu[3:].tolist()
        q_dot = 0.5 * np.array(
            [
                -e1 * p - e2 * qq - e3 * r,
                e0 * p + e2 * r - e3 * qq,
                e0 * qq + e3 * p - e1 * r,
                e0 * r + e1 * qq - e2 * p,
            ]
        )
        return np.concatenate((R @ nu[:3], q_dot, nu_dot))

    def rk4(self, x, tau):
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            k1 = self.derivative(x, tau)
            k2 = self.derivative(x + 0.5 * h * k1, tau)
            k3 = self.derivative(x + 0.5 * h * k2, tau)
            k4 = self.derivative(x + h * k3, tau)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            x[3:7] /= math.sqrt(x[3:7] @ x[3:7])
        return x

    @staticmethod
    def euler(x):
        R = NumpyLoop.rot_quat(x[3:7])
        return np.array(
            [
                x[0],
                x[1],
                x[2],
                math.atan2(R[2, 1], R[2, 2]),
                -math.asin(min(1.0, max(-1.0, R[2, 0]))),
                math.atan2(R[1, 0], R[0, 0]),
            ]
        )

    # -- controller: PD + feed-forward through the Fossen inverse dynamics
    def control(self, eta, nu, eta_d, d, dd):
        phi, theta, psi = eta[3:].tolist()
        cphi, sphi, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        cpsi, spsi, tth = math.cos(psi), math.sin(psi), math.tan(theta)
        R = np.array(
            [
                [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
                [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
                [-sth, cth * sphi, cth * cphi],
            ]
        )
        T = np.array([[1.0, sphi * tth, cphi * tth], [0.0, cphi, -sphi], [0.0, sphi / cth, cphi / cth]])
        J = np.zeros((6, 6))
        J[:3, :3], J[3:, 3:] = R, T
        e = eta_d - eta
        e[3:] = (e[3:] + math.pi) % (2 * math.pi) - math.pi
        e_dot = d - J @ nu
        self.integral += e * self.dt
        acc = dd + self.kd * e_dot + self.kp * e + self.ki * self.integral
        w = nu[3:]
        rates = T @ w
        pd, td = rates[0], rates[1]
        sec2 = 1.0 / (cth * cth)
        T_dot = np.array(
            [
                [0.0, cphi * tth * pd + sphi * sec2 * td, -sphi * tth * pd + cphi * sec2 * td],
                [0.0, -sphi * pd, -cphi * pd],
                [0.0, cphi / cth * pd + sphi * tth / cth * td, -sphi / cth * pd + cphi * tth / cth * td],
            ]
        )
        jdot_nu = np.concatenate((R @ _cross(w, nu[:3]), T_dot @ w))
        nu_dot = np.linalg.solve(J, acc - jdot_nu)
        nu_r, nu_r_dot = self.relative(R, nu)
        nu_r_dot = nu_r_dot + nu_dot
        # M_RB nu_dot + M_A nu_r_dot + bias(nu_r_dot = 0 part): Fossen's relative-velocity model
        return self.M_RB @ nu_dot + self.bias(R, nu, nu_r, nu_r_dot)

    def run(self):
        steps = self.steps
        eta_log, nu_log = np.zeros((steps, 6)), np.zeros((steps, 6))
        tau_log, act_log = np.zeros((steps, 6)), np.zeros((steps, 6))
        f_log, fa_log = np.zeros((steps, len(self.f_min))), np.zeros((steps, len(self.f_min)))
        eta0, _, _ = self.reference(0.0)
        hc = 0.5 * eta0[3:]
        cx, sx, cy, sy, cz, sz = (
            math.cos(hc[0]),
            math.sin(hc[0]),
            math.cos(hc[1]),
            math.sin(hc[1]),
            math.cos(hc[2]),
            math.sin(hc[2]),
        )
        quat = [
            cx * cy * cz + sx * sy * sz,
            sx * cy * cz - cx * sy * sz,
            cx * sy * cz + sx * cy * sz,
            cx * cy * sz - sx * sy * cz,
        ]
        x = np.concatenate((eta0[:3], quat, np.zeros(6)))
        f_act = np.zeros(len(self.f_min))
        self.integral[:] = 0.0
        gc_was = gc.isenabled()
        gc.disable()
        try:
            for k in range(steps):
                t = k * self.dt
                eta, nu = self.euler(x), x[7:]
                eta_d, d, dd = self.reference(t)
                eta_d[5] = eta[5] + ((eta_d[5] - eta[5] + math.pi) % (2 * math.pi) - math.pi)
                tau = self.control(eta, nu, eta_d, d, dd)
                f = np.clip(self.K_pinv @ tau, self.f_min, self.f_max)
                f_act = f_act + self.blend * (f - f_act)
                tau_act = self.K @ f_act
                eta_log[k], nu_log[k], tau_log[k], act_log[k], f_log[k], fa_log[k] = (eta, nu, tau, tau_act, f, f_act)
                x = self.rk4(x, tau_act)
                if not np.isfinite(x).all():
                    raise FloatingPointError(f"numpy loop diverged at t = {t}")
        finally:
            if gc_was:
                gc.enable()
        return eta_log


# ------------------------------------------------------------------------------------- timing


def allocator_name() -> str:
    return "pinv" if "pinv" in ab.available_allocators() else f"{__name__}:PinvClip"


def time_numpy(sc) -> tuple[float, np.ndarray]:
    loop = NumpyLoop(sc)
    t0 = time.perf_counter()
    eta = loop.run()
    return (time.perf_counter() - t0) / loop.steps, eta


def time_simulate(sc, alloc: str) -> tuple[float, object]:
    steps = sc.simulation.steps(sc.trajectory.duration)
    t0 = time.perf_counter()
    run = ab.simulate(sc, alloc, optimality=False)
    return (time.perf_counter() - t0) / steps, run


def _per_call(f, number: int = 2000, repeat: int = 7) -> float:
    import timeit

    return min(timeit.repeat(f, number=number, repeat=repeat)) / number * 1e6


def components(sc) -> None:
    """Per-call cost (us) of the dynamics functions the loop calls each step: reference vs compiled."""
    from allocbench.control import ComputedTorque
    from allocbench.dynamics import dh, plant

    veh, U_c = sc.vehicle, sc.current.ned
    rng = np.random.default_rng(0)
    eta, nu = np.array([1.0, 2.0, 3.0, 0.1, -0.2, 0.3]), rng.normal(scale=0.3, size=6)
    eta_d, d, dd = rng.normal(size=(3, 6))
    x, tau = plant.state_from_eta(eta, nu), rng.normal(scale=10, size=6)
    ctrl = ComputedTorque.from_scenario(sc)
    dt, sub = sc.simulation.dt, sc.simulation.substeps
    rows = [
        (
            "ComputedTorque.wrench",
            lambda: ctrl.wrench_reference(eta, nu, eta_d, d, dd),
            lambda: ctrl.wrench(eta, nu, eta_d, d, dd),
        ),
        (
            "  of which dh.body_wrench",
            lambda: dh.body_wrench_reference(veh, eta, nu, dd, U_c),
            lambda: dh.body_wrench(veh, eta, nu, dd, U_c),
        ),
        (
            "plant.rk4_step",
            lambda: plant.rk4_step_reference(veh, x, tau, U_c, dt, sub),
            lambda: plant.rk4_step(veh, x, tau, U_c, dt, sub),
        ),
        ("plant.eta_from_state", lambda: plant.eta_from_state_reference(x), lambda: plant.eta_from_state(x)),
    ]
    print("\nper call, best of 7 (us)           numpy ref   compiled   speed-up")
    total_ref = total_fast = 0.0
    for name, ref, fast in rows:
        r, f = _per_call(ref, 300), _per_call(fast, 5000)
        if not name.startswith(" "):
            n = 2 if "eta_from_state" in name else 1  # simulate calls eta_from_state twice per step
            total_ref, total_fast = total_ref + n * r, total_fast + n * f
        print(f"  {name:30s} {r:10.1f} {f:10.2f} {r / f:9.0f}x")
    print(
        f"  {'dynamics per control step':30s} {total_ref:10.1f} {total_fast:10.2f} {total_ref / total_fast:9.0f}x"
        "   (wrench + rk4_step + 2 eta_from_state)"
    )


def profile(sc, alloc: str, top: int = 25) -> None:
    pr = cProfile.Profile()
    pr.enable()
    ab.simulate(sc, alloc, optimality=False)
    pr.disable()
    print()
    pstats.Stats(pr, stream=sys.stdout).sort_stats("tottime").print_stats(top)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    ap.add_argument("--repeats", type=int, default=5, help="interleaved repetitions (median; >= 3)")
    ap.add_argument("--duration", type=float, default=None, help="override the trajectory duration [s]")
    ap.add_argument("--components", action="store_true", help="per-call cost of the dynamics functions")
    ap.add_argument("--profile", action="store_true", help="cProfile one ab.simulate run")
    args = ap.parse_args(argv)

    sc = ab.load_scenario(args.scenario)
    if args.duration is not None:
        from dataclasses import replace

        sc = replace(sc, trajectory=replace(sc.trajectory, duration=args.duration))
    alloc = allocator_name()
    steps = sc.simulation.steps(sc.trajectory.duration)

    from allocbench.dynamics import warm_up

    print(
        f"scenario {args.scenario.name}: {steps} control steps, dt = {sc.simulation.dt} s, "
        f"substeps = {sc.simulation.substeps}, allocator {alloc!r}"
    )
    print(f"warm_up(): {warm_up():.2f} s (numba compile on the first run ever, cache load after)")
    # untimed warm-up of both loops (imports, allocator build, caches)
    _, eta_np = time_numpy(sc)
    _, run = time_simulate(sc, alloc)
    eta_ab = run.timeseries[[f"eta.{c}" for c in ("x", "y", "z", "phi", "theta", "psi")]].to_numpy()
    n = min(len(eta_np), len(eta_ab))
    print(
        f"same physics check: max |eta_numpy - eta_simulate| = {np.abs(eta_np[:n] - eta_ab[:n]).max():.2e} "
        f"over {n} steps (run status: {run.status})"
    )

    t_np, t_ab = [], []
    for _ in range(max(3, args.repeats)):
        t_np.append(time_numpy(sc)[0])
        t_ab.append(time_simulate(sc, alloc)[0])
    m_np, m_ab = statistics.median(t_np), statistics.median(t_ab)
    print(f"\nper control step (total wall / steps), median of {len(t_np)} interleaved runs:")
    print(f"  (a) plain-numpy loop        {m_np * 1e6:8.1f} us   runs: {', '.join(f'{t * 1e6:.0f}' for t in t_np)}")
    print(f"  (b) ab.simulate({alloc!r}) {m_ab * 1e6:8.1f} us   runs: {', '.join(f'{t * 1e6:.0f}' for t in t_ab)}")
    print(f"  (c) ratio (a) / (b)         {m_np / m_ab:8.2f}x")
    if args.components:
        components(sc)
    if args.profile:
        profile(sc, alloc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
