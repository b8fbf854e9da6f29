"""allocbench: closed-loop benchmark of thrust allocators for over-actuated underwater vehicles.

Public API (DESIGN §4): load_scenario, ScenarioError, allocation_problem, available_allocators,
make_allocator, body_wrench, simulate, and the Allocation / AllocationProblem types.
Heavy modules are imported on first use so that `import allocbench` stays fast.
"""

from __future__ import annotations

__version__ = "0.1.0"

_EXPORTS = {
    "load_scenario": "scenario", "parse_scenario": "scenario", "ScenarioError": "scenario",
    "Scenario": "scenario",
    "allocation_problem": "thrusters",
    "available_allocators": "allocators.registry", "make_allocator": "allocators.registry",
    "Allocation": "allocators.base", "AllocationProblem": "allocators.base",
    "AllocatorError": "allocators.base",
    "body_wrench": "dynamics.dh",
    "simulate": "simulation", "Run": "simulation",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'allocbench' has no attribute {name!r}")
