"""Statistics of a bench: one row per allocator x tolerance x set, from the per-step rows alone.

success / correct rates in %, p50 / p99 / max of the measured solve times in µs (every timed
call, successful or not), the shifted geometric mean (shm) of the solve times with the shift
`SHM_SHIFT_US` = 10 µs, in which every step that is not a success is charged
max(its time, `FAILURE_PENALTY_US` = 1 ms), and that shm as a ratio to the best allocator of the
same tolerance and set (1.0 = best).

The shift is µs-scale: qpbenchmark's 10 *seconds* would turn the shm into an arithmetic mean on
solves of a few µs. The failure penalty is fixed, independent of the other allocators, so that
runs stay comparable: 10-100x the persistent solvers' solve times here and a tenth of a 100 Hz
control period; slower steps keep their own, larger time.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..analysis.compare import shifted_geometric_mean

__all__ = ["FAILURE_PENALTY_US", "SHM_SHIFT_US", "SUMMARY_COLUMNS", "summarise"]

SHM_SHIFT_US = 10.0
FAILURE_PENALTY_US = 1000.0

SUMMARY_COLUMNS = [
    "allocator",
    "tolerance",
    "set",
    "mode",
    "steps",
    "success_rate_pct",
    "correct_rate_pct",
    "success_inside_pct",
    "success_outside_pct",
    "failed_steps",
    "time_p50_us",
    "time_p99_us",
    "time_max_us",
    "time_shm_us",
    "time_shm_ratio",
    "cost_gap_rel_max",
    "thrust_error_max_N",
    "iterations_mean",
    "setup_time_ms",
]


def _pct(mask: np.ndarray) -> float:
    return float(100.0 * mask.mean()) if mask.size else float("nan")


def _quantile(timed: np.ndarray, q: float) -> float:
    return float(np.percentile(timed, q)) if timed.size else float("nan")


def _nanmax(v: np.ndarray) -> float:
    return float(np.nanmax(v)) if np.any(~np.isnan(v)) else float("nan")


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

        rows.append(
            {
                "allocator": alloc,
                "tolerance": tol,
                "set": set_name,
                "mode": str(g["mode"].iloc[0]) if "mode" in g else "call",
                "steps": len(g),
                "success_rate_pct": _pct(success),
                "correct_rate_pct": _pct(g["correct"].to_numpy(bool)),
                "success_inside_pct": _pct(success[~outside]),
                "success_outside_pct": _pct(success[outside]),
                "failed_steps": int((~g["usable"].to_numpy(bool)).sum()),
                "time_p50_us": _quantile(timed, 50),
                "time_p99_us": _quantile(timed, 99),
                "time_max_us": float(timed.max()) if timed.size else float("nan"),
                # the helper takes any array-like (np.asarray); its annotation says Sequence[float]
                "time_shm_us": shifted_geometric_mean(charged, SHM_SHIFT_US),
                "time_shm_ratio": float("nan"),
                "cost_gap_rel_max": _nanmax(gap),
                "thrust_error_max_N": _nanmax(err),
                "iterations_mean": float(np.nanmean(it)) if np.any(~np.isnan(it)) else float("nan"),
                "setup_time_ms": float(g["setup_time_ms"].iloc[0]),
            }
        )
    out = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    if not out.empty:
        best = out.groupby(["tolerance", "set"])["time_shm_us"].transform("min")
        out["time_shm_ratio"] = out["time_shm_us"] / best
    return out
