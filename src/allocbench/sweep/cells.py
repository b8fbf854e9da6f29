"""One cell: flying it (in a worker, plain data in and out) and writing its results folder (in the
sweep process), and reading a cell folder back (--resume, outcomes)."""

from __future__ import annotations

import os
import platform
import socket
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..results.outcomes import MISSING, NOT_FLOWN, WITH_DATA, worst
from .expand import Cell

NOT_FLOWN_OUTCOMES = NOT_FLOWN  # the flight gave no results: the sweep exits 1


def _machine() -> dict[str, Any]:
    from ..results import cpu_model

    return {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "cpu_model": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }


def _parse(task: dict[str, Any]):
    from ..model.scenario import parse_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_scenario(task["text"], f"cell {task['cell']}")


def _record(outcome, wall_s: float) -> dict[str, Any]:
    """The plain-data record of one allocator's FlightOutcome (execution.runner) sent back from the worker."""
    record = {"allocator": outcome.allocator, "status": outcome.status, "message": outcome.message}
    run = outcome.run
    if run is not None:
        record |= {
            "metrics": dict(run.metrics),
            "timeseries": run.timeseries,
            "setup_time_s": run.setup_time_s,
            "info": dict(run.info),
            "wall_s": wall_s,
        }
    return record


def run_cell(task: dict[str, Any]) -> dict[str, Any]:
    """Fly one cell: every allocator of `task["allocators"]` on the scenario `task["text"]`, each
    through the runner's in-process flight (execution.runner.fly_here: an allocator that raises is
    its `error` outcome, the cell goes on).

    task: {"cell": id, "text": scenario TOML, "allocators": [...], "tolerance": preset or None}.
    Returns {"cell", "status": "ok", "calibration_ns", "machine", "wall_s", "runs": [...]}, each run
    {"allocator", "status", "message"} plus, for a flight, "metrics", "timeseries" (DataFrame),
    "setup_time_s", "info", "wall_s".
    """
    from ..execution.runner import fly_here
    from ..sim.timing import calibration_ns

    start = time.monotonic()
    scenario = _parse(task)
    calibration = calibration_ns()
    runs = []
    for name in task["allocators"]:
        t0 = time.monotonic()
        outcome = fly_here(scenario, name, task.get("tolerance"))
        runs.append(_record(outcome, time.monotonic() - t0))
    return {
        "cell": task["cell"],
        "status": "ok",
        "calibration_ns": calibration,
        "machine": _machine(),
        "wall_s": time.monotonic() - start,
        "runs": runs,
    }


def _cell_failure(task: dict, status: str, message: str) -> dict[str, Any]:
    return {
        "cell": task["cell"],
        "status": status,
        "message": message,
        "machine": None,
        "runs": [{"allocator": a, "status": status, "message": message} for a in task["allocators"]],
    }


def run_cell_isolated(task: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
    """run_cell with each allocator in its own worker process (execution.isolate.fly_many, the
    runner's isolated flight): a crash or hang ends only that allocator's flight (`crashed` /
    `timeout`), the others are kept."""
    from ..execution.isolate import fly_many
    from ..execution.runner import isolated_outcome
    from ..sim.timing import calibration_ns

    start = time.monotonic()
    scenario = _parse(task)
    runs = []
    for name, res in fly_many(scenario, list(task["allocators"]), tolerance=task.get("tolerance"), timeout=timeout):
        runs.append(_record(isolated_outcome(scenario, name, res), res.wall_s))
    machine = _machine()
    machine["isolated"] = True
    return {
        "cell": task["cell"],
        "status": "ok",
        "calibration_ns": calibration_ns(),
        "machine": machine,
        "wall_s": time.monotonic() - start,
        "runs": runs,
    }


def _worker_info() -> dict[str, Any]:
    """Run on every Dask worker before the sweep: imports, warms the compiled dynamics up, reports."""
    import allocbench

    from ..dynamics import warm_up

    warm_up()
    return {"allocbench": allocbench.__version__, "host": socket.gethostname(), "python": platform.python_version()}


# --------------------------------------------------------------------------------------------
# Writing and reading cell folders


def cell_folder(out: Path, cell_id: str) -> Path:
    return Path(out) / "cells" / cell_id


def _outcome(scenario, r: dict[str, Any], machine: dict | None):
    """The runner's FlightOutcome (with its Run, for a flight that gave data) of one record of run_cell;
    run.info["worker"] names the machine, process and wall time of the flight."""
    from ..execution.runner import FlightOutcome
    from ..sim.loop import Run

    if "timeseries" not in r:
        return FlightOutcome(r["allocator"], r["status"], r.get("message", ""))
    info = dict(r.get("info", {}))
    if machine:
        info["worker"] = {"host": machine["host"], "pid": machine["pid"], "wall_s": round(r.get("wall_s", 0.0), 4)}
    run = Run(
        scenario=scenario,
        allocator=r["allocator"],
        timeseries=r["timeseries"],
        metrics=r["metrics"],
        status=r["status"],
        message=r.get("message", ""),
        setup_time_s=r.get("setup_time_s", 0.0),
        info=info,
    )
    return FlightOutcome(run.allocator, run.status, run.message, run)


def write_cell(
    out: Path,
    cell: Cell,
    result: dict[str, Any],
    command: list[str] | None = None,
    scenario: Any = None,
    *,
    resume: bool = False,
    order: list[str] | None = None,
) -> Path:
    """Write one cell's results folder (results.RunWriter) from run_cell's result through the
    runner's record (execution.runner.record_outcome): authority notes appended to every outcome
    message, failures recorded in the manifest; the manifest describes the machine that flew it.
    `scenario`: the cell's parsed scenario when the caller has it (else parsed from cell.text).
    resume: add the result's allocators to those already in the folder (RunWriter's resume); order:
    the allocators' order in the manifest and metrics.csv."""
    from ..execution.runner import authority_notes, record_outcome
    from ..model.scenario import parse_scenario
    from ..results import RunWriter

    folder = cell_folder(out, cell.id)
    if scenario is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenario = parse_scenario(cell.text, str(folder / "scenario.toml"))
    notes = authority_notes(scenario)
    calibration = result.get("calibration_ns") or float("nan")
    writer = RunWriter(folder, scenario, calibration, command, resume=resume, defer=True)
    machine = result.get("machine")
    if machine:
        for key in ("cpu_model", "cpu_cores", "platform", "python", "host"):
            writer.manifest[key] = machine[key]
    writer.manifest["sweep_cell"] = {
        "id": cell.id,
        "variant": cell.variant,
        "seed": cell.seed,
        "sample": cell.sample,
        "params": cell.params,
    }
    complete = False
    try:
        for r in result["runs"]:
            record_outcome(writer, _outcome(scenario, r, machine), notes)
        complete = True
    finally:
        writer.close(complete, order=order)
    return folder


def cell_complete(out: Path, cell: Cell, allocators: Sequence[str]) -> bool:
    """Is the cell's folder complete for `allocators` (the --resume rule, module docstring; a cell whose
    timeseries the sweep did not keep needs none: sweep.storage)?"""
    from ..results import ResultsError, file_stem, read_manifest
    from .storage import timeseries_kept

    folder = cell_folder(out, cell.id)
    try:
        m = read_manifest(folder)
    except ResultsError:
        return False
    if not m.get("complete") or m.get("scenario_sha256") != cell.sha256:
        return False
    if not (folder / "metrics.csv").exists():
        return False
    for a in allocators:
        entry = m.get("allocators", {}).get(a)
        if not entry or entry.get("outcome") not in WITH_DATA:
            return False
        if timeseries_kept(m) and not (folder / "timeseries" / f"{file_stem(a)}.parquet").exists():
            return False
    return True


@dataclass
class CellOutcome:
    """What happened to one cell."""

    id: str
    params: dict[str, Any]
    seed: int
    status: str  # the worst of `outcomes` (results.outcomes.worst)
    outcomes: dict[str, str] = field(default_factory=dict)  # allocator -> outcome
    messages: dict[str, str] = field(default_factory=dict)
    skipped: bool = False  # resumed: already complete, not flown again
    host: str | None = None
    wall_s: float | None = None


def _cell_outcome(out: Path, cell: Cell, skipped: bool = False, result: dict | None = None) -> CellOutcome:
    from ..results import ResultsError, read_manifest

    try:
        allocs = read_manifest(cell_folder(out, cell.id)).get("allocators", {})
    except ResultsError:
        allocs = {}
    outcomes = {a: e.get("outcome", MISSING) for a, e in allocs.items()}
    messages = {a: e.get("message", "") for a, e in allocs.items() if e.get("message")}
    status = worst(outcomes.values())
    machine = (result or {}).get("machine") or {}
    return CellOutcome(
        cell.id,
        cell.params,
        cell.seed,
        status,
        outcomes,
        messages,
        skipped,
        machine.get("host"),
        (result or {}).get("wall_s"),
    )


# --------------------------------------------------------------------------------------------
# Lockstep batches: one task = many cells, each allocator flown over all of them by simulate_many


def run_batch(task: dict[str, Any]) -> dict[str, Any]:
    """Fly a batch of cells: for every allocator of `task["allocators"]`, all the cells' scenarios in
    lockstep (sim.lockstep.simulate_many: batches by structure, equal to the per-cell flights to 1e-9).
    If an allocator raises for some flight of the batch (its constructor on a degraded problem, say),
    that allocator is flown cell by cell instead, so each cell gets its own outcome, as in run_cell.

    task: {"cells": [run_cell tasks], "allocators": [...], "tolerance": ...}.
    Returns {"batch": [run_cell's result of each cell, in order], "notes": [...], "paths": {allocator:
    the lockstep paths its flights took}}."""
    from ..execution.runner import FlightOutcome, fly_here
    from ..sim.lockstep import simulate_many
    from ..sim.timing import calibration_ns

    start = time.monotonic()
    subs = task["cells"]
    scenarios = [_parse(sub) for sub in subs]
    calibration = calibration_ns()
    notes: list[str] = []
    per_cell: list[list[dict[str, Any]]] = [[] for _ in subs]
    paths: dict[str, list[str]] = {}
    for name in task["allocators"]:
        t0 = time.monotonic()
        try:
            runs = simulate_many(scenarios, name, tolerance=task.get("tolerance"), notes=notes, parallel=False)
        except KeyboardInterrupt:
            raise
        except BaseException:  # one flight's error must not take the batch: fly this allocator per cell
            for i, sc in enumerate(scenarios):
                t1 = time.monotonic()
                per_cell[i].append(_record(fly_here(sc, name, task.get("tolerance")), time.monotonic() - t1))
            paths[name] = ["per cell (an allocator raised in lockstep)"]
            continue
        paths[name] = sorted({r.info["lockstep"]["path"] for r in runs})
        wall = (time.monotonic() - t0) / max(1, len(runs))
        for i, run in enumerate(runs):
            per_cell[i].append(_record(FlightOutcome(name, run.status, run.message, run), wall))
    machine = _machine()
    wall_s = (time.monotonic() - start) / max(1, len(subs))
    results = []
    for sub, sc, records in zip(subs, scenarios, per_cell):
        result = {
            "cell": sub["cell"],
            "status": "ok",
            "calibration_ns": calibration,
            "machine": machine,
            "wall_s": wall_s,
            "runs": records,
        }
        if "write" in task:  # local executor: this worker writes the cell folder, only the outcome goes back
            write_cell(Path(task["write"]["out"]), sub["meta"], result, task["write"]["command"], sc)
            result = {k: v for k, v in result.items() if k != "runs"} | {"written": True}
        results.append(result)
    return {"batch": results, "notes": sorted(set(notes)), "paths": paths}


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task: a lockstep batch of cells (run_batch) or one cell (run_cell)."""
    return run_batch(task) if "cells" in task else run_cell(task)


def run_task_isolated(task: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
    """run_cell_isolated for a cell, or for every cell of a batch (the batch result shape)."""
    if "cells" not in task:
        return run_cell_isolated(task, timeout)
    return {"batch": [run_cell_isolated(sub, timeout) for sub in task["cells"]], "notes": []}


def batch_failure(task: dict, status: str, message: str) -> dict[str, Any]:
    """_cell_failure of every cell of a task (a batch's failure is each of its cells' failure)."""
    if "cells" not in task:
        return _cell_failure(task, status, message)
    return {"batch": [_cell_failure(sub, status, message) for sub in task["cells"]], "notes": []}
