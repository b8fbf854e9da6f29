"""References are smooth with exact derivatives; computed torque gives the designed error dynamics."""

from __future__ import annotations

import copy
import math
import re

import numpy as np
import pytest

import allocbench as ab
from allocbench.control import (
    TRAJECTORY_KINDS,
    ComputedTorque,
    Reference,
    euler_jacobian,
    euler_jacobian_dot,
    ramped_time,
    trajectory,
)
from allocbench.dynamics.hydro import body_wrench_fossen
from allocbench.model.rotations import rot_zyx
from conftest import ROOT, dump_toml

TRAJECTORIES = [
    trajectory("helix", 40, radius=2.5, period=18, vertical_speed=0.1, heading="tangent", ramp_time=5.0),
    trajectory(
        "helix",
        40,
        radius=2.0,
        period=30,
        vertical_speed=-0.05,
        heading="fixed",
        heading_deg=math.degrees(0.7),
        ramp_time=3.0,
    ),
    trajectory("circle", 40, radius=1.0, period=10, ramp_time=0.0),
    trajectory("hold", 10, heading="fixed", heading_deg=math.degrees(-1.0)),
    trajectory(
        "waypoints",
        30,
        waypoints=np.array([[0, 0, 0, 0], [2, 1, 0.5, math.radians(170)], [0, 3, 1, math.radians(-170)]]),
    ),
]


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=lambda t: t.kind)
def test_reference_derivatives_match_finite_differences(traj):
    ref = Reference(traj)
    h = 1e-5
    for t in np.linspace(0.01, traj.duration - 0.01, 37):
        eta, d, dd = ref(t)
        ep, dp, _ = ref(t + h)
        em, dm, _ = ref(t - h)
        assert np.allclose((ep - em) / (2 * h), d, atol=1e-6)
        assert np.allclose((dp - dm) / (2 * h), dd, atol=1e-5)


@pytest.mark.parametrize("traj", TRAJECTORIES[:2] + TRAJECTORIES[3:], ids=lambda t: t.kind)
def test_reference_starts_at_rest(traj):
    _, d, dd = Reference(traj)(0.0)
    assert np.allclose(d, 0.0) and np.allclose(dd, 0.0)


def test_every_registered_kind_is_tested_and_validated(circle_data):
    """TRAJECTORY_KINDS is the one list: every kind has a trajectory above, the loader accepts exactly those
    kinds, and a kind's required keys are required by the loader."""
    assert {t.kind for t in TRAJECTORIES} == set(TRAJECTORY_KINDS)
    d = copy.deepcopy(circle_data)
    d["trajectory"] = {"kind": "spiral", "duration": 5.0}
    with pytest.raises(ab.ScenarioError, match="expected one of " + ", ".join(TRAJECTORY_KINDS)):
        ab.parse_scenario(dump_toml(d))
    for kind in TRAJECTORY_KINDS.values():
        for key in kind.required:
            d["trajectory"] = {"kind": kind.name, "duration": 5.0}
            with pytest.raises(ab.ScenarioError, match=f"trajectory.{key}: required key is missing"):
                ab.parse_scenario(dump_toml(d))


def _only_problems(data: dict) -> list[str]:
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario(dump_toml(data))
    return info.value.problems


def test_a_key_of_another_kind_is_an_error_naming_the_kinds_keys(circle_data):
    """A kind reads only its declared keys: `radius` on a hold, `heading` on waypoints, ... are refused
    with the kind's keys, for every kind and every key some other kind takes."""
    d = copy.deepcopy(circle_data)
    d["trajectory"] = {"kind": "hold", "duration": 5.0, "heading": "fixed", "radius": 5.0}
    assert _only_problems(d) == [
        'trajectory.radius: kind "hold" takes no key radius; its keys: duration, heading, heading_deg'
    ]
    assert TRAJECTORY_KINDS["waypoints"].keys == ("duration", "waypoints", "segment_time")
    assert TRAJECTORY_KINDS["circle"].keys == ("duration", "radius", "period", "heading", "heading_deg", "ramp_time")
    assert TRAJECTORY_KINDS["helix"].keys == TRAJECTORY_KINDS["circle"].keys + ("vertical_speed",)
    every = {key for kind in TRAJECTORY_KINDS.values() for key in kind.keys}
    for kind in TRAJECTORY_KINDS.values():
        base = {"kind": kind.name, "duration": 5.0}
        if kind.name == "waypoints":
            base["waypoints"] = [[0, 0, 0], [1, 0, 0]]
        for key in sorted(every - set(kind.keys)):
            d["trajectory"] = {**base, key: 1.0}
            assert _only_problems(d) == [
                f'trajectory.{key}: kind "{kind.name}" takes no key {key}; its keys: {", ".join(kind.keys)}'
            ]


def test_each_kinds_keys_are_read_with_their_declared_limits(circle_data):
    """The declared limits apply (radius > 0 on circle, ramp_time >= 0 on helix, segment_time > 0, hold's
    heading only "fixed") and a value of a kind's own key lands in its parameter dataclass."""
    d = copy.deepcopy(circle_data)
    d["trajectory"] = {"kind": "circle", "duration": 5.0, "radius": -1.0}
    assert _only_problems(d) == ["trajectory.radius: must be finite and > 0, got -1.0"]
    d["trajectory"] = {"kind": "helix", "duration": 5.0, "ramp_time": -1.0}
    assert _only_problems(d) == ["trajectory.ramp_time: must be >= 0, got -1.0"]
    d["trajectory"] = {"kind": "waypoints", "duration": 5.0, "waypoints": [[0, 0, 0], [1, 0, 0]], "segment_time": 0}
    assert _only_problems(d) == ["trajectory.segment_time: must be finite and > 0, got 0"]
    d["trajectory"] = {"kind": "hold", "duration": 5.0, "heading": "tangent"}
    assert _only_problems(d) == ["trajectory.heading: unknown value 'tangent'; expected one of fixed"]
    d["trajectory"] = {"kind": "hold", "duration": 5.0, "heading_deg": 30}
    tr = ab.parse_scenario(dump_toml(d)).trajectory
    assert (tr.kind, tr.duration, tr.params) == ("hold", 5.0, TRAJECTORY_KINDS["hold"].params(heading_deg=30.0))
    assert tr.params.heading_angle == math.radians(30.0)
    with pytest.raises(TypeError, match="radius"):
        trajectory("hold", 5.0, radius=1.0)


def test_a_key_declared_with_an_unknown_reader_is_a_declaration_error(circle_data, monkeypatch):
    from dataclasses import dataclass, field

    from allocbench.control.trajectories import Key, TrajectoryKind

    @dataclass(frozen=True)
    class Odd:
        size: float = field(default=1.0, metadata={"key": Key("matrix")})

    monkeypatch.setitem(TRAJECTORY_KINDS, "odd", TrajectoryKind("odd", TRAJECTORY_KINDS["hold"].path, Odd))
    d = copy.deepcopy(circle_data)
    d["trajectory"] = {"kind": "odd", "duration": 5.0}
    with pytest.raises(ValueError, match="trajectory kind 'odd': key 'size' has no reader 'matrix'"):
        ab.parse_scenario(dump_toml(d))


def test_the_documented_keys_of_each_kind_are_its_declared_keys():
    """docs/scenario-format.md's table of kinds lists exactly each kind's keys besides duration."""
    doc = (ROOT / "docs" / "scenario-format.md").read_text().split("## Trajectory kinds")[1].split("\n## ")[0]
    rows = {line.split("|")[1].strip(" `"): line.split("|")[3] for line in doc.splitlines() if line.startswith("| `")}
    for kind in TRAJECTORY_KINDS.values():
        assert re.findall(r"`(\w+)`", rows[kind.name]) == list(kind.keys[1:]), kind.name


def test_ramped_time_is_smooth_and_reaches_unit_rate():
    T = 4.0
    s, sd, sdd = ramped_time(T, T)
    assert (s, sd, sdd) == pytest.approx((T / 2, 1.0, 0.0))
    # continuity across the end of the ramp
    a, b = ramped_time(T - 1e-9, T), ramped_time(T + 1e-9, T)
    assert np.allclose(a, b, atol=1e-6)


def test_helix_steady_speed_and_heading():
    traj = TRAJECTORIES[0]
    eta, d, _ = Reference(traj)(30.0)
    p = traj.params
    w = 2 * math.pi / p.period
    assert math.hypot(d[0], d[1]) == pytest.approx(p.radius * w)
    assert d[2] == pytest.approx(p.vertical_speed)
    assert math.atan2(d[1], d[0]) == pytest.approx(math.remainder(eta[5], 2 * math.pi))


def test_euler_jacobian_dot_matches_finite_difference():
    rng = np.random.default_rng(3)
    for _ in range(20):
        eta = rng.uniform(-1, 1, 6)
        nu = rng.uniform(-1, 1, 6)
        h = 1e-6
        eta_dot = euler_jacobian(eta) @ nu
        fd = (euler_jacobian(eta + h * eta_dot) - euler_jacobian(eta - h * eta_dot)) / (2 * h)
        assert np.allclose(fd, euler_jacobian_dot(eta, nu), atol=1e-7)


def test_computed_torque_wrench_realises_commanded_acceleration(circle):
    """tau_des fed to the (perfect) Fossen model gives exactly eta'' = eta_d'' + Kd e' + Kp e."""
    ctrl = ComputedTorque.from_scenario(circle)
    rng = np.random.default_rng(0)
    for _ in range(10):
        eta = rng.uniform(-0.5, 0.5, 6)
        nu = rng.uniform(-0.5, 0.5, 6)
        eta_d, d, dd = rng.uniform(-0.5, 0.5, (3, 6))
        ctrl.reset()
        tau = ctrl.wrench(eta, nu, eta_d, d, dd)
        from allocbench.dynamics.plant import forward_dynamics

        nu_dot = forward_dynamics(circle.vehicle, rot_zyx(*eta[3:]), nu, tau, np.zeros(3))
        J = euler_jacobian(eta)
        eta_ddot = J @ nu_dot + euler_jacobian_dot(eta, nu) @ nu
        e = eta_d - eta
        expected = dd + ctrl.kd * (d - J @ nu) + ctrl.kp * e
        assert np.allclose(eta_ddot, expected, atol=1e-9)
        assert np.allclose(
            tau,
            body_wrench_fossen(
                circle.vehicle, rot_zyx(*eta[3:]), nu, np.linalg.solve(J, expected - euler_jacobian_dot(eta, nu) @ nu)
            ),
            atol=1e-9,
        )
