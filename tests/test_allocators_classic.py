"""Classic allocators: pseudoinverse family, wls, the paper's ADMM, admm-box, and the reference.

Geometries: the BlueROV2 Heavy (K rows X, Y, Z, K, M, N; columns T1..T8; bounds [-45, 65] N;
H = I; w = 1000, the scenario default) and a random full-rank 6 x 10 K with asymmetric bounds
and a non-diagonal SPD H.  Test demands: random tau inside the attainable set (tau = K f for a
random f in the box) and far outside it (3x the per-axis maxima, random signs).
"""

from __future__ import annotations

import numpy as np
import pytest
import quadprog
from scipy.optimize import lsq_linear

from allocbench.allocators import AllocationProblem, AllocatorError, make_allocator, specs
from allocbench.allocators.active_set import WLSAllocator
from allocbench.allocators.admm import ADMMAllocator, paper_admm_literal
from allocbench.allocators.admm_box import BoxADMMAllocator
from allocbench.allocators.exact import exact_solutions, kkt_residual, optimality, solve_exact
from allocbench.allocators.pseudoinverse import (
    PseudoinverseAllocator,
    RedistributedPseudoinverseAllocator,
    ScaledPseudoinverseAllocator,
)

S = 0.70710678
BLUEROV2_K = np.array(
    [
        [S, S, -S, -S, 0, 0, 0, 0],
        [-S, S, -S, S, 0, 0, 0, 0],
        [0, 0, 0, 0, -1, -1, -1, -1],
        [0.06010408, -0.06010408, 0.06010408, -0.06010408, -0.218, 0.218, -0.218, 0.218],
        [0.06010408, 0.06010408, -0.06010408, -0.06010408, 0.12, 0.12, -0.12, -0.12],
        [-0.18879751, 0.18879751, 0.18879751, -0.18879751, 0, 0, 0, 0],
    ]
)

CLASSIC = ("pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm", "admm-box")


def bluerov2() -> AllocationProblem:
    return AllocationProblem(
        K=BLUEROV2_K, H=np.eye(8), tracking_weight=1000.0, f_min=np.full(8, -45.0), f_max=np.full(8, 65.0)
    )


def random_geometry() -> AllocationProblem:
    rng = np.random.default_rng(42)
    K = rng.normal(size=(6, 10))
    assert np.linalg.matrix_rank(K) == 6
    A = rng.normal(size=(10, 10))
    H = np.eye(10) + 0.05 * A @ A.T  # non-diagonal SPD
    f_min = -rng.uniform(10.0, 50.0, 10)
    f_max = rng.uniform(20.0, 80.0, 10)
    return AllocationProblem(K=K, H=H, tracking_weight=300.0, f_min=f_min, f_max=f_max)


GEOMETRIES = {"bluerov2": bluerov2, "random6x10": random_geometry}


def axis_maxima(p: AllocationProblem) -> np.ndarray:
    """max over the box of each wrench component |K_i f|."""
    return np.maximum(
        np.maximum(p.K * p.f_max, p.K * p.f_min).sum(axis=1), -np.minimum(p.K * p.f_max, p.K * p.f_min).sum(axis=1)
    )


def inside_taus(p: AllocationProblem, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(p.f_min, p.f_max, (count, p.n)) @ p.K.T


def outside_taus(p: AllocationProblem, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    signs = rng.choice([-1.0, 1.0], (count, 6))
    return 3.0 * axis_maxima(p) * signs * rng.uniform(0.7, 1.0, (count, 6))


def smooth_taus(p: AllocationProblem, steps: int = 400, amplitude: float = 0.6) -> np.ndarray:
    """A smooth wrench trajectory at 100 Hz (sum of sinusoids), partly saturating."""
    rng = np.random.default_rng(3)
    t = np.arange(steps) * 0.01
    phase = rng.uniform(0, 2 * np.pi, (6, 3))
    freq = rng.uniform(0.05, 0.5, (6, 3))
    base = np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None]).mean(axis=2)
    return amplitude * axis_maxima(p) * base


def in_box(p: AllocationProblem, f: np.ndarray) -> bool:
    return bool(np.all(f >= p.f_min) and np.all(f <= p.f_max))


def min_norm_solution(p: AllocationProblem, tau: np.ndarray) -> np.ndarray:
    """min 1/2 f^T H f s.t. K f = tau, from its KKT system (independent of the allocator)."""
    n = p.n
    kkt = np.block([[p.H, p.K.T], [p.K, np.zeros((6, 6))]])
    return np.linalg.solve(kkt, np.concatenate([np.zeros(n), tau]))[:n]


def hard_equality_solution(p: AllocationProblem, tau: np.ndarray) -> np.ndarray:
    """Problem (5): min 1/2 f^T H f s.t. K f = tau, box  (quadprog, exact active set)."""
    n = p.n
    C = np.hstack([p.K.T, np.eye(n), -np.eye(n)])
    b = np.concatenate([tau, p.f_min, -p.f_max])
    return quadprog.solve_qp(np.array(p.H), np.zeros(n), C, b, 6)[0]


# --------------------------------------------------------------------------- registry, options


def test_registered_with_families_and_reference_is_not():
    registry = specs()
    families = {
        "pinv": "pseudoinverse",
        "pinv-scaled": "pseudoinverse",
        "pinv-redistributed": "pseudoinverse",
        "wls": "active-set",
        "admm": "admm",
        "admm-box": "admm",
    }
    for name, family in families.items():
        assert registry[name].family == family
        assert registry[name].backend is None
    assert not any("reference" in name for name in registry)


@pytest.mark.parametrize("name", CLASSIC)
def test_unknown_option_names_valid_options(name):
    with pytest.raises(AllocatorError) as err:
        make_allocator(name, bluerov2(), bogus_option=1)
    message = str(err.value)
    assert "bogus_option" in message
    for option in specs()[name].options:
        assert option in message
    if not specs()[name].options:
        assert "none" in message


@pytest.mark.parametrize(
    "name, options",
    [
        ("admm", {"rho1": -1.0}),
        ("admm", {"rho2": 0.0}),
        ("admm", {"max_iterations": 0}),
        ("admm", {"warm_start": "yes"}),
        ("admm", {"rho1": float("nan")}),
        ("admm-box", {"alpha": 2.0}),
        ("admm-box", {"rho": "big"}),
        ("admm-box", {"rho": -3.0}),
        ("admm-box", {"max_iterations": 2.5}),
        ("admm-box", {"check_interval": 0}),
        ("admm-box", {"polish": 1}),
        ("wls", {"max_iterations": -1}),
        ("wls", {"warm_start": None}),
    ],
)
def test_bad_option_values_raise(name, options):
    with pytest.raises(AllocatorError):
        make_allocator(name, bluerov2(), **options)


@pytest.mark.parametrize(
    "cls", [PseudoinverseAllocator, ScaledPseudoinverseAllocator, RedistributedPseudoinverseAllocator, WLSAllocator]
)
def test_exact_methods_take_preset_names_only(cls):
    cls(bluerov2(), tolerance="high")
    for bad in ("ultra", 1e-6):
        with pytest.raises(AllocatorError):
            cls(bluerov2(), tolerance=bad)


@pytest.mark.parametrize("cls", [ADMMAllocator, BoxADMMAllocator])
def test_admm_tolerance_preset_or_float(cls):
    p = bluerov2()
    assert cls(p, tolerance=1e-5).tolerance == 1e-5
    for bad in ("ultra", -1e-3, 0.0, True):
        with pytest.raises(AllocatorError):
            cls(p, tolerance=bad)


def test_admm_presets_map_to_documented_settings():
    p = bluerov2()
    expected = {"default": (1e-4, 20), "low": (1e-3, 20), "mid": (1e-6, 2000), "high": (1e-9, 20000)}
    for preset, (tol, cap) in expected.items():
        a = make_allocator("admm", p, tolerance=preset)
        assert (a.step_tolerance, a.max_iterations) == (tol, cap)
    a = ADMMAllocator(p, tolerance=1e-5)
    assert (a.step_tolerance, a.max_iterations) == (1e-5, 20)
    assert make_allocator("admm", p, tolerance="high", max_iterations=7).max_iterations == 7
    box = {preset: make_allocator("admm-box", p, tolerance=preset).eps for preset in ("default", "low", "mid", "high")}
    assert box == {"default": 1e-6, "low": 1e-3, "mid": 1e-6, "high": 1e-9}


# --------------------------------------------------------------------------- common contract


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("name", CLASSIC)
def test_contract_fresh_thrust_in_box_and_reset(geometry, name):
    p = GEOMETRIES[geometry]()
    taus = np.vstack([inside_taus(p, 10, 1), outside_taus(p, 10, 2)])
    a = make_allocator(name, p)
    results = []
    for tau in taus:
        r = a.solve(tau)
        assert r.thrust.shape == (p.n,) and np.all(np.isfinite(r.thrust))
        assert in_box(p, r.thrust)
        assert r.status in ("solved", "max_iterations")
        results.append(r.thrust)
        r.thrust[:] = 1e6  # the caller owns the array
    assert in_box(p, a.solve(taus[0]).thrust)
    a.reset()
    fresh = make_allocator(name, p)
    np.testing.assert_array_equal(a.solve(taus[3]).thrust, fresh.solve(taus[3]).thrust)


# --------------------------------------------------------------------------- pseudoinverse


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_pinv_is_weighted_minimum_norm_solution(geometry):
    p = GEOMETRIES[geometry]()
    a = PseudoinverseAllocator(p)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(50):
        tau = rng.normal(size=6) * 0.05 * axis_maxima(p)
        f_star = min_norm_solution(p, tau)
        if not in_box(p, f_star):
            continue
        f = a.solve(tau).thrust
        np.testing.assert_allclose(f, f_star, rtol=0, atol=1e-9)
        np.testing.assert_allclose(p.K @ f, tau, rtol=0, atol=1e-9)
        checked += 1
    assert checked >= 20
    tau = outside_taus(p, 1, 5)[0]  # saturated: clip of the same solution
    np.testing.assert_allclose(a.solve(tau).thrust, np.clip(min_norm_solution(p, tau), p.f_min, p.f_max), atol=1e-8)


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_pinv_scaled_is_largest_fitting_multiple(geometry):
    p = GEOMETRIES[geometry]()
    a = ScaledPseudoinverseAllocator(p)
    for tau in np.vstack([inside_taus(p, 20, 3), outside_taus(p, 20, 4)]):
        f0 = min_norm_solution(p, tau)
        f = a.solve(tau).thrust
        assert in_box(p, f)
        s = float(f @ f0 / (f0 @ f0))
        assert 0.0 <= s <= 1.0 + 1e-12
        np.testing.assert_allclose(f, s * f0, rtol=0, atol=1e-9 * np.abs(f0).max())
        if s < 1.0 - 1e-9:  # largest: some thruster sits on a bound
            gap = np.minimum(p.f_max - f, f - p.f_min)
            assert gap.min() <= 1e-9 * (p.f_max - p.f_min).max()
        else:
            assert in_box(p, f0)


@pytest.mark.parametrize("utilisation", [1.0 + 1e-9, 1.05, 1.3, 4.0])
def test_pinv_scaled_scales_exactly_to_the_first_bound(utilisation):
    p = bluerov2()
    tau0 = inside_taus(p, 1, 13)[0]
    f0 = min_norm_solution(p, tau0)
    u0 = np.max(np.where(f0 > 0, f0 / p.f_max, f0 / p.f_min))
    tau = tau0 * utilisation / u0  # pinv utilisation exactly as given
    f = ScaledPseudoinverseAllocator(p).solve(tau).thrust
    np.testing.assert_allclose(f, f0 * utilisation / u0 / utilisation, rtol=0, atol=1e-9)
    np.testing.assert_allclose(p.K @ f, tau / utilisation, rtol=0, atol=1e-8)


def test_pinv_redistributed_reaches_tau_where_clipping_does_not():
    p = bluerov2()
    # a demand whose minimum-norm solution overdrives exactly one thruster (T1) a little
    e1 = np.zeros(8)
    e1[0] = 1.0
    direction = min_norm_solution(p, p.K @ e1)
    base = np.array([20.0, -10.0, 15.0, 5.0, 10.0, -5.0, 12.0, 8.0])
    f0 = min_norm_solution(p, p.K @ base)
    t = (70.0 - f0[0]) / direction[0]
    tau = p.K @ (base + t * e1)
    f_mn = min_norm_solution(p, tau)
    assert f_mn[0] > 65.0 and np.sum((f_mn > 65.0) | (f_mn < -45.0)) == 1
    clipped = PseudoinverseAllocator(p).solve(tau).thrust
    assert np.linalg.norm(p.K @ clipped - tau) > 1.0
    r = RedistributedPseudoinverseAllocator(p).solve(tau)
    assert r.thrust[0] == 65.0
    assert in_box(p, r.thrust)
    np.testing.assert_allclose(p.K @ r.thrust, tau, rtol=0, atol=1e-9)
    assert r.iterations == 2
    # unsaturated: identical to pinv in one pass
    tau_small = 0.02 * tau
    r_small = RedistributedPseudoinverseAllocator(p).solve(tau_small)
    assert r_small.iterations == 1
    np.testing.assert_allclose(r_small.thrust, PseudoinverseAllocator(p).solve(tau_small).thrust, atol=1e-12)


def test_pinv_redistributed_with_coupled_weights():
    """Non-diagonal H: the re-solve must respect the H_FS coupling (checked against a QP)."""
    p = random_geometry()
    a = RedistributedPseudoinverseAllocator(p)
    checked = 0
    for tau in inside_taus(p, 80, 11):  # mostly 0-3 saturated thrusters
        r = a.solve(tau)
        f = r.thrust
        held = (f == p.f_min) | (f == p.f_max)
        if not held.any() or held.all():
            continue
        # the free part must be the H-weighted minimum-norm completion with the held part fixed
        free = ~held
        n_f = int(free.sum())
        kkt = np.block([[p.H[np.ix_(free, free)], p.K[:, free].T], [p.K[:, free], np.zeros((6, 6))]])
        if np.linalg.matrix_rank(p.K[:, free]) < 6:
            continue
        rhs = np.concatenate([-p.H[np.ix_(free, held)] @ f[held], tau - p.K[:, held] @ f[held]])
        expected = np.linalg.solve(kkt, rhs)[:n_f]
        np.testing.assert_allclose(f[free], expected, atol=1e-8)
        checked += 1
    assert checked >= 20


# --------------------------------------------------------------------------- exact methods


def _demands(p: AllocationProblem) -> dict[str, np.ndarray]:
    return {"inside": inside_taus(p, 40, 21), "outside": outside_taus(p, 40, 22)}


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("region", ["inside", "outside"])
def test_reference_satisfies_kkt_and_agrees_with_quadprog(geometry, region):
    p = GEOMETRIES[geometry]()
    taus = _demands(p)[region]
    F = exact_solutions(p, taus)
    for tau, f in zip(taus, F):
        assert in_box(p, f)
        assert kkt_residual(p, tau, f) < 1e-10
        np.testing.assert_allclose(solve_exact(p, tau), f, rtol=0, atol=1e-9)
        C = np.hstack([np.eye(p.n), -np.eye(p.n)])
        f_qp = quadprog.solve_qp(np.array(p.P), -p.q(tau), C, np.concatenate([p.f_min, -p.f_max]), 0)[0]
        np.testing.assert_allclose(f, f_qp, rtol=0, atol=1e-6)


def test_kkt_residual_detects_non_optimal_points():
    p = bluerov2()
    tau = outside_taus(p, 1, 9)[0]
    f_star = solve_exact(p, tau)
    assert kkt_residual(p, tau, f_star) < 1e-12
    assert kkt_residual(p, tau, PseudoinverseAllocator(p).solve(tau).thrust) > 1e-3
    nudged = f_star.copy()
    free = np.flatnonzero((f_star > p.f_min + 1) & (f_star < p.f_max - 1))
    if free.size:
        nudged[free[0]] += 1e-3
        assert kkt_residual(p, tau, nudged) > 1e-9
    outside = f_star.copy()
    outside[0] = p.f_max[0] + 0.5
    assert kkt_residual(p, tau, outside) >= 0.5


def test_optimality_measures():
    p = bluerov2()
    taus = np.vstack([inside_taus(p, 10, 31), outside_taus(p, 10, 32)])
    F = exact_solutions(p, taus)
    ref = optimality(p, taus, F, exact=F)
    assert np.all(ref["thrust_error"] == 0) and np.all(ref["cost_gap_rel"] == 0)
    pinv = np.array([PseudoinverseAllocator(p).solve(t).thrust for t in taus])
    o = optimality(p, taus, pinv)
    assert o["cost_gap_rel"].shape == (20,) and o["thrust_error"].shape == (20,)
    assert np.all(o["cost_gap_rel"] >= -1e-12)
    assert o["cost_gap_rel"].max() > 1e-3
    np.testing.assert_allclose(o["thrust_error"], np.abs(pinv - F).max(axis=1))
    j = int(np.argmax(o["cost_gap_rel"]))
    J = p.cost(pinv[j], taus[j])
    J_star = p.cost(F[j], taus[j])
    assert o["cost_gap_rel"][j] == pytest.approx((J - J_star) / max(1.0, abs(J_star)))


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("region", ["inside", "outside"])
@pytest.mark.parametrize(
    "name, options",
    [
        ("wls", {}),
        ("wls", {"warm_start": False}),
        ("admm-box", {}),
        ("admm-box", {"polish": False}),
    ],
)
def test_exact_allocators_match_reference(geometry, region, name, options):
    p = GEOMETRIES[geometry]()
    taus = _demands(p)[region]
    if name == "admm-box" and not options.get("polish", True):
        taus = taus[:12]  # plain ADMM is slow in numpy
    F = exact_solutions(p, taus)
    a = make_allocator(name, p, tolerance="high", **options)
    atol = 1e-6 * (p.f_max - p.f_min)
    for tau, f_star in zip(taus, F):
        r = a.solve(tau)
        assert r.status == "solved"
        assert np.all(np.abs(r.thrust - f_star) <= atol)


def test_wls_finite_termination_and_warm_start():
    p = bluerov2()
    taus = smooth_taus(p)
    warm = WLSAllocator(p)
    cold = WLSAllocator(p, warm_start=False)
    it_warm = [warm.solve(t).iterations for t in taus]
    it_cold = [cold.solve(t).iterations for t in taus]
    assert max(it_warm) < 100 and max(it_cold) < 100
    assert np.mean(it_warm) < np.mean(it_cold)
    assert np.median(it_warm) == 1
    capped = WLSAllocator(p, max_iterations=1, warm_start=False)
    r = capped.solve(outside_taus(p, 1, 3)[0])
    assert r.status == "max_iterations" and r.iterations == 1 and in_box(p, r.thrust)


def test_wls_rank_deficient_configuration():
    """A K of rank 5 (one DOF uncontrollable) is a legitimate study case: still exact."""
    p0 = bluerov2()
    K = p0.K.copy()
    K[:, 4:] = 0.0  # vertical thrusters lost
    K[:, 4] = p0.K[:, 4]  # ... except T5
    assert np.linalg.matrix_rank(K) < 6
    p = AllocationProblem(K=K, H=p0.H, tracking_weight=1000.0, f_min=p0.f_min, f_max=p0.f_max)
    a = WLSAllocator(p)
    for tau in np.vstack([inside_taus(p, 10, 41), outside_taus(p0, 10, 42)]):
        np.testing.assert_allclose(a.solve(tau).thrust, solve_exact(p, tau), atol=1e-7)
    assert in_box(p, PseudoinverseAllocator(p).solve(outside_taus(p0, 1, 43)[0]).thrust)


# --------------------------------------------------------------------------- admm-box specifics


def test_admm_box_presets_low_less_accurate_than_high():
    p = bluerov2()
    taus = np.vstack([inside_taus(p, 10, 51), outside_taus(p, 5, 52)])
    F = exact_solutions(p, taus)
    errors = {}
    for preset in ("low", "high"):
        a = make_allocator("admm-box", p, tolerance=preset, polish=False, warm_start=False)
        errors[preset] = max(np.abs(a.solve(t).thrust - f).max() for t, f in zip(taus, F))
    assert errors["high"] < 1e-6 * 110
    assert errors["low"] > 10 * errors["high"]


def test_admm_box_warm_start_reduces_iterations():
    p = bluerov2()
    taus = smooth_taus(p, steps=150, amplitude=1.0)  # ~50 % of steps saturate
    means = {}
    for polish in (True, False):
        for warm_start in (True, False):
            a = make_allocator("admm-box", p, tolerance="mid", polish=polish, warm_start=warm_start)
            means[polish, warm_start] = np.mean([a.solve(t).iterations for t in taus])
    assert means[False, True] < 0.5 * means[False, False]
    # with polishing one iteration usually identifies the active set even from a cold start
    assert means[True, True] <= means[True, False]
    assert means[True, True] < 0.1 * means[False, True]


def test_admm_box_polished_state_is_an_admm_fixed_point():
    """After a polish the warm-start state (z, u) is the exact ADMM fixed point for that tau:
    plain iterations from it terminate at once without moving."""
    p = bluerov2()
    for tau in np.vstack([inside_taus(p, 3, 63), outside_taus(p, 3, 64)]):
        a = BoxADMMAllocator(p)  # eps = 1e-6
        first = a.solve(tau)
        a.polish, a.check_interval = False, 1
        again = a.solve(tau)
        assert again.iterations == 1 and again.status == "solved"
        np.testing.assert_allclose(again.thrust, first.thrust, rtol=0, atol=1e-9)


def test_admm_box_iteration_cap():
    p = bluerov2()
    a = BoxADMMAllocator(p, polish=False, max_iterations=5, check_interval=1)
    r = a.solve(outside_taus(p, 1, 61)[0])
    assert r.status == "max_iterations" and r.iterations == 5 and in_box(p, r.thrust)


# --------------------------------------------------------------------------- the paper's admm


def test_paper_admm_matches_literal_equations():
    """The folded affine-map implementation reproduces eqs. (7)-(11) iterate by iterate."""
    p = bluerov2()
    taus = np.vstack([smooth_taus(p, steps=30), outside_taus(p, 5, 71)])
    a = ADMMAllocator(p)
    state = None
    for tau in taus:
        r = a.solve(tau)
        f, s, lam, mu, k, converged = paper_admm_literal(p, tau, state=state)
        state = (f, s, lam, mu)
        assert r.iterations == k
        assert r.status == ("solved" if converged else "max_iterations")
        np.testing.assert_allclose(r.thrust, s, rtol=0, atol=1e-8)
        fa, sa, la, ma = a.state()
        scale = 1.0 + np.abs(lam).max() + np.abs(mu).max()
        np.testing.assert_allclose(la, lam, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(ma, mu, rtol=0, atol=1e-9 * scale)


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_paper_admm_stays_in_box_and_respects_cap(geometry):
    p = GEOMETRIES[geometry]()
    taus = np.vstack([inside_taus(p, 20, 81), outside_taus(p, 20, 82), smooth_taus(p, 50)])
    for options in ({}, {"max_iterations": 3}, {"warm_start": False}, {"rho1": 10.0}):
        a = make_allocator("admm", p, **options)
        for tau in taus:
            r = a.solve(tau)
            assert in_box(p, r.thrust)
            assert 1 <= r.iterations <= a.max_iterations


@pytest.mark.parametrize("saturated", [False, True])
def test_paper_admm_converges_to_hard_equality_problem_5(saturated):
    """Attainable tau: the fixed point is the solution of (5), not of (6) -- but only after
    ~4e4 iterations (rate ~ rho1 / (2w + rho1)); 1e-8 N is reached, 20 iterations are far off."""
    p = bluerov2()
    rng = np.random.default_rng(91)
    f_true = rng.uniform(-40.0, 60.0, 8)
    if saturated:
        f_true[0] = 64.99  # (5) then holds a thruster at 65
    tau = p.K @ f_true
    f5 = hard_equality_solution(p, tau)
    assert saturated == bool(np.any(np.isclose(f5, 65.0) | np.isclose(f5, -45.0)))
    long = ADMMAllocator(p, tolerance=1e-15, max_iterations=60000, warm_start=False)
    r = long.solve(tau)
    assert in_box(p, r.thrust)
    assert np.abs(r.thrust - f5).max() < 1e-8
    assert np.linalg.norm(p.K @ r.thrust - tau) < 1e-8
    # (5) and (6) differ: the limit is not the solution of (6) ...
    f6 = solve_exact(p, tau)
    assert np.abs(f5 - f6).max() > 1e-5
    # ... and with the paper's settings (20 iterations, relative step 1e-4, cold start) the
    # answer is far from its own fixed point (5) and close to (6): the relative-step test
    # fires on the slow lambda mode (here "solved" after 4 iterations, 0.17 N from (5))
    paper = ADMMAllocator(p, warm_start=False).solve(tau)
    err5, err6 = np.abs(paper.thrust - f5).max(), np.abs(paper.thrust - f6).max()
    assert err5 > 1e-2
    assert err6 < 0.5 * err5


def test_paper_admm_on_unattainable_tau():
    """No fixed point: lambda winds up linearly while s settles on the weighted minimal
    displacement  argmin_{s in box} (Ks - tau)^T (I/rho1 + K K^T/rho2)^-1 (Ks - tau)."""
    p = bluerov2()
    taus = outside_taus(p, 3, 101)
    for tau in taus:
        f6 = solve_exact(p, tau)
        best_residual = np.linalg.norm(p.K @ f6 - tau)
        assert best_residual > 10.0  # really unattainable
        r = ADMMAllocator(p, warm_start=False).solve(tau)  # the paper's settings
        assert r.status == "max_iterations" and r.iterations == 20
        assert np.linalg.norm(p.K @ r.thrust - tau) >= best_residual * 0.99

        a = ADMMAllocator(p, tolerance=1e-300, max_iterations=20000)  # cold: fresh object
        a.solve(tau)
        lam_1 = a.state()[2]
        a.max_iterations = 1000
        r2 = a.solve(tau)
        assert r2.status == "max_iterations"
        lam_2 = a.state()[2]
        f_inf = a.state()[0]
        # linear growth of lambda: increment per iteration = rho1 (tau - K f_inf)
        np.testing.assert_allclose((lam_2 - lam_1) / 1000, tau - p.K @ f_inf, rtol=1e-4, atol=1e-6 * np.abs(tau).max())
        assert np.linalg.norm(lam_2) > np.linalg.norm(lam_1) + 1000 * 0.5 * best_residual

        s_inf = r2.thrust
        W = np.linalg.inv(np.eye(6) / a.rho1 + p.K @ p.K.T / a.rho2)
        L = np.linalg.cholesky(W)
        lsq = lsq_linear(L.T @ p.K, L.T @ tau, bounds=(p.f_min, p.f_max), method="bvls", tol=1e-14)

        def weighted(s):
            d = p.K @ s - tau
            return d @ W @ d

        assert weighted(s_inf) == pytest.approx(weighted(lsq.x), rel=1e-6)
        assert np.linalg.norm(p.K @ s_inf - tau) >= best_residual * 0.999


def test_paper_admm_warm_start_reduces_iterations():
    p = bluerov2()
    taus = smooth_taus(p, steps=300, amplitude=0.3)
    warm = make_allocator("admm", p)
    cold = make_allocator("admm", p, warm_start=False)
    it_warm = [warm.solve(t).iterations for t in taus]
    it_cold = [cold.solve(t).iterations for t in taus]
    assert np.mean(it_warm) < np.mean(it_cold)
