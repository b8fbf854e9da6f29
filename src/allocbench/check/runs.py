"""Reading the results folders check compares: manifest.json and metrics.csv of each run.

A folder without manifest.json whose sub-folders are results folders stands for all of them. Runs are
keyed by scenario name (manifest `scenario_name`); a scenario given twice is an error. Anything
unusable raises ResultsError, every problem of a manifest listed at once, each with its key path: a
missing file, a metric missing for an allocator that finished, rows of another scenario, a value of
the wrong type (`complete` not true/false, a calibration that is not a number, an `outcome` that is
not one of results.outcomes.OUTCOMES), a `scenario_sha256` that is not 64 hex digits or is not the
sha256 of the folder's own scenario.toml (when the folder has one).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..analysis.compare import _expand
from ..results import WITH_DATA, ResultsError, read_manifest, read_metrics
from ..results.outcomes import MISSING, OUTCOMES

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
        return str(self.allocators.get(allocator, {}).get("outcome", MISSING))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _manifest_problems(folder: Path, manifest: dict[str, Any]) -> list[str]:
    """What makes a manifest unusable for check (module docstring), one line per problem."""
    where = f"{folder}/manifest.json"
    problems = [f"{where}: missing {k!r}" for k in ("scenario_name", "scenario_sha256") if k not in manifest]
    name, sha = manifest.get("scenario_name", ""), manifest.get("scenario_sha256", "")
    if not isinstance(name, str) or ("scenario_name" in manifest and not name):
        problems.append(f"{where}: scenario_name: expected a non-empty string, got {name!r}")
    sha_ok = isinstance(sha, str) and re.fullmatch("[0-9a-f]{64}", sha) is not None
    if "scenario_sha256" in manifest and not sha_ok:
        problems.append(f"{where}: scenario_sha256: expected 64 hex digits, got {sha!r}")
    if not isinstance(manifest.get("complete", False), bool):
        problems.append(f"{where}: complete: expected true or false, got {manifest['complete']!r}")
    cal = manifest.get("calibration_ns")
    if cal is not None and not _is_number(cal):
        problems.append(f"{where}: calibration_ns is not a number: {cal!r}")
    for alloc, entry in manifest["allocators"].items():
        outcome = entry.get("outcome")
        if outcome not in OUTCOMES:
            problems.append(
                f"{where}: allocators[{alloc!r}].outcome: {'missing' if outcome is None else repr(outcome)}; "
                f"valid: {', '.join(OUTCOMES)}"
            )
        if entry.get("calibration_ns") is not None and not _is_number(entry["calibration_ns"]):
            problems.append(
                f"{where}: allocators[{alloc!r}].calibration_ns is not a number: {entry['calibration_ns']!r}"
            )
    toml = folder / "scenario.toml"
    if sha_ok and toml.is_file():
        try:  # the sha256 of the text flown (Scenario.sha256), newlines read as "\n" as the writer wrote them
            actual = hashlib.sha256(toml.read_text(encoding="utf-8").encode()).hexdigest()
        except (OSError, UnicodeDecodeError) as exc:
            return [*problems, f"{toml}: cannot read: {exc}"]
        if actual != sha:
            problems.append(
                f"{toml}: sha256 {actual[:12]}… is not the scenario_sha256 {sha[:12]}… of manifest.json "
                "(the scenario file is not the one the manifest says was flown)"
            )
    return problems


def load_run(folder: Path) -> RunData:
    """Read and cross-check one results folder; ResultsError on anything unusable."""
    folder = Path(folder)
    manifest = read_manifest(folder)  # allocators: an object of objects
    problems = _manifest_problems(folder, manifest)
    if problems:
        raise ResultsError("\n".join(problems))
    allocators = manifest["allocators"]
    scenario = str(manifest["scenario_name"])
    cal = manifest.get("calibration_ns")
    cal = float(cal) if cal is not None else None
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
