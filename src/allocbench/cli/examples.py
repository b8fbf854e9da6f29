"""`allocbench examples`: the bundled scenarios, vehicles, sweeps and suites, listed or copied to a folder;
and the bare-name lookup of `allocbench run NAME` / `validate NAME` (a bundled scenario when no such file)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import InputError, app, note, out

examples_app = typer.Typer(
    help="The bundled scenarios, vehicles, sweeps and suites: list them, or copy them to a folder.",
    invoke_without_command=True,
    no_args_is_help=False,
)
app.add_typer(examples_app, name="examples")


@examples_app.callback()
def examples_cmd(ctx: typer.Context) -> None:
    """List the bundled examples, one line each (`allocbench examples copy DIR` writes them to a folder)."""
    if ctx.invoked_subcommand is not None:
        return
    from ..model.vehicle_files import examples

    rows = examples()
    width = max(len(rel) for rel, _ in rows)
    for rel, what in rows:
        out.print(f"{rel:<{width}}  {what}", highlight=False, soft_wrap=True, markup=False)


@examples_app.command("copy")
def copy_cmd(
    dest: Path = typer.Argument(..., help="Folder to write scenarios/, vehicles/ and suites/ into."),
    force: bool = typer.Option(False, "--force", help="Overwrite files of the same name."),
) -> None:
    """Copy every bundled example into DIR (relative paths between them kept): edit and fly them there."""
    from ..model.vehicle_files import copy_examples

    if dest.exists() and not dest.is_dir():
        raise InputError([f"DIR: {dest} is an existing file; DIR names a folder"])
    try:
        written = copy_examples(dest, force=force)
    except FileExistsError as exc:
        clash = exc.args[0]
        raise InputError(
            [f"{dest}: {len(clash)} files exist already (first: {clash[0]}); --force overwrites"]
        ) from None
    except ValueError as exc:
        why = "a symbolic link; examples copy writes only plain files and folders (remove it)"
        raise InputError([f"{link}: {why}" for link in exc.args[0]]) from None
    example = dest / "scenarios" / "bluerov2_standard_hold.toml"
    note(f"examples: {len(written)} files written to {dest} (e.g. allocbench run {example})")


def bundled_names(paths: Optional[List[Path]]) -> list[Path]:
    """`paths` with every one that is not a file here but the bare name of a bundled scenario replaced by
    the bundled file (and a note saying so)."""
    from ..model.vehicle_files import bundled_scenario

    resolved = []
    for p in paths or []:
        found = None if p.exists() else bundled_scenario(p.as_posix())
        if found is not None:
            note(f"{p}: no such file here; using the bundled scenario {found}")
        resolved.append(found or p)
    return resolved
