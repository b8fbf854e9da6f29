"""The envelope figure: `plot_envelopes` draws the result of `envelope.envelopes` in one figure, a subplot per
plane (nominal projection filled, degraded projection over it, slices dashed).

The DOF labels and area units come from `envelope`, imported inside the functions: `envelope` re-exports
the names of this module, so this module must not import it at load time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .figure_marks import limit_text

NOMINAL_COLOR, DEGRADED_COLOR = "#1f77b4", "#d62728"
NOMINAL_SLICE_COLOR, DEGRADED_SLICE_COLOR = "#0b2e6b", "#7a0d0d"  # darker: visible on the outlines


def _limits_text(f_min: np.ndarray, f_max: np.ndarray) -> str:
    """The thrust limits for the title: one pair if all thrusters share it, else the ranges."""
    if np.all(f_min == f_min[0]) and np.all(f_max == f_max[0]):
        return f"limits {limit_text(f_min, f_max)} per thruster"
    return f"limits {limit_text(f_min, f_max)}"


def _num(x: float) -> str:
    """A number for the area box: thin-space thousands from 100 up, 3 significant digits below."""
    return f"{x:,.0f}".replace(",", "\u2009") if abs(x) >= 100 else f"{x:.3g}"


def _closed(p: np.ndarray) -> np.ndarray:
    """The polygon with its first vertex repeated at the end, for drawing the outline."""
    return np.vstack([p, p[:1]])


FIGURE_FORMATS = ("png", "svg", "pdf")


def figure_format_problem(path: str | Path) -> str | None:
    """Why `path` cannot take the envelope figure, or None: its suffix names the format (FIGURE_FORMATS)
    and it must not be a folder."""
    path = Path(path)
    if path.is_dir():
        return f"{path} is a folder; --out names the figure file (.png, .svg or .pdf)"
    if path.suffix.lower()[1:] not in FIGURE_FORMATS:
        return f"{path}: unknown figure format {path.suffix or '(no suffix)'!r}; the suffix must be .png, .svg or .pdf"
    return None


def _draw_polygons(ax, e: dict, faults: list[str], handles: dict[str, tuple[Any, str]]) -> None:
    """Draw one plane's nominal and degraded projections and slices; record the first artist of each kind."""
    nom, deg = e["nominal"], e["degraded"]
    p = _closed(nom["projection"])
    h = ax.fill(p[:, 0], p[:, 1], color=NOMINAL_COLOR, alpha=0.18, lw=0)[0]
    ax.plot(p[:, 0], p[:, 1], color=NOMINAL_COLOR, lw=1.6)
    handles.setdefault("nominal", (h, "nominal projection"))
    if nom["slice"] is not None:
        s = _closed(nom["slice"])
        handles.setdefault(
            "nslice",
            (
                ax.plot(s[:, 0], s[:, 1], color=NOMINAL_SLICE_COLOR, lw=1.3, ls=(0, (5, 5)))[0],
                "nominal slice (other DOFs = 0)",
            ),
        )
    if deg is not None:
        q = _closed(deg["projection"])
        ax.fill(q[:, 0], q[:, 1], color=DEGRADED_COLOR, alpha=0.12, lw=0)
        handles.setdefault(
            "degraded",
            (
                ax.plot(q[:, 0], q[:, 1], color=DEGRADED_COLOR, lw=1.8)[0],
                "degraded projection (" + ", ".join(faults) + ")",
            ),
        )
        if deg["slice"] is not None:
            s = _closed(deg["slice"])
            handles.setdefault(
                "dslice",
                (
                    ax.plot(s[:, 0], s[:, 1], color=DEGRADED_SLICE_COLOR, lw=1.3, ls=(5, (5, 5)))[0],
                    "degraded slice (other DOFs = 0)",
                ),
            )


def _decorate_axes(ax, e: dict) -> None:
    """Origin cross, axis labels, equal aspect for equal units, the area box, title and grid of one plane."""
    from .envelope import DOF_LABELS, area_unit

    nom, deg = e["nominal"], e["degraded"]
    ax.axhline(0, color="0.6", lw=0.6, zorder=0)
    ax.axvline(0, color="0.6", lw=0.6, zorder=0)
    ax.plot([0], [0], marker="+", color="0.3", ms=7, zorder=3)
    a, b = e["dofs"]
    ua, ub = e["units"]
    ax.set_xlabel(f"{DOF_LABELS[a]} [{ua}]")
    ax.set_ylabel(f"{DOF_LABELS[b]} [{ub}]")
    if ua == ub:
        ax.set_aspect("equal", adjustable="datalim")
    text = f"area {_num(nom['area'])} {area_unit(e['units'])}"
    if deg is not None and nom["area"] > 0:
        text += f"\ndegraded {_num(deg['area'])} ({100 * deg['area'] / nom['area']:.0f} %)"
    ax.text(
        0.02,
        0.98,
        text,
        transform=ax.transAxes,
        va="top",
        ha="left",
        fontsize=8.5,
        bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="0.8", alpha=0.9),
    )
    ax.set_title(f"{a}–{b}", fontsize=11, fontweight="bold")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.margins(0.08)


def _title_and_legend(fig, result: dict, handles: dict[str, tuple[Any, str]], has_deg: bool) -> None:
    """The figure's title (scenario, limits, faults if any) and its legend below the subplots."""
    title = f"Attainable wrench envelopes — {result['scenario']} ({_limits_text(result['f_min'], result['f_max'])})"
    if has_deg:
        title += "\nfaults: " + ", ".join(result["faults"])
    fig.suptitle(title, fontsize=12)
    fig.legend(
        [h for h, _ in handles.values()],
        [t for _, t in handles.values()],
        loc="outside lower center",
        ncols=min(len(handles), 2),
        frameon=False,
        fontsize=9,
    )


def plot_envelopes(result: dict, path: str | Path) -> Path:
    """One figure with a subplot per plane: nominal projection filled, degraded projection over it,
    slices (if computed) dashed. The suffix of `path` names the format (png, svg or pdf; ValueError
    otherwise). Written atomically; returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..results import atomic_write

    why = figure_format_problem(path)
    if why:
        raise ValueError(why)
    planes = list(result["planes"].items())
    if not planes:
        raise ValueError("no planes to plot")
    ncols = min(len(planes), 2)
    nrows = int(np.ceil(len(planes) / ncols))
    fig = Figure(figsize=(5.6 * ncols, 4.9 * nrows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)  # Agg explicitly; pyplot's global state is untouched
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    has_deg = any(e["degraded"] is not None for _, e in planes)
    handles: dict[str, tuple[Any, str]] = {}  # legend entry -> (artist, label), first drawn wins
    for ax, (_name, e) in zip(axes, planes):
        _draw_polygons(ax, e, result["faults"], handles)
        _decorate_axes(ax, e)
    for ax in axes[len(planes) :]:
        ax.set_visible(False)
    _title_and_legend(fig, result, handles, has_deg)
    path = Path(path)
    atomic_write(path, lambda p: fig.savefig(p, format=path.suffix.lower()[1:], dpi=130))
    return path


__all__ = ["FIGURE_FORMATS", "figure_format_problem", "plot_envelopes"]
