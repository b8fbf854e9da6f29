"""The figures of a results folder's report, drawn from its files alone (analysis.report_data).

`write_figures(data)` writes, each file atomically, figures/<name>.png (150 dpi, figure_kit.DPI; with
`formats=("png", "svg")` or "pdf" also figures/<name>.svg / .pdf):

  trajectory.png          (a) path in the horizontal plane (north up, east right), depth z over time
                              and ||p - p_ref||
  position_error.png      (b) p - p_ref per axis (x north, y east, z down) over time
  attitude_error.png      (c) roll, pitch and yaw error over time, unwrapped (no ±360° jumps)
  thrust_history.png      (d) f_cmd per thruster with the thrust limits
  energy_per_thruster.png (e) integral of f_act^2 per thruster, grouped by allocator
  energy_total.png        (f) total quadratic and electrical energy per allocator
  solve_time.png          (g) ECDF of the solve time per allocator (log x, µs)
  wrench_error.png        (h) ||K f_act - tau_des|| (force and moment rows) over time, log y over the
                              data's own range; steps with an exact zero are ticks on the bottom axis
and, when the run has T200 thrusters (timeseries with bus_voltage_V; T200_FIGURES, drawn by
analysis.figures_t200):
  pwm_current.png         (i) ESC command (PWM, with the dead band at the no-load supply shaded) and
                              current per thruster over time
  bus_voltage.png         (j) bus voltage and total current over time

Titles do not repeat the scenario name (it is in the folder path and the report). Allocators look
the same in every figure (analysis.styles). Legends sit outside the axes (two columns beyond 12
entries). In the time plots (a)-(d), allocators whose curves agree to plotting precision (1/1000 of
the data's range, rounded down to a power of ten; figure_marks) are one line and one legend entry,
"wls, daqp, quadprog (agree to 1e-3 m)"; fault times are dotted vertical lines named at the top, and
the last step of a diverged flight is an x. The thrust-history plot shows every allocator when their
thrusts fall into at most HISTORY_MAX such groups, else the allocators of the HISTORY_MAX groups
styles.history_subset prefers (default_history; the title says how many are shown); every other
figure shows every allocator. Pass `history=[...]` to choose the thrust plot's allocators.

matplotlib is imported inside the functions (figures are built with matplotlib.figure.Figure
and the Agg canvas, without pyplot, so no global backend is changed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..results import ResultsError
from ..sim.metrics import columns
from .figure_kit import (
    DPI,
    _figure,
    _group_kw,
    _groups,
    _legend,
    _legend_width,
    _line_kw,
    _no_data,
    _save,
    _thrust_grid,
)
from .figure_marks import DIVERGED, divergence_handle, limit_text, mark_divergence, mark_faults, unwrap_deg
from .figures_energy import fig_energy_per_thruster, fig_energy_total
from .figures_t200 import T200_FIGURES, fig_bus_voltage, fig_pwm_current, has_t200
from .report_data import ReportData, load_report_data
from .styles import history_subset

FORMATS = ("png", "svg", "pdf")  # figures/<name>.png always; svg / pdf in addition on request

MARKS = (
    " Allocators whose curves agree to plotting precision share one line and one legend entry; dotted "
    "vertical lines mark the fault times, an x the last step of a diverged flight."
)
FIGURES: list[tuple[str, str, str]] = [
    (
        "trajectory",
        "(a) Trajectory",
        "Left: the path of every allocator in the horizontal plane against the "
        "reference (black dashed), north up and east to the right; right: the depth z against the reference, "
        "and the position error ‖p − p_ref‖ over time." + MARKS,
    ),
    (
        "position_error",
        "(b) Position error per axis",
        "The position error p − p_ref along x (north), y (east) and z (down) over time." + MARKS,
    ),
    (
        "attitude_error",
        "(c) Attitude error",
        "The roll, pitch and yaw error φ − φ_ref, θ − θ_ref, ψ − ψ_ref over time, unwrapped (an error "
        "that grows through ±180° goes on, without a 360° jump)." + MARKS,
    ),
    (
        "thrust_history",
        "(d) Thruster force histories",
        "The commanded thrust f_cmd of each thruster over time, "
        "allocators overlaid, with the thrust limits as dashed grey lines." + MARKS,
    ),
    (
        "energy_per_thruster",
        "(e) Energy per thruster",
        "The quadratic energy ∫ f_act² dt of each thruster, one bar per allocator.",
    ),
    (
        "energy_total",
        "(f) Total energy",
        "The total quadratic energy ∫ Σ f_act² dt and the electrical energy ∫ Σ P(f_act) dt of each allocator.",
    ),
    (
        "solve_time",
        "(g) Solve-time distribution",
        "The empirical cumulative distribution of the time of one "
        "allocator.solve call (log scale): the further left, the faster.",
    ),
    (
        "wrench_error",
        "(h) Wrench error",
        "The allocation error ‖K f_act − τ_des‖ (the thrust delivered) over time, force rows on top "
        "and moment rows below (log scale over the data's range; steps where it is exactly zero are ticks on the "
        "bottom axis).",
    ),
]


def _reference_timeseries(data: ReportData) -> pd.DataFrame | None:
    """The longest flown timeseries: its eta_ref is the reference drawn."""
    longest = None
    for name in data.flown:
        if longest is None or len(data.timeseries[name]) > len(longest):
            longest = data.timeseries[name]
    return longest


def _mark_diverged(data: ReportData, first: str, color: str, panels) -> bool:
    """An x at the end of a diverged flight's line on each (ax, x, y) of `panels`; True if drawn."""
    if data.outcome(first) != DIVERGED:
        return False
    return any([mark_divergence(ax, x, y, color) for ax, x, y in panels])


def _legend_with_marks(fig, ax, diverged: bool, title: str | None = None) -> None:
    h, lab = ax.get_legend_handles_labels()
    if diverged:
        h, lab = h + [divergence_handle()], lab + ["last step of a diverged flight"]
    _legend(fig, h, lab, title=title)


def fig_trajectory(data: ReportData):
    """(a) path in the horizontal plane (east right, north up) and depth z over time, against the
    reference; ‖p − p_ref‖ over time. Allocators whose errors p − p_ref agree to plotting precision share a
    line (their positions then agree as closely: every flight has the same reference)."""
    groups = _groups(data, data.flown, lambda ts: columns(ts, "eta")[:, :3] - columns(ts, "eta_ref")[:, :3], "m")
    fig = _figure(11.0 + _legend_width(len(groups) + 1), 6.0)
    gs = fig.add_gridspec(2, 2, width_ratios=[1, 1.15])
    ax = fig.add_subplot(gs[:, 0])
    ax_depth = fig.add_subplot(gs[0, 1])
    ax_err = fig.add_subplot(gs[1, 1], sharex=ax_depth)
    ref = _reference_timeseries(data)
    diverged = False
    if ref is not None:
        p_ref = columns(ref, "eta_ref")[:, :3]
        ref_kw = {"color": "black", "linestyle": "--", "linewidth": 1.8, "zorder": 10}
        ax.plot(p_ref[:, 1], p_ref[:, 0], label="reference", **ref_kw)
        ax_depth.plot(ref["t"], p_ref[:, 2], **ref_kw)
        for first, _, label in groups:
            ts = data.timeseries[first]
            t = ts["t"].to_numpy(dtype=float)
            p = columns(ts, "eta")[:, :3]
            err = np.linalg.norm(p - columns(ts, "eta_ref")[:, :3], axis=1)
            kw = _group_kw(first, label, 1.0)
            ax.plot(p[:, 1], p[:, 0], **kw)
            ax_depth.plot(t, p[:, 2], **{**kw, "label": None})
            ax_err.plot(t, err, **{**kw, "label": None, "linewidth": 1.2})
            panels = ((ax, p[:, 1], p[:, 0]), (ax_depth, t, p[:, 2]), (ax_err, t, err))
            diverged |= _mark_diverged(data, first, kw["color"], panels)
        ax.set_aspect("equal", adjustable="datalim")
    else:
        _no_data(ax_err)
    ax.set_xlabel("y east [m]")
    ax.set_ylabel("x north [m]")
    ax.set_title("horizontal plane (north up)")
    ax_depth.set_ylabel("z depth [m]")
    ax_depth.set_title("depth z (positive down)")
    if not ax_depth.yaxis_inverted():
        ax_depth.invert_yaxis()
    ax_err.set_xlabel("t [s]")
    ax_err.set_ylabel("‖p − p_ref‖ [m]")
    ax_err.set_title("position tracking error")
    ax_err.set_ylim(bottom=0)
    for a in (ax, ax_depth, ax_err):
        a.grid(True, alpha=0.3)
    ax_depth.tick_params(labelbottom=True)
    mark_faults([ax_depth, ax_err], data.scenario)
    fig.suptitle("trajectory, reference vs allocators")
    _legend_with_marks(fig, ax, diverged)
    return fig


def _per_axis_figure(data: ReportData, errors, ylabels: Sequence[str], title: str, unit: str):
    """One row per axis of `errors(ts)` ((steps, len(ylabels)) array) over time, one line per group of
    allocators whose errors agree to plotting precision, faults and divergence marked."""
    rows = len(ylabels)
    groups = _groups(data, data.flown, errors, unit)
    fig = _figure(9.5 + _legend_width(len(groups)), 1.9 * rows + 0.9)
    axes = fig.subplots(rows, 1, sharex=True)
    diverged = False
    for first, _, label in groups:
        ts = data.timeseries[first]
        t = ts["t"].to_numpy(dtype=float)
        e = np.asarray(errors(ts), dtype=float)
        kw = _group_kw(first, label, 0.9)
        for i, ax in enumerate(axes):
            ax.plot(t, e[:, i], **kw)
        diverged |= _mark_diverged(data, first, kw["color"], [(ax, t, e[:, i]) for i, ax in enumerate(axes)])
    if not data.flown:
        _no_data(axes[0])
    for ax, ylabel in zip(axes, ylabels):
        ax.set_ylabel(ylabel)
        ax.axhline(0, color="0.5", linewidth=0.6)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelbottom=True)
    mark_faults(list(axes), data.scenario)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    _legend_with_marks(fig, axes[0], diverged)
    return fig


def fig_position_error(data: ReportData):
    """(b) p − p_ref per axis (NED)."""
    return _per_axis_figure(
        data,
        lambda ts: columns(ts, "eta")[:, :3] - columns(ts, "eta_ref")[:, :3],
        ["x (north) error [m]", "y (east) error [m]", "z (down) error [m]"],
        "position error per axis, p − p_ref",
        "m",
    )


def attitude_errors_deg(ts: pd.DataFrame) -> np.ndarray:
    """Roll, pitch, yaw minus their references, wrapped to [−180°, 180°)."""
    d = columns(ts, "eta")[:, 3:] - columns(ts, "eta_ref")[:, 3:]
    return np.degrees((d + np.pi) % (2 * np.pi) - np.pi)


def attitude_errors_unwrapped_deg(ts: pd.DataFrame) -> np.ndarray:
    """attitude_errors_deg unwrapped along time (figure_marks.unwrap_deg): a yaw error that grows through
    180° goes on to 190°, not to −170°."""
    return unwrap_deg(attitude_errors_deg(ts))


def fig_attitude_error(data: ReportData):
    """(c) roll, pitch and yaw error, unwrapped."""
    return _per_axis_figure(
        data,
        attitude_errors_unwrapped_deg,
        ["roll error φ − φ_ref [°]", "pitch error θ − θ_ref [°]", "yaw error ψ − ψ_ref [°]"],
        "attitude error per axis (zyx Euler angles, unwrapped)",
        "°",
    )


def _thrust_groups(data: ReportData, names: Sequence[str]) -> list[tuple[str, list[str], str]]:
    return _groups(data, names, lambda ts: columns(ts, "f_cmd"), "N")


def default_history(data: ReportData) -> list[str]:
    """The allocators of the thrust-history plot: every flown one when their f_cmd fall into at most
    HISTORY_MAX groups that agree to plotting precision, else the members of the HISTORY_MAX groups whose
    first members styles.history_subset prefers."""
    groups = _thrust_groups(data, data.flown)
    firsts = set(history_subset([first for first, _, _ in groups]))
    chosen = {n for first, members, _ in groups if first in firsts for n in members}
    return [n for n in data.flown if n in chosen]


def fig_thrust_history(data: ReportData, subset: Sequence[str]):
    """(d) f_cmd per thruster, allocators of `subset` overlaid (one line per group that agrees to plotting
    precision), with the limits and the fault times.

    Every panel has its own time tick labels; the slots a grid leaves over after the last thruster
    hold the legend (no empty panels), else the legend sits outside on the right."""
    from matplotlib.lines import Line2D

    from ..model.thrusters import thrust_limits

    names = list(data.scenario.thrusters.names)
    f_min, f_max = thrust_limits(data.scenario)
    nrows, ncols = _thrust_grid(len(names))
    spare = nrows * ncols - len(names)
    groups = _thrust_groups(data, subset)
    handles = [Line2D([], [], **_group_kw(first, label, 1.6)) for first, _, label in groups]
    handles.append(Line2D([], [], color="0.45", linestyle="--", linewidth=1.0))
    labels = [label for _, _, label in groups] + [f"thrust limits {limit_text(f_min, f_max)}"]
    if any(data.outcome(first) == DIVERGED for first, _, _ in groups):
        handles, labels = handles + [divergence_handle()], labels + ["last step of a diverged flight"]
    lines = sum(label.count("\n") + 1 for label in labels)
    inside = spare > 0 and lines <= 8 * spare  # 8 legend lines fit a column of one panel
    fig = _figure(3.4 * ncols + 0.4 + (0 if inside else _legend_width(len(labels))), 2.5 * nrows + 0.8)
    gs = fig.add_gridspec(nrows, ncols)
    axes: list[Any] = []
    for i, thruster in enumerate(names):
        ax = fig.add_subplot(gs[i // ncols, i % ncols], sharex=axes[0] if axes else None)
        axes.append(ax)
        for first, _, label in groups:
            ts = data.timeseries[first]
            kw = _group_kw(first, label, 0.9)
            t, f = ts["t"].to_numpy(dtype=float), ts[f"f_cmd.{thruster}"].to_numpy(dtype=float)
            ax.plot(t, f, **kw)
            _mark_diverged(data, first, kw["color"], [(ax, t, f)])
        for bound in (f_min[i], f_max[i]):
            ax.axhline(bound, color="0.45", linestyle="--", linewidth=1.0)
        pad = 0.06 * (f_max[i] - f_min[i])
        ax.set_ylim(f_min[i] - pad, f_max[i] + pad)
        ax.set_title(thruster, fontsize="medium")
        ax.grid(True, alpha=0.3)
        if i % ncols == 0:
            ax.set_ylabel("f_cmd [N]")
        if i + ncols >= len(names):
            ax.set_xlabel("t [s]")
    if not subset and axes:
        _no_data(axes[0])
    mark_faults(axes, data.scenario, name_on=None if not axes else axes[0])
    title = "commanded thrust per thruster"
    if len(subset) < len(data.flown):
        title += f" ({len(subset)} of {len(data.flown)} allocators shown: those in the legend)"
    fig.suptitle(title)
    if inside:
        leg = fig.add_subplot(gs[nrows - 1, ncols - spare :])
        leg.axis("off")
        leg.legend(handles, labels, loc="center", fontsize="small", frameon=False, ncols=-(-lines // (8 * spare)))
    else:
        _legend(fig, handles, labels, title=None)
    return fig


def fig_solve_time(data: ReportData):
    """(g) ECDF of the per-step solve time (µs, log x)."""
    fig = _figure(8.5 + _legend_width(len(data.flown) + 1), 4.8)
    ax = fig.add_subplot()
    deadline_us = data.scenario.simulation.dt * 1e6
    t_max = 0.0
    for n in data.flown:
        t_us = np.sort(data.timeseries[n]["solve_time_ns"].to_numpy(dtype=float) / 1e3)
        if t_us.size == 0:
            continue
        t_us = np.maximum(t_us, 1e-3)
        t_max = max(t_max, float(t_us[-1]))
        frac = np.arange(1, t_us.size + 1) / t_us.size
        ax.step(t_us, frac, where="post", **_line_kw(data, n, 1.3))
    if data.flown:
        ax.set_xscale("log")
        if t_max > 0.3 * deadline_us:
            ax.axvline(
                deadline_us,
                color="black",
                linestyle=":",
                linewidth=1.2,
                label=f"deadline dt = {deadline_us / 1e3:g} ms",
            )
    else:
        _no_data(ax)
    for q in (0.5, 0.99):
        ax.axhline(q, color="0.6", linewidth=0.7, linestyle=":")
        ax.text(
            1.0,
            q,
            f" p{int(q * 100)}",
            transform=ax.get_yaxis_transform(),
            va="center",
            fontsize="x-small",
            color="0.4",
        )
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("solve time per control step [µs] (log scale)")
    ax.set_ylabel("fraction of steps solved within x")
    ax.grid(True, which="both", alpha=0.25)
    ax.set_title("solve-time distribution (ECDF)")
    h, lab = ax.get_legend_handles_labels()
    _legend(fig, h, lab, title=None)
    return fig


def wrench_errors(data: ReportData, name: str) -> tuple[np.ndarray, np.ndarray]:
    """‖K f_act − τ_des‖ per step (the thrust delivered), force rows and moment rows (as metrics.py defines it)."""
    from ..model.thrusters import configuration_matrix

    K = configuration_matrix(data.scenario)
    ts = data.timeseries[name]
    err = columns(ts, "f_act") @ K.T - columns(ts, "tau_des")
    return np.linalg.norm(err[:, :3], axis=1), np.linalg.norm(err[:, 3:], axis=1)


def _log_errors(ax, t: np.ndarray, err: np.ndarray, kw: dict[str, Any]) -> tuple[float, float]:
    """err over t on a log axis: exact zeros are gaps in the line and ticks on the bottom axis.
    Returns the (min, max) of the positive values (nan, nan if none)."""
    positive = err > 0
    if positive.any():  # (markevery cannot place markers on a line with no point)
        ax.plot(t, np.where(positive, err, np.nan), **kw)
    if not positive.all():
        ax.plot(
            t[~positive],
            np.zeros(int((~positive).sum())),
            transform=ax.get_xaxis_transform(),
            linestyle="none",
            marker="|",
            markersize=7,
            color=kw["color"],
            clip_on=False,
        )
    if not positive.any():
        return math.nan, math.nan
    return float(err[positive].min()), float(err[positive].max())


def fig_wrench_error(data: ReportData):
    """(h) force and moment wrench error over time (log y over the data's range, zeros marked)."""
    fig = _figure(9.5 + _legend_width(len(data.flown)), 5.8)
    axes = fig.subplots(2, 1, sharex=True)
    ranges: list[list[float]] = [[], []]
    for n in data.flown:
        t = data.timeseries[n]["t"].to_numpy(dtype=float)
        for ax, err, r in zip(axes, wrench_errors(data, n), ranges):
            r += _log_errors(ax, t, err, _line_kw(data, n, 0.9))
    if not data.flown:
        _no_data(axes[0])
    for ax, label, r in ((axes[0], "‖force error‖ [N]", ranges[0]), (axes[1], "‖moment error‖ [N m]", ranges[1])):
        if data.flown:
            ax.set_yscale("log")
            finite = [v for v in r if math.isfinite(v)]
            if finite:
                ax.set_ylim(10 ** math.floor(math.log10(min(finite))), 10 ** math.ceil(math.log10(max(finite))))
        ax.set_ylabel(label)
        ax.grid(True, which="major", alpha=0.3)
        ax.tick_params(labelbottom=True)
    axes[0].set_title("force rows (X, Y, Z)", fontsize="medium")
    axes[1].set_title("moment rows (K, M, N)", fontsize="medium")
    axes[1].set_xlabel("t [s]")
    fig.suptitle("wrench error ‖K f_act − τ_des‖ (ticks on the bottom axis: exactly zero)")
    h, lab = axes[0].get_legend_handles_labels()
    _legend(fig, h, lab, title=None)
    return fig


# With write_figures(jobs > 1) a helper process draws these while this process draws the rest:
# the helper first imports matplotlib and reads the folder (~1 s), so it gets the lighter share
# (measured with 22 allocators: trajectory 1.1 s, wrench error 1.2 s, solve time 0.8 s; the other
# three 3.6 s together).
HELPER_FIGURES = ("trajectory", "wrench_error", "solve_time", "attitude_error")


def _draw(
    data: ReportData, keys: Sequence[str], subset: list[str], formats: Sequence[str] = ("png",)
) -> dict[str, Path]:
    """Draw and write the figures `keys` (FIGURES names) in every format; returns name -> png path."""
    builders = {
        "trajectory": lambda: fig_trajectory(data),
        "position_error": lambda: fig_position_error(data),
        "attitude_error": lambda: fig_attitude_error(data),
        "thrust_history": lambda: fig_thrust_history(data, subset),
        "energy_per_thruster": lambda: fig_energy_per_thruster(data),
        "energy_total": lambda: fig_energy_total(data),
        "solve_time": lambda: fig_solve_time(data),
        "wrench_error": lambda: fig_wrench_error(data),
        "pwm_current": lambda: fig_pwm_current(data, subset),
        "bus_voltage": lambda: fig_bus_voltage(data, subset),
    }
    out = {}
    for key in keys:
        fig = builders[key]()
        for fmt in formats:
            _save(fig, data.folder / "figures" / f"{key}.{fmt}")
        out[key] = data.folder / "figures" / f"{key}.png"
    return out


def _draw_in_helper(folder: Path, keys: Sequence[str], subset: list[str], formats: Sequence[str]) -> dict[str, Path]:
    return _draw(load_report_data(folder), keys, subset, formats)


def write_figures(
    data: ReportData, history: Sequence[str] | None = None, jobs: int = 1, formats: Sequence[str] = ("png",)
) -> dict[str, Path]:
    """Write every figure of FIGURES into <folder>/figures in `formats` (FORMATS; png is always
    written, report.md embeds it), and T200_FIGURES when the run has T200 thrusters; returns name -> png
    path.

    jobs > 1: HELPER_FIGURES are drawn in a helper process (allocbench.execution.isolate's start method;
    under `allocbench run` its fork server is already up) while this one draws the others; the
    files are the same as with jobs = 1. If the helper cannot be started, everything is drawn here."""
    if history is None:
        subset = default_history(data)
    else:
        unknown = [h for h in history if h not in data.timeseries]
        if unknown:
            raise ResultsError(
                f"history: no timeseries for {', '.join(map(repr, unknown))}; available: {', '.join(data.flown)}"
            )
        subset = [n for n in data.flown if n in history]
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ResultsError(f"format: unknown {', '.join(map(repr, bad))}; expected one of {', '.join(FORMATS)}")
    formats = tuple(dict.fromkeys(("png", *formats)))
    keys = [key for key, _, _ in FIGURES + (T200_FIGURES if has_t200(data) else [])]
    pool = helper = None
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        from ..execution.isolate import context

        try:
            pool = ProcessPoolExecutor(1, mp_context=context())
            helper = pool.submit(_draw_in_helper, data.folder, HELPER_FIGURES, subset, formats)
        except (OSError, ValueError, RuntimeError):
            helper = None
    try:
        out = _draw(data, [k for k in keys if helper is None or k not in HELPER_FIGURES], subset, formats)
        if helper is not None:
            from concurrent.futures.process import BrokenProcessPool

            try:
                out.update(helper.result())
            except BrokenProcessPool:  # the helper died: draw its share here
                out.update(_draw(data, HELPER_FIGURES, subset, formats))
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    data.history = subset
    data.formats = formats
    return {key: out[key] for key in keys}


__all__ = [
    "FIGURES",
    "T200_FIGURES",
    "FORMATS",
    "HELPER_FIGURES",
    "DPI",
    "write_figures",
    "wrench_errors",
    "attitude_errors_deg",
]
