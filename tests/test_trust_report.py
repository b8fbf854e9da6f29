"""Results you can trust at first sight: plausibility warnings, reviewer-grade figures, flagged outcomes."""

from __future__ import annotations

import copy
import math
import warnings

import numpy as np
import pandas as pd
import pytest

from allocbench.analysis.figures import (
    FIGURES,
    fig_attitude_error,
    fig_energy_total,
    fig_position_error,
    fig_solve_time,
    fig_thrust_history,
    fig_trajectory,
    fig_wrench_error,
)
from allocbench.analysis.report import render_markdown, write_report
from allocbench.analysis.report_data import NO_SATURATION, ReportData, load_report_data, saturation_note
from allocbench.analysis.styles import allocator_style
from allocbench.model.scenario import PlausibilityWarning, parse_scenario
from allocbench.model.thrusters import configuration_matrix
from allocbench.sim.metrics import columns
from conftest import SCENARIOS, dump_toml, short
from test_report import make_results_folder, synthetic_timeseries
from test_robustness import allocbench


def slipped(data: dict) -> dict:
    """The circle with every plausibility slip: T1 in mm, T5's direction of length 2, radian angles."""
    d = copy.deepcopy(data)
    d["thrusters"]["unit"][0]["position"] = [156.0, 111.0, 85.0]
    d["thrusters"]["unit"][4]["direction"] = [0.0, 0.0, -2.0]
    d["current"] = {"speed": 0.3, "angle_of_attack_deg": 0.0, "sideslip_deg": 0.5236}
    d["trajectory"]["heading"] = "fixed"
    d["trajectory"]["heading_deg"] = 1.5708
    return d


SLIP_WARNINGS = (
    "current.sideslip_deg: 0.5236 looks like radians (non-zero, at most 2π, not a multiple of 0.5°); "
    "this key is in degrees (0.5236 rad = 30°)",
    "thrusters.unit[4].direction: length 2, not 1: normalised to [0, 0, -1]",
    "trajectory.heading_deg: 1.5708 looks like radians (non-zero, at most 2π, not a multiple of 0.5°); "
    "this key is in degrees (1.5708 rad = 90°)",
    "thrusters.unit.position: 1 of 8 thrusters (T1) farther from the origin than 10 x the vehicle's size "
    "(mass / water_density)^(1/3) = 0.238 m (up to 209.5 m); positions are in metres (millimetres given?)",
)


def test_plausibility_warnings_exact_text(circle_data):
    with pytest.warns(PlausibilityWarning) as record:
        sc = parse_scenario(dump_toml(slipped(circle_data)), "slip.toml")
    assert sc.plausibility_warnings == SLIP_WARNINGS
    assert [str(w.message) for w in record if w.category is PlausibilityWarning] == [
        f"slip.toml: {w}" for w in SLIP_WARNINGS
    ]


def test_waypoint_headings_in_radians_warn(circle_data):
    d = copy.deepcopy(circle_data)
    d["trajectory"] = {
        "kind": "waypoints",
        "duration": 10.0,
        "waypoints": [[0, 0, 0, 0], [1, 0, 0, 0.7854], [1, 1, 0, 1.5708]],
    }
    with pytest.warns(PlausibilityWarning):
        sc = parse_scenario(dump_toml(d))
    assert sc.plausibility_warnings == (
        "trajectory.waypoints: headings 0.7854, 1.5708 look like radians (non-zero, at most 2π, not multiples "
        "of 0.5°); the fourth column is in degrees",
    )
    d["trajectory"]["waypoints"][2][3] = 90.0  # one heading clearly in degrees: no warning
    assert parse_scenario(dump_toml(d)).plausibility_warnings == ()


def test_no_plausibility_warning_without_a_slip(circle_data):
    with warnings.catch_warnings():
        warnings.simplefilter("error", PlausibilityWarning)
        for path in sorted(SCENARIOS.glob("*.toml")) + sorted(SCENARIOS.glob("ci/*.toml")):
            warnings.filterwarnings("ignore", message=".*thruster matrix K has rank")
            assert parse_scenario(path.read_text(), str(path)).plausibility_warnings == ()
        d = copy.deepcopy(circle_data)
        d["trajectory"]["heading"] = "tangent"
        d["trajectory"]["heading_deg"] = 0.7854  # not used with a tangent heading
        d["current"] = {"speed": 0.0, "sideslip_deg": 0.5236}  # not used in still water
        assert parse_scenario(dump_toml(d)).plausibility_warnings == ()
        d["current"] = {"speed": 0.3, "sideslip_deg": 1.0, "angle_of_attack_deg": 2.5}  # round degrees
        d["thrusters"]["unit"][0]["direction"] = [0.7071, -0.7071, 0.0]  # |d| - 1 = -5e-5
        assert parse_scenario(dump_toml(d)).plausibility_warnings == ()


def test_validate_prints_each_warning_on_one_line(circle_data, tmp_path):
    path = tmp_path / "slip.toml"
    path.write_text(dump_toml(slipped(circle_data)))
    proc = allocbench("validate", path)
    assert proc.returncode == 0
    assert proc.stdout.startswith(f"{path}: ok, 8 thrusters, rank K = 6")
    assert proc.stderr.splitlines() == [f"warning: {path}: {w}" for w in SLIP_WARNINGS]


def test_run_prints_the_warnings_and_the_no_saturation_note(circle_data, tmp_path):
    d = short(circle_data, 1.0)
    d["thrusters"]["unit"][4]["direction"] = [0.0, 0.0, -2.0]
    path = tmp_path / "calm.toml"
    path.write_text(dump_toml(d))
    proc = allocbench("run", path, "-a", "pinv", "--out", tmp_path / "out", "--no-report", "-q")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert f"warning: {path}: thrusters.unit[4].direction: length 2, not 1: normalised to [0, 0, -1]" in lines
    assert f"warning: {d['name']}: {NO_SATURATION}" in lines


# --------------------------------------------------------------------------------------------
# report


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return make_results_folder(tmp_path_factory.mktemp("trust") / "run")


@pytest.fixture
def data(folder):
    return load_report_data(folder)


def test_saturation_note_only_for_a_completed_unsaturated_pinv(data):
    assert saturation_note("completed", 0.0) == NO_SATURATION
    assert saturation_note("completed", 0.05) is None
    assert saturation_note("diverged", 0.0) is None
    assert saturation_note(None, math.nan) is None  # pinv did not fly
    figures = {key: data.folder / "figures" / f"{key}.png" for key, _, _ in FIGURES}
    assert NO_SATURATION not in render_markdown(data, figures)  # the synthetic pinv saturates
    m = data.metrics
    m.loc[(m["allocator"] == "pinv") & (m["metric"] == "saturation_fraction"), "value"] = 0.0
    assert f"**Warnings:**\n\n- {NO_SATURATION}\n" in render_markdown(data, figures)
    data.metrics = m[m["allocator"] != "pinv"]
    assert NO_SATURATION not in render_markdown(data, figures)


def test_report_png_150_dpi_and_vector_copies(folder):
    from PIL import Image

    text = write_report(folder, formats=("svg", "pdf")).read_text(encoding="utf-8")
    for key, _, _ in FIGURES:
        with Image.open(folder / "figures" / f"{key}.png") as im:
            assert im.info["dpi"] == pytest.approx((150, 150), abs=0.02)  # PNG stores dots per metre
        assert b"<svg" in (folder / "figures" / f"{key}.svg").read_bytes()[:500]
        assert (folder / "figures" / f"{key}.pdf").read_bytes().startswith(b"%PDF-")
        assert f"Also as [SVG](figures/{key}.svg), [PDF](figures/{key}.pdf)." in text


def test_report_format_option(folder):
    proc = allocbench("report", folder, "--format", "gif")
    assert (proc.returncode, proc.stderr.strip()) == (
        2,
        "error: --format: unknown format 'gif'; expected one of png, svg, pdf",
    )


def _texts(fig) -> list[str]:
    texts = [fig._suptitle.get_text()] if fig._suptitle else []
    for ax in fig.axes:
        texts.append(ax.get_title())
    return texts


def _legend_labels(fig) -> list[str]:
    return [
        t.get_text()
        for leg in fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
        for t in leg.get_texts()
    ]


def test_figures_flag_outcomes_and_leave_the_slug_out(data):
    data.manifest["allocators"]["admm"]["outcome"] = "failed"
    subset = data.flown
    figs = [
        fig_trajectory(data),
        fig_position_error(data),
        fig_attitude_error(data),
        fig_thrust_history(data, subset),
        fig_solve_time(data),
        fig_wrench_error(data),
    ]
    for fig in figs:
        assert all(data.scenario.name not in t for t in _texts(fig))
        assert {"pinv", "admm (failed)", "my.plugin:Alloc (diverged)"} <= set(_legend_labels(fig))
    energy = fig_energy_total(data)
    assert [t.get_text() for t in energy.axes[0].get_yticklabels()] == [
        "pinv",
        "admm (failed)",
        "my.plugin:Alloc (diverged)",
    ]
    rows = render_markdown(data, {key: data.folder / "figures" / f"{key}.png" for key, _, _ in FIGURES})
    assert "| admm (failed) |" in rows


def test_trajectory_is_a_horizontal_plane_view(data):
    fig = fig_trajectory(data)
    plane = fig.axes[0]
    assert plane.name == "rectilinear"  # no 3-D panel
    assert (plane.get_xlabel(), plane.get_ylabel()) == ("y east [m]", "x north [m]")
    assert plane.get_aspect() == 1.0
    ts = data.timeseries["pinv"]
    line = next(ln for ln in plane.get_lines() if ln.get_label() == "pinv")
    assert np.array_equal(line.get_xdata(), ts["eta.y"]) and np.array_equal(line.get_ydata(), ts["eta.x"])
    att = fig_attitude_error(data)
    assert [ax.get_ylabel() for ax in att.axes] == [
        "roll error φ − φ_ref [°]",
        "pitch error θ − θ_ref [°]",
        "yaw error ψ − ψ_ref [°]",
    ]


def test_exact_allocators_get_distinct_markers():
    exact = ["wls", "admm-box", "daqp", "osqp", "proxqp", "qpsolvers:daqp", "my.plugin:Alloc"]
    styles = [allocator_style(n) for n in exact]
    assert len({s["marker"] for s in styles[:5]}) == 5
    assert len({(s["marker"], s["markevery"], s["color"]) for s in styles}) == len(exact)
    assert allocator_style("qpsolvers:daqp")["markerfacecolor"] == "none"


def _seven_thruster_data(data, circle_data) -> ReportData:
    d = copy.deepcopy(circle_data)
    del d["thrusters"]["unit"][7]
    if "weights" in d.get("allocation", {}):
        d["allocation"]["weights"] = d["allocation"]["weights"][:7]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = parse_scenario(dump_toml(d))
    ts = {n: synthetic_timeseries(sc, seed=i) for i, n in enumerate(["pinv", "admm"])}
    return ReportData(
        data.folder,
        {"allocators": {n: {"outcome": "completed"} for n in ts}},
        pd.DataFrame(columns=["scenario", "allocator", "metric", "value", "unit"]),
        sc,
        ts,
    )


def test_thrust_history_ticks_on_every_panel_and_no_empty_panel(data, circle_data):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    for d, panels in ((data, 8), (_seven_thruster_data(data, circle_data), 7)):
        fig = fig_thrust_history(d, d.flown)
        FigureCanvasAgg(fig).draw()
        plots = [ax for ax in fig.axes if ax.axison]
        assert len(plots) == panels
        for ax in plots:
            assert ax.get_lines(), "every panel shows data"
            assert all(t.get_visible() and t.get_text() for t in ax.get_xticklabels())
        spare = [ax for ax in fig.axes if not ax.axison]
        assert len(spare) == (0 if panels == 8 else 1)
        if spare:  # the spare slot holds the legend
            assert spare[0].get_legend() is not None and not fig.legends


def test_wrench_error_uses_the_data_range_and_marks_exact_zeros(data):
    K = configuration_matrix(data.scenario)
    ts = data.timeseries["pinv"].copy()
    exact = columns(ts, "f_cmd") @ K.T
    exact[:, 0] += np.where(np.arange(len(ts)) % 2 == 0, 0.0, 3e-13)  # odd steps: 3e-13 N, even: zero
    exact[:, 3] += 2e-11
    for i, c in enumerate(c for c in ts.columns if c.startswith("tau_des.")):
        ts[c] = exact[:, i]
    data.timeseries = {"pinv": ts}
    fig = fig_wrench_error(data)
    force, moment = fig.axes[0], fig.axes[1]
    assert force.get_ylim() == pytest.approx((1e-13, 1e-12), rel=1e-9)
    assert moment.get_ylim() == pytest.approx((1e-11, 1e-10), rel=1e-9)
    zeros = [ln for ln in force.get_lines() if ln.get_marker() == "|"]
    assert len(zeros) == 1 and np.array_equal(zeros[0].get_xdata(), ts["t"].to_numpy()[::2])
    assert not [ln for ln in moment.get_lines() if ln.get_marker() == "|"]
