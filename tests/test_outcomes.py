"""One home for outcomes: results.outcomes defines them; every module writes only those names and no
other module keeps a list of them."""

from __future__ import annotations

import ast
import re

import pandas as pd

from allocbench.results import outcomes
from allocbench.results.outcomes import INVALID, MISSING, NOT_FLOWN, OUTCOMES, WITH_DATA, display_order, worst
from conftest import ROOT

SRC = ROOT / "src" / "allocbench"
# where a module writes or tests an outcome (the second argument of the constructors of a flight's
# result, a "status" / "outcome" entry, a comparison with one)
WRITES = [
    r"(?:FlightOutcome|WorkerResult|_cell_failure|failure|add_failure)\(\s*(?:[\w.\[\]\"']+,\s*)?\"(\w+)\"",
    r"[\"'](?:outcome|status)[\"']\s*:\s*\"(\w+)\"",
    r"(?:outcome|status|_out)[\w\"'\[\]]*\s*[!=]=\s*\"(\w+)\"",
    r"(?:self\.)?status(?:, self\.message)?\s*=\s*\"(\w+)\"",
    r"return \"(\w+)\", f?\"",
    r"\.get\(\"outcome\", \"(\w+)\"\)",
]
# status words that are not outcomes: a worker's "ok" (then the Run's own outcome), a step's allocation
# status (solved | inaccurate | max_iterations | failed), a Dask future's "finished" (or "error")
NOT_OUTCOMES = {"ok", "solved", "inaccurate", "max_iterations", "finished"}


def _written() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for path in sorted(SRC.rglob("*.py")):
        text = path.read_text()
        for pattern in WRITES:
            for name in re.findall(pattern, text):
                found.setdefault(name, set()).add(str(path.relative_to(SRC)))
    return found


def test_every_outcome_any_module_writes_is_defined():
    """The names written or compared as outcomes are the defined ones (and the table-only MISSING and
    INVALID); every defined outcome is written somewhere, so the scan sees the writes."""
    found = _written()
    unknown = {n: sorted(p) for n, p in found.items() if n not in {*OUTCOMES, MISSING, INVALID, *NOT_OUTCOMES}}
    assert unknown == {}
    assert set(OUTCOMES) <= set(found)


def test_no_other_module_lists_outcome_names():
    """No tuple, list, set or dict literal outside results/outcomes.py holds two or more outcome names."""
    names = set(OUTCOMES)
    lists = []
    for path in sorted(SRC.rglob("*.py")):
        if path == SRC / "results" / "outcomes.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            items = node.keys if isinstance(node, ast.Dict) else getattr(node, "elts", None)
            if isinstance(node, (ast.Tuple, ast.List, ast.Set, ast.Dict)) and items is not None:
                held = {i.value for i in items if isinstance(i, ast.Constant) and i.value in names}
                if len(held) >= 2:
                    lists.append(f"{path.relative_to(SRC)}:{node.lineno}: {sorted(held)}")
    assert lists == []


def test_the_derived_lists_are_the_definitions():
    from allocbench.check import runs
    from allocbench.execution import runner
    from allocbench.results import WITH_DATA as results_with_data
    from allocbench.sweep.cells import NOT_FLOWN_OUTCOMES

    assert OUTCOMES == ("completed", "diverged", "failed", "error", "crashed", "timeout")
    assert WITH_DATA == ("completed", "diverged", "failed") and NOT_FLOWN == ("error", "crashed", "timeout")
    assert runner.OUTCOMES is OUTCOMES and runs.OUTCOMES is OUTCOMES
    assert results_with_data is WITH_DATA and NOT_FLOWN_OUTCOMES is NOT_FLOWN
    assert all(o.has_data == o.flown for o in outcomes.OUTCOME_BY_NAME.values())


def test_a_cells_status_is_its_worst_outcome():
    """Severity: completed < diverged < failed < error < timeout < crashed < anything else."""
    assert worst(["completed", "diverged", "completed"]) == "diverged"
    assert worst(["timeout", "crashed", "error"]) == "crashed"
    assert worst(["failed", "error"]) == "error"
    assert worst(["crashed", MISSING]) == MISSING
    assert worst([]) == MISSING


def test_outcome_tables_follow_the_display_order():
    """display_order and the sweep report's outcome table: the defined order, then MISSING."""
    from allocbench.sweep.report import _outcome_lines

    assert display_order(["timeout", MISSING, "completed", "crashed", "completed"]) == [
        "completed",
        "crashed",
        "timeout",
        MISSING,
    ]
    df = pd.DataFrame(
        {
            "cell": ["c0", "c1", "c2"],
            "seed": [0, 0, 0],
            "allocator": ["pinv"] * 3,
            "outcome": ["timeout", "completed", "crashed"],
            "message": ["", "", ""],
        }
    )
    lines = _outcome_lines(df, {"point_keys": [], "allocators": ["pinv"]})
    assert lines[2].replace(" ", "").splitlines()[0] == "|allocator|completed|crashed|timeout|"
