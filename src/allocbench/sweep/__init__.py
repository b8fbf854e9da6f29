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
cell. Executors:

- `local` (default): a ProcessPoolExecutor (spawn, `workers` processes, default os.cpu_count()),
  at most one cell per worker in flight. A worker that dies breaks the pool: the pool is
  recreated, the cells that were running are flown again one allocator per isolated process
  (allocbench.execution.isolate.fly_one), which names the allocator that crashed (`crashed`, with the
  signal) and keeps the others' results; the cells that had not started are simply resubmitted.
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
`crashed` and `timeout` are flown again). Without it a sweep starts over (its `cells/` folder is removed).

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
plotted metric against it, one line per allocator (report.allocator_style colours), the 95 %
band, pooled over the other swept parameters; random parameters are drawn as scatter plots.

`prepare` (load, expand, validate every variant) is all that `allocbench validate` and
`allocbench sweep --dry-run` do with a sweep file: nothing is flown or written.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import functools
import hashlib
import itertools
import json
import math
import os
import platform
import re
import shutil
import socket
import sys
import time
import tomllib
import warnings
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ..results import WITH_DATA
from ..model.toml import ProblemsError

SWEEP_SCHEMA = 1
EXECUTORS = ("local", "dask")
GENERATORS = ("none", "single_thruster_loss", "double_thruster_loss")
DISTRIBUTIONS = ("uniform", "normal", "choice")
DEFAULT_METRICS = ("position_rmse_m", "attitude_rmse_deg", "wrench_error_force_rms_N",
                   "energy_electrical_J", "saturation_fraction", "solve_time_p50_us")
NOT_FLOWN_OUTCOMES = ("error", "crashed", "timeout")       # the flight gave no results: the sweep exits 1
FORBIDDEN_KEYS = ("schema", "name", "description", "faults", "simulation.seed")
NO_FAULT = "none"
CONFIDENCE = 0.95
MIN_N_INTERVAL = 3               # fewer replicates: the values are shown, no interval
POLL_S = 0.2                     # how often the executors look at deadlines and Ctrl-C
PLOT_METRICS_MAX = 6
DOFS = ("X", "Y", "Z", "K", "M", "N")


class SweepError(ProblemsError):
    """An invalid sweep: `problems` lists every problem, one per line (the CLI exits 2)."""


def is_timing(metric: str) -> bool:
    """Metrics that depend on the machine's clock (excluded from the executor-identity guarantee)."""
    return metric.startswith("solve_time_") or metric in ("deadline_misses", "setup_time_ms")


# --------------------------------------------------------------------------------------------
# A small TOML writer (the cells are scenario dicts edited and written back)

_TOML_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _TOML_BARE.fullmatch(key) else _toml_string(key)


def _toml_string(s: str) -> str:
    return json.dumps(s).replace("\x7f", "\\u007f")       # JSON escapes are TOML basic-string escapes


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)                                      # shortest exact round trip
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (_dt.datetime, _dt.date, _dt.time)):
        return v.isoformat()
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dump_toml(data: dict) -> str:
    """TOML text of a dict as tomllib returns it: tomllib.loads(dump_toml(d)) == d."""
    lines: list[str] = []

    def table(d: dict, path: list[str]) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{_toml_key(str(k))} = {_toml_value(v)}")
        for k, v in d.items():
            sub = path + [_toml_key(str(k))]
            if isinstance(v, dict):
                lines.append(f"\n[{'.'.join(sub)}]")
                table(v, sub)
            elif _is_table_array(v):
                for item in v:
                    lines.append(f"\n[[{'.'.join(sub)}]]")
                    table(item, sub)

    table(data, [])
    return "\n".join(lines).lstrip("\n") + "\n"


# --------------------------------------------------------------------------------------------
# Dotted scenario keys: "current.speed", "allocation.options.admm.max_iterations",
# "thrusters.unit[2].max_thrust"

_SEGMENT = re.compile(r"(?P<name>[A-Za-z0-9_:+-]+)(?:\[(?P<index>\d+)\])?")


def parse_key(path: str) -> list[tuple[str, int | None]] | None:
    """[(name, index or None), ...] of a dotted key, or None when it is not one."""
    parts = []
    for seg in path.split("."):
        m = _SEGMENT.fullmatch(seg)
        if not m:
            return None
        parts.append((m["name"], None if m["index"] is None else int(m["index"])))
    return parts


def _key_problem(data: dict, path: str) -> str | None:
    """Why `path` cannot be set in the scenario dict `data`, or None (missing tables are created)."""
    parts = parse_key(path)
    if parts is None:
        return ("expected a dotted scenario key such as \"current.speed\" or "
                "\"thrusters.unit[2].max_thrust\"")
    if path in FORBIDDEN_KEYS or parts[0][0] in ("schema", "name", "description", "faults"):
        what = {"simulation.seed": "use `seeds`", "faults": "use [[faults]] generators"}
        return f"cannot be swept ({what.get(path, what.get(parts[0][0], 'set by the sweep'))})"
    node: Any = data
    done: list[str] = []
    for i, (name, index) in enumerate(parts):
        last = i == len(parts) - 1
        if not isinstance(node, dict):
            return f"{'.'.join(done)} is not a table in the scenario"
        if index is not None:
            value = node.get(name)
            if not _is_table_array(value):
                return f"{'.'.join(done + [name])} is not an array of tables in the scenario"
            if index >= len(value):
                return f"{'.'.join(done + [name])} has {len(value)} entries (indices 0 to {len(value) - 1})"
            node = value[index]
        elif not last:
            node = node.get(name, {})
        done.append(name if index is None else f"{name}[{index}]")
    return None


def set_key(data: dict, path: str, value: Any) -> None:
    """Set a dotted key in a scenario dict (in place), creating missing tables."""
    parts = parse_key(path)
    if parts is None:
        raise KeyError(path)
    node = data
    for i, (name, index) in enumerate(parts):
        last = i == len(parts) - 1
        if index is not None:
            node = node[name][index]
            if last:
                raise KeyError(f"{path}: cannot replace a whole table")
        elif last:
            node[name] = copy.deepcopy(value)
        else:
            node = node.setdefault(name, {})


def _show(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return value
    return json.dumps(value)


# --------------------------------------------------------------------------------------------
# The sweep file

@dataclass(frozen=True)
class Distribution:
    kind: str                                 # uniform | normal | choice
    args: tuple = ()                          # (low, high) | (mean, std) | the choices
    low: float | None = None                  # normal only: clip into [low, high]
    high: float | None = None

    def draw(self, rng) -> Any:
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            x = float(rng.normal(self.args[0], self.args[1]))
            if self.low is not None:
                x = max(x, self.low)
            if self.high is not None:
                x = min(x, self.high)
            return x
        return copy.deepcopy(self.args[int(rng.integers(len(self.args)))])

    def describe(self) -> str:
        if self.kind == "uniform":
            return f"uniform on [{self.args[0]:g}, {self.args[1]:g}]"
        if self.kind == "normal":
            clip = "" if self.low is None and self.high is None else (
                f", clipped to [{'-inf' if self.low is None else f'{self.low:g}'}, "
                f"{'inf' if self.high is None else f'{self.high:g}'}]")
            return f"normal, mean {self.args[0]:g}, std {self.args[1]:g}{clip}"
        return "one of " + ", ".join(_show(v) for v in self.args)


@dataclass(frozen=True)
class FaultGenerator:
    generator: str                           # none | single_thruster_loss | double_thruster_loss
    time: float = 0.0
    kind: str = "off"
    value: float = 0.0
    known_to_allocator: bool = True
    thrusters: tuple[str, ...] | None = None  # None: every thruster of the scenario

    def cases(self, names: Sequence[str]) -> list[tuple[str, list[dict]]]:
        """(label, fault tables) of every case this generator makes."""
        if self.generator == NO_FAULT:
            return [(NO_FAULT, [])]
        pool = list(self.thrusters) if self.thrusters is not None else list(names)
        size = 1 if self.generator == "single_thruster_loss" else 2
        suffix = "" if self.kind == "off" else (
            f" stuck at {self.value:g} N" if self.kind == "stuck" else f" at {100 * self.value:g} %")
        if not self.known_to_allocator:
            suffix += " (unknown to the allocator)"
        out = []
        for combo in itertools.combinations(pool, size):
            faults = []
            for name in combo:
                f = {"time": float(self.time), "thruster": name, "kind": self.kind}
                if self.kind != "off":
                    f["value"] = float(self.value)
                if not self.known_to_allocator:
                    f["known_to_allocator"] = False
                faults.append(f)
            out.append(("+".join(combo) + suffix, faults))
        return out


@dataclass
class SweepSpec:
    """A validated sweep file."""

    name: str
    description: str
    path: Path
    text: str
    scenario_path: Path
    scenario_text: str
    scenario_data: dict
    thruster_names: tuple[str, ...]
    allocators: tuple[str, ...]
    seeds: tuple[int, ...]
    grid: dict[str, list]
    random: dict[str, Distribution]
    random_samples: int
    random_seed: int
    faults: tuple[FaultGenerator, ...]
    baseline: str | None
    metrics: tuple[str, ...]

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def swept(self) -> list[str]:
        """The parameters that vary: grid keys with more than one value, random keys, faults."""
        keys = [k for k, v in self.grid.items() if len(v) > 1] + list(self.random)
        return keys + (["faults"] if self.faults else [])

    @property
    def point_keys(self) -> list[str]:
        """What identifies a grid point (aggregation groups): swept grid keys and the fault case."""
        return [k for k, v in self.grid.items() if len(v) > 1] + (["faults"] if self.faults else [])


def _string_list(t, name: str, *, required: bool = False, default=None) -> list[str] | None:
    value = t.raw(name, required)
    if value is _missing():
        return default
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        t.error(name, "expected a non-empty array of strings")
        return None
    dup = sorted({v for v in value if value.count(v) > 1})
    if dup:
        t.error(name, f"duplicate entries: {', '.join(dup)}")
        return None
    return list(value)


def _missing():
    from ..model.toml import MISSING as _MISSING

    return _MISSING


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file and its scenario; raise SweepError listing every problem."""
    from ..sim.metrics import UNITS
    from ..model.scenario import FAULT_KINDS, ScenarioError, allocator_name_problem, parse_scenario
    from ..model.toml import INT64_MAX, Table as _Table, parse_toml, read_header, suggest as _suggest

    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepError([f"cannot read file: {exc.strerror}"], source) from None
    except UnicodeDecodeError as exc:
        raise SweepError([f"not UTF-8 text (byte {exc.start}): a sweep is a TOML file"], source) from None
    data = parse_toml(text, source, SweepError)
    MISSING = _missing()
    problems: list[str] = []
    top = _Table(data, "", problems)
    name, name_ok = read_header(top, SWEEP_SCHEMA, "sweep ")
    if name_ok and len(name.encode()) > 160:
        top.error("name", "must be at most 160 bytes long (cell scenarios are named <name>-<cell id>)")
    description = top.string("description", "")
    scenario_rel = top.string("scenario", required=True)
    allocators = _string_list(top, "allocators", required=True)
    for i, a in enumerate(allocators or []):
        why = allocator_name_problem(a)
        if why:
            top.error(f"allocators[{i}]", why)
    seeds_raw = top.raw("seeds")
    seeds: list[int] = [0]
    if seeds_raw is not MISSING:
        if (not isinstance(seeds_raw, list) or not seeds_raw
                or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds_raw)):
            top.error("seeds", "expected a non-empty array of integers")
        elif any(s < 0 or s > INT64_MAX for s in seeds_raw):
            top.error("seeds", f"every seed must be in [0, {INT64_MAX}]")
        elif len(set(seeds_raw)) != len(seeds_raw):
            top.error("seeds", "duplicate seeds")
        else:
            seeds = list(seeds_raw)
    baseline = top.string("baseline")
    if baseline is not None and allocators is not None and baseline not in allocators:
        top.error("baseline", f"{baseline!r} is not one of the sweep's allocators ({', '.join(allocators)})"
                  + _suggest(baseline, allocators))
    known_metrics = [m for m in UNITS if m != "setup_time_ms"]
    metrics = _string_list(top, "metrics", default=list(DEFAULT_METRICS))
    for i, m in enumerate(metrics or []):
        if m not in known_metrics:
            top.error(f"metrics[{i}]", f"unknown metric {m!r}" + _suggest(m, known_metrics))

    g = top.table("grid")
    grid: dict[str, list] = {}
    for key, values in g.data.items():
        g.read.add(key)
        if parse_key(key) is None:
            g.error(key, "expected a dotted scenario key such as \"current.speed\"")
            continue
        if not isinstance(values, list) or not values:
            g.error(key, "expected a non-empty array of values")
            continue
        shown = [json.dumps(v, sort_keys=True, default=str) for v in values]
        if len(set(shown)) != len(shown):
            g.error(key, "duplicate values")
            continue
        grid[key] = values
    g.finish()

    random: dict[str, Distribution] = {}
    samples, rseed = 1, 0
    if "random" in data:
        r = top.table("random")
        samples = r.number("samples", required=True, integer=True, positive=True) or 1
        if samples > 1_000_000:
            r.error("samples", f"at most 1000000, got {samples}")
        rseed = r.number("seed", 0, integer=True, nonnegative=True) or 0
        for key, spec in r.data.items():
            if key in ("samples", "seed"):
                continue
            r.read.add(key)
            if parse_key(key) is None:
                r.error(key, "expected a dotted scenario key such as \"current.speed\"")
                continue
            if key in grid:
                r.error(key, "is also in [grid]: a key is either swept on the grid or drawn at random")
                continue
            d = _Table(spec, r.key(key), problems)
            if not d.ok:
                continue
            kinds = [k for k in DISTRIBUTIONS if k in d.data]
            if len(kinds) != 1:
                d.error(None, "give exactly one of uniform = [low, high], normal = [mean, std], "
                        "choice = [values...]")
                for k in d.data:
                    d.read.add(k)
                d.finish()
                continue
            kind = kinds[0]
            value = d.raw(kind)
            numeric = (isinstance(value, list) and len(value) == 2
                       and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
                       and all(math.isfinite(x) for x in value))
            low = high = None
            if kind == "uniform":
                if not numeric or value[0] > value[1]:
                    d.error(kind, "expected [low, high], two finite numbers with low <= high")
                    value = None
            elif kind == "normal":
                if not numeric or value[1] < 0:
                    d.error(kind, "expected [mean, std], two finite numbers with std >= 0")
                    value = None
                low = d.number("min", None)
                high = d.number("max", None)
                if low is not None and high is not None and low > high:
                    d.error(None, f"min ({low:g}) must not exceed max ({high:g})")
            elif not isinstance(value, list) or not value:
                d.error(kind, "expected a non-empty array of values")
                value = None
            d.finish()
            if value is not None:
                random[key] = Distribution(kind, tuple(value), None if low is None else float(low),
                                           None if high is None else float(high))
        r.finish()

    generators: list[FaultGenerator] = []
    for f in top.tables("faults"):
        gen = f.string("generator", required=True, choices=GENERATORS)
        time_ = f.number("time", 0.0, nonnegative=True)
        kind = f.string("kind", "off", choices=FAULT_KINDS)
        value = f.number("value", 0.0)
        if kind == "efficiency" and value is not None and not 0 <= value <= 1:
            f.error("value", f"an efficiency factor must be in [0, 1], got {value}")
        known = f.boolean("known_to_allocator", True)
        thr = _string_list(f, "thrusters")
        if gen == NO_FAULT:
            extra = [k for k in ("time", "kind", "value", "known_to_allocator", "thrusters") if k in f.data]
            if extra:
                f.error(None, f"generator 'none' takes no {', '.join(extra)}")
        f.finish()
        if gen is not None and time_ is not None and kind is not None and value is not None:
            generators.append(FaultGenerator(gen, float(time_), kind, float(value), known,
                                             None if thr is None else tuple(thr)))
    top.finish()

    scenario_path = scenario_text = scenario_data = None
    names: tuple[str, ...] = ()
    if scenario_rel is not None:
        scenario_path = (path.parent / scenario_rel)
        try:
            scenario_text = scenario_path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            why = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
            problems.append(f"scenario: cannot read {scenario_path}: {why}")
        else:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    base = parse_scenario(scenario_text, str(scenario_path))
                scenario_data = tomllib.loads(scenario_text)
                names = base.thrusters.names
            except ScenarioError as exc:
                problems += [f"scenario ({scenario_path}): {p}" for p in exc.problems]
    if scenario_data is not None:
        for key in list(grid) + list(random):
            why = _key_problem(scenario_data, key)
            if why:
                table = "grid" if key in grid else "random"
                problems.append(f"{table}.{json.dumps(key)}: {why}")
        for i, gen in enumerate(generators):
            for t in gen.thrusters or ():
                if t not in names:
                    problems.append(f"faults[{i}].thrusters: no thruster named {t!r}; thrusters: "
                                    f"{', '.join(names)}" + _suggest(t, names))
        labels = Counter(label for gen in generators for label, _ in gen.cases(names))
        dup = [label for label, c in labels.items() if c > 1]
        if dup:
            problems.append(f"faults: the generators make the same case more than once: {', '.join(dup[:5])}"
                            + (f" and {len(dup) - 5} more" if len(dup) > 5 else ""))
    if problems:
        raise SweepError(problems, source)
    return SweepSpec(name=name, description=description, path=path, text=text, scenario_path=scenario_path,
                     scenario_text=scenario_text, scenario_data=scenario_data, thruster_names=names,
                     allocators=tuple(allocators), seeds=tuple(seeds), grid=grid, random=random,
                     random_samples=samples if random else 1, random_seed=rseed, faults=tuple(generators),
                     baseline=baseline, metrics=tuple(metrics))


# --------------------------------------------------------------------------------------------
# Expansion: variants and cells

@dataclass
class Cell:
    """One scenario variant flown with one seed (every allocator)."""

    id: str
    variant: int
    seed: int
    sample: int | None                      # random sample index (None without [random])
    params: dict[str, Any]                  # grid values, random draws, "faults": case label
    text: str                               # the cell's scenario TOML

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def label(self, keys: Sequence[str] | None = None, seed: bool = True) -> str:
        """'key=value, ..., sample=i, seed=s' over `keys` (default: every parameter)."""
        keys = list(self.params) if keys is None else keys
        parts = [f"{k}={_show(self.params[k])}" for k in keys if k in self.params]
        if self.sample is not None:
            parts.append(f"sample={self.sample}")
        return ", ".join(parts + ([f"seed={self.seed}"] if seed else []))


def sample_random(spec: SweepSpec) -> list[dict[str, Any]]:
    """The random draws, one dict per sample: np.random.default_rng(seed), keys in file order."""
    if not spec.random:
        return [{}]
    import numpy as np

    rng = np.random.default_rng(spec.random_seed)
    return [{key: dist.draw(rng) for key, dist in spec.random.items()} for _ in range(spec.random_samples)]


def fault_cases(spec: SweepSpec) -> list[tuple[str | None, list[dict]]]:
    if not spec.faults:
        return [(None, [])]
    return [case for gen in spec.faults for case in gen.cases(spec.thruster_names)]


def variant_id(index: int, count: int) -> str:
    return f"{index:0{max(4, len(str(count - 1)))}d}"


def expand(spec: SweepSpec) -> list[Cell]:
    """Every cell, in order (grid points, last key fastest; then samples; fault cases; seeds)."""
    points = list(itertools.product(*spec.grid.values())) if spec.grid else [()]
    samples = sample_random(spec)
    cases = fault_cases(spec)
    count = len(points) * len(samples) * len(cases)
    cells = []
    v = 0
    for point in points:
        for s, draw in enumerate(samples):
            for label, faults in cases:
                params = dict(zip(spec.grid, point))
                params.update(draw)
                if label is not None:
                    params["faults"] = label
                vid = variant_id(v, count)
                for seed in spec.seeds:
                    cid = f"{vid}-s{seed}"
                    text = _cell_text(spec, cid, params, faults, seed, s if spec.random else None)
                    cells.append(Cell(cid, v, seed, s if spec.random else None, params, text))
                v += 1
    return cells


def _cell_text(spec: SweepSpec, cid: str, params: dict, faults: list[dict], seed: int,
               sample: int | None) -> str:
    data = copy.deepcopy(spec.scenario_data)
    shown = ", ".join(f"{k} = {_show(v)}" for k, v in params.items())
    data["name"] = f"{spec.name}-{cid}"
    base = data.get("description", "")
    data["description"] = (f"{base} | " if base else "") + f"sweep {spec.name}, cell {cid}: " + \
        ", ".join(p for p in [shown, "" if sample is None else f"sample {sample}", f"seed {seed}"] if p)
    for key, value in params.items():
        if key != "faults":
            set_key(data, key, value)
    if faults:
        existing = data.get("faults", [])
        if isinstance(existing, list):       # anything else: parse_scenario names the problem
            data["faults"] = existing + copy.deepcopy(faults)
    sim = data.setdefault("simulation", {})
    if isinstance(sim, dict):
        sim["seed"] = seed
    comment = re.sub(r"[\x00-\x1f\x7f]", " ", f"({shown or 'no parameters'}; seed {seed})")
    header = (f"# Generated by allocbench sweep {spec.name!r}, cell {cid}, from {spec.scenario_path.name}\n"
              f"# {comment}.\n")
    return header + dump_toml(data)


def validate(spec: SweepSpec, cells: list[Cell]) -> dict[int, Any]:
    """Parse every variant (first seed) and apply the runner's resource limit; raise SweepError
    naming each invalid variant by its parameters. Returns {variant: Scenario}."""
    from ..execution.runner import DEFAULT_MAX_TIMESERIES_BYTES, RunRefused, check_resources
    from ..model.scenario import ScenarioError, parse_scenario

    first: dict[int, Cell] = {}
    for c in cells:
        first.setdefault(c.variant, c)
    bad: list[tuple[Cell, list[str]]] = []
    parsed: dict[int, Any] = {}
    for v, c in first.items():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sc = parse_scenario(c.text, f"cell {c.id}")
            check_resources(sc, DEFAULT_MAX_TIMESERIES_BYTES)
            parsed[v] = sc
        except ScenarioError as exc:
            bad.append((c, exc.problems))
        except RunRefused as exc:
            bad.append((c, [str(exc).split(": ", 1)[-1]]))
    if bad:
        counts = Counter(p for _, ps in bad for p in set(ps))
        everywhere = [p for p, n in counts.items() if n == len(first) and len(first) > 1]
        lines = [f"every cell ({len(first)} variants): {p}" for p in everywhere]
        keys = spec.swept
        for c, ps in bad:
            who = f"cell {variant_id(c.variant, len(first))}-s* ({c.label(keys, seed=False) or 'the only variant'})"
            lines += [f"{who}: {p}" for p in ps if p not in everywhere]
        raise SweepError(lines, str(spec.path))
    return parsed


def prepare(path: str | Path) -> tuple[SweepSpec, list[Cell], dict[int, Any]]:
    """Load the sweep file, expand its cells and validate every variant (raises SweepError):
    (spec, cells, {variant: Scenario})."""
    spec = load_sweep(path)
    cells = expand(spec)
    return spec, cells, validate(spec, cells)


def describe(spec: SweepSpec, cells: list[Cell]) -> str:
    """'sweep file: 48 cells, 3 allocators (pinv, wls, admm); 24 variants x 2 seeds of <scenario>'."""
    variants = len({c.variant for c in cells})
    return (f"sweep file: {len(cells)} cells, {len(spec.allocators)} allocators ({', '.join(spec.allocators)}); "
            f"{variants} variants x {len(spec.seeds)} seeds of {spec.scenario_path}")


def is_sweep_file(path: str | Path) -> bool:
    """A TOML file with a top-level string `scenario` (the scenario it edits) is a sweep file;
    a scenario file has no such key. Unreadable or invalid TOML: False (the scenario loader names
    the problem)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return isinstance(data.get("scenario"), str)


# --------------------------------------------------------------------------------------------
# The cell function (runs in a worker: plain data in, plain data out)

def _machine() -> dict[str, Any]:
    from ..results import cpu_model

    return {"host": socket.gethostname(), "pid": os.getpid(), "cpu_model": cpu_model(),
            "cpu_cores": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}


def _run_record(run, wall_s: float) -> dict[str, Any]:
    return {"allocator": run.allocator, "status": run.status, "message": run.message,
            "metrics": dict(run.metrics), "timeseries": run.timeseries, "setup_time_s": run.setup_time_s,
            "info": dict(run.info), "wall_s": wall_s}


def _error_text(exc: BaseException) -> str:
    from ..allocators.base import AllocatorError

    return str(exc) if isinstance(exc, AllocatorError) else f"{type(exc).__name__}: {exc}"


def run_cell(task: dict[str, Any]) -> dict[str, Any]:
    """Fly one cell: every allocator of `task["allocators"]` on the scenario `task["text"]`.

    task: {"cell": id, "text": scenario TOML, "allocators": [...], "tolerance": preset or None}.
    Returns {"cell", "status": "ok", "calibration_ns", "machine", "wall_s", "runs": [...]}, each run
    {"allocator", "status", "message"} plus, for a flight, "metrics", "timeseries" (DataFrame),
    "setup_time_s", "info", "wall_s". An allocator that raises is recorded as `error`, as in the runner.
    """
    from ..model.scenario import parse_scenario
    from ..sim.loop import simulate
    from ..sim.timing import calibration_ns

    start = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = parse_scenario(task["text"], f"cell {task['cell']}")
    calibration = calibration_ns()
    runs = []
    for name in task["allocators"]:
        t0 = time.monotonic()
        try:
            run = simulate(scenario, name, tolerance=task.get("tolerance"))
        except Exception as exc:             # a broken allocator is recorded, the cell goes on
            runs.append({"allocator": name, "status": "error", "message": _error_text(exc)})
            continue
        runs.append(_run_record(run, time.monotonic() - t0))
    return {"cell": task["cell"], "status": "ok", "calibration_ns": calibration, "machine": _machine(),
            "wall_s": time.monotonic() - start, "runs": runs}


def _cell_failure(task: dict, status: str, message: str) -> dict[str, Any]:
    return {"cell": task["cell"], "status": status, "message": message, "machine": None,
            "runs": [{"allocator": a, "status": status, "message": message} for a in task["allocators"]]}


def run_cell_isolated(task: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
    """run_cell with each allocator in its own worker process (allocbench.execution.isolate.fly_one): a crash
    or hang ends only that allocator's flight (`crashed` / `timeout`), the others are kept."""
    from ..execution.isolate import fly_one
    from ..model.scenario import parse_scenario
    from ..sim.timing import calibration_ns

    start = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = parse_scenario(task["text"], f"cell {task['cell']}")
    runs = []
    for name in task["allocators"]:
        res = fly_one(scenario, name, tolerance=task.get("tolerance"), timeout=timeout)
        if res.status == "ok":
            res.run.scenario = scenario
            runs.append(_run_record(res.run, res.wall_s))
        else:
            runs.append({"allocator": name, "status": res.status, "message": res.message})
    machine = _machine()
    machine["isolated"] = True
    return {"cell": task["cell"], "status": "ok", "calibration_ns": calibration_ns(), "machine": machine,
            "wall_s": time.monotonic() - start, "runs": runs}


def _worker_info() -> dict[str, Any]:
    """Run on every Dask worker before the sweep: imports, warms the compiled dynamics up, reports."""
    import allocbench

    from ..dynamics import warm_up

    warm_up()
    return {"allocbench": allocbench.__version__, "host": socket.gethostname(),
            "python": platform.python_version()}


# --------------------------------------------------------------------------------------------
# Writing and reading cell folders

def cell_folder(out: Path, cell_id: str) -> Path:
    return Path(out) / "cells" / cell_id


def write_cell(out: Path, cell: Cell, result: dict[str, Any], command: list[str] | None = None) -> Path:
    """Write one cell's results folder (results.RunWriter) from run_cell's result, as runner.fly does:
    authority notes appended to every outcome message, failures recorded in the manifest."""
    import pandas as pd  # noqa: F401  (timeseries are DataFrames)

    from ..results import RunWriter
    from ..execution.runner import authority_notes
    from ..model.scenario import parse_scenario
    from ..sim.loop import Run

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = parse_scenario(cell.text, str(cell_folder(out, cell.id) / "scenario.toml"))
    notes = authority_notes(scenario)
    folder = cell_folder(out, cell.id)
    calibration = result.get("calibration_ns") or float("nan")
    writer = RunWriter(folder, scenario, calibration, command)
    machine = result.get("machine")
    if machine:          # the manifest describes the machine that flew the cell
        for key in ("cpu_model", "cpu_cores", "platform", "python"):
            writer.manifest[key] = machine[key]
        writer.manifest["host"] = machine["host"]
    writer.manifest["sweep_cell"] = {"id": cell.id, "variant": cell.variant, "seed": cell.seed,
                                     "sample": cell.sample, "params": cell.params}
    complete = False
    try:
        for r in result["runs"]:
            message = "; ".join([m for m in [r.get("message", "")] if m] + notes)
            if "timeseries" in r:
                info = dict(r.get("info", {}))
                if machine:
                    info["worker"] = {"host": machine["host"], "pid": machine["pid"],
                                      "wall_s": round(r.get("wall_s", 0.0), 4)}
                run = Run(scenario=scenario, allocator=r["allocator"], timeseries=r["timeseries"],
                          metrics=r["metrics"], status=r["status"], message=message,
                          setup_time_s=r.get("setup_time_s", 0.0), info=info)
                writer.add(run)
            else:
                writer.add_failure(r["allocator"], r["status"], message)
        complete = True
    finally:
        writer.close(complete)
    return folder


def cell_complete(out: Path, cell: Cell, allocators: Sequence[str]) -> bool:
    """Is the cell's folder complete for `allocators` (the --resume rule, module docstring)?"""
    from ..results import ResultsError, file_stem, read_manifest

    folder = cell_folder(out, cell.id)
    try:
        m = read_manifest(folder)
    except ResultsError:
        return False
    if not m.get("complete") or m.get("scenario_sha256") != cell.sha256:
        return False
    if not (folder / "metrics.csv").exists():
        return False
    for a in allocators:
        entry = m.get("allocators", {}).get(a)
        if not entry or entry.get("outcome") not in WITH_DATA:
            return False
        if not (folder / "timeseries" / f"{file_stem(a)}.parquet").exists():
            return False
    return True


@dataclass
class CellOutcome:
    """What happened to one cell."""

    id: str
    params: dict[str, Any]
    seed: int
    status: str                         # completed | diverged | failed | error | crashed | timeout (worst)
    outcomes: dict[str, str] = field(default_factory=dict)     # allocator -> outcome
    messages: dict[str, str] = field(default_factory=dict)
    skipped: bool = False               # resumed: already complete, not flown again
    host: str | None = None
    wall_s: float | None = None


_SEVERITY = {"completed": 0, "diverged": 1, "failed": 2, "error": 3, "timeout": 4, "crashed": 5}


def _cell_outcome(out: Path, cell: Cell, skipped: bool = False, result: dict | None = None) -> CellOutcome:
    from ..results import ResultsError, read_manifest

    try:
        allocs = read_manifest(cell_folder(out, cell.id)).get("allocators", {})
    except ResultsError:
        allocs = {}
    outcomes = {a: e.get("outcome", "missing") for a, e in allocs.items()}
    messages = {a: e.get("message", "") for a, e in allocs.items() if e.get("message")}
    status = max(outcomes.values(), key=lambda s: _SEVERITY.get(s, len(_SEVERITY)), default="missing")
    machine = (result or {}).get("machine") or {}
    return CellOutcome(cell.id, cell.params, cell.seed, status, outcomes, messages, skipped,
                       machine.get("host"), (result or {}).get("wall_s"))


# --------------------------------------------------------------------------------------------
# Executors. Each calls on_result(task, result) in this process as cells finish.

_START_QUEUE = None


def _pool_init(queue, parent: int) -> None:
    """Local pool worker start-up: Ctrl-C is the parent's business, and the worker dies with the
    sweep process `parent` (isolate.die_with_parent); import and warm up once."""
    import signal

    from ..execution.isolate import die_with_parent

    global _START_QUEUE
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)
    _START_QUEUE = queue
    from ..dynamics import warm_up
    from ..sim.loop import simulate  # noqa: F401

    warm_up()


def _pool_cell(task: dict[str, Any]) -> dict[str, Any]:
    if _START_QUEUE is not None:
        _START_QUEUE.put((task["cell"], os.getpid()))
    return run_cell(task)


def _kill(pid: int) -> None:
    import signal

    with contextlib.suppress(OSError):
        os.kill(pid, signal.SIGKILL)


def _run_local(tasks: list[dict], workers: int, timeout: float | None,
               on_result: Callable[[dict, dict], None], notes: list[str]) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    pending = deque(tasks)
    dead_pools = 0                        # consecutive pools that broke before any cell started
    while pending:
        starts = ctx.SimpleQueue()        # written synchronously: a cell that crashed had said it started
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_pool_init,
                                   initargs=(starts, os.getpid()))
        inflight: dict[Any, dict] = {}
        started: dict[str, tuple[int, float]] = {}        # cell -> (pid, monotonic start)
        killed: dict[str, str] = {}                       # cell -> timeout message
        suspects: list[dict] = []
        broken = False
        try:
            while (pending and not broken) or inflight:
                while pending and not broken and len(inflight) < workers:
                    task = pending.popleft()
                    inflight[pool.submit(_pool_cell, task)] = task
                done, _ = wait(list(inflight), timeout=POLL_S, return_when=FIRST_COMPLETED)
                while not starts.empty():
                    cid, pid = starts.get()
                    started[cid] = (pid, time.monotonic())
                for fut in done:
                    task = inflight.pop(fut)
                    cid = task["cell"]
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        if cid in killed:
                            on_result(task, _cell_failure(task, "timeout", killed[cid]))
                        elif cid in started and not killed:
                            suspects.append(task)
                        else:
                            pending.appendleft(task)       # had not started, or an innocent bystander
                        continue
                    except Exception as exc:               # the cell function itself failed (a bug)
                        result = _cell_failure(task, "error", f"cell failed: {type(exc).__name__}: {exc}")
                    on_result(task, result)
                if timeout is not None:
                    now = time.monotonic()
                    for fut, task in inflight.items():
                        cid = task["cell"]
                        if cid in started and cid not in killed and now - started[cid][1] > timeout:
                            killed[cid] = (f"the cell ran past the {timeout:g} s limit; its worker "
                                           f"process was killed")
                            _kill(started[cid][0])
        except BaseException:
            for cid, (pid, _) in started.items():         # Ctrl-C: no worker outlives the sweep
                if any(t["cell"] == cid for t in inflight.values()):
                    _kill(pid)
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True, cancel_futures=True)
        starts.close()
        dead_pools = dead_pools + 1 if broken and not started else 0
        if dead_pools >= 2:
            raise SweepError(["the local worker processes die at start-up, before running any cell (a "
                              "script that calls run_sweep needs an `if __name__ == \"__main__\":` guard: "
                              "workers are spawned and import the main module)"])
        if suspects:
            notes.append(f"a local worker process died; {len(suspects)} cell(s) that were running "
                         f"({', '.join(t['cell'] for t in suspects)}) were flown again one allocator "
                         f"per isolated process")
            for task in suspects:
                on_result(task, run_cell_isolated(task, timeout))


def _end_worker_process() -> None:
    os._exit(75)


def _processing_on(key, dask_scheduler=None) -> str | None:
    ts = dask_scheduler.tasks.get(key)
    return ts.processing_on.address if ts is not None and ts.processing_on is not None else None


def _run_dask(tasks: list[dict], scheduler: str | None, workers: int | None, timeout: float | None,
              on_result: Callable[[dict, dict], None], notes: list[str]) -> None:
    try:
        from distributed import Client, LocalCluster, wait
        from distributed.scheduler import KilledWorker
    except ImportError as exc:
        raise SweepError([f"--executor dask needs dask.distributed ({exc}); install it with "
                          "pip install 'allocbench[dask]'"]) from None
    import uuid

    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError) as exc:
                raise SweepError([f"--scheduler {scheduler}: cannot connect: {exc}"]) from None
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None)
            client = Client(cluster)
    except BaseException:
        if cluster is not None:
            cluster.close()
        raise
    try:
        try:
            client.wait_for_workers(1, timeout=120)
        except TimeoutError:
            raise SweepError([f"no Dask worker joined the scheduler {scheduler or '(LocalCluster)'} "
                              "within 120 s"]) from None
        try:
            infos = client.run(_worker_info)
        except Exception as exc:
            raise SweepError([f"the Dask workers cannot run allocbench: {type(exc).__name__}: {exc} "
                              "(install allocbench, the same version, on every worker)"]) from None
        import allocbench

        other = sorted({i["allocbench"] for i in infos.values()} - {allocbench.__version__})
        if other:
            notes.append(f"some Dask workers run allocbench {', '.join(other)}, this process "
                         f"{allocbench.__version__}")
        nthreads = client.nthreads()
        if any(n > 1 for n in nthreads.values()):
            notes.append("some Dask workers have more than one thread: cells share a process there, so "
                         "solve times are less reliable (start workers with --nthreads 1)")
        pending = deque(tasks)
        inflight: dict[Any, tuple[dict, float]] = {}
        tag = uuid.uuid4().hex[:8]
        while pending or inflight:
            window = max(1, sum(client.nthreads().values()))
            while pending and len(inflight) < window:
                task = pending.popleft()
                fut = client.submit(run_cell, task, key=f"allocbench-cell-{task['cell']}-{tag}", pure=False)
                inflight[fut] = (task, time.monotonic())
            try:
                done = wait(list(inflight), timeout=POLL_S, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                done = set()
            for fut in done:
                task, _ = inflight.pop(fut)
                if fut.status == "finished":
                    result = fut.result()
                else:
                    exc = fut.exception() if fut.status == "error" else None
                    if isinstance(exc, KilledWorker):
                        first = str(exc).split(". ")[0].replace(f"task {fut.key!r} ", "the cell ")
                        result = _cell_failure(task, "crashed", f"the Dask worker process died running "
                                               f"this cell (KilledWorker: {first})")
                    elif isinstance(exc, KeyboardInterrupt):
                        raise KeyboardInterrupt
                    elif exc is not None:
                        result = _cell_failure(task, "error", f"cell failed on Dask: {type(exc).__name__}: {exc}")
                    else:
                        result = _cell_failure(task, "error", f"cell {fut.status} on Dask")
                fut.release()
                on_result(task, result)
            if timeout is not None:
                now = time.monotonic()
                for fut, (task, t0) in list(inflight.items()):
                    if now - t0 <= timeout:
                        continue
                    del inflight[fut]
                    address = None
                    with contextlib.suppress(Exception):
                        address = client.run_on_scheduler(_processing_on, fut.key)
                    fut.cancel()
                    if address:
                        # A hung solver holds the worker's only thread: end its process (the nanny
                        # starts a fresh one). Client.restart_workers waits for the worker to come
                        # back under its old address, which a LocalCluster worker never does.
                        with contextlib.suppress(Exception):
                            client.run(_end_worker_process, workers=[address], wait=False)
                    what = (f"its worker process ({address}) was ended; its nanny starts a new one" if address
                            else "it was cancelled")
                    on_result(task, _cell_failure(task, "timeout", f"the cell ran past the {timeout:g} s "
                                                  f"limit on Dask; {what}"))
    finally:
        with contextlib.suppress(Exception):
            client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()


# --------------------------------------------------------------------------------------------
# run_sweep

@dataclass
class SweepResult:
    name: str
    folder: Path
    cells: list[CellOutcome]
    ran: list[str]                      # cells flown by this call, in completion order
    skipped: list[str]                  # cells already complete (--resume)
    csv: Path
    summary_csv: Path
    markdown: Path
    figures: list[Path]
    executor: str
    workers: int | None
    wall_s: float                       # executing the cells
    total_s: float                      # the whole call, validation and report included
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No allocator in any cell failed to fly (error, crashed, timeout); `diverged` and `failed`
        (too many failed steps) are results."""
        return not any(s in NOT_FLOWN_OUTCOMES for c in self.cells for s in c.outcomes.values())


def _sweep_index(spec: SweepSpec, cells: list[Cell], attainable: dict[int, dict]) -> dict[str, Any]:
    return {
        "schema": SWEEP_SCHEMA, "name": spec.name, "description": spec.description,
        "sweep_file": str(spec.path), "sweep_sha256": spec.sha256, "scenario": str(spec.scenario_path),
        "allocators": list(spec.allocators), "seeds": list(spec.seeds), "baseline": spec.baseline,
        "metrics": list(spec.metrics), "grid": spec.grid,
        "random": {k: {"distribution": d.describe()} for k, d in spec.random.items()},
        "random_samples": spec.random_samples if spec.random else None,
        "random_seed": spec.random_seed if spec.random else None,
        "faults": [f.__dict__ | {"thrusters": list(f.thrusters) if f.thrusters else None} for f in spec.faults],
        "swept": spec.swept, "point_keys": spec.point_keys,
        "cells": [{"id": c.id, "variant": c.variant, "seed": c.seed, "sample": c.sample, "params": c.params,
                   "scenario_sha256": c.sha256} for c in cells],
        "attainable": {str(v): a for v, a in attainable.items()},
    }


def attainable_extremes(scenario) -> dict[str, float]:
    """Per-axis extremes of the attainable pure wrenches once every fault of the scenario has
    happened (envelope.degraded_box + thrusters.attainable_maxima), and the rank of the working set."""
    import numpy as np

    from ..analysis.envelope import degraded_box
    from ..model.thrusters import attainable_maxima, configuration_matrix, thrust_limits

    K = configuration_matrix(scenario)
    f_min, f_max = thrust_limits(scenario)
    Kd, lo, hi = degraded_box(K, f_min, f_max, scenario.thrusters.names, scenario.faults)
    free = lo != hi
    ext = attainable_maxima(Kd, lo, hi)
    out = {"attainable_rank": float(np.linalg.matrix_rank(Kd[:, free], tol=1e-9)) if free.any() else 0.0}
    for j, dof in enumerate(DOFS):
        out[f"attainable_{dof}_min"] = float(ext[j, 0])
        out[f"attainable_{dof}_max"] = float(ext[j, 1])
    return out


def run_sweep(path: str | Path, executor: str = "local", scheduler: str | None = None,
              workers: int | None = None, out: str | Path | None = None, resume: bool = False,
              baseline: str | None = None,
              progress: Callable[[int, int, CellOutcome | None], None] | None = None, *,
              timeout: float | None = None, command: list[str] | None = None) -> SweepResult:
    """Run the sweep file at `path` (module docstring) and write <out>/ (default results/sweep-<name>).

    executor: "local" (process pool of `workers`, default os.cpu_count()) or "dask" (the cluster at
        `scheduler`, e.g. "tcp://10.0.0.1:8786", or a LocalCluster of `workers` processes).
    baseline: the allocator of the paired differences (default: the file's `baseline`, else the
        first allocator). timeout: seconds one cell may run (None: no limit).
    progress(done, total, cell): called once with (0, total, None), then after every cell flown
        (total counts the cells to fly, resumed ones excluded).
    Raises SweepError (every problem, before anything runs or any file is written) for an invalid
    sweep file, invalid cells or options; KeyboardInterrupt after keeping every finished cell.
    """
    from ..results import atomic_write_text

    t_start = time.monotonic()
    problems = []
    if executor not in EXECUTORS:
        problems.append(f"--executor: unknown executor {executor!r}; expected local or dask")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        problems.append(f"--workers: expected an integer >= 1, got {workers!r}")
    if timeout is not None and not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        problems.append(f"--timeout: expected a finite number of seconds > 0, got {timeout!r}")
    if scheduler is not None and executor != "dask":
        problems.append("--scheduler is only used with --executor dask")
    if problems:
        raise SweepError(problems)
    spec, cells, scenarios = prepare(path)      # raises before anything runs
    if baseline is not None and baseline not in spec.allocators:
        raise SweepError([f"--baseline: {baseline!r} is not one of the sweep's allocators "
                          f"({', '.join(spec.allocators)})"], str(spec.path))
    baseline = baseline or spec.baseline or spec.allocators[0]
    out = Path(out) if out is not None else Path("results") / f"sweep-{spec.name}"
    index_path = out / "sweep.json"
    if out.exists() and any(out.iterdir()) and not index_path.exists():
        raise SweepError([f"--out {out}: the folder exists and is not a sweep folder (no sweep.json); "
                          "choose another"])
    notes: list[str] = []
    if scheduler is not None and workers is not None:
        notes.append("--workers is ignored with --scheduler: the cluster has its own workers")

    attainable: dict[int, dict] = {}
    if spec.faults:
        for v, sc in scenarios.items():
            attainable[v] = attainable_extremes(sc)
    if not resume and (out / "cells").exists():
        shutil.rmtree(out / "cells")
    out.mkdir(parents=True, exist_ok=True)
    index = _sweep_index(spec, cells, attainable)
    atomic_write_text(index_path, json.dumps(index, indent=1, default=str) + "\n")

    todo = [c for c in cells if not (resume and cell_complete(out, c, spec.allocators))]
    skipped = [c.id for c in cells if c not in todo]
    by_id = {c.id: c for c in cells}
    tasks = [{"cell": c.id, "text": c.text, "allocators": list(spec.allocators), "tolerance": None}
             for c in todo]
    command = command if command is not None else sys.argv
    ran: list[str] = []
    outcomes: dict[str, CellOutcome] = {}
    if progress is not None:
        progress(0, len(tasks), None)

    def on_result(task: dict, result: dict) -> None:
        cell = by_id[task["cell"]]
        write_cell(out, cell, result, command)
        ran.append(cell.id)
        outcomes[cell.id] = _cell_outcome(out, cell, result=result)
        if progress is not None:
            progress(len(ran), len(tasks), outcomes[cell.id])

    n_workers = workers or os.cpu_count() or 1
    if scheduler is None:
        n_workers = max(1, min(n_workers, len(tasks)))
    t_run = time.monotonic()
    if tasks:
        if executor == "local":
            _run_local(tasks, n_workers, timeout, on_result, notes)
        else:
            _run_dask(tasks, scheduler, None if scheduler else n_workers, timeout, on_result, notes)
    wall = time.monotonic() - t_run
    for c in cells:
        if c.id not in outcomes:
            outcomes[c.id] = _cell_outcome(out, c, skipped=True)
    index["last_run"] = {"executor": executor, "scheduler": scheduler,
                         "workers": None if scheduler else n_workers, "wall_s": round(wall, 3),
                         "cells_flown": len(ran), "cells_skipped": len(skipped), "timeout_s": timeout,
                         "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                         "notes": notes}
    atomic_write_text(index_path, json.dumps(index, indent=1, default=str) + "\n")
    report = write_sweep_report(out, baseline=baseline)
    return SweepResult(spec.name, out, [outcomes[c.id] for c in cells], ran, skipped, report["csv"],
                       report["summary_csv"], report["markdown"], report["figures"], executor,
                       None if scheduler else n_workers, wall, time.monotonic() - t_start, notes)


# --------------------------------------------------------------------------------------------
# sweep.csv, aggregates, sweep.md and figures (from the cell folders and sweep.json alone)

def read_index(out: Path) -> dict[str, Any]:
    from ..results import ResultsError

    path = Path(out) / "sweep.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultsError(f"{out}: not a sweep folder (no sweep.json)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None


def collect(out: Path, index: dict[str, Any] | None = None):
    """The sweep.csv table: one row per (cell, allocator), from the cell folders.

    Columns: cell, variant, seed, [sample], one per parameter (grid and random keys, faults),
    allocator, outcome, message, every metric (metrics.UNITS order), and attainable_* for fault sweeps.
    The outcome and message are the cell manifest's; an allocator the manifest does not list has
    outcome `missing` and a message saying why (no folder: not flown yet; else interrupted).
    """
    import pandas as pd

    from ..sim.metrics import UNITS
    from ..results import ResultsError, read_manifest, read_metrics

    index = index or read_index(out)
    param_keys: list[str] = []
    for c in index["cells"]:
        for k in c["params"]:
            if k not in param_keys:
                param_keys.append(k)
    has_sample = any(c["sample"] is not None for c in index["cells"])
    rows = []
    seen_metrics: list[str] = []
    for c in index["cells"]:
        folder = cell_folder(out, c["id"])
        try:
            allocs = read_manifest(folder).get("allocators", {})
            absent = "not in the cell's manifest: the cell was interrupted before this allocator finished"
        except ResultsError as exc:
            allocs, absent = {}, "the cell was not flown (no results folder)" if not folder.exists() else str(exc)
        try:                                 # no metrics.csv when no allocator of the cell flew
            metrics = read_metrics(folder)
        except ResultsError:
            metrics = pd.DataFrame(columns=["allocator", "metric", "value"])
        by_alloc = {a: dict(zip(g["metric"], g["value"])) for a, g in metrics.groupby("allocator", sort=False)}
        for a in index["allocators"]:
            row: dict[str, Any] = {"cell": c["id"], "variant": c["variant"], "seed": c["seed"]}
            if has_sample:
                row["sample"] = c["sample"]
            for k in param_keys:
                v = c["params"].get(k)
                row[k] = v if v is None or isinstance(v, (int, float, str)) else json.dumps(v)
            entry = allocs.get(a, {})
            row["allocator"] = a
            row["outcome"] = entry.get("outcome", "missing")
            row["message"] = entry.get("message", "") if entry else absent
            values = by_alloc.get(a, {}) if row["outcome"] in WITH_DATA else {}
            for m, v in values.items():
                if m not in seen_metrics:
                    seen_metrics.append(m)
                row[m] = float(v)
            row.update(index.get("attainable", {}).get(str(c["variant"]), {}))
            rows.append(row)
    df = pd.DataFrame(rows)
    metric_cols = [m for m in UNITS if m in seen_metrics] + [m for m in seen_metrics if m not in UNITS]
    for m in metric_cols:
        if m not in df:
            df[m] = float("nan")
    att = [col for col in df.columns if col.startswith("attainable_")]
    lead = ["cell", "variant", "seed"] + (["sample"] if has_sample else []) + param_keys + \
        ["allocator", "outcome", "message"]
    return df[[col for col in lead if col in df.columns] + metric_cols + att]


@functools.lru_cache(maxsize=None)
def _t_quantile(q: float, dof: int) -> float:
    from scipy.special import stdtrit          # Student t quantile (lighter than scipy.stats)

    return float(stdtrit(dof, q))


def metric_range(metric: str) -> tuple[float, float]:
    """The values a metric of metrics.UNITS can take: [0, 1] for saturation_fraction, any value for
    cost_gap_rel_max ((J(f) - J*) / max(1, |J*|) rounds below 0 at the optimum), [0, inf) for every
    other (norms, sums of magnitudes, counts, times)."""
    if metric == "saturation_fraction":
        return 0.0, 1.0
    if metric == "cost_gap_rel_max":
        return -math.inf, math.inf
    return 0.0, math.inf


def t_interval(values, confidence: float = CONFIDENCE,
               bounds: tuple[float, float] = (-math.inf, math.inf)) -> tuple[float, float, float, int]:
    """(mean, low, high, n) of the finite values: mean +- t(1 - a/2, n - 1) s / sqrt(n), clipped to
    `bounds` (the range of the quantity: a mean cannot lie outside it); NaN bounds for
    n < MIN_N_INTERVAL (two values give t(0.975, 1) = 12.7 s / sqrt(2): no usable interval), all NaN
    for n = 0."""
    import numpy as np

    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    mean = float(x.mean())
    if n < MIN_N_INTERVAL:
        return mean, math.nan, math.nan, n
    half = float(_t_quantile(0.5 + confidence / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return mean, max(mean - half, bounds[0]), min(mean + half, bounds[1]), n


def _points(index: dict) -> list[tuple]:
    """The grid points (values of point_keys) in cell order."""
    seen: dict[str, tuple] = {}
    for c in index["cells"]:
        p = tuple(c["params"].get(k) for k in index["point_keys"])
        seen.setdefault(json.dumps(p, default=str), p)
    return list(seen.values())


def _point_of(index: dict) -> dict[str, str]:
    """cell id -> JSON key of its grid point."""
    return {c["id"]: json.dumps(tuple(c["params"].get(k) for k in index["point_keys"]), default=str)
            for c in index["cells"]}


def summarize(df, index: dict, baseline: str | None):
    """Tidy aggregates: kind (mean | diff | degradation), the point keys, allocator, metric,
    n, mean, ci_low, ci_high (95 % t-interval over the replicates; for kind mean clipped to the
    metric's range); `_point` is the grid point's JSON key (dropped from summary.csv). Only
    completed flights count: n says how many entered."""
    import pandas as pd

    point_keys = index["point_keys"]
    metrics = [m for m in index["metrics"] if m in df.columns]
    pk = _point_of(index)
    df = df.assign(_point=df["cell"].map(pk))
    for m in metrics:               # a diverged flight's metrics cover only the time before it diverged
        df.loc[df["outcome"] != "completed", m] = float("nan")
    points = _points(index)
    rows = []

    def add(kind, point, allocator, metric, values):
        signed = (-math.inf, math.inf)       # differences take either sign
        mean, lo, hi, n = t_interval(values, bounds=metric_range(metric) if kind == "mean" else signed)
        rows.append({"kind": kind, **dict(zip(point_keys, point)), "allocator": allocator, "metric": metric,
                     "n": n, "mean": mean, "ci_low": lo, "ci_high": hi,
                     "_point": json.dumps(point, default=str)})

    groups = {key: g for key, g in df.groupby("_point", sort=False)}
    for point in points:
        g = groups.get(json.dumps(point, default=str))
        if g is None:
            continue
        for a in index["allocators"]:
            ga = g[g["allocator"] == a]
            for m in metrics:
                add("mean", point, a, m, ga[m].tolist())
        if baseline is not None:
            base = g[g["allocator"] == baseline].set_index("cell")
            for a in index["allocators"]:
                if a == baseline:
                    continue
                ga = g[g["allocator"] == a].set_index("cell")
                for m in metrics:
                    d = (ga[m] - base[m].reindex(ga.index)).tolist()
                    add("diff", point, a, m, d)
    if "faults" in point_keys and any(c["params"].get("faults") == NO_FAULT for c in index["cells"]):
        other = [k for k in point_keys if k != "faults"]
        pair = ["seed", "sample"] if "sample" in df.columns else ["seed"]
        key_cols = [*other, *pair, "allocator"]
        ref = df[df["faults"] == NO_FAULT]
        for point in points:
            labels = dict(zip(point_keys, point))
            if labels["faults"] == NO_FAULT:
                continue
            g = df[df["_point"] == json.dumps(point, default=str)]
            merged = g.merge(ref, on=key_cols, suffixes=("", "_ref"), how="left")
            for a in index["allocators"]:
                ga = merged[merged["allocator"] == a]
                for m in metrics:
                    add("degradation", point, a, m, (ga[m] - ga[f"{m}_ref"]).tolist())
    return pd.DataFrame(rows, columns=["kind", *point_keys, "allocator", "metric", "n", "mean", "ci_low",
                                       "ci_high", "_point"])


def _interval_text(mean: float, lo: float, hi: float, n: int, signed: bool = False) -> str:
    from ..analysis.compare import fmt_number

    if n == 0:
        return "–"

    def f(x):
        s = fmt_number(x)
        return ("+" + s) if signed and x > 0 else s

    if math.isnan(lo):
        return f"{f(mean)} ({_too_few(n)})"
    text = f"{f(mean)} [{f(lo)}, {f(hi)}]"
    if signed and (lo > 0 or hi < 0):
        text = f"**{text}**"
    return text


def _too_few(n: int) -> str:
    return f"n = {n}: no interval"


def _slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_") or "parameter"


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


# Units of the scenario keys a sweep varies, by the key's last name (docs/scenario-format.md); keys
# ending in _deg are degrees; the others (model_error, iteration caps, weights) are dimensionless.
PARAMETER_UNITS = {"speed": "m/s", "vertical_speed": "m/s", "duration": "s", "ramp_time": "s", "period": "s",
                   "segment_time": "s", "dt": "s", "time_constant": "s", "time": "s", "radius": "m",
                   "min_thrust": "N", "max_thrust": "N", "mass": "kg", "buoyancy": "N", "volume": "m³",
                   "gravity": "m/s²", "water_density": "kg/m³", "natural_frequency": "rad/s",
                   "integral_gain": "1/s³"}


def parameter_label(key: str) -> str:
    """Axis label of a swept parameter: 'current.speed [m/s]', 'fault case'."""
    if key == "faults":
        return "fault case"
    name = parse_key(key)[-1][0]
    unit = "deg" if name.endswith("_deg") else PARAMETER_UNITS.get(name, "")
    return f"{key} [{unit}]" if unit else key


def parameter_figure(df, index: dict, key: str, metrics: list[str]):
    """Every metric of sweep.csv rows `df` against the swept parameter `key`, one line per allocator:
    the mean over the completed cells at each value with its 95 % t-interval as a band (clipped to
    the metric's range), the values themselves where n < MIN_N_INTERVAL (no band, noted in the
    panel), and an x at the foot of the panel with the count of the allocator's cells at that value
    that did not complete (not in the mean). A random parameter: every completed cell as a point."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.transforms import blended_transform_factory

    from ..analysis.compare import pretty_unit
    from ..sim.metrics import UNITS
    from ..analysis.styles import allocator_style

    cols = 2 if len(metrics) > 1 else 1
    rows = math.ceil(len(metrics) / cols)
    fig = Figure(figsize=(6.2 * cols, 3.6 * rows + 0.8), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    values_of = {c["id"]: c["params"].get(key) for c in index["cells"]}
    is_random = key in index.get("random", {})
    if is_random and _numeric(list(values_of.values())):
        xs: list = []
        pos_of = {cid: float(v) for cid, v in values_of.items()}
    else:                   # grid values in file order; fault cases and random choices as they come
        xs = index["grid"][key] if key in index["grid"] else list(
            {json.dumps(v, default=str): v for v in values_of.values()}.values())
        at = {json.dumps(v, default=str): float(v) if _numeric(xs) else float(i) for i, v in enumerate(xs)}
        pos_of = {cid: at[json.dumps(v, default=str)] for cid, v in values_of.items()}
    cell_pos = df["cell"].map(pos_of)
    ok = df["outcome"] == "completed"
    allocators = index["allocators"]
    for ax, m in zip(axes, metrics):
        few: set[int] = set()
        foot = blended_transform_factory(ax.transData, ax.transAxes)
        for i, a in enumerate(allocators):
            style = allocator_style(a)
            mine = df["allocator"] == a
            done = df[mine & ok]
            if is_random:
                ax.scatter(cell_pos[mine & ok], done[m], s=14, color=style["color"], alpha=0.8)
            else:
                groups = dict(list(done.groupby(cell_pos[mine & ok])))
                pos = sorted(set(pos_of.values()))
                stats = []                          # (mean, low, high) per value; NaN: nothing completed
                for p in pos:
                    values = groups[p][m].tolist() if p in groups else []
                    mean, lo, hi, n = t_interval(values, bounds=metric_range(m))
                    stats.append((mean, lo, hi))
                    if 0 < n < MIN_N_INTERVAL:
                        few.add(n)
                        ax.scatter([p] * len(values), values, s=12, facecolors="none", edgecolors=style["color"],
                                   lw=0.8)
                means, los, his = (np.asarray(col, dtype=float) for col in zip(*stats))
                ax.plot(pos, means, marker="o", ms=3.5, color=style["color"], linestyle=style["linestyle"], lw=1.4)
                ax.fill_between(pos, los, his, color=style["color"], alpha=0.18, lw=0)
            bad = Counter(cell_pos[mine & ~ok])
            y = 0.04 + 0.07 * i
            for p, k in sorted(bad.items()):
                ax.plot([p], [y], marker="x", ms=5, mew=1.2, ls="none", color=style["color"], transform=foot)
                ax.annotate(str(k), (p, y), xycoords=foot, xytext=(4, 0), textcoords="offset points",
                            fontsize=6.5, va="center", color=style["color"])
        if few:
            ax.text(0.01, 0.98, "; ".join(_too_few(n) for n in sorted(few)) + " (the values are shown)",
                    transform=ax.transAxes, fontsize=6.5, va="top", color="0.3")
        unit = pretty_unit(UNITS.get(m, ""))
        ax.set_title(m, fontsize=9)
        ax.set_ylabel(f"{m} [{unit}]" if unit else m, fontsize=8)
        ax.set_xlabel(parameter_label(key), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
        if xs and not _numeric(xs):
            ax.set_xticks(np.arange(len(xs)))
            ax.set_xticklabels([_show(v) for v in xs], rotation=90 if len(xs) > 6 else 0, fontsize=6)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    handles = []
    for a in allocators:
        style = allocator_style(a)
        mine = df["allocator"] == a
        k = int((mine & ~ok).sum())
        label = a + (f" ({k} of {int(mine.sum())} cells not completed)" if k else "")
        handles.append(Line2D([], [], color=style["color"], linestyle="none" if is_random else style["linestyle"],
                              marker="o", ms=3.5, label=label))
    if (~ok).any():
        left_out = "not drawn" if is_random else "not in the mean"
        handles.append(Line2D([], [], color="0.3", marker="x", ls="none", label="x k: k cells not completed "
                              f"at that value (diverged, failed, error, ...), {left_out}"))
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4), fontsize=8,
               title="allocator", title_fontsize=8)
    what = "each completed cell" if is_random else "mean and 95 % CI over the completed cells"
    fig.suptitle(f"{index['name']}: metrics vs {key} ({what})", fontsize=10)
    return fig


def write_sweep_report(out: str | Path, baseline: str | None = None) -> dict[str, Any]:
    """Rebuild sweep.csv, summary.csv, figures/*.png and sweep.md of a sweep folder from its files.

    Returns {"csv", "summary_csv", "markdown", "figures"} (paths)."""
    from ..analysis.compare import fmt_number, markdown_table, pretty_unit
    from ..sim.metrics import UNITS
    from ..results import atomic_write, atomic_write_text

    out = Path(out)
    index = read_index(out)
    baseline = baseline or index.get("baseline") or index["allocators"][0]
    df = collect(out, index)
    csv_path = out / "sweep.csv"
    atomic_write(csv_path, lambda p: df.to_csv(p, index=False))
    summary = summarize(df, index, baseline)
    summary_path = out / "summary.csv"
    atomic_write(summary_path, lambda p: summary.drop(columns="_point").to_csv(p, index=False))

    metrics = [m for m in index["metrics"] if m in df.columns]
    point_keys = index["point_keys"]
    figures = []
    for key in index["swept"]:
        if metrics:
            fig = parameter_figure(df, index, key, metrics[:PLOT_METRICS_MAX])
            figures.append(out / "figures" / f"{_slug(key)}.png")
            atomic_write(figures[-1], lambda p: fig.savefig(p, format="png"))

    cells = index["cells"]
    last = index.get("last_run", {})
    replicates = len(index["seeds"]) * (index.get("random_samples") or 1)
    lines = [f"# Sweep {index['name']}", ""]
    if index.get("description"):
        lines += [index["description"], ""]
    lines += [f"- sweep file: `{index['sweep_file']}` (sha256 {index['sweep_sha256'][:12]}); "
              f"scenario: `{index['scenario']}`",
              f"- allocators: {', '.join(index['allocators'])}; baseline of the paired differences: "
              f"**{baseline}**",
              f"- {len(cells)} cells = {len({c['variant'] for c in cells})} variants x "
              f"{len(index['seeds'])} seeds ({', '.join(map(str, index['seeds']))})"
              + (f" ; {index['random_samples']} random samples (seed {index['random_seed']}) per grid point"
                 if index.get("random_samples") else ""),
              f"- replicates per grid point: {replicates} (seeds"
              + (" x random samples" if index.get("random_samples") else "") + "); "
              f"intervals are 95 % t-intervals over the completed ones, clipped to the metric's range (>= 0; "
              f"saturation_fraction <= 1); none for n < {MIN_N_INTERVAL}; cells not completed (diverged, failed, "
              "error, ...) are not in any mean and are counted in the column *not completed*"]
    fixed = {k: v[0] for k, v in index["grid"].items() if len(v) == 1}
    if fixed:
        lines.append("- fixed settings: " + ", ".join(f"`{k}` = {_show(v)}" for k, v in fixed.items()))
    swept_grid = {k: v for k, v in index["grid"].items() if len(v) > 1}
    for k, v in swept_grid.items():
        lines.append(f"- swept: `{k}` in {', '.join(_show(x) for x in v)}")
    for k, d in index.get("random", {}).items():
        lines.append(f"- random: `{k}` {d['distribution']}")
    if index.get("faults"):
        gens = [f"{f['generator']}" + ("" if f["generator"] == NO_FAULT else
                                       f" ({f['kind']} at t = {f['time']:g} s)") for f in index["faults"]]
        n_cases = len({c["params"].get("faults") for c in cells})
        lines.append(f"- fault cases: {n_cases} from {', '.join(gens)}")
    if last:
        where = last.get("scheduler") or f"{last.get('workers')} worker(s)"
        lines.append(f"- last run: executor {last.get('executor')} ({where}), {last.get('cells_flown')} cells "
                     f"flown in {last.get('wall_s')} s, {last.get('cells_skipped')} already complete, "
                     f"{last.get('date_utc')}")
        for n in last.get("notes", []):
            lines.append(f"- note: {n}")
    lines.append("")

    # outcomes
    lines += ["## Outcomes", ""]
    outcome_names = ["completed", "diverged", "failed", "error", "crashed", "timeout", "missing"]
    counts = df.groupby(["allocator", "outcome"]).size()
    present = [o for o in outcome_names if o in set(df["outcome"])]
    rows = [[a] + [str(int(counts.get((a, o), 0))) for o in present] for a in index["allocators"]]
    lines += [markdown_table(["allocator", *present], rows), ""]
    bad = df[df["outcome"] != "completed"]
    if not bad.empty:
        shown = bad.head(40)
        lines += ["Cells not completed" + (f" (first 40 of {len(bad)})" if len(bad) > 40 else "") + ":", ""]
        lines += [markdown_table(["cell", *point_keys, "seed", "allocator", "outcome", "message"],
                                 align=["l"] * (len(point_keys) + 5),
                                 rows=[[r["cell"], *[_show(r[k]) for k in point_keys], str(r["seed"]), r["allocator"],
                                   r["outcome"], str(r["message"])[:200]] for _, r in shown.iterrows()]), ""]

    points = _points(index)
    header_points = point_keys or ["(all cells)"]

    def point_cells(point: tuple) -> list[str]:
        return [_show(v) for v in point] if point_keys else ["all"]

    def table(kind: str, metric: str) -> dict[str, dict[str, Any]]:
        sel = summary[(summary["kind"] == kind) & (summary["metric"] == metric)]
        out_: dict[str, dict[str, Any]] = {}
        for _, r in sel.iterrows():
            out_.setdefault(r["_point"], {})[r["allocator"]] = r
        return out_

    def interval(r, signed=False) -> str:
        return _interval_text(r["mean"], r["ci_low"], r["ci_high"], r["n"], signed) if r is not None else "–"

    keyed = df.assign(_point=df["cell"].map(_point_of(index)))
    by_point = {jp: g for jp, g in keyed.groupby("_point", sort=False)}

    def not_completed(point: tuple) -> str:
        """'admm: 1 diverged, 1 failed; wls: 2 timeout' for the cells of a grid point that did not complete."""
        g = by_point.get(json.dumps(point, default=str))
        bad = g[g["outcome"] != "completed"] if g is not None else df.iloc[:0]
        parts = []
        for a in index["allocators"]:
            counts = bad.loc[bad["allocator"] == a, "outcome"].value_counts(sort=False)
            if len(counts):
                parts.append(f"{a}: " + ", ".join(f"{n} {o}" for o, n in counts.items()))
        return "; ".join(parts) or "–"

    others = [a for a in index["allocators"] if a != baseline]
    for m in metrics:
        unit = pretty_unit(UNITS.get(m, ""))
        lines += [f"## {m}" + (f" [{unit}]" if unit else ""), "",
                  "Mean [95 % CI] over the completed replicates"
                  + (" (timing: machine-dependent)" if is_timing(m) else "")
                  + ".", ""]
        t = table("mean", m)
        rows = [point_cells(p) + [interval(t.get(json.dumps(p, default=str), {}).get(a))
                                  for a in index["allocators"]] + [not_completed(p)] for p in points]
        lines += [markdown_table([*header_points, *index["allocators"], "not completed"], rows,
                                 ["l"] * len(header_points) + ["r"] * len(index["allocators"]) + ["l"]), ""]
        if others:
            t = table("diff", m)
            rows = [point_cells(p) + [interval(t.get(json.dumps(p, default=str), {}).get(a), True) for a in others]
                    for p in points]
            lines += [f"Paired difference allocator − {baseline} (same cell), mean [95 % CI]; bold: the "
                      "interval excludes 0.", "",
                      markdown_table([*header_points, *[f"{a} − {baseline}" for a in others]], rows,
                                     ["l"] * len(header_points) + ["r"] * len(others)), ""]

    # fault cases
    att_cols = [c for c in df.columns if c.startswith("attainable_")]
    if "faults" in point_keys and att_cols:
        track = "position_rmse_m" if "position_rmse_m" in metrics else (metrics[0] if metrics else None)
        deg = table("degradation", track) if track else {}
        lines += ["## Fault cases", "",
                  "Per case: the rank of the working thrusters' K and the per-axis extremes of the attainable "
                  "pure wrench (min…max; N for X Y Z, N m for K M N; – where no pure wrench exists along the "
                  "axis) once the faults have happened"
                  + (f"; Δ {track} = case − no fault, paired on the seed and the other parameters, "
                     "mean [95 % CI] (bold: the interval excludes 0)" if deg else "")
                  + "; and the flights that did not complete.", ""]
        rows = []
        for p in points:
            jp = json.dumps(p, default=str)
            g = by_point.get(jp)
            if g is None:
                continue
            r = g.iloc[0]
            row = point_cells(p) + [fmt_number(r["attainable_rank"])]
            row += [f"{fmt_number(r[f'attainable_{d}_min'])}…{fmt_number(r[f'attainable_{d}_max'])}" for d in DOFS]
            if deg:
                is_ref = dict(zip(point_keys, p)).get("faults") == NO_FAULT
                row += ["(reference)" if is_ref else interval(deg.get(jp, {}).get(a), True)
                        for a in index["allocators"]]
            rows.append(row + [not_completed(p)])
        head = [*point_keys, "rank", *DOFS] + ([f"Δ {track} {a}" for a in index["allocators"]] if deg else [])
        lines += [markdown_table(head + ["not completed"], rows), ""]

    if figures:
        lines += ["## Figures", ""]
        for key, fig in zip(index["swept"], figures):
            rest = [k for k in index["swept"] if k != key]
            if key in index.get("random", {}):
                cap = f"Every completed cell's value against its draw of `{key}`, one colour per allocator."
            else:
                cap = (f"Mean over the completed cells at each value of `{key}` with its 95 % t-interval (band, "
                       "clipped to the metric's range), one line per allocator"
                       + (f"; pooled over {', '.join(f'`{k}`' for k in rest)} and the seeds" if rest
                          else "; over the seeds")
                       + f". Where fewer than {MIN_N_INTERVAL} cells completed the values are drawn, without a "
                       "band (noted in the panel).")
            left_out = "not drawn" if key in index.get("random", {}) else "not in the mean"
            cap += (" An x at the foot of a panel counts the allocator's cells at that value that did not "
                    f"complete (diverged, failed, error, ...): they are {left_out}.")
            lines += [f"### {key}", "", f"![{key}](figures/{fig.name})", "", cap, ""]
    lines += ["## Files", "",
              "`sweep.csv`: one row per (cell, allocator), parameters, outcome and every metric; `summary.csv`: "
              "the aggregates above (kind mean | diff | degradation); `cells/<cell>/`: each cell's results "
              "folder (`allocbench report` / `allocbench compare` read them); `sweep.json`: the cells and their "
              "parameters.", ""]
    md = out / "sweep.md"
    atomic_write_text(md, "\n".join(lines))
    return {"csv": csv_path, "summary_csv": summary_path, "markdown": md, "figures": figures}


__all__ = ["SweepError", "SweepSpec", "SweepResult", "Cell", "CellOutcome", "load_sweep", "expand", "validate",
           "prepare", "describe", "is_sweep_file", "metric_range", "parameter_figure", "parameter_label",
           "sample_random", "fault_cases", "run_cell", "run_cell_isolated", "write_cell", "cell_complete",
           "run_sweep", "collect", "summarize", "t_interval", "write_sweep_report", "dump_toml", "set_key",
           "parse_key", "attainable_extremes", "is_timing", "EXECUTORS", "DEFAULT_METRICS"]
