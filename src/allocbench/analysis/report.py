"""report.md of one results folder, regenerated from its files alone.

`write_report(folder)` reads the folder (analysis.report_data: manifest.json, scenario.toml,
metrics.csv, timeseries/*.parquet; nothing is re-run), writes the figures (analysis.figures) and
then report.md, each file atomically: the run's header (versions, machine, calibration, command),
the scenario in a few sentences with its warnings, the metric tables, every allocator's outcome,
the solver versions and the figures with their captions.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..results import atomic_write_text
from ..sim.metrics import UNITS
from .compare import better_clause, label, markdown_table, pretty_unit
from .compare import fmt_number as _fmt
from .figure_marks import limit_text
from .figures import FIGURES, T200_FIGURES, write_figures
from .report_data import ReportData, load_report_data

REPORT_TABLES: list[tuple[str, list[str]]] = [
    (
        "Tracking, wrench error and energy",
        [
            "position_rmse_m",
            "position_max_m",
            "attitude_rmse_deg",
            "wrench_error_force_rms_N",
            "wrench_error_moment_rms_Nm",
            "saturation_fraction",
            "energy_quadratic_N2s",
            "energy_electrical_J",
            "charge_used_Ah",
            "peak_current_A",
            "thrust_delivery_error_rms_N",
            "dead_band_steps",
            "thrust_variation_N",
            "thrust_reversals",
        ],
    ),
    (
        "Solve time, iterations and optimality",
        [
            "solve_time_p50_us",
            "solve_time_p90_us",
            "solve_time_p99_us",
            "solve_time_max_us",
            "solve_time_mean_us",
            "deadline_misses",
            "iterations_mean",
            "iterations_max",
            "failed_steps",
            "cost_gap_rel_max",
            "thrust_error_max_N",
        ],
    ),
]


T200_METRICS = ("charge_used_Ah", "peak_current_A", "thrust_delivery_error_rms_N", "dead_band_steps")


def _all_nan_t200(data: ReportData, metric: str) -> bool:
    """A T200 metric of a run without T200 thrusters (NaN for every allocator): not shown."""
    return metric in T200_METRICS and all(np.isnan(data.value(a, metric)) for a in data.allocators)


def _metrics_tables(data: ReportData) -> list[str]:
    m = data.metrics
    names = [a for a in data.allocators if a in set(m["allocator"])]
    out = []
    for title, metrics in REPORT_TABLES:
        present = [k for k in metrics if k in set(m["metric"]) and not _all_nan_t200(data, k)]
        if not present:
            continue
        header = ["allocator"]
        for k in present:
            unit = pretty_unit(UNITS.get(k, ""))
            header.append(f"{label(k)} [{unit}]" if unit else label(k))
        rows = [[data.label(a)] + [_fmt(data.value(a, k)) for k in present] for a in names]
        out.append(f"Table: {title} ({better_clause(present)})\n\n" + markdown_table(header, rows))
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
        rows.append(
            [
                a,
                f"**{outcome}**" if outcome != "completed" else outcome,
                str(info.get("steps", "–")),
                _fmt(setup * 1e3) if isinstance(setup, (int, float)) else "–",
                message or "–",
            ]
        )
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
    lines.append(
        f"Trajectory `{tr.kind}`, {tr.duration:g} s at dt = {sc.simulation.dt:g} s "
        f"({sc.simulation.steps(tr.duration)} control steps); {len(f_min)} thrusters, limits "
        + (
            f"{limit_text(f_min, f_max)}."
            if np.ptp(f_min) == 0 and np.ptp(f_max) == 0
            else f"per unit, {limit_text(f_min, f_max)} (see scenario.toml)."
        )
    )
    lines += _supply_lines(sc)
    cur = getattr(sc, "current", None)
    speed = getattr(cur, "speed", 0.0) if cur is not None else 0.0
    lines.append(f"Ocean current {speed:g} m/s." if speed else "Still water.")
    for f in getattr(sc, "faults", ()):
        lines.append(
            f"Fault at t = {f.time:g} s: {f.thruster} {f.kind}"
            + (f" ({f.value:g})" if f.kind != "off" else "")
            + ("" if f.known_to_allocator else ", unknown to the allocator")
            + "."
        )
    unctl = uncontrollable_directions(sc)
    if unctl:
        lines.append("rank K < 6; uncontrollable wrench directions: " + "; ".join(unctl) + ".")
    return lines


def _supply_lines(sc) -> list[str]:
    """The T200s, their supply and rate limits in a sentence each (nothing for ideal thrusters)."""
    units = sc.thrusters.units
    t200 = [u.name for u in units if u.model == "t200"]
    lines = []
    if t200:
        who = "All thrusters are" if len(t200) == len(units) else f"{', '.join(t200)} are"
        battery = sc.battery
        supply = (
            f"a battery of {battery.voltage:g} V open circuit and {battery.internal_resistance * 1e3:g} mΩ internal "
            "resistance (the bus voltage sags with the current)"
            if battery is not None
            else f"a stiff {sc.supply_voltage:g} V supply"
        )
        lines.append(
            f"{who} T200s (measured thrust and current vs PWM, {sc.thrusters.pwm_resolution_us} µs steps) on {supply}."
        )
    rates = sorted({u.rate_limit for u in units if u.rate_limit > 0})
    if rates:
        lines.append(f"Thrust commands are rate-limited to {', '.join(f'{r:g}' for r in rates)} N/s.")
    return lines


def render_markdown(data: ReportData, figures: dict[str, Path]) -> str:
    man = data.manifest
    parts = [f"# allocbench report: {data.scenario.name}\n"]
    parts.append(markdown_table(["", ""], _header_rows(data), align=["l", "l"]))
    parts.append(
        "Times are absolute and machine-dependent; compare them across machines as ratios to the calibration kernel.\n"
    )
    parts.append("## Scenario\n")
    parts.append(" ".join(_scenario_lines(data)) + "\n")
    notes = data.notes_on_scenario()
    if notes:
        parts.append("**Warnings:**\n\n" + "\n".join(f"- {n}" for n in notes) + "\n")
    parts.append("## Results\n")
    tables = _metrics_tables(data)
    parts += tables if tables else ["No metrics recorded.\n"]
    parts.append(
        "Solve times are for one `allocator.solve` call; optimality (cost gap, |f − f*|) is against an "
        "exact reference solution of the same QP at every step.\n"
    )
    parts.append("## Allocator outcomes\n")
    parts.append(
        "Table: outcome of every allocator\n\n"
        + markdown_table(
            ["allocator", "outcome", "steps", "setup [ms]", "message"],
            _outcome_rows(data),
            align=["l", "l", "r", "r", "l"],
        )
    )
    parts.append("## Solver versions\n")
    versions = [[k, v if v else "not installed"] for k, v in (man.get("versions") or {}).items()]
    parts.append(
        "Table: solver and library versions\n\n"
        + markdown_table(["distribution", "version"], versions or [["–", "–"]], align=["l", "l"])
    )
    parts.append("## Figures\n")
    for key, title, caption in FIGURES + T200_FIGURES:
        if key not in figures:  # a T200 figure of a run without T200s
            continue
        rel = figures[key].relative_to(data.folder).as_posix()
        omitted = [n for n in data.flown if n not in data.history]
        if key == "thrust_history" and omitted:
            caption += f" For readability only {', '.join(data.history)} are drawn; not drawn: {', '.join(omitted)}."
        vector = [f"[{fmt.upper()}]({Path(rel).with_suffix('.' + fmt).as_posix()})" for fmt in data.formats[1:]]
        if vector:
            caption += f" Also as {', '.join(vector)}."
        parts.append(f"### {title}\n\n![{title}]({rel})\n\n{caption}\n")
    return "\n".join(parts)


def write_report(
    folder: Path, *, history: Sequence[str] | None = None, jobs: int = 1, formats: Sequence[str] = ("png",)
) -> Path:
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


__all__ = ["write_report", "render_markdown", "REPORT_TABLES"]
