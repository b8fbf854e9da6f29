"""Every metric of the results format against values computed by hand on a small synthetic timeseries."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from allocbench.model.thrusters import configuration_matrix
from allocbench.sim.loop import timeseries_columns
from allocbench.sim.metrics import compute_metrics


def synthetic(circle) -> pd.DataFrame:
    """4 steps, dt = 0.01 s; thrust patterns chosen so every metric has an easy hand value."""
    names = circle.thrusters.names
    cols = timeseries_columns(names)
    n = len(names)
    df = pd.DataFrame(0.0, index=range(4), columns=cols)
    df["t"] = [0.0, 0.01, 0.02, 0.03]
    df["solve_time_ns"] = [1000, 2000, 3000, 40_000_000]  # the last misses the 10 ms deadline
    df["iterations"] = pd.array([1, 3, None, 2], dtype="Int64")
    df["status"] = ["solved", "solved", "failed", "max_iterations"]
    df["eta.x"] = [0.0, 3.0, 0.0, 0.0]  # position errors 0, 3 (x), 4 (y), 0
    df["eta.y"] = [0.0, 0.0, 4.0, 0.0]
    df["eta.psi"] = [0.0, 0.0, 0.0, math.radians(10.0)]  # attitude error 10 deg on one step
    f = np.zeros((4, n))
    f[:, 0] = [10.0, -10.0, 65.0, 10.0]  # T1: reversal +,-, at the upper bound on step 2, +
    f[:, 1] = [0.0, 0.5, -0.5, 0.0]  # T2: inside the 1 % dead band (0.65 N): no reversal
    for name, col in zip(names, f.T):
        df[f"f_cmd.{name}"] = col
        df[f"f_act.{name}"] = col
    K = configuration_matrix(circle)
    df[[f"tau_des.{c}" for c in "XYZKMN"]] = f @ K.T  # wrench error 0 except step 0
    df.loc[0, "tau_des.X"] += 3.0
    df.loc[0, "tau_des.N"] += 4.0
    df["cost_gap_rel"] = [0.0, 1e-3, 5.0, 2e-3]  # step 2 failed: excluded
    df["thrust_error_N"] = [0.0, 0.1, 9.0, 0.2]
    return df


def test_every_metric_by_hand(circle):
    m = compute_metrics(synthetic(circle), circle)
    dt = 0.01
    assert m["position_rmse_m"] == pytest.approx(math.sqrt((9 + 16) / 4))
    assert m["position_max_m"] == pytest.approx(4.0)
    assert m["attitude_rmse_deg"] == pytest.approx(math.sqrt(100 / 4))
    assert m["wrench_error_force_rms_N"] == pytest.approx(math.sqrt(9 / 4))
    assert m["wrench_error_moment_rms_Nm"] == pytest.approx(math.sqrt(16 / 4))
    assert m["saturation_fraction"] == pytest.approx(0.25)
    t1, t2 = np.array([10.0, -10.0, 65.0, 10.0]), np.array([0.0, 0.5, -0.5, 0.0])
    assert m["energy_quadratic_N2s"] == pytest.approx((np.sum(t1**2) + np.sum(t2**2)) * dt)
    power = lambda f: np.where(f > 0, 1.163, 1.774) * np.abs(f) ** 1.5
    assert m["energy_electrical_J"] == pytest.approx((power(t1).sum() + power(t2).sum()) * dt)
    assert m["thrust_variation_N"] == pytest.approx(20 + 75 + 55 + 0.5 + 1.0 + 0.5)
    assert m["thrust_reversals"] == 2  # T1: + -> - -> + ; T2 never leaves the dead band
    assert m["solve_time_p50_us"] == pytest.approx(2.5)
    assert m["solve_time_max_us"] == pytest.approx(40_000.0)
    assert m["solve_time_mean_us"] == pytest.approx((1 + 2 + 3 + 40_000) / 4)
    assert m["solve_time_p90_us"] == pytest.approx(np.percentile([1, 2, 3, 40_000], 90))
    assert m["iterations_mean"] == pytest.approx(2.0) and m["iterations_max"] == 3
    assert m["failed_steps"] == 1 and m["deadline_misses"] == 1
    assert m["cost_gap_rel_max"] == pytest.approx(2e-3)
    assert m["thrust_error_max_N"] == pytest.approx(0.2)


def test_metric_records(circle):
    """One record per metric: compute_metrics returns every computed one, in METRICS order."""
    from allocbench.sim.metrics import METRICS, UNITS, direction, is_machine_dependent, is_timing

    m = compute_metrics(synthetic(circle), circle)
    assert list(m) == [name for name, rec in METRICS.items() if rec.compute is not None]
    assert UNITS == {name: rec.unit for name, rec in METRICS.items()} and "setup_time_ms" in UNITS
    assert all(
        rec.name == name and rec.label and rec.direction in ("lower", "higher", "neither")
        for name, rec in METRICS.items()
    )
    assert [n for n in METRICS if is_timing(n)] == [n for n in METRICS if n.startswith("solve_time_")]
    assert {n for n in METRICS if is_machine_dependent(n)} == {
        *(n for n in METRICS if is_timing(n)),
        "deadline_misses",
        "setup_time_ms",
        *(n for n in METRICS if n.startswith("batch_")),  # the lockstep batch-time twins (sim.lockstep)
    }
    assert not is_timing("nonsense") and direction("nonsense") == "neither"
    for name, value in m.items():
        lo, hi = METRICS[name].lower_bound, METRICS[name].upper_bound
        assert math.isnan(value) or ((lo is None or value >= lo) and (hi is None or value <= hi)), name


def _with_faults(circle_data, faults):
    from allocbench.model.scenario import parse_scenario
    from conftest import dump_toml

    data = dict(circle_data, faults=faults)
    return parse_scenario(dump_toml(data))


def test_wrench_error_is_measured_on_the_delivered_thrust(circle, circle_data):
    """Commanded f_cmd with tau_des = K f_cmd (commanded error 0); T1 delivers nothing on steps 2, 3 (f_act = 0):
    the delivered error there is K[:, 0] * f_cmd[T1] (hand-computed), the commanded one stays 0."""
    ts = synthetic(circle)
    names = circle.thrusters.names
    K = configuration_matrix(circle)
    f = ts[[f"f_cmd.{n}" for n in names]].to_numpy()
    ts[[f"tau_des.{c}" for c in "XYZKMN"]] = f @ K.T
    ts.loc[[2, 3], f"f_act.{names[0]}"] = 0.0
    m = compute_metrics(ts, circle)
    missing = -np.outer([0.0, 0.0, 65.0, 10.0], K[:, 0])  # K f_act - tau_des, per step
    force = math.sqrt(np.sum(missing[:, :3] ** 2) / 4)
    moment = math.sqrt(np.sum(missing[:, 3:] ** 2) / 4)
    assert force > 10.0  # 65 N of T1 missing on one step of four
    assert m["wrench_error_force_rms_N"] == pytest.approx(force, rel=1e-12)
    assert m["wrench_error_moment_rms_Nm"] == pytest.approx(moment, rel=1e-12)
    assert m["wrench_error_commanded_force_rms_N"] == pytest.approx(0.0, abs=1e-12)
    assert m["wrench_error_commanded_moment_rms_Nm"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    "fault, sat",
    [
        ({"kind": "off", "known_to_allocator": True}, 0.0),  # removed: never at a bound
        ({"kind": "off", "known_to_allocator": False}, 0.0),  # dead: its command at 65 N is not saturation
        ({"kind": "efficiency", "value": 0.0, "known_to_allocator": False}, 0.0),  # dead too
        ({"kind": "stuck", "value": 5.0, "known_to_allocator": True}, 0.0),  # removed
        ({"kind": "efficiency", "value": 0.5, "known_to_allocator": True}, 0.25),  # still works: counted
        ({"kind": "stuck", "value": 5.0, "known_to_allocator": False}, 0.25),  # still commanded: counted
    ],
)
def test_saturation_leaves_out_removed_and_dead_thrusters(circle, circle_data, fault, sat):
    """T1 sits at its upper bound (65 N) on step 2 of 4 (t = 0.02 s), the only step at a bound: a fault on
    T1 from t = 0.02 s removes that step from saturation when T1 is removed or dead."""
    sc = _with_faults(circle_data, [dict(fault, time=0.02, thruster=circle.thrusters.names[0])])
    assert compute_metrics(synthetic(circle), circle)["saturation_fraction"] == pytest.approx(0.25)
    assert compute_metrics(synthetic(circle), sc)["saturation_fraction"] == pytest.approx(sat)


def test_a_flight_with_a_dead_thruster_reports_what_it_delivers(circle_data):
    """Short T200 flight (per-step bounds recorded), T1 off from t = 0.5 s. Unknown to pinv: the delivered
    wrench error is that of K f_act (recomputed from the timeseries) and far from the commanded one's
    round-off. Known to daqp: T1's bounds are [0, 0] from then on, which is not saturation; no other
    thruster reaches a bound in this first second (the ramp), so the share is 0."""
    import warnings

    from allocbench.model.scenario import parse_scenario
    from allocbench.sim.loop import simulate
    from conftest import SCENARIOS, dump_toml, scenario_data

    data = scenario_data(SCENARIOS / "bluerov2_heavy_t200_circle_current.toml")
    data["trajectory"]["duration"] = 1.0
    for known, name in ((False, "pinv"), (True, "daqp")):
        data["faults"] = [{"time": 0.5, "thruster": "T1", "kind": "off", "known_to_allocator": known}]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sc = parse_scenario(dump_toml(data))
        run = simulate(sc, name, optimality=False)
        ts, m = run.timeseries, run.metrics
        names = sc.thrusters.names
        K = configuration_matrix(sc)
        tau = ts[[f"tau_des.{c}" for c in "XYZKMN"]].to_numpy()
        err = ts[[f"f_act.{n}" for n in names]].to_numpy() @ K.T - tau
        assert m["wrench_error_force_rms_N"] == pytest.approx(np.sqrt(np.mean(np.sum(err[:, :3] ** 2, axis=1))))
        assert m["wrench_error_moment_rms_Nm"] == pytest.approx(np.sqrt(np.mean(np.sum(err[:, 3:] ** 2, axis=1))))
        if not known:
            assert (ts["f_act.T1"][ts["t"] >= 0.5] == 0).all() and (ts["f_cmd.T1"][ts["t"] >= 0.5] != 0).any()
            assert m["wrench_error_force_rms_N"] > 1e3 * m["wrench_error_commanded_force_rms_N"]
        else:
            assert (ts["f_max.T1"][ts["t"] >= 0.5] == 0).all()
            assert m["saturation_fraction"] == 0.0
