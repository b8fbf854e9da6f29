"""Scenario files (TOML, schema 1): validation and loading into frozen dataclasses.

Owns parse_scenario / load_scenario and the section readers, except those of [thrusters] and [battery]
(model/scenario_thrusters.py); the dataclasses (Scenario, Vehicle, Thrusters, ...) and the schema
limits live in model/scenario_types.py. Every one of those names is re-exported here.

Every problem found in a file is collected and raised at once as a ScenarioError whose
message lists one problem per line, each prefixed with its key path.

A valid file can still hold a likely slip: those are warnings (model/plausibility.py).
The generic TOML reader (typed accessors that collect problems, unknown-key detection) is model/toml.py,
shared with sweep files.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .plausibility import (
    PlausibilityWarning,
    degrees_check,
    position_notices,
    waypoint_headings_check,
)
from .scenario_thrusters import _read_battery, _read_thrusters, supply_notices
from .scenario_types import (
    DEFAULT_ALLOCATORS,
    POSITION_MAX_M,
    PWM_RESOLUTION_MAX_US,
    SCHEMA_VERSION,
    TRACKING_WEIGHT_RANGE,
    WEIGHT_RANGE,
    AllocationSettings,
    Battery,
    Controller,
    Current,
    Environment,
    Fault,
    PowerModel,
    Scenario,
    Simulation,
    Thrusters,
    ThrusterUnit,
    Trajectory,
    Vehicle,
    asymmetry,
    frozen_array,
)
from .toml import (
    MAGNITUDE_MAX,
    MISSING,
    ProblemsError,
    Table,
    describe,
    key_text,
    name_problem,
    numeric_array,
    parse_toml,
    read_header,
    read_text_capped,
    suggest,
    type_name,
    without_echoes,
)

if TYPE_CHECKING:
    from ..control.trajectories import TrajectoryKind

# the dataclasses (scenario_types) are part of this module's interface
__all__ = [
    "AllocationSettings",
    "Battery",
    "CONTROLLER_KINDS",
    "Controller",
    "Current",
    "DEFAULT_ALLOCATORS",
    "Environment",
    "FAULT_KINDS",
    "Fault",
    "POSITION_MAX_M",
    "PWM_RESOLUTION_MAX_US",
    "PlausibilityWarning",
    "PowerModel",
    "REQUIRED_SECTIONS",
    "SCHEMA_VERSION",
    "Scenario",
    "ScenarioError",
    "Simulation",
    "TRACKING_WEIGHT_RANGE",
    "ThrusterUnit",
    "Thrusters",
    "Trajectory",
    "Vehicle",
    "WEIGHT_RANGE",
    "allocator_name_problem",
    "allocator_option_problems",
    "frozen_array",
    "load_scenario",
    "parse_scenario",
    "supply_notices",
]

FAULT_KINDS = ("off", "efficiency", "stuck")
CONTROLLER_KINDS = ("computed_torque",)
REQUIRED_SECTIONS = ("vehicle", "thrusters", "trajectory")


class ScenarioError(ProblemsError):
    """An invalid scenario: `problems` lists every problem as 'key.path: message'."""


# --------------------------------------------------------------------------------------------
# Validation (the magnitude bounds POSITION_MAX_M, WEIGHT_RANGE, ... are schema limits: scenario_types)


def _min_eigenvalue_scaled(m: np.ndarray) -> float:
    """Smallest eigenvalue of sym(m) / max|m| (scaled so that huge entries cannot overflow LAPACK)."""
    scale = float(np.abs(m).max())
    if scale == 0.0:
        return 0.0
    ms = m / scale
    try:
        return float(np.linalg.eigvalsh(0.5 * (ms + ms.T)).min())
    except np.linalg.LinAlgError:
        return -math.inf


def _is_spd(m: np.ndarray) -> bool:
    return bool(np.allclose(m, m.T, rtol=0, atol=1e-12 * max(1.0, np.abs(m).max())) and _min_eigenvalue_scaled(m) > 0)


# --------------------------------------------------------------------------------------------
# Sections


def _read_environment(t: Table) -> Environment:
    env = Environment(
        gravity=t.number("gravity", 9.81, positive=True) or 9.81,
        water_density=t.number("water_density", 1025.0, positive=True) or 1025.0,
    )
    t.finish()
    return env


def _read_current(t: Table) -> Current:
    speed = t.number("speed", 0.0, nonnegative=True)
    alpha = t.number("angle_of_attack_deg", 0.0)
    beta = t.number("sideslip_deg", 0.0)
    if speed:
        degrees_check(t, "angle_of_attack_deg", alpha)
        degrees_check(t, "sideslip_deg", beta)
    t.finish()
    return Current(speed=speed or 0.0, angle_of_attack=math.radians(alpha or 0.0), sideslip=math.radians(beta or 0.0))


def _read_vehicle(t: Table, env: Environment) -> Vehicle | None:
    n_before = len(t.problems)
    name = t.string("name", "vehicle")
    mass = t.number("mass", required=True, positive=True)
    has_b, has_v = "buoyancy" in t.data, "volume" in t.data
    buoyancy = t.number("buoyancy", positive=True)
    volume = t.number("volume", positive=True)
    if has_b == has_v:
        t.error(None, "give exactly one of 'buoyancy' (N) or 'volume' (m³)" + (", not both" if has_b else ""))
    inertia = t.array("inertia", ((3,), (3, 3)), required=True)
    if inertia is not None:
        inertia = np.diag(inertia) if inertia.shape == (3,) else inertia
        if not _is_spd(inertia):
            t.error("inertia", "must be symmetric positive definite")
    r_g = t.array("center_of_gravity", ((3,),), default=[0.0, 0.0, 0.0], bound=POSITION_MAX_M)
    r_b = t.array("center_of_buoyancy", ((3,),), default=[0.0, 0.0, 0.0], bound=POSITION_MAX_M)
    added = t.array("added_mass", ((6,), (6, 6)), default=[0.0] * 6)
    if added is not None:
        if added.shape == (6,):
            if np.any(added < 0):
                t.error("added_mass", f"all entries must be >= 0, got {added.tolist()}")
            added = np.diag(added)
        elif (why := asymmetry(added)) is not None:
            t.error("added_mass", f"must be symmetric: {why}")
        elif _min_eigenvalue_scaled(added) * float(np.abs(added).max()) < -1e-12:
            t.error("added_mass", "must be symmetric positive semidefinite")
    lin = t.array("linear_damping", ((6,),), default=[0.0] * 6, nonnegative=True)
    quad = t.array("quadratic_damping", ((6,),), default=[0.0] * 6, nonnegative=True)
    t.finish()
    if len(t.problems) > n_before or not t.ok:
        return None
    # Table.array returns None only after recording a problem (inertia is required, the rest have defaults)
    assert inertia is not None and r_g is not None and r_b is not None
    assert added is not None and lin is not None and quad is not None
    if volume is not None:
        buoyancy = env.water_density * env.gravity * volume
    return Vehicle(
        name=name,
        mass=float(mass),
        inertia=inertia,
        center_of_gravity=r_g,
        center_of_buoyancy=r_b,
        buoyancy=float(buoyancy),
        added_mass=added,
        linear_damping=lin,
        quadratic_damping=quad,
        gravity=env.gravity,
    )


def _read_trajectory(t: Table, dt: float | None) -> Trajectory | None:
    """The [trajectory] table: `kind`, `duration` and the keys of the kind's parameter dataclass
    (control.trajectories.TRAJECTORY_KINDS), each read as its field declares."""
    from ..control.trajectories import TRAJECTORY_KINDS

    n_before = len(t.problems)
    kind = t.string("kind", required=True, choices=tuple(TRAJECTORY_KINDS))
    duration = t.number("duration", required=True, positive=True)
    spec = TRAJECTORY_KINDS.get(kind)
    every_key = {key for k in TRAJECTORY_KINDS.values() for key in k.keys}
    params = None
    if spec is None:  # no valid kind: only the keys of no kind are reported (as unknown)
        t.read.update(every_key)
    else:
        params = _read_kind_params(t, spec)
        for name in t.data:
            if name in every_key and name not in spec.keys:
                t.read.add(name)
                t.error(name, f'kind "{spec.name}" takes no key {name}; its keys: {", ".join(spec.keys)}')
    t.finish()
    if duration is not None and dt is not None:
        _duration_check(t, duration, dt)
    if len(t.problems) > n_before:
        return None
    return Trajectory(kind=kind, duration=float(duration), params=params)


def _read_kind_params(t: Table, spec: TrajectoryKind) -> object | None:
    """The kind's parameter dataclass from its keys (control.trajectories.Key: reader and limits);
    a used `heading_deg` is checked for radians."""
    n_before = len(t.problems)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(spec.params):
        key = f.metadata["key"]
        default = MISSING if f.default is dataclasses.MISSING else f.default
        required = default is MISSING
        if key.reader == "number":
            x = t.number(f.name, default, required=required, positive=key.positive, nonnegative=key.nonnegative)
            values[f.name] = None if x is None else float(x)
        elif key.reader == "choice":
            values[f.name] = t.string(f.name, default, required=required, choices=key.choices)
        elif key.reader == "waypoints":
            values[f.name] = _read_waypoints(t, required=required)
        else:  # a declaration error of the kind, not of the file
            raise ValueError(f"trajectory kind {spec.name!r}: key {f.name!r} has no reader {key.reader!r}")
    if "heading_deg" in values and spec.uses_heading_deg(values.get("heading")):
        degrees_check(t, "heading_deg", values["heading_deg"])
    return None if len(t.problems) > n_before else spec.params(**values)


def _duration_check(t: Table, duration: float, dt: float) -> None:
    """trajectory.duration is a whole, countable number (>= 1) of control periods dt."""
    steps = duration / dt
    if not math.isfinite(steps):
        t.error("duration", f"{duration:g} s at dt = {dt:g} s is not a countable number of control periods")
    elif round(steps) < 1:
        t.error("duration", f"must be at least one control period: {duration:g} s < dt = {dt:g} s")
    elif abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        t.error(
            "duration",
            f"must be a whole number of control periods (dt = {dt:g} s); {duration:g} / {dt:g} = {steps:g}",
        )


def _read_waypoints(t: Table, required: bool) -> np.ndarray | None:
    """trajectory.waypoints: rows [x, y, z] or [x, y, z, heading_deg], as (m, 4) with heading in rad."""
    wp = t.raw("waypoints", required=required)
    if wp is MISSING:
        return None
    from ..control.trajectories import MAX_WAYPOINTS

    if isinstance(wp, list) and len(wp) > MAX_WAYPOINTS:
        t.error("waypoints", f"at most {MAX_WAYPOINTS} rows, got {len(wp)}")
        return None
    arr = numeric_array(wp)
    if arr is None or arr.ndim != 2 or arr.shape[1] not in (3, 4) or arr.shape[0] < 2:
        t.error("waypoints", f"expected at least 2 rows of [x, y, z] or [x, y, z, heading_deg], got {describe(wp)}")
        return None
    if not np.all(np.isfinite(arr)):
        t.error("waypoints", "all entries must be finite")
        return None
    if np.any(np.abs(arr) > MAGNITUDE_MAX):
        t.error("waypoints", f"every entry must be within ±{MAGNITUDE_MAX:g} (docs/scenario-format.md)")
        return None
    if arr.shape[1] == 3:
        arr = np.column_stack([arr, np.zeros(len(arr))])
    waypoint_headings_check(t, arr[:, 3])
    arr[:, 3] = np.radians(arr[:, 3])
    return frozen_array(arr)


def _read_controller(t: Table) -> Controller | None:
    n_before = len(t.problems)
    kind = t.string("kind", "computed_torque", choices=CONTROLLER_KINDS)
    wn = t.scalar_or_array("natural_frequency", 1.0, positive=True)
    zeta = t.scalar_or_array("damping_ratio", 1.0, positive=True)
    ki = t.scalar_or_array("integral_gain", 0.0, nonnegative=True)
    model_error = t.number("model_error", 0.0, nonnegative=True)
    if model_error is not None and model_error >= 1:
        t.error("model_error", f"must be < 1 (a relative error), got {model_error}")
    t.finish()
    if len(t.problems) > n_before:
        return None
    return Controller(
        kind=kind,
        natural_frequency=frozen_array(wn),
        damping_ratio=frozen_array(zeta),
        integral_gain=frozen_array(ki),
        model_error=float(model_error),
    )


def _read_allocation(t: Table, n_thrusters: int | None) -> AllocationSettings | None:
    from ..allocators.base import TOLERANCE_PRESETS

    n_before = len(t.problems)
    weights = None
    if "weights" in t.data:
        value = t.raw("weights")
        arr = numeric_array(value)
        if arr is None or arr.ndim != 1 or (n_thrusters is not None and arr.shape != (n_thrusters,)):
            t.error("weights", f"expected {n_thrusters} numbers (one per thruster), got {describe(value)}")
        elif not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            t.error("weights", "all entries must be finite and > 0")
        elif np.any((arr < WEIGHT_RANGE[0]) | (arr > WEIGHT_RANGE[1])):
            low, high = WEIGHT_RANGE
            t.error("weights", f"every entry must be in [{low:g}, {high:g}], got {arr.tolist()}")
        else:
            weights = frozen_array(arr)
    else:
        t.raw("weights")
    w = t.number("tracking_weight", 1000.0, positive=True, capped=False)  # its own range follows
    if w is not None and not TRACKING_WEIGHT_RANGE[0] <= w <= TRACKING_WEIGHT_RANGE[1]:
        low, high = TRACKING_WEIGHT_RANGE
        t.error("tracking_weight", f"must be in [{low:g}, {high:g}], got {w:g}")
        w = None
    names = t.raw("allocators")
    allocators = DEFAULT_ALLOCATORS
    if names is not MISSING:
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            t.error("allocators", "expected a non-empty array of allocator names")
        else:
            allocators = tuple(names)
            for i, name in enumerate(names):
                problem = allocator_name_problem(name)
                if problem:
                    t.error(f"allocators[{i}]", problem)
    tol = t.string("tolerance", "default", choices=tuple(TOLERANCE_PRESETS))
    o = t.table("options")
    options = {}
    for name, value in o.data.items():
        o.read.add(name)
        if not isinstance(value, dict):
            o.error(name, f"expected a table of options for allocator {name!r}, got {type_name(value)}")
            continue
        problem = allocator_name_problem(name)
        if problem:
            o.error(name, problem)
            continue
        for key_problem in allocator_option_problems(name, value):
            o.problems.append(f"{o.key(name)}.{key_problem}")
        options[name] = dict(value)
    o.finish()
    t.finish()
    if len(t.problems) > n_before:
        return None
    return AllocationSettings(
        weights=weights, tracking_weight=float(w), allocators=allocators, tolerance=tol, options=options
    )


def allocator_name_problem(name: str) -> str | None:
    """Why `name` cannot be an allocator name, or None. Plug-ins (module:Class) are checked when built."""
    from ..allocators.registry import specs

    invisible = name_problem(name)
    if invisible:
        return f"allocator name {invisible}"
    known = specs()
    if name in known or (":" in name and not name.startswith("qpsolvers:")):
        return None
    if name.startswith("qpsolvers:"):
        return f"unknown allocator {name!r}; qpsolvers solvers here: " + ", ".join(
            n for n in known if n.startswith("qpsolvers:")
        )
    return f"unknown allocator {name!r}; known: {', '.join(known)}" + suggest(name, known)


def allocator_option_problems(name: str, options: dict) -> list[str]:
    """'key: why' for each option a built-in allocator does not take (plug-ins are checked when built).

    `tolerance` is accepted by every built-in (a number replaces the preset where the allocator
    has a native tolerance; see sim.loop._build)."""
    from ..allocators.registry import specs

    spec = specs().get(name)
    if spec is None:
        return []
    valid = sorted(spec.options)
    listed = ", ".join(valid + ["tolerance"])
    return [
        f"{key_text(key)}: unknown option for allocator {name!r}; valid options: {listed}"
        + suggest(key, valid + ["tolerance"])
        for key in options
        if key != "tolerance" and key not in spec.options
    ]


def _read_simulation(t: Table) -> Simulation | None:
    n_before = len(t.problems)
    dt = t.number("dt", 0.01, positive=True)
    substeps = t.number("substeps", 1, integer=True, positive=True)
    seed = t.number("seed", 0, integer=True, nonnegative=True)
    t.finish()
    if len(t.problems) > n_before:
        return None
    return Simulation(dt=float(dt), substeps=int(substeps), seed=int(seed))


def _read_faults(tables: list[Table], names: tuple[str, ...] | None) -> tuple[Fault, ...]:
    faults = []
    for t in tables:
        n_before = len(t.problems)
        time = t.number("time", required=True, nonnegative=True)
        thruster = t.string("thruster", required=True)
        if thruster is not None and names is not None and thruster not in names:
            t.error(
                "thruster", f"no thruster named {thruster!r}; thrusters: {', '.join(names)}" + suggest(thruster, names)
            )
        kind = t.string("kind", required=True, choices=FAULT_KINDS)
        value = t.number("value", 0.0)
        if kind == "efficiency" and value is not None and not 0 <= value <= 1:
            t.error("value", f"an efficiency factor must be in [0, 1], got {value}")
        known = t.boolean("known_to_allocator", True)
        t.finish()
        if len(t.problems) == n_before:
            faults.append(Fault(float(time), thruster, kind, float(value), known))
    return tuple(faults)


def parse_scenario(text: str, source: str | None = None) -> Scenario:
    """Validate TOML text and build a Scenario; raise ScenarioError listing every problem."""
    data = parse_toml(text, source, ScenarioError)
    from .vehicle_files import apply as apply_vehicle_file

    data, text = apply_vehicle_file(data, text, source)  # merges `vehicle.file` in (model/vehicle_files.py)
    problems: list[str] = []
    notices: list[str] = []
    top = Table(data, "", problems, notices)
    name, _ = read_header(top, SCHEMA_VERSION)
    description = top.string("description", "")
    env = _read_environment(top.table("environment"))
    current = _read_current(top.table("current"))
    vehicle = _read_vehicle(top.table("vehicle", required=True), env)
    battery = _read_battery(top.table("battery")) if "battery" in top.data else None
    battery_voltage = battery.voltage if battery else (math.nan if "battery" in top.data else None)
    thrusters = _read_thrusters(top.table("thrusters", required=True), battery_voltage)
    simulation = _read_simulation(top.table("simulation"))
    trajectory = _read_trajectory(top.table("trajectory", required=True), simulation.dt if simulation else None)
    controller = _read_controller(top.table("controller"))
    n = len(thrusters.units) if thrusters else None
    allocation = _read_allocation(top.table("allocation"), n)
    faults = _read_faults(top.tables("faults"), thrusters.names if thrusters else None)
    top.finish()
    if problems:
        raise ScenarioError(without_echoes(problems, data, REQUIRED_SECTIONS), source)
    # every reader returns None only after recording a problem
    assert name is not None and vehicle is not None and thrusters is not None and trajectory is not None
    assert controller is not None and allocation is not None and simulation is not None
    notices += position_notices(vehicle, thrusters, env) + supply_notices(thrusters, battery, simulation.dt)
    sc = Scenario(
        name=name,
        description=description,
        environment=env,
        current=current,
        vehicle=vehicle,
        thrusters=thrusters,
        trajectory=trajectory,
        controller=controller,
        allocation=allocation,
        simulation=simulation,
        faults=faults,
        battery=battery,
        schema=SCHEMA_VERSION,
        source_text=text,
        source_path=source,
        plausibility_warnings=tuple(notices),
    )
    for notice in notices:
        warnings.warn(f"{source or name}: {notice}", PlausibilityWarning, stacklevel=2)
    from .thrusters import uncontrollable_directions

    lost = uncontrollable_directions(sc)
    if lost:
        warnings.warn(
            f"{source or name}: thruster matrix K has rank {6 - len(lost)} < 6; uncontrollable: {'; '.join(lost)}",
            stacklevel=2,
        )
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (docs/scenario-format.md)."""
    path = Path(path)
    try:
        text = read_text_capped(path)
    except OSError as exc:
        raise ScenarioError([f"cannot read file: {exc.strerror}"], str(path)) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError([f"not UTF-8 text (byte {exc.start}): a scenario is a TOML file"], str(path)) from None
    return parse_scenario(text, str(path))
