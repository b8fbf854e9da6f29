"""What the classic allocator families share: the compiled kernels' loader, working-set codes and
tables, option validation, the warm-start attribute mirrored into a kernel's workspace, and the
solve / solve_batch of the table-driven kernels.

The compiled kernels are imported lazily (``compiled_kernels()``, called in the allocators'
constructors, never at import), so ``import allocbench`` does not import numba.
"""

from __future__ import annotations

import itertools
import os
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from .base import TOLERANCE_PRESETS, Allocation, AllocatorError, StepBounds, new_allocation

__all__ = [
    "MAX_ITERATIONS",
    "SOLVED",
    "Mirrored",
    "TableKernelSolve",
    "all_working_sets",
    "as_taus",
    "batch_by_calls",
    "batch_status",
    "bool_option",
    "bound_values",
    "effective_map",
    "free_sets",
    "place",
    "step_bounds",
    "compiled_kernels",
    "int_option",
    "preset_only",
    "retry_float",
    "split_rows",
    "ternary_codes",
]

_KERNELS: Any = None  # the compiled kernels once imported; False if numba is unusable
_empty = np.empty
_F64 = np.dtype(np.float64)
SOLVED, MAX_ITERATIONS = "solved", "max_iterations"
_STATUS_BY_SIGN = np.array([MAX_ITERATIONS, SOLVED])


def batch_status(its: np.ndarray) -> np.ndarray:
    """Status per row of a batch kernel's signed iteration counts (> 0 solved, else the cap);
    `take` on a two-entry table is twice as fast as np.where with strings."""
    return _STATUS_BY_SIGN.take((its > 0).astype(np.intp))


def compiled_kernels() -> Any:
    """The numba kernels (``allocators.compiled_tables``, ``compiled_admm`` and ``compiled_admm_lanes``
    as one namespace; imported, i.e. compiled or loaded from
    numba's cache, on the first call), or None: numba not importable, or the environment variable
    ``ALLOCBENCH_JIT`` set to 0 / false / off (then every classic allocator built afterwards uses
    its readable numpy implementation, ``_solve_numpy``)."""
    global _KERNELS
    if os.environ.get("ALLOCBENCH_JIT", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if _KERNELS is None:
        try:
            import types

            from . import compiled_admm, compiled_admm_lanes, compiled_tables
        except ImportError as exc:  # pragma: no cover - numba is a dependency
            warnings.warn(f"numba unavailable ({exc}); classic allocators use numpy", stacklevel=2)
            _KERNELS = False
        else:
            _KERNELS = types.SimpleNamespace(
                **{
                    name: getattr(m, name)
                    for m in (compiled_tables, compiled_admm, compiled_admm_lanes)
                    for name in dir(m)
                    if not name.startswith("_")
                }
            )
    return _KERNELS or None


def ternary_codes(masks: np.ndarray) -> np.ndarray:
    """Working-set codes of masks (..., 2n) = [at lower | at upper]: sum_i d_i 3^i, d_i = 0 free,
    1 at f_min, 2 at f_max (the index into the kernels' tables)."""
    masks = np.asarray(masks, dtype=bool)
    n = masks.shape[-1] // 2
    digits = masks[..., :n].astype(np.int64) + 2 * masks[..., n:].astype(np.int64)
    return digits @ (3 ** np.arange(n, dtype=np.int64))


def all_working_sets(n: int, rows: int, build_batch: Any, maps: dict, width: int = 7) -> np.ndarray:
    """The map of every working set of n thrusters in one table (3^n, rows, width), row
    ternary_codes(mask), built with build_batch(held (m, k), upper (p, k)) -> (R (m, p, rows, width),
    masks (m, p, 2n)) one held-set size k at a time; maps[mask.tobytes()] gets a view of each row.
    width 7: maps of [tau; 1] (the box's bound values folded in); 6 + n: general maps of [tau; b]
    (see general_map_columns)."""
    table = np.empty((3**n, rows, width))
    for k in range(n + 1):
        combos = list(itertools.combinations(range(n), k))
        sides = list(itertools.product((False, True), repeat=k))
        R, masks = build_batch(
            np.array(combos, dtype=np.intp).reshape(len(combos), k), np.array(sides, dtype=bool).reshape(len(sides), k)
        )
        masks = masks.reshape(-1, 2 * n)
        codes = ternary_codes(masks)
        table[codes] = R.reshape(-1, rows, width)
        for code, mask in zip(codes.tolist(), masks):
            maps[mask.tobytes()] = table[code]
    return table


# --------------------------------------------------------------------------- per-step bounds
#
# A working set's map is affine in tau AND in the values b_W the held thrusters are held at. The
# tables above fold the box's values into one constant column (7 columns: [tau; 1]). For per-step
# bounds the "general" maps keep b as n more columns: R_g @ [tau; b] with b_i = lo_i (held at the
# lower bound), hi_i (at the upper) or 0 (free), so one table serves every step's bounds.


def place(R: np.ndarray, rows: np.ndarray, cols: np.ndarray, values: Any) -> None:
    """R[m, p, rows[m, a], cols[m, b]] = values (broadcast to (m, p, a, b)) for every m, p."""
    m, p = R.shape[:2]
    R[
        np.arange(m)[:, None, None, None],
        np.arange(p)[None, :, None, None],
        rows[:, None, :, None],
        cols[:, None, None, :],
    ] = values


def free_sets(W: np.ndarray, n: int) -> np.ndarray:
    """The free thrusters F (m, n - k), ascending, of held sets W (m, k)."""
    m, k = W.shape
    held = np.zeros((m, n), dtype=bool)
    held[np.arange(m)[:, None], W] = True
    return np.nonzero(~held)[1].reshape(m, n - k)


def bound_values(mask: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """b (n,) of a working set mask = [at lower | at upper]: lo_i, hi_i or 0 (free)."""
    n = lo.shape[0]
    return np.where(mask[:n], lo, np.where(mask[n:], hi, 0.0))


def effective_map(general: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The 7-column map [tau; 1] of a general map (rows, 6 + n) at bound values b (n,)."""
    out = np.empty((general.shape[0], 7))
    out[:, :6] = general[:, :6]
    out[:, 6] = general[:, 6:] @ b
    return out


def step_bounds(bounds: Any) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of a StepBounds as C-contiguous float64 arrays (as given when they are already)."""
    lo, hi = bounds.lo, bounds.hi
    if type(lo) is np.ndarray and type(hi) is np.ndarray and lo.dtype == _F64 and hi.dtype == _F64:
        if lo.flags.c_contiguous and hi.flags.c_contiguous:
            return lo, hi
    return np.ascontiguousarray(lo, dtype=float), np.ascontiguousarray(hi, dtype=float)


def as_taus(taus: Any) -> np.ndarray:
    """Demands for solve_batch as a C-contiguous float64 (N, 6) array (one (6,) demand -> (1, 6))."""
    taus = np.array(taus, dtype=float, order="C", ndmin=2)
    if taus.ndim != 2 or taus.shape[1] != 6:
        raise ValueError(f"taus must have shape (N, 6), got {taus.shape}")
    return taus


def split_rows(call: Any, N: int, threads: int) -> None:
    """call(start, stop) for row ranges covering 0..N, on ``threads`` threads (the kernels release
    the GIL; rows are independent, so the result does not depend on the split)."""
    threads = max(1, min(int(threads), N // 1024))
    if threads == 1:
        call(0, N)
        return
    from concurrent.futures import ThreadPoolExecutor

    edges = np.linspace(0, N, threads + 1).astype(int)
    with ThreadPoolExecutor(threads) as pool:
        for f in [pool.submit(call, edges[k], edges[k + 1]) for k in range(threads)]:
            f.result()


def retry_float(tau: Any) -> np.ndarray:
    """tau as a fresh C-contiguous float64 array (the kernels' dispatch rejected its type)."""
    return np.array(tau, dtype=float)


class Mirrored:
    """An attribute whose value is also kept in ``obj._ws[obj._ws_index[name]]``, the compiled
    kernel's copy, so that changing it after construction (``a.max_iterations = 7``) reaches the
    kernel too."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.key = "_" + name + "_value"

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        return self if obj is None else obj.__dict__[self.key]

    def __set__(self, obj: Any, value: Any) -> None:
        obj.__dict__[self.key] = value
        ws = obj.__dict__.get("_ws")
        if ws is not None:
            ws[obj._ws_index[self.name]] = float(value)


def preset_only(name: str, tolerance: Any) -> str:
    """Validate a tolerance that may only be a preset name (exact / closed-form methods)."""
    if isinstance(tolerance, str) and tolerance in TOLERANCE_PRESETS:
        return tolerance
    raise AllocatorError(
        f"allocator {name!r}: tolerance must be one of {', '.join(TOLERANCE_PRESETS)} "
        f"(it is exact, the preset has no effect); got {tolerance!r}"
    )


def int_option(name: str, key: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise AllocatorError(f"allocator {name!r}: {key} must be an integer >= {minimum}; got {value!r}")
    return int(value)


def bool_option(name: str, key: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise AllocatorError(f"allocator {name!r}: {key} must be true or false; got {value!r}")
    return bool(value)


class TableKernelSolve:
    """solve / solve_batch shared by the allocators whose compiled kernel is
    kernel(table, ws, tau, out) -> it (it > 0: solved after it iterations; < 0: the cap -it) with
    its warm-start state in ws[_ws_state:], and whose batch kernel, named by _batch_kernel, is
    batch(table, ws, ws0, state, taus, F, its), every row from the cold state of _cold_ws()
    (see allocators.compiled_tables). Subclasses set _kernel, _kernels, _kernel_table, _ws, _ws_state, n,
    warm_start and define reset, _cold_ws and _solve_numpy (used without a kernel)."""

    _batch_kernel: ClassVar[str]
    # What the subclasses provide, declared for the type checker only: bare annotations and
    # TYPE_CHECKING stubs create no class attributes, so they shadow nothing at run time.
    _kernel: Callable[..., int] | None
    _kernels: Any
    _kernel_table: np.ndarray | None  # None without numba (or without an enumerable table)
    _ws: np.ndarray
    _ws_state: int
    n: int
    warm_start: bool
    # the warm-start state was left for a step's bounds: the next step without bounds goes through
    # _solve_bounded(tau, None) once, which moves it back into the box
    _bounded = False
    if TYPE_CHECKING:

        def reset(self) -> None: ...
        def _cold_ws(self) -> np.ndarray: ...
        def _solve_numpy(self, tau: np.ndarray) -> Allocation: ...
        def _solve_bounded(self, tau: np.ndarray, bounds: StepBounds | None) -> Allocation: ...

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is not None or self._bounded:
            return self._solve_bounded(tau, bounds)
        kernel = self._kernel
        if kernel is None:
            return self._solve_numpy(tau)
        if not self.warm_start:
            self.reset()
        out = _empty(self.n)
        try:
            it = kernel(self._kernel_table, self._ws, tau, out)
        except TypeError:
            it = kernel(self._kernel_table, self._ws, retry_float(tau), out)
        if it > 0:
            return new_allocation(out, it, SOLVED)
        return new_allocation(out, -it, MAX_ITERATIONS)

    def solve_batch(self, taus: np.ndarray, threads: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Independent demands (N, 6), each from the cold start -> thrust (N, n), iterations (N,),
        status (N,); the warm-start state is not touched (see base.Allocator).  ``threads``:
        split the rows over that many threads (same result)."""
        taus = as_taus(taus)
        if self._kernel is None:
            return batch_by_calls(self, taus)
        F = np.empty((taus.shape[0], self.n))
        its = np.empty(taus.shape[0], dtype=np.int64)
        ws0 = self._cold_ws()
        batch, table, state = getattr(self._kernels, self._batch_kernel), self._kernel_table, self._ws_state
        split_rows(
            lambda i, j: batch(table, ws0.copy(), ws0, state, taus[i:j], F[i:j], its[i:j]), taus.shape[0], threads
        )
        return F, np.abs(its), batch_status(its)


def batch_by_calls(alloc: Any, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """solve_batch without a compiled batch kernel: reset() + solve() per row on a fresh twin of
    ``alloc`` (same class, problem and options), so alloc's own state is untouched."""
    twin = type(alloc)(alloc.problem, **alloc._options)
    N = taus.shape[0]
    F = np.empty((N, alloc.problem.n))
    its = np.full(N, -1, dtype=np.int64)
    status = []
    for k in range(N):
        twin.reset()
        r = twin.solve(taus[k])
        F[k] = r.thrust
        if r.iterations is not None:
            its[k] = r.iterations
        status.append(r.status)
    return F, its, np.array(status) if N else np.array([], dtype="<U14")
