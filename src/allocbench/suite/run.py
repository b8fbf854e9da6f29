"""run_suite: build one sweep per (scenario entry, vehicle), fly every cell of every sweep on one executor
(sweep.run's), write the sweep folders and the leaderboard."""

from __future__ import annotations

import datetime as _dt
import json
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


def _build(suite: Suite, out: Path) -> list[_Group]:
    """Write inputs/<name>.toml and inputs/<name>.sweep.toml per (entry, vehicle) and prepare each sweep."""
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
            _start_folder(group.folder, group.spec, group.cells, scenarios, resume=False)
    return groups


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
) -> SuiteResult:
    """Fly the suite file at `path` into `out` (default results/suite-<name>): `inputs/` (the scenario and
    sweep file of each (entry, vehicle)), `sweeps/<name>/` (sweep folders, as `allocbench sweep` writes
    them), `leaderboard.csv`, `leaderboard.md` and `suite.json`. `allocators` replaces the file's list.
    Raises SuiteError for an invalid suite file or option (before anything is written)."""
    from ..model.scenario import allocator_name_problem
    from ..results import atomic_write, atomic_write_text
    from ..sweep import SweepError, write_cell, write_sweep_report
    from ..sweep.run import _check_options, _fly_tasks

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
    visible = [p for p in out.iterdir() if not p.name.startswith(".")] if out.is_dir() else []
    if visible and not (out / "suite.json").exists():
        raise SuiteError([f"--out {out}: the folder exists and is not a suite folder (no suite.json); choose another"])
    command = command if command is not None else sys.argv
    groups = _build(suite, out)

    by_key: dict[str, tuple[_Group, Any]] = {}
    tasks = []
    for g in groups:
        for c in g.cells:
            key = f"{g.name}__{c.id}"  # unique over the suite (cell ids repeat from sweep to sweep)
            by_key[key] = (g, c)
            tasks.append({"cell": key, "text": c.text, "allocators": list(suite.allocators), "tolerance": None})
    done = 0
    if progress is not None:
        progress(0, len(tasks))

    def on_result(task: dict, result: dict) -> None:
        nonlocal done
        g, c = by_key[task["cell"]]
        write_cell(g.folder, c, result, command)
        done += 1
        if progress is not None:
            progress(done, len(tasks))

    notes: list[str] = []
    n_workers, wall = _fly_tasks(tasks, executor, scheduler, workers, timeout, on_result, notes)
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
    atomic_write_text(out / "suite.json", json.dumps(info | {"notes": notes}, indent=1, default=str) + "\n")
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
