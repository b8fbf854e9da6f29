"""allocbench: closed-loop benchmark of thrust allocators for over-actuated underwater vehicles.

Public API (stable: users and tests depend on these names): load_scenario, ScenarioError,
allocation_problem, available_allocators, make_allocator, body_wrench, simulate, and the Allocation /
AllocationProblem types.
Heavy modules are imported on first use so that `import allocbench` stays fast.
"""

from __future__ import annotations

__version__ = "0.1.0"

_EXPORTS = {
    "load_scenario": "model.scenario",
    "parse_scenario": "model.scenario",
    "ScenarioError": "model.scenario",
    "Scenario": "model.scenario",
    "allocation_problem": "model.thrusters",
    "available_allocators": "allocators.registry",
    "make_allocator": "allocators.registry",
    "Allocation": "allocators.base",
    "AllocationProblem": "allocators.base",
    "AllocatorError": "allocators.base",
    "StepBounds": "allocators.base",
    "simulate": "sim.loop",
    "simulate_many": "sim.lockstep",
    "Run": "sim.loop",
}

__all__ = sorted(_EXPORTS) + ["body_wrench", "__version__"]


def body_wrench(scenario, eta, nu, nu_dot, current_ned=(0.0, 0.0, 0.0)):
    """Body wrench (6,) about CO that produces nu_dot at (eta, nu): DH Newton–Euler inverse dynamics.

    `scenario` is a Scenario (its vehicle is used) or a Vehicle; `current_ned` a constant NED current.
    """
    from .dynamics.dh import body_wrench as _dh_body_wrench

    vehicle = getattr(scenario, "vehicle", scenario)
    return _dh_body_wrench(vehicle, eta, nu, nu_dot, current_ned)


def __dir__() -> list[str]:
    """The module's names with the lazily imported public API (so `dir(allocbench)` lists it)."""
    return sorted(set(globals()) | set(__all__))


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'allocbench' has no attribute {name!r}")
