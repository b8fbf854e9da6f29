"""The fielded allocators: ArduSub mixer against a hand transcription of the firmware arithmetic,
PX4 desaturation on known numbers, pinv-uniform against pinv-scaled, exact error messages."""

import numpy as np
import pytest

import allocbench as ab
from allocbench.allocators.base import AllocationProblem, AllocatorError
from allocbench.allocators.fielded import desaturation_gain, thrust_curve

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


def test_thrust_expo_is_the_firmware_curve():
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


def test_px4_desaturation_gain_known_case():
    lo, hi = -np.ones(3), np.ones(3)
    f, d = np.array([1.5, 0.2, -1.2]), np.ones(3)
    assert desaturation_gain(f, d, lo, hi) == pytest.approx(-0.3, abs=1e-15)  # -0.5 + 0.2
    f = f - 0.3 * d  # [1.2, -0.1, -1.5]
    assert desaturation_gain(f, d, lo, hi) == pytest.approx(0.3, abs=1e-15)  # -0.2 + 0.5
    alloc = ab.make_allocator("px4-sequential", AllocationProblem(np.eye(6)[:, :3] @ np.eye(3), np.eye(3), 1.0, lo, hi))
    out = np.array([1.5, 0.2, -1.2])
    alloc._desaturate(out, d, lo, hi)
    np.testing.assert_allclose(out, [1.35, 0.05, -1.35], atol=1e-15)


def test_px4_gives_up_yaw_first(heavy):
    alloc = ab.make_allocator("px4-sequential", heavy)
    tau = np.array([120.0, 0, 0, 0, 0, 15.0])
    f = alloc.solve(tau).thrust
    w = heavy.K @ f
    T = np.linalg.pinv(heavy.K)
    assert np.abs(T @ np.r_[120.0, 0, 0, 0, 0, 0]).max() < 45  # surge alone fits ...
    assert (T @ tau).min() < -45  # ... not with the yaw
    np.testing.assert_allclose(w[:5], tau[:5], atol=1e-9)  # surge kept in full
    assert 0 < w[5] < 15.0  # yaw reduced
    assert np.all(f >= heavy.f_min - 1e-12) and np.all(f <= heavy.f_max + 1e-12)


def test_pinv_uniform_against_pinv_scaled(heavy):
    rng = np.random.default_rng(3)
    taus = rng.uniform(-1, 1, (200, 6)) * np.array([150, 150, 150, 25, 15, 25])
    sym = AllocationProblem(heavy.K, heavy.H, heavy.tracking_weight, np.full(8, -50.0), np.full(8, 50.0))
    u, s = ab.make_allocator("pinv-uniform", sym), ab.make_allocator("pinv-scaled", sym)
    for tau in taus:  # symmetric limits: identical
        np.testing.assert_allclose(u.solve(tau).thrust, s.solve(tau).thrust, rtol=0, atol=1e-10)
    u, s = ab.make_allocator("pinv-uniform", heavy), ab.make_allocator("pinv-scaled", heavy)
    T = np.linalg.pinv(heavy.K)
    differ = 0
    for tau in taus:  # -45 / +65: pinv-uniform caps both directions at 45 N
        f0 = T @ tau
        expect = f0 * min(1.0, 45.0 / np.abs(f0).max())
        np.testing.assert_allclose(u.solve(tau).thrust, expect, rtol=0, atol=1e-9)
        differ += not np.allclose(u.solve(tau).thrust, s.solve(tau).thrust, atol=1e-6)
    assert differ > 0


def test_listed_with_their_families():
    from allocbench.allocators.registry import specs as registry_specs

    specs = registry_specs()
    assert {
        n: specs[n].family for n in ("ardusub", "ardusub-vectored", "px4-sequential", "pinv-uniform", "power-optimal")
    } == {
        "ardusub": "fielded",
        "ardusub-vectored": "fielded",
        "px4-sequential": "fielded",
        "pinv-uniform": "fielded",
        "power-optimal": "power",
    }


def test_the_mixers_are_flown_only_when_named():
    from allocbench.execution.runner import default_allocators

    sc = ab.load_scenario(HEAVY)
    names = default_allocators(sc)
    assert "ardusub" not in names and "ardusub-vectored" not in names
    assert {"px4-sequential", "pinv-uniform", "power-optimal"} <= set(names)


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
        x = (r.pwm - 1500.0) / 400.0  # the actuator output after the thrust curve, |x| <= 1
        assert np.all(np.abs(x) <= 1.0)
        np.testing.assert_allclose(r.thrust, np.where(x > 0, x * 65.0, x * 45.0), rtol=0, atol=1e-9)
        t = alloc._mix(alloc.inputs(tau))
        np.testing.assert_allclose(x, thrust_curve(t, expo), rtol=0, atol=1e-12)
        lo, hi = np.full(8, -10.0), np.full(8, 20.0)
        lo[3] = hi[3] = 5.0
        rb = alloc.solve(tau, StepBounds(lo, hi, 14.0))
        np.testing.assert_allclose(rb.thrust, np.clip(r.thrust, lo, hi), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(rb.pwm, r.pwm)  # the firmware's command ignores the step's bounds


def test_px4_sequential_desaturates_against_the_step_bounds(heavy):
    from allocbench.allocators.base import StepBounds

    alloc = ab.make_allocator("px4-sequential", heavy)
    lo, hi = np.full(8, -20.0), np.full(8, 30.0)
    narrow = AllocationProblem(heavy.K, heavy.H, heavy.tracking_weight, lo, hi)
    ref = ab.make_allocator("px4-sequential", narrow)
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
        ("pinv-uniform", HEAVY, {}),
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
