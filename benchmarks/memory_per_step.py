"""Peak resident memory of a flight and of a lockstep batch: the figures of execution.pool
(FLYING_BYTES_PER_VALUE, LOCKSTEP_BYTES_PER_VALUE, HELD_BYTES_PER_VALUE, WORKER_BYTES).

Each measurement is one fresh process: import and warm up, then fly the CI helix
(scenarios/ci/bluerov2_heavy_circle_current.toml, BlueROV2 Heavy, 52 timeseries columns, dt = 0.01 s)
for DURATION seconds, and print ru_maxrss (resource.getrusage) before and after, in bytes. The per-step
figure is the difference of two durations' peaks over the difference in steps (the fixed costs cancel):

    python benchmarks/memory_per_step.py one 300 1 pinv       # sweep.cells.run_cell, the per-cell path
    python benchmarks/memory_per_step.py one 1200 1 pinv
    python benchmarks/memory_per_step.py one 600 1 pinv,wls   # a second allocator's flight, held
    python benchmarks/memory_per_step.py many 60 8 pinv       # sim.lockstep.simulate_many, 8 flights
    python benchmarks/memory_per_step.py many 300 8 pinv
    python benchmarks/memory_per_step.py many 300 16 pinv

Run the first call once untimed in a fresh checkout: a cold numba cache compiles in the process and
inflates its peak.
"""

from __future__ import annotations

import resource
import sys
import tomllib
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    mode, duration, flights = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    allocators = sys.argv[4].split(",") if len(sys.argv) > 4 else ["pinv"]
    from allocbench.dynamics import warm_up
    from allocbench.model.scenario import parse_scenario
    from allocbench.sweep import dump_toml

    warm_up()
    data = tomllib.loads((ROOT / "scenarios" / "ci" / "bluerov2_heavy_circle_current.toml").read_text())
    data["trajectory"]["duration"] = duration
    data["vehicle"]["file"] = str(ROOT / "vehicles" / "bluerov2_heavy.toml")
    warnings.simplefilter("ignore")
    scenarios = []
    for seed in range(flights):
        data.setdefault("simulation", {})["seed"] = seed
        scenarios.append(parse_scenario(dump_toml(data), "memory"))
    steps = scenarios[0].simulation.steps(duration)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    if mode == "one":
        from allocbench.sweep.cells import run_cell

        run_cell({"cell": "c", "text": dump_toml(data), "allocators": allocators, "tolerance": None})
    else:
        from allocbench.sim.lockstep import simulate_many

        kept = [simulate_many(scenarios, a, parallel=False) for a in allocators]  # held, as a batch task does
        del kept
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(f"{mode} {','.join(allocators)} {duration:g} s x {flights}: {steps} steps, peak {before} -> {after} bytes")


if __name__ == "__main__":
    main()
