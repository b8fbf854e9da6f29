"""The numba options of every compiled kernel, and the stamp that keeps their on-disk cache fresh.

Every module of dynamics.compiled.KERNEL_MODULES takes its njit options from here:
- `KERNEL`: a cached entry point (one explicit signature, or typed on its first call); IEEE arithmetic in
  source order (no fastmath), error_model "numpy" (x / 0 gives inf / nan as numpy does), no bounds checks,
  the GIL released;
- `HELPER`: an internal helper called only from compiled code: no Python wrapper, not cached on its own
  (the calling entry point's cache holds its code), always inlined by LLVM (forceinline: a call that is
  not inlined passes its tuples through memory, which cost more than the arithmetic -- a lockstep admm
  lane-step went 1.85 -> 1.47 us on one thread);
- `INLINE`: a helper inlined by numba itself, into the caller's typed IR (the allocator kernels' helpers,
  which take arrays and integer sizes; the caller's options then apply to its code);
- `KERNEL_RAISING`: `KERNEL` with numba's default error model "python" (x / 0 raises ZeroDivisionError),
  the allocator kernels' behaviour since they were written: kept, so that a division by zero there still
  ends the flight with an error instead of flying on inf.
A module that needs something else derives it from these with the difference named at its definition.

The cache: numba stamps each cache index with the hash of the kernel's own source file, so a helper
compiled into another module's kernels would not be noticed when it changed. Importing this module
(every kernel module does, before its first njit) puts `KernelCacheLocator` first in numba's list of
cache locators: for a file of KERNEL_MODULES it keeps the folder numba would choose (NUMBA_CACHE_DIR if
set, else the module's __pycache__, else the user-wide numba cache) and stamps the index with
dynamics.compiled.kernel_stamp(), the hash of every kernel source. An edit to any of them makes every
index stale; numba then recompiles and overwrites the old entries in place (no folder is added).
A user's NUMBA_CACHE_LOCATOR_CLASSES replaces numba's list, this locator with it: then numba's own
per-file stamps apply.
"""

from __future__ import annotations

import os
from typing import Any

from numba.core import caching

from .compiled import KERNEL_MODULES, _source, kernel_stamp, package_root

KERNEL: dict[str, Any] = dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False)
HELPER: dict[str, Any] = {k: v for k, v in KERNEL.items() if k != "cache"} | dict(
    no_cpython_wrapper=True, forceinline=True
)
INLINE: dict[str, Any] = dict(inline="always")
KERNEL_RAISING: dict[str, Any] = KERNEL | dict(error_model="python")


class KernelCacheLocator(caching._CacheLocator):
    """numba's own locator for a kernel module's function (the folder it would use), with the index
    stamped by kernel_stamp() instead of the hash of that one file."""

    _numba_locators: tuple = ()  # numba's list, as it was before this class was put in front of it
    _kernel_files: frozenset = frozenset()

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def ensure_cache_path(self) -> None:
        self._inner.ensure_cache_path()

    def get_cache_path(self) -> str:
        return self._inner.get_cache_path()

    def get_source_stamp(self) -> str:
        return kernel_stamp()

    def get_disambiguator(self) -> str:
        return self._inner.get_disambiguator()

    @classmethod
    def from_function(cls, py_func, py_file):
        if os.path.abspath(py_file) not in cls._kernel_files:
            return None
        for locator in cls._numba_locators:
            inner = locator.from_function(py_func, py_file)
            if inner is not None:
                return cls(inner)
        return None


def _install() -> None:
    """Put KernelCacheLocator first in numba's cache locator list (once per process)."""
    impl: Any = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)  # < 0.68: _CacheImpl
    classes = impl._locator_classes
    if KernelCacheLocator not in classes:
        KernelCacheLocator._numba_locators = tuple(classes)
        KernelCacheLocator._kernel_files = frozenset(str(_source(package_root(), n)) for n in KERNEL_MODULES)
        classes.insert(0, KernelCacheLocator)


_install()
