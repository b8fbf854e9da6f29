"""Timing helpers: the calibration kernel that makes solve times comparable across machines.

Regression checks compare solve times as ratios to `calibration_ns()`, measured in the same
process as the allocator's run, just before it (absolute times are noisy across machines; ratios to
a kernel timed the same way are not): a fixed small dense workload of the same scale and call
pattern as one allocation (an 8x6 matvec, a clip and a dot in numpy).
Each call is timed on its own and the median is taken, exactly as solve times are: a batch
timing would include the time the process waited for the CPU on a loaded machine, which the
median of per-call times excludes.
"""

from __future__ import annotations

import contextlib
import gc
import time
from collections.abc import Iterator

import numpy as np

_CALIBRATION_CALLS = 3000


@contextlib.contextmanager
def gc_paused(collect: bool = False) -> Iterator[None]:
    """The garbage collector off for a timed loop (collected first if `collect`), restored after."""
    if collect:
        gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def calibration_ns(calls: int = _CALIBRATION_CALLS) -> float:
    """Median time in ns of one call of the fixed calibration kernel."""
    rng = np.random.default_rng(12345)
    M = rng.standard_normal((8, 6))
    tau = rng.standard_normal(6)
    lo, hi = -np.ones(8) * 0.5, np.ones(8) * 0.5
    times = np.empty(calls)
    clock = time.perf_counter_ns
    for k in range(calls):
        start = clock()
        f = M @ tau
        np.clip(f, lo, hi, out=f)
        float(f @ f)
        times[k] = clock() - start
    return float(np.median(times))
