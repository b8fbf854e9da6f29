"""run_sweep: validate, fly the cells that are not done on an executor, write sweep.json and the report."""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .cells import NOT_FLOWN_OUTCOMES, CellOutcome, _cell_outcome, cell_complete, cell_folder, write_cell
from .executors import EXECUTORS, _run_dask, _run_local
from .expand import Cell, attainable_extremes, prepare
from .report import write_sweep_report
from .spec import SWEEP_SCHEMA, SweepError, SweepSpec
from .storage import drop_timeseries


@dataclass
class SweepResult:
    name: str
    folder: Path
    cells: list[CellOutcome]
    ran: list[str]  # cells flown by this call, in completion order
    skipped: list[str]  # cells already complete (--resume)
    csv: Path
    summary_csv: Path
    markdown: Path
    figures: list[Path]
    executor: str
    workers: int | None
    wall_s: float  # executing the cells
    total_s: float  # the whole call, validation and report included
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No allocator in any cell failed to fly (error, crashed, timeout); `diverged` and `failed`
        (too many failed steps) are results."""
        return not any(s in NOT_FLOWN_OUTCOMES for c in self.cells for s in c.outcomes.values())


def _sweep_index(spec: SweepSpec, cells: list[Cell], attainable: dict[int, dict]) -> dict[str, Any]:
    return {
        "schema": SWEEP_SCHEMA,
        "name": spec.name,
        "description": spec.description,
        "sweep_file": str(spec.path),
        "sweep_sha256": spec.sha256,
        "scenario": str(spec.scenario_path),
        "allocators": list(spec.allocators),
        "seeds": list(spec.seeds),
        "baseline": spec.baseline,
        "metrics": list(spec.metrics),
        "grid": spec.grid,
        "random": {k: {"distribution": d.describe()} for k, d in spec.random.items()},
        "random_samples": spec.random_samples if spec.random else None,
        "random_seed": spec.random_seed if spec.random else None,
        "faults": [f.__dict__ | {"thrusters": list(f.thrusters) if f.thrusters else None} for f in spec.faults],
        "swept": spec.swept,
        "point_keys": spec.point_keys,
        "cells": [
            {
                "id": c.id,
                "variant": c.variant,
                "seed": c.seed,
                "sample": c.sample,
                "params": c.params,
                "scenario_sha256": c.sha256,
            }
            for c in cells
        ],
        "attainable": {str(v): a for v, a in attainable.items()},
    }


def _check_options(executor: str, scheduler: str | None, workers: int | None, timeout: float | None) -> None:
    """SweepError listing every unusable option (before the sweep file is read)."""
    problems = []
    if executor not in EXECUTORS:
        problems.append(f"--executor: unknown executor {executor!r}; expected local or dask")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        problems.append(f"--workers: expected an integer >= 1, got {workers!r}")
    if timeout is not None and not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        problems.append(f"--timeout: expected a finite number of seconds > 0, got {timeout!r}")
    if scheduler is not None and executor != "dask":
        problems.append("--scheduler is only used with --executor dask")
    if problems:
        raise SweepError(problems)


def _start_folder(
    out: Path, spec: SweepSpec, cells: list[Cell], scenarios: dict[int, Any], resume: bool
) -> dict[str, Any]:
    """Create the sweep folder (without --resume, the results of its cells/ removed: clear_cells) and write
    sweep.json; the index."""
    from ..results import atomic_write_text

    attainable: dict[int, dict] = {}
    if spec.faults:
        solved: dict = {}
        for v, sc in scenarios.items():
            attainable[v] = attainable_extremes(sc, solved)
    if not resume:
        clear_cells(out)
    out.mkdir(parents=True, exist_ok=True)
    index = _sweep_index(spec, cells, attainable)
    atomic_write_text(out / "sweep.json", json.dumps(index, indent=1, default=str) + "\n")
    return index


def clear_cells(out: Path) -> None:
    """Remove the results of every cell folder under <out>/cells (results.remove_run: the tool's own files,
    then the folders left empty); a file the tool did not write stays, and so does its folder."""
    from ..results import remove_run

    cells = out / "cells"
    if not cells.is_dir():
        return
    for folder in sorted(p for p in cells.iterdir() if p.is_dir()):
        remove_run(folder)
    with contextlib.suppress(OSError):
        cells.rmdir()


def _baseline_and_folder(spec: SweepSpec, baseline: str | None, out: str | Path | None) -> tuple[str, Path]:
    """Check --baseline and --out (SweepError); return (baseline, the sweep folder)."""
    if baseline is not None and baseline not in spec.allocators:
        raise SweepError(
            [f"--baseline: {baseline!r} is not one of the sweep's allocators ({', '.join(spec.allocators)})"],
            str(spec.path),
        )
    baseline = baseline or spec.baseline or spec.allocators[0]
    out = Path(out) if out is not None else Path("results") / f"sweep-{spec.name}"
    return baseline, out


def _check_folder(out: Path) -> None:
    """Refuse (SweepError) a folder that holds files other than the tool's dot-files and no sweep.json."""
    visible = [p for p in out.iterdir() if not p.name.startswith(".")] if out.is_dir() else []
    if visible and not (out / "sweep.json").exists():
        raise SweepError([f"--out {out}: the folder exists and is not a sweep folder (no sweep.json); choose another"])


def _fly_tasks(
    tasks: list[dict],
    executor: str,
    scheduler: str | None,
    workers: int | None,
    timeout: float | None,
    on_result: Callable[[dict, dict], None],
    notes: list[str],
    on_note: Callable[[str], None] | None = None,
) -> tuple[int, float]:
    """Fly the cells' tasks on the local pool or on Dask; return (the workers used, the wall time in s).
    Local workers (the pool's or a LocalCluster's) are capped (worker_count; the cap is a note, also given
    to on_note at once)."""
    from ..execution.runner import default_jobs

    n_workers = workers or default_jobs()
    if scheduler is None:
        n_workers, why = worker_count(workers, tasks)
        if why:
            notes.append(why)
            if on_note is not None:
                on_note(why)
    t_run = time.monotonic()
    if tasks:
        if executor == "local":
            _run_local(tasks, n_workers, timeout, on_result, notes)
        else:
            _run_dask(tasks, scheduler, None if scheduler else n_workers, timeout, on_result, notes)
    wall = time.monotonic() - t_run
    return n_workers, wall


def _task_need(task: dict) -> int:
    """A task's estimated peak memory in its worker (execution.pool.task_bytes; 0 when its size is unknown)."""
    from ..execution.pool import task_bytes

    subs = task.get("cells", [task])
    if not all("steps" in t for t in subs):
        return 0
    flights = len(subs)
    steps, columns = max(t["steps"] for t in subs), max(t["columns"] for t in subs)
    return task_bytes(flights, steps, columns, len(task["allocators"]), "cells" in task)


def worker_count(workers: int | None, tasks: list[dict]) -> tuple[int, str | None]:
    """(local workers to start, the note that says why fewer than asked): `workers` (default: the cores,
    runner.default_jobs), at most one per task, at most the cores and as many as the memory available
    holds (execution.pool.worker_cap over the largest task)."""
    from ..execution.pool import available_memory, worker_cap
    from ..execution.runner import default_jobs

    requested = workers or default_jobs()
    asked = max(1, min(requested, len(tasks)))
    need = max((_task_need(t) for t in tasks), default=0)
    n, why = worker_cap(asked, default_jobs(), need, available_memory())
    if why is None:
        return n, None
    return n, f"{'--workers ' + str(workers) if workers else 'workers'}: {n} started (capped by the {why})"


BATCH_MAX = 64  # cells per lockstep task: a 10,000-cell sweep is ~160 tasks
BATCH_BYTES = 2 * 1024**3  # a lockstep batch's estimated memory (execution.pool.task_bytes, workers' own excluded)


def batch_cells(tasks: list[dict]) -> int:
    """Cells per lockstep batch at most: BATCH_MAX, and as many as fit BATCH_BYTES (the largest cell's
    per-flight estimate, execution.pool.task_bytes; no limit when the tasks do not give their size)."""
    from ..execution.pool import WORKER_BYTES

    per_flight = max((_task_need({"cells": [t], "allocators": t["allocators"]}) for t in tasks), default=0)
    if per_flight <= WORKER_BYTES:
        return BATCH_MAX
    return max(1, min(BATCH_MAX, BATCH_BYTES // (per_flight - WORKER_BYTES)))


def lockstep_tasks(tasks: list[dict], workers: int) -> list[dict]:
    """The cells' tasks grouped into lockstep batches of at most batch_cells(tasks) cells, at least two
    batches per worker when there are enough cells (cells of one variant adjacent: they share a structure)."""
    size = max(1, min(batch_cells(tasks), math.ceil(len(tasks) / (2 * workers))))
    batches = []
    for i in range(0, len(tasks), size):
        part = tasks[i : i + size]
        batches.append(
            {
                "cell": f"batch-{part[0]['cell']}-{len(part)}",
                "cells": part,
                "allocators": part[0]["allocators"],
                "tolerance": part[0]["tolerance"],
            }
        )
    return batches


def lockstep_note(paths: dict[str, set[str]]) -> str:
    """The sweep note that says which lockstep path each allocator's flights took (docs/lockstep.md)."""
    parts = [f"{a}: {' + '.join(sorted(p))}" for a, p in paths.items()]
    return (
        "lockstep batches (" + "; ".join(parts) + "); on the lanes path solve times are the allocator calls "
        "timed in compiled code, recorded as batch_solve_time_* (--no-lockstep for per-call solve_time_*)"
    )


def _last_run(
    executor: str,
    scheduler: str | None,
    n_workers: int,
    wall: float,
    ran: list[str],
    skipped: list[str],
    timeout: float | None,
    notes: list[str],
) -> dict:
    """The sweep.json "last_run" record of this run: where and how long it flew, how many cells."""
    return {
        "executor": executor,
        "scheduler": scheduler,
        "workers": None if scheduler else n_workers,
        "wall_s": round(wall, 3),
        "cells_flown": len(ran),
        "cells_skipped": len(skipped),
        "timeout_s": timeout,
        "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "notes": notes,
    }


def flight_size(scenario) -> dict[str, int]:
    """{"steps", "columns"} of one flight of `scenario` (its timeseries: what its memory scales with)."""
    from ..sim.loop import timeseries_columns

    steps = scenario.simulation.steps(scenario.trajectory.duration)
    return {"steps": int(steps), "columns": len(timeseries_columns(scenario.thrusters.names))}


def _cell_tasks(
    todo: list[Cell],
    scenarios: dict[int, Any],
    spec: SweepSpec,
    by_id: dict[str, Cell],
    out: Path,
    command: list[str],
    executor: str,
    workers: int | None,
    timeout: float | None,
    lockstep: bool,
    notes: list[str],
) -> list[dict[str, Any]]:
    """The executors' tasks of the cells to fly: one per cell, or lockstep batches of cells (lockstep_tasks),
    whose local workers write their cells' folders themselves."""
    tasks: list[dict[str, Any]] = [
        {"cell": c.id, "text": c.text, "allocators": list(spec.allocators), "tolerance": None}
        | flight_size(scenarios[c.variant])
        for c in todo
    ]
    if lockstep and timeout is not None and len(tasks) > 1:
        notes.append("--timeout is per cell: the cells were flown one per task, not in lockstep batches")
    elif lockstep and len(tasks) > 1:
        tasks = lockstep_tasks(tasks, worker_count(workers, tasks)[0])
        if executor == "local":  # the workers write their cells' folders (in parallel, no timeseries sent back)
            for t in tasks:
                t["write"] = {"out": str(out), "command": list(command)}
                for sub in t["cells"]:
                    sub["meta"] = by_id[sub["cell"]]
    return tasks


class _CellSink:
    """The executors' on_result: writes each finished cell's folder (unless its worker did), records its
    outcome (in completion order: `ran`) and the lockstep paths of a batch, reports progress."""

    def __init__(
        self,
        out: Path,
        by_id: dict[str, Cell],
        command: list[str],
        notes: list[str],
        progress: Callable[[int, int, CellOutcome | None], None] | None,
        total: int,
    ):
        self.out, self.by_id, self.command, self.notes = out, by_id, command, notes
        self.progress, self.total = progress, total
        self.ran: list[str] = []
        self.outcomes: dict[str, CellOutcome] = {}
        self.paths: dict[str, set[str]] = {}  # allocator -> the lockstep paths its flights took

    def on_result(self, task: dict, result: dict) -> None:
        if "cells" in task:  # a lockstep batch: each of its cells in turn
            self.notes.extend(n for n in result.get("notes", []) if n not in self.notes)
            for a, p in result.get("paths", {}).items():
                self.paths.setdefault(a, set()).update(p)
            for sub, res in zip(task["cells"], result["batch"]):
                self.on_cell(sub, res)
        else:
            self.on_cell(task, result)

    def on_cell(self, task: dict, result: dict) -> None:
        cell = self.by_id[task["cell"]]
        if not result.get("written"):
            write_cell(self.out, cell, result, self.command)
        self.ran.append(cell.id)
        self.outcomes[cell.id] = _cell_outcome(self.out, cell, result=result)
        if self.progress is not None:
            self.progress(len(self.ran), self.total, self.outcomes[cell.id])


def run_sweep(
    path: str | Path,
    executor: str = "local",
    scheduler: str | None = None,
    workers: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    baseline: str | None = None,
    progress: Callable[[int, int, CellOutcome | None], None] | None = None,
    *,
    timeout: float | None = None,
    command: list[str] | None = None,
    lockstep: bool = True,
    on_note: Callable[[str], None] | None = None,
    keep_timeseries: bool = False,
) -> SweepResult:
    """Run the sweep file at `path` (module docstring) and write <out>/ (default results/sweep-<name>).

    executor: "local" (process pool of `workers`, default the cores this process may use) or "dask" (the
        cluster at `scheduler`, e.g. "tcp://10.0.0.1:8786", or a LocalCluster of `workers` processes).
        Local workers are capped at the cores and at the memory the largest task needs (worker_count);
        the cap is a note, also given at once to on_note(text).
    lockstep: fly the cells in lockstep batches (lockstep_tasks; a task is a batch of cells, each
        allocator flown over them by sim.lockstep.simulate_many, results equal to the per-cell path to
        1e-9, solve times timed in compiled code, recorded under batch_solve_time_*). False, or a
        `timeout` (which is per cell), flies one cell per task.
    baseline: the allocator of the paired differences (default: the file's `baseline`, else the
        first allocator). timeout: seconds one cell may run (None: no limit).
    keep_timeseries: keep every cell's timeseries/ (default: deleted once the cells are flown, the
        report needs only the manifests and metrics; sweep.storage).
    progress(done, total, cell): called once with (0, total, None), then after every cell flown
        (total counts the cells to fly, resumed ones excluded).
    The folder is locked while the sweep writes it (results.folder_lock): FolderInUse (a ResultsError)
    when another process holds it. Without `resume` the results of its cells are removed first
    (clear_cells: files the tool did not write stay).
    Raises SweepError (every problem, before anything runs or any file is written) for an invalid
    sweep file, invalid cells or options; KeyboardInterrupt after keeping every finished cell.
    """
    from ..results import folder_lock

    t_start = time.monotonic()
    _check_options(executor, scheduler, workers, timeout)
    spec, cells, scenarios = prepare(path)  # raises before anything runs
    baseline, out = _baseline_and_folder(spec, baseline, out)
    _check_folder(out)  # before the lock creates the folder
    how = {"executor": executor, "scheduler": scheduler, "workers": workers, "timeout": timeout}
    with folder_lock(out):  # a second sweep into `out` fails at once (FolderInUse)
        _check_folder(out)
        command = command if command is not None else sys.argv
        flown = _fly_cells(spec, cells, scenarios, out, command, how, resume, lockstep, progress, on_note)
        if not keep_timeseries:
            for c in cells:
                drop_timeseries(cell_folder(out, c.id))
        report = write_sweep_report(out, baseline=baseline)
    outcomes, ran, skipped, n_workers, wall, notes = flown
    return SweepResult(
        spec.name,
        out,
        [outcomes[c.id] for c in cells],
        ran,
        skipped,
        report["csv"],
        report["summary_csv"],
        report["markdown"],
        report["figures"],
        executor,
        None if scheduler else n_workers,
        wall,
        time.monotonic() - t_start,
        notes,
    )


def _fly_cells(
    spec: SweepSpec,
    cells: list[Cell],
    scenarios: dict[int, Any],
    out: Path,
    command: list[str],
    how: dict[str, Any],
    resume: bool,
    lockstep: bool,
    progress,
    on_note,
) -> tuple[dict[str, CellOutcome], list[str], list[str], int, float, list[str]]:
    """run_sweep once the folder is locked: start it, fly the cells not done, write sweep.json;
    (outcomes, ran, skipped, workers, wall time, notes)."""
    from ..results import atomic_write_text

    executor, scheduler, workers, timeout = how["executor"], how["scheduler"], how["workers"], how["timeout"]
    notes: list[str] = []
    if scheduler is not None and workers is not None:
        notes.append("--workers is ignored with --scheduler: the cluster has its own workers")
    index = _start_folder(out, spec, cells, scenarios, resume)
    todo = [c for c in cells if not (resume and cell_complete(out, c, spec.allocators))]
    skipped = [c.id for c in cells if c not in todo]
    by_id = {c.id: c for c in cells}
    tasks = _cell_tasks(todo, scenarios, spec, by_id, out, command, executor, workers, timeout, lockstep, notes)
    sink = _CellSink(out, by_id, command, notes, progress, len(todo))
    if progress is not None:
        progress(0, len(todo), None)
    n_workers, wall = _fly_tasks(tasks, executor, scheduler, workers, timeout, sink.on_result, notes, on_note)
    outcomes = sink.outcomes
    for c in cells:
        if c.id not in outcomes:
            outcomes[c.id] = _cell_outcome(out, c, skipped=True)
    index["last_run"] = _last_run(executor, scheduler, n_workers, wall, sink.ran, skipped, timeout, notes)
    if sink.paths:  # which lockstep path each allocator took (sweep.json; not a note: nothing went wrong)
        index["last_run"]["lockstep"] = lockstep_note(sink.paths)
    atomic_write_text(out / "sweep.json", json.dumps(index, indent=1, default=str) + "\n")
    return outcomes, sink.ran, skipped, n_workers, wall, notes
