"""T200 thrusters in the closed loop: scenario keys, per-step bounds, the PWM stage, the battery, metrics."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

import allocbench as ab
from allocbench.dynamics import supply_kernels as sk
from allocbench.model.plausibility import PlausibilityWarning
from allocbench.model.scenario import ScenarioError, parse_scenario
from allocbench.model.t200 import t200_curves
from allocbench.model.thrusters import DegradedProblem
from allocbench.sim.loop import simulate, timeseries_columns
from allocbench.sim.supply import Supply
from conftest import SCENARIOS, dump_toml, scenario_data

T200_CIRCLE = SCENARIOS / "bluerov2_heavy_t200_circle_current.toml"
T200_RATE = SCENARIOS / "bluerov2_heavy_t200_rate_limited.toml"
HOLD = SCENARIOS / "bluerov2_standard_hold.toml"
DATA = SCENARIOS.parent / "src" / "allocbench" / "data" / "t200"


def _data(path=T200_CIRCLE) -> dict:
    return scenario_data(path)


def assert_nearest_pwm(pwm, f, volts: float, resolution: float = 1.0) -> None:
    """`pwm` is the grid PWM whose thrust at `volts` is nearest to `f`, as model.t200 finds it. The compiled
    search and model.t200 interpolate the curves in separate code, so where two PWMs are equally near
    (within 1e-9 N) either one is right; anywhere else the PWM must be the same."""
    curves = t200_curves()
    pwm, f = np.asarray(pwm, dtype=float), np.asarray(f, dtype=float)
    want = curves.pwm_for_thrust(f, volts, resolution)
    off = pwm != want
    if off.any():
        got_gap = np.abs(curves.thrust(pwm[off], volts) - f[off])
        want_gap = np.abs(curves.thrust(want[off], volts) - f[off])
        np.testing.assert_allclose(got_gap, want_gap, rtol=0, atol=1e-9)


def _scenario(data: dict, duration: float | None = None):
    if duration is not None:
        data["trajectory"]["duration"] = duration
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_scenario(dump_toml(data))


def _problems(data: dict) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        _scenario(data)
    return info.value.problems


def _t200_hold(**battery) -> dict:
    """The standard hold on T200s (curves instead of boxes), fed by `battery` or a stiff 16 V."""
    data = _data(HOLD)
    thr = data["thrusters"]
    for key in ("min_thrust", "max_thrust"):
        del thr[key]
    thr["model"] = "t200"
    if battery:
        data["battery"] = battery
    else:
        thr["voltage"] = 16.0
    return data


# ------------------------------------------------------------------------------- scenario keys


def test_defaults_keep_every_existing_scenario_ideal():
    sc = _scenario(_data(SCENARIOS / "bluerov2_heavy_circle_current.toml"))
    assert {u.model for u in sc.thrusters.units} == {"ideal"}
    assert not sc.uses_step_bounds and sc.battery is None and math.isnan(sc.supply_voltage)
    assert ab.allocation_problem(sc).thruster_models == ()


def test_t200_box_is_the_attainable_range_at_the_open_circuit_voltage_cut_by_max_thrust():
    data = _data()
    data["thrusters"]["unit"][0]["max_thrust"] = 40.0
    sc = _scenario(data)
    table = t200_curves().inverse_table(16.8, 1.0)
    u0, u1 = sc.thrusters.units[:2]
    assert (u0.min_thrust, u0.max_thrust) == (table.thrust[0], 40.0)
    assert (u1.min_thrust, u1.max_thrust) == (table.thrust[0], table.thrust[-1])
    assert ab.allocation_problem(sc).thruster_models == ("t200",) * 8


def test_per_unit_model_override_needs_the_ideal_limits():
    data = _data()
    for key in ("min_thrust", "max_thrust"):  # the vehicle file's box: here the T200s' curves alone
        del data["thrusters"][key]
    data["thrusters"]["unit"][7]["model"] = "ideal"
    assert _problems(data) == [
        "thrusters.unit[7].min_thrust: required for an ideal thruster (here or as thrusters.min_thrust)",
        "thrusters.unit[7].max_thrust: required for an ideal thruster (here or as thrusters.max_thrust)",
    ]
    data["thrusters"]["unit"][7].update(min_thrust=-30.0, max_thrust=30.0)
    sc = _scenario(data)
    assert [u.model for u in sc.thrusters.units] == ["t200"] * 7 + ["ideal"]


RANGE = "outside the T200 data's range [10, 20] V"
BAD_SUPPLY = [
    (
        "thrusters",
        "model",
        "t20",
        "thrusters.model: unknown value 't20'; expected one of ideal, t200 (did you mean 't200'?)",
    ),
    ("battery", "voltage", 21.0, f"battery.voltage: 21 V is {RANGE}"),
    ("battery", "internal_resistance", -0.1, "battery.internal_resistance: must be >= 0, got -0.1"),
    (
        "battery",
        "voltage",
        17.5,
        "battery.voltage: 17.5 V is above a full 4S pack (16.8 V open circuit): with capacity_Ah the "
        "open-circuit voltage follows the state of charge (model.battery)",
    ),
    (
        "",
        "battery",
        None,
        "thrusters.voltage: required for T200 thrusters without a [battery] table (their supply in V)",
    ),
    (
        "thrusters",
        "voltage",
        16.0,
        "thrusters.voltage: not used with a [battery] table: battery.voltage supplies the T200s",
    ),
    ("thrusters", "pwm_resolution_us", 0, "thrusters.pwm_resolution_us: must be finite and > 0, got 0"),
    ("thrusters", "pwm_resolution_us", 2.5, "thrusters.pwm_resolution_us: expected an integer, got a number"),
    ("thrusters", "pwm_resolution_us", 101, "thrusters.pwm_resolution_us: must be at most 100 us, got 101"),
    ("unit2", "min_thrust", 1.0, "thrusters.unit[2].min_thrust: must be <= 0 for a T200 (1500 us gives 0 N), got 1"),
    ("thrusters", "rate_limit", -5.0, "thrusters.rate_limit: must be >= 0, got -5.0"),
]


@pytest.mark.parametrize("table, key, value, problem", BAD_SUPPLY)
def test_bad_supply_keys_name_the_key(table, key, value, problem):
    data = _data()
    target = data if not table else data["thrusters"]["unit"][2] if table == "unit2" else data[table]
    if value is None:
        del target[key]
    else:
        target[key] = value
    assert problem in _problems(data)


def test_stiff_supply_outside_the_data_is_an_error():
    data = _t200_hold()
    data["thrusters"]["voltage"] = 9.0
    assert _problems(data) == ["thrusters.voltage: 9 V is outside the T200 data's range [10, 20] V"]


def test_rate_limit_finer_than_one_pwm_step_warns():
    data = _data()
    data["thrusters"]["rate_limit"] = 10.0
    with pytest.warns(PlausibilityWarning) as rec:
        parse_scenario(dump_toml(data))
    step = float(np.diff(t200_curves().inverse_table(16.8, 1.0).thrust).max())
    expected = (
        f"thrusters.unit[0].rate_limit: r dt = 0.1 N per control period is below the thrust step of one PWM "
        f"step ({step:.3g} N at 16.8 V, 1 us): rate-limited commands round to the same PWM"
    )
    assert any(str(w.message).endswith(expected) for w in rec)


def test_validate_prints_each_thrusters_attainable_range(tmp_path):
    from test_trust_cli import allocbench

    proc = allocbench("validate", T200_RATE)
    assert proc.returncode == 0, proc.stderr
    table = t200_curves().inverse_table(16.8, 1.0)
    line = f"  thrusters: T1..T8 t200 [{table.thrust[0]:.1f}, {table.thrust[-1]:.1f}] N at 16.8 V, rate limit 50 N/s"
    assert line in proc.stdout.splitlines()
    bad = tmp_path / "bad.toml"
    data = _data()
    data["battery"]["voltage"] = 25.0
    bad.write_text(dump_toml(data))
    proc = allocbench("validate", bad)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"error: {bad}: battery.voltage: 25 V is outside the T200 data's range [10, 20] V"
    ]


# ------------------------------------------------------------------------------- the compiled stage


def _supply(steps: int, resolution: int = 1, volts: float = 16.0, **battery):
    """The supply stage of the T200 hold (6 thrusters) on a stiff `volts` or on `battery`."""
    data = _t200_hold(**battery)
    data["thrusters"]["pwm_resolution_us"] = resolution
    if not battery:
        data["thrusters"]["voltage"] = volts
    sc = _scenario(data)
    problem = ab.allocation_problem(sc)
    return Supply(sc, problem, steps), DegradedProblem.build(problem, ())


@pytest.mark.parametrize("volts, resolution", [(16.8, 1), (12.3, 1), (20.0, 4), (10.0, 7), (14.0, 25)])
def test_compiled_inverse_matches_the_model(volts, resolution):
    """The per-step candidates and nearest-PWM search equal model.t200's InverseTable (ties included)."""
    curves = t200_curves()
    table = curves.inverse_table(volts, float(resolution))
    f = np.concatenate([np.linspace(-60, 70, 504), 0.5 * (table.thrust[:-1] + table.thrust[1:]), table.thrust])
    f = f[: f.size // 6 * 6].reshape(-1, 6)
    supply, seg = _supply(len(f), resolution, volts)
    np.testing.assert_allclose(supply.rec[0, sk.REC_LO], [table.thrust[0]] * 6, rtol=1e-12)
    np.testing.assert_allclose(supply.rec[0, sk.REC_HI], [table.thrust[-1]] * 6, rtol=1e-12)
    for k, row in enumerate(f):
        delivered = supply.deliver(k, 0.0, row.copy(), None, seg)
        assert_nearest_pwm(supply.rec[k, sk.REC_PWM], row, volts, float(resolution))
        np.testing.assert_allclose(delivered, curves.thrust(supply.rec[k, sk.REC_PWM], volts), rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            supply.rec[k, sk.REC_I], curves.current(supply.rec[k, sk.REC_PWM], volts), atol=1e-12
        )
    assert (supply.bus == volts).all()


def test_bus_voltage_solves_the_battery_equation_and_own_pwm_is_quantised():
    curves = t200_curves()
    supply, seg = _supply(3, 5, voltage=16.8, internal_resistance=0.05)
    f = np.array([50.0, -40.0, 30.0, 20.0, -10.0, 5.0])
    delivered = supply.deliver(0, 0.0, f, None, seg)
    pwm, v = supply.rec[0, sk.REC_PWM], supply.bus[0]
    assert 10.0 < v < 16.8 and supply.voltage == v
    assert v == pytest.approx(16.8 - 0.05 * float(curves.current(pwm, v).sum()), abs=1e-12)
    np.testing.assert_allclose(delivered, curves.thrust(pwm, v), rtol=0, atol=1e-12)
    # the next step's bounds are the range of the candidates at that voltage
    table = curves.inverse_table(v, 5.0)
    assert supply.rec[1, sk.REC_HI].tolist() == [table.thrust[-1]] * 6
    # the allocator's own PWM is quantised to the resolution grid and clipped to 1100..1900
    own = np.array([1523.4, 1526.1, 2000.0, 1000.0, 1500.0, np.nan])
    supply.deliver(1, 0.01, f, own, seg)
    assert supply.rec[1, sk.REC_PWM].tolist()[:5] == [1525.0, 1525.0, 1900.0, 1100.0, 1500.0]
    assert supply.rec[1, sk.REC_PWM][5] == curves.pwm_for_thrust(5.0, supply.bus[0], 5.0)
    # an own PWM whose thrust leaves the step's bounds is replaced by the PWM of the clipped thrust
    supply.rec[2, sk.REC_HI] = 10.0
    supply.deliver(2, 0.02, f, own, seg)
    assert supply.rec[2, sk.REC_PWM][2] == curves.pwm_for_thrust(10.0, supply.bus[1], 5.0)
    assert supply.rec[2, sk.REC_PWM][3] == 1100.0  # full reverse is inside [lo, 10]


def test_an_impossible_load_cuts_the_escs_out():
    supply, seg = _supply(3, voltage=12.0, internal_resistance=5.0)
    supply.deliver(0, 0.0, np.full(6, 20.0), None, seg)
    assert supply.brown_out == 0.0
    assert supply.rec[0, sk.REC_PWM].tolist() == [1500.0] * 6 and supply.bus[0] == 12.0
    assert supply.rec[1, sk.REC_LO].tolist() == [0.0] * 6 and supply.rec[1, sk.REC_HI].tolist() == [0.0] * 6


# ------------------------------------------------------------------------------- flights


def test_ideal_flight_records_no_supply_columns_and_nan_t200_metrics():
    sc = _scenario(_data(SCENARIOS / "bluerov2_heavy_circle_current.toml"), duration=0.5)
    run = simulate(sc, "pinv")
    assert list(run.timeseries.columns) == timeseries_columns(sc.thrusters.names, sc)
    assert not any(c.startswith(("f_min.", "pwm_us.", "bus_voltage")) for c in run.timeseries.columns)
    for name in ("charge_used_Ah", "peak_current_A", "thrust_delivery_error_rms_N", "dead_band_steps"):
        assert math.isnan(run.metrics[name])


def _hand_integral(ts, names, dt) -> float:
    """sum_k V_k sum_i I(PWM_ik, V_k) dt from the CSVs alone: PCHIP in PWM per sheet, linear in V."""
    sheets = {}
    for v in (10, 12, 14, 16, 18, 20):
        raw = np.genfromtxt(DATA / f"T200-{v}V.csv", delimiter=",", names=True)
        sheets[v] = PchipInterpolator(raw["pwm_us"], raw["current_A"])
    total = 0.0
    for _, row in ts.iterrows():
        v = row["bus_voltage_V"]
        lo = min(int((v - 10) // 2) * 2 + 10, 18)
        w = (v - lo) / 2
        pwm = np.array([row[f"pwm_us.{n}"] for n in names])
        current = (1 - w) * sheets[lo](pwm) + w * sheets[lo + 2](pwm)
        total += v * current.sum() * dt
    return total


@pytest.mark.parametrize("battery", [{}, {"voltage": 16.8, "internal_resistance": 0.05, "capacity_Ah": 18.0}])
def test_hold_energy_is_the_integral_of_v_i_from_the_published_curves(battery):
    sc = _scenario(_t200_hold(**battery), duration=2.0)
    run = simulate(sc, "pinv", optimality=False)
    ts = run.timeseries
    hand = _hand_integral(ts, sc.thrusters.names, sc.simulation.dt)
    assert hand > 0
    assert run.metrics["energy_electrical_J"] == pytest.approx(hand, rel=0.01)
    current = ts[[f"current_A.{n}" for n in sc.thrusters.names]].to_numpy().sum(axis=1)
    assert run.metrics["charge_used_Ah"] == pytest.approx(current.sum() * sc.simulation.dt / 3600, rel=1e-12)
    assert run.metrics["peak_current_A"] == pytest.approx(current.max(), rel=1e-12)
    if battery:
        from allocbench.model.battery import ocv_curve

        soc = 1 - np.cumsum(current) * sc.simulation.dt / 3600 / 18.0
        np.testing.assert_allclose(ts["state_of_charge"], soc, rtol=0, atol=1e-12)
        v_oc = ocv_curve().voltage(np.concatenate([[1.0], soc[:-1]]))  # the pack at the start of each step
        np.testing.assert_allclose(ts["bus_voltage_V"], v_oc - 0.05 * current, rtol=0, atol=1e-9)
    else:
        assert (ts["bus_voltage_V"] == 16.0).all()


def test_delivered_thrust_and_dead_band_metrics():
    sc = _scenario(_t200_hold(), duration=2.0)
    run = simulate(sc, "pinv", optimality=False)
    ts, names = run.timeseries, sc.thrusters.names
    curves = t200_curves()
    f_cmd = ts[[f"f_cmd.{n}" for n in names]].to_numpy()
    pwm = ts[[f"pwm_us.{n}" for n in names]].to_numpy()
    delivered = curves.thrust(pwm, 16.0)
    assert_nearest_pwm(pwm, f_cmd, 16.0)
    rms = float(np.sqrt(np.mean((f_cmd - delivered) ** 2)))
    assert run.metrics["thrust_delivery_error_rms_N"] == pytest.approx(rms, rel=1e-12)
    lo, hi = curves.dead_band(16.0)
    in_band = (np.abs(f_cmd) >= 1e-6) & (pwm >= lo) & (pwm <= hi)
    assert run.metrics["dead_band_steps"] == pytest.approx(in_band.mean(), abs=1e-15)


def _assert_within_step_bounds(run):
    names = run.scenario.thrusters.names
    ts = run.timeseries
    f = ts[[f"f_cmd.{n}" for n in names]].to_numpy()
    lo = ts[[f"f_min.{n}" for n in names]].to_numpy()
    hi = ts[[f"f_max.{n}" for n in names]].to_numpy()
    assert (lo <= hi).all()
    assert (f >= lo).all() and (f <= hi).all()
    return f, lo, hi


@pytest.mark.parametrize("name", ["pinv", "wls", "daqp"])
def test_rate_limited_flight_respects_the_step_bounds(name):
    sc = _scenario(_data(T200_RATE), duration=3.0)
    run = simulate(sc, name)
    f, lo, hi = _assert_within_step_bounds(run)
    r_dt = 50.0 * sc.simulation.dt
    assert np.abs(np.diff(f, axis=0)).max() <= r_dt * (1 + 1e-9)
    assert (hi - lo).min() <= 2 * r_dt + 1e-12  # the rate box is what binds
    assert run.failed_steps == 0, run.first_error


def test_exact_allocators_stay_on_the_reference_under_rate_limits():
    sc = _scenario(_data(T200_RATE), duration=3.0)
    for name in ("daqp", "wls"):
        run = simulate(sc, name)
        assert run.failed_steps == 0, run.first_error
        assert run.metrics["thrust_error_max_N"] <= 1e-6, name


class NoBounds:
    """A plug-in written for solve(tau): the unconstrained weighted least squares answer."""

    def __init__(self, problem, tolerance=None):
        self.problem = problem
        self.pinv = np.linalg.pinv(problem.K)

    def solve(self, tau):
        f = np.clip(self.pinv @ tau, self.problem.f_min, self.problem.f_max)
        return ab.Allocation(f)


def test_plugin_without_bounds_is_clipped_into_them_and_says_so():
    sc = _scenario(_data(T200_RATE), duration=1.0)
    run = simulate(sc, NoBounds, optimality=False)
    _assert_within_step_bounds(run)
    assert run.failed_steps == 0
    assert "the allocator takes no per-step bounds: its thrust was clipped into them on " in run.message


def test_battery_sagging_to_nothing_collapses_the_bounds_and_the_flight_goes_on():
    data = _data()
    data["battery"].update(voltage=11.0, internal_resistance=0.5)
    sc = _scenario(data, duration=3.0)
    run = simulate(sc, "pinv", optimality=False)
    ts = run.timeseries
    assert len(ts) == 300  # flown to the end (or diverged later), never crashed
    start = run.message.index("battery sagged below 10 V at t = ")
    t_cut = float(run.message[start:].split("t = ")[1].split(" s")[0])
    names = sc.thrusters.names
    after = ts[ts["t"] > t_cut + 1e-9]
    assert len(after) > 0
    for n in names:
        assert (after[f"f_min.{n}"] == 0).all() and (after[f"f_max.{n}"] == 0).all()
        assert (after[f"pwm_us.{n}"] == 1500).all() and (after[f"current_A.{n}"] == 0).all()
        assert (after[f"f_cmd.{n}"] == 0).all()
    assert (after["bus_voltage_V"] == 11.0).all()


def test_compiled_and_numpy_loops_fly_the_same_t200_flight():
    from test_simulation import _assert_same_flight, _fly_both

    data = _data(T200_RATE)
    data["thrusters"]["unit"][3]["model"] = "ideal"
    data["thrusters"]["unit"][3].update(min_thrust=-40.0, max_thrust=50.0)
    compiled, numpy_run = _fly_both(_scenario(data, duration=1.5), "daqp")
    assert "pwm_us.T1" in compiled.timeseries.columns and compiled.timeseries["pwm_us.T4"].isna().all()
    # the states agree to 1e-12; |f - f*| to 1e-10 N (the per-step exact reference's own round-off)
    _assert_same_flight(compiled, numpy_run, tol=1e-10)


# ------------------------------------------------------------------------------- the battery's charge

OCV_TABLE = [  # data/battery/liion-21700-ocv.csv: SoC, one cell's V_oc (Samsung INR21700-40T)
    (0.0000, 2.5000),
    (0.0050, 2.8080),
    (0.0352, 3.1179),
    (0.0854, 3.3182),
    (0.1357, 3.4193),
    (0.2915, 3.5826),
    (0.4523, 3.6941),
    (0.8392, 4.0664),
    (0.9548, 4.1121),
    (1.0000, 4.2000),
]


def test_the_4s_open_circuit_voltage_at_the_tabulated_points_and_between():
    from allocbench.model.battery import ocv_curve

    curve = ocv_curve()
    for soc, cell in OCV_TABLE:
        assert curve.voltage(soc) == pytest.approx(4 * cell, abs=1e-12)
        assert curve.soc_at(4 * cell) == pytest.approx(soc, abs=1e-12)
    # SoC 0.6 lies between 0.4523 and 0.8392: 4 (3.6941 + (0.6 - 0.4523) / 0.3869 * 0.3723) = 15.3449 V
    assert curve.voltage(0.6) == pytest.approx(4 * (3.6941 + 0.1477 / 0.3869 * 0.3723), abs=1e-12)
    assert curve.voltage(0.6) == pytest.approx(15.3449, abs=1e-4)
    # 15 V = 3.75 V per cell, between 3.6941 (SoC 0.4523) and 4.0664 (0.8392): SoC 0.5104
    assert curve.soc_at(15.0) == pytest.approx(0.4523 + (3.75 - 3.6941) / 0.3723 * 0.3869, abs=1e-12)
    assert (curve.empty, curve.full) == (10.0, 16.8) and curve.voltage(-0.5) == 10.0
    with pytest.raises(ValueError, match="17 V is outside the pack's"):
        curve.soc_at(17.0)


def test_the_open_circuit_voltage_follows_the_charge_drawn():
    """One supply step by hand: SoC_1 = SoC_0 - sum_i I_i dt / (3600 C), V_oc = 4 ocv_cell(SoC_1), and the
    next step's bus voltage solves V = V_oc(SoC_1) - R sum_i I_i(PWM_i, V)."""
    from allocbench.model.battery import ocv_curve

    curves, curve = t200_curves(), ocv_curve()
    supply, seg = _supply(3, voltage=15.0, internal_resistance=0.05, capacity_Ah=0.01)
    soc0 = curve.soc_at(15.0)
    f = np.array([50.0, -40.0, 30.0, 20.0, -10.0, 5.0])
    supply.deliver(0, 0.0, f, None, seg)
    v0 = supply.bus[0]
    assert v0 == pytest.approx(15.0 - 0.05 * float(curves.current(supply.rec[0, sk.REC_PWM], v0).sum()), abs=1e-9)
    soc1 = soc0 - supply.rec[0, sk.REC_I].sum() * supply.dt / 3600 / 0.01
    assert supply.charge[0] == pytest.approx(soc1, abs=1e-14) and 0 < soc1 < soc0
    supply.deliver(1, supply.dt, f, None, seg)
    v1, pwm1 = supply.bus[1], supply.rec[1, sk.REC_PWM]
    v_oc = float(curve.voltage(soc1))
    assert v_oc < 15.0 - 1e-3  # the pack's own voltage fell with the charge
    assert v1 == pytest.approx(v_oc - 0.05 * float(curves.current(pwm1, v1).sum()), abs=1e-9)


def test_a_tiny_battery_empties_cuts_the_escs_out_and_gives_no_more_than_it_holds():
    """1e-5 Ah at 16.8 V holds at most 1e-5 * 3600 * 16.8 = 0.6048 J: the flight's draw stops there."""
    data = _data()
    data["battery"]["capacity_Ah"] = 1e-5
    sc = _scenario(data, duration=1.0)
    run = simulate(sc, "pinv", optimality=False)
    ts, m = run.timeseries, run.metrics
    assert "battery empty at t = " in run.message and "the T200s cut out" in run.message
    t_cut = float(run.message.split("battery empty at t = ")[1].split(" s")[0])
    soc = ts["state_of_charge"].to_numpy()
    assert soc.min() == 0.0 and (np.diff(soc) <= 0).all() and soc[-1] == 0.0
    assert m["charge_used_Ah"] <= 1e-5 * (1 + 1e-12)
    assert m["charge_used_Ah"] == pytest.approx(1e-5, rel=1e-9)  # all of it, no more
    assert 0.0 < m["energy_electrical_J"] <= 1e-5 * 3600 * 16.8
    after = ts[ts["t"] > t_cut + 1e-9]
    assert len(after) > 0
    for n in sc.thrusters.names:
        assert (after[f"current_A.{n}"] == 0).all() and (after[f"pwm_us.{n}"] == 1500).all()
        assert (after[f"f_min.{n}"] == 0).all() and (after[f"f_max.{n}"] == 0).all()
    assert (after["bus_voltage_V"] == 10.0).all()  # V_oc of the empty pack, no load
