"""`allocbench report`: regenerate report.md and the figures of results folders from their files alone."""

from __future__ import annotations

from pathlib import Path
from typing import List

import typer

from .common import InputError, app, out


@app.command("report")
def report_cmd(
    results: List[Path] = typer.Argument(..., help="Results folders."),
    fmt: str = typer.Option(
        "png",
        "--format",
        help="png | svg | pdf: figures as 300 dpi PNG (always, embedded in "
        "report.md), plus an SVG or PDF copy of each.",
    ),
) -> None:
    """Regenerate report.md and figures/*.png from the files of results folders alone."""
    from ..analysis.figures import FORMATS
    from ..analysis.report import write_report

    if fmt not in FORMATS:
        raise InputError([f"--format: unknown format {fmt!r}; expected one of {', '.join(FORMATS)}"])
    for folder in results:
        out.print(f"{write_report(folder, formats=(fmt,))}", highlight=False)
