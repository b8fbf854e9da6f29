"""Figures and sweep reports a person can read: allocators whose lines agree share one legend entry, yaw is
unwrapped, fault times and divergence are marked, limits are rounded for display, PNGs stay small; sweep.md
puts a summary first; every markdown table escapes `|`."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from allocbench.analysis.figure_marks import (
    agreement_groups,
    group_label,
    limit_text,
    plot_tolerance,
    round_display,
    unwrap_deg,
)
from allocbench.analysis.figures import (
    attitude_errors_deg,
    attitude_errors_unwrapped_deg,
    fig_attitude_error,
    fig_thrust_history,
    fig_trajectory,
)
from allocbench.analysis.report_data import load_report_data
from allocbench.suite.leaderboard import ROW_METRICS, leaderboard_markdown
from conftest import dump_toml, short
from test_report import make_results_folder
from test_robustness import allocbench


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


# --- figures -----------------------------------------------------------------------------------------------


def _curves() -> dict[str, np.ndarray]:
    t = np.linspace(0.0, 10.0, 101)
    base = np.column_stack([np.sin(t), 4.0 * np.cos(t)])  # ranges 2 and 8: the narrower one decides
    return {
        "wls": base,
        "daqp": base + 4e-4,  # within 1e-3 of wls
        "pinv": base + np.where(t > 5, 0.3, 0.0)[:, None],
        "quadprog": base - 9e-4,  # within 1e-3 of wls (the group's first member), 1.3e-3 from daqp
        "admm": base[:50],  # diverged half-way: never grouped with a full flight
        "osqp": base + 2e-3,
    }


def test_plot_tolerance_is_a_thousandth_of_the_narrowest_range_rounded_down():
    curves = _curves()
    span = float(np.ptp(np.concatenate([c[:, 0] for c in curves.values()])))  # 2 + 0.3 + 2.9e-3
    assert 2.0 < span < 2.4
    assert plot_tolerance(curves) == 1e-3  # floor(log10(2.3e-3)) = -3
    assert plot_tolerance({"a": np.full((5, 2), 3.0)}) == 0.0
    assert plot_tolerance({"a": np.array([0.0, 0.05]), "b": np.array([np.nan, 0.0])}) == pytest.approx(1e-5)


def test_agreement_groups_and_their_labels():
    groups = agreement_groups(_curves(), 1e-3)
    assert groups == [["wls", "daqp", "quadprog"], ["pinv"], ["admm"], ["osqp"]]
    kinds = {"wls": "completed", "daqp": "completed", "quadprog": "failed"}
    assert agreement_groups({k: _curves()[k] for k in kinds}, 1e-3, kinds) == [["wls", "daqp"], ["quadprog"]]
    assert group_label(["wls", "daqp", "quadprog"], 1e-3, "m") == "wls, daqp, quadprog (agree to 1e-3 m)"
    assert group_label(["pinv (diverged)"], 1e-3, "m") == "pinv (diverged)"
    assert group_label(["a", "b"], 0.0, "N") == "a, b (agree exactly)"
    long = group_label(["admm-box", "daqp", "quadprog", "qpsolvers:quadprog", "clarabel"], 1e-2, "N")
    assert long == "admm-box, daqp, quadprog,\nqpsolvers:quadprog, clarabel\n(agree to 1e-2 N)"


def _yaw_crossing(yaw_error_deg: np.ndarray) -> pd.DataFrame:
    """A timeseries whose yaw (wrapped to ±180° as a simulator reports it) leads a zero reference by
    `yaw_error_deg`; roll and pitch follow their references."""
    n = len(yaw_error_deg)
    wrapped = (np.radians(yaw_error_deg) + np.pi) % (2 * np.pi) - np.pi
    data = {"t": np.arange(n) * 0.1}
    for i in range(6):
        data[f"eta.{i}"] = wrapped if i == 5 else np.zeros(n)
    for i in range(6):
        data[f"eta_ref.{i}"] = np.zeros(n)
    return pd.DataFrame(data)


def test_yaw_error_is_unwrapped_through_180_degrees():
    true = np.linspace(170.0, 200.0, 31)  # through +180°: wrapped, 180° -> -180° and 200° -> -160°
    ts = _yaw_crossing(true)
    wrapped = attitude_errors_deg(ts)[:, 2]
    assert wrapped[-1] == pytest.approx(-160.0) and np.max(np.abs(np.diff(wrapped))) > 300
    unwrapped = attitude_errors_unwrapped_deg(ts)
    np.testing.assert_allclose(unwrapped[:, 2], true, atol=1e-9)
    np.testing.assert_allclose(unwrapped[:, :2], 0.0)
    back = np.array([-170.0, 179.0, -179.0, np.nan, 178.0])  # a NaN sample is kept, the rest unwrapped
    np.testing.assert_allclose(unwrap_deg(back), [-170.0, -181.0, -179.0, np.nan, -182.0])


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (-41.9536, "-42"),
        (54.4632, "54.5"),
        (65.0, "65"),
        (-45.0, "-45"),
        (0.012345, "0.0123"),
        (1234.5, "1234"),
        (0.0, "0"),
        (-0.0004, "-0.0004"),
        (7.25, "7.25"),
    ],
)
def test_round_display(value, text):
    assert round_display(value) == text


def test_limit_text_rounds_t200_limits():
    assert limit_text([-41.9536] * 8, [54.4632] * 8) == "-42 / +54.5 N"
    assert limit_text([-45.0, -41.9536], [54.4632, 65.0]) == "-45…-42 / +54.5…+65 N"
    assert limit_text([-45.0], [65.0]) == "-45 / +65 N"


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """pinv, admm completed (noisy, distinct), my.plugin:Alloc diverged half-way (test_report's folder)."""
    return load_report_data(make_results_folder(tmp_path_factory.mktemp("figs") / "run"))


def _legend_texts(fig) -> list[str]:
    legends = fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    return [t.get_text() for leg in legends for t in leg.get_texts()]


def _x_marks(ax) -> int:
    return sum(1 for line in ax.get_lines() if line.get_marker() == "X" and len(line.get_xdata()) == 1)


def test_diverged_flight_is_marked_with_an_x_and_a_legend_entry(synthetic):
    fig = fig_trajectory(synthetic)
    plane, depth, err = fig.axes[:3]
    assert depth.get_title() == "depth z (positive down)" and depth.yaxis_inverted()
    assert [_x_marks(ax) for ax in (plane, depth, err)] == [1, 1, 1]
    assert "last step of a diverged flight" in _legend_texts(fig)
    ts = synthetic.timeseries["my.plugin:Alloc"]
    x_line = next(line for line in err.get_lines() if line.get_marker() == "X")
    assert x_line.get_xdata()[0] == pytest.approx(float(ts["t"].iloc[-1]))
    thrust = fig_thrust_history(synthetic, synthetic.flown)
    assert [_x_marks(ax) for ax in thrust.axes[:8]] == [1] * 8
    assert "last step of a diverged flight" in _legend_texts(thrust)
    att = fig_attitude_error(synthetic)
    assert [_x_marks(ax) for ax in att.axes[:3]] == [1, 1, 1]
    assert "last step of a diverged flight" in _legend_texts(att)


def test_fault_times_are_drawn_and_named(synthetic):
    from allocbench.model.scenario_types import Fault

    synthetic.scenario = _with_faults(
        synthetic.scenario, [Fault(0.05, "T5", "off"), Fault(0.05, "T6", "off"), Fault(0.08, "T1", "efficiency", 0.5)]
    )
    fig = fig_thrust_history(synthetic, synthetic.flown)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == [" fault: T5, T6 off", " fault: T1 efficiency 0.5"]
    for ax in fig.axes[:8]:
        vertical = [line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() == ":"]
        assert vertical == [0.05, 0.08]
    assert "thrust limits -45 / +65 N" in _legend_texts(fig)


def _with_faults(scenario, faults):
    import dataclasses

    return dataclasses.replace(scenario, faults=tuple(faults))


@pytest.fixture(scope="module")
def flown(tmp_path_factory, circle_data_module):
    """`allocbench run` of the circle cut to 3 s with pinv, wls and daqp (the scenario has no duration
    override, so the test writes the cut scenario; docs/scenario-format.md)."""
    tmp = tmp_path_factory.mktemp("flown")
    path = tmp / "circle.toml"
    path.write_text(dump_toml(short(circle_data_module, 3.0)))
    proc = allocbench("run", path, "-a", "pinv", "-a", "wls", "-a", "daqp", "--out", tmp / "out", "-q", "-j", "1")
    assert proc.returncode == 0, proc.stderr
    return tmp / "out" / circle_data_module["name"]


@pytest.fixture(scope="module")
def circle_data_module():
    from conftest import CIRCLE, scenario_data

    return scenario_data(CIRCLE)


def test_report_pngs_of_a_real_run_are_small(flown):
    from PIL import Image

    pngs = sorted((flown / "figures").glob("*.png"))
    assert [p.stem for p in pngs] == sorted(
        [
            "attitude_error",
            "energy_per_thruster",
            "energy_total",
            "position_error",
            "solve_time",
            "thrust_history",
            "trajectory",
            "wrench_error",
        ]
    )
    for png in pngs:
        with Image.open(png) as im:
            assert im.width <= 2400, (png.name, im.size)
            assert im.info["dpi"] == pytest.approx((150, 150), abs=0.02)  # stored in dots per metre
        assert png.stat().st_size <= 1_500_000, png.name
    assert sum(p.stat().st_size for p in pngs) <= 1_500_000 * 2


def test_real_run_exact_solvers_share_one_legend_entry(flown):
    data = load_report_data(flown)
    labels = _legend_texts(fig_trajectory(data))
    grouped = [label for label in labels if "wls" in label]
    assert len(grouped) == 1 and "daqp" in grouped[0] and "agree to 1e-" in grouped[0], labels
    thrust = _legend_texts(fig_thrust_history(data, data.flown))
    assert sum("daqp" in label for label in thrust) == 1


# --- sweeps ------------------------------------------------------------------------------------------------

TWO_FACTORS = """allocators = ["pinv", "wls"]
seeds = [0]
metrics = ["position_rmse_m"]
[grid]
"current.speed" = [0.0, 0.25]
"current.sideslip_deg" = [0.0, 90.0]
"""


@pytest.fixture
def two_factors(tmp_path):
    """4 cells, one seed: pinv's RMSE = speed + sideslip / 100, wls's twice that; wls diverges at (0.25, 90)."""
    from allocbench import sweep
    from test_trust_sweep import _fake_sweep, _sweep_folder

    _, cells, _ = _sweep_folder(tmp_path / "probe", TWO_FACTORS)
    results = {}
    for c in cells:
        v = c.params["current.speed"] + c.params["current.sideslip_deg"] / 100
        wls = ("diverged", "t = 1 s: state is not finite", {"position_rmse_m": 9.0}) if v == 1.15 else None
        results[c.id] = {
            "pinv": ("completed", "", {"position_rmse_m": v}),
            "wls": wls or ("completed", "", {"position_rmse_m": 2 * v}),
        }
    out = _fake_sweep(tmp_path, TWO_FACTORS, results)
    sweep.write_sweep_report(out)
    return (out / "sweep.md").read_text()


def test_sweep_md_puts_a_summary_per_allocator_and_factor_first(two_factors):
    md = two_factors
    assert md.index("## Summary") < md.index("## Outcomes") < md.index("## Per grid point")
    assert md.index("## Per grid point") < md.index("### position_rmse_m [m]")
    assert "| allocator | completed | position_rmse_m [m] |" in md
    assert "| pinv | 4/4 | 0.575 |" in md and "| wls | 3/4 | 0.7667 |" in md
    assert "| current.speed | pinv | wls |" in md
    assert "| 0 | 0.45 | 0.9 |" in md and "| 0.25 | 0.7 | 0.5 (1 not completed) |" in md
    assert "| current.sideslip_deg | pinv | wls |" in md
    assert "| 0 | 0.125 | 0.25 |" in md and "| 90 | 1.025 | 1.8 (1 not completed) |" in md


def test_sweep_md_says_once_that_intervals_need_three_replicates(two_factors):
    md = two_factors
    assert "no interval" not in md
    rule = "No intervals: every grid point has n = 1 completed replicate(s); an interval needs n >= 3"
    assert md.count(rule) == 1
    assert "| 0 | 0 | 0 | 0 | – |" in md  # the per-cell table: the bare value


def test_fault_tick_labels_share_their_ending_and_wrap():
    from allocbench.sweep.plots import tick_labels

    cases = ["none", "T1 at 25 % (unknown to the allocator)", "T2+T3 at 25 % (unknown to the allocator)"]
    assert tick_labels(cases) == (["none", "T1", "T2+T3"], " at 25 % (unknown to the allocator)")
    assert tick_labels(["none", "T1+T2", "T1+T3 stuck at 10 N"]) == (["none", "T1+T2", "T1+T3 stuck at\n10 N"], "")
    assert tick_labels(["none", "T1"]) == (["none", "T1"], "")


TWO_CELLS = """allocators = ["pinv", "wls"]
seeds = [0]
[grid]
"current.speed" = [0.0, 0.25]
"""


def test_a_sweep_keeps_no_timeseries_unless_asked(tmp_path):
    from allocbench import sweep
    from allocbench.results import read_manifest
    from allocbench.sweep.storage import TIMESERIES_NOT_KEPT
    from test_sweep import _write_sweep

    path = _write_sweep(tmp_path / "spec", TWO_CELLS, duration=1.0)
    result = sweep.run_sweep(path, out=tmp_path / "out", workers=1)
    assert result.ok and sorted(result.ran) == ["0000-s0", "0001-s0"]
    for cell in result.ran:
        folder = result.folder / "cells" / cell
        assert not (folder / "timeseries").exists()
        assert read_manifest(folder)["timeseries"] == TIMESERIES_NOT_KEPT
        assert (folder / "metrics.csv").exists() and (folder / "scenario.toml").exists()
        assert load_report_data(folder).notes == {
            "pinv": f"timeseries {TIMESERIES_NOT_KEPT}",
            "wls": f"timeseries {TIMESERIES_NOT_KEPT}",
        }
    df = pd.read_csv(result.folder / "sweep.csv")
    assert df["position_rmse_m"].notna().all() and len(df) == 4
    again = sweep.run_sweep(path, out=tmp_path / "out", resume=True)  # complete without timeseries
    assert again.ran == [] and sorted(again.skipped) == ["0000-s0", "0001-s0"]
    kept = sweep.run_sweep(path, out=tmp_path / "kept", workers=1, keep_timeseries=True)
    for cell in kept.ran:
        folder = kept.folder / "cells" / cell
        assert sorted(p.name for p in (folder / "timeseries").iterdir()) == ["pinv.parquet", "wls.parquet"]
        assert "timeseries" not in read_manifest(folder)


def test_t200_figures_group_agreeing_allocators(tmp_path):
    from conftest import SCENARIOS, scenario_data

    data = scenario_data(SCENARIOS / "bluerov2_heavy_t200_circle_current.toml")
    path = tmp_path / "t200.toml"
    path.write_text(dump_toml(short(data, 1.0)))
    args = ["-a", "pinv", "-a", "wls", "-a", "daqp"]
    proc = allocbench("run", path, *args, "--out", tmp_path / "out", "-q", "-j", "1")
    assert proc.returncode == 0, proc.stderr
    report = load_report_data(tmp_path / "out" / data["name"])
    from allocbench.analysis.figures_t200 import fig_bus_voltage, fig_pwm_current

    for fig in (fig_pwm_current(report, report.flown), fig_bus_voltage(report, report.flown)):
        labels = _legend_texts(fig)
        assert sum("wls" in label for label in labels) == 1 and sum("daqp" in label for label in labels) == 1
        assert any("wls, daqp" in label and "(agree to 1e-" in label for label in labels), labels
    text = (tmp_path / "out" / data["name"] / "report.md").read_text(encoding="utf-8")
    assert "8 thrusters, limits -42 / +54.5 N." in text


def test_thrust_history_draws_every_allocator_of_its_groups(synthetic):
    import copy

    from allocbench.analysis.figures import default_history

    data = copy.copy(synthetic)
    base = synthetic.timeseries["pinv"]
    names = ["pinv", "admm", "daqp", "quadprog", "osqp", "proxqp", "piqp", "clarabel", "highs"]
    data.timeseries, data.manifest = {}, {**synthetic.manifest, "allocators": {}}
    for i, name in enumerate(names):
        ts = base.copy()
        shift = 5.0 * (i if name != "quadprog" else names.index("daqp"))  # quadprog flies daqp's thrust
        for col in [c for c in ts.columns if c.startswith("f_cmd.")]:
            ts[col] = ts[col] + shift
        data.timeseries[name] = ts
        data.manifest["allocators"][name] = {"outcome": "completed"}
    subset = default_history(data)  # 8 groups > HISTORY_MAX = 6: the palette's first six groups
    assert subset == ["pinv", "admm", "daqp", "quadprog", "osqp", "proxqp", "piqp"]
    fig = fig_thrust_history(data, subset)
    assert fig._suptitle.get_text() == "commanded thrust per thruster (7 of 9 allocators shown: those in the legend)"
    labels = _legend_texts(fig)
    assert "daqp, quadprog (agree to 1e-2 N)" in labels and "clarabel" not in labels


def test_the_wrench_error_figure_plots_the_delivered_wrench_as_the_metric_does(synthetic):
    """Figure (h) and the wrench_error_* metrics both measure K f_act − τ_des: with T1 delivering nothing
    (a dead thruster the allocator does not know of) the figure's rms equals the metric's, and differs from
    the commanded error ‖K f_cmd − τ_des‖."""
    import dataclasses

    import numpy as np

    from allocbench.analysis.figures import wrench_errors
    from allocbench.model.thrusters import configuration_matrix
    from allocbench.sim.metrics import compute_metrics

    ts = synthetic.timeseries["pinv"].copy()
    first = next(c for c in ts.columns if c.startswith("f_act."))
    ts[first] = 0.0
    data = dataclasses.replace(synthetic, timeseries={"pinv": ts})
    force, moment = wrench_errors(data, "pinv")
    metrics = compute_metrics(ts, synthetic.scenario)
    assert np.sqrt(np.mean(force**2)) == pytest.approx(metrics["wrench_error_force_rms_N"], rel=1e-12)
    assert np.sqrt(np.mean(moment**2)) == pytest.approx(metrics["wrench_error_moment_rms_Nm"], rel=1e-12)
    K = configuration_matrix(synthetic.scenario)
    f_cmd = ts[[c for c in ts.columns if c.startswith("f_cmd.")]].to_numpy()
    tau = ts[[c for c in ts.columns if c.startswith("tau_des.")]].to_numpy()
    commanded = np.linalg.norm((f_cmd @ K.T - tau)[:, :3], axis=1)
    assert np.abs(force - commanded).max() > 1.0
