"""Results you can trust at first sight: compare per scenario and over shared scenarios only, flagged
outcomes, terminal tables at 100 columns, the progress bar out of the table's way, the compile notice,
and `check --only-present`. Every results folder here is hand-made (manifest.json + metrics.csv)."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest
from rich.console import Console
from rich.progress import Progress, TextColumn

from allocbench.analysis.compare import aggregate_table, best_rows, compare_table, load_runs, render
from allocbench.check import MISSING, check
from allocbench.cli import common as cli_common
from allocbench.cli import run as cli_run
from allocbench.sim.metrics import UNITS
from test_check import run_cli

EASY = {
    "pinv": {"position_rmse_m": 0.04, "solve_time_p50_us": 2.0},
    "wls": {"position_rmse_m": 0.02, "solve_time_p50_us": 4.0},
    "daqp": {"position_rmse_m": 0.01, "solve_time_p50_us": 8.0},
}
HARD = {
    "pinv": {"position_rmse_m": 0.5, "solve_time_p50_us": 30.0},
    "wls": {"position_rmse_m": 0.1, "solve_time_p50_us": 50.0},
}


def write_folder(
    path: Path,
    scenario: str,
    values: dict[str, dict[str, float]],
    outcomes: dict[str, str] | None = None,
    extra: dict | None = None,
) -> Path:
    """manifest.json + metrics.csv + a stand-in scenario.toml (its sha256 in the manifest); `outcomes`
    overrides "completed" per allocator (an allocator in `outcomes` but not in `values` has no metrics,
    like a crash)."""
    outcomes = outcomes or {}
    path.mkdir(parents=True)
    names = list(dict.fromkeys([*values, *outcomes]))
    (path / "scenario.toml").write_text(f'name = "{scenario}"\n')
    manifest = {
        "allocbench_version": "0.1.0",
        "scenario_name": scenario,
        "scenario_sha256": hashlib.sha256((path / "scenario.toml").read_bytes()).hexdigest(),
        "calibration_ns": 1000.0,
        "complete": True,
        "allocators": {a: {"outcome": outcomes.get(a, "completed"), "message": ""} for a in names},
        **(extra or {}),
    }
    (path / "manifest.json").write_text(json.dumps(manifest))
    rows = [
        {"scenario": scenario, "allocator": a, "metric": m, "value": v, "unit": UNITS.get(m, "")}
        for a, ms in values.items()
        for m, v in ms.items()
    ]
    pd.DataFrame(rows, columns=["scenario", "allocator", "metric", "value", "unit"]).to_csv(
        path / "metrics.csv", index=False
    )
    return path


@pytest.fixture
def uneven(tmp_path) -> Path:
    """pinv and wls flew both scenarios, daqp only the easy one."""
    write_folder(tmp_path / "r1" / "easy", "easy", {a: EASY[a] for a in ("pinv", "wls")})
    write_folder(tmp_path / "r1" / "hard", "hard", HARD)
    write_folder(tmp_path / "r2" / "easy", "easy", {"daqp": EASY["daqp"]})
    return tmp_path


def cli_at(columns: int, *args) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": str(columns), "NO_COLOR": "1", "TERM": "dumb"}
    proc = subprocess.run(
        [sys.executable, "-m", "allocbench.cli", *map(str, args)], capture_output=True, text=True, env=env, timeout=300
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


# --------------------------------------------------------------------------------------------
# compare: per scenario, aggregate over shared scenarios only


def test_rows_are_per_scenario_with_the_numbers_of_metrics_csv(uneven):
    table = compare_table(load_runs([uneven / "r1", uneven / "r2"]))
    assert list(zip(table["scenario"], table["allocator"])) == [
        ("easy", "pinv"),
        ("easy", "wls"),
        ("easy", "daqp"),
        ("hard", "pinv"),
        ("hard", "wls"),
    ]
    assert table["position_rmse_m"].tolist() == [0.04, 0.02, 0.01, 0.5, 0.1]
    assert table["runs"].tolist() == [1, 1, 1, 1, 1]


def test_aggregate_only_over_the_scenarios_every_allocator_flew(uneven):
    table = aggregate_table(load_runs([uneven / "r1", uneven / "r2"]))
    assert table.attrs["note"] == "aggregated over the 1 scenario every allocator flew: easy; left out: hard"
    t = table.set_index("allocator")
    # wls is not averaged with its hard scenario: daqp (easy only) is 2x better, not 30x
    assert t.loc["wls", "position_rmse_m"] == 0.02 and t.loc["daqp", "position_rmse_m"] == 0.01
    assert t.loc["pinv", "solve_time_p50_us"] == 2.0
    assert t["runs"].tolist() == [1, 1, 1]


def test_aggregate_over_two_shared_scenarios_names_them(uneven):
    table = aggregate_table(load_runs([uneven / "r1"]))
    assert table.attrs["note"] == "aggregated over the 2 scenarios every allocator flew: easy, hard"
    assert table.set_index("allocator").loc["wls", "position_rmse_m"] == pytest.approx(0.06)


def test_no_shared_scenario_aggregates_nothing(tmp_path, capsys):
    write_folder(tmp_path / "a", "a", {"pinv": EASY["pinv"]})
    write_folder(tmp_path / "b", "b", {"wls": EASY["wls"]})
    table = aggregate_table(load_runs([tmp_path]))
    assert table.empty
    assert table.attrs["note"] == "nothing aggregated: no scenario was flown by every allocator; left out: a, b"
    code, _, err = run_cli(["compare", tmp_path, "--aggregate"], capsys)
    assert code == 2
    assert err.splitlines() == [
        "error: --aggregate: nothing aggregated: no scenario was flown by every allocator; left out: a, b"
    ]


def test_baseline_ratios_are_per_scenario(uneven):
    table = compare_table(load_runs([uneven / "r1", uneven / "r2"]), metrics=["position_rmse_m"], baseline="pinv")
    assert list(table.columns) == [
        "scenario",
        "allocator",
        "outcome",
        "runs",
        "position_rmse_m",
        "position_rmse_m/pinv",
    ]
    assert table["position_rmse_m/pinv"].tolist() == pytest.approx([1.0, 0.5, 0.25, 1.0, 0.2])
    agg = aggregate_table(load_runs([uneven / "r1", uneven / "r2"]), metrics=["position_rmse_m"], baseline="pinv")
    assert agg["position_rmse_m/pinv"].tolist() == pytest.approx([1.0, 0.5, 0.25])


def test_cli_prints_per_scenario_then_the_aggregate_with_its_line(uneven, capsys):
    code, out, err = run_cli(
        ["compare", uneven / "r1", uneven / "r2", "-m", "position_rmse_m", "-f", "markdown"], capsys
    )
    assert code == 0 and err == ""
    assert out.split("\n\n")[:6] == [
        "Table: scenario easy",
        "| allocator | position_rmse_m [m] |\n| :--- | ---: |\n| pinv | 0.04 |\n| wls | 0.02 |\n| daqp | 0.01 |",
        "Table: scenario hard",
        "| allocator | position_rmse_m [m] |\n| :--- | ---: |\n| pinv | 0.5 |\n| wls | 0.1 |",
        "Lower is better for every metric.",
        "Table: aggregated over the 1 scenario every allocator flew: easy; left out: hard",
    ]
    code, out, err = run_cli(
        ["compare", uneven / "r1", uneven / "r2", "-m", "position_rmse_m", "-f", "csv", "--aggregate"], capsys
    )
    assert out == (
        "allocator,outcome,runs,position_rmse_m\npinv,completed,1,0.04\nwls,completed,1,0.02\ndaqp,completed,1,0.01\n"
    )
    assert err == "aggregated over the 1 scenario every allocator flew: easy; left out: hard\n"


# --------------------------------------------------------------------------------------------
# outcomes other than completed: flagged, never best, never the baseline


@pytest.fixture
def with_failed(tmp_path) -> Path:
    write_folder(tmp_path / "easy", "easy", EASY, outcomes={"daqp": "failed", "osqp": "crashed"})
    return tmp_path / "easy"


def test_failed_and_crashed_rows_are_flagged_and_never_best(with_failed):
    table = compare_table(load_runs([with_failed]))
    assert list(zip(table["allocator"], table["outcome"])) == [
        ("pinv", "completed"),
        ("wls", "completed"),
        ("daqp", "failed"),
        ("osqp", "crashed"),
    ]
    assert math.isnan(table["position_rmse_m"].iloc[3])  # crashed: no metrics, still a row
    assert best_rows(table, "position_rmse_m") == {1}  # wls, not daqp's smaller 0.01
    text = render(table, "markdown")
    assert "| daqp (failed) | 0.01 | 8 |" in text and "| osqp (crashed) | – | – |" in text
    assert "Allocators flagged with their outcome are not ranked." in text


def test_a_failed_baseline_gives_no_ratios_and_says_so(with_failed, capsys):
    table = compare_table(load_runs([with_failed]), baseline="daqp")
    assert table["position_rmse_m/daqp"].isna().all()
    assert table.attrs["notes"] == ["easy: baseline daqp is failed: no ratios"]
    code, _, err = run_cli(["compare", with_failed, "--baseline", "daqp", "-f", "csv"], capsys)
    assert code == 0 and err == "note: easy: baseline daqp is failed: no ratios\n"


# --------------------------------------------------------------------------------------------
# terminal tables at 100 columns

LONG = {"pinv": 0.0417, "pinv-redistributed": 0.0289, "qpsolvers:clarabel": 0.0206}


def test_compare_at_100_columns_keeps_names_and_units(tmp_path):
    values = {a: {m: v for m in UNITS} for a, v in LONG.items()}
    write_folder(tmp_path / "s", "s", values, outcomes={"qpsolvers:clarabel": "failed"})
    proc = cli_at(100, "compare", tmp_path / "s")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert max(len(line) for line in lines) <= 100
    assert "…" not in proc.stdout
    assert lines[1:5] == [
        "┏━━━━━━━━━━━━━━━━━━━━━━━━━━━━━┳━━━━━━━━━━┳━━━━━━━━━━━┳━━━━━━━━┳━━━━━━━━┳━━━━━━━━┳━━━━━━━━━━━━━━┓",
        "┃                             ┃ pos RMSE ┃ F err rms ┃   E_el ┃    p50 ┃    p99 ┃ cost gap rel ┃",
        "┃ allocator                   ┃      [m] ┃       [N] ┃    [J] ┃   [µs] ┃   [µs] ┃          [–] ┃",
        "┡━━━━━━━━━━━━━━━━━━━━━━━━━━━━━╇━━━━━━━━━━╇━━━━━━━━━━━╇━━━━━━━━╇━━━━━━━━╇━━━━━━━━╇━━━━━━━━━━━━━━┩",
    ]
    assert lines[0].rstrip() == "scenario s"
    assert (
        lines[7] == "│ qpsolvers:clarabel (failed) │   0.0206 │    0.0206 │ 0.0206 │ 0.0206 │ 0.0206 │       0.0206 │"
    )


def test_every_metric_wraps_into_tables_that_fit(tmp_path):
    values = {a: {m: v for m in UNITS} for a, v in LONG.items()}
    write_folder(tmp_path / "s", "s", values)
    # every metric: the T200 ones, the commanded wrench errors and the lockstep batch_ timing twins too
    for columns, tables in ((100, 6), (220, 3)):
        proc = cli_at(columns, "compare", tmp_path / "s", "-m", "all")
        assert proc.returncode == 0, proc.stderr
        titles = [line.rstrip() for line in proc.stdout.splitlines() if line.startswith("scenario")]
        assert titles == [f"scenario s ({k}/{tables})" for k in range(1, tables + 1)]
        assert max(len(line) for line in proc.stdout.splitlines()) <= columns
        assert "…" not in proc.stdout
        header = "".join(line for line in proc.stdout.splitlines() if line.startswith("┃"))
        for label in (
            "pos RMSE",
            "att RMSE",
            "M err rms",
            "F err cmd rms",
            "∫Σf² dt",
            "iter max",
            "deadline misses",
            "|f−f*| max",
            "setup",
            "[ms]",
            "[N m]",
            "[deg]",
            "[N² s]",
        ):
            assert label in header, (columns, label)


def test_run_table_at_100_columns_keeps_names(monkeypatch):
    monkeypatch.setattr(cli_run, "out", Console(width=100, file=io.StringIO(), color_system=None))
    metrics = {m: 1.5 for m in UNITS}
    result = SimpleNamespace(
        scenario=SimpleNamespace(name="circle"),
        folder=Path("results/circle"),
        outcomes=[SimpleNamespace(allocator=a, status="completed", run=SimpleNamespace(metrics=metrics)) for a in LONG]
        + [SimpleNamespace(allocator="pinv-scaled", status="crashed", run=None)],
    )
    cli_run.out.print(cli_run.run_table(result))
    lines = cli_run.out.file.getvalue().splitlines()
    assert max(len(line) for line in lines) <= 100
    assert lines[0].rstrip() == "circle  →  results/circle"
    assert lines[2] == "┃                       ┃ pos RMSE ┃ F err rms ┃ E_el ┃  p50 ┃  p99 ┃ cost gap rel ┃"
    assert [line.split("│")[1].strip() for line in lines[5:9]] == [
        "pinv",
        "pinv-redistributed",
        "qpsolvers:clarabel",
        "pinv-scaled (crashed)",
    ]
    assert lines[8] == "│ pinv-scaled (crashed) │        – │         – │    – │    – │    – │            – │"


# --------------------------------------------------------------------------------------------
# progress bar and compile notice


def test_table_is_printed_with_the_progress_bar_erased_and_restarted(monkeypatch):
    screen = io.StringIO()  # stdout and stderr on the same terminal
    monkeypatch.setattr(cli_common, "out", Console(file=screen, width=80, force_terminal=True, color_system=None))
    progress = Progress(
        TextColumn("{task.description}"),
        console=Console(file=screen, width=80, force_terminal=True, color_system=None),
        transient=True,
    )
    progress.start()
    progress.add_task("flying wls", total=10)
    progress.refresh()
    cli_common.print_outside(progress, "TABLE")
    assert progress.live.is_started
    progress.stop()
    text = screen.getvalue()
    before = text[: text.index("TABLE")]
    assert "flying wls" in before
    assert before.endswith("\x1b[2K")  # the bar's line erased first: no glue
    assert text[text.index("TABLE") :].startswith("TABLE\n")


def test_compile_notice_only_when_the_kernel_cache_is_cold(monkeypatch, capsys):
    from allocbench.dynamics import compiled

    for cold in (True, False):
        monkeypatch.setattr(compiled, "kernel_cache_cold", lambda cold=cold: cold)
        cli_common.progress_callbacks(Progress(disable=False))
        cli_common.progress_callbacks(Progress(disable=True))  # --quiet: no bar to explain
        assert capsys.readouterr().err == ("compiling kernels (first run only)…\n" if cold else "")


# --------------------------------------------------------------------------------------------
# check --only-present


@pytest.fixture
def subset(tmp_path) -> tuple[Path, Path]:
    full = {**EASY, **{f"extra{i}": EASY["wls"] for i in range(3)}}
    write_folder(tmp_path / "baseline" / "easy", "easy", full)
    write_folder(tmp_path / "baseline" / "hard", "hard", HARD)
    write_folder(tmp_path / "results" / "easy", "easy", {"pinv": EASY["pinv"], "wls": EASY["wls"]})
    return tmp_path / "results", tmp_path / "baseline"


def test_missing_allocators_point_to_only_present(subset, tmp_path, capsys):
    results, baseline = subset
    hard = write_folder(tmp_path / "more" / "hard", "hard", HARD)
    report = check([results, hard], baseline)
    missing = [f for f in report.regressions if f.new == "missing"]
    assert sorted(f.allocator for f in missing) == ["daqp", "extra0", "extra1", "extra2"]
    assert {f.message for f in missing} == {MISSING}
    assert MISSING == "not in the results (--only-present checks just the allocators present)"
    code, out, _ = run_cli(["check", results, hard, "--baseline", baseline], capsys)
    assert code == 1 and "--only-present checks just the allocators present" in out


def test_only_present_checks_just_those_and_names_the_skipped(subset, capsys):
    results, baseline = subset
    report = check([results], baseline, only_present=True)
    assert report.ok
    assert {(f.allocator, f.metric) for f in report.findings} == {
        (a, m) for a in ("pinv", "wls") for m in ("outcome", "position_rmse_m", "solve_time_p50_us")
    }
    assert report.notes == [
        "skipped (no results, --only-present): scenario hard",
        "easy: skipped (not in the results, --only-present): daqp, extra0, extra1, extra2",
    ]
    code, out, err = run_cli(["check", results, "--baseline", baseline, "--only-present"], capsys)
    assert code == 0
    assert err.splitlines() == [
        "note: skipped (no results, --only-present): scenario hard",
        "note: easy: skipped (not in the results, --only-present): daqp, extra0, extra1, extra2",
    ]
    assert out.splitlines()[-1] == (
        "1 scenario, 2 allocator runs, 4 values compared: 0 regressions, "
        "0 non-gating warnings, 0 improvements — all hold"
    )
    code, _, err = run_cli(["check", "--rerun", "--baseline", baseline, "--only-present"], capsys)
    assert code == 2 and err.splitlines() == [
        "error: --only-present is only used with RESULTS (--rerun re-flies every baseline allocator)"
    ]


def test_only_present_with_no_scenario_in_common_is_unusable(subset, tmp_path):
    from allocbench.results import ResultsError

    other = write_folder(tmp_path / "other", "other", {"pinv": EASY["pinv"]})
    with pytest.raises(ResultsError, match="no results for baseline scenarios easy, hard"):
        check([other], subset[1], only_present=True)
