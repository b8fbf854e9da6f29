"""`allocbench bench`: the open-loop benchmark, every allocator on the same sampled wrench demands."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from .common import (
    QUIET_OPTION,
    InputError,
    announce_plugins,
    app,
    check_out_folder,
    load_scenarios,
    out,
    progress_bar,
    progress_line,
    progress_lines,
)


@app.command()
def bench(
    scenario: Path = typer.Argument(..., help="Scenario TOML file (vehicle, thrusters, weights)."),
    samples: int = typer.Option(1000, "--samples", min=10, help="Random wrench demands."),
    tolerance: Optional[List[str]] = typer.Option(
        None, "--tolerance", help="Preset (repeatable); default: default and high."
    ),
    allocator: Optional[List[str]] = typer.Option(
        None, "--allocator", "-a", help="Allocator (repeatable); default: all available."
    ),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Folder for bench.csv, summary.csv, bench.md."),
    outside_share: float = typer.Option(
        0.2, "--outside-share", min=0.0, max=1.0, help="Share of demands outside the attainable set."
    ),
    smooth_steps: int = typer.Option(500, "--smooth-steps", min=0, help="Steps of the smooth (warm-start) sequence."),
    seed: int = typer.Option(0, "--seed"),
    batch: bool = typer.Option(
        False,
        "--batch",
        help="Random set: one solve_batch call per allocator that has one (throughput; the others per call).",
    ),
    max_steps: Optional[List[str]] = typer.Option(
        None,
        "--max-steps",
        metavar="PATTERN[@PRESET]=N",
        help="Cap the steps per set of matching allocators (repeatable; added to the default caps).",
    ),
    no_default_caps: bool = typer.Option(
        False, "--no-default-caps", help="Do not apply the default step caps (slow allocators)."
    ),
    quiet: bool = QUIET_OPTION,
) -> None:
    """Open-loop benchmark: every allocator on the same sampled demands, checked against the exact reference."""
    from rich.progress import TextColumn

    from ..bench import bench_scenario, parse_caps

    try:
        caps = parse_caps(max_steps or [], default_caps=not no_default_caps)
    except ValueError as exc:
        raise InputError([str(exc)]) from None

    folder = out_dir or Path("results") / f"bench-{scenario.stem}"
    check_out_folder(folder)
    load_scenarios([scenario])
    announce_plugins(allocator or [])
    progress = progress_bar(36, TextColumn("{task.completed}/{task.total}"), quiet=quiet)
    lines = progress_lines(quiet)
    with progress:
        task = progress.add_task("bench", total=None)

        def on_progress(label, done, total):
            progress.update(task, description=str(label), completed=done, total=total)
            if lines:  # one line per finished (allocator, tolerance, set) block
                progress_line(f"{label}: {done}/{total}")

        _, summary, _ = bench_scenario(
            scenario,
            samples=samples,
            tolerances=tuple(tolerance or ("default", "high")),
            allocators=allocator or None,
            out=folder,
            outside_share=outside_share,
            seed=seed,
            smooth_steps=smooth_steps,
            progress=on_progress,
            command=sys.argv,
            batch=batch,
            max_steps=caps,
        )
    out.print(_summary_table(summary, f"bench: {scenario}  →  {folder}"))


def _summary_table(summary, title: str):
    """The rich table of the bench summary: the key columns present in `summary`, one row per set."""
    from rich.table import Table

    from ..analysis.compare import fmt_number

    cols = [
        c
        for c in (
            "allocator",
            "tolerance",
            "set",
            "mode",
            "success_rate_pct",
            "correct_rate_pct",
            "time_p50_us",
            "time_p99_us",
            "time_shm_us",
            "cost_gap_rel_max",
            "thrust_error_max_N",
        )
        if c in summary.columns
    ]
    headers = {
        "success_rate_pct": "success\n%",
        "correct_rate_pct": "correct\n%",
        "time_p50_us": "p50\n[µs]",
        "time_p99_us": "p99\n[µs]",
        "time_shm_us": "shm\n[µs]",
        "cost_gap_rel_max": "cost gap\nrel max",
        "thrust_error_max_N": "|f−f*|\nmax [N]",
    }
    table = Table(title=title, title_justify="left")
    for c in cols:
        table.add_column(
            headers.get(c, c), justify="left" if c in ("allocator", "tolerance", "set", "mode") else "right"
        )
    for _, row in summary.iterrows():
        table.add_row(
            *[str(row[c]) if c in ("allocator", "tolerance", "set", "mode") else fmt_number(row[c]) for c in cols]
        )
    return table
