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

Solver: Clarabel (interior point), built once with the objective scaled by 1/(2w) (same
minimiser, like every QP solver here); per step only q is updated. An interior-point method has
no warm start. ``tolerance`` presets map to Clarabel's tol_feas / tol_gap_abs; ``default`` is the
``high`` preset (1e-9): Clarabel's own defaults leave 2e-6 of relative objective on random demands.
Status: Solved -> solved, AlmostSolved / InsufficientProgress -> inaccurate, MaxIterations /
MaxTime -> max_iterations, anything else -> failed (the thrust is then the clipped answer).

``power_cost(f)`` evaluates sum_i P_i(f_i); ``objective(f, tau)`` the whole objective.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from ..model.scenario import PowerModel
from .base import Allocation, AllocationProblem, AllocatorError, AllocatorSpec, StepBounds, new_allocation
from .native import clarabel_setup
from .registry import register
from .settings import solver_settings

__all__ = ["PowerOptimalAllocator"]


def _power_law(model: Any) -> bool:
    return all(hasattr(model, k) for k in ("exponent", "c_forward", "c_reverse"))


def _envelope(model: Any) -> bool:
    return hasattr(model, "thrust") and hasattr(model, "power")


class PowerOptimalAllocator:
    """``power-optimal``: minimum power + w ||K f - tau||^2 in the box, solved exactly by Clarabel."""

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
        scale = 1.0 / (2.0 * w)
        self._E = E
        self._ET_KT = np.asarray(E.T @ self._K.T)  # (vars, 6)
        self._cost = scale * cost
        P = (E.T @ sp.csc_matrix(self._K.T @ self._K) @ E).tocsc()
        settings, self._status = clarabel_setup(
            solver_settings("clarabel", "high" if tolerance == "default" else tolerance)
        )
        self._solver = clarabel.DefaultSolver(
            sp.triu(P, format="csc"),
            self._cost.copy(),
            sp.vstack(rows, format="csc"),
            np.concatenate(b),
            cones,
            settings,
        )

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
        pass

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        self._solver.update(q=self._cost - self._ET_KT @ np.asarray(tau, dtype=float))
        res = self._solver.solve()
        f = self._E @ np.asarray(res.x)
        np.clip(f, self._lo, self._hi, out=f)
        return new_allocation(f, res.iterations, self._status.get(res.status, "failed"))

    def power_cost(self, f: np.ndarray) -> float:
        """sum_i P_i(f_i) in W."""
        f = np.asarray(f, dtype=float)
        m = self.power_model
        if _power_law(m):
            c = np.where(f > 0, m.c_forward, m.c_reverse)
            return float(np.sum(c * np.abs(f) ** m.exponent))
        F, P = np.asarray(m.thrust, float), np.asarray(m.power, float)
        slope = np.diff(P) / np.diff(F)
        return float(np.sum(np.max(slope[:, None] * f[None, :] + (P[:-1] - slope * F[:-1])[:, None], axis=0)))

    def objective(self, f: np.ndarray, tau: np.ndarray) -> float:
        """sum_i P_i(f_i) + w ||K f - tau||^2."""
        r = self._K @ np.asarray(f, dtype=float) - np.asarray(tau, dtype=float)
        return self.power_cost(f) + self._w * float(r @ r)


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
