"""The results folder (DESIGN §8): written atomically, read back by compare, report and check.

results/<run>/
  manifest.json   versions, machine, command, scenario sha256, calibration, per-allocator outcome
  scenario.toml   the exact scenario text flown
  metrics.csv     tidy: scenario, allocator, metric, value, unit
  timeseries/<allocator>.parquet   (':' in names replaced by '__')
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import pandas as pd

from . import __version__
from .metrics import UNITS
from .scenario import ScenarioError

SOLVER_DISTRIBUTIONS = ("numpy", "scipy", "qpsolvers", "osqp", "clarabel", "piqp", "proxsuite", "daqp",
                        "quadprog", "highspy", "qpalm", "pandas", "numba")
METRICS_COLUMNS = ["scenario", "allocator", "metric", "value", "unit"]


class ResultsError(ValueError):
    """A results folder that is missing files or cannot be read."""


class ResultsScenarioError(ScenarioError, ResultsError):
    """A results folder's scenario.toml that does not load: .problems as for any ScenarioError,
    and str() one line per problem prefixed with the file (the CLI prints each as an error)."""

    def __str__(self) -> str:
        return "\n".join(f"{self.source}: {p}" for p in self.problems)


def file_stem(allocator: str) -> str:
    return allocator.replace(":", "__")


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Write via a temporary file in the same folder, then rename over `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o644)        # mkstemp creates 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def versions() -> dict[str, str | None]:
    from .allocators.registry import backend_version

    return {name: backend_version(name) for name in SOLVER_DISTRIBUTIONS}


def new_manifest(scenario, calibration_ns: float, command: list[str] | None = None) -> dict[str, Any]:
    return {
        "allocbench_version": __version__,
        "versions": versions(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_model": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": command if command is not None else sys.argv,
        "scenario_name": scenario.name,
        "scenario_sha256": scenario.sha256,
        "git_commit": git_commit(),
        "calibration_ns": calibration_ns,
        "complete": False,
        "allocators": {},
    }


class RunWriter:
    """Writes one run folder; every finished allocator is on disk before the next starts."""

    def __init__(self, folder: Path, scenario, calibration_ns: float, command: list[str] | None = None,
                 resume: bool = False):
        self.folder = Path(folder)
        self.scenario = scenario
        manifest_path = self.folder / "manifest.json"
        if resume and manifest_path.exists():
            self.manifest = read_manifest(self.folder)
            self.metrics = read_metrics(self.folder)
            if self.manifest.get("scenario_sha256") != scenario.sha256:
                raise ResultsError(f"{self.folder}: cannot resume, the scenario file changed")
        else:
            self.manifest = new_manifest(scenario, calibration_ns, command)
            self.metrics = pd.DataFrame(columns=METRICS_COLUMNS)
            self._clear()
        atomic_write_text(self.folder / "scenario.toml", scenario.source_text)
        self._write_manifest()

    def _clear(self) -> None:
        for name in ("manifest.json", "metrics.csv", "report.md"):
            (self.folder / name).unlink(missing_ok=True)
        for sub in ("timeseries", "figures"):
            for f in (self.folder / sub).glob("*"):
                f.unlink()

    def finished(self) -> set[str]:
        """Allocators whose results are on disk (a completed or diverged outcome and its timeseries
        file): what `resume` does not fly again."""
        return {n for n, a in self.manifest["allocators"].items()
                if a.get("outcome") in ("completed", "diverged")
                and (self.folder / "timeseries" / f"{file_stem(n)}.parquet").exists()}

    def _write_manifest(self) -> None:
        atomic_write_text(self.folder / "manifest.json", json.dumps(self.manifest, indent=2, default=str) + "\n")

    def add(self, run) -> None:
        """Store one allocator's timeseries, metrics and outcome."""
        ts_path = self.folder / "timeseries" / f"{file_stem(run.allocator)}.parquet"
        atomic_write(ts_path, lambda p: run.timeseries.to_parquet(p, index=False))
        rows = pd.DataFrame([{"scenario": self.scenario.name, "allocator": run.allocator, "metric": k,
                              "value": v, "unit": UNITS.get(k, "")} for k, v in run.metrics.items()])
        keep = self.metrics[self.metrics["allocator"] != run.allocator]
        self.metrics = rows if keep.empty else pd.concat([keep, rows], ignore_index=True)
        atomic_write(self.folder / "metrics.csv", lambda p: self.metrics.to_csv(p, index=False))
        self.manifest["allocators"][run.allocator] = {
            "outcome": run.status, "message": run.message, "setup_time_s": run.setup_time_s,
            "steps": len(run.timeseries), **run.info}
        self._write_manifest()

    def add_failure(self, allocator: str, outcome: str, message: str) -> None:
        """Record an allocator that produced no run (could not be built, crashed, timed out)."""
        self.manifest["allocators"][allocator] = {"outcome": outcome, "message": message}
        self._write_manifest()

    def close(self, complete: bool, order: list[str] | None = None) -> None:
        """Mark the run complete (or not). `order`: list the allocators in the manifest and
        metrics.csv in this order (parallel flights finish in any order); others keep theirs."""
        if order is not None:
            rank = {n: i for i, n in enumerate(order)}
            allocs = self.manifest["allocators"]
            self.manifest["allocators"] = dict(sorted(allocs.items(), key=lambda kv: rank.get(kv[0], len(rank))))
            if not self.metrics.empty:
                sorted_metrics = self.metrics.sort_values(
                    "allocator", key=lambda col: col.map(lambda a: rank.get(a, len(rank))),
                    kind="stable", ignore_index=True)
                if not sorted_metrics.equals(self.metrics):
                    self.metrics = sorted_metrics
                    atomic_write(self.folder / "metrics.csv", lambda p: self.metrics.to_csv(p, index=False))
        self.manifest["complete"] = complete
        self._write_manifest()


def read_manifest(folder: Path) -> dict[str, Any]:
    path = Path(folder) / "manifest.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultsError(f"{folder}: not a results folder (no manifest.json)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None


def read_metrics(folder: Path) -> pd.DataFrame:
    path = Path(folder) / "metrics.csv"
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise ResultsError(f"{folder}: missing metrics.csv") from None
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None
    missing = set(METRICS_COLUMNS) - set(df.columns)
    if missing:
        raise ResultsError(f"{path}: missing columns {', '.join(sorted(missing))}")
    return df


def read_timeseries(folder: Path, allocator: str) -> pd.DataFrame:
    path = Path(folder) / "timeseries" / f"{file_stem(allocator)}.parquet"
    try:
        return pd.read_parquet(path)
    except FileNotFoundError:
        raise ResultsError(f"{folder}: missing timeseries for {allocator!r} ({path.name})") from None


def read_scenario(folder: Path):
    """The scenario a results folder was flown with. A copy that no longer loads raises an error
    that is both a ScenarioError (its .problems) and a ResultsError (the CLI exits 2, one line
    per problem). The rank and plausibility warnings are not repeated: they were given when the run
    was flown, and the report states them."""
    import warnings

    from .scenario import PlausibilityWarning, parse_scenario

    path = Path(folder) / "scenario.toml"
    if not path.exists():
        raise ResultsError(f"{folder}: missing scenario.toml")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r".*thruster matrix K has rank", category=UserWarning)
            warnings.filterwarnings("ignore", category=PlausibilityWarning)
            return parse_scenario(text, str(path))
    except ScenarioError as exc:
        raise ResultsScenarioError(exc.problems, exc.source) from None
