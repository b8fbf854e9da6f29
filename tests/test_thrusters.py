"""Thruster geometry of the bundled BlueROV2 Heavy, thruster lag and faults."""

from __future__ import annotations

import numpy as np
import pytest

import allocbench as ab
from allocbench.model.thrusters import ThrusterBank, attainable_maxima, configuration_matrix, electrical_power

# von Benzon et al. 2022 geometry, [vB22] sign convention (vehicle-data.md §3c), rows X Y Z K M N
K_REFERENCE = np.array(
    [
        [0.7071, 0.7071, -0.7071, -0.7071, 0, 0, 0, 0],
        [-0.7071, 0.7071, -0.7071, 0.7071, 0, 0, 0, 0],
        [0, 0, 0, 0, -1, -1, -1, -1],
        [0.0601, -0.0601, 0.0601, -0.0601, -0.218, 0.218, -0.218, 0.218],
        [0.0601, 0.0601, -0.0601, -0.0601, 0.12, 0.12, -0.12, -0.12],
        [-0.1888, 0.1888, 0.1888, -0.1888, 0, 0, 0, 0],
    ]
)


def test_configuration_matrix_equals_reference(circle):
    K = configuration_matrix(circle)
    assert np.allclose(K, K_REFERENCE, atol=1e-4)
    assert np.linalg.matrix_rank(K) == 6
    assert np.allclose(np.linalg.svd(K, compute_uv=False), [2.000, 1.420, 1.420, 0.434, 0.378, 0.239], atol=2e-3)


def test_attainable_per_axis_maxima(circle):
    prob = ab.allocation_problem(circle)
    att = attainable_maxima(np.asarray(prob.K), np.asarray(prob.f_min), np.asarray(prob.f_max))
    expected = np.array(
        [[-155.6, 155.6], [-155.6, 155.6], [-260.0, 180.0], [-39.2, 39.2], [-21.6, 21.6], [-41.5, 41.5]]
    )
    assert np.allclose(att, expected, atol=0.05)
    # closed form for X: two thrusters at +65 and two at -45 along ±45°, cos 45° each
    assert att[0, 1] == pytest.approx((2 * 65 + 2 * 45) * np.sqrt(0.5), rel=1e-6)


def test_allocation_problem_matches_scenario(circle):
    prob = ab.allocation_problem(circle)
    assert np.array_equal(prob.H, np.eye(8))
    assert prob.tracking_weight == 1000.0
    assert np.all(prob.f_min == -45.0) and np.all(prob.f_max == 65.0)
    assert prob.names == tuple(f"T{i}" for i in range(1, 9))


def test_first_order_lag_is_exact_discretisation():
    bank = ThrusterBank(np.full(2, -10.0), np.full(2, 10.0), np.array([0.1, 0.0]), ("a", "b"), (), 0.01)
    f = [bank.step(np.array([5.0, 5.0]), k * 0.01)[0] for k in range(100)]
    t = 0.01 * np.arange(1, 101)
    assert np.allclose(f, 5.0 * (1 - np.exp(-t / 0.1)), atol=1e-12)
    assert bank.step(np.array([50.0, 50.0]), 1.0)[1] == 10.0  # saturated, no lag


def test_efficiency_and_stuck_faults():
    from allocbench.model.scenario import Fault

    faults = (Fault(0.5, "a", "efficiency", 0.25), Fault(0.0, "b", "stuck", -3.0))
    bank = ThrusterBank(np.full(2, -10.0), np.full(2, 10.0), np.zeros(2), ("a", "b"), faults, 0.01)
    assert np.allclose(bank.step(np.array([8.0, 8.0]), 0.0), [8.0, -3.0])
    assert np.allclose(bank.step(np.array([8.0, 8.0]), 0.5), [2.0, -3.0])


def test_electrical_power_model(circle):
    p = electrical_power(np.array([10.0, -10.0, 0.0]), circle.thrusters.power)
    assert np.allclose(p, [1.163 * 10**1.5, 1.774 * 10**1.5, 0.0])
