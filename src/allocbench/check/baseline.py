"""Installing results as the new baseline (`allocbench check --update-baseline`), saying what changed."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..results import ResultsError
from .gate import OK, CheckReport, Finding, RunPair, compare_runs
from .runs import RunData, load_runs
from .tolerances import Tolerances, load_tolerances

__all__ = ["BaselineUpdate", "update_baseline"]


@dataclass
class BaselineUpdate:
    baseline: Path
    written: list[Path]  # the new baseline run folders
    added: list[str]  # scenarios new to the baseline
    replaced: list[str]
    kept: list[str]  # baseline scenarios without new results, left as they were
    diff: CheckReport | None  # old baseline vs new runs (None for a new baseline)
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
    """Copy the files of a run folder (_RUN_FILES: what compare, report and check read) to `dest`,
    replaced as a whole via a temporary sibling, so an interrupted copy never leaves half a baseline."""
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


def update_baseline(
    results: Sequence[Path | str], baseline: Path | str, tolerances: Tolerances | Path | str | None = None
) -> BaselineUpdate:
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
        try:
            old_runs = load_runs([baseline], "baseline")
        except ResultsError as exc:
            raise ResultsError(
                f"{exc}\nthe baseline {baseline} cannot be read; remove it to make a new baseline of the results"
            ) from None
    diff = None
    added_allocators = []
    if old_runs:
        diff = CheckReport(tolerances=tol)
        for sc, new in new_runs.items():
            if sc in old_runs:
                diff.pairs.append(RunPair(sc, old_runs[sc].folder, new.folder))
                diff.findings += compare_runs(old_runs[sc], new, tol, allow_scenario_change=True, notes=diff.notes)
                added_allocators += [(sc, a) for a in new.allocators if a not in old_runs[sc].allocators]
    written: list[Path] = []
    added: list[str] = []
    replaced: list[str] = []
    for sc, new in new_runs.items():
        dest = baseline / sc
        old = old_runs.get(sc)
        _copy_run(new.folder, dest)
        if old is not None and old.folder.resolve() != dest.resolve():
            shutil.rmtree(old.folder)  # the same scenario under another folder name
        (replaced if old is not None else added).append(sc)
        written.append(dest)
    kept = [sc for sc in old_runs if sc not in new_runs]
    return BaselineUpdate(baseline, written, added, replaced, kept, diff, added_allocators)
