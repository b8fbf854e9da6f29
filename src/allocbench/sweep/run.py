"""run_sweep: validate, fly the cells that are not done on an executor, write sweep.json and the report."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shutil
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
    """Create the sweep folder (without --resume, its cells/ removed) and write sweep.json; the index."""
    from ..results import atomic_write_text

    attainable: dict[int, dict] = {}
    if spec.faults:
        solved: dict = {}
        for v, sc in scenarios.items():
            attainable[v] = attainable_extremes(sc, solved)
    if not resume and (out / "cells").exists():
        shutil.rmtree(out / "cells")
    out.mkdir(parents=True, exist_ok=True)
    index = _sweep_index(spec, cells, attainable)
    atomic_write_text(out / "sweep.json", json.dumps(index, indent=1, default=str) + "\n")
    return index


def _baseline_and_folder(spec: SweepSpec, baseline: str | None, out: str | Path | None) -> tuple[str, Path, Path]:
    """Check --baseline and --out (SweepError); return (baseline, the sweep folder, its sweep.json)."""
    if baseline is not None and baseline not in spec.allocators:
        raise SweepError(
            [f"--baseline: {baseline!r} is not one of the sweep's allocators ({', '.join(spec.allocators)})"],
            str(spec.path),
        )
    baseline = baseline or spec.baseline or spec.allocators[0]
    out = Path(out) if out is not None else Path("results") / f"sweep-{spec.name}"
    index_path = out / "sweep.json"
    if out.exists() and any(out.iterdir()) and not index_path.exists():
        raise SweepError([f"--out {out}: the folder exists and is not a sweep folder (no sweep.json); choose another"])
    return baseline, out, index_path


def _fly_tasks(
    tasks: list[dict],
    executor: str,
    scheduler: str | None,
    workers: int | None,
    timeout: float | None,
    on_result: Callable[[dict, dict], None],
    notes: list[str],
) -> tuple[int, float]:
    """Fly the cells' tasks on the local pool or on Dask; return (the workers used, the wall time in s)."""
    n_workers = workers or os.cpu_count() or 1
    if scheduler is None:
        n_workers = max(1, min(n_workers, len(tasks)))
    t_run = time.monotonic()
    if tasks:
        if executor == "local":
            _run_local(tasks, n_workers, timeout, on_result, notes)
        else:
            _run_dask(tasks, scheduler, None if scheduler else n_workers, timeout, on_result, notes)
    wall = time.monotonic() - t_run
    return n_workers, wall


BATCH_MAX = 64  # cells per lockstep task: a 10,000-cell sweep is ~160 tasks


def lockstep_tasks(tasks: list[dict], workers: int) -> list[dict]:
    """The cells' tasks grouped into lockstep batches of at most BATCH_MAX cells, at least two batches
    per worker when there are enough cells (cells of one variant adjacent: they share a structure)."""
    size = max(1, min(BATCH_MAX, math.ceil(len(tasks) / (2 * workers))))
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


def _cell_tasks(
    todo: list[Cell],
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
        {"cell": c.id, "text": c.text, "allocators": list(spec.allocators), "tolerance": None} for c in todo
    ]
    if lockstep and timeout is not None and len(tasks) > 1:
        notes.append("--timeout is per cell: the cells were flown one per task, not in lockstep batches")
    elif lockstep and len(tasks) > 1:
        tasks = lockstep_tasks(tasks, workers or os.cpu_count() or 1)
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
    keep_timeseries: bool = False,
) -> SweepResult:
    """Run the sweep file at `path` (module docstring) and write <out>/ (default results/sweep-<name>).

    executor: "local" (process pool of `workers`, default os.cpu_count()) or "dask" (the cluster at
        `scheduler`, e.g. "tcp://10.0.0.1:8786", or a LocalCluster of `workers` processes).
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
    Raises SweepError (every problem, before anything runs or any file is written) for an invalid
    sweep file, invalid cells or options; KeyboardInterrupt after keeping every finished cell.
    """
    from ..results import atomic_write_text

    t_start = time.monotonic()
    _check_options(executor, scheduler, workers, timeout)
    spec, cells, scenarios = prepare(path)  # raises before anything runs
    baseline, out, index_path = _baseline_and_folder(spec, baseline, out)
    notes: list[str] = []
    if scheduler is not None and workers is not None:
        notes.append("--workers is ignored with --scheduler: the cluster has its own workers")
    index = _start_folder(out, spec, cells, scenarios, resume)

    todo = [c for c in cells if not (resume and cell_complete(out, c, spec.allocators))]
    skipped = [c.id for c in cells if c not in todo]
    by_id = {c.id: c for c in cells}
    command = command if command is not None else sys.argv
    tasks = _cell_tasks(todo, spec, by_id, out, command, executor, workers, timeout, lockstep, notes)
    sink = _CellSink(out, by_id, command, notes, progress, len(todo))
    if progress is not None:
        progress(0, len(todo), None)
    n_workers, wall = _fly_tasks(tasks, executor, scheduler, workers, timeout, sink.on_result, notes)
    if not keep_timeseries:
        for c in cells:
            drop_timeseries(cell_folder(out, c.id))
    ran, outcomes, paths = sink.ran, sink.outcomes, sink.paths
    for c in cells:
        if c.id not in outcomes:
            outcomes[c.id] = _cell_outcome(out, c, skipped=True)
    index["last_run"] = _last_run(executor, scheduler, n_workers, wall, ran, skipped, timeout, notes)
    if paths:  # which lockstep path each allocator took (sweep.json; not a note: nothing went wrong)
        index["last_run"]["lockstep"] = lockstep_note(paths)
    atomic_write_text(index_path, json.dumps(index, indent=1, default=str) + "\n")
    report = write_sweep_report(out, baseline=baseline)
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
