"""The pieces every figure of a results folder's report is built from (analysis.figures,
analysis.figures_t200): the constrained-layout matplotlib Figure at DPI, the legend outside the axes
(two columns beyond LEGEND_TWO_COLUMNS entries) and the figure width it takes, an allocator's line
style, the groups of allocators drawn as one line (figure_marks.agreement_groups), the "no data" text,
the thruster grid, and the atomic file write.

PNGs are written at DPI = 150: the widest figure (16 in) is 2,400 px and every file stays well under
1.5 MB; svg / pdf (figures.FORMATS) are the copies for print.

matplotlib is imported inside the functions (no pyplot, no global backend change).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..results import atomic_write
from .figure_marks import agreement_groups, group_label, plot_tolerance
from .report_data import ReportData
from .styles import allocator_style

DPI = 150
LEGEND_TWO_COLUMNS = 12


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=DPI, layout="constrained")


def _legend_columns(entries: int) -> int:
    return 2 if entries > LEGEND_TWO_COLUMNS else 1


def _legend_width(entries: int) -> float:
    """Extra figure width (inches) for a legend outside the axes."""
    return 1.9 * _legend_columns(entries) if entries else 0.0


def _legend(fig, handles, labels, title: str | None = "allocator") -> None:
    if not handles:
        return
    ncols = _legend_columns(len(labels))
    fig.legend(handles, labels, loc="outside right upper", ncols=ncols, title=title, fontsize="small", frameon=False)


def _no_data(ax, text: str = "no allocator produced a timeseries") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _line_kw(data: ReportData, name: str, lw: float = 1.2) -> dict[str, Any]:
    return {**allocator_style(name), "linewidth": lw, "label": data.label(name)}


def _groups(data: ReportData, names, values_of, unit: str) -> list[tuple[str, list[str], str]]:
    """(first member, members, legend label) per group of `names` whose values_of(timeseries) agree to
    plotting precision (figure_marks.plot_tolerance; flights of different outcomes never share a group)."""
    series = {n: np.asarray(values_of(data.timeseries[n]), dtype=float) for n in names}
    tol = plot_tolerance(series)
    groups = agreement_groups(series, tol, kinds={n: data.outcome(n) for n in names})
    return [(g[0], g, group_label([data.label(n) for n in g], tol, unit)) for g in groups]


def _group_kw(first: str, label: str, lw: float = 1.2) -> dict[str, Any]:
    return {**allocator_style(first), "linewidth": lw, "label": label}


def _thrust_grid(n: int) -> tuple[int, int]:
    """(rows, columns) for n panels: 4, 3 or 5 columns, the fewest empty slots (they hold the legend)."""
    ncols = min((c for c in (4, 3, 5)), key=lambda c: -(-n // c) * c - n) if n > 4 else max(n, 1)
    return -(-n // ncols), ncols


def _save(fig, path: Path) -> None:
    """Write `fig` in the format of the path's suffix: png at DPI (zlib level 6)."""
    fmt = path.suffix[1:]
    kw = {"pil_kwargs": {"compress_level": 6}} if fmt == "png" else {}
    atomic_write(path, lambda p: fig.savefig(p, format=fmt, dpi=DPI, **kw))
