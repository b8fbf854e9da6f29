"""Figures and sweep reports a person can read: allocators whose lines agree share one legend entry, yaw is
unwrapped, fault times and divergence are marked, limits are rounded for display, PNGs stay small; sweep.md
puts a summary first; every markdown table escapes `|`."""

from __future__ import annotations

import re

import pandas as pd

from allocbench.suite.leaderboard import ROW_METRICS, leaderboard_markdown


def _unescaped_pipes(line: str) -> int:
    return len(re.findall(r"(?<!\\)\|", line))


def _leaderboard_rows(scenario: str, allocator: str) -> list[dict]:
    values = dict.fromkeys(ROW_METRICS, 1.0) | {"steps": 10.0, "steps_within_tolerance": 10.0}
    return [
        {
            "scenario": scenario,
            "vehicle": "v|1",
            "case": "still | water",
            "allocator": allocator,
            "metric": m,
            "value": v,
            "outcome": "completed",
            "message": "",
        }
        for m, v in values.items()
    ]


def test_leaderboard_escapes_pipes_in_every_table_row():
    df = pd.DataFrame(_leaderboard_rows("s|1", "my|alloc") + _leaderboard_rows("s|1", "pinv"))
    info = {
        "name": "n",
        "description": "d",
        "suite_file": "suite.toml",
        "suite_sha256": "0" * 64,
        "allocators": ["my|alloc", "pinv"],
        "command": "allocbench suite suite.toml",
        "machine": "m",
        "wall_s": 1.0,
        "executor": "local",
        "workers": 1,
        "version": "0",
        "date_utc": "2026-12-24",
    }
    text = leaderboard_markdown(df, info)
    assert "| `my\\|alloc` |" in text
    assert "| `s\\|1` | v\\|1 | still \\| water | – |" in text
    tables, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            current.append(_unescaped_pipes(line))
        elif current:
            tables.append(current)
            current = []
    # the standings of all scenarios and of vehicle v|1, then the scenarios table; every row as wide as its header
    assert [t[0] for t in tables] == [8, 8, 5] and all(set(t) == {t[0]} for t in tables), tables
    assert [len(t) for t in tables] == [4, 4, 3]
