"""Open-loop benchmark of allocators on sampled wrench demands (`allocbench bench`).

Sampling, running, summarising and reporting are separate steps (qpbenchmark style), one module each:

    taus, outside = sample_demands(problem, samples, outside_share, seed)   # demands: random set
    taus = smooth_sequence(problem, steps, seed)                            # demands: smooth set
    df = run_bench(problem, allocators, tolerances, ...)   # run: a row per allocator x tolerance x set x step
    summary = summarise(df)                                # summary: per allocator x tolerance x set
    write_bench(folder, df, summary, meta)                 # report: bench.csv/md, summary.csv, bench.json

`bench_scenario` (scenario.py) does all four for one scenario file; `allocbench bench` calls it.
Every step is judged against the exact solution of problem (6), never by the allocator's own status.
"""

from .demands import (
    INSIDE_SCALE,
    OUTSIDE_SCALE,
    SMOOTH_DT,
    SMOOTH_OUTSIDE_SHARE,
    attainable_scale,
    is_attainable,
    sample_demands,
    smooth_demands,
    smooth_sequence,
)
from .report import bench_meta, read_bench, render_markdown, write_bench
from .run import ACCURACY, DEFAULT_MAX_STEPS, SETS, WARMUP_CALLS, parse_caps, run_bench, step_cap
from .scenario import bench_scenario
from .summary import FAILURE_PENALTY_US, SHM_SHIFT_US, SUMMARY_COLUMNS, summarise

__all__ = [
    "ACCURACY",
    "DEFAULT_MAX_STEPS",
    "FAILURE_PENALTY_US",
    "INSIDE_SCALE",
    "OUTSIDE_SCALE",
    "SETS",
    "SHM_SHIFT_US",
    "SMOOTH_DT",
    "SMOOTH_OUTSIDE_SHARE",
    "SUMMARY_COLUMNS",
    "WARMUP_CALLS",
    "attainable_scale",
    "bench_meta",
    "bench_scenario",
    "is_attainable",
    "parse_caps",
    "read_bench",
    "render_markdown",
    "run_bench",
    "sample_demands",
    "smooth_demands",
    "smooth_sequence",
    "step_cap",
    "summarise",
    "write_bench",
]
