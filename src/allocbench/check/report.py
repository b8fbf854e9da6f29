"""Rendering a CheckReport: rich tables for the terminal, GitHub markdown for CI (the library never prints)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from ..analysis.compare import fmt_number, markdown_table, pretty_unit
from .gate import IMPROVEMENT, NEW, OK, REGRESSION, WARNING, CheckReport, Finding

__all__ = [
    "COLUMNS",
    "STATUS_STYLE",
    "STATUS_TEXT",
    "finding_cells",
    "markdown_report",
    "report_sections",
    "rich_table",
]


STATUS_STYLE = {REGRESSION: "bold red", WARNING: "yellow", IMPROVEMENT: "green", OK: "", NEW: "cyan"}


def _num(x: Any, unit: str = "") -> str:
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    u = pretty_unit(unit)
    s = fmt_number(x)
    return f"{s} {u}" if u and s not in ("–",) else s


def finding_cells(f: Finding) -> dict[str, str]:
    """Display strings: what, baseline, new, change, limit (the same for rich and markdown)."""
    if f.kind == "outcome":
        return {
            "baseline": str(f.baseline),
            "new": str(f.new),
            "change": f.message or "–",
            "limit": "completed" if f.baseline == "completed" else "–",
        }
    if f.kind == "timing":
        base = f"{_num(f.baseline, f.unit)} ({fmt_number(f.baseline_ratio)} cal)"
        new = f"{_num(f.new, f.unit)} ({fmt_number(f.new_ratio)} cal)" if f.new is not None else "–"
        if f.tries:
            every = "every try" if f.status == REGRESSION else "best of"
            change = f"×{f.change:.2f} vs calibration ({every}: {', '.join(f'×{t:.2f}' for t in f.tries)})"
        elif math.isfinite(f.change):
            change = f"×{f.change:.2f} vs calibration"
        else:
            change = f.message or "–"
        return {"baseline": base, "new": new, "change": change, "limit": f"≤ ×{f.limit:g}"}
    rel = f.relative_change
    if f.message:
        change = f.message
    elif math.isfinite(f.change):
        sign = "+" if f.change > 0 else ""
        if not math.isfinite(rel):
            pct = ""
        elif abs(rel) < 1e-3:
            pct = f" ({rel * 100:+.2g}%)"
        elif abs(rel) < 10:
            pct = f" ({rel:+.1%})"
        else:
            pct = f" (×{1 + rel:.3g})"
        change = f"{sign}{fmt_number(f.change)}{pct}"
    else:
        change = fmt_number(f.change)
    tol = f.limit
    limit = f"≤ +{_num(tol, f.unit)}" if math.isfinite(tol) else "–"
    return {"baseline": _num(f.baseline, f.unit), "new": _num(f.new, f.unit), "change": change, "limit": limit}


COLUMNS = ("scenario", "allocator", "metric", "baseline", "new", "change", "limit")


STATUS_TEXT = {REGRESSION: "regression", WARNING: "warning", IMPROVEMENT: "improvement", OK: "within", NEW: "new"}


def _rows(findings: Sequence[Finding], status: bool = False) -> list[list[str]]:
    rows = []
    for f in findings:
        c = finding_cells(f)
        row = [f.scenario, f.allocator, f.metric, c["baseline"], c["new"], c["change"], c["limit"]]
        rows.append(row + [STATUS_TEXT.get(f.status, f.status)] if status else row)
    return rows


def rich_table(findings: Sequence[Finding], title: str, style: str = "", status: bool = False):
    """A rich Table of findings: scenario, allocator, metric, baseline, new, change, limit (, status)."""
    from rich.table import Table
    from rich.text import Text

    table = Table(title=title, title_justify="left", title_style=style or None)
    for col in COLUMNS + (("status",) if status else ()):
        right = col in ("baseline", "new", "change", "limit")
        table.add_column(
            col,
            justify="right" if right else "left",
            style="bold" if col == "allocator" else None,
            overflow="fold",
            no_wrap=not right and col != "change",
        )
    for f, row in zip(findings, _rows(findings, status)):
        cells: list[str | Text] = list(row)
        if status:
            cells[-1] = Text(row[-1], style=STATUS_STYLE.get(f.status, ""))
        table.add_row(*cells)
    return table


def report_sections(report: CheckReport, show_all: bool = False) -> list[tuple[str, str, list[Finding]]]:
    """(title, style, findings) of the non-empty sections, most important first."""
    improvements = report.improvements
    if not show_all:  # faster tails on a noisy machine are not news; gating metrics and accuracy are
        improvements = [f for f in improvements if f.gate]
    sections = [
        ("regressions (fail the check)", "bold red", report.regressions),
        ("warnings: beyond the limit on non-gating metrics (do not fail)", "yellow", report.warnings),
        ("improvements (never fail; consider --update-baseline)", "green", improvements),
        ("no baseline value", "cyan", report.with_status(NEW)),
    ]
    if show_all:
        sections.append(("within tolerance", "", report.with_status(OK)))
    return [s for s in sections if s[2]]


def markdown_report(report: CheckReport, show_all: bool = False) -> str:
    """The report as GitHub markdown (for $GITHUB_STEP_SUMMARY or a PR comment)."""
    verdict = "❌ regressions found" if report.regressions else "✅ all hold"
    out = [f"## allocbench check: {verdict}", "", report.summary(), ""]
    for title, _, findings in report_sections(report, show_all):
        out += [f"### {title}", "", markdown_table(list(COLUMNS), _rows(findings))]
    if report.notes:
        out += ["### notes", ""] + [f"- {n}" for n in report.notes] + [""]
    return "\n".join(out)
