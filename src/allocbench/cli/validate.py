"""`allocbench validate`: check scenario and sweep files, print every problem or one summary line per file."""

from __future__ import annotations

from pathlib import Path
from typing import List

import typer

from .common import InputError, app, fmt, load_scenarios, out, sweep_problems, warn


@app.command()
def validate(
    scenarios: List[Path] = typer.Argument(..., help="Scenario or sweep TOML files."),
    plugins: bool = typer.Option(
        False,
        "--plugins",
        help="Import the plug-in allocators (module:Class) the files name and check them (module, class, options).",
    ),
) -> None:
    """Check scenario and sweep files: print every problem (exit 2) or a one-line summary per file.

    A file with a top-level `scenario` key is a sweep file: its scenario and every cell are checked."""
    import warnings

    from ..execution.plan import plugin_check
    from ..sweep import SweepError, describe, is_sweep_file, prepare
    from .examples import bundled_names

    lines, problems, notices = [], [], []
    for path in bundled_names(scenarios):
        unread = _unreadable(path)  # the size and nesting caps, before the sweep-file probe reads it
        if unread:
            problems += unread
            continue
        try:
            if is_sweep_file(path):
                spec, cells, _ = prepare(path)
                lines.append(f"{path}: ok, {describe(spec, cells)}")
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                (sc,) = load_scenarios([path])
        except SweepError as exc:
            problems += sweep_problems(exc)
            continue
        except InputError as exc:
            problems += exc.problems
            continue
        found, bad = plugin_check(sc, plugins)
        bad = _refused(sc) + bad
        if bad:
            problems += bad
            continue
        lines.append(_summary_line(path, sc, _plugin_note(found, plugins) + _vehicle_note(path)))
        notices += [f"{path}: {notice}" for notice in sc.plausibility_warnings]
    if problems:
        raise InputError(problems)
    for line in lines:
        out.print(line, highlight=False, soft_wrap=True)
    for notice in notices:
        warn(notice)


def _unreadable(path: Path) -> list[str]:
    """`<path>: why` when the file cannot be read as TOML (missing, over the size cap, not UTF-8, a syntax
    error, nested too deeply), else []."""
    from ..model.toml import ProblemsError, read_toml_file

    try:
        read_toml_file(path)
    except OSError as exc:
        return [f"{path}: cannot read file: {exc.strerror or exc}"]
    except UnicodeDecodeError as exc:
        return [f"{path}: not UTF-8 text (byte {exc.start}): a scenario is a TOML file"]
    except ProblemsError as exc:
        return [f"{path}: {p}" for p in exc.problems]
    return []


def _refused(sc) -> list[str]:
    """What `allocbench run` would refuse in the scenario before flying it (its resource limit)."""
    from ..execution.plan import resource_problems

    return [f"{sc.source_path}: {p}" for p in resource_problems([sc])]


def _summary_line(path: Path, sc, notes: str = "") -> str:
    """`<path>: ok, n thrusters, rank K, attainable ranges per DOF` (+ the uncontrollable directions), then
    `notes`, then (for thrusters with per-step bounds) a line of each thruster's range."""
    from ..model.thrusters import DOF_NAMES, summary

    s = summary(sc)
    axes = " ".join(f"{d}[{fmt(lo)},{fmt(hi)}]" for d, (lo, hi) in zip(DOF_NAMES, s["attainable"]))
    line = f"{path}: ok, {s['thrusters']} thrusters, rank K = {s['rank']}, attainable {axes} (N, N m)"
    if s["uncontrollable"]:
        line += f"; uncontrollable: {'; '.join(s['uncontrollable'])}"
    line += notes
    if sc.uses_step_bounds:
        line += "\n  thrusters: " + "; ".join(_thruster_ranges(sc))
    return line


def _thruster_ranges(sc) -> list[str]:
    """Each run of consecutive thrusters with one model and range: `T1..T8 t200 [-42.0, 54.5] N at 16.8 V`
    (a T200's range is the attainable one at the no-load supply voltage, cut by min/max_thrust)."""
    groups: list[list] = []
    for u in sc.thrusters.units:
        key = (u.model, u.min_thrust, u.max_thrust, u.rate_limit)
        if groups and groups[-1][0] == key:
            groups[-1][1].append(u.name)
        else:
            groups.append([key, [u.name]])
    out = []
    for (model, lo, hi, rate), names in groups:
        text = f"{names[0]}..{names[-1]}" if len(names) > 1 else names[0]
        text += f" {model} [{lo:.1f}, {hi:.1f}] N"
        if model == "t200":
            text += f" at {sc.supply_voltage:g} V"
        if rate > 0:
            text += f", rate limit {rate:g} N/s"
        out.append(text)
    return out


def _vehicle_note(path: Path) -> str:
    """`; vehicle file <path>` (and its base files), or "" for a scenario that holds its vehicle itself."""
    import os

    from ..model.vehicle_files import vehicle_files_of

    files = [os.path.normpath(p) for p in vehicle_files_of(path)]
    return f"; vehicle file {' <- '.join(files)}" if files else ""


def _plugin_note(found: list[str], checked: bool) -> str:
    if not found:
        return ""
    if not checked:
        return f"; plug-ins not checked: {', '.join(found)} (use --plugins)"
    return f"; plug-ins checked: {', '.join(found)}"
