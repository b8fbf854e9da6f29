"""Solver tables across results folders (`allocbench compare`), read from the files alone.

load_runs(folders)                    tidy metrics of many results folders (+ `run` and `outcome` columns)
compare_table(df, metrics, baseline)  one row per (scenario, allocator), one column per metric
aggregate_table(df, metrics, baseline) one row per allocator over the scenarios every allocator flew
render(table, fmt)                    "markdown" | "csv" | "json" text
rich_tables(table, width)             rich Tables that fit `width` columns, best value per column in bold green

Per scenario first: numbers of different scenarios are never averaged together silently. The
aggregate covers only the scenarios that every allocator of the results has an entry for in
its manifest (`shared`); the others are listed as left out, in one line (`table.attrs["note"]`).

Aggregation (when a row has more than one value of a metric: several runs of one scenario, or
several scenarios in the aggregate): solve-time metrics (`solve_time_*_us`) use the shifted
geometric mean  shm(v) = exp(mean(log(v + s))) - s  with s = 10 us (qpbenchmark's formula; the
shift is on the microsecond scale on purpose: qpbenchmark's s = 10 *seconds* would turn shm into
an arithmetic mean for our microsecond solves). Every other metric uses the arithmetic mean. NaN
values (a metric an allocator does not report, e.g. iterations of a pseudoinverse) are skipped;
a single value is reported unchanged, so a scenario's row shows exactly the numbers in
metrics.csv. The `runs` column counts the (run folder, scenario) pairs that entered a row.

Outcomes: a row's `outcome` is `completed` when every run in it completed, else the first other
outcome (failed, diverged, error, crashed, timeout). Only `completed` rows are rankable: the others
are shown flagged (`daqp (failed)`), never highlighted as best and never used as the baseline. In
the aggregate a flight that did not complete never enters with its own numbers (they stop where it
diverged): it is charged as in a suite's leaderboard (analysis.aggregate.charge_unfinished: 10x the
largest value a completed flight of its scenario gave, the scenario left out of a metric that no
completed flight has), and the note says which flights were charged.

Baseline ratios: `<metric>/<NAME>` = value / value of allocator NAME in the same scenario (in the
aggregate: over the same shared scenarios); NaN for 0/0, a missing value or a baseline whose
outcome is not `completed` there (a note says so), inf for x/0.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ..results import METRICS_COLUMNS, ResultsError, read_manifest, read_metrics
from ..results.outcomes import COMPLETED
from ..sim.metrics import METRICS, UNITS, direction, is_timing
from .aggregate import PENALTY, SOLVE_TIME_SHIFT_US, charge_flights, shifted_geometric_mean

FORMATS = ("markdown", "csv", "json")
ALL_METRICS = "all"

# The terminal's default columns (tracking, allocation accuracy, energy, speed, optimality): they
# fit 100 columns next to the longest allocator names; `-m all` shows every metric.
DEFAULT_METRICS = (
    "position_rmse_m",
    "wrench_error_force_rms_N",
    "energy_electrical_J",
    "solve_time_p50_us",
    "solve_time_p99_us",
    "cost_gap_rel_max",
)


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
    """Tidy metrics of every results folder: run, scenario, allocator, outcome, metric, value, unit.

    A folder without manifest.json but with results sub-folders (the `--out` parent of
    `allocbench run`) stands for all of them. `run` is the folder path as given; `outcome` is the
    allocator's outcome in the manifest (`completed` when the manifest has no entry). An allocator of
    the manifest without metrics (error, crashed, timeout) has one row with an empty metric.
    """
    frames = []
    for given in folders:
        for folder in _expand(Path(given)):
            manifest = read_manifest(folder)  # validates it is a results folder
            entries = manifest.get("allocators")
            if not isinstance(entries, dict):
                entries = {}
            df = read_metrics(folder)[METRICS_COLUMNS].copy()
            outcome = {
                a: str(e.get("outcome", COMPLETED)) if isinstance(e, dict) else COMPLETED for a, e in entries.items()
            }
            df.insert(0, "run", str(folder))
            df.insert(3, "outcome", [outcome.get(a, COMPLETED) for a in df["allocator"]])
            scenario = str(manifest.get("scenario_name", df["scenario"].iloc[0] if len(df) else folder.name))
            silent = [a for a in outcome if a not in set(df["allocator"])]
            if silent:
                df = pd.concat(
                    [
                        df,
                        pd.DataFrame(
                            {
                                "run": str(folder),
                                "scenario": scenario,
                                "allocator": silent,
                                "outcome": [outcome[a] for a in silent],
                                "metric": "",
                                "value": math.nan,
                                "unit": "",
                            }
                        ),
                    ],
                    ignore_index=True,
                )
            frames.append(df)
    if not frames:
        raise ResultsError("no results folders given")
    out = pd.concat(frames, ignore_index=True)
    out["value"] = pd.to_numeric(out["value"], errors="coerce")
    out["unit"] = out["unit"].fillna("").astype(str)
    out["metric"] = out["metric"].fillna("").astype(str)
    return out


# --------------------------------------------------------------------------------------------
# aggregation


def aggregate(metric: str, values: Sequence[float]) -> float:
    """The value of one row for one metric over several scenarios/runs (module docstring)."""
    v = np.asarray(values, dtype=float)
    finite = v[~np.isnan(v)]
    if finite.size == 0:
        return float("nan")
    if finite.size == 1:
        return float(finite[0])
    if is_timing(metric):
        return shifted_geometric_mean(finite, SOLVE_TIME_SHIFT_US)
    return float(np.mean(finite))


def _metric_order(present: Iterable[str]) -> list[str]:
    present = [m for m in dict.fromkeys(present) if m]
    known = [m for m in UNITS if m in present]
    return known + sorted(m for m in present if m not in UNITS)


def _chosen(df: pd.DataFrame, metrics: Sequence[str] | None, baseline: str | None) -> list[str]:
    """The metric columns asked for (None or "all": every metric present), checked with the baseline."""
    present = _metric_order(df["metric"])
    if metrics is None or list(metrics) == [ALL_METRICS]:
        chosen = present
    else:
        chosen = list(dict.fromkeys(metrics))
        unknown = [m for m in chosen if m not in present]
        if unknown:
            raise ResultsError(
                f"unknown metric{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; "
                f"valid: {ALL_METRICS}, {', '.join(present)}"
            )
        if not chosen:
            raise ResultsError(f"no metrics selected; valid: {ALL_METRICS}, {', '.join(present)}")
    allocators = list(dict.fromkeys(df["allocator"]))
    if baseline is not None and baseline not in allocators:
        raise ResultsError(
            f"unknown baseline allocator {baseline!r}; allocators in these results: {', '.join(allocators)}"
        )
    return chosen


def _rows(df: pd.DataFrame, keys: list[str], chosen: list[str]) -> pd.DataFrame:
    """One row per group of `keys` (scenarios and allocators in first-seen order): outcome, runs, metrics."""
    order = {k: {v: i for i, v in enumerate(dict.fromkeys(df[k]))} for k in keys}
    groups = sorted(df.groupby(keys, sort=False), key=lambda kg: [order[k][v] for k, v in zip(keys, kg[0])])
    rows = []
    for key, g in groups:
        outcomes = g.drop_duplicates(["run", "scenario"])["outcome"].tolist()
        row: dict[str, object] = dict(zip(keys, key))
        row["outcome"] = next((o for o in outcomes if o != COMPLETED), COMPLETED)
        row["runs"] = len(outcomes)
        values = g.groupby("metric", sort=False)["value"].apply(list)
        for m in chosen:
            row[m] = aggregate(m, values.get(m, []))
        rows.append(row)
    return pd.DataFrame(rows, columns=[*keys, "outcome", "runs", *chosen])


def _with_ratios(table: pd.DataFrame, chosen: list[str], baseline: str | None, notes: list[str]) -> pd.DataFrame:
    """`<metric>/<baseline>` after each metric, against the baseline's row of the same scenario."""
    if baseline is None:
        return table
    scenarios = table["scenario"] if "scenario" in table else pd.Series("", index=table.index)
    ratios = {m: np.full(len(table), np.nan) for m in chosen}
    for sc in dict.fromkeys(scenarios):
        rows = np.flatnonzero((scenarios == sc).to_numpy())
        base = table.iloc[rows][table["allocator"].iloc[rows] == baseline]
        where = f"{sc}: " if sc else ""
        if base.empty:
            notes.append(f"{where}baseline {baseline} did not fly here: no ratios")
            continue
        if base["outcome"].iloc[0] != COMPLETED:
            notes.append(f"{where}baseline {baseline} is {base['outcome'].iloc[0]}: no ratios")
            continue
        for m in chosen:
            with np.errstate(divide="ignore", invalid="ignore"):
                ratios[m][rows] = table[m].to_numpy(dtype=float)[rows] / float(base[m].iloc[0])
    cols = [c for c in table.columns if c not in chosen]
    for m in chosen:
        table[f"{m}/{baseline}"] = ratios[m]
        cols += [m, f"{m}/{baseline}"]
    return table[cols]


def _finish(
    table: pd.DataFrame, df: pd.DataFrame, chosen: list[str], baseline: str | None, notes: list[str]
) -> pd.DataFrame:
    units = {}
    for m in chosen:
        u = df.loc[df["metric"] == m, "unit"]
        units[m] = str(u.iloc[0]) if len(u) and str(u.iloc[0]) else UNITS.get(m, "")
    table = _with_ratios(table, chosen, baseline, notes)
    table.attrs.update(
        {
            "units": units,
            "scenarios": list(dict.fromkeys(df["scenario"])),
            "baseline": baseline,
            "runs": list(dict.fromkeys(df["run"])),
            "notes": notes,
        }
    )
    return table


def compare_table(df: pd.DataFrame, metrics: Sequence[str] | None = None, baseline: str | None = None) -> pd.DataFrame:
    """One row per (scenario, allocator): `scenario`, `allocator`, `outcome`, `runs`, one column per metric.

    `metrics` selects and orders the columns (default or ["all"]: every metric present, in the
    order of metrics.UNITS); `baseline` adds `<metric>/<baseline>` after each metric, computed within
    each scenario. Units, scenarios and notes are kept in `table.attrs` for render/rich_tables.
    """
    chosen = _chosen(df, metrics, baseline)
    return _finish(_rows(df, ["scenario", "allocator"], chosen), df, chosen, baseline, [])


def shared_scenarios(df: pd.DataFrame) -> tuple[list[str], list[str]]:
    """(scenarios every allocator has an entry for, the other scenarios), in first-seen order."""
    scenarios = list(dict.fromkeys(df["scenario"]))
    flown = df.groupby("allocator", sort=False)["scenario"].apply(set)
    shared = [s for s in scenarios if all(s in f for f in flown)]
    return shared, [s for s in scenarios if s not in shared]


def aggregate_table(
    df: pd.DataFrame, metrics: Sequence[str] | None = None, baseline: str | None = None
) -> pd.DataFrame:
    """One row per allocator over the shared scenarios only (`allocator`, `outcome`, `runs`, metrics).

    A flight that did not complete is charged (aggregate.charge_flights), never averaged with its own
    numbers. `table.attrs["note"]` says in one line which scenarios entered, which were left out and
    which flights were charged (also `table.attrs["charged"]`); with no scenario shared by every
    allocator the table has no rows.
    """
    chosen = _chosen(df, metrics, baseline)
    shared, left_out = shared_scenarios(df)
    n = len(shared)
    if shared:
        note = f"aggregated over the {n} scenario{'s' if n != 1 else ''} every allocator flew: {', '.join(shared)}"
    else:
        note = "nothing aggregated: no scenario was flown by every allocator"
    if left_out:
        note += f"; left out: {', '.join(left_out)}"
    sub, charged = charge_flights(df[df["scenario"].isin(shared)], chosen)
    if charged:
        note += (
            f"; a flight that did not complete counts {PENALTY:g}× the largest value a completed flight of its "
            f"scenario gave: {', '.join(charged)}"
        )
    table = _finish(_rows(sub, ["allocator"], chosen), df, chosen, baseline, [])
    table.attrs["note"] = note
    table.attrs["charged"] = charged
    table.attrs["shared"], table.attrs["left_out"] = shared, left_out
    return table


def comparison(
    df: pd.DataFrame,
    metrics: Sequence[str] | None = None,
    baseline: str | None = None,
    *,
    aggregate_only: bool = False,
    terminal: bool = False,
) -> tuple[list[pd.DataFrame], pd.DataFrame]:
    """The tables `allocbench compare` shows, and the aggregate table (shown or not).

    The per-scenario table (unless `aggregate_only`), then the aggregate when it is asked for alone or
    the results hold more than one scenario (with one scenario it would repeat the scenario's rows).
    `metrics` None: DEFAULT_METRICS (those present) for a `terminal`, every metric otherwise.
    """
    if metrics is None and terminal:
        metrics = [m for m in DEFAULT_METRICS if m in set(df["metric"])] or None
    agg = aggregate_table(df, metrics=metrics, baseline=baseline)
    if aggregate_only:
        return [agg], agg
    per = compare_table(df, metrics=metrics, baseline=baseline)
    return ([per, agg] if len(per.attrs["scenarios"]) > 1 else [per]), agg


def flight_table(result) -> pd.DataFrame:
    """compare_table of one scenario just flown (execution.runner.ScenarioResult, before any file is
    read back): its DEFAULT_METRICS, one row per allocator; an allocator without a run has one empty row."""
    rows = []
    for o in result.outcomes:
        metrics = o.run.metrics if o.run is not None else {}
        rows += [(o.allocator, o.status, m, metrics[m]) for m in DEFAULT_METRICS if m in metrics] or [
            (o.allocator, o.status, "", float("nan"))
        ]
    df = pd.DataFrame(rows, columns=["allocator", "outcome", "metric", "value"])
    df.insert(0, "scenario", result.scenario.name)
    df.insert(0, "run", str(result.folder))
    df["unit"] = ""
    return compare_table(df)  # every metric of df: the default ones the run has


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
    x = float(value)  # type: ignore[arg-type]  # any cell of a table: numbers, numpy scalars, numeric strings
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


def display_name(allocator: str, outcome: str) -> str:
    """The allocator as human tables show it: flagged when its outcome is not `completed`."""
    return allocator if outcome == COMPLETED else f"{allocator} ({outcome})"


def _header(col: str, units: dict[str, str]) -> str:
    metric, _, base = col.partition("/")
    if base:
        return f"{metric} / {base}"
    u = pretty_unit(units.get(col, ""))
    return f"{col} [{u}]" if u else col


def short_header(col: str, units: dict[str, str]) -> str:
    """A terminal header: the short label, then its unit in brackets on the next line ([–]: no unit;
    [× NAME]: a ratio to allocator NAME)."""
    metric, _, base = col.partition("/")
    unit = f"× {base}" if base else (pretty_unit(units.get(metric, UNITS.get(metric, ""))) or "–")
    return f"{label(metric)}\n[{unit}]"


def label(metric: str) -> str:
    """The metric's short label (sim.metrics.METRICS), or its name when it is not one of them."""
    m = METRICS.get(metric)
    return m.label if m is not None else metric


def better_clause(metrics: Sequence[str]) -> str:
    """Which way is better for `metrics` (sim.metrics.direction): "lower is better" when it is for all of
    them, else "lower is better for a, b; higher is better for c"."""
    ways = {m: direction(m) for m in metrics}
    if all(w == "lower" for w in ways.values()):
        return "lower is better"
    return "; ".join(
        f"{w} is better for {', '.join(m for m in ways if ways[m] == w)}"
        for w in ("lower", "higher")
        if w in ways.values()
    )


def md_cell(text: object) -> str:
    """A markdown table cell: `|` escaped as `\\|` (also inside code spans, as GitHub reads tables) and line
    breaks as spaces, so that a name holding either cannot split the row."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]], align: Sequence[str] | None = None) -> str:
    """A GitHub markdown table (no tabulate dependency; cells through md_cell); `align` items are 'l' or 'r'."""
    align = align or ["l"] + ["r"] * (len(header) - 1)
    esc = [[md_cell(c) for c in r] for r in [header, *rows]]
    out = ["| " + " | ".join(esc[0]) + " |", "| " + " | ".join("---:" if a == "r" else ":---" for a in align) + " |"]
    out += ["| " + " | ".join(r) + " |" for r in esc[1:]]
    return "\n".join(out) + "\n"


def aggregation_note(table: pd.DataFrame) -> str:
    multi = (table["runs"] > 1).any() if "runs" in table else False
    text = ""
    if multi:
        text += (
            f"Where a row has several values, solve times are aggregated with the shifted "
            f"geometric mean (shift {SOLVE_TIME_SHIFT_US:g} µs), other metrics with the arithmetic mean. "
        )
    base = table.attrs.get("baseline")
    if base:
        text += f"Columns `<metric> / {base}` are ratios to allocator {base} in the same scenario. "
    if "outcome" in table and (table["outcome"] != COMPLETED).any():
        text += "Allocators flagged with their outcome are not ranked. "
    if table.attrs.get("charged"):
        text += (
            f"A flight that did not complete counts {PENALTY:g}× the largest value a completed flight of its "
            "scenario gave. "
        )
    clause = better_clause([c for c in table.columns if c in METRICS])
    if clause == "lower is better":
        return text + "Lower is better for every metric."
    return text + clause[0].upper() + clause[1:] + "."


def _sections(table: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """(title, rows) of the human tables: one per scenario, or the aggregate under its note."""
    if "scenario" not in table:
        return [(table.attrs.get("note", "aggregate"), table)]
    return [
        (f"scenario {sc}", table[table["scenario"] == sc].reset_index(drop=True))
        for sc in dict.fromkeys(table["scenario"])
    ]


def _shown(table: pd.DataFrame) -> list[str]:
    """Columns of human tables: the outcome goes into the name, the scenario into the title, `runs`
    only when the rows differ in it."""
    hidden = {"scenario", "outcome"} | ({"runs"} if table["runs"].nunique() <= 1 else set())
    return [c for c in table.columns if c not in hidden]


def _cell(table: pd.DataFrame, i: int, col: str) -> str:
    if col == "allocator":
        return display_name(str(table["allocator"].iloc[i]), str(table["outcome"].iloc[i]))
    return fmt_number(table[col].iloc[i])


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
        text = ""
        for title, rows in _sections(table):
            cols = _shown(table)
            body = [[_cell(rows, i, c) for c in cols] for i in range(len(rows))]
            text += f"Table: {title}\n\n" + markdown_table([_header(c, units) for c in cols], body) + "\n"
        return text + aggregation_note(table) + "\n"
    raise ResultsError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")


def best_rows(table: pd.DataFrame, column: str) -> set[int]:
    """Row positions holding the best value of `column` among the `completed` rows of the same
    scenario (by sim.metrics.direction of its metric; ties kept; none for a metric better neither way)."""
    metric = column.partition("/")[0]
    way = direction(metric)
    if way == "neither" or column in ("allocator", "runs", "scenario", "outcome"):
        return set()
    v = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=float)
    ok = ~np.isnan(v)
    if "outcome" in table:
        ok &= (table["outcome"] == COMPLETED).to_numpy()
    groups = table["scenario"].to_numpy() if "scenario" in table else np.zeros(len(table))
    best: set[int] = set()
    for g in dict.fromkeys(groups):
        mine = ok & (groups == g)
        if mine.any():
            target = np.min(v[mine]) if way == "lower" else np.max(v[mine])
            best |= {int(i) for i in np.flatnonzero(mine & (v == target))}
    return best


def _chunks(widths: list[int], fixed: int, width: int | None) -> list[list[int]]:
    """Column indices split so that each table (the `fixed` first columns repeated) fits `width`
    (rich: 3 characters of padding and border per column, 1 for the last border)."""
    head = list(range(fixed))
    if width is None:
        return [head + list(range(fixed, len(widths)))]
    base = 1 + sum(widths[i] + 3 for i in head)
    out: list[list[int]] = []
    cur: list[int] = []
    used = base
    for i in range(fixed, len(widths)):
        if cur and used + widths[i] + 3 > width:
            out.append(head + cur)
            cur, used = [], base
        cur.append(i)
        used += widths[i] + 3
    return out + [head + cur] if cur or not out else out


def rich_tables(table: pd.DataFrame, width: int | None = None, title: str | None = None) -> list:
    """Rich Tables of compare_table / aggregate_table output: one per scenario (or the aggregate's note
    line and its table), each split into several when its columns do not fit `width` characters. Allocator names are
    never cut; the best value of each metric column among the completed rows is bold green."""
    from rich.table import Table
    from rich.text import Text

    units = table.attrs.get("units", {})
    cols = _shown(table)
    best = {c: best_rows(table, c) for c in cols}
    fixed = 1 + int("runs" in cols)
    out: list[Table | Text] = []
    if "scenario" not in table and title is None:  # the note on a line of its own (a title wraps at the table)
        out.append(Text(table.attrs.get("note", "")))
        title = "aggregate"
    offset = 0
    for heading, rows in _sections(table):
        cells = [[_cell(rows, i, c) for c in cols] for i in range(len(rows))]
        headers = ["allocator" if c == "allocator" else "runs" if c == "runs" else short_header(c, units) for c in cols]
        widths = [
            max([len(line) for line in h.split("\n")] + [len(r[j]) for r in cells]) for j, h in enumerate(headers)
        ]
        parts = _chunks(widths, fixed, width)
        for k, part in enumerate(parts):
            name = title or heading
            t = Table(title=name if len(parts) == 1 else f"{name} ({k + 1}/{len(parts)})", title_justify="left")
            for j in part:
                if cols[j] == "allocator":
                    t.add_column(Text(headers[j]), style="bold", no_wrap=True, min_width=widths[j])
                else:
                    t.add_column(Text(headers[j]), justify="right", no_wrap=True, min_width=widths[j])
            for i, r in enumerate(cells):
                t.add_row(*[Text(r[j], style="bold green" if offset + i in best[cols[j]] else "") for j in part])
            out.append(t)
        offset += len(rows)
    return out


__all__ = [
    "SOLVE_TIME_SHIFT_US",
    "DEFAULT_METRICS",
    "FORMATS",
    "COMPLETED",
    "load_runs",
    "shifted_geometric_mean",
    "aggregate",
    "compare_table",
    "aggregate_table",
    "shared_scenarios",
    "comparison",
    "flight_table",
    "render",
    "rich_tables",
    "markdown_table",
    "md_cell",
    "best_rows",
    "fmt_number",
    "pretty_unit",
    "display_name",
    "label",
    "better_clause",
]
