"""``admm``: the paper's ADMM, eqs. (7)-(11), exactly as written (``admm-box``, the fix, is in admm_box.py).

With c = 2w + rho1 and the constant matrix  Q = H + c K^T K + rho2 I  (factorised once in the
constructor by Cholesky; its inverse is applied as a precomputed matrix):

    q^k      = c K^T tau + K^T lambda^k - mu^k + rho2 s^k                    (9)
    f^{k+1}  = Q^-1 q^k                                                       (8)
    s^{k+1}  = clip(f^{k+1} + mu^k / rho2, f_min, f_max)                      (10)
    lambda^{k+1} = lambda^k + rho1 (tau - K f^{k+1})                          (11)
    mu^{k+1}     = mu^k + rho2 (f^{k+1} - s^{k+1})                            (11)

stopping when ||f^{k+1} - f^k||_2 <= step_tolerance * ||f^k||_2 (the paper's "<", with "<="
only so that an all-zero iterate, tau = 0 from a cold start, counts as converged) or after
``max_iterations``.  The applied thrust is s (always inside the box).  Warm start (default):
(f, s, lambda, mu) carry over from the previous control step; cold start / ``reset()``: all
zero.

What it converges to.  These are the iterations of two-block ADMM for

    min  1/2 f^T H f + w ||K f - tau||^2 + I_box(s)   s.t.  K f = tau  (multiplier lambda),
                                                           f = s      (multiplier mu),

with the penalty rho1 on the first constraint and rho2 on the second.  At a fixed point
lambda is stationary, so K f = tau; mu is stationary, so f = s; the f-update then reads
H f = K^T lambda - mu, and s = clip(s + mu/rho2) puts mu in the normal cone of the box at s.
Those are exactly the KKT conditions of the paper's problem (5) (hard equality, minimum
energy), not of (6): on the equality-feasible set the w-term vanishes, so w (and rho1) only
shape the path, not the limit.  Hence:

- tau attainable (some f in the box has K f = tau): the iteration converges to the solution of
  (5), but slowly -- the K-directions are corrected by lambda at a rate of about
  rho1 / (2w + rho1) per iteration (~5e-4 for w = 1000, rho1 = 1): ~2e4 iterations give
  ~1e-5 N, ~4e4 give ~1e-10 N (BlueROV2, tested).  Early iterates are instead close to the
  solution of (6) (with w + rho1/2): with lambda ~ 0 the f-update is the x-update of an ADMM
  on (6).  The relative-step test fires on the slow lambda mode long before convergence, so
  the paper's setting returns "(6)-ish plus a small integral correction": e.g. ``solved``
  after 4 iterations, 7e-4 N from the solution of (6) and 0.17 N from its own fixed point (5)
  (for w = 1000 the two differ by ~0.2 N).  With warm start lambda keeps integrating
  tau - K f across control steps.
- tau unattainable: (5) is infeasible and there is no fixed point.  Numerically s converges to
  a minimiser over the box of (K s - tau)^T (I/rho1 + K K^T/rho2)^-1 (K s - tau) -- the
  weighted minimal-displacement problem of ADMM on an infeasible problem, independent of H and
  w and in general not the solution of (6) -- while f -> f_inf, lambda and mu grow linearly
  without bound (lambda^{k+1} - lambda^k -> rho1 (tau - K f_inf)).  The relative-step test can
  still fire once ||f|| is large and f has settled (observed after ~1200 iterations), i.e. it
  may report ``solved`` on a diverging iteration, and with warm start the wound-up multipliers
  are carried into the next control steps.  This is the method as published; ``admm-box``
  (admm_box.py) is the fix.

Implementation: with v^k = f^k + mu^{k-1}/rho2 (the point projected in (10)), mu^k =
rho2 (v^k - s^k) and the whole update is one affine map of the state [1, s, lambda, v, f]
followed by a clip, which is how the numpy implementation (``_solve_numpy``) evaluates it
(one matvec, a clip and two norms per iteration).  ``solve`` runs the compiled kernel
``compiled_admm.admm_paper`` instead: the same iteration on [s, lambda, v, f] written out as
f' = A tau + Q^-1 (2 rho2 s - rho2 v + K^T lambda) (about 160 multiply-adds per iteration for
n = 8 instead of the 930 of the folded matvec), agreeing with the numpy implementation to
rounding (tests/test_allocator_kernels.py).  :func:`paper_admm_literal` is the literal
transcription of (7)-(11) used by the tests to check that they agree with the paper.
``solve_batch`` solves independent demands from the cold start, 32 at a time in vector lanes
(``compiled_admm_lanes.admm_paper_lanes``): the same iteration with u = K^T lambda carried instead of lambda
(two n x n products per iteration sharing one pass, the cold first iteration done in closed form),
so its answers equal ``reset(); solve(tau)`` to rounding, with the same iteration counts.

Options: ``rho1`` (1.0), ``rho2`` (5.0), ``max_iterations``, ``warm_start`` (True) and
``tolerance``: either a preset name or a float, which is then the relative step tolerance
(the scenario format writes ``[allocation.options.admm] tolerance = 1e-4``).  Presets:

    preset    step tolerance   max_iterations
    default   1e-4             20        (the paper)
    low       1e-3             20
    mid       1e-6             2000
    high      1e-9             20000

A float tolerance keeps max_iterations = 20 unless given; an explicit ``max_iterations``
always wins.  Status: ``solved`` when the step test fired, else ``max_iterations``.

Per-step bounds (``solve(tau, bounds)``): the projection (10) clips to the step's [lo, hi]
instead of the box (kernel ``compiled_admm.admm_paper_bounds``), so the applied
s lies in them; the warm-start state carries over unchanged (lambda and mu keep integrating
whatever the bounds were). A collapsed thruster (lo == hi) has s = lo.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, cast

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from . import lanes
from ._common import (
    MAX_ITERATIONS,
    SOLVED,
    Mirrored,
    as_taus,
    batch_by_calls,
    batch_status,
    bool_option,
    compiled_kernels,
    int_option,
    retry_float,
    split_rows,
    step_bounds,
)
from .base import (
    TOLERANCE_PRESETS,
    Allocation,
    AllocationProblem,
    AllocatorError,
    AllocatorSpec,
    StepBounds,
    new_allocation,
)
from .layouts import admm_lanes_layout, admm_paper_layout
from .registry import register

__all__ = ["ADMMAllocator", "paper_admm_literal"]

_empty = np.empty

ADMM_PRESETS = {"default": (1e-4, 20), "low": (1e-3, 20), "mid": (1e-6, 2000), "high": (1e-9, 20000)}


def _positive(name: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise AllocatorError(f"allocator {name!r}: {key} must be a positive number; got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise AllocatorError(f"allocator {name!r}: {key} must be finite and > 0; got {value!r}")
    return value


def _tolerance(name: str, tolerance: Any) -> tuple[str | None, float | None]:
    """(preset, None) for a preset name, (None, value) for a positive float."""
    if isinstance(tolerance, str):
        if tolerance not in TOLERANCE_PRESETS:
            raise AllocatorError(
                f"allocator {name!r}: unknown tolerance preset {tolerance!r}; expected one of "
                f"{', '.join(TOLERANCE_PRESETS)} or a positive number"
            )
        return tolerance, None
    return None, _positive(name, "tolerance", tolerance)


def _spd_inverse(M: np.ndarray) -> np.ndarray:
    factor = cho_factor(M, lower=True)  # raises LinAlgError if M is not SPD
    return cho_solve(factor, np.eye(M.shape[0]))


def paper_admm_literal(
    problem: AllocationProblem,
    tau: np.ndarray,
    rho1: float = 1.0,
    rho2: float = 5.0,
    step_tolerance: float = 1e-4,
    max_iterations: int = 20,
    state: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """Literal transcription of eqs. (7)-(11) (slow; for tests and documentation).

    state = (f, s, lambda, mu) to start from (zeros if None).  Returns
    (f, s, lambda, mu, iterations, converged).
    """
    K, H, w = np.asarray(problem.K), np.asarray(problem.H), problem.tracking_weight
    n = problem.n
    tau = np.asarray(tau, dtype=float)
    Q = H + (2 * w + rho1) * K.T @ K + rho2 * np.eye(n)
    if state is None:
        f, s, lam, mu = np.zeros(n), np.zeros(n), np.zeros(6), np.zeros(n)
    else:
        f, s, lam, mu = (np.array(x, dtype=float) for x in state)
    for k in range(1, max_iterations + 1):
        q = (2 * w + rho1) * K.T @ tau + K.T @ lam - mu + rho2 * s
        f_new = np.linalg.solve(Q, q)
        s = np.clip(f_new + mu / rho2, problem.f_min, problem.f_max)
        lam = lam + rho1 * (tau - K @ f_new)
        mu = mu + rho2 * (f_new - s)
        done = np.linalg.norm(f_new - f) <= step_tolerance * np.linalg.norm(f)
        f = f_new
        if done:
            return f, s, lam, mu, k, True
    return f, s, lam, mu, max_iterations, False


class ADMMAllocator(lanes.SolveLanes):
    """``admm``: the paper's ADMM, eqs. (7)-(11) exactly as written (see the module docstring)."""

    name: ClassVar[str] = "admm"
    step_tolerance = Mirrored()
    max_iterations = Mirrored()

    def __init__(
        self,
        problem: AllocationProblem,
        tolerance: str | float = "default",
        rho1: float = 1.0,
        rho2: float = 5.0,
        max_iterations: int | None = None,
        warm_start: bool = True,
    ) -> None:
        self.problem = problem
        self._options = {
            "tolerance": tolerance,
            "rho1": rho1,
            "rho2": rho2,
            "max_iterations": max_iterations,
            "warm_start": warm_start,
        }
        preset, value = _tolerance(self.name, tolerance)
        step_tol, max_it = ADMM_PRESETS[preset] if preset is not None else (cast(float, value), 20)  # value: no preset
        self.tolerance = tolerance
        self.step_tolerance = float(step_tol)
        self.max_iterations = (
            max_it if max_iterations is None else int_option(self.name, "max_iterations", max_iterations)
        )
        self.rho1 = _positive(self.name, "rho1", rho1)
        self.rho2 = _positive(self.name, "rho2", rho2)
        self.warm_start = bool_option(self.name, "warm_start", warm_start)

        n = problem.n
        self.n = n
        K, H, w = np.array(problem.K), np.array(problem.H), problem.tracking_weight
        r1, r2 = self.rho1, self.rho2
        c = 2.0 * w + r1
        Qi = _spd_inverse(H + c * K.T @ K + r2 * np.eye(n))  # Q^-1, once
        self._build_iteration_matrix(Qi, K, c)
        # two state buffers [1 | s | lambda | v | f | d], used alternately
        self._buf = [np.zeros(4 * n + 7), np.zeros(4 * n + 7)]
        for b in self._buf:
            b[0] = 1.0
        self._views = [self._make_views(b) for b in self._buf]
        self._lo = np.array(problem.f_min)
        self._hi = np.array(problem.f_max)
        self._cur = 0
        # compiled path (compiled_admm.admm_paper), workspace laid out by layouts.admm_paper_layout;
        # A = c Q^-1 K^T, so that f' = A tau + Q^-1 r
        k = compiled_kernels()
        self._kernel = None if k is None else k.admm_paper
        self._kernels = k
        if k is not None:
            L = self._layout = admm_paper_layout(n)
            self._ws_index = {"step_tolerance": L.tol, "max_iterations": L.max_it}
            self._ws_state = L.state
            A = c * Qi @ K.T  # f' = A tau + Q^-1 r (both kernels)
            ws = np.zeros(L.size)
            ws[L.rho1], ws[L.rho2], ws[L.tol], ws[L.max_it] = r1, r2, self.step_tolerance, self.max_iterations
            for at, X in ((L.qit, Qi.T), (L.k, K), (L.kt, K.T), (L.at, A.T), (L.lo, self._lo), (L.hi, self._hi)):
                ws[at : at + X.size] = X.ravel()
            self._ws = ws
            self._batch_ws = self._lanes_workspace(Qi, K, A)
        self.reset()
        if k is not None:  # warm-up (first call), untimed
            k.admm_paper(self._cold_ws(), np.zeros(6), np.empty(n))

    def _build_iteration_matrix(self, Qi: np.ndarray, K: np.ndarray, c: float) -> None:
        """The numpy path's one-matrix iteration: W maps X = [1, s, lambda, v, f] to
        Y = [lambda', v', f', d = f' - f]; its column 0 is _offset @ tau."""
        n, r1, r2 = self.n, self.rho1, self.rho2
        I = np.eye(n)
        Fs, Fl, Fv = 2.0 * r2 * Qi, Qi @ K.T, -r2 * Qi  # f' = a + Fs s + Fl lam + Fv v
        KFs, KFl, KFv = K @ Fs, K @ Fl, K @ Fv
        W = np.zeros((6 + 3 * n, 3 * n + 7), order="F")
        rows_lam, rows_v, rows_f, rows_d = (
            slice(0, 6),
            slice(6, 6 + n),
            slice(6 + n, 6 + 2 * n),
            slice(6 + 2 * n, 6 + 3 * n),
        )
        cs, cl, cv, cf = (slice(1, 1 + n), slice(1 + n, 7 + n), slice(7 + n, 7 + 2 * n), slice(7 + 2 * n, 7 + 3 * n))
        W[rows_lam, cs], W[rows_lam, cl], W[rows_lam, cv] = -r1 * KFs, np.eye(6) - r1 * KFl, -r1 * KFv
        W[rows_v, cs], W[rows_v, cl], W[rows_v, cv] = Fs - I, Fl, Fv + I
        W[rows_f, cs], W[rows_f, cl], W[rows_f, cv] = Fs, Fl, Fv
        W[rows_d, cs], W[rows_d, cl], W[rows_d, cv], W[rows_d, cf] = Fs, Fl, Fv, -I
        a_tau = c * Fl  # a = c Q^-1 K^T tau
        self._offset = np.ascontiguousarray(
            np.vstack([r1 * (np.eye(6) - K @ a_tau), a_tau, a_tau, a_tau])
        )  # column 0 of W = this @ tau
        self._W = W
        self._W0 = W[:, 0]  # contiguous (F order)

    def _lanes_workspace(self, Qi: np.ndarray, K: np.ndarray, A: np.ndarray) -> np.ndarray:
        """Constants of compiled_admm_lanes.admm_paper_lanes (layouts.admm_lanes_layout): G = -rho1 K^T K Q^-1,
        E = rho1 K^T (I - K A), [A^T, E^T] zero-padded to a whole number of 8-column groups."""
        n, r1 = self.n, self.rho1
        L = admm_lanes_layout(n)
        AE = np.zeros((6, L.p))
        AE[:, :n] = A.T
        AE[:, n : 2 * n] = (r1 * K.T @ (np.eye(6) - K @ A)).T
        ws = np.zeros(L.size)
        ws[L.rho2], ws[L.tol], ws[L.max_it] = self.rho2, self.step_tolerance, self.max_iterations
        for at, X in ((L.qi, Qi), (L.g, -r1 * K.T @ K @ Qi), (L.ae, AE), (L.lo, self._lo), (L.hi, self._hi)):
            ws[at : at + X.size] = X.ravel()
        return ws

    def _cold_ws(self) -> np.ndarray:
        ws = self._ws.copy()
        ws[self._ws_state :] = 0.0
        return ws

    def _state_views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(s, lambda, v, f): views of the compiled kernel's state."""
        n, L, ws = self.n, self._layout, self._ws
        return ws[L.s : L.s + n], ws[L.lam : L.lam + 6], ws[L.v : L.v + n], ws[L.f : L.f + n]

    def _make_views(self, b: np.ndarray) -> tuple[np.ndarray, ...]:
        n = self.n
        return (
            b[: 3 * n + 7],  # input  X = [1, s, lambda, v, f]
            b[n + 1 :],  # output Y = [lambda, v, f, d]
            b[1 : n + 1],  # s
            b[n + 7 : 2 * n + 7],  # v
            b[2 * n + 7 :],
        )  # [f, d] for the norms

    def reset(self) -> None:
        """Cold start: f = s = lambda = mu = 0."""
        for b in self._buf:
            b[1:] = 0.0
        if self._kernel is not None:
            self._ws[self._ws_state :] = 0.0

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Current (f, s, lambda, mu) -- copies; for tests and diagnostics."""
        if self._kernel is not None:
            s, lam, v, f = self._state_views()
        else:
            n, b = self.n, self._buf[self._cur]
            s, lam, v, f = b[1 : n + 1], b[n + 1 : n + 7], b[n + 7 : 2 * n + 7], b[2 * n + 7 : 3 * n + 7]
        return f.copy(), s.copy(), lam.copy(), self.rho2 * (v - s)

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is not None:
            return self._solve_bounded(tau, bounds)
        kernel = self._kernel
        if kernel is None:
            return self._solve_numpy(tau)
        if not self.warm_start:
            self.reset()
        out = _empty(self.n)
        try:
            k = kernel(self._ws, tau, out)
        except TypeError:
            k = kernel(self._ws, retry_float(tau), out)
        if k > 0:
            return new_allocation(out, k, SOLVED)
        return new_allocation(out, -k, MAX_ITERATIONS)

    def _solve_bounded(self, tau: np.ndarray, bounds: StepBounds) -> Allocation:
        """The same iteration with the step's [lo, hi] in the projection (10) instead of the box:
        the kernel's copy of the bounds is swapped in for this call and the box written back."""
        lo, hi = step_bounds(bounds)
        if self._kernel is None:
            return self._solve_numpy(tau, lo, hi)
        if not self.warm_start:
            self.reset()
        out = _empty(self.n)
        try:
            k = self._kernels.admm_paper_bounds(self._ws, tau, lo, hi, out)
        except TypeError:
            k = self._kernels.admm_paper_bounds(self._ws, retry_float(tau), lo, hi, out)
        return new_allocation(out, abs(k), SOLVED if k > 0 else MAX_ITERATIONS)

    def solve_batch(self, taus: np.ndarray, threads: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Independent demands (N, 6), each from the cold start (f = s = lambda = mu = 0) ->
        thrust (N, n), iterations (N,), status (N,); the warm-start state is not touched."""
        taus = as_taus(taus)
        if self._kernel is None:
            return batch_by_calls(self, taus)
        F = np.empty((taus.shape[0], self.n))
        its = np.empty(taus.shape[0], dtype=np.int64)
        ws = self._batch_ws
        ws[1], ws[2] = self.step_tolerance, self.max_iterations  # as changed since construction
        k = self._kernels
        lanes = k.admm_paper_lanes8 if self.n == 8 else k.admm_paper_lanes
        split_rows(lambda i, j: lanes(ws, taus[i:j], F[i:j], its[i:j]), taus.shape[0], threads)
        return F, np.abs(its), batch_status(its)

    def _solve_numpy(self, tau: np.ndarray, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> Allocation:
        """The numpy implementation: the whole update as one affine map of the state (see the
        module docstring), one matvec, a clip and two norms per iteration; lo/hi: the step's
        bounds (None: the box)."""
        if not self.warm_start:
            self.reset()
        np.dot(self._offset, tau, out=self._W0)
        if lo is None or hi is None:
            lo, hi = self._lo, self._hi
        W, views, n = self._W, self._views, self.n
        tol = self.step_tolerance
        hypot = math.hypot
        cur = self._cur
        norm_f = hypot(*views[cur][4][:n].tolist())  # ||f^k||
        converged = False
        k = 0
        for k in range(1, self.max_iterations + 1):
            X = views[cur][0]
            cur ^= 1
            _, Y, s, v, fd = views[cur]
            np.dot(W, X, out=Y)  # lambda', v', f', f' - f
            np.maximum(v, lo, out=s)  # s' = clip(v')
            np.minimum(s, hi, out=s)
            fd_list = fd.tolist()
            if hypot(*fd_list[n:]) <= tol * norm_f:  # ||f' - f|| <= tol ||f||
                converged = True
                break
            norm_f = hypot(*fd_list[:n])
        self._cur = cur
        return Allocation(views[cur][2].copy(), k, "solved" if converged else "max_iterations")

    def lane_spec(self) -> lanes.LaneSpec | None:
        """This allocator as a compiled lane of sim.lockstep (allocators.lanes); None without a kernel."""
        return lanes.admm_spec(self)


register(
    AllocatorSpec(
        name="admm",
        family="admm",
        factory=ADMMAllocator,
        backend=None,
        description="the paper's ADMM, eqs. (7)-(11) as written (rho1 = 1, rho2 = 5, 1e-4 / 20 "
        "iterations), Q factorised once, warm-started",
        options=("rho1", "rho2", "max_iterations", "warm_start"),
    )
)
