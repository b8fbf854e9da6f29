"""`allocbench sweep`: parameter sweeps over grids, random draws, faults and seeds, locally or on Dask."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from .common import (
    EXECUTOR_OPTION,
    EXIT_FAILED,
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
    tagged,
)


@app.command("sweep")
def sweep_cmd(
    sweep_file: Path = typer.Argument(..., help="Sweep TOML file (docs/sweeps.md)."),
    executor: str = EXECUTOR_OPTION,
    scheduler: Optional[str] = SCHEDULER_OPTION,
    workers: Optional[int] = WORKERS_OPTION,
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Sweep folder (default results/sweep-<name>)."),
    resume: bool = typer.Option(False, "--resume", help="Skip the cells whose folder is complete."),
    baseline: Optional[str] = typer.Option(
        None, "--baseline", help="Allocator of the paired differences (default: the file's, else the first)."
    ),
    timeout: Optional[float] = TIMEOUT_OPTION,
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="Validate, list the cells (id and parameters, one per line) and exit without flying or writing anything.",
    ),
    quiet: bool = QUIET_OPTION,
    no_lockstep: bool = typer.Option(
        False, "--no-lockstep", help="One cell per task (per-call solve times) instead of lockstep batches."
    ),
    keep_timeseries: bool = typer.Option(
        False,
        "--keep-timeseries",
        help="Keep every cell's per-step timeseries (default: deleted once flown; sweep.md needs only the metrics).",
    ),
) -> None:
    """Parameter sweeps over grid, random draws, faults and seeds, locally or on a Dask cluster."""
    from rich.progress import MofNCompleteColumn, TimeRemainingColumn

    from ..sweep import SweepError, describe, prepare, run_sweep
    from .cell_lines import CellLines

    if dry_run:
        try:
            spec, cells, _ = prepare(sweep_file)
        except SweepError as exc:
            raise InputError(sweep_problems(exc)) from None
        for c in cells:
            out.print(f"{c.id}  {c.label()}", highlight=False, soft_wrap=True)
        err.print(f"{sweep_file}: {describe(spec, cells)}; --dry-run: nothing flown", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_OK)

    progress = progress_bar(24, MofNCompleteColumn(), TimeRemainingColumn(), quiet=quiet)
    task = {"id": None}
    check_out_folder(out_dir)
    announce_file_plugins(sweep_file)
    lines = CellLines(quiet)
    shown: list[str] = []

    def on_note(text: str) -> None:
        shown.append(text)
        note(text)

    def on_progress(done, total, cell):
        if task["id"] is None:
            task["id"] = progress.add_task("cells", total=total)
        progress.update(task["id"], completed=done)
        lines.on(done, total)
        if cell is not None and cell.status not in ("completed",):
            bad = ", ".join(f"{a}: {o}" for a, o in cell.outcomes.items() if o != "completed")
            err.print(tagged(cell.id, "yellow", bad), highlight=False)

    try:
        with progress:
            result = run_sweep(
                sweep_file,
                executor=executor,
                scheduler=scheduler,
                workers=workers,
                out=out_dir,
                resume=resume,
                baseline=baseline,
                progress=on_progress,
                timeout=timeout,
                command=sys.argv,
                lockstep=not no_lockstep,
                on_note=on_note,
                keep_timeseries=keep_timeseries,
            )
    except SweepError as exc:
        raise InputError(sweep_problems(exc)) from None
    for n in result.notes:
        if n not in shown:
            note(n)
    out.print(
        f"{result.name}: {len(result.ran)} cells flown in {result.wall_s:.1f} s "
        f"({result.executor}), {len(result.skipped)} already complete -> {result.folder}",
        highlight=False,
    )
    out.print(f"{result.csv}\n{result.markdown}", highlight=False)
    raise typer.Exit(EXIT_OK if result.ok else EXIT_FAILED)
