"""Open-loop bench: demand sampling, reference-decided success/correct, failures, report files.

No test asserts on time (shared, noisy machine): only on counts, rates and files.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linprog

import allocbench as ab
from allocbench import bench
from allocbench.allocators.base import Allocation
from conftest import CIRCLE
from test_check import run_cli


@pytest.fixture(scope="module")
def problem():
    return ab.allocation_problem(ab.load_scenario(CIRCLE))


def lp_attainable(problem, tau) -> bool:
    """Independent LP feasibility test (scipy linprog, not the bench's own HiGHS model)."""
    res = linprog(
        np.zeros(problem.n),
        A_eq=np.asarray(problem.K),
        b_eq=tau,
        bounds=list(zip(problem.f_min, problem.f_max)),
        method="highs",
    )
    assert res.status in (0, 2), res.message
    return res.status == 0


# --- plug-in allocators defined here ------------------------------------------------------


class ClippedPinvLiar:
    """The clipped pseudoinverse, always claiming "solved": inaccurate for problem (6)."""

    name = "liar"

    def __init__(self, problem, tolerance="default"):
        K = np.asarray(problem.K)
        self.M = K.T @ np.linalg.inv(K @ K.T)  # H = I in the circle scenario
        self.lo, self.hi = np.asarray(problem.f_min), np.asarray(problem.f_max)

    def solve(self, tau):
        return Allocation(np.clip(self.M @ tau, self.lo, self.hi), 1, "solved")

    def reset(self):
        pass


class AlwaysRaises(ClippedPinvLiar):
    def solve(self, tau):
        raise RuntimeError("boom")


class RaisesEveryThird(ClippedPinvLiar):
    def __init__(self, problem, tolerance="default"):
        super().__init__(problem, tolerance)
        self.calls = 0

    def solve(self, tau):
        self.calls += 1
        if self.calls % 3 == 0:
            raise RuntimeError("third call")
        return super().solve(tau)


def cannot_build(problem, tolerance="default"):
    raise ValueError("no such solver here")


class Spy(ClippedPinvLiar):
    """Records the order of solve / reset calls."""

    log: list = []

    def solve(self, tau):
        Spy.log.append("solve")
        return super().solve(tau)

    def reset(self):
        Spy.log.append("reset")


# --- demands ------------------------------------------------------------------------------


def test_sample_demands_exact_share_outside_by_lp(problem):
    taus, outside = bench.sample_demands(problem, 60, outside_share=0.25, seed=3)
    assert taus.shape == (60, 6) and outside.shape == (60,) and outside.dtype == bool
    assert outside.sum() == 15
    attainable = np.array([lp_attainable(problem, t) for t in taus])
    np.testing.assert_array_equal(attainable, ~outside)
    # and "far" outside: the bench's radial scale puts them at >= 1.25 x the boundary distance
    s = bench.attainable_scale(problem, taus)
    assert np.all(s[outside] < 1 / 1.2) and np.all(s[~outside] >= 1.0)


def test_sample_demands_deterministic_for_a_seed(problem):
    a, ma = bench.sample_demands(problem, 40, outside_share=0.2, seed=5)
    b, mb = bench.sample_demands(problem, 40, outside_share=0.2, seed=5)
    c, _ = bench.sample_demands(problem, 40, outside_share=0.2, seed=6)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ma, mb)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("share, expected", [(0.0, 0), (1.0, 10), (0.33, 3)])
def test_sample_demands_share_edges(problem, share, expected):
    taus, outside = bench.sample_demands(problem, 10, outside_share=share, seed=0)
    assert outside.sum() == expected
    assert [lp_attainable(problem, t) for t in taus] == list(~outside)


def test_sample_demands_rejects_bad_arguments(problem):
    with pytest.raises(ValueError):
        bench.sample_demands(problem, 0)
    with pytest.raises(ValueError):
        bench.sample_demands(problem, 10, outside_share=1.5)


def test_smooth_sequence_is_smooth_partly_saturating_and_deterministic(problem):
    seq = bench.smooth_sequence(problem, 120, seed=1)
    assert seq.shape == (120, 6)
    np.testing.assert_array_equal(seq, bench.smooth_sequence(problem, 120, seed=1))
    attainable = np.array([lp_attainable(problem, t) for t in seq])
    assert (~attainable).sum() == 30  # a quarter unattainable
    step = np.abs(np.diff(seq, axis=0)).max(axis=0)
    span = seq.max(axis=0) - seq.min(axis=0)
    assert np.all(step < 0.1 * span)  # smooth at 100 Hz


# --- success / correct ----------------------------------------------------------------------


def _rates(summary, allocator, tolerance):
    rows = summary[(summary["allocator"] == allocator) & (summary["tolerance"] == tolerance)]
    assert len(rows) == 2  # random and smooth
    return rows


def test_inaccurate_plugin_reporting_solved_gets_low_success_and_correct(problem):
    df = bench.run_bench(
        problem, [("liar", ClippedPinvLiar)], tolerances=("default", "high"), samples=60, smooth_steps=40, seed=2
    )
    liar = df[df["allocator"] == "liar"]
    assert (liar["status"] == "solved").all() and liar["usable"].all()
    summary = bench.summarise(df)
    for tol, limit in (("default", 60.0), ("high", 5.0)):
        rows = _rates(summary, "liar", tol)
        assert (rows["success_rate_pct"] < limit).all(), rows
        assert (rows["correct_rate_pct"] < limit).all(), rows
        # correct == (solved == success), and it always says solved: correct rate = success rate
        np.testing.assert_allclose(rows["correct_rate_pct"], rows["success_rate_pct"])
    # unattainable demands: the clipped pseudoinverse is never optimal for (6)
    assert (summary["success_outside_pct"] == 0.0).all()


@pytest.mark.parametrize("name", ["daqp", "wls"])
def test_exact_allocator_at_high_is_always_successful_and_correct(problem, name):
    df = bench.run_bench(problem, [name], tolerances=("high",), samples=60, smooth_steps=40, seed=2)
    summary = bench.summarise(df)
    rows = _rates(summary, name, "high")
    assert (rows["success_rate_pct"] == 100.0).all(), rows
    assert (rows["correct_rate_pct"] == 100.0).all(), rows
    assert (rows["failed_steps"] == 0).all()
    assert df["outside"].any() and (~df["outside"]).any()  # both kinds of demand were seen
    assert df["thrust_error_N"].max() < 1e-6
    assert np.all(np.isfinite(df["time_ns"])) and (df["time_ns"] >= 0).all()


def test_success_ignores_status(problem):
    """An exact answer reported as 'inaccurate' is a success, and not correct."""

    class HonestButModest:
        def __init__(self, problem, tolerance="default"):
            self.inner = ab.make_allocator("wls", problem)

        def solve(self, tau):
            a = self.inner.solve(tau)
            return Allocation(a.thrust, a.iterations, "inaccurate")

        def reset(self):
            self.inner.reset()

    df = bench.run_bench(problem, [("modest", HonestButModest)], tolerances=("high",), samples=20, smooth_steps=10)
    assert df["success"].all() and not df["correct"].any()


# --- failures --------------------------------------------------------------------------------


def test_raising_allocators_are_recorded_as_failed_and_the_bench_goes_on(problem):
    df = bench.run_bench(
        problem,
        [("raises", AlwaysRaises), ("unbuildable", cannot_build), ("flaky", RaisesEveryThird), "wls"],
        tolerances=("default",),
        samples=30,
        smooth_steps=15,
    )
    sizes = df.groupby(["allocator", "set"]).size()
    assert (sizes.xs("random", level="set") == 30).all() and (sizes.xs("smooth", level="set") == 15).all()
    for name, why in (("raises", "RuntimeError: boom"), ("unbuildable", "construction raised ValueError")):
        rows = df[df["allocator"] == name]
        assert (rows["status"] == "failed").all() and not rows["usable"].any()
        assert not rows["success"].any() and rows["correct"].all()  # it did not claim success
        assert rows["error"].str.contains(why).all()
        assert rows["thrust_error_N"].isna().all()
    assert df.loc[df["allocator"] == "unbuildable", "time_ns"].isna().all()
    flaky = df[(df["allocator"] == "flaky")]
    assert 0 < (flaky["status"] == "failed").sum() < len(flaky)
    wls = df[df["allocator"] == "wls"]
    assert wls["success"].all() and wls["correct"].all()
    summary = bench.summarise(df)
    raises = summary[summary["allocator"] == "raises"]
    assert (raises["failed_steps"] == raises["steps"]).all()
    assert (raises["success_rate_pct"] == 0).all()
    # every failed step is charged the penalty in the shm
    np.testing.assert_allclose(raises["time_shm_us"], bench.FAILURE_PENALTY_US, rtol=1e-9)


def test_unusable_answer_reported_solved_is_failed_and_incorrect(problem):
    class OutOfBox(ClippedPinvLiar):
        def solve(self, tau):
            return Allocation(np.asarray(self.hi) + 5.0, 1, "solved")

    df = bench.run_bench(problem, [("oob", OutOfBox)], samples=10, smooth_steps=5)
    assert not df["usable"].any() and not df["success"].any() and not df["correct"].any()
    assert df["error"].str.contains("outside the bounds").all()


def test_random_set_is_cold_and_smooth_set_warm(problem):
    Spy.log = []
    bench.run_bench(problem, [("spy", Spy)], samples=8, smooth_steps=6)
    log = Spy.log
    w = bench.WARMUP_CALLS
    # random: warm-up, reset, then reset before every solve
    assert log[:w] == ["solve"] * w and log[w] == "reset"
    random_part = log[w + 1 : w + 1 + 16]
    assert random_part == ["reset", "solve"] * 8
    # smooth: warm-up, one reset, then solves only (warm starts kept)
    smooth_part = log[w + 1 + 16 :]
    assert smooth_part == ["solve"] * w + ["reset"] + ["solve"] * 6


def test_step_caps_subsample_with_the_same_share_outside(problem):
    assert bench.step_cap({"qpsolvers:*": 20, "admm@high": 5}, "qpsolvers:osqp", "high") == 20
    assert bench.step_cap({"qpsolvers:*": 20, "admm@high": 5}, "admm", "high") == 5
    assert bench.step_cap({"qpsolvers:*": 20, "admm@high": 5}, "admm", "default") is None
    df = bench.run_bench(problem, ["pinv"], samples=40, outside_share=0.25, smooth_steps=20, max_steps={"pinv": 8})
    rnd = df[df["set"] == "random"]
    assert len(rnd) == 8 and rnd["outside"].sum() == 2
    assert list(df[df["set"] == "smooth"]["step"]) == list(range(8))


# --- summary and files ------------------------------------------------------------------------


def test_summarise_rates_percentiles_and_shm():
    times_us = np.array([10.0, 20.0, 30.0, 40.0])
    df = pd.DataFrame(
        {
            "allocator": "a",
            "tolerance": "default",
            "set": "random",
            "step": range(4),
            "outside": [False, False, True, True],
            "time_ns": times_us * 1e3,
            "status": ["solved", "solved", "solved", "failed"],
            "iterations": [1, 2, 3, np.nan],
            "usable": True,
            "error": "",
            "thrust_error_N": [0.0, 0.0, 5.0, 1.0],
            "cost_gap_rel": [0.0, 0.0, 1.0, 0.5],
            "wrench_residual": 0.0,
            "kkt_residual": 0.0,
            "success": [True, True, False, False],
            "correct": [True, True, False, True],
            "setup_time_ms": 1.0,
        }
    )
    s = bench.summarise(df).iloc[0]
    assert s["success_rate_pct"] == 50.0 and s["correct_rate_pct"] == 75.0
    assert s["success_inside_pct"] == 100.0 and s["success_outside_pct"] == 0.0
    assert s["time_p50_us"] == pytest.approx(25.0) and s["time_max_us"] == pytest.approx(40.0)
    charged = np.array([10.0, 20.0, bench.FAILURE_PENALTY_US, bench.FAILURE_PENALTY_US])
    shm = math.exp(np.mean(np.log(charged + 10.0))) - 10.0
    assert s["time_shm_us"] == pytest.approx(shm)
    assert s["time_shm_ratio"] == pytest.approx(1.0)
    assert s["iterations_mean"] == pytest.approx(2.0)
    assert s["thrust_error_max_N"] == 5.0 and s["cost_gap_rel_max"] == 1.0


def test_write_bench_files_and_report_titles(problem, tmp_path):
    df = bench.run_bench(
        problem, ["wls", ("liar", ClippedPinvLiar)], tolerances=("default", "high"), samples=20, smooth_steps=10
    )
    summary = bench.summarise(df)
    meta = bench.bench_meta(
        "bluerov2-heavy-circle",
        samples=20,
        outside_share=0.2,
        seed=0,
        smooth_steps=10,
        tolerances=("default", "high"),
        allocators=["wls", "liar"],
        calibration_ns=123.0,
        command=["x"],
    )
    out = tmp_path / "bench"
    bench.write_bench(out, df, summary, meta)
    assert sorted(p.name for p in out.iterdir()) == ["bench.csv", "bench.json", "bench.md", "summary.csv"]
    back = pd.read_csv(out / "bench.csv")
    assert len(back) == len(df) and set(df.columns) == set(back.columns)
    assert len(pd.read_csv(out / "summary.csv")) == len(summary)
    md = (out / "bench.md").read_text()
    for title in (
        "### Tolerance preset `default`",
        "### Tolerance preset `high`",
        "Results for tolerance preset `default`",
        "Results for tolerance preset `high`",
        "## Solvers",
        "## Definitions",
        "allocbench version",
        "Date (UTC)",
        "CPU",
        "Cores",
        "Calibration time",
        "123 ns",
        "**success**",
        "**correct**",
        "**shm**",
    ):
        assert title in md, title
    # one single-line title right before each results table (diff-friendly, as qpbenchmark)
    lines = md.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("| allocator | set |"):
            assert lines[i - 1] == "" and lines[i - 2].startswith("Results for tolerance preset")
    assert md.count("| wls |") == 4 + 1  # 2 presets x 2 sets + the solver-versions table
    # the report is regenerated from the files alone
    df2, summary2, meta2 = bench.read_bench(out)
    assert bench.render_markdown(summary2, meta2) == md
    pd.testing.assert_frame_equal(bench.summarise(df2), summary2, check_dtype=False)


def test_bench_scenario_rejects_unknown_names_before_running(tmp_path):
    from allocbench.allocators.base import AllocatorError

    with pytest.raises(AllocatorError, match="unknown allocator"):
        bench.bench_scenario(
            CIRCLE, allocators=["wls", "no-such-solver"], samples=5, smooth_steps=5, out=tmp_path / "x"
        )
    with pytest.raises(AllocatorError, match="preset"):
        bench.bench_scenario(
            CIRCLE, allocators=["wls"], tolerances=("extreme",), samples=5, smooth_steps=5, out=tmp_path / "x"
        )
    assert not (tmp_path / "x").exists()


def test_cli_writes_a_folder_with_the_step_caps_it_is_given(tmp_path, capsys):
    out = tmp_path / "b"
    code, stdout, _ = run_cli(
        [
            "bench",
            CIRCLE,
            "--samples",
            "12",
            "--smooth-steps",
            "6",
            "--allocator",
            "wls",
            "--allocator",
            "pinv",
            "--tolerance",
            "default",
            "--out",
            out,
            "--quiet",
            "--max-steps",
            "pinv=4",
            "--no-default-caps",
        ],
        capsys,
    )
    assert code == 0
    assert (out / "bench.md").exists()
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["allocator"]) == {"wls", "pinv"} and set(summary["tolerance"]) == {"default"}
    assert dict(zip(summary["allocator"] + "/" + summary["set"], summary["steps"])) == {
        "wls/random": 12,
        "wls/smooth": 6,
        "pinv/random": 4,
        "pinv/smooth": 4,
    }
    assert "Subsampled to at most 4 steps" in (out / "bench.md").read_text()
    assert "pinv" in stdout
    code, _, stderr = run_cli(["bench", CIRCLE, "--max-steps", "pinv=many", "--out", tmp_path / "c"], capsys)
    assert code == 2 and "PATTERN[@PRESET]=N" in stderr


def test_parse_caps_adds_to_the_defaults_unless_told():
    assert bench.parse_caps(["osqp@high=7"]) == {**bench.DEFAULT_MAX_STEPS, "osqp@high": 7}
    assert bench.parse_caps(["admm@mid=3"], default_caps=False) == {"admm@mid": 3}
    with pytest.raises(ValueError, match="PATTERN"):
        bench.parse_caps(["=3"])


class BatchRaises(ClippedPinvLiar):
    def solve_batch(self, taus, threads=1):
        raise RuntimeError("batch boom")


@pytest.mark.parametrize("name", ["admm", "wls", "pinv-redistributed"])
def test_batch_mode_gives_the_per_call_answers_on_the_random_set(problem, name):
    """--batch: one solve_batch call for the random set; every row is the cold per-call answer
    (same thrust error and cost gap bit for bit -- for admm, whose batch kernel rearranges the
    iteration, to 1e-9 relative --, same iterations, status and verdicts); each row gets the
    call's mean time; the smooth set (warm starts) stays per call."""
    kw = dict(tolerances=("default",), samples=80, smooth_steps=30, seed=3)
    per_call = bench.run_bench(problem, [name], **kw)
    batched = bench.run_bench(problem, [name], batch=True, **kw)
    rnd_c, rnd_b = (d[d["set"] == "random"].reset_index(drop=True) for d in (per_call, batched))
    assert (rnd_b["mode"] == "batch").all() and (rnd_c["mode"] == "call").all()
    assert (batched.loc[batched["set"] == "smooth", "mode"] == "call").all()
    for col in ("success", "correct", "status"):
        assert rnd_b[col].tolist() == rnd_c[col].tolist(), col
    for col in ("thrust_error_N", "cost_gap_rel", "kkt_residual"):
        if name == "admm":
            np.testing.assert_allclose(rnd_b[col], rnd_c[col], rtol=1e-9, atol=1e-12, err_msg=col)
        else:  # the batch loop calls the same per-call kernel: exact
            assert rnd_b[col].tolist() == rnd_c[col].tolist(), col
    np.testing.assert_array_equal(rnd_b["iterations"].to_numpy(), rnd_c["iterations"].to_numpy())
    assert rnd_b["time_ns"].nunique() == 1 and rnd_b["time_ns"].iloc[0] > 0
    summary = bench.summarise(batched)
    row = summary[(summary["set"] == "random")].iloc[0]
    assert row["mode"] == "batch" and row["time_p50_us"] == row["time_max_us"]
    assert "random (batch)" in bench.render_markdown(summary, {"scenario": "x"})


def test_a_raising_batch_fails_every_row_and_per_call_allocators_are_untouched(problem):
    df = bench.run_bench(
        problem, [("batch-raises", BatchRaises), ("liar", ClippedPinvLiar)], batch=True, samples=20, smooth_steps=0
    )
    bad = df[df["allocator"] == "batch-raises"]
    assert (bad["mode"] == "batch").all() and not bad["usable"].any()
    assert set(bad["error"]) == {"solve_batch raised RuntimeError: batch boom"}
    liar = df[df["allocator"] == "liar"]
    assert (liar["mode"] == "call").all() and liar["usable"].all()


def test_bench_without_a_list_leaves_out_the_mixers_of_another_frame_and_says_so(monkeypatch):
    """As `run` does: on the Heavy (8 thrusters) ArduSub's VECTORED mixer (6 motors) is not benched, and
    the notes say why; the Heavy's own mixer is."""
    import allocbench.bench.scenario as bench_scenario_module

    monkeypatch.setattr(bench_scenario_module, "available_allocators", lambda: ["pinv", "ardusub", "ardusub-vectored"])
    df, _, meta = bench.bench_scenario(CIRCLE, samples=5, smooth_steps=5)
    assert sorted(set(df["allocator"])) == ["ardusub", "pinv"]
    assert meta["allocators"] == ["pinv", "ardusub"]
    assert meta["notes"][0] == (
        "ardusub-vectored left out: the VECTORED frame has 6 motors; this vehicle has 8 thrusters"
    )
