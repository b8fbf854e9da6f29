"""Run metrics: one record (`Metric`) per column of metrics.csv, each computed from the recorded
timeseries alone.

Metric names, units and definitions are part of the results schema (metrics.csv, the baseline of
`allocbench check`): renaming one breaks every stored result. Every consumer (compare, report, check,
sweep, the CLI) reads the records in METRICS (unit, label, which way is better, whether it is a
solve-time statistic or depends on the machine) instead of keeping its own table.

Conventions: f_cmd is the allocator's command, f_act the thrust produced (after faults and lag).
- wrench error: K f_act - tau_des, the wrench the thrusters deliver (a dead thruster the allocator does
  not know about shows here); wrench_error_commanded_*: K f_cmd - tau_des, what the allocator asked for
- at a bound: |f_cmd - bound| <= 1e-4 (f_max - f_min), over the thrusters that work at that step: a
  thruster removed by a known fault (off, stuck, efficiency 0) or dead (off or efficiency 0, known or
  not) from its fault's time on is never at a bound (`excluded`)
- thrust_variation_N = sum_k sum_i |f_cmd[k] - f_cmd[k-1]|
- thrust_reversals: sign changes of f_cmd with hysteresis, ignoring |f| < 1 % of max(|f_min|, f_max)
- energies integrate f_act with the rectangle rule over the control period dt; on a flight with T200
  thrusters energy_electrical_J is instead the integral of V_bus * sum_i I_i over the T200s (the measured
  current curve at the recorded PWM and bus voltage) plus the power model over the ideal units
- T200 metrics (charge_used_Ah, peak_current_A, thrust_delivery_error_rms_N, dead_band_steps) are NaN on a
  flight without T200 thrusters (no current or PWM is modelled there); the thrust a T200 delivers is the
  curve's thrust at the recorded PWM and bus voltage; a command sits in the dead band when it asks for
  thrust (|f_cmd| >= DEAD_BAND_COMMAND_N) and the thruster delivers exactly 0
- at a bound uses the per-step bounds (f_min.*, f_max.*) where the flight recorded them
- optimality metrics exclude failed steps (they are counted in failed_steps)
- solve times are wall times of `allocator.solve(tau)` alone (perf_counter_ns); a deadline miss is a
  solve slower than the control period dt. Absolute times depend on the machine: `allocbench check`
  compares them as ratios to a calibration kernel timed in the same process, never as absolute numbers.

Adding a metric: one `Metric` entry in METRICS (with its `compute`), its test in tests/test_metrics.py,
and its line in check/tolerances.toml (every metric sits in exactly one group there).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..model.scenario import PowerModel, Scenario
from ..model.thrusters import configuration_matrix, electrical_power, thrust_limits

SATURATION_TOL = 1e-4
DEAD_BAND_COMMAND_N = 1e-6
REVERSAL_DEAD_BAND = 0.01
NAN = float("nan")


@dataclass(frozen=True)
class FlightContext:
    """The arrays of one recorded flight that the metrics share, computed once (`flight_context`).

    Rows are control steps; per-thruster arrays have one column per thruster (scenario order).
    """

    steps: int
    dt: float  # control period, s
    f_min: np.ndarray  # per-thruster bounds, N
    f_max: np.ndarray
    power: PowerModel  # the scenario's electrical power model
    position_error: np.ndarray  # ||p - p_ref||, m, per step
    attitude_error: np.ndarray  # angle of R_ref^T R, rad, per step
    wrench_error: np.ndarray  # K f_act - tau_des, (steps, 6): force rows X Y Z, moment rows K M N
    wrench_error_commanded: np.ndarray  # K f_cmd - tau_des, (steps, 6)
    excluded: np.ndarray  # bool (steps, n): removed or dead thrusters, left out of saturation
    f_cmd: np.ndarray  # commanded thrust, N
    f_act: np.ndarray  # thrust produced, N
    solve_time_us: np.ndarray  # per step
    iterations: np.ndarray  # per step, NaN where the allocator does not report them
    failed: np.ndarray  # bool per step: the allocator reported failure
    cost_gap_rel: np.ndarray  # per non-failed step, against the exact solution of problem (6)
    thrust_error: np.ndarray  # |f - f*| per non-failed step, N
    step_lo: np.ndarray  # per-step bounds (steps, n), or the box (n,) where none were recorded
    step_hi: np.ndarray
    t200: np.ndarray  # bool (n,): T200 units
    current: np.ndarray  # A (steps, n) of the T200 units, 0 for ideal ones
    bus_voltage: np.ndarray  # V per step (NaN without a T200)
    delivered: np.ndarray  # thrust the T200s deliver for their PWM (steps, n), f_cmd for ideal units
    solve_time_percentiles: dict[float, float]  # SOLVE_TIME_PERCENTILES of solve_time_us (one np.percentile call)


@dataclass(frozen=True)
class Metric:
    """One metric of metrics.csv.

    `timing`: a solve-time statistic (solve_time_*_us), compared as a ratio to the calibration kernel.
    `machine_dependent`: depends on the machine's clock (the timing ones, deadline_misses, setup_time_ms).
    `lower_bound` / `upper_bound`: the range of the value (None = unbounded), for intervals.
    `compute`: the value from a flight's context; None for a metric not computed from a timeseries
    (setup_time_ms, the constructor's wall time, is measured by the open-loop benchmark).
    """

    name: str
    unit: str
    label: str
    direction: str  # "lower" | "higher" | "neither": which way is better
    timing: bool
    machine_dependent: bool
    lower_bound: float | None
    definition: str = ""
    upper_bound: float | None = None
    compute: Callable[[FlightContext], float] | None = None


def columns(ts: pd.DataFrame, prefix: str) -> np.ndarray:
    """The block of columns '<prefix>.*' as an array, in column order."""
    cols = [c for c in ts.columns if c.startswith(prefix + ".")]
    return ts[cols].to_numpy(dtype=float)


@dataclass(frozen=True)
class Recorded:
    """A recorded timeseries as the float arrays the metrics read (one lookup per block, not per column).

    `blocks`: prefix -> (steps, m) array of the columns '<prefix>.*' in column order; `series`: name ->
    (steps,) array of the other float columns (solve_time_ns and iterations as float, NaN where the
    allocator reports no iterations); `failed`: (steps,) bool, status == 'failed'. Built by the loop
    from its own arrays (sim.finish) or from a timeseries DataFrame (`from_frame`).
    """

    steps: int
    blocks: dict[str, np.ndarray]
    series: dict[str, np.ndarray]
    failed: np.ndarray

    @classmethod
    def from_frame(cls, ts: pd.DataFrame) -> Recorded:
        groups: dict[str, list[str]] = {}
        for c in ts.columns:
            prefix, dot, _ = c.partition(".")
            if dot:
                groups.setdefault(prefix, []).append(c)
        series = {c: ts[c].to_numpy(dtype=float) for c in _SERIES if c in ts.columns and c != "iterations"}
        if "iterations" in ts.columns:
            series["iterations"] = ts["iterations"].to_numpy(dtype=float, na_value=np.nan)
        return cls(
            steps=len(ts),
            blocks={p: ts[cols].to_numpy(dtype=float) for p, cols in groups.items() if p in _BLOCKS},
            series=series,
            failed=(ts["status"].astype(str) == "failed").to_numpy(),
        )


_BLOCKS = ("eta_ref", "eta", "tau_des", "f_cmd", "f_act", "f_min", "f_max", "pwm_us", "current_A")
_SERIES = ("solve_time_ns", "iterations", "cost_gap_rel", "thrust_error_N", "bus_voltage_V")


def attitude_errors_rad(eta_ref: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Angle of R_ref^T R per row, from zyx Euler angles (rows of 6)."""
    from ..model.rotations import rotation_angle_between

    return rotation_angle_between(eta_ref[:, 3:], eta[:, 3:])


def count_reversals(f: np.ndarray, band: np.ndarray) -> int:
    """Sign changes per column of f, outside a dead band |f| < band (hysteresis)."""
    total = 0
    for i in range(f.shape[1]):
        sign = np.where(f[:, i] > band[i], 1, np.where(f[:, i] < -band[i], -1, 0))
        sign = sign[sign != 0]
        total += int(np.count_nonzero(np.diff(sign)))
    return total


def excluded_thrusters(scenario: Scenario, steps: int) -> np.ndarray:
    """(steps, n) bool: thruster i at step k (t_k = k dt) is removed by a known fault (off, stuck,
    efficiency 0) or dead (off or efficiency 0, known or not), from the fault's time on (t_k + 1e-12 >=
    time, the loop's test)."""
    names = scenario.thrusters.names
    out = np.zeros((steps, len(names)), dtype=bool)
    t = np.arange(steps) * scenario.simulation.dt
    for f in scenario.faults:
        dead = f.kind == "off" or (f.kind == "efficiency" and f.value == 0)
        if dead or (f.kind == "stuck" and f.known_to_allocator):
            out[t + 1e-12 >= f.time, names.index(f.thruster)] = True
    return out


def flight_context(ts: pd.DataFrame | Recorded, scenario: Scenario, K: np.ndarray | None = None) -> FlightContext:
    """The shared arrays of a recorded timeseries (columns of sim.loop.timeseries_columns, as a
    DataFrame or as its arrays); `K`: the scenario's configuration matrix when the caller has it."""
    rec = ts if isinstance(ts, Recorded) else Recorded.from_frame(ts)
    blocks, series = rec.blocks, rec.series
    f_min, f_max = thrust_limits(scenario)
    eta_ref, eta = blocks["eta_ref"], blocks["eta"]
    f_cmd = blocks["f_cmd"]
    failed = rec.failed
    ok = ~failed
    bounded = "f_min" in blocks
    t200 = np.array([u.model == "t200" for u in scenario.thrusters.units], dtype=bool)
    current, volts, delivered = np.zeros_like(f_cmd), np.full(rec.steps, NAN), f_cmd
    if t200.any() and "bus_voltage_V" in series:
        volts = series["bus_voltage_V"]
        current = np.where(t200, np.nan_to_num(blocks["current_A"]), 0.0)
        delivered = np.where(t200, _t200_thrust(np.nan_to_num(blocks["pwm_us"], nan=1500.0), volts), f_cmd)
    K = configuration_matrix(scenario) if K is None else K
    solve_time_us = series["solve_time_ns"] / 1e3
    return FlightContext(
        steps=rec.steps,
        dt=scenario.simulation.dt,
        f_min=f_min,
        f_max=f_max,
        power=scenario.thrusters.power,
        position_error=np.linalg.norm(eta[:, :3] - eta_ref[:, :3], axis=1),
        attitude_error=attitude_errors_rad(eta_ref, eta),
        wrench_error=blocks["f_act"] @ K.T - blocks["tau_des"],
        wrench_error_commanded=f_cmd @ K.T - blocks["tau_des"],
        excluded=excluded_thrusters(scenario, rec.steps),
        f_cmd=f_cmd,
        f_act=blocks["f_act"],
        solve_time_us=solve_time_us,
        iterations=series["iterations"],
        failed=failed,
        cost_gap_rel=series["cost_gap_rel"][ok],
        thrust_error=series["thrust_error_N"][ok],
        step_lo=blocks["f_min"] if bounded else f_min,
        step_hi=blocks["f_max"] if bounded else f_max,
        t200=t200,
        current=current,
        bus_voltage=volts,
        delivered=delivered,
        solve_time_percentiles=_percentiles(solve_time_us),
    )


SOLVE_TIME_PERCENTILES = (50.0, 90.0, 99.0)


def _percentiles(values: np.ndarray) -> dict[float, float]:
    """np.percentile(values, q) of each q of SOLVE_TIME_PERCENTILES, in one call (the same order
    statistics and interpolation as one call per q); NaN without values."""
    if not values.size:
        return dict.fromkeys(SOLVE_TIME_PERCENTILES, NAN)
    return dict(zip(SOLVE_TIME_PERCENTILES, np.percentile(values, SOLVE_TIME_PERCENTILES).tolist()))


def _t200_thrust(pwm: np.ndarray, volts: np.ndarray) -> np.ndarray:
    """T200 thrust (steps, n) of whole-microsecond PWMs at each step's bus voltage: the loop's
    interpolation (model.t200: the 1 us table, linear between the two neighbouring sheets), vectorised."""
    from ..model.t200 import PWM_MIN, t200_curves

    curves = t200_curves()
    V = curves.voltages
    j = np.clip(np.searchsorted(V, volts, side="right") - 1, 0, len(V) - 2)
    w = ((volts - V[j]) / (V[j + 1] - V[j]))[:, None]
    rows = curves.thrust_table[(pwm - PWM_MIN).astype(np.intp)]  # (steps, n, sheets)
    k = np.arange(len(volts))
    return (1.0 - w) * rows[k, :, j] + w * rows[k, :, j + 1]


# --------------------------------------------------------------------------------------------
# the computations (one per metric; NaN where the run has no data for it)


def _per_step(stat: Callable[[FlightContext], float]) -> Callable[[FlightContext], float]:
    """`stat`, or NaN for a run without steps."""
    return lambda c: float(stat(c)) if c.steps else NAN


def _rms_norm(rows: np.ndarray) -> float:
    """sqrt(mean_k ||rows[k]||^2)."""
    return float(np.sqrt(np.mean(np.sum(rows**2, axis=1))))


def _saturation_fraction(c: FlightContext) -> float:
    tol = SATURATION_TOL * (c.f_max - c.f_min)
    at_bound = ((c.f_cmd <= c.step_lo + tol) | (c.f_cmd >= c.step_hi - tol)) & ~c.excluded
    return float(np.mean(at_bound.any(axis=1)))


def _thrust_reversals(c: FlightContext) -> float:
    band = REVERSAL_DEAD_BAND * np.maximum(np.abs(c.f_min), np.abs(c.f_max))
    return float(count_reversals(c.f_cmd, band))


def _iterations(stat: Callable[[np.ndarray], float]) -> Callable[[FlightContext], float]:
    """`stat` of the reported iteration counts, NaN if the allocator reports none."""

    def compute(c: FlightContext) -> float:
        it = c.iterations[np.isfinite(c.iterations)]
        return float(stat(it)) if it.size else NAN

    return compute


def _finite_max(values: Callable[[FlightContext], np.ndarray]) -> Callable[[FlightContext], float]:
    """Max over the non-failed steps; NaN if there are none or any value is not finite (the
    reference comparison failed on a step)."""

    def compute(c: FlightContext) -> float:
        v = values(c)
        return float(np.max(v)) if v.size and np.isfinite(v).all() else NAN

    return compute


def _t200_only(stat: Callable[[FlightContext], float]) -> Callable[[FlightContext], float]:
    """`stat`, or NaN for a run without steps or without T200 thrusters."""
    return lambda c: float(stat(c)) if c.steps and c.t200.any() else NAN


def _electrical_energy(c: FlightContext) -> float:
    """The power model over the ideal units; V I over the T200s (see the module docstring)."""
    power = electrical_power(c.f_act, c.power)
    if not c.t200.any():
        return float(np.sum(power) * c.dt)
    return float((np.sum(power[:, ~c.t200]) + np.sum(c.bus_voltage * c.current.sum(axis=1))) * c.dt)


def _dead_band(c: FlightContext) -> float:
    asked = np.abs(c.f_cmd[:, c.t200]) >= DEAD_BAND_COMMAND_N
    return float(np.mean(asked & (c.delivered[:, c.t200] == 0.0)))


def _percentile(q: float) -> Callable[[FlightContext], float]:
    return _per_step(lambda c: c.solve_time_percentiles[q])


# --------------------------------------------------------------------------------------------
# the records, in the order metrics.csv and the tables report them


def _metric(
    name,
    unit,
    label,
    definition,
    compute,
    *,
    timing=False,
    machine_dependent=False,
    lower_bound: float | None = 0.0,
    upper_bound: float | None = None,
    direction="lower",
) -> Metric:
    return Metric(
        name=name,
        unit=unit,
        label=label,
        direction=direction,
        timing=timing,
        machine_dependent=machine_dependent or timing,
        lower_bound=lower_bound,
        definition=definition,
        upper_bound=upper_bound,
        compute=compute,
    )


def _solve_time(stat: str, label: str, compute) -> Metric:
    return _metric(f"solve_time_{stat}_us", "us", label, f"{label} of the per-step solve time", compute, timing=True)


_METRICS = [
    _metric(
        "position_rmse_m",
        "m",
        "pos RMSE",
        "RMS over the run of ||p - p_ref||",
        _per_step(lambda c: np.sqrt(np.mean(c.position_error**2))),
    ),
    _metric(
        "position_max_m",
        "m",
        "pos max",
        "max over the run of ||p - p_ref||",
        _per_step(lambda c: c.position_error.max()),
    ),
    _metric(
        "attitude_rmse_deg",
        "deg",
        "att RMSE",
        "RMS over the run of the angle of R_ref^T R",
        _per_step(lambda c: np.degrees(np.sqrt(np.mean(c.attitude_error**2)))),
    ),
    _metric(
        "wrench_error_force_rms_N",
        "N",
        "F err rms",
        "RMS of ||K f_act - tau_des||, force rows (the wrench delivered)",
        _per_step(lambda c: _rms_norm(c.wrench_error[:, :3])),
    ),
    _metric(
        "wrench_error_moment_rms_Nm",
        "N m",
        "M err rms",
        "RMS of ||K f_act - tau_des||, moment rows (the wrench delivered)",
        _per_step(lambda c: _rms_norm(c.wrench_error[:, 3:])),
    ),
    _metric(
        "wrench_error_commanded_force_rms_N",
        "N",
        "F err cmd rms",
        "RMS of ||K f_cmd - tau_des||, force rows (the wrench commanded)",
        _per_step(lambda c: _rms_norm(c.wrench_error_commanded[:, :3])),
    ),
    _metric(
        "wrench_error_commanded_moment_rms_Nm",
        "N m",
        "M err cmd rms",
        "RMS of ||K f_cmd - tau_des||, moment rows (the wrench commanded)",
        _per_step(lambda c: _rms_norm(c.wrench_error_commanded[:, 3:])),
    ),
    # lower is better: read as "how often the allocator ran out of authority"
    _metric(
        "saturation_fraction",
        "1",
        "sat. frac",
        "share of steps with any working thruster at a bound (removed and dead ones excluded)",
        _per_step(_saturation_fraction),
        upper_bound=1.0,
    ),
    _metric(
        "energy_quadratic_N2s",
        "N^2 s",
        "∫Σf² dt",
        "integral of sum_i f_act_i^2 dt",
        lambda c: float(np.sum(c.f_act**2) * c.dt),
    ),
    _metric(
        "energy_electrical_J",
        "J",
        "E_el",
        "integral of sum_i P(f_act_i) dt, the scenario's power model; T200s: integral of V I dt",
        _electrical_energy,
    ),
    _metric(
        "charge_used_Ah",
        "Ah",
        "charge",
        "integral of the T200s' total current dt, in Ah",
        _t200_only(lambda c: c.current.sum() * c.dt / 3600.0),
    ),
    _metric(
        "peak_current_A",
        "A",
        "I peak",
        "largest total current of the T200s in one step",
        _t200_only(lambda c: c.current.sum(axis=1).max()),
    ),
    _metric(
        "thrust_delivery_error_rms_N",
        "N",
        "delivery rms",
        "RMS over T200 thruster-steps of f_cmd - the thrust its PWM delivers (quantisation, dead band, sag)",
        _t200_only(lambda c: np.sqrt(np.mean((c.f_cmd - c.delivered)[:, c.t200] ** 2))),
    ),
    _metric(
        "dead_band_steps",
        "1",
        "dead band",
        "share of T200 thruster-steps whose non-zero command delivers no thrust (the PWM is in the dead band)",
        _t200_only(_dead_band),
        upper_bound=1.0,
    ),
    _metric(
        "thrust_variation_N",
        "N",
        "Σ|Δf|",
        "sum_k sum_i |f_cmd_i[k] - f_cmd_i[k-1]|",
        lambda c: float(np.abs(np.diff(c.f_cmd, axis=0)).sum()),
    ),
    _metric("thrust_reversals", "1", "reversals", "sign changes of f_cmd beyond a 1 % dead band", _thrust_reversals),
    _solve_time("p50", "p50", _percentile(50)),
    _solve_time("p90", "p90", _percentile(90)),
    _solve_time("p99", "p99", _percentile(99)),
    _solve_time("max", "max", _per_step(lambda c: c.solve_time_us.max())),
    _solve_time("mean", "mean", _per_step(lambda c: c.solve_time_us.mean())),
    _metric(
        "iterations_mean",
        "1",
        "iter mean",
        "mean iterations per step, where the allocator reports them",
        _iterations(np.mean),
    ),
    _metric(
        "iterations_max",
        "1",
        "iter max",
        "max iterations per step, where the allocator reports them",
        _iterations(np.max),
    ),
    _metric(
        "failed_steps",
        "1",
        "failed steps",
        "steps where the allocator reported failure",
        lambda c: float(c.failed.sum()),
    ),
    _metric(
        "deadline_misses",
        "1",
        "deadline misses",
        "steps whose solve time exceeds dt",
        lambda c: float(np.count_nonzero(c.solve_time_us > c.dt * 1e6)),
        machine_dependent=True,
    ),
    # (J(f) - J*) / max(1, |J*|) rounds below 0 at the optimum: no lower bound
    _metric(
        "cost_gap_rel_max",
        "1",
        "cost gap rel",
        "max relative cost gap to the exact solution of problem (6) for the same tau",
        _finite_max(lambda c: c.cost_gap_rel),
        lower_bound=None,
    ),
    _metric(
        "thrust_error_max_N",
        "N",
        "|f−f*| max",
        "max |f - f*| to the exact solution of problem (6) for the same tau",
        _finite_max(lambda c: c.thrust_error),
    ),
    _metric(
        "setup_time_ms",
        "ms",
        "setup",
        "wall time of the allocator's constructor (imports, JIT)",
        None,
        machine_dependent=True,
    ),
]

# Lockstep flights (sim.lockstep) record the allocator call timed inside the compiled loop (or the batch
# allocation time / N where there is no cycle counter), not a per-call time of a Python solve(): these
# twins name it (filled by sim.lockstep, never computed here; machine-dependent, not per-call timing).
_METRICS += [
    Metric(
        name=f"batch_{m.name}",
        unit=m.unit,
        label=f"batch {m.label}",
        direction=m.direction,
        timing=False,
        machine_dependent=True,
        lower_bound=m.lower_bound,
        definition=m.definition.replace("solve time", "lockstep solve time (compiled call, docs/lockstep.md)"),
        upper_bound=m.upper_bound,
    )
    for m in _METRICS
    if m.timing or m.name == "deadline_misses"
]
METRICS: dict[str, Metric] = {m.name: m for m in _METRICS}
UNITS: dict[str, str] = {m.name: m.unit for m in _METRICS}


def is_timing(name: str) -> bool:
    """A solve-time statistic (compared as a ratio to the calibration kernel); False for unknown names."""
    m = METRICS.get(name)
    return m is not None and m.timing


def is_machine_dependent(name: str) -> bool:
    """Depends on the machine's clock; False for unknown names."""
    m = METRICS.get(name)
    return m is not None and m.machine_dependent


def direction(name: str) -> str:
    """ "lower", "higher" or "neither" (also for unknown names): which way is better."""
    m = METRICS.get(name)
    return m.direction if m is not None else "neither"


def compute_metrics(ts: pd.DataFrame | Recorded, scenario: Scenario, K: np.ndarray | None = None) -> dict[str, float]:
    """Every metric computed from a timeseries (a DataFrame, or its arrays: Recorded), in METRICS order
    (see the module docstring); `K`: the scenario's configuration matrix when the caller has it."""
    ctx = flight_context(ts, scenario, K)
    return {m.name: m.compute(ctx) for m in METRICS.values() if m.compute is not None}
