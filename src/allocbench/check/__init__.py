"""The CI regression gate (`allocbench check`): results against a committed baseline.

check(results, baseline, tolerances, allow_scenario_change) -> CheckReport       gate.py
rerun_baseline(baseline, out_dir)      re-fly the baseline's scenarios with its allocators     rerun.py
confirm_timing(report, baseline, out)  re-fly allocators with a timing regression; it must show every try
update_baseline(results, baseline)     install results as the new baseline -> BaselineUpdate   baseline.py
load_tolerances(path)                  the packaged tolerances.toml merged with a TOML override tolerances.py
rich_table / markdown_report           render a CheckReport (the library never prints)          report.py

Inputs are results folders (manifest.json, metrics.csv, ...), read by runs.py. Accuracy metrics
are deterministic and compared against tight tolerances; solve times only as ratios to the run's
calibration kernel (gate.py says how). Unusable input (a missing file, a metric file missing, a
different scenario sha256 without allow_scenario_change, a baseline scenario with no result, an
invalid tolerances file, a baseline that cannot check the results: gate._pair_problems) raises
ResultsError; it is never a pass.
"""

from .baseline import BaselineUpdate, update_baseline
from .gate import (
    IMPROVEMENT,
    MISSING,
    NEW,
    OK,
    REGRESSION,
    WARNING,
    CheckReport,
    Finding,
    RunPair,
    check,
    compare_accuracy,
    compare_runs,
    compare_timing,
)
from .report import COLUMNS, STATUS_STYLE, STATUS_TEXT, finding_cells, markdown_report, report_sections, rich_table
from .rerun import confirm_timing, rerun_baseline
from .runs import RunData, load_run, load_runs
from .tolerances import (
    ACCURACY_KEYS,
    GROUPS,
    TIMING_KEYS,
    TOLERANCES_FILE,
    AccuracyTolerance,
    TimingTolerance,
    ToleranceError,
    Tolerances,
    default_tolerances,
    is_timing,
    load_tolerances,
    parse_tolerances,
)

__all__ = [
    "ACCURACY_KEYS",
    "COLUMNS",
    "GROUPS",
    "IMPROVEMENT",
    "MISSING",
    "NEW",
    "OK",
    "REGRESSION",
    "STATUS_STYLE",
    "STATUS_TEXT",
    "TIMING_KEYS",
    "TOLERANCES_FILE",
    "WARNING",
    "AccuracyTolerance",
    "BaselineUpdate",
    "CheckReport",
    "Finding",
    "RunData",
    "RunPair",
    "TimingTolerance",
    "ToleranceError",
    "Tolerances",
    "check",
    "compare_accuracy",
    "compare_runs",
    "compare_timing",
    "confirm_timing",
    "default_tolerances",
    "finding_cells",
    "is_timing",
    "load_run",
    "load_runs",
    "load_tolerances",
    "markdown_report",
    "parse_tolerances",
    "report_sections",
    "rerun_baseline",
    "rich_table",
    "update_baseline",
]
