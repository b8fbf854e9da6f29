"""The suite folder's rules (those of a run folder, results.RunWriter): one process writes it at a time (an OS
lock, results.folder_lock), results of another suite file or of allocators not flown now are replaced only
with `force`, `resume` adds to them, and no file the tool did not write is ever deleted.

`suite.json` is written before the first cell flies (complete = false, the suite file's sha256, the
allocators and every sweep's cell ids): an interrupted suite is a suite folder that `resume` continues."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .spec import Suite, SuiteError

SUITE_INDEX = "suite.json"


class SuiteInterrupted(KeyboardInterrupt):
    """Ctrl-C while a suite flew: `kept` of `total` cells are on disk in `folder` (a KeyboardInterrupt)."""

    def __init__(self, folder: Path, kept: int, total: int):
        super().__init__(f"kept {kept} of {total} cells in {folder}")
        self.folder, self.kept, self.total = folder, kept, total


def previous_suite(out: Path) -> dict[str, Any] | None:
    """The suite.json of the results already in `out`, None when there are none (SuiteError for a folder
    that holds other files and no suite.json, or whose suite.json cannot be read)."""
    index = out / SUITE_INDEX
    if not index.exists():
        visible = [p for p in out.iterdir() if not p.name.startswith(".")] if out.is_dir() else []
        if visible:
            why = f"--out {out}: the folder exists and is not a suite folder (no suite.json); choose another"
            raise SuiteError([why])
        return None
    try:
        old = json.loads(index.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SuiteError([f"{index}: cannot read: {exc}"]) from None
    if not isinstance(old, dict) or not isinstance(old.get("allocators", []), list):
        raise SuiteError([f"{index}: not a suite index (expected an object with a list `allocators`)"])
    return old


def settle(suite: Suite, old: dict[str, Any] | None, out: Path, resume: bool, force: bool) -> Suite:
    """The suite to fly into `out` given the results there (`old`, its suite.json): with `resume`, the same
    suite file whose allocators are the old ones and then the new ones (only the missing flights fly);
    without, SuiteError when `old` is of another suite file or of allocators not flown now, unless `force`."""
    from ..results import replacing_problem

    if old is None or (force and not resume):
        return suite
    old_names = [str(a) for a in old.get("allocators", [])]
    if resume:
        if old.get("suite_sha256") != suite.sha256:
            raise SuiteError(
                [f"suite folder {out}: cannot resume, the suite file changed; replace the results with --force"]
            )
        names = tuple(dict.fromkeys([*old_names, *suite.allocators]))
        return Suite(suite.name, suite.description, suite.path, suite.text, names, suite.seeds, suite.entries)
    why = replacing_problem(
        f"suite folder {out}", "suite file", old.get("suite_sha256"), suite.sha256, old_names, list(suite.allocators)
    )
    if why:
        raise SuiteError([why])
    return suite


def to_fly(cell_dir: Path, sha256: str, allocators: tuple[str, ...]) -> tuple[list[str], str | None]:
    """(the allocators of a resumed cell still to fly, or why the cell cannot be resumed): those without
    results in `cell_dir` (results.finished_allocators); a folder whose results are of another scenario
    text (sha256) cannot be added to."""
    from ..results import ResultsError, finished_allocators, read_manifest

    try:
        manifest = read_manifest(cell_dir)
    except ResultsError:
        return list(allocators), None
    done = finished_allocators(cell_dir, manifest)
    if done and manifest.get("scenario_sha256") != sha256:
        return [], (
            f"{cell_dir}: cannot resume, the cell's scenario changed since it was flown (a scenario or vehicle "
            "file the suite names was edited); replace the results with --force"
        )
    return [a for a in allocators if a not in done], None


def write_index(out: Path, info: dict[str, Any]) -> None:
    from ..results import atomic_write_text

    atomic_write_text(out / SUITE_INDEX, json.dumps(info, indent=1, default=str) + "\n")
