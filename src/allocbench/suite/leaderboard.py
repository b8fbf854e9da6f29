"""The leaderboard of a suite: per (scenario, allocator) rows read from the sweep cell folders, success rates,
shifted geometric means (qpbenchmark's convention) and the markdown report."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..analysis.aggregate import PENALTY, charge_unfinished, shifted_geometric_mean
from ..analysis.compare import md_cell
from ..results.outcomes import INVALID, MISSING, WITH_DATA

# A step is within the exact reference's tolerance when the allocator did not report failure and its thrust
# is within THRUST_TOL_N of the exact solution f* of problem (6) for the same demand, or its cost within
# COST_GAP_TOL (relative, (J(f) - J*) / max(1, |J*|)): the cost test accepts the other minimisers of a
# degenerate problem, the thrust test the steps whose cost is large and flat. A step whose reference failed
# (NaN) is not within tolerance.
THRUST_TOL_N = 1e-3
COST_GAP_TOL = 1e-6

# Shifted geometric means: sgm(v) = exp(mean(log(v + s))) - s (qpbenchmark's `shgeom`), reported as each
# allocator's sgm divided by the best allocator's. Shifts, in the metric's unit: small against the values
# the bundled vehicles give, large against round-off and the clock's resolution.
SGM_METRICS = {
    "solve_time_p50_us": ("p50 solve time", 1.0, "µs"),
    "solve_time_p99_us": ("p99 solve time", 1.0, "µs"),
    "position_rmse_m": ("position RMSE", 1e-3, "m"),
    "energy_electrical_J": ("electrical energy", 1.0, "J"),
}
# A flight that did not complete takes PENALTY x the largest value a completed flight of that scenario gave
# (qpbenchmark charges an unsolved problem the time limit); a scenario no allocator completed is left out:
# analysis.aggregate.charge_unfinished, the rule of `allocbench compare`'s aggregate too.
ROW_METRICS = ("completed", "steps", "steps_within_tolerance", *SGM_METRICS)


def step_counts(parquet: Path) -> tuple[int, int]:
    """(steps flown, steps within the exact reference's tolerance) of one recorded flight."""
    ts = pd.read_parquet(parquet, columns=["status", "cost_gap_rel", "thrust_error_N"])
    ok = (ts["status"].astype(str) != "failed").to_numpy()
    close = (ts["thrust_error_N"].to_numpy(dtype=float) <= THRUST_TOL_N) | (
        ts["cost_gap_rel"].to_numpy(dtype=float) <= COST_GAP_TOL
    )
    return len(ts), int(np.count_nonzero(ok & close))


def cell_rows(folder: Path, scenario: str, vehicle: str, case: str, allocators) -> list[dict[str, Any]]:
    """Tidy rows of one flown cell folder (manifest.json, metrics.csv, timeseries/)."""
    from ..results import ResultsError, file_stem, read_manifest

    try:
        entries = read_manifest(folder).get("allocators", {})
    except ResultsError:
        entries = {}
    metrics = pd.read_csv(folder / "metrics.csv") if (folder / "metrics.csv").exists() else None
    rows = []
    for a in allocators:
        entry = entries.get(a) or {}
        outcome = entry.get("outcome", MISSING)
        values: dict[str, float] = {m: math.nan for m in ROW_METRICS}
        values["completed"] = float(outcome == "completed")
        parquet = folder / "timeseries" / f"{file_stem(a)}.parquet"
        if outcome in WITH_DATA and parquet.exists():
            values["steps"], values["steps_within_tolerance"] = map(float, step_counts(parquet))
            if metrics is not None:
                mine = metrics[metrics["allocator"] == a].set_index("metric")["value"]
                for m in SGM_METRICS:
                    values[m] = float(mine.get(m, math.nan))
        else:
            values["steps"] = values["steps_within_tolerance"] = 0.0
        rows += [
            {"scenario": scenario, "vehicle": vehicle, "case": case, "allocator": a, "outcome": outcome}
            | {"metric": m, "value": v, "message": entry.get("message", "") if m == "completed" else ""}
            for m, v in values.items()
        ]
    return rows


def failure_rows(scenario: str, vehicle: str, message: str, allocators) -> list[dict[str, Any]]:
    """A scenario that could not be built or validated: every allocator's flight counts as not completed."""
    rows = []
    for a in allocators:
        for m in ROW_METRICS:
            value = 0.0 if m in ("completed", "steps", "steps_within_tolerance") else math.nan
            rows.append(
                {"scenario": scenario, "vehicle": vehicle, "case": "(cannot fly)", "allocator": a}
                | {"outcome": INVALID, "metric": m, "value": value, "message": message if m == "completed" else ""}
            )
    return rows


def standings(df: pd.DataFrame, allocators) -> pd.DataFrame:
    """Per allocator over the scenarios of `df`: success rates and the SGM factors (index: allocator)."""
    wide = df.pivot_table(index=["scenario", "allocator"], columns="metric", values="value", aggfunc="first")
    wide = wide.reindex(columns=list(ROW_METRICS))  # a metric that is NaN everywhere is still a column
    out = pd.DataFrame(index=list(allocators))
    flown = set(wide.index.get_level_values("allocator"))
    for a in allocators:
        mine = wide.xs(a, level="allocator") if a in flown else wide.iloc[:0]
        steps = float(mine["steps"].sum())
        out.loc[a, "step_success"] = float(mine["steps_within_tolerance"].sum()) / steps if steps else math.nan
        out.loc[a, "flights_completed"] = float(mine["completed"].sum())
        out.loc[a, "flights"] = float(len(mine))
    for m, (_, shift, _) in SGM_METRICS.items():
        values: dict[str, list[float]] = {a: [] for a in allocators}
        for _, group in wide.groupby(level="scenario"):
            g = group.droplevel("scenario").reindex(list(allocators))  # an allocator not flown: NaN, not completed
            # a completed flight without a value (its files incomplete) is charged too
            done = ((g["completed"] == 1.0) & np.isfinite(g[m])).tolist()
            charged = charge_unfinished(g[m].tolist(), done, PENALTY)
            if charged is None:
                continue
            for a, v in zip(allocators, charged):
                values[a].append(v)
        for a in allocators:
            out.loc[a, f"{m}_sgm"] = shifted_geometric_mean(values[a], shift)
        best = out[f"{m}_sgm"].min()
        out[f"{m}_factor"] = out[f"{m}_sgm"] / best if best > 0 else math.nan
    return out.sort_values(["step_success", "flights_completed", "solve_time_p50_us_factor"], ascending=[0, 0, 1])


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.1f} %"


def _factor(f: float, v: float, unit: str) -> str:
    if not math.isfinite(f):
        return "–"
    return f"**{f:.2f}** ({v:.3g} {unit})" if f == 1.0 else f"{f:.2f} ({v:.3g} {unit})"


def standings_lines(table: pd.DataFrame) -> list[str]:
    head = ["allocator", "steps within tolerance", "flights completed"] + [
        label for label, _, _ in SGM_METRICS.values()
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for a, r in table.iterrows():
        done = f"{int(r['flights_completed'])}/{int(r['flights'])}"
        cells = [f"`{a}`", _pct(r["step_success"]), done]
        cells += [_factor(r[f"{m}_factor"], r[f"{m}_sgm"], unit) for m, (_, _, unit) in SGM_METRICS.items()]
        lines.append("| " + " | ".join(map(md_cell, cells)) + " |")
    return lines


def leaderboard_markdown(df: pd.DataFrame, info: dict[str, Any]) -> str:
    allocators = info["allocators"]
    scenarios = df["scenario"].nunique()
    lines = [
        f"# Leaderboard: suite `{info['name']}`",
        "",
        f"{info['description']}".strip(),
        "",
        f"- suite file: `{info['suite_file']}` (sha256 {info['suite_sha256'][:12]}); {scenarios} scenarios on "
        f"{df['vehicle'].nunique()} vehicles; allocators: {', '.join(f'`{a}`' for a in allocators)}",
        f"- flown with `{info['command']}` on {info['machine']}: {info['wall_s']:.0f} s of flight "
        f"({info['executor']}, {info['workers']} workers), allocbench {info['version']}, {info['date_utc']}",
        "",
        "**Steps within tolerance**: share of every step flown (all flights pooled) whose thrust is within "
        f"{THRUST_TOL_N:g} N of the exact solution of problem (6) for the same demand or whose relative cost gap is "
        f"≤ {COST_GAP_TOL:g} (a failed step is never within). Allocators that do not solve problem (6) "
        "(pseudoinverse family, the paper's 20-iteration ADMM) score low by design: it is the share of steps on "
        "which they happen to agree with the optimum. **Flights completed**: flights that finished without "
        "divergence, failure or error, over every scenario (one that cannot fly counts as not completed). "
        "Other columns: shifted geometric mean over the scenarios, sgm(v) = exp(mean(log(v + s))) − s "
        "(qpbenchmark's convention; shift s = "
        + ", ".join(f"{s:g} {u} for {label}" for label, s, u in SGM_METRICS.values())
        + "), as a factor of the best allocator's (bold = the best), the allocator's own mean in parentheses; a "
        f"flight that did not complete takes {PENALTY:g}× the largest value of a completed flight of that "
        "scenario. Solve times are of this machine.",
        "",
        "## All scenarios",
        "",
        *standings_lines(standings(df, allocators)),
    ]
    for vehicle, part in df.groupby("vehicle", sort=True):
        n = part["scenario"].nunique()
        lines += ["", f"## {vehicle} ({n} scenarios)", "", *standings_lines(standings(part, allocators))]
    lines += ["", "## Scenarios", "", "| scenario | vehicle | case | not completed |", "| --- | --- | --- | --- |"]
    done = df[df["metric"] == "completed"]
    for scenario, part in done.groupby("scenario", sort=False):
        bad = part[part["value"] != 1.0]
        text = ", ".join(f"`{a}` {o}" for a, o in zip(bad["allocator"], bad["outcome"])) or "–"
        cells = [f"`{scenario}`", part["vehicle"].iloc[0], part["case"].iloc[0], text]
        lines.append("| " + " | ".join(map(md_cell, cells)) + " |")
    failed = done[done["outcome"] == INVALID].drop_duplicates("scenario")
    if not failed.empty:
        lines += ["", "Scenarios that could not fly:", ""]
        lines += [f"- `{s}`: {m}" for s, m in zip(failed["scenario"], failed["message"])]
    return "\n".join(lines) + "\n"
