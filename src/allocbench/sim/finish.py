"""The end of a flight: the recorder's arrays -> optimality pass, timeseries frame, metrics, Run.

The recorder (`_Recorder`) holds one float64 row per control step in the compiled loop's layout
(dynamics.layout.LOOP_*), plus solve times, iteration counts (-1: none), statuses and fault-segment
indices. `finished_run` turns a flown flight into its Run: the optimality pass against the exact
solution of (6), then one float block of every float column of the timeseries, from which both the
DataFrame (one construction: the block, then the three non-float columns set in place) and the
metrics (sim.metrics.Recorded: the same block's column slices, no per-column pandas lookups) are made.

The timeseries schema (column names, order and dtypes) is a contract of the results folder: t float64,
solve_time_ns int64, iterations Int64 (NA where the allocator reports none), status category, then
float64 columns (timeseries_columns).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ..dynamics.layout import LOOP_COLS, LOOP_EREF, LOOP_ETA, LOOP_NU, LOOP_T, LOOP_TACT, LOOP_TALLOC, LOOP_TDES
from ..model.scenario import Scenario
from .metrics import Recorded, compute_metrics

if TYPE_CHECKING:
    from ..model.thrusters import DegradedProblem
    from .loop import _FlightState
    from .supply import Supply

ETA = ("x", "y", "z", "phi", "theta", "psi")
NU = ("u", "v", "w", "p", "q", "r")
WRENCH = ("X", "Y", "Z", "K", "M", "N")
_HEAD = ("t", "solve_time_ns", "iterations", "status")  # the columns before the recorded float blocks

# Columns of the recorder's row matrix: the compiled loop's layout (dynamics.layout.LOOP_*), short names:
# t | eta_ref | eta | nu | tau_des | tau_alloc | tau_act (6 each) | f_cmd (n) | f_act (n)
_T, _EREF, _ETA, _NU, _TDES, _TALLOC, _TACT, _FCMD = (
    LOOP_T,
    LOOP_EREF,
    LOOP_ETA,
    LOOP_NU,
    LOOP_TDES,
    LOOP_TALLOC,
    LOOP_TACT,
    LOOP_COLS,
)


@dataclass
class Run:
    """One closed-loop flight of one allocator."""

    scenario: Scenario
    allocator: str
    timeseries: pd.DataFrame
    metrics: dict[str, float]
    status: str = "completed"  # completed | failed | diverged
    message: str = ""
    failed_steps: int = 0
    first_error: str = ""  # why the first failed step failed ("" if none did)
    setup_time_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


def timeseries_columns(thruster_names: tuple[str, ...], scenario: Scenario | None = None) -> list[str]:
    """Column names of the recorded timeseries, in order: t, solve_time_ns, iterations, status, then
    eta_ref.*, eta.*, nu.*, tau_des.*, tau_act.*, f_cmd.*, f_act.* (components or thruster names) and
    the optimality columns; then, for a `scenario` with per-step bounds, the supply's columns
    (sim.supply.Supply.columns: f_min.*, f_max.*, and with a T200 pwm_us.*, current_A.*, bus_voltage_V,
    state_of_charge with a battery capacity)."""
    cols = list(_HEAD)
    for prefix, parts in (
        ("eta_ref", ETA),
        ("eta", ETA),
        ("nu", NU),
        ("tau_des", WRENCH),
        ("tau_act", WRENCH),
        ("f_cmd", thruster_names),
        ("f_act", thruster_names),
    ):
        cols += [f"{prefix}.{p}" for p in parts]
    cols += ["cost_gap_rel", "thrust_error_N"]
    if scenario is not None and scenario.uses_step_bounds:
        cols += [f"{p}.{name}" for p in ("f_min", "f_max") for name in thruster_names]
        if scenario.thrusters.has_t200:
            cols += [f"{p}.{name}" for p in ("pwm_us", "current_A") for name in thruster_names]
            cols += ["bus_voltage_V"] + (
                ["state_of_charge"] if scenario.battery and scenario.battery.capacity_Ah else []
            )
    return cols


@functools.lru_cache(maxsize=64)
def _column_index(columns: tuple[str, ...]) -> pd.Index:
    """The frame's column Index (immutable, so shared by every flight with these columns: building a
    string Index costs as much as the rest of the frame)."""
    return pd.Index(columns)


@functools.lru_cache(maxsize=64)
def _status_dtype(categories: tuple[str, ...]) -> pd.CategoricalDtype:
    return pd.CategoricalDtype(list(categories))


def _status_column(status: list[str]) -> pd.Categorical:
    """pd.Categorical(status) (categories: the sorted distinct statuses), built from codes."""
    if not status:
        return pd.Categorical(status)
    categories = tuple(sorted(set(status)))
    code = {c: i for i, c in enumerate(categories)}
    codes = np.fromiter(map(code.__getitem__, status), dtype=np.int64, count=len(status))
    return pd.Categorical.from_codes(codes, dtype=_status_dtype(categories))


class _Recorder:
    """Preallocated per-step storage (one float64 row per step, see the column constants above, plus
    solve times, iterations (-1: none), statuses and segment indices); becomes the timeseries."""

    def __init__(self, steps: int, n: int):
        self.n = n
        self.rows = np.zeros((steps, _FCMD + 2 * n))
        self.solve_ns = np.zeros(steps, dtype=np.int64)
        self.iterations = np.full(steps, -1, dtype=np.int64)
        self.status: list[str] = []
        self.segment = np.zeros(steps, dtype=np.int64)
        self.count = 0

    def timeseries(
        self,
        names: tuple[str, ...],
        cost_gap: np.ndarray,
        thrust_error: np.ndarray,
        extra: dict[str, np.ndarray] | None = None,
        solve_time_column: str = "solve_time_ns",
    ) -> tuple[pd.DataFrame, Recorded]:
        """The timeseries frame (columns of timeseries_columns, the solve times under
        `solve_time_column`, then the `extra` float columns: the supply's) and the metrics' view of
        the same values (sim.metrics.Recorded)."""
        k, n = self.count, self.n
        extra = extra or {}
        core = timeseries_columns(names)
        columns = (core[0], solve_time_column, *core[2:], *extra)
        # every column as float (the three non-float ones are replaced), column-major: pandas' own layout,
        # so each block below has the memory order DataFrame.to_numpy gives (and np.sum the same rounding)
        block = np.empty((k, len(columns)), order="F")
        rows = self.rows[:k]
        block[:, 0] = rows[:, _T]
        m = _TALLOC - _EREF  # eta_ref | eta | nu | tau_des (tau_alloc is not recorded)
        block[:, 4 : 4 + m] = rows[:, _EREF:_TALLOC]
        block[:, 4 + m : len(core) - 2] = rows[:, _TACT : _FCMD + 2 * n]
        block[:, len(core) - 2] = cost_gap
        block[:, len(core) - 1] = thrust_error
        for j, values in enumerate(extra.values(), start=len(core)):
            block[:, j] = values
        df = pd.DataFrame(block, columns=_column_index(columns), copy=False)
        iterations = self.iterations[:k].copy()
        solve_ns = self.solve_ns[:k].copy()
        df.isetitem(1, solve_ns)
        df.isetitem(2, pd.arrays.IntegerArray(iterations, iterations < 0))
        df.isetitem(3, _status_column(self.status[:k]))
        blocks = {}
        for prefix, first, last in _blocks(columns):
            blocks[prefix] = block[:, first:last]
        series = {c: block[:, j] for j, c in enumerate(columns) if j >= 4 and "." not in c}
        series["solve_time_ns"] = solve_ns.astype(float)
        series["iterations"] = np.where(iterations < 0, np.nan, iterations.astype(float))
        failed = np.fromiter((s == "failed" for s in self.status[:k]), dtype=bool, count=k)
        return df, Recorded(steps=k, blocks=blocks, series=series, failed=failed)


def _blocks(columns: tuple[str, ...]) -> list[tuple[str, int, int]]:
    """(prefix, first, last + 1) of each run of consecutive columns '<prefix>.*'."""
    out: list[tuple[str, int, int]] = []
    for j, c in enumerate(columns):
        prefix, dot, _ = c.partition(".")
        if not dot:
            continue
        if out and out[-1][0] == prefix and out[-1][2] == j:
            out[-1] = (prefix, out[-1][1], j + 1)
        else:
            out.append((prefix, j, j + 1))
    return out


def _joined(*parts: str) -> str:
    """The non-empty parts of a message, joined with '; '."""
    return "; ".join(p for p in parts if p)


def finished_run(
    flight: _FlightState,
    name: str,
    tolerance: str,
    options: dict,
    calibration: float,
    optimality: bool,
    solve_time_column: str = "solve_time_ns",
) -> Run:
    """The Run of a flown flight: outcome, optimality pass, timeseries frame and metrics (shared with
    sim.lockstep). `solve_time_column`: the timeseries' name of the solve times (a lockstep flight's are
    timed in compiled code, docs/lockstep.md: batch_solve_time_ns; the metrics are computed under their
    own names either way), set at construction instead of renaming the frame afterwards."""
    scenario = flight.scenario
    rec = flight.rec
    status, message = flight.outcome()
    cost_gap = thrust_error = np.full(rec.count, np.nan)
    if optimality:
        try:
            cost_gap, thrust_error = _optimality(rec, flight.segments, flight.supply)
        except Exception as exc:  # the flight stands; only its optimality columns are lost
            note = f"optimality metrics unavailable: {type(exc).__name__}: {exc}"
            message = _joined(message, note)
    extra = None
    if flight.supply is not None:
        extra = flight.supply.columns(scenario.thrusters.names, rec.count)
        message = _joined(message, flight.supply.note())
    ts, recorded = rec.timeseries(scenario.thrusters.names, cost_gap, thrust_error, extra, solve_time_column)
    metrics = compute_metrics(recorded, scenario, flight.K)
    return Run(
        scenario=scenario,
        allocator=name,
        timeseries=ts,
        metrics=metrics,
        status=status,
        message=message,
        failed_steps=flight.failed_steps,
        first_error=flight.first_error,
        setup_time_s=flight.setup_time,
        info={"tolerance": tolerance, "options": options, "calibration_ns": calibration},
    )


def _optimality(
    rec: _Recorder, segments: list[DegradedProblem], supply: Supply | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-step relative cost gap and max |f - f*| against the exact reference of (6), each step solved
    against its own bounds when the flight has a supply."""
    from ..allocators.exact import optimality

    k = rec.count
    gap = np.zeros(k)
    err = np.zeros(k)
    for s, seg in enumerate(segments):
        idx = np.flatnonzero(rec.segment[:k] == s)
        if idx.size == 0:
            continue
        taus, f = rec.rows[idx, _TALLOC:_TACT], rec.rows[idx, _FCMD : _FCMD + rec.n][:, seg.free]
        bounds = None
        if supply is not None:
            lo, hi = supply.step_bounds(k)
            bounds = (lo[idx][:, seg.free], hi[idx][:, seg.free])
        out = optimality(seg.problem, taus, f) if bounds is None else optimality(seg.problem, taus, f, bounds=bounds)
        gap[idx], err[idx] = out["cost_gap_rel"], out["thrust_error"]
    return gap, err
