"""`allocbench suite`: fly a benchmark suite (scenarios x vehicles x currents x faults) and write its leaderboard."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from .common import (
    EXECUTOR_OPTION,
    EXIT_OK,
    QUIET_OPTION,
    SCHEDULER_OPTION,
    TIMEOUT_OPTION,
    WORKERS_OPTION,
    InputError,
    app,
    check_out_folder,
    note,
    out,
    progress_bar,
    sweep_problems,
)


@app.command("suite")
def suite_cmd(
    suite_file: Path = typer.Argument(..., help="Suite TOML file (docs/suite.md), e.g. suites/standard.toml."),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Suite folder (default results/suite-<name>)."),
    allocator: Optional[List[str]] = typer.Option(
        None, "--allocator", "-a", help="Allocator name (repeatable); default: the suite file's list."
    ),
    executor: str = EXECUTOR_OPTION,
    scheduler: Optional[str] = SCHEDULER_OPTION,
    workers: Optional[int] = WORKERS_OPTION,
    timeout: Optional[float] = TIMEOUT_OPTION,
    quiet: bool = QUIET_OPTION,
) -> None:
    """Fly every scenario of a suite on every vehicle it names; write leaderboard.csv and leaderboard.md."""
    from rich.progress import MofNCompleteColumn, TimeRemainingColumn

    from ..model.vehicle_files import EXAMPLES_DIR
    from ..suite import SuiteError, run_suite

    if not suite_file.exists() and (EXAMPLES_DIR / "suites" / f"{suite_file.stem}.toml").is_file():
        bundled = EXAMPLES_DIR / "suites" / f"{suite_file.stem}.toml"
        note(f"{suite_file}: no such file here; using the bundled suite {bundled}")
        suite_file = bundled
    check_out_folder(out_dir)
    progress = progress_bar(24, MofNCompleteColumn(), TimeRemainingColumn(), quiet=quiet)
    task = {"id": None}

    def on_progress(done: int, total: int) -> None:
        if task["id"] is None:
            task["id"] = progress.add_task("cells", total=total)
        progress.update(task["id"], completed=done)

    try:
        with progress:
            result = run_suite(
                suite_file,
                out=out_dir,
                allocators=list(allocator) if allocator else None,
                executor=executor,
                scheduler=scheduler,
                workers=workers,
                timeout=timeout,
                progress=on_progress,
                command=sys.argv,
            )
    except SuiteError as exc:
        raise InputError(sweep_problems(exc)) from None
    for n in result.notes:
        note(n)
    for name in result.failures:
        note(f"{name}: cannot fly; counted as not completed in the leaderboard")
    out.print(
        f"{result.name}: {result.scenarios} scenarios flown in {result.wall_s:.1f} s -> {result.folder}",
        highlight=False,
    )
    out.print(f"{result.csv}\n{result.markdown}", highlight=False)
    raise typer.Exit(EXIT_OK)
