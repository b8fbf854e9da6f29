"""The closed loop: designed error dynamics, faults, failing allocators, metrics from written files."""

from __future__ import annotations

import copy
import math

import numpy as np
import pandas as pd
import pytest

import allocbench as ab
from allocbench.metrics import compute_metrics
from allocbench.results import read_metrics, read_timeseries
from allocbench.runner import fly
from conftest import dump_toml, short


def hold_scenario(circle_data, dt=0.005, duration=6.0):
    d = copy.deepcopy(circle_data)
    d["trajectory"] = {"kind": "hold", "duration": duration, "heading": "fixed", "heading_deg": 0.0}
    d["thrusters"]["time_constant"] = 0.0
    d["simulation"]["dt"] = dt
    return ab.parse_scenario(dump_toml(d))


def test_error_decays_as_the_gains_predict(circle_data):
    """Perfect model, ideal thrusters, no saturation: critically damped e(t) = e0 (1 + w t) exp(-w t)."""
    sc = hold_scenario(circle_data)
    e0 = np.array([0.3, -0.2, 0.1, 0.05, -0.05, 0.2])
    run = ab.simulate(sc, "pinv", initial_eta=-e0, reference=False)
    assert run.metrics["saturation_fraction"] == 0.0
    ts = run.timeseries
    t = ts["t"].to_numpy()
    eta = ts[[f"eta.{c}" for c in ("x", "y", "z", "phi", "theta", "psi")]].to_numpy()
    predicted = -np.outer((1 + t) * np.exp(-t), e0)         # w_n = 1, zeta = 1
    assert np.max(np.abs(eta - predicted)) < 0.01 * np.abs(e0).max()
    # and it is not trivially satisfied: the error has decayed by more than 90 %
    assert np.abs(eta[-1]).max() < 0.1 * np.abs(e0).max()


def test_faster_gains_decay_faster(circle_data):
    d = copy.deepcopy(circle_data)
    d["controller"]["natural_frequency"] = 2.0
    sc = hold_scenario(d, duration=3.0)
    run = ab.simulate(sc, "pinv", initial_eta=[0.2, 0, 0, 0, 0, 0], reference=False)
    t = run.timeseries["t"].to_numpy()
    x = run.timeseries["eta.x"].to_numpy()
    predicted = 0.2 * (1 + 2 * t) * np.exp(-2 * t)
    assert np.max(np.abs(x - predicted)) < 0.01 * 0.2


def test_off_fault_gives_zero_actual_thrust(circle_data):
    d = short(circle_data, 3.0)
    d["faults"] = [{"time": 1.0, "thruster": "T3", "kind": "off", "known_to_allocator": False}]
    sc = ab.parse_scenario(dump_toml(d))
    ts = ab.simulate(sc, "pinv", reference=False).timeseries
    after = ts["t"] >= 1.0
    assert np.all(ts.loc[after, "f_act.T3"] == 0.0)
    assert np.abs(ts.loc[~after, "f_act.T3"]).max() > 0.1     # it was working before


def test_known_fault_rebuilds_allocator_without_the_thruster(circle_data):
    d = short(circle_data, 3.0)
    d["faults"] = [{"time": 1.0, "thruster": "T5", "kind": "stuck", "value": 10.0}]
    sc = ab.parse_scenario(dump_toml(d))
    run = ab.simulate(sc, "pinv")
    ts = run.timeseries
    after = ts["t"] >= 1.0
    assert np.allclose(ts.loc[after, "f_cmd.T5"], 10.0)
    # the reference for the degraded problem is the one the allocator is compared with
    assert run.metrics["thrust_error_max_N"] < 1e3


def test_raising_allocator_fails_a_third_of_steps(circle_data):
    sc = ab.parse_scenario(dump_toml(short(circle_data, 3.0)))
    run = ab.simulate(sc, "plugins:Flaky", reference=False)
    steps = len(run.timeseries)
    assert run.status == "completed" and steps == 300
    assert run.metrics["failed_steps"] == steps // 3
    failed = run.timeseries["status"].astype(str) == "failed"
    # the previous command is held on a failed step
    f = run.timeseries[[c for c in run.timeseries.columns if c.startswith("f_cmd.")]].to_numpy()
    idx = np.flatnonzero(failed.to_numpy())
    assert np.array_equal(f[idx], f[idx - 1])


def test_garbage_results_are_failed_steps(circle_data):
    sc = ab.parse_scenario(dump_toml(short(circle_data, 2.0)))
    run = ab.simulate(sc, "plugins:Garbage", reference=False)
    assert run.metrics["failed_steps"] == 150           # 3 of every 4 calls are unusable
    f = run.timeseries[[c for c in run.timeseries.columns if c.startswith("f_cmd.")]].to_numpy()
    assert np.all(np.isfinite(f)) and f.max() <= 65.0


def test_diverging_run_ends_cleanly(circle_data):
    d = short(circle_data, 10.0)
    d["thrusters"]["max_thrust"] = -44.0            # a useless thruster set: every thruster pushes backwards
    sc = ab.parse_scenario(dump_toml(d))
    run = ab.simulate(sc, "pinv", reference=False, initial_eta=[30.0, 0, 0, 0, 0, 0])
    assert run.status == "diverged"
    assert "position error" in run.message
    assert len(run.timeseries) == 1


@pytest.mark.parametrize("allocator", ["pinv", "admm"])
def test_metrics_recomputed_from_written_files(tmp_path, circle_data, allocator):
    sc = ab.parse_scenario(dump_toml(short(circle_data, 4.0)))
    result = fly(sc, [allocator], tmp_path)
    assert result.ok
    written = read_metrics(result.folder)
    ts = read_timeseries(result.folder, allocator)
    again = compute_metrics(ts, sc)
    for _, row in written.iterrows():
        assert again[row["metric"]] == pytest.approx(row["value"], rel=1e-12, nan_ok=True), row["metric"]


def test_timeseries_columns(tmp_path, circle):
    sc = circle
    import dataclasses
    sc = dataclasses.replace(sc, trajectory=dataclasses.replace(sc.trajectory, duration=1.0))
    run = ab.simulate(sc, "pinv")
    cols = list(run.timeseries.columns)
    assert cols[:4] == ["t", "solve_time_ns", "iterations", "status"]
    for c in ("eta_ref.x", "eta.psi", "nu.r", "tau_des.N", "tau_act.X", "f_cmd.T1", "f_act.T8"):
        assert c in cols
    assert len(run.timeseries) == 100


@pytest.mark.parametrize("path", ["bluerov2_heavy_circle.toml", "bluerov2_heavy_circle_current.toml"])
def test_full_bundled_scenario_with_pinv_and_admm(tmp_path, path):
    """Both allocators fly the whole bundled circle; the written metrics are those of the written timeseries;
    the QP allocator tracks more closely than the clipped pseudoinverse, which saturates part of the time."""
    from conftest import SCENARIOS

    sc = ab.load_scenario(SCENARIOS / path)
    result = fly(sc, ["pinv", "admm"], tmp_path, isolate=False)
    assert result.ok
    written = read_metrics(result.folder)
    for allocator in ("pinv", "admm"):
        ts = read_timeseries(result.folder, allocator)
        assert len(ts) == sc.simulation.steps(sc.trajectory.duration)
        again = compute_metrics(ts, sc)
        rows = written[written["allocator"] == allocator]
        for _, row in rows.iterrows():
            assert again[row["metric"]] == pytest.approx(row["value"], rel=1e-12, nan_ok=True), row["metric"]
    value = written.set_index(["allocator", "metric"])["value"]
    assert 0.1 < value["pinv", "saturation_fraction"] < 0.6
    assert value["admm", "position_rmse_m"] < value["pinv", "position_rmse_m"]
    assert value["admm", "iterations_max"] <= 20
