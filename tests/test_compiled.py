"""The numba kernels (dynamics.kernels via dynamics.compiled) equal the numpy references to 1e-12.

Public dispatch: dh.body_wrench, plant.rk4_step, plant.eta_from_state and ComputedTorque.wrench run the
kernels; dh.body_wrench_reference, plant.rk4_step_reference, plant.eta_from_state_reference,
plant.forward_dynamics, plant.state_derivative and ComputedTorque.wrench_reference are the references.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from allocbench.control import ComputedTorque
from allocbench.dynamics import compiled, dh, plant, warm_up
from allocbench.model import rotations as rot
from allocbench.model.scenario import Vehicle

N_STATES = 200
MAX_PITCH = math.radians(60.0)
TOL = 1e-12


def bluerov2_heavy() -> Vehicle:
    return Vehicle(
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


def coupled_vehicle() -> Vehicle:
    """Non-diagonal SPD inertia, full (not exactly symmetric in floating point) 6x6 added mass, CG and CB
    off every axis."""
    rng = np.random.default_rng(777)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(6, 6))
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
CASES = [(v, c) for v in VEHICLES for c in CURRENTS]
IDS = [f"{v}-{c}" for v, c in CASES]


def random_states(seed: int, n: int = N_STATES):
    """(eta, nu, nu_dot, tau) with |theta| < 60 deg."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        eta = np.concatenate(
            (
                rng.uniform(-10.0, 10.0, 3),
                [rng.uniform(-np.pi, np.pi), rng.uniform(-MAX_PITCH, MAX_PITCH), rng.uniform(-np.pi, np.pi)],
            )
        )
        yield (
            eta,
            rng.normal(scale=[1, 1, 1, 0.8, 0.8, 0.8]),
            rng.normal(scale=[1, 1, 1, 2, 2, 2]),
            rng.normal(scale=[40, 40, 40, 5, 5, 5]),
        )


def rel(a, b, scale: float = 0.0) -> float:
    """||a - b|| / max(||b||, scale)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), scale, 1e-300))


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    warm_up()
    assert compiled.kernels() is not None, "numba kernels unavailable: the public functions would be numpy"


# ----------------------------------------------------------------------------- DH inverse dynamics


@pytest.mark.parametrize("vehicle,current", CASES, ids=IDS)
def test_body_wrench_and_joint_forces(vehicle, current):
    veh, U_c = VEHICLES[vehicle], CURRENTS[current]
    worst_b = worst_q = 0.0
    for eta, nu, nu_dot, _ in random_states(seed=1):
        ref = dh.inverse_dynamics(veh, eta, nu, nu_dot, U_c)
        tau_b = dh.body_wrench(veh, eta, nu, nu_dot, U_c)
        tau_b2, tau_q = compiled.inverse_dynamics(veh, eta, nu, nu_dot, U_c)
        np.testing.assert_array_equal(tau_b, tau_b2)  # the same kernel (joint forces skipped): exact
        worst_b = max(worst_b, rel(tau_b, ref.body_wrench))
        worst_q = max(worst_q, rel(tau_q, ref.joint_forces, np.linalg.norm(ref.body_wrench)))
        np.testing.assert_allclose(
            tau_b,
            dh.body_wrench_reference(veh, eta, nu, nu_dot, U_c),
            rtol=0,
            atol=TOL * np.linalg.norm(ref.body_wrench),
        )
    assert worst_b < TOL and worst_q < TOL


# A general chain (offsets, twists, prismatic joints after revolute ones): recursion terms that vanish for
# the vehicle chain (prismatic Coriolis term, moment transfer across p*_i).
GENERAL_TABLE = (
    dh.DHJoint(dh.REVOLUTE, 0.1, 0.2, 0.3, 0.7),
    dh.DHJoint(dh.PRISMATIC, 0.4, 0.05, 0.1, -1.1),
    dh.DHJoint(dh.REVOLUTE, -0.2, -0.1, 0.2, 0.5),
    dh.DHJoint(dh.PRISMATIC, -0.3, 0.0, 0.0, 1.3),
    dh.DHJoint(dh.REVOLUTE, 0.0, 0.1, 0.15, -0.8),
    dh.DHJoint(dh.REVOLUTE, 0.3, 0.0, 0.0, 0.0),
)


@pytest.mark.parametrize("table", [dh.DH_TABLE, GENERAL_TABLE], ids=["vehicle", "general"])
def test_bare_chain_recursions(table):
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(N_STATES):
        q, q_dot, q_ddot = rng.normal(size=(3, 6))
        f_n, n_n = rng.normal(size=(2, 3))
        R0n, w, wd, v, vd, tau_q = compiled.chain_recursion(q, q_dot, q_ddot, f_n, n_n, table)
        fwd = dh.forward_recursion(q, q_dot, q_ddot, table)
        tau_ref, _, _ = dh.backward_recursion(fwd.rotations, fwd.offsets, f_n, n_n, table)
        R_ref = np.linalg.multi_dot(fwd.rotations)
        for a, b in (
            (R0n, R_ref),
            (w, fwd.omega[-1]),
            (wd, fwd.omega_dot[-1]),
            (v, fwd.v[-1]),
            (vd, fwd.v_dot[-1]),
            (tau_q, tau_ref),
        ):
            worst = max(worst, rel(a, b, 1.0))
    assert worst < TOL


# ----------------------------------------------------------------------------- plant


@pytest.mark.parametrize("vehicle,current", CASES, ids=IDS)
def test_forward_dynamics_and_state_derivative(vehicle, current):
    veh, U_c = VEHICLES[vehicle], CURRENTS[current]
    worst = 0.0
    for eta, nu, _, tau in random_states(seed=3):
        R = rot.rot_zyx(*eta[3:])
        worst = max(
            worst, rel(compiled.forward_dynamics(veh, R, nu, tau, U_c), plant.forward_dynamics(veh, R, nu, tau, U_c))
        )
        x = plant.state_from_eta(eta, nu)
        x[3:7] *= 1.3  # the derivative must use the normalised q for R, the raw q for q_dot
        worst = max(worst, rel(compiled.state_derivative(veh, x, tau, U_c), plant.state_derivative(veh, x, tau, U_c)))
    assert worst < TOL


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("vehicle,current", CASES, ids=IDS)
def test_rk4_steps(vehicle, current, substeps):
    veh, U_c = VEHICLES[vehicle], CURRENTS[current]
    worst = 0.0
    for eta, nu, _, tau in random_states(seed=4):
        x = x_ref = plant.state_from_eta(eta, nu)
        for _ in range(5):
            x = plant.rk4_step(veh, x, tau, U_c, 0.02, substeps)
            x_ref = plant.rk4_step_reference(veh, x_ref, tau, U_c, 0.02, substeps)
            worst = max(worst, rel(x, x_ref))
        assert abs(np.linalg.norm(x[3:7]) - 1.0) < 1e-14
    assert worst < TOL


def test_rk4_step_does_not_modify_its_input():
    veh = VEHICLES["coupled"]
    x = plant.state_from_eta([1.0, 2.0, 3.0, 0.1, 0.2, 0.3], [0.1] * 6)
    before = x.copy()
    out = plant.rk4_step(veh, x, np.ones(6), np.zeros(3), 0.01)
    np.testing.assert_array_equal(x, before)
    assert out is not x and not np.shares_memory(out, x)


def test_eta_from_state():
    worst = 0.0
    for eta, nu, _, _ in random_states(seed=5):
        x = plant.state_from_eta(eta, nu)
        x[3:7] *= 0.7  # unnormalised quaternion
        worst = max(worst, float(np.abs(plant.eta_from_state(x) - plant.eta_from_state_reference(x)).max()))
        np.testing.assert_allclose(plant.eta_from_state(x), eta, rtol=0, atol=1e-12)
    assert worst < TOL


# ----------------------------------------------------------------------------- controller


def _controllers(veh, U_c, seed):
    rng = np.random.default_rng(seed)
    wn, zeta = rng.uniform(0.5, 2.0, 6), rng.uniform(0.6, 1.2, 6)
    args = (veh, U_c, wn**2, 2 * zeta * wn, rng.uniform(0.0, 0.5, 6), 0.01)
    return ComputedTorque(*args), ComputedTorque(*args)


@pytest.mark.parametrize("vehicle,current", CASES, ids=IDS)
def test_computed_torque_wrench(vehicle, current):
    veh, U_c = VEHICLES[vehicle], CURRENTS[current]
    fast, ref = _controllers(veh, U_c, seed=6)
    rng = np.random.default_rng(7)
    worst = 0.0
    for eta, nu, _, _ in random_states(seed=8):
        # references around the state; angle errors up to +-2 pi exercise the wrap
        eta_d = eta + np.concatenate((rng.normal(scale=0.5, size=3), rng.uniform(-2 * np.pi, 2 * np.pi, 3)))
        d, dd = rng.normal(scale=0.5, size=(2, 6))
        for _ in range(3):  # the integral state advances identically
            tau = fast.wrench(eta, nu, eta_d, d, dd)
            tau_ref = ref.wrench_reference(eta, nu, eta_d, d, dd)
            worst = max(worst, rel(tau, tau_ref))
        np.testing.assert_allclose(fast.integral, ref.integral, rtol=0, atol=1e-13)
    assert worst < TOL


def test_computed_torque_uses_the_dh_model():
    """The compiled controller's wrench is the DH body wrench at the commanded nu_dot (J^-1 analytic)."""
    veh, U_c = VEHICLES["coupled"], CURRENTS["current"]
    ctrl, _ = _controllers(veh, U_c, seed=9)
    ctrl.ki[:] = 0.0
    for eta, nu, _, _ in random_states(seed=10, n=20):
        eta_d, d, dd = eta + 0.1, np.full(6, 0.2), np.full(6, -0.3)
        J = np.zeros((6, 6))
        J[:3, :3], J[3:, 3:] = rot.rot_zyx(*eta[3:]), rot.euler_rate_matrix(eta[3], eta[4])
        from allocbench.control import euler_jacobian_dot

        e = eta_d - eta
        acc = dd + ctrl.kd * (d - J @ nu) + ctrl.kp * e
        nu_dot = np.linalg.solve(J, acc - euler_jacobian_dot(eta, nu) @ nu)
        expected = dh.body_wrench_reference(veh, eta, nu, nu_dot, U_c)
        assert rel(ctrl.wrench(eta, nu, eta_d, d, dd), expected) < TOL


def test_controller_reset_and_scalar_gains():
    veh = VEHICLES["bluerov2"]
    ctrl = ComputedTorque(veh, [0.1, 0.0, 0.0], 1.0, 2.0, 0.5, 0.01)  # scalars and a list
    ref = ComputedTorque(veh, [0.1, 0.0, 0.0], 1.0, 2.0, 0.5, 0.01)
    eta, nu = np.array([0, 0, 0, 0.1, 0.2, 0.3]), np.full(6, 0.1)
    eta_d = np.ones(6)
    for _ in range(4):
        assert (
            rel(ctrl.wrench(eta, nu, eta_d, 0 * eta, 0 * eta), ref.wrench_reference(eta, nu, eta_d, 0 * eta, 0 * eta))
            < TOL
        )
    ctrl.reset()
    assert np.all(ctrl.integral == 0.0)


# ----------------------------------------------------------------------------- input handling


def test_other_input_types_are_converted():
    veh, U_c = VEHICLES["coupled"], CURRENTS["current"]
    eta, nu, nu_dot, tau = next(random_states(seed=11, n=1))
    x = plant.state_from_eta(eta, nu)
    ro = x.copy()
    ro.setflags(write=False)
    big = np.zeros((2, 13))
    big[0] = x
    strided = np.repeat(x, 2)[::2]  # non-contiguous view
    expected = plant.rk4_step(veh, x, tau, U_c, 0.01, 2)
    for xx in (x.tolist(), ro, strided, big[0]):
        np.testing.assert_array_equal(plant.rk4_step(veh, xx, list(tau), tuple(U_c), 0.01, 2), expected)
        np.testing.assert_array_equal(plant.eta_from_state(xx), plant.eta_from_state(x))
    np.testing.assert_array_equal(
        plant.rk4_step(veh, x, tau, U_c, 1, np.int32(1)),  # int dt, numpy int
        plant.rk4_step(veh, x, tau, U_c, 1.0, 1),
    )
    np.testing.assert_array_equal(
        dh.body_wrench(veh, eta.tolist(), nu, nu_dot), dh.body_wrench(veh, eta, nu, nu_dot, np.zeros(3))
    )
    ints = np.arange(6)
    np.testing.assert_allclose(
        dh.body_wrench(veh, ints, ints, ints),
        dh.body_wrench_reference(veh, ints, ints, ints),
        rtol=0,
        atol=TOL * np.linalg.norm(dh.body_wrench_reference(veh, ints, ints, ints)),
    )


def test_bad_shapes_raise():
    veh = VEHICLES["bluerov2"]
    with pytest.raises(ValueError):
        plant.rk4_step(veh, np.zeros(12), np.zeros(6), np.zeros(3), 0.01)
    with pytest.raises(ValueError):
        plant.rk4_step(veh, plant.state_from_eta(np.zeros(6), np.zeros(6)), np.zeros(5), np.zeros(3), 0.01)
    with pytest.raises(ValueError):
        plant.rk4_step(veh, plant.state_from_eta(np.zeros(6), np.zeros(6)), np.zeros(6), np.zeros(3), 0.01, 0)
    with pytest.raises(TypeError):
        plant.rk4_step(veh, plant.state_from_eta(np.zeros(6), np.zeros(6)), np.zeros(6), np.zeros(3), 0.01, 2.5)
    with pytest.raises(ValueError):
        plant.eta_from_state(np.zeros(5))
    with pytest.raises(ValueError):
        dh.body_wrench(veh, np.zeros(5), np.zeros(6), np.zeros(6))


def test_vehicle_parameters_are_cached_per_object():
    veh = VEHICLES["coupled"]
    assert compiled.vehicle_params(veh) is compiled.vehicle_params(veh)
    other = coupled_vehicle()
    assert compiled.vehicle_params(other) is not compiled.vehicle_params(veh)
    np.testing.assert_array_equal(compiled.vehicle_params(other), compiled.vehicle_params(veh))


def test_warm_up_is_cheap_once_warm():
    assert warm_up() < 0.5


def test_import_does_not_load_numba():
    code = (
        "import sys, allocbench, allocbench.dynamics.plant, allocbench.dynamics.dh, allocbench.control; "
        "assert 'numba' not in sys.modules, 'numba imported eagerly'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_batched_rotations_equal_scalar_ones():
    rng = np.random.default_rng(12)
    a, b = rng.uniform(-np.pi, np.pi, (50, 3)), rng.uniform(-np.pi, np.pi, (50, 3))
    a[:, 1] *= 0.3
    R = rot.rot_zyx_batch(a)
    for k in range(len(a)):
        np.testing.assert_allclose(R[k], rot.rot_zyx(*a[k]), rtol=0, atol=1e-15)
        Ra, Rb = rot.rot_zyx(*a[k]), rot.rot_zyx(*b[k])
        expected = np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0))
        assert rot.rotation_angle_between(a[k : k + 1], b[k : k + 1])[0] == pytest.approx(expected, abs=1e-12)
    np.testing.assert_allclose(rot.rotation_angle_between(a, a), 0.0, atol=5e-8)  # arccos near 1: ~sqrt(eps)
