"""Per-call cost of the classic allocators against DAQP, batch throughput, and the exact reference's cost.

Targets (ratios measured side by side in one process, never asserted in tests):

(1) per call, on the same smooth wrench sequence (`bench.smooth_sequence` of the bundled current
    scenario's BlueROV2 Heavy problem, warm starts kept, the paper's / default settings):
    `admm` <= 0.5x DAQP; `admm-box`, `pinv`, `pinv-scaled`, `pinv-redistributed`, `wls` <= 1x DAQP.
    DAQP is measured twice: the registered `daqp` allocator (native.py: persistent `daqp.Model`,
    q = -K^T tau, `BoxFinish`) and a bare `daqp.Model` loop (setup once; per call only
    `update(f=q)` + `solve()`, q computed by one matvec; no clip, no Allocation).
    Each repetition runs every allocator over the whole sequence (reset() first, untimed) in a
    rotated order; per allocator the median per-call time of the repetition; printed: the median
    over repetitions of those medians and of the per-repetition ratios.
(4) batch: `solve_batch(taus)` on N independent demands (`bench.sample_demands`, 20 % outside the
    attainable set), against per-call solves of the same demands from a cold start (reset()
    untimed before each call, as `bench`'s random set). Throughput ratio = mean per-call time /
    (batch wall time / N) (means: throughput is total time; the iteration counts have tails),
    median over interleaved repetitions, for 1 and 2 threads; the batch answer is checked
    against the per-call answers (max |difference| printed; 0 = bit-identical). The target is
    the paper's `admm` and the pseudoinverse family; `wls` and `admm-box` are printed too.
(5) the exact reference: `reference.exact_solutions` per step, the step-by-step path it used
    to be (`reference._exact_solutions_stepwise`) against the batched certify-then-fallback
    path, on the smooth sequence and on the random set, and `optimality(problem, taus, thrusts)`
    with an allocator's own answers as the active-set guess (what `simulate` does after a run).

    python benchmarks/bench_allocators.py                    # everything, 7 repetitions
    python benchmarks/bench_allocators.py --only percall --repeats 9
    python benchmarks/bench_allocators.py --profile admm     # + cProfile of one allocator's loop
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import pstats
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "bluerov2_heavy_circle_current.toml"

PER_CALL = ("pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm", "admm-box")
TARGET = {"admm": 0.5}  # others: 1.0
BATCH = ("pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm", "admm-box")
BATCH_TARGET = ("pinv", "pinv-scaled", "pinv-redistributed", "admm")  # "batch ADMM / pseudoinverse"


def load_problem():
    from allocbench.model.scenario import load_scenario
    from allocbench.model.thrusters import allocation_problem

    return allocation_problem(load_scenario(SCENARIO))


class BareDaqp:
    """daqp.Model set up once; per call update(f=q), solve(). Returns the raw tuple."""

    name = "daqp.Model (bare)"

    def __init__(self, problem):
        import daqp

        P = np.array(problem.P) * problem.solver_scale
        self._q_of_tau = -np.array(problem.K.T)
        self._model = daqp.Model()
        n = problem.n
        self._model.setup(
            P,
            np.zeros(n),
            np.zeros((0, n)),
            np.array(problem.f_max),
            np.array(problem.f_min),
            np.zeros(n, dtype=np.intc),
        )
        self.solve_fn = self._make()

    def _make(self):
        m, Q = self._model, self._q_of_tau
        update, solve = m.update, m.solve

        def call(tau):
            update(f=Q @ tau)
            return solve()

        return call

    def reset(self):
        pass


def _time_calls(fn, rows, reset=None):
    """Per-call ns of fn(row) over rows (gc off); reset() before each call if given (untimed)."""
    clock = time.perf_counter_ns
    out = np.empty(len(rows), dtype=np.int64)
    gc.collect()
    gc.disable()
    try:
        for k, tau in enumerate(rows):
            if reset is not None:
                reset()
            t0 = clock()
            fn(tau)
            out[k] = clock() - t0
    finally:
        gc.enable()
    return out


def per_call(problem, steps, repeats):
    from allocbench.allocators import make_allocator
    from allocbench.bench import smooth_sequence

    taus = smooth_sequence(problem, steps, seed=0)
    rows = [np.array(t) for t in taus]
    built = {"daqp": make_allocator("daqp", problem)}
    bare = BareDaqp(problem)
    for name in PER_CALL:
        built[name] = make_allocator(name, problem)
    entries = [(name, a.solve, a.reset) for name, a in built.items()]
    entries.append((bare.name, bare.solve_fn, bare.reset))
    for _, fn, reset in entries:  # warm-up, untimed
        reset()
        for t in rows[:20]:
            fn(t)
    med = {name: [] for name, _, _ in entries}
    for r in range(repeats):
        order = entries[r % len(entries) :] + entries[: r % len(entries)]
        for name, fn, reset in order:
            reset()
            med[name].append(float(np.median(_time_calls(fn, rows))) / 1e3)
    iters = {}
    for name in PER_CALL:
        a = built[name]
        a.reset()
        its = [a.solve(t).iterations for t in rows]
        iters[name] = None if its[0] is None else float(np.mean(its))
    print(
        f"\n(1) per call, smooth sequence of {steps} steps, median of {repeats} interleaved repetitions "
        f"(per-call median within each)"
    )
    print(
        f"{'allocator':22s} {'median µs':>10s} {'/daqp':>7s} {'/bare':>7s} {'target':>7s} "
        f"{'mean it':>8s}  ok vs daqp / vs bare"
    )
    for name, _, _ in entries:
        m = statistics.median(med[name])
        r1 = statistics.median(x / y for x, y in zip(med[name], med["daqp"]))
        r2 = statistics.median(x / y for x, y in zip(med[name], med[bare.name]))
        target = TARGET.get(name, 1.0) if name in PER_CALL else None
        it = iters.get(name)
        ok = "" if target is None else f"{'yes' if r1 <= target else 'NO'} / {'yes' if r2 <= target else 'NO'}"
        print(
            f"{name:22s} {m:10.2f} {r1:7.2f} {r2:7.2f} "
            f"{'' if target is None else f'{target:.2f}':>7s} {'' if it is None else f'{it:.2f}':>8s}  {ok}"
        )
    return {name: statistics.median(v) for name, v in med.items()}


def batch(problem, samples, repeats):
    from allocbench.allocators import make_allocator
    from allocbench.bench import sample_demands

    taus, _ = sample_demands(problem, samples, outside_share=0.2, seed=1)
    taus = np.ascontiguousarray(taus)
    rows = [np.array(t) for t in taus]
    print(
        f"\n(4) batch over {samples} independent demands (20 % unattainable): cold per-call solve() "
        f"vs solve_batch (1 and 2 threads); median of {repeats} interleaved repetitions"
    )
    print(
        f"{'allocator':22s} {'call µs mean':>11s} {'batch µs/QP':>11s} {'x (1 thr)':>9s} "
        f"{'x (2 thr)':>9s} {'mean it':>7s} {'max |diff|':>10s}  ok (>= 10x, 1 thread)"
    )
    for name in BATCH:
        a = make_allocator(name, problem)
        if not hasattr(a, "solve_batch"):
            print(f"{name:22s} (no solve_batch)")
            continue
        a.solve_batch(taus[:10])  # warm-up, untimed
        m = min(samples, 2000)
        ref = np.array([(a.reset(), a.solve(t))[1].thrust for t in rows[:m]])
        F, its, status = a.solve_batch(taus)
        diff = float(np.abs(F[:m] - ref).max())
        pc, b1, b2 = [], [], []
        for _ in range(repeats):
            pc.append(float(np.mean(_time_calls(a.solve, rows, a.reset))) / 1e3)  # throughput: mean
            for threads, out in ((1, b1), (2, b2)):
                gc.collect()
                gc.disable()
                t0 = time.perf_counter_ns()
                a.solve_batch(taus, threads=threads)
                out.append((time.perf_counter_ns() - t0) / samples / 1e3)
                gc.enable()
        r1 = statistics.median(x / y for x, y in zip(pc, b1))
        r2 = statistics.median(x / y for x, y in zip(pc, b2))
        it = "" if its[0] < 0 else f"{its.mean():.2f}"
        print(
            f"{name:22s} {statistics.median(pc):11.2f} {statistics.median(b1):11.3f} {r1:9.1f} "
            f"{r2:9.1f} {it:>7s} {diff:10.1e}  {'yes' if r1 >= 10 else 'NO'}"
            f"{'' if name in BATCH_TARGET else ' (beyond the target)'}"
        )


def reference_cost(problem, steps, samples, repeats):
    from allocbench.allocators import exact as reference
    from allocbench.allocators import make_allocator
    from allocbench.bench import sample_demands, smooth_sequence

    smooth = smooth_sequence(problem, steps, seed=0)
    rand, _ = sample_demands(problem, samples, outside_share=0.2, seed=1)
    stepwise = getattr(reference, "_exact_solutions_stepwise", None)
    batched = stepwise is not None
    print(
        f"\n(5) exact reference, µs per step, median of {repeats} interleaved repetitions; 'cold' = "
        f"operator cache cleared first (a fresh process), 'warm' = second run of the same problem"
    )
    print(
        f"{'demands':26s} {'stepwise':>9s} {'cold':>8s} {'warm':>8s} {'x cold':>7s} {'x warm':>7s} "
        f"{'max |diff| N':>12s} {'max kkt':>8s}"
    )
    guesses = {}
    for name in ("pinv", "admm", "wls"):
        a = make_allocator(name, problem)
        a.reset()
        guesses[name] = np.array([a.solve(t).thrust for t in smooth])
    cases = [("smooth, no guess", smooth, None), ("random, no guess", rand, None)]
    cases += [(f"smooth, guess = {n}", smooth, g) for n, g in guesses.items()]
    for label, taus, guess in cases:
        old, cold, warm = [], [], []
        F_old = F_new = None
        kw = {} if guess is None or not batched else {"guesses": guess}
        for _ in range(repeats):
            if batched:
                t0 = time.perf_counter()
                F_old = stepwise(problem, taus)
                old.append((time.perf_counter() - t0) / len(taus) * 1e6)
                reference._CACHE.clear()
            for out in (cold, warm):
                t0 = time.perf_counter()
                F_new = reference.exact_solutions(problem, taus, **kw)
                out.append((time.perf_counter() - t0) / len(taus) * 1e6)
        if not batched:
            print(f"{label:26s} {statistics.median(cold):9.1f}  (step by step: the code before this change)")
            continue
        diff = float(np.abs(F_old - F_new).max())
        kkt = float(reference.kkt_residuals(problem, taus, F_new).max())
        x1 = statistics.median(x / y for x, y in zip(old, cold))
        x2 = statistics.median(x / y for x, y in zip(old, warm))
        print(
            f"{label:26s} {statistics.median(old):9.1f} {statistics.median(cold):8.2f} "
            f"{statistics.median(warm):8.2f} {x1:7.1f} {x2:7.1f} {diff:12.1e} {kkt:8.1e}"
        )


def profile(problem, name, steps):
    from allocbench.allocators import make_allocator
    from allocbench.bench import smooth_sequence

    rows = [np.array(t) for t in smooth_sequence(problem, steps, seed=0)]
    a = make_allocator(name, problem) if name != "reference" else None
    pr = cProfile.Profile()
    if a is None:
        from allocbench.allocators.exact import exact_solutions

        taus = np.array(rows)
        pr.enable()
        exact_solutions(problem, taus)
        pr.disable()
    else:
        for t in rows[:20]:
            a.solve(t)
        a.reset()
        pr.enable()
        for _ in range(5):
            for t in rows:
                a.solve(t)
        pr.disable()
    print(f"\ncProfile of {name} ({steps} steps{'' if a is None else ' x 5'}):")
    pstats.Stats(pr, stream=sys.stdout).sort_stats("tottime").print_stats(12)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000, help="smooth sequence length (per call, reference)")
    ap.add_argument("--samples", type=int, default=20000, help="independent demands for the batch part")
    ap.add_argument("--repeats", type=int, default=7, help="interleaved repetitions (>= 5)")
    ap.add_argument("--only", choices=("percall", "batch", "reference"), action="append")
    ap.add_argument("--profile", metavar="ALLOCATOR", help="also cProfile one allocator (or 'reference')")
    args = ap.parse_args(argv)
    problem = load_problem()
    parts = args.only or ("percall", "batch", "reference")
    t0 = time.perf_counter()
    if "percall" in parts:
        per_call(problem, args.steps, args.repeats)
    if "batch" in parts:
        batch(problem, args.samples, args.repeats)
    if "reference" in parts:
        reference_cost(problem, args.steps, min(args.samples, 2000), max(3, args.repeats // 2))
    if args.profile:
        profile(problem, args.profile, args.steps)
    print(f"\n[{time.perf_counter() - t0:.0f} s]")


if __name__ == "__main__":
    main()
