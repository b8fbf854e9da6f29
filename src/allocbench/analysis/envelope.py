"""Attainable-wrench envelopes (paper Fig. 2): the wrenches bounded thrusters can produce.

The attainable wrench set of bounded thrusters is the image of a box through K,

    Phi = { K f : f_min <= f <= f_max } ⊂ R^6,

a zonotope with centre c = K (f_min + f_max)/2 and generators g_i = k_i (f_max_i - f_min_i)/2.
Two 2-D views of it are computed for a plane of two DOFs (a, b), P = rows a and b of I_6:

* **projection** ("shadow") P Phi: the wrenches (tau_a, tau_b) reachable when the other four DOFs
  are left free. It is the 2-D zonotope with centre P c and generators P g_i, whose vertices
  come exactly from sorting the generators by angle (`projection_polygon`); the brute-force
  convex hull of the 2^n box-vertex images (`hull_polygon`) is the cross-check.
* **slice** { (s_a, s_b) : E (s_a, s_b) + tau_fixed ∈ Phi }: the wrenches reachable while the
  other four DOFs are held at fixed values (0 by default), one LP per direction
  (`slice_polygon`). A slice is always contained in the projection.

`envelopes(scenario)` computes both for a set of planes, nominal and after the scenario's faults
(all of them, as the thrusters physically behave: off -> thrust 0, stuck at v -> thrust v,
efficiency e -> column scaled by e); `plot_envelopes` (envelope_figures, re-exported here) draws them.
Polygons are (m, 2) float arrays of vertices in counter-clockwise order, without repetition.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..model.scenario import Fault, Scenario
from ..model.thrusters import DOF_NAMES, configuration_matrix, thrust_limits
from .envelope_figures import FIGURE_FORMATS, figure_format_problem, plot_envelopes

DEFAULT_PLANES: tuple[tuple[str, str], ...] = (("X", "Y"), ("X", "N"), ("Z", "M"), ("Z", "K"))
DOF_UNITS = {"X": "N", "Y": "N", "Z": "N", "K": "N m", "M": "N m", "N": "N m"}
DOF_LABELS = {
    "X": "surge force X",
    "Y": "sway force Y",
    "Z": "heave force Z",
    "K": "roll moment K",
    "M": "pitch moment M",
    "N": "yaw moment N",
}

_REL_TOL = 1e-9  # relative tolerance for zero / parallel generators and collinear vertices


# --------------------------------------------------------------------------------------------
# Planes and DOF names


def dof_index(dof: int | str) -> int:
    """Index 0..5 of a DOF given by name (X Y Z K M N, case-sensitive) or index."""
    if isinstance(dof, (int, np.integer)) and not isinstance(dof, bool):
        if 0 <= int(dof) < 6:
            return int(dof)
        raise ValueError(f"DOF index must be in 0..5, got {dof}")
    if isinstance(dof, str) and dof.strip() in DOF_NAMES:
        return DOF_NAMES.index(dof.strip())
    raise ValueError(f"unknown DOF {dof!r}; expected one of {', '.join(DOF_NAMES)} or 0..5")


def _plane_indices(dofs: Sequence[int | str]) -> tuple[int, int]:
    if len(dofs) != 2:
        raise ValueError(f"a plane needs exactly two DOFs, got {tuple(dofs)!r}")
    a, b = dof_index(dofs[0]), dof_index(dofs[1])
    if a == b:
        raise ValueError(f"a plane needs two different DOFs, got {DOF_NAMES[a]}-{DOF_NAMES[b]}")
    return a, b


def parse_planes(text: str) -> tuple[tuple[str, str], ...]:
    """'X-Y,Z-M' -> (('X', 'Y'), ('Z', 'M')); raises ValueError listing every bad entry."""
    planes, problems = [], []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        parts = [p.strip() for p in item.split("-")]
        try:
            a, b = _plane_indices(parts)
            planes.append((DOF_NAMES[a], DOF_NAMES[b]))
        except ValueError as exc:
            problems.append(f"plane {item!r}: {exc}")
    if problems:
        raise ValueError("\n".join(problems))
    if not planes:
        raise ValueError("no planes given; expected e.g. X-Y,Z-M")
    return tuple(planes)


def plane_name(dofs: Sequence[int | str]) -> str:
    a, b = _plane_indices(dofs)
    return f"{DOF_NAMES[a]}-{DOF_NAMES[b]}"


def _check_box(K: np.ndarray, f_min: np.ndarray, f_max: np.ndarray):
    K = np.asarray(K, dtype=float)
    f_min = np.asarray(f_min, dtype=float).reshape(-1)
    f_max = np.asarray(f_max, dtype=float).reshape(-1)
    if K.ndim != 2 or K.shape[0] != 6:
        raise ValueError(f"K must be (6, n), got {K.shape}")
    n = K.shape[1]
    if f_min.shape != (n,) or f_max.shape != (n,):
        raise ValueError(f"f_min and f_max must have {n} entries, got {f_min.size} and {f_max.size}")
    if np.any(f_min > f_max):
        raise ValueError("f_min must be <= f_max elementwise")
    return K, f_min, f_max


# --------------------------------------------------------------------------------------------
# Polygon utilities


def _scale(polygon: np.ndarray) -> float:
    return float(max(1.0, np.abs(polygon).max(initial=0.0)))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def area(polygon: np.ndarray) -> float:
    """Unsigned area of a simple polygon (shoelace formula); 0 for fewer than 3 vertices."""
    p = np.asarray(polygon, dtype=float).reshape(-1, 2)
    if len(p) < 3:
        return 0.0
    q = np.roll(p, -1, axis=0)
    return float(abs(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1])) / 2.0)


def contains(polygon: np.ndarray, point, tol: float = 1e-9) -> bool | np.ndarray:
    """Whether point(s) lie in the convex polygon (CCW vertices), boundary included.

    `tol` is relative: a point may lie up to tol * max(1, max |vertex coordinate|) outside an
    edge. `point` is (2,) -> bool, or (m, 2) -> bool array. Degenerate polygons (a point or a
    segment) contain the points within that distance of them.
    """
    poly = np.asarray(polygon, dtype=float).reshape(-1, 2)
    pts = np.asarray(point, dtype=float)
    single = pts.ndim == 1
    pts = pts.reshape(-1, 2)
    eps = tol * _scale(poly)
    if len(poly) == 0:
        out = np.zeros(len(pts), bool)
    elif len(poly) <= 2 or area(poly) <= eps * eps:
        # point or segment: distance to the segment through the extreme vertices
        a, b = poly[0], poly[-1] if len(poly) > 1 else poly[0]
        if len(poly) > 2:  # collinear: take the two farthest-apart vertices
            d = np.linalg.norm(poly[:, None] - poly[None], axis=-1)
            i, j = np.unravel_index(np.argmax(d), d.shape)
            a, b = poly[i], poly[j]
        ab = b - a
        t = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0) if ab @ ab > 0 else np.zeros(len(pts))
        out = np.linalg.norm(pts - (a + t[:, None] * ab), axis=1) <= eps
    else:
        edges = np.roll(poly, -1, axis=0) - poly  # (m, 2)
        lengths = np.linalg.norm(edges, axis=1)
        # signed distance to the left of every edge (>= 0 inside for CCW order)
        dist = _cross(edges[None], pts[:, None] - poly[None]) / lengths[None]
        out = np.all(dist >= -eps, axis=1)
    return bool(out[0]) if single else out


def _ccw_simplify(points: np.ndarray, tol: float = _REL_TOL) -> np.ndarray:
    """Drop repeated and collinear vertices of a convex CCW polygon."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    eps = tol * _scale(p)
    changed = True
    while changed and len(p) > 2:
        changed = False
        prev, nxt = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        a, b = p - prev, nxt - p
        la = np.linalg.norm(a, axis=1)
        # a vertex is redundant when it coincides with its predecessor, or its distance from the
        # chord prev-next is below eps (collinear)
        chord = nxt - prev
        lc = np.linalg.norm(chord, axis=1)
        height = np.abs(_cross(chord, p - prev)) / np.where(lc > 0, lc, 1.0)
        redundant = (la <= eps) | ((height <= eps) & (lc > 0) & (np.sum(a * b, axis=1) >= 0))
        if redundant.any():
            p = np.delete(p, int(np.flatnonzero(redundant)[0]), axis=0)
            changed = True
    if len(p) == 2 and np.linalg.norm(p[1] - p[0]) <= eps:
        p = p[:1]
    return p


# --------------------------------------------------------------------------------------------
# Projection: exact, by generator sorting


def projection_generators(K, f_min, f_max, dofs) -> tuple[np.ndarray, np.ndarray]:
    """Centre P c (2,) and generators P g_i (n, 2) of the projected zonotope."""
    K, f_min, f_max = _check_box(K, f_min, f_max)
    a, b = _plane_indices(dofs)
    PK = K[[a, b], :]
    return PK @ ((f_min + f_max) / 2.0), (PK * ((f_max - f_min) / 2.0)).T


def projection_polygon(
    K: np.ndarray, f_min: np.ndarray, f_max: np.ndarray, dofs: tuple[int, int] | tuple[str, str]
) -> np.ndarray:
    """Exact vertices (m, 2), counter-clockwise, of the projection P {K f : f_min <= f <= f_max}.

    2-D zonotope with centre c = P K (f_min + f_max)/2 and generators h_i = P k_i (f_max_i -
    f_min_i)/2. Generators shorter than 1e-9 of the largest are dropped; each is flipped into the
    upper half plane (angle in [0, pi)), parallel ones (|sin| <= 1e-9) are summed, and the rest
    sorted by angle. Starting at the lowest vertex c - sum h_j, adding 2 h_j in angle order and
    then subtracting them in the same order walks the boundary counter-clockwise: 2m vertices
    for m distinct directions, none repeated or collinear. A zonotope with no generator is the
    single point c ((1, 2) array); one direction gives a segment ((2, 2) array).
    """
    c, h = projection_generators(K, f_min, f_max, dofs)
    norms = np.linalg.norm(h, axis=1)
    big = norms.max(initial=0.0)
    keep = norms > _REL_TOL * max(big, 1e-300) if big > 0 else np.zeros(len(h), bool)
    h, norms = h[keep], norms[keep]
    if len(h) == 0:
        return c[None, :].copy()
    u = h / norms[:, None]
    # snap nearly-horizontal generators onto the axis so that angles near pi wrap to 0
    h = np.where((np.abs(u[:, 1]) <= _REL_TOL)[:, None], np.column_stack([h[:, 0], np.zeros(len(h))]), h)
    flip = (h[:, 1] < 0) | ((h[:, 1] == 0) & (h[:, 0] < 0))
    h = np.where(flip[:, None], -h, h)
    angle = np.arctan2(h[:, 1], h[:, 0])  # in [0, pi)
    order = np.argsort(angle, kind="stable")
    h = h[order]
    # merge parallel generators (consecutive after sorting): same direction within 1e-9 rad
    merged = [h[0].copy()]
    for g in h[1:]:
        last = merged[-1]
        if abs(_cross(last, g)) <= _REL_TOL * np.linalg.norm(last) * np.linalg.norm(g) and last @ g > 0:
            merged[-1] = last + g
        else:
            merged.append(g.copy())
    H = np.array(merged)
    start = c - H.sum(axis=0)
    steps = np.vstack([2 * H, -2 * H])
    vertices = start + np.vstack([np.zeros(2), np.cumsum(steps, axis=0)[:-1]])
    if len(H) == 1:  # a segment: two end points
        return np.vstack([start, start + 2 * H[0]])
    return vertices


# --------------------------------------------------------------------------------------------
# Cross-check: convex hull of the box-vertex images


def box_vertex_images(K, f_min, f_max, dofs, max_thrusters: int = 20) -> np.ndarray:
    """(2^n, 2): P K f for every vertex f of the box."""
    K, f_min, f_max = _check_box(K, f_min, f_max)
    n = K.shape[1]
    if n > max_thrusters:
        raise ValueError(f"{n} thrusters: 2^{n} box vertices is too many for the brute-force hull")
    a, b = _plane_indices(dofs)
    bits = ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)
    F = np.where(bits, f_max[None, :], f_min[None, :])
    return F @ K[[a, b], :].T


def hull_polygon(
    K: np.ndarray, f_min: np.ndarray, f_max: np.ndarray, dofs: tuple[int, int] | tuple[str, str]
) -> np.ndarray:
    """Vertices (m, 2), counter-clockwise, of the convex hull of the 2^n box-vertex images.

    Brute force (scipy.spatial.ConvexHull), the cross-check of `projection_polygon`. Collinear
    and repeated hull vertices are removed with the same 1e-9 relative tolerance; degenerate
    images give a point (1, 2) or segment (2, 2).
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = box_vertex_images(K, f_min, f_max, dofs)
    scale = max(1.0, float(np.abs(pts).max(initial=0.0)))
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= _REL_TOL * scale:
        return pts[:1].copy()
    if sv[-1] <= _REL_TOL * scale * max(1.0, np.sqrt(len(pts))):
        # collinear images: the two extreme points along the principal direction
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        t = centred @ vt[0]
        return pts[[int(np.argmin(t)), int(np.argmax(t))]].copy()
    try:
        hull = ConvexHull(pts)
    except QhullError:  # pragma: no cover - guarded above
        hull = ConvexHull(pts, qhull_options="QJ")
    return _ccw_simplify(pts[hull.vertices])  # 2-D hull vertices are CCW


# --------------------------------------------------------------------------------------------
# Slices: other DOFs held fixed, one LP per direction


def _fixed_wrench(fixed, plane: tuple[int, int]) -> np.ndarray:
    tau = np.zeros(6)
    if fixed is None:
        return tau
    if isinstance(fixed, Mapping):
        for key, value in fixed.items():
            tau[dof_index(key)] = float(value)
    else:
        arr = np.asarray(fixed, dtype=float).reshape(-1)
        if arr.shape != (6,):
            raise ValueError(f"fixed must be a mapping DOF -> value or 6 values, got {arr.size}")
        tau = arr.copy()
    in_plane = [DOF_NAMES[i] for i in plane if tau[i] != 0.0]
    if in_plane and isinstance(fixed, Mapping):
        raise ValueError(f"fixed values given for the plane's own DOFs: {', '.join(in_plane)}")
    tau[list(plane)] = 0.0  # a 6-vector's plane entries are ignored
    return tau


def slice_radii(
    K: np.ndarray, f_min: np.ndarray, f_max: np.ndarray, dofs, directions: int = 180, fixed=None
) -> tuple[np.ndarray, np.ndarray]:
    """Angles theta_k = 2 pi k / directions and the LP optimum s_k >= 0 along each.

    s_k = max s  s.t.  K f = s E d_k + tau_fixed,  f_min <= f <= f_max,  s >= 0,
    with d_k = (cos theta_k, sin theta_k), E (6, 2) the plane's columns of I_6 and tau_fixed the
    other DOFs (0 unless given). s_k = 0 where no s >= 0 is feasible (tau_fixed not attainable).
    """
    from scipy.optimize import linprog

    K, f_min, f_max = _check_box(K, f_min, f_max)
    if int(directions) < 3:
        raise ValueError(f"directions must be >= 3, got {directions}")
    plane = _plane_indices(dofs)
    tau_fixed = _fixed_wrench(fixed, plane)
    n = K.shape[1]
    theta = 2.0 * np.pi * np.arange(int(directions)) / int(directions)
    E = np.zeros((6, 2))
    E[plane[0], 0] = E[plane[1], 1] = 1.0
    cost = np.zeros(n + 1)
    cost[-1] = -1.0  # maximise s
    bounds = [(lo, hi) for lo, hi in zip(f_min, f_max)] + [(0.0, None)]
    options = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
    s = np.zeros(len(theta))
    for k, t in enumerate(theta):
        d = E @ np.array([np.cos(t), np.sin(t)])
        res = linprog(
            cost, A_eq=np.hstack([K, -d[:, None]]), b_eq=tau_fixed, bounds=bounds, method="highs", options=options
        )
        if res.status == 0:
            s[k] = max(0.0, float(res.x[-1]))
        elif res.status == 3:  # unbounded cannot happen with a box
            raise RuntimeError(f"slice LP unbounded along theta = {t:.6g}")
        # status 2 (infeasible): no s >= 0 reaches tau_fixed + s E d; keep s = 0
    return theta, s


def slice_polygon(
    K: np.ndarray,
    f_min: np.ndarray,
    f_max: np.ndarray,
    dofs: tuple[int, int] | tuple[str, str],
    directions: int = 180,
    fixed: Mapping[str | int, float] | Sequence[float] | None = None,
) -> np.ndarray:
    """Boundary points (directions, 2) of the slice, in angle (counter-clockwise) order.

    For each of `directions` equally spaced unit directions d in the plane, the point s(d) d with
    s(d) = max s s.t. K f = s (E d) + tau_fixed, f_min <= f <= f_max (scipy linprog, HiGHS).
    The other four DOFs are held at 0, or at `fixed` (a mapping DOF name/index -> value, or a
    6-vector whose plane entries are ignored). Directions with no feasible s >= 0 give the
    origin (s = 0). The points are ordered by angle, not de-duplicated: a slice with the origin
    on its boundary repeats it.
    """
    theta, s = slice_radii(K, f_min, f_max, dofs, directions, fixed)
    return np.column_stack([s * np.cos(theta), s * np.sin(theta)])


# --------------------------------------------------------------------------------------------
# Degraded problem: effective K and bounds after faults


def degraded_box(
    K: np.ndarray, f_min: np.ndarray, f_max: np.ndarray, names: Sequence[str], faults: Iterable[Fault]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Effective (K, f_min, f_max) whose box image is the attainable set after `faults`.

    Faults compose in the order given, as in thrusters.ThrusterBank (actual thrust = a f + b with
    f the command in [f_min, f_max]): off -> a = b = 0; efficiency e -> a, b scaled by e;
    stuck at v -> a = 0, b = v. A thruster with a > 0 keeps its bounds and has its column scaled
    by a; one with a = 0 keeps its column and is fixed at f_min = f_max = b, so a stuck
    thruster's wrench k_i v shifts the set and an off one contributes nothing.
    """
    K = np.array(K, dtype=float)
    lo, hi = np.array(f_min, dtype=float), np.array(f_max, dtype=float)
    index = {name: i for i, name in enumerate(names)}
    scale = np.ones(K.shape[1])
    offset = np.zeros(K.shape[1])
    for fault in faults:
        if fault.thruster not in index:
            raise ValueError(f"fault on unknown thruster {fault.thruster!r}")
        i = index[fault.thruster]
        if fault.kind == "off":
            scale[i], offset[i] = 0.0, 0.0
        elif fault.kind == "efficiency":
            scale[i] *= fault.value
            offset[i] *= fault.value
        elif fault.kind == "stuck":
            scale[i], offset[i] = 0.0, fault.value
        else:
            raise ValueError(f"unknown fault kind {fault.kind!r}")
    fixed = scale == 0.0
    K[:, ~fixed] *= scale[~fixed]
    lo[fixed] = hi[fixed] = offset[fixed]
    return K, lo, hi


def _fault_text(f: Fault) -> str:
    if f.kind == "off":
        return f"{f.thruster} off"
    if f.kind == "stuck":
        return f"{f.thruster} stuck at {f.value:g} N"
    return f"{f.thruster} at {100 * f.value:g} % efficiency"


def _plane_result(K, lo, hi, plane, slices: bool, directions: int) -> dict:
    proj = projection_polygon(K, lo, hi, plane)
    out = {
        "projection": proj,
        "area": area(proj),
        "extent": np.array([proj.min(axis=0), proj.max(axis=0)]).T,  # rows: DOF a, DOF b
        "slice": None,
        "slice_area": None,
    }
    if slices:
        sl = slice_polygon(K, lo, hi, plane, directions=directions)
        out["slice"], out["slice_area"] = sl, area(sl)
    return out


def envelopes(
    scenario: Scenario, planes: Sequence[tuple[str, str]] = DEFAULT_PLANES, slices: bool = False, directions: int = 180
) -> dict:
    """Projections (and optionally slices) of the scenario's attainable set onto `planes`.

    Returns {"scenario", "thrusters", "f_min", "f_max", "faults" (texts), "planes": {name: {
    "dofs", "units", "nominal": {...}, "degraded": {...} or None}}}, each {...} holding
    "projection" (CCW vertices), "area", "extent" ((2, 2): [min, max] per DOF), "slice" (points
    or None) and "slice_area". "degraded" is the set after all the scenario's faults (whatever
    their time and whether the allocator knows of them): the vehicle's capability at the end.
    """
    K = configuration_matrix(scenario)
    f_min, f_max = thrust_limits(scenario)
    names = scenario.thrusters.names
    faults = tuple(scenario.faults)
    degraded = degraded_box(K, f_min, f_max, names, faults) if faults else None
    result: dict[str, Any] = {
        "scenario": scenario.name,
        "thrusters": names,
        "f_min": f_min,
        "f_max": f_max,
        "faults": [_fault_text(f) for f in faults],
        "slices": bool(slices),
        "planes": {},
    }
    for plane in planes:
        a, b = _plane_indices(plane)
        dofs = (DOF_NAMES[a], DOF_NAMES[b])
        entry = {
            "dofs": dofs,
            "units": (DOF_UNITS[dofs[0]], DOF_UNITS[dofs[1]]),
            "nominal": _plane_result(K, f_min, f_max, dofs, slices, directions),
            "degraded": (_plane_result(*degraded, dofs, slices, directions) if degraded is not None else None),
        }
        result["planes"][plane_name(dofs)] = entry
    return result


def area_unit(units: tuple[str, str]) -> str:
    """Unit of an area in a plane: N² (force-force), N² m (force-moment), N² m² (moment-moment)."""
    moments = sum(u == "N m" for u in units)
    return ("N²", "N² m", "N² m²")[moments]


def summary_rows(result: dict) -> list[dict]:
    """One row per plane: extents and areas, nominal and degraded (for the CLI table)."""
    rows = []
    for name, e in result["planes"].items():
        nom, deg = e["nominal"], e["degraded"]
        row = {
            "plane": name,
            "units": e["units"],
            "area_unit": area_unit(e["units"]),
            "nominal_area": nom["area"],
            "nominal_extent": nom["extent"],
            "slice_area": nom["slice_area"],
            "degraded_area": deg["area"] if deg else None,
            "degraded_extent": deg["extent"] if deg else None,
            "degraded_slice_area": deg["slice_area"] if deg else None,
            "area_ratio": (deg["area"] / nom["area"] if deg and nom["area"] > 0 else None),
        }
        rows.append(row)
    return rows


__all__ = [
    "DEFAULT_PLANES",
    "DOF_UNITS",
    "dof_index",
    "parse_planes",
    "plane_name",
    "area",
    "contains",
    "projection_generators",
    "projection_polygon",
    "box_vertex_images",
    "hull_polygon",
    "slice_radii",
    "slice_polygon",
    "degraded_box",
    "envelopes",
    "summary_rows",
    "area_unit",
    "FIGURE_FORMATS",
    "figure_format_problem",
    "plot_envelopes",
]
