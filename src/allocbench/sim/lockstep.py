"""Lockstep flights: N closed-loop flights of one allocator stepped together (`simulate_many`).

Flights that share a structure (thruster count, dt, substeps and number of steps) form one batch;
anything else may differ per flight (currents, faults, controller model errors, seeds, mass, limits,
trajectories). A batch is stepped in compiled code (dynamics.lockstep_kernels) by one of two drivers:

    lane by lane (where the CPU has a usable cycle counter: x86-64 with an invariant TSC): one compiled
        call per chunk of steps between fault switches runs every live flight (lane) through all the
        chunk's steps -- allocator kernel + check, then loop_advance (thrusters, faults, RK4, divergence
        tests, next prelude) -- so a lane's state, workspace and parameters stay in the core's cache;
    step by step (elsewhere): two compiled calls per step over all live lanes (allocate, then advance).
The lanes of a call run on all cores when there are enough of them. A lane runs the same compiled
kernels, on the same numbers, in the same order, as `simulate`'s compiled loop, so its timeseries and
metrics equal simulate's -- bit for bit in practice; the contract (and the test) is 1e-9 relative, since
the two paths are separate compiled functions (LLVM may schedule them differently) -- except the solve
time: there is no per-call time of a Python solve() call in lockstep.

Timing, recorded under its own names, never in the per-call ones (timeseries column
`batch_solve_time_ns` instead of `solve_time_ns`; metrics `batch_solve_time_*_us` and
`batch_deadline_misses` instead of `solve_time_*_us`, `deadline_misses`; the CI gate does not compare
them), with run.info["lockstep"]["timing"] saying which:
- "compiled allocator call, CPU cycle counter" (lane by lane): each lane's allocator call (workspace
  reset + kernel) timed inside the compiled loop by the cycle counter, converted with a tick rate measured
  against perf_counter_ns once per process, minus the counter's own read overhead. No Python call
  overhead is in it, unlike simulate's per-call times.
- "batch allocation time / N" (step by step): each step's allocate call timed as a whole from Python,
  divided among the live lanes.

Paths (run.info["lockstep"]["path"]):
- "lanes": the allocator has a compiled lane (allocators.lanes: pinv, pinv-scaled,
  pinv-redistributed, wls, admm, admm-box with at most 8 thrusters, and the fielded mixers ardusub,
  ardusub-vectored, px4-sequential, sequential-desaturation-6dof, uuv-thruster-manager; numba on);
- "per-flight calls": any other allocator, and every batch with a flight that has per-step bounds (a
  T200, a thrust rate limit or a battery: Scenario.uses_step_bounds): the same lockstep driver calls
  each lane's own allocator instance (solve(tau), or solve(tau, bounds) with the step's bounds, timed per
  call as in `simulate`, so its per-call timing columns stay), then, for a lane with a supply, its T200
  / rate-limit stage (sim.supply, the compiled supply_step) exactly as simulate's compiled loop does;
  the thrusters, faults, RK4 and divergence tests of all lanes stay one compiled call per step;
- "simulate": runs without numba are flown by plain `simulate` one by one.
Allocators are built once per distinct (degraded) problem and options; each lane copies the cold
workspace, so a 1,000-flight batch builds a wls table a few dozen times, not a thousand (with
per-flight calls every lane builds its own instance: its state is its own).

A flight that diverges is retired from its batch (its lane is skipped from then on) and recorded as
diverged, exactly as `simulate` records it; a failed step holds the lane's previous command.
"""

from __future__ import annotations

import functools
import math
import pickle
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..allocators.registry import allocator_name
from ..dynamics.layout import LOOP_COLS, LOOP_TACT, LOOP_TALLOC, LOOP_TDES
from ..model.scenario import Scenario
from .loop import (
    DIVERGENCE_PITCH_RAD,
    DIVERGENCE_POSITION_ERROR_M,
    Run,
    _build,
    _FlightState,
    _ResultCheck,
    _segment_vector,
    allocator_options,
    divergence_why,
    finished_run,
    simulate,
)
from .timing import calibration_ns, gc_paused

PARALLEL_MIN_LANES = 8  # fewer live lanes: the serial kernels (a parallel region costs more than it saves)
TIMING_LABEL = "batch allocation time / N"  # the step-by-step driver
TIMING_TICKS = "compiled allocator call, CPU cycle counter"  # the lane-by-lane driver
_STATUS = np.array(["solved", "max_iterations", "failed"])
_PITCH_SIN = math.sin(DIVERGENCE_PITCH_RAD)  # loop_advance's pitch test compares sin(theta)


def structure_key(scenario: Scenario) -> tuple:
    """What the flights of one batch share: (thrusters, dt, substeps, steps); every scenario has one
    (T200 thrusters, rate limits and batteries fly in lockstep with per-flight allocator calls)."""
    th = scenario.thrusters
    sim = scenario.simulation
    return (len(th.names), sim.dt, sim.substeps, sim.steps(scenario.trajectory.duration))


def group_scenarios(scenarios: Sequence[Scenario]) -> tuple[list[list[int]], list[int]]:
    """(batches of indices sharing a structure_key, in first-seen order; indices flown one by one: none)."""
    groups: dict[tuple, list[int]] = {}
    for i, sc in enumerate(scenarios):
        groups.setdefault(structure_key(sc), []).append(i)
    return list(groups.values()), []


class _AllocatorPool:
    """Allocators built once per (problem, tolerance, options): lanes with a compiled lane share the
    build (each copies the cold workspace); others get their own instance (their state is theirs)."""

    def __init__(self, allocator: str | type, share: bool = True):
        self.allocator = allocator
        self.share = share  # False: every lane its own instance (per-flight calls keep their own state)
        self.shared: dict[bytes, tuple[Any, Any, float]] = {}

    def get(self, problem, tolerance: str, options: dict) -> tuple[Any, Any, float]:
        """(allocator, LaneSpec or None, setup seconds of the build)."""
        key = pickle.dumps((problem.K, problem.H, problem.tracking_weight, problem.f_min, problem.f_max, tolerance))
        key += repr(sorted(options.items())).encode()
        hit = self.shared.get(key)
        if hit is not None:
            return hit
        alloc, setup = _build(self.allocator, problem, tolerance, options)
        lane_spec = getattr(alloc, "lane_spec", None)
        spec = lane_spec() if callable(lane_spec) else None
        if spec is not None and self.share:
            self.shared[key] = (alloc, spec, setup)
        return alloc, spec, setup


class _LaneFlight(_FlightState):
    """One lane: sim.loop's flight state, its allocator from the batch's pool."""

    def __init__(self, pool: _AllocatorPool, *args: Any):
        self.pool = pool
        super().__init__(*args)

    def _allocator_for(self, problem) -> tuple[Any, float]:
        """The pool's allocator for the segment's problem, its LaneSpec and a copy of its cold workspace."""
        alloc, self.spec, extra = self.pool.get(problem, self.tolerance, self.options)
        self.ws = None if self.spec is None else self.spec.ws.copy()
        return alloc, extra


def simulate_many(
    scenarios: Sequence[Scenario],
    allocator: str | type,
    *,
    tolerance: str | None = None,
    optimality: bool = True,
    progress: Callable[[int, int], None] | None = None,
    notes: list[str] | None = None,
    parallel: bool = True,
    **options: Any,
) -> list[Run]:
    """Fly every scenario with `allocator` in lockstep batches and return their Runs, in order: each
    equal to `simulate(scenario, allocator, tolerance=..., optimality=..., **options)` to 1e-9
    relative, except the solve time (module docstring: batch allocation time / N, under its own names).

    Scenarios that do not share a structure are grouped (one batch per group; a one-line note in
    `notes` if given, else a warning); without numba every flight is flown by `simulate`.
    `progress(k, steps)` is called every few steps of each batch; `parallel=False` keeps every batch
    on one thread (a sweep's worker processes already use every core)."""
    from ..dynamics.compiled import kernels

    scenarios = list(scenarios)
    runs: list[Run | None] = [None] * len(scenarios)
    batches, outside = group_scenarios(scenarios) if kernels() is not None else ([], list(range(len(scenarios))))
    messages = []
    if len(batches) > 1:
        messages.append(
            f"simulate_many: {len(scenarios) - len(outside)} flights in {len(batches)} lockstep batches "
            "(thruster count, dt, substeps or duration differ)"
        )
    if outside:
        messages.append(f"simulate_many: {len(outside)} flight(s) flown one by one (no numba)")
    for m in messages:
        if notes is not None:
            notes.append(m)
        else:
            warnings.warn(m, stacklevel=2)
    for i in outside:
        run = simulate(scenarios[i], allocator, tolerance=tolerance, optimality=optimality, **options)
        run.info["lockstep"] = {"path": "simulate", "batch": 1}
        runs[i] = run
    for b, idx in enumerate(batches):
        batch = _fly_batch([scenarios[i] for i in idx], allocator, tolerance, optimality, progress, parallel, options)
        for i, run in zip(idx, batch):
            run.info["lockstep"]["batch_index"] = b
            runs[i] = run
    return [r for r in runs if r is not None]


class _Batch:
    """The stacked per-lane arrays of one batch (dynamics.lockstep_kernels' layout)."""

    def __init__(self, flights: list[_LaneFlight]):
        from ..dynamics import compiled
        from ..dynamics.layout import FAULT_EFFICIENCY, FAULT_OFF, FAULT_STUCK
        from ..dynamics.loop_kernels import loop_scratch

        f0 = flights[0]
        N, n, steps = len(flights), f0.nominal.n, f0.steps
        self.flights, self.N, self.n, self.steps = flights, N, n, steps
        self.lanes = True  # compiled allocator lanes (False: per-flight solve() calls, set by _fly_batch)
        self.table, self.tool = compiled.chain_arrays()
        kinds = {"off": FAULT_OFF, "efficiency": FAULT_EFFICIENCY, "stuck": FAULT_STUCK}
        self.rows = np.zeros((N, steps, LOOP_COLS + 2 * n))
        m = max(len(f.scenario.faults) for f in flights)
        self.faults = np.zeros((N, m, 4))
        self.faults[:, :, 2] = math.inf  # padding rows never fire
        refs: dict[bytes, int] = {}
        ref_tables: list[np.ndarray] = []
        self.ref_of = np.zeros(N, dtype=np.int64)
        cp, pp, gains, bank, K, x, integral, seg = [], [], [], [], [], [], [], []
        times = np.arange(steps) * f0.dt
        for lane, f in enumerate(flights):
            sc, ctrl = f.scenario, f.controller
            f.rec.rows = self.rows[lane]
            key = pickle.dumps(sc.trajectory)
            if key not in refs:
                refs[key] = len(ref_tables)
                ref_tables.append(f.reference.table(times))
            self.ref_of[lane] = refs[key]
            cp.append(compiled.vehicle_params(ctrl.vehicle))
            pp.append(compiled.vehicle_params(sc.vehicle))
            gains.append(
                np.concatenate([np.asarray(sc.current.ned, dtype=float), ctrl.kp, ctrl.kd, ctrl.ki, [f.dt, f.substeps]])
            )
            bank.append(np.stack([f.bank.blend, f.bank.f_min, f.bank.f_max, f.bank.f_lag]).astype(float))
            for q, flt in enumerate(sc.faults):
                self.faults[lane, q] = [f.bank.index[flt.thruster], kinds[flt.kind], flt.time, flt.value]
            K.append(np.asarray(f.K, dtype=float))
            x.append(f.x)
            integral.append(np.asarray(ctrl.integral, dtype=float))
            seg.append(_segment_vector(f.segments[-1], n))
        self.refs = np.ascontiguousarray(np.stack(ref_tables))
        self.cparams, self.pparams, self.gains = np.stack(cp), np.stack(pp), np.stack(gains)
        self.bank, self.K, self.x, self.integral, self.seg = (
            np.stack(bank),
            np.stack(K),
            np.stack(x),
            np.stack(integral),
            np.stack(seg),
        )
        self.scratch = np.stack([loop_scratch(self.table) for _ in flights])
        self.info = np.zeros((N, 1))
        self.alive = np.ones(N, dtype=np.int64)
        self.codes = np.zeros(N, dtype=np.int64)
        self.stop = np.zeros(N, dtype=np.int64)  # the step at which a retired lane diverged
        self.count = np.zeros(N, dtype=np.int64)  # steps whose allocator call was made
        self.its = np.full((N, steps), -1, dtype=np.int64)
        self.status = np.zeros((N, steps), dtype=np.int64)
        self.segment = np.zeros((N, steps), dtype=np.int64)
        self.seg_index = np.zeros(N, dtype=np.int64)
        self.failed = np.zeros(N, dtype=np.int64)
        self.why = np.zeros(N, dtype=np.int64)
        self.lo, self.hi, self.slack = np.zeros((N, n)), np.ones((N, n)), np.zeros((N, n))
        self.f_out, self.f_free, self.f_prev = np.zeros((N, n)), np.zeros((N, n)), np.zeros((N, n))
        for lane in range(N):
            self.load_segment(lane)
        self.pack()

    def load_segment(self, lane: int) -> None:
        """The box, held command and segment vector of the lane's current fault segment."""
        f = self.flights[lane]
        nf = f.segments[-1].problem.n
        self.lo[lane, :nf], self.hi[lane, :nf], self.slack[lane, :nf] = f.check.f_min, f.check.f_max, f.check.slack
        self.f_prev[lane, :nf] = f.f_prev
        self.seg[lane] = _segment_vector(f.segments[-1], self.n)

    def pack(self) -> None:
        """meta / tabs / wsf / coldf from the lanes' specs and workspaces (each lane's ws becomes a view
        of wsf, so its warm-start state lives there between packs)."""
        tables: dict[int, int] = {}
        chunks, offset = [], 0
        meta = np.zeros((self.N, 12), dtype=np.int64)
        ws_chunks, cold_chunks, ws_off = [], [], 0
        for lane, f in enumerate(self.flights):
            s, ws = f.spec, f.ws
            assert s is not None and ws is not None  # set by _LaneFlight.switch or the placeholder
            if id(s.table) not in tables:
                tables[id(s.table)] = offset
                chunks.append(s.table.ravel())
                offset += s.table.size
            m, r, c = s.table.shape
            meta[lane] = [
                s.kind,
                tables[id(s.table)],
                m,
                r,
                c,
                ws_off,
                ws.shape[0],
                s.state,
                int(s.warm),
                int(s.iterations),
                int(s.signed),
                f.segments[-1].problem.n,
            ]
            ws_chunks.append(np.array(ws))
            cold_chunks.append(s.ws)
            ws_off += ws.shape[0]
        self.meta = meta
        self.tabs = np.concatenate(chunks)
        self.wsf = np.concatenate(ws_chunks)
        self.coldf = np.concatenate(cold_chunks)
        for lane, f in enumerate(self.flights):
            f.ws = self.wsf[meta[lane, 5] : meta[lane, 5] + meta[lane, 6]]


def _fly_batch(
    scenarios: list[Scenario],
    allocator: str | type,
    tolerance: str | None,
    optimality: bool,
    progress: Callable[[int, int], None] | None,
    parallel: bool,
    overrides: dict,
) -> list[Run]:
    """Fly one batch of scenarios sharing a structure; return their Runs."""
    from ..dynamics import lockstep_kernels as lk

    name = allocator_name(allocator)
    start = time.perf_counter()
    supplied = any(sc.uses_step_bounds for sc in scenarios)  # per-step bounds: per-flight calls
    pool = _AllocatorPool(allocator, share=not supplied)
    flights, settings = [], []
    for sc in scenarios:
        tol = tolerance or sc.allocation.tolerance
        opts = allocator_options(sc, name, overrides)
        flights.append(_LaneFlight(pool, sc, allocator, tol, opts, None, None))
        settings.append((tol, opts))
    lanes = not supplied and all(f.spec is not None for f in flights)
    if not lanes:  # per-lane solve() calls: placeholder specs so that the batch arrays can be laid out
        for f in flights:
            f.spec, f.ws = _placeholder(), np.zeros(1)
    B = _Batch(flights)
    B.lanes = lanes
    calibration = calibration_ns()
    clock = tick_clock() if lanes else None
    loop_start = time.perf_counter()
    with gc_paused():
        lk.lanes_prelude(
            B.table, B.tool, B.cparams, B.gains, B.integral, B.x, B.refs, B.ref_of, B.rows, B.seg, B.scratch
        )
        switches = _switch_steps(flights, B.steps, flights[0].dt)
        B.count[:] = B.steps
        if clock is not None:
            solve_ns = _fly_lane_by_lane(B, switches, parallel, progress, clock)
        else:
            solve_ns = _fly_step_by_step(B, switches, lanes, parallel, progress)
    loop_s = time.perf_counter() - loop_start
    if progress is not None:
        progress(B.steps, B.steps)
    runs = []
    for lane, f in enumerate(flights):
        rec, c = f.rec, int(B.count[lane])
        rec.count = c
        rec.solve_ns[:c] = solve_ns[lane, :c]
        rec.iterations[:c] = B.its[lane, :c]
        rec.segment[:c] = B.segment[lane, :c]
        if lanes:
            rec.status = _STATUS[B.status[lane, :c]].tolist()
            f.failed_steps = int(B.failed[lane])
            f.first_error = _ResultCheck.WHY.get(int(B.why[lane]), "")
        tol, opts = settings[lane]
        run = finished_run(
            f, name, tol, opts, calibration, optimality, "batch_solve_time_ns" if lanes else "solve_time_ns"
        )
        run.info["lockstep"] = {
            "path": "lanes" if lanes else "per-flight calls",
            "batch": B.N,
            "setup_s": round(loop_start - start, 6),  # the whole batch's, shared by its flights
            "loop_s": round(loop_s, 6),
        }
        if lanes:
            _relabel_timing(run, TIMING_TICKS if clock is not None else TIMING_LABEL)
        runs.append(run)
    return runs


def _fly_step_by_step(
    B: _Batch,
    switches: dict[int, list[int]],
    lanes: bool,
    parallel: bool,
    progress: Callable[[int, int], None] | None,
) -> np.ndarray:
    """Every step of the batch, one compiled call per step for all live lanes (allocate, then advance);
    returns the solve times (N, steps) in ns: per call for per-flight calls, else the step's allocate
    call timed as a whole / live lanes. switches: _switch_steps."""
    from ..dynamics import lockstep_kernels as lk

    steps = B.steps
    every = max(1, steps // 100)
    solve_ns = np.zeros((B.N, steps), dtype=np.int64)
    live = B.N
    perf = time.perf_counter_ns
    for k in range(steps):
        par = parallel and live >= PARALLEL_MIN_LANES
        if lanes:
            t0 = perf()
            (lk.lanes_allocate_parallel if par else lk.lanes_allocate)(
                B.meta, B.tabs, B.wsf, B.coldf, B.rows, k, B.alive, B.lo, B.hi, B.slack,
                B.f_out, B.f_free, B.f_prev, B.its, B.status, B.failed, B.why,
            )  # fmt: skip
            solve_ns[:, k] = (perf() - t0) // live
        else:
            commands = _call_lanes(B, k, solve_ns)
        B.segment[:, k] = B.seg_index
        (lk.lanes_advance_parallel if par else lk.lanes_advance)(
            B.table, B.tool, B.cparams, B.pparams, B.gains, B.integral, B.x, B.bank, B.faults, B.K,
            B.refs, B.ref_of, B.rows, B.seg, B.f_free, B.meta, k, DIVERGENCE_POSITION_ERROR_M, _PITCH_SIN,
            B.info, B.scratch, B.alive, B.codes,
        )  # fmt: skip
        if not lanes:
            for lane, f_cmd in commands:  # loop_advance recorded the produced thrust there (as in simulate)
                B.rows[lane, k, LOOP_COLS : LOOP_COLS + B.n] = f_cmd
        if int(B.alive.sum()) != live:
            B.stop[(B.alive == 0) & (B.count == steps)] = k
            _retire(B)
            live = int(B.alive.sum())
            if live == 0:
                break
        if k + 1 in switches:
            _switch(B, switches[k + 1], k + 1)
        if progress is not None and k % every == 0:
            progress(k, steps)
    return solve_ns


def _fly_lane_by_lane(
    B: _Batch,
    switches: dict[int, list[int]],
    parallel: bool,
    progress: Callable[[int, int], None] | None,
    clock: tuple[float, int],
) -> np.ndarray:
    """Every step of the batch in chunks between fault switches (and progress points): one compiled call
    per chunk runs each live lane through all its steps (dynamics.lockstep_kernels.lanes_run), so a
    lane's state stays in cache; returns each allocator call's time in ns from the cycle counter
    (ticks x ns per tick - the counter's own read overhead), clock = tick_clock(). switches: _switch_steps."""
    from ..dynamics import lockstep_kernels as lk

    steps = B.steps
    ends = sorted({*switches, *range(max(16, steps // 20), steps, max(16, steps // 20)), steps} - {0})
    ticks = np.zeros((B.N, steps), dtype=np.int64)
    k0 = 0
    for k1 in ends:
        live = int(B.alive.sum())
        if live == 0:
            break
        B.segment[:, k0:k1] = B.seg_index[:, None]
        (lk.lanes_run_parallel if parallel and live >= PARALLEL_MIN_LANES else lk.lanes_run)(
            k0, k1, B.meta, B.tabs, B.wsf, B.coldf, B.rows, B.alive, B.lo, B.hi, B.slack, B.f_out, B.f_free,
            B.f_prev, B.its, B.status, B.failed, B.why, ticks, B.table, B.tool, B.cparams, B.pparams, B.gains,
            B.integral, B.x, B.bank, B.faults, B.K, B.refs, B.ref_of, B.seg, DIVERGENCE_POSITION_ERROR_M, _PITCH_SIN,
            B.info, B.scratch, B.codes, B.stop,
        )  # fmt: skip
        if int(B.alive.sum()) != live:
            _retire(B)
        if k1 in switches:
            _switch(B, switches[k1], k1)
        if progress is not None:
            progress(k1, steps)
        k0 = k1
    ns_per_tick, overhead = clock
    return np.rint(np.maximum(ticks - overhead, 0) * ns_per_tick).astype(np.int64)


def _retire(B: _Batch) -> None:
    """Record the lanes retired since the last call (alive 0, count not yet set) as diverged at their stop step."""
    for lane in np.flatnonzero((B.alive == 0) & (B.count == B.steps)).tolist():
        k = int(B.stop[lane])
        B.count[lane] = k + 1
        B.flights[lane].diverged(k * B.flights[0].dt, divergence_why(int(B.codes[lane]), float(B.info[lane, 0])))


@functools.cache
def tick_clock() -> tuple[float, int] | None:
    """(ns per cycle-counter tick, the counter's read overhead in ticks), measured once per process
    against perf_counter_ns over 20 ms; None where the lane-by-lane driver has no usable counter
    (dynamics.lockstep_kernels.cycle_counter_available): the step-by-step driver is used there."""
    from ..dynamics import lockstep_kernels as lk

    if not lk.cycle_counter_available():
        return None
    lk.ticks_now()  # compiled / loaded before the measurement
    c0, t0 = lk.ticks_now(), time.perf_counter_ns()
    time.sleep(0.02)
    c1, t1 = lk.ticks_now(), time.perf_counter_ns()
    if c1 <= c0:
        return None
    return (t1 - t0) / (c1 - c0), int(lk.tick_overhead(1000))


def _placeholder() -> Any:
    """A lane spec that is laid out but never called (batches flown with per-lane solve() calls)."""
    from ..allocators.lanes import PINV, LaneSpec

    return LaneSpec(PINV, np.zeros((1, 1, 8)), np.zeros(1), 1, True, False, False)


def _call_lanes(B: _Batch, k: int, solve_ns: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Step k's allocator calls one lane at a time (sim.loop._FlightState.call: timed per call); a lane
    with a supply (T200, rate limit, battery) then gets the thrust its supply stage delivers, as in
    sim.loop._fly_compiled. Returns (lane, full command) of those lanes: their f_cmd columns are written
    after loop_advance, which records the delivered thrust there."""
    commands = []
    for lane in np.flatnonzero(B.alive).tolist():
        f = B.flights[lane]
        f_free = f.call(k, B.rows[lane, k, LOOP_TALLOC:LOOP_TACT].copy())
        if f.supply is not None:
            seg = f.segments[-1]
            f_cmd = seg.expand(f_free)
            f_free = f.deliver(k, f_cmd)[seg.free]
            commands.append((lane, f_cmd))
        B.f_free[lane, : f_free.shape[0]] = f_free
        solve_ns[lane, k] = f.rec.solve_ns[k]
        B.its[lane, k] = f.rec.iterations[k]
    return commands


def _switch_steps(flights: list[_LaneFlight], steps: int, dt: float) -> dict[int, list[int]]:
    """{step j: lanes whose allocator switches to a new fault segment at t = j dt} -- the steps at
    which _FlightState.switch_due(j dt) is true, one known fault switch per step at most."""
    out: dict[int, list[int]] = {}
    t = np.arange(steps) * dt
    for lane, f in enumerate(flights):
        j = 1
        for s in f.next_switch:
            hits = np.flatnonzero(t[j:] + 1e-12 >= s)
            if hits.size == 0:
                break
            j += int(hits[0])
            out.setdefault(j, []).append(lane)
            j += 1
    return out


def _switch(B: _Batch, lanes_now: list[int], j: int) -> None:
    """The lanes of `lanes_now` start their next fault segment at step j (if still flying)."""
    changed = False
    for lane in lanes_now:
        f = B.flights[lane]
        if not B.alive[lane]:
            continue
        f.switch_due(j * f.dt)  # pops the switch, as in simulate
        spec, ws = f.spec, f.ws
        f.switch(j * f.dt)
        if not B.lanes:  # per-lane solve() calls: keep the placeholder
            f.spec, f.ws = spec, ws
        B.seg_index[lane] += 1
        B.load_segment(lane)
        B.rows[lane, j, LOOP_TALLOC:LOOP_TACT] = B.rows[lane, j, LOOP_TDES:LOOP_TALLOC] - f.segments[-1].offset_wrench
        changed = True
    if changed:
        B.pack()


def _relabel_timing(run: Run, label: str) -> None:
    """A lane's solve time is not simulate's per-call time (module docstring): its own metric names (the
    timeseries column is named batch_solve_time_ns by finished_run)."""
    renamed = {}
    for key, value in run.metrics.items():
        if key.startswith("solve_time_") or key == "deadline_misses":
            key = "batch_" + key
        renamed[key] = value
    run.metrics = renamed
    run.info["lockstep"]["timing"] = label


__all__ = ["simulate_many", "group_scenarios", "structure_key", "TIMING_LABEL", "TIMING_TICKS", "tick_clock"]
