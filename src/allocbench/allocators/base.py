"""Allocator protocol, result type, the allocation problem and the registry.

Problem (6) of the paper, for a wrench demand tau (6,):

    min_f  1/2 f^T H f + w ||K f - tau||^2    s.t.  f_min <= f <= f_max

In standard QP form  min 1/2 f^T P f + q^T f  with  P = H + 2 w K^T K,  q = -2 w K^T tau.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import numpy as np

STATUSES = ("solved", "max_iterations", "inaccurate", "failed")
TOLERANCE_PRESETS = {"default": None, "low": 1e-3, "mid": 1e-6, "high": 1e-9}
THRUSTER_MODELS = ("ideal", "t200")


def _frozen(a: Any) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class AllocationProblem:
    """K (6, n), H (n, n) SPD, tracking weight w > 0, bounds f_min < f_max (n,).

    `thruster_models` names the model of each thruster, "ideal" or "t200" (the T200's published
    curves); () means every thruster is ideal.
    """

    K: np.ndarray
    H: np.ndarray
    tracking_weight: float
    f_min: np.ndarray
    f_max: np.ndarray
    names: tuple[str, ...] = ()
    thruster_models: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("K", "H", "f_min", "f_max"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        n = self.K.shape[1]
        if self.K.shape != (6, n) or self.H.shape != (n, n):
            raise ValueError(f"K must be (6, n) and H (n, n); got {self.K.shape}, {self.H.shape}")
        if self.f_min.shape != (n,) or self.f_max.shape != (n,):
            raise ValueError("f_min and f_max must have one entry per thruster")
        if not np.all(self.f_min < self.f_max):
            raise ValueError("f_min must be < f_max for every thruster")
        if not self.names:
            object.__setattr__(self, "names", tuple(f"T{i + 1}" for i in range(n)))
        models = tuple(self.thruster_models)
        if models and len(models) != n:
            raise ValueError(f"thruster_models must be () or have one entry per thruster ({n}); got {len(models)}")
        for i, m in enumerate(models):
            if m not in THRUSTER_MODELS:
                raise ValueError(f"thruster_models[{i}] must be one of {', '.join(THRUSTER_MODELS)}; got {m!r}")
        object.__setattr__(self, "thruster_models", models)

    @property
    def n(self) -> int:
        return self.K.shape[1]

    @property
    def P(self) -> np.ndarray:
        """Hessian of the QP form: H + 2 w K^T K."""
        return self.H + 2.0 * self.tracking_weight * self.K.T @ self.K

    @property
    def solver_scale(self) -> float:
        """Factor 1/(2w) applied to (P, q) before they reach a QP solver.

        Same minimiser; the objective becomes 1/2 ||K f - tau||^2 + f^T H f / (4w), of the order
        of the squared wrench residual, so that absolute solver tolerances (presets down to
        1e-9) are meaningful in float64. Unscaled, |J| reaches 1e7-1e9 on saturated steps and a
        1e-9 absolute duality gap is below one ulp of the objective.
        """
        return 1.0 / (2.0 * self.tracking_weight)

    def q(self, tau: np.ndarray) -> np.ndarray:
        """Linear term of the QP form: -2 w K^T tau."""
        return -2.0 * self.tracking_weight * (self.K.T @ np.asarray(tau, dtype=float))

    def cost(self, f: np.ndarray, tau: np.ndarray) -> float:
        """Objective of (6): 1/2 f^T H f + w ||K f - tau||^2."""
        f = np.asarray(f, dtype=float)
        r = self.K @ f - np.asarray(tau, dtype=float)
        return float(0.5 * f @ self.H @ f + self.tracking_weight * r @ r)


class StepBounds(NamedTuple):
    """The thrust bounds of one closed-loop step, inside the problem's box.

    problem.f_min <= lo <= hi <= problem.f_max (n,) each; lo == hi is allowed (a collapsed
    thruster, e.g. a battery sagged to nothing: its thrust is lo). `voltage` is the bus voltage
    of the step in V, NaN when every thruster is ideal.
    """

    lo: np.ndarray
    hi: np.ndarray
    voltage: float = math.nan


@dataclass(frozen=True, slots=True)
class Allocation:
    """One allocator answer: thrust within bounds, iteration count if known, status.

    `pwm` (optional, (n,) in microseconds) is the ESC command of the t200 thrusters when the
    allocator computes it itself (the ArduSub mixer sends PWM = 1500 + 400 t straight to the
    ESC); the loop then uses it for t200 units instead of inverting the thrust curve.
    """

    thrust: np.ndarray
    iterations: int | None = None
    status: str = "solved"
    pwm: np.ndarray | None = None

    def __getattr__(self, name: str) -> Any:
        # Only reached for an unset slot: new_allocation leaves `pwm` unset when it is None (one
        # slot write less on every allocator's hot path); it then reads as None.
        if name == "pwm":
            return None
        raise AttributeError(f"'Allocation' object has no attribute {name!r}")


_new_object = object.__new__
# The slot descriptors bypass the frozen __setattr__; typed Any because mypy sees the class
# attributes as the fields' values, not as the member descriptors they are.
_slots: Any = Allocation
_set_thrust = _slots.thrust.__set__
_set_iterations = _slots.iterations.__set__
_set_status = _slots.status.__set__
_set_pwm = _slots.pwm.__set__


def new_allocation(
    thrust: np.ndarray, iterations: int | None, status: str, pwm: np.ndarray | None = None
) -> Allocation:
    """``Allocation(thrust, iterations, status, pwm)`` without the dataclass ``__init__`` (which
    goes through ``object.__setattr__`` per field): for allocators' hot paths; same object."""
    a = _new_object(Allocation)
    _set_thrust(a, thrust)
    _set_iterations(a, iterations)
    _set_status(a, status)
    if pwm is not None:  # unset reads as None (Allocation.__getattr__)
        _set_pwm(a, pwm)
    return a


@runtime_checkable
class Allocator(Protocol):
    name: ClassVar[str]

    def __init__(self, problem: AllocationProblem, **options: Any) -> None: ...

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        """Allocate the wrench demand tau (6,).

        `bounds` None means the problem's box [f_min, f_max] (the fast path). Otherwise the
        answer's thrust lies in [bounds.lo, bounds.hi], which lie within the box; lo == hi is
        allowed and yields thrust lo for that thruster. Plug-ins written as solve(tau) remain
        valid (see accepts_bounds): the loop then clips their answer into the step's bounds.
        """
        ...

    def reset(self) -> None: ...

    # OPTIONAL (not part of the runtime-checked protocol; test with hasattr):
    #
    #   def solve_batch(self, taus: np.ndarray, threads: int = 1
    #                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    #
    # Solve every row of taus (N, 6) as an independent demand, each from the cold state (the
    # answer of row k is that of reset(); solve(taus[k])), without touching the allocator's own
    # warm-start state. Returns thrust (N, n), iterations (N,) int64 (-1 where solve() reports
    # None) and status (N,) array of STATUSES strings. `threads` may split the rows over threads
    # (same result). For sweeps and `bench`-style random sets; never used in closed loop (not
    # causal). The classic allocators (pinv, pinv-scaled, pinv-redistributed, wls, admm,
    # admm-box) provide it.


_ACCEPTS_BOUNDS: dict[type, bool] = {}


def accepts_bounds(allocator: Any) -> bool:
    """Does ``allocator.solve`` take a ``bounds`` argument (StepBounds)?

    Decided once per class from the signature of its solve: a parameter named ``bounds``, a
    second positional parameter, or ``**kwargs``. Plug-ins written for solve(tau) do not.
    """
    cls = type(allocator)
    known = _ACCEPTS_BOUNDS.get(cls)
    if known is not None:
        return known
    try:
        params = list(inspect.signature(cls.solve).parameters.values())[1:]  # drop self
    except (AttributeError, TypeError, ValueError):
        params = []
    kinds = inspect.Parameter
    ok = any(p.name == "bounds" or p.kind in (kinds.VAR_KEYWORD, kinds.VAR_POSITIONAL) for p in params) or (
        sum(p.kind in (kinds.POSITIONAL_ONLY, kinds.POSITIONAL_OR_KEYWORD) for p in params) >= 2
    )
    _ACCEPTS_BOUNDS[cls] = ok
    return ok


class AllocatorError(ValueError):
    """Unknown allocator name, unknown option or unusable backend."""


@dataclass(frozen=True)
class AllocatorSpec:
    """Registry entry: how to build an allocator and what it needs."""

    name: str
    family: str
    factory: Callable[..., Allocator]
    backend: str | None = None  # importable distribution name that must be present
    description: str = ""
    options: tuple[str, ...] = ()  # accepted option names (besides tolerance)
    extra: dict[str, Any] = field(default_factory=dict)
