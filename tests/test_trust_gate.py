"""A regression gate that cannot be fooled: a baseline that cannot check the results is unusable input
(exit 2, each problem on its own line naming the file and what is wrong), never a pass. Each tampered
baseline is built from a copy of a real small run (test_check's fixtures: pinv, wls, daqp on a 2 s
circle); each of these passed (exit 0) before the gate refused it, except where a test says otherwise."""

# ruff: noqa: F811  (test_check's fixtures are imported, then named as test arguments)
from __future__ import annotations

import hashlib
import json
import math
import shutil

import pandas as pd
import pytest

from allocbench.check import default_tolerances
from test_check import (  # noqa: F401  (pytest fixtures used by name)
    ALLOCATORS,
    SCENARIO,
    baseline,
    baseline_root,
    drop_allocator,
    edit_manifest,
    edit_metric,
    results,
    run_cli,
    run_folder,
)

OUTCOMES = "completed, diverged, failed, error, crashed, timeout"


def errors(err: str) -> list[str]:
    return [line.removeprefix("error: ") for line in err.splitlines()]


def gate(results, baseline, capsys) -> tuple[int, list[str], str]:
    code, out, err = run_cli(["check", results, "--baseline", baseline], capsys)
    return code, errors(err), out


def refused(results, baseline, capsys) -> list[str]:
    """The error lines of `check RESULTS --baseline BASELINE`, which must exit 2 with no table."""
    code, lines, out = gate(results, baseline, capsys)
    assert (code, out) == (2, ""), lines
    return lines


def compared_values(root) -> list[tuple[str, str, float]]:
    """(allocator, metric, value) of every compared metric in a run's metrics.csv (not the not_compared ones)."""
    tol = default_tolerances()
    df = pd.read_csv(run_folder(root) / "metrics.csv")
    return [
        (str(r.allocator), str(r.metric), float(r.value))
        for r in df.itertuples()
        if tol.group(r.metric) in ("accuracy", "timing")
    ]


@pytest.mark.parametrize("blank", ["nan", ""])
def test_a_baseline_of_nan_or_empty_values_is_unusable(results, baseline, capsys, blank):
    path = run_folder(baseline) / "metrics.csv"
    df = pd.read_csv(path)
    df["value"] = blank
    df.to_csv(path, index=False)
    lines = refused(results, baseline, capsys)
    finite = [(a, m, v) for a, m, v in compared_values(results) if not math.isnan(v)]
    assert len(finite) > 3 * 15
    assert lines == [f"{path}: {a} {m}: the baseline value nan cannot bound the result {v}" for a, m, v in finite]


def test_infinite_baseline_values_are_unusable_not_improvements(results, baseline, capsys):
    """inf - x is -inf (an accuracy change always within the infinite limit) and x / inf is 0 (a timing
    ratio that reads as an improvement): before, both passed with a 4x slower median."""
    edit_metric(baseline, "wls", "position_rmse_m", lambda v: math.inf)
    edit_metric(baseline, "daqp", "solve_time_p50_us", lambda v: math.inf)
    _, rmse = edit_metric(results, "wls", "position_rmse_m", lambda v: v * 10)
    _, p50 = edit_metric(results, "daqp", "solve_time_p50_us", lambda v: v * 4)
    lines = refused(results, baseline, capsys)
    path = run_folder(baseline) / "metrics.csv"
    assert lines == [
        f"{path}: wls position_rmse_m: the baseline value inf cannot bound the result {rmse}",
        f"{path}: daqp solve_time_p50_us: the baseline value inf cannot bound the result {p50}",
    ]


def test_an_infinite_value_on_both_sides_still_holds(results, baseline, capsys):
    """The same inf on both sides is equal (as NaN on both sides): it holds, as before."""
    for root in (baseline, results):
        edit_metric(root, "wls", "cost_gap_rel_max", lambda v: math.inf)
    code, _, out = gate(results, baseline, capsys)
    assert code == 0 and "0 regressions" in out


def test_a_baseline_without_allocators_is_unusable(results, baseline, capsys):
    edit_manifest(baseline, lambda m: m.update(allocators={}))
    lines = refused(results, baseline, capsys)
    manifest = run_folder(baseline) / "manifest.json"
    assert lines == [
        f"{manifest}: no allocators: a baseline that flew nothing checks nothing",
        f"{manifest}: no run of pinv, wls, daqp (in {run_folder(results)}): the baseline cannot check them; "
        "add them with --update-baseline",
    ]


def test_a_baseline_with_zero_runs_is_unusable(results, tmp_path, capsys):
    """(Refused before too.)"""
    empty = tmp_path / "empty"
    empty.mkdir()
    lines = refused(results, empty, capsys)
    assert lines == [f"{empty}: not a results folder (no manifest.json here or in its sub-folders)"]


def test_a_check_that_compares_no_value_is_unusable(results, baseline, capsys):
    """Every allocator failed on both sides: only outcomes, no value compared ("0 values compared" passed)."""
    for root in (baseline, results):
        edit_manifest(root, lambda m: [e.update(outcome="failed") for e in m["allocators"].values()])
    lines = refused(results, baseline, capsys)
    assert lines == [
        f"baseline {baseline}: no value compared (no allocator completed in both the baseline and the results): "
        "a check that compares nothing cannot pass"
    ]


def test_an_unknown_or_missing_outcome_is_unusable(results, baseline, capsys):
    def tamper(m):
        m["allocators"]["pinv"]["outcome"] = "success"
        m["allocators"]["wls"]["outcome"] = 1
        del m["allocators"]["daqp"]["outcome"]

    edit_manifest(baseline, tamper)
    lines = refused(results, baseline, capsys)
    manifest = run_folder(baseline) / "manifest.json"
    assert lines == [
        f"{manifest}: allocators['pinv'].outcome: 'success'; valid: {OUTCOMES}",
        f"{manifest}: allocators['wls'].outcome: 1; valid: {OUTCOMES}",
        f"{manifest}: allocators['daqp'].outcome: missing; valid: {OUTCOMES}",
    ]


def test_the_manifest_sha256_must_be_that_of_the_folders_scenario_file(results, baseline, capsys):
    """A baseline of another scenario file whose manifest claims the results' sha256."""
    toml = run_folder(baseline) / "scenario.toml"
    toml.write_text(toml.read_text().replace("duration", "# edited\nduration", 1))
    actual = hashlib.sha256(toml.read_bytes()).hexdigest()
    claimed = json.loads((run_folder(baseline) / "manifest.json").read_text())["scenario_sha256"]
    lines = refused(results, baseline, capsys)
    assert lines == [
        f"{toml}: sha256 {actual[:12]}… is not the scenario_sha256 {claimed[:12]}… of manifest.json "
        "(the scenario file is not the one the manifest says was flown)"
    ]
    toml.unlink()
    lines = refused(results, baseline, capsys)
    assert lines == [
        f"{run_folder(baseline)}: missing scenario.toml: the scenario_sha256 of manifest.json cannot be checked"
    ]


def test_a_metric_missing_from_the_baseline_is_unusable(results, baseline, capsys):
    path = run_folder(baseline) / "metrics.csv"
    df = pd.read_csv(path)
    df[df["metric"] != "position_rmse_m"].to_csv(path, index=False)  # the whole column
    lines = refused(results, baseline, capsys)
    assert lines == [f"{path}: {a}: no value of position_rmse_m (the results have one)" for a in ALLOCATORS]
    df[~((df["allocator"] == "wls") & df["metric"].isin(["energy_electrical_J", "solve_time_p50_us"]))].to_csv(
        path, index=False
    )
    lines = refused(results, baseline, capsys)
    assert lines == [f"{path}: wls: no value of energy_electrical_J, solve_time_p50_us (the results have one)"]
    df.drop(columns=["value"]).to_csv(path, index=False)  # the file's column (refused before too)
    assert refused(results, baseline, capsys) == [f"{path}: missing columns value"]


def test_values_of_the_wrong_type_are_unusable(results, baseline, baseline_root, capsys):
    def tamper(m):
        m["complete"] = "false"  # bool("false") is True: an interrupted baseline read as complete
        m["calibration_ns"] = True
        m["allocators"]["wls"]["calibration_ns"] = "fast"
        m["scenario_sha256"] = m["scenario_sha256"][:12]

    edit_manifest(baseline, tamper)
    manifest = run_folder(baseline) / "manifest.json"
    sha = json.loads(manifest.read_text())["scenario_sha256"]
    assert refused(results, baseline, capsys) == [
        f"{manifest}: scenario_sha256: expected 64 hex digits, got {sha!r}",
        f"{manifest}: complete: expected true or false, got 'false'",
        f"{manifest}: calibration_ns is not a number: True",
        f"{manifest}: allocators['wls'].calibration_ns is not a number: 'fast'",
    ]
    shutil.copy2(run_folder(baseline_root) / "manifest.json", manifest)  # untouched again
    set_value_text(baseline, "pinv", "position_rmse_m", "small")  # refused before too
    (line,) = refused(results, baseline, capsys)
    assert line.startswith(f"{run_folder(baseline) / 'metrics.csv'}: line ")
    assert line.endswith(": value 'small' of 'position_rmse_m' for 'pinv' is not a number")


def set_value_text(root, allocator: str, metric: str, text: str) -> None:
    """Write `text` as the value of one metric in a run's metrics.csv."""
    path = run_folder(root) / "metrics.csv"
    df = pd.read_csv(path, dtype={"value": str})
    df.loc[(df["allocator"] == allocator) & (df["metric"] == metric), "value"] = text
    df.to_csv(path, index=False)


def test_result_allocators_and_scenarios_absent_from_the_baseline_are_unusable(results, baseline, tmp_path, capsys):
    """A baseline that lost an allocator (or a scenario) cannot check it; before, a note and exit 0."""

    drop_allocator(baseline, "daqp")
    lines = refused(results, baseline, capsys)
    assert lines == [
        f"{run_folder(baseline) / 'manifest.json'}: no run of daqp (in {run_folder(results)}): the baseline "
        "cannot check it; add it with --update-baseline"
    ]
    # the other way round, an allocator the results lost is a regression of the results (exit 1)
    code, _, out = gate(baseline, results, capsys)
    assert code == 1 and "not in the results (--only-present checks just the allocators present)" in out
    # a scenario the baseline has no run of
    other = tmp_path / "results" / "other-scenario"
    shutil.copytree(run_folder(results), other)
    m = json.loads((other / "manifest.json").read_text())
    m["scenario_name"] = "other-scenario"
    (other / "manifest.json").write_text(json.dumps(m))
    rows = pd.read_csv(other / "metrics.csv")
    rows["scenario"] = "other-scenario"
    rows.to_csv(other / "metrics.csv", index=False)
    shutil.copytree(run_folder(results), tmp_path / "full" / SCENARIO)
    lines = refused(tmp_path / "results", tmp_path / "full", capsys)
    assert lines == [
        f"baseline {tmp_path / 'full'}: no run of scenario other-scenario (in {other}): the baseline cannot check "
        "it; add it with --update-baseline"
    ]


# --------------------------------------------------------------------------------------------
# compare --aggregate: a flight that did not complete is charged, never ranked by its own numbers

# position RMSE [m] and median solve time [µs] per scenario; admm diverges in s3 and pinv in s2 (their
# numbers stop at the divergence: small), qp errors in s1 (no numbers at all)
FLIGHTS = {
    "s1": {"wls": (0.5, 20.0), "admm": (0.4, 5.0), "pinv": (0.6, 2.0)},
    "s2": {"wls": (0.9, 30.0), "admm": (0.8, 5.0), "pinv": (0.1, 2.0), "qp": (0.3, 50.0)},
    "s3": {"wls": (1.0, 40.0), "admm": (0.05, 5.0), "pinv": (0.7, 2.0), "qp": (0.2, 60.0)},
}
NOT_COMPLETED = {"s1": {"qp": "error"}, "s2": {"pinv": "diverged"}, "s3": {"admm": "diverged"}}


@pytest.fixture
def diverging(tmp_path):
    from test_trust_compare import write_folder

    for sc, flights in FLIGHTS.items():
        values = {a: {"position_rmse_m": r, "solve_time_p50_us": t} for a, (r, t) in flights.items()}
        write_folder(tmp_path / sc, sc, values, outcomes=NOT_COMPLETED[sc])
    return tmp_path


def test_the_aggregate_charges_flights_that_did_not_complete(diverging, capsys):
    """By hand, PENALTY = 10 x the largest value of a completed flight of the scenario:
    s1 RMSE 10 * 0.6 = 6 (qp), s2 10 * 0.9 = 9 (pinv), s3 10 * 1.0 = 10 (admm);
    s1 p50 10 * 20 = 200 µs, s2 10 * 50 = 500 µs, s3 10 * 60 = 600 µs."""
    from allocbench.analysis.compare import aggregate_table, load_runs, render

    whole = aggregate_table(load_runs([diverging]))
    table = whole.set_index("allocator")
    rmse = table["position_rmse_m"]
    assert rmse["wls"] == pytest.approx((0.5 + 0.9 + 1.0) / 3)
    assert rmse["admm"] == pytest.approx((0.4 + 0.8 + 10.0) / 3)  # was (0.4 + 0.8 + 0.05) / 3 = 0.4167 < wls
    assert rmse["pinv"] == pytest.approx((0.6 + 9.0 + 0.7) / 3)
    assert rmse["qp"] == pytest.approx((6.0 + 0.3 + 0.2) / 3)
    p50 = table["solve_time_p50_us"]  # shifted geometric mean, s = 10 µs
    assert p50["admm"] == pytest.approx((15 * 15 * 610) ** (1 / 3) - 10)
    assert p50["pinv"] == pytest.approx((12 * 510 * 12) ** (1 / 3) - 10)
    assert p50["qp"] == pytest.approx((210 * 60 * 70) ** (1 / 3) - 10)
    assert dict(table["outcome"]) == {"wls": "completed", "admm": "diverged", "pinv": "diverged", "qp": "error"}
    note = (
        "aggregated over the 3 scenarios every allocator flew: s1, s2, s3; a flight that did not complete "
        "counts 10× the largest value a completed flight of its scenario gave: admm 1 of 3 (diverged), "
        "pinv 1 of 3 (diverged), qp 1 of 3 (error)"
    )
    assert table.attrs["note"] == note
    assert "A flight that did not complete counts 10× the largest value" in render(whole, "markdown")
    code, _, err = run_cli(["compare", diverging, "--aggregate", "--format", "csv"], capsys)
    assert code == 0 and err.splitlines() == [note]


def test_a_scenario_no_flight_completed_is_left_out_of_the_aggregate():
    from allocbench.analysis.aggregate import charge_unfinished

    assert charge_unfinished([0.1, 0.5, 2.0], [False, True, True]) == [20.0, 0.5, 2.0]
    assert charge_unfinished([0.1, 0.5], [False, False]) is None
    assert charge_unfinished([0.1, math.nan], [False, True]) is None  # no completed value to charge from


def test_compare_and_the_leaderboard_use_one_rule():
    from allocbench.analysis import aggregate, compare
    from allocbench.suite import leaderboard

    assert compare.shifted_geometric_mean is leaderboard.shifted_geometric_mean is aggregate.shifted_geometric_mean
    assert leaderboard.charge_unfinished is aggregate.charge_unfinished and leaderboard.PENALTY == 10.0
    # NaN in, NaN out (compare's copy skipped NaN: 1.0 here; the leaderboard's propagated it)
    assert math.isnan(aggregate.shifted_geometric_mean([1.0, math.nan], 1.0))
    assert aggregate.shifted_geometric_mean([1.0, 3.0], 1.0) == pytest.approx(math.sqrt(8.0) - 1.0, rel=1e-15)


def test_rerun_refuses_a_tampered_baseline_before_flying(baseline, capsys, monkeypatch):
    import allocbench.execution.runner as runner

    def no_flight(*args, **kwargs):
        raise AssertionError("flew a baseline that check refuses")

    monkeypatch.setattr(runner, "fly", no_flight)
    edit_manifest(baseline, lambda m: m["allocators"]["pinv"].update(outcome="success"))
    code, out, err = run_cli(["check", "--rerun", "--baseline", baseline, "-q"], capsys)
    manifest = run_folder(baseline) / "manifest.json"
    assert (code, out) == (2, "")
    assert errors(err) == [f"{manifest}: allocators['pinv'].outcome: 'success'; valid: {OUTCOMES}"]


def test_update_baseline_says_how_to_replace_an_unreadable_baseline(results, baseline, capsys):
    edit_manifest(baseline, lambda m: m.update(complete="yes"))
    code, _, err = run_cli(["check", results, "--baseline", baseline, "--update-baseline"], capsys)
    assert code == 2
    assert errors(err) == [
        f"{run_folder(baseline) / 'manifest.json'}: complete: expected true or false, got 'yes'",
        f"the baseline {baseline} cannot be read; remove it to make a new baseline of the results",
    ]
