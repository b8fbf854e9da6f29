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


class Abort(_Base):
    """A native crash: calls os.abort() (SIGABRT) on its 5th solve."""

    def solve(self, tau):
        import os

        self.calls += 1
        if self.calls == 5:
            os.abort()
        return Allocation(self._pinv(tau), 1, "solved")


class Segfault(_Base):
    """Dereferences a NULL pointer (SIGSEGV) on its first solve."""

    def solve(self, tau):
        import ctypes

        ctypes.string_at(0)
        return Allocation(self._pinv(tau), 1, "solved")


class Hang(_Base):
    """A solver that never returns: sleeps forever on its 3rd solve (writes its pid to `pidfile`)."""

    def __init__(self, problem, tolerance="default", pidfile=None):
        super().__init__(problem, tolerance)
        if pidfile:
            import os
            from pathlib import Path

            Path(pidfile).write_text(str(os.getpid()))

    def solve(self, tau):
        import time

        self.calls += 1
        if self.calls == 3:
            time.sleep(1e6)
        return Allocation(self._pinv(tau), 1, "solved")


class Interrupt(_Base):
    """Ctrl-C in the middle of a flight: raises KeyboardInterrupt on its 10th solve."""

    def solve(self, tau):
        self.calls += 1
        if self.calls == 10:
            raise KeyboardInterrupt
        return Allocation(self._pinv(tau), 1, "solved")


class Exit(_Base):
    """Calls sys.exit(3) from solve (a plug-in must not end the benchmark)."""

    def solve(self, tau):
        import sys

        sys.exit(3)


class BadInit(_Base):
    """Cannot be built: raises in the constructor."""

    def __init__(self, problem, tolerance="default"):
        raise RuntimeError("bad plug-in: no solver licence")

    def solve(self, tau):  # pragma: no cover
        raise AssertionError
