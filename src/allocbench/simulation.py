"""The closed loop: reference -> controller -> allocator (timed) -> thrusters -> plant -> recorder.

One control period k (t_k = k dt):
    eta_d, eta_d', eta_d'' = reference(t_k)
    tau_des = computed torque on the DH model at the measured state
    f_cmd   = allocator.solve(tau_alloc)      # the only timed call (perf_counter_ns)
    f_act   = thrusters(f_cmd)                # saturation, faults, first-order lag
    tau_act = K f_act;  state <- RK4(plant, tau_act, current) over dt in `substeps` steps
A result that raises, is not finite or leaves the box is recorded as `failed` and the previous
command is held. A state that is not finite or strays too far ends the run as `diverged`.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import pandas as pd

from .allocators.base import Allocation, AllocationProblem
from .allocators.registry import make_allocator
from .control import ComputedTorque, Reference, euler_jacobian
from .dynamics import warm_up
from .dynamics.plant import eta_from_state, rk4_step, state_from_eta
from .scenario import Scenario
from .timing import calibration_ns
from .thrusters import (DegradedProblem, ThrusterBank, active_faults, allocation_problem,
                        configuration_matrix, fault_switch_times)

ETA = ("x", "y", "z", "phi", "theta", "psi")
NU = ("u", "v", "w", "p", "q", "r")
WRENCH = ("X", "Y", "Z", "K", "M", "N")
DIVERGENCE_POSITION_ERROR_M = 25.0
DIVERGENCE_PITCH_RAD = math.radians(85.0)
BOUND_SLACK = 1e-6          # relative to the thrust range: what counts as "within bounds"


@dataclass
class Run:
    """One closed-loop flight of one allocator."""

    scenario: Scenario
    allocator: str
    timeseries: pd.DataFrame
    metrics: dict[str, float]
    status: str = "completed"          # completed | diverged
    message: str = ""
    setup_time_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


def timeseries_columns(thruster_names: tuple[str, ...]) -> list[str]:
    """Column names of the recorded timeseries (DESIGN §8), in order."""
    cols = ["t", "solve_time_ns", "iterations", "status"]
    for prefix, parts in (("eta_ref", ETA), ("eta", ETA), ("nu", NU), ("tau_des", WRENCH),
                          ("tau_act", WRENCH), ("f_cmd", thruster_names), ("f_act", thruster_names)):
        cols += [f"{prefix}.{p}" for p in parts]
    return cols + ["cost_gap_rel", "thrust_error_N"]


class _ResultCheck:
    """Is an allocator's answer usable? Finite, shape (n,), within the bounds up to BOUND_SLACK.

    `__call__(result) -> (thrust clipped into the box, '')` or `(None, why)`; the bounds and
    slack are cached per problem because this runs after every timed call.
    """

    def __init__(self, problem: AllocationProblem):
        self.n = problem.n
        self.f_min = np.array(problem.f_min)
        self.f_max = np.array(problem.f_max)
        self.slack = BOUND_SLACK * (self.f_max - self.f_min)
        self.fast_limit = float(self.slack.min()) ** 2

    def __call__(self, result: Any) -> tuple[np.ndarray | None, str]:
        if not isinstance(result, Allocation):
            return None, f"returned {type(result).__name__}, not an Allocation"
        f = np.asarray(result.thrust, dtype=float)
        if f.shape != (self.n,):
            return None, f"thrust has shape {f.shape}, expected ({self.n},)"
        clipped = np.minimum(np.maximum(f, self.f_min), self.f_max)
        d = clipped - f
        if d @ d <= self.fast_limit:          # in the box up to the slack (NaN fails this test)
            return clipped, ""
        if not np.all(np.isfinite(f)):
            return None, "thrust is not finite"
        if np.any(np.abs(d) > self.slack):
            return None, "thrust outside the bounds"
        return clipped, ""


def check_allocation(result: Any, problem: AllocationProblem) -> tuple[np.ndarray | None, str]:
    """(thrust, '') if the allocator's answer is usable, else (None, why)."""
    return _ResultCheck(problem)(result)


class _Recorder:
    """Preallocated per-step storage; becomes the timeseries DataFrame."""

    def __init__(self, steps: int, n: int):
        self.t = np.zeros(steps)
        self.solve_ns = np.zeros(steps, dtype=np.int64)
        self.iterations = np.full(steps, np.nan)
        self.status: list[str] = []
        self.eta_ref = np.zeros((steps, 6))
        self.eta = np.zeros((steps, 6))
        self.nu = np.zeros((steps, 6))
        self.tau_des = np.zeros((steps, 6))
        self.tau_alloc = np.zeros((steps, 6))
        self.tau_act = np.zeros((steps, 6))
        self.f_cmd = np.zeros((steps, n))
        self.f_act = np.zeros((steps, n))
        self.segment = np.zeros(steps, dtype=np.int64)
        self.count = 0

    def frame(self, names: tuple[str, ...], cost_gap: np.ndarray, thrust_error: np.ndarray) -> pd.DataFrame:
        k = self.count
        blocks = [self.t[:k, None], self.eta_ref[:k], self.eta[:k], self.nu[:k], self.tau_des[:k],
                  self.tau_act[:k], self.f_cmd[:k], self.f_act[:k]]
        cols = timeseries_columns(names)
        numeric = np.hstack(blocks)
        df = pd.DataFrame(numeric, columns=[cols[0]] + cols[4:-2])
        df.insert(1, "solve_time_ns", self.solve_ns[:k])
        df.insert(2, "iterations", pd.array(np.where(np.isnan(self.iterations[:k]), None,
                                                     self.iterations[:k]), dtype="Int64"))
        df.insert(3, "status", pd.Categorical(self.status[:k]))
        df["cost_gap_rel"] = cost_gap
        df["thrust_error_N"] = thrust_error
        return df


def _build(name: str, problem: AllocationProblem, tolerance: str, options: dict) -> tuple[Any, float]:
    """Construct (untimed by the step clock) and return (allocator, setup seconds).

    A numeric `tolerance` in the allocator's options table (the paper's ADMM step tolerance)
    takes the place of the preset."""
    options = dict(options)
    if "tolerance" in options:
        tolerance = options.pop("tolerance")
    start = time.perf_counter()
    alloc = make_allocator(name, problem, tolerance=tolerance, **options)
    return alloc, time.perf_counter() - start


def allocator_options(scenario: Scenario, name: str, overrides: dict | None = None) -> dict:
    """The scenario's [allocation.options.<name>] table, updated with `overrides`."""
    options = dict(scenario.allocation.options.get(name, {}))
    options.update(overrides or {})
    return options


def simulate(scenario: Scenario, allocator: str, *, tolerance: str | None = None,
             progress: Callable[[int, int], None] | None = None, reference: bool = True,
             initial_eta: np.ndarray | None = None, **options: Any) -> Run:
    """Fly `scenario` in closed loop with allocator `allocator` (DESIGN §1) and return the Run.

    `options` override the scenario's [allocation.options.<allocator>]; `progress(k, steps)` is
    called every few steps; `reference=False` skips the exact-reference optimality pass;
    `initial_eta` starts the vehicle (at rest) away from the reference's initial pose.
    """
    from .metrics import compute_metrics

    tolerance = tolerance or scenario.allocation.tolerance
    options = allocator_options(scenario, allocator, options)
    nominal = allocation_problem(scenario)
    K = configuration_matrix(scenario)
    steps = scenario.simulation.steps(scenario.trajectory.duration)
    dt, substeps = scenario.simulation.dt, scenario.simulation.substeps
    reference_traj = Reference(scenario.trajectory)
    controller = ComputedTorque.from_scenario(scenario)
    bank = ThrusterBank.from_scenario(scenario)
    current = scenario.current.ned
    vehicle = scenario.vehicle

    switches = fault_switch_times(scenario.faults)
    segments = [DegradedProblem.build(nominal, active_faults(scenario.faults, 0.0))]
    check = _ResultCheck(segments[0].problem)
    alloc, setup_time = _build(allocator, segments[0].problem, tolerance, options)
    warm_up()                       # compile the dynamics kernels before anything is timed
    next_switch = [s for s in switches if s > 0.0]

    eta0 = reference_traj(0.0)[0] if initial_eta is None else np.asarray(initial_eta, dtype=float)
    x = state_from_eta(eta0, np.zeros(6))
    rec = _Recorder(steps, nominal.n)
    f_prev = np.zeros(segments[0].problem.n)
    status, message = "completed", ""
    report_every = max(1, steps // 100)

    calibration = calibration_ns()          # same process, just before the timed loop (DESIGN §6)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(steps):
            t = k * dt
            if next_switch and t + 1e-12 >= next_switch[0]:
                next_switch.pop(0)
                segments.append(DegradedProblem.build(nominal, active_faults(scenario.faults, t)))
                check = _ResultCheck(segments[-1].problem)
                alloc, extra = _build(allocator, segments[-1].problem, tolerance, options)
                setup_time += extra
                f_prev = np.clip(np.zeros(segments[-1].problem.n), segments[-1].problem.f_min,
                                 segments[-1].problem.f_max)
            seg = segments[-1]
            eta = eta_from_state(x)
            nu = x[7:13]
            eta_d, eta_d_dot, eta_d_ddot = reference_traj(t)
            eta_d[5] = eta[5] + ((eta_d[5] - eta[5] + math.pi) % (2 * math.pi) - math.pi)
            tau_des = controller.wrench(eta, nu, eta_d, eta_d_dot, eta_d_ddot)
            tau_alloc = tau_des - seg.offset_wrench

            t0 = time.perf_counter_ns()
            try:
                result = alloc.solve(tau_alloc)
                error = None
            except Exception as exc:          # a raising allocator fails this step only
                result, error = None, f"{type(exc).__name__}: {exc}"
            elapsed = time.perf_counter_ns() - t0

            f_free = None
            if error is None:
                f_free, error = check(result)
            if f_free is None:
                step_status, iterations, f_free = "failed", None, f_prev
            else:
                step_status, iterations = result.status, result.iterations
            f_prev = f_free
            f_cmd = seg.expand(f_free)
            f_act = bank.step(f_cmd, t)
            tau_act = K @ f_act

            i = rec.count
            rec.t[i], rec.solve_ns[i] = t, elapsed
            rec.iterations[i] = np.nan if iterations is None else iterations
            rec.status.append(step_status)
            rec.eta_ref[i], rec.eta[i], rec.nu[i] = eta_d, eta, nu
            rec.tau_des[i], rec.tau_alloc[i], rec.tau_act[i] = tau_des, tau_alloc, tau_act
            rec.f_cmd[i], rec.f_act[i], rec.segment[i] = f_cmd, f_act, len(segments) - 1
            rec.count += 1

            x = rk4_step(vehicle, x, tau_act, current, dt, substeps)
            if progress is not None and k % report_every == 0:
                progress(k, steps)
            why = _divergence(x, eta_d)
            if why:
                status, message = "diverged", f"t = {t + dt:.2f} s: {why}"
                break
    finally:
        if gc_was_enabled:
            gc.enable()
    if progress is not None:
        progress(steps, steps)

    cost_gap, thrust_error = _optimality(rec, segments) if reference else (
        np.full(rec.count, np.nan), np.full(rec.count, np.nan))
    ts = rec.frame(scenario.thrusters.names, cost_gap, thrust_error)
    metrics = compute_metrics(ts, scenario)
    return Run(scenario=scenario, allocator=allocator, timeseries=ts, metrics=metrics, status=status,
               message=message, setup_time_s=setup_time,
               info={"tolerance": tolerance, "options": options, "calibration_ns": calibration})


def _divergence(x: np.ndarray, eta_d: np.ndarray) -> str:
    xs = x.tolist()
    if not math.isfinite(sum(xs)):
        return "state is not finite"
    err = math.dist(xs[:3], eta_d[:3].tolist())
    if err > DIVERGENCE_POSITION_ERROR_M:
        return f"position error {err:.1f} m exceeds {DIVERGENCE_POSITION_ERROR_M:g} m"
    # pitch from the quaternion (scalar first): sin(theta) = 2 (q0 q2 - q1 q3)
    s = 2.0 * (xs[3] * xs[5] - xs[4] * xs[6])
    if abs(s) > math.sin(DIVERGENCE_PITCH_RAD):
        return f"pitch {math.degrees(math.asin(min(1.0, max(-1.0, s)))):.0f} deg is near the Euler singularity"
    return ""


def _optimality(rec: _Recorder, segments: list[DegradedProblem]) -> tuple[np.ndarray, np.ndarray]:
    """Per-step relative cost gap and max |f - f*| against the exact reference of (6)."""
    from .allocators.reference import optimality

    k = rec.count
    gap = np.zeros(k)
    err = np.zeros(k)
    for s, seg in enumerate(segments):
        idx = np.flatnonzero(rec.segment[:k] == s)
        if idx.size == 0:
            continue
        out = optimality(seg.problem, rec.tau_alloc[idx], rec.f_cmd[idx][:, seg.free])
        gap[idx], err[idx] = out["cost_gap_rel"], out["thrust_error"]
    return gap, err


__all__ = ["Run", "simulate", "timeseries_columns", "check_allocation", "euler_jacobian"]
