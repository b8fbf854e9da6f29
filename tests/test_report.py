"""report: report.md and figures regenerated from a results folder's files alone."""

from __future__ import annotations

import contextlib
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from allocbench.analysis.compare import fmt_number
from allocbench.analysis.figures import FIGURES
from allocbench.analysis.report import render_markdown, write_report
from allocbench.analysis.report_data import load_report_data
from allocbench.analysis.styles import HISTORY_MAX, PALETTE, allocator_style, history_subset
from allocbench.model.scenario import parse_scenario
from allocbench.model.thrusters import configuration_matrix, thrust_limits
from allocbench.results import ResultsError, RunWriter, read_manifest
from allocbench.sim.loop import Run, timeseries_columns
from allocbench.sim.metrics import compute_metrics
from conftest import CIRCLE

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
STEPS = 60


def synthetic_timeseries(scenario, seed: int, steps: int = STEPS) -> pd.DataFrame:
    """A few control steps with the recorded column names and plausible values."""
    rng = np.random.default_rng(seed)
    names = scenario.thrusters.names
    cols = timeseries_columns(names)
    dt = scenario.simulation.dt
    t = np.arange(steps) * dt
    f_min, f_max = thrust_limits(scenario)
    K = configuration_matrix(scenario)
    phase = 2 * np.pi * t / 20.0
    eta_ref = np.column_stack(
        [2.5 * np.cos(phase), 2.5 * np.sin(phase), 0.05 * t, np.zeros(steps), np.zeros(steps), np.zeros(steps)]
    )
    eta = eta_ref + rng.normal(0, 0.01, eta_ref.shape)
    f_cmd = np.clip(rng.normal(0, 20, (steps, len(names))), f_min, f_max)
    f_cmd[:5, 0] = f_max[0]  # a few saturated steps
    tau_des = f_cmd @ K.T + rng.normal(0, 0.05, (steps, 6))
    data = {
        "t": t,
        "solve_time_ns": rng.integers(5_000, 80_000, steps),
        "iterations": pd.array(rng.integers(1, 20, steps), dtype="Int64"),
        "status": pd.Categorical(["solved"] * steps),
    }
    blocks = {
        "eta_ref": eta_ref,
        "eta": eta,
        "nu": rng.normal(0, 0.1, (steps, 6)),
        "tau_des": tau_des,
        "tau_act": f_cmd @ K.T,
        "f_cmd": f_cmd,
        "f_act": f_cmd,
    }
    for c in cols[4:-2]:
        prefix, _, part = c.partition(".")
        idx = [x.partition(".")[2] for x in cols if x.startswith(prefix + ".")].index(part)
        data[c] = blocks[prefix][:, idx]
    data["cost_gap_rel"] = np.abs(rng.normal(0, 1e-6, steps))
    data["thrust_error_N"] = np.abs(rng.normal(0, 1e-4, steps))
    ts = pd.DataFrame(data)
    assert list(ts.columns) == cols
    return ts


def make_results_folder(folder):
    """A results folder written by the real RunWriter from synthetic timeseries (nothing flown)."""
    scenario = parse_scenario(CIRCLE.read_text(), str(CIRCLE))
    writer = RunWriter(folder, scenario, calibration_ns=12_345.0, command=["allocbench", "run", "circle.toml"])
    for i, (name, status) in enumerate([("pinv", "completed"), ("admm", "completed"), ("my.plugin:Alloc", "diverged")]):
        ts = synthetic_timeseries(scenario, seed=i, steps=STEPS if status == "completed" else STEPS // 2)
        if name == "pinv":
            ts["iterations"] = pd.array([None] * len(ts), dtype="Int64")
        writer.add(
            Run(
                scenario=scenario,
                allocator=name,
                timeseries=ts,
                metrics=compute_metrics(ts, scenario),
                status=status,
                message="t = 0.30 s: state is not finite" if status == "diverged" else "",
                setup_time_s=1e-3,
            )
        )
    writer.add_failure("broken", "error", "could not build: solver missing")
    writer.close(True)
    return folder


@contextlib.contextmanager
def no_flying():
    """Fail loudly if the report tries to fly anything."""
    import allocbench.execution.runner
    import allocbench.sim.loop

    def boom(*args, **kwargs):
        raise AssertionError("the report must not re-run anything")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(allocbench.sim.loop, "simulate", boom)
        mp.setattr(allocbench.execution.runner, "simulate", boom)
        mp.setattr(allocbench.execution.runner, "fly", boom)
        yield


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    """A synthetic results folder and its report, generated once for the module (figures are slow)."""
    folder = make_results_folder(tmp_path_factory.mktemp("report") / "run")
    with no_flying():
        write_report(folder)
    return folder


@pytest.fixture
def results_folder(tmp_path):
    return make_results_folder(tmp_path / "run")


def assert_png(path):
    assert path.exists(), path
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 5_000, path


def table_rows(text: str, first_header: str) -> dict[str, list[str]]:
    """Rows of the markdown table whose header starts with `first_header`, keyed by first cell."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    assert lines[start - 2].startswith("Table:"), "a one-line title must precede every table"
    rows = {}
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split(" | ")]
        rows[cells[0]] = cells
    return rows


def test_report_from_files_alone(reported):
    results_folder = reported
    text = (results_folder / "report.md").read_text(encoding="utf-8")
    manifest = read_manifest(results_folder)
    metrics = pd.read_csv(results_folder / "metrics.csv")

    assert text.startswith("# allocbench report: bluerov2-heavy-circle")
    assert manifest["scenario_sha256"] in text
    assert "12.35 µs" in text  # calibration time
    assert "allocbench run circle.toml" in text

    rows = table_rows(text, "allocator")  # the first metrics table
    assert set(rows) == {"pinv", "admm", "my.plugin:Alloc (diverged)"}  # not completed: flagged
    header = next(line for line in text.splitlines() if line.startswith("| allocator | pos RMSE"))
    assert "pos RMSE [m]" in header and "E_el [J]" in header
    for label, cells in rows.items():
        name = label.removesuffix(" (diverged)")  # noqa: F841 (read by the query string as @name)
        rmse = metrics.query("allocator == @name and metric == 'position_rmse_m'")["value"].iloc[0]
        assert cells[1] == fmt_number(rmse)

    outcomes = table_rows(text, "allocator | outcome")
    assert outcomes["broken"][1] == "**error**"
    assert "could not build: solver missing" in outcomes["broken"][4]
    assert outcomes["my.plugin:Alloc"][1] == "**diverged**"
    assert "state is not finite" in outcomes["my.plugin:Alloc"][4]
    assert outcomes["pinv"][1] == "completed"

    versions = table_rows(text, "distribution")
    assert "numpy" in versions

    for key, title, _ in FIGURES:
        png = results_folder / "figures" / f"{key}.png"
        assert_png(png)
        assert f"({png.relative_to(results_folder).as_posix()})" in text
        assert f"### {title}" in text
    assert not list(results_folder.rglob("*.tmp")), "atomic writes leave no temporary files"


def test_deleted_figures_are_regenerated(reported):
    results_folder = reported
    figures = results_folder / "figures"
    for f in figures.glob("*.png"):
        f.unlink()
    figures.rmdir()
    (results_folder / "report.md").unlink()
    with no_flying():
        assert write_report(results_folder) == results_folder / "report.md"
    assert (results_folder / "report.md").exists()
    for key, _, _ in FIGURES:
        assert_png(figures / f"{key}.png")


def test_report_survives_a_folder_with_no_timeseries(results_folder):
    for f in (results_folder / "timeseries").glob("*.parquet"):
        f.unlink()
    with no_flying():
        text = write_report(results_folder).read_text()
    assert "timeseries file missing" in text
    for key, _, _ in FIGURES:
        assert_png(results_folder / "figures" / f"{key}.png")


def test_colours_depend_on_the_name_only():
    assert allocator_style("admm") == allocator_style("admm")
    assert len({PALETTE[n] for n in PALETTE}) == len(PALETTE)  # built-ins all distinct
    assert allocator_style("qpsolvers:daqp")["color"] != allocator_style("daqp")["color"]
    assert allocator_style("my.plugin:Alloc") == allocator_style("my.plugin:Alloc")
    assert allocator_style("a:b")["color"] != allocator_style("a:c")["color"]
    # stable across processes (no salted hash())
    code = "from allocbench.analysis.styles import allocator_style as s; print(s('my.plugin:Alloc')['color'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == allocator_style("my.plugin:Alloc")["color"]


def test_history_subset_prefers_the_papers_allocators():
    names = ["x:one", "qpsolvers:osqp", "osqp", "daqp", "wls", "admm", "piqp", "pinv", "x:two"]
    subset = history_subset(names)
    assert len(subset) == HISTORY_MAX
    assert {"pinv", "admm"} <= set(subset)
    assert "x:one" not in subset and "qpsolvers:osqp" not in subset
    assert subset == [n for n in names if n in subset]  # run order kept
    assert history_subset(["a", "b"]) == ["a", "b"]


def test_thrust_history_caption_names_what_is_not_drawn(results_folder):
    data = load_report_data(results_folder)
    figures = {key: results_folder / "figures" / f"{key}.png" for key, _, _ in FIGURES}
    data.history = ["admm"]
    text = render_markdown(data, figures)
    assert "only admm are drawn; not drawn: pinv, my.plugin:Alloc" in text
    data.history = list(data.flown)
    assert "not drawn" not in render_markdown(data, figures)


def test_unknown_history_allocator_is_an_error(results_folder):
    with pytest.raises(ResultsError, match="history: no timeseries for 'nope'"):
        write_report(results_folder, history=["nope"])


def test_importing_does_not_import_matplotlib():
    code = "import sys, allocbench.analysis.report, allocbench.analysis.compare; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_figures_drawn_with_a_helper_process_are_the_same_files(reported, tmp_path):
    """write_report(jobs=2) draws HELPER_FIGURES in another process: byte-identical PNGs."""
    import shutil

    from allocbench.analysis.figures import HELPER_FIGURES

    copy = tmp_path / "copy"
    shutil.copytree(reported, copy)
    for f in (copy / "figures").glob("*.png"):
        f.unlink()
    write_report(copy, jobs=2)
    names = sorted(p.name for p in (reported / "figures").glob("*.png"))
    assert names == sorted(f"{key}.png" for key, _, _ in FIGURES) and set(HELPER_FIGURES) < {k for k, _, _ in FIGURES}
    for name in names:
        assert (copy / "figures" / name).read_bytes() == (reported / "figures" / name).read_bytes(), name
    assert (copy / "report.md").read_text() == (reported / "report.md").read_text()
