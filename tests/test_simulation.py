"""The closed loop: designed error dynamics, faults, failing allocators, metrics from written files."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import allocbench as ab
from allocbench.execution.runner import fly
from allocbench.results import read_metrics, read_timeseries
from allocbench.sim.metrics import compute_metrics, is_machine_dependent
from conftest import CIRCLE, dump_toml, short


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
    run = ab.simulate(sc, "pinv", initial_eta=-e0, optimality=False)
    assert run.metrics["saturation_fraction"] == 0.0
    ts = run.timeseries
    t = ts["t"].to_numpy()
    eta = ts[[f"eta.{c}" for c in ("x", "y", "z", "phi", "theta", "psi")]].to_numpy()
    predicted = -np.outer((1 + t) * np.exp(-t), e0)  # w_n = 1, zeta = 1
    assert np.max(np.abs(eta - predicted)) < 0.01 * np.abs(e0).max()
    # and it is not trivially satisfied: the error has decayed by more than 90 %
    assert np.abs(eta[-1]).max() < 0.1 * np.abs(e0).max()


def test_faster_gains_decay_faster(circle_data):
    d = copy.deepcopy(circle_data)
    d["controller"]["natural_frequency"] = 2.0
    sc = hold_scenario(d, duration=3.0)
    run = ab.simulate(sc, "pinv", initial_eta=[0.2, 0, 0, 0, 0, 0], optimality=False)
    t = run.timeseries["t"].to_numpy()
    x = run.timeseries["eta.x"].to_numpy()
    predicted = 0.2 * (1 + 2 * t) * np.exp(-2 * t)
    assert np.max(np.abs(x - predicted)) < 0.01 * 0.2


def test_off_fault_gives_zero_actual_thrust(circle_data):
    d = short(circle_data, 3.0)
    d["faults"] = [{"time": 1.0, "thruster": "T3", "kind": "off", "known_to_allocator": False}]
    sc = ab.parse_scenario(dump_toml(d))
    ts = ab.simulate(sc, "pinv", optimality=False).timeseries
    after = ts["t"] >= 1.0
    assert np.all(ts.loc[after, "f_act.T3"] == 0.0)
    assert np.abs(ts.loc[~after, "f_act.T3"]).max() > 0.1  # it was working before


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
    run = ab.simulate(sc, "plugins:Flaky", optimality=False)
    steps = len(run.timeseries)
    assert run.status == "failed" and steps == 300  # a third is over the 10 % share
    assert run.message == "failed 100 of 300 steps (33.3 %); first: raised RuntimeError: flaky allocator: third call"
    assert run.metrics["failed_steps"] == steps // 3
    failed = run.timeseries["status"].astype(str) == "failed"
    # the previous command is held on a failed step
    f = run.timeseries[[c for c in run.timeseries.columns if c.startswith("f_cmd.")]].to_numpy()
    idx = np.flatnonzero(failed.to_numpy())
    assert np.array_equal(f[idx], f[idx - 1])


def test_garbage_results_are_failed_steps(circle_data):
    sc = ab.parse_scenario(dump_toml(short(circle_data, 2.0)))
    run = ab.simulate(sc, "plugins:Garbage", optimality=False)
    assert run.metrics["failed_steps"] == 150  # 3 of every 4 calls are unusable
    f = run.timeseries[[c for c in run.timeseries.columns if c.startswith("f_cmd.")]].to_numpy()
    assert np.all(np.isfinite(f)) and f.max() <= 65.0


def test_diverging_run_ends_cleanly(circle_data):
    d = short(circle_data, 10.0)
    d["thrusters"]["max_thrust"] = -44.0  # a useless thruster set: every thruster pushes backwards
    sc = ab.parse_scenario(dump_toml(d))
    run = ab.simulate(sc, "pinv", optimality=False, initial_eta=[30.0, 0, 0, 0, 0, 0])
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


# --------------------------------------------------------------------------------------------
# the compiled loop (dynamics.kernels.loop_prelude / loop_advance) against the numpy loop


def _fly_both(sc, allocator, **kw):
    """The same flight with simulation._fly_compiled and with the numpy reference loop."""
    from allocbench.sim import loop as simulation

    compiled = ab.simulate(sc, allocator, **kw)
    original = simulation._fly_compiled
    simulation._fly_compiled = simulation._fly_numpy
    try:
        numpy_run = ab.simulate(sc, allocator, **kw)
    finally:
        simulation._fly_compiled = original
    return compiled, numpy_run


def _assert_same_flight(a, b, tol=1e-12):
    ta, tb = a.timeseries, b.timeseries
    assert list(ta.columns) == list(tb.columns) and len(ta) == len(tb)
    assert (a.status, a.message) == (b.status, b.message)
    assert ta["status"].tolist() == tb["status"].tolist()
    assert ta["iterations"].astype("float").fillna(-1).tolist() == tb["iterations"].astype("float").fillna(-1).tolist()
    num = [c for c in ta.columns if c not in ("status", "iterations", "solve_time_ns")]
    x, y = ta[num].to_numpy(), tb[num].to_numpy()
    scale = np.maximum(1.0, np.abs(y))
    assert np.nanmax(np.abs(x - y) / scale) <= tol, num[int(np.nanargmax(np.max(np.abs(x - y) / scale, axis=0)))]
    for key in a.metrics:
        if not is_machine_dependent(key):  # solve times and deadline misses depend on the machine's load
            assert a.metrics[key] == pytest.approx(b.metrics[key], rel=1e-9, abs=1e-12, nan_ok=True), key


@pytest.mark.parametrize(
    "faults",
    [
        [],
        [{"time": 1.0, "thruster": "T3", "kind": "off", "known_to_allocator": False}],
        [
            {"time": 0.5, "thruster": "T5", "kind": "stuck", "value": 10.0},
            {"time": 1.5, "thruster": "T2", "kind": "efficiency", "value": 0.5},
        ],
        [
            {"time": 0.0, "thruster": "T7", "kind": "efficiency", "value": 0.3, "known_to_allocator": False},
            {"time": 1.2, "thruster": "T1", "kind": "off"},
        ],
    ],
    ids=["none", "unknown-off", "stuck+efficiency", "efficiency-at-0+off"],
)
@pytest.mark.parametrize("allocator", ["pinv", "wls"])
def test_compiled_loop_is_the_numpy_loop(circle_data, faults, allocator):
    d = short(circle_data, 2.5)
    d["faults"] = faults
    d["current"] = {"speed": 0.3, "angle_of_attack_deg": 0.0, "sideslip_deg": 30.0}
    sc = ab.parse_scenario(dump_toml(d))
    _assert_same_flight(*_fly_both(sc, allocator))


def test_compiled_loop_is_the_numpy_loop_with_tangent_heading_substeps_and_waypoints(circle_data):
    d = short(circle_data, 3.0)
    d["trajectory"]["heading"] = "tangent"
    d["simulation"]["substeps"] = 3
    _assert_same_flight(*_fly_both(ab.parse_scenario(dump_toml(d)), "admm"))
    w = short(circle_data, 3.0)
    w["trajectory"] = {
        "kind": "waypoints",
        "duration": 3.0,  # heading: the waypoints' own yaw column (the kind takes no heading key)
        "waypoints": [[0, 0, 0, 0], [1.0, 0.5, 0.2, 90], [0.5, -0.5, 0.0, -170]],
    }
    _assert_same_flight(*_fly_both(ab.parse_scenario(dump_toml(w)), "pinv"))


def test_compiled_loop_diverges_where_the_numpy_loop_does(circle_data):
    d = short(circle_data, 10.0)
    d["thrusters"]["max_thrust"] = -44.0  # every thruster pushes backwards
    sc = ab.parse_scenario(dump_toml(d))
    a, b = _fly_both(sc, "pinv", optimality=False, initial_eta=[30.0, 0, 0, 0, 0, 0])
    assert a.status == "diverged" and "position error" in a.message
    _assert_same_flight(a, b)
    d = short(circle_data, 20.0)  # losing T5 and T6 pitches the vehicle over
    d["faults"] = [{"time": 0.5, "thruster": "T5", "kind": "off"}, {"time": 0.5, "thruster": "T6", "kind": "off"}]
    a, b = _fly_both(ab.parse_scenario(dump_toml(d)), "pinv", optimality=False)
    assert a.message == "t = 2.52 s: pitch 86 deg is near the Euler singularity"
    _assert_same_flight(a, b)


@pytest.mark.parametrize("kind", ["helix-fixed", "circle-tangent", "no-ramp", "hold", "waypoints"])
def test_reference_table_is_the_reference_at_every_step(circle_data, kind):
    from allocbench.control import Reference

    d = copy.deepcopy(circle_data)
    tr = d["trajectory"]
    if kind == "circle-tangent":
        tr.update(kind="circle", heading="tangent")
        del tr["vertical_speed"]  # a helix key
    elif kind == "no-ramp":
        tr["ramp_time"] = 0.0
    elif kind == "hold":
        d["trajectory"] = {"kind": "hold", "duration": 5.0, "heading": "fixed", "heading_deg": 30.0}
    elif kind == "waypoints":
        d["trajectory"] = {
            "kind": "waypoints",
            "duration": 6.0,
            "waypoints": [[0, 0, 0, 0], [2, 1, 0.5, 170], [0, 2, 0, -170], [1, 1, 1, 10]],
        }
    sc = ab.parse_scenario(dump_toml(d))
    ref = Reference(sc.trajectory)
    times = np.arange(sc.simulation.steps(sc.trajectory.duration)) * sc.simulation.dt
    table = ref.table(times)
    one_by_one = np.array([np.concatenate(ref(t)) for t in times.tolist()])
    # numpy's vectorised sin, cos and power (SIMD loops, e.g. on AVX-512) and the scalar math-module calls
    # may differ in the last bits: 1e-12 relative, and 1e-12 of the table's scale where a value crosses 0
    scale = max(1.0, float(np.abs(one_by_one).max()))
    np.testing.assert_allclose(table[:, :18], one_by_one, rtol=1e-12, atol=1e-12 * scale)
    assert np.array_equal(table[:, 18], times)  # the times themselves: copied, exact


def test_vectorised_ramped_time_is_the_scalar_one():
    from allocbench.control.trajectories import _ramped_times, ramped_time

    for ramp in (0.0, 3.0, 5.0):
        t = np.linspace(0.0, 12.0, 1201)  # (simulation times are >= 0)
        vec = np.stack(_ramped_times(t, ramp), axis=1)
        # numpy's vectorised x**4 (SIMD pow on AVX-512 machines) and Python's scalar pow differ in the
        # last bit on some rows (seen: 59 of 1201 rows, <= 6.7e-16): 1e-12 relative, exact zeros stay 0
        np.testing.assert_allclose(vec, np.array([ramped_time(x, ramp) for x in t.tolist()]), rtol=1e-12, atol=0)


def test_result_check_kernel_agrees_with_numpy_on_edge_cases():
    from allocbench.allocators.base import Allocation
    from allocbench.sim.loop import BOUND_SLACK, _ResultCheck

    problem = ab.allocation_problem(ab.load_scenario(CIRCLE))
    check = _ResultCheck(problem)
    assert check._kernel is not None
    slack = BOUND_SLACK * 110.0
    rng = np.random.default_rng(5)
    cases = [
        np.full(8, 10.0),
        np.full(8, 65.0 + 0.5 * slack),
        np.full(8, 65.0 + 2 * slack),
        np.full(8, -45.0 - 2 * slack),
        np.r_[np.nan, np.zeros(7)],
        np.r_[np.zeros(7), np.inf],
        np.r_[np.zeros(7), -np.inf],
    ] + [rng.uniform(-46, 66, 8) for _ in range(200)]
    whys = set()
    for f in cases:
        a, b = check(Allocation(f, 1, "solved")), check._numpy(f)
        assert a[1] == b[1]
        # clipping rounds nothing (min and max only): the kernel and numpy give the same numbers, exactly
        assert (a[0] is None and b[0] is None) or np.array_equal(a[0], b[0])
        whys.add(a[1])
    assert whys == {"", "thrust is not finite", "thrust outside the bounds"}
    readonly = np.full(8, 10.0)
    readonly.flags.writeable = False  # the kernel's signature rejects it: numpy path
    strided = np.full(16, 70.0)[::2]
    assert np.array_equal(check(Allocation(readonly, 1, "solved"))[0], readonly)
    assert check(Allocation(strided, 1, "solved")) == (None, "thrust outside the bounds")
    assert check(Allocation([10.0] * 8, 1, "solved"))[1] == ""
