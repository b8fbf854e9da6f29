"""Per-step bounds (allocators.base.StepBounds): every built-in allocator keeps its thrust in the
step's [lo, hi] (collapsed thrusters included), the exact ones agree with exact.optimality's solution
for those bounds, exact.py's own per-step solution satisfies the KKT conditions of each step,
persistent solvers forget a step's bounds, and plug-ins written as solve(tau) are recognised."""

from __future__ import annotations

import numpy as np
import pytest

import allocbench as ab
from allocbench.allocators import (
    AllocationProblem,
    StepBounds,
    accepts_bounds,
    available_allocators,
    make_allocator,
)
from allocbench.allocators.base import new_allocation
from allocbench.allocators.exact import KKT_ACCEPT, exact_solutions, kkt_residuals, optimality

HEAVY = "scenarios/bluerov2_heavy_circle.toml"
STANDARD = "scenarios/bluerov2_standard_hold.toml"
FIELDED_FRAMES = {"ardusub": "heavy", "ardusub-vectored": "standard"}  # mixers need their frame


def _random_problem() -> AllocationProblem:
    rng = np.random.default_rng(42)
    K = rng.normal(size=(6, 10))
    A = rng.normal(size=(10, 10))
    return AllocationProblem(
        K=K,
        H=np.eye(10) + 0.05 * A @ A.T,
        tracking_weight=300.0,
        f_min=-rng.uniform(10.0, 50.0, 10),
        f_max=rng.uniform(20.0, 80.0, 10),
    )


@pytest.fixture(scope="module")
def problems() -> dict[str, AllocationProblem]:
    return {
        "heavy": ab.allocation_problem(ab.load_scenario(HEAVY)),
        "standard": ab.allocation_problem(ab.load_scenario(STANDARD)),
        "random6x10": _random_problem(),
    }


def demands_and_bounds(p: AllocationProblem, N: int = 40, seed: int = 1):
    """Demands (half reachable, half far outside) and random bounds inside the box: thruster 0
    collapsed (lo == hi) on every step, every thruster collapsed on step 5 (mod N)."""
    rng = np.random.default_rng(seed)
    reach = np.maximum(p.K * p.f_max, p.K * p.f_min).sum(axis=1)
    taus = np.vstack(
        [
            rng.uniform(p.f_min, p.f_max, (N // 2, p.n)) @ p.K.T,
            3.0 * reach * rng.choice([-1.0, 1.0], (N - N // 2, 6)) * rng.uniform(0.7, 1.0, (N - N // 2, 6)),
        ]
    )
    a, b = rng.uniform(p.f_min, p.f_max, (2, N, p.n))
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    lo[:, 0] = hi[:, 0]
    lo[5 % N] = hi[5 % N]
    return taus, lo, hi


def _make(name: str, p: AllocationProblem, tolerance: str = "default"):
    try:
        return make_allocator(name, p, tolerance=tolerance)
    except ab.AllocatorError:  # exact / closed-form methods take presets only; all take "default"
        return make_allocator(name, p)


def _geometries(name: str) -> list[str]:
    frame = FIELDED_FRAMES.get(name)
    return [frame] if frame else ["heavy", "random6x10"]


ALL = [(name, g) for name in available_allocators() for g in _geometries(name)]


@pytest.mark.parametrize(("name", "geometry"), ALL, ids=[f"{n}-{g}" for n, g in ALL])
def test_every_allocator_stays_within_the_step_bounds(problems, name, geometry):
    p = problems[geometry]
    taus, lo, hi = demands_and_bounds(p, N=24)
    alloc = _make(name, p)
    assert accepts_bounds(alloc)
    for tau, l, h in zip(taus, lo, hi):
        f = alloc.solve(tau, StepBounds(l, h)).thrust
        assert f.shape == (p.n,)
        assert np.all(f >= l - 1e-6) and np.all(f <= h + 1e-6), name
        collapsed = l == h
        np.testing.assert_array_equal(f[collapsed], l[collapsed])  # a collapsed thruster's thrust is lo


# The exact allocators against exact.optimality with the same bounds, at the "high" preset. Tolerance
# 1e-6 N except where the solver is not that accurate on the plain box either (measured on these
# problems, box path): HiGHS's QP ignores the feasibility tolerances (~1e-4 N), the interior points
# reach ~1e-6 N at "high" (piqp with a collapsed thruster runs on a 1e-10 sliver, see native.py).
EXACT = {
    "wls": 1e-6,
    "admm-box": 1e-6,
    "daqp": 1e-6,
    "osqp": 1e-6,
    "proxqp": 1e-6,
    "quadprog": 1e-6,
    "qpalm": 1e-6,
    "piqp": 1e-5,
    "clarabel": 1e-5,
    "highs": 1e-3,
    "qpsolvers:daqp": 1e-6,
    "qpsolvers:quadprog": 1e-6,
    "qpsolvers:proxqp": 1e-6,
    "qpsolvers:qpalm": 1e-6,
    "qpsolvers:piqp": 1e-5,
    "qpsolvers:clarabel": 1e-5,
    "qpsolvers:highs": 1e-3,
}
# qpsolvers:osqp is left out: one cold OSQP call at "high" misses the box solution by up to 1e2 N on
# the random geometry already (it runs to its iteration cap).
EXACT_CASES = [(n, g) for n in EXACT if n in available_allocators() for g in ("heavy", "random6x10")]


@pytest.mark.parametrize(("name", "geometry"), EXACT_CASES, ids=[f"{n}-{g}" for n, g in EXACT_CASES])
def test_exact_allocators_match_the_exact_solution_for_the_step_bounds(problems, name, geometry):
    p = problems[geometry]
    taus, lo, hi = demands_and_bounds(p, N=30)
    alloc = _make(name, p, "high")
    F = np.array([alloc.solve(t, StepBounds(l, h)).thrust for t, l, h in zip(taus, lo, hi)])
    o = optimality(p, taus, F, bounds=(lo, hi))
    assert o["thrust_error"].max() <= EXACT[name]


def test_exact_solution_with_step_bounds_satisfies_kkt_and_beats_the_box_solution(problems):
    for p in (problems["heavy"], problems["random6x10"]):
        taus, lo, hi = demands_and_bounds(p, N=120, seed=4)
        F = exact_solutions(p, taus, bounds=(lo, hi))
        assert np.all(F >= lo) and np.all(F <= hi)
        assert kkt_residuals(p, taus, F, bounds=(lo, hi)).max() <= KKT_ACCEPT
        # KKT at each step by hand: g = P f + q; free thrusters g = 0, at lo g >= 0, at hi g <= 0
        g = F @ p.P.T + taus @ (-2.0 * p.tracking_weight * p.K)
        scale = np.maximum(1.0, np.abs(F).max(axis=1, keepdims=True) * np.abs(p.P).sum(axis=1).max())
        at_lo, at_hi = F - lo <= 1e-9, hi - F <= 1e-9
        free = ~(at_lo | at_hi)
        assert np.all(np.abs(g[free] / np.broadcast_to(scale, g.shape)[free]) <= 1e-11)
        assert np.all(g[at_lo & ~at_hi] >= -1e-11 * np.broadcast_to(scale, g.shape)[at_lo & ~at_hi])
        assert np.all(g[at_hi & ~at_lo] <= 1e-11 * np.broadcast_to(scale, g.shape)[at_hi & ~at_lo])
        np.testing.assert_array_equal(F[5], lo[5])
        # the exact solution is its own reference; the box's solution is outside most steps' bounds
        o = optimality(p, taus, F, bounds=(lo, hi))
        assert o["thrust_error"].max() <= 1e-12 and np.abs(o["cost_gap_rel"]).max() <= 1e-12
        assert optimality(p, taus, exact_solutions(p, taus), bounds=(lo, hi))["thrust_error"].max() > 1.0


def test_exact_optimality_rejects_bad_bounds(problems):
    p = problems["heavy"]
    taus, lo, hi = demands_and_bounds(p, N=4)
    with pytest.raises(ValueError, match=r"bounds must be \(lo, hi\) of shape \(4, 8\) each, got \(3, 8\)"):
        exact_solutions(p, taus, bounds=(lo[:3], hi))
    with pytest.raises(ValueError, match="bounds must satisfy f_min <= lo <= hi <= f_max on every step"):
        exact_solutions(p, taus, bounds=(np.tile(p.f_min - 1.0, (4, 1)), hi))


PERSISTENT = [
    n
    for n in (
        "daqp",
        "osqp",
        "proxqp",
        "piqp",
        "clarabel",
        "quadprog",
        "highs",
        "qpalm",
        "wls",
        "admm-box",
        "pinv-redistributed",
        "power-optimal",
    )
    if n in available_allocators()
]


@pytest.mark.parametrize("name", PERSISTENT)
def test_persistent_solvers_forget_a_steps_bounds(problems, name):
    """Bounds A, then B, then none on one object give what fresh objects give: to 1e-8 N, or, for
    proxqp (whose warm start moves the answer within its tolerance) 1e-6 N; power-optimal's objective
    is flat along some directions (no H), so there the objective agrees to 1e-9 relative."""
    p = problems["heavy"]
    taus, lo, hi = demands_and_bounds(p, N=8, seed=9)
    tau = taus[2]
    A, B = StepBounds(lo[1], hi[1]), StepBounds(lo[3].copy(), hi[3].copy())
    B.lo[0] = B.hi[0] = 0.0
    alloc = _make(name, p, "high")
    got = [alloc.solve(tau, A).thrust, alloc.solve(tau, B).thrust, alloc.solve(tau).thrust]
    fresh = [_make(name, p, "high").solve(tau, b).thrust for b in (A, B, None)]
    for g, f in zip(got, fresh):
        if name == "power-optimal":
            assert alloc.objective(g, tau) == pytest.approx(alloc.objective(f, tau), rel=1e-9)
        else:
            np.testing.assert_allclose(g, f, rtol=0, atol=1e-6 if name == "proxqp" else 1e-8)


def test_collapsed_step_needs_no_solver():
    p = AllocationProblem(np.eye(6)[:, :3] @ np.eye(3) + 0.0, np.eye(3), 10.0, -np.ones(3), np.ones(3))
    lo = np.array([0.25, -0.5, 1.0])
    for name in ("daqp", "quadprog", "wls", "admm", "admm-box", "pinv-scaled", "qpsolvers:quadprog"):
        if name in available_allocators():
            f = _make(name, p).solve(np.ones(6), StepBounds(lo, lo.copy())).thrust
            np.testing.assert_array_equal(f, lo)


def test_bounds_none_is_the_box(problems):
    p = problems["heavy"]
    taus, _, _ = demands_and_bounds(p, N=6)
    for name in ("pinv", "pinv-scaled", "wls", "admm", "admm-box", "daqp"):
        a, b = _make(name, p), _make(name, p)
        for tau in taus:
            np.testing.assert_array_equal(a.solve(tau).thrust, b.solve(tau, None).thrust)


def test_pinv_and_pinv_scaled_closed_forms_with_bounds(problems):
    p = problems["random6x10"]
    pinv, scaled = _make("pinv", p), _make("pinv-scaled", p)
    taus, lo, hi = demands_and_bounds(p, N=20, seed=3)
    lo[:, 0] = np.minimum(lo[:, 0], 0.0)  # thruster 0: collapsed at <= 0 ... and others random
    hi[:, 0] = lo[:, 0]
    for tau, l, h in zip(taus, lo, hi):
        f0 = pinv.T @ tau
        np.testing.assert_allclose(pinv.solve(tau, StepBounds(l, h)).thrust, np.clip(f0, l, h), rtol=0, atol=1e-12)
        # pinv-scaled: s = largest in [0, 1] with s f0 inside [l, h] for the thrusters whose [l, h] holds 0
        zero = (l <= 0) & (h >= 0)
        s = 1.0
        for i in np.flatnonzero(zero & (f0 != 0)):
            bound = h[i] if f0[i] > 0 else l[i]
            s = min(s, bound / f0[i]) if bound != 0 else 0.0
        np.testing.assert_allclose(scaled.solve(tau, StepBounds(l, h)).thrust, np.clip(s * f0, l, h), atol=1e-9)


def test_accepts_bounds_reads_the_signature_once_per_class():
    class Old:
        name = "old"

        def __init__(self, problem):
            pass

        def solve(self, tau):
            return new_allocation(np.zeros(3), None, "solved")

        def reset(self):
            pass

    class New(Old):
        def solve(self, tau, bounds=None):
            return new_allocation(np.zeros(3), None, "solved")

    class Positional(Old):
        def solve(self, tau, step):
            return new_allocation(np.zeros(3), None, "solved")

    assert not accepts_bounds(Old(None))
    assert accepts_bounds(New(None)) and accepts_bounds(Positional(None))
    assert not accepts_bounds(Old(None))  # cached answer, same verdict


def test_thruster_models_are_validated():
    K, H, lo, hi = np.eye(6)[:, :2], np.eye(2), -np.ones(2), np.ones(2)
    assert AllocationProblem(K, H, 1.0, lo, hi).thruster_models == ()
    assert AllocationProblem(K, H, 1.0, lo, hi, thruster_models=["t200", "ideal"]).thruster_models == ("t200", "ideal")
    with pytest.raises(ValueError, match=r"^thruster_models must be \(\) or have one entry per thruster \(2\); got 1$"):
        AllocationProblem(K, H, 1.0, lo, hi, thruster_models=("t200",))
    with pytest.raises(ValueError, match=r"^thruster_models\[1\] must be one of ideal, t200; got 'T200'$"):
        AllocationProblem(K, H, 1.0, lo, hi, thruster_models=("ideal", "T200"))


def test_allocation_pwm_defaults_to_none():
    a = new_allocation(np.zeros(2), 3, "solved")
    assert a.pwm is None and a.iterations == 3
    b = new_allocation(np.zeros(2), None, "solved", np.full(2, 1500.0))
    assert b.pwm is not None and b.pwm.tolist() == [1500.0, 1500.0]
    assert StepBounds(np.zeros(2), np.ones(2)).voltage != StepBounds(np.zeros(2), np.ones(2)).voltage  # NaN
