"""The energy figures of a results folder's report (analysis.figures writes them with the others):

energy_per_thruster.png (e) integral of f_act^2 per thruster, grouped by allocator
energy_total.png        (f) total quadratic and electrical energy per allocator
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.metrics import columns
from .figure_kit import _figure, _legend, _legend_width, _no_data
from .report_data import ReportData
from .styles import allocator_color

GROUPED_BARS_MAX = 8


def _per_thruster_energy(data: ReportData) -> dict[str, np.ndarray]:
    dt = data.scenario.simulation.dt
    return {n: np.sum(columns(data.timeseries[n], "f_act") ** 2, axis=0) * dt for n in data.flown}


def fig_energy_per_thruster(data: ReportData):
    """(e) ∫ f_act² dt per thruster.

    Up to GROUPED_BARS_MAX allocators: one group of bars per thruster, one bar per allocator (the
    paper's layout). Beyond: small multiples, one panel per thruster with a horizontal bar per
    allocator, named on the axis (no legend to decode).
    """
    from matplotlib.ticker import FuncFormatter

    names = list(data.scenario.thrusters.names)
    energy = _per_thruster_energy(data)
    flown = data.flown
    title = "quadratic energy per thruster ∫ f_act² dt"
    thousands = FuncFormatter(lambda v, _: f"{v:,.0f}")
    if len(flown) <= GROUPED_BARS_MAX:
        fig = _figure(max(8.0, 1.0 + len(names) * (0.35 + 0.16 * len(flown))) + _legend_width(len(flown)), 4.6)
        ax = fig.add_subplot()
        x = np.arange(len(names))
        width = 0.82 / max(1, len(flown))
        for j, n in enumerate(flown):
            ax.bar(
                x - 0.41 + width * (j + 0.5),
                energy[n],
                width,
                color=allocator_color(n),
                label=data.label(n),
                edgecolor="white",
                linewidth=0.4,
            )
        if not flown:
            _no_data(ax)
        ax.set_xticks(x, names)
        ax.set_xlabel("thruster")
        ax.set_ylabel("∫ f_act² dt [N² s]")
        ax.yaxis.set_major_formatter(thousands)
        ax.grid(True, axis="y", alpha=0.3)
        ax.set_axisbelow(True)
        ax.set_title(title)
        h, lab = ax.get_legend_handles_labels()
        _legend(fig, h, lab)
        return fig
    ncols = min(4, len(names))
    nrows = math.ceil(len(names) / ncols)
    fig = _figure(15.0, nrows * (0.9 + 0.17 * len(flown)) + 0.6)
    axes = fig.subplots(nrows, ncols, sharey=True, squeeze=False)
    y = np.arange(len(flown))
    top = max(float(np.max(energy[n])) for n in flown)
    for i, ax in enumerate(axes.flat):
        if i >= len(names):
            ax.set_visible(False)
            continue
        ax.barh(y, [energy[n][i] for n in flown], color=[allocator_color(n) for n in flown], height=0.75)
        ax.set_title(names[i], fontsize="medium")
        ax.set_xlim(0, 1.05 * top)
        ax.xaxis.set_major_formatter(thousands)
        ax.tick_params(axis="x", labelsize="small", labelrotation=30)
        ax.grid(True, axis="x", alpha=0.3)
        ax.set_axisbelow(True)
        if i % ncols == 0:
            ax.set_yticks(y, [data.label(n) for n in flown], fontsize="small")
        if i // ncols == nrows - 1 or i + ncols >= len(names):
            ax.set_xlabel("[N² s]")
    axes[0, 0].invert_yaxis()
    fig.suptitle(title)
    return fig


def _total_energies(data: ReportData) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Totals from metrics.csv (the run's own numbers); computed from the timeseries if absent."""
    from ..model.thrusters import electrical_power

    dt = data.scenario.simulation.dt
    names = [
        a for a in data.allocators if a in data.timeseries or not math.isnan(data.value(a, "energy_quadratic_N2s"))
    ]
    quad, elec = [], []
    for a in names:
        q, e = data.value(a, "energy_quadratic_N2s"), data.value(a, "energy_electrical_J")
        if a in data.timeseries:
            f = columns(data.timeseries[a], "f_act")
            if math.isnan(q):
                q = float(np.sum(f**2) * dt)
            if math.isnan(e):
                e = float(np.sum(electrical_power(f, data.scenario.thrusters.power)) * dt)
        quad.append(q)
        elec.append(e)
    return names, np.array(quad), np.array(elec)


def _bar_label(v: float) -> str:
    if not math.isfinite(v):
        return "–"
    return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.4g}"


def fig_energy_total(data: ReportData):
    """(f) total quadratic and electrical energy, horizontal bars, one per allocator."""
    from matplotlib.ticker import FuncFormatter

    names, quad, elec = _total_energies(data)
    fig = _figure(12.0, 1.6 + 0.32 * max(3, len(names)))
    axes = fig.subplots(1, 2, sharey=True)
    y = np.arange(len(names))
    for ax, values, label, title in (
        (axes[0], quad, "∫ Σ f_act² dt [N² s]", "quadratic energy"),
        (axes[1], elec, "∫ Σ P(f_act) dt [J]", "electrical energy"),
    ):
        ax.barh(y, np.nan_to_num(values), color=[allocator_color(n) for n in names], height=0.7)
        finite = values[np.isfinite(values)]
        top = float(finite.max()) if finite.size else 1.0
        for yi, v in zip(y, values):
            ax.text((0 if not math.isfinite(v) else v) + 0.01 * top, yi, _bar_label(v), va="center", fontsize="small")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _, top=top: f"{v:,.0f}" if top >= 100 else f"{v:.3g}"))
        ax.set_xlim(0, top * 1.18 if top > 0 else 1.0)
        ax.set_xlabel(label)
        ax.set_title(title)
        ax.grid(True, axis="x", alpha=0.3)
        ax.set_axisbelow(True)
    axes[0].set_yticks(y, [data.label(n) for n in names])
    axes[0].invert_yaxis()
    if not names:
        _no_data(axes[0])
    fig.suptitle("total propulsion energy")
    return fig
