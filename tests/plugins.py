"""Plug-in allocators used by the tests (loaded as 'plugins:Name')."""

from __future__ import annotations

import numpy as np

from allocbench.allocators.base import Allocation


class _Base:
    name = "plugin"

    def __init__(self, problem, tolerance="default"):
        self.problem = problem
        H_inv = np.linalg.inv(problem.H)
        K = np.asarray(problem.K)
        self.M = H_inv @ K.T @ np.linalg.inv(K @ H_inv @ K.T)
        self.calls = 0

    def _pinv(self, tau):
        return np.clip(self.M @ tau, self.problem.f_min, self.problem.f_max)

    def reset(self):
        self.calls = 0


class Flaky(_Base):
    """Raises on every third call, otherwise a clipped pseudoinverse."""

    def solve(self, tau):
        self.calls += 1
        if self.calls % 3 == 0:
            raise RuntimeError("flaky allocator: third call")
        return Allocation(self._pinv(tau), 1, "solved")


class Garbage(_Base):
    """Returns NaN, out-of-bounds and wrongly shaped thrust in turn."""

    def solve(self, tau):
        self.calls += 1
        n = self.problem.n
        bad = [np.full(n, np.nan), self.problem.f_max + 10.0, np.zeros(n + 1), self._pinv(tau)]
        return Allocation(bad[self.calls % 4], None, "solved")
