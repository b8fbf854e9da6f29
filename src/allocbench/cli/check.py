"""`allocbench check`: the CI regression gate (accuracy against tight tolerances, solve times as ratios to
the calibration kernel), on given results folders or on fresh re-flights of the baseline."""

from __future__ import annotations

import contextlib
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import List, Optional

import typer

from .common import (
    EXIT_OK,
    QUIET_OPTION,
    InputError,
    announce_plugins,
    app,
    check_out_folder,
    err,
    make_console,
    note,
    out,
    progress_bar,
    progress_callbacks,
)


@app.command("check")
def check_cmd(
    results: Optional[List[Path]] = typer.Argument(None, help="Results folders (or folders of them)."),
    baseline: Path = typer.Option(..., "--baseline", help="The baseline results folder (e.g. results/baseline)."),
    tolerances: Optional[Path] = typer.Option(None, "--tolerances", help="TOML overrides of the default tolerances."),
    rerun: bool = typer.Option(
        False, "--rerun", help="Re-fly the baseline's scenarios with its allocators, check those."
    ),
    rerun_out: Optional[Path] = typer.Option(
        None, "--out", help="With --rerun: keep the re-flown runs here (default: a temporary folder, removed)."
    ),
    allow_scenario_change: bool = typer.Option(
        False, "--allow-scenario-change", help="Compare even if a scenario file differs."
    ),
    update: bool = typer.Option(
        False,
        "--update-baseline",
        help="Make RESULTS (or, with --rerun, fresh runs) the new baseline; print what changed.",
    ),
    retries: int = typer.Option(
        2,
        "--retries",
        min=0,
        help="With --rerun: re-fly an allocator whose median time regressed up "
        "to N more times; it fails only if it regresses every time.",
    ),
    only_present: bool = typer.Option(
        False,
        "--only-present",
        help="Check just the baseline allocators and scenarios present in RESULTS (say which were skipped).",
    ),
    show_all: bool = typer.Option(False, "--all", help="Also list every value within tolerance."),
    markdown: Optional[Path] = typer.Option(
        None, "--markdown", help="Append the report as Markdown to this file (e.g. $GITHUB_STEP_SUMMARY)."
    ),
    jobs: int = typer.Option(
        1,
        "--jobs",
        "-j",
        min=1,
        help="With --rerun: allocators re-flown at once (default 1: the "
        "quietest timing; the gate compares timing ratios).",
    ),
    quiet: bool = QUIET_OPTION,
) -> None:
    """CI regression gate: accuracy against tight tolerances, solve times as ratios to the calibration.

    Exit 0 when every value holds, 1 on any regression, 2 on unusable input.
    """
    from ..check import check, confirm_timing, load_tolerances

    _check_arguments(results, rerun, rerun_out, only_present)
    tol = load_tolerances(tolerances)
    # CI logs are not terminals: rich would wrap the table at 80 columns.
    console = out if out.is_terminal else make_console(width=200)
    progress = None
    with _rerun_folder(rerun, rerun_out) as folder:
        try:
            if rerun:
                progress, callbacks = _rerun_progress(quiet, jobs)
                results = _rerun(baseline, folder, rerun_out, progress, callbacks)
            assert results is not None  # _check_arguments: RESULTS were given, or --rerun re-flew them
            if update:
                if progress is not None:
                    progress.stop()
                _update(console, results, baseline, tol)
                raise typer.Exit(EXIT_OK)
            report = check(
                results, baseline, tol, allow_scenario_change=allow_scenario_change, only_present=only_present
            )
            if rerun and retries and report.regressions:
                report = confirm_timing(report, baseline, folder, retries=retries, **callbacks)
        finally:
            if progress is not None:
                progress.stop()
    _print_report(console, report, show_all, markdown)
    raise typer.Exit(report.exit_code)


def _check_arguments(results, rerun: bool, rerun_out: Path | None, only_present: bool) -> None:
    """InputError for arguments that do not go together."""
    if rerun and results:
        raise InputError(["give RESULTS or --rerun, not both"])
    if not rerun and not results:
        raise InputError(["nothing to check: give RESULTS folders, or --rerun to re-fly the baseline"])
    if rerun_out is not None and not rerun:
        raise InputError(["--out is only used with --rerun"])
    check_out_folder(rerun_out)
    if only_present and rerun:
        raise InputError(["--only-present is only used with RESULTS (--rerun re-flies every baseline allocator)"])


@contextlib.contextmanager
def _rerun_folder(rerun: bool, rerun_out: Path | None) -> Iterator[Path]:
    """Where --rerun re-flies: --out, else a temporary folder removed at the end. Without --rerun
    nothing is made and the folder is unused (Path())."""
    if rerun and rerun_out is None:
        tmp = tempfile.mkdtemp(prefix="allocbench-check-")
        try:
            yield Path(tmp)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    else:
        yield rerun_out if rerun_out is not None else Path()


def _rerun_progress(quiet: bool, jobs: int):
    """The progress bar of the re-flights and the keyword arguments of rerun_baseline / confirm_timing."""
    from rich.progress import TextColumn, TimeRemainingColumn

    progress = progress_bar(32, TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(), quiet=quiet)
    on_start, on_progress, on_done = progress_callbacks(progress)
    return progress, dict(command=sys.argv, on_start=on_start, on_progress=on_progress, on_done=on_done, jobs=jobs)


def _rerun(baseline: Path, folder: Path, rerun_out: Path | None, progress, callbacks: dict):
    """Re-fly the baseline into `folder`; returns the re-flown results folders."""
    from ..analysis.compare import _expand
    from ..check import rerun_baseline
    from ..results import read_manifest

    announce_plugins([a for f in _expand(baseline) for a in read_manifest(f)["allocators"]])
    progress.start()
    results = rerun_baseline(baseline, folder, **callbacks)
    if rerun_out is not None:
        err.print(f"re-flown runs: {rerun_out}")
    return results


def _update(console, results, baseline: Path, tol) -> None:
    """Make `results` the new baseline; print what changed."""
    from ..check import rich_table, update_baseline

    upd = update_baseline(results, baseline, tol)
    if upd.diff is not None:
        changes = upd.changes()
        if changes:
            console.print(
                rich_table(
                    changes,
                    f"changes to the baseline {baseline} (accuracy: every value "
                    "not bit-identical; timing: beyond tolerance)",
                    status=True,
                )
            )
        else:
            console.print("no metric changed (timing within tolerance)")
        for sc, a in upd.added_allocators:
            console.print(f"new allocator in the baseline: {sc}: {a}", highlight=False)
        for n in upd.diff.notes:
            note(n)
    for sc in upd.added:
        console.print(f"added scenario: {sc}", highlight=False)
    for sc in upd.kept:
        console.print(f"kept (no new run given): {sc}", highlight=False)
    console.print(f"baseline updated: {', '.join(map(str, upd.written))}", highlight=False)


def _print_report(console, report, show_all: bool, markdown: Path | None) -> None:
    """The findings' tables, the notes, the Markdown copy and the summary line."""
    from ..check import markdown_report, report_sections, rich_table

    for title, style, findings in report_sections(report, show_all):
        console.print(rich_table(findings, title, style))
    for n in report.notes:
        note(n)
    if markdown is not None:
        with open(markdown, "a", encoding="utf-8") as fh:
            fh.write(markdown_report(report, show_all) + "\n")
    style = "bold red" if report.regressions else "bold green"
    console.print(report.summary(), style=style, highlight=False)
