"""Closed-loop steps per second: lockstep `ab.simulate_many` vs `ab.simulate` flown N times vs the
plain-numpy loop of benchmarks/bench_simulation.py, measured in one run.

Flights: the steady-current helix (scenarios/bluerov2_heavy_circle_current.toml) with 10 % controller
model error, 64 variants (current direction and seed: each its own plant and controller model) cycled
over the N flights; every flight is its own lane (its own state and allocator workspace). Steps per
flight: min(2000, budget / N) (2.5 s of flight at N = 4096, so that the recorded rows of a batch stay
well under a gigabyte). Every time is the best of --repeat runs (default 3), lockstep and simulate
alike, after one untimed run of each: on shared vCPUs single runs of the same batch vary by up to 2x.

Columns (steps/s = flights x steps / wall seconds; "per core" divides by numba's thread count):
    lockstep loop   simulate_many's stepping loop alone (run.info["lockstep"]["loop_s"])
    lockstep e2e    the whole simulate_many call (setup, loop, timeseries frames, metrics)
    simulate        ab.simulate(optimality=False) flown one flight after the other over the same
                    scenarios (at most --simulate-max of them: its steps/s does not depend on N)
    numpy           bench_simulation.NumpyLoop (pinv + clip in plain numpy) on the first scenario
optimality=False everywhere: the optimality pass is post-processing against the exact QP, not the loop.

    python benchmarks/bench_lockstep.py                        # N = 1, 32, 256, 4096; admm and wls
    python benchmarks/bench_lockstep.py --sizes 256 --allocators admm --profile
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import pstats
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

import allocbench as ab
from allocbench.sweep.edit import dump_toml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_simulation import NumpyLoop  # noqa: E402

SCENARIO = ROOT / "scenarios" / "bluerov2_heavy_circle_current.toml"


def scenarios(N: int, steps: int, distinct: int = 64) -> list:
    """N flights of the current helix, `steps` control periods each: `distinct` variants (parsed once),
    repeated (every flight is its own lane with its own state all the same)."""
    base = tomllib.loads(ab.load_scenario(SCENARIO).source_text)  # its vehicle file merged in
    dt = base["simulation"]["dt"]
    out = []
    for i in range(min(N, distinct)):
        d = tomllib.loads(dump_toml(base))
        d["trajectory"]["duration"] = steps * dt
        d["trajectory"]["ramp_time"] = min(5.0, steps * dt / 2)
        d["current"]["sideslip_deg"] = float((37 * i) % 360)  # whole degrees
        d["controller"]["model_error"] = 0.1
        d["simulation"]["seed"] = i
        out.append(ab.parse_scenario(dump_toml(d)))
    return [out[i % len(out)] for i in range(N)]


def loop_seconds(runs) -> float:
    """Wall seconds of the stepping loops of simulate_many's Runs (each batch's loop_s once)."""
    return sum({r.info["lockstep"]["batch_index"]: r.info["lockstep"]["loop_s"] for r in runs}.values())


def seconds(fn) -> float:
    """Wall seconds of one fn() call."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def measure(alloc: str, N: int, budget: int, simulate_max: int, repeat: int) -> dict:
    """Seconds of the lockstep loop, of the whole simulate_many call and of the simulate flights: each the
    best of `repeat` runs (the run the machine disturbed least; the same rule on every side of a ratio),
    after one untimed run of each (in a VM the first touch of memory fresh from the host is several times
    slower than later ones, and the batch's recorder rows are written inside the loop)."""
    steps = max(50, min(2000, budget // N))
    scs = scenarios(N, steps)
    m = min(N, simulate_max)
    ab.simulate_many(scs, alloc, optimality=False)  # untimed (its Runs are dropped at once)
    ab.simulate(scs[0], alloc, optimality=False)
    loop = e2e = single = float("inf")
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        runs = ab.simulate_many(scs, alloc, optimality=False)
        e2e = min(e2e, time.perf_counter() - t0)
        loop = min(loop, loop_seconds(runs))
        paths = sorted({r.info["lockstep"]["path"] for r in runs})
        del runs
        single = min(single, seconds(lambda: [ab.simulate(sc, alloc, optimality=False) for sc in scs[:m]]))
    return {
        "N": N,
        "steps": steps,
        "path": "+".join(paths),
        "loop": N * steps / loop,
        "e2e": N * steps / e2e,
        "simulate": m * steps / single,
        "scs": scs,
    }


def numpy_rate(sc, repeat: int) -> float:
    """Steps/s of the plain-numpy loop on `sc`, best of `repeat` runs."""
    loops = [NumpyLoop(sc) for _ in range(repeat)]
    return loops[0].steps / min(seconds(loop.run) for loop in loops)


def main(argv=None) -> int:
    import warnings

    warnings.simplefilter("ignore")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1,32,256,4096")
    p.add_argument("--allocators", default="admm,wls")
    p.add_argument("--budget", type=int, default=1_000_000, help="flights x steps per batch (default 1e6)")
    p.add_argument("--simulate-max", type=int, default=128, help="at most this many ab.simulate flights per size")
    p.add_argument("--repeat", type=int, default=3, help="best of this many runs of every measurement (default 3)")
    p.add_argument("--profile", action="store_true", help="cProfile one simulate_many call per size")
    args = p.parse_args(argv)
    import numba

    from allocbench.dynamics import warm_up

    warm_up()
    cores = numba.get_num_threads()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(
        f"threads {cores}; budget {args.budget} flight-steps per batch; numpy loop and ab.simulate single-threaded; "
        f"best of {args.repeat} runs each"
    )
    head = (
        f"{'alloc':6} {'N':>5} {'steps':>5} {'lockstep loop':>14} {'per core':>9} {'lockstep e2e':>13} "
        f"{'simulate':>9} {'numpy':>8} {'loop/sim':>9} {'e2e/sim':>8} {'loop/numpy':>10}  path"
    )
    print(head)
    for alloc in args.allocators.split(","):
        for n in (2, 8):  # compile / load the serial and the parallel kernels, untimed
            ab.simulate_many(scenarios(n, 50), alloc, optimality=False)
        for N in sizes:
            r = measure(alloc, N, args.budget, args.simulate_max, args.repeat)
            npy = numpy_rate(r["scs"][0], args.repeat)
            print(
                f"{alloc:6} {N:5d} {r['steps']:5d} {r['loop']:14,.0f} {r['loop'] / cores:9,.0f} {r['e2e']:13,.0f} "
                f"{r['simulate']:9,.0f} {npy:8,.0f} {r['loop'] / r['simulate']:9.1f} {r['e2e'] / r['simulate']:8.1f} "
                f"{r['loop'] / npy:10.1f}  {r['path']}",
                flush=True,
            )
            if args.profile:
                pr = cProfile.Profile()
                pr.enable()
                ab.simulate_many(r["scs"], alloc, optimality=False)
                pr.disable()
                pstats.Stats(pr).sort_stats("tottime").print_stats(15)
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
