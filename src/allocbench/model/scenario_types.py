"""The frozen dataclasses a validated scenario is made of (Scenario and its sections: Vehicle, Current,
Thrusters / ThrusterUnit / PowerModel, Battery, Trajectory, Controller, AllocationSettings, Simulation,
Fault), with read-only numpy arrays (`frozen_array`) so a Scenario can be shared and cached by identity.

No validation here (only the schema limits the readers check), except the one invariant the dynamics
rely on, checked by `asymmetry` in Vehicle and reported by the reader: M_A is exactly symmetric.
model.scenario reads and checks a TOML file into these (and re-exports every name, so
`from allocbench.model.scenario import Scenario` works).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def frozen_array(a, shape=None) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if shape is not None:
        arr = arr.reshape(shape)
    arr.setflags(write=False)
    return arr


def asymmetry(M: np.ndarray) -> str | None:
    """None if M == M^T exactly (bit for bit), else the first (row-major) pair that differs, 1-based."""
    M = np.asarray(M, dtype=float)
    bad = np.argwhere(M != M.T)
    if len(bad) == 0:
        return None
    i, j = (int(k) for k in bad[0])
    return f"entry ({i + 1}, {j + 1}) = {float(M[i, j])!r} but ({j + 1}, {i + 1}) = {float(M[j, i])!r}"


@dataclass(frozen=True, eq=False)
class Vehicle:
    """Rigid body and hydrodynamics, body axes FRD about the origin CO.

    inertia: (3, 3) about the CG; added_mass: (6, 6) PSD and exactly symmetric (M_A = M_A^T bit for bit,
    ValueError otherwise), so that every consumer uses it as given: the plant's C_A(nu_r) (Fossen's m2c of
    sym(M_A) = M_A) and the DH model's nu_r x* (M_A nu_r) see the same matrix;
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
        why = asymmetry(self.added_mass)
        if why is not None:
            raise ValueError(f"added_mass must be exactly symmetric: {why}")
        object.__setattr__(self, "linear_damping", frozen_array(self.linear_damping, (6,)))
        object.__setattr__(self, "quadratic_damping", frozen_array(self.quadratic_damping, (6,)))

    @property
    def weight(self) -> float:
        return self.mass * self.gravity


SCHEMA_VERSION = 1
# Schema limits. Magnitude bounds that keep the costs of problem (6) and their relative gaps meaningful in
# float64 (docs/scenario-format.md states why, next to the keys):
POSITION_MAX_M = 1e3  # |each coordinate| of thruster, CG and CB positions
WEIGHT_RANGE = (1e-6, 1e6)  # each entry of allocation.weights (so max / min <= 1e12)
TRACKING_WEIGHT_RANGE = (1e-9, 1e9)
PWM_RESOLUTION_MAX_US = 100  # coarsest T200 ESC command step
DEFAULT_ALLOCATORS: tuple[str, ...] = ()  # empty = every built-in allocator available here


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
    """Supply of the T200s: bus voltage = V_oc - internal_resistance * (total current), in V, Ω, A.

    Without capacity_Ah, V_oc = voltage throughout; with it, V_oc follows the state of charge
    (model.battery, starting at the SoC whose V_oc is `voltage`) and an empty pack cuts the ESCs out."""

    voltage: float  # open-circuit, at the start
    internal_resistance: float = 0.0
    capacity_Ah: float | None = None  # the charge the pack holds when full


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
    """trajectory.kind, trajectory.duration [s] and `params`, an instance of the kind's parameter dataclass
    (its other keys: control.trajectories.TRAJECTORY_KINDS[kind].params)."""

    kind: str
    duration: float
    params: Any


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
