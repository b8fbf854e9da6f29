"""Wrench demands of the open-loop benchmark: the random set and the smooth set.

random   `samples` demands. A share `outside_share` (exactly round(share * samples) of them) lies
         far outside the attainable set {K f : f_min <= f <= f_max}; the rest inside.
smooth   `smooth_steps` steps of a smooth sum-of-sinusoids wrench at 100 Hz (dt = 0.01 s), scaled
         so that a quarter of the steps are unattainable (saturating).

Attainability is decided exactly by linear programming (one persistent HiGHS model): the radial scale
s*(tau) = max{s : K f = tau_c + s (tau - tau_c), f in the box} about the centre wrench
tau_c = K f_c (f_c = clip(0) when 0 is strictly inside every box, else the box midpoint);
tau is attainable iff s* >= 1. Outside demands are drawn at 1.25-3 times the boundary
distance, inside radial demands at 0.3-0.95 times it, so no demand is within LP tolerance of
the boundary.
"""

from __future__ import annotations

import math

import numpy as np

from ..allocators.base import AllocationProblem
from ..model.thrusters import attainable_maxima

__all__ = [
    "INSIDE_SCALE",
    "OUTSIDE_SCALE",
    "SMOOTH_DT",
    "SMOOTH_OUTSIDE_SHARE",
    "attainable_scale",
    "is_attainable",
    "sample_demands",
    "smooth_demands",
    "smooth_sequence",
]

SMOOTH_DT = 0.01
SMOOTH_OUTSIDE_SHARE = 0.25
OUTSIDE_SCALE = (1.25, 3.0)  # outside demands: this many times the boundary distance
INSIDE_SCALE = (0.3, 0.95)  # inside radial demands


def _center(problem: AllocationProblem) -> np.ndarray:
    """f_c: clip(0) if 0 is strictly inside every thruster's box, else the box midpoint."""
    lo, hi = np.asarray(problem.f_min), np.asarray(problem.f_max)
    if np.all(lo < 0.0) and np.all(hi > 0.0):
        return np.zeros(problem.n)
    return 0.5 * (lo + hi)


def _range_projector(K: np.ndarray) -> np.ndarray:
    u, s, _ = np.linalg.svd(K)
    rank = int(np.sum(s > 1e-9 * max(1.0, s.max(initial=0.0))))
    U = u[:, :rank]
    return U @ U.T


class _ScaleLP:
    """Persistent HiGHS LP for s*(d): max s s.t. K f - s d = tau_c, f in the box, s >= 0.

    Built once; per direction only the 6 coefficients of the s column change (about 10x
    cheaper than a fresh `scipy.optimize.linprog` per demand).
    """

    def __init__(self, problem: AllocationProblem, tau_c: np.ndarray) -> None:
        import highspy

        from ..allocators.native import quiet_highs_banner

        quiet_highs_banner()
        self._hs = highspy
        n = problem.n
        self.n = n
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        h.addVars(n + 1, np.concatenate([problem.f_min, [0.0]]), np.concatenate([problem.f_max, [highspy.kHighsInf]]))
        h.changeColCost(n, -1.0)  # minimise -s
        A = np.hstack([np.asarray(problem.K), -np.ones((6, 1))])  # placeholder s column
        for i in range(6):
            cols = np.arange(n + 1, dtype=np.int32)
            h.addRow(float(tau_c[i]), float(tau_c[i]), n + 1, cols, A[i])
        self.h = h

    def __call__(self, d: np.ndarray) -> float:
        h, n, hs = self.h, self.n, self._hs
        for i in range(6):
            h.changeCoeff(i, n, float(-d[i]))
        h.run()
        status = h.getModelStatus()
        if status == hs.HighsModelStatus.kOptimal:
            return float(h.getSolution().col_value[n])
        if status in (hs.HighsModelStatus.kUnbounded, hs.HighsModelStatus.kUnboundedOrInfeasible):
            return math.inf
        if status == hs.HighsModelStatus.kInfeasible:
            return 0.0
        return math.nan


def attainable_scale(problem: AllocationProblem, taus: np.ndarray, center: np.ndarray | None = None) -> np.ndarray:
    """s*(tau) (N,) = max {s >= 0 : K f = tau_c + s (tau - tau_c), f_min <= f <= f_max} by LP.

    tau_c = K f_c with f_c = `center` (default: clip(0) if 0 is inside every box, else the
    midpoint). tau is attainable iff s* >= 1. inf if tau = tau_c or the ray never leaves the set;
    0 if no step along the ray is attainable (e.g. outside the range of K); NaN if the LP failed.
    """
    f_c = _center(problem) if center is None else np.asarray(center, dtype=float)
    tau_c = np.asarray(problem.K) @ f_c
    taus = np.atleast_2d(np.asarray(taus, dtype=float))
    lp = _ScaleLP(problem, tau_c)
    out = np.empty(len(taus))
    for k, tau in enumerate(taus):
        d = tau - tau_c
        out[k] = lp(d) if np.any(d) else math.inf
    return out


def is_attainable(problem: AllocationProblem, tau: np.ndarray) -> bool:
    """Exact LP feasibility test: is there f in the box with K f = tau?"""
    from scipy.optimize import linprog

    res = linprog(
        np.zeros(problem.n),
        A_eq=np.asarray(problem.K),
        b_eq=np.asarray(tau, dtype=float),
        bounds=list(zip(problem.f_min, problem.f_max)),
        method="highs",
    )
    if res.status not in (0, 2):
        raise RuntimeError(f"LP feasibility test failed for tau={tau!r}: {res.message}")
    return res.status == 0


def _axis_scales(problem: AllocationProblem) -> np.ndarray:
    """(6, 2) magnitudes of the per-axis attainable maxima (negative side, positive side)."""
    m = attainable_maxima(np.asarray(problem.K), np.asarray(problem.f_min), np.asarray(problem.f_max))
    mags = np.abs(np.nan_to_num(m, nan=0.0))
    return mags


def _directions(problem: AllocationProblem, rng: np.random.Generator, count: int) -> np.ndarray:
    """Random wrench directions (count, 6) shaped by the per-axis maxima, in the range of K."""
    mags = _axis_scales(problem)
    proj = _range_projector(np.asarray(problem.K))
    out = np.empty((count, 6))
    filled = 0
    while filled < count:
        u = rng.standard_normal((count - filled, 6))
        d = np.where(u >= 0.0, u * mags[:, 1], u * mags[:, 0]) @ proj.T
        norms = np.linalg.norm(d, axis=1)
        good = norms > 1e-9 * max(1.0, norms.max(initial=0.0))
        d = d[good] / norms[good, None]
        out[filled : filled + len(d)] = d
        filled += len(d)
    return out


def _radial(problem: AllocationProblem, rng: np.random.Generator, count: int, scale: tuple[float, float]) -> np.ndarray:
    """count demands tau_c + c s*(d) d, c uniform in `scale`, d random directions."""
    if count == 0:
        return np.zeros((0, 6))
    f_c = _center(problem)
    tau_c = np.asarray(problem.K) @ f_c
    dirs = _directions(problem, rng, count)
    s_star = attainable_scale(problem, tau_c + dirs, center=f_c)  # boundary distance along d
    if not np.all(np.isfinite(s_star)) or np.any(s_star <= 0.0):
        raise RuntimeError(
            "cannot sample radial demands: the attainable set has no interior "
            "around its centre along some sampled direction"
        )
    c = rng.uniform(*scale, size=count)
    return tau_c + (c * s_star)[:, None] * dirs


def sample_demands(
    problem: AllocationProblem, samples: int, outside_share: float = 0.2, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Random wrench demands (samples, 6) and the mask (samples,) of those outside the attainable set.

    Exactly round(outside_share * samples) demands are outside: tau_c + c s*(d) d with c uniform in
    [1.25, 3] (`OUTSIDE_SCALE`), d a random direction (Gaussian per axis, scaled by the per-axis
    attainable maxima of `thrusters.attainable_maxima` on the side of its sign, projected on the
    range of K) and s*(d) the LP boundary distance along d. The inside demands are half K f with f
    uniform in the box (the interior, where the minimum-norm answer may still leave the box) and
    half radial with c uniform in [0.3, 0.95] (`INSIDE_SCALE`: close to the boundary, where
    thrusters saturate). The order is shuffled. Deterministic for a given seed.
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if not 0.0 <= outside_share <= 1.0:
        raise ValueError(f"outside_share must be in [0, 1], got {outside_share}")
    rng = np.random.default_rng(seed)
    n_out = int(round(outside_share * samples))
    n_in = samples - n_out
    n_box = (n_in + 1) // 2
    lo, hi = np.asarray(problem.f_min), np.asarray(problem.f_max)
    F = rng.uniform(lo, hi, size=(n_box, problem.n))
    inside_box = F @ np.asarray(problem.K).T
    inside_radial = _radial(problem, rng, n_in - n_box, INSIDE_SCALE)
    outside = _radial(problem, rng, n_out, OUTSIDE_SCALE)
    taus = np.vstack([inside_box, inside_radial, outside])
    mask = np.concatenate([np.zeros(n_in, dtype=bool), np.ones(n_out, dtype=bool)])
    order = rng.permutation(samples)
    return taus[order], mask[order]


def smooth_demands(
    problem: AllocationProblem, steps: int, seed: int = 0, outside_share: float = SMOOTH_OUTSIDE_SHARE
) -> tuple[np.ndarray, np.ndarray]:
    """`smooth_sequence` and the mask (steps,) of its unattainable steps (s*(g) below the amplitude)."""
    rng = np.random.default_rng(seed + 7919)  # another stream than sample_demands(seed)
    mags = _axis_scales(problem)
    half = 0.5 * (mags[:, 0] + mags[:, 1])
    t = np.arange(steps) * SMOOTH_DT
    harmonics = 3
    freq = rng.uniform(0.2, 1.0, size=(6, harmonics))  # Hz
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(6, harmonics))
    weight = rng.uniform(0.5, 1.0, size=(6, harmonics))
    g = np.einsum("jh,tjh->tj", weight, np.sin(2.0 * np.pi * freq[None] * t[:, None, None] + phase[None]))
    g *= half / weight.sum(axis=1)
    f_c = _center(problem)
    tau_c = np.asarray(problem.K) @ f_c
    g = g @ _range_projector(np.asarray(problem.K)).T
    # amplitude A: tau = tau_c + A g is attainable iff A <= s*(g); put A between two sorted s*
    # values so that round(outside_share * steps) steps are outside
    s_star = attainable_scale(problem, tau_c + g, center=f_c)
    n_out = int(round(outside_share * steps))
    srt = np.sort(s_star)
    if n_out == 0:
        amp = 0.9 * srt[0]
    elif n_out >= steps:
        amp = 1.5 * srt[-1]
    else:
        amp = 0.5 * (srt[n_out - 1] + srt[n_out])
    if not math.isfinite(amp):
        amp = float(np.nanmax(srt[np.isfinite(srt)], initial=1.0))
    return tau_c + amp * g, s_star < amp


def smooth_sequence(
    problem: AllocationProblem, steps: int, seed: int = 0, outside_share: float = SMOOTH_OUTSIDE_SHARE
) -> np.ndarray:
    """A smooth wrench sequence (steps, 6) at dt = 0.01 s for warm-start behaviour.

    Per axis a sum of 3 sinusoids (0.2-1 Hz, random phases and weights), scaled by the per-axis
    attainable maxima, projected on the range of K, then scaled as a whole so that
    round(outside_share * steps) steps (default a quarter) are unattainable: the sequence
    saturates part of the time. Deterministic for a given seed.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return smooth_demands(problem, steps, seed, outside_share)[0]
