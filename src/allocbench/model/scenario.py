"""Scenario files (TOML, schema 1): validation and loading into frozen dataclasses.

Every problem found in a file is collected and raised at once as a ScenarioError whose
message lists one problem per line, each prefixed with its key path.

A valid file can still hold a likely slip: those are warnings (model/plausibility.py).
The generic TOML reader (typed accessors that collect problems, unknown-key detection) is model/toml.py,
shared with sweep files.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..allocators.base import THRUSTER_MODELS
from .plausibility import (
    PlausibilityWarning,
    degrees_check,
    direction_length_check,
    position_notices,
    waypoint_headings_check,
)
from .toml import (
    MISSING,
    ProblemsError,
    Table,
    describe,
    key_text,
    numeric_array,
    parse_toml,
    read_header,
    suggest,
    type_name,
    without_echoes,
)


def frozen_array(a, shape=None) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if shape is not None:
        arr = arr.reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Vehicle:
    """Rigid body and hydrodynamics, body axes FRD about the origin CO.

    inertia: (3, 3) about the CG; added_mass: (6, 6) symmetric PSD (M_A);
    damping D(nu_r) nu_r = (linear + quadratic * |nu_r|) * nu_r, elementwise (positive magnitudes);
    buoyancy B in N; weight W = mass * gravity.
    """

    name: str
    mass: float
    inertia: np.ndarray
    center_of_gravity: np.ndarray
    center_of_buoyancy: np.ndarray
    buoyancy: float
    added_mass: np.ndarray
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray
    gravity: float = 9.81

    def __post_init__(self) -> None:
        object.__setattr__(self, "inertia", frozen_array(self.inertia, (3, 3)))
        object.__setattr__(self, "center_of_gravity", frozen_array(self.center_of_gravity, (3,)))
        object.__setattr__(self, "center_of_buoyancy", frozen_array(self.center_of_buoyancy, (3,)))
        object.__setattr__(self, "added_mass", frozen_array(self.added_mass, (6, 6)))
        object.__setattr__(self, "linear_damping", frozen_array(self.linear_damping, (6,)))
        object.__setattr__(self, "quadratic_damping", frozen_array(self.quadratic_damping, (6,)))

    @property
    def weight(self) -> float:
        return self.mass * self.gravity


SCHEMA_VERSION = 1
FAULT_KINDS = ("off", "efficiency", "stuck")
PWM_RESOLUTION_MAX_US = 100
CONTROLLER_KINDS = ("computed_torque",)
REQUIRED_SECTIONS = ("vehicle", "thrusters", "trajectory")
DEFAULT_ALLOCATORS: tuple[str, ...] = ()  # empty = every built-in allocator available here


class ScenarioError(ProblemsError):
    """An invalid scenario: `problems` lists every problem as 'key.path: message'."""


@dataclass(frozen=True)
class Environment:
    gravity: float = 9.81
    water_density: float = 1025.0


@dataclass(frozen=True, eq=False)
class Current:
    """Constant current, paper eq. (3); angles in radians."""

    speed: float = 0.0
    angle_of_attack: float = 0.0
    sideslip: float = 0.0

    @property
    def ned(self) -> np.ndarray:
        from .rotations import current_ned

        return current_ned(self.speed, self.angle_of_attack, self.sideslip)


@dataclass(frozen=True, eq=False)
class ThrusterUnit:
    name: str
    position: np.ndarray
    direction: np.ndarray  # unit vector
    min_thrust: float  # N; for a T200 the attainable range at the flight's highest voltage, cut by the file's keys
    max_thrust: float
    time_constant: float
    model: str = "ideal"  # THRUSTER_MODELS
    rate_limit: float = 0.0  # N/s on the command, 0 = none

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", frozen_array(self.position, (3,)))
        object.__setattr__(self, "direction", frozen_array(self.direction, (3,)))


@dataclass(frozen=True)
class PowerModel:
    """Electrical power P(f) = c_forward |f|^exponent for f > 0, c_reverse |f|^exponent for f < 0."""

    exponent: float = 1.5
    c_forward: float = 1.163
    c_reverse: float = 1.774


@dataclass(frozen=True)
class Battery:
    """Supply of the T200s: bus voltage = voltage - internal_resistance * (total current), in V, Ω, A."""

    voltage: float  # open-circuit
    internal_resistance: float = 0.0
    capacity_Ah: float | None = None  # reports the state of charge when given


@dataclass(frozen=True)
class Thrusters:
    units: tuple[ThrusterUnit, ...]
    power: PowerModel = PowerModel()
    pwm_resolution_us: int = 1  # T200 ESC command step
    voltage: float | None = None  # stiff supply of the T200s when there is no [battery]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(u.name for u in self.units)

    @property
    def has_t200(self) -> bool:
        return any(u.model == "t200" for u in self.units)

    @property
    def rate_limited(self) -> bool:
        return any(u.rate_limit > 0 for u in self.units)


@dataclass(frozen=True, eq=False)
class Trajectory:
    kind: str
    duration: float
    radius: float = 2.0
    period: float = 40.0
    vertical_speed: float = 0.0
    heading: str = "tangent"
    heading_angle: float = 0.0  # rad, used when heading == "fixed"
    ramp_time: float = 5.0
    waypoints: np.ndarray | None = None  # (m, 4): x, y, z [m], heading [rad]
    segment_time: float | None = None


@dataclass(frozen=True, eq=False)
class Controller:
    kind: str = "computed_torque"
    natural_frequency: np.ndarray = field(default_factory=lambda: frozen_array([1.0] * 6))
    damping_ratio: np.ndarray = field(default_factory=lambda: frozen_array([1.0] * 6))
    integral_gain: np.ndarray = field(default_factory=lambda: frozen_array([0.0] * 6))
    model_error: float = 0.0


@dataclass(frozen=True, eq=False)
class AllocationSettings:
    weights: np.ndarray | None
    tracking_weight: float = 1000.0
    allocators: tuple[str, ...] = DEFAULT_ALLOCATORS
    tolerance: str = "default"
    options: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class Simulation:
    dt: float = 0.01
    substeps: int = 1
    seed: int = 0

    def steps(self, duration: float) -> int:
        return int(round(duration / self.dt))


@dataclass(frozen=True)
class Fault:
    time: float
    thruster: str
    kind: str
    value: float = 0.0
    known_to_allocator: bool = True


@dataclass(frozen=True, eq=False)
class Scenario:
    name: str
    description: str
    environment: Environment
    current: Current
    vehicle: Vehicle
    thrusters: Thrusters
    trajectory: Trajectory
    controller: Controller
    allocation: AllocationSettings
    simulation: Simulation
    faults: tuple[Fault, ...] = ()
    battery: Battery | None = None
    schema: int = SCHEMA_VERSION
    source_text: str = ""  # the exact TOML text, for the results copy and its hash
    source_path: str | None = None
    plausibility_warnings: tuple[str, ...] = ()  # 'key.path: message', see the module docstring

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.source_text.encode()).hexdigest()

    @property
    def supply_voltage(self) -> float:
        """The T200s' highest (no-load) supply in V: the battery's open-circuit voltage, else thrusters.voltage."""
        if self.battery is not None:
            return self.battery.voltage
        return self.thrusters.voltage if self.thrusters.voltage is not None else math.nan

    @property
    def uses_step_bounds(self) -> bool:
        """Whether the loop gives the allocator per-step bounds: a T200, a rate limit or a battery."""
        return self.thrusters.has_t200 or self.thrusters.rate_limited or self.battery is not None


# --------------------------------------------------------------------------------------------
# Validation

# Magnitude bounds that keep the costs of problem (6) and their relative gaps meaningful in float64
# (docs/scenario-format.md states why, next to the keys).
POSITION_MAX_M = 1e3  # |each coordinate| of thruster, CG and CB positions
WEIGHT_RANGE = (1e-6, 1e6)  # each entry of allocation.weights (so max / min <= 1e12)
TRACKING_WEIGHT_RANGE = (1e-9, 1e9)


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
        elif (
            not np.allclose(added, added.T, atol=1e-12)
            or _min_eigenvalue_scaled(added) * float(np.abs(added).max()) < -1e-12
        ):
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


def _supply_voltage_check(t: Table, name: str, volts: float | None) -> float | None:
    """A T200 supply must lie in the measured range (no extrapolation): `volts`, or None after an error."""
    from .t200 import VOLTAGES

    if volts is not None and not VOLTAGES[0] <= volts <= VOLTAGES[-1]:
        t.error(name, f"{volts:g} V is outside the T200 data's range [{VOLTAGES[0]}, {VOLTAGES[-1]}] V")
        return None
    return volts


def _read_battery(t: Table) -> Battery | None:
    n_before = len(t.problems)
    volts = _supply_voltage_check(t, "voltage", t.number("voltage", required=True, positive=True))
    resistance = t.number("internal_resistance", 0.0, nonnegative=True)
    capacity = t.number("capacity_Ah", None, positive=True)
    t.finish()
    if len(t.problems) > n_before or volts is None or resistance is None:
        return None
    return Battery(float(volts), float(resistance), None if capacity is None else float(capacity))


def _declares_t200(t: Table, model: str | None) -> bool:
    """Does any unit (by its own `model` or the table's) use the T200 model? Read from the raw table."""
    raw = t.data.get("unit") if isinstance(t.data, dict) else None
    units = [u for u in raw if isinstance(u, dict)] if isinstance(raw, list) else []
    return any(u.get("model", model) == "t200" for u in units) or (model == "t200" and not units)


def _t200_range(u: Table, lo: float | None, hi: float | None, supply: float, resolution: int):
    """A T200 unit's box: the attainable range at `supply` (PWM grid of `resolution`), cut by the file's
    min_thrust / max_thrust, which must keep 0 N (1500 us) inside; (None, None) after an error."""
    from .t200 import t200_curves

    if lo is not None and lo > 0:
        u.error("min_thrust", f"must be <= 0 for a T200 (1500 us gives 0 N), got {lo:g}")
        return None, None
    if hi is not None and hi < 0:
        u.error("max_thrust", f"must be >= 0 for a T200 (1500 us gives 0 N), got {hi:g}")
        return None, None
    thrust = t200_curves().inverse_table(supply, float(resolution)).thrust
    return (
        float(thrust[0]) if lo is None else max(lo, float(thrust[0])),
        float(thrust[-1]) if hi is None else min(hi, float(thrust[-1])),
    )


def _read_thrusters(t: Table, battery_voltage: float | None) -> Thrusters | None:
    """[thrusters]; `battery_voltage` is the [battery] open-circuit voltage (NaN: a battery whose voltage is
    invalid, None: no battery), the T200s' supply instead of thrusters.voltage."""
    n_before = len(t.problems)
    model = t.string("model", "ideal", choices=THRUSTER_MODELS)
    t200 = _declares_t200(t, model)
    all_ideal = model == "ideal" and not t200
    f_min = t.number("min_thrust", required=all_ideal)
    f_max = t.number("max_thrust", required=all_ideal)
    if f_min is not None and f_max is not None and f_max <= f_min:
        t.error(None, f"max_thrust ({f_max:g}) must exceed min_thrust ({f_min:g})")
    lag = t.number("time_constant", 0.0, nonnegative=True)
    rate = t.number("rate_limit", 0.0, nonnegative=True)
    resolution = t.number("pwm_resolution_us", 1, integer=True, positive=True)
    if resolution is not None and resolution > PWM_RESOLUTION_MAX_US:
        t.error("pwm_resolution_us", f"must be at most {PWM_RESOLUTION_MAX_US} us, got {resolution}")
        resolution = None
    volts = _supply_voltage_check(t, "voltage", t.number("voltage", None, positive=True))
    if "voltage" in t.data and battery_voltage is not None:
        t.error("voltage", "not used with a [battery] table: battery.voltage supplies the T200s")
    elif "voltage" not in t.data and battery_voltage is None and t200:
        t.error("voltage", "required for T200 thrusters without a [battery] table (their supply in V)")
    supply = battery_voltage if battery_voltage is not None else volts
    p = t.table("power")
    power = PowerModel(
        exponent=p.number("exponent", 1.5, positive=True) or 1.5,
        c_forward=p.number("c_forward", 1.163, nonnegative=True) or 0.0,
        c_reverse=p.number("c_reverse", 1.774, nonnegative=True) or 0.0,
    )
    p.finish()
    units = []
    seen: set[str] = set()
    for i, u in enumerate(t.tables("unit", required=True)):
        name = u.string("name", f"T{i + 1}")
        if name is not None and (not name.strip() or not name.isprintable() or len(name) > 64):
            u.error("name", f"must be 1 to 64 printable characters (it names timeseries columns), got {name!r}")
            name = None
        if name is not None and name in seen:
            u.error("name", f"duplicate thruster name {name!r}")
        seen.add(name)
        unit_model = u.string("model", model, choices=THRUSTER_MODELS)
        pos = u.array("position", ((3,),), required=True, bound=POSITION_MAX_M)
        d = u.array("direction", ((3,),), required=True)
        if d is not None and np.linalg.norm(d) < 1e-9:
            u.error("direction", "must not be the zero vector")
            d = None
        elif d is not None:
            raw = d
            d = d / np.abs(d).max()  # scale first: the norm of huge entries overflows
            length = float(np.abs(raw).max() * np.linalg.norm(d))
            d = d / np.linalg.norm(d)
            direction_length_check(u, length, d)
        lo = u.number("min_thrust", f_min)
        hi = u.number("max_thrust", f_max)
        if lo is not None and hi is not None and hi <= lo:
            u.error(None, f"max_thrust ({hi:g}) must exceed min_thrust ({lo:g})")
        elif unit_model == "ideal" and not all_ideal:
            for key, value in (("min_thrust", lo), ("max_thrust", hi)):
                if value is None and key not in t.data:
                    u.error(key, f"required for an ideal thruster (here or as thrusters.{key})")
        elif unit_model == "t200" and supply is not None and math.isfinite(supply) and resolution is not None:
            lo, hi = _t200_range(u, lo, hi, supply, int(resolution))
        tc = u.number("time_constant", lag, nonnegative=True)
        unit_rate = u.number("rate_limit", rate, nonnegative=True)
        u.finish()
        if (
            name is not None
            and unit_model is not None
            and pos is not None
            and d is not None
            and lo is not None
            and hi is not None
            and tc is not None
            and unit_rate is not None
        ):
            units.append(ThrusterUnit(name, pos, d, float(lo), float(hi), float(tc), unit_model, float(unit_rate)))
    t.finish()
    if len(t.problems) > n_before or len(units) < len(t.data.get("unit", [])):
        return None  # a T200 without a valid supply: the supply's problem is recorded
    return Thrusters(units=tuple(units), power=power, pwm_resolution_us=int(resolution), voltage=volts)


def supply_notices(thrusters: Thrusters, battery: Battery | None, dt: float) -> list[str]:
    """Warnings on the T200 supply: a rate limit finer than one PWM step (r dt below the largest thrust
    step between neighbouring PWM commands at the supply voltage), a battery without a T200 to feed."""
    from .t200 import t200_curves

    out = []
    if battery is not None and not thrusters.has_t200:
        out.append('battery: no thruster has model = "t200"; only T200s draw from the battery')
    volts = battery.voltage if battery is not None else thrusters.voltage
    resolution = thrusters.pwm_resolution_us
    for i, u in enumerate(thrusters.units):
        if u.model != "t200" or u.rate_limit <= 0 or volts is None:
            continue
        step = float(np.diff(t200_curves().inverse_table(volts, float(resolution)).thrust).max())
        per_step = u.rate_limit * dt
        if per_step < step:
            out.append(
                f"thrusters.unit[{i}].rate_limit: r dt = {per_step:.3g} N per control period is below the thrust "
                f"step of one PWM step ({step:.3g} N at {volts:g} V, {resolution} us): "
                "rate-limited commands round to the same PWM"
            )
    return out


def _read_trajectory(t: Table, dt: float | None) -> Trajectory | None:
    """The [trajectory] table; the valid kinds, their required keys and whether they use heading_deg
    come from control.trajectories.TRAJECTORY_KINDS."""
    from ..control.trajectories import HEADING_MODES, TRAJECTORY_KINDS

    n_before = len(t.problems)
    kind = t.string("kind", required=True, choices=tuple(TRAJECTORY_KINDS))
    spec = TRAJECTORY_KINDS.get(kind)
    duration = t.number("duration", required=True, positive=True)
    radius = t.number("radius", 2.0, positive=True)
    period = t.number("period", 40.0, positive=True)
    vz = t.number("vertical_speed", 0.0)
    heading = t.string("heading", "tangent", choices=HEADING_MODES)
    heading_deg = t.number("heading_deg", 0.0)
    ramp = t.number("ramp_time", 5.0, nonnegative=True)
    waypoints = None
    segment_time = t.number("segment_time", None, positive=True)
    required = spec.required if spec is not None else ()
    if "waypoints" in t.data or "waypoints" in required:
        waypoints = _read_waypoints(t, required="waypoints" in required)
    if spec is not None and spec.uses_heading_deg(heading):
        degrees_check(t, "heading_deg", heading_deg)
    t.finish()
    if duration is not None and dt is not None:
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
    if len(t.problems) > n_before:
        return None
    return Trajectory(
        kind=kind,
        duration=float(duration),
        radius=float(radius),
        period=float(period),
        vertical_speed=float(vz),
        heading=heading,
        heading_angle=math.radians(heading_deg),
        ramp_time=float(ramp),
        waypoints=waypoints,
        segment_time=None if segment_time is None else float(segment_time),
    )


def _read_waypoints(t: Table, required: bool) -> np.ndarray | None:
    """trajectory.waypoints: rows [x, y, z] or [x, y, z, heading_deg], as (m, 4) with heading in rad."""
    wp = t.raw("waypoints", required=required)
    if wp is MISSING:
        return None
    arr = numeric_array(wp)
    if arr is None or arr.ndim != 2 or arr.shape[1] not in (3, 4) or arr.shape[0] < 2:
        t.error("waypoints", f"expected at least 2 rows of [x, y, z] or [x, y, z, heading_deg], got {describe(wp)}")
        return None
    if not np.all(np.isfinite(arr)):
        t.error("waypoints", "all entries must be finite")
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
    w = t.number("tracking_weight", 1000.0, positive=True)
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
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError([f"cannot read file: {exc.strerror}"], str(path)) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError([f"not UTF-8 text (byte {exc.start}): a scenario is a TOML file"], str(path)) from None
    return parse_scenario(text, str(path))
