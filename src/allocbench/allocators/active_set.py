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
``solve`` runs the whole loop above in the compiled kernel ``compiled_tables.wls`` (state: f and the
code); ``_solve_numpy`` is the numpy implementation (any n).  ``solve_batch`` solves
independent demands from the cold start in one compiled loop.

Per-step bounds (``solve(tau, bounds)``, base.StepBounds): the maps above are affine in the held
thrusters' values too, so :meth:`ActiveSetCache.general_table` keeps those values as n more columns
(R_g @ [tau; b], b_i = lo_i / hi_i for a thruster held at its lower / upper bound, 0 if free) and
one table serves every step's bounds. The warm point is first moved into the step's [lo, hi]
(held thrusters onto their new bound values, the others clipped), then the same method runs
(kernel ``compiled_tables.wls_bounds``); the first step without bounds afterwards moves it back
into the box the same way. The general table is built on the first step with bounds (about 0.1 s
for n = 8), in the constructor when the problem has T200 thrusters. A collapsed thruster
(lo == hi) ends up held, its thrust exactly lo.

Tolerance presets are accepted and have no effect: the method is exact up to rounding.  The
multiplier tolerance is fixed at rounding level, 1e-14 * ||P||_inf * max|f_bound| (a wrongly
held thruster can then cost at most about that divided by lambda_min(P) in thrust).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from . import lanes
from ._common import (
    MAX_ITERATIONS,
    SOLVED,
    Mirrored,
    TableKernelSolve,
    all_working_sets,
    bool_option,
    bound_values,
    compiled_kernels,
    effective_map,
    free_sets,
    int_option,
    place,
    preset_only,
    step_bounds,
)
from .base import Allocation, AllocationProblem, AllocatorSpec, StepBounds, new_allocation
from .layouts import wls_layout
from .registry import register

__all__ = ["ActiveSetCache", "WLSAllocator"]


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

    def __init__(self, problem: AllocationProblem, precompute_limit: int = 6561, max_entries: int = 20000) -> None:
        n = problem.n
        self.n = n
        self.P = np.array(problem.P)
        self.G = -2.0 * problem.tracking_weight * np.array(problem.K).T  # q = G tau
        self.f_min = np.array(problem.f_min)
        self.f_max = np.array(problem.f_max)
        self.max_entries = max_entries
        self._maps: dict[bytes, np.ndarray] = {}
        self.table: np.ndarray | None = None  # all maps by ternary code, when precomputed
        self._general_table: np.ndarray | None = None  # general maps (per-step bounds), built on first use
        self._general_maps: dict[bytes, np.ndarray] = {}
        self.precomputed = 3**n <= precompute_limit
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

    def _blocks(self, W: np.ndarray) -> tuple[np.ndarray, ...]:
        """For held sets W (m, k): free sets F (m, kf), f_F = X_tau tau + X_W b_W (X_tau (m, kf, 6),
        X_W (m, kf, k)), P_WF (m, k, kf), P_WW (m, k, k)."""
        P, G = self.P, self.G
        m, k = W.shape
        F = free_sets(W, self.n)
        kf = F.shape[1]
        P_FW = P[F[:, :, None], W[:, None, :]]  # (m, kf, k)
        P_WF = np.swapaxes(P_FW, 1, 2)
        P_WW = P[W[:, :, None], W[:, None, :]]  # (m, k, k)
        if kf:
            L = np.linalg.cholesky(P[F[:, :, None], F[:, None, :]])  # P_FF = L L^T
            Li = np.linalg.inv(L)
            P_FF_inv = np.swapaxes(Li, 1, 2) @ Li
            X_tau = -P_FF_inv @ G[F]  # (m, kf, 6)
            X_W = -P_FF_inv @ P_FW  # (m, kf, k)
        else:
            X_tau = np.zeros((m, 0, 6))
            X_W = np.zeros((m, 0, k))
        return F, X_tau, X_W, P_WF, P_WW

    def _build_batch(self, W: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Maps for held sets W (m, k) x bound patterns upper (p, k) -> R (m, p, 3n, 7), masks."""
        n, G = self.n, self.G
        m, k = W.shape
        p = upper.shape[0]
        F, X_tau, X_W, P_WF, P_WW = self._blocks(W)
        b_W = np.where(upper[None], self.f_max[W][:, None, :], self.f_min[W][:, None, :])
        f_const = np.einsum("mfk,mpk->mpf", X_W, b_W)  # (m, p, kf)
        g_tau = P_WF @ X_tau + G[W]  # (m, k, 6)
        g_const = np.einsum("mjk,mpk->mpj", P_WF @ X_W + P_WW, b_W)  # (m, p, k)
        sign = np.where(upper, -1.0, 1.0)  # (p, k)
        R = np.zeros((m, p, 3 * n, 7))
        im = np.arange(m)[:, None, None]
        ip = np.arange(p)[None, :, None]
        R[im, ip, F[:, None, :], :6] = X_tau[:, None]
        R[im, ip, F[:, None, :], 6] = f_const
        R[im, ip, W[:, None, :], 6] = b_W
        R[im, ip, 2 * n + W[:, None, :], :6] = sign[None, :, :, None] * g_tau[:, None]
        R[im, ip, 2 * n + W[:, None, :], 6] = sign[None] * g_const
        R[:, :, n : 2 * n] = -R[:, :, :n]
        masks = np.zeros((m, p, 2 * n), dtype=bool)
        masks[im, ip, W[:, None, :]] = ~upper[None]
        masks[im, ip, n + W[:, None, :]] = upper[None]
        return R, masks

    def _build_batch_general(self, W: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """General maps (see _common): R (m, p, 3n, 6 + n) with R @ [tau; b] = [f_c; -f_c; lambda]
        for held values b (b_W in the columns 6 + W), and the masks."""
        n, G = self.n, self.G
        m, k = W.shape
        p = upper.shape[0]
        F, X_tau, X_W, P_WF, P_WW = self._blocks(W)
        g_tau = P_WF @ X_tau + G[W]  # (m, k, 6)
        g_b = P_WF @ X_W + P_WW  # (m, k, k)
        sign = np.where(upper, -1.0, 1.0)  # (p, k)
        R = np.zeros((m, p, 3 * n, 6 + n))
        im = np.arange(m)[:, None, None]
        ip = np.arange(p)[None, :, None]
        R[im, ip, F[:, None, :], :6] = X_tau[:, None]
        place(R, F, 6 + W, X_W[:, None])
        place(R, W, 6 + W, np.eye(k))
        R[im, ip, 2 * n + W[:, None, :], :6] = sign[None, :, :, None] * g_tau[:, None]
        place(R, 2 * n + W, 6 + W, sign[None, :, :, None] * g_b[:, None])
        R[:, :, n : 2 * n] = -R[:, :, :n]
        masks = np.zeros((m, p, 2 * n), dtype=bool)
        masks[im, ip, W[:, None, :]] = ~upper[None]
        masks[im, ip, n + W[:, None, :]] = upper[None]
        return R, masks

    def general_table(self) -> np.ndarray | None:
        """All general maps (3^n, 3n, 6 + n) by ternary code (built on first use, when the box
        maps are precomputed; None otherwise)."""
        if self._general_table is None and self.precomputed:
            self._general_table = all_working_sets(
                self.n, 3 * self.n, self._build_batch_general, self._general_maps, width=6 + self.n
            )
        return self._general_table

    def get_general(self, key: bytes, at_lower: np.ndarray, at_upper: np.ndarray) -> np.ndarray:
        """The general map (3n, 6 + n) of one working set (cached like get)."""
        R = self._general_maps.get(key)
        if R is None:
            held = np.flatnonzero(at_lower | at_upper)
            R = np.ascontiguousarray(self._build_batch_general(held[None, :], at_upper[held][None, :])[0][0, 0])
            if len(self._general_maps) < self.max_entries:
                self._general_maps[key] = R
        return R


class WLSAllocator(TableKernelSolve, lanes.SolveLanes):
    """``wls``: Härkegård's active-set weighted least squares, exact for problem (6).

    See the module docstring for the math.  Options: ``max_iterations`` (int, default 100),
    ``warm_start`` (bool, default True: start from the previous step's working set and
    solution).  ``tolerance``: a preset name, accepted and without effect (exact method).

    With at most 8 thrusters (all working sets precomputed) ``solve`` runs the compiled kernel
    ``compiled_tables.wls`` on the table of all maps; ``_solve_numpy`` is the numpy implementation
    (used otherwise).  ``solve_batch`` solves independent demands from the cold start.
    """

    name: ClassVar[str] = "wls"
    _batch_kernel: ClassVar[str] = "wls_batch"
    max_iterations = Mirrored()

    def __init__(
        self,
        problem: AllocationProblem,
        tolerance: str | float = "default",
        max_iterations: int = 100,
        warm_start: bool = True,
    ) -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        self.max_iterations = int_option(self.name, "max_iterations", max_iterations)
        self.warm_start = bool_option(self.name, "warm_start", warm_start)
        self._options = {"tolerance": tolerance, "max_iterations": self.max_iterations, "warm_start": self.warm_start}
        n = problem.n
        self.n = n
        self._cache = ActiveSetCache(problem)
        self._lo = np.array(problem.f_min)
        self._bounded = False  # an instance attribute: read on every solve (faster than the class's)
        self._hi = np.array(problem.f_max)
        scale = np.abs(self._cache.P).sum(axis=1).max() * max(np.abs(self._lo).max(), np.abs(self._hi).max(), 1.0)
        self.multiplier_tolerance = 1e-14 * scale
        # [f_c; -f_c; lambda] < [f_min; -f_max; -tol]  flags a violated condition
        self._thr = np.concatenate([self._lo, -self._hi, np.full(n, -self.multiplier_tolerance)])
        self._tau1 = np.zeros(7)
        self._tau1[6] = 1.0
        self._outs = (np.empty(3 * n), np.empty(3 * n))  # alternate: the last solution stays
        self._which = 0
        self._bad = np.zeros(3 * n, dtype=bool)
        self._clean = bytes(3 * n)  # tobytes() of an all-False mask
        self._clean2 = bytes(2 * n)
        # compiled path: workspace laid out by layouts.wls_layout
        k = compiled_kernels() if self._cache.table is not None else None
        self._kernel = None if k is None else k.wls
        self._kernels = k
        if k is not None:
            L = self._layout = wls_layout(n)
            self._ws_index = {"max_iterations": L.max_it}
            self._ws_state = L.state
            ws = np.zeros(L.size)
            ws[L.lo : L.lo + n], ws[L.hi : L.hi + n], ws[L.ntol] = self._lo, self._hi, -self.multiplier_tolerance
            ws[L.max_it] = self.max_iterations
            self._ws = ws
            self._kernel_table = self._cache.table
        self.reset()
        if k is not None:  # warm-up (load / first call), untimed
            k.wls(self._kernel_table, self._cold_ws(), np.zeros(6), np.empty(n))
            if "t200" in problem.thruster_models:  # T200 steps come with bounds: their maps now, untimed
                self._cache.general_table()

    def _cold_ws(self) -> np.ndarray:
        """A copy of the kernel workspace in the cold state (after reset())."""
        ws = self._ws.copy()
        L, n = self._layout, self.n
        ws[L.f : L.f + n] = np.clip(np.zeros(n), self._lo, self._hi)
        ws[L.code] = 0.0
        return ws

    def reset(self) -> None:
        """Forget the warm start: empty working set, start point clip(0) into the box."""
        n = self.n
        self._mask = np.zeros(2 * n, dtype=bool)  # [at lower | at upper]
        self._f = np.clip(np.zeros(n), self._lo, self._hi)
        self._key = self._mask.tobytes()
        self._R = self._cache.get(self._key, self._mask[:n], self._mask[n:])
        if self._kernel is not None:
            L = self._layout
            self._ws[L.f : L.f + n] = self._f
            self._ws[L.code] = 0.0

    def _set_working_set(self) -> None:
        n = self.n
        self._key = self._mask.tobytes()
        self._R = self._cache.get(self._key, self._mask[:n], self._mask[n:])

    def _solve_numpy(self, tau: np.ndarray) -> Allocation:
        """The numpy implementation of the method (lazily built maps; any n)."""
        if not self.warm_start:
            self.reset()
        n = self.n
        tau1, bad, thr = self._tau1, self._bad, self._thr
        out = self._outs[self._which]  # self._f may be a view of the other one
        tau1[:6] = tau
        for it in range(1, self.max_iterations + 1):
            np.dot(self._R, tau1, out=out)
            np.less(out, thr, out=bad)
            if bad.tobytes() == self._clean:
                self._f = out[:n]  # warm-start point, kept until next solve
                self._which ^= 1
                return Allocation(out[:n].copy(), it, "solved")
            if bad[: 2 * n].tobytes() != self._clean2:
                self._step_to_bound(out[:n], bad)
            else:  # candidate feasible, some multiplier < 0
                self._f = out[:n].copy()
                j = int(out[2 * n :].argmin())
                self._mask[j] = False
                self._mask[n + j] = False
                self._set_working_set()
        return Allocation(np.clip(self._f, self._lo, self._hi), self.max_iterations, "max_iterations")

    def _solve_bounded(self, tau: np.ndarray, bounds: StepBounds | None) -> Allocation:
        """A step with its own bounds (or, bounds None, the first step back in the box): the warm
        point is moved into them (held thrusters onto their bound values, the rest clipped), then
        the same method runs on the general maps at those values (kernel: compiled_tables.wls_bounds)."""
        lo, hi = (self._lo, self._hi) if bounds is None else step_bounds(bounds)
        self._bounded = bounds is not None
        if not self.warm_start:
            self.reset()
        n = self.n
        table = self._cache.general_table() if self._kernel is not None else None
        if table is not None:
            out = np.empty(n)
            try:
                it = self._kernels.wls_bounds(table, self._ws, tau, lo, hi, out)
            except TypeError:
                it = self._kernels.wls_bounds(table, self._ws, np.array(tau, dtype=float), lo, hi, out)
            return new_allocation(out, abs(it), SOLVED if it > 0 else MAX_ITERATIONS)
        m = self._mask
        f = np.clip(self._f, lo, hi)
        f[m[:n]], f[m[n:]] = lo[m[:n]], hi[m[n:]]
        self._f = f
        if bounds is None:
            self._set_working_set()
            return self._solve_numpy(tau)
        saved = self._lo, self._hi, self._thr
        cache = self._cache

        def set_working_set() -> None:  # the general map at this step's bound values
            mask = self._mask
            self._key = mask.tobytes()
            self._R = effective_map(cache.get_general(self._key, mask[:n], mask[n:]), bound_values(mask, lo, hi))

        self._lo, self._hi = lo, hi
        self._thr = np.concatenate([lo, -hi, np.full(n, -self.multiplier_tolerance)])
        self._set_working_set = set_working_set  # type: ignore[method-assign]
        try:
            set_working_set()
            return self._solve_numpy(tau)
        finally:
            del self._set_working_set
            self._lo, self._hi, self._thr = saved

    def _step_to_bound(self, fc: np.ndarray, bad: np.ndarray) -> None:
        """Move from the feasible f towards the infeasible candidate until a bound blocks."""
        n, f, lo, hi = self.n, self._f, self._lo, self._hi
        lower = bad[:n]
        upper = bad[n : 2 * n]
        alpha, j, j_upper = 2.0, -1, False
        for i_ in np.flatnonzero(lower | upper):
            i = int(i_)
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

    def lane_spec(self) -> lanes.LaneSpec | None:
        """This allocator as a compiled lane of sim.lockstep (allocators.lanes); None without a kernel."""
        return lanes.table_kernel_spec(self, lanes.WLS)


register(
    AllocatorSpec(
        name="wls",
        family="active-set",
        factory=WLSAllocator,
        backend=None,
        description="Härkegård active-set weighted least squares: exact solution of (6), "
        "warm-started from the previous working set",
        options=("max_iterations", "warm_start"),
    )
)
