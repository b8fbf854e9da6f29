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
    announce_file_plugins,
    app,
    check_out_folder,
    err,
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
    resume: bool = typer.Option(
        False, "--resume", help="Fly only the flights missing from the folder (an interrupted suite, added allocators)."
    ),
    force: bool = typer.Option(
        False,
        "--force",
        help="Replace the folder's results even if they are of another suite file or of allocators not flown now "
        "(files allocbench did not write are kept).",
    ),
    quiet: bool = QUIET_OPTION,
) -> None:
    """Fly every scenario of a suite on every vehicle it names; write leaderboard.csv and leaderboard.md."""
    from rich.progress import MofNCompleteColumn, TimeRemainingColumn

    from ..execution.plan import kept_message
    from ..model.vehicle_files import EXAMPLES_DIR
    from ..suite import SuiteError, SuiteInterrupted, run_suite
    from .cell_lines import CellLines

    if not suite_file.exists() and (EXAMPLES_DIR / "suites" / f"{suite_file.stem}.toml").is_file():
        bundled = EXAMPLES_DIR / "suites" / f"{suite_file.stem}.toml"
        note(f"{suite_file}: no such file here; using the bundled suite {bundled}")
        suite_file = bundled
    check_out_folder(out_dir)
    announce_file_plugins(suite_file, allocator)
    progress = progress_bar(24, MofNCompleteColumn(), TimeRemainingColumn(), quiet=quiet)
    task = {"id": None}
    lines = CellLines(quiet)
    shown: list[str] = []

    def on_progress(done: int, total: int) -> None:
        if task["id"] is None:
            task["id"] = progress.add_task("cells", total=total)
        progress.update(task["id"], completed=done)
        lines.on(done, total)

    def on_note(text: str) -> None:
        shown.append(text)
        note(text)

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
                resume=resume,
                force=force,
                on_note=on_note,
            )
    except SuiteError as exc:
        raise InputError(sweep_problems(exc)) from None
    except SuiteInterrupted as exc:
        err.print(kept_message(exc.kept, exc.total, "cells", exc.folder, sys.argv), highlight=False, soft_wrap=True)
        raise typer.Exit(130) from None
    for n in result.notes:
        if n not in shown:
            note(n)
    for name in result.failures:
        note(f"{name}: cannot fly; counted as not completed in the leaderboard")
    out.print(
        f"{result.name}: {result.scenarios} scenarios flown in {result.wall_s:.1f} s -> {result.folder}",
        highlight=False,
    )
    out.print(f"{result.csv}\n{result.markdown}", highlight=False)
    raise typer.Exit(EXIT_OK)
