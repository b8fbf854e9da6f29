"""Results you can trust at first sight: an allocator that fails its steps is `failed`, not a
winner; sys.exit in a plug-in ends nothing; a reference solver that fails keeps the flights;
physically absurd magnitudes are refused; odd answers (complex thrust, bad iteration counts)
fail their step only. The plug-ins below are loaded as 'test_trust_failures:Name'."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import allocbench as ab
from allocbench import bench
from allocbench.allocators.base import Allocation
from allocbench.execution.runner import OUTCOMES, fly
from allocbench.results import RunWriter, read_manifest, read_metrics, read_timeseries
from allocbench.sim.loop import FAILED_STEP_SHARE, _ResultCheck
from conftest import CIRCLE, dump_toml, scenario_data, short

HERE = Path(__file__).resolve().parent
STEPS = 100  # the 1 s scenario below at dt = 0.01 s


class _Pinv:
    """A clipped pseudoinverse: the honest part every plug-in below shares."""

    def __init__(self, problem, tolerance="default"):
        self.problem = problem
        self.M = np.linalg.pinv(np.asarray(problem.K))
        self.calls = 0

    def good(self, tau) -> Allocation:
        return Allocation(np.clip(self.M @ tau, self.problem.f_min, self.problem.f_max), 1, "solved")

    def reset(self):
        self.calls = 0


class BareArray(_Pinv):
    """Returns a bare ndarray instead of an Allocation."""

    def solve(self, tau):
        return self.good(tau).thrust


class FailFirst(_Pinv):
    """Raises on its first `count` calls, then answers well."""

    def __init__(self, problem, tolerance="default", count=1):
        super().__init__(problem, tolerance)
        self.count = count

    def solve(self, tau):
        self.calls += 1
        if self.calls <= self.count:
            raise RuntimeError(f"call {self.calls} of the first {self.count}")
        return self.good(tau)


class ExitInit(_Pinv):
    """sys.exit(3) in the constructor."""

    def __init__(self, problem, tolerance="default"):
        sys.exit(3)


class ExitSolve(_Pinv):
    def solve(self, tau):
        sys.exit(3)


class ComplexThrust(_Pinv):
    def solve(self, tau):
        return Allocation(self.good(tau).thrust + 1j, 1, "solved")


class OddIterations(_Pinv):
    """Iterations -1, 2**70 and 'many' on calls 2, 3 and 4; good answers otherwise."""

    def solve(self, tau):
        self.calls += 1
        odd = {2: -1, 3: 2**70, 4: "many"}
        return Allocation(self.good(tau).thrust, odd.get(self.calls, 7), "solved")


@pytest.fixture(scope="module")
def one_second() -> dict:
    data = short(scenario_data(CIRCLE), 1.0)
    data["name"] = "trust"
    data["allocation"].pop("allocators", None)
    return data


@pytest.fixture(scope="module")
def scenario(one_second) -> ab.Scenario:
    return ab.parse_scenario(dump_toml(one_second))


def _cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    """The real `allocbench` command, with this source tree and this test folder importable."""
    src = Path(ab.__file__).resolve().parents[1]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(src), str(HERE)]),
        "COLUMNS": "300",
        "NO_COLOR": "1",
        "TERM": "dumb",
    }
    proc = subprocess.run(
        [sys.executable, "-m", "allocbench.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=600,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


# --- 1: an allocator failing every step is `failed`, the run exits 1 --------------------------


def test_failed_is_an_outcome_with_data_on_disk():
    assert OUTCOMES == ("completed", "diverged", "failed", "error", "crashed", "timeout")
    assert FAILED_STEP_SHARE == 0.10


def test_an_allocator_failing_every_step_is_failed_and_run_exits_1(one_second, tmp_path):
    path = tmp_path / "trust.toml"
    path.write_text(dump_toml(one_second))
    proc = _cli(
        "run",
        path,
        "-a",
        "test_trust_failures:BareArray",
        "-a",
        "pinv",
        "--no-isolate",
        "--out",
        tmp_path / "results",
        "-q",
        "--no-report",
        cwd=tmp_path,
    )
    assert proc.returncode == 1, proc.stderr
    assert (
        "test_trust_failures:BareArray: failed: failed 100 of 100 steps (100 %); first: "
        "returned ndarray, not an Allocation"
    ) in proc.stderr
    folder = tmp_path / "results" / "trust"
    entry = read_manifest(folder)["allocators"]["test_trust_failures:BareArray"]
    assert (entry["outcome"], entry["failed_steps"], entry["first_error"]) == (
        "failed",
        100,
        "returned ndarray, not an Allocation",
    )
    assert entry["message"] == "failed 100 of 100 steps (100 %); first: returned ndarray, not an Allocation"
    pinv = read_manifest(folder)["allocators"]["pinv"]
    assert (pinv["outcome"], pinv["message"], pinv["failed_steps"], pinv["first_error"]) == ("completed", "", 0, "")
    # written like a diverged flight, so it can be inspected
    metrics = read_metrics(folder)
    failed = metrics[(metrics["allocator"] == "test_trust_failures:BareArray") & (metrics["metric"] == "failed_steps")]
    assert failed["value"].tolist() == [100.0]
    assert (read_timeseries(folder, "test_trust_failures:BareArray")["status"] == "failed").all()


def test_the_failed_share_decides_the_outcome_and_the_message_names_the_first_failure(scenario):
    limit = int(FAILED_STEP_SHARE * STEPS)
    at = ab.simulate(scenario, "test_trust_failures:FailFirst", count=limit, optimality=False)
    assert (at.status, at.failed_steps) == ("completed", limit)
    assert at.message == "10 failed steps; first: raised RuntimeError: call 1 of the first 10"
    over = ab.simulate(scenario, "test_trust_failures:FailFirst", count=limit + 1, optimality=False)
    assert (over.status, over.failed_steps) == ("failed", limit + 1)
    assert over.message == "failed 11 of 100 steps (11 %); first: raised RuntimeError: call 1 of the first 11"
    one = ab.simulate(scenario, "test_trust_failures:FailFirst", count=1, optimality=False)
    assert (one.status, one.message, one.first_error) == (
        "completed",
        "1 failed step; first: raised RuntimeError: call 1 of the first 1",
        "raised RuntimeError: call 1 of the first 1",
    )


def test_resume_keeps_a_failed_allocator(scenario, tmp_path):
    fly(scenario, ["test_trust_failures:BareArray"], tmp_path, isolate=False)
    folder = tmp_path / scenario.name
    writer = RunWriter(folder, scenario, 0.0, resume=True)
    assert writer.finished() == {"test_trust_failures:BareArray"}


# --- 2: SystemExit in a plug-in ends nothing --------------------------------------------------


@pytest.mark.parametrize("isolate", [False, True])
def test_sys_exit_in_solve_is_a_failed_step_and_in_the_constructor_an_error(scenario, tmp_path, isolate):
    result = fly(
        scenario, ["test_trust_failures:ExitSolve", "test_trust_failures:ExitInit", "pinv"], tmp_path, isolate=isolate
    )
    assert [(o.status, o.message) for o in result.outcomes] == [
        ("failed", "failed 100 of 100 steps (100 %); first: raised SystemExit: 3"),
        ("error", "SystemExit: 3"),
        ("completed", ""),
    ]
    entry = read_manifest(result.folder)["allocators"]["test_trust_failures:ExitInit"]
    assert (entry["outcome"], entry["failed_steps"], entry["first_error"]) == ("error", 0, "")


def test_sys_exit_in_the_bench_fails_its_rows_and_the_bench_goes_on():
    problem = ab.allocation_problem(ab.load_scenario(CIRCLE))
    df = bench.run_bench(
        problem,
        [("exit-solve", ExitSolve), ("exit-init", ExitInit), "wls"],
        tolerances=("default",),
        samples=10,
        smooth_steps=5,
    )
    for name, why in (("exit-solve", "raised SystemExit: 3"), ("exit-init", "construction raised SystemExit: 3")):
        rows = df[df["allocator"] == name]
        assert len(rows) == 15 and (rows["status"] == "failed").all()
        assert set(rows["error"]) == {why}
    assert df.loc[df["allocator"] == "wls", "usable"].all()


# --- 5: reference failures keep the flights; absurd magnitudes are refused --------------------


def test_a_failing_reference_solver_keeps_the_flight(scenario, monkeypatch):
    import allocbench.allocators.exact as reference

    def broken(*args, **kwargs):
        raise RuntimeError("reference solver could not certify a solution of (6)")

    monkeypatch.setattr(reference, "optimality", broken)
    run = ab.simulate(scenario, "pinv")
    assert run.status == "completed" and len(run.timeseries) == STEPS
    assert run.message == (
        "optimality metrics unavailable: RuntimeError: reference solver could not certify a solution of (6)"
    )
    assert math.isnan(run.metrics["cost_gap_rel_max"]) and math.isnan(run.metrics["thrust_error_max_N"])
    assert run.metrics["position_max_m"] < 1.0


def _problems(data: dict) -> list[str]:
    with pytest.raises(ab.ScenarioError) as exc:
        ab.parse_scenario(dump_toml(data))
    return exc.value.problems


def test_absurd_magnitudes_are_refused_with_their_key(one_second):
    import copy

    data = copy.deepcopy(one_second)
    n = len(data["thrusters"]["unit"])
    data["allocation"]["weights"] = [1e300] + [1.0] * (n - 1)
    data["allocation"]["tracking_weight"] = 1e300
    data["thrusters"]["unit"][0]["position"] = [1e300, 0.0, 0.0]
    data["vehicle"]["center_of_gravity"] = [0.0, 0.0, 1001.0]
    data["vehicle"]["center_of_buoyancy"] = [0.0, -2e3, 0.0]
    assert _problems(data) == [
        "vehicle.center_of_gravity: every entry must be within ±1000, got [0.0, 0.0, 1001.0]",
        "vehicle.center_of_buoyancy: every entry must be within ±1000, got [0.0, -2000.0, 0.0]",
        "thrusters.unit[0].position: every entry must be within ±1000, got [1e+300, 0.0, 0.0]",
        f"allocation.weights: every entry must be in [1e-06, 1e+06], got [1e+300{', 1.0' * (n - 1)}]",
        "allocation.tracking_weight: must be in [1e-09, 1e+09], got 1e+300",
    ]
    data = copy.deepcopy(one_second)
    data["allocation"]["weights"] = [1e-7] + [1.0] * (n - 1)
    data["allocation"]["tracking_weight"] = 1e-10
    assert _problems(data) == [
        f"allocation.weights: every entry must be in [1e-06, 1e+06], got [1e-07{', 1.0' * (n - 1)}]",
        "allocation.tracking_weight: must be in [1e-09, 1e+09], got 1e-10",
    ]


@pytest.mark.parametrize("tracking_weight", [1e9, 1e-9])
def test_the_extreme_accepted_magnitudes_still_give_optimality_metrics(one_second, tracking_weight):
    import copy

    data = copy.deepcopy(one_second)
    n = len(data["thrusters"]["unit"])
    data["allocation"]["weights"] = [1e-6, 1e6] * (n // 2)
    data["allocation"]["tracking_weight"] = tracking_weight
    data["thrusters"]["unit"][0]["position"] = [1000.0, 0.0, 0.0]
    data["vehicle"]["center_of_gravity"] = [0.0, 0.0, 0.01]
    run = ab.simulate(ab.parse_scenario(dump_toml(data)), "wls")
    assert "optimality metrics unavailable" not in run.message
    gap = run.timeseries["cost_gap_rel"].to_numpy()
    assert np.isfinite(gap).all() and gap.min() > -1e-6


# --- 14: odd answers fail their step only -----------------------------------------------------


def test_result_check_rejects_complex_thrust_and_bad_iteration_counts():
    problem = ab.allocation_problem(ab.load_scenario(CIRCLE))
    check = _ResultCheck(problem)
    f = np.full(problem.n, 10.0)
    assert check(Allocation(f + 1j, 1, "solved")) == (None, "thrust is complex")
    assert check(Allocation(f, -1, "solved")) == (None, "iterations must be a whole number >= 0, got -1")
    assert check(Allocation(f, "many", "solved")) == (None, "iterations must be a whole number >= 0, got 'many'")
    assert check(Allocation(f, 2.5, "solved")) == (None, "iterations must be a whole number >= 0, got 2.5")
    assert check(Allocation(f, 2**70, "solved")) == (
        None,
        "iterations must be at most 2**63 - 1, got 1180591620717411303424",
    )
    assert check(Allocation(["a"] * problem.n, 1, "solved")) == (None, "thrust is not an array of numbers (dtype <U1)")
    for ok in (None, 0, np.int64(5), 3.0, 2**63 - 1):
        assert check(Allocation(f, ok, "solved"))[1] == "", ok


def test_complex_thrust_fails_every_step(scenario):
    run = ab.simulate(scenario, "test_trust_failures:ComplexThrust", optimality=False)
    assert (run.status, run.failed_steps, run.first_error) == ("failed", STEPS, "thrust is complex")


def test_bad_iteration_counts_fail_their_step_and_the_flight_goes_on(scenario):
    run = ab.simulate(scenario, "test_trust_failures:OddIterations")
    assert (run.status, run.failed_steps) == ("completed", 3)
    assert run.message == "3 failed steps; first: iterations must be a whole number >= 0, got -1"
    ts = run.timeseries
    assert str(ts["iterations"].dtype) == "Int64" and len(ts) == STEPS
    assert ts["status"].astype(str).tolist()[:5] == ["solved", "failed", "failed", "failed", "solved"]
    assert ts["iterations"].isna().tolist()[:5] == [False, True, True, True, False]
    assert ts["iterations"].dropna().unique().tolist() == [7]
    assert math.isfinite(run.metrics["cost_gap_rel_max"])
    assert isinstance(pd.Series(ts["iterations"]).sum(), (int, np.integer))
