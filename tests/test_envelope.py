"""Attainable-wrench envelopes: exact zonotope projection vs brute-force hull, attainability by LP,
slices inside projections, closed forms for the BlueROV2 Heavy, and faults (off shrinks, stuck shifts)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

import allocbench as ab
from allocbench.analysis.envelope import (
    DEFAULT_PLANES,
    area,
    contains,
    degraded_box,
    envelopes,
    hull_polygon,
    parse_planes,
    plot_envelopes,
    projection_polygon,
    slice_polygon,
)
from allocbench.model.thrusters import DOF_NAMES, ThrusterBank, configuration_matrix, thrust_limits
from conftest import CIRCLE, dump_toml

REL = 1e-9


@pytest.fixture(scope="module")
def heavy():
    sc = ab.load_scenario(CIRCLE)
    K = configuration_matrix(sc)
    f_min, f_max = thrust_limits(sc)
    return sc, K, f_min, f_max


def with_faults(circle_data: dict, faults: list[dict]):
    d = dict(circle_data)
    d["faults"] = faults
    return ab.parse_scenario(dump_toml(d))


def idx(plane):
    return DOF_NAMES.index(plane[0]), DOF_NAMES.index(plane[1])


def same_vertex_set(P: np.ndarray, Q: np.ndarray, tol: float) -> bool:
    if P.shape != Q.shape:
        return False
    d = np.abs(P[:, None, :] - Q[None, :, :]).max(axis=-1)
    return bool(d.min(axis=1).max() <= tol and d.min(axis=0).max() <= tol)


def signed_area(P: np.ndarray) -> float:
    Q = np.roll(P, -1, axis=0)
    return float(np.sum(P[:, 0] * Q[:, 1] - Q[:, 0] * P[:, 1]) / 2)


def planar_attainable(K, f_min, f_max, plane, w) -> bool:
    """Is (tau_a, tau_b) = w reachable by some f in the box, the other four DOFs free?"""
    a, b = idx(plane)
    res = linprog(
        np.zeros(K.shape[1]),
        A_eq=K[[a, b], :],
        b_eq=np.asarray(w, float),
        bounds=list(zip(f_min, f_max)),
        method="highs",
    )
    assert res.status in (0, 2), res.message
    return res.status == 0


# ---------------------------------------------------------------------------------------------
# Projection == brute-force hull, for every default plane of the Heavy


@pytest.mark.parametrize("plane", DEFAULT_PLANES, ids=lambda p: "-".join(p))
def test_projection_equals_hull_of_box_vertices(heavy, plane):
    _, K, f_min, f_max = heavy
    P = projection_polygon(K, f_min, f_max, plane)
    H = hull_polygon(K, f_min, f_max, plane)
    assert len(P) >= 4
    assert signed_area(P) > 0 and signed_area(H) > 0  # both counter-clockwise
    assert abs(area(P) - area(H)) <= REL * area(H)
    scale = np.abs(H).max()
    assert same_vertex_set(P, H, REL * scale)
    # no duplicated or collinear vertices
    assert np.linalg.norm(np.roll(P, -1, 0) - P, axis=1).min() > 1e-6 * scale
    e1, e2 = np.roll(P, -1, 0) - P, P - np.roll(P, 1, 0)
    assert (np.abs(e2[:, 0] * e1[:, 1] - e2[:, 1] * e1[:, 0]) > 1e-6 * scale**2).all()


@pytest.mark.parametrize("plane", DEFAULT_PLANES, ids=lambda p: "-".join(p))
def test_boundary_attainable_and_one_percent_outside_not(heavy, plane):
    """Vertices and edge midpoints are attainable (LP over the box, other DOFs free); the same
    points pushed 1 % further from the centre are not."""
    _, K, f_min, f_max = heavy
    P = projection_polygon(K, f_min, f_max, plane)
    a, b = idx(plane)
    centre = K[[a, b], :] @ ((f_min + f_max) / 2)
    mids = (P + np.roll(P, -1, axis=0)) / 2
    for w in np.vstack([P, mids]):
        assert planar_attainable(K, f_min, f_max, plane, w), w
        assert not planar_attainable(K, f_min, f_max, plane, centre + 1.01 * (w - centre)), w


@pytest.mark.parametrize("plane", DEFAULT_PLANES, ids=lambda p: "-".join(p))
def test_vertices_lift_to_box_vertices(heavy, plane):
    """Each polygon vertex is P K f* for the box vertex f* maximising the support in the direction
    between the normals of its two edges (f*_i = f_max if that direction favours k_i, else f_min)."""
    _, K, f_min, f_max = heavy
    P = projection_polygon(K, f_min, f_max, plane)
    a, b = idx(plane)
    PK = K[[a, b], :]
    n_out = lambda e: np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
    after, before = n_out(np.roll(P, -1, 0) - P), n_out(P - np.roll(P, 1, 0))
    for v, u in zip(P, after + before):
        f_star = np.where(u @ PK > 0, f_max, f_min)
        np.testing.assert_allclose(PK @ f_star, v, atol=REL * np.abs(P).max())


@pytest.mark.parametrize("plane", DEFAULT_PLANES, ids=lambda p: "-".join(p))
def test_slice_inside_projection(heavy, plane):
    _, K, f_min, f_max = heavy
    P = projection_polygon(K, f_min, f_max, plane)
    S = slice_polygon(K, f_min, f_max, plane, directions=120)
    assert S.shape == (120, 2)
    assert contains(P, S, tol=REL).all()
    assert area(S) > 0.3 * area(P)
    # the slice really holds the other DOFs at zero: each slice point is reachable that way
    a, b = idx(plane)
    for w in S[::17]:
        tau = np.zeros(6)
        tau[[a, b]] = w
        res = linprog(np.zeros(8), A_eq=K, b_eq=tau, bounds=list(zip(f_min, f_max)), method="highs")
        assert res.status == 0


def test_closed_forms_heavy(heavy):
    """By hand from the generators: the four horizontal thrusters at ±45° have X and Y parts
    ±(65 - (-45))/2 / sqrt 2 = ±38.89 N each and the vertical ones none, so X–Y is a square
    turned 45° (a diamond) with vertices on the axes at ±4 · 38.89 = ±155.56 N and area
    2 · 155.56² = 220² N²; the centre (10 N per thruster) cancels. Z: four vertical thrusters
    along -Z: centre -40 N, half-width 4 · 55 = 220 N -> [-260, 180] N."""
    _, K, f_min, f_max = heavy
    half = (f_max - f_min) / 2
    gx = K[0, :] * half
    gy = K[1, :] * half
    assert np.allclose(np.abs(gx[:4]), 55 / math.sqrt(2)) and np.allclose(gx[4:], 0)
    x_ext = np.abs(gx).sum()
    assert x_ext == pytest.approx(155.56, abs=5e-3)
    P = projection_polygon(K, f_min, f_max, ("X", "Y"))
    assert P[:, 0].min() == pytest.approx(-x_ext, rel=REL) and P[:, 0].max() == pytest.approx(x_ext, rel=REL)
    assert P[:, 1].max() == pytest.approx(np.abs(gy).sum(), rel=REL)
    diamond = np.array([[0, -x_ext], [x_ext, 0], [0, x_ext], [-x_ext, 0]])
    assert same_vertex_set(P, diamond, REL * x_ext)
    assert area(P) == pytest.approx(2 * x_ext**2, rel=REL) == pytest.approx(220.0**2, rel=REL)
    Z = projection_polygon(K, f_min, f_max, ("Z", "M"))[:, 0]
    assert Z.min() == pytest.approx(-260.0, rel=REL) and Z.max() == pytest.approx(180.0, rel=REL)
    # the projection's M range (other DOFs free) exceeds the pure-M slice: 4 (0.12 + 0.085 sin 45°) 55
    M = projection_polygon(K, f_min, f_max, ("Z", "M"))[:, 1]
    assert M.max() == pytest.approx(4 * 55 * (0.12 + 0.085 * math.sqrt(0.5)), rel=1e-6)
    S = slice_polygon(K, f_min, f_max, ("Z", "M"), directions=4)  # 0°, 90°, 180°, 270°
    assert S[1, 1] == pytest.approx(21.6, rel=1e-9)  # pure M: 4 · 0.12 · 45


# ---------------------------------------------------------------------------------------------
# Faults


def test_thruster_off_shrinks_and_stays_inside(heavy, circle_data):
    _, K, f_min, f_max = heavy
    res = envelopes(with_faults(circle_data, [{"time": 5.0, "thruster": "T1", "kind": "off"}]))
    for name, e in res["planes"].items():
        nom, deg = e["nominal"]["projection"], e["degraded"]["projection"]
        assert contains(nom, deg, tol=REL).all(), name
        assert e["degraded"]["area"] < e["nominal"]["area"], name
    xy = res["planes"]["X-Y"]
    # T1 off: one 55-N generator left along (1, -1)/sqrt 2, two along (1, 1)/sqrt 2 -> 4 · 55 · 110
    assert xy["degraded"]["area"] == pytest.approx(4 * 55 * 110, rel=REL)
    assert xy["degraded"]["area"] == pytest.approx(xy["nominal"]["area"] / 2, rel=REL)
    # and it equals the brute-force hull of the faulted box
    Kd, lo, hi = degraded_box(K, f_min, f_max, res["thrusters"], [ab.model.scenario.Fault(5.0, "T1", "off")])
    assert lo[0] == hi[0] == 0.0
    assert same_vertex_set(xy["degraded"]["projection"], hull_polygon(Kd, lo, hi, ("X", "Y")), 1e-7)


def test_stuck_thruster_shifts_the_set(heavy, circle_data):
    _, K, _, _ = heavy
    off = envelopes(with_faults(circle_data, [{"time": 0.0, "thruster": "T1", "kind": "off"}]))
    stuck = envelopes(with_faults(circle_data, [{"time": 0.0, "thruster": "T1", "kind": "stuck", "value": 40.0}]))
    for name, e in stuck["planes"].items():
        a, b = idx(e["dofs"])
        shift = 40.0 * K[[a, b], 0]
        P_off, P_stuck = off["planes"][name]["degraded"]["projection"], e["degraded"]["projection"]
        assert same_vertex_set(P_stuck, P_off + shift, 1e-9 * np.abs(P_off).max())
        assert e["degraded"]["area"] == pytest.approx(off["planes"][name]["degraded"]["area"], rel=REL)
    assert np.linalg.norm(40.0 * K[:2, 0]) > 30  # X–Y moves visibly
    xy = stuck["planes"]["X-Y"]["degraded"]["projection"]
    # X = -60 N is reachable nominally and with T1 off, but not with T1 pushing +40 N
    assert contains(stuck["planes"]["X-Y"]["nominal"]["projection"], [-60.0, 0.0])
    assert contains(off["planes"]["X-Y"]["degraded"]["projection"], [-60.0, 0.0])
    assert not contains(xy, [-60.0, 0.0])


def test_efficiency_scales_column(heavy, circle_data):
    res = envelopes(with_faults(circle_data, [{"time": 0.0, "thruster": "T1", "kind": "efficiency", "value": 0.5}]))
    xy = res["planes"]["X-Y"]
    # generators along (1, -1): 55/2 + 55 instead of 110 -> area 4 · 82.5 · 110
    assert xy["degraded"]["area"] == pytest.approx(4 * 82.5 * 110, rel=REL)
    assert contains(xy["nominal"]["projection"], xy["degraded"]["projection"], tol=REL).all()


def test_degraded_box_matches_thruster_bank(heavy):
    """The degraded set contains every wrench the faulted ThrusterBank can produce, and its extreme
    points are produced by it (fault composition in file order, as the bank applies it)."""
    sc, K, f_min, f_max = heavy
    faults = (
        ab.model.scenario.Fault(0.0, "T2", "efficiency", 0.5),
        ab.model.scenario.Fault(0.0, "T2", "stuck", 30.0),
        ab.model.scenario.Fault(0.0, "T3", "efficiency", 0.5),
        ab.model.scenario.Fault(0.0, "T5", "stuck", -20.0),
        ab.model.scenario.Fault(0.0, "T5", "efficiency", 0.5),
        ab.model.scenario.Fault(0.0, "T6", "efficiency", 0.25),
        ab.model.scenario.Fault(0.0, "T7", "off"),
    )
    Kd, lo, hi = degraded_box(K, f_min, f_max, sc.thrusters.names, faults)
    assert lo[1] == hi[1] == 30.0 and lo[4] == hi[4] == -10.0 and lo[6] == hi[6] == 0.0
    bank = ThrusterBank(f_min, f_max, np.zeros(8), sc.thrusters.names, faults, 0.01)
    rng = np.random.default_rng(3)
    cmds = np.vstack([rng.uniform(f_min, f_max, (200, 8)), np.where(rng.random((200, 8)) < 0.5, f_min, f_max)])
    for plane in DEFAULT_PLANES:
        a, b = idx(plane)
        poly = projection_polygon(Kd, lo, hi, plane)
        assert len(poly) >= 4 and area(poly) > 0
        taus = np.array([K[[a, b], :] @ bank.apply_faults(c.copy(), 1.0) for c in cmds])
        assert contains(poly, taus, tol=REL).all(), plane
        # every vertex is the bank's wrench for the box-vertex command that supports it
        n_out = lambda e: np.column_stack([e[:, 1], -e[:, 0]])
        dirs = n_out(np.roll(poly, -1, 0) - poly) + n_out(poly - np.roll(poly, 1, 0))
        for v, u in zip(poly, dirs):
            cmd = np.where(u @ Kd[[a, b], :] > 0, f_max, f_min)
            tau = K[[a, b], :] @ bank.apply_faults(cmd.copy(), 1.0)
            np.testing.assert_allclose(tau, v, atol=1e-9 * np.abs(poly).max())


# ---------------------------------------------------------------------------------------------
# Generic zonotopes: parallel and zero generators, degenerate cases, polygon utilities


@pytest.mark.parametrize("seed", range(6))
def test_projection_random_with_parallel_and_zero_generators(seed):
    rng = np.random.default_rng(seed)
    K = rng.normal(size=(6, 7))
    K[:, 3] = -2.5 * K[:, 0]  # antiparallel copy
    K[:, 4] = 0.7 * K[:, 1]  # parallel copy
    K[[0, 1], 5] = 0.0  # zero generator in the X-Y plane
    f_min = -rng.uniform(1, 50, 7)
    f_max = rng.uniform(1, 80, 7)
    f_min[6] = f_max[6] = 12.0  # zero-width (stuck-like): shifts, no generator
    P = projection_polygon(K, f_min, f_max, ("X", "Y"))
    H = hull_polygon(K, f_min, f_max, ("X", "Y"))
    assert len(P) == 2 * 3  # directions left: {0, 3}, {1, 4}, {2}
    assert signed_area(P) > 0
    assert abs(area(P) - area(H)) <= REL * area(H)
    assert same_vertex_set(P, H, REL * np.abs(H).max())


def test_degenerate_projections():
    K = np.zeros((6, 3))
    K[0] = [1.0, -2.0, 0.0]  # only X: a segment on the X axis
    P = projection_polygon(K, [-1, -1, -1], [2, 2, 2], ("X", "Y"))
    assert P.shape == (2, 2)
    np.testing.assert_allclose(sorted(P[:, 0]), [-5.0, 4.0])
    np.testing.assert_allclose(hull_polygon(K, [-1, -1, -1], [2, 2, 2], ("X", "Y"))[:, 0].min(), -5.0)
    Q = projection_polygon(K, [3, 3, 3], [3, 3, 3], ("X", "Y"))
    np.testing.assert_allclose(Q, [[-3.0, 0.0]])
    assert area(P) == 0.0 and contains(P, [0.0, 0.0]) and not contains(P, [0.0, 0.1])


def test_area_and_contains():
    sq = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], float)
    assert area(sq) == 2.0 and area(sq[::-1]) == 2.0
    assert contains(sq, [1, 0.5]) and contains(sq, [2, 1]) and not contains(sq, [2.01, 0.5])
    np.testing.assert_array_equal(contains(sq, [[1, 1], [-0.1, 0]]), [True, False])


def test_slice_with_unattainable_fixed_gives_zero(heavy):
    _, K, f_min, f_max = heavy
    S = slice_polygon(K, f_min, f_max, ("X", "Y"), directions=8, fixed={"Z": 1000.0})
    assert np.all(S == 0.0)
    T = slice_polygon(K, f_min, f_max, ("X", "Y"), directions=8, fixed={"Z": -100.0})
    assert np.all(np.linalg.norm(T, axis=1) > 0)
    with pytest.raises(ValueError):
        slice_polygon(K, f_min, f_max, ("X", "Y"), fixed={"X": 1.0})


def test_parse_planes():
    assert parse_planes("X-Y, Z-M") == (("X", "Y"), ("Z", "M"))
    with pytest.raises(ValueError, match="'X-X'.*\n.*'Q-Y'"):
        parse_planes("X-X,Q-Y")


# ---------------------------------------------------------------------------------------------
# Result and figure


def test_envelopes_nominal_only_and_plot(heavy, tmp_path):
    sc = heavy[0]
    res = envelopes(sc, planes=(("X", "Y"), ("Z", "K")), slices=True, directions=36)
    assert set(res["planes"]) == {"X-Y", "Z-K"} and res["faults"] == []
    assert all(e["degraded"] is None for e in res["planes"].values())
    assert res["planes"]["Z-K"]["units"] == ("N", "N m")
    assert res["planes"]["X-Y"]["nominal"]["slice"].shape == (36, 2)
    out = plot_envelopes(res, tmp_path / "fig" / "env.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in (tmp_path / "fig").iterdir()] == ["env.png"]  # atomic: no temp left


def test_plot_degraded(circle_data, tmp_path):
    res = envelopes(
        with_faults(circle_data, [{"time": 1.0, "thruster": "T5", "kind": "off"}]), slices=True, directions=24
    )
    assert res["faults"] == ["T5 off"]
    out = plot_envelopes(res, tmp_path / "env.png")
    assert out.stat().st_size > 20_000
