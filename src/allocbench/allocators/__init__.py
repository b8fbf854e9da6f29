"""Thrust allocators: one module per family, one small class per backend, one registry."""

from .base import STATUSES, TOLERANCE_PRESETS, Allocation, AllocationProblem, Allocator, AllocatorError, AllocatorSpec
from .registry import available_allocators, make_allocator, register, specs

__all__ = [
    "STATUSES",
    "TOLERANCE_PRESETS",
    "Allocation",
    "AllocationProblem",
    "Allocator",
    "AllocatorError",
    "AllocatorSpec",
    "available_allocators",
    "make_allocator",
    "register",
    "specs",
]
