"""The CI regression gate (`allocbench check`): results against a committed baseline.

check(results, baseline, tolerances, allow_scenario_change) -> CheckReport
rerun_baseline(baseline, out_dir)      re-fly the baseline's scenarios with its allocators -> run folders
confirm_timing(report, baseline, out)  re-fly allocators with a timing regression; a regression must show every try
update_baseline(results, baseline)     install results as the new baseline -> BaselineUpdate (what changed)
load_tolerances(path)                  the packaged defaults (tolerances.toml) merged with a TOML override

Inputs are DESIGN §8 results folders; a folder without manifest.json whose sub-folders are results
folders stands for all of them. Result runs are paired with baseline runs by scenario name
(manifest `scenario_name`); then every (scenario, allocator, metric) present in both is compared:

- accuracy metrics (tracking, wrench error, energy, variation, saturation, failed steps, optimality,
  iterations): deterministic given the scenario and the solver versions. Regression when
  new - baseline > max(rel * |baseline|, abs); a finite baseline becoming NaN is a regression.
- timing metrics (solve_time_*_us): never absolute. r = time_us * 1000 / calibration_ns of the same
  run (DESIGN §6; a calibration recorded per allocator, `allocators.<name>.calibration_ns`, is
  preferred when both runs have one); regression when r_new > factor * r_baseline. Only
  `gate = true` metrics (by default the median, solve_time_p50_us) fail the check; the others are
  reported as warnings. After a re-fly, confirm_timing re-flies allocators with a timing
  regression and keeps the best try (noise only makes runs look slower).
- outcomes: an allocator that completed in the baseline and is missing, failed or diverged in the
  results is a regression. With only_present, baseline allocators (and scenarios) absent from the
  results are skipped instead, and a note names them.

Every metric is lower-is-better (compare.DIRECTION); a change beyond the limit in the good
direction is an improvement, reported, never failing. Unusable input (a missing file, a metric
file missing, a different scenario sha256 without allow_scenario_change, a baseline scenario with
no result, an invalid tolerances file) raises ResultsError.

The library never prints; rich_report / markdown_report render a CheckReport.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from ..analysis.compare import _expand, fmt_number, markdown_table, pretty_unit
from ..sim.metrics import UNITS, direction
from ..results import WITH_DATA, ResultsError, read_manifest, read_metrics

TOLERANCES_FILE = "tolerances.toml"
GROUPS = ("accuracy", "timing", "not_compared")
ACCURACY_KEYS = ("rel", "abs", "gate")
TIMING_KEYS = ("factor", "gate")

# Finding.status values
REGRESSION, WARNING, IMPROVEMENT, OK, NEW = "regression", "warning", "improvement", "ok", "new"


class ToleranceError(ResultsError):
    """An invalid tolerances file; the message has one line per problem."""


def is_timing(metric: str) -> bool:
    return metric.startswith("solve_time_") and metric.endswith("_us")


# --------------------------------------------------------------------------------------------
# tolerances

@dataclass(frozen=True)
class AccuracyTolerance:
    """new - baseline > max(rel * |baseline|, abs) is a regression (`gate`: it fails the check)."""

    rel: float
    abs: float
    gate: bool = True

    def limit(self, baseline: float) -> float:
        return max(self.rel * abs(baseline), self.abs)


@dataclass(frozen=True)
class TimingTolerance:
    """r_new > factor * r_baseline is a regression, r = time / calibration of the same run."""

    factor: float
    gate: bool = False


@dataclass(frozen=True)
class Tolerances:
    accuracy: dict[str, AccuracyTolerance]
    timing: dict[str, TimingTolerance]
    not_compared: dict[str, str]
    sources: tuple[str, ...] = ()

    def group(self, metric: str) -> str | None:
        for name in GROUPS:
            if metric in getattr(self, name):
                return name
        return None


def _check_number(value: Any, where: str, problems: list[str], minimum: float = 0.0) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append(f"{where}: expected a finite number, got {value!r}")
        return None
    if value < minimum:
        problems.append(f"{where}: must be >= {minimum:g}, got {value!r}")
        return None
    return float(value)


def _merge(base: Tolerances | None, data: dict[str, Any], source: str) -> Tolerances:
    """`base` with the groups of one parsed TOML file applied; every problem listed at once."""
    problems: list[str] = []
    accuracy = dict(base.accuracy) if base else {}
    timing = dict(base.timing) if base else {}
    not_compared = dict(base.not_compared) if base else {}
    timing_metrics = [m for m in UNITS if is_timing(m)]
    accuracy_metrics = [m for m in UNITS if not is_timing(m)]

    for group in data:
        if group not in GROUPS:
            problems.append(f"unknown group [{group}]; valid: {', '.join(GROUPS)}")
        elif not isinstance(data[group], dict):
            problems.append(f"[{group}]: expected a table")

    def table(group: str) -> dict[str, Any]:
        t = data.get(group, {})
        return t if isinstance(t, dict) else {}

    def usable(group: str, metric: str, entry: Any, known, other, other_hint: str, example: str, keys) -> bool:
        """Record the problems of one [group] entry's name, type and keys; False if it cannot be read."""
        where = f"{group}.{metric}"
        if metric not in known:
            hint = other_hint if metric in other else ""
            problems.append(f"{where}: unknown {group} metric{hint}; valid: {', '.join(known)}")
            return False
        if not isinstance(entry, dict):
            problems.append(f"{where}: expected a table like {example}")
            return False
        bad = [k for k in entry if k not in keys]
        if bad:
            problems.append(f"{where}: unknown key{'s' if len(bad) > 1 else ''} {', '.join(bad)}; "
                            f"valid: {', '.join(keys)}")
        return True

    for metric, entry in table("accuracy").items():
        where = f"accuracy.{metric}"
        if not usable("accuracy", metric, entry, accuracy_metrics, timing_metrics,
                      " (a timing metric: put it in [timing])", "{ rel = 1e-4, abs = 1e-6 }", ACCURACY_KEYS):
            continue
        old = accuracy.get(metric)
        rel = _check_number(entry["rel"], f"{where}.rel", problems) if "rel" in entry else (old.rel if old else None)
        ab = _check_number(entry["abs"], f"{where}.abs", problems) if "abs" in entry else (old.abs if old else None)
        gate = entry.get("gate", old.gate if old else True)
        if not isinstance(gate, bool):
            problems.append(f"{where}.gate: expected true or false, got {gate!r}")
            continue
        missing = [k for k, v in (("rel", rel), ("abs", ab)) if v is None and k not in entry]
        if missing:
            problems.append(f"{where}: missing {', '.join(missing)} (no default to merge with)")
        if rel is None or ab is None:
            continue
        accuracy[metric] = AccuracyTolerance(rel, ab, gate)
        timing.pop(metric, None)
        not_compared.pop(metric, None)

    for metric, entry in table("timing").items():
        where = f"timing.{metric}"
        if not usable("timing", metric, entry, timing_metrics, accuracy_metrics,
                      " (not a solve time: put it in [accuracy])", "{ factor = 2.0, gate = true }", TIMING_KEYS):
            continue
        old = timing.get(metric)
        factor = (_check_number(entry["factor"], f"{where}.factor", problems, minimum=1.0) if "factor" in entry
                  else (old.factor if old else None))
        gate = entry.get("gate", old.gate if old else False)
        if not isinstance(gate, bool):
            problems.append(f"{where}.gate: expected true or false, got {gate!r}")
            continue
        if factor is None:
            if "factor" not in entry:
                problems.append(f"{where}: missing factor (no default to merge with)")
            continue
        timing[metric] = TimingTolerance(factor, gate)
        accuracy.pop(metric, None)
        not_compared.pop(metric, None)

    for metric, reason in table("not_compared").items():
        where = f"not_compared.{metric}"
        if metric not in UNITS:
            problems.append(f"{where}: unknown metric; valid: {', '.join(UNITS)}")
            continue
        if not isinstance(reason, str):
            problems.append(f"{where}: expected a string (the reason), got {reason!r}")
            continue
        not_compared[metric] = reason
        accuracy.pop(metric, None)
        timing.pop(metric, None)

    if problems:
        raise ToleranceError("\n".join(f"{source}: {p}" for p in problems))
    sources = (base.sources if base else ()) + (source,)
    return Tolerances(accuracy, timing, not_compared, sources)


def parse_tolerances(text: str, source: str = "<tolerances>", base: Tolerances | None = None) -> Tolerances:
    """Parse TOML tolerance text; merged into `base` (None: the file must define every entry it uses)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ToleranceError(f"{source}: TOML syntax error: {exc}") from None
    return _merge(base, data, source)


def default_tolerances() -> Tolerances:
    """The packaged defaults (src/allocbench/tolerances.toml)."""
    text = resources.files("allocbench.check").joinpath(TOLERANCES_FILE).read_text(encoding="utf-8")
    return parse_tolerances(text, f"allocbench/{TOLERANCES_FILE}")


def load_tolerances(path: Path | str | None = None) -> Tolerances:
    """The defaults, with the overrides of the TOML file at `path` (if given) merged in."""
    tol = default_tolerances()
    if path is None:
        return tol
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ToleranceError(f"{path}: cannot read tolerances: {exc.strerror or exc}") from None
    return parse_tolerances(text, str(path), base=tol)


# --------------------------------------------------------------------------------------------
# loading runs

@dataclass
class RunData:
    """What check reads of one results folder (manifest.json + metrics.csv)."""

    folder: Path
    scenario: str
    sha256: str
    calibration_ns: float | None
    complete: bool
    allocators: dict[str, dict[str, Any]]               # manifest entries
    metrics: dict[str, dict[str, float]]                # allocator -> metric -> value
    units: dict[str, str]
    versions: dict[str, Any]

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
        df = read_metrics(folder)          # ResultsError when missing: an allocator finished, so it must be there
        others = sorted(set(df["scenario"].astype(str)) - {scenario})
        if others:
            raise ResultsError(f"{folder}/metrics.csv: rows of scenario {', '.join(others)}, but manifest.json "
                               f"says {scenario!r}")
        dup = df.duplicated(["allocator", "metric"])
        if dup.any():
            a, m = df.loc[dup, ["allocator", "metric"]].iloc[0]
            raise ResultsError(f"{folder}/metrics.csv: more than one value of {m} for {a}")
        for rec in df.itertuples(index=False):
            try:
                value = float(rec.value)
            except (TypeError, ValueError):
                raise ResultsError(f"{folder}/metrics.csv: {rec.allocator} {rec.metric}: not a number: "
                                   f"{rec.value!r}") from None
            metrics.setdefault(str(rec.allocator), {})[str(rec.metric)] = value
            if isinstance(rec.unit, str):
                units.setdefault(str(rec.metric), rec.unit)
    absent = [a for a in with_metrics if a not in metrics]
    if absent:
        raise ResultsError(f"{folder}/metrics.csv: no metrics of {', '.join(absent)} (manifest.json says they "
                           f"finished)")
    return RunData(folder, scenario, str(manifest["scenario_sha256"]), cal, bool(manifest.get("complete", False)),
                   allocators, metrics, units, dict(manifest.get("versions") or {}))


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
                raise ResultsError(f"{what}: scenario {run.scenario!r} appears twice ({runs[run.scenario].folder} "
                                   f"and {folder}); give one run per scenario")
            runs[run.scenario] = run
    return runs


# --------------------------------------------------------------------------------------------
# comparison

@dataclass(frozen=True)
class Finding:
    """One compared (scenario, allocator, metric).

    kind: "accuracy" | "timing" | "outcome". For accuracy, `change` is new - baseline (in the
    metric's unit) and `limit` the allowed increase. For timing, `baseline`/`new` are solve times
    in µs, `baseline_ratio`/`new_ratio` the same divided by the run's calibration, `change` is
    new_ratio / baseline_ratio and `limit` the allowed factor. For outcomes, `baseline`/`new` are
    outcome strings. status: regression | warning (beyond the limit, not gating) | improvement | ok | new.
    """

    scenario: str
    allocator: str
    metric: str
    kind: str
    status: str
    baseline: float | str | None
    new: float | str | None
    change: float = math.nan
    limit: float = math.nan
    unit: str = ""
    baseline_ratio: float = math.nan
    new_ratio: float = math.nan
    gate: bool = True
    message: str = ""
    baseline_calibration_ns: float = math.nan
    new_calibration_ns: float = math.nan
    tries: tuple[float, ...] = ()            # timing: the change of every try (confirm_timing)

    @property
    def relative_change(self) -> float:
        """(new - baseline) / |baseline| for accuracy findings (NaN when undefined)."""
        if self.kind != "accuracy" or not isinstance(self.baseline, float) or not isinstance(self.new, float):
            return math.nan
        if self.baseline == 0 or not math.isfinite(self.baseline):
            return math.nan
        return (self.new - self.baseline) / abs(self.baseline)

    @property
    def changed(self) -> bool:
        """The value moved at all (accuracy: not bit-identical; timing: the ratio changed; outcome: differs)."""
        if self.kind == "outcome":
            return self.baseline != self.new
        if self.kind == "timing":
            return not (self.change == 1.0 or (math.isnan(self.change) and self.status == OK))
        b, n = self.baseline, self.new
        both_nan = isinstance(b, float) and isinstance(n, float) and math.isnan(b) and math.isnan(n)
        return not (both_nan or b == n)


@dataclass
class RunPair:
    scenario: str
    baseline: Path
    result: Path


@dataclass
class CheckReport:
    findings: list[Finding] = field(default_factory=list)
    pairs: list[RunPair] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    tolerances: Tolerances | None = None

    def with_status(self, *status: str) -> list[Finding]:
        return [f for f in self.findings if f.status in status]

    @property
    def regressions(self) -> list[Finding]:
        return self.with_status(REGRESSION)

    @property
    def warnings(self) -> list[Finding]:
        return self.with_status(WARNING)

    @property
    def improvements(self) -> list[Finding]:
        return self.with_status(IMPROVEMENT)

    @property
    def ok(self) -> bool:
        return not self.regressions

    @property
    def exit_code(self) -> int:
        return 0 if self.ok else 1

    def summary(self) -> str:
        n_pairs = len(self.pairs)
        allocs = len({(f.scenario, f.allocator) for f in self.findings})
        values = sum(1 for f in self.findings if f.kind != "outcome")
        head = (f"{n_pairs} scenario{'s' if n_pairs != 1 else ''}, {allocs} allocator run{'s' if allocs != 1 else ''}, "
                f"{values} values compared: ")
        parts = [f"{len(self.regressions)} regression{'s' if len(self.regressions) != 1 else ''}",
                 f"{len(self.warnings)} non-gating warning{'s' if len(self.warnings) != 1 else ''}",
                 f"{len(self.improvements)} improvement{'s' if len(self.improvements) != 1 else ''}"]
        return head + ", ".join(parts) + (" — FAILED" if self.regressions else " — all hold")


def _nan(x: float) -> bool:
    return isinstance(x, float) and math.isnan(x)


def compare_accuracy(scenario: str, allocator: str, metric: str, b: float, n: float, tol: AccuracyTolerance,
                     unit: str = "") -> Finding:
    """One accuracy value against its baseline (module docstring)."""
    sign = -1.0 if direction(metric) == "higher" else 1.0
    limit = tol.limit(b) if math.isfinite(b) else math.inf
    worse = REGRESSION if tol.gate else WARNING
    common = dict(scenario=scenario, allocator=allocator, metric=metric, kind="accuracy", baseline=b, new=n,
                  limit=limit, unit=unit, gate=tol.gate)
    if (_nan(b) and _nan(n)) or b == n:
        return Finding(status=OK, change=0.0 if b == n else math.nan, **common)
    if _nan(b):
        return Finding(status=NEW, message="no baseline value", **common)
    if _nan(n):
        return Finding(status=worse, message="became NaN", **common)
    delta = n - b                              # inf - finite is inf; inf == inf was handled above
    if sign * delta > limit:
        return Finding(status=worse, change=delta, **common)
    if -sign * delta > limit:
        return Finding(status=IMPROVEMENT, change=delta, **common)
    return Finding(status=OK, change=delta, **common)


def compare_timing(scenario: str, allocator: str, metric: str, b: float, n: float, cal_b: float, cal_n: float,
                   tol: TimingTolerance, unit: str = "us") -> Finding:
    """One solve-time value as a ratio to its run's calibration against the baseline's ratio."""
    rb, rn = b * 1e3 / cal_b, n * 1e3 / cal_n
    worse = REGRESSION if tol.gate else WARNING
    common = dict(scenario=scenario, allocator=allocator, metric=metric, kind="timing", baseline=b, new=n,
                  limit=tol.factor, unit=unit, baseline_ratio=rb, new_ratio=rn, gate=tol.gate,
                  baseline_calibration_ns=cal_b, new_calibration_ns=cal_n)
    if _nan(rb) and _nan(rn):
        return Finding(status=OK, **common)
    if _nan(rb):
        return Finding(status=NEW, message="no baseline value", **common)
    if _nan(rn):
        return Finding(status=worse, message="became NaN", **common)
    if rb <= 0:
        change = 1.0 if rn <= 0 else math.inf
    else:
        change = rn / rb
    if change > tol.factor:
        return Finding(status=worse, change=change, **common)
    if change < 1.0 / tol.factor:
        return Finding(status=IMPROVEMENT, change=change, **common)
    return Finding(status=OK, change=change, **common)


def _calibration(run: RunData) -> float:
    cal = run.calibration_ns
    if cal is None or not math.isfinite(cal) or cal <= 0:
        raise ResultsError(f"{run.folder}/manifest.json: no usable calibration_ns ({cal!r}); solve times cannot be "
                           f"compared without it")
    return cal


def _allocator_calibration(b: dict[str, Any], n: dict[str, Any], run_b: float, run_n: float) -> tuple[float, float]:
    """A calibration measured next to this allocator's run (manifest `allocators.<name>.calibration_ns`)
    when both runs have one, else the run's."""
    try:
        cb, cn = float(b["calibration_ns"]), float(n["calibration_ns"])
    except (KeyError, TypeError, ValueError):
        return run_b, run_n
    if math.isfinite(cb) and math.isfinite(cn) and cb > 0 and cn > 0:
        return cb, cn
    return run_b, run_n


def _settings_differ(b: dict[str, Any], n: dict[str, Any]) -> list[str]:
    out = []
    for key in ("tolerance", "options"):
        if key in b and key in n and b[key] != n[key]:
            out.append(f"{key} {b[key]!r} → {n[key]!r}")
    return out


MISSING = "not in the results (--only-present checks just the allocators present)"


def compare_runs(base: RunData, new: RunData, tolerances: Tolerances, *, allow_scenario_change: bool = False,
                 notes: list[str] | None = None, only_present: bool = False) -> list[Finding]:
    """Every (allocator, metric) of one scenario present in both runs, plus the baseline's outcomes
    (only_present: of the baseline allocators the results have)."""
    notes = notes if notes is not None else []
    sc = base.scenario
    if base.sha256 != new.sha256:
        msg = (f"{sc}: the scenario changed (sha256 {base.sha256[:12]}… in {base.folder}, {new.sha256[:12]}… in "
               f"{new.folder})")
        if not allow_scenario_change:
            raise ResultsError(msg + "; compare runs of the same scenario file, or pass --allow-scenario-change")
        notes.append(msg + "; compared anyway (--allow-scenario-change)")
    changed_versions = [f"{k} {base.versions[k]} → {new.versions.get(k)}" for k in base.versions
                        if k in new.versions and base.versions[k] != new.versions[k]]
    if changed_versions:
        notes.append(f"{sc}: versions differ from the baseline: {', '.join(changed_versions)}")
    if not new.complete:
        notes.append(f"{sc}: {new.folder} is an incomplete run (interrupted); missing allocators count as regressions")
    findings: list[Finding] = []
    needs_cal = any(is_timing(m) for ms in base.metrics.values() for m in ms if m in tolerances.timing)
    run_cal_b = _calibration(base) if needs_cal else math.nan
    run_cal_n = _calibration(new) if needs_cal else math.nan

    skipped = [a for a in base.allocators if a not in new.allocators] if only_present else []
    if skipped:
        notes.append(f"{sc}: skipped (not in the results, --only-present): {', '.join(skipped)}")
    for alloc, entry in base.allocators.items():
        if alloc in skipped:
            continue
        b_out, n_out = base.outcome(alloc), new.outcome(alloc)
        if b_out == "completed" and n_out != "completed":
            message = str(new.allocators.get(alloc, {}).get("message", "")) if n_out != "missing" else MISSING
            findings.append(Finding(sc, alloc, "outcome", "outcome", REGRESSION, b_out, n_out, message=message))
            continue
        if b_out != "completed":
            status = IMPROVEMENT if n_out == "completed" else OK
            findings.append(Finding(sc, alloc, "outcome", "outcome", status, b_out, n_out,
                                    message=str(entry.get("message", ""))))
            if n_out != "completed":
                notes.append(f"{sc}: {alloc} was {b_out} in the baseline and is {n_out} now; metrics not compared")
            else:
                notes.append(f"{sc}: {alloc} was {b_out} in the baseline and completed now; metrics not compared")
            continue
        findings.append(Finding(sc, alloc, "outcome", "outcome", OK, b_out, n_out))
        diff = _settings_differ(entry, new.allocators.get(alloc, {}))
        if diff:
            msg = f"{sc}: {alloc} ran with different settings ({'; '.join(diff)})"
            if not allow_scenario_change:
                raise ResultsError(msg + "; pass --allow-scenario-change to compare anyway")
            notes.append(msg + "; compared anyway")
        bm, nm = base.metrics.get(alloc, {}), new.metrics.get(alloc, {})
        cal_b, cal_n = _allocator_calibration(entry, new.allocators.get(alloc, {}), run_cal_b, run_cal_n)
        for metric, b in bm.items():
            unit = base.units.get(metric) or UNITS.get(metric, "")
            group = tolerances.group(metric)
            if group is None or group == "not_compared":
                continue
            if metric not in nm:
                gate = (tolerances.accuracy[metric].gate if group == "accuracy" else tolerances.timing[metric].gate)
                findings.append(Finding(sc, alloc, metric, group, REGRESSION if gate else WARNING, b, None,
                                        unit=unit, gate=gate, message="missing from the results"))
                continue
            n = nm[metric]
            if group == "accuracy":
                findings.append(compare_accuracy(sc, alloc, metric, b, n, tolerances.accuracy[metric], unit))
            else:
                findings.append(compare_timing(sc, alloc, metric, b, n, cal_b, cal_n, tolerances.timing[metric], unit))
        extra = sorted(m for m in nm if m not in bm and tolerances.group(m) not in (None, "not_compared"))
        if extra:
            notes.append(f"{sc}: {alloc}: metric{'s' if len(extra) > 1 else ''} {', '.join(extra)} not in the "
                         f"baseline, not compared")
        unknown = sorted(m for m in set(bm) | set(nm) if tolerances.group(m) is None)
        if unknown:
            notes.append(f"{sc}: {alloc}: no tolerance for {', '.join(unknown)}, not compared")
    new_allocs = [a for a in new.allocators if a not in base.allocators]
    if new_allocs:
        notes.append(f"{sc}: not in the baseline, not compared: {', '.join(new_allocs)}")
    return findings


def check(results: Sequence[Path | str], baseline: Path | str, tolerances: Tolerances | Path | str | None = None,
          allow_scenario_change: bool = False, only_present: bool = False) -> CheckReport:
    """Compare result runs with the baseline runs of the same scenarios (module docstring).

    only_present: check just the baseline scenarios and allocators that the results have (the
    others are named in a note); at least one scenario must pair.

    `tolerances`: a Tolerances, a TOML override file merged into the defaults, or None (defaults).
    Raises ResultsError on unusable input; regressions are in the returned report.
    """
    tol = tolerances if isinstance(tolerances, Tolerances) else load_tolerances(tolerances)
    base_runs = load_runs([baseline], "baseline")
    new_runs = load_runs(list(results), "results")
    incomplete = [r.folder for r in base_runs.values() if not r.complete]
    if incomplete:
        raise ResultsError(f"baseline run{'s' if len(incomplete) > 1 else ''} "
                           f"{', '.join(map(str, incomplete))} incomplete (interrupted); remake the baseline")
    missing = [s for s in base_runs if s not in new_runs]
    report = CheckReport(tolerances=tol)
    if missing and only_present and len(missing) < len(base_runs):
        report.notes.append(f"skipped (no results, --only-present): scenario{'s' if len(missing) > 1 else ''} "
                            f"{', '.join(missing)}")
    elif missing:
        raise ResultsError(f"no results for baseline scenario{'s' if len(missing) > 1 else ''} "
                           f"{', '.join(missing)} (results have: {', '.join(new_runs) or 'none'})")
    for sc, base in base_runs.items():
        if sc not in new_runs:
            continue
        new = new_runs[sc]
        report.pairs.append(RunPair(sc, base.folder, new.folder))
        report.findings += compare_runs(base, new, tol, allow_scenario_change=allow_scenario_change,
                                        notes=report.notes, only_present=only_present)
    unpaired = [s for s in new_runs if s not in base_runs]
    if unpaired:
        report.notes.append(f"not in the baseline, not checked: scenario{'s' if len(unpaired) > 1 else ''} "
                            f"{', '.join(unpaired)}")
    return report


# --------------------------------------------------------------------------------------------
# re-flying and updating the baseline

def rerun_baseline(baseline: Path | str, out_dir: Path | str, *, only: dict[str, list[str]] | None = None,
                   command: list[str] | None = None,
                   on_start: Callable[[str, str, int], None] | None = None,
                   on_progress: Callable[[str, str, int, int], None] | None = None,
                   on_done: Callable[[str, Any], None] | None = None, jobs: int = 1) -> list[Path]:
    """Re-fly every baseline run's scenario.toml with the baseline's allocators and tolerance presets.

    Writes one run folder per scenario under `out_dir` (as `allocbench run --out out_dir` would)
    and returns them. `only` = {scenario: [allocators]} re-flies just those; `jobs` allocators fly
    at once (runner.fly). Callbacks: on_start(scenario, allocator, steps),
    on_progress(scenario, allocator, k, steps), on_done(scenario, Outcome).
    """
    from ..results import read_scenario
    from ..execution.runner import fly
    from ..model.scenario import ScenarioError

    folders = _expand(Path(baseline))
    plans = []
    seen: dict[str, Path] = {}
    for folder in folders:
        manifest = read_manifest(folder)
        try:
            scenario = read_scenario(folder)
        except ScenarioError as exc:
            raise ResultsError(f"{folder}/scenario.toml: cannot be flown:\n" + "\n".join(exc.problems)) from None
        if scenario.name in seen:
            raise ResultsError(f"baseline: scenario {scenario.name!r} appears twice ({seen[scenario.name]} and "
                               f"{folder})")
        seen[scenario.name] = folder
        allocators = manifest.get("allocators") or {}
        if not allocators:
            raise ResultsError(f"{folder}/manifest.json: no allocators to re-fly")
        if only is not None:
            if scenario.name not in only:
                continue
            allocators = {a: e for a, e in allocators.items() if a in only[scenario.name]}
        groups: dict[str | None, list[str]] = {}
        for name, entry in allocators.items():
            groups.setdefault(entry.get("tolerance") if isinstance(entry, dict) else None, []).append(name)
        plans.append((scenario, groups))
    out_dir = Path(out_dir)
    written = []
    for scenario, groups in plans:
        result = None
        for i, (tolerance, names) in enumerate(groups.items()):
            result = fly(scenario, names, out_dir, tolerance=tolerance, resume=i > 0, command=command,
                         on_start=(lambda a, steps, s=scenario.name: on_start(s, a, steps)) if on_start else None,
                         on_progress=(lambda a, k, n, s=scenario.name: on_progress(s, a, k, n)) if on_progress
                         else None,
                         on_done=(lambda o, s=scenario.name: on_done(s, o)) if on_done else None, jobs=jobs)
        written.append(result.folder)
    return written


def confirm_timing(report: CheckReport, baseline: Path | str, out_dir: Path | str, *, retries: int = 1,
                   **rerun_kwargs: Any) -> CheckReport:
    """Re-fly the allocators with a gating timing regression, up to `retries` more times each.

    Shared machines are noisy and noise only makes a run look slower: a timing regression fails
    only if it shows on every try; the best try is kept (its message lists every try). Accuracy is
    deterministic and is never retried. Returns the report with those findings replaced.
    """
    out_dir = Path(out_dir)
    for attempt in range(1, retries + 1):
        pending = [f for f in report.findings if f.status == REGRESSION and f.kind == "timing"]
        if not pending:
            break
        only: dict[str, list[str]] = {}
        for f in pending:
            only.setdefault(f.scenario, [])
            if f.allocator not in only[f.scenario]:
                only[f.scenario].append(f.allocator)
        folders = rerun_baseline(baseline, out_dir / f"retry-{attempt}", only=only, **rerun_kwargs)
        retried = {run.scenario: run for run in (load_run(p) for p in folders)}
        tol = report.tolerances or default_tolerances()
        pending_ids = {id(f) for f in pending}
        replaced = []
        for f in report.findings:
            run = retried.get(f.scenario)
            if id(f) not in pending_ids or run is None or run.outcome(f.allocator) != "completed":
                replaced.append(f)
                continue
            value = run.metrics.get(f.allocator, {}).get(f.metric, math.nan)
            entry = run.allocators.get(f.allocator, {})
            cal = _allocator_calibration(entry, entry, _calibration(run), _calibration(run))[1]
            g = compare_timing(f.scenario, f.allocator, f.metric, f.baseline, value, f.baseline_calibration_ns, cal,
                               tol.timing[f.metric], f.unit)
            best = g if g.change < f.change else f
            replaced.append(replace(best, tries=(f.tries or (f.change,)) + (g.change,)))
        report.findings = replaced
    return report


@dataclass
class BaselineUpdate:
    baseline: Path
    written: list[Path]                       # the new baseline run folders
    added: list[str]                          # scenarios new to the baseline
    replaced: list[str]
    kept: list[str]                           # baseline scenarios without new results, left as they were
    diff: CheckReport | None                  # old baseline vs new runs (None for a new baseline)
    added_allocators: list[tuple[str, str]] = field(default_factory=list)

    def changes(self, include_timing_noise: bool = False) -> list[Finding]:
        """What moved: accuracy values that are not bit-identical, outcomes that differ, timing
        beyond its tolerance (or every timing change with include_timing_noise)."""
        if self.diff is None:
            return []
        out = []
        for f in self.diff.findings:
            if not f.changed:
                continue
            if f.kind == "timing" and f.status == OK and not include_timing_noise:
                continue
            out.append(f)
        return out


_RUN_FILES = ("manifest.json", "scenario.toml", "metrics.csv", "report.md", "timeseries", "figures")


def _copy_run(src: Path, dest: Path) -> None:
    """Copy the DESIGN §8 files of a run folder to `dest` (replaced as a whole, via a temporary sibling)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".new"))
    try:
        for name in _RUN_FILES:
            p = src / name
            if p.is_dir():
                shutil.copytree(p, tmp / name, ignore=shutil.ignore_patterns(".*"))
            elif p.is_file():
                shutil.copy2(p, tmp / name)
        tmp.chmod(0o755)
        old = None
        if dest.exists():
            old = dest.with_name(f".{dest.name}.old")
            if old.exists():
                shutil.rmtree(old)
            dest.rename(old)
        tmp.rename(dest)
        if old is not None:
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def update_baseline(results: Sequence[Path | str], baseline: Path | str,
                    tolerances: Tolerances | Path | str | None = None) -> BaselineUpdate:
    """Make the given runs the baseline of their scenarios (on purpose), and say what changed.

    Each result run replaces the baseline run of the same scenario (folder `<baseline>/<scenario>`);
    baseline scenarios without a new run are kept. Result runs must be complete. Returns the
    comparison old → new (a CheckReport whose regressions do not fail anything here).
    """
    tol = tolerances if isinstance(tolerances, Tolerances) else load_tolerances(tolerances)
    baseline = Path(baseline)
    new_runs = load_runs(list(results), "results")
    base_root = baseline.resolve()
    for run in new_runs.values():
        if not run.complete:
            raise ResultsError(f"{run.folder}: incomplete run (interrupted); it cannot become the baseline")
        r = run.folder.resolve()
        if r == base_root or base_root in r.parents:
            raise ResultsError(f"{run.folder}: is inside the baseline {baseline}; give runs made elsewhere")
    old_runs: dict[str, RunData] = {}
    if baseline.exists() and any(baseline.iterdir()):
        old_runs = load_runs([baseline], "baseline")
    diff = None
    added_allocators = []
    if old_runs:
        diff = CheckReport(tolerances=tol)
        for sc, new in new_runs.items():
            if sc in old_runs:
                diff.pairs.append(RunPair(sc, old_runs[sc].folder, new.folder))
                diff.findings += compare_runs(old_runs[sc], new, tol, allow_scenario_change=True, notes=diff.notes)
                added_allocators += [(sc, a) for a in new.allocators if a not in old_runs[sc].allocators]
    written, added, replaced = [], [], []
    for sc, new in new_runs.items():
        dest = baseline / sc
        old = old_runs.get(sc)
        _copy_run(new.folder, dest)
        if old is not None and old.folder.resolve() != dest.resolve():
            shutil.rmtree(old.folder)                 # the same scenario under another folder name
        (replaced if old is not None else added).append(sc)
        written.append(dest)
    kept = [sc for sc in old_runs if sc not in new_runs]
    return BaselineUpdate(baseline, written, added, replaced, kept, diff, added_allocators)


# --------------------------------------------------------------------------------------------
# rendering (rich and markdown; the CLI prints)

STATUS_STYLE = {REGRESSION: "bold red", WARNING: "yellow", IMPROVEMENT: "green", OK: "", NEW: "cyan"}


def _num(x: Any, unit: str = "") -> str:
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    u = pretty_unit(unit)
    s = fmt_number(x)
    return f"{s} {u}" if u and s not in ("–",) else s


def finding_cells(f: Finding) -> dict[str, str]:
    """Display strings: what, baseline, new, change, limit (the same for rich and markdown)."""
    if f.kind == "outcome":
        return {"baseline": str(f.baseline), "new": str(f.new), "change": f.message or "–",
                "limit": "completed" if f.baseline == "completed" else "–"}
    if f.kind == "timing":
        base = f"{_num(f.baseline, f.unit)} ({fmt_number(f.baseline_ratio)} cal)"
        new = f"{_num(f.new, f.unit)} ({fmt_number(f.new_ratio)} cal)" if f.new is not None else "–"
        if f.tries:
            every = "every try" if f.status == REGRESSION else "best of"
            change = f"×{f.change:.2f} vs calibration ({every}: {', '.join(f'×{t:.2f}' for t in f.tries)})"
        elif math.isfinite(f.change):
            change = f"×{f.change:.2f} vs calibration"
        else:
            change = f.message or "–"
        return {"baseline": base, "new": new, "change": change, "limit": f"≤ ×{f.limit:g}"}
    rel = f.relative_change
    if f.message:
        change = f.message
    elif math.isfinite(f.change):
        sign = "+" if f.change > 0 else ""
        if not math.isfinite(rel):
            pct = ""
        elif abs(rel) < 1e-3:
            pct = f" ({rel * 100:+.2g}%)"
        elif abs(rel) < 10:
            pct = f" ({rel:+.1%})"
        else:
            pct = f" (×{1 + rel:.3g})"
        change = f"{sign}{fmt_number(f.change)}{pct}"
    else:
        change = fmt_number(f.change)
    tol = f.limit
    limit = f"≤ +{_num(tol, f.unit)}" if math.isfinite(tol) else "–"
    return {"baseline": _num(f.baseline, f.unit), "new": _num(f.new, f.unit), "change": change, "limit": limit}


COLUMNS = ("scenario", "allocator", "metric", "baseline", "new", "change", "limit")


STATUS_TEXT = {REGRESSION: "regression", WARNING: "warning", IMPROVEMENT: "improvement", OK: "within", NEW: "new"}


def _rows(findings: Sequence[Finding], status: bool = False) -> list[list[str]]:
    rows = []
    for f in findings:
        c = finding_cells(f)
        row = [f.scenario, f.allocator, f.metric, c["baseline"], c["new"], c["change"], c["limit"]]
        rows.append(row + [STATUS_TEXT.get(f.status, f.status)] if status else row)
    return rows


def rich_table(findings: Sequence[Finding], title: str, style: str = "", status: bool = False):
    """A rich Table of findings: scenario, allocator, metric, baseline, new, change, limit (, status)."""
    from rich.table import Table
    from rich.text import Text

    table = Table(title=title, title_justify="left", title_style=style or None)
    for col in COLUMNS + (("status",) if status else ()):
        right = col in ("baseline", "new", "change", "limit")
        table.add_column(col, justify="right" if right else "left", style="bold" if col == "allocator" else None,
                         overflow="fold", no_wrap=not right and col != "change")
    for f, row in zip(findings, _rows(findings, status)):
        if status:
            row[-1] = Text(row[-1], style=STATUS_STYLE.get(f.status, ""))
        table.add_row(*row)
    return table


def report_sections(report: CheckReport, show_all: bool = False) -> list[tuple[str, str, list[Finding]]]:
    """(title, style, findings) of the non-empty sections, most important first."""
    improvements = report.improvements
    if not show_all:          # faster tails on a noisy machine are not news; gating metrics and accuracy are
        improvements = [f for f in improvements if f.gate]
    sections = [
        ("regressions (fail the check)", "bold red", report.regressions),
        ("warnings: beyond the limit on non-gating metrics (do not fail)", "yellow", report.warnings),
        ("improvements (never fail; consider --update-baseline)", "green", improvements),
        ("no baseline value", "cyan", report.with_status(NEW)),
    ]
    if show_all:
        sections.append(("within tolerance", "", report.with_status(OK)))
    return [s for s in sections if s[2]]


def markdown_report(report: CheckReport, show_all: bool = False) -> str:
    """The report as GitHub markdown (for $GITHUB_STEP_SUMMARY or a PR comment)."""
    verdict = "❌ regressions found" if report.regressions else "✅ all hold"
    out = [f"## allocbench check: {verdict}", "", report.summary(), ""]
    for title, _, findings in report_sections(report, show_all):
        out += [f"### {title}", "", markdown_table(list(COLUMNS), _rows(findings))]
    if report.notes:
        out += ["### notes", ""] + [f"- {n}" for n in report.notes] + [""]
    return "\n".join(out)
