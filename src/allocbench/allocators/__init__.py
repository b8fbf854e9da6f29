"""Thrust allocators: one module per family, one small class per backend, one registry."""

from .base import (
    STATUSES,
    THRUSTER_MODELS,
    TOLERANCE_PRESETS,
    Allocation,
    AllocationProblem,
    Allocator,
    AllocatorError,
    AllocatorSpec,
    StepBounds,
    accepts_bounds,
)
from .registry import available_allocators, make_allocator, register, specs

__all__ = [
    "STATUSES",
    "THRUSTER_MODELS",
    "TOLERANCE_PRESETS",
    "Allocation",
    "AllocationProblem",
    "Allocator",
    "AllocatorError",
    "AllocatorSpec",
    "StepBounds",
    "accepts_bounds",
    "available_allocators",
    "make_allocator",
    "register",
    "specs",
]
