"""report.md and figures/*.png of one results folder, regenerated from its files alone.

`write_report(folder)` reads manifest.json, scenario.toml, metrics.csv and timeseries/*.parquet
(nothing is re-run) and writes, each file atomically, figures/<name>.png (300 dpi; with
`formats=("png", "svg")` or "pdf" also figures/<name>.svg / .pdf) then report.md:

  trajectory.png          (a) path in the horizontal plane (north up, east right) and ||p - p_ref||
  position_error.png      (b) p - p_ref per axis (x north, y east, z down) over time
  attitude_error.png      (c) roll, pitch and yaw error (wrapped to ±180°) over time
  thrust_history.png      (d) f_cmd per thruster with the thrust limits
  energy_per_thruster.png (e) integral of f_act^2 per thruster, grouped by allocator
  energy_total.png        (f) total quadratic and electrical energy per allocator
  solve_time.png          (g) ECDF of the solve time per allocator (log x, µs)
  wrench_error.png        (h) ||K f_cmd - tau_des|| (force and moment rows) over time, log y over the
                              data's own range; steps with an exact zero are ticks on the bottom axis

Titles do not repeat the scenario name (it is in the folder path and the report). An allocator
whose outcome is not `completed` (e.g. `failed`, `diverged`) is labelled "name (outcome)" in
every table and legend of the report.

Styles: `allocator_style(name)` is a pure function of the name, so an allocator looks the same
in every figure of every run: a fixed palette and marker for the built-in names, the built-in
colour lightened, dashed and with hollow markers for `qpsolvers:<name>`, and an md5-derived
colour and marker (dash-dot) for anything else (plug-ins). Markers sit every tenth of the axes
diagonal, shifted by a name-dependent offset, so that allocators whose lines coincide (the exact
ones) stay distinguishable. Legends sit outside the axes (two columns beyond 12 entries). The
thrust-history plot overlays at most HISTORY_MAX allocators (chosen in palette order — the
paper's pinv and admm first —, then the rest in run order), because overlaid force traces stop
being readable beyond that; every other figure shows every allocator. Pass `history=[...]` to
choose the subset.

matplotlib is imported inside the functions (figures are built with matplotlib.figure.Figure
and the Agg canvas, without pyplot, so no global backend is changed).
"""

from __future__ import annotations

import colorsys
import hashlib
import math
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from .compare import fmt_number as _fmt
from .compare import markdown_table, pretty_unit
from ..sim.metrics import UNITS, columns
from ..results import (WITH_DATA, ResultsError, atomic_write, atomic_write_text, file_stem, read_manifest,
                      read_metrics, read_scenario, read_timeseries)

HISTORY_MAX = 6
GROUPED_BARS_MAX = 8
DPI = 300
FORMATS = ("png", "svg", "pdf")       # figures/<name>.png always; svg / pdf in addition on request
LEGEND_TWO_COLUMNS = 12

# Built-in allocators, in the priority order used to pick the thrust-history subset.
PALETTE: dict[str, str] = {
    "pinv": "#d62728",                # red
    "admm": "#1f77b4",                # blue
    "pinv-scaled": "#8c564b",         # brown
    "pinv-redistributed": "#e377c2",  # pink
    "admm-box": "#17becf",            # cyan
    "wls": "#7f7f7f",                 # grey
    "daqp": "#2ca02c",                # green
    "osqp": "#ff7f0e",                # orange
    "proxqp": "#9467bd",              # purple
    "piqp": "#bcbd22",                # olive
    "clarabel": "#393b79",            # indigo
    "quadprog": "#637939",            # moss
    "highs": "#843c39",               # maroon
    "qpalm": "#e7ba52",               # mustard
}
QPSOLVERS_PREFIX = "qpsolvers:"
MARKERS = ("o", "s", "^", "v", "D", "P", "X", "<", ">", "*", "h", "p", "d", "8")
MARK_EVERY = 0.1            # markers per line: one every tenth of the axes diagonal

FIGURES: list[tuple[str, str, str]] = [
    ("trajectory", "(a) Trajectory", "Left: the path of every allocator in the horizontal plane against the "
     "reference (black dashed), north up and east to the right; right: the position error ‖p − p_ref‖ over time."),
    ("position_error", "(b) Position error per axis", "The position error p − p_ref along x (north), y (east) and "
     "z (down) over time."),
    ("attitude_error", "(c) Attitude error", "The roll, pitch and yaw error φ − φ_ref, θ − θ_ref, ψ − ψ_ref "
     "(wrapped to ±180°) over time."),
    ("thrust_history", "(d) Thruster force histories", "The commanded thrust f_cmd of each thruster over time, "
     "allocators overlaid, with the thrust limits as dashed grey lines."),
    ("energy_per_thruster", "(e) Energy per thruster", "The quadratic energy ∫ f_act² dt of each thruster, "
     "one bar per allocator."),
    ("energy_total", "(f) Total energy", "The total quadratic energy ∫ Σ f_act² dt and the electrical energy "
     "∫ Σ P(f_act) dt of each allocator."),
    ("solve_time", "(g) Solve-time distribution", "The empirical cumulative distribution of the time of one "
     "allocator.solve call (log scale): the further left, the faster."),
    ("wrench_error", "(h) Wrench error", "The allocation error ‖K f_cmd − τ_des‖ over time, force rows on top "
     "and moment rows below (log scale over the data's range; steps where it is exactly zero are ticks on the "
     "bottom axis)."),
]
NO_SATURATION = "no thruster saturated with pinv: constrained allocators cannot differ from it on this scenario"

# The two metrics tables of the report: (title, metrics).
REPORT_TABLES: list[tuple[str, list[str]]] = [
    ("Tracking, wrench error and energy", [
        "position_rmse_m", "position_max_m", "attitude_rmse_deg", "wrench_error_force_rms_N",
        "wrench_error_moment_rms_Nm", "saturation_fraction", "energy_quadratic_N2s", "energy_electrical_J",
        "thrust_variation_N", "thrust_reversals"]),
    ("Solve time, iterations and optimality", [
        "solve_time_p50_us", "solve_time_p90_us", "solve_time_p99_us", "solve_time_max_us",
        "solve_time_mean_us", "deadline_misses", "iterations_mean", "iterations_max", "failed_steps",
        "cost_gap_rel_max", "thrust_error_max_N"]),
]
SHORT_NAMES = {
    "position_rmse_m": "pos RMSE", "position_max_m": "pos max", "attitude_rmse_deg": "att RMSE",
    "wrench_error_force_rms_N": "wrench err F rms", "wrench_error_moment_rms_Nm": "wrench err M rms",
    "saturation_fraction": "saturated", "energy_quadratic_N2s": "∫Σf²dt", "energy_electrical_J": "E electrical",
    "thrust_variation_N": "Σ|Δf|", "thrust_reversals": "reversals",
    "solve_time_p50_us": "p50", "solve_time_p90_us": "p90", "solve_time_p99_us": "p99",
    "solve_time_max_us": "max", "solve_time_mean_us": "mean", "deadline_misses": "deadline misses",
    "iterations_mean": "iter mean", "iterations_max": "iter max", "failed_steps": "failed steps",
    "cost_gap_rel_max": "cost gap rel max", "thrust_error_max_N": "|f − f*| max",
}


# --------------------------------------------------------------------------------------------
# colours

def _lighten(hex_color: str, amount: float) -> str:
    r, g, b = (int(hex_color[i:i + 2], 16) / 255 for i in (1, 3, 5))
    mix = [c + (1 - c) * amount for c in (r, g, b)]
    return "#" + "".join(f"{round(c * 255):02x}" for c in mix)


def _hash_color(name: str) -> str:
    digest = hashlib.md5(name.encode("utf-8")).digest()
    hue = int.from_bytes(digest[:2], "big") / 65536
    sat = 0.55 + 0.35 * digest[2] / 255
    val = 0.50 + 0.30 * digest[3] / 255
    return "#" + "".join(f"{round(c * 255):02x}" for c in colorsys.hsv_to_rgb(hue, sat, val))


def _markers(index: int) -> dict[str, Any]:
    """Marker of style number `index` and its offset along the line (so coinciding lines show each one)."""
    start = MARK_EVERY * (index * 3 % 10) / 10
    return {"marker": MARKERS[index % len(MARKERS)], "markevery": (start, MARK_EVERY), "markersize": 4}


def allocator_style(name: str) -> dict[str, Any]:
    """Colour, line style and marker of an allocator: a pure function of its name (see module docstring)."""
    rank = list(PALETTE)
    base = name[len(QPSOLVERS_PREFIX):] if name.startswith(QPSOLVERS_PREFIX) else None
    if name in PALETTE:
        return {"color": PALETTE[name], "linestyle": "-", **_markers(rank.index(name))}
    if base in PALETTE:
        return {"color": _lighten(PALETTE[base], 0.4), "linestyle": (0, (5, 2)),
                **_markers(rank.index(base) + 5), "markerfacecolor": "none"}
    digest = hashlib.md5(name.encode("utf-8")).digest()
    return {"color": _hash_color(name), "linestyle": "-.", **_markers(digest[4])}


def allocator_color(name: str) -> str:
    return allocator_style(name)["color"]


def history_subset(names: Sequence[str], limit: int = HISTORY_MAX) -> list[str]:
    """The allocators drawn in the thrust-history plot: palette order first, then run order."""
    rank = {n: i for i, n in enumerate(PALETTE)}

    def key(item):
        i, n = item
        base = n[len(QPSOLVERS_PREFIX):] if n.startswith(QPSOLVERS_PREFIX) else n
        if n in rank:
            return (0, rank[n], i)
        if base in rank:
            return (1, rank[base], i)
        return (2, 0, i)

    chosen = {n for _, n in sorted(enumerate(names), key=key)[:limit]}
    return [n for n in names if n in chosen]


# --------------------------------------------------------------------------------------------
# data

@dataclass
class ReportData:
    """Everything the report needs, read from a results folder."""

    folder: Path
    manifest: dict[str, Any]
    metrics: pd.DataFrame
    scenario: Any
    timeseries: dict[str, pd.DataFrame] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)      # allocator -> why it has no timeseries
    history: list[str] = field(default_factory=list)         # allocators drawn in the thrust history
    formats: tuple[str, ...] = ("png",)                      # figure files written (png first)

    @property
    def allocators(self) -> list[str]:
        """Every allocator of the run: manifest order, then any only in metrics.csv."""
        names = list(self.manifest.get("allocators", {}))
        return names + [a for a in dict.fromkeys(self.metrics["allocator"]) if a not in names]

    @property
    def flown(self) -> list[str]:
        return [a for a in self.allocators if a in self.timeseries]

    def outcome(self, name: str) -> str | None:
        return self.manifest.get("allocators", {}).get(name, {}).get("outcome")

    def label(self, name: str) -> str:
        """The name as tables and legends show it: "daqp (failed)" unless its outcome is `completed`."""
        outcome = self.outcome(name)
        return name if outcome in (None, "completed") else f"{name} ({outcome})"

    def notes_on_scenario(self) -> list[str]:
        """The scenario's plausibility warnings, then the no-saturation note if pinv completed unsaturated."""
        notes = list(getattr(self.scenario, "plausibility_warnings", ()))
        note = saturation_note(self.outcome("pinv"), _metric(self, "pinv", "saturation_fraction"))
        return notes + ([note] if note else [])


def saturation_note(pinv_outcome: str | None, pinv_saturation: float | None) -> str | None:
    """NO_SATURATION when pinv completed with no saturated step, else None (pinv not flown: nothing)."""
    return NO_SATURATION if pinv_outcome == "completed" and pinv_saturation == 0 else None


def load_report_data(folder: Path) -> ReportData:
    folder = Path(folder)
    manifest = read_manifest(folder)
    metrics = read_metrics(folder)
    scenario = read_scenario(folder)
    data = ReportData(folder, manifest, metrics, scenario)
    for name in data.allocators:
        path = folder / "timeseries" / f"{file_stem(name)}.parquet"
        outcome = manifest.get("allocators", {}).get(name, {}).get("outcome")
        if not path.exists():
            if outcome in WITH_DATA:
                data.notes[name] = "timeseries file missing"
            continue
        try:
            data.timeseries[name] = read_timeseries(folder, name)
        except (ResultsError, OSError, ValueError) as exc:
            data.notes[name] = f"timeseries unreadable: {exc}"
    return data


# --------------------------------------------------------------------------------------------
# figures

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
    fig.legend(handles, labels, loc="outside right upper", ncols=ncols, title=title, fontsize="small",
               frameon=False)


def _no_data(ax, text: str = "no allocator produced a timeseries") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _line_kw(data: ReportData, name: str, lw: float = 1.2) -> dict[str, Any]:
    return {**allocator_style(name), "linewidth": lw, "label": data.label(name)}


def _reference_timeseries(data: ReportData) -> pd.DataFrame | None:
    """The longest flown timeseries: its eta_ref is the reference drawn."""
    longest = None
    for name in data.flown:
        if longest is None or len(data.timeseries[name]) > len(longest):
            longest = data.timeseries[name]
    return longest


def fig_trajectory(data: ReportData):
    """(a) path in the horizontal plane (east right, north up) vs reference, and ‖p − p_ref‖ over time."""
    fig = _figure(11.0 + _legend_width(len(data.flown) + 1), 5.2)
    ax, ax_err = fig.subplots(1, 2, width_ratios=[1, 1.15])
    ref = _reference_timeseries(data)
    if ref is not None:
        p_ref = columns(ref, "eta_ref")[:, :3]
        ax.plot(p_ref[:, 1], p_ref[:, 0], color="black", linestyle="--", linewidth=1.8, label="reference",
                zorder=10)
        for name in data.flown:
            ts = data.timeseries[name]
            p = columns(ts, "eta")[:, :3]
            ax.plot(p[:, 1], p[:, 0], **_line_kw(data, name, 1.0))
            ax_err.plot(ts["t"], np.linalg.norm(p - columns(ts, "eta_ref")[:, :3], axis=1), **_line_kw(data, name))
        ax.set_aspect("equal", adjustable="datalim")
    else:
        _no_data(ax_err)
    ax.set_xlabel("y east [m]")
    ax.set_ylabel("x north [m]")
    ax.set_title("horizontal plane (north up)")
    ax.grid(True, alpha=0.3)
    ax_err.set_xlabel("t [s]")
    ax_err.set_ylabel("position error ‖p − p_ref‖ [m]")
    ax_err.set_title("position tracking error")
    ax_err.grid(True, alpha=0.3)
    ax_err.set_ylim(bottom=0)
    fig.suptitle("trajectory, reference vs allocators")
    h, lab = ax.get_legend_handles_labels()
    _legend(fig, h, lab, title=None)
    return fig


def _per_axis_figure(data: ReportData, errors, ylabels: Sequence[str], title: str):
    """One row per axis of `errors(ts)` ((steps, len(ylabels)) array) over time, allocators overlaid."""
    rows = len(ylabels)
    fig = _figure(9.5 + _legend_width(len(data.flown)), 1.9 * rows + 0.9)
    axes = fig.subplots(rows, 1, sharex=True)
    for name in data.flown:
        ts = data.timeseries[name]
        e = errors(ts)
        for i, ax in enumerate(axes):
            ax.plot(ts["t"], e[:, i], **_line_kw(data, name, 0.9))
    if not data.flown:
        _no_data(axes[0])
    for ax, label in zip(axes, ylabels):
        ax.set_ylabel(label)
        ax.axhline(0, color="0.5", linewidth=0.6)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelbottom=True)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    h, lab = axes[0].get_legend_handles_labels()
    _legend(fig, h, lab, title=None)
    return fig


def fig_position_error(data: ReportData):
    """(b) p − p_ref per axis (NED)."""
    return _per_axis_figure(data, lambda ts: columns(ts, "eta")[:, :3] - columns(ts, "eta_ref")[:, :3],
                            ["x (north) error [m]", "y (east) error [m]", "z (down) error [m]"],
                            "position error per axis, p − p_ref")


def attitude_errors_deg(ts: pd.DataFrame) -> np.ndarray:
    """Roll, pitch, yaw minus their references, wrapped to [−180°, 180°)."""
    d = columns(ts, "eta")[:, 3:] - columns(ts, "eta_ref")[:, 3:]
    return np.degrees((d + np.pi) % (2 * np.pi) - np.pi)


def fig_attitude_error(data: ReportData):
    """(c) roll, pitch and yaw error."""
    return _per_axis_figure(data, attitude_errors_deg,
                            ["roll error φ − φ_ref [°]", "pitch error θ − θ_ref [°]", "yaw error ψ − ψ_ref [°]"],
                            "attitude error per axis (zyx Euler angles)")


def _thrust_grid(n: int) -> tuple[int, int]:
    """(rows, columns) for n panels: 4, 3 or 5 columns, the fewest empty slots (they hold the legend)."""
    ncols = min((c for c in (4, 3, 5)), key=lambda c: -(-n // c) * c - n) if n > 4 else max(n, 1)
    return -(-n // ncols), ncols


def fig_thrust_history(data: ReportData, subset: Sequence[str]):
    """(d) f_cmd per thruster, allocators of `subset` overlaid, with the limits.

    Every panel has its own time tick labels; the slots a grid leaves over after the last thruster
    hold the legend (no empty panels), else the legend sits outside on the right."""
    from matplotlib.lines import Line2D

    from ..model.thrusters import thrust_limits

    names = list(data.scenario.thrusters.names)
    f_min, f_max = thrust_limits(data.scenario)
    nrows, ncols = _thrust_grid(len(names))
    spare = nrows * ncols - len(names)
    handles = [Line2D([], [], **_line_kw(data, n, 1.6)) for n in subset]
    handles.append(Line2D([], [], color="0.45", linestyle="--", linewidth=1.0))
    labels = [data.label(n) for n in subset] + ["thrust limits"]
    inside = spare > 0 and len(labels) <= 8 * spare          # 8 entries fit a column of one panel
    fig = _figure(3.4 * ncols + 0.4 + (0 if inside else _legend_width(len(labels))), 2.5 * nrows + 0.8)
    gs = fig.add_gridspec(nrows, ncols)
    axes = []
    for i, thruster in enumerate(names):
        ax = fig.add_subplot(gs[i // ncols, i % ncols], sharex=axes[0] if axes else None)
        axes.append(ax)
        for name in subset:
            ts = data.timeseries[name]
            ax.plot(ts["t"], ts[f"f_cmd.{thruster}"], **_line_kw(data, name, 0.9))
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
    omitted = [n for n in data.flown if n not in subset]
    title = "commanded thrust per thruster"
    if omitted:
        title += f" ({len(subset)} of {len(data.flown)} allocators shown)"
    fig.suptitle(title)
    if inside:
        leg = fig.add_subplot(gs[nrows - 1, ncols - spare:])
        leg.axis("off")
        leg.legend(handles, labels, loc="center", fontsize="small", frameon=False,
                   ncols=-(-len(labels) // 8))
    else:
        _legend(fig, handles, labels, title=None)
    return fig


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
            ax.bar(x - 0.41 + width * (j + 0.5), energy[n], width, color=allocator_color(n), label=data.label(n),
                   edgecolor="white", linewidth=0.4)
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


def _metric(data: ReportData, allocator: str, metric: str) -> float:
    m = data.metrics
    v = m.loc[(m["allocator"] == allocator) & (m["metric"] == metric), "value"]
    return float(v.iloc[0]) if len(v) else float("nan")


def _total_energies(data: ReportData) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Totals from metrics.csv (the run's own numbers); computed from the timeseries if absent."""
    from ..model.thrusters import electrical_power

    dt = data.scenario.simulation.dt
    names = [a for a in data.allocators if a in data.timeseries
             or not math.isnan(_metric(data, a, "energy_quadratic_N2s"))]
    quad, elec = [], []
    for a in names:
        q, e = _metric(data, a, "energy_quadratic_N2s"), _metric(data, a, "energy_electrical_J")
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
    for ax, values, label, title in ((axes[0], quad, "∫ Σ f_act² dt [N² s]", "quadratic energy"),
                                     (axes[1], elec, "∫ Σ P(f_act) dt [J]", "electrical energy")):
        ax.barh(y, np.nan_to_num(values), color=[allocator_color(n) for n in names], height=0.7)
        finite = values[np.isfinite(values)]
        top = float(finite.max()) if finite.size else 1.0
        for yi, v in zip(y, values):
            ax.text((0 if not math.isfinite(v) else v) + 0.01 * top, yi, _bar_label(v), va="center",
                    fontsize="small")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}" if top >= 100 else f"{v:.3g}"))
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
            ax.axvline(deadline_us, color="black", linestyle=":", linewidth=1.2,
                       label=f"deadline dt = {deadline_us / 1e3:g} ms")
    else:
        _no_data(ax)
    for q in (0.5, 0.99):
        ax.axhline(q, color="0.6", linewidth=0.7, linestyle=":")
        ax.text(1.0, q, f" p{int(q * 100)}", transform=ax.get_yaxis_transform(), va="center",
                fontsize="x-small", color="0.4")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("solve time per control step [µs] (log scale)")
    ax.set_ylabel("fraction of steps solved within x")
    ax.grid(True, which="both", alpha=0.25)
    ax.set_title("solve-time distribution (ECDF)")
    h, lab = ax.get_legend_handles_labels()
    _legend(fig, h, lab, title=None)
    return fig


def wrench_errors(data: ReportData, name: str) -> tuple[np.ndarray, np.ndarray]:
    """‖K f_cmd − τ_des‖ per step, force rows and moment rows (as metrics.py defines it)."""
    from ..model.thrusters import configuration_matrix

    K = configuration_matrix(data.scenario)
    ts = data.timeseries[name]
    err = columns(ts, "f_cmd") @ K.T - columns(ts, "tau_des")
    return np.linalg.norm(err[:, :3], axis=1), np.linalg.norm(err[:, 3:], axis=1)


def _log_errors(ax, t: np.ndarray, err: np.ndarray, kw: dict[str, Any]) -> tuple[float, float]:
    """err over t on a log axis: exact zeros are gaps in the line and ticks on the bottom axis.
    Returns the (min, max) of the positive values (nan, nan if none)."""
    positive = err > 0
    if positive.any():                  # (markevery cannot place markers on a line with no point)
        ax.plot(t, np.where(positive, err, np.nan), **kw)
    if not positive.all():
        ax.plot(t[~positive], np.zeros(int((~positive).sum())), transform=ax.get_xaxis_transform(),
                linestyle="none", marker="|", markersize=7, color=kw["color"], clip_on=False)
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
    fig.suptitle("wrench error ‖K f_cmd − τ_des‖ (ticks on the bottom axis: exactly zero)")
    h, lab = axes[0].get_legend_handles_labels()
    _legend(fig, h, lab, title=None)
    return fig


def _save(fig, path: Path) -> None:
    """Write `fig` in the format of the path's suffix: png at DPI with fast zlib level 1 (level 6 takes a
    fifth of the whole figure's time at 300 dpi for files only ~20 % smaller)."""
    fmt = path.suffix[1:]
    kw = {"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}
    atomic_write(path, lambda p: fig.savefig(p, format=fmt, dpi=DPI, **kw))


# With write_figures(jobs > 1) a helper process draws these while this process draws the rest:
# the helper first imports matplotlib and reads the folder (~1 s), so it gets the lighter share
# (measured with 22 allocators: trajectory 1.1 s, wrench error 1.2 s, solve time 0.8 s; the other
# three 3.6 s together).
HELPER_FIGURES = ("trajectory", "wrench_error", "solve_time", "attitude_error")


def _draw(data: ReportData, keys: Sequence[str], subset: list[str],
          formats: Sequence[str] = ("png",)) -> dict[str, Path]:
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


def write_figures(data: ReportData, history: Sequence[str] | None = None, jobs: int = 1,
                  formats: Sequence[str] = ("png",)) -> dict[str, Path]:
    """Write every figure of FIGURES into <folder>/figures in `formats` (FORMATS; png is always
    written, report.md embeds it); returns name -> png path.

    jobs > 1: HELPER_FIGURES are drawn in a helper process (allocbench.execution.isolate's start method;
    under `allocbench run` its fork server is already up) while this one draws the others; the
    files are the same as with jobs = 1. If the helper cannot be started, everything is drawn here."""
    if history is None:
        subset = history_subset(data.flown)
    else:
        unknown = [h for h in history if h not in data.timeseries]
        if unknown:
            raise ResultsError(f"history: no timeseries for {', '.join(map(repr, unknown))}; "
                               f"available: {', '.join(data.flown)}")
        subset = [n for n in data.flown if n in history]
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ResultsError(f"format: unknown {', '.join(map(repr, bad))}; expected one of {', '.join(FORMATS)}")
    formats = tuple(dict.fromkeys(("png", *formats)))
    keys = [key for key, _, _ in FIGURES]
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
            except BrokenProcessPool:            # the helper died: draw its share here
                out.update(_draw(data, HELPER_FIGURES, subset, formats))
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    data.history = subset
    data.formats = formats
    return {key: out[key] for key in keys}


# --------------------------------------------------------------------------------------------
# markdown

def _metrics_tables(data: ReportData) -> list[str]:
    m = data.metrics
    names = [a for a in data.allocators if a in set(m["allocator"])]
    out = []
    for title, metrics in REPORT_TABLES:
        present = [k for k in metrics if k in set(m["metric"])]
        if not present:
            continue
        header = ["allocator"]
        for k in present:
            unit = pretty_unit(UNITS.get(k, ""))
            header.append(f"{SHORT_NAMES.get(k, k)} [{unit}]" if unit else SHORT_NAMES.get(k, k))
        rows = [[data.label(a)] + [_fmt(_metric(data, a, k)) for k in present] for a in names]
        out.append(f"Table: {title} (lower is better)\n\n" + markdown_table(header, rows))
    return out


def _outcome_rows(data: ReportData) -> list[list[str]]:
    rows = []
    allocs = data.manifest.get("allocators", {})
    for a in data.allocators:
        info = allocs.get(a, {})
        outcome = info.get("outcome", "unknown (not in manifest)")
        setup = info.get("setup_time_s")
        message = info.get("message") or ""
        if a in data.notes:
            message = (message + "; " if message else "") + data.notes[a]
        rows.append([a, f"**{outcome}**" if outcome != "completed" else outcome,
                     str(info.get("steps", "–")),
                     _fmt(setup * 1e3) if isinstance(setup, (int, float)) else "–", message or "–"])
    return rows


def _header_rows(data: ReportData) -> list[list[str]]:
    man = data.manifest
    cmd = man.get("command")
    if isinstance(cmd, list):
        cmd = shlex.join(str(c) for c in cmd)
    cal = man.get("calibration_ns")
    cal_text = f"{cal / 1e3:.4g} µs" if isinstance(cal, (int, float)) else "–"
    sc = data.scenario
    return [
        ["allocbench version", man.get("allocbench_version", "–")],
        ["Date (UTC)", man.get("date_utc", "–")],
        ["CPU", man.get("cpu_model", "–")],
        ["Cores", str(man.get("cpu_cores", "–"))],
        ["Flights at once", str(man.get("jobs", 1))],
        ["Python", man.get("python", "–")],
        ["Platform", man.get("platform", "–")],
        ["Scenario", f"`{man.get('scenario_name', sc.name)}`"],
        ["Scenario sha256", f"`{man.get('scenario_sha256', getattr(sc, 'sha256', '–'))}`"],
        ["Calibration kernel", cal_text],
        ["Command", f"`{cmd}`" if cmd else "–"],
        ["Git commit", f"`{man['git_commit']}`" if man.get("git_commit") else "–"],
        ["Run complete", "yes" if man.get("complete") else "**no** (interrupted: some allocators may be missing)"],
    ]


def _scenario_lines(data: ReportData) -> list[str]:
    from ..model.thrusters import thrust_limits, uncontrollable_directions

    sc = data.scenario
    f_min, f_max = thrust_limits(sc)
    lines = []
    if getattr(sc, "description", ""):
        lines.append(sc.description + ".")
    tr = sc.trajectory
    lines.append(f"Trajectory `{tr.kind}`, {tr.duration:g} s at dt = {sc.simulation.dt:g} s "
                 f"({sc.simulation.steps(tr.duration)} control steps); {len(f_min)} thrusters, limits "
                 + (f"[{f_min[0]:g}, {f_max[0]:g}] N." if np.ptp(f_min) == 0 and np.ptp(f_max) == 0
                    else "per unit (see scenario.toml)."))
    cur = getattr(sc, "current", None)
    speed = getattr(cur, "speed", 0.0) if cur is not None else 0.0
    lines.append(f"Ocean current {speed:g} m/s." if speed else "Still water.")
    for f in getattr(sc, "faults", ()):
        lines.append(f"Fault at t = {f.time:g} s: {f.thruster} {f.kind}"
                     + (f" ({f.value:g})" if f.kind != "off" else "")
                     + ("" if f.known_to_allocator else ", unknown to the allocator") + ".")
    unctl = uncontrollable_directions(sc)
    if unctl:
        lines.append("rank K < 6; uncontrollable wrench directions: " + "; ".join(unctl) + ".")
    return lines


def render_markdown(data: ReportData, figures: dict[str, Path]) -> str:
    man = data.manifest
    parts = [f"# allocbench report: {data.scenario.name}\n"]
    parts.append(markdown_table(["", ""], _header_rows(data), align=["l", "l"]))
    parts.append("Times are absolute and machine-dependent; compare them across machines as ratios to the "
                 "calibration kernel.\n")
    parts.append("## Scenario\n")
    parts.append(" ".join(_scenario_lines(data)) + "\n")
    notes = data.notes_on_scenario()
    if notes:
        parts.append("**Warnings:**\n\n" + "\n".join(f"- {n}" for n in notes) + "\n")
    parts.append("## Results\n")
    tables = _metrics_tables(data)
    parts += tables if tables else ["No metrics recorded.\n"]
    parts.append("Solve times are for one `allocator.solve` call; optimality (cost gap, |f − f*|) is against an "
                 "exact reference solution of the same QP at every step.\n")
    parts.append("## Allocator outcomes\n")
    parts.append("Table: outcome of every allocator\n\n" + markdown_table(
        ["allocator", "outcome", "steps", "setup [ms]", "message"], _outcome_rows(data),
        align=["l", "l", "r", "r", "l"]))
    parts.append("## Solver versions\n")
    versions = [[k, v if v else "not installed"] for k, v in (man.get("versions") or {}).items()]
    parts.append("Table: solver and library versions\n\n"
                 + markdown_table(["distribution", "version"], versions or [["–", "–"]], align=["l", "l"]))
    parts.append("## Figures\n")
    for key, title, caption in FIGURES:
        rel = figures[key].relative_to(data.folder).as_posix()
        omitted = [n for n in data.flown if n not in data.history]
        if key == "thrust_history" and omitted:
            caption += (f" For readability only {', '.join(data.history)} are drawn; not drawn: "
                        f"{', '.join(omitted)}.")
        vector = [f"[{fmt.upper()}]({Path(rel).with_suffix('.' + fmt).as_posix()})" for fmt in data.formats[1:]]
        if vector:
            caption += f" Also as {', '.join(vector)}."
        parts.append(f"### {title}\n\n![{title}]({rel})\n\n{caption}\n")
    return "\n".join(parts)


def write_report(folder: Path, *, history: Sequence[str] | None = None, jobs: int = 1,
                 formats: Sequence[str] = ("png",)) -> Path:
    """Regenerate <folder>/report.md and <folder>/figures/*.png from the folder's files alone.

    Nothing is re-run. Every file is written atomically; report.md is written last.
    `history` chooses the allocators of the thrust-history plot (default: see module docstring);
    `jobs` > 1 draws some figures in a helper process (write_figures); `formats` adds svg / pdf
    copies of the figures. Returns the path of report.md.
    """
    data = load_report_data(Path(folder))
    figures = write_figures(data, history, jobs=jobs, formats=formats)
    path = data.folder / "report.md"
    atomic_write_text(path, render_markdown(data, figures))
    return path


__all__ = ["write_report", "write_figures", "load_report_data", "ReportData", "allocator_style",
           "allocator_color", "history_subset", "saturation_note", "PALETTE", "FIGURES", "FORMATS",
           "HISTORY_MAX", "NO_SATURATION"]
