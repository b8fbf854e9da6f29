"""Allocator protocol, result type, the allocation problem and the registry.

Problem (6) of the paper, for a wrench demand tau (6,):

    min_f  1/2 f^T H f + w ||K f - tau||^2    s.t.  f_min <= f <= f_max

In standard QP form  min 1/2 f^T P f + q^T f  with  P = H + 2 w K^T K,  q = -2 w K^T tau.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

STATUSES = ("solved", "max_iterations", "inaccurate", "failed")
TOLERANCE_PRESETS = {"default": None, "low": 1e-3, "mid": 1e-6, "high": 1e-9}


def _frozen(a: Any) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class AllocationProblem:
    """K (6, n), H (n, n) SPD, tracking weight w > 0, bounds f_min < f_max (n,)."""

    K: np.ndarray
    H: np.ndarray
    tracking_weight: float
    f_min: np.ndarray
    f_max: np.ndarray
    names: tuple[str, ...] = ()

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


@dataclass(frozen=True, slots=True)
class Allocation:
    """One allocator answer: thrust within bounds, iteration count if known, status."""

    thrust: np.ndarray
    iterations: int | None = None
    status: str = "solved"


_new_object = object.__new__
# The slot descriptors bypass the frozen __setattr__; typed Any because mypy sees the class
# attributes as the fields' values, not as the member descriptors they are.
_slots: Any = Allocation
_set_thrust = _slots.thrust.__set__
_set_iterations = _slots.iterations.__set__
_set_status = _slots.status.__set__


def new_allocation(thrust: np.ndarray, iterations: int | None, status: str) -> Allocation:
    """``Allocation(thrust, iterations, status)`` without the dataclass ``__init__`` (which goes
    through ``object.__setattr__`` three times): for allocators' hot paths; same object."""
    a = _new_object(Allocation)
    _set_thrust(a, thrust)
    _set_iterations(a, iterations)
    _set_status(a, status)
    return a


@runtime_checkable
class Allocator(Protocol):
    name: ClassVar[str]

    def __init__(self, problem: AllocationProblem, **options: Any) -> None: ...

    def solve(self, tau: np.ndarray) -> Allocation: ...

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
