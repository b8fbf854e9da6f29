"""my_allocator.py: a thrust allocator plug-in for allocbench (docs/plugins.md).

Save it where Python finds it (the folder you run allocbench from, or on PYTHONPATH), then
  allocbench validate --plugins SCENARIO      (with my_allocator:ClippedPinv in the scenario's allocators)
  allocbench run SCENARIO -a my_allocator:ClippedPinv -a pinv
"""

import numpy as np

from allocbench.allocators.base import Allocation


class ClippedPinv:
    """Weighted pseudoinverse f = H^-1 K^T (K H^-1 K^T)^+ tau, clipped to the step's bounds."""

    name = "clipped-pinv"

    def __init__(self, problem, rcond=1e-10):
        # problem: K (6, n), H (n, n), tracking_weight, f_min and f_max (n,). Every keyword after
        # `problem` is an option ([allocation.options."my_allocator:ClippedPinv"] in a scenario).
        H_inv = np.linalg.inv(problem.H)
        self.M = H_inv @ problem.K.T @ np.linalg.pinv(problem.K @ H_inv @ problem.K.T, rcond=rcond)
        self.f_min, self.f_max = problem.f_min, problem.f_max

    def solve(self, tau, bounds=None):
        """The thrust (n,) for the wrench demand tau (6,): the only timed call. `bounds`, when
        given, are this step's thrust limits (bounds.lo, bounds.hi (n,), inside f_min/f_max)."""
        lo, hi = (self.f_min, self.f_max) if bounds is None else (bounds.lo, bounds.hi)
        return Allocation(np.clip(self.M @ tau, lo, hi), iterations=None, status="solved")

    def reset(self):
        """Forget any warm-start state (`allocbench bench` calls it before each cold demand); none here."""
