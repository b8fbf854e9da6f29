"""The suite file (TOML, schema 1): which scenarios on which vehicles, which allocators; validated at once
(every problem as SuiteError, one line each)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..model.toml import MISSING, ProblemsError, Table, folder_name_problem, parse_toml, read_header, read_text_capped

SUITE_SCHEMA = 1


class SuiteError(ProblemsError):
    """An invalid suite file or option: `problems` lists every problem (the CLI exits 2)."""


@dataclass(frozen=True)
class SuiteEntry:
    """One `[[scenarios]]` entry: a base scenario flown on each of `vehicles` as a sweep (grid x faults)."""

    label: str  # names the entry in scenario names (default: the scenario file's stem)
    scenario: Path
    vehicles: tuple[str, ...]  # bare bundled names or paths relative to the suite file; () = the scenario's own
    grid: dict[str, list] = field(default_factory=dict)
    faults: list[dict] = field(default_factory=list)


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    path: Path
    text: str
    allocators: tuple[str, ...]
    seeds: tuple[int, ...]
    entries: tuple[SuiteEntry, ...]

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


def _strings(t: Table, key: str, required: bool = False) -> list[str] | None:
    value = t.raw(key, required)
    if value is MISSING:
        return None
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        t.error(key, "expected a non-empty array of strings")
        return None
    if len(set(value)) != len(value):
        t.error(key, "lists a name twice")
        return None
    return value


def _entry(t: Table, base: Path, labels: set[str]) -> SuiteEntry | None:
    n = len(t.problems)
    rel = t.string("scenario", required=True)
    path = None
    if rel is not None:
        path = base / rel
        if not path.is_file():
            t.error("scenario", f"scenario file {path} not found")
    label = t.string("name", Path(rel).stem if rel else "")
    why = folder_name_problem(label) if label else None
    if why:  # it names the entry's inputs files and sweep folders
        t.error("name", why)
    if label in labels:
        t.error("name", f"two entries are named {label!r} (give each a distinct `name`)")
    labels.add(label)
    vehicles = _strings(t, "vehicles") or []
    grid = t.raw("grid")
    if grid is not MISSING and not isinstance(grid, dict):
        t.error("grid", "expected a table of dotted scenario keys and value lists (as a sweep's [grid])")
    faults = t.raw("faults")
    if faults is not MISSING and not (isinstance(faults, list) and all(isinstance(f, dict) for f in faults)):
        t.error("faults", "expected an array of tables ([[scenarios.faults]], as a sweep's [[faults]])")
    t.finish()
    if len(t.problems) > n or path is None:
        return None
    return SuiteEntry(
        label,
        path,
        tuple(vehicles),
        {} if grid is MISSING else dict(grid),
        [] if faults is MISSING else list(faults),
    )


def parse_suite(text: str, path: Path) -> Suite:
    """Validate a suite file's text (SuiteError listing every problem). The sweeps it makes are validated
    when they are built (a scenario that cannot fly is a failure in the leaderboard, not an error here)."""
    from ..model.scenario import allocator_name_problem

    data = parse_toml(text, str(path), SuiteError)
    problems: list[str] = []
    top = Table(data, "", problems)
    name, _ = read_header(top, SUITE_SCHEMA, "suite ")
    description = top.string("description", "")
    allocators = _strings(top, "allocators", required=True) or []
    for i, a in enumerate(allocators):
        why = allocator_name_problem(a)
        if why:
            top.error(f"allocators[{i}]", why)
    seeds = top.raw("seeds")
    if seeds is MISSING:
        seeds = [0]
    elif not (isinstance(seeds, list) and seeds and all(type(s) is int and s >= 0 for s in seeds)):
        top.error("seeds", "expected a non-empty array of integers >= 0")
        seeds = [0]
    labels: set[str] = set()
    entries = [_entry(t, path.parent, labels) for t in top.tables("scenarios", required=True)]
    top.finish()
    if name is not None:
        problems += name_collisions(name, entries)
    if problems:
        raise SuiteError(problems, str(path))
    assert name is not None
    return Suite(
        name, description, path, text, tuple(allocators), tuple(seeds), tuple(e for e in entries if e is not None)
    )


def load_suite(path: str | Path) -> Suite:
    path = Path(path)
    try:
        text = read_text_capped(path)
    except OSError as exc:
        raise SuiteError([f"cannot read file: {exc.strerror}"], str(path)) from None
    except UnicodeDecodeError as exc:
        raise SuiteError([f"not UTF-8 text (byte {exc.start}): a suite is a TOML file"], str(path)) from None
    return parse_suite(text, path)


def entry_sweep(suite: Suite, entry: SuiteEntry, vehicle: str | None, scenario_file: Path) -> dict[str, Any]:
    """The sweep-file dict that flies `entry` on one vehicle (its scenario written at `scenario_file`)."""
    data: dict[str, Any] = {
        "schema": 1,
        "name": scenario_name(suite, entry, vehicle),
        "description": f"suite {suite.name}: {entry.label} on {vehicle or 'its own vehicle'}",
        "scenario": scenario_file.name,
        "allocators": list(suite.allocators),
        "seeds": list(suite.seeds),
        "metrics": ["position_rmse_m", "energy_electrical_J", "solve_time_p50_us", "solve_time_p99_us"],
    }
    if entry.grid:
        data["grid"] = entry.grid
    if entry.faults:
        data["faults"] = entry.faults
    return data


def scenario_name(suite: Suite, entry: SuiteEntry, vehicle: str | None) -> str:
    """'<suite>-<entry>[-<vehicle file stem>]': names the inputs files and the sweep folder."""
    return _name(suite.name, entry.label, vehicle)


def name_collisions(suite_name: str, entries: list[SuiteEntry | None]) -> list[str]:
    """One problem per (entry, vehicle) whose scenario name (scenario_name) an earlier one already has:
    both would write one inputs file and one sweep folder (two vehicle files of one stem in different
    folders; entry `a` on vehicle `b-x` and entry `a-b` on vehicle `x`)."""
    seen: dict[str, str] = {}
    problems = []
    for i, entry in enumerate(entries):
        if entry is None:
            continue
        for j, vehicle in enumerate(entry.vehicles or (None,)):
            key = f"scenarios[{i}]" + (f".vehicles[{j}]" if vehicle is not None else "")
            what = f"entry {entry.label!r}" + (f" on vehicle {vehicle!r}" if vehicle else "")
            name = _name(suite_name, entry.label, vehicle)
            if name in seen:
                problems.append(
                    f"{key}: {what} makes the scenario {name!r}, as {seen[name]} does (both would write one "
                    "inputs file and one sweep folder); give one entry another `name` or rename one vehicle file"
                )
            who = f"{key} ({what})"
            seen.setdefault(name, who)
    return problems


def _name(suite_name: str, label: str, vehicle: str | None) -> str:
    return f"{suite_name}-{label}" + (f"-{Path(vehicle).stem}" if vehicle else "")
