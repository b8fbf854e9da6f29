"""The T200 figures of a results folder's report (drawn when the run has T200 thrusters, i.e. timeseries
with bus_voltage_V; the rest are in analysis.figures, which writes these too):

  pwm_current.png  (i) ESC command (PWM, with the dead band at the no-load supply shaded) and current
                       per thruster over time
  bus_voltage.png  (j) bus voltage and total current over time

Allocators whose plotted curves agree to plotting precision share a line (figure_kit._groups).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..sim.metrics import columns
from .figure_kit import _figure, _group_kw, _groups, _legend, _legend_width, _no_data, _thrust_grid
from .report_data import ReportData

T200_FIGURES: list[tuple[str, str, str]] = [
    (
        "pwm_current",
        "(i) PWM and current per thruster",
        "For each T200: the ESC command in µs (top; the grey band is the dead band at the no-load supply "
        "voltage, where the thruster produces nothing) and the current it draws (bottom), allocators overlaid.",
    ),
    (
        "bus_voltage",
        "(j) Bus voltage",
        "The bus voltage (top; it sags by the battery's internal resistance times the current) and the total "
        "current of the T200s (bottom) over time.",
    ),
]


def has_t200(data: ReportData) -> bool:
    """Does any flight of the folder record the T200 stage (bus_voltage_V)?"""
    return any("bus_voltage_V" in ts.columns for ts in data.timeseries.values())


def _t200_flights(data: ReportData, subset: Sequence[str]) -> list[str]:
    return [n for n in subset if "bus_voltage_V" in data.timeseries[n].columns]


def fig_pwm_current(data: ReportData, subset: Sequence[str]):
    """(i) PWM (dead band shaded) and current per T200, allocators of `subset` overlaid."""
    from matplotlib.lines import Line2D

    from ..model.t200 import t200_curves

    sc = data.scenario
    names = [u.name for u in sc.thrusters.units if u.model == "t200"]
    flights = _t200_flights(data, subset)
    band = t200_curves().dead_band(sc.supply_voltage)
    nrows, ncols = _thrust_grid(len(names))
    pwm_and_current = [f"{p}.{t}" for p in ("pwm_us", "current_A") for t in names]
    groups = _groups(data, flights, lambda ts: ts[pwm_and_current].to_numpy(dtype=float), "(µs and A)")
    labels = [label for _, _, label in groups]
    fig = _figure(3.4 * ncols + 0.4 + _legend_width(len(labels)), 4.4 * nrows + 0.8)
    gs = fig.add_gridspec(2 * nrows, ncols)
    first = None
    for i, thruster in enumerate(names):
        row, col = 2 * (i // ncols), i % ncols
        top = fig.add_subplot(gs[row, col], sharex=first)
        first = first or top
        bottom = fig.add_subplot(gs[row + 1, col], sharex=first)
        top.axhspan(band[0], band[1], color="0.85", linewidth=0)
        for lead, _, label in groups:
            ts = data.timeseries[lead]
            top.plot(ts["t"], ts[f"pwm_us.{thruster}"], **_group_kw(lead, label, 0.8))
            bottom.plot(ts["t"], ts[f"current_A.{thruster}"], **_group_kw(lead, label, 0.8))
        top.set_title(thruster, fontsize="medium")
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
        if col == 0:
            top.set_ylabel("PWM [µs]")
            bottom.set_ylabel("current [A]")
        if i + ncols >= len(names):
            bottom.set_xlabel("t [s]")
    if not flights and first is not None:
        _no_data(first)
    fig.suptitle("ESC command and current per thruster")
    _legend(fig, [Line2D([], [], **_group_kw(lead, label, 1.6)) for lead, _, label in groups], labels)
    return fig


def _supply(ts) -> np.ndarray:
    """(steps, 2): bus voltage and total T200 current."""
    return np.column_stack([ts["bus_voltage_V"].to_numpy(dtype=float), np.nansum(columns(ts, "current_A"), axis=1)])


def fig_bus_voltage(data: ReportData, subset: Sequence[str]):
    """(j) bus voltage and total T200 current over time, allocators of `subset` overlaid."""
    flights = _t200_flights(data, subset)
    groups = _groups(data, flights, _supply, "(V and A)")
    fig = _figure(7.5 + _legend_width(len(groups)), 5.0)
    top = fig.add_subplot(2, 1, 1)
    bottom = fig.add_subplot(2, 1, 2, sharex=top)
    for first, _, label in groups:
        ts = data.timeseries[first]
        supply = _supply(ts)
        top.plot(ts["t"], supply[:, 0], **_group_kw(first, label, 0.9))
        bottom.plot(ts["t"], supply[:, 1], **_group_kw(first, label, 0.9))
    if not flights:
        _no_data(top)
    top.set_ylabel("bus voltage [V]")
    bottom.set_ylabel("total current [A]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    fig.suptitle("supply of the T200 thrusters")
    h, lab = top.get_legend_handles_labels()
    _legend(fig, h, lab)
    return fig
