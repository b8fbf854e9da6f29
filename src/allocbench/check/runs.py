"""Reading the results folders check compares: manifest.json and metrics.csv of each run.

A folder without manifest.json whose sub-folders are results folders stands for all of them. Runs are
keyed by scenario name (manifest `scenario_name`); a scenario given twice is an error. Anything
unusable (a missing file, a metric missing for an allocator that finished, rows of another scenario,
a calibration that is not a number) raises ResultsError.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..analysis.compare import _expand
from ..results import WITH_DATA, ResultsError, read_manifest, read_metrics

__all__ = ["RunData", "load_run", "load_runs"]


@dataclass
class RunData:
    """What check reads of one results folder (manifest.json + metrics.csv)."""

    folder: Path
    scenario: str
    sha256: str
    calibration_ns: float | None
    complete: bool
    allocators: dict[str, dict[str, Any]]  # manifest entries
    metrics: dict[str, dict[str, float]]  # allocator -> metric -> value
    units: dict[str, str]
    versions: dict[str, Any]
    cpu_model: str | None = None  # manifest `cpu_model`: where the solve times were measured

    def outcome(self, allocator: str) -> str:
        return str(self.allocators.get(allocator, {}).get("outcome", "missing"))


def load_run(folder: Path) -> RunData:
    """Read and cross-check one results folder; ResultsError on anything unusable."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    for key in ("scenario_name", "scenario_sha256", "allocators"):
        if key not in manifest:
            raise ResultsError(f"{folder}/manifest.json: missing {key!r}")
    allocators = manifest["allocators"]
    if not isinstance(allocators, dict):
        raise ResultsError(f"{folder}/manifest.json: 'allocators' is not a table")
    scenario = str(manifest["scenario_name"])
    cal = manifest.get("calibration_ns")
    try:
        cal = float(cal) if cal is not None else None
    except (TypeError, ValueError):
        raise ResultsError(f"{folder}/manifest.json: calibration_ns is not a number: {cal!r}") from None
    with_metrics = [a for a, e in allocators.items() if isinstance(e, dict) and e.get("outcome") in WITH_DATA]
    metrics: dict[str, dict[str, float]] = {}
    units: dict[str, str] = {}
    if with_metrics or (folder / "metrics.csv").exists():
        df = read_metrics(folder)  # ResultsError when missing: an allocator finished, so it must be there
        others = sorted(set(df["scenario"].astype(str)) - {scenario})
        if others:
            raise ResultsError(
                f"{folder}/metrics.csv: rows of scenario {', '.join(others)}, but manifest.json says {scenario!r}"
            )
        dup = df.duplicated(["allocator", "metric"])
        if dup.any():
            a, m = df.loc[dup, ["allocator", "metric"]].iloc[0]
            raise ResultsError(f"{folder}/metrics.csv: more than one value of {m} for {a}")
        for rec in df.itertuples(index=False):
            try:
                value = float(rec.value)
            except (TypeError, ValueError):
                raise ResultsError(
                    f"{folder}/metrics.csv: {rec.allocator} {rec.metric}: not a number: {rec.value!r}"
                ) from None
            metrics.setdefault(str(rec.allocator), {})[str(rec.metric)] = value
            if isinstance(rec.unit, str):
                units.setdefault(str(rec.metric), rec.unit)
    absent = [a for a in with_metrics if a not in metrics]
    if absent:
        raise ResultsError(
            f"{folder}/metrics.csv: no metrics of {', '.join(absent)} (manifest.json says they finished)"
        )
    return RunData(
        folder,
        scenario,
        str(manifest["scenario_sha256"]),
        cal,
        bool(manifest.get("complete", False)),
        allocators,
        metrics,
        units,
        dict(manifest.get("versions") or {}),
        str(manifest["cpu_model"]) if manifest.get("cpu_model") else None,
    )


def load_runs(paths: Iterable[Path | str], what: str) -> dict[str, RunData]:
    """Runs by scenario name; a folder of run folders stands for all of them; duplicates are an error."""
    runs: dict[str, RunData] = {}
    given = list(paths)
    if not given:
        raise ResultsError(f"no {what} folders given")
    for p in given:
        for folder in _expand(Path(p)):
            run = load_run(folder)
            if run.scenario in runs:
                raise ResultsError(
                    f"{what}: scenario {run.scenario!r} appears twice ({runs[run.scenario].folder} "
                    f"and {folder}); give one run per scenario"
                )
            runs[run.scenario] = run
    return runs
