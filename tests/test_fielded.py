"""The fielded allocators: ArduSub mixer against a hand transcription of the firmware arithmetic and
its integer PWM, PX4's sequential desaturation and UUV Simulator's thruster manager on hand-worked
examples, the 6-DOF generalisation on known numbers, exact error messages."""

from pathlib import Path

import numpy as np
import pytest

import allocbench as ab
from allocbench.allocators.base import AllocationProblem, AllocatorError
from allocbench.allocators.fielded import calc_thrust_to_pwm, thrust_curve
from allocbench.allocators.fielded_pinv import desaturation_gain

HEAVY = "scenarios/bluerov2_heavy_circle.toml"
STANDARD = "scenarios/bluerov2_standard_hold.toml"

# AP_Motors6DOF.cpp, VECTORED_6DOF: roll, pitch, yaw, throttle, forward, lateral of motors 1..8
FACTORS = [
    [0, 0, 1, 0, -1, 1],
    [0, 0, -1, 0, -1, -1],
    [0, 0, -1, 0, 1, 1],
    [0, 0, 1, 0, 1, -1],
    [1, -1, 0, -1, 0, 0],
    [-1, -1, 0, -1, 0, 0],
    [1, 1, 0, -1, 0, 0],
    [-1, 1, 0, -1, 0, 0],
]


@pytest.fixture(scope="module")
def heavy():
    return ab.allocation_problem(ab.load_scenario(HEAVY))


def _hand_ardusub(tau):
    """The firmware's arithmetic written out for the bundled Heavy: thruster Ti is motor i with its
    direction reversed (MOT_i_DIRECTION = -1: every scenario direction is opposite the firmware's)."""
    # full-command wrench per axis, by hand from the geometry: horizontal thrusters at 45 deg,
    # two pushing (65 N) and two pulling (45 N) for every horizontal axis; vertical: 4 x 65 up, 4 x 45 down
    c = np.sqrt(0.5)  # the scenario normalises the directions
    fwd = 2 * 65 * c + 2 * 45 * c
    yaw = 2 * 65 * (0.156 * c + 0.111 * c) + 2 * 45 * (0.156 * c + 0.111 * c)
    roll = 2 * 65 * 0.218 + 2 * 45 * 0.218
    pitch = 2 * 65 * 0.120 + 2 * 45 * 0.120
    X, Y, Z, K, M, N = tau
    u = [K / roll, M / pitch, N / yaw, -Z / (260.0 if -Z > 0 else 180.0), X / fwd, Y / fwd]
    u[3] = max(-1.0, min(1.0, u[3]))
    rpt = [FACTORS[m][0] * u[0] + FACTORS[m][1] * u[1] + FACTORS[m][3] * u[3] for m in range(8)]
    yfl = [FACTORS[m][2] * u[2] + FACTORS[m][4] * u[4] + FACTORS[m][5] * u[5] for m in range(8)]
    rpt_max = max(1.0, max(abs(v) for v in rpt))
    yfl_max = max(1.0, max(abs(v) for v in yfl))
    f = []
    for m in range(8):
        t = max(-1.0, min(1.0, -1.0 * (rpt[m] / rpt_max + yfl[m] / yfl_max)))
        f.append(t * 65.0 if t > 0 else t * 45.0)
    return np.array(f), rpt_max > 1.0, yfl_max > 1.0


def test_ardusub_matches_the_firmware_arithmetic_by_hand(heavy):
    alloc = ab.make_allocator("ardusub", heavy)
    rng = np.random.default_rng(7)
    cases = set()
    for scale in (0.2, 0.6, 1.0, 1.6, 2.5) * 6:
        tau = rng.uniform(-1, 1, 6) * np.array([120, 120, 150, 25, 15, 25]) * scale
        expect, v_norm, h_norm = _hand_ardusub(tau)
        cases.add((v_norm, h_norm))
        np.testing.assert_allclose(alloc.solve(tau).thrust, expect, rtol=0, atol=1e-9)
    # pure vertical and pure horizontal demands saturate one group only
    for tau in ([0, 0, -400, 30, 0, 0], [300, 200, 0, 0, 0, 40], [0, 0, 0, 0, 0, 0]):
        expect, v_norm, h_norm = _hand_ardusub(np.array(tau, float))
        cases.add((v_norm, h_norm))
        np.testing.assert_allclose(alloc.solve(np.array(tau, float)).thrust, expect, rtol=0, atol=1e-9)
    assert cases == {(False, False), (True, False), (False, True), (True, True)}


def test_ardusub_full_command_reaches_the_axis_wrench(heavy):
    f = ab.make_allocator("ardusub", heavy).solve(np.array([0.0, 0, -260, 0, 0, 0])).thrust
    np.testing.assert_allclose(f, [0, 0, 0, 0, 65, 65, 65, 65], atol=1e-12)
    np.testing.assert_allclose(heavy.K @ f, [0, 0, -260, 0, 0, 0], atol=1e-9)


def test_thrust_expo_is_the_multicopter_thrust_curve():
    x = thrust_curve(np.array([0.5, -0.5, 1.0, 0.0]), 0.5)
    x05 = -0.5 + np.sqrt(1.25)
    np.testing.assert_allclose(x, [x05, -x05, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(0.5 * x[0] ** 2 + 0.5 * x[0], 0.5, atol=1e-15)  # inverse of (1-e)x + e x^2


def test_ardusub_thrust_expo_option(heavy):
    f = ab.make_allocator("ardusub", heavy, thrust_expo=0.5).solve(np.array([0.0, 0, -130, 0, 0, 0])).thrust
    np.testing.assert_allclose(f[4:], 65 * (-0.5 + np.sqrt(1.25)), atol=1e-12)
    with pytest.raises(AllocatorError) as e:
        ab.make_allocator("ardusub", heavy, thrust_expo=1.5)
    assert str(e.value) == ("allocator 'ardusub': thrust_expo must be a number in [-1, 1] (MOT_THST_EXPO); got 1.5")


def test_ardusub_vectored_forward_coupling():
    prob = ab.allocation_problem(ab.load_scenario(STANDARD))
    alloc = ab.make_allocator("ardusub-vectored", prob)
    u = alloc.inputs(np.array([1e3, 0, 0, 0, 0, 0]))
    assert u[4] > 1 and u[3] == 0
    # full forward with half throttle up: motors 3, 4 (coupling direction +1) limited to 1 - 0.5
    gz = alloc._gain_pos[3]
    t = alloc._mix(alloc.inputs(np.array([alloc._gain_pos[4], 0, -0.5 * gz, 0, 0, 0])))
    np.testing.assert_allclose(np.abs(t), [1, 1, 0.5, 0.5, 0.5, 0.5], atol=1e-12)


def test_ardusub_refuses_a_vehicle_that_is_not_the_frame(heavy):
    standard = ab.allocation_problem(ab.load_scenario(STANDARD))
    with pytest.raises(AllocatorError) as e:
        ab.make_allocator("ardusub", standard)
    assert str(e.value) == "ardusub: the VECTORED_6DOF frame has 8 motors; this vehicle has 6 thrusters"
    with pytest.raises(AllocatorError) as e:
        ab.make_allocator("ardusub-vectored", heavy)
    assert str(e.value) == "ardusub-vectored: the VECTORED frame has 6 motors; this vehicle has 8 thrusters"
    K = np.array(heavy.K)
    K[:, 0] = [1, 0, 0, 0, 0, 0]
    bad = AllocationProblem(K, heavy.H, heavy.tracking_weight, heavy.f_min, heavy.f_max, heavy.names)
    with pytest.raises(AllocatorError) as e:
        ab.make_allocator("ardusub", bad)
    assert str(e.value) == (
        "ardusub: thruster T1 matches no VECTORED_6DOF motor (its K column signs on "
        "roll, pitch, yaw, up, forward, lateral are [0, 0, 0, 0, 1, 0])"
    )
    K = np.array(heavy.K)
    K[:, 4] = K[:, 5]
    bad = AllocationProblem(K, heavy.H, heavy.tracking_weight, heavy.f_min, heavy.f_max, heavy.names)
    with pytest.raises(AllocatorError) as e:
        ab.make_allocator("ardusub", bad)
    assert str(e.value) == "ardusub: VECTORED_6DOF motor 5 is matched by 0 thrusters, expected 1"


def test_6dof_desaturation_gain_known_case():
    lo, hi = -np.ones(3), np.ones(3)
    f, d = np.array([1.5, 0.2, -1.2]), np.ones(3)
    assert desaturation_gain(f, d, lo, hi) == pytest.approx(-0.3, abs=1e-15)  # -0.5 + 0.2
    f = f - 0.3 * d  # [1.2, -0.1, -1.5]
    assert desaturation_gain(f, d, lo, hi) == pytest.approx(0.3, abs=1e-15)  # -0.2 + 0.5
    alloc = ab.make_allocator(
        "sequential-desaturation-6dof", AllocationProblem(np.eye(6)[:, :3] @ np.eye(3), np.eye(3), 1.0, lo, hi)
    )
    out = np.array([1.5, 0.2, -1.2])
    alloc._desaturate(out, d, lo, hi)
    np.testing.assert_allclose(out, [1.35, 0.05, -1.35], atol=1e-15)


def test_6dof_gives_up_yaw_first(heavy):
    alloc = ab.make_allocator("sequential-desaturation-6dof", heavy)
    tau = np.array([120.0, 0, 0, 0, 0, 15.0])
    f = alloc.solve(tau).thrust
    w = heavy.K @ f
    T = np.linalg.pinv(heavy.K)
    assert np.abs(T @ np.r_[120.0, 0, 0, 0, 0, 0]).max() < 45  # surge alone fits ...
    assert (T @ tau).min() < -45  # ... not with the yaw
    np.testing.assert_allclose(w[:5], tau[:5], atol=1e-9)  # surge kept in full
    assert 0 < w[5] < 15.0  # yaw reduced
    assert np.all(f >= heavy.f_min - 1e-12) and np.all(f <= heavy.f_max + 1e-12)


def test_listed_with_their_families():
    from allocbench.allocators.registry import specs as registry_specs

    specs = registry_specs()
    names = ("ardusub", "ardusub-vectored", "px4-sequential", "sequential-desaturation-6dof", "uuv-thruster-manager")
    families = {n: specs[n].family for n in (*names, "power-optimal")}
    assert families == {**dict.fromkeys(names, "fielded"), "power-optimal": "power"}
    assert "pinv-uniform" not in specs


def test_a_run_without_a_list_flies_the_mixers_of_the_vehicle_frame():
    """Every available allocator, the ArduSub mixers only where their frame matches (the reason of
    each left out is the motor matching's own message)."""
    from allocbench.execution.runner import default_allocators, left_out_allocators

    heavy, standard = ab.load_scenario(HEAVY), ab.load_scenario(STANDARD)
    assert left_out_allocators(heavy) == [
        ("ardusub-vectored", "the VECTORED frame has 6 motors; this vehicle has 8 thrusters")
    ]
    assert left_out_allocators(standard) == [
        ("ardusub", "the VECTORED_6DOF frame has 8 motors; this vehicle has 6 thrusters")
    ]
    names = default_allocators(heavy)
    assert "ardusub" in names and "ardusub-vectored" not in names
    assert {"px4-sequential", "sequential-desaturation-6dof", "uuv-thruster-manager", "power-optimal"} <= set(names)
    assert "ardusub-vectored" in default_allocators(standard) and "ardusub" not in default_allocators(standard)


@pytest.mark.parametrize("expo", [0.0, 0.5])
def test_ardusub_sends_pwm_on_t200_thrusters_and_clamps_to_the_step_bounds(heavy, expo):
    from allocbench.allocators.base import StepBounds

    t200 = AllocationProblem(
        heavy.K, heavy.H, heavy.tracking_weight, heavy.f_min, heavy.f_max, heavy.names, ("t200",) * 8
    )
    alloc = ab.make_allocator("ardusub", t200, thrust_expo=expo)
    assert ab.make_allocator("ardusub", heavy, thrust_expo=expo).solve(np.ones(6)).pwm is None  # ideal: none
    rng = np.random.default_rng(3)
    for tau in rng.uniform(-1, 1, (20, 6)) * np.array([120, 120, 120, 20, 10, 20]):
        r = alloc.solve(tau)
        t = alloc._mix(alloc.inputs(tau))
        x = thrust_curve(t, expo)  # the actuator output after the thrust curve, |x| <= 1
        np.testing.assert_array_equal(r.pwm, np.trunc((1500 + 400 * x.astype(np.float32)).astype(np.float32)))
        np.testing.assert_allclose(r.thrust, np.where(x > 0, x * 65.0, x * 45.0), rtol=0, atol=1e-9)
        lo, hi = np.full(8, -10.0), np.full(8, 20.0)
        lo[3] = hi[3] = 5.0
        rb = alloc.solve(tau, StepBounds(lo, hi, 14.0))
        np.testing.assert_allclose(rb.thrust, np.clip(r.thrust, lo, hi), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(rb.pwm, r.pwm)  # the firmware's command ignores the step's bounds


@pytest.mark.parametrize("name", ["px4-sequential", "sequential-desaturation-6dof"])
def test_sequential_desaturates_against_the_step_bounds(heavy, name):
    from allocbench.allocators.base import StepBounds

    alloc = ab.make_allocator(name, heavy)
    lo, hi = np.full(8, -20.0), np.full(8, 30.0)
    narrow = AllocationProblem(heavy.K, heavy.H, heavy.tracking_weight, lo, hi)
    ref = ab.make_allocator(name, narrow)
    if name == "px4-sequential":  # the actuator unit (and so the setpoint scale) stays the box's c = 65 N
        ref.c, ref.scale, ref._kernel = alloc.c, alloc.scale, None
    rng = np.random.default_rng(4)
    for tau in rng.uniform(-1, 1, (20, 6)) * np.array([150, 150, 150, 20, 10, 20]):
        # the same arithmetic as an allocator whose box is the step's bounds
        np.testing.assert_allclose(alloc.solve(tau, StepBounds(lo, hi)).thrust, ref.solve(tau).thrust, atol=1e-12)


@pytest.mark.parametrize(
    "name, scenario, options",
    [
        ("ardusub", HEAVY, {}),
        ("ardusub", HEAVY, {"thrust_expo": 0.6}),
        ("ardusub-vectored", STANDARD, {}),
        ("ardusub-vectored", STANDARD, {"thrust_expo": -0.4, "fv_coupling": 0.3}),
        ("px4-sequential", HEAVY, {}),
        ("px4-sequential", STANDARD, {}),
        ("sequential-desaturation-6dof", HEAVY, {}),
        ("uuv-thruster-manager", HEAVY, {}),
    ],
)
def test_compiled_mixer_equals_its_numpy_method(name, scenario, options):
    """The compiled kernel (the box path of solve and the lockstep lane) against the readable numpy
    method, on demands from inside the attainable set to 20x beyond it: equal to 1e-12 (the kernels sum
    dot products left to right, numpy by BLAS); NaN in, NaN out at the same thrusters."""
    prob = ab.allocation_problem(ab.load_scenario(scenario))
    alloc = ab.make_allocator(name, prob, **options)
    if alloc._kernel is None:
        pytest.skip("compiled kernels off")
    rng = np.random.default_rng(7)
    scale = np.array([60.0, 60.0, 80.0, 10.0, 10.0, 10.0])
    taus = rng.standard_normal((400, 6)) * scale * rng.choice([0.05, 0.5, 2.0, 20.0], size=(400, 1))
    taus[:6] = np.eye(6) * scale  # one axis at a time, where the group scalings are exactly 1
    taus[6] = np.nan
    kernel = alloc._kernel
    for tau in taus:
        fast = alloc.solve(tau).thrust
        alloc._kernel = None
        slow = alloc.solve(tau).thrust
        alloc._kernel = kernel
        np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow))
        ok = ~np.isnan(slow)
        np.testing.assert_allclose(fast[ok], slow[ok], rtol=1e-12, atol=1e-12 * float(np.max(np.abs(prob.f_max))))
    lane = alloc.lane_spec()
    assert lane is not None and lane.table.ndim == 3


# A toy vehicle whose pseudoinverse is worked out by hand: four vertical thrusters (+Z, down) at
# (x, y) = (1, 1), (1, -1), (-1, 1), (-1, -1) m and four horizontal ones, T5 at y = 1 and T6 at y = -1
# pushing +X, T7 at x = 1 and T8 at x = -1 pushing +Y; box [-1, 1] N (PX4's actuator unit c = 1 N).
# K's rows are orthogonal, so pinv(K) = K^T diag(1 / |row|^2): Z = 1/4 (T1-T4), roll = y / 4, pitch = -x / 4,
# X = 1/2 (T5, T6), Y = 1/2 (T7, T8), yaw N = (-1, 1, 1, -1) / 4 (T5-T8).
TOY_K = np.array(
    [
        [0, 0, 1, 1, -1, 0],
        [0, 0, 1, -1, -1, 0],
        [0, 0, 1, 1, 1, 0],
        [0, 0, 1, -1, 1, 0],
        [1, 0, 0, 0, 0, -1],
        [1, 0, 0, 0, 0, 1],
        [0, 1, 0, 0, 0, 1],
        [0, 1, 0, 0, 0, -1],
    ],
    dtype=float,
).T


def _toy(lo=-1.0, hi=1.0):
    return AllocationProblem(TOY_K, np.eye(8), 1.0, np.full(8, lo), np.full(8, hi))


def test_px4_sequential_hand_worked_example():
    """PX4's mixAirmodeDisabled worked by hand on the toy vehicle, tau = (X 2, Y 0, Z 4, K 0.8, M 0, N 1.6).

    Normalisation (updateControlAllocationMatrixScale): roll/pitch columns have 4 entries of 1/4, scale
    sqrt((4/16) / (4/2)) = 1/(2 sqrt 2), normalised entries +-1/sqrt 2; yaw scale max = 1/4 -> entries +-1;
    X, Y scale = mean |entry| = 1/2 -> 1; Z = 1/4 -> 1. Setpoint u = s tau, so N u = pinv(K) tau.
    Vertical group: a = Z/4 + K y/4 = (1.2, 0.8, 1.2, 0.8). Along Z (d = 1, 1, 1, 1): T1, T3 above 1 give
    k = -0.2 < 0: skipped (increase only). Along roll (d = 0.7071 (1, -1, 1, -1)): k = (1 - 1.2) / 0.7071 =
    -0.2828, a += k d = -0.2 (1, -1, 1, -1) -> (1, 1, 1, 1): roll given up, the downward thrust kept.
    Horizontal group: a5 = a6 = X/2 = 1.0 (X is never desaturated). mixYaw adds N (-1, 1, 1, -1)/4 * 1.6:
    a = (0.6, 1.4, 0.4, -0.4); along yaw with the upper limit raised to 1 + 0.15 (1 - (-1)) = 1.3:
    k = 1.3 - 1.4 = -0.1 -> a = (0.7, 1.3, 0.3, -0.3), then k' = 0; Z again: nothing outside. Clip: T6 = 1.
    """
    alloc = ab.make_allocator("px4-sequential", _toy())
    r = 1 / np.sqrt(2)
    np.testing.assert_allclose(alloc.scale, [0.5, 0.5, 0.25, r / 2, r / 2, 0.25], rtol=1e-12)
    np.testing.assert_allclose(alloc.mix[:4, 3], [r, -r, r, -r], rtol=1e-12)
    np.testing.assert_allclose(alloc.mix[4:, 5], [-1, 1, 1, -1], rtol=1e-12)
    tau = np.array([2.0, 0.0, 4.0, 0.8, 0.0, 1.6])
    expect = [1.0, 1.0, 1.0, 1.0, 0.7, 1.0, 0.3, -0.3]
    np.testing.assert_allclose(alloc.solve(tau).thrust, expect, rtol=0, atol=1e-12)
    alloc._kernel = None  # the numpy method too
    np.testing.assert_allclose(alloc.solve(tau).thrust, expect, rtol=0, atol=1e-12)
    # the 6-DOF generalisation differs on every rule: Z desaturated down (T2, T4 at 0.6), X, and yaw
    # without headroom (T7, T8 at 0)
    six = ab.make_allocator("sequential-desaturation-6dof", _toy()).solve(tau).thrust
    np.testing.assert_allclose(six, [1.0, 0.6, 1.0, 0.6, 1.0, 1.0, 0.0, 0.0], rtol=0, atol=1e-12)


def test_px4_sequential_reduces_an_upward_demand():
    """The increase-only rule lets thrust Z move down only: an upward demand (Z = -4.8, a = -1.2 each,
    below -1) gives k = (-1 - (-1.2)) / 1 = 0.2 > 0, applied: a = -1 on all four vertical thrusters."""
    f = ab.make_allocator("px4-sequential", _toy()).solve(np.array([0.0, 0, -4.8, 0, 0, 0])).thrust
    np.testing.assert_allclose(f, [-1, -1, -1, -1, 0, 0, 0, 0], rtol=0, atol=1e-12)


def test_uuv_thruster_manager_clips_each_thruster():
    """compute_thruster_forces: T = pinv(K with entries below 1e-3 zeroed), each f_i clipped to
    +-max_thrust, max_thrust = min(|f_min|, f_max) = 45 N for a [-45, 65] N box. K = I plus a 5e-4 entry:
    zeroed, so T = I and f = clip(tau, -45, 45) thruster by thruster (uniform scaling would give tau 45 / 100)."""
    K = np.eye(6)
    K[0, 1] = 5e-4
    prob = AllocationProblem(K, np.eye(6), 1.0, np.full(6, -45.0), np.full(6, 65.0))
    alloc = ab.make_allocator("uuv-thruster-manager", prob)
    tau = np.array([100.0, -30.0, 50.0, -60.0, 10.0, 0.0])
    expect = [45.0, -30.0, 45.0, -45.0, 10.0, 0.0]
    np.testing.assert_allclose(alloc.solve(tau).thrust, expect, rtol=0, atol=1e-12)
    alloc._kernel = None
    np.testing.assert_allclose(alloc.solve(tau).thrust, expect, rtol=0, atol=1e-12)
    from allocbench.allocators.base import StepBounds

    f = alloc.solve(tau, StepBounds(np.full(6, -20.0), np.full(6, 40.0))).thrust
    np.testing.assert_allclose(f, [40.0, -20.0, 40.0, -20.0, 10.0, 0.0], rtol=0, atol=1e-12)


def test_ardusub_pwm_is_the_firmware_integer():
    """calc_thrust_to_pwm: int16_t(1500 + t 400) in float32, truncated toward zero: 0.3137 -> 1625.48 -> 1625,
    -0.3137 -> 1374.52 -> 1374 (a positive PWM truncates down), 0.00124 -> 1500.496 -> 1500, -0.00124 ->
    1499.504 -> 1499, +-1 -> 1900 / 1100."""
    t = np.array([0.3137, -0.3137, 0.00124, -0.00124, 1.0, -1.0, 0.0])
    np.testing.assert_array_equal(calc_thrust_to_pwm(t), [1625, 1374, 1500, 1499, 1900, 1100, 1500])


def test_ardusub_flies_a_known_loss_on_the_intact_mixer():
    """No fault reconfiguration in the firmware: with T3 off at 0.5 s (the allocator told) the mixer is still
    the intact 8-motor one, fed the full demand (no offset), and the plant delivers nothing from T3."""
    import tomllib
    import warnings

    from allocbench.sweep.edit import dump_toml
    from conftest import scenario_data

    d = scenario_data(Path(HEAVY))
    d["trajectory"]["duration"] = 1.0
    d["faults"] = [{"time": 0.5, "thruster": "T3", "kind": "off"}]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = ab.parse_scenario(dump_toml(tomllib.loads(dump_toml(d))))
    assert sc.faults[0].known_to_allocator
    run = ab.simulate(sc, "ardusub")
    assert run.failed_steps == 0
    ts = run.timeseries
    mixer = ab.make_allocator("ardusub", ab.allocation_problem(sc))
    late = ts[ts["t"] >= 0.5 - 1e-9]
    assert len(late) > 10
    names = [f"T{i}" for i in range(1, 9)]
    for _, row in late.iterrows():
        tau = row[[f"tau_des.{a}" for a in "XYZKMN"]].to_numpy(float)
        f_cmd = row[[f"f_cmd.{t}" for t in names]].to_numpy(float)
        np.testing.assert_allclose(f_cmd, mixer.solve(tau).thrust, atol=1e-9)
    assert late["f_cmd.T3"].abs().max() > 0.1  # the mixer still commands the dead motor ...
    assert late["f_act.T3"].abs().max() == 0.0  # ... which delivers nothing


def test_run_without_a_list_says_which_mixers_it_leaves_out(capsys):
    """`allocbench run` with no -a (and no list in the file) on the Heavy prints the mixer it leaves out and why."""
    from allocbench.cli.run import say_left_out

    sc = ab.load_scenario(HEAVY)
    say_left_out(sc)
    err = " ".join(capsys.readouterr().err.split())
    why = "the VECTORED frame has 6 motors; this vehicle has 8 thrusters"
    assert err == f"warning: {sc.name}: ardusub-vectored left out: {why}"
