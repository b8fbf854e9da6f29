"""Benchmark suites (`allocbench suite`): many scenarios on many vehicles, one leaderboard.

A suite file (TOML, `schema = 1`, docs/suite.md) lists `[[scenarios]]` entries, each a base scenario, the
vehicles to fly it on (bare bundled names or vehicle-file paths) and, as in a sweep file, a `[grid]` of
scenario keys (currents, trajectory settings) and `[[faults]]` generators; plus the `allocators` and `seeds`.
Each (entry, vehicle) becomes one sweep: its scenario (the base with `vehicle.file` replaced) and sweep file
are written to `<out>/inputs/`, expanded and validated by the sweep machinery (sweep.prepare), and every cell
of every sweep flies on one executor (the sweep's local process pool or Dask), each written as a sweep
folder `<out>/sweeps/<name>/` (sweep.md, sweep.csv, cells/). An (entry, vehicle) that cannot be built or
validated is a failure row of the leaderboard for every allocator, not an error of the suite.

`<out>/leaderboard.csv` is tidy (scenario, vehicle, case, allocator, outcome, metric, value, message) and
`<out>/leaderboard.md` ranks the allocators over every scenario and per vehicle (suite.leaderboard: the
success rates and the shifted geometric means, qpbenchmark's convention, with their definitions).
"""

from .folder import SuiteInterrupted
from .leaderboard import COST_GAP_TOL, PENALTY, SGM_METRICS, THRUST_TOL_N, shifted_geometric_mean, standings
from .run import SuiteResult, run_suite
from .spec import Suite, SuiteEntry, SuiteError, load_suite, parse_suite

__all__ = [
    "COST_GAP_TOL",
    "PENALTY",
    "SGM_METRICS",
    "THRUST_TOL_N",
    "Suite",
    "SuiteEntry",
    "SuiteError",
    "SuiteInterrupted",
    "SuiteResult",
    "load_suite",
    "parse_suite",
    "run_suite",
    "shifted_geometric_mean",
    "standings",
]
