"""Flying allocators on the demand sets (open loop), timing each solve, judging it by the reference.

Timing
------
- `time.perf_counter_ns()` around `allocator.solve(tau)` only; `reset()`, result checks,
  reference solutions and every metric are outside the timed region: absolute times are noisy
  and only the solve itself is the allocator's cost.
- Each allocator is built once per tolerance (construction timed separately: `setup_time_ms`);
  before each set it is warmed up with `WARMUP_CALLS` = 5 untimed calls on demands of its own
  (K f, f uniform in the box; not the timed demands), then `reset()`.
- The garbage collector is disabled around each timed loop (collected before it).
- Per-call timing is kept clean by construction: `_time_sequence` only calls and stores the raw
  answers; everything else happens in `_evaluate`.
- random set: each demand is solved **cold**, `reset()` called (untimed) before every solve, so
  no warm start carries over between unrelated demands. smooth set: solved in order **with warm
  starts kept** (one `reset()` before the first step), as in a control loop.
- Batch mode (`batch=True`, `allocbench bench --batch`): on the random set (independent cold
  demands) an allocator with `solve_batch(taus) -> (F, iterations, status)` is timed as one
  call over the whole set (`_time_batch`), each row getting `time_ns = total / N` and
  `mode = "batch"`; its answers go through the same `_evaluate`. Allocators without
  `solve_batch`, and the smooth set (warm starts), keep the per-call path (`mode = "call"`).
  Batch times are throughput, not latency: p50 = p99 = max = the mean.

Reference and metrics (per step, all against the exact reference f* of problem (6) from
`allocators.exact.exact_solutions`, computed once per demand set, untimed)
----------------------------------------------------------------------------------------
thrust_error_N   max_i |f_i - f*_i|
cost_gap_rel     (J(f) - J*) / max(1, |J*|),  J the objective of (6)
wrench_residual  ||K f - tau||_2 (N / N m mixed, as the tracking term of (6))
kkt_residual     `allocators.exact.kkt_residual` (scaled; 0 at f*)
Metrics are NaN on unusable rows (raised, not an Allocation, wrong shape, not finite, or outside
the box by more than `sim.loop.BOUND_SLACK`: `sim.loop.check_allocation`).

Success and correct (qpbenchmark's definitions, decided by the reference, never by the solver)
---------------------------------------------------------------------------------------------
success  = usable  and  (thrust_error <= tol_f * max(f_max - f_min)  or  cost_gap_rel <= tol_J)
           with (tol_f, tol_J) = ACCURACY[preset]
correct  = (status == "solved") == success
The allocator's status never enters `success`. See `ACCURACY` for the tolerances per preset and
why. A step that raised or was unusable is recorded with status "failed" (an exception), or the
status the allocator reported (an unusable Allocation), so an unusable answer reported as
"solved" is counted as incorrect, while a raise or a failed construction (status "failed", not a
success) counts as correct: the allocator did not claim a solution (qpbenchmark's convention).
"""

from __future__ import annotations

import fnmatch
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..allocators.base import TOLERANCE_PRESETS, Allocation, AllocationProblem
from ..allocators.exact import exact_solutions, kkt_residual, optimality
from ..allocators.registry import make_allocator
from ..sim.loop import check_allocation
from ..sim.timing import gc_paused
from .demands import SMOOTH_OUTSIDE_SHARE, sample_demands, smooth_demands

__all__ = ["ACCURACY", "DEFAULT_MAX_STEPS", "SETS", "WARMUP_CALLS", "parse_caps", "run_bench", "step_cap"]

SETS = ("random", "smooth")
WARMUP_CALLS = 5

# Accuracy tolerances of the reference check, per preset: (tol_f, tol_J).
#   tol_f: max |f - f*| relative to the largest thrust range (110 N for the BlueROV2: 1e-3 -> 0.11 N)
#   tol_J: relative cost gap (J - J*) / max(1, |J*|)
# A step succeeds if EITHER holds: f may be off along directions the cost hardly sees (the null
# space of K is penalised only by H: eigenvalue 1 of P versus up to 8e3) while the answer is optimal
# to the cost tolerance, and conversely.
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


@dataclass
class _Raw:
    """What the timed loop stores, nothing more: answers, times, errors."""

    results: list[Any] = field(default_factory=list)  # one answer per row (None when it raised)
    time_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # -1: not timed
    errors: list[str | None] = field(default_factory=list)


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
    rows = [np.array(t) for t in taus]  # fresh contiguous arrays, built untimed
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
    return {
        "time_ns": nan,
        "status": ["failed"] * n,
        "iterations": nan,
        "usable": np.zeros(n, bool),
        "error": [error] * n,
        "thrust_error_N": nan,
        "cost_gap_rel": nan,
        "wrench_residual": nan,
        "kkt_residual": nan,
    }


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
    for i in np.flatnonzero(usable):
        kkt[i] = kkt_residual(problem, taus[i], F[i])
    times = raw.time_ns.astype(float)
    times[times < 0] = np.nan
    return {
        "time_ns": times,
        "status": status,
        "iterations": iterations,
        "usable": usable,
        "error": errors,
        "thrust_error_N": thrust_error,
        "cost_gap_rel": cost_gap,
        "wrench_residual": wrench,
        "kkt_residual": kkt,
    }


def _success(problem: AllocationProblem, tolerance: str, cols: Mapping[str, Any]) -> np.ndarray:
    tol_f, tol_J = ACCURACY[tolerance]
    span = float(np.max(np.asarray(problem.f_max) - np.asarray(problem.f_min)))
    with np.errstate(invalid="ignore"):
        ok = (np.asarray(cols["thrust_error_N"]) <= tol_f * span) | (np.asarray(cols["cost_gap_rel"]) <= tol_J)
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
    idx = np.concatenate([np.flatnonzero(outside)[:n_out], np.flatnonzero(~outside)[: cap - n_out]])
    return np.sort(idx)


def parse_caps(items: Iterable[str], default_caps: bool = True) -> dict[str, int]:
    """Step caps from "PATTERN[@PRESET]=N" items (`allocbench bench --max-steps`), added to
    `DEFAULT_MAX_STEPS` unless not `default_caps`. ValueError on an item that does not parse."""
    caps = dict(DEFAULT_MAX_STEPS) if default_caps else {}
    for item in items:
        name, _, n = item.rpartition("=")
        try:
            steps = int(n)
        except ValueError:
            steps = -1
        if not name or steps < 0:
            raise ValueError(f"--max-steps {item!r}: expected PATTERN[@PRESET]=N with N a count >= 0")
        caps[name] = steps
    return caps


@dataclass
class _DemandSets:
    """The demand sets of one bench, their exact references and the untimed warm-up demands."""

    sets: dict[str, tuple[np.ndarray, np.ndarray, bool]]  # name -> (taus, outside, cold)
    refs: dict[str, np.ndarray]
    warmup: list[np.ndarray]


def _demand_sets(
    problem: AllocationProblem, samples: int, outside_share: float, seed: int, smooth_steps: int
) -> _DemandSets:
    random_taus, random_out = sample_demands(problem, samples, outside_share, seed)
    sets: dict[str, tuple[np.ndarray, np.ndarray, bool]] = {"random": (random_taus, random_out, True)}
    if smooth_steps > 0:
        smooth_taus, smooth_out = smooth_demands(problem, smooth_steps, seed, SMOOTH_OUTSIDE_SHARE)
        sets["smooth"] = (smooth_taus, smooth_out, False)
    refs = {name: exact_solutions(problem, taus) for name, (taus, _, _) in sets.items()}
    # warm-up demands: K f, f uniform in the box, from their own stream (not the timed demands)
    warm_f = np.random.default_rng(seed + 104729).uniform(problem.f_min, problem.f_max, size=(WARMUP_CALLS, problem.n))
    warmup = [np.array(row) for row in warm_f @ np.asarray(problem.K).T]
    return _DemandSets(sets, refs, warmup)


def _build(
    factory: Callable[..., Any], problem: AllocationProblem, tolerance: str, options: Mapping[str, Any]
) -> tuple[Any, str | None, float]:
    """(allocator or None, construction error or None, setup time in ms or NaN)."""
    t0 = time.perf_counter()
    try:
        alloc = factory(problem, tolerance=tolerance, **dict(options))
    except KeyboardInterrupt:
        raise
    except BaseException as exc:
        return None, f"construction raised {type(exc).__name__}: {exc}", np.nan
    return alloc, None, (time.perf_counter() - t0) * 1e3


def _bench_set(
    problem: AllocationProblem,
    alloc: Any,
    build_error: str | None,
    demands: _DemandSets,
    set_name: str,
    idx: np.ndarray,
    batch: bool,
    batch_threads: int,
) -> tuple[str, dict[str, Any]]:
    """(mode, per-step columns) of one allocator on the steps `idx` of one set, warm-up included."""
    taus, _, cold = demands.sets[set_name]
    taus_k, ref_k = taus[idx], demands.refs[set_name][idx]
    mode = "batch" if batch and cold and hasattr(alloc, "solve_batch") else "call"
    if build_error is not None:
        return mode, _failed_frame(len(idx), build_error)
    if mode == "batch":
        _ignoring_errors(alloc.solve_batch, np.array(demands.warmup))  # warm-up, untimed
        return mode, _evaluate(problem, taus_k, ref_k, _time_batch(alloc, taus_k, batch_threads))
    for tau in demands.warmup:  # warm-up, untimed
        _ignoring_errors(alloc.solve, np.array(tau))
    _ignoring_errors(alloc.reset)
    return mode, _evaluate(problem, taus_k, ref_k, _time_sequence(alloc, taus_k, cold))


def _block_frame(
    problem: AllocationProblem,
    label: str,
    tol: str,
    set_name: str,
    idx: np.ndarray,
    outside: np.ndarray,
    mode: str,
    cols: dict[str, Any],
    setup_ms: float,
) -> pd.DataFrame:
    """The rows of one (allocator, tolerance, set) block, with its success and correct columns."""
    success = _success(problem, tol, cols)
    solved = np.array([s == "solved" for s in cols["status"]], dtype=bool)
    return pd.DataFrame(
        {
            "allocator": label,
            "tolerance": tol,
            "set": set_name,
            "step": idx,
            "outside": outside[idx],
            "mode": mode,
            **cols,
            "success": success,
            "correct": solved == success,
            "setup_time_ms": setup_ms,
        }
    )


def run_bench(
    problem: AllocationProblem,
    allocators: Sequence[AllocatorEntry],
    tolerances: Sequence[str] = ("default",),
    samples: int = 1000,
    outside_share: float = 0.2,
    seed: int = 0,
    smooth_steps: int = 500,
    progress: Progress | None = None,
    *,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    max_steps: Mapping[str, int] | None = None,
    batch: bool = False,
    batch_threads: int = 1,
) -> pd.DataFrame:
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
    (perf_counter_ns around solve, or the batch call / N; NaN when not called), mode (call | batch),
    status (the allocator's own; "failed" when it raised or could not be built), iterations, usable,
    error, thrust_error_N, cost_gap_rel, wrench_residual, kkt_residual, success, correct,
    setup_time_ms. See the module docstring for the definitions. An allocator that cannot be built,
    or raises, gives failed rows; the others are benchmarked as usual.
    """
    for tol in tolerances:
        if tol not in TOLERANCE_PRESETS:
            raise ValueError(f"unknown tolerance preset {tol!r}; expected one of {', '.join(TOLERANCE_PRESETS)}")
    entries = [_entry(e) for e in allocators]
    options = options or {}
    max_steps = dict(max_steps or {})
    demands = _demand_sets(problem, samples, outside_share, seed, smooth_steps)

    frames: list[pd.DataFrame] = []
    total = len(entries) * len(tolerances) * len(demands.sets)
    for label, factory in entries:
        for tol in tolerances:
            cap = step_cap(max_steps, label, tol)
            alloc, build_error, setup_ms = _build(factory, problem, tol, options.get(label, {}))
            for set_name, (_, outside, cold) in demands.sets.items():
                idx = _subsample(outside, cap, cold)
                mode, cols = _bench_set(problem, alloc, build_error, demands, set_name, idx, batch, batch_threads)
                frames.append(_block_frame(problem, label, tol, set_name, idx, outside, mode, cols, setup_ms))
                if progress is not None:
                    progress(f"{label} [{tol}, {set_name}]", len(frames), total)
            del alloc
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    df.attrs.update(
        {
            "samples": samples,
            "outside_share": outside_share,
            "seed": seed,
            "smooth_steps": smooth_steps,
            "max_steps": max_steps,
        }
    )
    return df
