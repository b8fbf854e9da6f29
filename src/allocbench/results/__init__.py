"""The results folder (its layout is the contract between running and reporting): written atomically,
read back by compare, report and check.

results/<run>/
  manifest.json   versions, machine, command, scenario sha256, calibration, per-allocator outcome
  scenario.toml   the exact scenario text flown
  metrics.csv     tidy: scenario, allocator, metric, value, unit
  timeseries/<allocator>.parquet   (':' in names replaced by '__')

A run never deletes a file it did not write: replacing a folder's results removes only the
manifest, metrics.csv, report.md, the figures of report.FIGURES and the timeseries of the
allocators the old manifest lists. While a run writes a folder it holds an OS lock on
<folder>/.allocbench.lock (folder_lock); files whose name starts with '.' are the tool's own
bookkeeping (the lock, worker logs, temporary files).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..model.scenario import ScenarioError
from ..sim.metrics import UNITS
from .folders import clear_run_files as clear_run_files
from .folders import remove_run as remove_run
from .folders import replacing_problem as replacing_problem
from .outcomes import WITH_DATA as WITH_DATA  # outcomes whose timeseries and metrics are written

fcntl: ModuleType | None
try:
    import fcntl
except ImportError:  # Windows: no folder lock
    fcntl = None

SOLVER_DISTRIBUTIONS = (
    "numpy",
    "scipy",
    "qpsolvers",
    "osqp",
    "clarabel",
    "piqp",
    "proxsuite",
    "daqp",
    "quadprog",
    "highspy",
    "qpalm",
    "pandas",
    "numba",
)
METRICS_COLUMNS = ["scenario", "allocator", "metric", "value", "unit"]


class ResultsError(ValueError):
    """A results folder that is missing files or cannot be read."""


class ResultsScenarioError(ScenarioError, ResultsError):
    """A results folder's scenario.toml that does not load: .problems as for any ScenarioError,
    and str() one line per problem prefixed with the file (the CLI prints each as an error)."""

    def __str__(self) -> str:
        return "\n".join(f"{self.source}: {p}" for p in self.problems)


class FolderInUse(ResultsError):
    """Another process holds the results folder's lock."""


LOCK_FILE = ".allocbench.lock"
_LOCKED: set[Path] = set()  # folders whose lock this process holds


@contextlib.contextmanager
def folder_lock(folder: Path):
    """Hold an exclusive OS lock (fcntl.flock) on <folder>/.allocbench.lock for the block: another
    process asking for it fails at once with FolderInUse naming the holder's pid. Re-entrant within
    this process. The holder removes the file before releasing it, so a process that locked a file
    already removed (another inode than the path's) opens it again. No lock where fcntl is missing."""
    key = Path(folder).resolve()
    if fcntl is None or key in _LOCKED:
        yield
        return
    key.mkdir(parents=True, exist_ok=True)
    path = key / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise FolderInUse(f"results folder {folder} is in use by another allocbench run (pid {holder})") from None
        try:
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _LOCKED.add(key)
    try:
        yield
    finally:
        _LOCKED.discard(key)
        path.unlink(missing_ok=True)
        os.close(fd)


def _foreign_files(folder: Path) -> bool:
    """Whether `folder` holds a file other than the tool's dot-files (any depth)."""
    return any(
        p.is_file() and not any(part.startswith(".") for part in p.relative_to(folder).parts) for p in folder.rglob("*")
    )


def file_stem(allocator: str) -> str:
    return allocator.replace(":", "__")


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """Write via a temporary file in the same folder, then rename over `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


_TABLE_SCHEMAS: dict[tuple, Any] = {}  # timeseries_table: (columns, dtypes) -> the converter's schema
_TABLE_SCHEMAS_MAX = 256


def timeseries_table(df: pd.DataFrame):
    """pyarrow.Table.from_pandas(df, preserve_index=False), the table DataFrame.to_parquet(index=False)
    writes, built column by column from the frame's arrays.

    The converter spends ~0.3 ms per column (~75 % of writing a flight's timeseries file); here the
    schema, with its pandas metadata, is the converter's own (pyarrow.Schema.from_pandas), computed once
    per set of column names and dtypes (a categorical's dtype includes its categories), and every column
    is converted as the converter does it (pyarrow.array(values, type, from_pandas=True): NaN is
    stored as null). A frame with other dtypes, a non-default index or attrs goes through the converter.
    """
    import pyarrow as pa

    kinds = [_column_kind(d) for d in df.dtypes]
    if None in kinds or df.attrs or not isinstance(df.index, pd.RangeIndex) or df.index.start != 0:
        return pa.Table.from_pandas(df, preserve_index=False)
    key = (tuple(df.columns), tuple(df.dtypes), df.columns.dtype)
    schema = _TABLE_SCHEMAS.get(key)
    if schema is None:
        schema = pa.Schema.from_pandas(df, preserve_index=False)
        if len(_TABLE_SCHEMAS) < _TABLE_SCHEMAS_MAX:
            _TABLE_SCHEMAS[key] = schema
    floats = [j for j, kind in enumerate(kinds) if kind == "float"]
    block = df.iloc[:, floats].to_numpy() if floats else None  # one block access, not one per column
    values: list[Any] = [None] * len(kinds)
    for i, j in enumerate(floats):
        values[j] = block[:, i]  # type: ignore[index]
    for j, kind in enumerate(kinds):
        if kind == "int":
            values[j] = df.iloc[:, j].to_numpy()
        elif kind == "extension":
            values[j] = df.iloc[:, j].array
    arrays = [pa.array(v, type=field.type, from_pandas=True) for v, field in zip(values, schema)]
    return pa.Table.from_arrays(arrays, schema=schema)


def _column_kind(dtype: Any) -> str | None:
    """How timeseries_table takes a column of this dtype: 'float' (float64: a column of the float block),
    'int' (int64), 'extension' (Int64, categorical), None (not handled: the converter)."""
    if isinstance(dtype, np.dtype):
        return "float" if dtype == np.float64 else "int" if dtype == np.int64 else None
    if isinstance(dtype, (pd.Int64Dtype, pd.CategoricalDtype)):
        return "extension"
    return None


def write_timeseries(path: Path, df: pd.DataFrame) -> None:
    """Write a timeseries file atomically: the table of df.to_parquet(path, index=False) (timeseries_table:
    the same schema and pandas metadata, pd.read_parquet gives the frame back), snappy-compressed;
    dictionary encoding only for the categorical columns (status): for 800 distinct floats it makes the
    file larger and its writing ~30 % slower."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = timeseries_table(df)
    dictionary = [f.name for f in table.schema if pa.types.is_dictionary(f.type)]
    atomic_write(path, lambda p: pq.write_table(table, p, compression="snappy", use_dictionary=dictionary))


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@functools.cache  # one per process: the code it runs is the commit it started from
def git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5
        )
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def versions() -> dict[str, str | None]:
    return dict(_versions())


@functools.cache  # one per process: the modules it imported do not change (a sweep writes ~1,000 manifests)
def _versions() -> tuple[tuple[str, str | None], ...]:
    from ..allocators.registry import backend_version

    return tuple((name, backend_version(name)) for name in SOLVER_DISTRIBUTIONS)


def new_manifest(scenario, calibration_ns: float, command: list[str] | None = None) -> dict[str, Any]:
    return {
        "allocbench_version": __version__,
        "versions": versions(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_model": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": command if command is not None else sys.argv,
        "scenario_name": scenario.name,
        "scenario_sha256": scenario.sha256,
        "git_commit": git_commit(),
        "calibration_ns": calibration_ns,
        "complete": False,
        "allocators": {},
    }


class RunWriter:
    """Writes one run folder; every finished allocator is on disk before the next starts.

    resume: keep the folder's results and add to them (a folder with no finished allocator is a
    run to start). Otherwise a new manifest replaces the old one; with `flying` (the allocators this
    run flies) that is refused (ResultsError) when the folder holds results of another scenario file
    or of allocators not in `flying`, unless `force`. A folder without manifest.json that holds
    files is never written into. The folder is locked (folder_lock) from here to close().
    defer: write metrics.csv and the manifest's allocator entries once, at close(), not after every
    allocator (for a caller that holds every finished run already: a sweep's cell).
    """

    def __init__(
        self,
        folder: Path,
        scenario,
        calibration_ns: float,
        command: list[str] | None = None,
        resume: bool = False,
        flying: list[str] | None = None,
        force: bool = False,
        defer: bool = False,
    ):
        self.folder = Path(folder)
        self.scenario = scenario
        self.defer = defer
        self._pending: dict[str, pd.DataFrame] = {}  # defer: each allocator's metrics rows until close()
        self._lock = contextlib.ExitStack()
        self._lock.enter_context(folder_lock(self.folder))
        try:
            self._start(calibration_ns, command, resume, flying, force)
        except BaseException:
            self._lock.close()
            raise

    def _start(
        self, calibration_ns: float, command: list[str] | None, resume: bool, flying: list[str] | None, force: bool
    ) -> None:
        scenario = self.scenario
        old = self._previous_manifest()
        if resume and old is not None and finished_allocators(self.folder, old):
            self.manifest = old
            if self.manifest.get("scenario_sha256") != scenario.sha256:
                raise ResultsError(f"{self.folder}: cannot resume, the scenario file changed")
            self.metrics = read_metrics(self.folder)
        else:
            if old is not None and flying is not None and not (resume or force):
                self._refuse_replacing(old, flying)
            self.manifest = new_manifest(scenario, calibration_ns, command)
            self.metrics = pd.DataFrame(columns=METRICS_COLUMNS)
            if old is not None:
                self._clear(list(old.get("allocators", {})) + list(flying or []))
        self._write_manifest()
        atomic_write_text(self.folder / "scenario.toml", scenario.source_text)

    def _previous_manifest(self) -> dict[str, Any] | None:
        """The manifest of the results already in the folder; None when there are none."""
        if (self.folder / "manifest.json").exists():
            return read_manifest(self.folder)
        if self.folder.is_dir() and _foreign_files(self.folder):
            raise ResultsError(
                f"results folder {self.folder} holds files allocbench did not write "
                f"(no manifest.json); choose another --out"
            )
        return None

    def _refuse_replacing(self, old: dict[str, Any], flying: list[str]) -> None:
        why = replacing_problem(
            f"results folder {self.folder}",
            "scenario file",
            old.get("scenario_sha256"),
            self.scenario.sha256,
            list(old.get("allocators", {})),
            flying,
        )
        if why:
            raise ResultsError(why)

    def _clear(self, allocators: list[str]) -> None:
        """Remove the tool's own files of the previous run (never another file)."""
        clear_run_files(self.folder, allocators)

    def finished(self) -> set[str]:
        """Allocators whose results are on disk (an outcome in WITH_DATA and its timeseries file):
        what `resume` does not fly again."""
        return finished_allocators(self.folder, self.manifest)

    def _write_metrics(self) -> None:
        atomic_write(self.folder / "metrics.csv", lambda p: self.metrics.to_csv(p, index=False))

    def _write_manifest(self) -> None:
        atomic_write_text(self.folder / "manifest.json", json.dumps(self.manifest, indent=2, default=str) + "\n")

    def add(self, run) -> None:
        """Store one allocator's timeseries, metrics and outcome (with its failed steps and the
        reason of the first)."""
        write_timeseries(self.folder / "timeseries" / f"{file_stem(run.allocator)}.parquet", run.timeseries)
        k = len(run.metrics)
        rows = pd.DataFrame(
            {
                "scenario": [self.scenario.name] * k,
                "allocator": [run.allocator] * k,
                "metric": list(run.metrics),
                "value": list(run.metrics.values()),
                "unit": [UNITS.get(m, "") for m in run.metrics],
            }
            if k
            else []
        )
        if self.defer:  # merged once (_merge_pending): the same rows, in the same order
            self._pending.pop(run.allocator, None)
            self._pending[run.allocator] = rows
        else:
            keep = self.metrics[self.metrics["allocator"] != run.allocator]
            self.metrics = rows if keep.empty else pd.concat([keep, rows], ignore_index=True)
            self._write_metrics()
        self.manifest["allocators"][run.allocator] = {
            "outcome": run.status,
            "message": run.message,
            "failed_steps": run.failed_steps,
            "first_error": run.first_error,
            "setup_time_s": run.setup_time_s,
            "steps": len(run.timeseries),
            **run.info,
        }
        if not self.defer:
            self._write_manifest()

    def add_failure(self, allocator: str, outcome: str, message: str) -> None:
        """Record an allocator that produced no run (could not be built, crashed, timed out)."""
        self.manifest["allocators"][allocator] = {
            "outcome": outcome,
            "message": message,
            "failed_steps": 0,
            "first_error": "",
        }
        if not self.defer:
            self._write_manifest()

    def _merge_pending(self) -> None:
        """The deferred allocators' rows into self.metrics: each allocator's old rows dropped, its new
        ones appended in the order of its last add (what add does at once without `defer`)."""
        if not self._pending:
            return
        keep = self.metrics[~self.metrics["allocator"].isin(list(self._pending))]
        parts = ([] if keep.empty else [keep]) + list(self._pending.values())
        self._pending = {}
        self.metrics = parts[0] if len(parts) == 1 else pd.concat(parts, ignore_index=True)

    def close(self, complete: bool, order: list[str] | None = None) -> None:
        """Mark the run complete (or not). `order`: list the allocators in the manifest and
        metrics.csv in this order (parallel flights finish in any order); others keep theirs."""
        self._merge_pending()
        if order is not None:
            rank = {n: i for i, n in enumerate(order)}
            allocs = self.manifest["allocators"]
            self.manifest["allocators"] = dict(sorted(allocs.items(), key=lambda kv: rank.get(kv[0], len(rank))))
            if not self.metrics.empty:
                sorted_metrics = self.metrics.sort_values(
                    "allocator",
                    key=lambda col: col.map(lambda a: rank.get(a, len(rank))),
                    kind="stable",
                    ignore_index=True,
                )
                if not sorted_metrics.equals(self.metrics):
                    self.metrics = sorted_metrics
                    if not self.defer:
                        self._write_metrics()
        if self.defer and not self.metrics.empty:
            self._write_metrics()
        self.manifest["complete"] = complete
        self._write_manifest()
        self._lock.close()


def finished_allocators(folder: Path, manifest: dict[str, Any]) -> set[str]:
    """The allocators of `manifest` whose results are in `folder`: an outcome in WITH_DATA and its
    timeseries file."""
    return {
        n
        for n, a in manifest.get("allocators", {}).items()
        if a.get("outcome") in WITH_DATA and (Path(folder) / "timeseries" / f"{file_stem(n)}.parquet").exists()
    }


def _json_type(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", type(None): "null", bool: "a boolean"}.get(
        type(value), "a number"
    )


def read_manifest(folder: Path) -> dict[str, Any]:
    """The manifest of a results folder: a JSON object whose `allocators` is an object of one object
    per allocator (what every reader relies on); anything else raises ResultsError naming the key."""
    path = Path(folder) / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultsError(f"{folder}: not a results folder (no manifest.json)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None
    if not isinstance(manifest, dict):
        raise ResultsError(f"{path}: expected a JSON object, got {_json_type(manifest)}")
    allocators = manifest.get("allocators")
    if not isinstance(allocators, dict):
        why = "is missing" if "allocators" not in manifest else f"must be an object, got {_json_type(allocators)}"
        raise ResultsError(f"{path}: allocators {why}")
    for name, entry in allocators.items():
        if not isinstance(entry, dict):
            raise ResultsError(f"{path}: allocators[{name!r}] must be an object, got {_json_type(entry)}")
    return manifest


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
    values = pd.to_numeric(df["value"], errors="coerce")
    bad = values.isna() & df["value"].notna()  # an empty cell is NaN (a metric without a value)
    if bad.any():
        i = int(bad.to_numpy().argmax())
        raise ResultsError(
            f"{path}: line {i + 2}: value {df['value'].iloc[i]!r} of {df['metric'].iloc[i]!r} "
            f"for {df['allocator'].iloc[i]!r} is not a number"
        )
    df["value"] = values.astype(float)
    return df


_NA_TEXT = frozenset(["", "NA", "N/A", "n/a", "NaN", "nan", "-NaN", "-nan", "null", "NULL", "#N/A", "<NA>", "None"])


def metric_values(folder: Path) -> dict[str, dict[str, float]]:
    """{allocator: {metric: value}} of a folder's metrics.csv, in file order (a repeated metric: the last
    value): read_metrics' values (an empty cell or pandas' NA spellings are NaN) with the stdlib csv
    reader, ~5x faster than building the frame (a sweep's summary reads one file per cell).
    ResultsError as read_metrics for a missing or unreadable file, a missing column or a value that
    is not a number."""
    import csv

    path = Path(folder) / "metrics.csv"
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = list(reader)
    except FileNotFoundError:
        raise ResultsError(f"{folder}: missing metrics.csv") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None
    if header is None:
        raise ResultsError(f"{path}: cannot read: no columns")
    missing = set(METRICS_COLUMNS) - set(header)
    if missing:
        raise ResultsError(f"{path}: missing columns {', '.join(sorted(missing))}")
    ia, im, iv = header.index("allocator"), header.index("metric"), header.index("value")
    out: dict[str, dict[str, float]] = {}
    for line, row in enumerate(rows, start=2):
        if not row:
            continue
        text = row[iv] if iv < len(row) else ""
        try:
            value = math.nan if text.strip() in _NA_TEXT else float(text)
        except ValueError:
            raise ResultsError(
                f"{path}: line {line}: value {text!r} of {row[im]!r} for {row[ia]!r} is not a number"
            ) from None
        out.setdefault(row[ia], {})[row[im]] = value
    return out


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

    from ..model.scenario import PlausibilityWarning, parse_scenario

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
