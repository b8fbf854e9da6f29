"""The closed loop: reference -> controller -> allocator (timed) -> thrusters -> plant -> recorder.

One control period k (t_k = k dt):
    eta_d, eta_d', eta_d'' = reference(t_k)
    tau_des = computed torque on the DH model at the measured state
    f_cmd   = allocator.solve(tau_alloc)      # the only timed call (perf_counter_ns)
              (solve(tau_alloc, bounds) with the step's StepBounds when the scenario has T200s, rate limits
              or a battery: sim.supply; otherwise exactly the call above)
    f_act   = thrusters(f_cmd)                # [T200: PWM, produced thrust], saturation, faults, first-order lag
    tau_act = K f_act;  state <- RK4(plant, tau_act, current) over dt in `substeps` steps
A result that raises (any exception but a Ctrl-C, sim.interrupts; sys.exit included), is not an Allocation, is
complex, not finite or leaves the box (the step's bounds when it takes them), or gives an iteration count that
is not a whole number in [0, 2**63), is recorded as `failed` and the previous command is held; so is a step
the allocator itself reports as "failed". A state that is not finite or strays too far ends the run as `diverged`.
Outcome of a flight that did not diverge: `failed` when more than FAILED_STEP_SHARE of its steps
failed (message "failed N of M steps (P %); first: <reason>"), else `completed` (message
"N failed steps; first: <reason>" when any did). If the exact reference cannot be computed, the
flight is kept with NaN optimality columns and the note "optimality metrics unavailable: <reason>".

Everything but the allocator call runs in two compiled kernels per step (dynamics.loop_kernels.loop_prelude
and loop_advance: ~25 us per step with pinv instead of ~70 us for the same loop with one numpy-level
call per operation, which stays as the readable numpy twin `_fly_numpy`, used without numba;
tests/test_simulation.py checks both fly the same to 1e-12). The reference trajectory is sampled for
all steps at once (control.Reference.table, bit-identical to calling it per step). What happens once a
flight is flown (optimality pass, timeseries frame, metrics, the Run) is sim.finish (shared with
sim.lockstep; its names stay importable from here).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..allocators.base import Allocation, AllocationProblem, StepBounds, accepts_bounds
from ..allocators.registry import allocator_name, make_allocator, reconfigures
from ..control import ComputedTorque, Reference, euler_jacobian
from ..dynamics import warm_up
from ..dynamics.layout import FAULT_EFFICIENCY, FAULT_OFF, FAULT_STUCK, LOOP_FINE, LOOP_NOT_FINITE, LOOP_POSITION
from ..dynamics.plant import eta_from_state, rk4_step, state_from_eta
from ..model.scenario import Scenario
from ..model.thrusters import (
    DegradedProblem,
    ThrusterBank,
    active_faults,
    allocation_problem,
    fault_switch_times,
)
from .finish import (  # noqa: F401 (ETA, NU, WRENCH, _optimality: importable from sim.loop as before)
    _EREF,
    _ETA,
    _FCMD,
    _NU,
    _T,
    _TACT,
    _TALLOC,
    _TDES,
    ETA,
    NU,
    WRENCH,
    Run,
    _joined,
    _optimality,
    _Recorder,
    finished_run,
    timeseries_columns,
)
from .interrupts import from_user
from .supply import Supply
from .timing import calibration_ns, gc_paused

DIVERGENCE_POSITION_ERROR_M = 25.0
DIVERGENCE_PITCH_RAD = math.radians(85.0)
BOUND_SLACK = 1e-6  # relative to the thrust range: what counts as "within bounds"
FAILED_STEP_SHARE = 0.10  # more failed steps than this share of the flown ones: outcome `failed`
ITERATIONS_MAX = 2**63 - 1  # iteration counts are recorded as int64
_FLOAT64 = np.dtype(np.float64)


class _ResultCheck:
    """Is an allocator's answer usable? An Allocation whose iterations are None or a whole number
    in [0, ITERATIONS_MAX] and whose thrust is real, finite, shape (n,) and within the bounds up
    to BOUND_SLACK.

    `__call__(result) -> (thrust clipped into the box, '')` or `(None, why)`; the bounds and
    slack are cached per problem because this runs after every timed call (compiled:
    dynamics.loop_kernels.loop_check; `_numpy` is the same test in numpy).
    """

    WHY = {1: "thrust is not finite", 2: "thrust outside the bounds"}

    def __init__(self, problem: AllocationProblem):
        from ..dynamics.compiled import kernels

        self.n = problem.n
        self.f_min = np.array(problem.f_min, dtype=float)
        self.f_max = np.array(problem.f_max, dtype=float)
        self.slack = BOUND_SLACK * (self.f_max - self.f_min)
        self.fast_limit = float(self.slack.min()) ** 2 if self.n else 0.0
        self._kernel = None
        if kernels() is not None:
            from ..dynamics.loop_kernels import loop_check

            self._kernel = loop_check

    def __call__(self, result: Any) -> tuple[np.ndarray | None, str]:
        if not isinstance(result, Allocation):
            return None, f"returned {type(result).__name__}, not an Allocation"
        it = result.iterations
        if it is not None and not (type(it) is int and 0 <= it <= ITERATIONS_MAX):
            why = _iterations_problem(it)
            if why:
                return None, why
        try:
            f = np.asarray(result.thrust)
        except (TypeError, ValueError):  # e.g. a ragged list
            return None, "thrust is not an array of numbers"
        if f.dtype is not _FLOAT64:  # identity: the cheap test on every step
            if f.dtype.kind == "c":
                return None, "thrust is complex"
            try:
                f = f.astype(float)
            except (TypeError, ValueError):
                return None, f"thrust is not an array of numbers (dtype {f.dtype})"
        if f.shape != (self.n,):
            return None, f"thrust has shape {f.shape}, expected ({self.n},)"
        if self._kernel is None:
            return self._numpy(f)
        out = np.empty(self.n)
        try:
            code = self._kernel(f, self.f_min, self.f_max, self.slack, out)
        except TypeError:  # not a writable C-contiguous float64 array (a view, read-only)
            return self._numpy(f)
        return (out, "") if code == 0 else (None, self.WHY[code])

    def _numpy(self, f: np.ndarray) -> tuple[np.ndarray | None, str]:
        clipped = np.minimum(np.maximum(f, self.f_min), self.f_max)
        d = clipped - f
        if d @ d <= self.fast_limit:  # in the box up to the slack (NaN fails this test)
            return clipped, ""
        if not np.all(np.isfinite(f)):
            return None, self.WHY[1]
        if np.any(np.abs(d) > self.slack):
            return None, self.WHY[2]
        return clipped, ""


def _iterations_problem(value: Any) -> str:
    """'' if `value` is a whole number in [0, ITERATIONS_MAX] (an int, a numpy integer or an
    integral float), else why it is not."""
    whole = isinstance(value, (int, np.integer)) or (
        isinstance(value, (float, np.floating)) and float(value).is_integer()
    )
    shown = repr(value) if isinstance(value, str) else str(value)
    if isinstance(value, (bool, np.bool_)) or not whole or value < 0:
        return f"iterations must be a whole number >= 0, got {shown}"
    if value > ITERATIONS_MAX:
        return f"iterations must be at most 2**63 - 1, got {shown}"
    return ""


def check_allocation(result: Any, problem: AllocationProblem) -> tuple[np.ndarray | None, str]:
    """(thrust, '') if the allocator's answer is usable, else (None, why)."""
    return _ResultCheck(problem)(result)


def _build(name: str | type, problem: AllocationProblem, tolerance: str, options: dict) -> tuple[Any, float]:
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


def faults_told(scenario: Scenario, allocator: str | type, t: float) -> tuple:
    """The faults of time t the allocator is built for: the known ones, none for a mixer that cannot
    reconfigure (allocators.registry.reconfigures)."""
    return active_faults(scenario.faults, t) if reconfigures(allocator) else ()


class _FlightState:
    """What both loops share: the scenario's pieces, the allocator of the current fault segment
    (rebuilt when a known fault starts), the timed call, the recorder and the outcome."""

    def __init__(
        self,
        scenario: Scenario,
        allocator: str | type,
        tolerance: str,
        options: dict,
        progress: Callable[[int, int], None] | None,
        initial_eta: np.ndarray | None,
    ):
        self.scenario, self.allocator, self.tolerance, self.options = scenario, allocator, tolerance, options
        self.nominal = allocation_problem(scenario)
        self.K = np.array(self.nominal.K)  # configuration_matrix(scenario), writable (the compiled kernels)
        self.steps = scenario.simulation.steps(scenario.trajectory.duration)
        self.dt, self.substeps = scenario.simulation.dt, scenario.simulation.substeps
        self.reference = Reference(scenario.trajectory)
        self.controller = ComputedTorque.from_scenario(scenario)
        self.bank = ThrusterBank.from_scenario(scenario)
        self.supply = Supply(scenario, self.nominal, self.steps) if scenario.uses_step_bounds else None
        self.pwm: np.ndarray | None = None  # the last answer's own ESC command (Allocation.pwm)
        self.next_switch = [s for s in fault_switch_times(scenario.faults) if s > 0.0]
        self.segments: list[DegradedProblem] = []
        self.setup_time = 0.0
        self.switch(0.0)
        warm_up()  # compile the dynamics kernels before anything is timed
        eta0 = self.reference(0.0)[0] if initial_eta is None else np.asarray(initial_eta, dtype=float)
        self.x = state_from_eta(eta0, np.zeros(6))
        self.rec = _Recorder(self.steps, self.nominal.n)
        self.status, self.message = "completed", ""
        self.failed_steps, self.first_error = 0, ""
        self.progress = progress
        self.report_every = max(1, self.steps // 100)

    def switch(self, t: float) -> None:
        """Start the fault segment of time t: degraded problem, result check, fresh allocator, and
        the held command f_prev = clip(0)."""
        seg = DegradedProblem.build(self.nominal, faults_told(self.scenario, self.allocator, t))
        self.segments.append(seg)
        self.check = _ResultCheck(seg.problem)
        self.alloc, extra = self._allocator_for(seg.problem)
        self.takes_bounds = accepts_bounds(self.alloc)
        self.setup_time += extra
        self.f_prev = np.clip(np.zeros(seg.problem.n), seg.problem.f_min, seg.problem.f_max)

    def _allocator_for(self, problem: AllocationProblem) -> tuple[Any, float]:
        """(a fresh allocator for the segment's problem, its setup seconds)."""
        return _build(self.allocator, problem, self.tolerance, self.options)

    def switch_due(self, t: float) -> bool:
        if self.next_switch and t + 1e-12 >= self.next_switch[0]:
            self.next_switch.pop(0)
            return True
        return False

    def call(self, k: int, tau_alloc: np.ndarray) -> np.ndarray:
        """The timed allocator call of step k and its check; records time, iterations, status and
        segment; returns the thrust of the free thrusters (the previous one if the answer is unusable).
        With a supply: the call gets the step's bounds and the answer is checked against them (an
        allocator that takes none is checked against the box, then clipped into them; so is a held
        command)."""
        step_bounds = given = None
        if self.supply is not None:
            step_bounds = self.supply.bounds(k, self.segments[-1])
            if self.takes_bounds:
                given = step_bounds
                self.check.f_min[:], self.check.f_max[:] = step_bounds.lo, step_bounds.hi
        t0 = time.perf_counter_ns()
        try:
            result = self.alloc.solve(tau_alloc) if given is None else self.alloc.solve(tau_alloc, given)
            error = None
        except KeyboardInterrupt:
            if from_user():
                raise
            result, error = None, "raised KeyboardInterrupt (not a Ctrl-C: the allocator raised it)"
        except BaseException as exc:  # a raising allocator (sys.exit too) fails this step only
            result, error = None, f"raised {type(exc).__name__}: {exc}"
        elapsed = time.perf_counter_ns() - t0
        f_free = None
        if error is None:
            f_free, error = self.check(result)
        rec = self.rec
        self.pwm = None
        if f_free is None:
            rec.status.append("failed")
            f_free = self.f_prev
        else:
            rec.status.append(result.status)
            self.pwm = result.pwm
            if result.iterations is not None:
                rec.iterations[k] = result.iterations
            if result.status == "failed":
                error = "the allocator reported status 'failed'"
        if error:
            self.failed_steps += 1
            self.first_error = self.first_error or error
        rec.solve_ns[k] = elapsed
        rec.segment[k] = len(self.segments) - 1
        rec.count = k + 1
        if step_bounds is not None and (given is None or f_free is self.f_prev):
            f_free = self._into(step_bounds, f_free, counted=given is None and f_free is not self.f_prev)
        self.f_prev = f_free
        return f_free

    def _into(self, bounds: StepBounds, f_free: np.ndarray, counted: bool) -> np.ndarray:
        """f_free clipped into the step's bounds (the answer of an allocator that takes none, when
        `counted`, or a held command); the checked answer of one that takes them is already inside."""
        clipped = np.minimum(np.maximum(f_free, bounds.lo), bounds.hi)
        if counted and (clipped != f_free).any():
            assert self.supply is not None
            self.supply.clipped_steps += 1
        return clipped

    def deliver(self, k: int, f_cmd: np.ndarray) -> np.ndarray:
        """The thrust that reaches the thruster lag for the command f_cmd (all n): f_cmd itself, or what
        the supply's T200 stage produces."""
        if self.supply is None:
            return f_cmd
        return self.supply.deliver(k, k * self.dt, f_cmd, self.pwm, self.segments[-1])

    def report(self, k: int) -> None:
        if self.progress is not None and k % self.report_every == 0:
            self.progress(k, self.steps)

    def diverged(self, t: float, why: str) -> None:
        self.status, self.message = "diverged", f"t = {t + self.dt:.2f} s: {why}"

    def outcome(self) -> tuple[str, str]:
        """(status, message) once flown: `failed` when more than FAILED_STEP_SHARE of the flown
        steps failed and the flight did not diverge; the failed steps are named in any case."""
        n, flown = self.failed_steps, self.rec.count
        if not n:
            return self.status, self.message
        if self.status == "completed" and n > FAILED_STEP_SHARE * flown:
            return "failed", f"failed {n} of {flown} steps ({100 * n / flown:.3g} %); first: {self.first_error}"
        note = f"{n} failed step{'s' if n != 1 else ''}; first: {self.first_error}"
        return self.status, _joined(self.message, note)


def simulate(
    scenario: Scenario,
    allocator: str | type,
    *,
    tolerance: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    optimality: bool = True,
    initial_eta: np.ndarray | None = None,
    **options: Any,
) -> Run:
    """Fly `scenario` in closed loop with allocator `allocator` and return the Run.

    Per step: trajectory reference -> computed torque on the DH model -> allocator.solve (the only timed
    call) -> thrusters (faults, lag, saturation) -> plant (Fossen model + current, fixed-step RK4).

    `allocator` is a name or an allocator class (docs/plugins.md); a class is named `module:QualName`
    in the Run and takes the scenario's options of that name.

    `options` override the scenario's [allocation.options.<allocator>]; `progress(k, steps)` is
    called every few steps; `optimality=False` skips the optimality pass against the exact solution of (6);
    `initial_eta` starts the vehicle (at rest) away from the reference's initial pose.
    The loop around the allocator runs in two compiled kernels per step (_fly_compiled); without
    numba, the same loop in numpy (_fly_numpy).
    """
    from ..dynamics.compiled import kernels

    tolerance = tolerance or scenario.allocation.tolerance
    name = allocator_name(allocator)
    options = allocator_options(scenario, name, options)
    flight = _FlightState(scenario, allocator, tolerance, options, progress, initial_eta)
    calibration = calibration_ns()  # same process, just before the timed loop: times are compared as ratios to it
    with gc_paused():
        (_fly_compiled if kernels() is not None else _fly_numpy)(flight)
    if progress is not None:
        progress(flight.steps, flight.steps)

    return finished_run(flight, name, tolerance, options, calibration, optimality)


def _fly_numpy(flight: _FlightState) -> None:
    """The closed loop in numpy with the dynamics wrappers (the readable reference of _fly_compiled)."""
    rows, dt, K = flight.rec.rows, flight.dt, flight.K
    ref = flight.reference.table(np.arange(flight.steps) * dt)
    vehicle, current = flight.scenario.vehicle, flight.scenario.current.ned
    n = flight.nominal.n
    x = flight.x
    for k in range(flight.steps):
        t = k * dt
        if k > 0 and flight.switch_due(t):
            flight.switch(t)
        seg = flight.segments[-1]
        row = rows[k]
        eta = eta_from_state(x)
        nu = x[7:13]
        eta_d = ref[k, 0:6].copy()
        eta_d[5] = eta[5] + ((eta_d[5] - eta[5] + math.pi) % (2 * math.pi) - math.pi)
        tau_des = flight.controller.wrench(eta, nu, eta_d, ref[k, 6:12], ref[k, 12:18])
        row[_T], row[_EREF:_ETA], row[_ETA:_NU], row[_NU:_TDES], row[_TDES:_TALLOC] = t, eta_d, eta, nu, tau_des
        row[_TALLOC:_TACT] = tau_des - seg.offset_wrench
        f_cmd = seg.expand(flight.call(k, row[_TALLOC:_TACT].copy()))
        f_act = flight.bank.step(flight.deliver(k, f_cmd), t)
        row[_TACT:_FCMD], row[_FCMD : _FCMD + n], row[_FCMD + n :] = K @ f_act, f_cmd, f_act
        x = rk4_step(vehicle, x, row[_TACT:_FCMD].copy(), current, dt, flight.substeps)
        flight.report(k)
        why = _divergence(x, eta_d)
        if why:
            flight.diverged(t, why)
            break


def _segment_vector(seg: DegradedProblem, n: int) -> np.ndarray:
    """loop_kernels.loop_* layout: fixed command (n) | 1.0 where the allocator commands (n) | offset (6)."""
    free = np.zeros(n)
    free[seg.free] = 1.0
    return np.concatenate([seg.fixed_command, free, seg.offset_wrench])


def _fly_compiled(flight: _FlightState) -> None:
    """The closed loop with everything but the allocator call in dynamics.loop_kernels.loop_prelude /
    loop_advance (two compiled calls per step instead of a dozen numpy-level ones)."""
    from ..dynamics import compiled
    from ..dynamics.loop_kernels import loop_advance, loop_prelude, loop_scratch

    sc, n, dt = flight.scenario, flight.nominal.n, flight.dt
    ctrl = flight.controller
    table, tool = compiled.chain_arrays()
    cparams, pparams = compiled.vehicle_params(ctrl.vehicle), compiled.vehicle_params(sc.vehicle)
    gains = np.concatenate(
        [np.asarray(sc.current.ned, dtype=float), ctrl.kp, ctrl.kd, ctrl.ki, [dt, float(flight.substeps)]]
    )
    bank = np.stack([flight.bank.blend, flight.bank.f_min, flight.bank.f_max, flight.bank.f_lag]).astype(float)
    kinds = {"off": FAULT_OFF, "efficiency": FAULT_EFFICIENCY, "stuck": FAULT_STUCK}
    faults = np.array(
        [[flight.bank.index[f.thruster], kinds[f.kind], f.time, f.value] for f in sc.faults], dtype=float
    ).reshape(-1, 4)
    K = np.ascontiguousarray(flight.K, dtype=float)
    ref = flight.reference.table(np.arange(flight.steps) * dt)
    rows, x, integral = flight.rec.rows, flight.x, ctrl.integral
    info = np.zeros(1)
    seg = _segment_vector(flight.segments[-1], n)
    scratch = loop_scratch(table)
    loop_prelude(table, tool, cparams, gains, integral, x, ref, rows, 0, seg, scratch)
    supply = flight.supply
    for k in range(flight.steps):
        f_free = flight.call(k, rows[k, _TALLOC:_TACT].copy())
        if supply is not None:
            f_cmd = flight.segments[-1].expand(f_free)
            f_free = flight.deliver(k, f_cmd)[flight.segments[-1].free]
        code = loop_advance(
            table,
            tool,
            cparams,
            pparams,
            gains,
            integral,
            x,
            bank,
            faults,
            K,
            ref,
            rows,
            seg,
            f_free,
            k,
            DIVERGENCE_POSITION_ERROR_M,
            math.sin(DIVERGENCE_PITCH_RAD),
            info,
            scratch,
        )
        if supply is not None:
            rows[k, _FCMD : _FCMD + n] = f_cmd  # loop_advance recorded the produced thrust there
        flight.report(k)
        if code != LOOP_FINE:
            flight.diverged(k * dt, divergence_why(code, info[0]))
            break
        t_next = (k + 1) * dt
        if k + 1 < flight.steps and flight.switch_due(t_next):
            flight.switch(t_next)
            seg = _segment_vector(flight.segments[-1], n)
            rows[k + 1, _TALLOC:_TACT] = rows[k + 1, _TDES:_TALLOC] - flight.segments[-1].offset_wrench


def divergence_why(code: int, info: float) -> str:
    """Why loop_advance's verdict `code` (not LOOP_FINE) ended a flight; info = its info[0]."""
    return (
        "state is not finite"
        if code == LOOP_NOT_FINITE
        else f"position error {info:.1f} m exceeds {DIVERGENCE_POSITION_ERROR_M:g} m"
        if code == LOOP_POSITION
        else f"pitch {math.degrees(math.asin(min(1.0, max(-1.0, info)))):.0f} deg is near the Euler singularity"
    )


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


__all__ = ["Run", "simulate", "timeseries_columns", "check_allocation", "euler_jacobian", "FAILED_STEP_SHARE"]
