"""The comparison itself: a results folder against the baseline, one Finding per compared value.

Result runs are paired with baseline runs by scenario name; then every (scenario, allocator, metric)
present in both is compared:

- accuracy metrics (tracking, wrench error, energy, variation, saturation, failed steps, optimality,
  iterations): deterministic given the scenario and the solver versions. Regression when the change
  in the metric's worse direction (`sim.metrics.direction`) exceeds max(rel * |baseline|, abs); a
  finite baseline becoming NaN is a regression. A change beyond the limit in the better direction is
  an improvement, reported, never failing. A metric with no better direction ("neither") that moves
  beyond the limit either way is a regression: a deterministic value changed.
- timing metrics (solve_time_*_us): never absolute, since absolute times are noisy across machines.
  r = time_us * 1000 / calibration_ns of the same run (a fixed calibration kernel measured in the
  same process; a calibration recorded per allocator, `allocators.<name>.calibration_ns`, is
  preferred when both runs have one); regression when r_new > factor * r_baseline. Only
  `gate = true` metrics (by default the median, solve_time_p50_us) fail the check; the others are
  reported as warnings. Across CPU models (manifest `cpu_model` of both runs known and different)
  no timing metric gates: the ratio to the calibration kernel does not carry from one CPU model to
  another (measured: qpalm at the same solve time on an AMD EPYC and an Intel Xeon, while the numpy
  calibration kernel ran 2-3x faster on the Xeon, so the ratio grew 3.5x; docs/ci.md); a note says so.
- outcomes: an allocator that completed in the baseline and is missing, failed or diverged in the
  results is a regression. With only_present, baseline allocators (and scenarios) absent from the
  results are skipped instead, and a note names them.

Unusable input raises ResultsError, never a pass: a different scenario sha256 without
allow_scenario_change, a baseline scenario with no result, a result scenario or allocator with no
baseline run, a baseline that cannot bound a result (_pair_problems), a check that compares no value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

from ..results import ResultsError
from ..results.outcomes import MISSING as NO_ENTRY
from ..sim.metrics import UNITS, direction
from .runs import RunData, load_runs
from .tolerances import AccuracyTolerance, TimingTolerance, Tolerances, is_timing, load_tolerances

__all__ = [
    "IMPROVEMENT",
    "MISSING",
    "NEW",
    "OK",
    "REGRESSION",
    "WARNING",
    "CheckReport",
    "Finding",
    "RunPair",
    "check",
    "compare_accuracy",
    "compare_runs",
    "compare_timing",
]

# Finding.status values
REGRESSION, WARNING, IMPROVEMENT, OK, NEW = "regression", "warning", "improvement", "ok", "new"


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
    tries: tuple[float, ...] = ()  # timing: the change of every try (confirm_timing)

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
        head = (
            f"{n_pairs} scenario{'s' if n_pairs != 1 else ''}, {allocs} allocator run{'s' if allocs != 1 else ''}, "
            f"{values} values compared: "
        )
        parts = [
            f"{len(self.regressions)} regression{'s' if len(self.regressions) != 1 else ''}",
            f"{len(self.warnings)} non-gating warning{'s' if len(self.warnings) != 1 else ''}",
            f"{len(self.improvements)} improvement{'s' if len(self.improvements) != 1 else ''}",
        ]
        return head + ", ".join(parts) + (" — FAILED" if self.regressions else " — all hold")


def _nan(x: float) -> bool:
    return isinstance(x, float) and math.isnan(x)


def compare_accuracy(
    scenario: str, allocator: str, metric: str, b: float, n: float, tol: AccuracyTolerance, unit: str = ""
) -> Finding:
    """One accuracy value against its baseline (module docstring)."""
    better = direction(metric)
    limit = tol.limit(b) if math.isfinite(b) else math.inf
    worse = REGRESSION if tol.gate else WARNING
    finding = partial(
        Finding,
        scenario=scenario,
        allocator=allocator,
        metric=metric,
        kind="accuracy",
        baseline=b,
        new=n,
        limit=limit,
        unit=unit,
        gate=tol.gate,
    )
    if (_nan(b) and _nan(n)) or b == n:
        return finding(status=OK, change=0.0 if b == n else math.nan)
    if _nan(b):
        return finding(status=NEW, message="no baseline value")
    if _nan(n):
        return finding(status=worse, message="became NaN")
    delta = n - b  # inf - finite is inf; inf == inf was handled above
    toward_worse = -delta if better == "higher" else delta
    if toward_worse > limit or (better == "neither" and abs(delta) > limit):
        return finding(status=worse, change=delta)
    if -toward_worse > limit:
        return finding(status=IMPROVEMENT, change=delta)
    return finding(status=OK, change=delta)


def compare_timing(
    scenario: str,
    allocator: str,
    metric: str,
    b: float,
    n: float,
    cal_b: float,
    cal_n: float,
    tol: TimingTolerance,
    unit: str = "us",
) -> Finding:
    """One solve-time value as a ratio to its run's calibration against the baseline's ratio."""
    rb, rn = b * 1e3 / cal_b, n * 1e3 / cal_n
    worse = REGRESSION if tol.gate else WARNING
    finding = partial(
        Finding,
        scenario=scenario,
        allocator=allocator,
        metric=metric,
        kind="timing",
        baseline=b,
        new=n,
        limit=tol.factor,
        unit=unit,
        baseline_ratio=rb,
        new_ratio=rn,
        gate=tol.gate,
        baseline_calibration_ns=cal_b,
        new_calibration_ns=cal_n,
    )
    if _nan(rb) and _nan(rn):
        return finding(status=OK)
    if _nan(rb):
        return finding(status=NEW, message="no baseline value")
    if _nan(rn):
        return finding(status=worse, message="became NaN")
    if rb <= 0:
        change = 1.0 if rn <= 0 else math.inf
    else:
        change = rn / rb
    if change > tol.factor:
        return finding(status=worse, change=change)
    if change < 1.0 / tol.factor:
        return finding(status=IMPROVEMENT, change=change)
    return finding(status=OK, change=change)


def _calibration(run: RunData) -> float:
    cal = run.calibration_ns
    if cal is None or not math.isfinite(cal) or cal <= 0:
        raise ResultsError(
            f"{run.folder}/manifest.json: no usable calibration_ns ({cal!r}); solve times cannot be compared without it"
        )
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


def _timing_not_gated(tolerances: Tolerances) -> Tolerances:
    """The same tolerances with every timing metric reported, none gating."""
    timing = {m: replace(t, gate=False) for m, t in tolerances.timing.items()}
    return replace(tolerances, timing=timing)


def _settings_differ(b: dict[str, Any], n: dict[str, Any]) -> list[str]:
    out = []
    for key in ("tolerance", "options"):
        if key in b and key in n and b[key] != n[key]:
            out.append(f"{key} {b[key]!r} → {n[key]!r}")
    return out


MISSING = "not in the results (--only-present checks just the allocators present)"


def _run_notes(base: RunData, new: RunData, allow_scenario_change: bool, notes: list[str]) -> None:
    """Refuse (or note) a changed scenario file; note changed versions and an incomplete run."""
    sc = base.scenario
    if base.sha256 != new.sha256:
        msg = (
            f"{sc}: the scenario changed (sha256 {base.sha256[:12]}… in {base.folder}, {new.sha256[:12]}… in "
            f"{new.folder})"
        )
        if not allow_scenario_change:
            raise ResultsError(msg + "; compare runs of the same scenario file, or pass --allow-scenario-change")
        notes.append(msg + "; compared anyway (--allow-scenario-change)")
    changed_versions = [
        f"{k} {base.versions[k]} → {new.versions.get(k)}"
        for k in base.versions
        if k in new.versions and base.versions[k] != new.versions[k]
    ]
    if changed_versions:
        notes.append(f"{sc}: versions differ from the baseline: {', '.join(changed_versions)}")
    if not new.complete:
        notes.append(f"{sc}: {new.folder} is an incomplete run (interrupted); missing allocators count as regressions")


def _compare_metrics(
    base: RunData,
    new: RunData,
    alloc: str,
    tolerances: Tolerances,
    cal_b: float,
    cal_n: float,
    notes: list[str],
    new_metrics: dict[tuple[str, ...], list[str]],
) -> list[Finding]:
    """The metric findings of one allocator that completed in both runs; the metrics the results have and the
    baseline has not go to `new_metrics` ({metric names: allocators}), one note per set for the scenario."""
    sc = base.scenario
    findings = []
    bm, nm = base.metrics.get(alloc, {}), new.metrics.get(alloc, {})
    for metric, b in bm.items():
        unit = base.units.get(metric) or UNITS.get(metric, "")
        group = tolerances.group(metric)
        if group is None or group == "not_compared":
            continue
        if metric not in nm:
            gate = tolerances.accuracy[metric].gate if group == "accuracy" else tolerances.timing[metric].gate
            findings.append(
                Finding(
                    sc,
                    alloc,
                    metric,
                    group,
                    REGRESSION if gate else WARNING,
                    b,
                    None,
                    unit=unit,
                    gate=gate,
                    message="missing from the results",
                )
            )
            continue
        n = nm[metric]
        if group == "accuracy":
            findings.append(compare_accuracy(sc, alloc, metric, b, n, tolerances.accuracy[metric], unit))
        else:
            findings.append(compare_timing(sc, alloc, metric, b, n, cal_b, cal_n, tolerances.timing[metric], unit))
    extra = tuple(sorted(m for m in nm if m not in bm and tolerances.group(m) not in (None, "not_compared")))
    if extra:
        new_metrics.setdefault(extra, []).append(alloc)
    unknown = sorted(m for m in set(bm) | set(nm) if tolerances.group(m) is None)
    if unknown:
        notes.append(f"{sc}: {alloc}: no tolerance for {', '.join(unknown)}, not compared")
    return findings


def compare_runs(
    base: RunData,
    new: RunData,
    tolerances: Tolerances,
    *,
    allow_scenario_change: bool = False,
    notes: list[str] | None = None,
    only_present: bool = False,
) -> list[Finding]:
    """Every (allocator, metric) of one scenario present in both runs, plus the baseline's outcomes
    (only_present: of the baseline allocators the results have)."""
    notes = notes if notes is not None else []
    sc = base.scenario
    _run_notes(base, new, allow_scenario_change, notes)
    findings: list[Finding] = []
    needs_cal = any(is_timing(m) for ms in base.metrics.values() for m in ms if m in tolerances.timing)
    run_cal_b = _calibration(base) if needs_cal else math.nan
    run_cal_n = _calibration(new) if needs_cal else math.nan
    if needs_cal and base.cpu_model and new.cpu_model and base.cpu_model != new.cpu_model:
        tolerances = _timing_not_gated(tolerances)
        notes.append(
            f"{sc}: timing not gated: the baseline was timed on {base.cpu_model!r}, these results on "
            f"{new.cpu_model!r} (solve-time ratios to the calibration kernel do not carry across CPU models; "
            "make the baseline on this machine class to gate timing)"
        )

    new_metrics: dict[tuple[str, ...], list[str]] = {}
    skipped = [a for a in base.allocators if a not in new.allocators] if only_present else []
    if skipped:
        notes.append(f"{sc}: skipped (not in the results, --only-present): {', '.join(skipped)}")
    for alloc, entry in base.allocators.items():
        if alloc in skipped:
            continue
        b_out, n_out = base.outcome(alloc), new.outcome(alloc)
        if b_out == "completed" and n_out != "completed":
            message = str(new.allocators.get(alloc, {}).get("message", "")) if n_out != NO_ENTRY else MISSING
            findings.append(Finding(sc, alloc, "outcome", "outcome", REGRESSION, b_out, n_out, message=message))
            continue
        if b_out != "completed":
            status = IMPROVEMENT if n_out == "completed" else OK
            findings.append(
                Finding(sc, alloc, "outcome", "outcome", status, b_out, n_out, message=str(entry.get("message", "")))
            )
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
        cal_b, cal_n = _allocator_calibration(entry, new.allocators.get(alloc, {}), run_cal_b, run_cal_n)
        findings += _compare_metrics(base, new, alloc, tolerances, cal_b, cal_n, notes, new_metrics)
    for extra, allocs in new_metrics.items():
        which = "every allocator" if len(allocs) == len(base.allocators) else ", ".join(allocs)
        many = "s" if len(extra) > 1 else ""
        notes.append(f"{sc}: metric{many} {', '.join(extra)} not in the baseline, not compared ({which})")
    new_allocs = [a for a in new.allocators if a not in base.allocators]
    if new_allocs:
        notes.append(f"{sc}: not in the baseline, not compared: {', '.join(new_allocs)}")
    return findings


def _them(names: Sequence[str]) -> str:
    return "them" if len(names) > 1 else "it"


def _pair_problems(base: RunData, new: RunData, tolerances: Tolerances) -> list[str]:
    """Why the baseline run `base` cannot check the result run `new` (check refuses, never passes them):
    a baseline without allocators or without its scenario.toml, result allocators it has no run of,
    and, for each allocator that completed in both, a compared metric whose baseline value is missing
    (no row), NaN or ±inf while the result's is another value (missing and NaN on both sides hold; no limit
    derives from it: max(rel · |inf|, abs) = inf, inf / inf is NaN, x / inf = 0 an improvement)."""
    manifest, metrics = f"{base.folder}/manifest.json", f"{base.folder}/metrics.csv"
    problems = []
    if not base.allocators:
        problems.append(f"{manifest}: no allocators: a baseline that flew nothing checks nothing")
    if not (base.folder / "scenario.toml").is_file():
        problems.append(f"{base.folder}: missing scenario.toml: the scenario_sha256 of manifest.json cannot be checked")
    unknown = [a for a in new.allocators if a not in base.allocators]
    if unknown:
        problems.append(
            f"{manifest}: no run of {', '.join(unknown)} (in {new.folder}): the baseline cannot check "
            f"{_them(unknown)}; add {_them(unknown)} with --update-baseline"
        )
    for alloc in base.allocators:
        if base.outcome(alloc) != "completed" or new.outcome(alloc) != "completed":
            continue
        bm, nm = base.metrics.get(alloc, {}), new.metrics.get(alloc, {})
        compared = [m for m in nm if tolerances.group(m) in ("accuracy", "timing")]
        absent = [m for m in compared if m not in bm and not _nan(nm[m])]  # no row: as NaN
        if absent:
            problems.append(f"{metrics}: {alloc}: no value of {', '.join(absent)} (the results have one)")
        for m in compared:
            b, n = bm.get(m, math.nan), nm[m]
            if m in bm and not math.isfinite(b) and not (b == n or (_nan(b) and _nan(n))):
                problems.append(f"{metrics}: {alloc} {m}: the baseline value {b} cannot bound the result {n}")
    return problems


def check(
    results: Sequence[Path | str],
    baseline: Path | str,
    tolerances: Tolerances | Path | str | None = None,
    allow_scenario_change: bool = False,
    only_present: bool = False,
) -> CheckReport:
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
        raise ResultsError(
            f"baseline run{'s' if len(incomplete) > 1 else ''} "
            f"{', '.join(map(str, incomplete))} incomplete (interrupted); remake the baseline"
        )
    missing = [s for s in base_runs if s not in new_runs]
    report = CheckReport(tolerances=tol)
    if missing and only_present and len(missing) < len(base_runs):
        report.notes.append(
            f"skipped (no results, --only-present): scenario{'s' if len(missing) > 1 else ''} {', '.join(missing)}"
        )
    elif missing:
        raise ResultsError(
            f"no results for baseline scenario{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} (results have: {', '.join(new_runs) or 'none'})"
        )
    unpaired = [s for s in new_runs if s not in base_runs]
    if unpaired:
        raise ResultsError(
            f"baseline {baseline}: no run of scenario{'s' if len(unpaired) > 1 else ''} {', '.join(unpaired)} "
            f"(in {', '.join(str(new_runs[s].folder) for s in unpaired)}): the baseline cannot check "
            f"{_them(unpaired)}; add {_them(unpaired)} with --update-baseline"
        )
    problems = [p for sc, b in base_runs.items() if sc in new_runs for p in _pair_problems(b, new_runs[sc], tol)]
    if problems:
        raise ResultsError("\n".join(problems))
    for sc, base in base_runs.items():
        if sc not in new_runs:
            continue
        new = new_runs[sc]
        report.pairs.append(RunPair(sc, base.folder, new.folder))
        report.findings += compare_runs(
            base, new, tol, allow_scenario_change=allow_scenario_change, notes=report.notes, only_present=only_present
        )
    if not any(f.kind != "outcome" for f in report.findings):
        raise ResultsError(
            f"baseline {baseline}: no value compared (no allocator completed in both the baseline and the results): "
            "a check that compares nothing cannot pass"
        )
    return report
