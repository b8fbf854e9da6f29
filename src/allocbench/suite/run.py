"""run_suite: build one sweep per (scenario entry, vehicle), fly every cell of every sweep on one executor
(sweep.run's), write the sweep folders and the leaderboard."""

from __future__ import annotations

import datetime as _dt
import math
import os
import sys
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .folder import SuiteInterrupted, previous_suite, settle, to_fly, write_index
from .leaderboard import cell_rows, failure_rows, leaderboard_markdown
from .spec import Suite, SuiteEntry, SuiteError, entry_sweep, load_suite, scenario_name


@dataclass
class SuiteResult:
    name: str
    folder: Path
    csv: Path
    markdown: Path
    scenarios: int
    failures: list[str]  # scenario groups that could not be built (reported in the leaderboard)
    wall_s: float
    notes: list[str] = field(default_factory=list)


@dataclass
class _Group:
    """One (entry, vehicle): its sweep, or why it cannot fly."""

    name: str
    vehicle: str
    folder: Path
    spec: Any = None
    cells: list = field(default_factory=list)
    problem: str | None = None


def _vehicle_ref(suite: Suite, vehicle: str, inputs: Path) -> str:
    """A bundled bare name as it is; a path (relative to the suite file) made relative to `inputs`."""
    from ..model.vehicle_files import BARE_NAME

    if BARE_NAME.fullmatch(vehicle):
        return vehicle
    return os.path.relpath((suite.path.parent / vehicle).resolve(), inputs.resolve())


def _scenario_data(entry: SuiteEntry, vehicle: str | None, ref: str | None, name: str) -> dict:
    """The entry's scenario (vehicle file merged) with its vehicle replaced by `ref` (ScenarioError)."""
    from ..model.scenario import load_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = tomllib.loads(load_scenario(entry.scenario).source_text)
    data["name"] = name
    if vehicle is not None:
        data["vehicle"] = {"file": ref}
        data.pop("thrusters", None)
        weights = data.get("allocation", {}).get("weights")
        if isinstance(weights, list) and len(set(weights)) == 1:
            del data["allocation"]["weights"]  # uniform H: the default for any number of thrusters
    return data


def _build(suite: Suite, out: Path, resume: bool) -> list[_Group]:
    """Write inputs/<name>.toml and inputs/<name>.sweep.toml per (entry, vehicle) and prepare each sweep
    (its folder started as sweep.run does: without `resume`, its cells' results removed)."""
    from ..model.scenario import ScenarioError
    from ..sweep import SweepError, dump_toml, prepare
    from ..sweep.run import _start_folder

    inputs = out / "inputs"
    inputs.mkdir(parents=True, exist_ok=True)
    groups = []
    for entry in suite.entries:
        for vehicle in entry.vehicles or (None,):
            name = scenario_name(suite, entry, vehicle)
            group = _Group(name, Path(vehicle).stem if vehicle else entry.label, out / "sweeps" / name)
            groups.append(group)
            ref = _vehicle_ref(suite, vehicle, inputs) if vehicle else None
            try:
                data = _scenario_data(entry, vehicle, ref, name)
                (inputs / f"{name}.toml").write_text(dump_toml(data), encoding="utf-8")
                sweep_path = inputs / f"{name}.sweep.toml"
                sweep_path.write_text(dump_toml(entry_sweep(suite, entry, vehicle, inputs / f"{name}.toml")))
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    group.spec, group.cells, scenarios = prepare(sweep_path)
                if vehicle is None:
                    group.vehicle = _own_vehicle(entry)
            except (ScenarioError, SweepError) as exc:
                source = f"{exc.source}: " if exc.source else ""
                group.problem = "; ".join(f"{source}{p}" for p in exc.problems)
                continue
            _start_folder(group.folder, group.spec, group.cells, scenarios, resume=resume)
    return groups


def _tasks(groups: list[_Group], allocators: tuple[str, ...], resume: bool) -> tuple[list[dict], dict, int]:
    """(the cells' executor tasks, {task key: (group, cell)}, the cells kept complete): every cell with
    every allocator, or with `resume` each cell's allocators without results (suite.folder.to_fly)."""
    from ..sweep import cell_folder

    by_key: dict[str, tuple[_Group, Any]] = {}
    tasks, problems, kept = [], [], 0
    for g in groups:
        for c in g.cells:
            names, why = to_fly(cell_folder(g.folder, c.id), c.sha256, allocators) if resume else (allocators, None)
            if why:
                problems.append(why)
            if not names:
                kept += 1
                continue
            key = f"{g.name}__{c.id}"  # unique over the suite (cell ids repeat from sweep to sweep)
            by_key[key] = (g, c)
            tasks.append({"cell": key, "text": c.text, "allocators": list(names), "tolerance": None})
    if problems:
        raise SuiteError(problems)
    return tasks, by_key, kept


def _kept(groups: list[_Group], allocators: tuple[str, ...]) -> int:
    """The cells whose folder holds results of every allocator (suite.folder.to_fly)."""
    from ..sweep import cell_folder

    return sum(not to_fly(cell_folder(g.folder, c.id), c.sha256, allocators)[0] for g in groups for c in g.cells)


def _own_vehicle(entry: SuiteEntry) -> str:
    from ..model.vehicle_files import vehicle_files_of

    files = vehicle_files_of(entry.scenario)
    return files[0].stem if files else entry.label


def run_suite(
    path: str | Path,
    out: str | Path | None = None,
    allocators: list[str] | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    workers: int | None = None,
    timeout: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    command: list[str] | None = None,
    resume: bool = False,
    force: bool = False,
    on_note: Callable[[str], None] | None = None,
) -> SuiteResult:
    """Fly the suite file at `path` into `out` (default results/suite-<name>): `inputs/` (the scenario and
    sweep file of each (entry, vehicle)), `sweeps/<name>/` (sweep folders, as `allocbench sweep` writes
    them), `leaderboard.csv`, `leaderboard.md` and `suite.json`. `allocators` replaces the file's list.
    The folder follows a run folder's rules (suite.folder): locked while flown; results of another suite
    file or of allocators not flown now replaced only with `force`; `resume` flies only the flights
    missing (an interrupted suite, or allocators added) and ranks the old and the new allocators.
    on_note(text): the worker cap's note (sweep.run.worker_count), given before the cells fly.
    Raises SuiteError for an invalid suite file, option or folder (before any cell flies), FolderInUse
    when another process holds the folder, SuiteInterrupted on Ctrl-C (every finished cell is kept)."""
    from ..model.scenario import allocator_name_problem
    from ..results import folder_lock
    from ..sweep import SweepError
    from ..sweep.run import _check_options

    suite = load_suite(path)
    if allocators:
        bad = [f"--allocator: {p}" for p in (allocator_name_problem(a) for a in allocators) if p]
        if bad:
            raise SuiteError(bad)
        suite = Suite(
            suite.name, suite.description, suite.path, suite.text, tuple(allocators), suite.seeds, suite.entries
        )
    try:
        _check_options(executor, scheduler, workers, timeout)
    except SweepError as exc:
        raise SuiteError(exc.problems) from None
    out = Path(out) if out is not None else Path("results") / f"suite-{suite.name}"
    command = command if command is not None else sys.argv
    with folder_lock(out):
        suite = settle(suite, previous_suite(out), out, resume, force)
        how = (executor, scheduler, workers, timeout)
        return _fly_suite(suite, out, resume, how, progress, command, on_note)


def _fly_suite(suite: Suite, out: Path, resume: bool, how: tuple, progress, command: list[str], on_note) -> SuiteResult:
    """run_suite once the folder is locked and the suite settled: build, index, fly, rank."""
    from ..results import atomic_write, atomic_write_text
    from ..sweep import write_cell, write_sweep_report
    from ..sweep.run import _fly_tasks

    executor, scheduler, workers, timeout = how
    if not resume:
        for name in ("leaderboard.csv", "leaderboard.md"):
            (out / name).unlink(missing_ok=True)
    groups = _build(suite, out, resume)
    tasks, by_key, kept = _tasks(groups, suite.allocators, resume)
    total = kept + len(tasks)
    groups_index = {g.name: [c.id for c in g.cells] for g in groups}  # what a resumed suite flies
    write_index(
        out,
        _info(suite, executor, scheduler, workers or 0, math.nan, command)
        | {"complete": False, "groups": groups_index},
    )
    done = 0
    if progress is not None:
        progress(0, len(tasks))

    def on_result(task: dict, result: dict) -> None:
        nonlocal done
        g, c = by_key[task["cell"]]
        write_cell(g.folder, c, result, command, resume=resume, order=list(suite.allocators))
        done += 1
        if progress is not None:
            progress(done, len(tasks))

    notes: list[str] = []
    try:
        n_workers, wall = _fly_tasks(tasks, executor, scheduler, workers, timeout, on_result, notes, on_note)
    except KeyboardInterrupt:  # what is kept is read from disk: Ctrl-C may land between a write and its count
        raise SuiteInterrupted(out, _kept(groups, suite.allocators), total) from None
    rows: list[dict] = []
    for g in groups:
        if g.problem is not None:
            rows += failure_rows(g.name, g.vehicle, g.problem, suite.allocators)
            continue
        write_sweep_report(g.folder)
        for c in g.cells:
            case = c.label() or "as given"
            rows += cell_rows(g.folder / "cells" / c.id, f"{g.spec.name}-{c.id}", g.vehicle, case, suite.allocators)
    df = pd.DataFrame(rows)
    info = _info(suite, executor, scheduler, n_workers, wall, command)
    csv = out / "leaderboard.csv"
    atomic_write(csv, lambda p: df.to_csv(p, index=False))
    md = out / "leaderboard.md"
    atomic_write_text(md, leaderboard_markdown(df, info))
    write_index(out, info | {"notes": notes, "complete": True, "groups": groups_index})
    failures = [g.name for g in groups if g.problem is not None]
    return SuiteResult(suite.name, out, csv, md, int(df["scenario"].nunique()), failures, wall, notes)


def _info(suite: Suite, executor: str, scheduler: str | None, workers: int, wall: float, command) -> dict:
    import allocbench

    from ..results import cpu_model

    return {
        "name": suite.name,
        "description": suite.description,
        "suite_file": str(suite.path),
        "suite_sha256": suite.sha256,
        "allocators": list(suite.allocators),
        "seeds": list(suite.seeds),
        "executor": executor,
        "scheduler": scheduler,
        "workers": "cluster" if scheduler else workers,
        "wall_s": round(wall, 1) if math.isfinite(wall) else wall,
        "machine": f"{cpu_model()}, {os.cpu_count()} cores",
        "version": allocbench.__version__,
        "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": " ".join(["allocbench", *[str(a) for a in command[1:]]]),
    }
