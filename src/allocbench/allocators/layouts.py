"""Layouts of the flat float64 workspaces shared by the compiled allocator kernels and their allocator
classes, defined once as functions of the thruster count n (numba-free, so that importing an allocator
does not import numba).

Each function returns a named tuple of offsets into the workspace (and its total ``size``). The
allocator classes pack and read the workspace with them; the kernel modules compile the same functions
(``njit(inline="always")``), so a kernel derives the same offsets from n inside its own code at no cost
(the tuple is built in registers once per call). A field's entry runs to the next field's offset; the
sizes are written beside each field. ``state`` is where the warm-start state begins: everything from
there on is zeroed (or reset) by the allocator's reset() and copied from the cold template per batch row.
"""

from __future__ import annotations

from collections import namedtuple

__all__ = [
    "AdmmBoxLayout",
    "AdmmLanesLayout",
    "AdmmPaperLayout",
    "RedistributedLayout",
    "WlsLayout",
    "admm_box_layout",
    "admm_lanes_layout",
    "admm_paper_layout",
    "redistributed_layout",
    "wls_layout",
]

RedistributedLayout = namedtuple("RedistributedLayout", "lo hi f size")
WlsLayout = namedtuple("WlsLayout", "lo hi ntol max_it state f code fc lam size")
AdmmPaperLayout = namedtuple("AdmmPaperLayout", "rho1 rho2 tol max_it qit k kt at lo hi state s lam v f a r fn size")
AdmmLanesLayout = namedtuple("AdmmLanesLayout", "rho2 tol max_it qi g ae p lo hi size")
AdmmBoxLayout = namedtuple(
    "AdmmBoxLayout", "rho alpha eps max_it check polish m c lo hi pthr state z u c_tau x v z_old size"
)


def redistributed_layout(n):
    """pinv-redistributed: f_min (n) | f_max (n) | f (n, scratch)."""
    return RedistributedLayout(0, n, 2 * n, 3 * n)


def wls_layout(n):
    """wls: f_min (n) | f_max (n) | -tol | max_iterations | state: f (n) | code | f_c (n) | lambda (n)."""
    f = 2 * n + 2
    code = f + n
    fc = code + 1
    lam = fc + n
    return WlsLayout(0, n, 2 * n, 2 * n + 1, f, f, code, fc, lam, lam + n)


def admm_paper_layout(n):
    """admm (per call): rho1 | rho2 | tol | max_iterations | Q^-T (n, n) | K (6, n) | K^T (n, 6) |
    A^T (6, n) | f_min (n) | f_max (n) | state: s (n) | lambda (6) | v (n) | f (n) | scratch a, r, f' (n
    each)."""
    qit = 4
    k = qit + n * n
    kt = k + 6 * n
    at = kt + 6 * n
    lo = at + 6 * n
    hi = lo + n
    s = hi + n
    lam = s + n
    v = lam + 6
    f = v + n
    a = f + n
    r = a + n
    fn = r + n
    return AdmmPaperLayout(0, 1, 2, 3, qit, k, kt, at, lo, hi, s, s, lam, v, f, a, r, fn, fn + n)


def admm_lanes_layout(n):
    """admm (batch lanes): rho2 | tol | max_iterations | Q^-1 (n, n) | G (n, n) | [A^T, E^T] (6, p)
    zero-padded to p = 8 ceil(2n / 8) columns | f_min (n) | f_max (n)."""
    p = 8 * ((2 * n + 7) // 8)
    qi = 3
    g = qi + n * n
    ae = g + n * n
    lo = ae + 6 * p
    hi = lo + n
    return AdmmLanesLayout(0, 1, 2, qi, g, ae, p, lo, hi, hi + n)


def admm_box_layout(n):
    """admm-box: rho | alpha | eps | max_iterations | check_interval | polish | M (n, n) | C (n, 6) |
    f_min (n) | f_max (n) | polish thresholds (4n) | state: z (n) | u (n) | scratch c, x, v, z_old (n each)."""
    m = 6
    c = m + n * n
    lo = c + 6 * n
    hi = lo + n
    pthr = hi + n
    z = pthr + 4 * n
    u = z + n
    c_tau = u + n
    x = c_tau + n
    v = x + n
    z_old = v + n
    return AdmmBoxLayout(0, 1, 2, 3, 4, 5, m, c, lo, hi, pthr, z, z, u, c_tau, x, v, z_old, z_old + n)
