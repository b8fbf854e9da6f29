"""Plug-in allocators of tests/test_trust_safety.py (loaded as 'safety_plugins:Name')."""

from __future__ import annotations

import numpy as np

from allocbench.allocators.base import Allocation
from plugins import _Base


class Warn(_Base):
    """A clipped pseudoinverse that makes numpy warn (log of a negative number) on its first solve."""

    def solve(self, tau):
        self.calls += 1
        if self.calls == 1:
            np.log(np.array([-1.0]))
        return Allocation(self._pinv(tau), 1, "solved")
