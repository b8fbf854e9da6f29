"""What a command is about to fly, checked before anything flies, and what an interrupted run kept.

distinct_name_problems(paths, scenarios)  two scenario files of one name would write one results folder
plugin_check(scenario, check)             the plug-in allocators (`module:Class`) a scenario names, and,
                                          with `check`, their problems (each one imported and checked)
interrupted_message(folder, names, argv)  the line printed on Ctrl-C: what is kept, and the command
                                          that flies the rest (the same arguments plus --resume)
kept_message(kept, total, what, folder, argv)  that line for any count of kept items (a suite's cells)

These return text for the CLI to print; nothing here prints.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from pathlib import Path


def distinct_name_problems(paths: Sequence[Path], scenarios: Sequence) -> list[str]:
    """One problem per scenario file whose scenario name an earlier file already has: both would write
    the same results folder (the folder is named after the scenario)."""
    seen: dict[str, Path] = {}
    problems = []
    for path, sc in zip(paths, scenarios):
        if sc.name in seen:
            problems.append(
                f"{seen[sc.name]} and {path} have the same name {sc.name!r} (both would write "
                f"the same results folder); give one another name"
            )
        seen.setdefault(sc.name, path)
    return problems


def plugin_check(scenario, check: bool) -> tuple[list[str], list[str]]:
    """(the plug-in allocators the scenario names, their problems). Without `check` nothing is imported
    and the problems are []; with it each plug-in is imported and checked (module, class, options against
    its constructor's signature), every problem prefixed with the file and key path."""
    from ..allocators.registry import is_plugin, plugin_problems

    found = [(i, a) for i, a in enumerate(scenario.allocation.allocators) if is_plugin(a)]
    if not check:
        return [a for _, a in found], []
    problems = [
        f"{scenario.source_path}: allocation.allocators[{i}]: {p}"
        for i, a in found
        for p in plugin_problems(a, scenario.allocation.options.get(a, {}))
    ]
    return [a for _, a in found], problems


def interrupted_message(folder: Path, names: Sequence[str], argv: Sequence[str]) -> str:
    """What an interrupted run kept in `folder` of the allocators `names`, and the command line (`argv`,
    the program name first) that flies the rest."""
    from ..results import ResultsError, finished_allocators, read_manifest

    try:
        finished = finished_allocators(folder, read_manifest(folder))
    except ResultsError:
        finished = set()
    names = list(dict.fromkeys(names))
    kept = sum(1 for n in names if n in finished)
    return kept_message(kept, len(names), "allocators", folder, argv)


def kept_message(kept: int, total: int, what: str, folder: Path, argv: Sequence[str]) -> str:
    """'interrupted: kept <kept> of <total> <what> in <folder>; resume with: allocbench <argv + --resume>'."""
    args = list(argv[1:]) + ([] if "--resume" in argv else ["--resume"])
    return f"interrupted: kept {kept} of {total} {what} in {folder}; resume with: allocbench {shlex.join(args)}"


def resource_problems(scenarios: Sequence) -> list[str]:
    """Why each scenario would be refused for its size before it flies (runner.check_resources at the
    default limit): every problem at once, and before a results folder is made."""
    from .runner import DEFAULT_MAX_TIMESERIES_BYTES, RunRefused, check_resources  # the closed loop: on use

    problems = []
    for sc in scenarios:
        try:
            check_resources(sc, DEFAULT_MAX_TIMESERIES_BYTES)
        except RunRefused as exc:
            problems.append(str(exc))
    return problems
