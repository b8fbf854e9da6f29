"""Scenario loading: bundled files load, and every class of bad input is reported with its key path."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

import allocbench as ab
from conftest import CIRCLE, CIRCLE_CURRENT, dump_toml


def problems_of(data: dict) -> list[str]:
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario(dump_toml(data), "test.toml")
    return info.value.problems


def test_bundled_scenarios_load():
    sc = ab.load_scenario(CIRCLE)
    assert sc.name == "bluerov2-heavy-circle"
    assert len(sc.thrusters.units) == 8
    assert sc.vehicle.buoyancy == pytest.approx(1000.0 * 9.82 * 0.0134)
    assert np.allclose(sc.vehicle.added_mass, np.diag([6.36, 7.12, 18.68, 0.189, 0.135, 0.222]))
    for u in sc.thrusters.units:
        assert np.linalg.norm(u.direction) == pytest.approx(1.0, abs=1e-12)
    cur = ab.load_scenario(CIRCLE_CURRENT)
    assert cur.current.speed > 0


def test_scenario_is_frozen(circle):
    with pytest.raises(dataclasses.FrozenInstanceError):
        circle.vehicle.mass = 1.0
    with pytest.raises(ValueError):
        circle.vehicle.inertia[0, 0] = 1.0


def test_direction_normalised_on_load(circle_data):
    circle_data["thrusters"]["unit"][0]["direction"] = [2.0, 0.0, 0.0]
    sc = ab.parse_scenario(dump_toml(circle_data))
    assert np.allclose(sc.thrusters.units[0].direction, [1.0, 0.0, 0.0])


def test_toml_syntax_error_reports_line():
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario('schema = 1\nname = "x"\n[vehicle\nmass = 1\n', "bad.toml")
    msg = str(info.value)
    assert "TOML syntax error" in msg and "line 3" in msg


def test_missing_required_keys():
    probs = problems_of({"schema": 1})
    for key in ("name", "vehicle", "thrusters", "trajectory"):
        assert f"{key}: required key is missing" in probs


def test_unknown_key_suggests_close_match(circle_data):
    circle_data["vehicle"]["masss"] = 13.5
    circle_data["trajectory"]["raduis"] = 2.0
    probs = problems_of(circle_data)
    assert "vehicle.masss: unknown key (did you mean 'mass'?)" in probs
    assert "trajectory.raduis: unknown key (did you mean 'radius'?)" in probs


def test_wrong_types(circle_data):
    circle_data["vehicle"]["mass"] = "heavy"
    circle_data["simulation"]["substeps"] = 1.5
    circle_data["thrusters"]["unit"][1]["name"] = 7
    probs = problems_of(circle_data)
    assert "vehicle.mass: expected a number, got a string" in probs
    assert "simulation.substeps: expected an integer, got a number" in probs
    assert "thrusters.unit[1].name: expected a string, got an integer" in probs


def test_wrong_shapes(circle_data):
    circle_data["thrusters"]["unit"][3]["direction"] = [1.0, 0.0]
    circle_data["vehicle"]["added_mass"] = [1.0, 2.0, 3.0]
    probs = problems_of(circle_data)
    assert "thrusters.unit[3].direction: expected 3 numbers, got 2 numbers" in probs
    assert "vehicle.added_mass: expected 6 numbers or a 6x6 matrix, got 3 numbers" in probs


def test_non_finite_values(circle_data):
    circle_data["vehicle"]["mass"] = math.nan
    circle_data["vehicle"]["linear_damping"] = [math.inf, 0, 0, 0, 0, 0]
    probs = problems_of(circle_data)
    assert "vehicle.mass: must be finite" in probs
    assert "vehicle.linear_damping: all entries must be finite" in probs


def test_non_positive_mass(circle_data):
    circle_data["vehicle"]["mass"] = -1.0
    assert "vehicle.mass: must be finite and > 0, got -1.0" in problems_of(circle_data)


def test_non_spd_inertia_and_added_mass(circle_data):
    circle_data["vehicle"]["inertia"] = [[1, 2, 0], [2, 1, 0], [0, 0, 1]]
    am = np.eye(6).tolist()
    am[0][1] = 0.5  # not symmetric
    circle_data["vehicle"]["added_mass"] = am
    probs = problems_of(circle_data)
    assert "vehicle.inertia: must be symmetric positive definite" in probs
    assert "vehicle.added_mass: must be symmetric: entry (1, 2) = 0.5 but (2, 1) = 0.0" in probs


def test_buoyancy_and_volume_exclusive(circle_data):
    circle_data["vehicle"]["buoyancy"] = 131.6
    assert "vehicle: give exactly one of 'buoyancy' (N) or 'volume' (m³), not both" in problems_of(circle_data)


def test_min_not_below_max_thrust(circle_data):
    circle_data["thrusters"]["max_thrust"] = -50.0
    probs = problems_of(circle_data)
    assert "thrusters: max_thrust (-50) must exceed min_thrust (-45)" in probs
    circle_data["thrusters"]["max_thrust"] = 65.0
    circle_data["thrusters"]["unit"][2]["min_thrust"] = 70.0
    assert "thrusters.unit[2]: max_thrust (65) must exceed min_thrust (70)" in problems_of(circle_data)


def test_zero_direction(circle_data):
    circle_data["thrusters"]["unit"][4]["direction"] = [0.0, 0.0, 0.0]
    assert "thrusters.unit[4].direction: must not be the zero vector" in problems_of(circle_data)


def test_negative_dt_and_duration(circle_data):
    circle_data["simulation"]["dt"] = -0.01
    circle_data["trajectory"]["duration"] = 0.0
    probs = problems_of(circle_data)
    assert "simulation.dt: must be finite and > 0, got -0.01" in probs
    assert "trajectory.duration: must be finite and > 0, got 0.0" in probs


def test_dt_must_divide_duration(circle_data):
    circle_data["simulation"]["dt"] = 0.03
    circle_data["trajectory"]["duration"] = 1.0
    probs = problems_of(circle_data)
    assert any(p.startswith("trajectory.duration: must be a whole number of control periods") for p in probs)


def test_unknown_trajectory_kind(circle_data):
    circle_data["trajectory"]["kind"] = "spiral"
    assert "trajectory.kind: unknown value 'spiral'; expected one of helix, circle, hold, waypoints" in problems_of(
        circle_data
    )


def test_unsupported_schema(circle_data):
    circle_data["schema"] = 2
    assert "schema: unsupported schema 2; this allocbench reads schema 1" in problems_of(circle_data)


def test_faults_validated(circle_data):
    circle_data["faults"] = [{"time": 1.0, "thruster": "T9", "kind": "melted"}]
    probs = problems_of(circle_data)
    assert any(p.startswith("faults[0].thruster: no thruster named 'T9'") for p in probs)
    assert "faults[0].kind: unknown value 'melted'; expected one of off, efficiency, stuck" in probs


def test_unknown_allocator_lists_known(circle_data):
    circle_data["allocation"]["allocators"] = ["pinv", "admmm"]
    probs = problems_of(circle_data)
    assert len(probs) == 1
    assert probs[0].startswith("allocation.allocators[1]: unknown allocator 'admmm'; known: ")
    assert "(did you mean 'admm'?)" in probs[0]


def test_every_problem_listed_at_once(circle_data):
    bad = copy.deepcopy(circle_data)
    bad["vehicle"]["mass"] = 0
    bad["thrusters"]["unit"][0]["direction"] = [0, 0, 0]
    bad["simulation"]["dt"] = 0
    bad["colour"] = "yellow"
    probs = problems_of(bad)
    assert len(probs) == 4
    assert "colour: unknown key" in probs


def test_rank_deficient_set_loads_with_warning(circle_data):
    # remove the vertical thrusters' pitch authority: all verticals in one transverse line
    for u in circle_data["thrusters"]["unit"][4:]:
        u["position"] = [0.0, u["position"][1], 0.0]
    with pytest.warns(UserWarning, match="rank 5 < 6; uncontrollable"):
        sc = ab.parse_scenario(dump_toml(circle_data))
    assert len(sc.thrusters.units) == 8


def test_load_missing_file(tmp_path):
    with pytest.raises(ab.ScenarioError) as info:
        ab.load_scenario(tmp_path / "nope.toml")
    assert "cannot read file" in str(info.value)
