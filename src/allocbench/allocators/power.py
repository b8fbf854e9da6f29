"""``power-optimal``: the allocation that minimises electrical power plus the wrench error.

    min_f  sum_i P_i(f_i) + w ||K f - tau||^2    s.t.  f_min <= f <= f_max

(w the problem's tracking weight; H is not used). P_i comes from option ``power_model``:

- a power law (``scenario.PowerModel``, the default being the bundled T200 20 V fit):
  P(f) = c_forward f^a for f >= 0, c_reverse |f|^a for f < 0. Convex iff a >= 1 (c >= 0); a < 1
  is refused. Written exactly as a conic program: f = f+ - f-, f+, f- >= 0, epigraphs
  p+ >= c_forward (f+)^a and p- >= c_reverse (f-)^a as 3-D power cones
  (p+ / c_forward, 1, f+) in K_pow(1/a) = {(x, y, z): x^(1/a) y^(1 - 1/a) >= |z|}
  (for a = 1 the linear p+ >= c_forward f+); the objective is sum (p+ + p-) + w ||K f - tau||^2.
  At the optimum f+ f- = 0 whenever c_forward + c_reverse > 0 (lowering both lowers the power).
- a convex piecewise-linear envelope (``t200.PowerEnvelope``, vertices (thrust, power) with
  non-decreasing slopes, e.g. ``T200Curves.convex_power_envelope(v)``): epigraph p >= s_k f + b_k
  for every segment k (its end segments extended), exact as a linear program in (f, p).

Solvers (allocators.compiled_power, numba; both on the 6-D dual, warm-started from the previous
step's dual point y = 2w (K f - tau); ``reset`` sets y = 0):

- every power term of the step piecewise linear (an envelope, a linear law, the T200 envelopes of
  a step with a voltage): the active-set kernel ``power_pwl``, exact (the optimal set of kinks, then
  a linear solve). The minimiser need not be unique (K has rank 6 < n and the terms are linear
  between kinks): it returns one optimal point, with the conic program's objective;
- every term the smooth power law (exponent > 1, both coefficients > 0): Newton's method
  ``power_law_newton``, stopped when y = 2w (K f - tau) holds to 1e-9 (the duality gap is
  ||y - 2w (K f - tau)||^2 / (4w));
- a step mixing both, a kernel that fails (counted in ``fallbacks``; y is then reset from the
  answer), or ALLOCBENCH_JIT=0: Clarabel, ``solve_clarabel``, which stays the reference.

Status solved, iterations the kernel's outer iterations (Clarabel's below).

Clarabel (interior point) is built once with the objective scaled by 1/(2w) (same minimiser, like
every QP solver here); per step only q is updated. An interior-point method has no warm start.
``tolerance`` presets (Clarabel's only: the kernels solve to the accuracy above) map to Clarabel's
tol_feas / tol_gap_abs; ``default`` is the ``high`` preset (1e-9): Clarabel's own defaults leave
2e-6 of relative objective on random demands. Status: Solved -> solved, AlmostSolved /
InsufficientProgress -> inaccurate, MaxIterations / MaxTime -> max_iterations, anything else ->
failed (the thrust is then the clipped answer).

``power_cost(f)`` evaluates sum_i P_i(f_i); ``objective(f, tau)`` the whole objective.

Per-step bounds (``solve(tau, bounds)``): the bound constraints are the right-hand side
[f_max; -f_min] of the program's first linear rows, so the step's [hi; -lo] is written there with
Clarabel's ``update(b=)`` (no rebuild; the box is written back on the next step without bounds).
T200 thrusters (``problem.thruster_models`` entries "t200") on a step with a finite
``bounds.voltage``: their power term is the T200's convex power envelope at that voltage,
``t200_envelope(voltage)`` (= ``t200_curves().convex_power_envelope(v)`` with v the voltage
rounded to ``ENVELOPE_STEP_V`` = 0.01 V and clamped to the measured 10-20 V; one envelope per
rounded voltage, cached), the ideal thrusters keep ``power_model``. The envelope changes the
constraint matrix, so each rounded voltage has its own Clarabel program, built on first use (a
few ms) and cached (the last ``PROGRAMS_KEPT`` = 64 voltages); its bounds are then updated in
place like the main program's. The kernel takes each rounded voltage's envelope as a table of
breakpoints and slopes (``_t200_rows``: the envelope's hull computed by a compiled twin: the same
vertices, values to 1e-12, ~0.1 ms), cached likewise; the step's box is applied inside the kernel.
``power_cost(f, voltage)`` / ``objective(f, tau, voltage)`` evaluate the same per-thruster terms.
Steps without bounds, or with a NaN voltage, use ``power_model`` for every thruster, as before.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from ..model.scenario import PowerModel
from ._common import compiled_kernels
from .base import Allocation, AllocationProblem, AllocatorError, AllocatorSpec, StepBounds, new_allocation
from .native import clarabel_setup
from .registry import register
from .settings import solver_settings

__all__ = ["ENVELOPE_STEP_V", "PowerOptimalAllocator", "t200_envelope"]

ENVELOPE_STEP_V = 0.01  # T200 envelopes are taken at the step's voltage rounded to this
PROGRAMS_KEPT = 64  # Clarabel programs kept, one per rounded voltage


@lru_cache(maxsize=512)
def _envelope_at(v: float) -> Any:
    from ..model.t200 import VOLTAGES, t200_curves

    return t200_curves().convex_power_envelope(min(max(v, float(VOLTAGES[0])), float(VOLTAGES[-1])))


def rounded_voltage(voltage: float) -> float:
    """The voltage the T200 envelope is taken at: rounded to ENVELOPE_STEP_V (0.01 V)."""
    return round(round(float(voltage) / ENVELOPE_STEP_V) * ENVELOPE_STEP_V, 6)


def t200_envelope(voltage: float) -> Any:
    """The T200's convex power envelope (t200.PowerEnvelope) used for a step at `voltage` V:
    at the voltage rounded to ENVELOPE_STEP_V and clamped to the measured 10-20 V; cached."""
    return _envelope_at(rounded_voltage(voltage))


def _segments(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """(slopes, intercepts) of a convex piecewise-linear power model's segments."""
    F, P = np.asarray(model.thrust, float), np.asarray(model.power, float)
    slope = np.diff(P) / np.diff(F)
    return slope, P[:-1] - slope * F[:-1]


_Table = tuple[np.ndarray, np.ndarray, np.ndarray]  # (bp, sl, nb) of allocators.compiled_power


def _pwl_rows(model: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(interior breakpoints, slopes) of a piecewise-linear power term on the whole line (end
    segments extended, as in the conic program), or None for a smooth power law (exponent > 1 with
    a nonzero coefficient). A linear law (exponent 1) is c_reverse |f| left of 0, c_forward f right."""
    if _power_law(model):
        cf, cr = float(model.c_forward), float(model.c_reverse)
        if float(model.exponent) == 1.0 or cf == cr == 0.0:
            return np.zeros(1), np.array([-cr, cf])
        return None
    slope, _ = _segments(model)
    return np.asarray(model.thrust, float)[1:-1], slope


@lru_cache(maxsize=512)
def _t200_rows(v: float) -> tuple[np.ndarray, np.ndarray]:
    """_pwl_rows(t200_envelope(v)) for a rounded voltage v, with the hull compiled: equal to it
    (same points, same hull test), in about 0.2 ms instead of a few ms, so a step at a new voltage
    stays within a control period."""
    from ..model.t200 import VOLTAGES, t200_curves
    from .compiled_power import lower_hull

    c, v = t200_curves(), min(max(v, float(VOLTAGES[0])), float(VOLTAGES[-1]))
    f = np.ascontiguousarray(c.thrust(c.pwm_grid, v), dtype=np.float64)
    p = np.ascontiguousarray(v * c.current(c.pwm_grid, v), dtype=np.float64)
    hull = np.empty(f.size, dtype=np.int64)
    hull = hull[: lower_hull(f, p, np.lexsort((p, f)).astype(np.int64), hull)]
    F, P = f[hull], p[hull]
    return F[1:-1], np.diff(P) / np.diff(F)


def _table(rows: list[tuple[np.ndarray, np.ndarray]]) -> _Table:
    """The kernel's padded (bp (n, B), sl (n, B + 1), nb (n,)) of per-thruster rows."""
    width = max(1, max(bp.size for bp, _ in rows))
    bp, sl = np.zeros((len(rows), width)), np.zeros((len(rows), width + 1))
    for i, (b, s) in enumerate(rows):
        bp[i, : b.size], sl[i, : s.size] = b, s
    return bp, sl, np.array([b.size for b, _ in rows], dtype=np.int64)


def _power_kernel() -> Any:
    """The module allocators.compiled_power, or None when the compiled kernels are off
    (_common.compiled_kernels: ALLOCBENCH_JIT=0, or numba missing): every step is then Clarabel's."""
    if compiled_kernels() is None:
        return None
    from . import compiled_power

    return compiled_power


def _smooth_law(model: Any) -> tuple[float, float, float] | None:
    """(exponent, c_forward, c_reverse) of a power law the Newton kernel takes (exponent > 1, both
    coefficients > 0, so F(g) is continuous), else None."""
    if not _power_law(model):
        return None
    a, cf, cr = float(model.exponent), float(model.c_forward), float(model.c_reverse)
    return (a, cf, cr) if a > 1.0 and cf > 0.0 and cr > 0.0 else None


def _f64(x: Any) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


class _Program:
    """One Clarabel program of the allocator: f = E x, q(tau) = cost - ET_KT tau, the bound
    constraints' right-hand side [hi; -lo] at b[box_at : box_at + 2n]."""

    def __init__(self, solver: Any, E: Any, ET_KT: np.ndarray, cost: np.ndarray, b: np.ndarray, box_at: int) -> None:
        self.solver, self.E, self.ET_KT, self.cost = solver, E, ET_KT, cost
        self.b, self.box_at = b, box_at
        self.bounded = False  # the solver holds a step's bounds, not the box


def _power_law(model: Any) -> bool:
    return all(hasattr(model, k) for k in ("exponent", "c_forward", "c_reverse"))


def _envelope(model: Any) -> bool:
    return hasattr(model, "thrust") and hasattr(model, "power")


class PowerOptimalAllocator:
    """``power-optimal``: minimum power + w ||K f - tau||^2 in the box, solved exactly (the active-set
    kernel for piecewise-linear power terms, Clarabel otherwise)."""

    name: ClassVar[str] = "power-optimal"

    def __init__(self, problem: AllocationProblem, tolerance: str = "default", power_model: Any = None) -> None:
        import clarabel

        self.problem = problem
        self.tolerance = tolerance
        if power_model is None:  # the bundled power fit (the scenario format's default)
            power_model = PowerModel()
        self._options = {"tolerance": tolerance, "power_model": power_model}
        self.power_model = power_model
        n, w = problem.n, problem.tracking_weight
        self._n, self._w = n, w
        self._K = np.array(problem.K)
        lo, hi = np.array(problem.f_min), np.array(problem.f_max)
        self._lo, self._hi = lo, hi
        I, Z = sp.eye(n, format="csc"), sp.csc_matrix((n, n))
        if _power_law(power_model):
            a = float(power_model.exponent)
            if not a >= 1.0:
                raise AllocatorError(
                    f"allocator {self.name!r}: power exponent {a:g} < 1 makes "
                    "c |f|^exponent concave, so the problem is not convex; "
                    "use exponent >= 1"
                )
            cf, cr = float(power_model.c_forward), float(power_model.c_reverse)
            # x = [f+, f-, p+, p-];  f = E x
            E = sp.hstack([I, -I, Z, Z], format="csc")
            rows = [-sp.hstack([I, Z, Z, Z]), -sp.hstack([Z, I, Z, Z])]
            b, cones = [np.zeros(n), np.zeros(n)], []
            rows += [E, -E]
            b += [hi, -lo]
            cones.append(clarabel.NonnegativeConeT(4 * n))
            for c, side in ((cf, 0), (cr, 1)):
                f_col, p_col = side * n, (2 + side) * n
                if a == 1.0 or c == 0.0:  # p >= c f± (linear; c = 0 gives p >= 0)
                    A = sp.csc_matrix(
                        (
                            np.r_[np.full(n, c), np.full(n, -1.0)],
                            (np.r_[np.arange(n), np.arange(n)], np.r_[f_col + np.arange(n), p_col + np.arange(n)]),
                        ),
                        shape=(n, 4 * n),
                    )
                    rows.append(A)
                    b.append(np.zeros(n))
                    cones.append(clarabel.NonnegativeConeT(n))
                    continue
                for i in range(n):  # s = (p/c, 1, f) in K_pow(1/a)
                    A = sp.csc_matrix(([-1.0 / c, -1.0], ([0, 2], [p_col + i, f_col + i])), shape=(3, 4 * n))
                    rows.append(A)
                    b.append(np.array([0.0, 1.0, 0.0]))
                    cones.append(clarabel.PowerConeT(1.0 / a))
            cost = np.r_[np.zeros(2 * n), np.ones(2 * n)]
        elif _envelope(power_model):
            E, rows, b, cones, cost = self._envelope_problem(power_model, I, Z, clarabel)
        else:
            raise AllocatorError(
                f"allocator {self.name!r}: power_model must be a power law (exponent, "
                "c_forward, c_reverse) or a convex envelope (thrust, power vertices); "
                f"got {type(power_model).__name__}"
            )
        self._settings, self._status = clarabel_setup(
            solver_settings("clarabel", "high" if tolerance == "default" else tolerance)
        )
        self._main = self._program(E, rows, b, cones, cost, 2 * n if _power_law(power_model) else 0)
        self._t200 = np.array([m == "t200" for m in problem.thruster_models] or [False] * n)
        self._programs: OrderedDict[float, _Program] = OrderedDict()  # per rounded voltage
        self._main_rows = _pwl_rows(power_model)  # None: the smooth power law
        self._pwl_main = None if self._main_rows is None else _table([self._main_rows] * n)
        self._tables: OrderedDict[float, _Table | None] = OrderedDict()  # per rounded voltage
        self._any_t200 = bool(self._t200.any())
        self._law = _smooth_law(power_model)
        self._kernel = _power_kernel()
        self._Kc = np.ascontiguousarray(self._K, dtype=np.float64)
        self._y = np.zeros(6)  # the kernel's warm start: the last step's dual point 2w (K f - tau)
        self.fallbacks = 0  # steps the kernel handed to Clarabel

    def _program(self, E: Any, rows: list, b: list, cones: list, cost: np.ndarray, box_at: int) -> _Program:
        """The Clarabel program of (E, rows, b, cones, cost), objective scaled by 1/(2w)."""
        import clarabel

        scale = 1.0 / (2.0 * self._w)
        P = (E.T @ sp.csc_matrix(self._K.T @ self._K) @ E).tocsc()
        b_all = np.concatenate(b)
        solver = clarabel.DefaultSolver(
            sp.triu(P, format="csc"), scale * cost, sp.vstack(rows, format="csc"), b_all.copy(), cones, self._settings
        )
        return _Program(solver, E, np.asarray(E.T @ self._K.T), scale * cost, b_all, box_at)

    def _mixed_program(self, env: Any) -> _Program:
        """The program with the T200 thrusters' power term the envelope `env` and the others'
        power_model; x = [f+, f-, p+, p-], f = f+ - f-. A thruster with a piecewise-linear term has
        f+ free, f- = p- = 0 (zero cone) and p+ >= s_k f+ + b_k per segment; one with a power law
        has f+, f- >= 0 and the cones of the power-law build."""
        import clarabel

        n, lo, hi, m = self._n, self._lo, self._hi, self.power_model
        law = _power_law(m)
        pwl = self._t200 | (not law)  # thrusters with a piecewise-linear power term
        I = sp.eye(n, format="csc")
        Z = sp.csc_matrix((n, n))
        sel = sp.eye(n, format="csc")
        E = sp.hstack([I, -I, Z, Z], format="csc")
        ideal = np.flatnonzero(~pwl)
        S_ideal = sel[ideal]
        rows: list = [-sp.hstack([S_ideal, S_ideal * 0, S_ideal * 0, S_ideal * 0])]
        rows.append(-sp.hstack([S_ideal * 0, S_ideal, S_ideal * 0, S_ideal * 0]))
        b: list = [np.zeros(ideal.size), np.zeros(ideal.size), hi, -lo]
        rows += [E, -E]
        nonneg = 2 * ideal.size + 2 * n
        for i in np.flatnonzero(pwl):
            slope, icpt = _segments(env if self._t200[i] else m)
            A = sp.lil_matrix((slope.size, 4 * n))
            A[:, i], A[:, 2 * n + i] = slope[:, None], -1.0
            rows.append(A.tocsc())
            b.append(-icpt)
            nonneg += slope.size
        cones: list = [clarabel.NonnegativeConeT(nonneg)]
        if ideal.size:
            a, cf, cr = float(m.exponent), float(m.c_forward), float(m.c_reverse)
            for c, side in ((cf, 0), (cr, 1)):
                for i in ideal:
                    f_col, p_col = side * n + i, (2 + side) * n + i
                    if a == 1.0 or c == 0.0:  # p >= c f±
                        rows.append(sp.csc_matrix(([c, -1.0], ([0, 0], [f_col, p_col])), shape=(1, 4 * n)))
                        b.append(np.zeros(1))
                        cones.append(clarabel.NonnegativeConeT(1))
                    else:  # (p/c, 1, f) in K_pow(1/a)
                        rows.append(sp.csc_matrix(([-1.0 / c, -1.0], ([0, 2], [p_col, f_col])), shape=(3, 4 * n)))
                        b.append(np.array([0.0, 1.0, 0.0]))
                        cones.append(clarabel.PowerConeT(1.0 / a))
        fixed = np.flatnonzero(pwl)
        rows.append(sp.vstack([sel[fixed] @ sp.hstack([Z, I, Z, Z]), sel[fixed] @ sp.hstack([Z, Z, Z, I])]))
        b.append(np.zeros(2 * fixed.size))
        cones.append(clarabel.ZeroConeT(2 * fixed.size))
        cost = np.r_[np.zeros(2 * n), np.ones(2 * n)]
        return self._program(E, rows, b, cones, cost, 2 * ideal.size)

    def _program_for(self, voltage: float) -> _Program:
        """The main program, or with T200 thrusters and a finite voltage the cached program of
        the rounded voltage."""
        if not (self._t200.any() and math.isfinite(voltage)):
            return self._main
        v = rounded_voltage(voltage)
        prog = self._programs.get(v)
        if prog is None:
            prog = self._programs[v] = self._mixed_program(t200_envelope(v))
            if len(self._programs) > PROGRAMS_KEPT:
                self._programs.popitem(last=False)
        else:
            self._programs.move_to_end(v)
        return prog

    def _envelope_problem(self, power_model: Any, I: Any, Z: Any, clarabel: Any) -> tuple[Any, list, list, list, Any]:
        """(E, constraint rows, right-hand sides, cones, cost) of the convex-envelope power model, x = [f, p]."""
        n, lo, hi = self._n, self._lo, self._hi
        F, P = np.asarray(power_model.thrust, float), np.asarray(power_model.power, float)
        slope = np.diff(P) / np.diff(F)
        if F.size < 2 or np.any(np.diff(F) <= 0) or np.any(np.diff(slope) < -1e-12):
            raise AllocatorError(
                f"allocator {self.name!r}: the power envelope must have increasing "
                "thrust vertices and non-decreasing slopes (convex)"
            )
        icpt = P[:-1] - slope * F[:-1]
        m = slope.size
        # x = [f, p];  s_k f_i + b_k - p_i <= 0 for every segment k
        E = sp.hstack([I, Z], format="csc")
        seg = sp.hstack([sp.kron(slope[:, None], I), -sp.kron(np.ones((m, 1)), I)], format="csc")
        rows, b = [E, -E, seg], [hi, -lo, -np.repeat(icpt, n)]
        cones = [clarabel.NonnegativeConeT(2 * n + m * n)]
        cost = np.r_[np.zeros(n), np.ones(n)]
        return E, rows, b, cones, cost

    def reset(self) -> None:
        """Forget the warm start (the dual point y = 0: every thruster at the vertex nearest 0)."""
        self._y[:] = 0.0

    def _table_for(self, voltage: float) -> _Table | None:
        """The kernel's table of the step: the main one, or with T200 thrusters and a finite
        voltage the cached table of the rounded voltage (None: a smooth power term, Clarabel)."""
        if not (self._any_t200 and math.isfinite(voltage)):
            return self._pwl_main
        v = rounded_voltage(voltage)
        if v in self._tables:
            return self._tables[v]
        env = _t200_rows(v)
        rows = [r for r in (env if t else self._main_rows for t in self._t200) if r is not None]
        table = _table(rows) if len(rows) == self._n else None  # None: a smooth power law
        self._tables[v] = table
        if len(self._tables) > PROGRAMS_KEPT:
            self._tables.popitem(last=False)
        return table

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        """The active-set kernel where every power term of the step is piecewise linear, the Newton
        kernel where every one is the smooth power law (Clarabel if either fails, counted in
        ``fallbacks``); Clarabel (``solve_clarabel``) for a step mixing both."""
        if self._kernel is None:
            return self.solve_clarabel(tau, bounds)
        lo, hi, v = (self._lo, self._hi, math.nan) if bounds is None else bounds
        table = self._table_for(v)  # None: a smooth power term on some thruster
        law = None if self._any_t200 and math.isfinite(v) else self._law  # every thruster on the law
        if table is None and law is None:
            return self.solve_clarabel(tau, bounds)
        out, tau, Kc, w, y = np.empty(self._n), _f64(tau), self._Kc, self._w, self._y
        if table is not None:
            its = self._kernel.power_pwl(Kc, w, *table, _f64(lo), _f64(hi), tau, y, out)
        elif law is not None:
            its = self._kernel.power_law_newton(Kc, w, *law, _f64(lo), _f64(hi), tau, y, out)
        if its > 0:
            return new_allocation(out, its, "solved")
        self.fallbacks += 1
        alloc = self.solve_clarabel(tau, bounds)
        y = 2.0 * self._w * (self._K @ alloc.thrust - tau)  # the next step's warm start
        self._y[:] = y if np.all(np.isfinite(y)) else 0.0
        return alloc

    def solve_clarabel(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        """The step solved by Clarabel on the conic program (the reference of the kernel)."""
        prog = self._main if bounds is None else self._program_for(bounds.voltage)
        tau = np.asarray(tau, dtype=float)
        if bounds is None and not prog.bounded:
            prog.solver.update(q=prog.cost - prog.ET_KT @ tau)
            lo, hi = self._lo, self._hi
        else:
            lo, hi = (self._lo, self._hi) if bounds is None else (bounds.lo, bounds.hi)
            b = prog.b.copy()
            n, at = self._n, prog.box_at
            b[at : at + n], b[at + n : at + 2 * n] = hi, -np.asarray(lo)
            prog.solver.update(q=prog.cost - prog.ET_KT @ tau, b=b)
            prog.bounded = bounds is not None
        res = prog.solver.solve()
        f = prog.E @ np.asarray(res.x)
        np.clip(f, lo, hi, out=f)
        return new_allocation(f, res.iterations, self._status.get(res.status, "failed"))

    def power_cost(self, f: np.ndarray, voltage: float = math.nan) -> float:
        """sum_i P_i(f_i) in W; with a finite `voltage`, the T200 thrusters' terms are
        t200_envelope(voltage) (as in solve with that step's voltage)."""
        f = np.asarray(f, dtype=float)
        m = self.power_model
        if _power_law(m):
            c = np.where(f > 0, m.c_forward, m.c_reverse)
            terms = c * np.abs(f) ** m.exponent
        else:
            slope, icpt = _segments(m)
            terms = np.max(slope[:, None] * f[None, :] + icpt[:, None], axis=0)
        if self._t200.any() and math.isfinite(voltage):
            slope, icpt = _segments(t200_envelope(voltage))
            terms = np.where(self._t200, np.max(slope[:, None] * f[None, :] + icpt[:, None], axis=0), terms)
        return float(np.sum(terms))

    def objective(self, f: np.ndarray, tau: np.ndarray, voltage: float = math.nan) -> float:
        """sum_i P_i(f_i) + w ||K f - tau||^2 (P_i of the T200 thrusters at `voltage`, see power_cost)."""
        r = self._K @ np.asarray(f, dtype=float) - np.asarray(tau, dtype=float)
        return self.power_cost(f, voltage) + self._w * float(r @ r)


register(
    AllocatorSpec(
        name="power-optimal",
        family="power",
        factory=PowerOptimalAllocator,
        backend="clarabel",
        options=("power_model",),
        description="minimum electrical power + w ||K f - tau||^2 in the box "
        "(power cones / piecewise-linear epigraph, Clarabel)",
    )
)
