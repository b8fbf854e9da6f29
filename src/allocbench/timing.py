"""Timing helpers: the calibration kernel that makes solve times comparable across machines.

Regression checks compare solve times as ratios to `calibration_ns()`, measured in the same
process as the run (DESIGN §6): a fixed small dense workload of the same scale and call pattern
as one allocation (an 8x6 matvec, a clip and a norm in numpy).
"""

from __future__ import annotations

import time

import numpy as np

_CALIBRATION_REPEATS = 2000
_CALIBRATION_BATCHES = 7


def calibration_ns() -> float:
    """Median time in ns of one call of the fixed calibration kernel (median of 7 batches)."""
    rng = np.random.default_rng(12345)
    M = rng.standard_normal((8, 6))
    tau = rng.standard_normal(6)
    lo, hi = -np.ones(8) * 0.5, np.ones(8) * 0.5
    batches = []
    for _ in range(_CALIBRATION_BATCHES):
        start = time.perf_counter_ns()
        for _ in range(_CALIBRATION_REPEATS):
            f = M @ tau
            np.clip(f, lo, hi, out=f)
            float(f @ f)
        batches.append((time.perf_counter_ns() - start) / _CALIBRATION_REPEATS)
    return float(np.median(batches))
