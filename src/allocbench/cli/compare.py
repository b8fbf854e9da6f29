"""`allocbench compare`: allocators side by side, per scenario, then aggregated over the scenarios they
all flew."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from .common import InputError, app, err, note, out

FORMATS = ("table", "markdown", "csv", "json")


@app.command()
def compare(
    results: List[Path] = typer.Argument(..., help="Results folders (or folders of them)."),
    baseline: Optional[str] = typer.Option(
        None, "--baseline", help="Add ratios to this allocator (within each scenario)."
    ),
    metric: Optional[List[str]] = typer.Option(
        None,
        "--metric",
        "-m",
        help="Metric column (repeatable), or 'all'; default: a short set in the terminal, every metric otherwise.",
    ),
    aggregate: bool = typer.Option(
        False,
        "--aggregate",
        help="Only the table aggregated over the scenarios every allocator "
        "flew (default: per scenario, then that aggregate).",
    ),
    fmt: str = typer.Option("table", "--format", "-f", help="table | markdown | csv | json"),
) -> None:
    """Allocators side by side, per scenario, then aggregated over the scenarios they all flew."""
    from ..analysis.compare import comparison, load_runs, render, rich_tables

    if fmt not in FORMATS:
        raise InputError([f"--format: unknown format {fmt!r}; expected table, markdown, csv or json"])
    tables, agg = comparison(
        load_runs(results), metric or None, baseline, aggregate_only=aggregate, terminal=fmt == "table"
    )
    if aggregate and agg.empty:
        raise InputError([f"--aggregate: {agg.attrs['note']}"])
    if fmt == "table":
        for t in tables:
            if not t.empty:
                out.print(*rich_tables(t, width=out.width))
    elif fmt == "markdown":
        sys.stdout.write("\n".join(render(t, fmt) for t in tables if not t.empty) + "\n")
    else:
        sys.stdout.write(render(tables[0], fmt) + ("" if fmt == "csv" else "\n"))
    for t in tables:
        for n in t.attrs["notes"]:
            note(n)
    if agg is tables[-1] and (agg.empty or fmt in ("csv", "json")):  # else it is the aggregate's title
        err.print(agg.attrs["note"], highlight=False, soft_wrap=True)
