"""What may happen to results already in a folder: whether they may be replaced (the refusal that names
--resume and --force) and removing the tool's own files of a run folder, never another file."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any


def replacing_problem(
    what: str, kind: str, old_sha: Any, new_sha: str, old_names: list[str], flying: list[str]
) -> str | None:
    """Why results already in a folder (`what`, e.g. "results folder X") may not be replaced without
    --resume or --force: they are of another `kind` of input (its sha256) or of names not flown now."""
    if old_sha != new_sha:
        return (
            f"{what} holds results of another {kind} (sha256 {str(old_sha)[:12]}, this one {new_sha[:12]}); "
            "--resume cannot add to them: replace them with --force or choose another --out"
        )
    others = [n for n in old_names if n not in flying]
    if others:
        return (
            f"{what} holds results of allocators not flown now ({', '.join(others)}); "
            "add to them with --resume or replace them with --force"
        )
    return None


def clear_run_files(folder: Path, allocators: list[str]) -> None:
    """Remove a run folder's files that the tool writes (manifest, metrics.csv, report.md, the figures of
    report.FIGURES, the timeseries of `allocators`); every other file is kept."""
    from ..analysis.figures import FIGURES
    from . import file_stem

    names = ["manifest.json", "metrics.csv", "report.md"]
    names += [f"timeseries/{file_stem(a)}.parquet" for a in allocators]
    names += [f"figures/{key}.png" for key, _, _ in FIGURES]
    for name in names:
        (Path(folder) / name).unlink(missing_ok=True)


def remove_run(folder: Path) -> None:
    """Remove a run folder's results (clear_run_files of the allocators its manifest lists, its
    scenario.toml and its dot-files but the lock: the tool's bookkeeping), then the folders left empty; a
    file the tool did not write stays, with its folders, and so does a manifest without allocators (the
    folder stays one the tool may write into: RunWriter never writes into a folder of other files alone)."""
    import json

    from . import LOCK_FILE, ResultsError, _foreign_files, atomic_write_text, read_manifest

    folder = Path(folder)
    try:
        names = list(read_manifest(folder)["allocators"])
    except ResultsError:
        names = []
    clear_run_files(folder, names)
    (folder / "scenario.toml").unlink(missing_ok=True)
    for p in folder.glob(".*"):
        if p.is_file() and p.name != LOCK_FILE:
            p.unlink(missing_ok=True)
    for sub in sorted((p for p in folder.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
        with contextlib.suppress(OSError):
            sub.rmdir()  # only an empty folder goes
    if _foreign_files(folder):
        empty = {"complete": False, "allocators": {}, "removed": "results removed; other files kept"}
        atomic_write_text(folder / "manifest.json", json.dumps(empty, indent=2) + "\n")
        return
    with contextlib.suppress(OSError):
        folder.rmdir()
