"""power-optimal against an independent reference (L-BFGS-B on the objective with its exact gradient),
per demand and per step of a closed-loop flight; the refusal of a concave power law."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize

import allocbench as ab
from allocbench.allocators.base import AllocatorError
from allocbench.model.scenario import PowerModel

pytest.importorskip("clarabel")

CI_CIRCLE = "scenarios/ci/bluerov2_heavy_circle.toml"


def reference(prob, model, tau, starts):
    """min sum c_+- |f|^a + w ||K f - tau||^2 in the box by L-BFGS-B, best of several starts."""
    K, w, a = np.array(prob.K), prob.tracking_weight, model.exponent

    def fun(f):
        r = K @ f - tau
        c = np.where(f > 0, model.c_forward, model.c_reverse)
        value = np.sum(c * np.abs(f) ** a) + w * r @ r
        grad = a * c * np.abs(f) ** (a - 1) * np.sign(f) + 2 * w * K.T @ r
        return value, grad

    best = None
    for f0 in starts:
        res = minimize(
            fun,
            np.clip(f0, prob.f_min, prob.f_max),
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(prob.f_min, prob.f_max)),
            options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 20000, "maxcor": 30},
        )
        if best is None or res.fun < best:
            best = res.fun
    return best


def _check(prob, alloc, model, taus):
    pinv = np.linalg.pinv(np.array(prob.K))
    worst = 0.0
    for tau in taus:
        f = alloc.solve(tau).thrust
        got = alloc.objective(f, tau)
        ref = reference(prob, model, tau, [pinv @ tau, np.zeros(prob.n), f + 0.5])
        worst = max(worst, (got - ref) / abs(ref))
    return worst


@pytest.fixture(scope="module")
def circle():
    sc = ab.load_scenario(CI_CIRCLE)
    return sc, ab.allocation_problem(sc)


def test_power_optimal_matches_the_reference_on_random_demands(circle):
    sc, prob = circle
    model = sc.thrusters.power
    alloc = ab.make_allocator("power-optimal", prob, power_model=model)
    rng = np.random.default_rng(11)
    taus = rng.uniform(-1, 1, (200, 6)) * np.array([150, 150, 150, 25, 15, 25])
    assert _check(prob, alloc, model, taus) <= 1e-6


def test_power_optimal_matches_the_reference_in_closed_loop(circle):
    sc, prob = circle
    model = sc.thrusters.power
    run = ab.simulate(sc, "power-optimal", power_model=model)
    ts = run.timeseries
    taus = ts[[c for c in ts.columns if c.startswith("tau_des")]].to_numpy()[::8]
    alloc = ab.make_allocator("power-optimal", prob, power_model=model)
    assert len(taus) >= 90
    assert _check(prob, alloc, model, taus) <= 1e-6


def test_power_objective_is_the_stated_one(circle):
    _, prob = circle
    alloc = ab.make_allocator("power-optimal", prob, power_model=PowerModel(1.5, 2.0, 3.0))
    f, tau = np.array([4.0, -1, 0, 0, 0, 0, 0, 1]), np.zeros(6)
    r = np.array(prob.K) @ f
    assert alloc.objective(f, tau) == pytest.approx(2 * 8 + 3 + 2 + prob.tracking_weight * r @ r, rel=1e-14)


def test_power_optimal_with_a_linear_power_law(circle):
    _, prob = circle
    model = PowerModel(1.0, 1.0, 2.0)
    alloc = ab.make_allocator("power-optimal", prob, power_model=model)
    rng = np.random.default_rng(5)
    worst = 0.0
    for tau in rng.uniform(-1, 1, (10, 6)) * np.array([100, 100, 100, 15, 10, 15]):
        f = alloc.solve(tau).thrust
        # the linear law is not differentiable at 0: compare with a long L-BFGS-B run on its smooth split
        got = alloc.objective(f, tau)
        ref = reference(prob, PowerModel(1.0 + 1e-9, 1.0, 2.0), tau, [f, np.zeros(8)])
        worst = max(worst, (got - ref) / abs(ref))
    assert worst <= 1e-6


def test_power_optimal_with_the_t200_envelope(circle):
    from allocbench.model.t200 import t200_curves

    _, prob = circle
    env = t200_curves().convex_power_envelope(16.0)
    alloc = ab.make_allocator("power-optimal", prob, power_model=env)
    tau = np.array([40.0, -20, 30, 2, -1, 3])
    f = alloc.solve(tau).thrust
    got = alloc.objective(f, tau)
    # the envelope's objective is convex: no box point along 200 random directions from f does better
    rng = np.random.default_rng(2)
    for d in rng.normal(size=(200, 8)):
        for step in (1e-3, 1e-1, 1.0):
            g = np.clip(f + step * d, prob.f_min, prob.f_max)
            assert alloc.objective(g, tau) >= got - 1e-6 * abs(got)
    assert alloc.power_cost(f) == pytest.approx(float(np.sum(env(f))), rel=1e-9)


def test_power_optimal_refuses_a_concave_power_law(circle):
    _, prob = circle
    with pytest.raises(AllocatorError) as e:
        ab.make_allocator("power-optimal", prob, power_model=PowerModel(0.8, 1.0, 1.0))
    assert str(e.value) == (
        "allocator 'power-optimal': power exponent 0.8 < 1 makes c |f|^exponent concave, "
        "so the problem is not convex; use exponent >= 1"
    )


def _epigraph_reference(prob, segments, tau, lo, hi):
    """min sum_i p_i + w ||K f - tau||^2, p_i >= s_ik f_i + b_ik, lo <= f <= hi, by DAQP on the
    epigraph QP in (f, p) (an active-set method: independent of Clarabel's interior point)."""
    import qpsolvers

    K, w, n = np.array(prob.K), prob.tracking_weight, prob.n
    P = np.zeros((2 * n, 2 * n))
    P[:n, :n] = K.T @ K  # scaled by 1/(2w) like the allocator's
    q = np.r_[-(K.T @ tau), np.full(n, 1.0 / (2.0 * w))]
    G, h = [], []
    for i, (slope, icpt) in enumerate(segments):
        for s, b in zip(slope, icpt):
            row = np.zeros(2 * n)
            row[i], row[n + i] = s, -1.0
            G.append(row)
            h.append(-b)
    big = np.full(n, 1e4)
    x = qpsolvers.solve_qp(P, q, np.array(G), np.array(h), lb=np.r_[lo, -big], ub=np.r_[hi, big], solver="daqp")
    return x[:n]


def test_power_optimal_on_t200_thrusters_uses_the_envelope_at_each_steps_voltage(circle):
    """Four T200 thrusters (the envelope at the step's voltage), four ideal ones with a linear power
    law: on random demands, bounds (one thruster collapsed now and then) and voltages, the objective
    is within 1e-6 relative of an independent solve with the same per-step envelopes."""
    pytest.importorskip("daqp")
    from allocbench.allocators import AllocationProblem, StepBounds
    from allocbench.allocators.power import _segments, t200_envelope

    _, base = circle
    models = ("t200",) * 4 + ("ideal",) * 4
    prob = AllocationProblem(base.K, base.H, base.tracking_weight, base.f_min, base.f_max, base.names, models)
    law = PowerModel(1.0, 1.0, 2.0)
    alloc = ab.make_allocator("power-optimal", prob, power_model=law)
    ideal = (np.array([-law.c_reverse, law.c_forward]), np.zeros(2))
    rng = np.random.default_rng(3)
    worst = 0.0
    for k in range(30):
        tau = rng.uniform(-1, 1, 6) * np.array([150, 150, 150, 25, 15, 25])
        a, b = rng.uniform(prob.f_min, prob.f_max, (2, prob.n))
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        if k % 5 == 0:
            lo[2] = hi[2]
        v = rng.uniform(10.0, 20.0)
        f = alloc.solve(tau, StepBounds(lo, hi, v)).thrust
        assert np.all(f >= lo) and np.all(f <= hi)
        env = _segments(t200_envelope(v))
        ref = _epigraph_reference(prob, [env if m == "t200" else ideal for m in models], tau, lo, hi)
        got, best = alloc.objective(f, tau, v), alloc.objective(ref, tau, v)
        worst = max(worst, (got - best) / abs(best))
    assert worst <= 1e-6
    # the envelope is the T200's at the rounded voltage, and power_cost uses it for the T200 units only
    env = t200_envelope(15.004)
    assert env.thrust.tolist() == t200_curves_envelope(15.0).thrust.tolist()
    f = np.linspace(-30, 40, 8)
    expected = float(np.sum(env(f[:4]))) + float(np.sum(np.where(f[4:] > 0, 1.0, 2.0) * np.abs(f[4:])))
    assert alloc.power_cost(f, 15.004) == pytest.approx(expected, rel=1e-9)
    # without bounds (or with a NaN voltage) every thruster keeps the power law, as before
    # (the linear law's minimiser is not unique: a warm and a cold start may pick different optimal
    # thrusts, so the objectives are compared)
    plain = ab.make_allocator("power-optimal", base, power_model=law)
    f, g = alloc.solve(tau).thrust, plain.solve(tau).thrust
    assert plain.objective(f, tau) == pytest.approx(plain.objective(g, tau), rel=1e-12)
    assert plain.objective(f, tau) == pytest.approx(plain.objective(plain.solve_clarabel(tau).thrust, tau), rel=1e-9)


def t200_curves_envelope(v):
    from allocbench.model.t200 import t200_curves

    return t200_curves().convex_power_envelope(v)


# --------------------------------------------------------------------------- the active-set kernel

T200_CIRCLE = "scenarios/bluerov2_heavy_t200_circle_current.toml"


@pytest.fixture(scope="module")
def t200():
    return ab.allocation_problem(ab.load_scenario(T200_CIRCLE))


def _kkt_violation(prob, f, tau, lo, hi, slopes, breaks):
    """Largest violation of 0 in dphi_i(f_i) + N_[lo, hi](f_i) + 2w k_i^T (K f - tau), per thruster,
    relative to 1 + |g_i| with g_i = -2w k_i^T (K f - tau): inside a segment g_i equals its slope; at
    a breakpoint the left slope <= g_i <= the right one; at lo only g_i <= the right slope, at hi
    only g_i >= the left one (the box's normal cone)."""
    K, w = np.array(prob.K), prob.tracking_weight
    g = -2.0 * w * K.T @ (K @ f - tau)
    worst = 0.0
    for i in range(prob.n):
        s, bp = slopes[i], breaks[i]
        tol = 1e-7 * (1.0 + abs(f[i]))
        left = s[np.searchsorted(bp, f[i] - tol)]  # slope of the segment just left of f_i
        right = s[np.searchsorted(bp, f[i] + tol, side="right")]  # just right of it
        low = -np.inf if f[i] <= lo[i] + tol else left
        high = np.inf if f[i] >= hi[i] - tol else right
        worst = max(worst, (low - g[i]) / (1 + abs(g[i])), (g[i] - high) / (1 + abs(g[i])))
    return worst


def _random_steps(prob, seed, count):
    """`count` random demands and boxes [lo, hi] inside the problem's box: (rng, k, tau, lo, hi)."""
    rng = np.random.default_rng(seed)
    for k in range(count):
        tau = rng.uniform(-1, 1, 6) * np.array([150, 150, 150, 25, 15, 25])
        a, b = rng.uniform(prob.f_min, prob.f_max, (2, prob.n))
        yield rng, k, tau, np.minimum(a, b), np.maximum(a, b)


def test_kernel_equals_clarabel_and_is_optimal_on_t200_demands_bounds_and_voltages(t200):
    """600 random demands, per-step boxes (one thruster collapsed every 7th step) and bus voltages
    on the T200 circle's problem, in one warm-started sequence: the kernel never hands a step to
    Clarabel, its objective is within 1e-6 relative of Clarabel's and never below it by more than
    Clarabel's tolerance, and its answer satisfies the optimality conditions directly."""
    from allocbench.allocators import StepBounds
    from allocbench.allocators.power import _segments, t200_envelope

    prob = t200
    alloc = ab.make_allocator("power-optimal", prob)
    worst, below, kkt = 0.0, 0.0, 0.0
    for rng, k, tau, lo, hi in _random_steps(prob, 1, 600):
        if k % 7 == 0:
            lo[k % 8] = hi[k % 8]
        v = rng.uniform(12.0, 17.0)
        step = StepBounds(lo, hi, v)
        got = alloc.solve(tau, step)
        f = got.thrust
        assert got.status == "solved" and got.iterations > 0
        assert np.all(f >= lo) and np.all(f <= hi)
        ref = alloc.solve_clarabel(tau, step).thrust
        new, old = alloc.objective(f, tau, v), alloc.objective(ref, tau, v)
        worst, below = max(worst, (new - old) / old), min(below, (new - old) / old)
        env = t200_envelope(v)
        slope, _ = _segments(env)
        kkt = max(kkt, _kkt_violation(prob, f, tau, lo, hi, [slope] * 8, [env.thrust[1:-1]] * 8))
    assert alloc.fallbacks == 0
    assert worst <= 1e-6
    assert below >= -1e-8
    assert kkt <= 1e-6


def test_kernel_closed_form_with_a_linear_law_and_its_kink_at_zero():
    """K = I (6 thrusters), w = 1, P = 1 f forward and 2 |f| reverse: the problem separates into
    min c |f| + (f - tau)^2 per thruster, so f = tau - 1/2 for tau > 1/2, tau + 1 for tau < -1,
    0 in between (the kink: the subgradient [-2, 1] holds 2 (tau - 0)), clipped to [-3, 4]."""
    from allocbench.allocators import AllocationProblem

    prob = AllocationProblem(np.eye(6), np.eye(6), 1.0, np.full(6, -3.0), np.full(6, 4.0))
    alloc = ab.make_allocator("power-optimal", prob, power_model=PowerModel(1.0, 1.0, 2.0))
    tau = np.array([0.3, -0.9, 2.0, -2.5, 9.0, -9.0])
    got = alloc.solve(tau)
    np.testing.assert_allclose(got.thrust, [0.0, 0.0, 1.5, -1.5, 4.0, -3.0], rtol=0, atol=1e-12)
    assert got.status == "solved" and alloc.fallbacks == 0


def test_kernel_treats_a_thruster_dependent_on_the_pinned_ones_as_fixed(t200):
    """The four vertical thrusters of the BlueROV2 Heavy are dependent (k5 + k8 = k6 + k7). From
    this warm start three of them get pinned at kinks and rounding gives the fourth a nonzero rate
    along the search direction; pinning it too made K_A^T K_A singular and the step went to
    Clarabel. It is now held at its vertex, and the kernel solves the step itself."""
    from allocbench.allocators import StepBounds
    from allocbench.allocators.compiled_power import power_pwl

    alloc = ab.make_allocator("power-optimal", t200)
    lo = np.array(
        [-37.6063435, -27.56632383, 11.92604676, -9.96679357, -20.40124762, -20.45346599, 3.78381759, -11.98751644]
    )
    hi = np.array(
        [51.97567658, -18.48209382, 49.75671096, -5.65137526, 41.51590149, 11.23545999, 22.71903902, 26.27190005]
    )
    v = 16.25808508282572
    tau = np.array([-11.7416983, 139.706231, -27.1926648, -0.108643375, -6.25725123, -12.8091936])
    y = np.array([9251.72137858, 66973.06271468, 2903.90654516, -8389.28935622, 39392.91196307, -30844.7993273])
    bp, sl, nb = alloc._table_for(v)
    out = np.empty(8)
    its = power_pwl(alloc._Kc, alloc._w, bp, sl, nb, lo, hi, tau, y, out)
    assert its > 0
    step = StepBounds(lo, hi, v)
    ref = alloc.solve_clarabel(tau, step).thrust
    assert alloc.objective(out, tau, v) == pytest.approx(alloc.objective(ref, tau, v), rel=1e-9)


def test_newton_kernel_equals_clarabel_on_the_power_law(circle):
    """The bundled power law (exponent 1.5: P'' is infinite at f = 0) on 500 random demands and
    boxes (every 4th one containing 0 for every thruster), warm-started in sequence: never handed to
    Clarabel, within 1e-6 relative of Clarabel's objective and not below it by more than its
    tolerance, and stationary: inside its bounds each thrust has P'(f) + 2w k^T (K f - tau) = 0, at
    a bound the sign that holds it there (to 1e-6 of the tracking gradient's scale 2w |K f - tau|)."""
    from allocbench.allocators import StepBounds

    sc, prob = circle
    m = sc.thrusters.power
    alloc = ab.make_allocator("power-optimal", prob, power_model=m)
    K, w = np.array(prob.K), prob.tracking_weight
    worst, below, kkt = 0.0, 0.0, 0.0
    for _, k, tau, lo, hi in _random_steps(prob, 4, 500):
        if k % 4 == 0:
            lo, hi = np.minimum(lo, -1.0), np.maximum(hi, 1.0)
        step = StepBounds(lo, hi)
        f = alloc.solve(tau, step).thrust
        new, old = alloc.objective(f, tau), alloc.objective(alloc.solve_clarabel(tau, step).thrust, tau)
        worst, below = max(worst, (new - old) / old), min(below, (new - old) / old)
        c = np.where(f > 0, m.c_forward, m.c_reverse)
        track = 2 * w * K.T @ (K @ f - tau)
        grad = m.exponent * c * np.abs(f) ** (m.exponent - 1) * np.sign(f) + track
        inside = (f > lo + 1e-9) & (f < hi - 1e-9)
        viol = np.where(inside, np.abs(grad), np.where(f <= lo + 1e-9, -grad, grad).clip(0))
        kkt = max(kkt, float(np.max(viol)) / (1 + float(np.max(np.abs(2 * w * (K @ f - tau))))))
    assert alloc.fallbacks == 0
    assert worst <= 1e-6
    assert below >= -1e-8
    assert kkt <= 1e-6


def test_the_compiled_t200_rows_equal_the_envelopes_segments():
    """The kernel's T200 rows (compiled hull) are the breakpoints and slopes of t200_envelope(v) (the same
    vertices; values to 1e-12: two code paths, compared to a tolerance on any CPU), at every 0.01 V from
    9.9 V to 20.1 V (clamped outside 10-20 V)."""
    from allocbench.allocators.power import _pwl_rows, _t200_rows, rounded_voltage, t200_envelope

    for v in np.arange(990, 2011) / 100.0:
        v = rounded_voltage(v)
        got, want = _t200_rows(v), _pwl_rows(t200_envelope(v))
        assert want is not None
        for g, w in zip(got, want):
            assert g.shape == w.shape
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)


def test_kernel_equals_clarabel_along_the_t200_circle_flight(t200, monkeypatch):
    """The T200 circle flown with power-optimal (every step bounded at its bus voltage, the kernel
    warm-started step to step): every 10th step's answer has Clarabel's objective on that step's
    demand, bounds and voltage to 1e-6 relative (and not below it beyond its tolerance); no step
    went to Clarabel."""
    from allocbench.allocators import StepBounds
    from allocbench.allocators.power import PowerOptimalAllocator

    steps, fallbacks, solve = [], [], PowerOptimalAllocator.solve

    def recording(self, tau, bounds=None):
        got = solve(self, tau, bounds)
        steps.append((np.array(tau), StepBounds(np.array(bounds.lo), np.array(bounds.hi), bounds.voltage), got.thrust))
        fallbacks.append(self.fallbacks)
        return got

    monkeypatch.setattr(PowerOptimalAllocator, "solve", recording)
    ab.simulate(ab.load_scenario(T200_CIRCLE), "power-optimal")
    monkeypatch.undo()
    assert len(steps) == 4800 and fallbacks[-1] == 0
    ref = ab.make_allocator("power-optimal", t200)
    rel = []
    for tau, step, f in steps[::10]:
        best = ref.objective(ref.solve_clarabel(tau, step).thrust, tau, step.voltage)
        rel.append((ref.objective(f, tau, step.voltage) - best) / best)
    assert max(rel) <= 1e-6
    assert min(rel) >= -1e-8


def test_without_the_compiled_kernels_every_step_is_clarabels(t200, monkeypatch):
    """ALLOCBENCH_JIT=0: no kernel; solve is solve_clarabel (same thrust), for a T200 step too."""
    from allocbench.allocators import StepBounds

    monkeypatch.setenv("ALLOCBENCH_JIT", "0")
    alloc = ab.make_allocator("power-optimal", t200)
    assert alloc._kernel is None
    tau, step = np.array([40.0, -20, 30, 2, -1, 3]), StepBounds(t200.f_min / 2, t200.f_max / 2, 15.0)
    np.testing.assert_array_equal(alloc.solve(tau, step).thrust, alloc.solve_clarabel(tau, step).thrust)


def test_a_nan_demand_goes_to_clarabel_and_leaves_the_warm_start_usable(t200, circle):
    """A NaN demand is not the kernels' (Clarabel answers it, as before, counted in fallbacks); the
    next finite step still has Clarabel's objective (a NaN warm start would pin every later step to
    a vertex)."""
    from allocbench.allocators import StepBounds

    for prob, model, v in ((t200, None, 15.0), (circle[1], circle[0].thrusters.power, math.nan)):
        alloc = ab.make_allocator("power-optimal", prob, power_model=model)
        step = StepBounds(prob.f_min / 2, prob.f_max / 2, v)
        bad = np.array([np.nan, 0, 0, 0, 0, 0])
        np.testing.assert_array_equal(alloc.solve(bad, step).thrust, alloc.solve_clarabel(bad, step).thrust)
        assert alloc.fallbacks == 1 and np.all(np.isfinite(alloc._y))
        alloc._y[:] = np.nan  # a poisoned warm start is reset by the kernel
        tau = np.array([40.0, -20, 30, 2, -1, 3])
        got = alloc.solve(tau, step)
        ref = ab.make_allocator("power-optimal", prob, power_model=model).solve_clarabel(tau, step).thrust
        assert got.status == "solved" and alloc.fallbacks == 1
        assert alloc.objective(got.thrust, tau, v) == pytest.approx(alloc.objective(ref, tau, v), rel=1e-9)
