"""Compiled allocator kernels (allocators/compiled_tables.py, compiled_admm.py) against their numpy
references, batch mode, the fast Allocation constructor and the batched exact reference.

- compiled == reference: for every classic allocator, an instance built with the kernels and one
  built with ``ALLOCBENCH_JIT=0`` (the readable numpy ``_solve_numpy``) are fed the same
  demands in the same order (warm starts carried); thrust agrees to 1e-12 (relative to the
  thrust range, or for ``admm`` to the multipliers when they are larger), iteration counts and
  statuses are equal, and the ADMM state (f, s, lambda, mu) to 1e-9 of its magnitude (lambda
  integrates rounding over up to 2000 iterations per step).
- solve_batch: row k is bit-identical to ``reset(); solve(taus[k])`` (for ``admm``, whose batch
  kernel rearranges the iteration, equal to the same tolerance as above with the same iteration
  counts) and does not touch the warm state.
- reference: the batched certify-then-fallback path agrees with the step-by-step one, certifies
  every step to KKT_ACCEPT, and does not depend on the guess (allocator answers, garbage, NaN).
No timing is asserted anywhere (benchmarks/bench_allocators.py measures).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from allocbench.allocators import AllocationProblem, make_allocator
from allocbench.allocators._common import compiled_kernels
from allocbench.allocators.base import Allocation, new_allocation
from allocbench.allocators.exact import (
    KKT_ACCEPT,
    _exact_solutions_stepwise,
    exact_solutions,
    kkt_residual,
    kkt_residuals,
    optimality,
)
from test_allocators_classic import bluerov2, inside_taus, outside_taus, random_geometry, smooth_taus

pytestmark = pytest.mark.skipif(compiled_kernels() is None, reason="numba kernels unavailable")


def random8() -> AllocationProblem:
    """6 x 8, non-diagonal H, asymmetric bounds, one thruster whose box excludes 0."""
    rng = np.random.default_rng(5)
    K = rng.normal(size=(6, 8))
    A = rng.normal(size=(8, 8))
    H = np.eye(8) + 0.05 * A @ A.T
    f_min = -rng.uniform(10.0, 50.0, 8)
    f_max = rng.uniform(20.0, 80.0, 8)
    f_min[3], f_max[3] = 2.0, 30.0
    return AllocationProblem(K=K, H=H, tracking_weight=300.0, f_min=f_min, f_max=f_max)


GEOMETRIES = {"bluerov2": bluerov2, "random8": random8}

CASES = [
    ("pinv", {}),
    ("pinv-scaled", {}),
    ("pinv-redistributed", {}),
    ("wls", {}),
    ("wls", {"warm_start": False}),
    ("wls", {"max_iterations": 2}),
    ("admm", {}),
    ("admm", {"tolerance": "mid"}),
    ("admm", {"warm_start": False}),
    ("admm", {"rho1": 10.0, "rho2": 2.0}),
    ("admm-box", {}),
    ("admm-box", {"tolerance": "high"}),
    ("admm-box", {"warm_start": False}),
    ("admm-box", {"polish": False, "tolerance": "low"}),
]


def demands(p: AllocationProblem, count: int = 30) -> np.ndarray:
    return np.vstack(
        [
            smooth_taus(p, steps=count, amplitude=1.0),
            inside_taus(p, count, 1),
            outside_taus(p, count // 2, 2),
            np.zeros((1, 6)),
        ]
    )


def pair(monkeypatch, name: str, p: AllocationProblem, options: dict):
    compiled = make_allocator(name, p, **options)
    monkeypatch.setenv("ALLOCBENCH_JIT", "0")
    reference = make_allocator(name, p, **options)
    monkeypatch.delenv("ALLOCBENCH_JIT")
    assert compiled._kernel is not None and reference._kernel is None
    return compiled, reference


def thrust_atol(p: AllocationProblem, name: str, solved_by) -> float:
    """1e-12 of the thrust range; for ``admm`` of the multipliers of `solved_by` (the allocator
    that just solved) when they are larger: its f is a difference of terms of their size."""
    atol = 1e-12 * float(np.max(p.f_max - p.f_min))
    if name == "admm":
        atol = max(atol, 1e-12 * max(np.abs(x).max() for x in solved_by.state()[2:]))
    return atol


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("name, options", CASES)
def test_compiled_equals_reference(monkeypatch, geometry, name, options):
    p = GEOMETRIES[geometry]()
    compiled, reference = pair(monkeypatch, name, p, options)
    atol = 1e-12 * float(np.max(p.f_max - p.f_min))
    taus = demands(p, 12 if options.get("polish") is False else 30)
    for tau in taus:
        a, b = compiled.solve(tau), reference.solve(tau)
        assert isinstance(a, Allocation) and a.thrust.shape == (p.n,)
        np.testing.assert_allclose(a.thrust, b.thrust, rtol=0, atol=thrust_atol(p, name, reference))
        assert (a.iterations, a.status) == (b.iterations, b.status)
        if name == "admm":  # the multipliers integrate rounding over thousands of iterations
            for x, y in zip(compiled.state(), reference.state()):
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * (1 + np.abs(y).max()))
    compiled.reset()
    reference.reset()
    np.testing.assert_allclose(compiled.solve(taus[3]).thrust, reference.solve(taus[3]).thrust, rtol=0, atol=atol)


def random_n(n: int) -> AllocationProblem:
    """6 x n (n < 6: rank n, as a vehicle that lost thrusters), non-diagonal H, asymmetric bounds."""
    rng = np.random.default_rng(100 + n)
    K = rng.normal(size=(6, n))
    A = rng.normal(size=(n, n))
    f_min, f_max = -rng.uniform(10, 50, n), rng.uniform(20, 80, n)
    return AllocationProblem(K=K, H=np.eye(n) + 0.05 * A @ A.T, tracking_weight=300.0, f_min=f_min, f_max=f_max)


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8, 9])
def test_every_admm_build_equals_the_reference_and_the_any_n_build(monkeypatch, n):
    """admm_paper runs a build compiled for n = 4..8 thrusters, else the build for any n: each equals the
    numpy reference (iterations and status exactly), and the fixed-n builds equal the any-n build."""
    from numba import njit

    from allocbench.allocators import compiled_admm

    any_n = njit(lambda ws, tau, out: compiled_admm._paper_any(ws, tau, out))  # the build has no Python wrapper
    p = random_n(n)
    compiled, reference = pair(monkeypatch, "admm", p, {})
    ws_any = compiled._ws.copy()
    out = np.empty(n)
    for tau in demands(p):
        a, b = compiled.solve(tau), reference.solve(tau)
        np.testing.assert_allclose(a.thrust, b.thrust, rtol=0, atol=thrust_atol(p, "admm", reference))
        assert (a.iterations, a.status) == (b.iterations, b.status)
        count = any_n(ws_any, np.ascontiguousarray(tau, dtype=float), out)
        assert abs(count) == a.iterations
        np.testing.assert_allclose(out, a.thrust, rtol=0, atol=1e-12 * float(np.max(p.f_max - p.f_min)))


@pytest.mark.parametrize("name", ["pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm", "admm-box"])
def test_tau_types_are_converted_not_recompiled(name):
    p = bluerov2()
    tau = outside_taus(p, 1, 3)[0]
    expected = make_allocator(name, p).solve(tau).thrust
    wide = np.zeros((6, 2))
    wide[:, 0] = tau
    readonly = tau.copy()
    readonly.setflags(write=False)
    for variant in (list(tau), wide[:, 0], readonly, np.round(tau).astype(int) * 0 + tau):
        np.testing.assert_array_equal(make_allocator(name, p).solve(variant).thrust, expected)
    with pytest.raises(ValueError):
        make_allocator(name, p).solve(np.zeros(5))


def test_mirrored_options_reach_the_kernel():
    p = bluerov2()
    tau = outside_taus(p, 1, 4)[0]
    a = make_allocator("admm", p, tolerance=1e-300, max_iterations=50, warm_start=False)
    assert a.solve(tau).iterations == 50
    a.max_iterations = 7
    assert a.solve(tau).iterations == 7
    b = make_allocator("admm-box", p, polish=True)
    b.polish, b.check_interval, b.max_iterations = False, 1, 3
    r = b.solve(tau)
    assert (r.iterations, r.status) == (3, "max_iterations")
    w = make_allocator("wls", p, warm_start=False)
    w.max_iterations = 1
    assert w.solve(tau).iterations == 1


@pytest.mark.parametrize("geometry", ["bluerov2", "random8", "random6x10"])
@pytest.mark.parametrize("name", ["pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm", "admm-box"])
def test_solve_batch_is_cold_per_call_and_leaves_state(geometry, name):
    p = {"random6x10": random_geometry, **GEOMETRIES}[geometry]()
    taus = demands(p, 12)
    a = make_allocator(name, p)
    twin = make_allocator(name, p)
    warm = smooth_taus(p, steps=5, amplitude=1.0)
    for tau in warm:
        a.solve(tau)
        twin.solve(tau)
    F, its, status = a.solve_batch(taus)
    F2, its2, status2 = a.solve_batch(taus, threads=2)
    assert F.shape == (len(taus), p.n) and its.shape == status.shape == (len(taus),)
    np.testing.assert_array_equal(F, F2)
    np.testing.assert_array_equal(its, its2)
    np.testing.assert_array_equal(status, status2)
    cold = make_allocator(name, p)
    for k, tau in enumerate(taus):
        cold.reset()
        r = cold.solve(tau)
        if name == "admm":  # admm_paper_lanes: the same iteration rearranged (rounding)
            np.testing.assert_allclose(F[k], r.thrust, rtol=0, atol=thrust_atol(p, name, cold))
        else:  # the batch loop calls the same per-call kernel: exact
            np.testing.assert_array_equal(F[k], r.thrust)
        assert its[k] == (-1 if r.iterations is None else r.iterations)
        assert status[k] == r.status
    for tau in taus[:5]:  # the warm state was not touched
        np.testing.assert_array_equal(a.solve(tau).thrust, twin.solve(tau).thrust)
    F1, _, _ = a.solve_batch(taus[0])  # one demand -> one row
    assert F1.shape == (1, p.n)
    with pytest.raises(ValueError):
        a.solve_batch(np.zeros((3, 5)))


@pytest.mark.parametrize("geometry", ["bluerov2", "random8", "random6x10"])
@pytest.mark.parametrize("options", [{}, {"tolerance": "mid"}, {"rho1": 10.0, "rho2": 2.0}])
def test_lane_admm_equals_the_per_call_kernel_and_the_numpy_reference(monkeypatch, geometry, options):
    """admm_paper_lanes (u = K^T lambda carried, first iteration in closed form, fused
    multiply-adds) against cold per-call solves of the compiled kernel and of the numpy
    implementation: thrust to 1e-12 of the scale, equal iteration counts and statuses; fewer and
    more demands than lanes; the 8-thruster specialisation gives the same answers to that tolerance
    and the same iteration counts."""
    p = {"random6x10": random_geometry, **GEOMETRIES}[geometry]()
    compiled, reference = pair(monkeypatch, "admm", p, options)
    for count in (1, 3, 40):
        taus = np.vstack([inside_taus(p, count, 7), outside_taus(p, count, 8)])
        F, its, status = compiled.solve_batch(taus)
        for k, tau in enumerate(taus):
            for a in (compiled, reference):
                a.reset()
                r = a.solve(tau)
                np.testing.assert_allclose(F[k], r.thrust, rtol=0, atol=thrust_atol(p, "admm", a))
                assert (its[k], status[k]) == (r.iterations, r.status)
    if p.n == 8:
        kern, taus = compiled_kernels(), np.ascontiguousarray(outside_taus(p, 70, 9))
        F1, F2 = np.empty((70, 8)), np.empty((70, 8))
        i1, i2 = np.empty(70, np.int64), np.empty(70, np.int64)
        kern.admm_paper_lanes(compiled._batch_ws, taus, F1, i1)
        kern.admm_paper_lanes8(compiled._batch_ws, taus, F2, i2)
        # two compilations with multiply-adds allowed to fuse (the unrolled one may fuse others): thrust to
        # 1e-12 of the scale as above (multipliers of the last outside demand solved); equal iteration counts
        np.testing.assert_allclose(F1, F2, rtol=0, atol=thrust_atol(p, "admm", compiled))
        np.testing.assert_array_equal(i1, i2)


def test_lane_admm_edge_cases_match_the_per_call_kernel():
    """Zero demand (solved at iteration 1), a NaN demand (NaN thrust, cap), an iteration cap of 1
    and a changed tolerance: the batch rows equal the per-call answers; the wrong thruster count
    for the specialisation is refused."""
    p = bluerov2()
    taus = np.vstack([np.zeros(6), np.full(6, np.nan), outside_taus(p, 3, 4)])
    for changes in ({}, {"max_iterations": 1}, {"max_iterations": 2}, {"step_tolerance": 0.3}):
        a = make_allocator("admm", p)
        for key, value in changes.items():
            setattr(a, key, value)
        F, its, status = a.solve_batch(taus)
        for k, tau in enumerate(taus):
            a.reset()
            r = a.solve(tau)
            np.testing.assert_allclose(F[k], r.thrust, rtol=0, atol=thrust_atol(p, "admm", a))
            assert (its[k], status[k]) == (r.iterations, r.status), (changes, k)
        assert (its[0], status[0]) == (1, "solved") and np.all(F[0] == 0.0)
        assert np.isnan(F[1]).all() and status[1] == "max_iterations"
    with pytest.raises(ValueError, match="needs 8 thrusters"):
        compiled_kernels().admm_paper_lanes8(a._batch_ws, np.zeros((2, 6)), np.empty((2, 7)), np.empty(2, np.int64))


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize(
    "options, changes",
    [
        ({}, {}),
        ({"polish": False, "tolerance": "low"}, {}),
        ({"check_interval": 1}, {}),
        ({"tolerance": "high"}, {"max_iterations": 3}),
        ({}, {"polish": False, "check_interval": 7}),
    ],
)
def test_lane_admm_box_is_bit_identical_to_the_per_call_kernel(geometry, options, changes):
    """admm_box_batch (32 lanes, polish per lane) on fewer and more demands than lanes, with a zero
    and a NaN demand, options set at construction and changed afterwards: every row equals a cold
    per-call solve bit for bit, with the same iteration count and status."""
    p = GEOMETRIES[geometry]()
    a = make_allocator("admm-box", p, **options)
    for key, value in changes.items():
        setattr(a, key, value)
    for taus in (
        inside_taus(p, 2, 3),
        np.vstack([np.zeros(6), np.full(6, np.nan), inside_taus(p, 30, 5), outside_taus(p, 30, 6)]),
    ):
        F, its, status = a.solve_batch(taus)
        for k, tau in enumerate(taus):
            a.reset()
            r = a.solve(tau)
            # the same operations in the same order, no reassociation or fused multiply-add (IEEE: the
            # same bits on any vector width): exact is the contract
            np.testing.assert_array_equal(F[k], r.thrust)
            assert (its[k], status[k]) == (r.iterations, r.status)


def test_fast_allocation_constructor():
    f = np.arange(3.0)
    a, b = new_allocation(f, 4, "solved"), Allocation(f, 4, "solved")
    assert type(a) is Allocation and (a.thrust, a.iterations, a.status) == (b.thrust, 4, "solved")
    assert Allocation(f).iterations is None and Allocation(f).status == "solved"
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.status = "failed"
    assert not hasattr(a, "__dict__")  # slots


def test_allocator_modules_do_not_import_numba():
    code = (
        "import sys; import allocbench.cli; import allocbench.allocators.registry as r; "
        "r.specs(); import allocbench.allocators.exact; "
        "bad = [m for m in sys.modules if m.startswith('allocbench.allocators.compiled_')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------- exact reference


@pytest.mark.parametrize("geometry", ["bluerov2", "random8", "random6x10"])
def test_batched_reference_matches_stepwise_and_is_certified(geometry):
    p = {"random6x10": random_geometry, **GEOMETRIES}[geometry]()
    taus = np.vstack(
        [smooth_taus(p, steps=150, amplitude=1.0), inside_taus(p, 40, 11), outside_taus(p, 40, 12), np.zeros((1, 6))]
    )
    F = exact_solutions(p, taus)
    np.testing.assert_allclose(F, _exact_solutions_stepwise(p, taus), rtol=0, atol=1e-9)
    kkt = kkt_residuals(p, taus, F)
    assert kkt.max() <= KKT_ACCEPT
    np.testing.assert_allclose(kkt, [kkt_residual(p, t, f) for t, f in zip(taus, F)], rtol=1e-6, atol=1e-15)
    assert np.all(F >= p.f_min) and np.all(F <= p.f_max)


@pytest.mark.parametrize("geometry", ["bluerov2", "random6x10"])
def test_reference_does_not_depend_on_the_guess(geometry):
    p = {"random6x10": random_geometry, **GEOMETRIES}[geometry]()
    taus = np.vstack([smooth_taus(p, steps=80, amplitude=1.0), outside_taus(p, 20, 13)])
    base = exact_solutions(p, taus)
    rng = np.random.default_rng(0)
    garbage = rng.uniform(p.f_min - 20, p.f_max + 20, (len(taus), p.n))
    garbage[::7, 0] = np.nan
    guesses = {"garbage": garbage, "bounds": np.broadcast_to(p.f_max, (len(taus), p.n)), "wrong order": base[::-1]}
    for name in ("pinv", "admm", "wls"):
        a = make_allocator(name, p)
        guesses[name] = np.array([a.solve(t).thrust for t in taus])
    for label, G in guesses.items():
        F = exact_solutions(p, taus, guesses=G)
        np.testing.assert_allclose(F, base, rtol=0, atol=1e-9, err_msg=label)
        assert kkt_residuals(p, taus, F).max() <= KKT_ACCEPT
    pinv = guesses["pinv"]
    o1 = optimality(p, taus, pinv)
    o2 = optimality(p, taus, pinv, exact=base)
    np.testing.assert_allclose(o1["thrust_error"], o2["thrust_error"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(o1["cost_gap_rel"], o2["cost_gap_rel"], rtol=0, atol=1e-12)
    with pytest.raises(ValueError):
        exact_solutions(p, taus, guesses=pinv[:3])
    assert exact_solutions(p, np.zeros((0, 6))).shape == (0, p.n)
