"""`qpsolvers:<solver>`: one `qpsolvers.solve_problem` call per step, what a typical user writes.

One allocator per solver in `qpsolvers.available_solvers`. The matrices are prebuilt in the
constructor (P dense for solvers in `qpsolvers.dense_solvers`, CSC otherwise, so no sparse
conversion happens per step), in one stored `qpsolvers.Problem`; each step rebinds its
linear term `problem.q` to the new q = -2wK^T tau (a new array: nothing a solver may have
kept is overwritten) and calls `solve_problem` with the preset's settings from
`solver_settings`. Rebinding q was measured 3-4 us cheaper per step than building a new
`Problem` from the prebuilt matrices (about 6 % of a qpsolvers:daqp step); both are what a
user writes. Every call is a cold solve: qpsolvers rebuilds the solver (and, for sparse
solvers, its factorisation) each time, and no `initvals` are passed.

Status: `Solution.found` -> "solved", otherwise "failed" (previous thrust held); then the
shared `BoxFinish` clips into the box and downgrades "solved" to "inaccurate" on a bound
violation above the tolerance. Iterations come from `Solution.extras["info"].iter` where the
qpsolvers interface provides it (osqp, proxqp, piqp, qpalm), else None. reset() only
clears the held thrust (there is no warm-start state).

With a step's bounds (base.StepBounds) the call's problem gets them as lb/ub (and the clip of
`BoxFinish` uses them); without, the box. Collapsed thrusters (lo == hi) become equality rows
A f = b with their lb/ub left at the box; a step with every thruster collapsed is answered lo
without a call.
"""

from __future__ import annotations

import importlib
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from .base import Allocation, AllocationProblem, AllocatorError, AllocatorSpec, StepBounds
from .registry import register
from .settings import DISTRIBUTIONS, BoxFinish, solver_settings

# Call keywords that are not tolerances: OSQP 1.x warns on every solve() without raise_error.
_CALL_KWARGS: dict[str, dict[str, Any]] = {"osqp": {"raise_error": False}}


class QpsolversAllocator:
    name: ClassVar[str]
    solver: ClassVar[str]

    def __init__(self, problem: AllocationProblem, tolerance: str = "default", **options: Any) -> None:
        if options:
            raise AllocatorError(f"allocator {self.name!r} takes no options; got {', '.join(sorted(options))}")
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.problem = problem
        self.tolerance = tolerance
        self.settings = {**solver_settings(self.solver, tolerance), **_CALL_KWARGS.get(self.solver, {})}
        P = np.array(problem.P) * problem.solver_scale  # see AllocationProblem.solver_scale
        if self.solver not in qpsolvers.dense_solvers:
            P = sp.csc_matrix(P)
        self._box = (np.array(problem.f_min), np.array(problem.f_max))
        self._qp = qpsolvers.Problem(P, np.zeros(problem.n), lb=self._box[0], ub=self._box[1])
        self._q_of_tau = -np.array(problem.K.T)  # scaled q (AllocationProblem.solver_scale)
        self._finish = BoxFinish(problem, tolerance)
        if self.solver == "highs":
            from .native import quiet_highs_banner

            quiet_highs_banner()

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        qp = self._qp
        qp.q = self._q_of_tau @ tau
        lo = hi = None
        qp.A = qp.b = None
        if bounds is None:
            qp.lb, qp.ub = self._box
        else:  # the step's bounds go into this call's problem (a new array each: nothing kept is overwritten)
            lo, hi = np.array(bounds.lo, dtype=float), np.array(bounds.hi, dtype=float)
            if np.array_equal(lo, hi):  # nothing left to choose
                self._finish.last = lo
                return Allocation(lo.copy(), 0, "solved")
            eq = lo == hi
            if eq.any():  # collapsed thrusters as equality rows, their box bounds inactive (quadprog
                # calls lb == ub inconsistent, interior points struggle with a zero-width box)
                qp.A, qp.b = np.eye(lo.size)[eq], lo[eq]
                qp.lb, qp.ub = np.where(eq, self._box[0], lo), np.where(eq, self._box[1], hi)
            else:
                qp.lb, qp.ub = lo, hi
        solution = self._qpsolvers.solve_problem(qp, self.solver, **self.settings)
        info = solution.extras.get("info") if solution.extras else None
        return self._finish(
            solution.x if solution.found else None,
            "solved" if solution.found else "failed",
            getattr(info, "iter", None),
            lo,
            hi,
        )

    def reset(self) -> None:
        self._finish.reset()


def _probe(solver: str):
    def probe() -> None:
        qpsolvers = importlib.import_module("qpsolvers")
        if solver not in qpsolvers.available_solvers:
            raise ImportError(f"qpsolvers cannot use {solver}")

    return probe


def _register_all() -> None:
    try:
        import qpsolvers
    except ImportError:  # no qpsolvers: no qpsolvers:* allocators
        return
    for solver in qpsolvers.available_solvers:
        name = f"qpsolvers:{solver}"
        cls = type(
            f"Qpsolvers_{solver}",
            (QpsolversAllocator,),
            {
                "name": name,
                "solver": solver,
                "__module__": __name__,
                "__doc__": f"qpsolvers.solve_problem(..., solver={solver!r}) per step.",
            },
        )
        globals()[cls.__name__] = cls  # importable by name, so instances pickle
        register(
            AllocatorSpec(
                name=name,
                family="qpsolvers",
                factory=cls,
                backend=DISTRIBUTIONS.get(solver, solver),
                description=f"one qpsolvers.solve_problem call per step with solver {solver!r}",
                options=(),
                extra={"probe": _probe(solver)},
            )
        )


_register_all()
