"""Where a lockstep step's time goes: a batch of benchmarks/bench_lockstep.py flown under `perf record`,
with the numba kernels named.

numba's JIT code has no symbols for perf. This script compiles the kernels afresh (in a temporary
NUMBA_CACHE_DIR: code loaded from the cache keeps no LLVM module to read addresses from) and writes
/tmp/perf-PID.map, the file perf reads for the names of JIT code (each function from its address up to
the next one's). With the physics helpers inlined into the step kernels, the names are the kernels
themselves: loop_advance (thrusters, faults, RK4, divergence tests), loop_prelude (reference and
computed-torque controller), the allocator's kernel, the lane loop, and NRT_incref / NRT_decref (numba's
reference counting of array views). Compile time lands in libllvmlite and Python: read the JIT rows.

    perf record -F 4000 -o /tmp/lockstep.data python benchmarks/profile_lockstep.py admm
    perf report -i /tmp/lockstep.data --no-children --sort dso,sym | grep JIT | head -20

--serial flies the batch with parallel=False (the serial kernels the sweep's worker processes use);
otherwise numba's thread count is set to 1, so that one thread's samples are read.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import warnings
from pathlib import Path

os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="allocbench-profile-")  # before numba is imported

import numba  # noqa: E402
import numpy as np  # noqa: E402

import allocbench as ab  # noqa: E402
from allocbench.dynamics import lockstep_kernels  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_lockstep import loop_seconds, scenarios  # noqa: E402


def write_perf_map(dispatchers) -> int:
    """/tmp/perf-PID.map with every function compiled into the dispatchers' builds; returns their count."""
    names = {}
    for dispatcher in dispatchers:
        for cres in dispatcher.overloads.values():
            library = cres.library
            for fn in library._final_module.functions:  # numba internals: the linked LLVM module
                if not fn.is_declaration:
                    address = library.get_pointer_to_function(fn.name)
                    if address:
                        names[address] = fn.name
    addresses = sorted(names)
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as f:
        for here, after in zip(addresses, addresses[1:] + [addresses[-1] + 4096]):
            f.write(f"{here:x} {min(after - here, 1 << 20):x} {names[here]}\n")
    return len(addresses)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("allocator", nargs="?", default="admm")
    p.add_argument("--lanes", type=int, default=256)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=3, help="batches flown after the map is written")
    p.add_argument("--serial", action="store_true", help="parallel=False (the sweep workers' kernels)")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    np.seterr(all="ignore")
    parallel = not args.serial
    if parallel:
        numba.set_num_threads(1)
    scs = scenarios(args.lanes, args.steps)
    ab.simulate_many(scs[:16], args.allocator, optimality=False, parallel=parallel)  # compiles the kernels
    count = write_perf_map([lockstep_kernels.lanes_run, lockstep_kernels.lanes_run_parallel])
    print(f"{count} functions named in /tmp/perf-{os.getpid()}.map", flush=True)
    for _ in range(args.repeat):
        runs = ab.simulate_many(scs, args.allocator, optimality=False, parallel=parallel)
        ns = loop_seconds(runs) / (args.lanes * args.steps) * 1e9
        print(f"{args.allocator}: {ns:.0f} ns per lane-step, one thread", flush=True)
        del runs
    return 0


if __name__ == "__main__":
    sys.exit(main())
