"""Statistics of a sweep folder: sweep.csv rows from the cell folders, t-intervals, paired differences
and fault degradation (summary.csv)."""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..results.outcomes import MISSING, WITH_DATA
from .cells import cell_folder
from .spec import NO_FAULT

CONFIDENCE = 0.95
MIN_N_INTERVAL = 3  # fewer replicates: the values are shown, no interval


def read_index(out: Path) -> dict[str, Any]:
    from ..results import ResultsError

    path = Path(out) / "sweep.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultsError(f"{out}: not a sweep folder (no sweep.json)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None


def collect(out: Path, index: dict[str, Any] | None = None):
    """The sweep.csv table: one row per (cell, allocator), from the cell folders.

    Columns: cell, variant, seed, [sample], one per parameter (grid and random keys, faults),
    allocator, outcome, message, every metric (metrics.UNITS order), and attainable_* for fault sweeps.
    The outcome and message are the cell manifest's; an allocator the manifest does not list has
    outcome `missing` and a message saying why (no folder: not flown yet; else interrupted).
    """
    import pandas as pd

    from ..results import ResultsError, metric_values, read_manifest
    from ..sim.metrics import UNITS

    index = index or read_index(out)
    param_keys: list[str] = []
    for c in index["cells"]:
        for k in c["params"]:
            if k not in param_keys:
                param_keys.append(k)
    has_sample = any(c["sample"] is not None for c in index["cells"])
    rows = []
    seen_metrics: list[str] = []
    for c in index["cells"]:
        folder = cell_folder(out, c["id"])
        try:
            allocs = read_manifest(folder).get("allocators", {})
            absent = "not in the cell's manifest: the cell was interrupted before this allocator finished"
        except ResultsError as exc:
            allocs, absent = {}, "the cell was not flown (no results folder)" if not folder.exists() else str(exc)
        try:  # no metrics.csv when no allocator of the cell flew
            by_alloc = metric_values(folder)
        except ResultsError:
            by_alloc = {}
        for a in index["allocators"]:
            row: dict[str, Any] = {"cell": c["id"], "variant": c["variant"], "seed": c["seed"]}
            if has_sample:
                row["sample"] = c["sample"]
            for k in param_keys:
                v = c["params"].get(k)
                row[k] = v if v is None or isinstance(v, (int, float, str)) else json.dumps(v)
            entry = allocs.get(a, {})
            row["allocator"] = a
            row["outcome"] = entry.get("outcome", MISSING)
            row["message"] = entry.get("message", "") if entry else absent
            values = by_alloc.get(a, {}) if row["outcome"] in WITH_DATA else {}
            for m, v in values.items():
                if m not in seen_metrics:
                    seen_metrics.append(m)
                row[m] = float(v)
            row.update(index.get("attainable", {}).get(str(c["variant"]), {}))
            rows.append(row)
    df = pd.DataFrame(rows)
    metric_cols = [m for m in UNITS if m in seen_metrics] + [m for m in seen_metrics if m not in UNITS]
    for m in metric_cols:
        if m not in df:
            df[m] = float("nan")
    att = [col for col in df.columns if col.startswith("attainable_")]
    lead = (
        ["cell", "variant", "seed"]
        + (["sample"] if has_sample else [])
        + param_keys
        + ["allocator", "outcome", "message"]
    )
    return df[[col for col in lead if col in df.columns] + metric_cols + att]


@functools.cache
def _t_quantile(q: float, dof: int) -> float:
    from scipy.special import stdtrit  # Student t quantile (lighter than scipy.stats)

    return float(stdtrit(dof, q))


def metric_range(metric: str) -> tuple[float, float]:
    """The values a metric can take (sim.metrics.METRICS: lower_bound, upper_bound; None is unbounded):
    [0, 1] for saturation_fraction, any value for cost_gap_rel_max, [0, inf) for the others and for
    a name METRICS does not know."""
    from ..sim.metrics import METRICS

    m = METRICS.get(metric)
    if m is None:
        return 0.0, math.inf
    return (
        -math.inf if m.lower_bound is None else float(m.lower_bound),
        math.inf if m.upper_bound is None else float(m.upper_bound),
    )


def t_interval(
    values, confidence: float = CONFIDENCE, bounds: tuple[float, float] = (-math.inf, math.inf)
) -> tuple[float, float, float, int]:
    """(mean, low, high, n) of the finite values: mean +- t(1 - a/2, n - 1) s / sqrt(n), clipped to
    `bounds` (the range of the quantity: a mean cannot lie outside it); NaN bounds for
    n < MIN_N_INTERVAL (two values give t(0.975, 1) = 12.7 s / sqrt(2): no usable interval), all NaN
    for n = 0."""
    import numpy as np

    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    mean = float(x.mean())
    if n < MIN_N_INTERVAL:
        return mean, math.nan, math.nan, n
    half = float(_t_quantile(0.5 + confidence / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return mean, max(mean - half, bounds[0]), min(mean + half, bounds[1]), n


def _points(index: dict) -> list[tuple]:
    """The grid points (values of point_keys) in cell order."""
    seen: dict[str, tuple] = {}
    for c in index["cells"]:
        p = tuple(c["params"].get(k) for k in index["point_keys"])
        seen.setdefault(json.dumps(p, default=str), p)
    return list(seen.values())


def _point_of(index: dict) -> dict[str, str]:
    """cell id -> JSON key of its grid point."""
    return {
        c["id"]: json.dumps(tuple(c["params"].get(k) for k in index["point_keys"]), default=str) for c in index["cells"]
    }


def summarize(df, index: dict, baseline: str | None):
    """Tidy aggregates: kind (mean | diff | degradation), the point keys, allocator, metric,
    n, mean, ci_low, ci_high (95 % t-interval over the replicates; for kind mean clipped to the
    metric's range); `_point` is the grid point's JSON key (dropped from summary.csv). Only
    completed flights count: n says how many entered.

    The replicates of each (point, allocator) are taken in sweep.csv row order; a paired difference
    pairs on the cell, a degradation on the other point keys, the seed (and sample) with the no-fault
    case (as a left merge: NaN where the pair is missing). Computed on the rows' arrays, grouped once
    (the sweep.csv frame of ~3,500 rows has ~40 columns: selecting rows per point cost seconds)."""
    import numpy as np
    import pandas as pd

    point_keys = index["point_keys"]
    metrics = [m for m in index["metrics"] if m in df.columns]
    pk = _point_of(index)
    cells = df["cell"].tolist()
    point_of_row = [pk.get(c) for c in cells]
    allocs = df["allocator"].tolist()
    values = df[metrics].to_numpy(dtype=float, copy=True) if metrics else np.zeros((len(df), 0))
    values[(df["outcome"] != "completed").to_numpy()] = np.nan  # a diverged flight's metrics cover only its start
    rows_of: dict[tuple, list[int]] = {}
    for r, key in enumerate(zip(point_of_row, allocs)):
        rows_of.setdefault(key, []).append(r)
    present = set(point_of_row)
    points = _points(index)
    rows = []

    def add(kind, point, allocator, metric, column):
        signed = (-math.inf, math.inf)  # differences take either sign
        mean, lo, hi, n = t_interval(column.tolist(), bounds=metric_range(metric) if kind == "mean" else signed)
        rows.append(
            {
                "kind": kind,
                **dict(zip(point_keys, point)),
                "allocator": allocator,
                "metric": metric,
                "n": n,
                "mean": mean,
                "ci_low": lo,
                "ci_high": hi,
                "_point": json.dumps(point, default=str),
            }
        )

    def paired(own: list[int], partner: Sequence[int | None]) -> np.ndarray:
        """values[own] - values[partner] per metric column; NaN where there is no partner."""
        other = np.full((len(own), len(metrics)), np.nan)
        has = [i for i, p in enumerate(partner) if p is not None]
        other[has] = values[[p for p in partner if p is not None]]
        return values[own] - other

    for point in points:
        jp = json.dumps(point, default=str)
        if jp not in present:
            continue
        for a in index["allocators"]:
            mine = values[rows_of.get((jp, a), [])]
            for j, m in enumerate(metrics):
                add("mean", point, a, m, mine[:, j])
        if baseline is not None:
            base = {cells[r]: r for r in rows_of.get((jp, baseline), [])}
            for a in index["allocators"]:
                if a == baseline:
                    continue
                mine_rows = rows_of.get((jp, a), [])
                d = paired(mine_rows, [base.get(cells[r]) for r in mine_rows])
                for j, m in enumerate(metrics):
                    add("diff", point, a, m, d[:, j])
    for point, a, own, partner in _degradation_pairs(df, index, points, present, rows_of):
        d = paired(own, partner)
        for j, m in enumerate(metrics):
            add("degradation", point, a, m, d[:, j])
    return pd.DataFrame(
        rows, columns=["kind", *point_keys, "allocator", "metric", "n", "mean", "ci_low", "ci_high", "_point"]
    )


def _degradation_pairs(df, index: dict, points: list, present: set, rows_of: dict[tuple, list[int]]) -> list[tuple]:
    """(point, allocator, own rows, partner rows) of every fault point: each row paired with the no-fault
    rows of the same other point keys, seed (and sample) and allocator -- a left merge, one pair per
    match, None without one. Empty when the sweep has no fault cases or no no-fault case."""
    point_keys = index["point_keys"]
    if "faults" not in point_keys or not any(c["params"].get("faults") == NO_FAULT for c in index["cells"]):
        return []
    other = [k for k in point_keys if k != "faults"]
    pair = ["seed", "sample"] if "sample" in df.columns else ["seed"]
    key_rows = list(zip(*(_merge_keys(df[k].tolist()) for k in [*other, *pair, "allocator"])))
    ref: dict[tuple, list[int]] = {}
    for r, (f, key) in enumerate(zip(df["faults"].tolist(), key_rows)):
        if f == NO_FAULT:
            ref.setdefault(key, []).append(r)
    out = []
    for point in points:
        jp = json.dumps(point, default=str)
        if dict(zip(point_keys, point))["faults"] == NO_FAULT or jp not in present:
            continue
        for a in index["allocators"]:
            own: list[int] = []
            partner: list[int | None] = []
            for r in rows_of.get((jp, a), []):
                matches: Sequence[int | None] = ref.get(key_rows[r]) or [None]
                own += [r] * len(matches)
                partner += matches
            out.append((point, a, own, partner))
    return out


def _merge_keys(values: list) -> list:
    """Values as merge keys: None and NaN are one key (pandas' merge matches missing with missing)."""
    return [None if v is None or (isinstance(v, float) and math.isnan(v)) else v for v in values]


def _interval_text(mean: float, lo: float, hi: float, n: int, signed: bool = False) -> str:
    from ..analysis.compare import fmt_number

    if n == 0:
        return "–"

    def f(x):
        s = fmt_number(x)
        return ("+" + s) if signed and x > 0 else s

    if math.isnan(lo):  # n < MIN_N_INTERVAL: sweep.md says once what a value without interval means
        return f(mean)
    text = f"{f(mean)} [{f(lo)}, {f(hi)}]"
    if signed and (lo > 0 or hi < 0):
        text = f"**{text}**"
    return text


def _too_few(n: int) -> str:
    return f"n = {n}: no interval"
