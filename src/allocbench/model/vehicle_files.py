"""Vehicle files: the `[vehicle]` and `[thrusters]` tables of a scenario, kept in a file of their own.

A scenario names one with `vehicle.file = "..."` inside its `[vehicle]` table: a path relative to the
scenario file (`"../vehicles/bluerov2_heavy.toml"`), or the bare name of a bundled vehicle
(`"bluerov2_heavy"`, letters, digits, `_` and `-` only, no `.toml`). The file is merged into the scenario's
TOML before validation (`merge_vehicle_file`):

- a vehicle file holds the `vehicle` and `thrusters` tables and nothing else; it may itself name a base file
  with `vehicle.file` (a cycle of files is an error);
- every key the scenario gives itself in `[vehicle]` or `[thrusters]` replaces the file's, table by table
  (`[thrusters.power]` key by key); a key the vehicle file does not have is an error (a typo or a wrong file
  must not pass as an addition), except the optional thruster-model keys a scenario adds to fly the same
  vehicle on other thrusters or supply (ADDABLE: `model`, `pwm_resolution_us`, `rate_limit`, `voltage`,
  `time_constant` in `[thrusters]`, `model`, `rate_limit`, `time_constant` in a unit);
- `[[thrusters.unit]]` entries in the scenario override units of the file by `name` (each must name one):
  `{ name = "T3", max_thrust = 20.0 }` changes that unit's limit. A unit may take the keys its file's unit
  has and the per-unit defaults of the file's `[thrusters]` table (`min_thrust`, `max_thrust`, ...).

The vehicle (after its own chain of files) is validated alone first, so that a problem in a vehicle file is
reported as `vehicle file <path>: <key path>: message`; what remains is the scenario's. The merged scenario
is what flies: `Scenario.source_text` (the results folder's scenario.toml, and its sha256) is the merged,
self-contained TOML with a header naming the files, so a results folder needs no vehicle file to be re-flown.
"""

from __future__ import annotations

import copy
import hashlib
import math
import re
from pathlib import Path
from typing import Any

from .toml import ProblemsError, Table, parse_toml, read_text_capped, suggest

VEHICLE_TABLES = ("vehicle", "thrusters")
# optional keys with defaults that a scenario may add to a vehicle file's table without the file having them
ADDABLE = {
    "thrusters": ("model", "pwm_resolution_us", "rate_limit", "voltage", "time_constant"),
    "unit": ("model", "rate_limit", "time_constant"),
}
MAX_CHAIN = 16  # vehicle files in one chain of `vehicle.file` references (the bundled scenarios use 1)
BARE_NAME = re.compile(r"[A-Za-z0-9_-]+")
EXAMPLES_DIR = Path(__file__).resolve().parent.parent / "examples"  # the bundled scenarios, vehicles, suites


def bundled_vehicles() -> dict[str, Path]:
    """{name: path} of the bundled vehicle files (EXAMPLES_DIR/vehicles/<name>.toml)."""
    folder = EXAMPLES_DIR / "vehicles"
    return {p.stem: p.resolve() for p in sorted(folder.glob("*.toml"))} if folder.is_dir() else {}


def _error(problems: list[str], source: str | None) -> Exception:
    from .scenario import ScenarioError

    return ScenarioError(problems, source)


def _locate(ref: Any, base: Path | None, key: str) -> tuple[Path | None, str | None]:
    """(path, problem) of a `vehicle.file` value seen at `key` in the file `base`."""
    if not isinstance(ref, str) or not ref.strip():
        return None, f"{key}: expected a path or the name of a bundled vehicle, got {ref!r}"
    if BARE_NAME.fullmatch(ref):
        found = bundled_vehicles()
        if ref in found:
            return found[ref], None
        known = ", ".join(found) or "none"
        return None, f"{key}: no bundled vehicle {ref!r}{suggest(ref, found)}; bundled: {known}"
    path = Path(ref) if base is None else base.parent / ref
    if not path.is_file():
        return None, f"{key}: vehicle file {path} not found"
    return path, None


def _read_file(path: Path, referrer: str | None) -> dict:
    from .scenario import ScenarioError

    try:
        text = read_text_capped(path)
    except OSError as exc:
        raise _error([f"vehicle.file: cannot read vehicle file {path}: {exc.strerror or exc}"], referrer) from None
    except UnicodeDecodeError as exc:
        raise _error([f"vehicle.file: cannot read vehicle file {path}: {exc}"], referrer) from None
    data = parse_toml(text, str(path), ScenarioError)
    extra = [k for k in data if k not in VEHICLE_TABLES]
    if extra:
        raise _error([f"{k}: a vehicle file holds only the [vehicle] and [thrusters] tables" for k in extra], str(path))
    return data


class _Merge:
    """Overlays one TOML dict on another, records which file gave each key (provenance)."""

    def __init__(self) -> None:
        self.origin: dict[str, str] = {}  # key path -> file that holds it
        self.problems: list[str] = []

    def mark(self, data: Any, path: str, file: str) -> None:
        self.origin[path] = file
        if isinstance(data, dict):
            for k, v in data.items():
                self.mark(v, f"{path}.{k}", file)
        elif isinstance(data, list) and all(isinstance(x, dict) for x in data):
            for i, x in enumerate(data):
                self.mark(x, f"{path}[{i}]", file)

    def table(self, base: dict, over: dict, path: str, file: str, base_file: str, inherited=()) -> None:
        addable = ADDABLE.get("unit" if path.startswith("thrusters.unit") else path, ())
        for k, v in over.items():
            key = f"{path}.{k}"
            if path == "thrusters" and k == "unit" and isinstance(v, list) and isinstance(base.get(k), list):
                self.units(base, v, file, base_file)
            elif k not in base and k not in inherited and k not in addable:
                self.problems.append(f"{key}: vehicle file {base_file} has no such key to override")
            elif isinstance(v, dict) and isinstance(base.get(k), dict):
                self.table(base[k], v, key, file, base_file)
            else:
                base[k] = copy.deepcopy(v)
                self.mark(v, key, file)

    def units(self, thrusters: dict, over: list, file: str, base_file: str) -> None:
        units = thrusters["unit"]
        names = [u.get("name", f"T{i + 1}") if isinstance(u, dict) else None for i, u in enumerate(units)]
        defaults = tuple(k for k, v in thrusters.items() if not isinstance(v, (dict, list)))
        for j, u in enumerate(over):
            key = f"thrusters.unit[{j}]"
            name = u.get("name") if isinstance(u, dict) else None
            listed = f"(units: {', '.join(str(n) for n in names)})"
            if name is None:
                self.problems.append(f"{key}.name: required, the unit of vehicle file {base_file} to override {listed}")
                continue
            if name not in names:
                close = suggest(str(name), [n for n in names if n])
                self.problems.append(f"{key}.name: no unit named {name!r} in vehicle file {base_file}{close} {listed}")
                continue
            # error paths name the scenario's own entry (key); the unit it changes is the file's names.index(name)
            self.table(units[names.index(name)], u, key, file, base_file, inherited=defaults)


def _resolve(path: Path, referrer: str | None, chain: tuple[Path, ...], merge: _Merge) -> dict:
    """The vehicle and thrusters tables of the vehicle file `path` (named by the file `referrer`), its own
    base files merged in; `chain` = the files already being resolved (a cycle check)."""
    real = path.resolve()
    if real in chain:
        cycle = " -> ".join(str(p) for p in (*chain, real))
        raise _error([f"vehicle.file: cycle of vehicle files: {cycle}"], referrer)
    if len(chain) >= MAX_CHAIN:
        why = f"vehicle.file: more than {MAX_CHAIN} vehicle files in a chain (each naming the next as its base)"
        raise _error([f"{why}: {chain[0]} -> ... -> {real}"], referrer)
    data = _read_file(path, referrer)
    vehicle = data.get("vehicle")
    ref = vehicle.pop("file", None) if isinstance(vehicle, dict) else None
    if ref is None:
        for section, value in data.items():
            merge.mark(value, section, str(path))
        return data
    base_path, problem = _locate(ref, path, "vehicle.file")
    if problem:
        raise _error([problem], str(path))
    assert base_path is not None
    base = _resolve(base_path, str(path), (*chain, real), merge)
    _overlay(base, data, str(path), str(base_path), merge)
    return base


def _overlay(base: dict, over: dict, file: str, base_file: str, merge: _Merge) -> None:
    for section in VEHICLE_TABLES:
        if section not in over:
            continue
        if not isinstance(over[section], dict) or not isinstance(base.get(section), dict):
            base[section] = copy.deepcopy(over[section])  # validation names the wrong type
            merge.mark(over[section], section, file)
            continue
        merge.table(base[section], over[section], section, file, base_file)
    if merge.problems:
        raise _error(merge.problems, file)


def _check_alone(data: dict, scenario: dict, merge: _Merge, source: str | None, top_file: Path) -> None:
    """Validate the vehicle files' tables on their own; name the file that holds each bad key. The T200s'
    supply (thrusters.voltage or the scenario's [battery]) is checked once merged, where either may be."""
    from .scenario import _read_environment, _read_thrusters, _read_vehicle

    problems: list[str] = []
    top = Table(data, "", problems, [])
    env = _read_environment(Table(scenario.get("environment"), "environment", [], []))
    _read_vehicle(top.table("vehicle", required=True), env)
    _read_thrusters(top.table("thrusters", required=True), math.nan if "battery" in scenario else None)
    lines = []
    for p in problems:
        if p.startswith("thrusters.voltage:"):
            continue
        key = p.split(": ", 1)[0]
        while key and key not in merge.origin:
            key = key.rsplit(".", 1)[0] if "." in key else re.sub(r"\[\d+\]$", "", key) if "[" in key else ""
        lines.append(f"vehicle file {merge.origin.get(key, top_file)}: {p}")
    if lines:
        raise _error(lines, source)


def merge_vehicle_file(data: dict, source: str | None) -> tuple[dict, list[Path]]:
    """The scenario dict with its `vehicle.file` merged in, and the vehicle files used (the scenario's own
    first, then its base files); (data, []) when the scenario names none. Raises ScenarioError."""
    vehicle = data.get("vehicle")
    if not isinstance(vehicle, dict) or "file" not in vehicle:
        return data, []
    base_dir = Path(source) if source and not source.startswith("cell ") else None
    path, problem = _locate(vehicle["file"], base_dir, "vehicle.file")
    if problem:
        raise _error([problem], source)
    assert path is not None
    merge = _Merge()
    merged = _resolve(path, source, (), merge)
    _check_alone(merged, data, merge, source, path)
    over = {k: v for k, v in data.items() if k in VEHICLE_TABLES}
    over["vehicle"] = {k: v for k, v in vehicle.items() if k != "file"}
    _overlay(merged, over, source or "scenario", str(path), merge)
    out = {k: (merged[k] if k in VEHICLE_TABLES else v) for k, v in data.items()}
    out.setdefault("thrusters", merged["thrusters"])
    files = [path] + [Path(f) for f in dict.fromkeys(merge.origin.values()) if f not in (str(path), source)]
    return out, files


def merged_text(data: dict, text: str, source: str | None, files: list[Path]) -> str:
    """The self-contained TOML of a merged scenario: a header naming the scenario and vehicle files (their
    file names and sha256), then every table. This is the text that flies and is copied into results folders."""
    from ..sweep.edit import dump_toml

    def digest(s: str) -> str:
        return hashlib.sha256(s.encode()).hexdigest()[:12]

    # file names, not paths: the text (and its sha256) must not depend on the folder it was loaded from
    name = Path(source).name if source else "scenario"
    head = [f"# {name} (sha256 {digest(text)}) with its vehicle file merged in by allocbench:"]
    head += [f"#   vehicle file {f.name} (sha256 {digest(f.read_text(encoding='utf-8'))})" for f in files]
    return "\n".join(head) + "\n" + dump_toml(data)


def apply(data: dict, text: str, source: str | None) -> tuple[dict, str]:
    """The hook of scenario loading: (merged dict, text that flies). Unchanged without `vehicle.file`."""
    merged, files = merge_vehicle_file(data, source)
    return (merged, merged_text(merged, text, source, files)) if files else (data, text)


def vehicle_files_of(path: str | Path) -> list[Path]:
    """The vehicle files a scenario file uses (its own first), [] if none or it does not read."""
    try:
        data = parse_toml(read_text_capped(Path(path)), str(path))
        return merge_vehicle_file(data, str(path))[1]
    except (OSError, UnicodeDecodeError, ProblemsError):
        return []


# --------------------------------------------------------------------------------------------
# The bundled examples: scenarios (with their sweeps), vehicles and suites, package data under EXAMPLES_DIR
# (in a clone, EXAMPLES_DIR/scenarios, /vehicles and /suites are links to the folders of the repository
# root, so there is one copy of each file: docs/suite.md).

EXAMPLE_FOLDERS = ("scenarios", "vehicles", "suites")


def examples() -> list[tuple[str, str]]:
    """(path relative to EXAMPLES_DIR, one-line description) of every bundled TOML file, sorted."""
    out = []
    for folder in EXAMPLE_FOLDERS:
        for path in sorted((EXAMPLES_DIR / folder).rglob("*.toml")):
            out.append((path.relative_to(EXAMPLES_DIR).as_posix(), _describe(path)))
    return out


def _describe(path: Path) -> str:
    import tomllib

    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        return f"(does not read: {exc})"
    if "scenario" in data:
        return f"sweep of {data['scenario']}: {data.get('description', '')}"
    if "suite" in data or "scenarios" in data:
        return f"suite: {data.get('description', '')}"
    if set(data) <= set(VEHICLE_TABLES):
        v, t = data.get("vehicle", {}), data.get("thrusters", {})
        units = len(t.get("unit", [])) if isinstance(t, dict) else 0
        return f"vehicle: {v.get('name', path.stem)}, {units} thrusters"
    return data.get("description", "")


def bundled_scenario(name: str) -> Path | None:
    """The bundled scenario (or sweep) file a bare name means: `bluerov2_heavy_circle`,
    `ci/bluerov2_heavy_circle`, with or without `.toml` and a leading `scenarios/`; None if there is none."""
    rel = name.removeprefix("scenarios/").removesuffix(".toml")
    if not rel or rel.startswith(("/", ".")) or ".." in rel.split("/"):
        return None
    path = EXAMPLES_DIR / "scenarios" / f"{rel}.toml"
    return path if path.is_file() else None


def _inside(path: Path, dest: Path) -> list[Path]:
    """`path` and its parents up to and including `dest`."""
    return [path, *[p for p in path.parents if p == dest or dest in p.parents]]


def copy_examples(dest: Path, force: bool = False) -> list[Path]:
    """Copy every bundled example into `dest` (its scenarios/, vehicles/, suites/), keeping the relative
    paths between them; refuse (FileExistsError naming them) to overwrite files unless `force`, and
    (ValueError naming them) to write through a symbolic link in `dest`, `dest` itself included: a
    dangling link would create its target wherever it points."""
    import shutil

    pairs = [(EXAMPLES_DIR / rel, dest / rel) for rel, _ in examples()]
    pairs += [(p, dest / p.relative_to(EXAMPLES_DIR)) for p in sorted((EXAMPLES_DIR / "vehicles").glob("*.md"))]
    links = sorted({str(p) for _, d in pairs for p in _inside(d, dest) if p.is_symlink()})
    if links:
        raise ValueError(links)
    clash = [str(d) for _, d in pairs if d.exists()]
    if clash and not force:
        raise FileExistsError(clash)
    for src, dst in pairs:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    return [d for _, d in pairs]
