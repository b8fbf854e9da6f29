"""Sweep results you can trust at first sight: cells that did not complete are counted, not silently
averaged away; intervals stay inside the metric's range and are withheld for n < 3; every cell keeps
its outcome and message; figure axes carry units; `validate` knows a sweep file; `sweep --dry-run`
lists the cells."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest
from matplotlib.collections import PolyCollection

from allocbench import sweep
from allocbench.analysis.styles import allocator_style
from allocbench.sweep.cells import _cell_failure, _cell_outcome
from allocbench.sweep.run import _sweep_index
from test_check import run_cli
from test_sweep import SWEEPS, _write_sweep

FAKE = """allocators = ["pinv", "wls"]
seeds = [0, 1, 2]
metrics = ["position_rmse_m", "saturation_fraction"]
[grid]
"current.speed" = [0.0, 0.25]
"""
T2 = 4.302652729911275  # t(0.975, 2)


def _sweep_folder(tmp_path: Path, body: str = FAKE) -> tuple:
    """(spec, cells, out): the sweep file `body` and its sweep folder `out` holding sweep.json only."""
    spec = sweep.load_sweep(_write_sweep(tmp_path / "spec", body))
    cells = sweep.expand(spec)
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps(_sweep_index(spec, cells, {}), default=str))
    return spec, cells, out


def _fake_sweep(tmp_path: Path, body: str, results: dict) -> Path:
    """A sweep folder made by hand: per cell a manifest and metrics.csv from
    results[cell id][allocator] = (outcome, message, {metric: value})."""
    _, cells, out = _sweep_folder(tmp_path, body)
    for cell in cells:
        folder = out / "cells" / cell.id
        folder.mkdir(parents=True)
        allocs, rows = {}, []
        for a, (outcome, message, metrics) in results[cell.id].items():
            allocs[a] = {"outcome": outcome, "message": message}
            rows += [{"scenario": "s", "allocator": a, "metric": m, "value": v, "unit": ""} for m, v in metrics.items()]
        (folder / "manifest.json").write_text(json.dumps({"complete": True, "allocators": allocs}))
        pd.DataFrame(rows).to_csv(folder / "metrics.csv", index=False)
    return out


def _ok(rmse: float, sat: float = 0.0) -> tuple:
    return ("completed", "", {"position_rmse_m": rmse, "saturation_fraction": sat})


@pytest.fixture
def mixed(tmp_path):
    """pinv completes every cell; wls diverges in one cell at speed 0 (its 9 m would not count) and
    fails one cell at 0.25 (zero error: flattering if averaged) and times out in another."""
    failed = (
        "failed",
        "failed 150 of 150 steps (100 %); first: raised RuntimeError: boom",
        {"position_rmse_m": 0.0, "saturation_fraction": 0.0},
    )
    results = {
        "0000-s0": {"pinv": _ok(0.1, 0.0), "wls": _ok(0.5)},
        "0000-s1": {"pinv": _ok(0.2, 0.0), "wls": _ok(0.6)},
        "0000-s2": {
            "pinv": _ok(3.0, 0.9),
            "wls": (
                "diverged",
                "t = 0.50 s: state is not finite",
                {"position_rmse_m": 9.0, "saturation_fraction": 1.0},
            ),
        },
        "0001-s0": {"pinv": _ok(1.0), "wls": failed},
        "0001-s1": {"pinv": _ok(1.0), "wls": _ok(0.7)},
        "0001-s2": {"pinv": _ok(1.0), "wls": ("timeout", "the cell ran past the 6 s limit", {})},
    }
    out = _fake_sweep(tmp_path, FAKE, results)
    sweep.write_sweep_report(out)
    return out


def test_t_interval_is_withheld_below_three_values_and_clipped_to_the_range():
    mean, lo, hi, n = sweep.t_interval([1.0, 2.0])
    assert (mean, n) == (1.5, 2) and math.isnan(lo) and math.isnan(hi)
    s = math.sqrt(((0.1 - 1.1) ** 2 + (0.2 - 1.1) ** 2 + (3.0 - 1.1) ** 2) / 2)
    mean, lo, hi, n = sweep.t_interval([0.1, 0.2, 3.0], bounds=sweep.metric_range("position_rmse_m"))
    assert (lo, n) == (0.0, 3) and mean == pytest.approx(1.1) and hi == pytest.approx(1.1 + T2 * s / math.sqrt(3))
    assert sweep.t_interval([0.0, 0.0, 0.9], bounds=sweep.metric_range("saturation_fraction"))[1:3] == (0.0, 1.0)
    assert sweep.t_interval([0.1, 0.2, 3.0])[1] < 0  # unbounded: a signed difference
    assert sweep.metric_range("cost_gap_rel_max") == (-math.inf, math.inf)


def test_cells_not_completed_are_counted_per_point_not_averaged(mixed):
    md = (mixed / "sweep.md").read_text()
    assert "| current.speed | pinv | wls | not completed |" in md
    assert "| 0 | 1.1 [0, 5.189] | 0.55 | wls: 1 diverged |" in md  # n = 2: the value, no interval
    assert "| 0.25 | 1 [1, 1] | 0.7 | wls: 1 failed, 1 timeout |" in md
    assert "| 0 | 0.3 [0, 1] | 0 | wls: 1 diverged |" in md  # saturation_fraction
    assert "no interval" not in md and md.count("A value without [interval] has fewer than 3") == 1
    assert "| allocator | completed | diverged | failed | timeout |" in md
    assert "| pinv | 6 | 0 | 0 | 0 |" in md and "| wls | 3 | 1 | 1 | 1 |" in md
    assert "clipped to the metric's range (>= 0; saturation_fraction <= 1); none for n < 3" in md
    s = pd.read_csv(mixed / "summary.csv")
    row = s[
        (s["kind"] == "mean")
        & (s["allocator"] == "wls")
        & (s["metric"] == "position_rmse_m")
        & (s["current.speed"] == 0.0)
    ].iloc[0]
    assert (row["n"], row["mean"]) == (2, pytest.approx(0.55)) and math.isnan(row["ci_low"])
    row = s[
        (s["kind"] == "mean")
        & (s["allocator"] == "pinv")
        & (s["metric"] == "saturation_fraction")
        & (s["current.speed"] == 0.0)
    ].iloc[0]
    assert (row["ci_low"], row["ci_high"]) == (0.0, 1.0)


def test_figure_marks_cells_not_completed_and_withholds_small_n_bands(mixed):
    index = sweep.read_index(mixed)
    fig = sweep.parameter_figure(
        sweep.collect(mixed, index), index, "current.speed", ["position_rmse_m", "saturation_fraction"]
    )
    rmse, sat = fig.axes[:2]
    assert rmse.get_xlabel() == "current.speed [m/s]" and rmse.get_ylabel() == "position_rmse_m [m]"
    assert sat.get_ylabel() == "saturation_fraction"
    assert rmse.texts[-1].get_text() == "n = 1: no interval; n = 2: no interval (the values are shown)"
    # wls: x with its count at 0 (1 diverged) and 0.25 (1 failed, 1 timeout), at the foot of the panel
    wls_color = allocator_style("wls")["color"]
    crosses = [(x, line.get_color()) for line in rmse.lines if line.get_marker() == "x" for x in line.get_xdata()]
    assert crosses == [(0.0, wls_color), (0.25, wls_color)]
    assert [(a.get_text(), a.xy[0]) for a in rmse.texts if a.get_text() in ("1", "2")] == [("1", 0.0), ("2", 0.25)]
    # the mean line skips the diverged 9 m and the failed zeros
    (wls_line,) = [line for line in rmse.lines if line.get_marker() == "o" and line.get_color() == wls_color]
    assert list(wls_line.get_ydata()) == pytest.approx([0.55, 0.7])
    # bands only where n >= 3 (pinv), clipped to [0, inf) and [0, 1]
    for ax, top in ((rmse, math.inf), (sat, 1.0)):
        ys = [
            y for c in ax.collections if isinstance(c, PolyCollection) for p in c.get_paths() for y in p.vertices[:, 1]
        ]
        assert ys and min(ys) == 0.0 and max(ys) <= top
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:2] == ["pinv", "wls (3 of 6 cells not completed)"]
    assert labels[2].startswith("x k: k cells not completed at that value")


def test_cells_that_did_not_fly_keep_their_outcome_and_message(tmp_path):
    """A cell whose every allocator timed out (or errored) has no metrics.csv: its rows used to read
    `missing` with no message. A cell not flown yet says so."""
    spec, cells, out = _sweep_folder(tmp_path)
    timeout = "the cell ran past the 6 s limit; its worker process was killed"
    task = {"cell": cells[0].id, "allocators": list(spec.allocators)}
    sweep.write_cell(out, cells[0], _cell_failure(task, "timeout", timeout))
    task = {"cell": cells[1].id, "allocators": list(spec.allocators)}
    sweep.write_cell(out, cells[1], _cell_failure(task, "error", "cell failed: ValueError: boom"))
    sweep.write_sweep_report(out)
    df = pd.read_csv(out / "sweep.csv", keep_default_na=False)
    rows = list(df[["cell", "allocator", "outcome", "message"]].itertuples(index=False, name=None))
    assert rows[:4] == [
        ("0000-s0", "pinv", "timeout", timeout),
        ("0000-s0", "wls", "timeout", timeout),
        ("0000-s1", "pinv", "error", "cell failed: ValueError: boom"),
        ("0000-s1", "wls", "error", "cell failed: ValueError: boom"),
    ]
    assert rows[4] == ("0000-s2", "pinv", "missing", "the cell was not flown (no results folder)")
    md = (out / "sweep.md").read_text()
    assert f"| 0000-s0 | 0 | 0 | pinv | timeout | {timeout} |" in md
    assert "| 0000-s2 | 0 | 2 | wls | missing | the cell was not flown (no results folder) |" in md


def test_a_failed_allocator_is_a_result_kept_by_resume(tmp_path):
    """`failed` (too many failed steps) has its metrics and timeseries on disk, like `diverged`:
    --resume does not fly it again, and it does not make the sweep exit 1."""
    spec, cells, out = _sweep_folder(tmp_path)
    folder = out / "cells" / cells[0].id
    (folder / "timeseries").mkdir(parents=True)
    manifest = {
        "complete": True,
        "scenario_sha256": cells[0].sha256,
        "allocators": {"pinv": {"outcome": "completed"}, "wls": {"outcome": "failed"}},
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    for name in ("metrics.csv", "timeseries/pinv.parquet", "timeseries/wls.parquet"):
        (folder / name).write_text("")
    assert sweep.cell_complete(out, cells[0], spec.allocators)
    outcome = _cell_outcome(out, cells[0])
    assert outcome.status == "failed"
    result = sweep.SweepResult("x", out, [outcome], [], [], out, out, out, [], "local", 1, 0.0, 0.0)
    assert result.ok


def test_validate_names_a_sweep_file_and_checks_it_as_one(tmp_path, capsys):
    path = SWEEPS / "circle_current.toml"
    code, stdout, stderr = run_cli(["validate", path], capsys)
    assert (code, stderr) == (0, "")
    assert stdout == (
        f"{path}: ok, sweep file: 48 cells, 3 allocators (pinv, wls, admm); 24 variants x 2 seeds "
        f"of {SWEEPS / '../bluerov2_heavy_circle_current.toml'}\n"
    )
    bad = _write_sweep(tmp_path, FAKE.replace("[grid]", 'gird = 1\n[grid]\n"current.sped" = [1.0]'))
    code, stdout, stderr = run_cli(["validate", bad, SWEEPS.parent / "bluerov2_heavy_circle.toml"], capsys)
    assert (code, stdout) == (2, "")
    assert stderr.splitlines() == [f"error: {bad}: gird: unknown key (did you mean 'grid'?)"]
    bad.write_text(bad.read_text().replace("gird = 1\n", ""))
    code, stdout, stderr = run_cli(["validate", bad], capsys)
    assert (code, stdout) == (2, "")
    assert stderr.splitlines() == [
        f"error: {bad}: every cell (2 variants): current.sped: unknown key (did you mean 'speed'?)"
    ]


def test_sweep_dry_run_lists_the_cells_and_flies_nothing(tmp_path, capsys):
    path = _write_sweep(tmp_path, FAKE)
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(["sweep", path, "--dry-run", "--out", out], capsys)
    assert code == 0 and not out.exists()
    assert stdout.splitlines() == [
        f"000{v}-s{s}  current.speed={speed}, seed={s}" for v, speed in enumerate(["0", "0.25"]) for s in range(3)
    ]
    assert stderr == (
        f"{path}: sweep file: 6 cells, 2 allocators (pinv, wls); 2 variants x 3 seeds of "
        f"{tmp_path / 'scenario.toml'}; --dry-run: nothing flown\n"
    )
    bad = _write_sweep(tmp_path / "bad", FAKE.replace('"current.speed" = [0.0, 0.25]', '"current.speed" = [-1.0]'))
    code, stdout, stderr = run_cli(["sweep", bad, "--dry-run"], capsys)
    assert (code, stdout) == (2, "")
    assert stderr.splitlines() == [
        f"error: {bad}: cell 0000-s* (the only variant): current.speed: must be >= 0, got -1.0"
    ]


def test_a_random_choice_of_words_is_plotted_as_categories(tmp_path):
    """A `choice` of strings used to stop the report (float('fixed')); its values are now the ticks."""
    body = FAKE.replace(
        "[grid]", '[random]\nsamples = 2\nseed = 1\n"trajectory.heading" = { choice = ["fixed", "tangent"] }\n[grid]'
    )
    spec = sweep.load_sweep(_write_sweep(tmp_path / "spec", body))
    results = {c.id: {"pinv": _ok(0.1 + c.sample), "wls": _ok(0.2)} for c in sweep.expand(spec)}
    out = _fake_sweep(tmp_path / "fake", body, results)
    figures = sweep.write_sweep_report(out)["figures"]
    assert [f.name for f in figures] == ["current_speed.png", "trajectory_heading.png"]
    index = sweep.read_index(out)
    heading = [c["params"]["trajectory.heading"] for c in index["cells"]]
    fig = sweep.parameter_figure(sweep.collect(out, index), index, "trajectory.heading", ["position_rmse_m"])
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == list(dict.fromkeys(heading))
    assert fig.axes[0].get_xlabel() == "trajectory.heading"
