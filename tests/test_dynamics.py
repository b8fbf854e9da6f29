"""Cross-checks of the DH Newton-Euler model, Fossen's body-frame model, the plant and the rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from allocbench.dynamics import dh, hydro, plant
from allocbench.model import rotations as rot
from allocbench.model.scenario import Vehicle

N_STATES = 60
MAX_PITCH = math.radians(60.0)


# ----------------------------------------------------------------------------- helpers


def bluerov2_heavy(**changes) -> Vehicle:
    params = dict(
        name="BlueROV2 Heavy",
        mass=13.5,
        inertia=np.diag([0.26, 0.23, 0.37]),
        center_of_gravity=[0.0, 0.0, 0.0],
        center_of_buoyancy=[0.0, 0.0, -0.01],
        buoyancy=131.6,
        added_mass=np.diag([6.36, 7.12, 18.68, 0.189, 0.135, 0.222]),
        linear_damping=[13.7, 0.0, 33.0, 0.0, 0.8, 0.0],
        quadratic_damping=[141.0, 217.0, 190.0, 1.19, 0.47, 1.5],
        gravity=9.82,
    )
    params.update(changes)
    return Vehicle(**params)


def coupled_vehicle() -> Vehicle:
    """Non-diagonal SPD inertia, full symmetric PD added mass, CG and CB off every axis."""
    rng = np.random.default_rng(12345)
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(6, 6))
    return Vehicle(
        name="coupled",
        mass=21.0,
        inertia=0.3 * A @ A.T + 0.2 * np.eye(3),
        center_of_gravity=[0.03, -0.02, 0.06],
        center_of_buoyancy=[-0.01, 0.025, -0.04],
        buoyancy=200.0,
        added_mass=B @ B.T + 0.5 * np.eye(6),
        linear_damping=rng.uniform(1.0, 20.0, 6),
        quadratic_damping=rng.uniform(1.0, 50.0, 6),
        gravity=9.81,
    )


VEHICLES = {"bluerov2": bluerov2_heavy(), "coupled": coupled_vehicle()}
CURRENTS = {"still": np.zeros(3), "current": rot.current_ned(0.5, math.radians(20.0), math.radians(-35.0))}


def random_states(seed: int, n: int = N_STATES):
    """(eta, nu, nu_dot) with |theta| < 60 deg."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        eta = np.concatenate(
            (
                rng.uniform(-10.0, 10.0, 3),
                [rng.uniform(-np.pi, np.pi), rng.uniform(-MAX_PITCH, MAX_PITCH), rng.uniform(-np.pi, np.pi)],
            )
        )
        yield eta, rng.normal(scale=[1, 1, 1, 0.8, 0.8, 0.8]), rng.normal(scale=[1, 1, 1, 2, 2, 2])


def R_of(eta) -> np.ndarray:
    return rot.rot_zyx(*eta[3:])


def euler_jacobian(eta) -> np.ndarray:
    """J(eta) = diag(R_zyx, T_zyx)."""
    J = np.zeros((6, 6))
    J[:3, :3] = R_of(eta)
    J[3:, 3:] = rot.euler_rate_matrix(eta[3], eta[4])
    return J


def permutation() -> np.ndarray:
    """P with q = P eta."""
    P = np.zeros((6, 6))
    P[np.arange(6), dh.ETA_INDEX] = 1.0
    return P


def rel_err(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))


def gvect(vehicle: Vehicle, phi: float, theta: float) -> np.ndarray:
    """Fossen's Euler-angle form of g(eta) (gvect.m), independent of hydro's rotation-matrix form."""
    W, B = vehicle.weight, vehicle.buoyancy
    xg, yg, zg = vehicle.center_of_gravity
    xb, yb, zb = vehicle.center_of_buoyancy
    sth, cth, sphi, cphi = math.sin(theta), math.cos(theta), math.sin(phi), math.cos(phi)
    return np.array(
        [
            (W - B) * sth,
            -(W - B) * cth * sphi,
            -(W - B) * cth * cphi,
            -(yg * W - yb * B) * cth * cphi + (zg * W - zb * B) * cth * sphi,
            (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cphi,
            -(xg * W - xb * B) * cth * sphi - (yg * W - yb * B) * sth,
        ]
    )


# ----------------------------------------------------------------------------- (1) DH == Fossen


@pytest.mark.parametrize("current", CURRENTS, ids=list(CURRENTS))
@pytest.mark.parametrize("vehicle", VEHICLES, ids=list(VEHICLES))
def test_dh_body_wrench_equals_fossen(vehicle, current):
    veh, U_c = VEHICLES[vehicle], CURRENTS[current]
    worst = 0.0
    for eta, nu, nu_dot in random_states(seed=1):
        tau_dh = dh.body_wrench(veh, eta, nu, nu_dot, U_c)
        tau_f = hydro.body_wrench_fossen(veh, R_of(eta), nu, nu_dot, U_c)
        worst = max(worst, rel_err(tau_dh, tau_f))
    assert worst < 1e-9


@pytest.mark.parametrize("current", CURRENTS, ids=list(CURRENTS))
@pytest.mark.parametrize("vehicle", VEHICLES, ids=list(VEHICLES))
def test_dh_joint_forces_are_jacobian_transpose_of_body_wrench(vehicle, current):
    veh, U_c = VEHICLES[vehicle], CURRENTS[current]
    for eta, nu, nu_dot in random_states(seed=2, n=20):
        res = dh.inverse_dynamics(veh, eta, nu, nu_dot, U_c)
        tau_f = hydro.body_wrench_fossen(veh, R_of(eta), nu, nu_dot, U_c)
        J_b = dh.body_jacobian(dh.joint_coordinates(eta))
        np.testing.assert_allclose(res.joint_forces, J_b.T @ tau_f, rtol=0, atol=1e-9 * np.linalg.norm(tau_f))
        # prismatic joints carry the NED force components (Z, X, Y)
        f_ned = R_of(eta) @ tau_f[:3]
        np.testing.assert_allclose(res.joint_forces[:3], f_ned[[2, 0, 1]], rtol=0, atol=1e-9 * np.linalg.norm(tau_f))


def test_inverse_dynamics_recovers_nu_and_nu_dot():
    """The forward recursion on (q, q_dot, q_ddot) from joint_rates returns the input nu, nu_dot (checks J_dot)."""
    for eta, nu, nu_dot in random_states(seed=3):
        res = dh.inverse_dynamics(VEHICLES["coupled"], eta, nu, nu_dot)
        np.testing.assert_allclose(res.nu, nu, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.nu_dot, nu_dot, rtol=0, atol=1e-11)


# ----------------------------------------------------------------------------- (2) kinematics


def test_chain_rotation_and_position_match_eta():
    for eta, _, _ in random_states(seed=4):
        R_nb, p = dh.forward_kinematics(dh.joint_coordinates(eta))
        np.testing.assert_allclose(R_nb, R_of(eta), rtol=0, atol=1e-12)
        np.testing.assert_allclose(p, eta[:3], rtol=0, atol=1e-12)


def test_link_rotations_compose_to_euler_rotation_with_tool_frame():
    for eta, _, _ in random_states(seed=5, n=20):
        R = np.eye(3)
        for R_i in dh.link_transforms(dh.joint_coordinates(eta))[0]:
            R = R @ R_i
        np.testing.assert_allclose(R @ dh.R_6B, R_of(eta), rtol=0, atol=1e-12)


def test_prismatic_joint_axes_are_inertial_z_x_y():
    for eta, _, _ in random_states(seed=6, n=20):
        rotations, _ = dh.link_transforms(dh.joint_coordinates(eta))
        R_01 = rotations[0]
        R_02 = R_01 @ rotations[1]
        axes = [np.array([0.0, 0.0, 1.0]), R_01[:, 2], R_02[:, 2]]  # z0, z1, z2 in frame 0
        np.testing.assert_allclose(np.array(axes), [[0, 0, 1], [1, 0, 0], [0, 1, 0]], rtol=0, atol=1e-12)


def test_forward_recursion_nu_equals_body_jacobian_times_q_dot():
    rng = np.random.default_rng(7)
    for eta, _, _ in random_states(seed=7, n=20):
        q = dh.joint_coordinates(eta)
        q_dot, q_ddot = rng.normal(size=6), rng.normal(size=6)
        fwd = dh.forward_recursion(q, q_dot, q_ddot)
        np.testing.assert_allclose(fwd.nu, dh.body_jacobian(q) @ q_dot, rtol=0, atol=1e-12)


def test_body_jacobian_is_permuted_inverse_euler_jacobian():
    P = permutation()
    for eta, _, _ in random_states(seed=8, n=20):
        J_b = dh.body_jacobian(dh.joint_coordinates(eta))
        np.testing.assert_allclose(J_b @ P, np.linalg.inv(euler_jacobian(eta)), rtol=0, atol=1e-12)


def test_forward_recursion_nu_dot_matches_central_differences():
    rng = np.random.default_rng(9)
    eps = 1e-6
    for eta, _, _ in random_states(seed=9, n=20):
        q = dh.joint_coordinates(eta)
        q_dot, q_ddot = rng.normal(size=6), rng.normal(size=6)

        def nu_at(t):
            return dh.forward_recursion(q + q_dot * t + 0.5 * q_ddot * t**2, q_dot + q_ddot * t, np.zeros(6)).nu

        fd = (nu_at(eps) - nu_at(-eps)) / (2 * eps)
        np.testing.assert_allclose(dh.forward_recursion(q, q_dot, q_ddot).nu_dot, fd, rtol=0, atol=1e-7)


def test_joint_rates_match_euler_kinematics_and_finite_differences():
    """q_dot = P J(eta) nu; q_ddot = d/dt (P J(eta(t)) nu(t)) by central differences."""
    P, eps = permutation(), 1e-6
    for eta, nu, nu_dot in random_states(seed=10, n=20):
        q_dot, q_ddot = dh.joint_rates(eta, nu, nu_dot)
        np.testing.assert_allclose(q_dot, P @ euler_jacobian(eta) @ nu, rtol=0, atol=1e-12)
        eta_dot = euler_jacobian(eta) @ nu

        def q_dot_at(t):
            return P @ euler_jacobian(eta + eta_dot * t) @ (nu + nu_dot * t)

        fd = (q_dot_at(eps) - q_dot_at(-eps)) / (2 * eps)
        np.testing.assert_allclose(q_ddot, fd, rtol=0, atol=1e-6)


# A general chain (offsets, twists, prismatic joints after revolute ones) exercises recursion terms that
# vanish for the vehicle chain: the prismatic Coriolis term and the moment transfer across p*_i.
GENERAL_TABLE = (
    dh.DHJoint(dh.REVOLUTE, 0.1, 0.2, 0.3, 0.7),
    dh.DHJoint(dh.PRISMATIC, 0.4, 0.05, 0.1, -1.1),
    dh.DHJoint(dh.REVOLUTE, -0.2, -0.1, 0.2, 0.5),
    dh.DHJoint(dh.PRISMATIC, -0.3, 0.0, 0.0, 1.3),
    dh.DHJoint(dh.REVOLUTE, 0.0, 0.1, 0.15, -0.8),
    dh.DHJoint(dh.REVOLUTE, 0.3, 0.0, 0.0, 0.0),  # a = d = 0: n_6 is about o_6
)


def test_general_chain_velocities_and_accelerations_match_finite_differences():
    rng = np.random.default_rng(24)
    eps = 1e-5
    for _ in range(10):
        q, q_dot, q_ddot = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)

        def pose(t):
            return dh.forward_kinematics(q + q_dot * t + 0.5 * q_ddot * t**2, GENERAL_TABLE)

        def nu_at(t):
            q_t, q_dot_t = q + q_dot * t + 0.5 * q_ddot * t**2, q_dot + q_ddot * t
            return dh.forward_recursion(q_t, q_dot_t, np.zeros(6), GENERAL_TABLE).nu

        fwd = dh.forward_recursion(q, q_dot, q_ddot, GENERAL_TABLE)
        (R_p, p_p), (R_0, p_0), (R_m, p_m) = pose(eps), pose(0.0), pose(-eps)
        np.testing.assert_allclose(fwd.R_nb, R_0, rtol=0, atol=1e-14)
        # nu = [R^T p_dot; omega] with S(omega) = R^T R_dot; classical acceleration a_b = R^T p_ddot
        np.testing.assert_allclose(fwd.nu[:3], R_0.T @ (p_p - p_m) / (2 * eps), rtol=0, atol=1e-8)
        np.testing.assert_allclose(rot.skew(fwd.nu[3:]), R_0.T @ (R_p - R_m) / (2 * eps), rtol=0, atol=1e-8)
        h = 1e-4  # second difference: larger step against round-off
        p_dd = (pose(h)[1] - 2 * p_0 + pose(-h)[1]) / h**2
        np.testing.assert_allclose(fwd.accel_body, R_0.T @ p_dd, rtol=0, atol=1e-6)
        np.testing.assert_allclose(fwd.nu_dot, (nu_at(eps) - nu_at(-eps)) / (2 * eps), rtol=0, atol=1e-8)
        np.testing.assert_allclose(fwd.nu, dh.body_jacobian(q, GENERAL_TABLE) @ q_dot, rtol=0, atol=1e-12)


def test_general_chain_backward_recursion_is_jacobian_transpose():
    """Virtual power: tau_q = J_b^T [f_b; n_b] for the wrench transmitted into the last link."""
    rng = np.random.default_rng(25)
    for _ in range(10):
        q, f_b, n_b = rng.normal(size=6), rng.normal(size=3), rng.normal(size=3)
        rotations, offsets = dh.link_transforms(q, GENERAL_TABLE)
        tau_q, forces, moments = dh.backward_recursion(rotations, offsets, dh.R_6B @ f_b, dh.R_6B @ n_b, GENERAL_TABLE)
        J_b = dh.body_jacobian(q, GENERAL_TABLE)
        np.testing.assert_allclose(tau_q, J_b.T @ np.concatenate((f_b, n_b)), rtol=0, atol=1e-12)
        assert len(forces) == len(moments) == 6


# ----------------------------------------------------------------------------- (3) steady helix


@pytest.mark.parametrize("model", ["dh", "fossen"])
def test_steady_helix_closed_form(model):
    z_g = 0.02
    veh = bluerov2_heavy(center_of_gravity=[0.0, 0.0, z_g])
    m, W, B = veh.mass, veh.weight, veh.buoyancy
    A11, A33 = veh.added_mass[0, 0], veh.added_mass[2, 2]
    u, w, r = 0.4, 0.15, 0.3
    nu = np.array([u, 0.0, w, 0.0, 0.0, r])
    eta = np.array([1.0, -2.0, 3.0, 0.0, 0.0, 0.7])
    coriolis = np.array([0.0, (m + A11) * u * r, 0.0, -m * z_g * u * r, (A11 - A33) * u * w, 0.0])
    damping = (veh.linear_damping + veh.quadratic_damping * np.abs(nu)) * nu
    expected = coriolis + damping + np.array([0.0, 0.0, -(W - B), 0.0, 0.0, 0.0])
    if model == "dh":
        tau = dh.body_wrench(veh, eta, nu, np.zeros(6))
    else:
        tau = hydro.body_wrench_fossen(veh, R_of(eta), nu, np.zeros(6))
    np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- (4) hydrostatics


@pytest.mark.parametrize("model", ["dh", "fossen"])
def test_hydrostatic_equilibrium_level(model):
    # CG and CB on the body z axis through CO (otherwise W != B gives a moment about CO)
    veh = bluerov2_heavy(center_of_gravity=[0.0, 0.0, 0.03], center_of_buoyancy=[0.0, 0.0, -0.01])
    eta = np.array([3.0, 4.0, 5.0, 0.0, 0.0, 1.2])
    zero = np.zeros(6)
    if model == "dh":
        tau = dh.body_wrench(veh, eta, zero, zero)
    else:
        tau = hydro.body_wrench_fossen(veh, R_of(eta), zero, zero)
    W, B = veh.weight, veh.buoyancy
    np.testing.assert_allclose(tau, [0.0, 0.0, -(W - B), 0.0, 0.0, 0.0], rtol=0, atol=1e-12)
    assert tau[2] < 0  # BlueROV2 Heavy is heavier than buoyant: thrusters must push up (-z in NED)


def test_righting_moment_sign_rolled_and_pitched():
    veh = bluerov2_heavy()  # CB 1 cm above CG
    B, zero = veh.buoyancy, np.zeros(6)
    roll = dh.body_wrench(veh, [0, 0, 0, 0.3, 0.0, 0.5], zero, zero)
    pitch = dh.body_wrench(veh, [0, 0, 0, 0.0, 0.3, 0.5], zero, zero)
    # Holding the vehicle rolled starboard-down needs a positive roll moment: gravity/buoyancy right it.
    assert roll[3] == pytest.approx(0.01 * B * math.sin(0.3), rel=1e-12)
    assert roll[3] > 0 and abs(roll[4]) < 1e-12 and abs(roll[5]) < 1e-12
    assert pitch[4] == pytest.approx(0.01 * B * math.sin(0.3), rel=1e-12)
    assert pitch[4] > 0 and abs(pitch[3]) < 1e-12


def test_restoring_force_matches_euler_form():
    for veh in VEHICLES.values():
        for eta, _, _ in random_states(seed=11, n=20):
            np.testing.assert_allclose(
                hydro.restoring_force(veh, R_of(eta)), gvect(veh, eta[3], eta[4]), rtol=0, atol=1e-12
            )


# ----------------------------------------------------------------------------- Fossen building blocks


def test_rigid_body_mass_gives_momentum_about_co():
    veh = VEHICLES["coupled"]
    M = hydro.rigid_body_mass(veh)
    r_g, m = veh.center_of_gravity, veh.mass
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    for _, nu, _ in random_states(seed=12, n=10):
        v, w = nu[:3], nu[3:]
        p_lin = m * (v + np.cross(w, r_g))  # linear momentum (CG velocity)
        h_co = veh.inertia @ w + np.cross(r_g, p_lin)  # angular momentum about CO
        np.testing.assert_allclose(M @ nu, np.concatenate((p_lin, h_co)), rtol=0, atol=1e-12)


def test_coriolis_is_skew_symmetric_and_uses_symmetric_part():
    rng = np.random.default_rng(13)
    M = VEHICLES["coupled"].added_mass
    A = rng.normal(size=(6, 6))
    for _, nu, _ in random_states(seed=13, n=10):
        C = hydro.coriolis(M, nu)
        np.testing.assert_allclose(C, -C.T, rtol=0, atol=1e-14)
        np.testing.assert_allclose(hydro.coriolis(M + (A - A.T), nu), C, rtol=0, atol=1e-12)
        # C(nu) nu = nu x* (M nu)
        p = M @ nu
        expected = np.concatenate((np.cross(nu[3:], p[:3]), np.cross(nu[:3], p[:3]) + np.cross(nu[3:], p[3:])))
        np.testing.assert_allclose(C @ nu, expected, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- (7) current identity


@pytest.mark.parametrize("vehicle", VEHICLES, ids=list(VEHICLES))
def test_rigid_body_terms_invariant_under_constant_current(vehicle):
    veh, U_c = VEHICLES[vehicle], CURRENTS["current"]
    M = hydro.rigid_body_mass(veh)
    for eta, nu, nu_dot in random_states(seed=14, n=30):
        v_c = hydro.current_body(R_of(eta), U_c)
        nu_r = nu - np.concatenate((v_c, np.zeros(3)))
        nu_r_dot = nu_dot + np.concatenate((np.cross(nu[3:], v_c), np.zeros(3)))
        lhs = M @ nu_dot + hydro.coriolis(M, nu) @ nu
        rhs = M @ nu_r_dot + hydro.coriolis(M, nu_r) @ nu_r
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-12 * max(1.0, np.linalg.norm(lhs)))


def test_current_changes_the_wrench():
    """Guard: the current must actually enter both models (otherwise the equivalence test is vacuous)."""
    veh = VEHICLES["bluerov2"]
    eta, nu, nu_dot = next(random_states(seed=15, n=1))
    still = dh.body_wrench(veh, eta, nu, nu_dot)
    moving = dh.body_wrench(veh, eta, nu, nu_dot, CURRENTS["current"])
    assert np.linalg.norm(moving - still) > 1.0


# ----------------------------------------------------------------------------- (5) round trip


@pytest.mark.parametrize("current", CURRENTS, ids=list(CURRENTS))
@pytest.mark.parametrize("vehicle", VEHICLES, ids=list(VEHICLES))
def test_forward_dynamics_then_dh_inverse_dynamics_round_trip(vehicle, current):
    veh, U_c = VEHICLES[vehicle], CURRENTS[current]
    rng = np.random.default_rng(16)
    for eta, nu, _ in random_states(seed=16, n=30):
        tau = rng.normal(scale=[40, 40, 40, 5, 5, 5])
        nu_dot = plant.forward_dynamics(veh, R_of(eta), nu, tau, U_c)
        assert rel_err(dh.body_wrench(veh, eta, nu, nu_dot, U_c), tau) < 1e-9


# ----------------------------------------------------------------------------- (6) plant


def test_state_eta_round_trip():
    for eta, nu, _ in random_states(seed=17, n=20):
        x = plant.state_from_eta(eta, nu)
        assert x.shape == (13,)
        assert np.linalg.norm(x[3:7]) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(plant.eta_from_state(x), eta, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x[7:], nu, rtol=0, atol=0)


def test_state_derivative_kinematics():
    veh = VEHICLES["coupled"]
    for eta, nu, _ in random_states(seed=18, n=10):
        x = plant.state_from_eta(eta, nu)
        tau = np.arange(6.0)
        xd = plant.state_derivative(veh, x, tau, CURRENTS["current"])
        np.testing.assert_allclose(xd[:3], R_of(eta) @ nu[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            xd[7:], plant.forward_dynamics(veh, R_of(eta), nu, tau, CURRENTS["current"]), rtol=0, atol=1e-12
        )


def _constant_wrench_case():
    veh = VEHICLES["bluerov2"]
    x0 = plant.state_from_eta([0.0, 0.0, 1.0, 0.2, -0.1, 0.5], [0.3, -0.1, 0.05, 0.2, -0.3, 0.4])
    tau = np.array([25.0, -10.0, 8.0, 1.5, -1.0, 2.0])
    return veh, x0, tau, CURRENTS["current"]


def test_rk4_keeps_quaternion_unit():
    veh, x, tau, U_c = _constant_wrench_case()
    for _ in range(300):
        x = plant.rk4_step(veh, x, tau, U_c, 0.05)
        assert abs(np.linalg.norm(x[3:7]) - 1.0) < 1e-14
    assert np.all(np.isfinite(x))


def test_rk4_substeps_equal_repeated_steps():
    veh, x0, tau, U_c = _constant_wrench_case()
    x_sub = plant.rk4_step(veh, x0, tau, U_c, 0.02, substeps=2)
    x_rep = plant.rk4_step(veh, plant.rk4_step(veh, x0, tau, U_c, 0.01), tau, U_c, 0.01)
    np.testing.assert_allclose(x_sub, x_rep, rtol=0, atol=1e-15)


def test_rk4_matches_solve_ivp_constant_wrench():
    veh, x0, tau, U_c = _constant_wrench_case()
    dt, n = 0.01, 200
    t_eval = dt * np.arange(1, n + 1)
    ref = solve_ivp(
        lambda t, x: plant.state_derivative(veh, x, tau, U_c),
        (0.0, t_eval[-1]),
        x0,
        method="DOP853",
        rtol=1e-10,
        atol=1e-12,
        t_eval=t_eval,
    )
    assert ref.success
    x, worst = x0, 0.0
    for k in range(n):
        x = plant.rk4_step(veh, x, tau, U_c, dt)
        worst = max(worst, np.max(np.abs(x - ref.y[:, k])))
    assert worst < 1e-6
    assert np.linalg.norm(x[:3] - x0[:3]) > 0.5  # the vehicle actually moved


# ----------------------------------------------------------------------------- (8) rotations


def test_skew_and_cross():
    rng = np.random.default_rng(19)
    for _ in range(10):
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(rot.skew(a) @ b, np.cross(a, b), rtol=0, atol=1e-15)
        np.testing.assert_allclose(rot.cross(a, b), np.cross(a, b), rtol=0, atol=1e-15)


def test_rot_zyx_is_product_of_elementary_rotations():
    def Rx(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def Ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def Rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    for eta, _, _ in random_states(seed=20, n=10):
        phi, theta, psi = eta[3:]
        np.testing.assert_allclose(rot.rot_zyx(phi, theta, psi), Rz(psi) @ Ry(theta) @ Rx(phi), rtol=0, atol=1e-15)


def test_euler_quaternion_rotation_round_trips():
    for eta, _, _ in random_states(seed=21, n=50):
        angles = eta[3:]
        R = rot.rot_zyx(*angles)
        q = rot.quat_from_euler(*angles)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(rot.rot_from_quat(q), R, rtol=0, atol=1e-14)
        np.testing.assert_allclose(rot.euler_from_rot(R), angles, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rot.euler_from_quat(q), angles, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rot.euler_from_quat(-q), angles, rtol=0, atol=1e-12)  # double cover


def test_euler_rate_matrix_and_derivative():
    """R^T dR/dt = S(omega) with Theta_dot = T omega; T_dot from central differences."""
    rng = np.random.default_rng(22)
    eps = 1e-6
    for eta, nu, _ in random_states(seed=22, n=20):
        angles, omega = eta[3:], nu[3:]
        rates = rot.euler_rate_matrix(*angles[:2]) @ omega
        R_dot = (rot.rot_zyx(*(angles + eps * rates)) - rot.rot_zyx(*(angles - eps * rates))) / (2 * eps)
        np.testing.assert_allclose(rot.rot_zyx(*angles).T @ R_dot, rot.skew(omega), rtol=0, atol=1e-8)
        d = rng.normal(size=2)
        T_fd = (rot.euler_rate_matrix(*(angles[:2] + eps * d)) - rot.euler_rate_matrix(*(angles[:2] - eps * d))) / (
            2 * eps
        )
        np.testing.assert_allclose(rot.euler_rate_matrix_dot(*angles[:2], *d), T_fd, rtol=0, atol=1e-7)


def test_quat_rate_matches_rotation_kinematics():
    eps = 1e-6
    for eta, nu, _ in random_states(seed=23, n=20):
        q, omega = rot.quat_from_euler(*eta[3:]), nu[3:]
        q_dot = rot.quat_rate(q, omega)
        assert abs(q @ q_dot) < 1e-15  # norm preserving
        R_dot = (rot.rot_from_quat(q + eps * q_dot) - rot.rot_from_quat(q - eps * q_dot)) / (2 * eps)
        np.testing.assert_allclose(rot.rot_from_quat(q).T @ R_dot, rot.skew(omega), rtol=0, atol=1e-8)


def test_wrap_angle():
    pi = math.pi
    assert rot.wrap_angle(0.0) == 0.0
    assert isinstance(rot.wrap_angle(1.0), float)
    assert rot.wrap_angle(pi) == -pi
    assert rot.wrap_angle(-pi) == -pi
    assert rot.wrap_angle(3 * pi / 2) == pytest.approx(-pi / 2, abs=1e-15)
    assert rot.wrap_angle(-3 * pi / 2) == pytest.approx(pi / 2, abs=1e-15)
    assert rot.wrap_angle(np.nextafter(-pi, -4.0)) < pi
    a = np.linspace(-50.0, 50.0, 10001)
    w = rot.wrap_angle(a)
    assert isinstance(w, np.ndarray) and w.shape == a.shape
    assert np.all(w >= -pi) and np.all(w < pi)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)


def test_current_ned_paper_eq3():
    U = 0.7
    np.testing.assert_allclose(rot.current_ned(U, 0.0, 0.0), [U, 0, 0], atol=1e-15)
    np.testing.assert_allclose(rot.current_ned(U, 0.0, math.pi / 2), [0, U, 0], atol=1e-15)
    np.testing.assert_allclose(rot.current_ned(U, math.pi / 2, 0.0), [0, 0, U], atol=1e-15)
    a, b = 0.3, -0.4
    c = rot.current_ned(U, a, b)
    np.testing.assert_allclose(c, U * np.array([math.cos(a) * math.cos(b), math.sin(b), math.sin(a) * math.cos(b)]))
    assert np.linalg.norm(c) == pytest.approx(U, rel=1e-15)
