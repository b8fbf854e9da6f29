"""Re-flying the baseline's scenarios (`allocbench check --rerun`) and confirming timing regressions."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

from ..analysis.compare import _expand
from ..results import ResultsError, read_manifest
from .gate import REGRESSION, CheckReport, _allocator_calibration, _calibration, compare_timing
from .runs import load_run
from .tolerances import default_tolerances

__all__ = ["confirm_timing", "rerun_baseline"]


def rerun_baseline(
    baseline: Path | str,
    out_dir: Path | str,
    *,
    only: dict[str, list[str]] | None = None,
    command: list[str] | None = None,
    on_start: Callable[[str, str, int], None] | None = None,
    on_progress: Callable[[str, str, int, int], None] | None = None,
    on_done: Callable[[str, Any], None] | None = None,
    jobs: int = 1,
) -> list[Path]:
    """Re-fly every baseline run's scenario.toml with the baseline's allocators and tolerance presets.

    Writes one run folder per scenario under `out_dir` (as `allocbench run --out out_dir` would)
    and returns them. `only` = {scenario: [allocators]} re-flies just those; `jobs` allocators fly
    at once (runner.fly). Callbacks: on_start(scenario, allocator, steps),
    on_progress(scenario, allocator, k, steps), on_done(scenario, FlightOutcome).
    """
    from ..execution.runner import fly
    from ..model.scenario import ScenarioError
    from ..results import read_scenario

    folders = _expand(Path(baseline))
    plans = []
    seen: dict[str, Path] = {}
    for folder in folders:
        load_run(folder)  # a baseline check would refuse is refused before anything flies
        manifest = read_manifest(folder)
        try:
            scenario = read_scenario(folder)
        except ScenarioError as exc:
            raise ResultsError(f"{folder}/scenario.toml: cannot be flown:\n" + "\n".join(exc.problems)) from None
        if scenario.name in seen:
            raise ResultsError(
                f"baseline: scenario {scenario.name!r} appears twice ({seen[scenario.name]} and {folder})"
            )
        seen[scenario.name] = folder
        allocators = manifest.get("allocators") or {}
        if not allocators:
            raise ResultsError(f"{folder}/manifest.json: no allocators to re-fly")
        if only is not None:
            if scenario.name not in only:
                continue
            allocators = {a: e for a, e in allocators.items() if a in only[scenario.name]}
            if not allocators:
                continue
        groups: dict[str | None, list[str]] = {}
        for name, entry in allocators.items():
            groups.setdefault(entry.get("tolerance") if isinstance(entry, dict) else None, []).append(name)
        plans.append((scenario, groups))
    out_dir = Path(out_dir)
    written = []
    for scenario, groups in plans:
        result = None
        for i, (tolerance, names) in enumerate(groups.items()):
            result = fly(
                scenario,
                names,
                out_dir,
                tolerance=tolerance,
                resume=i > 0,
                command=command,
                on_start=partial(on_start, scenario.name) if on_start else None,
                on_progress=partial(on_progress, scenario.name) if on_progress else None,
                on_done=partial(on_done, scenario.name) if on_done else None,
                jobs=jobs,
            )
        assert result is not None, "every plan has at least one allocator group"
        written.append(result.folder)
    return written


def confirm_timing(
    report: CheckReport, baseline: Path | str, out_dir: Path | str, *, retries: int = 1, **rerun_kwargs: Any
) -> CheckReport:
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
            assert isinstance(f.baseline, float), "a timing finding's baseline is a metrics.csv value"
            g = compare_timing(
                f.scenario,
                f.allocator,
                f.metric,
                f.baseline,
                value,
                f.baseline_calibration_ns,
                cal,
                tol.timing[f.metric],
                f.unit,
            )
            best = g if g.change < f.change else f
            replaced.append(replace(best, tries=(f.tries or (f.change,)) + (g.change,)))
        report.findings = replaced
    return report
