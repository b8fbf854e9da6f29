"""compare: tidy loading, aggregation over shared scenarios, baseline ratios, renderers, errors."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pandas as pd
import pytest

from allocbench.analysis.compare import (
    SOLVE_TIME_SHIFT_US,
    aggregate_table,
    best_rows,
    compare_table,
    load_runs,
    render,
    rich_tables,
    shifted_geometric_mean,
)
from allocbench.results import ResultsError
from allocbench.sim.metrics import UNITS, direction

ALLOCATORS = ("pinv", "admm", "tmp:plug")


def write_folder(path, scenario: str, values: dict[str, dict[str, float]]) -> None:
    """A minimal results folder: manifest.json + metrics.csv (what compare reads)."""
    path.mkdir(parents=True)
    manifest = {
        "allocbench_version": "0.1.0",
        "scenario_name": scenario,
        "allocators": {a: {"outcome": "completed", "message": ""} for a in values},
    }
    (path / "manifest.json").write_text(json.dumps(manifest))
    rows = [
        {"scenario": scenario, "allocator": a, "metric": m, "value": v, "unit": UNITS.get(m, "")}
        for a, ms in values.items()
        for m, v in ms.items()
    ]
    pd.DataFrame(rows).to_csv(path / "metrics.csv", index=False)


@pytest.fixture
def one_run(tmp_path):
    rng = np.random.default_rng(3)
    values = {
        a: {
            "position_rmse_m": float(rng.uniform(0.01, 0.1)),
            "energy_electrical_J": float(rng.uniform(5e4, 6e4)),
            "solve_time_p50_us": float(rng.uniform(5, 90)),
            "iterations_mean": float("nan") if a == "pinv" else float(rng.uniform(1, 30)),
            "failed_steps": 0.0,
        }
        for a in ALLOCATORS
    }
    write_folder(tmp_path / "circle", "circle", values)
    return tmp_path / "circle", values


@pytest.fixture
def two_runs(tmp_path):
    a = {
        "pinv": {"solve_time_p50_us": 2.0, "energy_quadratic_N2s": 1.0, "position_rmse_m": 0.5},
        "admm": {"solve_time_p50_us": 40.0, "energy_quadratic_N2s": 4.0, "position_rmse_m": 0.25},
    }
    b = {
        "pinv": {"solve_time_p50_us": 30.0, "energy_quadratic_N2s": 3.0, "position_rmse_m": 0.7},
        "admm": {"solve_time_p50_us": 50.0, "energy_quadratic_N2s": 0.0, "position_rmse_m": 0.35},
    }
    write_folder(tmp_path / "runs" / "s1", "s1", a)
    write_folder(tmp_path / "runs" / "s2", "s2", b)
    return tmp_path / "runs"


def test_load_runs_is_tidy_and_keeps_the_folder(one_run):
    folder, values = one_run
    df = load_runs([folder])
    assert list(df.columns) == ["run", "scenario", "allocator", "outcome", "metric", "value", "unit"]
    assert set(df["outcome"]) == {"completed"}
    assert set(df["run"]) == {str(folder)}
    assert len(df) == sum(len(v) for v in values.values())


def test_parent_folder_stands_for_its_run_folders(two_runs):
    df = load_runs([two_runs])
    assert set(df["scenario"]) == {"s1", "s2"}
    assert set(df["run"]) == {str(two_runs / "s1"), str(two_runs / "s2")}


def test_not_a_results_folder(tmp_path):
    with pytest.raises(ResultsError, match="not a results folder"):
        load_runs([tmp_path])
    with pytest.raises(ResultsError, match="no such folder"):
        load_runs([tmp_path / "missing"])


def test_csv_round_trip_equals_metrics_file(one_run):
    folder, _ = one_run
    table = compare_table(load_runs([folder]))
    back = pd.read_csv(io.StringIO(render(table, "csv")))
    source = pd.read_csv(folder / "metrics.csv")
    assert list(back["allocator"]) == list(ALLOCATORS)
    for _, row in source.iterrows():
        got = back.loc[back["allocator"] == row["allocator"], row["metric"]].iloc[0]
        if math.isnan(row["value"]):
            assert math.isnan(got)
        else:
            assert got == row["value"]  # exact: a single value is not re-aggregated


def test_json_round_trip_equals_metrics_file(one_run):
    folder, _ = one_run
    records = json.loads(render(compare_table(load_runs([folder])), "json"))
    by_name = {r["allocator"]: r for r in records}
    source = pd.read_csv(folder / "metrics.csv")
    assert set(by_name) == set(ALLOCATORS)
    for _, row in source.iterrows():
        got = by_name[row["allocator"]][row["metric"]]
        if math.isnan(row["value"]):
            assert got is None  # NaN is written as null (valid JSON)
        else:
            assert got == row["value"]
    assert all(r["runs"] == 1 for r in records)


def test_shifted_geometric_mean_by_hand():
    # exp(mean(log(v + 10))) - 10 for v = 2, 30:  sqrt(12 * 40) - 10
    assert shifted_geometric_mean([2.0, 30.0], 10.0) == pytest.approx(math.sqrt(480.0) - 10.0, rel=1e-14)
    assert shifted_geometric_mean([5.0, 5.0, 5.0], 10.0) == pytest.approx(5.0, rel=1e-14)
    assert shifted_geometric_mean([1.0, 10.0, 100.0], 1.0) == pytest.approx((2 * 11 * 101) ** (1 / 3) - 1)
    assert math.isnan(shifted_geometric_mean([float("nan")]))
    with pytest.raises(ValueError):
        shifted_geometric_mean([-1.0, 3.0])
    with pytest.raises(ValueError):
        shifted_geometric_mean([1.0], 0.0)


def test_aggregation_across_scenarios(two_runs):
    table = aggregate_table(load_runs([two_runs])).set_index("allocator")
    assert SOLVE_TIME_SHIFT_US == 10.0
    # solve time: shifted geometric mean with a 10 µs shift, not the arithmetic mean (16)
    assert table.loc["pinv", "solve_time_p50_us"] == pytest.approx(math.sqrt(12 * 40) - 10)
    assert table.loc["admm", "solve_time_p50_us"] == pytest.approx(math.sqrt(50 * 60) - 10)
    # everything else: arithmetic mean
    assert table.loc["pinv", "energy_quadratic_N2s"] == pytest.approx(2.0)
    assert table.loc["admm", "energy_quadratic_N2s"] == pytest.approx(2.0)
    assert table.loc["admm", "position_rmse_m"] == pytest.approx(0.3)
    assert list(table["runs"]) == [2, 2]


def test_baseline_ratios(two_runs):
    table = aggregate_table(load_runs([two_runs]), metrics=["position_rmse_m", "solve_time_p50_us"], baseline="pinv")
    assert list(table.columns) == [
        "allocator",
        "outcome",
        "runs",
        "position_rmse_m",
        "position_rmse_m/pinv",
        "solve_time_p50_us",
        "solve_time_p50_us/pinv",
    ]
    t = table.set_index("allocator")
    assert t.loc["pinv", "position_rmse_m/pinv"] == 1.0
    assert t.loc["admm", "position_rmse_m/pinv"] == pytest.approx(0.3 / 0.6)
    assert t.loc["admm", "solve_time_p50_us/pinv"] == pytest.approx((math.sqrt(3000) - 10) / (math.sqrt(480) - 10))
    back = pd.read_csv(io.StringIO(render(table, "csv")))
    assert back["position_rmse_m/pinv"].tolist() == pytest.approx([1.0, 0.5])


def test_metric_selection_keeps_the_given_order(one_run):
    folder, _ = one_run
    table = compare_table(load_runs([folder]), metrics=["solve_time_p50_us", "position_rmse_m"])
    assert list(table.columns) == ["scenario", "allocator", "outcome", "runs", "solve_time_p50_us", "position_rmse_m"]


def test_unknown_metric_names_the_valid_ones(one_run):
    folder, values = one_run
    with pytest.raises(ResultsError) as exc:
        compare_table(load_runs([folder]), metrics=["position_rmse_m", "energy_J"])
    text = str(exc.value)
    assert "'energy_J'" in text
    for metric in values["pinv"]:
        assert metric in text


def test_unknown_baseline(one_run):
    folder, _ = one_run
    with pytest.raises(ResultsError, match=r"unknown baseline allocator 'qp'.*pinv, admm, tmp:plug"):
        compare_table(load_runs([folder]), baseline="qp")


def test_unknown_format(one_run):
    folder, _ = one_run
    with pytest.raises(ResultsError, match="markdown, csv, json"):
        render(compare_table(load_runs([folder])), "html")


def test_markdown_has_title_units_and_rows(two_runs):
    text = render(aggregate_table(load_runs([two_runs]), baseline="admm"), "markdown")
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("| allocator"))
    assert lines[header - 2].startswith("Table:")  # one-line title before the table
    assert "solve_time_p50_us [µs]" in lines[header]
    assert "position_rmse_m / admm" in lines[header]
    assert any(line.startswith("| pinv |") for line in lines)
    assert "shifted geometric mean (shift 10 µs)" in text


def test_every_metric_has_a_direction():
    assert {direction(m) for m in UNITS} <= {"lower", "higher"}


def test_best_value_is_highlighted(two_runs):
    table = aggregate_table(load_runs([two_runs]), baseline="pinv")
    # pinv has the smaller solve time, admm the smaller position error; energies tie at 2.0
    assert best_rows(table, "solve_time_p50_us") == {0}
    assert best_rows(table, "position_rmse_m") == {1}
    assert best_rows(table, "position_rmse_m/pinv") == {1}
    assert best_rows(table, "energy_quadratic_N2s") == {0, 1}
    assert best_rows(table, "allocator") == set()

    note, rendered = rich_tables(table)
    assert note.plain == "aggregated over the 2 scenarios every allocator flew: s1, s2"
    cols = [c.header.plain for c in rendered.columns]
    col = rendered.columns[cols.index("p50\n[µs]")]
    cells = list(col.cells)
    assert "green" in str(cells[0].style) and not str(cells[1].style)


def test_nan_never_wins(one_run):
    folder, _ = one_run
    table = compare_table(load_runs([folder]))
    best = best_rows(table, "iterations_mean")
    assert best and 0 not in best  # pinv reports no iterations (NaN)
