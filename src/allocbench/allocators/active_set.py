"""Active-set weighted least squares (Härkegård's WLS), exact for problem (6).

Problem (6) of the paper,

    min_f  1/2 f^T H f + w ||K f - tau||^2      s.t.  f_min <= f <= f_max,

is the bounded least-squares problem  min 1/2 ||A f - b||^2  with

    A = [H^{1/2}; sqrt(2w) K],   b = [0; sqrt(2w) tau],

whose normal matrix is the QP Hessian  P = A^T A = H + 2w K^T K  and whose gradient is
g(f) = P f + q  with  q = G tau,  G = -2w K^T.

Working set.  Every thruster is either free or held at one of its bounds; the working set is
the pair of boolean masks (at lower, at upper).  For a fixed working set the subproblem (free
thrusters minimise the cost with the others held at their bounds) has the closed-form solution

    f_F = -P_FF^{-1} (P_FW f_W + G_F tau),      f_W = the bound values,

and the bound multipliers are  lambda_i = +g_i  (thruster at its lower bound) and
lambda_i = -g_i  (at its upper bound); optimality of the working set <=> f_F inside the box and
every lambda_i >= 0.  Both the candidate f and the multipliers are therefore *affine in tau* for
a given working set:  [f; lambda] = R_W [tau; 1].  :class:`ActiveSetCache` builds R_W off the
hot path (Cholesky of the reduced normal matrix P_FF -- a numerically sound solve of the free
subproblem), for all 3^n working sets in the constructor when n <= 8 (tens of ms) and lazily
per visited working set otherwise, and looks it up by the bytes of the masks.  One iteration of
the method is then a single 3n x 7 matvec plus one vectorised comparison: rows [f; -f; lambda]
against [f_min; -f_max; -tol].

Algorithm (primal active set, Härkegård 2002, "Efficient active set algorithms for solving
constrained least squares problems in aircraft control allocation"): start from a feasible
point f and a working set W consistent with it (warm start: the previous step's solution and
working set; cold start: f = clip(0) with W empty).  Repeat:

1. candidate f_c for W (the matvec above);
2. if f_c is infeasible: step from f towards f_c as far as the box allows (ratio test), add the
   blocking thruster to W at the bound it hit;
3. else f <- f_c; if every multiplier is >= -tol the point is optimal (KKT of (6) hold) -> stop;
   otherwise release the thruster with the most negative multiplier.

The cost decreases strictly along the way, so no working set repeats and the method terminates
after finitely many iterations (at most 3^n working sets; in a control loop usually 1: the
previous working set is still optimal).  ``max_iterations`` (default 100) is a safety cap
against cycling in degenerate cases caused by rounding; hitting it gives status
``max_iterations`` and the last feasible iterate.

Thrust: the accepted candidate is exactly inside the box (feasibility is checked with exact
comparisons, held thrusters are exactly at their bounds), so no clipping is needed on the normal
path; the capped path clips.  ``iterations`` = number of working sets tried (subproblems solved).

Compiled path: when all 3^n maps are precomputed (n <= 8) they also form one table
(3^n, 3n, 7) indexed by the ternary code of the working set (digit 1 at f_min, 2 at f_max), and
``solve`` runs the whole loop above in the compiled kernel ``kernels.wls`` (state: f and the
code); ``_solve_reference`` is the numpy implementation (any n).  ``solve_batch`` solves
independent demands from the cold start in one compiled loop.

Tolerance presets are accepted and have no effect: the method is exact up to rounding.  The
multiplier tolerance is fixed at rounding level, 1e-14 * ||P||_inf * max|f_bound| (a wrongly
held thruster can then cost at most about that divided by lambda_min(P) in thrust).
"""

from __future__ import annotations

import itertools
import os
import warnings
from typing import Any, ClassVar

import numpy as np

from .base import (TOLERANCE_PRESETS, Allocation, AllocationProblem, AllocatorError, AllocatorSpec,
                   new_allocation)
from .registry import register

__all__ = ["ActiveSetCache", "WLSAllocator", "compiled_kernels", "ternary_codes"]

_KERNELS: Any = None       # allocators.kernels once imported; False if numba is unusable
_empty = np.empty
_SOLVED, _MAX_IT = "solved", "max_iterations"
_STATUS_BY_SIGN = np.array([_MAX_IT, _SOLVED])


def _batch_status(its: np.ndarray) -> np.ndarray:
    """Status per row of a batch kernel's signed iteration counts (> 0 solved, else the cap);
    `take` on a two-entry table is twice as fast as np.where with strings."""
    return _STATUS_BY_SIGN.take((its > 0).astype(np.intp))


def compiled_kernels() -> Any:
    """The numba kernels module (``allocators.kernels``; imported, i.e. compiled or loaded from
    numba's cache, on the first call), or None: numba not importable, or the environment variable
    ``ALLOCBENCH_JIT`` set to 0 / false / off (then every classic allocator built afterwards uses
    its readable numpy implementation, ``_solve_reference``)."""
    global _KERNELS
    if os.environ.get("ALLOCBENCH_JIT", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if _KERNELS is None:
        try:
            from . import kernels
        except ImportError as exc:   # pragma: no cover - numba is a dependency
            warnings.warn(f"numba unavailable ({exc}); classic allocators use numpy", stacklevel=2)
            _KERNELS = False
        else:
            _KERNELS = kernels
    return _KERNELS or None


def ternary_codes(masks: np.ndarray) -> np.ndarray:
    """Working-set codes of masks (..., 2n) = [at lower | at upper]: sum_i d_i 3^i, d_i = 0 free,
    1 at f_min, 2 at f_max (the index into the kernels' tables)."""
    masks = np.asarray(masks, dtype=bool)
    n = masks.shape[-1] // 2
    digits = masks[..., :n].astype(np.int64) + 2 * masks[..., n:].astype(np.int64)
    return digits @ (3 ** np.arange(n, dtype=np.int64))


def all_working_sets(n: int, rows: int, build_batch: Any, maps: dict) -> np.ndarray:
    """The map of every working set of n thrusters in one table (3^n, rows, 7), row
    ternary_codes(mask), built with build_batch(held (m, k), upper (p, k)) -> (R (m, p, rows, 7),
    masks (m, p, 2n)) one held-set size k at a time; maps[mask.tobytes()] gets a view of each row."""
    table = np.empty((3 ** n, rows, 7))
    for k in range(n + 1):
        combos = list(itertools.combinations(range(n), k))
        sides = list(itertools.product((False, True), repeat=k))
        R, masks = build_batch(np.array(combos, dtype=np.intp).reshape(len(combos), k),
                               np.array(sides, dtype=bool).reshape(len(sides), k))
        masks = masks.reshape(-1, 2 * n)
        codes = ternary_codes(masks)
        table[codes] = R.reshape(-1, rows, 7)
        for code, mask in zip(codes.tolist(), masks):
            maps[mask.tobytes()] = table[code]
    return table


def _as_taus(taus: Any) -> np.ndarray:
    """Demands for solve_batch as a C-contiguous float64 (N, 6) array (one (6,) demand -> (1, 6))."""
    taus = np.array(taus, dtype=float, order="C", ndmin=2)
    if taus.ndim != 2 or taus.shape[1] != 6:
        raise ValueError(f"taus must have shape (N, 6), got {taus.shape}")
    return taus


def _split_rows(call: Any, N: int, threads: int) -> None:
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


def _retry_float(tau: Any) -> np.ndarray:
    """tau as a fresh C-contiguous float64 array (the kernels' dispatch rejected its type)."""
    return np.array(tau, dtype=float)


class _Mirrored:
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


def _preset_only(name: str, tolerance: Any) -> str:
    """Validate a tolerance that may only be a preset name (exact / closed-form methods)."""
    if isinstance(tolerance, str) and tolerance in TOLERANCE_PRESETS:
        return tolerance
    raise AllocatorError(
        f"allocator {name!r}: tolerance must be one of {', '.join(TOLERANCE_PRESETS)} "
        f"(it is exact, the preset has no effect); got {tolerance!r}")


def _int_option(name: str, key: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise AllocatorError(f"allocator {name!r}: {key} must be an integer >= {minimum}; got {value!r}")
    return int(value)


def _bool_option(name: str, key: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise AllocatorError(f"allocator {name!r}: {key} must be true or false; got {value!r}")
    return bool(value)


class _TableKernelSolve:
    """solve / solve_batch shared by the allocators whose compiled kernel is
    kernel(table, ws, tau, out) -> it (it > 0: solved after it iterations; < 0: the cap -it) with
    its warm-start state in ws[_ws_state:], and whose batch kernel, named by _batch_kernel, is
    batch(table, ws, ws0, state, taus, F, its), every row from the cold state of _cold_ws()
    (see allocators.kernels). Subclasses set _kernel, _kernels, _kernel_table, _ws, _ws_state, n,
    warm_start and define reset, _cold_ws and _solve_reference (used without a kernel)."""

    _batch_kernel: ClassVar[str]

    def solve(self, tau: np.ndarray) -> Allocation:
        kernel = self._kernel
        if kernel is None:
            return self._solve_reference(tau)
        if not self.warm_start:
            self.reset()
        out = _empty(self.n)
        try:
            it = kernel(self._kernel_table, self._ws, tau, out)
        except TypeError:
            it = kernel(self._kernel_table, self._ws, _retry_float(tau), out)
        if it > 0:
            return new_allocation(out, it, _SOLVED)
        return new_allocation(out, -it, _MAX_IT)

    def solve_batch(self, taus: np.ndarray, threads: int = 1
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Independent demands (N, 6), each from the cold start -> thrust (N, n), iterations (N,),
        status (N,); the warm-start state is not touched (see base.Allocator).  ``threads``:
        split the rows over that many threads (same result)."""
        taus = _as_taus(taus)
        if self._kernel is None:
            return _batch_by_calls(self, taus)
        F = np.empty((taus.shape[0], self.n))
        its = np.empty(taus.shape[0], dtype=np.int64)
        ws0 = self._cold_ws()
        batch, table, state = getattr(self._kernels, self._batch_kernel), self._kernel_table, self._ws_state
        _split_rows(lambda i, j: batch(table, ws0.copy(), ws0, state, taus[i:j], F[i:j], its[i:j]),
                    taus.shape[0], threads)
        return F, np.abs(its), _batch_status(its)


class ActiveSetCache:
    """Affine solution maps of problem (6) per working set.

    ``get(key, at_lower, at_upper)`` returns R (3n, 7), C-contiguous, such that for
    tau1 = [tau; 1]:

        R @ tau1 = [f_c; -f_c; lambda]

    where f_c is the minimiser of (6) with the thrusters in ``at_lower`` / ``at_upper`` held at
    f_min / f_max and the others free (no bounds), and lambda the bound multipliers at f_c
    (zero rows for free thrusters).  Rows of held thrusters of f_c are exactly the bound
    values (zero coefficients on tau, the bound in the constant column).  ``key`` must be
    ``np.concatenate([at_lower, at_upper]).tobytes()``.

    Construction: for a free set F (held set W, bound values b_W)

        f_F = -P_FF^-1 (G_F tau + P_FW b_W),   lambda_W = sign_W (P_WF f_F + P_WW b_W + G_W tau),

    with P_FF^-1 from a Cholesky factor of the reduced normal matrix (numpy's batched
    ``cholesky`` and triangular inverse, stacked over all working sets of one size).  When
    there are at most ``precompute_limit`` working sets (3^n; 6561 for n = 8, ~9 MB, tens of
    ms) all maps are built in the constructor, so the hot path never factorises; otherwise each
    map is built the first time its working set is visited and cached (at most ``max_entries``).
    When precomputed, ``table`` (3^n, 3n, 7) holds every map at row ``ternary_codes(mask)``
    (the dict entries are views of it): the compiled kernels index it directly.
    """

    def __init__(self, problem: AllocationProblem, precompute_limit: int = 6561,
                 max_entries: int = 20000) -> None:
        n = problem.n
        self.n = n
        self.P = np.array(problem.P)
        self.G = -2.0 * problem.tracking_weight * np.array(problem.K).T   # q = G tau
        self.f_min = np.array(problem.f_min)
        self.f_max = np.array(problem.f_max)
        self.max_entries = max_entries
        self._maps: dict[bytes, np.ndarray] = {}
        self.table: np.ndarray | None = None    # all maps by ternary code, when precomputed
        self.precomputed = 3 ** n <= precompute_limit
        if self.precomputed:
            self._precompute_all()

    def get(self, key: bytes, at_lower: np.ndarray, at_upper: np.ndarray) -> np.ndarray:
        R = self._maps.get(key)
        if R is None:
            R = self.build(at_lower, at_upper)
            if len(self._maps) < self.max_entries:
                self._maps[key] = R
        return R

    def build(self, at_lower: np.ndarray, at_upper: np.ndarray) -> np.ndarray:
        """The map of one working set (masks of length n, not both True anywhere)."""
        at_lower = np.asarray(at_lower, dtype=bool)
        at_upper = np.asarray(at_upper, dtype=bool)
        if np.any(at_lower & at_upper):
            raise ValueError("a thruster cannot be held at both bounds")
        held = np.flatnonzero(at_lower | at_upper)
        R, _ = self._build_batch(held[None, :], at_upper[held][None, :])
        return np.ascontiguousarray(R[0, 0])

    def _precompute_all(self) -> None:
        """All 3^n maps into ``self.table`` (3^n, 3n, 7), row = ternary_codes(mask); the dict
        holds views of it."""
        self.table = all_working_sets(self.n, 3 * self.n, self._build_batch, self._maps)

    def _build_batch(self, W: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Maps for held sets W (m, k) x bound patterns upper (p, k) -> R (m, p, 3n, 7), masks."""
        n, P, G = self.n, self.P, self.G
        m, k = W.shape
        p = upper.shape[0]
        kf = n - k
        held = np.zeros((m, n), dtype=bool)
        held[np.arange(m)[:, None], W] = True
        F = np.nonzero(~held)[1].reshape(m, kf)
        P_FW = P[F[:, :, None], W[:, None, :]]                     # (m, kf, k)
        P_WF = np.swapaxes(P_FW, 1, 2)
        P_WW = P[W[:, :, None], W[:, None, :]]                     # (m, k, k)
        if kf:
            L = np.linalg.cholesky(P[F[:, :, None], F[:, None, :]])  # P_FF = L L^T
            Li = np.linalg.inv(L)
            P_FF_inv = np.swapaxes(Li, 1, 2) @ Li
            X_tau = -P_FF_inv @ G[F]                               # (m, kf, 6)
            X_W = -P_FF_inv @ P_FW                                 # (m, kf, k)
        else:
            X_tau = np.zeros((m, 0, 6))
            X_W = np.zeros((m, 0, k))
        b_W = np.where(upper[None], self.f_max[W][:, None, :], self.f_min[W][:, None, :])
        f_const = np.einsum("mfk,mpk->mpf", X_W, b_W)            # (m, p, kf)
        g_tau = P_WF @ X_tau + G[W]                                # (m, k, 6)
        g_const = np.einsum("mjk,mpk->mpj", P_WF @ X_W + P_WW, b_W)  # (m, p, k)
        sign = np.where(upper, -1.0, 1.0)                          # (p, k)
        R = np.zeros((m, p, 3 * n, 7))
        im = np.arange(m)[:, None, None]
        ip = np.arange(p)[None, :, None]
        R[im, ip, F[:, None, :], :6] = X_tau[:, None]
        R[im, ip, F[:, None, :], 6] = f_const
        R[im, ip, W[:, None, :], 6] = b_W
        R[im, ip, 2 * n + W[:, None, :], :6] = sign[None, :, :, None] * g_tau[:, None]
        R[im, ip, 2 * n + W[:, None, :], 6] = sign[None] * g_const
        R[:, :, n:2 * n] = -R[:, :, :n]
        masks = np.zeros((m, p, 2 * n), dtype=bool)
        masks[im, ip, W[:, None, :]] = ~upper[None]
        masks[im, ip, n + W[:, None, :]] = upper[None]
        return R, masks


class WLSAllocator(_TableKernelSolve):
    """``wls``: Härkegård's active-set weighted least squares, exact for problem (6).

    See the module docstring for the math.  Options: ``max_iterations`` (int, default 100),
    ``warm_start`` (bool, default True: start from the previous step's working set and
    solution).  ``tolerance``: a preset name, accepted and without effect (exact method).

    With at most 8 thrusters (all working sets precomputed) ``solve`` runs the compiled kernel
    ``kernels.wls`` on the table of all maps; ``_solve_reference`` is the numpy implementation
    (used otherwise).  ``solve_batch`` solves independent demands from the cold start.
    """

    name: ClassVar[str] = "wls"
    _batch_kernel: ClassVar[str] = "wls_batch"
    max_iterations = _Mirrored()

    def __init__(self, problem: AllocationProblem, tolerance: str | float = "default",
                 max_iterations: int = 100, warm_start: bool = True) -> None:
        self.problem = problem
        self.tolerance = _preset_only(self.name, tolerance)
        self.max_iterations = _int_option(self.name, "max_iterations", max_iterations)
        self.warm_start = _bool_option(self.name, "warm_start", warm_start)
        self._options = {"tolerance": tolerance, "max_iterations": self.max_iterations,
                         "warm_start": self.warm_start}
        n = problem.n
        self.n = n
        self._cache = ActiveSetCache(problem)
        self._lo = np.array(problem.f_min)
        self._hi = np.array(problem.f_max)
        scale = np.abs(self._cache.P).sum(axis=1).max() * max(np.abs(self._lo).max(),
                                                                np.abs(self._hi).max(), 1.0)
        self.multiplier_tolerance = 1e-14 * scale
        # [f_c; -f_c; lambda] < [f_min; -f_max; -tol]  flags a violated condition
        self._thr = np.concatenate([self._lo, -self._hi, np.full(n, -self.multiplier_tolerance)])
        self._tau1 = np.zeros(7)
        self._tau1[6] = 1.0
        self._outs = (np.empty(3 * n), np.empty(3 * n))   # alternate: the last solution stays
        self._which = 0
        self._bad = np.zeros(3 * n, dtype=bool)
        self._clean = bytes(3 * n)                 # tobytes() of an all-False mask
        self._clean2 = bytes(2 * n)
        # compiled path: ws = [f_min | f_max | -tol | max_it | f | code | f_c | lambda]
        k = compiled_kernels() if self._cache.table is not None else None
        self._kernel = None if k is None else k.wls
        self._kernels = k
        if k is not None:
            self._ws_index = {"max_iterations": 2 * n + 1}
            self._ws_state = 2 * n + 2
            ws = np.zeros(5 * n + 3)
            ws[:n], ws[n:2 * n], ws[2 * n] = self._lo, self._hi, -self.multiplier_tolerance
            ws[2 * n + 1] = self.max_iterations
            self._ws = ws
            self._kernel_table = self._cache.table
        self.reset()
        if k is not None:                          # warm-up (load / first call), untimed
            k.wls(self._kernel_table, self._cold_ws(), np.zeros(6), np.empty(n))

    def _cold_ws(self) -> np.ndarray:
        """A copy of the kernel workspace in the cold state (after reset())."""
        ws = self._ws.copy()
        o, n = self._ws_state, self.n
        ws[o:o + n] = np.clip(np.zeros(n), self._lo, self._hi)
        ws[o + n] = 0.0
        return ws

    def reset(self) -> None:
        """Forget the warm start: empty working set, start point clip(0) into the box."""
        n = self.n
        self._mask = np.zeros(2 * n, dtype=bool)   # [at lower | at upper]
        self._f = np.clip(np.zeros(n), self._lo, self._hi)
        self._key = self._mask.tobytes()
        self._R = self._cache.get(self._key, self._mask[:n], self._mask[n:])
        if self._kernel is not None:
            o = self._ws_state
            self._ws[o:o + n] = self._f
            self._ws[o + n] = 0.0

    def _set_working_set(self) -> None:
        n = self.n
        self._key = self._mask.tobytes()
        self._R = self._cache.get(self._key, self._mask[:n], self._mask[n:])

    def _solve_reference(self, tau: np.ndarray) -> Allocation:
        """The numpy implementation of the method (lazily built maps; any n)."""
        if not self.warm_start:
            self.reset()
        n = self.n
        tau1, bad, thr = self._tau1, self._bad, self._thr
        out = self._outs[self._which]             # self._f may be a view of the other one
        tau1[:6] = tau
        for it in range(1, self.max_iterations + 1):
            np.dot(self._R, tau1, out=out)
            np.less(out, thr, out=bad)
            if bad.tobytes() == self._clean:
                self._f = out[:n]                  # warm-start point, kept until next solve
                self._which ^= 1
                return Allocation(out[:n].copy(), it, "solved")
            if bad[:2 * n].tobytes() != self._clean2:
                self._step_to_bound(out[:n], bad)
            else:                                  # candidate feasible, some multiplier < 0
                self._f = out[:n].copy()
                j = int(out[2 * n:].argmin())
                self._mask[j] = False
                self._mask[n + j] = False
                self._set_working_set()
        return Allocation(np.clip(self._f, self._lo, self._hi), self.max_iterations,
                          "max_iterations")

    def _step_to_bound(self, fc: np.ndarray, bad: np.ndarray) -> None:
        """Move from the feasible f towards the infeasible candidate until a bound blocks."""
        n, f, lo, hi = self.n, self._f, self._lo, self._hi
        lower = bad[:n]
        upper = bad[n:2 * n]
        alpha, j, j_upper = 2.0, -1, False
        for i in np.flatnonzero(lower | upper):
            i = int(i)
            target = lo[i] if lower[i] else hi[i]
            denom = fc[i] - f[i]
            a = (target - f[i]) / denom if denom != 0.0 else 0.0
            if a < alpha:
                alpha, j, j_upper = a, i, bool(upper[i])
        alpha = min(max(alpha, 0.0), 1.0)
        f = f + alpha * (fc - f)
        np.clip(f, lo, hi, out=f)
        f[j] = hi[j] if j_upper else lo[j]
        self._f = f
        self._mask[n + j if j_upper else j] = True
        self._set_working_set()


def _batch_by_calls(alloc: Any, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


register(AllocatorSpec(
    name="wls", family="active-set", factory=WLSAllocator, backend=None,
    description="Härkegård active-set weighted least squares: exact solution of (6), "
                "warm-started from the previous working set",
    options=("max_iterations", "warm_start"),
))
