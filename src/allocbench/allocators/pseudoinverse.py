"""Pseudoinverse baselines: ``pinv``, ``pinv-scaled``, ``pinv-redistributed``.

All three start from the H-weighted minimum-norm solution of K f = tau (problem (5) without
the box),

    f_0 = T tau,   T = H^-1 K^T (K H^-1 K^T)^-1 ,

computed in the constructor as  T = L^-T pinv(K L^-T)  with H = L L^T; for a full-row-rank K
this is exactly the formula above, for a rank-deficient K (a legitimate study case) it is the
H-weighted minimum-norm *least-squares* solution.  They ignore the tracking weight w of (6):
they solve the wrench equation exactly while the box allows, and differ in how they give up
when it does not.

- ``pinv``: f = clip(f_0) -- the paper's least-squares baseline.
- ``pinv-scaled``: f = s f_0 with the largest s in [0, 1] such that s f_0 is in the box
  (direction preserving: K f = s tau).  s = 1 / max(1, max_i u_i), u_i = f0_i / f_max,i for
  f0_i > 0 and f0_i / f_min,i for f0_i < 0 (the utilisation of thruster i).  A thruster whose
  box does not contain 0 cannot be scaled into it; it is ignored when computing s and clipped.
  If f_min,i = 0 and f0_i < 0 then s = 0 (nothing can be produced in that direction).
- ``pinv-redistributed``: redistributed pseudoinverse / cascaded generalised inverse.  Solve;
  put every thruster that violates its box on the bound it crossed and remove its column;
  solve again for the remaining thrusters with the residual demand tau - K_S f_S (H-weighted
  minimum norm, again with the H_FS coupling for a non-diagonal H); repeat until no free
  thruster violates its box or none is left (at most n + 1 solves).  When the free columns no
  longer span R^6 the step is the least-squares solution, so the result is a heuristic for (5),
  not the solution of (6).  The map from tau to the free thrusters for a given saturated set is
  affine; all of them are built in the constructor when n <= 8 (batched Cholesky / pinv), else
  once per set actually met, and cached.

Statuses: all three always report ``solved`` -- each returns exactly what its closed-form
definition prescribes; the harness measures accuracy, saturation and optimality separately.
``iterations`` is None for ``pinv`` / ``pinv-scaled`` and the number of generalised-inverse
solves for ``pinv-redistributed``.  Thrust is always within the box: the final result is clipped
(a no-op up to rounding for the scaled and redistributed variants).  There is no warm start
(``reset`` does nothing).  ``tolerance`` must be a preset name and has no effect.

Per-step bounds (``solve(tau, bounds)``): the step's [lo, hi] take the place of the box in each
rule -- ``pinv`` clips into them, ``pinv-scaled`` scales against them (the thrusters whose [lo, hi]
holds 0), ``pinv-redistributed`` holds violators at the step's bounds, on maps that take the held
values as inputs (see active_set; kernel ``compiled_tables.pinv_redistributed_bounds``, its table
built on the first bounded step or, with T200 thrusters, in the constructor).

Implementation: ``solve`` runs a compiled kernel (allocators.compiled_tables; one call, no temporary
arrays; the redistributed variant on the table of all saturated sets, so only when n <= 8);
``_solve_numpy`` is the numpy implementation (used when numba is off or n > 8).
``solve_batch(taus)`` (N, 6) -> (thrust (N, n), iterations (N,), status (N,)) solves many
demands in one compiled loop (iterations -1 = None for ``pinv`` / ``pinv-scaled``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from . import lanes
from ._common import (
    all_working_sets,
    as_taus,
    batch_by_calls,
    bound_values,
    compiled_kernels,
    effective_map,
    free_sets,
    place,
    preset_only,
    retry_float,
    split_rows,
    step_bounds,
)
from .base import Allocation, AllocationProblem, AllocatorSpec, StepBounds, new_allocation
from .layouts import redistributed_layout
from .registry import register

__all__ = [
    "PseudoinverseAllocator",
    "RedistributedPseudoinverseAllocator",
    "ScaledPseudoinverseAllocator",
    "weighted_pseudoinverse",
]

_RCOND = 1e-12
_empty = np.empty


def weighted_pseudoinverse(K: np.ndarray, H: np.ndarray) -> np.ndarray:
    """T (n, m) with f = T t the H-weighted minimum-norm (least-squares) solution of K f = t."""
    K = np.asarray(K, dtype=float)
    if K.shape[1] == 0:
        return np.zeros((0, K.shape[0]))
    L = np.linalg.cholesky(np.asarray(H, dtype=float))
    Linv_T = np.linalg.inv(L).T  # f = L^-T y,  f^T H f = ||y||^2
    return Linv_T @ np.linalg.pinv(K @ Linv_T, rcond=_RCOND)


class _ClosedFormAllocator:
    """Shared shape of the closed-form allocators: one compiled kernel call per step.

    Subclasses set `_n`, `_kernel_data` (the matrix the kernels read), `_kernel`/`_batch_kernel`
    (None without numba) and `_solve_numpy` (the readable numpy version).
    """

    # Declared for the type checker only (no class attributes, nothing shadowed at run time).
    _n: int
    _kernel_data: np.ndarray
    _kernel: Callable[..., Any] | None
    _batch_kernel: Callable[..., Any] | None
    _bounds_kernel: Callable[..., Any] | None
    if TYPE_CHECKING:

        def _solve_numpy(self, tau: np.ndarray) -> Allocation: ...

    def _set_kernels(self, single: str, batch: str) -> None:
        k = compiled_kernels()
        self._kernel = None if k is None else getattr(k, single)
        self._batch_kernel = None if k is None else getattr(k, batch)
        self._bounds_kernel = None if k is None else getattr(k, single + "_bounds")
        if k is not None:
            getattr(k, single)(self._kernel_data, np.zeros(6), np.empty(self._n))  # warm-up, untimed

    def reset(self) -> None:
        pass

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is not None:
            return self._solve_bounded(np.asarray(tau, dtype=float), bounds)
        kernel = self._kernel
        if kernel is None:
            return self._solve_numpy(tau)
        out = _empty(self._n)
        try:
            kernel(self._kernel_data, tau, out)
        except TypeError:
            kernel(self._kernel_data, retry_float(tau), out)
        return new_allocation(out, None, "solved")

    def _solve_bounded(self, tau: np.ndarray, bounds: StepBounds) -> Allocation:
        """The method with the step's bounds: the compiled kernel `_bounds_kernel` (lo, hi as arrays),
        else the numpy implementation `_solve_numpy_bounded`."""
        kernel = self._bounds_kernel
        if kernel is None:
            return self._solve_numpy_bounded(tau, bounds)
        out = _empty(self._n)
        try:
            kernel(self._kernel_data, tau, bounds.lo, bounds.hi, out)
        except TypeError:
            kernel(self._kernel_data, retry_float(tau), *step_bounds(bounds), out)
        return new_allocation(out, None, "solved")

    def _solve_numpy_bounded(self, tau: np.ndarray, bounds: StepBounds) -> Allocation:
        raise NotImplementedError

    def solve_batch(self, taus: np.ndarray, threads: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The allocation of every row of taus (N, 6); iterations -1 (None), status "solved"."""
        taus = as_taus(taus)
        if self._kernel is None:
            return batch_by_calls(self, taus)
        F = np.empty((taus.shape[0], self._n))
        batch, M = self._batch_kernel, self._kernel_data
        assert batch is not None  # set together with _kernel
        split_rows(lambda i, j: batch(M, taus[i:j], F[i:j]), taus.shape[0], threads)
        return F, np.full(taus.shape[0], -1, dtype=np.int64), np.full(taus.shape[0], "solved")


class PseudoinverseAllocator(_ClosedFormAllocator, lanes.SolveLanes):
    """``pinv``: f = clip(H^-1 K^T (K H^-1 K^T)^-1 tau).  No options."""

    name: ClassVar[str] = "pinv"

    def __init__(self, problem: AllocationProblem, tolerance: str | float = "default") -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        self.T = np.ascontiguousarray(weighted_pseudoinverse(problem.K, problem.H))
        self._lo = np.array(problem.f_min)
        self._hi = np.array(problem.f_max)
        self._n = problem.n
        self._options = {"tolerance": tolerance}
        self._kernel_data = np.ascontiguousarray(np.column_stack([self.T, self._lo, self._hi]))
        self._set_kernels("pinv_clip", "pinv_clip_batch")

    def _solve_numpy(self, tau: np.ndarray) -> Allocation:
        f = self.T.dot(tau)
        np.maximum(f, self._lo, out=f)
        np.minimum(f, self._hi, out=f)
        return Allocation(f, None, "solved")

    def _solve_numpy_bounded(self, tau: np.ndarray, bounds: StepBounds) -> Allocation:
        """clip(T tau) into the step's bounds."""
        f = self.T.dot(tau)
        np.maximum(f, bounds.lo, out=f)
        np.minimum(f, bounds.hi, out=f)
        return new_allocation(f, None, "solved")

    def lane_spec(self) -> lanes.LaneSpec | None:
        """This allocator as a compiled lane of sim.lockstep (allocators.lanes); None without a kernel."""
        return lanes.closed_form_spec(self, lanes.PINV)


class ScaledPseudoinverseAllocator(_ClosedFormAllocator, lanes.SolveLanes):
    """``pinv-scaled``: the pseudoinverse solution scaled down uniformly to fit the box."""

    name: ClassVar[str] = "pinv-scaled"

    def __init__(self, problem: AllocationProblem, tolerance: str | float = "default") -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        n = problem.n
        T = weighted_pseudoinverse(problem.K, problem.H)
        lo = np.array(problem.f_min)
        hi = np.array(problem.f_max)
        has_zero = (lo <= 0.0) & (hi >= 0.0)
        big = 1e200  # 1 / (+0): any negative f0_i saturates
        inv_hi = np.where(has_zero, np.divide(1.0, hi, out=np.full(n, big), where=hi > 0), 0.0)
        inv_lo = np.where(has_zero, np.divide(1.0, lo, out=np.full(n, -big), where=lo < 0), 0.0)
        # one matvec gives [f0; f0 / f_max; f0 / f_min]; max of the last 2n = max utilisation
        self._M = np.ascontiguousarray(np.vstack([T, inv_hi[:, None] * T, inv_lo[:, None] * T]))
        self._n = n
        self._lo, self._hi = lo, hi
        self._options = {"tolerance": tolerance}
        # kernel data: the same rows in columns 0-5, f_min / f_max in columns 6 / 7 (first n rows)
        Mk = np.zeros((3 * n, 8))
        Mk[:, :6] = self._M
        Mk[:n, 6], Mk[:n, 7] = lo, hi
        self._kernel_data = Mk
        self._set_kernels("pinv_scaled", "pinv_scaled_batch")

    def _solve_numpy(self, tau: np.ndarray) -> Allocation:
        n = self._n
        out = self._M.dot(tau)
        util = out[n:]
        u = util[util.argmax()]
        f = out[:n]
        if u > 1.0:
            f = f * (1.0 / u)
        f = np.maximum(f, self._lo)
        np.minimum(f, self._hi, out=f)
        return Allocation(f, None, "solved")

    def _solve_numpy_bounded(self, tau: np.ndarray, bounds: StepBounds) -> Allocation:
        """The same rule with the step's bounds in place of the box: s from the utilisation
        against lo/hi of the thrusters whose [lo, hi] contains 0, then the clip."""
        lo, hi = np.asarray(bounds.lo, dtype=float), np.asarray(bounds.hi, dtype=float)
        f = self._M[: self._n].dot(tau)
        has_zero = (lo <= 0.0) & (hi >= 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            util = np.where(f != 0.0, np.abs(f) / np.where(f > 0, hi, np.abs(lo)), 0.0)  # bound 0: +inf
        util = np.where(has_zero, util, 0.0)
        u = float(util.max()) if util.size else 0.0
        if u > 1.0:
            f = f * (0.0 if u == np.inf else 1.0 / u)
        np.maximum(f, lo, out=f)
        np.minimum(f, hi, out=f)
        return new_allocation(f, None, "solved")

    def lane_spec(self) -> lanes.LaneSpec | None:
        """This allocator as a compiled lane of sim.lockstep (allocators.lanes); None without a kernel."""
        return lanes.closed_form_spec(self, lanes.PINV_SCALED)


class RedistributedPseudoinverseAllocator(lanes.SolveLanes):
    """``pinv-redistributed``: fix saturated thrusters at their bounds and re-solve the rest."""

    name: ClassVar[str] = "pinv-redistributed"

    def __init__(self, problem: AllocationProblem, tolerance: str | float = "default") -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        n = problem.n
        self._n = n
        self._K = np.array(problem.K)
        self._H = np.array(problem.H)
        self._lo = np.array(problem.f_min)
        self._hi = np.array(problem.f_max)
        self._thr = np.concatenate([self._lo, -self._hi])
        self._maps: dict[bytes, np.ndarray] = {}
        self._tau1 = np.zeros(7)
        self._tau1[6] = 1.0
        self._out = np.empty(2 * n)
        self._bad = np.zeros(2 * n, dtype=bool)
        self._clean = bytes(2 * n)
        self._options = {"tolerance": tolerance}
        self._table: np.ndarray | None = None  # all maps by ternary code (n <= 8)
        if 3**n <= 6561:  # n <= 8: every saturated set, ~10 MB
            self._precompute_all()
        self._R0 = self._map(np.zeros(2 * n, dtype=bool))
        k = compiled_kernels() if self._table is not None else None
        self._kernel = None if k is None else k.pinv_redistributed
        self._kernels = k
        L = redistributed_layout(n)
        self._ws = np.zeros(L.size)
        self._ws[L.lo : L.lo + n], self._ws[L.hi : L.hi + n] = self._lo, self._hi
        self._general_maps: dict[bytes, np.ndarray] = {}  # per-step bounds: general maps (lazily)
        self._general_table: np.ndarray | None = None  # ... all of them (kernel path, first bounded step)
        if k is not None:
            self._kernel(self._table, self._ws, np.zeros(6), np.empty(n))  # warm-up, untimed
            if "t200" in problem.thruster_models:  # T200 steps come with bounds: their maps now, untimed
                self._general_table = all_working_sets(n, 2 * n, self._build_batch_general, {}, width=6 + n)

    def _map(self, mask: np.ndarray) -> np.ndarray:
        """R (2n, 7): R @ [tau; 1] = [f; -f] for the saturated set in mask = [low | high]."""
        return self._cached(self._maps, self._build_batch, mask)

    def _cached(self, cache: dict[bytes, np.ndarray], build: Any, mask: np.ndarray) -> np.ndarray:
        """The map `build` gives for the saturated set in mask = [low | high], kept in `cache` (at most
        20000 entries)."""
        key = mask.tobytes()
        R = cache.get(key)
        if R is None:
            n = self._n
            held = np.flatnonzero(mask[:n] | mask[n:])
            R = np.ascontiguousarray(build(held[None, :], mask[n:][held][None, :])[0][0, 0])
            if len(cache) < 20000:
                cache[key] = R
        return R

    def _precompute_all(self) -> None:
        self._table = all_working_sets(self._n, 2 * self._n, self._build_batch, self._maps)

    def _blocks(self, W: np.ndarray) -> tuple[np.ndarray, Any, Any]:
        """For held sets W (m, k): free sets F (m, kf) and f_F = X_tau tau + X_W b_W (None, None
        when nothing is free); see _build_batch."""
        K, H = self._K, self._H
        F = free_sets(W, self._n)
        kf = F.shape[1]
        if not kf:
            return F, None, None
        Li = np.linalg.inv(np.linalg.cholesky(H[F[:, :, None], F[:, None, :]]))  # (m,kf,kf)
        LiT = np.swapaxes(Li, 1, 2)
        K_F = np.swapaxes(K.T[F], 1, 2)  # (m, 6, kf)
        K_W = np.swapaxes(K.T[W], 1, 2)  # (m, 6, k)
        A = K_F @ LiT  # (m, 6, kf)
        A_pinv = np.linalg.pinv(A, rcond=_RCOND)  # (m, kf, 6)
        N = np.eye(kf) - A_pinv @ A  # null-space projector
        Y_W = -A_pinv @ K_W - N @ (Li @ H[F[:, :, None], W[:, None, :]])  # (m, kf, k)
        return F, LiT @ A_pinv, LiT @ Y_W  # X_tau (m, kf, 6), X_W (m, kf, k)

    def _build_batch_general(self, W: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """General maps (see _common): R (m, p, 2n, 6 + n), R @ [tau; b] = [f; -f], and the masks."""
        n = self._n
        m, k = W.shape
        p = upper.shape[0]
        F, X_tau, X_W = self._blocks(W)
        R = np.zeros((m, p, 2 * n, 6 + n))
        if X_tau is not None:
            R[np.arange(m)[:, None, None], np.arange(p)[None, :, None], F[:, None, :], :6] = X_tau[:, None]
            place(R, F, 6 + W, X_W[:, None])
        place(R, W, 6 + W, np.eye(k))
        R[:, :, n:] = -R[:, :, :n]
        masks = np.zeros((m, p, 2 * n), dtype=bool)
        im, ip = np.arange(m)[:, None, None], np.arange(p)[None, :, None]
        masks[im, ip, W[:, None, :]] = ~upper[None]
        masks[im, ip, n + W[:, None, :]] = upper[None]
        return R, masks

    def _general(self, mask: np.ndarray) -> np.ndarray:
        """The general map (2n, 6 + n) of a saturated set (cached)."""
        return self._cached(self._general_maps, self._build_batch_general, mask)

    def _solve_bounded(self, tau: np.ndarray, bounds: StepBounds) -> Allocation:
        """The same cascade against the step's bounds: on the general maps at the held values
        (kernel compiled_tables.pinv_redistributed_bounds with the table of all sets, n <= 8)."""
        lo, hi = step_bounds(bounds)
        n = self._n
        if self._kernel is not None:
            if self._general_table is None:
                self._general_table = all_working_sets(n, 2 * n, self._build_batch_general, {}, width=6 + n)
            out = _empty(n)
            kernel, table = self._kernels.pinv_redistributed_bounds, self._general_table
            try:
                it = kernel(table, self._ws, tau, lo, hi, out)
            except TypeError:
                it = kernel(table, self._ws, retry_float(tau), lo, hi, out)
            return new_allocation(out, it, "solved")
        saved = self._lo, self._hi, self._thr
        self._lo, self._hi, self._thr = lo, hi, np.concatenate([lo, -hi])
        self._map = lambda mask: effective_map(self._general(mask), bound_values(mask, lo, hi))  # type: ignore[method-assign]
        try:
            return self._solve_numpy(np.asarray(tau, dtype=float))
        finally:
            del self._map
            self._lo, self._hi, self._thr = saved

    def _build_batch(self, W: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Maps for held sets W (m, k) x bound patterns upper (p, k) -> R (m, p, 2n, 7), masks.

        Free thrusters F, held W at b_W:  min 1/2 f_F^T H_FF f_F + f_F^T H_FW b_W  subject to
        K_F f_F = tau - K_W b_W.  With H_FF = L L^T, y = L^T f_F, A = K_F L^-T, A+ = pinv(A):
        y = A+ (tau - K_W b_W) + (I - A+ A) (-L^-1 H_FW b_W)  (minimum norm, least squares
        when K_F does not span R^6).
        """
        n = self._n
        m, k = W.shape
        p = upper.shape[0]
        F, X_tau, X_W = self._blocks(W)
        b_W = np.where(upper[None], self._hi[W][:, None, :], self._lo[W][:, None, :])  # (m,p,k)
        R = np.zeros((m, p, 2 * n, 7))
        im = np.arange(m)[:, None, None]
        ip = np.arange(p)[None, :, None]
        if X_tau is not None:
            R[im, ip, F[:, None, :], :6] = X_tau[:, None]
            R[im, ip, F[:, None, :], 6] = np.einsum("mfk,mpk->mpf", X_W, b_W)
        R[im, ip, W[:, None, :], 6] = b_W
        R[:, :, n:] = -R[:, :, :n]
        masks = np.zeros((m, p, 2 * n), dtype=bool)
        masks[im, ip, W[:, None, :]] = ~upper[None]
        masks[im, ip, n + W[:, None, :]] = upper[None]
        return R, masks

    def reset(self) -> None:
        pass

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is not None:
            return self._solve_bounded(tau, bounds)
        kernel = self._kernel
        if kernel is None:
            return self._solve_numpy(tau)
        out = _empty(self._n)
        try:
            it = kernel(self._table, self._ws, tau, out)
        except TypeError:
            it = kernel(self._table, self._ws, retry_float(tau), out)
        return new_allocation(out, it, "solved")

    def solve_batch(self, taus: np.ndarray, threads: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The redistributed pseudoinverse of every row of taus (N, 6): thrust, solves, status."""
        taus = as_taus(taus)
        if self._kernel is None:
            return batch_by_calls(self, taus)
        F = np.empty((taus.shape[0], self._n))
        its = np.empty(taus.shape[0], dtype=np.int64)
        batch, table, ws = self._kernels.pinv_redistributed_batch, self._table, self._ws
        split_rows(lambda i, j: batch(table, ws.copy(), taus[i:j], F[i:j], its[i:j]), taus.shape[0], threads)
        return F, its, np.full(taus.shape[0], "solved")

    def _solve_numpy(self, tau: np.ndarray) -> Allocation:
        n = self._n
        tau1, out, bad, thr = self._tau1, self._out, self._bad, self._thr
        tau1[:6] = tau
        R = self._R0
        mask = None
        for it in range(1, n + 2):
            np.dot(R, tau1, out=out)
            np.less(out, thr, out=bad)
            if bad.tobytes() == self._clean:
                break
            # violators are free thrusters (held ones are exactly at their bounds): hold them
            mask = bad.copy() if mask is None else (mask | bad)
            R = self._map(mask)
        f = np.maximum(out[:n], self._lo)
        np.minimum(f, self._hi, out=f)
        return Allocation(f, it, "solved")

    def lane_spec(self) -> lanes.LaneSpec | None:
        """This allocator as a compiled lane of sim.lockstep (allocators.lanes); None without a kernel."""
        return lanes.redistributed_spec(self)


_COMMON = "weighted pseudoinverse H^-1 K^T (K H^-1 K^T)^-1 tau"
register(
    AllocatorSpec(
        name="pinv",
        family="pseudoinverse",
        factory=PseudoinverseAllocator,
        description=f"{_COMMON}, clipped to the box (the paper's LS baseline)",
    )
)
register(
    AllocatorSpec(
        name="pinv-scaled",
        family="pseudoinverse",
        factory=ScaledPseudoinverseAllocator,
        description=f"{_COMMON}, scaled down uniformly until it fits the box (direction preserving)",
    )
)
register(
    AllocatorSpec(
        name="pinv-redistributed",
        family="pseudoinverse",
        factory=RedistributedPseudoinverseAllocator,
        description="redistributed pseudoinverse / cascaded generalised inverse: "
        "saturated thrusters fixed at their bounds, rest re-solved",
    )
)
