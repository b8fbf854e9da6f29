"""Persistent native QP-solver allocators: one small class per backend.

Every class has the same shape (`_NativeAllocator`):

- the constructor builds the solver object ONCE (`_build`): P = H + 2wK^T K, the box
  f_min <= f <= f_max, the tolerance keys from `settings.solver_settings`, printing off;
- `solve(tau)` only updates the linear term q = -2wK^T tau and re-solves (`_step`), so
  factorisations and workspaces are reused and warm starts carry over where the solver
  has them;
- `_step` returns (raw x, allocbench status, iterations); `settings.BoxFinish` turns that
  into the `Allocation` the same way for all backends: a fresh array clipped into the box,
  "solved" downgraded to "inaccurate" if the raw x violated a bound by more than the
  tolerance, "failed" (previous thrust held, zeros clipped at first) if the solver failed;
- `reset()` forgets warm-start state by rebuilding the solver object; for solvers without
  warm start (`stateful = False`: quadprog, piqp, clarabel, qpalm) it only clears the held
  thrust.
- `solve(tau, bounds)` with a step's bounds (base.StepBounds) updates the solver's bounds in
  place together with q, without rebuilding or refactorising anything: daqp
  `update(f=, blower=, bupper=)` (the active set carries over), osqp `update(q=, l=, u=)`,
  proxqp `update(g=, l_box=, u_box=)`, piqp `update(c=, x_l=, x_u=)`, clarabel
  `update(q=, b=)` (the cone's right-hand side [f_max; -f_min] -> [hi; -lo]), quadprog the
  constraint vector of the call, highs `changeColsBounds`, qpalm `update_bounds(bmin=, bmax=)`.
  The next step without bounds writes the box back once. A step whose bounds are all
  collapsed (lo == hi) is answered lo without calling the solver; a partly collapsed one goes
  to the solver as equality bounds (quadprog: equality constraints; piqp: a reduced problem, see
  its class) and
  the clip makes those thrusters exactly lo.

Options (besides `tolerance`): `warm_start: bool = True` for daqp, osqp and proxqp (the
solvers with a usable warm start; False = cold start every step), and
`max_iterations: int | None = None` (the solver's own iteration limit; None = the preset's
or the solver's default) for all but quadprog.

Solver exceptions are not caught: the harness turns them into a "failed" step.
Solver packages are imported inside `_build`, so importing this module is cheap and a
missing package only makes its allocator unavailable (registry probe).
"""

from __future__ import annotations

import importlib
import os
import sys
from functools import cache
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from .base import Allocation, AllocationProblem, AllocatorError, AllocatorSpec, StepBounds
from .registry import register
from .settings import DISTRIBUTIONS, BoxFinish, solver_settings


class _NativeAllocator:
    name: ClassVar[str]
    summary: ClassVar[str]  # one line for the registry description
    solver: ClassVar[str]  # qpsolvers name, key of solver_settings()
    options: ClassVar[tuple[str, ...]] = ("max_iterations",)
    max_iter_key: ClassVar[str | None] = None  # the solver's own iteration-limit key
    stateful: ClassVar[bool] = True  # has warm-start state for reset() to clear

    def __init__(self, problem: AllocationProblem, tolerance: str = "default", **options: Any) -> None:
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise AllocatorError(
                f"allocator {self.name!r}: unknown option(s) "
                f"{', '.join(unknown)}; valid options: {', '.join(self.options)}"
            )
        self.problem = problem
        self.tolerance = tolerance
        self.warm_start = bool(options.get("warm_start", True))
        self.settings = solver_settings(self.solver, tolerance)
        # every class offering "max_iterations" names its max_iter_key (quadprog offers neither)
        if options.get("max_iterations") is not None and self.max_iter_key is not None:
            self.settings[self.max_iter_key] = int(options["max_iterations"])
        self.n = problem.n
        self.P = np.array(problem.P) * problem.solver_scale  # see AllocationProblem.solver_scale
        self.lb = np.array(problem.f_min)
        self.ub = np.array(problem.f_max)
        self._q_of_tau = -np.array(problem.K.T)  # scaled q = solver_scale * (-2w K^T tau) = this @ tau
        self._finish = BoxFinish(problem, tolerance)
        self._bounded = False  # the solver holds a step's bounds, not the box
        self._build()

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is None and not self._bounded:
            return self._finish(*self._step(self._q_of_tau @ tau))
        return self._solve_bounded(tau, bounds)

    def _solve_bounded(self, tau: np.ndarray, bounds: StepBounds | None) -> Allocation:
        """solve() with a step's bounds, or the first step back to the box after such steps."""
        if bounds is None:
            lo, hi = self.lb, self.ub
        else:
            lo, hi = np.array(bounds.lo, dtype=float), np.array(bounds.hi, dtype=float)
            if np.array_equal(lo, hi):  # nothing left to choose
                self._finish.last = lo
                return Allocation(lo.copy(), 0, "solved")
        self._bounded = bounds is not None
        return self._finish(*self._step(self._q_of_tau @ tau, lo, hi), lo, hi)

    def reset(self) -> None:
        self._finish.reset()
        if self.stateful:
            self._build()
            self._bounded = False

    # Per backend: build the solver object once; one step for a new linear term q (and, when
    # lo/hi are given, new bounds lo <= f <= hi, updated in place).
    def _build(self) -> None:
        raise NotImplementedError

    def _step(
        self, q: np.ndarray, lo: np.ndarray | None = None, hi: np.ndarray | None = None
    ) -> tuple[Any, str, int | None]:
        raise NotImplementedError


class _MutedStdout:
    """Swap `sys.stdout` for a null writer (OSQP prints its polishing note through Python,
    whatever `verbose` says). Costs two attribute swaps; not meant for concurrent threads."""

    class _Null:
        def write(self, s: str) -> int:
            return len(s)

        def flush(self) -> None:
            pass

    null = _Null()

    def __enter__(self) -> None:
        self.saved = sys.stdout
        sys.stdout = self.null

    def __exit__(self, *exc: Any) -> None:
        sys.stdout = self.saved


_MUTED = _MutedStdout()


@cache
def quiet_highs_banner() -> None:
    """HiGHS prints its banner on C stdout at the first `Highs()` of a process, whatever
    `output_flag` says: create that first instance with file descriptor 1 sent to /dev/null
    (once per process; later instances print nothing)."""
    import highspy

    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class DaqpAllocator(_NativeAllocator):
    """DAQP dual active set: `daqp.Model` set up once, `update(f=q)`, `solve()`.

    The box is passed as DAQP simple bounds (A has 0 rows). Warm start: the active set of
    the previous solve (`warm_start=False` passes a zero `sense` each step, a cold start).
    Status: exit flag 1/2 (optimal/soft optimal) -> solved; -4 iteration limit,
    -7 time limit -> max_iterations; anything else (infeasible, cycling, unbounded,
    nonconvex, overdetermined initial set) -> failed.
    """

    name = "daqp"
    summary = "persistent DAQP dual active set (daqp.Model): f updated per step, warm active set"
    solver = "daqp"
    options = ("warm_start", "max_iterations")
    max_iter_key = "iter_limit"
    _STATUS = {1: "solved", 2: "solved", -4: "max_iterations", -7: "max_iterations"}

    def _build(self) -> None:
        import daqp

        self._model = daqp.Model()
        if self.settings:
            self._model.settings = self.settings
        sense = np.zeros(self.n, dtype=np.intc)
        self._model.setup(self.P, np.zeros(self.n), np.zeros((0, self.n)), self.ub.copy(), self.lb.copy(), sense)
        self._cold = None if self.warm_start else {"sense": sense}

    def _step(self, q, lo=None, hi=None):
        if lo is not None:
            self._model.update(f=q, bupper=hi.copy(), blower=lo.copy(), **(self._cold or {}))
        elif self._cold is None:
            self._model.update(f=q)
        else:
            self._model.update(f=q, **self._cold)
        x, _, flag, info = self._model.solve()
        return x, self._STATUS.get(flag, "failed"), info["iterations"]


class OsqpAllocator(_NativeAllocator):
    """OSQP ADMM: `setup` once (upper-triangular CSC P, A = I CSC), `update(q=)`,
    `solve(raise_error=False)`, polishing on, `warm_starting` = the warm_start option.

    Status: OSQP_SOLVED -> solved; SOLVED_INACCURATE -> inaccurate; MAX_ITER_REACHED,
    TIME_LIMIT_REACHED -> max_iterations; anything else (infeasible, non-convex, unsolved,
    interrupted) -> failed.
    """

    name = "osqp"
    summary = "persistent OSQP ADMM: q updated per step, polishing on, warm-started"
    solver = "osqp"
    options = ("warm_start", "max_iterations")
    max_iter_key = "max_iter"

    def _build(self) -> None:
        import osqp

        S = osqp.SolverStatus
        self._status = {
            S.OSQP_SOLVED: "solved",
            S.OSQP_SOLVED_INACCURATE: "inaccurate",
            S.OSQP_MAX_ITER_REACHED: "max_iterations",
            S.OSQP_TIME_LIMIT_REACHED: "max_iterations",
        }
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            sp.triu(self.P, format="csc"),
            np.zeros(self.n),
            sp.eye(self.n, format="csc"),
            self.lb,
            self.ub,
            verbose=False,
            polishing=True,
            warm_starting=self.warm_start,
            **self.settings,
        )

    def _step(self, q, lo=None, hi=None):
        if lo is None:
            self._osqp.update(q=q)
        else:
            self._osqp.update(q=q, l=lo, u=hi)
        with _MUTED:  # "Polishing not needed - no active set detected" ignores verbose
            res = self._osqp.solve(raise_error=False)
        return res.x, self._status.get(res.info.status_val, "failed"), res.info.iter


class ProxqpAllocator(_NativeAllocator):
    """ProxQP (proxsuite) dense `QP(n, 0, 0, box_constraints=True)`: native box, `init`
    once, then ONE `solve()` right after `init` (proxsuite 0.8.0 segfaults on `update()`
    before the first `solve()`), per step `update(g=q)`, `solve()`; `results.x` is a view
    of solver memory, so it is copied (by the clip). Warm start:
    WARM_START_WITH_PREVIOUS_RESULT (`warm_start=False`: the default
    EQUALITY_CONSTRAINED_INITIAL_GUESS).

    Status: PROXQP_SOLVED -> solved; MAX_ITER_REACHED -> max_iterations;
    SOLVED_CLOSEST_PRIMAL_FEASIBLE -> inaccurate; infeasible / not run -> failed.
    """

    name = "proxqp"
    summary = "persistent ProxQP dense QP with native box: g updated per step, warm-started"
    solver = "proxqp"
    options = ("warm_start", "max_iterations")
    max_iter_key = "max_iter"

    def _build(self) -> None:
        from proxsuite import proxqp

        out = proxqp.QPSolverOutput
        self._status = {
            out.PROXQP_SOLVED: "solved",
            out.PROXQP_MAX_ITER_REACHED: "max_iterations",
            out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "inaccurate",
        }
        self._qp = proxqp.dense.QP(self.n, 0, 0, True)
        settings = self._qp.settings
        settings.verbose = False
        for key, value in self.settings.items():
            setattr(settings, key, value)
        settings.initial_guess = (
            proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            if self.warm_start
            else proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        )
        self._qp.init(self.P, np.zeros(self.n), None, None, None, None, None, self.lb, self.ub)
        self._qp.solve()  # required before any update(), see the class docstring

    def _step(self, q, lo=None, hi=None):
        if lo is None:
            self._qp.update(g=q)
        else:
            self._qp.update(g=q, l_box=lo, u_box=hi)
        self._qp.solve()
        res = self._qp.results
        return res.x, self._status.get(res.info.status, "failed"), res.info.iter


class PiqpAllocator(_NativeAllocator):
    """PIQP proximal interior point: `DenseSolver` set up once (native x_l/x_u box),
    `update(c=q)`, `solve()`; `result.x` is a view of solver memory, copied by the clip.
    No warm start in piqp 0.7 (reset() only clears the held thrust). Bounds are
    updated in place (`x_l`, `x_u`), except on a step with a collapsed thruster (lo == hi):
    piqp 0.7 fails or returns "solved" 30 N from the solution on x_l == x_u (and still fails
    with the interval widened to 1e-9 (f_max - f_min)), so that step solves the free
    thrusters' problem (P_FF, q_F + P_FC lo_C) in a solver set up for it (a rebuild, only on
    such steps).

    Status: PIQP_SOLVED -> solved; MAX_ITER_REACHED -> max_iterations; anything else
    (infeasible, numerics, unsolved, invalid settings) -> failed.
    """

    name = "piqp"
    summary = "persistent PIQP dense proximal interior point: c updated per step (no warm start)"
    solver = "piqp"
    max_iter_key = "max_iter"
    stateful = False

    def _build(self) -> None:
        import piqp

        self._status = {piqp.Status.PIQP_SOLVED: "solved", piqp.Status.PIQP_MAX_ITER_REACHED: "max_iterations"}
        self._piqp = piqp.DenseSolver()
        self._piqp.settings.verbose = False
        for key, value in self.settings.items():
            setattr(self._piqp.settings, key, value)
        self._piqp.setup(np.asfortranarray(self.P), np.zeros(self.n), None, None, None, None, None, self.lb, self.ub)

    def _step(self, q, lo=None, hi=None):
        if lo is None:
            self._piqp.update(c=q)
        elif np.any(lo == hi):
            return self._step_reduced(q, lo, hi)
        else:
            self._piqp.update(c=q, x_l=lo, x_u=hi)
        status = self._piqp.solve()
        res = self._piqp.result
        return res.x, self._status.get(status, "failed"), res.info.iter

    def _step_reduced(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[Any, str, int | None]:
        """A step with collapsed thrusters: the free ones' problem (P_FF, q_F + P_FC lo_C) in a
        solver built for it (piqp 0.7 fails or lands 30 N off on x_l == x_u, even widened to 1e-9)."""
        import piqp

        free = lo != hi
        x = lo.copy()
        if free.any():
            solver = piqp.DenseSolver()
            solver.settings.verbose = False
            for key, value in self.settings.items():
                setattr(solver.settings, key, value)
            P_FF = np.asfortranarray(self.P[np.ix_(free, free)])
            c = q[free] + self.P[np.ix_(free, ~free)] @ lo[~free]
            solver.setup(P_FF, c, None, None, None, None, None, lo[free], hi[free])
            status = solver.solve()
            if status != piqp.Status.PIQP_SOLVED:
                return None, self._status.get(status, "failed"), solver.result.info.iter
            x[free] = solver.result.x
            return x, "solved", solver.result.info.iter
        return x, "solved", 0


def clarabel_setup(options: dict[str, Any]) -> tuple[Any, dict[Any, str]]:
    """Clarabel settings (quiet, no presolve so that data updates are allowed, then `options`) and
    the map of its statuses to ours (see ClarabelAllocator)."""
    import clarabel

    S = clarabel.SolverStatus
    status = {
        S.Solved: "solved",
        S.AlmostSolved: "inaccurate",
        S.InsufficientProgress: "inaccurate",
        S.MaxIterations: "max_iterations",
        S.MaxTime: "max_iterations",
    }
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.presolve_enable = False
    for key, value in options.items():
        setattr(settings, key, value)
    return settings, status


class ClarabelAllocator(_NativeAllocator):
    """Clarabel interior point: `DefaultSolver` built once (upper-triangular CSC P,
    box as [I; -I] f <= [f_max; -f_min] in one nonnegative cone, `presolve_enable=False` so
    data updates are allowed), `update(q=)`, `solve()`. No warm start of the iterates
    (reset() only clears the held thrust).

    Status: Solved -> solved; AlmostSolved, InsufficientProgress -> inaccurate;
    MaxIterations, MaxTime -> max_iterations; anything else (infeasible or almost,
    numerical error, unsolved, callback) -> failed.
    """

    name = "clarabel"
    summary = "persistent Clarabel interior point: q updated per step (no warm start)"
    solver = "clarabel"
    max_iter_key = "max_iter"
    stateful = False

    def _build(self) -> None:
        import clarabel

        settings, self._status = clarabel_setup(self.settings)
        eye = sp.eye(self.n, format="csc")
        self._clarabel = clarabel.DefaultSolver(
            sp.triu(self.P, format="csc"),
            np.zeros(self.n),
            sp.vstack([eye, -eye], format="csc"),
            np.concatenate([self.ub, -self.lb]),
            [clarabel.NonnegativeConeT(2 * self.n)],
            settings,
        )

    def _step(self, q, lo=None, hi=None):
        if lo is None:
            self._clarabel.update(q=q)
        else:
            self._clarabel.update(q=q, b=np.concatenate([hi, -lo]))
        res = self._clarabel.solve()
        return res.x, self._status.get(res.status, "failed"), res.iterations


class QuadprogAllocator(_NativeAllocator):
    """quadprog Goldfarb-Idnani dual active set, exact: R^-1 of P = R^T R factorised once,
    C = [I, -I] and b = [f_min, -f_max] prebuilt, per step
    `solve_qp(Rinv, -q, C, b, 0, factorized=True)`. No warm start, no tolerance, no options
    (reset() only clears the held thrust).

    With a step's bounds the constraint vector of the call changes (no refactorisation);
    collapsed thrusters (lo == hi) become equality constraints (quadprog calls the pair of
    bounds inconsistent).

    Status: always solved (quadprog raises ValueError on an inconsistent or non-convex
    problem, which cannot happen for a box QP with P > 0; the exception propagates).
    """

    name = "quadprog"
    summary = "quadprog Goldfarb-Idnani with P factorised once and constraints prebuilt (exact)"
    solver = "quadprog"
    options = ()
    stateful = False

    def _build(self) -> None:
        import quadprog

        self._solve_qp = quadprog.solve_qp
        R = np.linalg.cholesky(self.P).T  # P = R^T R, R upper triangular
        self._Rinv = np.linalg.solve(R, np.eye(self.n))
        self._C = np.ascontiguousarray(np.hstack([np.eye(self.n), -np.eye(self.n)]))
        self._b = np.concatenate([self.lb, -self.ub])

    def _step(self, q, lo=None, hi=None):
        if lo is None:
            x, _, _, iterations, _, _ = self._solve_qp(self._Rinv, -q, self._C, self._b, 0, True)
            return x, "solved", int(iterations[0])
        # collapsed thrusters (lo == hi) as equalities first (meq), the rest as the two bounds:
        # the pair lo <= f_i <= hi with lo == hi is "inconsistent" to quadprog
        eq = lo == hi
        I = np.eye(self.n)
        C = np.hstack([I[:, eq], I[:, ~eq], -I[:, ~eq]])
        b = np.concatenate([lo[eq], lo[~eq], -hi[~eq]])
        x, _, _, iterations, _, _ = self._solve_qp(self._Rinv, -q, C, b, int(eq.sum()), True)
        return x, "solved", int(iterations[0])


class HighsAllocator(_NativeAllocator):
    """HiGHS QP (active set): model passed once (lower-triangular CSC Hessian, box as
    column bounds, no rows), per step `changeColsCost(n, idx, q)`, `run()`. Output off
    (`output_flag=False`; the first-instance banner is muted at the file-descriptor level).
    The feasibility tolerances of the presets are set but have no effect on HiGHS QPs
    (HiGHS #996). reset() rebuilds (HiGHS may start from its previous QP basis).

    Status: kOptimal -> solved; kIterationLimit, kTimeLimit -> max_iterations; anything
    else -> failed.
    """

    name = "highs"
    summary = "persistent HiGHS QP model: column costs changed per step"
    solver = "highs"
    max_iter_key = "qp_iteration_limit"

    def _build(self) -> None:
        import highspy

        M = highspy.HighsModelStatus
        self._status = {M.kOptimal: "solved", M.kIterationLimit: "max_iterations", M.kTimeLimit: "max_iterations"}
        quiet_highs_banner()
        self._highs = highspy.Highs()
        for key, value in {"output_flag": False, **self.settings}.items():
            if self._highs.setOptionValue(key, value) != highspy.HighsStatus.kOk:
                raise AllocatorError(f"HiGHS rejected option {key}={value!r}")
        model = highspy.HighsModel()
        lower = sp.tril(self.P, format="csc")
        hessian = model.hessian_
        hessian.dim_ = self.n
        hessian.format_ = highspy.HessianFormat.kTriangular
        hessian.start_, hessian.index_, hessian.value_ = lower.indptr, lower.indices, lower.data
        lp = model.lp_
        lp.num_col_, lp.num_row_ = self.n, 0
        lp.col_cost_, lp.col_lower_, lp.col_upper_ = np.zeros(self.n), self.lb, self.ub
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.zeros(self.n + 1, dtype=np.int32)
        if self._highs.passModel(model) != highspy.HighsStatus.kOk:
            raise AllocatorError("HiGHS rejected the QP model")
        self._idx = np.arange(self.n, dtype=np.int32)

    def _step(self, q, lo=None, hi=None):
        highs = self._highs
        if lo is not None:
            highs.changeColsBounds(self.n, self._idx, lo, hi)
        highs.changeColsCost(self.n, self._idx, q)
        highs.run()
        return (
            highs.getSolution().col_value,
            self._status.get(highs.getModelStatus(), "failed"),
            highs.getInfo().qp_iteration_count,
        )


class QpalmAllocator(_NativeAllocator):
    """QPALM proximal augmented Lagrangian: `Data`/`Solver` built once (CSC Q = P, A = I,
    box as bmin/bmax), per step `update_q(q)`, `solve()`; `solution.x` is a view of solver
    memory, copied by the clip. No warm start: QPALM starts each solve afresh (iteration
    counts equal a new solver's), and `warm_start(x, y)` with the previous solution was
    measured to hurt: at eps 1e-6 it made 75-99 % of the steps run to max_iter, versus
    about 10 iterations cold (BlueROV2 and random 6x10 geometries). reset() only clears
    the held thrust.

    Status: SOLVED -> solved; DUAL_TERMINATED -> inaccurate; MAX_ITER_REACHED,
    TIME_LIMIT_REACHED -> max_iterations; anything else (infeasible, error, unsolved,
    cancelled) -> failed.
    """

    name = "qpalm"
    summary = "persistent QPALM proximal ALM: q updated per step (cold start, see docstring)"
    solver = "qpalm"
    max_iter_key = "max_iter"
    stateful = False

    def _build(self) -> None:
        import qpalm

        info = qpalm.Info
        self._status = {
            info.SOLVED: "solved",
            info.DUAL_TERMINATED: "inaccurate",
            info.MAX_ITER_REACHED: "max_iterations",
            info.TIME_LIMIT_REACHED: "max_iterations",
        }
        data = qpalm.Data(self.n, self.n)
        data.Q = sp.csc_matrix(self.P)
        data.q = np.zeros(self.n)
        data.A = sp.eye(self.n, format="csc")
        data.bmin, data.bmax = self.lb, self.ub
        settings = qpalm.Settings()
        settings.verbose = False
        for key, value in self.settings.items():
            setattr(settings, key, value)
        self._qpalm = qpalm.Solver(data, settings)

    def _step(self, q, lo=None, hi=None):
        solver = self._qpalm
        if lo is not None:
            solver.update_bounds(bmin=lo, bmax=hi)
        solver.update_q(q)
        # asynchronous=False: by default QPALM's Python binding runs every solve on a new thread (so that
        # Ctrl-C can interrupt it) and waits for it; on a 2-core machine that thread start and hand-off
        # cost ~75-100 us of a ~10 us solve (BlueROV2 Heavy, 7 iterations; 23 us with the process pinned
        # to one core). A synchronous solve is the solver's own time; Ctrl-C then waits for the solve.
        solver.solve(asynchronous=False)
        return (solver.solution.x, self._status.get(solver.info.status_val, "failed"), solver.info.iter)


def _probe(module: str):
    return lambda: importlib.import_module(module)


_MODULES = {
    "daqp": "daqp",
    "osqp": "osqp",
    "proxqp": "proxsuite",
    "piqp": "piqp",
    "clarabel": "clarabel",
    "quadprog": "quadprog",
    "highs": "highspy",
    "qpalm": "qpalm",
}

for _cls in (
    DaqpAllocator,
    OsqpAllocator,
    ProxqpAllocator,
    PiqpAllocator,
    ClarabelAllocator,
    QuadprogAllocator,
    HighsAllocator,
    QpalmAllocator,
):
    register(
        AllocatorSpec(
            name=_cls.name,
            family="native",
            factory=_cls,
            backend=DISTRIBUTIONS[_cls.solver],
            description=_cls.summary,
            options=_cls.options,
            extra={"probe": _probe(_MODULES[_cls.solver])},
        )
    )
