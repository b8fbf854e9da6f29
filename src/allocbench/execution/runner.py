"""Fly a scenario with a list of allocators and write the results folder (`allocbench run`).

Robustness:
- every finished allocator is on disk (atomic writes) before the next one starts; Ctrl-C keeps
  them and leaves the manifest at complete = false; `resume=True` flies only what is missing;
- `isolate=True` (the default when more than one allocator is flown) flies each allocator in its
  own worker process (allocbench.execution.isolate): a segfault or abort is recorded as `crashed` with the
  signal, a hang past `timeout` seconds as `timeout` with the limit, and the run goes on; without
  a timeout an isolated flight gets default_timeout(scenario);
- the results folder is locked for the run (results.folder_lock): a second run into it fails at
  once; results of another scenario file or of allocators not flown now are not replaced unless
  `force` (results.RunWriter), and no file the tool did not write is ever deleted;
- a scenario whose timeseries would exceed `max_timeseries_bytes` is refused before anything is
  flown or any file is touched;
- faults that take away authority in a wrench direction are written into every allocator's
  outcome message (the report's outcome table shows it);
- an allocator that raises (sys.exit included) or gives unusable answers on more than
  FAILED_STEP_SHARE of its steps is `failed` (simulation.simulate decides): its data is written
  like a `diverged` one's, but the run is not ok (the CLI exits 1);
- anything but a Ctrl-C (sim.interrupts) raised while building an allocator is its `error` outcome.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from ..allocators.base import AllocatorError
from ..model.scenario import Scenario
from ..results import ResultsError, RunWriter
from ..results.outcomes import COMPLETED, OUTCOMES
from ..sim.interrupts import from_user
from ..sim.loop import FAILED_STEP_SHARE, Run, simulate, timeseries_columns
from ..sim.timing import calibration_ns
from .pool import FLYING_BYTES_PER_VALUE

DEFAULT_MAX_TIMESERIES_BYTES = 2 * 1024**3  # 2 GiB per allocator's timeseries
EXPECTED_STEP_S = 2e-3  # a control step of the slowest built-in allocator (one-shot qpsolvers
# calls, 1.4 ms) and the loop around it, on a loaded 2-core machine
TIMEOUT_FACTOR = 20  # default timeout: this many times the expected flight time ...
MIN_TIMEOUT_S = 60.0  # ... and at least this
BYTES_PER_VALUE = 8  # float64 / int64 per cell


class RunRefused(ResultsError):
    """fly() will not start: a resource limit or an unusable setting (the CLI exits 2)."""


@dataclass
class FlightOutcome:
    """What happened to one allocator in a run."""

    allocator: str
    status: str  # one of OUTCOMES (results.outcomes)
    message: str = ""
    run: Run | None = None


@dataclass
class ScenarioResult:
    scenario: Scenario
    folder: Path
    outcomes: list[FlightOutcome] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(o.status == COMPLETED for o in self.outcomes)


def default_allocators(scenario: Scenario) -> list[str]:
    """The scenario's list, or every available built-in allocator when the file gives none, except
    the firmware mixers whose frame does not match the vehicle (left_out_allocators)."""
    from ..allocators.registry import available_allocators

    listed = scenario.allocation.allocators
    if listed:
        return list(listed)
    left = {name for name, _ in left_out_allocators(scenario)}
    return [name for name in available_allocators() if name not in left]


def left_out_allocators(scenario: Scenario) -> list[tuple[str, str]]:
    """(name, why) of each available built-in that a run without an allocator list leaves out: a
    mixer registered with extra["fits"] (the reason its frame does not match, "" when it does) on a
    vehicle not of its frame. [] when the scenario lists its allocators."""
    from ..allocators.registry import frame_mismatches
    from ..model.thrusters import allocation_problem

    if scenario.allocation.allocators:
        return []
    return frame_mismatches(allocation_problem(scenario))


def run_folder(out: Path, scenario: Scenario) -> Path:
    return Path(out) / scenario.name


# --------------------------------------------------------------------------------------------
# limits and notes decided before flying


def timeseries_bytes(scenario: Scenario) -> int:
    """Estimated size of one allocator's timeseries: rows x columns x 8 bytes (in memory, uncompressed)."""
    rows = scenario.simulation.steps(scenario.trajectory.duration)
    return rows * len(timeseries_columns(scenario.thrusters.names)) * BYTES_PER_VALUE


def default_timeout(scenario: Scenario) -> float:
    """Seconds an isolated flight may take when no timeout is given:
    max(MIN_TIMEOUT_S, TIMEOUT_FACTOR x steps x EXPECTED_STEP_S)."""
    steps = scenario.simulation.steps(scenario.trajectory.duration)
    return max(MIN_TIMEOUT_S, TIMEOUT_FACTOR * steps * EXPECTED_STEP_S)


def _size(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.3g} {unit}"
        n /= 1000
    return f"{n} bytes"


def check_resources(scenario: Scenario, max_timeseries_bytes: int | None) -> None:
    """Refuse (RunRefused) a scenario whose timeseries, or one flight's estimated peak memory (steps x
    columns x the measured bytes per value of execution.pool), would exceed the limit; None = no limit."""
    if max_timeseries_bytes is None:
        return
    need = timeseries_bytes(scenario)
    if need > max_timeseries_bytes:
        rows = scenario.simulation.steps(scenario.trajectory.duration)
        cols = len(timeseries_columns(scenario.thrusters.names))
        raise RunRefused(
            f"{scenario.name}: the timeseries would be about {_size(need)} per allocator "
            f"({rows} steps x {cols} columns x {BYTES_PER_VALUE} bytes), over the limit of "
            f"{_size(max_timeseries_bytes)}; shorten trajectory.duration, raise simulation.dt, "
            f"or raise the limit"
        )
    steps = scenario.simulation.steps(scenario.trajectory.duration)
    columns = len(timeseries_columns(scenario.thrusters.names))
    peak = steps * columns * FLYING_BYTES_PER_VALUE  # one flight in its process (execution.pool: measured)
    if peak > max_timeseries_bytes:
        raise RunRefused(
            f"{scenario.name}: a flight would need about {_size(peak)} of memory at its peak ({steps} steps x "
            f"{columns} columns x {FLYING_BYTES_PER_VALUE} bytes, measured), over the limit of "
            f"{_size(max_timeseries_bytes)}; shorten trajectory.duration, raise simulation.dt, or raise the limit"
        )


def readable_directions(K) -> list[str]:
    """The wrench directions K cannot produce, as a readable basis: Gauss-Jordan with full pivoting
    on an orthonormal basis of the left null space, so each vector leads with its own DOF
    ('pure Z', '0.085 Y + K', ...) instead of the arbitrary mixtures an SVD basis gives."""
    import numpy as np

    from ..model.thrusters import _null_left, describe_direction

    A = np.array(_null_left(np.asarray(K, dtype=float)), dtype=float)
    pivots: list[int] = []
    for r in range(A.shape[0]):
        sub = np.abs(A[r:])
        sub[:, pivots] = 0.0
        i, j = map(int, np.unravel_index(int(np.argmax(sub)), sub.shape))
        A[[r, r + i]] = A[[r + i, r]]
        A[r] /= A[r, j]
        for q in range(A.shape[0]):
            if q != r:
                A[q] -= A[q, j] * A[r]
        pivots.append(int(j))
    A[np.abs(A) < 1e-9] = 0.0
    order = np.argsort(pivots)
    return [describe_direction(A[i]) for i in order]


def authority_notes(scenario: Scenario) -> list[str]:
    """One line per fault time at which the thrusters left working lose a wrench direction
    that the intact set has (physical authority: faults unknown to the allocator count too)."""
    from ..model.thrusters import DegradedProblem, active_faults, allocation_problem, configuration_matrix

    if not scenario.faults:
        return []
    nominal = allocation_problem(scenario)
    intact = 6 - len(readable_directions(configuration_matrix(scenario)))
    notes = []
    for t in sorted({f.time for f in scenario.faults}):
        active = active_faults(scenario.faults, t, known_only=False)
        removed = sorted(
            {f.thruster for f in active if f.kind in ("off", "stuck") or (f.kind == "efficiency" and f.value == 0)},
            key=scenario.thrusters.names.index,
        )
        lost_units = ", ".join(removed) if removed else "degraded thrusters"
        if len(removed) == nominal.n:
            notes.append(f"from t = {t:g} s, with {lost_units} lost: no thruster left, rank K = 0")
            continue
        try:
            K = DegradedProblem.build(nominal, active).problem.K
        except ValueError:
            continue
        lost = readable_directions(K)
        if 6 - len(lost) < intact:
            notes.append(
                f"from t = {t:g} s, with {lost_units} lost: rank K = {6 - len(lost)}, uncontrollable: {'; '.join(lost)}"
            )
    return notes


def _with_notes(message: str, notes: list[str]) -> str:
    return "; ".join([m for m in [message] if m] + notes)


# --------------------------------------------------------------------------------------------

# Families whose flights take longest: one-shot qpsolvers calls rebuild the solver every step,
# 2-20x the wall time of any other flight of the same scenario (bench.md, manifest worker wall_s).
SLOW_FAMILIES = ("qpsolvers",)


def flight_order(names: list[str]) -> list[str]:
    """The order parallel flights start in: the slow families first (longest-first scheduling,
    so the workers finish together), otherwise as requested. Results keep the requested order."""
    from ..allocators.registry import specs

    known = specs()
    return sorted(names, key=lambda n: getattr(known.get(n), "family", None) not in SLOW_FAMILIES)


def default_jobs() -> int:
    """Cores this process may use: its CPU affinity, capped by a cgroup CPU quota (a container's
    `--cpus`; cgroup_cpu_limit). How many allocators `allocbench run` flies at once by default, and
    how many workers the test suite starts (`-n auto`)."""
    import os

    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    limit = cgroup_cpu_limit()
    return max(1, min(n, limit) if limit is not None else n)


def cgroup_cpu_limit(path: str = "/sys/fs/cgroup/cpu.max") -> int | None:
    """ceil(quota / period) of a cgroup v2 `cpu.max` file ("150000 100000" -> 2); None when there is no
    quota ("max ..."), no such file or it cannot be read."""
    try:
        quota, period = Path(path).read_text(encoding="ascii").split()[:2]
        if quota == "max":
            return None
        return max(1, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError, ZeroDivisionError):
        return None


def _flight_settings(
    scenario: Scenario,
    names: list[str],
    isolate: bool | None,
    timeout: float | None,
    jobs: int,
    start_method: str | None,
) -> tuple[bool, float | None]:
    """Check fly's isolation settings (RunRefused when they rule the run out); return (isolate, timeout)."""
    if timeout is not None and not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout >= 0):
        raise RunRefused(f"timeout must be a finite number of seconds >= 0 (0: no limit), got {timeout!r}")
    limit, timeout = timeout, (None if timeout == 0 else timeout)
    if not (isinstance(jobs, int) and jobs >= 1):
        raise RunRefused(f"jobs must be a whole number >= 1, got {jobs!r}")
    if jobs > 1 and isolate is False:
        raise RunRefused("jobs > 1 needs isolation (parallel flights run in worker processes)")
    if isolate is None:
        isolate = len(names) > 1 or timeout is not None
    if timeout is not None and not isolate:
        raise RunRefused("a timeout needs isolation (a hung solver can only be stopped in a worker process)")
    if isolate:
        from .isolate import context

        try:
            context(start_method)
        except ValueError as exc:
            raise RunRefused(str(exc)) from None
        if limit is None:
            timeout = default_timeout(scenario)
    return isolate, timeout


def _fly_isolated(
    scenario: Scenario,
    todo: list[str],
    steps: int,
    record: Callable[[FlightOutcome], None],
    jobs: int,
    tolerance: str | None,
    timeout: float | None,
    start_method: str | None,
    folder: Path,
    on_start: Callable[[str, int], None] | None,
    on_progress: Callable[[str, int, int], None] | None,
) -> None:
    """Fly the allocators `todo` in worker processes (`jobs` at once), recording each outcome as it ends."""
    from .isolate import fly_many

    flights = fly_many(
        scenario,
        flight_order(todo) if jobs > 1 else todo,
        jobs=jobs,
        tolerance=tolerance,
        timeout=timeout,
        start_method=start_method,
        log_dir=folder,
        on_start=(lambda name: on_start(name, steps)) if on_start else None,
        on_progress=on_progress,
    )
    for name, res in flights:
        record(isolated_outcome(scenario, name, res))


def _fly_in_process(
    scenario: Scenario,
    todo: list[str],
    steps: int,
    record: Callable[[FlightOutcome], None],
    tolerance: str | None,
    on_start: Callable[[str, int], None] | None,
    on_progress: Callable[[str, int, int], None] | None,
) -> None:
    """Fly the allocators `todo` one after another in this process, recording each outcome."""
    for name in todo:
        if on_start:
            on_start(name, steps)
        record(fly_here(scenario, name, tolerance, partial(on_progress, name) if on_progress else None))


def fly(
    scenario: Scenario,
    allocators: list[str] | None,
    out: Path,
    *,
    tolerance: str | None = None,
    resume: bool = False,
    force: bool = False,
    command: list[str] | None = None,
    on_start: Callable[[str, int], None] | None = None,
    on_progress: Callable[[str, int, int], None] | None = None,
    on_done: Callable[[FlightOutcome], None] | None = None,
    isolate: bool | None = None,
    timeout: float | None = None,
    jobs: int = 1,
    max_timeseries_bytes: int | None = DEFAULT_MAX_TIMESERIES_BYTES,
    start_method: str | None = None,
) -> ScenarioResult:
    """Fly `scenario` once per allocator, writing each one's results as soon as it finishes.

    isolate: fly each allocator in a worker process (None: when more than one allocator is
        requested, or when a timeout is given). jobs: how many isolated allocators fly at once
        (each in its own worker, on its own core; results are identical to jobs = 1, only the
        wall time changes). timeout: seconds per allocator flight in its worker (start-up
        excluded); None: default_timeout(scenario) for isolated flights, none in process; 0: no
        limit; a limit > 0 needs isolation. resume: fly only the allocators missing from the folder.
        force: replace the folder's results even if they are of another scenario file or of
        allocators not flown now (RunWriter). max_timeseries_bytes: refuse a scenario whose per-allocator
        timeseries estimate (steps x columns x 8 B) exceeds it (None: no limit). start_method:
        "forkserver" (default where available) or "spawn".
    Callbacks run in this thread: on_start(allocator, steps), on_progress(allocator, k, steps),
    on_done(FlightOutcome). Outcomes, the manifest and metrics.csv are in the requested order whatever
    the order the flights end in.
    Raises RunRefused (a ResultsError) before touching the folder when a limit or a setting
    rules the run out, FolderInUse when another run holds the folder, ResultsError when the folder's
    results may not be replaced. KeyboardInterrupt propagates after the manifest is closed incomplete.
    """
    names = list(allocators or default_allocators(scenario))
    isolate, timeout = _flight_settings(scenario, names, isolate, timeout, jobs, start_method)
    check_resources(scenario, max_timeseries_bytes)
    notes = authority_notes(scenario)

    folder = run_folder(out, scenario)
    from .isolate import remove_worker_logs

    writer = RunWriter(
        folder, scenario, calibration_ns(), command, resume=resume, flying=list(dict.fromkeys(names)), force=force
    )
    remove_worker_logs(folder)  # left by a run that was killed (SIGKILL runs no cleanup)
    done = writer.finished() if resume else set()
    result = ScenarioResult(scenario, folder)
    steps = scenario.simulation.steps(scenario.trajectory.duration)
    todo = [n for n in dict.fromkeys(names) if n not in done]
    if isolate:  # flights at once, at most (a resumed run keeps the largest)
        writer.manifest["jobs"] = max(int(writer.manifest.get("jobs", 1)), min(jobs, max(1, len(todo))))

    def record(outcome: FlightOutcome) -> None:
        record_outcome(writer, outcome, notes)
        result.outcomes.append(outcome)
        if on_done:
            on_done(outcome)

    complete = False
    try:
        if isolate:
            _fly_isolated(
                scenario, todo, steps, record, jobs, tolerance, timeout, start_method, folder, on_start, on_progress
            )
        else:
            _fly_in_process(scenario, todo, steps, record, tolerance, on_start, on_progress)
        complete = True
    finally:
        order = {n: i for i, n in enumerate(names)}
        result.outcomes.sort(key=lambda o: order.get(o.allocator, len(order)))
        writer.close(complete, order=names)
    return result


# --------------------------------------------------------------------------------------------
# one allocator's flight and its record: the one path of `allocbench run`, sweep cells and check --rerun


def error_text(exc: BaseException) -> str:
    """The outcome message of an allocator that raised: an AllocatorError's own text, else 'Type: text'."""
    if isinstance(exc, KeyboardInterrupt):  # a flight records one only when it was not a Ctrl-C
        return "KeyboardInterrupt: raised by the allocator (not a Ctrl-C)"
    return str(exc) if isinstance(exc, AllocatorError) else f"{type(exc).__name__}: {exc}"


def fly_here(
    scenario: Scenario, name: str, tolerance: str | None, on_progress: Callable[[int, int], None] | None = None
) -> FlightOutcome:
    """Fly one allocator in this process; anything it raises but a Ctrl-C (sys.exit too, and a
    KeyboardInterrupt the allocator raised itself: sim.interrupts) is its `error` outcome."""
    try:
        run = simulate(scenario, name, tolerance=tolerance, progress=on_progress)
    except KeyboardInterrupt as exc:
        if from_user():
            raise
        return FlightOutcome(name, "error", error_text(exc))
    except BaseException as exc:  # a broken allocator (sys.exit too) is recorded, the run goes on
        return FlightOutcome(name, "error", error_text(exc))
    return FlightOutcome(name, run.status, run.message, run)


def isolated_outcome(scenario: Scenario, name: str, res) -> FlightOutcome:
    """The FlightOutcome of an isolated flight (isolate.WorkerResult `res`): the Run re-attached to
    `scenario`, the worker's start-up and wall times in run.info["worker"]."""
    if res.status != "ok":
        return FlightOutcome(name, res.status, res.message)
    run = res.run
    run.scenario = scenario
    run.info["worker"] = {"startup_s": round(res.startup_s, 4), "wall_s": round(res.wall_s, 4)}
    return FlightOutcome(name, run.status, run.message, run)


def record_outcome(writer: RunWriter, outcome: FlightOutcome, notes: list[str]) -> None:
    """Write one allocator's outcome into the results folder: its Run (metrics, timeseries), or the
    failure of a flight that gave no data; the authority notes appended to its message."""
    if outcome.run is not None:
        outcome.run.message = outcome.message = _with_notes(outcome.run.message, notes)
        writer.add(outcome.run)
    else:
        outcome.message = _with_notes(outcome.message, notes)
        writer.add_failure(outcome.allocator, outcome.status, outcome.message)


__all__ = [
    "fly",
    "FlightOutcome",
    "ScenarioResult",
    "RunRefused",
    "default_allocators",
    "left_out_allocators",
    "run_folder",
    "timeseries_bytes",
    "check_resources",
    "default_timeout",
    "default_jobs",
    "flight_order",
    "authority_notes",
    "fly_here",
    "isolated_outcome",
    "record_outcome",
    "error_text",
    "DEFAULT_MAX_TIMESERIES_BYTES",
    "OUTCOMES",
    "FAILED_STEP_SHARE",
]
