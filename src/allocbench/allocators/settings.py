"""What the QP-solver allocators share: tolerance keys per solver, distributions, result finishing.

`solver_settings(solver, tolerance)` is the one place where a tolerance preset
(`default | low | mid | high`, see `TOLERANCE_PRESETS`) becomes a solver's own keyword
settings. Both `native.py` (persistent solver objects) and `qpsolvers_backend.py` (one
`qpsolvers.solve_problem` per step) use it, so both families solve to the same accuracy.
The keys follow qpbenchmark's `SolverSettings`: absolute tolerance = the preset, relative
tolerance 0, duality-gap checks on where a solver has them. `default` is the solver's own
defaults (an empty dict); printing is switched off by each allocator, not here.

`BoxFinish` turns a raw solver answer into an `Allocation` the same way for every backend.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import TOLERANCE_PRESETS, Allocation, AllocationProblem, AllocatorError

_minimum, _maximum = np.minimum, np.maximum

# qpsolvers solver name -> PyPI distribution that provides it (registry `backend`).
DISTRIBUTIONS = {
    "clarabel": "clarabel",
    "daqp": "daqp",
    "highs": "highspy",
    "osqp": "osqp",
    "piqp": "piqp",
    "proxqp": "proxsuite",
    "qpalm": "qpalm",
    "quadprog": "quadprog",
}

# OSQP's max_iter: its default 4000 for "low"; "mid" needed up to ~1500 iterations on the
# BlueROV2 and random geometries (measured), so 10k leaves headroom; at "high" the 1e-9
# absolute duality gap is below the float64 resolution of this problem's objective
# (|J| ~ 1e7, ulp ~ 1e-9..1e-8), so OSQP often runs to the cap whatever it is; more than
# 20k iterations did not reduce |f - f*| (about 1e-10 from 4000 iterations on) and only costs time.
_OSQP_MAX_ITER = {"low": 4000, "mid": 10_000, "high": 20_000}


def solver_settings(solver: str, tolerance: str) -> dict[str, Any]:
    """Keyword settings of `solver` (qpsolvers name) for a tolerance preset.

    The keys are the solver's own setting names, valid both as qpsolvers keyword
    arguments and as attributes/options of the native solver object.
    """
    if tolerance not in TOLERANCE_PRESETS:
        raise AllocatorError(f"unknown tolerance preset {tolerance!r}; expected one of {', '.join(TOLERANCE_PRESETS)}")
    tol = TOLERANCE_PRESETS[tolerance]
    if tol is None:
        return {}
    if solver in ("piqp", "proxqp"):
        return {
            "eps_abs": tol,
            "eps_rel": 0.0,
            "check_duality_gap": True,
            "eps_duality_gap_abs": tol,
            "eps_duality_gap_rel": 0.0,
        }
    if solver == "osqp":
        return {"eps_abs": tol, "eps_rel": 0.0, "max_iter": _OSQP_MAX_ITER[tolerance]}
    if solver == "qpalm":
        # The inner (subproblem) relative tolerance is a relative tolerance too: with its
        # default 1 and eps_rel = 0, QPALM stalls at max_iter at eps_abs 1e-6 (measured).
        return {"eps_abs": tol, "eps_rel": 0.0, "eps_rel_in": 0.0}
    if solver == "clarabel":
        return {"tol_feas": tol, "tol_gap_abs": tol, "tol_gap_rel": 0.0}
    if solver == "daqp":
        return {"primal_tol": tol, "dual_tol": tol}
    if solver == "highs":
        # Has no effect on HiGHS' QP solver ("primal feasibility is maintained rather
        # than achieved", HiGHS #996); set anyway, as qpbenchmark does.
        return {"primal_feasibility_tolerance": tol, "dual_feasibility_tolerance": tol}
    if solver == "quadprog":
        return {}  # exact dual active-set method: no tolerance
    # Any other qpsolvers solver: no mapping known, run it at its defaults.
    return {}


class BoxFinish:
    """Shared last step of every solver-backed allocator.

    `__call__(x, status, iterations)` returns an `Allocation` whose thrust is a fresh array
    (never a view of solver memory), projected into [f_min, f_max] (the clip, written as
    `np.minimum(np.maximum(x, f_min), f_max)`, 2.5x cheaper than `np.clip` on 8 entries):

    - if the raw `x` violated the bounds by more than `violation_tol` (Euclidean norm of
      x - clip(x)), a "solved" status is downgraded to "inaccurate" (the thrust is still the
      clipped `x`); `violation_tol = rel * max(f_max - f_min)`, with rel the preset
      tolerance (1e-6 for "default");
    - if `x` is None or not finite, or `status` is "failed", the status is "failed" and the
      thrust is the previous returned thrust (clip of zeros before the first success or
      after `reset()`).

    With a step's bounds (`lo`, `hi`) the same holds with [lo, hi] in place of the box (the
    held thrust of a failed step is clipped into them).
    """

    def __init__(self, problem: AllocationProblem, tolerance: str) -> None:
        self.f_min = np.array(problem.f_min)
        self.f_max = np.array(problem.f_max)
        rel = TOLERANCE_PRESETS[tolerance] or 1e-6
        self.violation_tol = rel * float(np.max(self.f_max - self.f_min))
        self._violation_tol2 = self.violation_tol**2
        self.reset()

    def reset(self) -> None:
        self.last = np.clip(np.zeros_like(self.f_min), self.f_min, self.f_max)

    def failed(self, iterations: int | None = None, lo: Any = None, hi: Any = None) -> Allocation:
        last = self.last.copy() if lo is None else _minimum(_maximum(self.last, lo), hi)
        return Allocation(last, iterations, "failed")

    def __call__(
        self, x: Any, status: str, iterations: int | None = None, lo: Any = None, hi: Any = None
    ) -> Allocation:
        """``lo``/``hi`` (n,): a step's bounds (within the box) to clip into instead of the box;
        a failed step then holds the previous thrust clipped into them."""
        if x is None or status == "failed":
            return self.failed(iterations, lo, hi)
        if lo is None:
            lo, hi = self.f_min, self.f_max
        x = np.asarray(x, dtype=float)
        f = _minimum(_maximum(x, lo), hi)  # the clip, always a new array
        d = f - x
        # One dot product; NaN makes the comparison False and lands in the slow branch.
        if not d @ d <= self._violation_tol2:
            if not np.all(np.isfinite(x)):
                return self.failed(iterations, lo, hi)
            if status == "solved":
                status = "inaccurate"
        self.last = f
        return Allocation(f, iterations, status)
