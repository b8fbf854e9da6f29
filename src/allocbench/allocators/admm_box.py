"""``admm-box``: ADMM on problem (6) that splits only the box (the fix of ``admm``'s wind-up).

Solves problem (6) itself: min 1/2 f^T P f + q^T f, P = H + 2w K^T K, q = -2w K^T tau, split as
x = z, z in the box (OSQP-style, scaled dual u):

    x^{k+1} = (P + rho I)^-1 (rho (z^k - u^k) - q)          (inverse precomputed once)
    x_r     = alpha x^{k+1} + (1 - alpha) z^k                (over-relaxation, alpha = 1.6)
    z^{k+1} = clip(x_r + u^k),    u^{k+1} = u^k + x_r - z^{k+1}

Differences from ``admm`` and why: the wrench equation is *not* dualised -- it stays inside
the quadratic cost of (6) where the x-update handles it exactly -- so every tau, attainable or
not, gives a well-posed problem with a unique solution to which ADMM converges (P > 0, one
convex constraint set); no multiplier winds up on unattainable demands, and the limit is the
solution of (6), the problem the paper states, rather than of (5).

Choices (documented, measured on the BlueROV2 Heavy problem, H = I, w = 1000, whose P has
eigenvalues 1 ... 8e3 because the 2-dimensional null space of K is penalised only by H):

- ``rho`` = sqrt(lambda_min(P) lambda_max(P)) by default ("auto", ~89 here), the classical
  optimal step for the unconstrained part.  Plain ADMM still needs ~400-1000 iterations for 1e-6
  at this conditioning; a residual-balancing adaptive rho was tried and made the tails worse.
- ``polish`` (default True, as OSQP's polishing): whenever the active set guessed from the
  iterate (v = x_r + u below f_min / above f_max) differs from the last one tried, the exact
  solution of (6) for that active set is evaluated (an affine map of tau per active set, built
  from the same precomputed maps as ``wls``) and accepted if it satisfies the KKT conditions of
  (6) within eps:
  free thrusters within eps of the box (then clipped), bound multipliers >= -eps.  The state is
  then set to the exact ADMM fixed point for that solution (z = f, u = -(P f + q)/rho), which
  is what the next control step warm-starts from.  ADMM identifies the active set long before
  it converges, so on a smooth trajectory this ends after 1 iteration most of the time (often
  even from a cold start) and returns the exact solution; the tolerance presets then only
  matter when polishing fails and the residual test ends the solve.  ``polish=False`` is the
  plain ADMM (hundreds of iterations per step at this conditioning).
- Termination by residuals: primal ||x^{k+1} - z^{k+1}||_inf <= eps and dual
  rho ||z^{k+1} - z^k||_inf <= eps, checked every ``check_interval`` iterations (default 10,
  like OSQP's check_termination) to keep the iteration cheap.  eps by preset: default 1e-6,
  low 1e-3, mid 1e-6, high 1e-9, or a float ``tolerance``.
- ``max_iterations`` (default 4000) -> status ``max_iterations`` with the last z (in the box).
- ``warm_start`` (default True): z and u carry over from the previous step.

``iterations`` counts ADMM iterations (polish attempts are not counted).

Per-step bounds (``solve(tau, bounds)``): the projection, the active-set guess and the polish's KKT
test use the step's [lo, hi]; the polish maps are the general ones of ``wls`` (bound values as
inputs) evaluated at the guessed set's values (kernel ``compiled_admm.admm_box_bounds``). z, u carry
over (z is projected every iteration, so nothing needs moving back into the box afterwards).

Implementation: ``solve`` runs the compiled kernel ``compiled_admm.admm_box`` (x-update as
rho M (z - u) + C tau, the polish maps of all 3^n working sets in one table indexed by the
ternary code of the guessed active set; needs n <= 8), ``_solve_numpy`` the numpy
implementation (folded matvec, lazily built polish maps; any n).  ``solve_batch`` solves
independent demands from the cold start in one compiled loop.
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
    bool_option,
    bound_values,
    compiled_kernels,
    effective_map,
    int_option,
    step_bounds,
    ternary_codes,
)
from .active_set import ActiveSetCache
from .admm import _positive, _spd_inverse, _tolerance
from .base import Allocation, AllocationProblem, AllocatorError, AllocatorSpec, StepBounds, new_allocation
from .layouts import admm_box_layout
from .registry import register

__all__ = ["BoxADMMAllocator"]

BOX_ADMM_PRESETS = {"default": 1e-6, "low": 1e-3, "mid": 1e-6, "high": 1e-9}


class BoxADMMAllocator(TableKernelSolve, lanes.SolveLanes):
    """``admm-box``: ADMM on problem (6) splitting only the box (see the module docstring)."""

    name: ClassVar[str] = "admm-box"
    _batch_kernel: ClassVar[str] = "admm_box_batch"
    eps = Mirrored()
    max_iterations = Mirrored()
    check_interval = Mirrored()
    polish = Mirrored()
    _general_polish: np.ndarray | None

    def __init__(
        self,
        problem: AllocationProblem,
        tolerance: str | float = "default",
        rho: float | str = "auto",
        alpha: float = 1.6,
        max_iterations: int = 4000,
        warm_start: bool = True,
        polish: bool = True,
        check_interval: int = 10,
    ) -> None:
        self.problem = problem
        self._options = {
            "tolerance": tolerance,
            "rho": rho,
            "alpha": alpha,
            "max_iterations": max_iterations,
            "warm_start": warm_start,
            "polish": polish,
            "check_interval": check_interval,
        }
        preset, value = _tolerance(self.name, tolerance)
        self.tolerance = tolerance
        self.eps = BOX_ADMM_PRESETS[preset] if preset is not None else value
        self.max_iterations = int_option(self.name, "max_iterations", max_iterations)
        self.warm_start = bool_option(self.name, "warm_start", warm_start)
        self.polish = bool_option(self.name, "polish", polish)
        self.check_interval = int_option(self.name, "check_interval", check_interval)
        self._bounded = False  # an instance attribute: read on every solve (faster than the class's)
        alpha = _positive(self.name, "alpha", alpha)
        if not alpha < 2.0:
            raise AllocatorError(f"allocator {self.name!r}: alpha must be in (0, 2); got {alpha!r}")
        self.alpha = alpha

        n = problem.n
        self.n = n
        P = np.array(problem.P)
        if isinstance(rho, str):
            if rho != "auto":
                raise AllocatorError(f"allocator {self.name!r}: rho must be 'auto' or a positive number; got {rho!r}")
            ev = np.linalg.eigvalsh(P)
            rho = float(np.sqrt(ev[0] * ev[-1]))
        self.rho = _positive(self.name, "rho", rho)
        r = self.rho
        M = _spd_inverse(P + r * np.eye(n))  # (P + rho I)^-1, once
        C_tau = 2.0 * problem.tracking_weight * M @ np.array(problem.K).T  # -M q = C_tau tau
        self._build_iteration_matrix(M, C_tau)
        self._lo = np.array(problem.f_min)
        self._hi = np.array(problem.f_max)
        self._thr2 = np.concatenate([self._lo, -self._hi])  # [v; -v] < thr2: outside box
        self._buf = [np.zeros(2 * n + 1), np.zeros(2 * n + 1)]
        for b in self._buf:
            b[0] = 1.0
        self._Y = np.empty(3 * n)
        self._mask = np.zeros(2 * n, dtype=bool)
        self._tmp = np.empty(n)
        self._init_polish(problem, P)
        self._cur = 0
        # all polish maps by ternary code when every working set is precomputed (n <= 8)
        self._kernel_table = self._polish_table() if self._cache.table is not None else None
        # compiled path (compiled_admm.admm_box, needs the table), workspace laid out by layouts.admm_box_layout
        k = compiled_kernels() if self._kernel_table is not None else None
        self._kernel = None if k is None else k.admm_box
        self._kernels = k
        if k is not None:
            self._build_workspace(M, C_tau)
        self.reset()
        if k is not None:  # warm-up (first call), untimed
            k.admm_box(self._kernel_table, self._cold_ws(), np.zeros(6), np.empty(n))
            if "t200" in problem.thruster_models:  # T200 steps come with bounds: their maps now, untimed
                general = self._cache.general_table()
                assert general is not None
                self._general_polish = self._polish_table(general)

    def _init_polish(self, problem: AllocationProblem, P: np.ndarray) -> None:
        """The polish step's state: exact active-set maps of (6), KKT acceptance within eps."""
        n = self.n
        # exact active-set maps of (6), KKT acceptance within eps
        self._cache = ActiveSetCache(problem)
        self._polish_maps: dict[bytes, np.ndarray] = {}
        self._P = P
        self._G = -2.0 * problem.tracking_weight * np.array(problem.K).T
        scale = np.abs(P).sum(axis=1).max() * max(np.abs(self._lo).max(), np.abs(self._hi).max(), 1.0)
        tol_mult = max(self.eps, 1e-14 * scale)
        self._tol_mult = tol_mult
        # rows [f; u; -f; lambda] < [f_min - eps; -inf; -(f_max + eps); -tol]: KKT violated
        self._pthr = np.concatenate(
            [self._lo - self.eps, np.full(n, -np.inf), -(self._hi + self.eps), np.full(n, -tol_mult)]
        )
        self._general_polish = None  # general polish maps (per-step bounds), built on first use
        self._tau1 = np.zeros(7)
        self._tau1[6] = 1.0
        self._pout = np.empty(4 * n)
        self._pbad = np.zeros(4 * n, dtype=bool)
        self._clean4 = bytes(4 * n)

    def _build_iteration_matrix(self, M: np.ndarray, C_tau: np.ndarray) -> None:
        """The numpy path's one-matrix iteration: W maps X = [1 | z | u] to Y = [v; -v; x]; column 0 = _offset @ tau."""
        n, r, alpha = self.n, self.rho, self.alpha
        I = np.eye(n)
        # state X = [1 | z | u] -> Y = [v; -v; x],  v = x_r + u,  x_r = a x + (1 - a) z
        W = np.zeros((3 * n, 2 * n + 1), order="F")
        Wx_z, Wx_u = r * M, -r * M
        Wv_z, Wv_u = alpha * Wx_z + (1.0 - alpha) * I, alpha * Wx_u + I
        W[:n, 1 : n + 1], W[:n, n + 1 :] = Wv_z, Wv_u
        W[n : 2 * n, 1 : n + 1], W[n : 2 * n, n + 1 :] = -Wv_z, -Wv_u
        W[2 * n :, 1 : n + 1], W[2 * n :, n + 1 :] = Wx_z, Wx_u
        self._W = W
        self._W0 = W[:, 0]
        self._offset = np.ascontiguousarray(np.vstack([alpha * C_tau, -alpha * C_tau, C_tau]))

    def _build_workspace(self, M: np.ndarray, C_tau: np.ndarray) -> None:
        """The compiled kernel's workspace (layouts.admm_box_layout): options, M, C_tau, box, polish thresholds."""
        L = admm_box_layout(self.n)
        self._ws_index = {"eps": L.eps, "max_iterations": L.max_it, "check_interval": L.check, "polish": L.polish}
        self._ws_state = L.state
        ws = np.zeros(L.size)
        ws[[L.rho, L.alpha, L.eps, L.max_it, L.check, L.polish]] = [
            self.rho,
            self.alpha,
            self.eps,
            self.max_iterations,
            self.check_interval,
            float(self.polish),
        ]
        for at, X in ((L.m, M), (L.c, C_tau), (L.lo, self._lo), (L.hi, self._hi), (L.pthr, self._pthr)):
            ws[at : at + X.size] = X.ravel()
        self._ws = ws

    def _polish_table(self, T: np.ndarray | None = None) -> np.ndarray:
        """(3^n, 4n, 7): the polish map of every working set, rows [f; u; -f; lambda]; from the
        cache's table T (3^n, 3n, 7) = [f; -f; lambda], or from its general table (3^n, 3n, 6 + n)
        -> general polish maps (3^n, 4n, 6 + n)."""
        n = self.n
        T = self._cache.table if T is None else T  # [f; -f; lambda]
        assert T is not None  # called only when the cache has its table
        E = T[:, :n]
        grad = np.einsum("ij,mjk->mik", self._P, E)
        grad[:, :, :6] += self._G
        u = -grad / self.rho
        codes = np.arange(T.shape[0])
        free = (codes[:, None] // 3 ** np.arange(n)) % 3 == 0  # (3^n, n)
        u[free] = 0.0  # exactly 0 where free
        return np.ascontiguousarray(np.concatenate([E, u, T[:, n:]], axis=1))

    def _cold_ws(self) -> np.ndarray:
        ws = self._ws.copy()
        ws[self._ws_state :] = 0.0
        return ws

    def reset(self) -> None:
        """Cold start: z = u = 0."""
        for b in self._buf:
            b[1:] = 0.0
        if self._kernel is not None:
            self._ws[self._ws_state :] = 0.0

    def _solve_bounded(self, tau: np.ndarray, bounds: StepBounds | None) -> Allocation:
        """The same ADMM with the step's bounds in the projection, the active-set guess and the
        polish test (kernel compiled_admm.admm_box_bounds on the general polish maps at the guessed
        set's bound values); the warm state z, u carries over (z is projected at every iteration)."""
        assert bounds is not None  # _bounded stays False: the next step without bounds is the box's
        lo, hi = step_bounds(bounds)
        n, eps = self.n, self.eps
        if self._kernel is not None:
            if not self.warm_start:
                self.reset()
            if self._general_polish is None:
                general = self._cache.general_table()
                assert general is not None  # the kernel exists only with the precomputed table
                self._general_polish = self._polish_table(general)
            out = np.empty(n)
            kernel, table = self._kernels.admm_box_bounds, self._general_polish
            try:
                it = kernel(table, self._ws, tau, lo, hi, out)
            except TypeError:
                it = kernel(table, self._ws, np.array(tau, dtype=float), lo, hi, out)
            return new_allocation(out, abs(it), SOLVED if it > 0 else MAX_ITERATIONS)
        pthr = np.concatenate([lo - eps, np.full(n, -np.inf), -(hi + eps), np.full(n, -self._tol_mult)])
        saved = self._lo, self._hi, self._thr2, self._pthr
        self._lo, self._hi, self._thr2, self._pthr = lo, hi, np.concatenate([lo, -hi]), pthr
        self._polish_map = lambda key: effective_map(self._general_polish_map(), bound_values(self._mask, lo, hi))  # type: ignore[method-assign]
        try:
            return self._solve_numpy(tau)
        finally:
            del self._polish_map
            self._lo, self._hi, self._thr2, self._pthr = saved

    def _general_polish_map(self) -> np.ndarray:
        """The general polish map (4n, 6 + n) of the active set in self._mask."""
        n, m = self.n, self._mask
        R = self._cache.get_general(m.tobytes(), m[:n], m[n:])  # [f; -f; lambda] at [tau; b]
        E = R[:n]
        grad = self._P @ E
        grad[:, :6] += self._G
        u = -grad / self.rho
        u[~(m[:n] | m[n:])] = 0.0
        return np.vstack([E, u, R[n:]])

    def _polish_map(self, key: bytes) -> np.ndarray:
        """[f; u; -f; lambda] = map @ [tau; 1] for the active set in self._mask (cached)."""
        if self._kernel_table is not None:
            return self._kernel_table[int(ternary_codes(self._mask))]
        M = self._polish_maps.get(key)
        if M is None:
            n, m = self.n, self._mask
            R = self._cache.get(key, m[:n], m[n:])  # [f; -f; lambda]
            E = R[:n]
            grad = self._P @ E
            grad[:, :6] += self._G
            u = -grad / self.rho  # u = -(P f + q) / rho
            u[~(m[:n] | m[n:])] = 0.0  # exactly 0 where free
            M = np.ascontiguousarray(np.vstack([E, u, R[n:]]))
            if len(self._polish_maps) < 20000:
                self._polish_maps[key] = M
        return M

    def _try_polish(self, key: bytes, state: np.ndarray) -> bool:
        """Exact solution of (6) for the guessed active set; True (and state set) if KKT hold."""
        n = self.n
        out = self._pout
        np.dot(self._polish_map(key), self._tau1, out=out)
        np.less(out, self._pthr, out=self._pbad)
        if self._pbad.tobytes() != self._clean4:
            return False
        z = state[1 : n + 1]
        np.maximum(out[:n], self._lo, out=z)  # within eps of the box: clip
        np.minimum(z, self._hi, out=z)
        state[n + 1 :] = out[n : 2 * n]  # the ADMM fixed point's scaled dual
        return True

    def _solve_numpy(self, tau: np.ndarray) -> Allocation:
        """The numpy implementation (any n; polish maps built lazily when n > 8)."""
        if not self.warm_start:
            self.reset()
        n = self.n
        np.dot(self._offset, tau, out=self._W0)
        self._tau1[:6] = tau
        W, Y, lo, hi, mask, tmp, thr2, buf = (
            self._W,
            self._Y,
            self._lo,
            self._hi,
            self._mask,
            self._tmp,
            self._thr2,
            self._buf,
        )
        v, vv, x = Y[:n], Y[: 2 * n], Y[2 * n :]
        eps, rho, check, polish = self.eps, self.rho, self.check_interval, self.polish
        last_key = None
        cur = self._cur
        status = "max_iterations"
        k = 0
        for k in range(1, self.max_iterations + 1):
            X = buf[cur]
            cur ^= 1
            B = buf[cur]
            np.dot(W, X, out=Y)  # [v; -v; x]
            if polish:
                np.less(vv, thr2, out=mask)  # active set guessed from v
                key = mask.tobytes()
                if key != last_key:
                    last_key = key
                    if self._try_polish(key, B):
                        status = "solved"
                        break
            z = B[1 : n + 1]
            np.maximum(v, lo, out=z)  # z' = clip(v)
            np.minimum(z, hi, out=z)
            np.subtract(v, z, out=B[n + 1 :])  # u' = v - z'
            if k % check == 0:
                np.subtract(x, z, out=tmp)
                np.abs(tmp, out=tmp)
                if tmp[tmp.argmax()] <= eps:
                    np.subtract(z, X[1 : n + 1], out=tmp)
                    np.abs(tmp, out=tmp)
                    if rho * tmp[tmp.argmax()] <= eps:
                        status = "solved"
                        break
        self._cur = cur
        return Allocation(buf[cur][1 : n + 1].copy(), k, status)

    def lane_spec(self) -> lanes.LaneSpec | None:
        """This allocator as a compiled lane of sim.lockstep (allocators.lanes); None without a kernel."""
        return lanes.table_kernel_spec(self, lanes.ADMM_BOX)


register(
    AllocatorSpec(
        name="admm-box",
        family="admm",
        factory=BoxADMMAllocator,
        backend=None,
        description="ADMM splitting only the box: solves (6) for any tau (rho = sqrt(l_min l_max), "
        "alpha = 1.6, active-set polish, warm-started)",
        options=("rho", "alpha", "max_iterations", "warm_start", "polish", "check_interval"),
    )
)
