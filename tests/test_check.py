"""check: the CI regression gate. A small real baseline is flown once per module (pinv, wls, daqp on a
2 s circle); each test edits a copy of it (metrics.csv / manifest.json) and checks the verdict.

Tests never assert on measured time: timing tests scale the recorded values, and the re-fly test
turns the timing gate off."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from allocbench import cli
from allocbench.check import (
    REGRESSION,
    AccuracyTolerance,
    TimingTolerance,
    ToleranceError,
    check,
    compare_accuracy,
    compare_timing,
    default_tolerances,
    load_tolerances,
    markdown_report,
    parse_tolerances,
    rerun_baseline,
    update_baseline,
)
from allocbench.results import ResultsError
from allocbench.sim.metrics import UNITS
from conftest import CIRCLE, dump_toml, scenario_data, short

ALLOCATORS = ["pinv", "wls", "daqp"]
SCENARIO = "check-circle"


# --------------------------------------------------------------------------------------------
# fixtures and helpers


@pytest.fixture(scope="module")
def baseline_root(tmp_path_factory) -> Path:
    """results/<scenario>/ of a real 2 s flight with three fast allocators (flown once)."""
    from allocbench.execution.runner import fly
    from allocbench.model.scenario import parse_scenario

    data = short(scenario_data(CIRCLE), duration=2.0)
    data["name"] = SCENARIO
    data["allocation"]["allocators"] = ALLOCATORS
    root = tmp_path_factory.mktemp("baseline")
    scenario_file = root.parent / "check-circle.toml"
    scenario_file.write_text(dump_toml(data))
    sc = parse_scenario(scenario_file.read_text(), str(scenario_file))
    result = fly(sc, None, root / "baseline", command=["test"])
    assert result.ok, [o.message for o in result.outcomes]
    return root / "baseline"


@pytest.fixture
def baseline(tmp_path, baseline_root) -> Path:
    """A private copy of the baseline (tests may edit it)."""
    dest = tmp_path / "baseline"
    shutil.copytree(baseline_root, dest)
    return dest


@pytest.fixture
def results(tmp_path, baseline_root) -> Path:
    """An unchanged copy of the baseline, to be edited into 'new results'."""
    dest = tmp_path / "results"
    shutil.copytree(baseline_root, dest)
    return dest


def run_folder(root: Path) -> Path:
    return root / SCENARIO


def edit_metric(root: Path, allocator: str, metric: str, fn) -> tuple[float, float]:
    """Rewrite one value of metrics.csv in a copy; returns (old, new)."""
    path = run_folder(root) / "metrics.csv"
    df = pd.read_csv(path)
    mask = (df["allocator"] == allocator) & (df["metric"] == metric)
    assert mask.sum() == 1
    old = float(df.loc[mask, "value"].iloc[0])
    df.loc[mask, "value"] = fn(old)
    df.to_csv(path, index=False)
    return old, float(df.loc[mask, "value"].iloc[0])


def edit_manifest(root: Path, fn) -> None:
    path = run_folder(root) / "manifest.json"
    m = json.loads(path.read_text())
    fn(m)
    path.write_text(json.dumps(m, indent=2))


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    """`allocbench ARGS` in this process (cli.main, exit code mapping included)."""
    old = sys.argv
    sys.argv = ["allocbench", *map(str, args)]
    try:
        with pytest.raises(SystemExit) as exc:
            cli.main()
    finally:
        sys.argv = old
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


def names(findings) -> set[tuple[str, str]]:
    return {(f.allocator, f.metric) for f in findings}


# --------------------------------------------------------------------------------------------
# the verdicts the issue asks for


def test_unchanged_copy_passes(results, baseline, capsys):
    report = check([results], baseline)
    assert report.ok and report.exit_code == 0
    assert not report.regressions and not report.warnings and not report.improvements
    compared = {(f.allocator, f.metric) for f in report.findings}
    assert {(a, "position_rmse_m") for a in ALLOCATORS} <= compared
    assert {(a, "solve_time_p50_us") for a in ALLOCATORS} <= compared
    assert {(a, "outcome") for a in ALLOCATORS} <= compared
    code, out, _ = run_cli(["check", results, "--baseline", baseline], capsys)
    assert code == 0
    assert "0 regressions" in out and "all hold" in out


def test_metrics_new_since_the_baseline_are_one_note_per_scenario(results, baseline):
    """A baseline made before some metrics existed: they are not compared, and said once per scenario."""
    path = run_folder(baseline) / "metrics.csv"
    df = pd.read_csv(path)
    df[~df["metric"].isin(["peak_current_A", "charge_used_Ah"])].to_csv(path, index=False)
    report = check([results], baseline)
    assert report.ok
    assert [n for n in report.notes if "not in the baseline" in n] == [
        f"{SCENARIO}: metrics charge_used_Ah, peak_current_A not in the baseline, not compared (every allocator)"
    ]


@pytest.mark.parametrize("metric, factor", [("position_rmse_m", 1.5), ("energy_quadratic_N2s", 1.3)])
def test_worse_accuracy_is_a_regression_naming_allocator_and_metric(results, baseline, capsys, metric, factor):
    old, new = edit_metric(results, "wls", metric, lambda v: v * factor)
    report = check([results], baseline)
    assert not report.ok
    assert names(report.regressions) == {("wls", metric)}
    (f,) = report.regressions
    assert f.scenario == SCENARIO and f.baseline == old and f.new == new
    assert f.relative_change == pytest.approx(factor - 1)
    assert f.limit == pytest.approx(
        max(default_tolerances().accuracy[metric].rel * old, default_tolerances().accuracy[metric].abs)
    )
    code, out, _ = run_cli(["check", results, "--baseline", baseline], capsys)
    assert code == 1
    line = next(line for line in out.splitlines() if metric in line)
    assert "wls" in line and SCENARIO in line
    assert f"+{factor - 1:.1%}" in line  # by how much
    assert "≤ +" in line  # the limit
    assert "1 regression" in out


def test_median_four_times_slower_relative_to_calibration_is_a_regression(results, baseline, capsys):
    edit_metric(results, "daqp", "solve_time_p50_us", lambda v: v * 4)
    report = check([results], baseline)
    assert names(report.regressions) == {("daqp", "solve_time_p50_us")}
    (f,) = report.regressions
    assert f.kind == "timing" and f.change == pytest.approx(4.0) and f.limit == 2.0
    code, out, _ = run_cli(["check", results, "--baseline", baseline], capsys)
    assert code == 1
    line = next(line for line in out.splitlines() if "solve_time_p50_us" in line)
    assert "daqp" in line and "×4.00" in line and "≤ ×2" in line


def scale_calibrations(manifest: dict, factor: float) -> None:
    """Scale the run's calibration and every per-allocator calibration (measured in its worker)."""
    manifest["calibration_ns"] *= factor
    for entry in manifest["allocators"].values():
        if "calibration_ns" in entry:
            entry["calibration_ns"] *= factor


def test_a_machine_twice_as_slow_overall_passes(results, baseline, capsys):
    for a in ALLOCATORS:
        for m in UNITS:
            if m.startswith("solve_time_"):
                edit_metric(results, a, m, lambda v: v * 2)
    edit_manifest(results, lambda m: scale_calibrations(m, 2.0))
    report = check([results], baseline)
    assert report.ok, report.regressions
    assert all(f.change == pytest.approx(1.0) for f in report.findings if f.kind == "timing")
    assert run_cli(["check", results, "--baseline", baseline], capsys)[0] == 0
    # the same times without the slower calibration: the ratio doubles, p50 holds (limit 2x) ...
    edit_manifest(results, lambda m: scale_calibrations(m, 0.5))
    assert check([results], baseline).ok
    # ... and 2.5x slower solves on an unchanged machine fail
    edit_metric(results, "pinv", "solve_time_p50_us", lambda v: v * 1.25)
    assert names(check([results], baseline).regressions) == {("pinv", "solve_time_p50_us")}


def test_timing_on_another_cpu_model_is_reported_not_gated(results, baseline, capsys):
    """A baseline timed on another CPU model cannot gate solve times (the ratio to the calibration
    kernel does not carry across models); the same slowdown on the baseline's CPU model fails."""
    edit_metric(results, "daqp", "solve_time_p50_us", lambda v: v * 4)
    edit_manifest(baseline, lambda m: m.update(cpu_model="AMD EPYC"))
    edit_manifest(results, lambda m: m.update(cpu_model="Intel(R) Xeon(R) Processor"))
    report = check([results], baseline)
    assert report.ok and not report.regressions
    (f,) = [f for f in report.warnings if f.metric == "solve_time_p50_us"]
    assert (f.allocator, f.gate) == ("daqp", False) and f.change == pytest.approx(4.0)
    assert (
        f"{SCENARIO}: timing not gated: the baseline was timed on 'AMD EPYC', these results on "
        "'Intel(R) Xeon(R) Processor' (solve-time ratios to the calibration kernel do not carry across CPU "
        "models; make the baseline on this machine class to gate timing)"
    ) in report.notes
    assert run_cli(["check", results, "--baseline", baseline], capsys)[0] == 0
    edit_manifest(results, lambda m: m.update(cpu_model="AMD EPYC"))
    assert names(check([results], baseline).regressions) == {("daqp", "solve_time_p50_us")}


def test_missing_metric_file_is_unusable_input_exit_2(results, baseline, capsys):
    (run_folder(results) / "metrics.csv").unlink()
    with pytest.raises(ResultsError, match="missing metrics.csv"):
        check([results], baseline)
    # through the installed console script: exit 2, one clear message, no traceback
    exe = Path(sys.executable).parent / "allocbench"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "allocbench.cli"]
    proc = subprocess.run(
        [*cmd, "check", str(results), "--baseline", str(baseline)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    assert "missing metrics.csv" in proc.stderr and "Traceback" not in proc.stderr


def test_missing_baseline_metric_file_or_manifest_is_unusable(results, baseline):
    (run_folder(baseline) / "manifest.json").unlink()
    with pytest.raises(ResultsError, match="no manifest.json"):
        check([results], baseline)


def test_different_scenario_sha256_needs_allow_scenario_change(results, baseline, capsys):
    toml = run_folder(results) / "scenario.toml"
    toml.write_text(toml.read_text() + "# another scenario file\n")
    edit_manifest(results, lambda m: m.update(scenario_sha256=hashlib.sha256(toml.read_bytes()).hexdigest()))
    with pytest.raises(ResultsError, match="scenario changed"):
        check([results], baseline)
    assert run_cli(["check", results, "--baseline", baseline], capsys)[0] == 2
    report = check([results], baseline, allow_scenario_change=True)
    assert report.ok
    assert any("scenario changed" in n for n in report.notes)
    assert run_cli(["check", results, "--baseline", baseline, "--allow-scenario-change"], capsys)[0] == 0


# --------------------------------------------------------------------------------------------
# outcomes, pairing, directions


def drop_allocator(root: Path, allocator: str) -> None:
    """Remove one allocator from a run's manifest and metrics.csv."""
    edit_manifest(root, lambda m: m["allocators"].pop(allocator))
    path = run_folder(root) / "metrics.csv"
    df = pd.read_csv(path)
    df[df["allocator"] != allocator].to_csv(path, index=False)


def test_allocator_missing_or_failed_in_the_results_is_a_regression(results, baseline):
    drop_allocator(results, "daqp")
    report = check([results], baseline)
    assert names(report.regressions) == {("daqp", "outcome")}
    assert report.regressions[0].new == "missing"

    edit_manifest(results, lambda m: m["allocators"].update(daqp={"outcome": "error", "message": "boom"}))
    report = check([results], baseline)
    assert names(report.regressions) == {("daqp", "outcome")}
    assert report.regressions[0].new == "error" and report.regressions[0].message == "boom"


def test_a_diverged_allocator_is_a_regression(results, baseline):
    edit_manifest(results, lambda m: m["allocators"]["wls"].update(outcome="diverged"))
    assert names(check([results], baseline).regressions) == {("wls", "outcome")}


def test_improvements_are_reported_but_never_fail(results, baseline):
    edit_metric(results, "pinv", "position_rmse_m", lambda v: v * 0.5)
    edit_metric(results, "wls", "solve_time_p50_us", lambda v: v / 4)
    report = check([results], baseline)
    assert report.ok
    assert names(report.improvements) == {("pinv", "position_rmse_m"), ("wls", "solve_time_p50_us")}


def test_tails_are_reported_but_do_not_gate_by_default(results, baseline):
    edit_metric(results, "wls", "solve_time_p99_us", lambda v: v * 10)
    report = check([results], baseline)
    assert report.ok
    assert names(report.warnings) == {("wls", "solve_time_p99_us")}


def test_changes_within_tolerance_hold(results, baseline):
    tol = default_tolerances().accuracy["position_rmse_m"]
    edit_metric(results, "wls", "position_rmse_m", lambda v: v + 0.5 * tol.limit(v))
    edit_metric(results, "daqp", "solve_time_p50_us", lambda v: v * 1.9)
    assert check([results], baseline).ok


def test_a_finite_value_becoming_nan_is_a_regression(results, baseline):
    edit_metric(results, "daqp", "cost_gap_rel_max", lambda v: float("nan"))
    report = check([results], baseline)
    assert names(report.regressions) == {("daqp", "cost_gap_rel_max")}
    assert report.regressions[0].message == "became NaN"


def test_baseline_scenario_without_results_is_unusable(results, baseline, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(run_folder(baseline), other / "other-scenario")
    m = json.loads((other / "other-scenario" / "manifest.json").read_text())
    m["scenario_name"] = "other-scenario"
    (other / "other-scenario" / "manifest.json").write_text(json.dumps(m))
    df = pd.read_csv(other / "other-scenario" / "metrics.csv")
    df["scenario"] = "other-scenario"
    df.to_csv(other / "other-scenario" / "metrics.csv", index=False)
    with pytest.raises(ResultsError, match="no results for baseline scenario other-scenario"):
        check([results], other)
    # the other way round, a result the baseline cannot check is unusable too (test_trust_gate.py)
    both = tmp_path / "both"
    shutil.copytree(run_folder(results), both / SCENARIO)
    shutil.copytree(other / "other-scenario", both / "other-scenario")
    with pytest.raises(ResultsError, match="no run of scenario other-scenario"):
        check([both], baseline)
    # run folders given one by one work like their parent
    assert check([both / SCENARIO, both / "other-scenario"], both).ok


def test_two_runs_of_one_scenario_are_ambiguous(results, baseline, tmp_path):
    shutil.copytree(run_folder(results), tmp_path / "again")
    with pytest.raises(ResultsError, match="appears twice"):
        check([results, tmp_path / "again"], baseline)


def test_incomplete_baseline_is_unusable(results, baseline):
    edit_manifest(baseline, lambda m: m.update(complete=False))
    with pytest.raises(ResultsError, match="incomplete"):
        check([results], baseline)


def test_missing_calibration_is_unusable(results, baseline):
    edit_manifest(results, lambda m: m.pop("calibration_ns"))
    with pytest.raises(ResultsError, match="calibration_ns"):
        check([results], baseline)


def test_different_tolerance_preset_needs_allow_scenario_change(results, baseline):
    edit_manifest(results, lambda m: m["allocators"]["daqp"].update(tolerance="high"))
    with pytest.raises(ResultsError, match="different settings"):
        check([results], baseline)
    assert check([results], baseline, allow_scenario_change=True).ok


def test_metrics_of_a_completed_allocator_must_be_there(results, baseline):
    path = run_folder(results) / "metrics.csv"
    df = pd.read_csv(path)
    df[df["allocator"] != "wls"].to_csv(path, index=False)
    with pytest.raises(ResultsError, match="no metrics of wls"):
        check([results], baseline)


def test_a_gated_metric_missing_from_the_results_is_a_regression(results, baseline):
    path = run_folder(results) / "metrics.csv"
    df = pd.read_csv(path)
    df[~((df["allocator"] == "pinv") & (df["metric"] == "energy_electrical_J"))].to_csv(path, index=False)
    report = check([results], baseline)
    assert names(report.regressions) == {("pinv", "energy_electrical_J")}


# --------------------------------------------------------------------------------------------
# comparison rules in isolation


def test_accuracy_rule_relative_with_absolute_floor():
    tol = AccuracyTolerance(rel=1e-3, abs=1e-6)
    assert compare_accuracy("s", "a", "position_rmse_m", 1.0, 1.0 + 0.9e-3, tol).status == "ok"
    assert compare_accuracy("s", "a", "position_rmse_m", 1.0, 1.0 + 1.1e-3, tol).status == REGRESSION
    assert compare_accuracy("s", "a", "position_rmse_m", 1.0, 1.0 - 1.1e-3, tol).status == "improvement"
    # round-off values: the floor decides
    assert compare_accuracy("s", "a", "cost_gap_rel_max", 1e-16, 9e-7, tol).status == "ok"
    assert compare_accuracy("s", "a", "cost_gap_rel_max", 1e-16, 2e-6, tol).status == REGRESSION
    nan = float("nan")
    assert compare_accuracy("s", "a", "iterations_mean", nan, nan, tol).status == "ok"
    assert compare_accuracy("s", "a", "iterations_mean", nan, 3.0, tol).status == "new"
    assert compare_accuracy("s", "a", "cost_gap_rel_max", 0.1, math.inf, tol).status == REGRESSION
    assert compare_accuracy("s", "a", "cost_gap_rel_max", math.inf, math.inf, tol).status == "ok"
    assert (
        compare_accuracy("s", "a", "position_rmse_m", 1.0, 2.0, AccuracyTolerance(0, 0, gate=False)).status == "warning"
    )


def test_timing_rule_is_a_ratio_to_calibration():
    tol = TimingTolerance(factor=2.0, gate=True)
    f = compare_timing("s", "a", "solve_time_p50_us", 10.0, 30.0, 1000.0, 2000.0, tol)
    assert f.baseline_ratio == pytest.approx(10.0) and f.new_ratio == pytest.approx(15.0)
    assert f.change == pytest.approx(1.5) and f.status == "ok"
    assert compare_timing("s", "a", "solve_time_p50_us", 10.0, 30.0, 1000.0, 1000.0, tol).status == REGRESSION
    assert compare_timing("s", "a", "solve_time_p50_us", 10.0, 4.0, 1000.0, 1000.0, tol).status == "improvement"


# --------------------------------------------------------------------------------------------
# tolerances file


def test_every_metric_has_exactly_one_default_tolerance():
    tol = default_tolerances()
    groups = [set(tol.accuracy), set(tol.timing), set(tol.not_compared)]
    assert set().union(*groups) == set(UNITS)
    assert sum(len(g) for g in groups) == len(UNITS)
    assert all(m.startswith("solve_time_") for m in tol.timing)
    assert tol.timing["solve_time_p50_us"].factor == 2.0 and tol.timing["solve_time_p50_us"].gate
    assert [m for m, t in tol.timing.items() if t.gate] == ["solve_time_p50_us"]


def test_the_packaged_file_must_name_every_metric_exactly_once():
    from allocbench.check.tolerances import _listed_once

    full = {
        "accuracy": {m: {} for m in UNITS if not m.startswith("solve_time_")},
        "timing": {m: {} for m in UNITS if m.startswith("solve_time_")},
    }
    _listed_once(full, "t.toml")
    del full["accuracy"]["position_rmse_m"]
    full["not_compared"] = {"solve_time_max_us": "twice"}
    with pytest.raises(ToleranceError) as exc:
        _listed_once(full, "t.toml")
    assert "solve_time_max_us: in more than one group" in str(exc.value)
    assert "position_rmse_m: in no group" in str(exc.value)


def test_a_metric_with_no_better_direction_regresses_either_way(monkeypatch):
    import allocbench.check.gate as gate

    tol = AccuracyTolerance(0.0, 0.1)
    assert compare_accuracy("s", "a", "thrust_reversals", 1.0, 0.5, tol).status == "improvement"
    monkeypatch.setattr(gate, "direction", lambda name: "neither")
    assert compare_accuracy("s", "a", "thrust_reversals", 1.0, 0.5, tol).status == REGRESSION
    assert compare_accuracy("s", "a", "thrust_reversals", 1.0, 1.05, tol).status == "ok"
    monkeypatch.setattr(gate, "direction", lambda name: "higher")
    assert compare_accuracy("s", "a", "thrust_reversals", 1.0, 0.5, tol).status == REGRESSION
    assert compare_accuracy("s", "a", "thrust_reversals", 1.0, 1.5, tol).status == "improvement"


def test_the_tolerances_file_is_shipped_and_documented():
    from importlib import resources

    text = resources.files("allocbench.check").joinpath("tolerances.toml").read_text()
    for metric in UNITS:
        assert metric in text
    assert text.count("#") > 40  # every entry explained


def test_overrides_merge_key_by_key_and_can_move_metrics(tmp_path, results, baseline):
    path = tmp_path / "tol.toml"
    path.write_text(
        "[accuracy]\nposition_rmse_m = { rel = 1.0 }\n"
        "[timing]\nsolve_time_p99_us = { gate = true }\n"
        '[not_compared]\nthrust_reversals = "noisy in my setup"\n'
    )
    tol = load_tolerances(path)
    d = default_tolerances()
    assert tol.accuracy["position_rmse_m"] == AccuracyTolerance(1.0, d.accuracy["position_rmse_m"].abs, True)
    assert tol.timing["solve_time_p99_us"].gate and tol.timing["solve_time_p99_us"].factor == 3.0
    assert "thrust_reversals" in tol.not_compared and "thrust_reversals" not in tol.accuracy
    # +50 % tracking error holds with rel = 1 ...
    edit_metric(results, "wls", "position_rmse_m", lambda v: v * 1.5)
    assert check([results], baseline, path).ok
    # ... and p99 x10 now gates
    edit_metric(results, "wls", "solve_time_p99_us", lambda v: v * 10)
    assert names(check([results], baseline, path).regressions) == {("wls", "solve_time_p99_us")}


def test_unknown_keys_and_metrics_are_errors_listing_the_valid_ones(tmp_path, results, baseline, capsys):
    with pytest.raises(ToleranceError) as exc:
        parse_tolerances(
            "[accuracy]\nposition_rmse_m = { rel = 1e-3, absolute = 1 }\n"
            "positon_rmse_m = { rel = 1 }\n"
            "[timing]\nsolve_time_p50_us = { factor = 0.5 }\nposition_max_m = { factor = 2 }\n"
            "[acuracy]\n",
            "t.toml",
            base=default_tolerances(),
        )
    msg = str(exc.value)
    assert "accuracy.position_rmse_m: unknown key absolute; valid: rel, abs, gate" in msg
    assert "accuracy.positon_rmse_m: unknown accuracy metric; valid: position_rmse_m, " in msg
    assert "timing.solve_time_p50_us.factor: must be >= 1" in msg
    assert "timing.position_max_m: unknown timing metric (not a solve time: put it in [accuracy])" in msg
    assert "unknown group [acuracy]; valid: accuracy, timing, not_compared" in msg
    assert len(msg.splitlines()) == 5  # every problem, one line each
    bad = tmp_path / "bad.toml"
    bad.write_text("[timing]\nsolve_time_p50_us = { factr = 3 }\n")
    code, _, err = run_cli(["check", results, "--baseline", baseline, "--tolerances", bad], capsys)
    assert code == 2 and "unknown key factr; valid: factor, gate" in err


# --------------------------------------------------------------------------------------------
# re-fly, update, CLI details


def test_rerun_reflies_the_baselines_scenario_and_allocators(baseline, tmp_path):
    out = tmp_path / "rerun"
    folders = rerun_baseline(baseline, out, command=["test"])
    assert folders == [out / SCENARIO]
    manifest = json.loads((out / SCENARIO / "manifest.json").read_text())
    assert list(manifest["allocators"]) == ALLOCATORS
    assert (
        manifest["scenario_sha256"]
        == json.loads((run_folder(baseline) / "manifest.json").read_text())["scenario_sha256"]
    )
    # accuracy is deterministic; timing is machine noise here (tests never assert on time)
    no_timing = tmp_path / "no-timing.toml"
    no_timing.write_text("[timing]\nsolve_time_p50_us = { gate = false }\n")
    report = check(folders, baseline, no_timing)
    assert report.ok, report.regressions
    accuracy = [f for f in report.findings if f.kind == "accuracy"]
    assert accuracy and all(f.status == "ok" for f in accuracy)


def test_rerun_needs_the_baseline_scenario_file(baseline, tmp_path):
    (run_folder(baseline) / "scenario.toml").unlink()
    with pytest.raises(ResultsError, match="missing scenario.toml"):
        rerun_baseline(baseline, tmp_path / "rerun")


def test_update_baseline_installs_the_results_and_says_what_changed(results, baseline, capsys):
    old, new = edit_metric(results, "wls", "energy_quadratic_N2s", lambda v: v * 1.3)
    code, out, _ = run_cli(["check", results, "--baseline", baseline, "--update-baseline"], capsys)
    assert code == 0
    line = next(line for line in out.splitlines() if "energy_quadratic_N2s" in line)
    assert "wls" in line and "+30.0%" in line
    assert "baseline updated" in out
    df = pd.read_csv(run_folder(baseline) / "metrics.csv")
    value = df[(df["allocator"] == "wls") & (df["metric"] == "energy_quadratic_N2s")]["value"].iloc[0]
    assert value == new
    assert check([results], baseline).ok  # the new baseline is the results
    assert sorted(p.name for p in run_folder(baseline).iterdir()) == sorted(
        p.name for p in run_folder(results).iterdir()
    )


def test_update_baseline_creates_a_new_baseline_and_refuses_incomplete_runs(results, tmp_path):
    upd = update_baseline([results], tmp_path / "new")
    assert upd.added == [SCENARIO] and upd.diff is None
    assert check([results], tmp_path / "new").ok
    edit_manifest(results, lambda m: m.update(complete=False))
    with pytest.raises(ResultsError, match="incomplete"):
        update_baseline([results], tmp_path / "new")


def test_cli_input_errors_exit_2(results, baseline, capsys):
    assert run_cli(["check", "--baseline", baseline], capsys)[0] == 2
    assert run_cli(["check", results, "--baseline", baseline, "--rerun"], capsys)[0] == 2
    code, _, err = run_cli(["check", results, "--baseline", results.parent / "nope"], capsys)
    assert code == 2 and "no such folder" in err


def test_markdown_report_for_the_step_summary(results, baseline, tmp_path, capsys):
    edit_metric(results, "pinv", "position_max_m", lambda v: v * 2)
    summary = tmp_path / "summary.md"
    code, _, _ = run_cli(["check", results, "--baseline", baseline, "--markdown", summary], capsys)
    assert code == 1
    text = summary.read_text()
    assert text.startswith("## allocbench check: ❌")
    assert "| check-circle | pinv | position_max_m |" in text
    assert markdown_report(check([results], baseline)).count("position_max_m") == 1


def test_a_calibration_recorded_per_allocator_is_preferred(results, baseline):
    def per_allocator(cal):
        def fn(m):
            for a in ALLOCATORS:
                m["allocators"][a]["calibration_ns"] = cal

        return fn

    edit_manifest(baseline, per_allocator(1000.0))
    edit_manifest(results, per_allocator(4000.0))  # measured next to daqp: the machine was 4x slower
    edit_metric(results, "daqp", "solve_time_p50_us", lambda v: v * 4)
    report = check([results], baseline)
    assert report.ok, report.regressions
    edit_manifest(results, per_allocator(1000.0))
    assert names(check([results], baseline).regressions) == {("daqp", "solve_time_p50_us")}


def test_timing_regressions_after_a_rerun_must_show_on_every_retry(results, baseline, tmp_path, monkeypatch):
    import allocbench.check as chk
    import allocbench.check.rerun as chk_rerun

    edit_metric(results, "daqp", "solve_time_p50_us", lambda v: v * 4)
    edit_metric(results, "wls", "position_rmse_m", lambda v: v * 2)  # accuracy: never retried
    slowdowns = []

    def fake_rerun(base, out, *, only=None, **kw):
        assert only == {SCENARIO: ["daqp"]}
        dest = Path(out) / SCENARIO
        shutil.copytree(run_folder(base), dest)
        edit_metric(Path(out), "daqp", "solve_time_p50_us", lambda v: v * slowdowns.pop(0))
        return [dest]

    monkeypatch.setattr(chk_rerun, "rerun_baseline", fake_rerun)
    slowdowns[:] = [1.2]  # noise: held on the retry
    report = chk.confirm_timing(check([results], baseline), baseline, tmp_path / "r1", retries=2)
    assert names(report.regressions) == {("wls", "position_rmse_m")}
    (f,) = [f for f in report.findings if f.allocator == "daqp" and f.metric == "solve_time_p50_us"]
    assert f.status == "ok" and f.tries == pytest.approx((4.0, 1.2)) and not slowdowns
    slowdowns[:] = [3.0, 5.0]  # real: slow every time
    report = chk.confirm_timing(check([results], baseline), baseline, tmp_path / "r2", retries=2)
    assert names(report.regressions) == {("wls", "position_rmse_m"), ("daqp", "solve_time_p50_us")}
    (f,) = [f for f in report.regressions if f.allocator == "daqp"]
    assert f.change == pytest.approx(3.0) and f.tries == pytest.approx((4.0, 3.0, 5.0))
    assert "every try" in chk.finding_cells(f)["change"]


def test_ci_scenarios_are_the_bundled_ones_shortened():
    root = CIRCLE.parent
    for bundled in (CIRCLE, root / "bluerov2_heavy_circle_current.toml"):
        ci = root / "ci" / bundled.name
        a, b = scenario_data(bundled), scenario_data(ci)  # vehicle files merged in
        assert b["name"] == a["name"] + "-ci"
        assert "CI-SIZED COPY" in ci.read_text().splitlines()[0]
        for d in (a, b):
            d.pop("name")
            d["trajectory"].pop("duration")
            d["trajectory"].pop("ramp_time")
        assert a == b, f"{ci} differs from {bundled} beyond name, duration and ramp_time"


def test_a_standalone_tolerances_file_must_give_every_key():
    with pytest.raises(ToleranceError, match=r"accuracy.position_rmse_m: missing abs \(no default to merge with\)"):
        parse_tolerances("[accuracy]\nposition_rmse_m = { rel = 1e-3 }\n", "t.toml")
    tol = parse_tolerances("[accuracy]\nposition_rmse_m = { rel = 1e-3, abs = 0 }\n", "t.toml")
    assert list(tol.accuracy) == ["position_rmse_m"] and not tol.timing


def test_cli_update_baseline_by_reflying(baseline, capsys):
    before = json.loads((run_folder(baseline) / "manifest.json").read_text())["date_utc"]
    code, out, _ = run_cli(["check", "--update-baseline", "--rerun", "--baseline", baseline, "-q"], capsys)
    assert code == 0, out
    assert "baseline updated" in out
    manifest = json.loads((run_folder(baseline) / "manifest.json").read_text())
    assert list(manifest["allocators"]) == ALLOCATORS and manifest["complete"]
    assert manifest["date_utc"] >= before
    assert not [p for p in baseline.iterdir() if p.name.startswith(".")]  # no temporary folders left
