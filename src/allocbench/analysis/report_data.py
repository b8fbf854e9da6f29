"""A results folder read for the report and its figures: `load_report_data(folder)` -> ReportData.

Reads manifest.json, metrics.csv, scenario.toml and timeseries/*.parquet (nothing is re-run). An
allocator whose outcome has results (results.WITH_DATA) but whose timeseries file is missing or
unreadable gets a note instead (the report's outcome table shows it). An allocator whose outcome is
not `completed` (e.g. `failed`, `diverged`) is labelled "name (outcome)" in every table and legend.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from ..results import WITH_DATA, ResultsError, file_stem, read_manifest, read_metrics, read_scenario, read_timeseries

NO_SATURATION = "no thruster saturated with pinv: constrained allocators cannot differ from it on this scenario"


@dataclass
class ReportData:
    """Everything the report needs, read from a results folder."""

    folder: Path
    manifest: dict[str, Any]
    metrics: pd.DataFrame
    scenario: Any
    timeseries: dict[str, pd.DataFrame] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)  # allocator -> why it has no timeseries
    history: list[str] = field(default_factory=list)  # allocators drawn in the thrust history
    formats: tuple[str, ...] = ("png",)  # figure files written (png first)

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

    def value(self, allocator: str, metric: str) -> float:
        """The allocator's value of `metric` in metrics.csv; NaN if it has none."""
        m = self.metrics
        v = m.loc[(m["allocator"] == allocator) & (m["metric"] == metric), "value"]
        return float(v.iloc[0]) if len(v) else float("nan")

    def notes_on_scenario(self) -> list[str]:
        """The scenario's plausibility warnings, then the no-saturation note if pinv completed unsaturated."""
        notes = list(getattr(self.scenario, "plausibility_warnings", ()))
        note = saturation_note(self.outcome("pinv"), self.value("pinv", "saturation_fraction"))
        return notes + ([note] if note else [])


def saturation_note(pinv_outcome: str | None, pinv_saturation: float | None) -> str | None:
    """NO_SATURATION when pinv completed with no saturated step, else None (pinv not flown: nothing)."""
    return NO_SATURATION if pinv_outcome == "completed" and pinv_saturation == 0 else None


def flight_saturation_note(outcomes) -> str | None:
    """saturation_note of a scenario just flown, from its outcomes (execution.runner.FlightOutcome): said when
    pinv completed without ever saturating, since constrained allocators cannot differ from it then."""
    pinv = next((o for o in outcomes if o.allocator == "pinv" and o.run is not None), None)
    return pinv and saturation_note(pinv.status, pinv.run.metrics.get("saturation_fraction"))


def load_report_data(folder: Path) -> ReportData:
    """Read a results folder (see the module docstring); raises ResultsError if it is not one."""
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
                kept = manifest.get("timeseries") is None  # a sweep cell says when it kept none (sweep.storage)
                data.notes[name] = "timeseries file missing" if kept else f"timeseries {manifest['timeseries']}"
            continue
        try:
            data.timeseries[name] = read_timeseries(folder, name)
        except (ResultsError, OSError, ValueError) as exc:
            data.notes[name] = f"timeseries unreadable: {exc}"
    return data


__all__ = ["ReportData", "load_report_data", "saturation_note", "flight_saturation_note", "NO_SATURATION"]
