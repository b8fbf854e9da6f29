"""Compiled allocator kernels (allocators/kernels.py) against their numpy references, batch mode,
the fast Allocation constructor and the batched exact reference.

- compiled == reference: for every classic allocator, an instance built with the kernels and one
  built with ``ALLOCBENCH_JIT=0`` (the readable numpy ``_solve_reference``) are fed the same
  demands in the same order (warm starts carried); thrust agrees to 1e-12 (relative to the
  thrust range, or for ``admm`` to the multipliers when they are larger), iteration counts and
  statuses are equal, and the ADMM state (f, s, lambda, mu) to 1e-9 of its magnitude (lambda integrates rounding over up to 2000 iterations per step).
- solve_batch: row k is bit-identical to ``reset(); solve(taus[k])`` and does not touch the warm
  state; the lane-interleaved paper ADMM equals the row-by-row batch loop.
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
from allocbench.allocators.active_set import compiled_kernels
from allocbench.allocators.base import Allocation, new_allocation
from allocbench.allocators.reference import (KKT_ACCEPT, _reference_solutions_stepwise, kkt_residual,
                                             kkt_residuals, optimality, reference_solutions)
from test_allocators_classic import (bluerov2, inside_taus, outside_taus, random_geometry,
                                     smooth_taus)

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
    ("pinv", {}), ("pinv-scaled", {}), ("pinv-redistributed", {}),
    ("wls", {}), ("wls", {"warm_start": False}), ("wls", {"max_iterations": 2}),
    ("admm", {}), ("admm", {"tolerance": "mid"}), ("admm", {"warm_start": False}),
    ("admm", {"rho1": 10.0, "rho2": 2.0}),
    ("admm-box", {}), ("admm-box", {"tolerance": "high"}), ("admm-box", {"warm_start": False}),
    ("admm-box", {"polish": False, "tolerance": "low"}),
]


def demands(p: AllocationProblem, count: int = 30) -> np.ndarray:
    return np.vstack([smooth_taus(p, steps=count, amplitude=1.0), inside_taus(p, count, 1),
                      outside_taus(p, count // 2, 2), np.zeros((1, 6))])


def pair(monkeypatch, name: str, p: AllocationProblem, options: dict):
    compiled = make_allocator(name, p, **options)
    monkeypatch.setenv("ALLOCBENCH_JIT", "0")
    reference = make_allocator(name, p, **options)
    monkeypatch.delenv("ALLOCBENCH_JIT")
    assert compiled._kernel is not None and reference._kernel is None
    return compiled, reference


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
        scale = 1.0
        if name == "admm":      # f is a difference of terms the size of the multipliers
            scale = max(1.0, max(np.abs(x).max() for x in reference.state()[2:]) / atol * 1e-12)
        np.testing.assert_allclose(a.thrust, b.thrust, rtol=0, atol=atol * scale)
        assert (a.iterations, a.status) == (b.iterations, b.status)
        if name == "admm":      # the multipliers integrate rounding over thousands of iterations
            for x, y in zip(compiled.state(), reference.state()):
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * (1 + np.abs(y).max()))
    compiled.reset()
    reference.reset()
    np.testing.assert_allclose(compiled.solve(taus[3]).thrust, reference.solve(taus[3]).thrust,
                               rtol=0, atol=atol)


@pytest.mark.parametrize("name", ["pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm",
                                  "admm-box"])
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
@pytest.mark.parametrize("name", ["pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm",
                                  "admm-box"])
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
        np.testing.assert_array_equal(F[k], r.thrust)
        assert its[k] == (-1 if r.iterations is None else r.iterations)
        assert status[k] == r.status
    for tau in taus[:5]:                                 # the warm state was not touched
        np.testing.assert_array_equal(a.solve(tau).thrust, twin.solve(tau).thrust)
    F1, _, _ = a.solve_batch(taus[0])                   # one demand -> one row
    assert F1.shape == (1, p.n)
    with pytest.raises(ValueError):
        a.solve_batch(np.zeros((3, 5)))


def test_lane_interleaved_admm_equals_row_by_row():
    k = compiled_kernels()
    p = bluerov2()
    a = make_allocator("admm", p)
    for count in (1, 3, 33, 200):                       # fewer / more rows than lanes
        taus = np.ascontiguousarray(np.vstack([inside_taus(p, count, 7), outside_taus(p, count, 8)]))
        F1, F2 = np.empty((len(taus), 8)), np.empty((len(taus), 8))
        i1, i2 = np.empty(len(taus), np.int64), np.empty(len(taus), np.int64)
        ws0 = a._cold_ws()
        k.admm_paper_batch(ws0.copy(), ws0, a._ws_state, taus, F1, i1)
        k.admm_paper_lanes(ws0, taus, F2, i2)
        np.testing.assert_array_equal(F1, F2)
        np.testing.assert_array_equal(i1, i2)
        k.admm_paper_lanes8(ws0, taus, F2, i2)          # the 8-thruster specialisation
        np.testing.assert_array_equal(F1, F2)
        np.testing.assert_array_equal(i1, i2)
    with pytest.raises(ValueError, match="needs 8 thrusters"):
        k.admm_paper_lanes8(a._cold_ws(), np.zeros((2, 6)), np.empty((2, 7)), np.empty(2, np.int64))


def test_fast_allocation_constructor():
    f = np.arange(3.0)
    a, b = new_allocation(f, 4, "solved"), Allocation(f, 4, "solved")
    assert type(a) is Allocation and (a.thrust, a.iterations, a.status) == (b.thrust, 4, "solved")
    assert Allocation(f).iterations is None and Allocation(f).status == "solved"
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.status = "failed"
    assert not hasattr(a, "__dict__")                   # slots


def test_allocator_modules_do_not_import_numba():
    code = ("import sys; import allocbench.cli; import allocbench.allocators.registry as r; "
            "r.specs(); import allocbench.allocators.reference; "
            "bad = [m for m in sys.modules if m.startswith('allocbench.allocators.kernels')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------- exact reference

@pytest.mark.parametrize("geometry", ["bluerov2", "random8", "random6x10"])
def test_batched_reference_matches_stepwise_and_is_certified(geometry):
    p = {"random6x10": random_geometry, **GEOMETRIES}[geometry]()
    taus = np.vstack([smooth_taus(p, steps=150, amplitude=1.0), inside_taus(p, 40, 11),
                      outside_taus(p, 40, 12), np.zeros((1, 6))])
    F = reference_solutions(p, taus)
    np.testing.assert_allclose(F, _reference_solutions_stepwise(p, taus), rtol=0, atol=1e-9)
    kkt = kkt_residuals(p, taus, F)
    assert kkt.max() <= KKT_ACCEPT
    np.testing.assert_allclose(kkt, [kkt_residual(p, t, f) for t, f in zip(taus, F)],
                               rtol=1e-6, atol=1e-15)
    assert np.all(F >= p.f_min) and np.all(F <= p.f_max)


@pytest.mark.parametrize("geometry", ["bluerov2", "random6x10"])
def test_reference_does_not_depend_on_the_guess(geometry):
    p = {"random6x10": random_geometry, **GEOMETRIES}[geometry]()
    taus = np.vstack([smooth_taus(p, steps=80, amplitude=1.0), outside_taus(p, 20, 13)])
    base = reference_solutions(p, taus)
    rng = np.random.default_rng(0)
    garbage = rng.uniform(p.f_min - 20, p.f_max + 20, (len(taus), p.n))
    garbage[::7, 0] = np.nan
    guesses = {"garbage": garbage, "bounds": np.broadcast_to(p.f_max, (len(taus), p.n)),
               "wrong order": base[::-1]}
    for name in ("pinv", "admm", "wls"):
        a = make_allocator(name, p)
        guesses[name] = np.array([a.solve(t).thrust for t in taus])
    for label, G in guesses.items():
        F = reference_solutions(p, taus, guesses=G)
        np.testing.assert_allclose(F, base, rtol=0, atol=1e-9, err_msg=label)
        assert kkt_residuals(p, taus, F).max() <= KKT_ACCEPT
    pinv = guesses["pinv"]
    o1 = optimality(p, taus, pinv)
    o2 = optimality(p, taus, pinv, reference=base)
    np.testing.assert_allclose(o1["thrust_error"], o2["thrust_error"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(o1["cost_gap_rel"], o2["cost_gap_rel"], rtol=0, atol=1e-12)
    with pytest.raises(ValueError):
        reference_solutions(p, taus, guesses=pinv[:3])
    assert reference_solutions(p, np.zeros((0, 6))).shape == (0, p.n)
