"""`allocbench run`: fly scenarios once per allocator, print the table, write results and the report."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from .common import (
    EXIT_FAILED,
    EXIT_OK,
    QUIET_OPTION,
    InputError,
    announce_plugins,
    app,
    check_out_folder,
    err,
    load_scenarios,
    out,
    print_outside,
    progress_bar,
    progress_callbacks,
    progress_lines,
    tagged,
    warn,
)


@app.command()
def run(
    scenarios: List[Path] = typer.Argument(..., help="Scenario TOML files."),
    allocator: Optional[List[str]] = typer.Option(
        None, "--allocator", "-a", help="Allocator name (repeatable); default: the scenario's list."
    ),
    out_dir: Path = typer.Option(Path("results"), "--out", help="Parent folder of the run folders."),
    tolerance: Optional[str] = typer.Option(None, "--tolerance", help="default | low | mid | high"),
    resume: bool = typer.Option(False, "--resume", help="Fly only the allocators missing from the folder."),
    force: bool = typer.Option(
        False,
        "--force",
        help="Replace the folder's results even if they are of another scenario "
        "file or of allocators not flown now (files allocbench did not write "
        "are kept).",
    ),
    report: bool = typer.Option(True, "--report/--no-report", help="Write report.md and figures."),
    isolate: Optional[bool] = typer.Option(
        None,
        "--isolate/--no-isolate",
        help="Fly each allocator in its own worker process (default: on with more than one allocator).",
    ),
    timeout: Optional[float] = typer.Option(
        None,
        "--timeout",
        min=0,
        help="Seconds per isolated allocator flight (start-up not "
        "counted); default: 20x the flight time expected from the "
        "scenario's steps, at least 60 s; 0: no limit.",
    ),
    jobs: Optional[int] = typer.Option(
        None,
        "--jobs",
        "-j",
        min=1,
        help="Allocators flown at once, each in its own worker "
        "(default: the number of cores; 1 for the quietest timing).",
    ),
    quiet: bool = QUIET_OPTION,
) -> None:
    """Fly scenarios once per allocator, print the table, write results and the report."""
    from rich.progress import TextColumn, TimeRemainingColumn

    from ..execution.runner import default_allocators, run_folder
    from .examples import bundled_names

    scenarios = bundled_names(scenarios)  # a bare bundled name (no such file here): the bundled scenario
    loaded = _checked_inputs(scenarios, allocator, out_dir, tolerance)
    if jobs is None:
        from ..execution.runner import default_jobs

        jobs = default_jobs() if isolate is not False else 1
    elif jobs > 1 and isolate is False:
        raise InputError(["--jobs: flying allocators at once needs worker processes; drop --no-isolate"])
    progress = progress_bar(28, TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(), quiet=quiet)
    flight = dict(tolerance=tolerance, resume=resume, force=force, isolate=isolate, timeout=timeout, jobs=jobs)
    lines = progress_lines(quiet)  # no terminal: a line per finished flight instead of the bar
    failed = False
    sc = None
    try:
        with progress:
            for sc in loaded:
                failed |= not _fly_one(sc, allocator, out_dir, progress, flight, report, lines)
    except KeyboardInterrupt:
        if sc is None:
            raise
        from ..execution.plan import interrupted_message

        err.print(
            interrupted_message(run_folder(out_dir, sc), list(allocator or default_allocators(sc)), sys.argv),
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(130) from None
    raise typer.Exit(EXIT_FAILED if failed else EXIT_OK)


def _checked_inputs(scenarios: list[Path], allocator, out_dir: Path, tolerance: str | None) -> list:
    """The loaded scenarios, after every check of the arguments (InputError on the first failing one);
    names the plug-in modules the flights will import."""
    from ..allocators.base import TOLERANCE_PRESETS
    from ..execution.plan import distinct_name_problems, resource_problems

    if tolerance is not None and tolerance not in TOLERANCE_PRESETS:
        raise InputError(
            [f"--tolerance: unknown preset {tolerance!r}; expected one of " + ", ".join(TOLERANCE_PRESETS)]
        )
    check_out_folder(out_dir)
    loaded = load_scenarios(scenarios)
    if allocator:
        from ..model.scenario import allocator_name_problem

        bad = [p for p in (allocator_name_problem(a) for a in allocator) if p]
        if bad:
            raise InputError([f"--allocator: {p}" for p in bad])
    problems = distinct_name_problems(scenarios, loaded) + resource_problems(loaded)
    if problems:
        raise InputError(problems)
    announce_plugins(allocator or [a for sc in loaded for a in sc.allocation.allocators])
    return loaded


def _fly_one(sc, allocator, out_dir: Path, progress, flight: dict, report: bool, lines: bool) -> bool:
    """Fly one scenario into its folder, print its table, warnings and report line; False if it failed."""
    from ..analysis.report_data import flight_saturation_note
    from ..execution.runner import fly, run_folder
    from ..results import folder_lock

    if not allocator:
        say_left_out(sc)
    on_start, on_progress, on_done = progress_callbacks(progress, lines=lines)
    with folder_lock(run_folder(out_dir, sc)):
        result = fly(
            sc,
            list(allocator) if allocator else None,
            out_dir,
            command=sys.argv,
            on_start=on_start,
            on_progress=on_progress,
            on_done=on_done,
            **flight,
        )
        print_outside(progress, run_table(result))
        note = flight_saturation_note(result.outcomes)
        if note:
            warn(f"{sc.name}: {note}")
        ok = result.ok
        if report and any(o.run is not None for o in result.outcomes):
            ok &= _write_report(result.folder, flight["jobs"])
        elif report:
            err.print(f"report: none for {result.folder}: no allocator has results")
    return ok


def say_left_out(sc) -> None:
    """One warning per allocator that the run without an allocator list leaves out, with the reason."""
    from ..execution.runner import left_out_allocators

    for name, why in left_out_allocators(sc):
        warn(f"{sc.name}: {name} left out: {why}")


def _write_report(folder: Path, jobs: int) -> bool:
    """Write the run's report; print its path, or the error (False)."""
    from ..analysis.report import write_report
    from ..results import ResultsError

    try:
        err.print(f"report: {write_report(folder, jobs=min(jobs, 2))}")
    except ResultsError as exc:
        err.print(tagged("error:", "red", f"report: {exc}"), highlight=False, soft_wrap=True)
        return False
    return True


def run_table(result):
    """The table of one flown scenario: compare's terminal table (its default metrics) of this run."""
    from rich.console import Group

    from ..analysis.compare import flight_table, rich_tables

    return Group(
        *rich_tables(flight_table(result), width=out.width, title=f"{result.scenario.name}  →  {result.folder}")
    )
