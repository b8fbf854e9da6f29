"""Open-loop benchmark of allocators on sampled wrench demands (`allocbench bench`).

Running, summarising and reporting are separate steps (qpbenchmark style):

    taus, outside = sample_demands(problem, samples, outside_share, seed)   # random set
    taus = smooth_sequence(problem, steps, seed)                            # smooth set
    df = run_bench(problem, allocators, tolerances, ...)   # one row per (allocator, tolerance, set, step)
    summary = summarise(df)                                # per allocator x tolerance x set
    write_bench(folder, df, summary, meta)                 # bench.csv, summary.csv, bench.json, bench.md

Demand sets
-----------
random   `samples` demands. A share `outside_share` (exactly round(share * samples) of them) lies
         far outside the attainable set {K f : f_min <= f <= f_max}; the rest inside. Each demand
         is solved **cold**: `reset()` is called (untimed) before every solve, so no warm start
         carries over between unrelated demands.
smooth   `smooth_steps` steps of a smooth sum-of-sinusoids wrench at 100 Hz (dt = 0.01 s), scaled
         so that a quarter of the steps are unattainable (saturating); solved in order **with warm
         starts kept** (one `reset()` before the first step), as in a control loop.

Attainability is decided exactly by linear programming (one persistent HiGHS model): the radial scale
s*(tau) = max{s : K f = tau_c + s (tau - tau_c), f in the box} about the centre wrench
tau_c = K f_c (f_c = clip(0) when 0 is strictly inside every box, else the box midpoint);
tau is attainable iff s* >= 1. Outside demands are drawn at 1.25-3 times the boundary
distance, inside radial demands at 0.3-0.95 times it, so no demand is within LP tolerance of
the boundary.

Timing (DESIGN §6, reference/solvers.md §5-§6)
----------------------------------------------
- `time.perf_counter_ns()` around `allocator.solve(tau)` only; `reset()`, result checks,
  reference solutions and every metric are outside the timed region.
- Each allocator is built once per tolerance (construction timed separately: `setup_time_ms`);
  before each set it is warmed up with `WARMUP_CALLS` = 5 untimed calls on demands of its own
  (K f, f uniform in the box; not the timed demands), then `reset()`.
- The garbage collector is disabled around each timed loop (collected before it).
- Per-call timing is kept clean by construction: `_time_sequence` only calls and stores the raw
  answers; everything else happens in `_evaluate`.
- Batch mode (`batch=True`, `allocbench bench --batch`): on the random set (independent cold
  demands) an allocator with `solve_batch(taus) -> (F, iterations, status)` is timed as one
  call over the whole set (`_time_batch`), each row getting `time_ns = total / N` and
  `mode = "batch"`; its answers go through the same `_evaluate`. Allocators without
  `solve_batch`, and the smooth set (warm starts), keep the per-call path (`mode = "call"`).
  Batch times are throughput, not latency: p50 = p99 = max = the mean.

Reference and metrics (per step, all against the exact reference f* of problem (6) from
`allocators.reference.exact_solutions`, computed once per demand set, untimed)
----------------------------------------------------------------------------------------------
thrust_error_N   max_i |f_i - f*_i|
cost_gap_rel     (J(f) - J*) / max(1, |J*|),  J the objective of (6)
wrench_residual  ||K f - tau||_2 (N / N m mixed, as the tracking term of (6))
kkt_residual     `reference.kkt_residual` (scaled; 0 at f*)
Metrics are NaN on unusable rows (raised, not an Allocation, wrong shape, not finite, or outside
the box by more than `simulation.BOUND_SLACK`: `simulation.check_allocation`).

Success and correct (qpbenchmark §1.4, decided by the reference, never by the solver)
-------------------------------------------------------------------------------------
success  = usable  and  (thrust_error <= tol_f * max(f_max - f_min)  or  cost_gap_rel <= tol_J)
           with (tol_f, tol_J) = ACCURACY[preset]
correct  = (status == "solved") == success
The allocator's status never enters `success`. See `ACCURACY` for the tolerances per preset and
why. A step that raised or was unusable is recorded with status "failed" (an exception), or the
status the allocator reported (an unusable Allocation), so an unusable answer reported as
"solved" is counted as incorrect, while a raise or a failed construction (status "failed", not a
success) counts as correct: the allocator did not claim a solution (qpbenchmark's convention).

Summary
-------
success / correct rates in %, p50 / p99 / max of the measured solve times in µs (every timed
call, successful or not), the shifted geometric mean (shm) of the solve times with the shift
`SHM_SHIFT_US` = 10 µs (a µs-scale shift: qpbenchmark's 10 *seconds* turns the shm into an
arithmetic mean on µs-scale solves, solvers.md §1.11), in which every step that is not a
success is charged max(its time, `FAILURE_PENALTY_US` = 1 ms) (a fixed penalty, independent of
the other allocators so that runs stay comparable: 10-100x the persistent solvers' solve times
here and a tenth of a 100 Hz control period; slower steps keep their own, larger time), and that
shm as a ratio to the best allocator of the same tolerance and set (1.0 = best).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import fnmatch
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from ..allocators.base import TOLERANCE_PRESETS, Allocation, AllocationProblem, AllocatorError
from ..allocators.exact import kkt_residual, optimality, exact_solutions
from ..allocators.registry import (available_allocators, backend_version, make_allocator, resolve,
                                  specs)
from ..analysis.compare import markdown_table, shifted_geometric_mean
from ..sim.loop import check_allocation
from ..model.thrusters import attainable_maxima
from ..sim.timing import gc_paused

__all__ = ["ACCURACY", "DEFAULT_MAX_STEPS", "FAILURE_PENALTY_US", "SETS", "SHM_SHIFT_US",
           "attainable_scale", "bench_meta", "bench_scenario", "is_attainable", "main", "read_bench",
           "render_markdown", "run_bench", "sample_demands", "smooth_sequence", "step_cap",
           "summarise", "write_bench"]

SETS = ("random", "smooth")
SHM_SHIFT_US = 10.0
FAILURE_PENALTY_US = 1000.0
WARMUP_CALLS = 5
SMOOTH_DT = 0.01
SMOOTH_OUTSIDE_SHARE = 0.25
OUTSIDE_SCALE = (1.25, 3.0)     # outside demands: this many times the boundary distance
INSIDE_SCALE = (0.3, 0.95)      # inside radial demands

# Accuracy tolerances of the reference check, per preset: (tol_f, tol_J).
#   tol_f: max |f - f*| relative to the largest thrust range (110 N for the BlueROV2: 1e-3 -> 0.11 N)
#   tol_J: relative cost gap (J - J*) / max(1, |J*|)
# A step succeeds if EITHER holds: f may be off along directions the cost hardly sees (the null
# space of K is penalised only by H: eigenvalue 1 of P versus up to 8e3) while the answer is optimal
# to the cost tolerance (solvers.md §5, accuracy notes), and conversely.
# With eps the preset (1e-3 / 1e-6 / 1e-9):
#   tol_f = min(100 eps, 1e-3). The solvers see P/(2w) (AllocationProblem.solver_scale), whose
#     smallest eigenvalue is lambda_min(H)/(2w) = 5e-4 here, so a dual residual eps on the solver's
#     problem can leave ~2000 eps N = ~20 eps x range along the weakest direction: 100 eps is 5x
#     that. Capped at 1e-3 x range (0.11 N): what a controller needs, whatever the solver was told.
#   tol_J = eps / 100. Kept strict so that the cost criterion does not pass answers whose wrench
#     is off (the w ||K f - tau||^2 term dominates J); 1e-11 at "high" is still 1000x the rounding
#     floor of evaluating the gap (~1e-14 relative, measured on the exact methods).
#   "default" (each solver's own defaults, which range from 1e-3 to 1e-8) is judged like "low".
# The exact methods (wls, daqp, quadprog, admm-box with polishing: |f - f*| <= 4e-11 N = 4e-13 x
# range, cost gaps <= 1e-14 at "high", measured) pass "high" with 5 orders of magnitude to spare.
ACCURACY: dict[str, tuple[float, float]] = {
    "default": (1e-3, 1e-5),
    "low": (1e-3, 1e-5),
    "mid": (1e-4, 1e-8),
    "high": (1e-7, 1e-11),
}

# Step caps used by `bench_scenario` unless told otherwise (fnmatch pattern [@preset] -> steps per
# set): the paper's ADMM at mid/high runs to 2000/20000 iterations on almost every demand
# (0.1-0.5 s per solve here), and the qpsolvers per-call path costs 0.1-11 ms per solve on this
# machine (qpsolvers rebuilds the box as sparse inequalities on every call for clarabel, osqp,
# highs). Together they would take ~10 minutes at 1000 + 500 steps and 2 presets.
DEFAULT_MAX_STEPS: dict[str, int] = {"admm@mid": 100, "admm@high": 100, "qpsolvers:*": 200}

AllocatorEntry = str | tuple[str, Callable[..., Any]]
Progress = Callable[[str, int, int], None]


# ------------------------------------------------------------------------------------------
# demands

def _center(problem: AllocationProblem) -> np.ndarray:
    """f_c: clip(0) if 0 is strictly inside every thruster's box, else the box midpoint."""
    lo, hi = np.asarray(problem.f_min), np.asarray(problem.f_max)
    if np.all(lo < 0.0) and np.all(hi > 0.0):
        return np.zeros(problem.n)
    return 0.5 * (lo + hi)


def _range_projector(K: np.ndarray) -> np.ndarray:
    u, s, _ = np.linalg.svd(K)
    rank = int(np.sum(s > 1e-9 * max(1.0, s.max(initial=0.0))))
    U = u[:, :rank]
    return U @ U.T


class _ScaleLP:
    """Persistent HiGHS LP for s*(d): max s s.t. K f - s d = tau_c, f in the box, s >= 0.

    Built once; per direction only the 6 coefficients of the s column change (about 10x
    cheaper than a fresh `scipy.optimize.linprog` per demand).
    """

    def __init__(self, problem: AllocationProblem, tau_c: np.ndarray) -> None:
        import highspy

        from ..allocators.native import quiet_highs_banner

        quiet_highs_banner()
        self._hs = highspy
        n = problem.n
        self.n = n
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        h.addVars(n + 1, np.concatenate([problem.f_min, [0.0]]),
                  np.concatenate([problem.f_max, [highspy.kHighsInf]]))
        h.changeColCost(n, -1.0)                    # minimise -s
        A = np.hstack([np.asarray(problem.K), -np.ones((6, 1))])   # placeholder s column
        for i in range(6):
            cols = np.arange(n + 1, dtype=np.int32)
            h.addRow(float(tau_c[i]), float(tau_c[i]), n + 1, cols, A[i])
        self.h = h

    def __call__(self, d: np.ndarray) -> float:
        h, n, hs = self.h, self.n, self._hs
        for i in range(6):
            h.changeCoeff(i, n, float(-d[i]))
        h.run()
        status = h.getModelStatus()
        if status == hs.HighsModelStatus.kOptimal:
            return float(h.getSolution().col_value[n])
        if status in (hs.HighsModelStatus.kUnbounded, hs.HighsModelStatus.kUnboundedOrInfeasible):
            return math.inf
        if status == hs.HighsModelStatus.kInfeasible:
            return 0.0
        return math.nan


def attainable_scale(problem: AllocationProblem, taus: np.ndarray,
                     center: np.ndarray | None = None) -> np.ndarray:
    """s*(tau) (N,) = max {s >= 0 : K f = tau_c + s (tau - tau_c), f_min <= f <= f_max} by LP.

    tau_c = K f_c with f_c = `center` (default: clip(0) if 0 is inside every box, else the
    midpoint). tau is attainable iff s* >= 1. inf if tau = tau_c or the ray never leaves the set;
    0 if no step along the ray is attainable (e.g. outside the range of K); NaN if the LP failed.
    """
    f_c = _center(problem) if center is None else np.asarray(center, dtype=float)
    tau_c = np.asarray(problem.K) @ f_c
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    lp = _ScaleLP(problem, tau_c)
    out = np.empty(len(taus))
    for k, tau in enumerate(taus):
        d = tau - tau_c
        out[k] = lp(d) if np.any(d) else math.inf
    return out


def is_attainable(problem: AllocationProblem, tau: np.ndarray) -> bool:
    """Exact LP feasibility test: is there f in the box with K f = tau?"""
    from scipy.optimize import linprog

    res = linprog(np.zeros(problem.n), A_eq=np.asarray(problem.K), b_eq=np.asarray(tau, dtype=float),
                  bounds=list(zip(problem.f_min, problem.f_max)), method="highs")
    if res.status not in (0, 2):
        raise RuntimeError(f"LP feasibility test failed for tau={tau!r}: {res.message}")
    return res.status == 0


def _axis_scales(problem: AllocationProblem) -> np.ndarray:
    """(6, 2) magnitudes of the per-axis attainable maxima (negative side, positive side)."""
    m = attainable_maxima(np.asarray(problem.K), np.asarray(problem.f_min), np.asarray(problem.f_max))
    mags = np.abs(np.nan_to_num(m, nan=0.0))
    return mags


def _directions(problem: AllocationProblem, rng: np.random.Generator, count: int) -> np.ndarray:
    """Random wrench directions (count, 6) shaped by the per-axis maxima, in the range of K."""
    mags = _axis_scales(problem)
    proj = _range_projector(np.asarray(problem.K))
    out = np.empty((count, 6))
    filled = 0
    while filled < count:
        u = rng.standard_normal((count - filled, 6))
        d = np.where(u >= 0.0, u * mags[:, 1], u * mags[:, 0]) @ proj.T
        norms = np.linalg.norm(d, axis=1)
        good = norms > 1e-9 * max(1.0, norms.max(initial=0.0))
        d = d[good] / norms[good, None]
        out[filled:filled + len(d)] = d
        filled += len(d)
    return out


def _radial(problem: AllocationProblem, rng: np.random.Generator, count: int,
            scale: tuple[float, float]) -> np.ndarray:
    """count demands tau_c + c s*(d) d, c uniform in `scale`, d random directions."""
    if count == 0:
        return np.zeros((0, 6))
    f_c = _center(problem)
    tau_c = np.asarray(problem.K) @ f_c
    dirs = _directions(problem, rng, count)
    s_star = attainable_scale(problem, tau_c + dirs, center=f_c)   # boundary distance along d
    if not np.all(np.isfinite(s_star)) or np.any(s_star <= 0.0):
        raise RuntimeError("cannot sample radial demands: the attainable set has no interior "
                           "around its centre along some sampled direction")
    c = rng.uniform(*scale, size=count)
    return tau_c + (c * s_star)[:, None] * dirs


def sample_demands(problem: AllocationProblem, samples: int, outside_share: float = 0.2,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random wrench demands (samples, 6) and the mask (samples,) of those outside the attainable set.

    Exactly round(outside_share * samples) demands are outside: tau_c + c s*(d) d with c uniform in
    [1.25, 3] (`OUTSIDE_SCALE`), d a random direction (Gaussian per axis, scaled by the per-axis
    attainable maxima of `thrusters.attainable_maxima` on the side of its sign, projected on the
    range of K) and s*(d) the LP boundary distance along d. The inside demands are half K f with f
    uniform in the box (the interior, where the minimum-norm answer may still leave the box) and
    half radial with c uniform in [0.3, 0.95] (`INSIDE_SCALE`: close to the boundary, where
    thrusters saturate). The order is shuffled. Deterministic for a given seed.
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if not 0.0 <= outside_share <= 1.0:
        raise ValueError(f"outside_share must be in [0, 1], got {outside_share}")
    rng = np.random.default_rng(seed)
    n_out = int(round(outside_share * samples))
    n_in = samples - n_out
    n_box = (n_in + 1) // 2
    lo, hi = np.asarray(problem.f_min), np.asarray(problem.f_max)
    F = rng.uniform(lo, hi, size=(n_box, problem.n))
    inside_box = F @ np.asarray(problem.K).T
    inside_radial = _radial(problem, rng, n_in - n_box, INSIDE_SCALE)
    outside = _radial(problem, rng, n_out, OUTSIDE_SCALE)
    taus = np.vstack([inside_box, inside_radial, outside])
    mask = np.concatenate([np.zeros(n_in, dtype=bool), np.ones(n_out, dtype=bool)])
    order = rng.permutation(samples)
    return taus[order], mask[order]


def _smooth(problem: AllocationProblem, steps: int, seed: int,
            outside_share: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed + 7919)   # another stream than sample_demands(seed)
    mags = _axis_scales(problem)
    half = 0.5 * (mags[:, 0] + mags[:, 1])
    t = np.arange(steps) * SMOOTH_DT
    harmonics = 3
    freq = rng.uniform(0.2, 1.0, size=(6, harmonics))            # Hz
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(6, harmonics))
    weight = rng.uniform(0.5, 1.0, size=(6, harmonics))
    g = np.einsum("jh,tjh->tj", weight, np.sin(2.0 * np.pi * freq[None] * t[:, None, None] + phase[None]))
    g *= half / weight.sum(axis=1)
    f_c = _center(problem)
    tau_c = np.asarray(problem.K) @ f_c
    g = g @ _range_projector(np.asarray(problem.K)).T
    # amplitude A: tau = tau_c + A g is attainable iff A <= s*(g); put A between two sorted s*
    # values so that round(outside_share * steps) steps are outside
    s_star = attainable_scale(problem, tau_c + g, center=f_c)
    n_out = int(round(outside_share * steps))
    srt = np.sort(s_star)
    if n_out == 0:
        amp = 0.9 * srt[0]
    elif n_out >= steps:
        amp = 1.5 * srt[-1]
    else:
        amp = 0.5 * (srt[n_out - 1] + srt[n_out])
    if not math.isfinite(amp):
        amp = float(np.nanmax(srt[np.isfinite(srt)], initial=1.0))
    return tau_c + amp * g, s_star < amp


def smooth_sequence(problem: AllocationProblem, steps: int, seed: int = 0,
                    outside_share: float = SMOOTH_OUTSIDE_SHARE) -> np.ndarray:
    """A smooth wrench sequence (steps, 6) at dt = 0.01 s for warm-start behaviour.

    Per axis a sum of 3 sinusoids (0.2-1 Hz, random phases and weights), scaled by the per-axis
    attainable maxima, projected on the range of K, then scaled as a whole so that
    round(outside_share * steps) steps (default a quarter) are unattainable: the sequence
    saturates part of the time. Deterministic for a given seed.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return _smooth(problem, steps, seed, outside_share)[0]


# ------------------------------------------------------------------------------------------
# running

@dataclass
class _Raw:
    """What the timed loop stores, nothing more: answers, times, errors."""

    results: list = field(default_factory=list)
    time_ns: np.ndarray | None = None
    errors: list = field(default_factory=list)


def _ignoring_errors(call: Callable[..., Any], *args: Any) -> None:
    """call(*args), ignoring anything it raises but KeyboardInterrupt (untimed warm-up calls)."""
    try:
        call(*args)
    except KeyboardInterrupt:
        raise
    except BaseException:
        pass


def _time_sequence(alloc: Any, taus: np.ndarray, cold: bool) -> _Raw:
    """Call alloc.solve on every row of taus; only the call is timed. cold: reset() before each."""
    n = len(taus)
    raw = _Raw(results=[None] * n, time_ns=np.zeros(n, dtype=np.int64), errors=[None] * n)
    results, times, errors = raw.results, raw.time_ns, raw.errors
    clock = time.perf_counter_ns
    rows = [np.array(t) for t in taus]             # fresh contiguous arrays, built untimed
    with gc_paused(collect=True):
        for k in range(n):
            if cold:
                try:
                    alloc.reset()
                except KeyboardInterrupt:
                    raise
                except BaseException as exc:
                    errors[k] = f"reset raised {type(exc).__name__}: {exc}"
                    times[k] = -1
                    continue
            tau = rows[k]
            t0 = clock()
            try:
                result = alloc.solve(tau)
            except KeyboardInterrupt:
                raise
            except BaseException as exc:  # a raising allocator (sys.exit too) fails this step only
                t1 = clock()
                errors[k] = f"raised {type(exc).__name__}: {exc}"
                result = None
            else:
                t1 = clock()
            times[k] = t1 - t0
            results[k] = result
    return raw


def _time_batch(alloc: Any, taus: np.ndarray, threads: int = 1) -> _Raw:
    """One timed call of alloc.solve_batch over every row of taus (each row cold); every row gets
    the mean time. A raising call fails every row."""
    n = len(taus)
    raw = _Raw(results=[None] * n, time_ns=np.zeros(n, dtype=np.int64), errors=[None] * n)
    taus = np.ascontiguousarray(taus, dtype=float)
    with gc_paused(collect=True):
        t0 = time.perf_counter_ns()
        try:
            F, iterations, status = alloc.solve_batch(taus, threads=threads)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            raw.time_ns[:] = (time.perf_counter_ns() - t0) // max(n, 1)
            raw.errors = [f"solve_batch raised {type(exc).__name__}: {exc}"] * n
            return raw
        raw.time_ns[:] = (time.perf_counter_ns() - t0) // max(n, 1)
    raw.results = [Allocation(F[k], int(iterations[k]), str(status[k])) for k in range(n)]
    return raw


def _failed_frame(n: int, error: str) -> dict[str, Any]:
    nan = np.full(n, np.nan)
    return {"time_ns": nan, "status": ["failed"] * n, "iterations": nan, "usable": np.zeros(n, bool),
            "error": [error] * n, "thrust_error_N": nan, "cost_gap_rel": nan,
            "wrench_residual": nan, "kkt_residual": nan}


def _evaluate(problem: AllocationProblem, taus: np.ndarray, ref: np.ndarray, raw: _Raw) -> dict[str, Any]:
    """Per-step metrics of the raw answers against the reference (untimed)."""
    n = len(taus)
    status, errors = [], []
    iterations = np.full(n, np.nan)
    usable = np.zeros(n, dtype=bool)
    F = np.zeros((n, problem.n))
    for k, result in enumerate(raw.results):
        err = raw.errors[k]
        if err is None:
            f, why = check_allocation(result, problem)
            if f is None:
                err = why
            else:
                usable[k] = True
                F[k] = f
        if isinstance(result, Allocation):
            status.append(str(result.status))
            if result.iterations is not None:
                try:
                    iterations[k] = float(result.iterations)
                except (TypeError, ValueError):
                    pass
        else:
            status.append("failed")
        errors.append(err or "")
    opt = optimality(problem, taus, np.where(usable[:, None], F, ref), exact=ref)
    thrust_error = np.where(usable, opt["thrust_error"], np.nan)
    cost_gap = np.where(usable, opt["cost_gap_rel"], np.nan)
    wrench = np.where(usable, np.linalg.norm(F @ np.asarray(problem.K).T - taus, axis=1), np.nan)
    kkt = np.full(n, np.nan)
    for k in np.flatnonzero(usable):
        kkt[k] = kkt_residual(problem, taus[k], F[k])
    times = raw.time_ns.astype(float)
    times[times < 0] = np.nan
    return {"time_ns": times, "status": status, "iterations": iterations, "usable": usable,
            "error": errors, "thrust_error_N": thrust_error, "cost_gap_rel": cost_gap,
            "wrench_residual": wrench, "kkt_residual": kkt}


def _success(problem: AllocationProblem, tolerance: str, cols: Mapping[str, Any]) -> np.ndarray:
    tol_f, tol_J = ACCURACY[tolerance]
    span = float(np.max(np.asarray(problem.f_max) - np.asarray(problem.f_min)))
    with np.errstate(invalid="ignore"):
        ok = (np.asarray(cols["thrust_error_N"]) <= tol_f * span) | \
             (np.asarray(cols["cost_gap_rel"]) <= tol_J)
    return np.asarray(cols["usable"], dtype=bool) & ok


def _entry(entry: AllocatorEntry) -> tuple[str, Callable[..., Any]]:
    if isinstance(entry, str):
        return entry, lambda problem, tolerance, **opts: make_allocator(entry, problem, tolerance, **opts)
    label, factory = entry
    return str(label), factory


def step_cap(max_steps: Mapping[str, int] | None, label: str, tolerance: str) -> int | None:
    """The smallest cap whose key matches: keys are fnmatch patterns of the allocator label,
    optionally followed by "@preset" (e.g. "admm@high", "qpsolvers:*", "osqp")."""
    caps = []
    for key, cap in (max_steps or {}).items():
        pattern, _, preset = key.partition("@")
        if fnmatch.fnmatchcase(label, pattern) and (not preset or preset == tolerance):
            caps.append(int(cap))
    return min(caps) if caps else None


def _subsample(outside: np.ndarray, cap: int | None, cold: bool) -> np.ndarray:
    """Indices of the steps to run: all, or `cap` of them. Cold (independent) demands: stratified,
    the same share outside as the whole set, in set order. Warm (a sequence): the first `cap`."""
    n = len(outside)
    if cap is None or cap >= n:
        return np.arange(n)
    if not cold:
        return np.arange(cap)
    n_out = int(round(cap * outside.mean()))
    idx = np.concatenate([np.flatnonzero(outside)[:n_out], np.flatnonzero(~outside)[:cap - n_out]])
    return np.sort(idx)


def run_bench(problem: AllocationProblem, allocators: Sequence[AllocatorEntry],
              tolerances: Sequence[str] = ("default",), samples: int = 1000,
              outside_share: float = 0.2, seed: int = 0, smooth_steps: int = 500,
              progress: Progress | None = None, *,
              options: Mapping[str, Mapping[str, Any]] | None = None,
              max_steps: Mapping[str, int] | None = None, batch: bool = False,
              batch_threads: int = 1) -> pd.DataFrame:
    """Benchmark `allocators` on the random and smooth demand sets -> one row per step.

    allocators: registry names (anything `make_allocator` takes, e.g. "daqp", "module:Class"),
      or (label, factory) pairs with factory(problem, tolerance=preset, **options) -> allocator.
    tolerances: preset names (`TOLERANCE_PRESETS`); each allocator is built once per preset.
    options: per-allocator keyword options (by label); the preset is always `tolerance`.
    max_steps: caps on the steps per set for slow allocators, {pattern[@preset]: N} (`step_cap`):
      random set: N demands with the same share outside (the first ones of each kind); smooth
      set: the first N steps. `step` keeps the index in the full set, so rows stay comparable.
    progress(label, done, total): called after each (allocator, tolerance, set) block.
    batch: time the random set with one `solve_batch` call where the allocator has one
      (`_time_batch`, `batch_threads` threads; module docstring); `mode` says which path ran.

    Columns: allocator, tolerance, set, step, outside (demand unattainable, by LP), time_ns
    (perf_counter_ns around solve, or the batch call / N; NaN when not called), mode (call | batch), status (the allocator's own; "failed"
    when it raised or could not be built), iterations, usable, error, thrust_error_N,
    cost_gap_rel, wrench_residual, kkt_residual, success, correct, setup_time_ms.
    See the module docstring for the definitions. An allocator that cannot be built, or raises,
    gives failed rows; the others are benchmarked as usual.
    """
    for tol in tolerances:
        if tol not in TOLERANCE_PRESETS:
            raise ValueError(f"unknown tolerance preset {tol!r}; expected one of {', '.join(TOLERANCE_PRESETS)}")
    entries = [_entry(e) for e in allocators]
    options = options or {}
    max_steps = dict(max_steps or {})

    random_taus, random_out = sample_demands(problem, samples, outside_share, seed)
    sets: dict[str, tuple[np.ndarray, np.ndarray, bool]] = {"random": (random_taus, random_out, True)}
    if smooth_steps > 0:
        smooth_taus, smooth_out = _smooth(problem, smooth_steps, seed, SMOOTH_OUTSIDE_SHARE)
        sets["smooth"] = (smooth_taus, smooth_out, False)
    refs = {name: exact_solutions(problem, taus) for name, (taus, _, _) in sets.items()}
    # warm-up demands: K f, f uniform in the box, from their own stream (not the timed demands)
    warm_f = np.random.default_rng(seed + 104729).uniform(problem.f_min, problem.f_max,
                                                          size=(WARMUP_CALLS, problem.n))
    warmup = [np.array(row) for row in warm_f @ np.asarray(problem.K).T]

    frames: list[pd.DataFrame] = []
    total = len(entries) * len(tolerances) * len(sets)
    done = 0
    for label, factory in entries:
        for tol in tolerances:
            cap = step_cap(max_steps, label, tol)
            t0 = time.perf_counter()
            try:
                alloc = factory(problem, tolerance=tol, **dict(options.get(label, {})))
                build_error = None
            except KeyboardInterrupt:
                raise
            except BaseException as exc:
                alloc, build_error = None, f"construction raised {type(exc).__name__}: {exc}"
            setup_ms = (time.perf_counter() - t0) * 1e3 if build_error is None else np.nan
            for set_name, (taus, outside, cold) in sets.items():
                idx = _subsample(outside, cap, cold)
                count = len(idx)
                taus_k, ref_k = taus[idx], refs[set_name][idx]
                mode = "batch" if batch and cold and hasattr(alloc, "solve_batch") else "call"
                if build_error is not None:
                    cols = _failed_frame(count, build_error)
                elif mode == "batch":
                    _ignoring_errors(alloc.solve_batch, np.array(warmup))    # warm-up, untimed
                    cols = _evaluate(problem, taus_k, ref_k, _time_batch(alloc, taus_k, batch_threads))
                else:
                    for tau in warmup:                         # warm-up, untimed
                        _ignoring_errors(alloc.solve, np.array(tau))
                    _ignoring_errors(alloc.reset)
                    cols = _evaluate(problem, taus_k, ref_k, _time_sequence(alloc, taus_k, cold))
                success = _success(problem, tol, cols)
                solved = np.array([s == "solved" for s in cols["status"]], dtype=bool)
                frame = pd.DataFrame({
                    "allocator": label, "tolerance": tol, "set": set_name,
                    "step": idx, "outside": outside[idx], "mode": mode, **cols,
                    "success": success, "correct": solved == success, "setup_time_ms": setup_ms})
                frames.append(frame)
                done += 1
                if progress is not None:
                    progress(f"{label} [{tol}, {set_name}]", done, total)
            del alloc
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    df.attrs.update({"samples": samples, "outside_share": outside_share, "seed": seed,
                     "smooth_steps": smooth_steps, "max_steps": max_steps})
    return df


# ------------------------------------------------------------------------------------------
# summary

SUMMARY_COLUMNS = ["allocator", "tolerance", "set", "mode", "steps", "success_rate_pct", "correct_rate_pct",
                   "success_inside_pct", "success_outside_pct", "failed_steps", "time_p50_us",
                   "time_p99_us", "time_max_us", "time_shm_us", "time_shm_ratio", "cost_gap_rel_max",
                   "thrust_error_max_N", "iterations_mean", "setup_time_ms"]


def _pct(mask: np.ndarray) -> float:
    return float(100.0 * mask.mean()) if mask.size else float("nan")


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    """Per allocator x tolerance x set (in order of appearance): rates, times, accuracy.

    success_rate_pct / correct_rate_pct: % of steps (module docstring); success_inside_pct /
    success_outside_pct: the success rate over attainable / unattainable demands; failed_steps:
    unusable answers (raised, not built, bad thrust); time_p50/p99/max_us: over every timed call;
    time_shm_us: shifted geometric mean of the times with shift SHM_SHIFT_US (10 µs), each step
    that is not a success charged max(time, FAILURE_PENALTY_US = 1000 µs); time_shm_ratio: that
    over the best time_shm_us of the same tolerance and set; cost_gap_rel_max,
    thrust_error_max_N: max over usable steps; iterations_mean over steps that report them.
    """
    rows = []
    for (alloc, tol, set_name), g in df.groupby(["allocator", "tolerance", "set"], sort=False):
        success = g["success"].to_numpy(bool)
        outside = g["outside"].to_numpy(bool)
        t_us = g["time_ns"].to_numpy(float) / 1e3
        timed = t_us[~np.isnan(t_us)]
        charged = np.where(success, t_us, np.fmax(t_us, FAILURE_PENALTY_US))
        charged = np.where(np.isnan(charged), FAILURE_PENALTY_US, charged)
        it = g["iterations"].to_numpy(float)
        gap = g["cost_gap_rel"].to_numpy(float)
        err = g["thrust_error_N"].to_numpy(float)

        def qtile(q: float) -> float:
            return float(np.percentile(timed, q)) if timed.size else float("nan")

        def nanmax(v: np.ndarray) -> float:
            return float(np.nanmax(v)) if np.any(~np.isnan(v)) else float("nan")

        rows.append({
            "allocator": alloc, "tolerance": tol, "set": set_name,
            "mode": str(g["mode"].iloc[0]) if "mode" in g else "call", "steps": len(g),
            "success_rate_pct": _pct(success), "correct_rate_pct": _pct(g["correct"].to_numpy(bool)),
            "success_inside_pct": _pct(success[~outside]), "success_outside_pct": _pct(success[outside]),
            "failed_steps": int((~g["usable"].to_numpy(bool)).sum()),
            "time_p50_us": qtile(50), "time_p99_us": qtile(99),
            "time_max_us": float(timed.max()) if timed.size else float("nan"),
            "time_shm_us": shifted_geometric_mean(charged, SHM_SHIFT_US),
            "time_shm_ratio": float("nan"),
            "cost_gap_rel_max": nanmax(gap), "thrust_error_max_N": nanmax(err),
            "iterations_mean": float(np.nanmean(it)) if np.any(~np.isnan(it)) else float("nan"),
            "setup_time_ms": float(g["setup_time_ms"].iloc[0]),
        })
    out = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    if not out.empty:
        best = out.groupby(["tolerance", "set"])["time_shm_us"].transform("min")
        out["time_shm_ratio"] = out["time_shm_us"] / best
    return out


# ------------------------------------------------------------------------------------------
# writing

def bench_meta(scenario: str, *, samples: int, outside_share: float, seed: int, smooth_steps: int,
               tolerances: Sequence[str], allocators: Sequence[str], calibration_ns: float | None,
               command: Sequence[str] | None = None, notes: Sequence[str] = ()) -> dict[str, Any]:
    """Everything the report header needs, gathered once (versions, machine, date, settings)."""
    from .. import __version__
    from ..results import cpu_model, versions

    return {
        "allocbench_version": __version__,
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "cpu_model": cpu_model(), "cpu_cores": os.cpu_count(),
        "scenario": scenario, "samples": samples, "outside_share": outside_share, "seed": seed,
        "smooth_steps": smooth_steps, "tolerances": list(tolerances), "allocators": list(allocators),
        "calibration_ns": calibration_ns, "versions": versions(),
        "command": list(command) if command is not None else list(sys.argv), "notes": list(notes),
    }


def _fmt(v: Any, kind: str = "g") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if kind == "pct":
        return f"{v:.1f}"
    if kind == "us":
        return f"{v:.1f}" if v < 1000 else f"{v:.0f}"
    if kind == "ratio":
        return f"{v:.2f}"
    if kind == "int":
        return f"{int(v)}"
    return f"{v:.1e}"


def _solver_rows(allocators: Sequence[str]) -> list[list[str]]:
    registry = specs()
    rows = []
    for name in allocators:
        spec = registry.get(name)
        if spec is None:
            rows.append([name, "plug-in", "–", "–"])
            continue
        backend = spec.backend or "allocbench"
        version = backend_version(spec.backend) if spec.backend else None
        if version is None:
            from .. import __version__
            version = __version__ if spec.backend is None else "–"
        rows.append([name, spec.family, backend, version])
    return rows


def render_markdown(summary: pd.DataFrame, meta: Mapping[str, Any]) -> str:
    """bench.md from the summary and the meta dict alone (qpbenchmark-style layout)."""
    L: list[str] = []
    L.append(f"# allocbench bench: {meta.get('scenario', '?')}\n")
    cal = meta.get("calibration_ns")
    header = [
        ["allocbench version", str(meta.get("allocbench_version", "?"))],
        ["Date (UTC)", str(meta.get("date_utc", "?"))],
        ["CPU", f"{meta.get('cpu_model', '?')}"],
        ["Cores", str(meta.get("cpu_cores", "?"))],
        ["Scenario", str(meta.get("scenario", "?"))],
        ["Random demands (samples)", str(meta.get("samples", "?"))],
        ["Share outside the attainable set", f"{meta.get('outside_share', float('nan')):.0%}"],
        ["Smooth sequence steps", str(meta.get("smooth_steps", "?"))],
        ["Seed", str(meta.get("seed", "?"))],
        ["Calibration time", "–" if cal is None else f"{cal:.0f} ns"],
        ["Wall time", "–" if meta.get("wall_time_s") is None else f"{meta['wall_time_s']:.0f} s"],
        ["Command", "`" + " ".join(map(str, meta.get("command", []))) + "`"],
    ]
    L.append("Benchmark settings:\n")
    L.append(markdown_table(["", "value"], header, align=["l", "l"]))
    L.append("## Solvers\n")
    allocs = list(dict.fromkeys(summary["allocator"])) if not summary.empty else list(meta.get("allocators", []))
    L.append("Allocators and the versions of their backends:\n")
    L.append(markdown_table(["allocator", "family", "backend", "version"], _solver_rows(allocs),
                            align=["l", "l", "l", "l"]))
    other = {k: v for k, v in (meta.get("versions") or {}).items() if v}
    if other:
        L.append("Library versions:\n")
        L.append(markdown_table(["package", "version"], [[k, v] for k, v in other.items()],
                                align=["l", "l"]))
    L.append("## Results by tolerance preset\n")
    L.append("Rows are allocators and demand sets (random: cold start per demand; smooth: warm starts "
             "kept). Times are per `solve` call in µs; shm = shifted geometric mean "
             f"(shift {SHM_SHIFT_US:g} µs, non-success steps charged at least {FAILURE_PENALTY_US:g} µs), "
             "shm ratio = shm / best shm of the same preset and set (1.0 is best).\n")
    head = ["allocator", "set", "success (%)", "correct (%)", "success inside / outside (%)",
            "failed", "p50 (µs)", "p99 (µs)", "max (µs)", "shm (µs)", "shm ratio",
            "max cost gap", "max |f−f*| (N)", "mean iter."]
    for tol in dict.fromkeys(summary["tolerance"]):
        tol_f, tol_J = ACCURACY[tol]
        sub = summary[summary["tolerance"] == tol]
        rows = [[r.allocator, r.set if getattr(r, "mode", "call") == "call" else f"{r.set} (batch)", _fmt(r.success_rate_pct, "pct"), _fmt(r.correct_rate_pct, "pct"),
                 f"{_fmt(r.success_inside_pct, 'pct')} / {_fmt(r.success_outside_pct, 'pct')}",
                 _fmt(r.failed_steps, "int"), _fmt(r.time_p50_us, "us"), _fmt(r.time_p99_us, "us"),
                 _fmt(r.time_max_us, "us"), _fmt(r.time_shm_us, "us"), _fmt(r.time_shm_ratio, "ratio"),
                 _fmt(r.cost_gap_rel_max), _fmt(r.thrust_error_max_N),
                 "–" if math.isnan(r.iterations_mean) else f"{r.iterations_mean:.1f}"]
                for r in sub.itertuples()]
        L.append(f"### Tolerance preset `{tol}`\n")
        L.append(f"Results for tolerance preset `{tol}` (success: |f−f*| ≤ {tol_f:g}·range or "
                 f"cost gap ≤ {tol_J:g}):\n")
        L.append(markdown_table(head, rows))
    L.append("## Definitions\n")
    L.append("Accuracy tolerances of the reference check per preset:\n")
    L.append(markdown_table(["preset", "tol_f (× max thrust range)", "tol_J (relative cost gap)"],
                            [[p, f"{a:g}", f"{b:g}"] for p, (a, b) in ACCURACY.items()]))
    L.append(
        "- **success**: the answer is usable (an `Allocation`, right shape, finite, inside the box) "
        "**and** max|f − f*| ≤ tol_f · max(f_max − f_min) **or** (J(f) − J*)/max(1, |J*|) ≤ tol_J, "
        "with f* the exact reference solution of problem (6) (`allocators.reference`, KKT-verified). "
        "The allocator's own status does not enter it.\n"
        "- **correct**: the allocator's status is `solved` exactly when the step is a success "
        "(qpbenchmark's correct rate: how often the \"solved\" flag was right).\n"
        f"- **shm**: exp(mean(log(t + s))) − s with s = {SHM_SHIFT_US:g} µs over all steps, a step "
        f"that is not a success counted as max(t, {FAILURE_PENALTY_US:g} µs). A µs shift, not "
        "qpbenchmark's 10 s (which would reduce it to an arithmetic mean at this scale).\n"
        "- **p50 / p99 / max**: over every timed call, successful or not. Timed region: "
        "`perf_counter_ns` around `solve` only; garbage collector off; 5 untimed warm-up calls.\n"
        "- **random** set: every demand solved cold (`reset()` untimed before each solve); "
        "**smooth** set: one sequence, warm starts kept. **(batch)**: the random set solved by one "
        "`solve_batch` call, every demand from the cold start; its times are the call's wall time / N "
        "(throughput: p50 = p99 = max).\n"
        "- **inside / outside**: demand attainable or not (exact LP test).\n")
    notes = list(meta.get("notes", []))
    if notes:
        L.append("## Notes\n")
        L.extend(f"- {n}" for n in notes)
        L.append("")
    return "\n".join(L).rstrip() + "\n"


def write_bench(folder: Path | str, df: pd.DataFrame, summary: pd.DataFrame,
                meta: Mapping[str, Any]) -> None:
    """bench.csv (per step), summary.csv, bench.json (meta), bench.md in `folder`, each atomically.

    bench.md is rendered from summary + meta only, so `read_bench` + `render_markdown` regenerate it.
    """
    from ..results import atomic_write, atomic_write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(folder / "bench.csv", lambda p: df.to_csv(p, index=False))
    atomic_write(folder / "summary.csv", lambda p: summary.to_csv(p, index=False))
    atomic_write_text(folder / "bench.json", json.dumps(dict(meta), indent=2, default=str) + "\n")
    atomic_write_text(folder / "bench.md", render_markdown(summary, meta))


def read_bench(folder: Path | str) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """(per-step df, summary, meta) back from a folder written by `write_bench`."""
    folder = Path(folder)
    df = pd.read_csv(folder / "bench.csv", converters={"error": str, "status": str})
    summary = pd.read_csv(folder / "summary.csv")
    meta = json.loads((folder / "bench.json").read_text(encoding="utf-8"))
    return df, summary, meta


# ------------------------------------------------------------------------------------------
# entry points

def bench_scenario(scenario_path: Path | str, *, samples: int = 1000,
                   tolerances: Sequence[str] = ("default", "high"),
                   allocators: Sequence[str] | None = None, out: Path | str | None = None,
                   outside_share: float = 0.2, seed: int = 0, smooth_steps: int = 500,
                   max_steps: Mapping[str, int] | None = None, progress: Progress | None = None,
                   command: Sequence[str] | None = None, batch: bool = False
                   ) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """Load a scenario, bench it, summarise, and write the folder `out` if given.

    Raises ScenarioError for a bad scenario and AllocatorError for an unknown or unavailable
    allocator name or preset (bad input: checked before anything runs). Allocators default to
    `available_allocators()`; each is used with its own defaults for the
    preset (the scenario's [allocation.options] tables are not applied: the bench compares presets,
    and admm's "default" preset already is the paper's setting). `max_steps` defaults to
    `DEFAULT_MAX_STEPS` (pass {} to run every allocator on every step); the caps that applied are
    listed in the report's notes.
    """
    from ..model.scenario import load_scenario
    from ..model.thrusters import allocation_problem
    from ..sim.timing import calibration_ns

    sc = load_scenario(scenario_path)
    problem = allocation_problem(sc)
    names = list(allocators) if allocators else available_allocators()
    for name in names:          # a typo or an unavailable backend is bad input, not a failed row
        resolve(name)
    for tol in tolerances:
        if tol not in TOLERANCE_PRESETS:
            raise AllocatorError(f"unknown tolerance preset {tol!r}; expected one of "
                                 f"{', '.join(TOLERANCE_PRESETS)}")
    max_steps = dict(DEFAULT_MAX_STEPS if max_steps is None else max_steps)
    start = time.perf_counter()
    calibration = calibration_ns()
    df = run_bench(problem, names, tolerances=tolerances, samples=samples, outside_share=outside_share,
                   seed=seed, smooth_steps=smooth_steps, progress=progress, max_steps=max_steps,
                   batch=batch)
    summary = summarise(df)
    wall = time.perf_counter() - start
    notes = []
    by_cap: dict[str, list[str]] = {}
    for (alloc, tol), g in summary.groupby(["allocator", "tolerance"], sort=False):
        full = {"random": samples, "smooth": smooth_steps}
        if any(int(r.steps) < full[r.set] for r in g.itertuples()):
            runs = ", ".join(f"{r.set} {int(r.steps)}" for r in g.itertuples())
            by_cap.setdefault(str(step_cap(max_steps, alloc, tol)), []).append(f"`{alloc}` [{tol}]: {runs}")
    for cap, items in by_cap.items():
        notes.append(f"Subsampled to at most {cap} steps per set (slow per-call path; random set: "
                     f"stratified to the same share outside; smooth set: the first steps), steps run: "
                     + "; ".join(items) + ".")
    failed = df[df["error"].astype(str) != ""].groupby(["allocator", "tolerance"])["error"].first()
    for (alloc, tol), msg in failed.items():
        notes.append(f"`{alloc}` [{tol}]: unusable answers, e.g. {msg}")
    meta = bench_meta(sc.name, samples=samples, outside_share=outside_share, seed=seed,
                      smooth_steps=smooth_steps, tolerances=tolerances, allocators=names,
                      calibration_ns=calibration, command=command, notes=notes)
    meta["wall_time_s"] = wall
    meta["batch"] = batch
    if out is not None:
        write_bench(out, df, summary, meta)
    return df, summary, meta


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m allocbench.bench SCENARIO [--samples N] [--tolerance P]... [--allocator A]... ...`"""
    p = argparse.ArgumentParser(prog="python -m allocbench.bench", description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--tolerance", action="append", choices=list(TOLERANCE_PRESETS),
                   help="preset, repeatable (default: default and high)")
    p.add_argument("--allocator", action="append", help="repeatable (default: every available one)")
    p.add_argument("--out", default=None)
    p.add_argument("--outside-share", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smooth-steps", type=int, default=500)
    p.add_argument("--max-steps", action="append", default=[], metavar="PATTERN[@PRESET]=N",
                   help="cap the steps per set of matching allocators (added to the default caps)")
    p.add_argument("--batch", action="store_true",
                   help="random set: one solve_batch call per allocator that has one")
    p.add_argument("--no-default-caps", action="store_true",
                   help=f"do not apply the default caps {DEFAULT_MAX_STEPS}")
    args = p.parse_args(argv)
    caps = {} if args.no_default_caps else dict(DEFAULT_MAX_STEPS)
    for item in args.max_steps:
        name, _, n = item.rpartition("=")
        caps[name] = int(n)

    def progress(label: str, done: int, total: int) -> None:
        print(f"[{done}/{total}] {label}", file=sys.stderr, flush=True)

    start = time.perf_counter()
    command = ["python", "-m", "allocbench.bench", *(sys.argv[1:] if argv is None else argv)]
    _, summary, meta = bench_scenario(
        args.scenario, samples=args.samples, tolerances=args.tolerance or ["default", "high"],
        allocators=args.allocator, out=args.out, outside_share=args.outside_share, seed=args.seed,
        smooth_steps=args.smooth_steps, max_steps=caps, progress=progress, command=command,
        batch=args.batch)
    print(render_markdown(summary, meta))
    print(f"wall time {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
