"""Independent exact reference solution of problem (6) and optimality measures.

Problem (6):  min_f 1/2 f^T H f + w ||K f - tau||^2   s.t.  f_min <= f <= f_max,
written as bounded least squares  min 1/2 ||A f - b||^2,  A = [L^T; sqrt(2w) K],
b = [0; sqrt(2w) tau]  with H = L L^T (Cholesky), so that P = A^T A = H + 2w K^T K and the
gradient is g(f) = P f + q = A^T (A f - b),  q = -2w K^T tau.

The problem is strictly convex (H > 0), so its solution f* is unique and is characterised by
the KKT conditions; any point that satisfies them to rounding accuracy *is* f*.  The reference
therefore does not trust any single algorithm:

1. ``scipy.optimize.lsq_linear(method="bvls")`` (Stark-Parker bounded-variable least squares)
   on (A, b) with a tight tolerance;
2. exact polish: take the set of thrusters at their bounds from that result, solve the reduced
   *least-squares* problem  min ||A_F f_F - (b - A_B f_B)||  with ``numpy.linalg.lstsq`` (SVD,
   no normal equations), then check the KKT conditions; while they fail, put free thrusters that
   left the box on the bound they crossed, or release the bound thruster with the most
   wrong-signed multiplier, and solve again;
3. verify :func:`kkt_residual` <= ``KKT_ACCEPT``; if the polish did not get there (never seen),
   fall back to quadprog (Goldfarb-Idnani dual active set) followed by the same polish, and raise
   if even that fails.

This module is deliberately independent of ``wls`` / ``admm-box``: it shares no solving code
with them (other algorithm, other linear algebra: SVD least squares on A instead of Cholesky of
P_FF).  It is not registered as an allocator and it is never timed.

``reference_solutions`` solves a sequence of tau (a trajectory): it first tries the bound set
of the previous solution with the same exact reduced solve, polish and KKT verification, and
only runs bvls when that fails, so a whole run costs a few tens of microseconds per step.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear

from .base import AllocationProblem

__all__ = ["KKT_ACCEPT", "kkt_residual", "optimality", "reference_solutions", "solve_reference"]

KKT_ACCEPT = 1e-12        # accepted reference: scaled KKT residual at most this
_BOUND_TOL_REL = 1e-9     # a thruster within 1e-9 * (f_max - f_min) of a bound may be active


class _Reference:
    """Problem data in least-squares form plus a cache of reduced least-squares operators."""

    def __init__(self, problem: AllocationProblem) -> None:
        self.problem = problem
        n = problem.n
        self.n = n
        L = np.linalg.cholesky(np.asarray(problem.H))
        self.r = np.sqrt(2.0 * problem.tracking_weight)
        self.A = np.vstack([L.T, self.r * np.asarray(problem.K)])     # (n + 6, n)
        self.P = np.array(problem.P)
        self.P_norm = float(np.abs(self.P).sum(axis=1).max())
        self.G = -2.0 * problem.tracking_weight * np.asarray(problem.K).T  # q = G tau
        self.lo = np.array(problem.f_min)
        self.hi = np.array(problem.f_max)
        self.btol = _BOUND_TOL_REL * (self.hi - self.lo)
        self._ops: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def b(self, tau: np.ndarray) -> np.ndarray:
        return np.concatenate([np.zeros(self.n), self.r * tau])

    def gradient(self, tau: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
        """g = P f + q and the magnitude of the terms that make it up (for scaling)."""
        q = self.G @ tau
        g = self.P @ f + q
        scale = max(1.0, float(np.abs(q).max()), self.P_norm * float(np.abs(f).max()))
        return g, scale

    def kkt(self, tau: np.ndarray, f: np.ndarray) -> float:
        lo, hi = self.lo, self.hi
        violation = float(max(0.0, np.max(lo - f), np.max(f - hi)))
        g, scale = self.gradient(tau, f)
        r = np.abs(g)
        r = np.where(f - lo <= self.btol, np.maximum(0.0, -g), r)
        r = np.where(hi - f <= self.btol, np.maximum(0.0, g), r)
        return max(violation, float(r.max()) / scale)

    def bound_sets(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return f - self.lo <= self.btol, self.hi - f <= self.btol

    def reduced(self, tau: np.ndarray, at_lo: np.ndarray, at_hi: np.ndarray) -> np.ndarray:
        """min ||A f - b|| over the free thrusters, the others at their bounds (SVD pinv of A_F,
        cached per bound set, plus one step of iterative refinement)."""
        key = at_lo.tobytes() + at_hi.tobytes()
        op = self._ops.get(key)
        if op is None:
            free = np.flatnonzero(~(at_lo | at_hi))
            op = (free, np.linalg.pinv(self.A[:, free]), self.A[:, free])
            self._ops[key] = op
        free, A_pinv, _ = op
        f = np.where(at_lo, self.lo, np.where(at_hi, self.hi, 0.0))
        if free.size:
            b = self.b(tau)
            f[free] = A_pinv @ (b - self.A @ f)            # f is zero on the free entries
            f[free] += A_pinv @ (b - self.A @ f)           # refinement
        return f

    def polish(self, tau: np.ndarray, at_lo: np.ndarray, at_hi: np.ndarray,
               max_rounds: int = 60) -> np.ndarray | None:
        """Exact solution for a guessed bound set, repaired until the KKT conditions hold (to
        KKT_ACCEPT, same scaling as :func:`kkt_residual`); None if it gives up."""
        lo, hi = self.lo, self.hi
        at_lo = at_lo.copy()
        at_hi = at_hi & ~at_lo
        for _ in range(max_rounds):
            f = self.reduced(tau, at_lo, at_hi)
            held = at_lo | at_hi
            below = f < lo
            above = f > hi
            if below.any() or above.any():   # only free thrusters can be outside
                # hold the single worst offender (relative to its box) at the bound it crossed
                excess = np.where(below, lo - f, np.where(above, f - hi, -np.inf)) / (hi - lo)
                i = int(np.argmax(excess))
                if below[i]:
                    at_lo[i] = True
                else:
                    at_hi[i] = True
                continue
            g, scale = self.gradient(tau, f)
            wrong = np.where(at_lo, -g, np.where(at_hi, g, -np.inf))   # > 0: wrong sign
            i = int(np.argmax(wrong))
            if wrong[i] > KKT_ACCEPT * scale:
                at_lo[i] = False
                at_hi[i] = False
                continue
            if np.abs(np.where(held, 0.0, g)).max() <= KKT_ACCEPT * scale:   # stationarity
                return f
            return None
        return None

    def solve(self, tau: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        """f* for one tau, certified by the KKT conditions; ``guess`` (a nearby solution, in
        the box) seeds the bound set if given, else bvls, else quadprog."""
        lo, hi = self.lo, self.hi
        if guess is not None:
            f = self.polish(tau, *self.bound_sets(guess))
            if f is not None:
                return f
        for method in ("bvls", "quadprog"):
            if method == "bvls":
                start = lsq_linear(self.A, self.b(tau), bounds=(lo, hi), method="bvls",
                                   tol=1e-14, lsq_solver="exact").x
            else:
                start = _quadprog(self.problem, tau)
            f = self.polish(tau, *self.bound_sets(np.clip(start, lo, hi)))
            if f is not None and self.kkt(tau, f) <= KKT_ACCEPT:
                return f
        raise RuntimeError(f"reference solver could not certify a solution of (6) for tau={tau!r}")


def kkt_residual(problem: AllocationProblem, tau: np.ndarray, f: np.ndarray) -> float:
    """Scaled KKT residual of f for problem (6); 0 at the exact solution (up to rounding).

    With g = P f + q and s = max(1, ||q||_inf, ||P||_inf ||f||_inf) (the size of the terms
    that cancel in g), the result is the largest of

    - bound violation  max(f_min - f, f - f_max, 0)  in newtons, absolute;
    - |g_i| / s for free thrusters (stationarity);
    - max(0, -g_i) / s at a lower bound and max(0, g_i) / s at an upper bound (wrong-signed
      multiplier), where "at a bound" means within 1e-9 * (f_max - f_min) of it; such a thruster
      may also be read as free, so only the sign condition is charged.

    The gradient part is relative because g is a difference of terms of size ~1e5-1e6 for the
    BlueROV2 problem with w = 1000: an absolute threshold below ~1e-10 would be below the
    rounding error of evaluating g itself.
    """
    return _Reference(problem).kkt(np.asarray(tau, dtype=float), np.asarray(f, dtype=float))


def _quadprog(problem: AllocationProblem, tau: np.ndarray) -> np.ndarray:
    import quadprog  # a hard dependency of allocbench; imported only on this fallback path

    n = problem.n
    C = np.hstack([np.eye(n), -np.eye(n)])
    lim = np.concatenate([problem.f_min, -problem.f_max])
    return np.asarray(quadprog.solve_qp(np.array(problem.P), -problem.q(tau), C, lim, 0)[0])


def solve_reference(problem: AllocationProblem, tau: np.ndarray) -> np.ndarray:
    """The exact solution f* of (6) for one tau (verified: kkt_residual <= KKT_ACCEPT)."""
    tau = np.asarray(tau, dtype=float)
    if tau.shape != (6,):
        raise ValueError(f"tau must have shape (6,), got {tau.shape}")
    return _Reference(problem).solve(tau)


def reference_solutions(problem: AllocationProblem, taus: np.ndarray) -> np.ndarray:
    """f* for every row of taus (N, 6) -> (N, n).

    Each step first tries the bound set of the previous step's solution (exact reduced solve,
    repaired by the polish loop, KKT-verified) and only then bvls / quadprog, so a smooth
    trajectory costs one cached least-squares operator application per step."""
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    if taus.ndim != 2 or taus.shape[1] != 6:
        raise ValueError(f"taus must have shape (N, 6), got {taus.shape}")
    ref = _Reference(problem)
    out = np.empty((taus.shape[0], problem.n))
    prev: np.ndarray | None = None
    for k, tau in enumerate(taus):
        prev = ref.solve(tau, guess=prev)
        out[k] = prev
    return out


def optimality(problem: AllocationProblem, taus: np.ndarray, thrusts: np.ndarray,
               reference: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-step optimality of an allocator's thrusts against the exact reference of (6).

    Returns ``cost_gap_rel`` (N,) = (J(f) - J(f*)) / max(1, |J(f*)|) with J the objective of
    (6), and ``thrust_error`` (N,) = max_i |f_i - f*_i| in newtons.  ``reference`` (N, n) may be
    passed to reuse solutions already computed with :func:`reference_solutions`.
    """
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    F = np.atleast_2d(np.asarray(thrusts, dtype=float))
    if F.shape != (taus.shape[0], problem.n):
        raise ValueError(f"thrusts must have shape ({taus.shape[0]}, {problem.n}), got {F.shape}")
    ref = reference_solutions(problem, taus) if reference is None else np.asarray(reference, float)

    def cost(X: np.ndarray) -> np.ndarray:
        R = X @ problem.K.T - taus
        return 0.5 * np.einsum("ij,jk,ik->i", X, problem.H, X) \
            + problem.tracking_weight * np.einsum("ij,ij->i", R, R)

    J, J_star = cost(F), cost(ref)
    return {
        "cost_gap_rel": (J - J_star) / np.maximum(1.0, np.abs(J_star)),
        "thrust_error": np.abs(F - ref).max(axis=1),
    }
