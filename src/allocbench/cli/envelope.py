"""`allocbench envelope`: attainable-wrench envelopes projected on planes of two DOFs (paper Fig. 2)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import InputError, app, check_out_folder, err, fmt, load_scenarios, out


@app.command()
def envelope(
    scenario: Path = typer.Argument(..., help="Scenario TOML file."),
    planes: str = typer.Option("X-Y,X-N,Z-M,Z-K", "--planes", help="Comma-separated DOF pairs."),
    out_file: Optional[Path] = typer.Option(
        None, "--out", help="Figure file: .png, .svg or .pdf (default: <name>-envelope.png)."
    ),
    slices: bool = typer.Option(False, "--slices", help="Also compute slices (other DOFs held at 0)."),
    directions: int = typer.Option(72, "--directions", min=8, help="LP directions per slice."),
) -> None:
    """Attainable-wrench envelopes {K f : f_min <= f <= f_max} projected on planes (paper Fig. 2)."""
    from rich.table import Table

    from ..analysis.envelope import envelopes, figure_format_problem, parse_planes, plot_envelopes, summary_rows

    try:
        chosen = parse_planes(planes)
    except ValueError as exc:
        raise InputError([f"--planes: {line}" for line in str(exc).splitlines()]) from None
    if out_file is not None:
        if figure_format_problem(out_file):
            raise InputError([f"--out: {figure_format_problem(out_file)}"])
        check_out_folder(out_file.parent)
    (sc,) = load_scenarios([scenario])
    result = envelopes(sc, planes=chosen, slices=slices, directions=directions)
    path = plot_envelopes(result, out_file or Path(f"{sc.name}-envelope.png"))
    table = Table(title=f"attainable wrench envelopes: {sc.name}", title_justify="left")
    for col in ("plane", "1st axis range", "2nd axis range", "area", "unit", "slice area", "degraded/nominal"):
        table.add_column(col, justify="right")
    for r in summary_rows(result):
        (a0, a1), (b0, b1) = r["nominal_extent"]
        table.add_row(
            r["plane"],
            f"{fmt(a0)}…{fmt(a1)}",
            f"{fmt(b0)}…{fmt(b1)}",
            fmt(r["nominal_area"]),
            r["area_unit"],
            fmt(r["slice_area"]),
            fmt(r["area_ratio"]),
        )
    out.print(table)
    err.print(f"figure: {path}")
