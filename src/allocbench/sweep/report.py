"""write_sweep_report: sweep.csv, summary.csv, figures/*.png and sweep.md, rebuilt from the cell
folders and sweep.json alone."""

from __future__ import annotations

import json
import re
from functools import partial
from pathlib import Path
from typing import Any

from .edit import _show
from .expand import DOFS
from .plots import PLOT_METRICS_MAX, _slug, parameter_figure
from .spec import NO_FAULT
from .summary import (
    MIN_N_INTERVAL,
    _interval_text,
    _point_of,
    _points,
    collect,
    read_index,
    summarize,
)


def write_sweep_report(out: str | Path, baseline: str | None = None) -> dict[str, Any]:
    """Rebuild sweep.csv, summary.csv, figures/*.png and sweep.md of a sweep folder from its files.

    Returns {"csv", "summary_csv", "markdown", "figures"} (paths)."""
    from ..results import atomic_write, atomic_write_text

    out = Path(out)
    index = read_index(out)
    baseline = baseline or index.get("baseline") or index["allocators"][0]
    df = collect(out, index)
    csv_path = out / "sweep.csv"
    atomic_write(csv_path, lambda p: df.to_csv(p, index=False))
    summary = summarize(df, index, baseline)
    summary_path = out / "summary.csv"
    atomic_write(summary_path, lambda p: summary.drop(columns="_point").to_csv(p, index=False))

    metrics = [m for m in index["metrics"] if m in df.columns]
    figures = []
    for key in index["swept"]:
        if metrics:
            fig = parameter_figure(df, index, key, metrics[:PLOT_METRICS_MAX])
            figures.append(out / "figures" / f"{_slug(key)}.png")
            atomic_write(figures[-1], partial(fig.savefig, format="png"))

    tables = _Tables(df, summary, index, baseline)
    lines = _header_lines(index, baseline) + _summary_lines(df, index, metrics) + _outcome_lines(df, index)
    lines += _per_point_intro(summary)
    for m in metrics:
        lines += tables.metric_lines(m)
    lines += tables.fault_lines(metrics) + _figure_lines(index, figures) + _FILES_LINES
    md = out / "sweep.md"
    atomic_write_text(md, re.sub(r"\n{3,}", "\n\n", "\n".join(lines)))  # one blank line between blocks
    return {"csv": csv_path, "summary_csv": summary_path, "markdown": md, "figures": figures}


def _header_lines(index: dict, baseline: str) -> list[str]:
    """Title, description and what the sweep is: files, allocators, cells, replicates, settings, last run."""
    cells = index["cells"]
    last = index.get("last_run", {})
    replicates = len(index["seeds"]) * (index.get("random_samples") or 1)
    lines = [f"# Sweep {index['name']}", ""]
    if index.get("description"):
        lines += [index["description"], ""]
    lines += [
        f"- sweep file: `{index['sweep_file']}` (sha256 {index['sweep_sha256'][:12]}); scenario: `{index['scenario']}`",
        f"- allocators: {', '.join(index['allocators'])}; baseline of the paired differences: **{baseline}**",
        f"- {len(cells)} cells = {len({c['variant'] for c in cells})} variants x "
        f"{len(index['seeds'])} seeds ({', '.join(map(str, index['seeds']))})"
        + (
            f" ; {index['random_samples']} random samples (seed {index['random_seed']}) per grid point"
            if index.get("random_samples")
            else ""
        ),
        f"- replicates per grid point: {replicates} (seeds"
        + (" x random samples" if index.get("random_samples") else "")
        + "); "
        f"intervals are 95 % t-intervals over the completed ones, clipped to the metric's range (>= 0; "
        f"saturation_fraction <= 1); none for n < {MIN_N_INTERVAL}; cells not completed (diverged, failed, "
        "error, ...) are not in any mean and are counted in the column *not completed*",
    ]
    fixed = {k: v[0] for k, v in index["grid"].items() if len(v) == 1}
    if fixed:
        lines.append("- fixed settings: " + ", ".join(f"`{k}` = {_show(v)}" for k, v in fixed.items()))
    swept_grid = {k: v for k, v in index["grid"].items() if len(v) > 1}
    for k, v in swept_grid.items():
        lines.append(f"- swept: `{k}` in {', '.join(_show(x) for x in v)}")
    for k, d in index.get("random", {}).items():
        lines.append(f"- random: `{k}` {d['distribution']}")
    if index.get("faults"):
        gens = [
            f"{f['generator']}" + ("" if f["generator"] == NO_FAULT else f" ({f['kind']} at t = {f['time']:g} s)")
            for f in index["faults"]
        ]
        n_cases = len({c["params"].get("faults") for c in cells})
        lines.append(f"- fault cases: {n_cases} from {', '.join(gens)}")
    if last:
        where = last.get("scheduler") or f"{last.get('workers')} worker(s)"
        lines.append(
            f"- last run: executor {last.get('executor')} ({where}), {last.get('cells_flown')} cells "
            f"flown in {last.get('wall_s')} s, {last.get('cells_skipped')} already complete, "
            f"{last.get('date_utc')}"
        )
        for n in last.get("notes", []):
            lines.append(f"- note: {n}")
    lines.append("")
    return lines


def _pooled(df, metric: str, count: bool = True) -> str:
    """The mean of `metric` over the completed rows of `df`, with "(k not completed)" if any did not
    (and `count`)."""
    from ..analysis.compare import fmt_number

    done = df.loc[df["outcome"] == "completed", metric].dropna() if metric in df else df.iloc[:0, 0]
    bad = int((df["outcome"] != "completed").sum())
    text = fmt_number(float(done.mean())) if len(done) else "–"
    return text + (f" ({bad} not completed)" if bad and count else "")


def _summary_lines(df, index: dict, metrics: list[str]) -> list[str]:
    """## Summary: per allocator, each metric's mean over every completed cell; then per swept factor,
    the first metric's mean per value and allocator, pooled over the other factors and the seeds."""
    from ..analysis.compare import markdown_table, pretty_unit
    from ..sim.metrics import UNITS

    if not metrics:
        return []
    allocators = index["allocators"]

    def head(m: str) -> str:
        unit = pretty_unit(UNITS.get(m, ""))
        return f"{m} [{unit}]" if unit else m

    rows = []
    for a in allocators:
        mine = df[df["allocator"] == a]
        done = int((mine["outcome"] == "completed").sum())
        rows.append([a, f"{done}/{len(mine)}", *[_pooled(mine, m, count=False) for m in metrics]])
    lines = [
        "## Summary",
        "",
        "Per allocator: the cells it completed and each metric's mean over them (every parameter and seed "
        "pooled; the tables per grid point, with intervals and paired differences, follow below).",
        "",
        markdown_table(["allocator", "completed", *map(head, metrics)], rows),
        "",
    ]
    first = metrics[0]
    for key in index["point_keys"]:
        values = {json.dumps(c["params"].get(key), default=str): c["params"].get(key) for c in index["cells"]}
        col = df[key].map(lambda v: json.dumps(v, default=str)) if key in df else None
        if col is None or len(values) < 2:
            continue
        rows = []
        for jv, v in values.items():
            at = df[col == jv]
            rows.append([_show(v)] + [_pooled(at[at["allocator"] == a], first) for a in allocators])
        name = "fault case" if key == "faults" else key
        lines += [
            f"Mean {head(first)} per {name}, pooled over the other parameters and the seeds "
            "(k not completed: flights not in the mean).",
            "",
            markdown_table([name, *allocators], rows, ["l"] + ["r"] * len(allocators)),
            "",
        ]
    return lines


def _per_point_intro(summary) -> list[str]:
    """## Per grid point, and once for the whole report the rule for intervals."""
    means = summary[summary["kind"] == "mean"]
    if means.empty:  # no metric: no tables
        return []
    ns = sorted({int(n) for n in means["n"] if n > 0})
    if ns and ns[-1] < MIN_N_INTERVAL:
        rule = (
            f"No intervals: every grid point has n = {', '.join(map(str, ns))} completed replicate(s); an "
            f"interval needs n >= {MIN_N_INTERVAL} (seeds x random samples)."
        )
    else:
        rule = f"A value without [interval] has fewer than {MIN_N_INTERVAL} completed replicates."
    return ["## Per grid point", "", rule, ""]


def _outcome_lines(df, index: dict) -> list[str]:
    """## Outcomes: counts per allocator and outcome, and the first 40 cells not completed."""
    from ..analysis.compare import markdown_table

    point_keys = index["point_keys"]
    lines = ["## Outcomes", ""]
    from ..results.outcomes import display_order

    counts = df.groupby(["allocator", "outcome"]).size()
    present = display_order(df["outcome"])
    rows = [[a] + [str(int(counts.get((a, o), 0))) for o in present] for a in index["allocators"]]
    lines += [markdown_table(["allocator", *present], rows), ""]
    bad = df[df["outcome"] != "completed"]
    if not bad.empty:
        shown = bad.head(40)
        lines += ["Cells not completed" + (f" (first 40 of {len(bad)})" if len(bad) > 40 else "") + ":", ""]
        lines += [
            markdown_table(
                ["cell", *point_keys, "seed", "allocator", "outcome", "message"],
                align=["l"] * (len(point_keys) + 5),
                rows=[
                    [
                        r["cell"],
                        *[_show(r[k]) for k in point_keys],
                        str(r["seed"]),
                        r["allocator"],
                        r["outcome"],
                        str(r["message"])[:200],
                    ]
                    for _, r in shown.iterrows()
                ],
            ),
            "",
        ]
    return lines


class _Tables:
    """The per-metric and fault-case tables of sweep.md, one row per grid point."""

    def __init__(self, df, summary, index: dict, baseline: str):
        self.df, self.summary, self.index, self.baseline = df, summary, index, baseline
        self.point_keys = index["point_keys"]
        self.points = _points(index)
        self.header_points = self.point_keys or ["(all cells)"]
        keyed = df.assign(_point=df["cell"].map(_point_of(index)))
        self.by_point = {jp: g for jp, g in keyed.groupby("_point", sort=False)}
        self._not_completed: dict[str, str] = {}  # point -> its text: every metric's table repeats it
        self._tables: dict[tuple[str, str], dict[str, dict[str, Any]]] | None = None

    def point_cells(self, point: tuple) -> list[str]:
        return [_show(v) for v in point] if self.point_keys else ["all"]

    def table(self, kind: str, metric: str) -> dict[str, dict[str, Any]]:
        """{point: {allocator: its summary row}} of one kind and metric (the rows grouped once)."""
        if self._tables is None:
            self._tables = {}
            for r in self.summary.to_dict("records"):
                self._tables.setdefault((r["kind"], r["metric"]), {}).setdefault(r["_point"], {})[r["allocator"]] = r
        return self._tables.get((kind, metric), {})

    @staticmethod
    def interval(r, signed=False) -> str:
        return _interval_text(r["mean"], r["ci_low"], r["ci_high"], r["n"], signed) if r is not None else "–"

    def not_completed(self, point: tuple) -> str:
        """'admm: 1 diverged, 1 failed; wls: 2 timeout' for the cells of a grid point that did not complete."""
        jp = json.dumps(point, default=str)
        if jp not in self._not_completed:
            self._not_completed[jp] = self._count_not_completed(self.by_point.get(jp))
        return self._not_completed[jp]

    def _count_not_completed(self, g) -> str:
        bad = g[g["outcome"] != "completed"] if g is not None else self.df.iloc[:0]
        parts = []
        for a in self.index["allocators"]:
            counts = bad.loc[bad["allocator"] == a, "outcome"].value_counts(sort=False)
            if len(counts):
                parts.append(f"{a}: " + ", ".join(f"{n} {o}" for o, n in counts.items()))
        return "; ".join(parts) or "–"

    def metric_lines(self, m: str) -> list[str]:
        """## <metric>: mean [95 % CI] per grid point and allocator, then the paired differences."""
        from ..analysis.compare import markdown_table, pretty_unit
        from ..sim.metrics import UNITS, is_machine_dependent

        allocators, baseline, points, header_points = (
            self.index["allocators"],
            self.baseline,
            self.points,
            self.header_points,
        )
        others = [a for a in allocators if a != baseline]
        unit = pretty_unit(UNITS.get(m, ""))
        lines = [
            f"### {m}" + (f" [{unit}]" if unit else ""),
            "",
            "Mean [95 % CI] over the completed replicates"
            + (" (timing: machine-dependent)" if is_machine_dependent(m) else "")
            + ".",
            "",
        ]
        t = self.table("mean", m)
        rows = [
            self.point_cells(p)
            + [self.interval(t.get(json.dumps(p, default=str), {}).get(a)) for a in allocators]
            + [self.not_completed(p)]
            for p in points
        ]
        lines += [
            markdown_table(
                [*header_points, *allocators, "not completed"],
                rows,
                ["l"] * len(header_points) + ["r"] * len(allocators) + ["l"],
            ),
            "",
        ]
        if others:
            t = self.table("diff", m)
            rows = [
                self.point_cells(p)
                + [self.interval(t.get(json.dumps(p, default=str), {}).get(a), True) for a in others]
                for p in points
            ]
            lines += [
                f"Paired difference allocator − {baseline} (same cell), mean [95 % CI]; bold: the interval excludes 0.",
                "",
                markdown_table(
                    [*header_points, *[f"{a} − {baseline}" for a in others]],
                    rows,
                    ["l"] * len(header_points) + ["r"] * len(others),
                ),
                "",
            ]
        return lines

    def fault_lines(self, metrics: list[str]) -> list[str]:
        """## Fault cases: rank and attainable extremes per case, the tracking degradation, what did not complete."""
        from ..analysis.compare import fmt_number, markdown_table

        point_keys, allocators = self.point_keys, self.index["allocators"]
        att_cols = [c for c in self.df.columns if c.startswith("attainable_")]
        if "faults" not in point_keys or not att_cols:
            return []
        track = "position_rmse_m" if "position_rmse_m" in metrics else (metrics[0] if metrics else None)
        deg = self.table("degradation", track) if track else {}
        lines = [
            "## Fault cases",
            "",
            "Per case: the rank of the working thrusters' K and the per-axis extremes of the attainable "
            "pure wrench (min…max; N for X Y Z, N m for K M N; – where no pure wrench exists along the "
            "axis) once the faults have happened"
            + (
                f"; Δ {track} = case − no fault, paired on the seed and the other parameters, "
                "mean [95 % CI] (bold: the interval excludes 0)"
                if deg
                else ""
            )
            + "; and the flights that did not complete.",
            "",
        ]
        rows = []
        for p in self.points:
            jp = json.dumps(p, default=str)
            g = self.by_point.get(jp)
            if g is None:
                continue
            r = g.iloc[0]
            row = self.point_cells(p) + [fmt_number(r["attainable_rank"])]
            row += [f"{fmt_number(r[f'attainable_{d}_min'])}…{fmt_number(r[f'attainable_{d}_max'])}" for d in DOFS]
            if deg:
                is_ref = dict(zip(point_keys, p)).get("faults") == NO_FAULT
                row += ["(reference)" if is_ref else self.interval(deg.get(jp, {}).get(a), True) for a in allocators]
            rows.append(row + [self.not_completed(p)])
        head = [*point_keys, "rank", *DOFS] + ([f"Δ {track} {a}" for a in allocators] if deg else [])
        return lines + [markdown_table(head + ["not completed"], rows), ""]


def _figure_lines(index: dict, figures: list[Path]) -> list[str]:
    """## Figures: each figure with its caption."""
    if not figures:
        return []
    lines = ["## Figures", ""]
    for key, fig in zip(index["swept"], figures):
        rest = [k for k in index["swept"] if k != key]
        if key in index.get("random", {}):
            cap = f"Every completed cell's value against its draw of `{key}`, one colour per allocator."
        else:
            cap = (
                f"Mean over the completed cells at each value of `{key}` with its 95 % t-interval (band, "
                "clipped to the metric's range), one line per allocator"
                + (f"; pooled over {', '.join(f'`{k}`' for k in rest)} and the seeds" if rest else "; over the seeds")
                + f". Where fewer than {MIN_N_INTERVAL} cells completed the values are drawn, without a "
                "band (noted in the panel)."
            )
        left_out = "not drawn" if key in index.get("random", {}) else "not in the mean"
        cap += (
            " An x at the foot of a panel counts the allocator's cells at that value that did not "
            f"complete (diverged, failed, error, ...): they are {left_out}."
        )
        lines += [f"### {key}", "", f"![{key}](figures/{fig.name})", "", cap, ""]
    return lines


_FILES_LINES = [
    "## Files",
    "",
    "`sweep.csv`: one row per (cell, allocator), parameters, outcome and every metric; `summary.csv`: "
    "the aggregates above (kind mean | diff | degradation); `cells/<cell>/`: each cell's results "
    "folder (`allocbench report` / `allocbench compare` read them); `sweep.json`: the cells and their "
    "parameters.",
    "",
]
