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

``exact_solutions`` solves many tau at once (a trajectory or a random set) by
certify-then-fallback, vectorised over the steps:

a. a candidate bound set per step: that of a guess -- the allocator's own answer when
   :func:`optimality` is given it, otherwise the clipped unconstrained minimiser -P^-1 q;
b. the same exact reduced least-squares solve as step 2 (SVD pseudoinverse of A_F, one step of
   iterative refinement; the operator of each bound set is built once and applied to all steps
   that share the set), the same repair rules and the same KKT acceptance (to KKT_ACCEPT), as
   one vectorised pass per repair round;
c. steps still uncertified try the bound set of the previous step's certified solution (the
   trajectory neighbour), again vectorised;
d. whatever is left goes through the step-by-step path above (polish from the previous step's
   solution, then bvls, then quadprog).

A step is only ever accepted by the KKT certificate, which holds at one point only (f* is
unique), so where the candidate set came from -- an allocator under test, a neighbour, bvls --
cannot change the answer beyond rounding; the guess only decides how fast it is found.
``_exact_solutions_stepwise`` is the former step-by-step path, kept for comparison.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import cast

import numpy as np
from scipy.optimize import lsq_linear

from .base import AllocationProblem

Bound = np.ndarray | None  # per-step bounds: (n,) or (m, n); None = the problem's box
StepwiseBounds = tuple[np.ndarray, np.ndarray] | None  # (lo (N, n), hi (N, n)) of N steps; None = box

__all__ = ["KKT_ACCEPT", "kkt_residual", "kkt_residuals", "optimality", "exact_solutions", "solve_exact"]

KKT_ACCEPT = 1e-12  # accepted reference: scaled KKT residual at most this
_BOUND_TOL_REL = 1e-9  # a thruster within 1e-9 * (f_max - f_min) of a bound may be active
_MAX_OPS = 20000  # cached reduced operators per problem
_BATCH_ROUNDS = 60  # repair rounds of the vectorised pass (as the polish loop)
_NEIGHBOUR_PASSES = 3  # vectorised passes seeded by neighbouring steps before the stepwise path


class _ExactSolver:
    """Problem data in least-squares form plus a cache of reduced least-squares operators."""

    def __init__(self, problem: AllocationProblem) -> None:
        self.problem = problem
        n = problem.n
        self.n = n
        L = np.linalg.cholesky(np.asarray(problem.H))
        self.r = np.sqrt(2.0 * problem.tracking_weight)
        self.A = np.vstack([L.T, self.r * np.asarray(problem.K)])  # (n + 6, n)
        self.P = np.array(problem.P)
        self.P_norm = float(np.abs(self.P).sum(axis=1).max())
        self.G = -2.0 * problem.tracking_weight * np.asarray(problem.K).T  # q = G tau
        self.lo = np.array(problem.f_min)
        self.hi = np.array(problem.f_max)
        self.btol = _BOUND_TOL_REL * (self.hi - self.lo)
        self._ops: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

        self.pow3 = 3 ** np.arange(n, dtype=np.int64)
        self._full_ops: dict[int, np.ndarray] = {}  # code -> (n, n + 6) padded operator
        self.u_map = np.linalg.solve(self.P, -self.G)  # unconstrained minimiser = u_map @ tau

    def b(self, tau: np.ndarray) -> np.ndarray:
        return np.concatenate([np.zeros(self.n), self.r * tau])

    def gradient(self, tau: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
        """g = P f + q and the magnitude of the terms that make it up (for scaling)."""
        q = self.G @ tau
        g = self.P @ f + q
        scale = max(1.0, float(np.abs(q).max()), self.P_norm * float(np.abs(f).max()))
        return g, scale

    def kkt(self, tau: np.ndarray, f: np.ndarray, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> float:
        lo, hi = (self.lo, self.hi) if lo is None or hi is None else (lo, hi)
        violation = float(max(0.0, np.max(lo - f), np.max(f - hi)))
        g, scale = self.gradient(tau, f)
        r = np.abs(g)
        r = np.where(f - lo <= self.btol, np.maximum(0.0, -g), r)
        r = np.where(hi - f <= self.btol, np.maximum(0.0, g), r)
        if lo is not self.lo:
            r = np.where(hi - lo <= self.btol, 0.0, r)  # a collapsed thruster: any multiplier sign
        return max(violation, float(r.max()) / scale)

    def bound_sets(self, f: np.ndarray, lo: Bound = None, hi: Bound = None) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = (self.lo, self.hi) if lo is None or hi is None else (lo, hi)
        return f - lo <= self.btol, hi - f <= self.btol

    def reduced(
        self, tau: np.ndarray, at_lo: np.ndarray, at_hi: np.ndarray, lo: Bound = None, hi: Bound = None
    ) -> np.ndarray:
        """min ||A f - b|| over the free thrusters, the others at their bounds (SVD pinv of A_F,
        cached per bound set, plus one step of iterative refinement)."""
        key = at_lo.tobytes() + at_hi.tobytes()
        op = self._ops.get(key)
        if op is None:
            free = np.flatnonzero(~(at_lo | at_hi))
            op = (free, np.linalg.pinv(self.A[:, free]), self.A[:, free])
            if len(self._ops) < _MAX_OPS:
                self._ops[key] = op
        free, A_pinv, _ = op
        lo, hi = (self.lo, self.hi) if lo is None or hi is None else (lo, hi)
        f = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
        if free.size:
            b = self.b(tau)
            f[free] = A_pinv @ (b - self.A @ f)  # f is zero on the free entries
            f[free] += A_pinv @ (b - self.A @ f)  # refinement
        return f

    def polish(
        self,
        tau: np.ndarray,
        at_lo: np.ndarray,
        at_hi: np.ndarray,
        max_rounds: int = 60,
        lo: Bound = None,
        hi: Bound = None,
    ) -> np.ndarray | None:
        """Exact solution for a guessed bound set, repaired until the KKT conditions hold (to
        KKT_ACCEPT, same scaling as :func:`kkt_residual`); None if it gives up. ``lo``/``hi``
        (n,): the step's bounds (None: the box)."""
        lo, hi = (self.lo, self.hi) if lo is None or hi is None else (lo, hi)
        width = self.hi - self.lo  # of the box: a step's bounds may be collapsed
        at_lo = at_lo.copy()
        at_hi = at_hi & ~at_lo
        for _ in range(max_rounds):
            f = self.reduced(tau, at_lo, at_hi, lo, hi)
            held = at_lo | at_hi
            below = f < lo
            above = f > hi
            if below.any() or above.any():  # only free thrusters can be outside
                # hold the single worst offender (relative to its box) at the bound it crossed
                excess = np.where(below, lo - f, np.where(above, f - hi, -np.inf)) / width
                i = int(np.argmax(excess))
                if below[i]:
                    at_lo[i] = True
                else:
                    at_hi[i] = True
                continue
            g, scale = self.gradient(tau, f)
            wrong = np.where(at_lo, -g, np.where(at_hi, g, -np.inf))  # > 0: wrong sign
            i = int(np.argmax(wrong))
            if wrong[i] > KKT_ACCEPT * scale:
                at_lo[i] = False
                at_hi[i] = False
                continue
            if np.abs(np.where(held, 0.0, g)).max() <= KKT_ACCEPT * scale:  # stationarity
                return f
            return None
        return None

    # ------------------------------------------------------------------ vectorised over steps

    def _build_full_ops(self, codes: list[int]) -> dict[int, np.ndarray]:
        """The operator of ``reduced`` for each bound set in codes (ternary: digit 1 at f_min,
        2 at f_max), padded to (n, n + 6) with zero rows for the held thrusters; one stacked
        pseudoinverse per number of free thrusters (the same SVD applied to each matrix)."""
        n = self.n
        codes_arr = np.array(codes, dtype=np.int64)
        digits = (codes_arr[:, None] // self.pow3) % 3  # (m, n)
        nfree = (digits == 0).sum(axis=1)
        built: dict[int, np.ndarray] = {}
        for k in np.unique(nfree):
            sel = np.flatnonzero(nfree == k)
            ops = np.zeros((sel.size, n, n + 6))
            if k:
                free = np.nonzero(digits[sel] == 0)[1].reshape(sel.size, k)  # ascending
                A_F = np.swapaxes(self.A.T[free], 1, 2)  # (s, n + 6, k)
                ops[np.arange(sel.size)[:, None], free] = np.linalg.pinv(A_F)
            built.update(zip(codes_arr[sel].tolist(), ops))
        return built

    def reduced_batch(
        self, taus: np.ndarray, at_lo: np.ndarray, at_hi: np.ndarray, lo: Bound = None, hi: Bound = None
    ) -> np.ndarray:
        """``reduced`` for many steps at once (m, 6), bound sets (m, n) -> f (m, n); lo/hi (m, n)
        per step or (n,) (None: the box)."""
        codes = (at_lo.astype(np.int64) + 2 * at_hi.astype(np.int64)) @ self.pow3
        uniq, inv = np.unique(codes, return_inverse=True)
        uniq = uniq.tolist()
        cache = self._full_ops
        new = [c for c in uniq if c not in cache]
        built = self._build_full_ops(new) if new else {}
        for c in new:
            if len(cache) >= _MAX_OPS:
                break
            cache[c] = built[c]
        ops = np.stack([cache[c] if c in cache else built[c] for c in uniq])[inv]  # (m, n, n+6)
        lo, hi = (self.lo, self.hi) if lo is None or hi is None else (lo, hi)
        f = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
        b = np.zeros((taus.shape[0], self.n + 6))
        b[:, self.n :] = self.r * taus
        f = f + np.einsum("mij,mj->mi", ops, b - f @ self.A.T)
        f = f + np.einsum("mij,mj->mi", ops, b - f @ self.A.T)  # refinement
        return f

    def gradient_batch(self, taus: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``gradient`` for many steps: g (m, n) and scale (m,)."""
        q = taus @ self.G.T
        g = F @ self.P.T + q
        scale = np.maximum(np.maximum(1.0, np.abs(q).max(axis=1)), self.P_norm * np.abs(F).max(axis=1))
        return g, scale

    def kkt_batch(self, taus: np.ndarray, F: np.ndarray, lo: Bound = None, hi: Bound = None) -> np.ndarray:
        """``kkt`` for many steps (same definition, vectorised; lo/hi (m, n) per step or None)."""
        lo, hi = (self.lo, self.hi) if lo is None or hi is None else (lo, hi)
        violation = np.maximum(0.0, np.maximum((lo - F).max(axis=1), (F - hi).max(axis=1)))
        g, scale = self.gradient_batch(taus, F)
        r = np.abs(g)
        r = np.where(F - lo <= self.btol, np.maximum(0.0, -g), r)
        r = np.where(hi - F <= self.btol, np.maximum(0.0, g), r)
        if lo is not self.lo:
            r = np.where(hi - lo <= self.btol, 0.0, r)  # a collapsed thruster: any multiplier sign
        return np.maximum(violation, r.max(axis=1) / scale)

    def polish_batch(
        self,
        taus: np.ndarray,
        at_lo: np.ndarray,
        at_hi: np.ndarray,
        max_rounds: int = _BATCH_ROUNDS,
        lo: Bound = None,
        hi: Bound = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``polish`` for many steps: each round is one vectorised pass over the steps still
        pending, with the same repair rules and the same KKT acceptance. Returns f (m, n) and
        the mask (m,) of certified steps (the others gave up or ran out of rounds). lo/hi
        (m, n): per-step bounds (None: the box)."""
        m, n = at_lo.shape
        per_step = lo is not None and hi is not None
        LO: np.ndarray = self.lo if lo is None or hi is None else lo
        HI: np.ndarray = self.hi if lo is None or hi is None else hi
        width = self.hi - self.lo  # of the box: a step's bounds may be collapsed
        at_lo = at_lo.copy()
        at_hi = at_hi & ~at_lo
        out = np.zeros((m, n))
        ok = np.zeros(m, dtype=bool)
        pending = np.arange(m)
        rows = np.arange(m)
        for _ in range(max_rounds):
            if pending.size == 0:
                break
            T, L, U = taus[pending], at_lo[pending], at_hi[pending]
            lo, hi = (LO[pending], HI[pending]) if per_step else (LO, HI)
            f = self.reduced_batch(T, L, U, lo, hi)
            below, above = f < lo, f > hi
            outside = cast(np.ndarray, (below | above).any(axis=1))  # (m,): f is 2-D, never a scalar
            # 1. hold the worst offender (relative to its box) at the bound it crossed
            if outside.any():
                excess = np.where(below, lo - f, np.where(above, f - hi, -np.inf)) / width
                r = rows[: pending.size][outside]
                i = np.argmax(excess[outside], axis=1)
                to_lo = below[r, i]
                at_lo[pending[r[to_lo]], i[to_lo]] = True
                at_hi[pending[r[~to_lo]], i[~to_lo]] = True
            inside = ~outside
            keep = outside.copy()
            if inside.any():
                fi, Ti, Li, Ui = f[inside], T[inside], L[inside], U[inside]
                g, scale = self.gradient_batch(Ti, fi)
                wrong = np.where(Li, -g, np.where(Ui, g, -np.inf))
                i = np.argmax(wrong, axis=1)
                r = rows[: fi.shape[0]]
                release = wrong[r, i] > KKT_ACCEPT * scale
                idx = pending[inside]
                # 2. release the bound thruster with the most wrong-signed multiplier
                at_lo[idx[release], i[release]] = False
                at_hi[idx[release], i[release]] = False
                # 3. stationarity of the free thrusters: certified, else give up
                stat = np.abs(np.where(Li | Ui, 0.0, g)).max(axis=1) <= KKT_ACCEPT * scale
                good = ~release & stat
                out[idx[good]] = fi[good]
                ok[idx[good]] = True
                keep[np.flatnonzero(inside)[release]] = True
            pending = pending[keep]
        return out, ok

    def solve(self, tau: np.ndarray, guess: np.ndarray | None = None, lo: Bound = None, hi: Bound = None) -> np.ndarray:
        """f* for one tau, certified by the KKT conditions; ``guess`` (a nearby solution, in
        the bounds) seeds the bound set if given, else bvls, else quadprog. lo/hi (n,): the
        step's bounds (None: the box)."""
        lo, hi = (self.lo, self.hi) if lo is None or hi is None else (lo, hi)
        if guess is not None:
            f = self.polish(tau, *self.bound_sets(guess, lo, hi), lo=lo, hi=hi)
            if f is not None:
                return f
        for method in ("bvls", "quadprog"):
            if method == "bvls":
                # bvls needs lo < hi: a collapsed thruster gets a sliver; only the start's bound set is used
                hi_open = np.maximum(hi, lo + 1e-12 * (self.hi - self.lo))
                bvls = lsq_linear(
                    self.A, self.b(tau), bounds=(lo, hi_open), method="bvls", tol=1e-14, lsq_solver="exact"
                )
                start = bvls.x
            else:
                start = _quadprog(self.problem, tau, lo, hi)
            f = self.polish(tau, *self.bound_sets(np.clip(start, lo, hi), lo, hi), lo=lo, hi=hi)
            if f is not None and self.kkt(tau, f, lo, hi) <= KKT_ACCEPT:
                return f
        raise RuntimeError(f"reference solver could not certify a solution of (6) for tau={tau!r}")


_CACHE: OrderedDict[tuple, _ExactSolver] = OrderedDict()


def _exact_solver_for(problem: AllocationProblem) -> _ExactSolver:
    """The _ExactSolver of a problem, cached by content (a few problems: the runs of one
    scenario, its fault segments), so its reduced operators are built once per process."""
    key = (
        problem.K.tobytes(),
        problem.H.tobytes(),
        float(problem.tracking_weight),
        problem.f_min.tobytes(),
        problem.f_max.tobytes(),
        problem.K.shape,
    )
    ref = _CACHE.get(key)
    if ref is None:
        ref = _CACHE[key] = _ExactSolver(problem)
        if len(_CACHE) > 8:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return ref


def _per_step(problem: AllocationProblem, bounds: StepwiseBounds, N: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Validated per-step bounds (lo (N, n), hi (N, n)) inside the box with lo <= hi, or None."""
    if bounds is None:
        return None
    lo, hi = (np.atleast_2d(np.asarray(b, dtype=float)) for b in bounds)
    shape = (N, problem.n)
    if lo.shape != shape or hi.shape != shape:
        raise ValueError(f"bounds must be (lo, hi) of shape {shape} each, got {lo.shape} and {hi.shape}")
    if not (np.all(lo <= hi) and np.all(problem.f_min <= lo) and np.all(hi <= problem.f_max)):
        raise ValueError("bounds must satisfy f_min <= lo <= hi <= f_max on every step")
    return lo, hi


def kkt_residual(
    problem: AllocationProblem, tau: np.ndarray, f: np.ndarray, bounds: tuple[np.ndarray, np.ndarray] | None = None
) -> float:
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

    ``bounds`` = (lo, hi) (n,) each: the step's bounds instead of the box ("at a bound" keeps the
    box's 1e-9 * (f_max - f_min)).
    """
    tau, f = np.asarray(tau, dtype=float), np.asarray(f, dtype=float)
    lohi = None if bounds is None else _per_step(problem, bounds, 1)
    if lohi is None:
        return _exact_solver_for(problem).kkt(tau, f)
    return _exact_solver_for(problem).kkt(tau, f, lohi[0][0], lohi[1][0])


def kkt_residuals(
    problem: AllocationProblem, taus: np.ndarray, F: np.ndarray, bounds: StepwiseBounds = None
) -> np.ndarray:
    """:func:`kkt_residual` of every row: taus (N, 6), F (N, n) -> (N,) (same definition);
    ``bounds`` = (lo (N, n), hi (N, n)) per step, or None (the box)."""
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    F = np.atleast_2d(np.asarray(F, dtype=float))
    if taus.shape[0] == 0:
        return np.zeros(0)
    lohi = _per_step(problem, bounds, taus.shape[0])
    if lohi is None:
        return _exact_solver_for(problem).kkt_batch(taus, F)
    return _exact_solver_for(problem).kkt_batch(taus, F, *lohi)


def _quadprog(problem: AllocationProblem, tau: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    import quadprog  # a hard dependency of allocbench; imported only on this fallback path

    n = problem.n
    C = np.hstack([np.eye(n), -np.eye(n)])
    lim = np.concatenate([lo, -hi])
    return np.asarray(quadprog.solve_qp(np.array(problem.P), -problem.q(tau), C, lim, 0)[0])


def solve_exact(problem: AllocationProblem, tau: np.ndarray) -> np.ndarray:
    """The exact solution f* of (6) for one tau (verified: kkt_residual <= KKT_ACCEPT)."""
    tau = np.asarray(tau, dtype=float)
    if tau.shape != (6,):
        raise ValueError(f"tau must have shape (6,), got {tau.shape}")
    return _ExactSolver(problem).solve(tau)


def exact_solutions(
    problem: AllocationProblem, taus: np.ndarray, guesses: np.ndarray | None = None, bounds: StepwiseBounds = None
) -> np.ndarray:
    """f* for every row of taus (N, 6) -> (N, n), each certified by the KKT conditions.

    ``guesses`` (N, n), optional: any nearby thrusts (e.g. an allocator's answers); only their
    bound sets are used, as the first candidate active sets (see the module docstring: the
    certificate makes their origin irrelevant to the result).  ``bounds`` = (lo (N, n), hi (N, n)):
    each step solved against its own bounds f_min <= lo <= hi <= f_max (lo == hi allowed);
    None = the box (the same path as before, no per-step arrays)."""
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    if taus.ndim != 2 or taus.shape[1] != 6:
        raise ValueError(f"taus must have shape (N, 6), got {taus.shape}")
    N, n = taus.shape[0], problem.n
    ref = _exact_solver_for(problem)
    out = np.empty((N, n))
    if N == 0:
        return out
    lohi = _per_step(problem, bounds, N)
    lo, hi = (ref.lo, ref.hi) if lohi is None else lohi

    def at(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # the bounds of some steps
        return (lo, hi) if lohi is None else (lo[idx], hi[idx])

    def given(b: tuple[np.ndarray, np.ndarray]) -> tuple[Bound, Bound]:  # None, None: the box's own path
        return (None, None) if lohi is None else b

    if guesses is not None:
        G = np.asarray(guesses, dtype=float)
        if G.shape != (N, n):
            raise ValueError(f"guesses must have shape ({N}, {n}), got {G.shape}")
        G = np.where(np.isfinite(G), G, 0.0)
    else:
        G = taus @ ref.u_map.T  # unconstrained minimiser
    G = np.clip(G, lo, hi)
    f, ok = ref.polish_batch(taus, G - lo <= ref.btol, hi - G <= ref.btol, _BATCH_ROUNDS, *given((lo, hi)))
    out[ok] = f[ok]
    # a trajectory neighbour's certified set (previous step, then next step), a few passes
    for _ in range(_NEIGHBOUR_PASSES):
        progress = False
        for shift in (1, -1):
            if ok.all():
                break
            if shift == 1:
                todo = np.flatnonzero(~ok[1:] & ok[:-1]) + 1
            else:
                todo = np.flatnonzero(~ok[:-1] & ok[1:])
            if todo.size == 0:
                continue
            lo_t, hi_t = at(todo)
            nb = np.clip(out[todo - shift], lo_t, hi_t)
            f, good = ref.polish_batch(
                taus[todo], nb - lo_t <= ref.btol, hi_t - nb <= ref.btol, _BATCH_ROUNDS, *given((lo_t, hi_t))
            )
            out[todo[good]] = f[good]
            ok[todo[good]] = True
            progress |= bool(good.any())
        if not progress:
            break
    # step by step (bvls, quadprog) for the rest
    for k in np.flatnonzero(~ok):
        lo_k, hi_k = at(np.array(k))
        guess = np.clip(out[k - 1], lo_k, hi_k) if k > 0 and ok[k - 1] else None
        out[k] = ref.solve(taus[k], guess, *given((lo_k, hi_k)))
        ok[k] = True
    return out


def _exact_solutions_stepwise(problem: AllocationProblem, taus: np.ndarray) -> np.ndarray:
    """The former step-by-step path: each step tries the bound set of the previous step's
    solution (polish), then bvls / quadprog. Same results as exact_solutions up to rounding;
    kept for benchmarks/bench_allocators.py and the tests."""
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    ref = _ExactSolver(problem)
    out = np.empty((taus.shape[0], problem.n))
    prev: np.ndarray | None = None
    for k, tau in enumerate(taus):
        prev = ref.solve(tau, guess=prev)
        out[k] = prev
    return out


def optimality(
    problem: AllocationProblem,
    taus: np.ndarray,
    thrusts: np.ndarray,
    bounds: StepwiseBounds = None,
    exact: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Per-step optimality of an allocator's thrusts against the exact reference of (6).

    Returns ``cost_gap_rel`` (N,) = (J(f) - J(f*)) / max(1, |J(f*)|) with J the objective of
    (6), and ``thrust_error`` (N,) = max_i |f_i - f*_i| in newtons.  ``bounds`` = (lo (N, n),
    hi (N, n)): f* of each step is the exact solution against that step's own bounds (None: the
    box).  ``exact`` (N, n) may be passed to reuse solutions already computed with
    :func:`exact_solutions` (with the same bounds).
    """
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    F = np.atleast_2d(np.asarray(thrusts, dtype=float))
    if F.shape != (taus.shape[0], problem.n):
        raise ValueError(f"thrusts must have shape ({taus.shape[0]}, {problem.n}), got {F.shape}")
    ref = exact_solutions(problem, taus, guesses=F, bounds=bounds) if exact is None else np.asarray(exact, float)

    def cost(X: np.ndarray) -> np.ndarray:
        R = X @ problem.K.T - taus
        return 0.5 * np.einsum("ij,jk,ik->i", X, problem.H, X) + problem.tracking_weight * np.einsum("ij,ij->i", R, R)

    J, J_star = cost(F), cost(ref)
    return {
        "cost_gap_rel": (J - J_star) / np.maximum(1.0, np.abs(J_star)),
        "thrust_error": np.abs(F - ref).max(axis=1),
    }
