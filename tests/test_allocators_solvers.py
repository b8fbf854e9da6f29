"""QP-solver allocators: native persistent objects and qpsolvers:<solver>, against the reference.

Problems: the BlueROV2 Heavy (6x8, bounds [-45, 65] N, H = I, w = 1000) and a random
full-rank 6x10 geometry with asymmetric bounds. Tau sequences are smooth (so warm starts
carry over), 60 steps, either attainable by construction ("inside": tau = K f with f well
inside the box) or far outside the attainable set ("outside": 3x the per-axis maxima).
No timing asserts.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from allocbench.allocators import STATUSES, AllocationProblem, AllocatorError, make_allocator
from allocbench.allocators.exact import solve_exact
from allocbench.allocators.registry import availability, specs
from allocbench.allocators.settings import BoxFinish, solver_settings

qpsolvers = pytest.importorskip("qpsolvers")

pytestmark = pytest.mark.filterwarnings(
    # qpsolvers warns when a solver stops short of its tolerance (expected at "high", below)
    "ignore:OSQP exited with status",
    "ignore:Clarabel.rs terminated with status",
)

SRC = Path(__file__).resolve().parents[1] / "src"

NATIVE = ("daqp", "osqp", "proxqp", "piqp", "clarabel", "quadprog", "highs", "qpalm")
NATIVE_BACKENDS = {
    "daqp": "daqp",
    "osqp": "osqp",
    "proxqp": "proxsuite",
    "piqp": "piqp",
    "clarabel": "clarabel",
    "quadprog": "quadprog",
    "highs": "highspy",
    "qpalm": "qpalm",
}
QPSOLVERS = tuple(f"qpsolvers:{s}" for s in qpsolvers.available_solvers)
ALL = NATIVE + QPSOLVERS
ITERATIVE = ("osqp", "proxqp", "piqp", "clarabel", "qpalm")

# Every solver sees (P, q) scaled by AllocationProblem.solver_scale = 1/(2w), so that the
# objective is of the order of the squared wrench residual and qpbenchmark's absolute "high"
# tolerance (1e-9, relative 0) is within float64 resolution (unscaled, |J| reaches 1e7..1e9 and
# the duality gap stalls at ~1e-8). Two exceptions remain, asserted as they are:
# - QPALM through qpsolvers: on demands far outside the attainable set it still reports
#   found=False on some steps at "high" (the qpsolvers allocator then returns "failed" and holds
#   the previous thrust); every other step is accurate, and at "mid" every step is.
# - HiGHS ignores its feasibility tolerances for QPs (HiGHS #996): its active-set answer is
#   accurate to about 1e-5 (f_max - f_min) on the scaled problem (1e-7 N unscaled), not 1e-6.
HIGH_GAP_FLOOR = {"qpsolvers:qpalm"}
HIGHS_ACCURACY = 10.0  # x 1e-6 (f_max - f_min); measured 8.4 on the random geometry


# ---------------------------------------------------------------- problems and sequences


def bluerov() -> AllocationProblem:
    c, r = 0.70710678, 0.06010408
    K = [
        [c, c, -c, -c, 0, 0, 0, 0],
        [-c, c, -c, c, 0, 0, 0, 0],
        [0, 0, 0, 0, -1, -1, -1, -1],
        [r, -r, r, -r, -0.218, 0.218, -0.218, 0.218],
        [r, r, -r, -r, 0.12, 0.12, -0.12, -0.12],
        [-0.18879751, 0.18879751, 0.18879751, -0.18879751, 0, 0, 0, 0],
    ]
    return AllocationProblem(K=K, H=np.eye(8), tracking_weight=1000.0, f_min=np.full(8, -45.0), f_max=np.full(8, 65.0))


def random10() -> AllocationProblem:
    rng = np.random.default_rng(20240601)
    K = rng.standard_normal((6, 10)) * np.array([1, 1, 1, 0.2, 0.2, 0.2])[:, None]
    assert np.linalg.matrix_rank(K) == 6
    f_min = -rng.uniform(10.0, 50.0, 10)
    f_max = rng.uniform(20.0, 80.0, 10)
    return AllocationProblem(
        K=K, H=np.diag(rng.uniform(0.5, 2.0, 10)), tracking_weight=1000.0, f_min=f_min, f_max=f_max
    )


PROBLEMS = {"bluerov2": bluerov(), "random6x10": random10()}


def smooth(n_steps: int, dim: int, seed: int) -> np.ndarray:
    """(n_steps, dim) smooth signal in [-1, 1]: mean of 3 sinusoids per channel."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 6.0, n_steps)[:, None]
    freq = rng.uniform(0.1, 0.5, (3, dim))
    phase = rng.uniform(0.0, 2 * np.pi, (3, dim))
    return np.mean([np.sin(2 * np.pi * freq[i] * t + phase[i]) for i in range(3)], axis=0)


@cache
def taus(geometry: str, regime: str, n_steps: int = 60) -> np.ndarray:
    p = PROBLEMS[geometry]
    if regime == "inside":  # attainable by construction: tau = K f, f in the inner half box
        mid, half = (p.f_min + p.f_max) / 2, (p.f_max - p.f_min) / 2
        return (mid + 0.5 * half * smooth(n_steps, p.n, seed=1)) @ p.K.T
    # per-axis maxima of |K f| over the box, times 3
    axis_max = np.abs(p.K) @ np.maximum(np.abs(p.f_min), np.abs(p.f_max))
    return 3.0 * axis_max * smooth(n_steps, 6, seed=2)


@cache
def references(geometry: str, regime: str) -> np.ndarray:
    p = PROBLEMS[geometry]
    return np.array([solve_exact(p, tau) for tau in taus(geometry, regime)])


def bound(p: AllocationProblem) -> np.ndarray:
    return 1e-6 * (p.f_max - p.f_min)


def need(name: str) -> None:
    spec = specs().get(name)
    if spec is None:
        pytest.skip(f"{name} not registered")
    ok, why = availability(spec)
    if not ok:
        pytest.skip(why)


def run(name: str, geometry: str, regime: str, tolerance: str, **options):
    """Solve the whole sequence; check every answer's shape, status and bounds."""
    need(name)
    p = PROBLEMS[geometry]
    alloc = make_allocator(name, p, tolerance=tolerance, **options)
    results = []
    for tau in taus(geometry, regime):
        r = alloc.solve(tau)
        assert r.status in STATUSES
        assert r.thrust.shape == (p.n,) and np.all(np.isfinite(r.thrust))
        assert np.all(r.thrust >= p.f_min) and np.all(r.thrust <= p.f_max)
        assert r.iterations is None or r.iterations >= 0
        results.append(r)
    return results


def errors(results, geometry: str, regime: str) -> np.ndarray:
    """Per-step max |f - f*| scaled by the bound, so <= 1 means within 1e-6 (f_max - f_min)."""
    f = np.array([r.thrust for r in results])
    return np.max(np.abs(f - references(geometry, regime)) / bound(PROBLEMS[geometry]), axis=1)


# ---------------------------------------------------------------- registry and settings


def test_native_and_qpsolvers_allocators_are_registered():
    registry = specs()
    for name in NATIVE:
        assert registry[name].family == "native"
        assert registry[name].backend == NATIVE_BACKENDS[name]
        assert availability(registry[name])[0], name
    for solver in qpsolvers.available_solvers:
        spec = registry[f"qpsolvers:{solver}"]
        assert spec.family == "qpsolvers" and spec.options == ()
        assert availability(spec)[0], spec.name
    assert registry["qpsolvers:proxqp"].backend == "proxsuite"
    assert registry["qpsolvers:highs"].backend == "highspy"


def test_solver_settings_presets():
    for solver in ("clarabel", "daqp", "highs", "osqp", "piqp", "proxqp", "qpalm", "quadprog"):
        assert solver_settings(solver, "default") == {}
        for preset, tol in (("low", 1e-3), ("mid", 1e-6), ("high", 1e-9)):
            s = solver_settings(solver, preset)
            assert all(v == 0.0 for k, v in s.items() if "rel" in k)  # relative tolerances 0
            assert tol in s.values() or solver == "quadprog"
    for solver in ("piqp", "proxqp"):
        s = solver_settings(solver, "mid")
        assert s["check_duality_gap"] is True and s["eps_duality_gap_abs"] == 1e-6
    assert solver_settings("clarabel", "high") == {"tol_feas": 1e-9, "tol_gap_abs": 1e-9, "tol_gap_rel": 0.0}
    assert solver_settings("osqp", "high")["max_iter"] > solver_settings("osqp", "low")["max_iter"]
    with pytest.raises(AllocatorError):
        solver_settings("osqp", "extreme")


def test_unknown_options_are_rejected():
    p = PROBLEMS["bluerov2"]
    with pytest.raises(AllocatorError):
        make_allocator("quadprog", p, warm_start=True)
    with pytest.raises(AllocatorError):
        make_allocator("qpsolvers:daqp", p, warm_start=True)
    from allocbench.allocators.native import DaqpAllocator

    with pytest.raises(AllocatorError):
        DaqpAllocator(p, polish=True)


# ---------------------------------------------------------------- accuracy


@pytest.mark.parametrize("regime", ["inside", "outside"])
@pytest.mark.parametrize("geometry", list(PROBLEMS))
@pytest.mark.parametrize("name", ALL)
def test_high_tolerance_matches_reference(name, geometry, regime):
    results = run(name, geometry, regime, "high")
    err = errors(results, geometry, regime)
    failed = np.array([r.status == "failed" for r in results])
    if name not in HIGH_GAP_FLOOR:
        assert not failed.any()
        limit = HIGHS_ACCURACY if name.endswith("highs") else 1.0
        assert err.max() <= limit, f"max |f - f*| = {err.max():.3g} x 1e-6 (f_max - f_min)"
        return
    # Gap below float64 resolution (see HIGH_GAP_FLOOR): accurate whenever not "failed";
    # a failed step holds the previous thrust (zeros clipped for a failed first step).
    assert err[~failed].max(initial=0.0) <= 1.0
    p = PROBLEMS[geometry]
    held = np.clip(np.zeros(p.n), p.f_min, p.f_max)
    for r in results:
        if r.status == "failed":
            assert np.array_equal(r.thrust, held)
        held = r.thrust


def qp_objective(p: AllocationProblem, tau: np.ndarray, f: np.ndarray) -> float:
    return float(0.5 * f @ p.P @ f + p.q(tau) @ f)


@pytest.mark.parametrize("geometry", list(PROBLEMS))
@pytest.mark.parametrize("name", sorted(HIGH_GAP_FLOOR))
def test_gap_floor_solvers_match_reference_at_mid(name, geometry):
    """At "mid" the same solvers are accurate on every step. A step may still fail where
    |1/2 f*'Pf* + q'f*| >= 1e8: there one ulp is >= 1.5e-8 and the rounding of the gap (a sum
    of terms of that size) reaches the 1e-6 tolerance; this happens on the most saturated
    steps of the random geometry (|J| ~ 7e8, OSQP's gap stalls at 1.15e-6 whatever max_iter),
    never on the BlueROV2 (|J| <= 7e7)."""
    p = PROBLEMS[geometry]
    for regime in ("inside", "outside"):
        results = run(name, geometry, regime, "mid")
        err = errors(results, geometry, regime)
        for k, (r, tau, f_star) in enumerate(zip(results, taus(geometry, regime), references(geometry, regime))):
            if r.status == "failed":
                assert abs(qp_objective(p, tau, f_star)) >= 1e8, (regime, k)
            else:
                assert err[k] <= 1.0, (regime, k, err[k])


@pytest.mark.parametrize("geometry", list(PROBLEMS))
@pytest.mark.parametrize("name", ITERATIVE)
def test_presets_order_accuracy(name, geometry):
    """low (1e-3) is less accurate than high (1e-9) for the iterative solvers.

    Native OSQP polishes (solves the KKT system of the guessed active set), which often
    recovers the exact solution even from a 1e-3 ADMM iterate, so low and high can tie:
    for OSQP low <= high accuracy holds and the preset shows in the ADMM iteration count.
    """
    runs = {tol: run(name, geometry, "outside", tol) for tol in ("low", "high")}
    err = {tol: errors(res, geometry, "outside").max() for tol, res in runs.items()}
    assert err["high"] <= 1.0
    if name == "osqp":
        assert err["low"] >= err["high"]
        iterations = {tol: np.mean([r.iterations for r in res]) for tol, res in runs.items()}
        assert iterations["low"] < iterations["high"]
    else:
        assert err["low"] > err["high"]


@pytest.mark.parametrize("name", ALL)
def test_default_tolerance_stays_in_bounds(name):
    for geometry in PROBLEMS:
        run(name, geometry, "outside", "default")  # shape, status and bounds checked inside


# ---------------------------------------------------------------- copies, reset, warm start


@pytest.mark.parametrize("name", ALL)
def test_results_are_fresh_copies(name):
    """The thrust returned at step k is unchanged by step k+1 (proxsuite/piqp/qpalm alias x)."""
    need(name)
    p = PROBLEMS["bluerov2"]
    alloc = make_allocator(name, p, tolerance="mid")
    seq = taus("bluerov2", "outside")
    previous = alloc.solve(seq[0])
    for tau in seq[1:6]:
        kept = previous.thrust.copy()
        current = alloc.solve(-tau)  # a very different demand: a different answer
        assert np.array_equal(previous.thrust, kept)
        assert not np.shares_memory(previous.thrust, current.thrust)
        previous = current


@pytest.mark.parametrize("name", ALL)
def test_reset_gives_a_fresh_solver(name):
    need(name)
    p = PROBLEMS["random6x10"]
    seq = taus("random6x10", "outside")
    used = make_allocator(name, p, tolerance="mid")
    for tau in seq[:20]:
        used.solve(tau)
    used.reset()
    fresh = make_allocator(name, p, tolerance="mid")
    for tau in (seq[40], seq[41]):
        a, b = used.solve(tau), fresh.solve(tau)
        assert a.status == b.status and a.iterations == b.iterations
        assert np.allclose(a.thrust, b.thrust, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("name", [n for n in NATIVE if n != "quadprog"])
def test_max_iterations_option_reaches_the_solver(name):
    """max_iterations=1 stops every saturated step early: status max_iterations, still a
    clipped, in-bounds thrust (checked in run). (ProxQP's reported count includes inner
    iterations, so it may exceed the limit.)"""
    results = run(name, "bluerov2", "outside", "mid", max_iterations=1)
    assert all(r.status == "max_iterations" for r in results[:10])
    if name != "proxqp":
        assert all(r.iterations == 1 for r in results[:10])


@pytest.mark.parametrize("name", ["daqp", "proxqp"])
def test_warm_start_saves_iterations(name):
    warm = run(name, "random6x10", "outside", "mid")
    cold = run(name, "random6x10", "outside", "mid", warm_start=False)
    assert np.mean([r.iterations for r in warm]) < np.mean([r.iterations for r in cold])
    assert errors(warm, "random6x10", "outside").max() <= 1.0
    assert errors(cold, "random6x10", "outside").max() <= 1.0


def test_proxqp_solves_a_new_demand_right_after_construction_and_reset():
    """proxsuite 0.8.0 segfaults on update() before the first solve() after init(); the
    wrapper solves once in its constructor. Run in a subprocess so a crash is a failure."""
    need("proxqp")
    code = textwrap.dedent("""
        import numpy as np
        from allocbench.allocators import AllocationProblem
        from allocbench.allocators.native import ProxqpAllocator
        p = AllocationProblem(K=np.eye(6, 8) + 0.1, H=np.eye(8), tracking_weight=1000.0,
                              f_min=np.full(8, -45.0), f_max=np.full(8, 65.0))
        for tolerance in ("default", "mid"):
            for warm_start in (True, False):
                a = ProxqpAllocator(p, tolerance=tolerance, warm_start=warm_start)
                r1 = a.solve(np.full(6, 300.0))
                a.reset()
                r2 = a.solve(np.full(6, -300.0))
                assert r1.status == r2.status == "solved", (r1, r2)
        print("ok")
    """)
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(SRC)},
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize("order", ["native first", "qpsolvers first"])
def test_solvers_print_nothing(order):
    """No solver output on stdout/stderr at the file-descriptor level (OSQP's polishing
    note, HiGHS's once-per-process banner). Python warnings from qpsolvers are not solver
    printing and are ignored here."""
    names = list(ALL) if order == "native first" else list(reversed(ALL))
    code = textwrap.dedent(f"""
        import warnings
        warnings.simplefilter("ignore")
        import numpy as np
        from allocbench.allocators import AllocationProblem, make_allocator
        p = AllocationProblem(K=np.eye(6, 8) + 0.1, H=np.eye(8), tracking_weight=1000.0,
                              f_min=np.full(8, -45.0), f_max=np.full(8, 65.0))
        for name in {names!r}:
            for tolerance in ("default", "mid"):
                a = make_allocator(name, p, tolerance=tolerance)
                for tau in (np.full(6, 1.0), np.full(6, 300.0), np.full(6, -2.0)):
                    a.solve(tau)
                a.reset()
                a.solve(np.full(6, 0.5))
    """)
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(SRC)},
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and out.stderr == ""


# ---------------------------------------------------------------- shared finishing step


def test_box_finish_clips_downgrades_and_holds():
    p = AllocationProblem(
        K=np.eye(6, 3), H=np.eye(3), tracking_weight=1.0, f_min=[-1.0, 0.5, -2.0], f_max=[1.0, 2.0, 2.0]
    )
    finish = BoxFinish(p, "mid")  # violation tolerance 1e-6 * 4
    first_failure = finish(None, "failed")
    assert first_failure.status == "failed"
    assert np.array_equal(first_failure.thrust, [0.0, 0.5, 0.0])  # zeros clipped
    raw = np.array([0.2, 1.0, 1.0])
    ok = finish(raw, "solved", 3)
    assert ok.status == "solved" and ok.iterations == 3 and ok.thrust is not raw
    raw[0] = 9.0
    assert ok.thrust[0] == 0.2  # a copy, not the solver's array
    tiny = finish([1.0 + 1e-7, 1.0, 1.0], "solved")  # within tolerance: still solved
    assert tiny.status == "solved" and tiny.thrust[0] == 1.0
    big = finish([1.5, 1.0, 1.0], "solved")
    assert big.status == "inaccurate" and big.thrust[0] == 1.0
    assert finish([1.5, 1.0, 1.0], "max_iterations").status == "max_iterations"
    held = finish([np.nan, 1.0, 1.0], "solved")
    assert held.status == "failed" and np.array_equal(held.thrust, big.thrust)
    assert finish([np.inf, 1.0, 1.0], "solved").status == "failed"
    finish.reset()
    assert np.array_equal(finish(None, "failed").thrust, [0.0, 0.5, 0.0])
