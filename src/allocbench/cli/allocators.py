"""`allocbench allocators`: the allocator names, family, backend version and availability (or the
plug-in template)."""

from __future__ import annotations

import sys

import typer

from .common import EXIT_OK, app, out, tagged


@app.command()
def allocators(
    template: bool = typer.Option(
        False, "--template", help="Print a ready-to-edit plug-in allocator module instead (docs/plugins.md)."
    ),
) -> None:
    """List allocators: name, family, backend package and version, availability."""
    if template:
        from importlib.resources import files

        sys.stdout.write(files("allocbench.allocators").joinpath("template.py").read_text(encoding="utf-8"))
        raise typer.Exit(EXIT_OK)
    from rich.table import Table

    from ..allocators.registry import availability, backend_version, specs

    table = Table(title="allocators")
    for col in ("name", "family", "backend", "version", "available"):
        table.add_column(col)
    for name, spec in specs().items():
        ok, why = availability(spec)
        table.add_row(
            name,
            spec.family,
            spec.backend or "allocbench",
            backend_version(spec.backend) or "–",
            "yes" if ok else tagged("no:", "red", why),
        )
    out.print(table)
