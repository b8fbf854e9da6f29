"""Figures: every plotted metric against one swept parameter, one line per allocator."""

from __future__ import annotations

import json
import math
import os
import re
import textwrap
from collections import Counter
from collections.abc import Sequence
from typing import Any

from .edit import _show, parse_key
from .spec import NO_FAULT
from .summary import MIN_N_INTERVAL, _too_few, metric_range, t_interval

PLOT_METRICS_MAX = 6
TICK_WRAP = 14  # characters per line of a categorical tick label (fault cases)


def _slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_") or "parameter"


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


# Units of the scenario keys a sweep varies, by the key's last name (docs/scenario-format.md); keys
# ending in _deg are degrees; the others (model_error, iteration caps, weights) are dimensionless.
PARAMETER_UNITS = {
    "speed": "m/s",
    "vertical_speed": "m/s",
    "duration": "s",
    "ramp_time": "s",
    "period": "s",
    "segment_time": "s",
    "dt": "s",
    "time_constant": "s",
    "time": "s",
    "radius": "m",
    "min_thrust": "N",
    "max_thrust": "N",
    "mass": "kg",
    "buoyancy": "N",
    "volume": "m³",
    "gravity": "m/s²",
    "water_density": "kg/m³",
    "natural_frequency": "rad/s",
    "integral_gain": "1/s³",
}


def parameter_label(key: str) -> str:
    """Axis label of a swept parameter: 'current.speed [m/s]', 'fault case'."""
    if key == "faults":
        return "fault case"
    parts = parse_key(key)
    assert parts is not None, key  # swept keys are validated dotted keys
    name = parts[-1][0]
    unit = "deg" if name.endswith("_deg") else PARAMETER_UNITS.get(name, "")
    return f"{key} [{unit}]" if unit else key


def tick_labels(values: Sequence[Any], width: int = TICK_WRAP) -> tuple[list[str], str]:
    """Tick labels of categorical values (fault cases): the ending that every label but "none" shares
    (" at 25 % (unknown to the allocator)", from a space on) taken out and returned, the rest wrapped
    at `width` characters."""
    texts = [_show(v) for v in values]
    named = [t for t in texts if t != NO_FAULT]
    common = ""
    if len(named) > 1:
        rev = os.path.commonprefix([t[::-1] for t in named])[::-1]
        common = rev[rev.find(" ") :] if " " in rev else ""
        if any(len(t) == len(common) for t in named):
            common = ""
    cut = [t[: len(t) - len(common)] if common and t != NO_FAULT else t for t in texts]
    return ["\n".join(textwrap.wrap(t, width, break_on_hyphens=False)) or t for t in cut], common


def _mean_band(ax, done, cell_pos, pos: list[float], m: str, style: dict) -> set[int]:
    """One allocator's line of means at the grid values `pos` and its 95 % band; the values
    themselves where fewer than MIN_N_INTERVAL completed. Returns those small n."""
    import numpy as np

    few: set[int] = set()
    groups = dict(list(done.groupby(cell_pos)))
    stats = []  # (mean, low, high) per value; NaN: nothing completed
    for p in pos:
        values = groups[p][m].tolist() if p in groups else []
        mean, lo, hi, n = t_interval(values, bounds=metric_range(m))
        stats.append((mean, lo, hi))
        if 0 < n < MIN_N_INTERVAL:
            few.add(n)
            ax.scatter([p] * len(values), values, s=12, facecolors="none", edgecolors=style["color"], lw=0.8)
    means, los, his = (np.asarray(col, dtype=float) for col in zip(*stats))
    ax.plot(pos, means, marker="o", ms=3.5, color=style["color"], linestyle=style["linestyle"], lw=1.4)
    ax.fill_between(pos, los, his, color=style["color"], alpha=0.18, lw=0)
    return few


def _legend_handles(df, allocators: list[str], ok, is_random: bool) -> list:
    """One legend entry per allocator (with its count of cells not completed) and the x marker's."""
    from matplotlib.lines import Line2D

    from ..analysis.styles import allocator_style

    handles = []
    for a in allocators:
        style = allocator_style(a)
        mine = df["allocator"] == a
        k = int((mine & ~ok).sum())
        label = a + (f" ({k} of {int(mine.sum())} cells not completed)" if k else "")
        handles.append(
            Line2D(
                [],
                [],
                color=style["color"],
                linestyle="none" if is_random else style["linestyle"],
                marker="o",
                ms=3.5,
                label=label,
            )
        )
    if (~ok).any():
        left_out = "not drawn" if is_random else "not in the mean"
        handles.append(
            Line2D(
                [],
                [],
                color="0.3",
                marker="x",
                ls="none",
                label=f"x k: k cells not completed at that value (diverged, failed, error, ...), {left_out}",
            )
        )
    return handles


def _positions(index: dict, key: str) -> tuple[list, dict, bool]:
    """The x axis of parameter `key`: (its values in order, or [] for a numeric random one; {cell id: x};
    whether it is random)."""
    values_of = {c["id"]: c["params"].get(key) for c in index["cells"]}
    is_random = key in index.get("random", {})
    if is_random and _numeric(list(values_of.values())):
        xs: list = []
        pos_of = {cid: float(v) for cid, v in values_of.items()}
    else:  # grid values in file order; fault cases and random choices as they come
        xs = (
            index["grid"][key]
            if key in index["grid"]
            else list({json.dumps(v, default=str): v for v in values_of.values()}.values())
        )
        at = {json.dumps(v, default=str): float(v) if _numeric(xs) else float(i) for i, v in enumerate(xs)}
        pos_of = {cid: at[json.dumps(v, default=str)] for cid, v in values_of.items()}
    return xs, pos_of, is_random


def _mark_not_completed(ax, bad: Counter, y: float, color, foot) -> None:
    """At height `y` (axes fraction), an x with its count at each x position of `bad` (cells not completed).
    One line for all the x marks; the counts sit inside the axes and are left out of the constrained
    layout (measuring hundreds of small texts twice per draw was most of a fault sweep's figure time)."""
    if not bad:
        return
    marks = sorted(bad.items())
    ax.plot([p for p, _ in marks], [y] * len(marks), marker="x", ms=5, mew=1.2, ls="none", color=color, transform=foot)
    for p, k in marks:
        text = ax.annotate(
            str(k),
            (p, y),
            xycoords=foot,
            xytext=(4, 0),
            textcoords="offset points",
            fontsize=6.5,
            va="center",
            color=color,
        )
        text.set_in_layout(False)


def parameter_figure(df, index: dict, key: str, metrics: list[str]):
    """Every metric of sweep.csv rows `df` against the swept parameter `key`, one line per allocator:
    the mean over the completed cells at each value with its 95 % t-interval as a band (clipped to
    the metric's range), the values themselves where n < MIN_N_INTERVAL (no band, noted in the
    panel), and an x at the foot of the panel with the count of the allocator's cells at that value
    that did not complete (not in the mean). A random parameter: every completed cell as a point."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.transforms import blended_transform_factory

    from ..analysis.compare import pretty_unit
    from ..analysis.styles import allocator_style
    from ..sim.metrics import UNITS

    cols = 2 if len(metrics) > 1 else 1
    rows = math.ceil(len(metrics) / cols)
    fig = Figure(figsize=(6.2 * cols, 3.6 * rows + 0.8), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    xs, pos_of, is_random = _positions(index, key)
    cell_pos = df["cell"].map(pos_of)
    ok = df["outcome"] == "completed"
    allocators = index["allocators"]
    for ax, m in zip(axes, metrics):
        few: set[int] = set()
        foot = blended_transform_factory(ax.transData, ax.transAxes)
        for i, a in enumerate(allocators):
            style = allocator_style(a)
            mine = df["allocator"] == a
            done = df[mine & ok]
            if is_random:
                ax.scatter(cell_pos[mine & ok], done[m], s=14, color=style["color"], alpha=0.8)
            else:
                few |= _mean_band(ax, done, cell_pos[mine & ok], sorted(set(pos_of.values())), m, style)
            _mark_not_completed(ax, Counter(cell_pos[mine & ~ok]), 0.04 + 0.07 * i, style["color"], foot)
        if few:
            ax.text(
                0.01,
                0.98,
                "; ".join(_too_few(n) for n in sorted(few)) + " (the values are shown)",
                transform=ax.transAxes,
                fontsize=6.5,
                va="top",
                color="0.3",
            )
        unit = pretty_unit(UNITS.get(m, ""))
        ax.set_title(m, fontsize=9)
        ax.set_ylabel(f"{m} [{unit}]" if unit else m, fontsize=8)
        ax.set_xlabel(parameter_label(key), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
        if xs and not _numeric(xs):
            ticks, common = tick_labels(xs)
            ax.set_xticks(np.arange(len(xs)))
            longest = max(len(line) for t in ticks for line in t.split("\n"))
            ax.set_xticklabels(ticks, rotation=90 if len(xs) * longest > 80 else 0, fontsize=6)
            if common:
                what = "the thruster(s)" if key == "faults" else "each value"
                ax.set_xlabel(f"{parameter_label(key)}: {what}{common}", fontsize=8)
    for ax in axes[len(metrics) :]:
        ax.set_visible(False)
    handles = _legend_handles(df, allocators, ok, is_random)
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=min(len(handles), 4),
        fontsize=8,
        title="allocator",
        title_fontsize=8,
    )
    what = "each completed cell" if is_random else "mean and 95 % CI over the completed cells"
    fig.suptitle(f"{index['name']}: metrics vs {key} ({what})", fontsize=10)
    return fig
