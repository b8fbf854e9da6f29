"""Parameter sweeps (`allocbench sweep`): Monte Carlo over currents, faults, seeds and
settings, on a local process pool or on a Dask cluster, with the same results either way.

A sweep file (TOML, `schema = 1`, docs/sweeps.md) names a scenario and edits it: `[grid]` maps
dotted scenario keys to lists of values (every combination), `[random]` draws `samples` values
per key from seeded `uniform` / `normal` / `choice` distributions (the same draws at every grid
point), `[[faults]]` generators add thruster faults (`none`, every `single_thruster_loss`, every
`double_thruster_loss`), and `seeds` sets `simulation.seed` (it draws the signs of the
controller's `model_error`: with `model_error = 0` every seed flies the same flight).

  variant = grid point x random sample x fault case      (the scenario's TOML dict, edited)
  cell    = variant x seed, flown once per allocator     -> <out>/cells/<cell id>/ (a results folder)

Every cell is built by editing the scenario's TOML dict and validated with parse_scenario (and the
runner's resource limit) before anything runs; invalid cells raise SweepError naming their
parameters. The cell function `run_cell(task) -> dict` is a top-level function of plain data:
the cell's scenario TOML text and the allocator list in, metrics, outcomes and timeseries
(DataFrames) out. The parent process writes each cell's folder with RunWriter as soon as the cell
comes back, so workers need no shared file system and an interrupted sweep keeps every finished
cell. A cell flies and is written through the same path as `allocbench run` and `check --rerun`:
each allocator by execution.runner.fly_here (in process) or execution.isolate.fly_many +
runner.isolated_outcome (isolated), each outcome written by runner.record_outcome (authority notes
appended). Executors:

- `local` (default): a ProcessPoolExecutor (spawn, `workers` processes, default the cores this
  process may use; capped at those cores and at the memory available over the largest task's
  estimate, execution.pool.task_bytes), at most one cell per worker in flight. A worker that
  dies breaks the pool: the pool is recreated, the cells that were running are flown again one
  allocator per isolated process (allocbench.execution.isolate.fly_many), which names the
  allocator that crashed (`crashed`, with the signal) and keeps the others' results; the cells
  that had not started are simply resubmitted.
  A cell running longer than `timeout` seconds (from its start in the worker) has its worker
  killed and is recorded as `timeout` (every allocator of the cell).
- `dask`: the same cell function submitted to a dask.distributed Client at `scheduler`, or to a
  LocalCluster(n_workers=workers, threads_per_worker=1, processes=True) on 127.0.0.1 when no
  address is given; at most one cell per worker thread in flight. A cell whose worker died
  (KilledWorker, after the scheduler's retries) is recorded as `crashed`, one past `timeout`
  seconds from its submission as `timeout` (its worker process is ended, and its nanny starts a
  new one), every allocator of the cell.

`--resume` skips the cells whose folder is complete: manifest complete, the same scenario text
(sha256), and every allocator `completed`, `diverged` or `failed` (the runner's rule: `error`,
`crashed` and `timeout` are flown again). Without it a sweep starts over (the results of its cells are
removed: the tool's own files; any other file stays). The sweep folder is locked while a sweep writes it
(results.folder_lock).

Outputs, each written atomically: `sweep.json` (the sweep, its cells and their parameters),
`sweep.csv` (one row per (cell, allocator): cell parameters, outcome, every metric, and for fault
sweeps the per-axis attainable extremes of the degraded thruster set), `summary.csv` (the
aggregates below, tidy), `sweep.md` and `figures/<parameter>.png`. sweep.csv, summary.csv and
sweep.md are rebuilt from the cell folders and sweep.json alone (`write_sweep_report`).

Aggregates, per allocator and grid point (the swept grid keys and the fault case), over the
replicates (seeds x random samples) whose flight completed: mean and the 95 % t-interval
mean +- t(0.975, n-1) s / sqrt(n), clipped to the metric's range (metric_range), none for
n < MIN_N_INTERVAL (n = finite values). Every other outcome (diverged, failed, error, crashed,
timeout, missing) is left out of the mean and counted instead (sweep.md's column `not completed`,
an x with the count in the figures). Paired differences against a baseline allocator:
d = metric(allocator) - metric(baseline) on the same cell, mean and t-interval of d. Fault sweeps
with a `none` case add the tracking degradation d = metric(case) - metric(no fault), paired on
everything else (seed, sample, other grid keys, allocator). One figure per swept parameter: every
plotted metric against it, one line per allocator (analysis.styles.allocator_style colours), the 95 %
band, pooled over the other swept parameters; random parameters are drawn as scatter plots.

`prepare` (load, expand, validate every variant) is all that `allocbench validate` and
`allocbench sweep --dry-run` do with a sweep file: nothing is flown or written.

Modules, in the order the data flows: spec (the sweep file: schema, validation, distributions,
fault generators), edit (TOML writer, dotted scenario keys), expand (variants, cells, validation,
attainable extremes), cells (fly one cell, write and read its folder), executors (local pool,
Dask), run (run_sweep), summary (sweep.csv rows, t-intervals, paired differences, summary.csv),
plots (figures), report (write_sweep_report, sweep.md).
"""

from .cells import CellOutcome, cell_complete, cell_folder, run_cell, run_cell_isolated, write_cell
from .edit import dump_toml, parse_key, set_key
from .executors import EXECUTORS
from .expand import (
    Cell,
    attainable_extremes,
    describe,
    expand,
    fault_cases,
    is_sweep_file,
    prepare,
    sample_random,
    validate,
)
from .plots import parameter_figure, parameter_label
from .report import write_sweep_report
from .run import SweepResult, run_sweep
from .spec import DEFAULT_METRICS, SweepError, SweepSpec, load_sweep
from .summary import collect, metric_range, read_index, summarize, t_interval

__all__ = [
    "SweepError",
    "SweepSpec",
    "SweepResult",
    "Cell",
    "CellOutcome",
    "load_sweep",
    "expand",
    "validate",
    "prepare",
    "describe",
    "is_sweep_file",
    "metric_range",
    "parameter_figure",
    "parameter_label",
    "sample_random",
    "fault_cases",
    "run_cell",
    "run_cell_isolated",
    "write_cell",
    "cell_complete",
    "run_sweep",
    "collect",
    "summarize",
    "t_interval",
    "write_sweep_report",
    "dump_toml",
    "set_key",
    "parse_key",
    "attainable_extremes",
    "EXECUTORS",
    "DEFAULT_METRICS",
    "read_index",
    "cell_folder",
]
