"""Thruster geometry, limits, lag, power and faults.

Thruster i at position r_i with unit direction d_i contributes K[:, i] = [d_i; r_i x d_i]
(moments about CO), so the body wrench of thrusts f is tau = K f.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..allocators.base import AllocationProblem
from .scenario import Fault, PowerModel, Scenario

DOF_NAMES = ("X", "Y", "Z", "K", "M", "N")


def configuration_matrix(scenario: Scenario) -> np.ndarray:
    """K (6, n): columns [d_i; r_i x d_i] (one np.cross over every thruster)."""
    units = scenario.thrusters.units
    r = np.array([u.position for u in units], dtype=float).reshape(-1, 3)
    d = np.array([u.direction for u in units], dtype=float).reshape(-1, 3)
    return np.concatenate([d, np.cross(r, d)], axis=1).T.copy()


def thrust_limits(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    units = scenario.thrusters.units
    return (np.array([u.min_thrust for u in units]), np.array([u.max_thrust for u in units]))


def allocation_problem(scenario: Scenario) -> AllocationProblem:
    """Problem (6) of the scenario: K, H = diag(weights) (identity by default), w, bounds (a T200's box is
    its attainable range at the flight's highest supply voltage, see ThrusterUnit), thruster models
    (() when every thruster is ideal, as before thruster models existed)."""
    K = configuration_matrix(scenario)
    f_min, f_max = thrust_limits(scenario)
    n = K.shape[1]
    weights = scenario.allocation.weights
    H = np.diag(weights) if weights is not None else np.eye(n)
    return AllocationProblem(
        K=K,
        H=H,
        tracking_weight=scenario.allocation.tracking_weight,
        f_min=f_min,
        f_max=f_max,
        names=scenario.thrusters.names,
        thruster_models=tuple(u.model for u in scenario.thrusters.units) if scenario.thrusters.has_t200 else (),
    )


def _null_left(K: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis (rows) of the wrench directions K cannot produce: y^T K = 0."""
    u, s, _ = np.linalg.svd(K)
    rank = int(np.sum(s > tol * max(1.0, s.max(initial=0.0))))
    return u[:, rank:].T


def describe_direction(y: np.ndarray) -> str:
    """A wrench direction as a readable combination of DOFs, e.g. '0.011 X - 1 M'."""
    y = y / np.abs(y).max()
    if y[np.argmax(np.abs(y))] < 0:
        y = -y
    terms = [(c, n) for c, n in zip(y, DOF_NAMES) if abs(c) > 1e-6]
    if len(terms) == 1:
        return f"pure {terms[0][1]}"
    out = ""
    for c, n in terms:
        sign = "-" if c < 0 else "+"
        mag = f"{abs(c):.3g} " if abs(abs(c) - 1) > 1e-9 else ""
        out += f" {sign} {mag}{n}" if out else f"{'-' if c < 0 else ''}{mag}{n}"
    return out


def uncontrollable_directions(scenario: Scenario) -> list[str]:
    """Wrench directions outside the range of K (empty when rank K = 6)."""
    return [describe_direction(y) for y in _null_left(configuration_matrix(scenario))]


def attainable_maxima(K: np.ndarray, f_min: np.ndarray, f_max: np.ndarray) -> np.ndarray:
    """(6, 2): for each DOF j, the smallest and largest pure wrench s e_j = K f with f in the box.

    One LP per axis and sign: max ±s s.t. K f = s e_j, f_min <= f <= f_max. NaN where no
    non-zero pure wrench exists along that axis (rank-deficient sets).
    """
    from scipy.optimize import linprog

    n = K.shape[1]
    out = np.full((6, 2), np.nan)
    bounds = [(lo, hi) for lo, hi in zip(f_min, f_max)] + [(None, None)]
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1.0
        A_eq = np.hstack([K, -e[:, None]])
        for col, sign in ((0, 1.0), (1, -1.0)):
            c = np.zeros(n + 1)
            c[-1] = sign  # minimise s (col 0) or maximise s (col 1)
            res = linprog(c, A_eq=A_eq, b_eq=np.zeros(6), bounds=bounds, method="highs")
            if res.status == 0:
                out[j, col] = res.x[-1]
    out[np.abs(out) < 1e-9] = 0.0
    return out


def electrical_power(f: np.ndarray, model: PowerModel) -> np.ndarray:
    """P(f) = c_forward |f|^e for f > 0, c_reverse |f|^e for f < 0 (W, elementwise)."""
    f = np.asarray(f, dtype=float)
    c = np.where(f > 0, model.c_forward, model.c_reverse)
    return c * np.abs(f) ** model.exponent


@dataclass
class ThrusterBank:
    """Actual thrust from commands: saturation, a first-order lag per unit, then faults.

    f_lag += (1 - exp(-dt/T_i)) (clip(f_cmd, f_min, f_max) - f_lag), the exact discretisation of
    T_i f' = f_cmd - f over one control period (T_i = 0: ideal); f_act = fault(f_lag): an `off`
    unit gives 0 and a `stuck` one its value from the fault time on, `efficiency` scales f_lag.
    A T200 unit is not clipped here (f_min = -inf, f_max = inf): its input is the thrust its PWM
    produces (sim.supply), which is physical as it is.
    """

    f_min: np.ndarray
    f_max: np.ndarray
    time_constants: np.ndarray
    names: tuple[str, ...]
    faults: tuple[Fault, ...]
    dt: float

    def __post_init__(self) -> None:
        tc = np.asarray(self.time_constants, dtype=float)
        self.blend = np.where(tc > 0, -np.expm1(-self.dt / np.where(tc > 0, tc, 1.0)), 1.0)
        self.index = {n: i for i, n in enumerate(self.names)}
        self.f_lag = np.zeros(len(self.names))

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> ThrusterBank:
        f_min, f_max = thrust_limits(scenario)
        t200 = np.array([u.model == "t200" for u in scenario.thrusters.units], dtype=bool)
        f_min, f_max = np.where(t200, -np.inf, f_min), np.where(t200, np.inf, f_max)
        tc = np.array([u.time_constant for u in scenario.thrusters.units])
        return cls(f_min, f_max, tc, scenario.thrusters.names, scenario.faults, scenario.simulation.dt)

    def apply_faults(self, f: np.ndarray, t: float) -> np.ndarray:
        for fault in self.faults:
            if t + 1e-12 >= fault.time:
                i = self.index[fault.thruster]
                if fault.kind == "off":
                    f[i] = 0.0
                elif fault.kind == "efficiency":
                    f[i] *= fault.value
                else:  # stuck
                    f[i] = fault.value
        return f

    def step(self, f_cmd: np.ndarray, t: float) -> np.ndarray:
        self.f_lag += self.blend * (np.minimum(np.maximum(f_cmd, self.f_min), self.f_max) - self.f_lag)
        return self.apply_faults(self.f_lag.copy(), t) if self.faults else self.f_lag.copy()


def active_faults(faults: tuple[Fault, ...], t: float, known_only: bool = True) -> tuple[Fault, ...]:
    return tuple(f for f in faults if t + 1e-12 >= f.time and (f.known_to_allocator or not known_only))


def fault_switch_times(faults: tuple[Fault, ...]) -> list[float]:
    return sorted({f.time for f in faults if f.known_to_allocator})


@dataclass(frozen=True)
class DegradedProblem:
    """The allocation problem seen by an allocator that knows about faults.

    Off and stuck thrusters are removed (a stuck one contributes k_i v_i, subtracted from the
    demand); an efficiency factor e scales its column (command f gives thrust e f). `expand`
    maps the reduced command back to all n thrusters.
    """

    problem: AllocationProblem
    free: np.ndarray  # indices of the thrusters the allocator commands
    offset_wrench: np.ndarray  # wrench of stuck thrusters
    fixed_command: np.ndarray  # command sent to removed thrusters

    @classmethod
    def build(cls, nominal: AllocationProblem, faults: tuple[Fault, ...]) -> DegradedProblem:
        n = nominal.n
        K = np.array(nominal.K)
        index = {name: i for i, name in enumerate(nominal.names)}
        removed = np.zeros(n, bool)
        offset = np.zeros(6)
        fixed = np.zeros(n)
        for fault in faults:
            i = index[fault.thruster]
            if fault.kind == "off" or (fault.kind == "efficiency" and fault.value == 0):
                removed[i] = True
            elif fault.kind == "stuck":
                removed[i] = True
                offset += nominal.K[:, i] * fault.value
                fixed[i] = fault.value
            else:
                K[:, i] *= fault.value
        free = np.flatnonzero(~removed)
        problem = AllocationProblem(
            K=K[:, free],
            H=nominal.H[np.ix_(free, free)],
            tracking_weight=nominal.tracking_weight,
            f_min=nominal.f_min[free],
            f_max=nominal.f_max[free],
            names=tuple(nominal.names[i] for i in free),
            thruster_models=tuple(nominal.thruster_models[i] for i in free) if nominal.thruster_models else (),
        )
        return cls(problem, free, offset, fixed)

    def expand(self, f_free: np.ndarray) -> np.ndarray:
        f = self.fixed_command.copy()
        f[self.free] = f_free
        return f


def summary(scenario: Scenario) -> dict:
    """Thruster count, rank of K, uncontrollable directions and per-axis attainable extremes."""
    K = configuration_matrix(scenario)
    f_min, f_max = thrust_limits(scenario)
    return {
        "thrusters": K.shape[1],
        "rank": int(np.linalg.matrix_rank(K, tol=1e-9)),
        "uncontrollable": uncontrollable_directions(scenario),
        "attainable": attainable_maxima(K, f_min, f_max),
    }


__all__ = [
    "DOF_NAMES",
    "configuration_matrix",
    "thrust_limits",
    "allocation_problem",
    "uncontrollable_directions",
    "attainable_maxima",
    "electrical_power",
    "ThrusterBank",
    "DegradedProblem",
    "active_faults",
    "fault_switch_times",
    "summary",
]
