"""power-optimal against an independent reference (L-BFGS-B on the objective with its exact gradient),
per demand and per step of a closed-loop flight; the refusal of a concave power law."""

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
    plain = ab.make_allocator("power-optimal", base, power_model=law)
    np.testing.assert_allclose(alloc.solve(tau).thrust, plain.solve(tau).thrust, rtol=0, atol=1e-9)


def t200_curves_envelope(v):
    from allocbench.model.t200 import t200_curves

    return t200_curves().convex_power_envelope(v)
