"""The sweep file: its schema, validation (every problem at once, as SweepError) and the
generators it names (random distributions, thruster-loss fault cases)."""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import tomllib
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..model.toml import ProblemsError, read_text_capped
from .edit import _is_table_array, _show, parse_key

SWEEP_SCHEMA = 1

GENERATORS = ("none", "single_thruster_loss", "double_thruster_loss")
DISTRIBUTIONS = ("uniform", "normal", "choice")
DEFAULT_METRICS = (
    "position_rmse_m",
    "attitude_rmse_deg",
    "wrench_error_force_rms_N",
    "energy_electrical_J",
    "saturation_fraction",
    "solve_time_p50_us",
)

FORBIDDEN_KEYS = ("schema", "name", "description", "faults", "simulation.seed")
NO_FAULT = "none"


class SweepError(ProblemsError):
    """An invalid sweep: `problems` lists every problem, one per line (the CLI exits 2)."""


@dataclass(frozen=True)
class Distribution:
    kind: str  # uniform | normal | choice
    args: tuple = ()  # (low, high) | (mean, std) | the choices
    low: float | None = None  # normal only: clip into [low, high]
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
            clip = (
                ""
                if self.low is None and self.high is None
                else (
                    f", clipped to [{'-inf' if self.low is None else f'{self.low:g}'}, "
                    f"{'inf' if self.high is None else f'{self.high:g}'}]"
                )
            )
            return f"normal, mean {self.args[0]:g}, std {self.args[1]:g}{clip}"
        return "one of " + ", ".join(_show(v) for v in self.args)


@dataclass(frozen=True)
class FaultGenerator:
    generator: str  # none | single_thruster_loss | double_thruster_loss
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
        suffix = (
            ""
            if self.kind == "off"
            else (f" stuck at {self.value:g} N" if self.kind == "stuck" else f" at {100 * self.value:g} %")
        )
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


def _read_text(path: Path) -> str:
    try:
        return read_text_capped(path)
    except OSError as exc:
        raise SweepError([f"cannot read file: {exc.strerror}"], str(path)) from None
    except UnicodeDecodeError as exc:
        raise SweepError([f"not UTF-8 text (byte {exc.start}): a sweep is a TOML file"], str(path)) from None


def _read_seeds(top) -> list[int]:
    from ..model.toml import INT64_MAX

    seeds_raw = top.raw("seeds")
    if seeds_raw is _missing():
        return [0]
    if (
        not isinstance(seeds_raw, list)
        or not seeds_raw
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds_raw)
    ):
        top.error("seeds", "expected a non-empty array of integers")
    elif any(s < 0 or s > INT64_MAX for s in seeds_raw):
        top.error("seeds", f"every seed must be in [0, {INT64_MAX}]")
    elif len(set(seeds_raw)) != len(seeds_raw):
        top.error("seeds", "duplicate seeds")
    else:
        return list(seeds_raw)
    return [0]


def _read_header(top) -> dict[str, Any]:
    """The top-level keys: name, description, scenario, allocators, seeds, baseline, metrics."""
    from ..model.scenario import allocator_name_problem
    from ..model.toml import read_header
    from ..model.toml import suggest as _suggest
    from ..sim.metrics import UNITS

    name, name_ok = read_header(top, SWEEP_SCHEMA, "sweep ")
    if name_ok and name is not None and len(name.encode()) > 160:
        top.error("name", "must be at most 160 bytes long (cell scenarios are named <name>-<cell id>)")
    description = top.string("description", "")
    scenario_rel = top.string("scenario", required=True)
    allocators = _string_list(top, "allocators", required=True)
    for i, a in enumerate(allocators or []):
        why = allocator_name_problem(a)
        if why:
            top.error(f"allocators[{i}]", why)
    seeds = _read_seeds(top)
    baseline = top.string("baseline")
    if baseline is not None and allocators is not None and baseline not in allocators:
        top.error(
            "baseline",
            f"{baseline!r} is not one of the sweep's allocators ({', '.join(allocators)})"
            + _suggest(baseline, allocators),
        )
    known_metrics = [m for m in UNITS if m != "setup_time_ms"]
    metrics = _string_list(top, "metrics", default=list(DEFAULT_METRICS))
    for i, m in enumerate(metrics or []):
        if m not in known_metrics:
            top.error(f"metrics[{i}]", f"unknown metric {m!r}" + _suggest(m, known_metrics))
    return {
        "name": name,
        "description": description,
        "scenario_rel": scenario_rel,
        "allocators": allocators,
        "seeds": seeds,
        "baseline": baseline,
        "metrics": metrics,
    }


def _read_grid(top) -> dict[str, list]:
    g = top.table("grid")
    grid: dict[str, list] = {}
    for key, values in g.data.items():
        g.read.add(key)
        if parse_key(key) is None:
            g.error(key, 'expected a dotted scenario key such as "current.speed"')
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
    return grid


def _read_distribution(d) -> Distribution | None:
    """One [random.<key>] table: exactly one of uniform, normal (with optional min / max), choice."""
    kinds = [k for k in DISTRIBUTIONS if k in d.data]
    if len(kinds) != 1:
        d.error(None, "give exactly one of uniform = [low, high], normal = [mean, std], choice = [values...]")
        for k in d.data:
            d.read.add(k)
        d.finish()
        return None
    kind = kinds[0]
    value = d.raw(kind)
    numeric = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
        and all(math.isfinite(x) for x in value)
    )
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
    if value is None:
        return None
    return Distribution(kind, tuple(value), None if low is None else float(low), None if high is None else float(high))


def _read_random(top, data: dict, grid: dict, problems: list[str]) -> tuple[dict[str, Distribution], int, int]:
    """[random]: (distributions by key, samples, seed)."""
    from ..model.toml import Table as _Table

    random: dict[str, Distribution] = {}
    samples, rseed = 1, 0
    if "random" not in data:
        return random, samples, rseed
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
            r.error(key, 'expected a dotted scenario key such as "current.speed"')
            continue
        if key in grid:
            r.error(key, "is also in [grid]: a key is either swept on the grid or drawn at random")
            continue
        d = _Table(spec, r.key(key), problems)
        if not d.ok:
            continue
        dist = _read_distribution(d)
        if dist is not None:
            random[key] = dist
    r.finish()
    return random, samples, rseed


def _read_faults(top) -> list[FaultGenerator]:
    from ..model.scenario import FAULT_KINDS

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
            generators.append(
                FaultGenerator(gen, float(time_), kind, float(value), known, None if thr is None else tuple(thr))
            )
    return generators


def _read_scenario(path: Path, scenario_rel: str | None, problems: list[str]):
    """(scenario path, text, TOML dict, thruster names) of the scenario the sweep edits; None where it
    cannot be read or is invalid (the problems say why)."""
    from ..model.scenario import ScenarioError, parse_scenario

    if scenario_rel is None:
        return None, None, None, ()
    scenario_path = path.parent / scenario_rel
    try:
        scenario_text = scenario_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
        problems.append(f"scenario: cannot read {scenario_path}: {why}")
        return scenario_path, None, None, ()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base = parse_scenario(scenario_text, str(scenario_path))
        # base.source_text: the scenario with its vehicle file merged in (model/vehicle_files.py)
        return scenario_path, scenario_text, tomllib.loads(base.source_text), base.thrusters.names
    except ScenarioError as exc:
        problems += [f"scenario ({scenario_path}): {p}" for p in exc.problems]
        return scenario_path, scenario_text, None, ()


def _check_against_scenario(
    scenario_data: dict,
    names: tuple[str, ...],
    grid: dict,
    random: dict,
    generators: list[FaultGenerator],
    problems: list[str],
) -> None:
    """Swept keys the scenario can take, fault thrusters it has, no fault case made twice."""
    from ..model.toml import suggest as _suggest

    for key in list(grid) + list(random):
        why = _key_problem(scenario_data, key)
        if why:
            table = "grid" if key in grid else "random"
            problems.append(f"{table}.{json.dumps(key)}: {why}")
    for i, gen in enumerate(generators):
        for t in gen.thrusters or ():
            if t not in names:
                problems.append(
                    f"faults[{i}].thrusters: no thruster named {t!r}; thrusters: "
                    f"{', '.join(names)}" + _suggest(t, names)
                )
    labels = Counter(label for gen in generators for label, _ in gen.cases(names))
    dup = [label for label, c in labels.items() if c > 1]
    if dup:
        problems.append(
            f"faults: the generators make the same case more than once: {', '.join(dup[:5])}"
            + (f" and {len(dup) - 5} more" if len(dup) > 5 else "")
        )


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file and its scenario; raise SweepError listing every problem."""
    from ..model.toml import Table as _Table
    from ..model.toml import parse_toml

    path = Path(path)
    source = str(path)
    text = _read_text(path)
    data = parse_toml(text, source, SweepError)
    problems: list[str] = []
    top = _Table(data, "", problems)
    h = _read_header(top)
    grid = _read_grid(top)
    random, samples, rseed = _read_random(top, data, grid, problems)
    generators = _read_faults(top)
    top.finish()
    scenario_path, scenario_text, scenario_data, names = _read_scenario(path, h["scenario_rel"], problems)
    if scenario_data is not None:
        _check_against_scenario(scenario_data, names, grid, random, generators, problems)
    if problems:
        raise SweepError(problems, source)
    return SweepSpec(
        name=h["name"],
        description=h["description"],
        path=path,
        text=text,
        scenario_path=scenario_path,
        scenario_text=scenario_text,
        scenario_data=scenario_data,
        thruster_names=names,
        allocators=tuple(h["allocators"]),
        seeds=tuple(h["seeds"]),
        grid=grid,
        random=random,
        random_samples=samples if random else 1,
        random_seed=rseed,
        faults=tuple(generators),
        baseline=h["baseline"],
        metrics=tuple(h["metrics"]),
    )


def _key_problem(data: dict, path: str) -> str | None:
    """Why `path` cannot be set in the scenario dict `data`, or None (missing tables are created)."""
    parts = parse_key(path)
    if parts is None:
        return 'expected a dotted scenario key such as "current.speed" or "thrusters.unit[2].max_thrust"'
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
