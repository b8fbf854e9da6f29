"""The tolerances of the regression gate: the packaged tolerances.toml, overrides merged into it.

Three groups; every metric of the results schema (`sim.metrics.METRICS`) is in exactly one:
- [accuracy]  metric = { rel, abs, gate }: new - baseline > max(rel * |baseline|, abs) is a regression
  (`gate = false`: reported as a warning, never failing). Solve-time metrics cannot go here.
- [timing]    metric = { factor, gate }: solve times compared as ratios to the run's calibration
  kernel, r_new > factor * r_baseline a regression. Only the solve-time metrics
  (`sim.metrics.is_timing`) go here.
- [not_compared]  metric = "why": not compared.
An override file has the same structure and lists only what changes; an entry is merged key by key
into the default, naming a metric in another group moves it there. Unknown groups, metrics or keys
are errors that list the valid ones, every problem of a file at once.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..results import ResultsError
from ..sim.metrics import METRICS, is_timing

__all__ = [
    "ACCURACY_KEYS",
    "GROUPS",
    "TIMING_KEYS",
    "TOLERANCES_FILE",
    "AccuracyTolerance",
    "TimingTolerance",
    "ToleranceError",
    "Tolerances",
    "default_tolerances",
    "is_timing",
    "load_tolerances",
    "parse_tolerances",
]

TOLERANCES_FILE = "tolerances.toml"
GROUPS = ("accuracy", "timing", "not_compared")
ACCURACY_KEYS = ("rel", "abs", "gate")
TIMING_KEYS = ("factor", "gate")


class ToleranceError(ResultsError):
    """An invalid tolerances file; the message has one line per problem."""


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


@dataclass
class _Merge:
    """One TOML file's groups applied to copies of the base groups; problems collected, not raised."""

    accuracy: dict[str, AccuracyTolerance]
    timing: dict[str, TimingTolerance]
    not_compared: dict[str, str]
    problems: list[str] = field(default_factory=list)

    def place(self, group: str, metric: str, value: Any) -> None:
        """Put `metric` in `group` and take it out of the others (naming it elsewhere moves it)."""
        for name in GROUPS:
            getattr(self, name).pop(metric, None)
        getattr(self, group)[metric] = value

    def usable(
        self,
        group: str,
        metric: str,
        entry: Any,
        known: list[str],
        other: list[str],
        other_hint: str,
        example: str,
        keys: tuple[str, ...],
    ) -> bool:
        """Record the problems of one [group] entry's name, type and keys; False if it cannot be read."""
        where = f"{group}.{metric}"
        if metric not in known:
            hint = other_hint if metric in other else ""
            self.problems.append(f"{where}: unknown {group} metric{hint}; valid: {', '.join(known)}")
            return False
        if not isinstance(entry, dict):
            self.problems.append(f"{where}: expected a table like {example}")
            return False
        bad = [k for k in entry if k not in keys]
        if bad:
            self.problems.append(
                f"{where}: unknown key{'s' if len(bad) > 1 else ''} {', '.join(bad)}; valid: {', '.join(keys)}"
            )
        return True

    def gate(self, entry: dict[str, Any], where: str, default: bool) -> bool | None:
        gate = entry.get("gate", default)
        if not isinstance(gate, bool):
            self.problems.append(f"{where}.gate: expected true or false, got {gate!r}")
            return None
        return gate

    def accuracy_entry(self, metric: str, entry: Any, timing_metrics: list[str], accuracy_metrics: list[str]) -> None:
        where = f"accuracy.{metric}"
        if not self.usable(
            "accuracy",
            metric,
            entry,
            accuracy_metrics,
            timing_metrics,
            " (a timing metric: put it in [timing])",
            "{ rel = 1e-4, abs = 1e-6 }",
            ACCURACY_KEYS,
        ):
            return
        old = self.accuracy.get(metric)
        p = self.problems
        rel = _check_number(entry["rel"], f"{where}.rel", p) if "rel" in entry else (old.rel if old else None)
        ab = _check_number(entry["abs"], f"{where}.abs", p) if "abs" in entry else (old.abs if old else None)
        gate = self.gate(entry, where, old.gate if old else True)
        if gate is None:
            return
        missing = [k for k, v in (("rel", rel), ("abs", ab)) if v is None and k not in entry]
        if missing:
            p.append(f"{where}: missing {', '.join(missing)} (no default to merge with)")
        if rel is not None and ab is not None:
            self.place("accuracy", metric, AccuracyTolerance(rel, ab, gate))

    def timing_entry(self, metric: str, entry: Any, timing_metrics: list[str], accuracy_metrics: list[str]) -> None:
        where = f"timing.{metric}"
        if not self.usable(
            "timing",
            metric,
            entry,
            timing_metrics,
            accuracy_metrics,
            " (not a solve time: put it in [accuracy])",
            "{ factor = 2.0, gate = true }",
            TIMING_KEYS,
        ):
            return
        old = self.timing.get(metric)
        factor = (
            _check_number(entry["factor"], f"{where}.factor", self.problems, minimum=1.0)
            if "factor" in entry
            else (old.factor if old else None)
        )
        gate = self.gate(entry, where, old.gate if old else False)
        if gate is None:
            return
        if factor is None:
            if "factor" not in entry:
                self.problems.append(f"{where}: missing factor (no default to merge with)")
            return
        self.place("timing", metric, TimingTolerance(factor, gate))

    def not_compared_entry(self, metric: str, reason: Any) -> None:
        where = f"not_compared.{metric}"
        if metric not in METRICS:
            self.problems.append(f"{where}: unknown metric; valid: {', '.join(METRICS)}")
        elif not isinstance(reason, str):
            self.problems.append(f"{where}: expected a string (the reason), got {reason!r}")
        else:
            self.place("not_compared", metric, reason)


def _merge(base: Tolerances | None, data: dict[str, Any], source: str) -> Tolerances:
    """`base` with the groups of one parsed TOML file applied; every problem listed at once."""
    m = _Merge(
        dict(base.accuracy) if base else {}, dict(base.timing) if base else {}, dict(base.not_compared) if base else {}
    )
    timing_metrics = [name for name in METRICS if is_timing(name)]
    accuracy_metrics = [name for name in METRICS if not is_timing(name)]
    for group in data:
        if group not in GROUPS:
            m.problems.append(f"unknown group [{group}]; valid: {', '.join(GROUPS)}")
        elif not isinstance(data[group], dict):
            m.problems.append(f"[{group}]: expected a table")

    def table(group: str) -> dict[str, Any]:
        t = data.get(group, {})
        return t if isinstance(t, dict) else {}

    for metric, entry in table("accuracy").items():
        m.accuracy_entry(metric, entry, timing_metrics, accuracy_metrics)
    for metric, entry in table("timing").items():
        m.timing_entry(metric, entry, timing_metrics, accuracy_metrics)
    for metric, reason in table("not_compared").items():
        m.not_compared_entry(metric, reason)
    if m.problems:
        raise ToleranceError("\n".join(f"{source}: {p}" for p in m.problems))
    sources = (base.sources if base else ()) + (source,)
    return Tolerances(m.accuracy, m.timing, m.not_compared, sources)


def parse_tolerances(text: str, source: str = "<tolerances>", base: Tolerances | None = None) -> Tolerances:
    """Parse TOML tolerance text; merged into `base` (None: the file must define every entry it uses)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ToleranceError(f"{source}: TOML syntax error: {exc}") from None
    return _merge(base, data, source)


def _listed_once(data: dict[str, Any], source: str) -> None:
    """The packaged file must name every metric of METRICS in exactly one group, and nothing else."""
    seen: dict[str, list[str]] = {}
    for group in GROUPS:
        table = data.get(group, {})
        for metric in table if isinstance(table, dict) else ():
            seen.setdefault(metric, []).append(group)
    problems = [f"{m}: in more than one group ({', '.join(g)})" for m, g in seen.items() if len(g) > 1]
    problems += [f"{m}: in no group (every metric must be in exactly one)" for m in METRICS if m not in seen]
    if problems:
        raise ToleranceError("\n".join(f"{source}: {p}" for p in problems))


def default_tolerances() -> Tolerances:
    """The packaged defaults (tolerances.toml beside this module): every metric in exactly one group."""
    text = resources.files("allocbench.check").joinpath(TOLERANCES_FILE).read_text(encoding="utf-8")
    source = f"allocbench/check/{TOLERANCES_FILE}"
    tol = parse_tolerances(text, source)
    _listed_once(tomllib.loads(text), source)
    return tol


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
