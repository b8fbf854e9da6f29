"""Vehicle files (model/vehicle_files.py): merging into the scenario, overrides, the self-contained text that
flies, the bundled vehicles, and every bad input as one line naming file and key."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

import allocbench as ab
from allocbench.model.scenario import ScenarioError, parse_scenario
from allocbench.model.thrusters import configuration_matrix
from allocbench.model.vehicle_files import ADDABLE, bundled_vehicles, vehicle_files_of
from conftest import ROOT, SCENARIOS

VEHICLES = ROOT / "vehicles"
HEAVY = VEHICLES / "bluerov2_heavy.toml"
RANKS = {
    "bluerov2_heavy": 6,
    "bluerov2_heavy_cad": 6,
    "bluerov2_heavy_physical": 6,
    "bluerov2_heavy_wu2018": 6,
    "bluerov2": 5,
    "rexrov": 6,
}

TOP = """schema = 1
name = "vf"
[environment]
gravity = 9.82
water_density = 1000.0
[trajectory]
kind = "hold"
duration = 1.0
"""


def load(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ab.load_scenario(path)


def scenario(tmp_path: Path, vehicle: str, extra: str = "", name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(TOP + "[vehicle]\n" + vehicle + "\n" + extra)
    return path


def problems(path: Path) -> list[str]:
    with pytest.raises(ScenarioError) as exc:
        load(path)
    return [f"{exc.value.source}: {p}" for p in exc.value.problems]


def flat(o, pre: str = "") -> dict:
    """Every field of a (nested) dataclass, the text fields left out."""
    if dataclasses.is_dataclass(o):
        out: dict = {}
        for f in dataclasses.fields(o):
            if f.name not in ("source_text", "source_path", "plausibility_warnings"):
                out.update(flat(getattr(o, f.name), f"{pre}.{f.name}"))
        return out
    if isinstance(o, tuple) and o and dataclasses.is_dataclass(o[0]):
        return {k: v for i, x in enumerate(o) for k, v in flat(x, f"{pre}[{i}]").items()}
    return {pre: o}


def same(a, b) -> list[str]:
    fa, fb = flat(a), flat(b)
    assert fa.keys() == fb.keys()
    return [k for k in fa if not np.array_equal(np.asarray(fa[k]), np.asarray(fb[k]))]


# --------------------------------------------------------------------------------------------
# the bundled scenarios fly exactly what they flew before


@pytest.mark.parametrize("name", ["bluerov2-heavy-circle-ci", "bluerov2-heavy-circle-current-ci"])
def test_ci_scenarios_with_vehicle_files_equal_the_baseline_copies(name):
    """The baseline's scenario.toml holds the copied vehicle block; the bundled file now names vehicles/:
    every number of the loaded scenarios is equal (the baseline flies the same)."""
    base = load(ROOT / "results" / "baseline" / name / "scenario.toml")
    new = load(SCENARIOS / "ci" / (name.removesuffix("-ci").replace("-", "_") + ".toml"))
    assert same(base, new) == []


def test_every_bundled_scenario_uses_a_vehicle_file():
    for path in sorted(SCENARIOS.glob("*.toml")) + sorted((SCENARIOS / "ci").glob("*.toml")):
        data = tomllib.loads(path.read_text())
        # the T200 scenarios add only the thruster-model keys to the file's [thrusters]; no scenario copies units
        assert set(data["vehicle"]) == {"file"} and set(data.get("thrusters", {})) <= set(ADDABLE["thrusters"]), path
        assert vehicle_files_of(path)[0].resolve().parent == VEHICLES.resolve(), path


def test_bundled_vehicles_load_with_their_documented_rank():
    assert set(bundled_vehicles()) == set(RANKS)
    doc = (ROOT / "docs" / "vehicles.md").read_text()
    for name, rank in RANKS.items():
        assert f"`vehicles/{name}.toml`" in doc
        data = tomllib.loads(bundled_vehicles()[name].read_text())
        assert set(data) <= {"vehicle", "thrusters"}
        K = configuration_matrix(load_bare(name))
        assert np.linalg.matrix_rank(K, tol=1e-9) == rank, name


def load_bare(name: str):
    text = TOP + f'[vehicle]\nfile = "{name}"\n'
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_scenario(text, None)


def test_bare_name_and_relative_path_give_the_same_scenario(tmp_path):
    by_name = load(scenario(tmp_path, 'file = "bluerov2_heavy"', name="a.toml"))
    by_path = load(scenario(tmp_path, f'file = "{HEAVY}"', name="b.toml"))
    assert same(by_name, by_path) == []
    assert by_name.vehicle.mass == 13.5 and len(by_name.thrusters.units) == 8


def test_the_text_that_flies_is_self_contained_and_names_the_files(tmp_path, monkeypatch):
    sc = load(scenario(tmp_path, 'file = "bluerov2_heavy"'))
    head = sc.source_text.splitlines()[:2]
    assert head[0].startswith("# s.toml (sha256 ") and "vehicle file" in head[0]
    assert head[1].startswith("#   vehicle file bluerov2_heavy.toml (sha256 ")
    # the same file loaded through another path flies the same text (same sha256)
    monkeypatch.chdir(tmp_path)
    assert load(Path("s.toml")).source_text == sc.source_text
    data = tomllib.loads(sc.source_text)
    assert "file" not in data["vehicle"] and len(data["thrusters"]["unit"]) == 8
    again = parse_scenario(sc.source_text, str(tmp_path / "elsewhere" / "scenario.toml"))
    assert same(sc, again) == [] and again.source_text == sc.source_text


# --------------------------------------------------------------------------------------------
# overrides


def test_scenario_keys_override_the_file_key_by_key(tmp_path):
    extra = "[thrusters]\nmax_thrust = 50.0\n[thrusters.power]\nc_forward = 2.0\n"
    extra += '[[thrusters.unit]]\nname = "T3"\nmin_thrust = -20.0\n'
    sc = load(scenario(tmp_path, 'file = "bluerov2_heavy"\nmass = 14.0', extra))
    ref = load(scenario(tmp_path, 'file = "bluerov2_heavy"', name="ref.toml"))
    assert sc.vehicle.mass == 14.0
    assert sc.thrusters.power.c_forward == 2.0 and sc.thrusters.power.c_reverse == ref.thrusters.power.c_reverse
    assert [u.max_thrust for u in sc.thrusters.units] == [50.0] * 8
    assert [u.min_thrust for u in sc.thrusters.units] == [-45.0, -45.0, -20.0] + [-45.0] * 5
    assert sorted(same(sc, ref)) == sorted(
        [".vehicle.mass", ".thrusters.power.c_forward"]
        + [f".thrusters.units[{i}].max_thrust" for i in range(8)]
        + [".thrusters.units[2].min_thrust"]
    )


def test_a_vehicle_file_can_derive_from_another(tmp_path):
    (tmp_path / "heavier.toml").write_text(f'[vehicle]\nfile = "{HEAVY}"\nmass = 15.0\n')
    sc = load(scenario(tmp_path, 'file = "heavier.toml"\nname = "x"'))
    assert sc.vehicle.mass == 15.0 and sc.vehicle.name == "x" and len(sc.thrusters.units) == 8
    assert [str(p) for p in vehicle_files_of(tmp_path / "s.toml")] == [str(tmp_path / "heavier.toml"), str(HEAVY)]


# --------------------------------------------------------------------------------------------
# bad input: one line naming file and key


def test_a_vehicle_file_with_other_tables(tmp_path):
    (tmp_path / "v.toml").write_text(HEAVY.read_text() + '\n[trajectory]\nkind = "hold"\n')
    assert problems(scenario(tmp_path, 'file = "v.toml"')) == [
        f"{tmp_path / 'v.toml'}: trajectory: a vehicle file holds only the [vehicle] and [thrusters] tables"
    ]


def test_a_missing_file_and_an_unknown_bare_name(tmp_path):
    assert problems(scenario(tmp_path, 'file = "nope.toml"')) == [
        f"{tmp_path / 's.toml'}: vehicle.file: vehicle file {tmp_path / 'nope.toml'} not found"
    ]
    (line,) = problems(scenario(tmp_path, 'file = "bluerov2_heavi"'))
    assert line.startswith(f"{tmp_path / 's.toml'}: vehicle.file: no bundled vehicle 'bluerov2_heavi' (did you mean ")
    assert line.endswith(
        "bundled: bluerov2, bluerov2_heavy, bluerov2_heavy_cad, bluerov2_heavy_physical, bluerov2_heavy_wu2018, rexrov"
    )


def test_a_cycle_of_files(tmp_path):
    (tmp_path / "a.toml").write_text('[vehicle]\nfile = "b.toml"\n')
    (tmp_path / "b.toml").write_text('[vehicle]\nfile = "a.toml"\n')
    (line,) = problems(scenario(tmp_path, 'file = "a.toml"'))
    a, b = (tmp_path / "a.toml").resolve(), (tmp_path / "b.toml").resolve()
    assert line == f"{tmp_path / 'b.toml'}: vehicle.file: cycle of vehicle files: {a} -> {b} -> {a}"


def test_an_override_of_a_key_the_vehicle_does_not_have(tmp_path):
    extra = '[[thrusters.unit]]\nname = "T9"\nmax_thrust = 1.0\n[[thrusters.unit]]\nname = "T2"\nmax_thrus = 1.0\n'
    extra += "[[thrusters.unit]]\nmax_thrust = 1.0\n"
    assert problems(scenario(tmp_path, 'file = "bluerov2_heavy"\nmas = 14.0\nbuoyancy = 130.0', extra)) == [
        f"{tmp_path / 's.toml'}: vehicle.mas: vehicle file {HEAVY} has no such key to override",
        f"{tmp_path / 's.toml'}: vehicle.buoyancy: vehicle file {HEAVY} has no such key to override",
        f"{tmp_path / 's.toml'}: thrusters.unit[0].name: no unit named 'T9' in vehicle file {HEAVY} "
        "(units: T1, T2, T3, T4, T5, T6, T7, T8)",
        f"{tmp_path / 's.toml'}: thrusters.unit[1].max_thrus: vehicle file {HEAVY} has no such key to override",
        f"{tmp_path / 's.toml'}: thrusters.unit[2].name: required, the unit of vehicle file {HEAVY} to override "
        "(units: T1, T2, T3, T4, T5, T6, T7, T8)",
    ]


def test_a_bad_value_in_the_vehicle_file_names_that_file(tmp_path):
    text = (
        HEAVY.read_text()
        .replace("mass = 13.5 ", "mass = -1.0 ")
        .replace("position = [0.156, 0.111, 0.085]", "position = [1, 2]")
    )
    (tmp_path / "v.toml").write_text(text)
    assert problems(scenario(tmp_path, 'file = "v.toml"')) == [
        f"{tmp_path / 's.toml'}: vehicle file {tmp_path / 'v.toml'}: vehicle.mass: must be finite and > 0, got -1.0",
        f"{tmp_path / 's.toml'}: vehicle file {tmp_path / 'v.toml'}: thrusters.unit[0].position: expected 3 numbers, "
        "got 2 numbers",
    ]
    # the same value given by the scenario is the scenario's problem
    (line,) = problems(scenario(tmp_path, 'file = "bluerov2_heavy"\nmass = -1.0'))
    assert line == f"{tmp_path / 's.toml'}: vehicle.mass: must be finite and > 0, got -1.0"


def test_validate_names_the_vehicle_file_and_bad_input_exits_2(tmp_path):
    exe = [str(Path(sys.executable).with_name("allocbench"))]
    good = subprocess.run(
        [*exe, "validate", "scenarios/bluerov2_heavy_circle.toml"], capture_output=True, text=True, cwd=ROOT
    )
    assert good.returncode == 0, good.stderr
    assert good.stdout.rstrip().endswith("; vehicle file vehicles/bluerov2_heavy.toml"), good.stdout
    bad = subprocess.run([*exe, "validate", str(scenario(tmp_path, 'file = "nope"'))], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert f"{tmp_path / 's.toml'}: vehicle.file: no bundled vehicle 'nope'" in bad.stderr


def test_a_scenario_may_add_thruster_model_keys_but_not_unknown_ones(tmp_path):
    """The T200 keys are optional with defaults: a scenario adds them to a vehicle file that lacks them;
    any other key the file does not have stays an error naming the file."""
    src = (SCENARIOS / "bluerov2_heavy_t200_rate_limited.toml").read_text()
    vehicle = (VEHICLES / "bluerov2_heavy_physical.toml").resolve()
    text = src.replace('file = "../vehicles/bluerov2_heavy_physical.toml"', f'file = "{vehicle}"')
    (tmp_path / "ok.toml").write_text(text)
    assert load(tmp_path / "ok.toml").thrusters.units[0].rate_limit == 50.0
    (tmp_path / "bad.toml").write_text(text.replace("rate_limit = 50.0", "rate_limt = 50.0"))
    with pytest.raises(ScenarioError) as exc:
        load(tmp_path / "bad.toml")
    assert f"thrusters.rate_limt: vehicle file {vehicle} has no such key to override" in str(exc.value)
