"""Suites (allocbench.suite): the suite file, the shifted geometric mean and standings against closed forms,
and a small suite flown end to end (one scenario that cannot fly is a failure row, not dropped)."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from allocbench.suite import PENALTY, SuiteError, load_suite, parse_suite, run_suite, shifted_geometric_mean, standings
from allocbench.suite.leaderboard import ROW_METRICS
from conftest import ROOT, SCENARIOS

STANDARD = ROOT / "suites" / "standard.toml"


def test_shifted_geometric_mean_closed_form():
    assert shifted_geometric_mean([1.0, 3.0], 1.0) == pytest.approx(math.sqrt(8.0) - 1.0, rel=1e-15)
    assert shifted_geometric_mean([5.0, 5.0, 5.0], 10.0) == pytest.approx(5.0, rel=1e-15)
    assert math.isnan(shifted_geometric_mean([], 1.0))


def _rows(scenario, allocator, completed, steps, within, p50, vehicle="v"):
    values = dict.fromkeys(ROW_METRICS, 1.0) | {
        "completed": completed,
        "steps": steps,
        "steps_within_tolerance": within,
        "solve_time_p50_us": p50,
    }
    return [
        {"scenario": scenario, "vehicle": vehicle, "allocator": allocator, "metric": m, "value": v}
        for m, v in values.items()
    ]


def test_standings_pool_steps_penalise_incomplete_flights_and_divide_by_the_best():
    df = pd.DataFrame(
        _rows("s1", "a", 1.0, 100, 100, 2.0)
        + _rows("s1", "b", 1.0, 100, 50, 8.0)
        + _rows("s2", "a", 1.0, 300, 300, 4.0)
        + _rows("s2", "b", 0.0, 100, 0, 1.0)  # diverged: its p50 is replaced by the penalty
    )
    t = standings(df, ["a", "b"])
    assert list(t.index) == ["a", "b"]
    assert t.loc["a", "step_success"] == 1.0 and t.loc["b", "step_success"] == pytest.approx(50 / 200)
    assert (t.loc["a", "flights_completed"], t.loc["b", "flights_completed"]) == (2.0, 1.0)
    sgm_a = math.exp((math.log(3.0) + math.log(5.0)) / 2) - 1.0
    sgm_b = math.exp((math.log(9.0) + math.log(PENALTY * 4.0 + 1.0)) / 2) - 1.0
    assert t.loc["a", "solve_time_p50_us_sgm"] == pytest.approx(sgm_a, rel=1e-12)
    assert t.loc["b", "solve_time_p50_us_sgm"] == pytest.approx(sgm_b, rel=1e-12)
    assert t.loc["a", "solve_time_p50_us_factor"] == 1.0
    assert t.loc["b", "solve_time_p50_us_factor"] == pytest.approx(sgm_b / sgm_a, rel=1e-12)


def test_the_standard_suite_covers_every_bundled_vehicle_currents_and_a_thruster_loss():
    from allocbench.model.vehicle_files import bundled_vehicles

    suite = load_suite(STANDARD)
    for e in suite.entries:
        assert set(e.vehicles) == set(bundled_vehicles())
        assert 0.0 in e.grid["current.speed"] and max(e.grid["current.speed"]) > 0
        assert {f["generator"] for f in e.faults} == {"none", "single_thruster_loss"}


def test_suite_file_problems_are_listed_at_once(tmp_path):
    text = 'schema = 1\nname = "x"\nallocators = ["pinv", "nope"]\nextra = 1\n'
    text += '[[scenarios]]\nscenario = "missing.toml"\n[[scenarios]]\nscenario = "missing.toml"\nvehicles = []\n'
    with pytest.raises(SuiteError) as exc:
        parse_suite(text, tmp_path / "s.toml")
    problems = exc.value.problems
    assert problems[0].startswith("allocators[1]: unknown allocator 'nope'")
    assert problems[1:] == [
        f"scenarios[0].scenario: scenario file {tmp_path / 'missing.toml'} not found",
        f"scenarios[1].scenario: scenario file {tmp_path / 'missing.toml'} not found",
        "scenarios[1].name: two entries are named 'missing' (give each a distinct `name`)",
        "scenarios[1].vehicles: expected a non-empty array of strings",
        "extra: unknown key",
    ]


def test_cli_bad_suite_exits_2_with_one_line_per_problem(tmp_path):
    (tmp_path / "s.toml").write_text('schema = 1\nname = "x"\n')
    exe = str(Path(sys.executable).with_name("allocbench"))
    proc = subprocess.run([exe, "suite", str(tmp_path / "s.toml")], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"{tmp_path / 's.toml'}: allocators: required key is missing" in proc.stderr
    assert f"{tmp_path / 's.toml'}: scenarios: required key is missing" in proc.stderr


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A 0.5 s helix on two vehicles, T7 lost on one case (the 6-thruster BlueROV2 has no T7: it cannot fly)."""
    folder = tmp_path_factory.mktemp("suite")
    data = tomllib.loads((SCENARIOS / "ci" / "bluerov2_heavy_circle_current.toml").read_text())
    data["trajectory"] |= {"duration": 0.5, "ramp_time": 0.25}
    data["vehicle"]["file"] = str((ROOT / "vehicles" / "bluerov2_heavy.toml").resolve())
    from allocbench.sweep import dump_toml

    (folder / "tiny.toml").write_text(dump_toml(data))
    (folder / "suite.toml").write_text(
        'schema = 1\nname = "t"\nallocators = ["pinv", "wls"]\n'
        '[[scenarios]]\nscenario = "tiny.toml"\nvehicles = ["bluerov2_heavy", "bluerov2"]\n'
        '[scenarios.grid]\n"current.speed" = [0.0, 0.2]\n'
        '[[scenarios.faults]]\ngenerator = "single_thruster_loss"\nthrusters = ["T7"]\ntime = 0.2\nkind = "off"\n'
    )
    result = run_suite(folder / "suite.toml", out=folder / "out", workers=1)
    return result, pd.read_csv(result.csv)


def test_a_small_suite_writes_a_tidy_leaderboard(flown):
    result, df = flown
    assert list(df.columns) == ["scenario", "vehicle", "case", "allocator", "outcome", "metric", "value", "message"]
    heavy = df[df["vehicle"] == "bluerov2_heavy"]
    assert sorted(heavy["scenario"].unique()) == ["t-tiny-bluerov2_heavy-0000-s0", "t-tiny-bluerov2_heavy-0001-s0"]
    wide = heavy.pivot_table(index=["scenario", "allocator"], columns="metric", values="value")
    assert (wide["completed"] == 1.0).all() and (wide["steps"] == 50).all()
    # wls solves problem (6) exactly: every step within the reference's tolerance
    assert (wide.xs("wls", level="allocator")["steps_within_tolerance"] == 50).all()
    assert np.isfinite(wide["solve_time_p50_us"]).all()
    md = result.markdown.read_text()
    assert "## All scenarios" in md and "## bluerov2_heavy (2 scenarios)" in md and "## bluerov2 (1 scenarios)" in md


def test_a_scenario_that_cannot_fly_is_a_failure_row(flown):
    result, df = flown
    assert result.failures == ["t-tiny-bluerov2"]
    bad = df[df["scenario"] == "t-tiny-bluerov2"]
    assert set(bad["outcome"]) == {"invalid"} and set(bad["allocator"]) == {"pinv", "wls"}
    assert (bad[bad["metric"] == "completed"]["value"] == 0.0).all()
    (message,) = set(bad[bad["metric"] == "completed"]["message"])
    assert "faults[0].thrusters: no thruster named 'T7'" in message
    md = result.markdown.read_text()
    assert "| `wls` | 100.0 % | 2/3 |" in md
    assert "- `t-tiny-bluerov2`: " in md
