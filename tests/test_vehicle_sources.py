"""Bundled vehicle data against its primary sources: each expected number below is written from the source
file it cites (repository, path, commit), not from the vehicle file under test."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import allocbench as ab
from allocbench.model.scenario import Vehicle
from allocbench.model.thrusters import attainable_maxima, configuration_matrix, thrust_limits
from conftest import SCENARIOS
from test_vehicle_files import TOP
from test_vehicle_files import load_bare as bare

S = np.diag([1.0, -1.0, -1.0])  # FLU <-> FRD


def directions(sc) -> np.ndarray:
    return np.array([u.direction for u in sc.thrusters.units])


def positions(sc) -> np.ndarray:
    return np.array([u.position for u in sc.thrusters.units])


def rot_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """SDF / URDF fixed-axis rpy: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


# --------------------------------------------------------------------------------------------
# RexROV: uuvsimulator/uuv_simulator @ bfb40cb1, uuv_descriptions/urdf/rexrov.gazebo.xacro <added_mass>,
# row by row as printed. HydrodynamicModel.cc (same commit) applies it to ToNED(velocity), i.e. in FRD.
REXROV_XACRO_ADDED_MASS = [
    [779.79, -6.8773, -103.32, 8.5426, -165.54, -7.8033],
    [-6.8773, 1222, 51.29, 409.44, -5.8488, 62.726],
    [-103.32, 51.29, 3659.9, 6.1112, -386.42, 10.774],
    [8.5426, 409.44, 6.1112, 534.9, -10.027, 21.019],
    [-165.54, -5.8488, -386.42, -10.027, 842.69, -1.1162],
    [-7.8033, 62.726, 10.775, 21.019, -1.1162, 224.32],
]


def test_rexrov_added_mass_is_the_xacro_matrix_as_printed():
    """No FLU -> FRD flip: the source's plugin already works in FRD. Only the printed (3, 6) / (6, 3)
    asymmetry, 10.774 vs 10.775, is replaced by its mean."""
    want = np.array(REXROV_XACRO_ADDED_MASS, dtype=float)
    want[2, 5] = want[5, 2] = 10.7745
    M_A = bare("rexrov").vehicle.added_mass
    np.testing.assert_array_equal(M_A, want)
    # the eight coupling pairs a S6 M S6 flip would change keep the source's signs
    for i, j in ((0, 1), (0, 2), (0, 4), (0, 5), (1, 3), (2, 3), (3, 4), (3, 5)):
        assert M_A[i, j] == M_A[j, i] == REXROV_XACRO_ADDED_MASS[i][j], (i, j)


def test_rexrov_rigid_body_and_damping_follow_their_source_frames():
    """rexrov_base.xacro inertia (FLU link frame, applied by Gazebo) becomes S I S; the damping
    diagonals (rexrov.gazebo.xacro, signed derivatives) are their magnitudes; cob (0, 0, 0.3) FLU."""
    v = bare("rexrov").vehicle
    I_flu = np.array([[525.39, 1.44, 33.41], [1.44, 794.20, 2.6], [33.41, 2.6, 691.23]])
    np.testing.assert_allclose(v.inertia, S @ I_flu @ S, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(v.linear_damping, [74.82, 69.48, 728.4, 268.8, 309.77, 105.0])
    np.testing.assert_array_equal(v.quadratic_damping, [748.22, 992.53, 1821.01, 672.0, 774.44, 523.27])
    np.testing.assert_array_equal(v.center_of_buoyancy, S @ [0.0, 0.0, 0.3])


def test_rexrov_hold_needs_62_7_newton_per_near_vertical_thruster():
    """In the scenarios' fresh water W - B = 9.82 (1862.87 - 1000 * 1.83826) = 241.7 N; the minimum-norm
    allocation of that pure heave force puts it on the four near-vertical units (d_z = 0.96377):
    241.67 / (4 * 0.96377) = 62.69 N each, nothing on the horizontal ones."""
    sc = bare("rexrov")
    net = sc.vehicle.weight - sc.vehicle.buoyancy
    assert net == pytest.approx(9.82 * (1862.87 - 1000.0 * 1.83826), abs=1e-9)
    f = np.linalg.pinv(configuration_matrix(sc)) @ np.array([0.0, 0.0, -net, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(f[:4], [net / (4 * 0.96377025)] * 4, rtol=1e-7)
    assert f[:4] == pytest.approx([62.69] * 4, abs=0.005)
    np.testing.assert_allclose(f[4:], 0.0, atol=1e-9)


# --------------------------------------------------------------------------------------------
# BlueROV2 Heavy, CAD geometry. clydemcqueen/bluerov2_ignition @ 9ec0350c models/bluerov2_heavy/configs.yaml
# (thruster xyz and center_of_mass z = 0.011, FLU about the model origin) and model.sdf.in (thruster link
# rpy, joint axis (0, 0, -1)); Robotic-Decision-Making-Lab/blue @ 812fea60 bluerov2_heavy/urdf.xacro agrees.
D90, D45, D135 = math.pi / 2, math.pi / 4, 3 * math.pi / 4
CAD_POSES = [  # xyz (m), rpy (rad)
    ((0.14, -0.092, 0.0), (-D90, D90, -D45)),
    ((0.14, 0.092, 0.0), (-D90, D90, -D135)),
    ((-0.15, -0.092, 0.0), (-D90, D90, D45)),
    ((-0.15, 0.092, 0.0), (-D90, D90, D135)),
    ((0.118, -0.215, 0.064), (0.0, 0.0, 0.0)),
    ((0.118, 0.215, 0.064), (0.0, 0.0, 0.0)),
    ((-0.118, -0.215, 0.064), (0.0, 0.0, 0.0)),
    ((-0.118, 0.215, 0.064), (0.0, 0.0, 0.0)),
]
CAD_COM = np.array([0.0, 0.0, 0.011])
CAD_AXIS = np.array([0.0, 0.0, -1.0])

# ArduPilot/ardupilot @ adc9ca3c libraries/AP_Motors/AP_Motors6DOF.cpp, SUB_FRAME_VECTORED_6DOF, motors 1..8:
# (roll, pitch, yaw, throttle, forward, lateral)
ARDUSUB_6DOF = [
    (0, 0, 1, 0, -1, 1),
    (0, 0, -1, 0, -1, -1),
    (0, 0, -1, 0, 1, 1),
    (0, 0, 1, 0, 1, -1),
    (1, -1, 0, -1, 0, 0),
    (-1, -1, 0, -1, 0, 0),
    (1, 1, 0, -1, 0, 0),
    (-1, 1, 0, -1, 0, 0),
]


def ardusub_directions() -> np.ndarray:
    """Positive motor output pushes along (forward, lateral, -throttle) in FRD (throttle > 0 ascends)."""
    d = np.array([[fwd, lat, -thr] for _, _, _, thr, fwd, lat in ARDUSUB_6DOF], dtype=float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_cad_vehicle_geometry_equals_the_cad_models():
    sc = bare("bluerov2_heavy_cad")
    want_p = np.array([S @ (np.array(xyz) - CAD_COM) for xyz, _ in CAD_POSES])
    want_d = np.array([S @ rot_rpy(*rpy) @ CAD_AXIS for _, rpy in CAD_POSES])
    np.testing.assert_allclose(positions(sc), want_p, rtol=0, atol=1e-15)
    np.testing.assert_allclose(directions(sc), want_d, rtol=0, atol=1e-8)
    # horizontal thrusters 11 mm below the CoM (von Benzon: 85 mm)
    assert positions(sc)[:4, 2].tolist() == [0.011] * 4
    # and the CAD's joint axes are ArduSub's thrust directions, motor by motor
    np.testing.assert_allclose(want_d, ardusub_directions(), rtol=0, atol=1e-15)


def test_cad_vehicle_keeps_the_heavy_rigid_body_hydrodynamics_and_limits():
    cad, heavy = bare("bluerov2_heavy_cad"), bare("bluerov2_heavy")
    for key in ("mass", "buoyancy", "inertia", "center_of_gravity", "center_of_buoyancy", "added_mass"):
        np.testing.assert_array_equal(getattr(cad.vehicle, key), getattr(heavy.vehicle, key), err_msg=key)
    np.testing.assert_array_equal(cad.vehicle.quadratic_damping, heavy.vehicle.quadratic_damping)
    for a, b in zip(thrust_limits(cad), thrust_limits(heavy)):
        np.testing.assert_array_equal(a, b)


def test_physical_directions_are_the_ardusub_factors_and_the_negatives_of_von_benzon():
    physical, heavy = bare("bluerov2_heavy_physical"), bare("bluerov2_heavy")
    np.testing.assert_allclose(directions(physical), ardusub_directions(), rtol=0, atol=1e-8)
    np.testing.assert_array_equal(directions(physical), -directions(heavy))
    np.testing.assert_array_equal(positions(physical), positions(heavy))


def test_heave_maxima_of_the_two_conventions():
    """f in [-45, 65] N on four vertical units: von Benzon's up directions give 4 * 65 = 260 N up (-Z) and
    4 * 45 = 180 N down; the physical directions (forward thrust pushes down) the reverse."""
    for name, (up, down) in (("bluerov2_heavy", (260.0, 180.0)), ("bluerov2_heavy_physical", (180.0, 260.0))):
        sc = bare(name)
        z = attainable_maxima(configuration_matrix(sc), *thrust_limits(sc))[2]
        np.testing.assert_allclose(z, [-up, down], rtol=0, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("name", ["bluerov2_heavy_t200_circle_current", "bluerov2_heavy_t200_rate_limited"])
def test_t200_scenarios_push_the_strong_side_where_the_vehicle_does(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = ab.load_scenario(SCENARIOS / f"{name}.toml")
    assert {u.model for u in sc.thrusters.units} == {"t200"}
    np.testing.assert_allclose(directions(sc), ardusub_directions(), rtol=0, atol=1e-8)


# --------------------------------------------------------------------------------------------
# one rule for M_A: exactly symmetric, so the plant and the DH model use the same matrix


def test_an_added_mass_asymmetric_by_rounding_is_rejected_by_the_vehicle_and_the_loader(tmp_path):
    M = np.diag([6.36, 7.12, 18.68, 0.189, 0.135, 0.222])
    M[0, 4], M[4, 0] = 0.1, 0.1 + 1e-13  # within the old 1e-12 tolerance, so the plant and DH would differ
    heavy = bare("bluerov2_heavy").vehicle
    fields = {k: getattr(heavy, k) for k in ("name", "mass", "inertia", "center_of_gravity", "center_of_buoyancy")}
    fields |= {k: getattr(heavy, k) for k in ("buoyancy", "linear_damping", "quadratic_damping", "gravity")}
    with pytest.raises(ValueError, match=r"added_mass must be exactly symmetric: entry \(1, 5\) = 0.1 but"):
        Vehicle(added_mass=M, **fields)
    rows = ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in M)
    path = tmp_path / "s.toml"
    path.write_text(TOP + f'[vehicle]\nfile = "bluerov2_heavy"\nadded_mass = [{rows}]\n')
    with pytest.raises(ab.ScenarioError) as exc:
        ab.load_scenario(path)
    assert exc.value.problems == [
        "vehicle.added_mass: must be symmetric: entry (1, 5) = 0.1 but (5, 1) = 0.10000000000010001"
    ]


@pytest.mark.parametrize("name", ["bluerov2_heavy", "bluerov2", "rexrov", "bluerov2_heavy_wu2018"])
def test_the_plant_and_the_dh_model_use_the_same_added_mass(name):
    """sym(M_A) = M_A bit for bit for every bundled vehicle: the plant's packed C_A matrix is M_A."""
    from allocbench.dynamics import compiled
    from allocbench.dynamics.layout import M_A, M_A_SYM

    v = bare(name).vehicle
    p = compiled.vehicle_params(v)
    np.testing.assert_array_equal(p[M_A_SYM : M_A_SYM + 36], p[M_A : M_A + 36])
    np.testing.assert_array_equal(p[M_A : M_A + 36].reshape(6, 6), v.added_mass)


# --------------------------------------------------------------------------------------------
# the controller's model: Euler angles, exact up to the loop's 85 deg pitch guard


def test_dh_model_equals_the_fossen_form_up_to_the_pitch_guard():
    from allocbench.dynamics import dh, hydro
    from allocbench.model.rotations import rot_zyx
    from allocbench.sim.loop import DIVERGENCE_PITCH_RAD

    assert DIVERGENCE_PITCH_RAD == math.radians(85.0)
    v = bare("bluerov2_heavy").vehicle
    nu, nu_dot = np.array([0.5, 0.2, -0.1, 0.3, -0.2, 0.4]), np.array([0.1, -0.2, 0.3, 0.5, 0.4, -0.3])
    for deg in (0.0, 45.0, 85.0, 89.0, -89.0):
        eta = np.array([1.0, 2.0, 3.0, 0.2, math.radians(deg), 0.7])
        a = dh.body_wrench_reference(v, eta, nu, nu_dot)
        b = hydro.body_wrench_fossen(v, rot_zyx(0.2, math.radians(deg), 0.7), nu, nu_dot)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=str(deg))
    # 1e-8 rad from the singularity the Euler-rate terms lose about 0.1 N (the documented 0.14 N)
    eta = np.array([1.0, 2.0, 3.0, 0.2, math.pi / 2 - 1e-8, 0.7])
    a = dh.body_wrench_reference(v, eta, nu, nu_dot)
    b = hydro.body_wrench_fossen(v, rot_zyx(0.2, math.pi / 2 - 1e-8, 0.7), nu, nu_dot)
    assert 1e-3 < np.abs(a - b).max() < 1.0
