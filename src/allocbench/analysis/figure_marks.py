"""What makes a results figure readable with many allocators (analysis.figures, figures_t200):

- `agreement_groups`: allocators whose plotted curves agree to plotting precision share one line and one
  legend entry, "wls, daqp, quadprog (agree to 1e-3 m)". The precision is `plot_tolerance`: the power of
  ten at or below 1/1000 of the narrowest panel's data range (under one pixel of a 1,000-pixel axis).
- `unwrap_deg`: an angle series in degrees without the ±360° jumps of a wrapped angle (np.unwrap).
- `mark_faults`: a dotted vertical line at each fault time, named on the top axis ("T5, T6 off").
- `mark_divergence`: an x at the last finite sample of a flight that diverged.
- `limit_text`: thrust limits rounded for display, 3 significant digits ("-42 / +54.5 N").

matplotlib is imported inside the functions.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

AGREE_FRACTION = 1e-3  # curves within this fraction of the data's range are drawn as one
LABEL_WIDTH = 40  # characters per legend line of a group's label
DIVERGED = "diverged"


def plot_tolerance(series: Mapping[str, np.ndarray]) -> float:
    """The plotting precision of `series` (name -> (steps,) or (steps, k) arrays): per column, the range of
    its finite values over every array; 10^floor(log10(AGREE_FRACTION * the smallest non-zero range)),
    so the panel with the narrowest range decides; 0 if every range is 0."""
    cols = [np.asarray(v, dtype=float).reshape(len(v), -1) for v in series.values()]
    spans = []
    for j in range(max((c.shape[1] for c in cols), default=0)):
        values = np.concatenate([c[:, j] for c in cols if c.shape[1] > j])
        values = values[np.isfinite(values)]
        if values.size and np.ptp(values) > 0:
            spans.append(float(np.ptp(values)))
    if not spans:
        return 0.0
    return 10.0 ** math.floor(math.log10(AGREE_FRACTION * min(spans)))


def agreement_groups(series: Mapping[str, np.ndarray], tol: float, kinds: Mapping[str, Any] | None = None):
    """Group the names of `series` (name -> array, in order) whose arrays agree: an array joins the first
    group whose first member has the same shape, the same kind (`kinds`, e.g. the outcome) and
    max |a − b| <= tol (NaN where both are NaN counts as agreeing). Returns the groups, in first-member order."""
    groups: list[list[str]] = []
    for name, values in series.items():
        for group in groups:
            first = series[group[0]]
            if kinds is not None and kinds.get(name) != kinds.get(group[0]):
                continue
            if first.shape != values.shape:
                continue
            both_nan = np.isnan(first) & np.isnan(values)
            diff = np.where(both_nan, 0.0, np.abs(first - values))
            if not np.any(np.isnan(diff)) and float(np.max(diff, initial=0.0)) <= tol:
                group.append(name)
                break
        else:
            groups.append([name])
    return groups


def tolerance_text(tol: float, unit: str) -> str:
    """1e-3 -> "1e-3 m"; 0 -> "exactly"."""
    if tol <= 0:
        return "exactly"
    return f"1e{round(math.log10(tol))} {unit}".strip()


def group_label(labels: Sequence[str], tol: float, unit: str, width: int = LABEL_WIDTH) -> str:
    """One legend entry: the label alone, or "a, b, c (agree to 1e-3 m)" wrapped at `width` characters
    (the clause in parentheses is never split)."""
    if len(labels) == 1:
        return labels[0]
    clause = "(agree exactly)" if tol <= 0 else f"(agree to {tolerance_text(tol, unit)})"
    lines = textwrap.wrap(", ".join(labels), width, break_on_hyphens=False)
    if len(lines[-1]) + 1 + len(clause) <= width:
        lines[-1] += " " + clause
    else:
        lines.append(clause)
    return "\n".join(lines)


def unwrap_deg(angles_deg: np.ndarray) -> np.ndarray:
    """Angles in degrees (steps, k) unwrapped along the steps: no jump of more than 180° between samples."""
    a = np.asarray(angles_deg, dtype=float)
    out = a.copy()
    finite = np.all(np.isfinite(a), axis=-1) if a.ndim > 1 else np.isfinite(a)
    out[finite] = np.degrees(np.unwrap(np.radians(a[finite]), axis=0))
    return out


def fault_events(scenario) -> list[tuple[float, str]]:
    """(time, "T5, T6 off") per distinct fault time of the scenario, in time order."""
    by_time: dict[float, list[str]] = {}
    for f in getattr(scenario, "faults", ()):
        what = f"{f.thruster} {f.kind}" + ("" if f.kind == "off" else f" {f.value:g}")
        by_time.setdefault(float(f.time), []).append(what)
    out = []
    for t in sorted(by_time):
        items = by_time[t]
        kinds = {i.split(" ", 1)[1] for i in items}
        text = ", ".join(i.split(" ", 1)[0] for i in items) + " " + kinds.pop() if len(kinds) == 1 else ", ".join(items)
        out.append((t, text))
    return out


def mark_faults(axes: Sequence[Any], scenario, name_on: Any = None) -> None:
    """A dotted vertical line at each fault time on every axis of `axes` (time on x), the fault named at the
    top of `name_on` (default: the first axis)."""
    events = fault_events(scenario)
    for ax in axes:
        for t, _ in events:
            ax.axvline(t, color="0.25", linestyle=":", linewidth=1.1, zorder=0.5)
    top = name_on if name_on is not None else (axes[0] if len(axes) else None)
    if top is None:
        return
    box = {"facecolor": "white", "alpha": 0.7, "edgecolor": "none", "pad": 1}
    style = {"fontsize": "x-small", "va": "top", "ha": "left", "color": "0.2", "bbox": box}
    for t, text in events:
        top.text(t, 0.98, f" fault: {text}", transform=top.get_xaxis_transform(), **style)


def mark_divergence(ax, x: np.ndarray, y: np.ndarray, color: str) -> bool:
    """An x at the last sample where both x and y are finite; False if there is none."""
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if not ok.size:
        return False
    i = ok[-1]
    ax.plot(
        [x[i]],
        [y[i]],
        linestyle="none",
        marker="X",
        markersize=9,
        color=color,
        markeredgecolor="black",
        markeredgewidth=0.6,
        zorder=12,
    )
    return True


def divergence_handle():
    """The legend entry of the x that mark_divergence draws."""
    from matplotlib.lines import Line2D

    return Line2D(
        [], [], linestyle="none", marker="X", markersize=8, color="0.5", markeredgecolor="black", markeredgewidth=0.6
    )


def round_display(v: float, digits: int = 3) -> str:
    """v to `digits` significant digits (none dropped before the decimal point), no trailing zeros:
    -41.9536 -> "-42", 54.4632 -> "54.5", 0.012345 -> "0.0123", 1234.5 -> "1234"."""
    if not math.isfinite(v) or v == 0:
        return f"{v:g}"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(v))))
    text = f"{v:.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text == "-0" else text


def limit_text(f_min: Sequence[float] | np.ndarray, f_max: Sequence[float] | np.ndarray, unit: str = "N") -> str:
    """ "-42 / +54.5 N" when every thruster has the same limits, else "-42…-40 / +50…+54.5 N"."""

    def span(values: Sequence[float] | np.ndarray, sign: str) -> str:
        lo, hi = (round_display(float(v)) for v in (min(values), max(values)))
        lo, hi = (s if s.startswith("-") else sign + s for s in (lo, hi))
        return lo if lo == hi else f"{lo}…{hi}"

    return f"{span(f_min, '')} / {span(f_max, '+')} {unit}"


__all__ = [
    "AGREE_FRACTION",
    "agreement_groups",
    "divergence_handle",
    "fault_events",
    "group_label",
    "limit_text",
    "mark_divergence",
    "mark_faults",
    "plot_tolerance",
    "round_display",
    "tolerance_text",
    "unwrap_deg",
]
