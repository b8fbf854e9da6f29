"""Shared fixtures: the bundled scenarios and small helpers to mutate them."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
CIRCLE = SCENARIOS / "bluerov2_heavy_circle.toml"
CIRCLE_CURRENT = SCENARIOS / "bluerov2_heavy_circle_current.toml"


def pytest_xdist_auto_num_workers(config) -> int:
    """`-n auto` (pyproject.toml): one worker per core this process may use (affinity and a container's CPU
    quota, allocbench's default_jobs), not one per core of the host."""
    from allocbench.execution.runner import default_jobs

    return default_jobs()


def scenario_data(path: Path) -> dict:
    """A scenario file's TOML dict with its vehicle file merged in (the text that flies, Scenario.source_text)."""
    import warnings

    import allocbench as ab

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return tomllib.loads(ab.load_scenario(path).source_text)


def dump_toml(data: dict) -> str:
    """Minimal TOML writer for test mutations (tables, arrays of tables, scalars, arrays)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, float):
            return (
                repr(v)
                if v == v and v not in (float("inf"), float("-inf"))
                else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
            )
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + "}"
        return str(v)

    lines: list[str] = []

    def table(d: dict, prefix: str):
        scalars = {
            k: v
            for k, v in d.items()
            if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))
        }
        for k, v in scalars.items():
            lines.append(f'"{k}" = {value(v)}')
        for k, v in d.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                lines.append(f"[{name}]")
                table(v, name)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for item in v:
                    lines.append(f"[[{name}]]")
                    table(item, name)

    table(data, "")
    return "\n".join(lines) + "\n"


@pytest.fixture
def circle_data() -> dict:
    return scenario_data(CIRCLE)


@pytest.fixture
def circle():
    import allocbench as ab

    return ab.load_scenario(CIRCLE)


def short(data: dict, duration: float = 2.0) -> dict:
    """A copy of a scenario dict with a short duration (for fast closed-loop tests)."""
    import copy

    from allocbench.control import TRAJECTORY_KINDS

    d = copy.deepcopy(data)
    d["trajectory"]["duration"] = duration
    if "ramp_time" in TRAJECTORY_KINDS[d["trajectory"]["kind"]].keys:
        d["trajectory"]["ramp_time"] = min(d["trajectory"].get("ramp_time", 5.0), duration / 2)
    return d
