"""Solver tables across results folders (`allocbench compare`), read from the files alone.

load_runs(folders)                  tidy metrics of many results folders (+ a `run` column)
compare_table(df, metrics, baseline) one row per allocator, one column per metric
render(table, fmt)                   "markdown" | "csv" | "json" text
rich_table(table)                    a rich Table with the best value of every column highlighted

Aggregation (when an allocator has more than one value of a metric, i.e. several scenarios or
several runs of the same scenario): solve-time metrics (`solve_time_*_us`) use the shifted
geometric mean  shm(v) = exp(mean(log(v + s))) - s  with s = 10 us (qpbenchmark's formula; the
shift is on the microsecond scale on purpose: qpbenchmark's s = 10 *seconds* would turn shm into
an arithmetic mean for our microsecond solves, see reference/solvers.md §1.11). Every other
metric uses the arithmetic mean. NaN values (a metric an allocator does not report, e.g.
iterations of a pseudoinverse) are skipped; an allocator's single value is reported unchanged,
so a table of one scenario shows exactly the numbers in metrics.csv. The `runs` column counts
the (run folder, scenario) pairs that entered an allocator's row.

Baseline ratios: `<metric>/<NAME>` = value / value of allocator NAME (after aggregation): NaN for
0/0 or a missing value, inf for x/0.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from .metrics import UNITS
from .results import METRICS_COLUMNS, ResultsError, read_manifest, read_metrics

SOLVE_TIME_SHIFT_US = 10.0
FORMATS = ("markdown", "csv", "json")

# Direction of every metric: "min" = lower is better. Today every metric is lower-is-better
# (saturation_fraction included: it is read as "how often the allocator ran out of authority").
# Columns of metrics missing from this dict are not highlighted by rich_table.
DIRECTION: dict[str, str] = dict.fromkeys(UNITS, "min")


# --------------------------------------------------------------------------------------------
# loading

def _expand(folder: Path) -> list[Path]:
    """A results folder, or a parent whose direct sub-folders are results folders."""
    folder = Path(folder)
    if (folder / "manifest.json").exists():
        return [folder]
    if folder.is_dir():
        subs = sorted(p for p in folder.iterdir() if (p / "manifest.json").exists())
        if subs:
            return subs
    if not folder.exists():
        raise ResultsError(f"{folder}: no such folder")
    raise ResultsError(f"{folder}: not a results folder (no manifest.json here or in its sub-folders)")


def load_runs(folders: Iterable[Path | str]) -> pd.DataFrame:
    """Tidy metrics of every results folder: run, scenario, allocator, metric, value, unit.

    A folder without manifest.json but with results sub-folders (the `--out` parent of
    `allocbench run`) stands for all of them. `run` is the folder path as given.
    """
    frames = []
    for given in folders:
        for folder in _expand(Path(given)):
            read_manifest(folder)                       # validates it is a results folder
            df = read_metrics(folder)
            df = df[METRICS_COLUMNS].copy()
            df.insert(0, "run", str(folder))
            frames.append(df)
    if not frames:
        raise ResultsError("no results folders given")
    out = pd.concat(frames, ignore_index=True)
    out["value"] = pd.to_numeric(out["value"], errors="coerce")
    out["unit"] = out["unit"].fillna("").astype(str)
    return out


# --------------------------------------------------------------------------------------------
# aggregation

def shifted_geometric_mean(values: Sequence[float], shift: float = SOLVE_TIME_SHIFT_US) -> float:
    """exp(mean(log(v + shift))) - shift over the finite values; NaN if there are none.

    Values must be >= 0 and shift > 0 (in the unit of the values).
    """
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if shift <= 0:
        raise ValueError(f"shift must be > 0, got {shift}")
    if v.size == 0:
        return float("nan")
    if np.any(v < 0):
        raise ValueError("shifted geometric mean of negative values")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def is_solve_time(metric: str) -> bool:
    return metric.startswith("solve_time_") and metric.endswith("_us")


def aggregate(metric: str, values: Sequence[float]) -> float:
    """The value of one allocator for one metric over several scenarios/runs (module docstring)."""
    v = np.asarray(values, dtype=float)
    finite = v[~np.isnan(v)]
    if finite.size == 0:
        return float("nan")
    if finite.size == 1:
        return float(finite[0])
    if is_solve_time(metric):
        return shifted_geometric_mean(finite, SOLVE_TIME_SHIFT_US)
    return float(np.mean(finite))


def _metric_order(present: Iterable[str]) -> list[str]:
    present = list(dict.fromkeys(present))
    known = [m for m in UNITS if m in present]
    return known + sorted(m for m in present if m not in UNITS)


def compare_table(df: pd.DataFrame, metrics: Sequence[str] | None = None,
                  baseline: str | None = None) -> pd.DataFrame:
    """One row per allocator (first-seen order): `allocator`, `runs`, then one column per metric.

    `metrics` selects and orders the columns (default: every metric present, in DESIGN §7
    order); `baseline` adds `<metric>/<baseline>` after each metric. Units, scenarios and the
    aggregation rule are kept in `table.attrs` for render/rich_table.
    """
    present = _metric_order(df["metric"])
    if metrics is None:
        chosen = present
    else:
        chosen = list(dict.fromkeys(metrics))
        unknown = [m for m in chosen if m not in present]
        if unknown:
            raise ResultsError(f"unknown metric{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; "
                               f"valid: {', '.join(present)}")
        if not chosen:
            raise ResultsError(f"no metrics selected; valid: {', '.join(present)}")
    allocators = list(dict.fromkeys(df["allocator"]))
    if baseline is not None and baseline not in allocators:
        raise ResultsError(f"unknown baseline allocator {baseline!r}; allocators in these results: "
                           f"{', '.join(allocators)}")

    sub = df[df["metric"].isin(chosen)]
    entries = df.groupby("allocator", sort=False)[["run", "scenario"]].apply(
        lambda g: len(g.drop_duplicates()))
    grouped = sub.groupby(["allocator", "metric"], sort=False)["value"].apply(list)
    rows = []
    for a in allocators:
        row: dict[str, object] = {"allocator": a, "runs": int(entries.get(a, 0))}
        for m in chosen:
            row[m] = aggregate(m, grouped.get((a, m), []))
        rows.append(row)
    table = pd.DataFrame(rows, columns=["allocator", "runs", *chosen])

    if baseline is not None:
        base = table.set_index("allocator").loc[baseline]
        cols = ["allocator", "runs"]
        for m in chosen:
            name = f"{m}/{baseline}"
            with np.errstate(divide="ignore", invalid="ignore"):
                table[name] = table[m].to_numpy(dtype=float) / float(base[m])
            cols += [m, name]
        table = table[cols]

    units = {}
    for m in chosen:
        u = df.loc[df["metric"] == m, "unit"]
        units[m] = str(u.iloc[0]) if len(u) and str(u.iloc[0]) else UNITS.get(m, "")
    scenarios = list(dict.fromkeys(df["scenario"]))
    table.attrs.update({"units": units, "scenarios": scenarios, "baseline": baseline,
                        "runs": list(dict.fromkeys(df["run"]))})
    return table


# --------------------------------------------------------------------------------------------
# rendering

def pretty_unit(unit: str) -> str:
    """A unit of metrics.UNITS for display ("us" -> "µs", "N^2 s" -> "N² s", "1" -> "")."""
    return {"us": "µs", "N^2 s": "N² s", "1": ""}.get(unit, unit)


def fmt_number(value: object) -> str:
    """A number for a human table: integers as such, 4 significant digits, '–' for missing."""
    if value is None:
        return "–"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    x = float(value)
    if math.isnan(x):
        return "–"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if x == 0:
        return "0"
    if x == int(x) and abs(x) < 1e6:
        return str(int(x))
    if abs(x) >= 1e6 or abs(x) < 1e-3:
        return f"{x:.3e}"
    if abs(x) >= 1000:
        return f"{x:.0f}"
    return f"{x:.4g}"


def _header(col: str, units: dict[str, str]) -> str:
    metric, _, base = col.partition("/")
    if base:
        return f"{metric} / {base}"
    u = pretty_unit(units.get(col, ""))
    return f"{col} [{u}]" if u else col


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]], align: Sequence[str] | None = None) -> str:
    """A GitHub markdown table (no tabulate dependency); `align` items are 'l' or 'r'."""
    align = align or ["l"] + ["r"] * (len(header) - 1)
    esc = [[str(c).replace("|", "\\|").replace("\n", " ") for c in r] for r in [header, *rows]]
    out = ["| " + " | ".join(esc[0]) + " |",
           "| " + " | ".join("---:" if a == "r" else ":---" for a in align) + " |"]
    out += ["| " + " | ".join(r) + " |" for r in esc[1:]]
    return "\n".join(out) + "\n"


def aggregation_note(table: pd.DataFrame) -> str:
    scenarios = table.attrs.get("scenarios", [])
    multi = (table["runs"] > 1).any() if "runs" in table else False
    text = f"Scenarios: {', '.join(scenarios)}. " if scenarios else ""
    if multi:
        text += (f"Where an allocator has several values, solve times are aggregated with the shifted "
                 f"geometric mean (shift {SOLVE_TIME_SHIFT_US:g} µs), other metrics with the arithmetic mean. ")
    base = table.attrs.get("baseline")
    if base:
        text += f"Columns `<metric> / {base}` are ratios to allocator {base}. "
    return text + "Lower is better for every metric."


def render(table: pd.DataFrame, fmt: str) -> str:
    """The table as markdown, csv (full precision) or json (a list of records, NaN -> null)."""
    if fmt == "csv":
        return table.to_csv(index=False)
    if fmt == "json":
        records = []
        for rec in table.to_dict(orient="records"):
            clean = {}
            for k, v in rec.items():
                if isinstance(v, (np.integer,)):
                    v = int(v)
                elif isinstance(v, (float, np.floating)):
                    v = None if not math.isfinite(float(v)) else float(v)
                clean[k] = v
            records.append(clean)
        return json.dumps(records, indent=2) + "\n"
    if fmt == "markdown":
        units = table.attrs.get("units", {})
        header = [_header(c, units) for c in table.columns]
        rows = [[fmt_number(v) if c != "allocator" else str(v) for c, v in zip(table.columns, r)]
                for r in table.itertuples(index=False)]
        n = len(table.attrs.get("scenarios", [])) or table["runs"].max()
        title = f"Table: metrics per allocator over {n} scenario{'s' if n != 1 else ''}\n\n"
        return title + markdown_table(header, rows) + "\n" + aggregation_note(table) + "\n"
    raise ResultsError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")


def best_rows(table: pd.DataFrame, column: str) -> set[int]:
    """Row positions holding the best value of `column` (by DIRECTION of its metric; ties kept)."""
    metric = column.partition("/")[0]
    direction = DIRECTION.get(metric)
    if direction is None or column in ("allocator", "runs"):
        return set()
    v = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=float)
    ok = ~np.isnan(v)
    if not ok.any():
        return set()
    best = np.nanmin(v) if direction == "min" else np.nanmax(v)
    return {int(i) for i in np.flatnonzero(ok & (v == best))}


def rich_table(table: pd.DataFrame, title: str | None = None):
    """A rich Table of compare_table's output; the best value of each metric column in bold green."""
    from rich.table import Table
    from rich.text import Text

    units = table.attrs.get("units", {})
    t = Table(title=title or aggregation_note(table), title_justify="left")
    for c in table.columns:
        t.add_column(Text(_header(c, units).replace(" [", "\n[")), justify="left" if c == "allocator" else "right",
                     style="bold" if c == "allocator" else None)
    best = {c: best_rows(table, c) for c in table.columns}
    for i, r in enumerate(table.itertuples(index=False)):
        cells = []
        for c, v in zip(table.columns, r):
            s = str(v) if c == "allocator" else fmt_number(v)
            cells.append(Text(s, style="bold green" if i in best[c] else ""))
        t.add_row(*cells)
    return t


__all__ = ["SOLVE_TIME_SHIFT_US", "DIRECTION", "FORMATS", "load_runs", "shifted_geometric_mean", "aggregate",
           "compare_table", "render", "rich_table", "markdown_table", "best_rows", "fmt_number", "pretty_unit"]
