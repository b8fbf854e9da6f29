"""One rule for every aggregate over flights: `allocbench compare`'s aggregate and a suite's leaderboard.

shifted_geometric_mean(v, s) = exp(mean(log(v + s))) - s   (qpbenchmark's `shgeom`). NaN in, NaN out:
a set that holds an unknown value has no mean; a caller that leaves out values a flight does not
report (iterations of a pseudoinverse) does so before calling, and says so.

charge_unfinished(values, completed): a flight that did not complete never enters an aggregate with its
own number (a flight that diverged after 3 s has the small tracking error and the short solves of its
first 3 s). Within one scenario it takes

    PENALTY * max(value of a completed flight of that scenario),   PENALTY = 10

(qpbenchmark charges an unsolved problem the time limit); a scenario where no completed flight has a
finite value is left out of that metric for every allocator. This is for metrics where lower is
better (every metric of sim.metrics).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from ..sim.metrics import direction

__all__ = ["PENALTY", "SOLVE_TIME_SHIFT_US", "charge_flights", "charge_unfinished", "shifted_geometric_mean"]

PENALTY = 10.0
SOLVE_TIME_SHIFT_US = 10.0


def shifted_geometric_mean(values: ArrayLike, shift: float = SOLVE_TIME_SHIFT_US) -> float:
    """exp(mean(log(v + shift))) - shift; NaN for no values or when any value is NaN.

    Values must be >= 0 and shift > 0 (in the unit of the values).
    """
    v = np.asarray(values, dtype=float)
    if shift <= 0:
        raise ValueError(f"shift must be > 0, got {shift}")
    if v.size == 0 or np.isnan(v).any():
        return float("nan")
    if np.any(v < 0):
        raise ValueError("shifted geometric mean of negative values")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def charge_unfinished(
    values: Sequence[float], completed: Sequence[bool], factor: float = PENALTY
) -> list[float] | None:
    """The values of one scenario's flights, each flight that did not complete replaced by
    factor * (the largest finite value of a completed flight); None when there is no such value
    (the scenario is left out). Completed flights keep their value, NaN included."""
    v = np.asarray(values, dtype=float)
    done = np.asarray(completed, dtype=bool)
    finite = v[done & np.isfinite(v)]
    if finite.size == 0:
        return None
    penalty = factor * float(finite.max())
    return [float(x) if d else penalty for x, d in zip(v, done)]


def charge_flights(df: pd.DataFrame, chosen: Sequence[str]) -> tuple[pd.DataFrame, list[str]]:
    """compare's tidy rows (run, scenario, allocator, outcome, metric, value) of the `chosen` metrics, one
    per flight (run, scenario, allocator) and metric, every flight that did not complete charged per
    scenario (charge_unfinished; for a metric better neither way such a flight is left out, NaN); and
    "<allocator> <k> of <n> (<outcomes>)" for each allocator with a charged flight."""
    if not len(chosen) or (df["outcome"] == "completed").all():
        return df, []
    keys = ["run", "scenario", "allocator"]
    flights = df.drop_duplicates(keys)[[*keys, "outcome"]].reset_index(drop=True)
    rows = df[df["metric"].isin(chosen)]
    wide = rows.groupby([*keys, "metric"], sort=False)["value"].last().unstack("metric")
    wide = wide.reindex(index=pd.MultiIndex.from_frame(flights[keys]), columns=list(chosen))
    done = (flights["outcome"] == "completed").to_numpy()
    scenarios = list(flights.groupby("scenario", sort=False).indices.values())  # row positions per scenario
    for m in chosen:
        col = wide[m].to_numpy(dtype=float).copy()
        for at in scenarios:
            new = charge_unfinished(col[at], done[at]) if direction(m) == "lower" else None
            col[at] = new if new is not None else np.where(done[at], col[at], np.nan)
        wide[m] = col
    tidy = wide.reset_index().melt(id_vars=keys, var_name="metric", value_name="value")  # metric by metric
    tidy["outcome"] = np.tile(flights["outcome"].to_numpy(), len(chosen))
    charged = []
    for alloc, g in flights.groupby("allocator", sort=False):
        bad = g[g["outcome"] != "completed"]
        if len(bad):
            outcomes = ", ".join(dict.fromkeys(bad["outcome"]))
            charged.append(f"{alloc} {len(bad)} of {len(g)} ({outcomes})")
    return tidy, charged
