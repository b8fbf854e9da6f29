"""Property tests: mutated scenarios load cleanly or raise ScenarioError, never anything else.

Valid scenario dicts (the bundled files and variants reaching the fault, waypoint and options
code) are mutated: random values replaced by random types, NaN, inf, negative, huge (also
integers beyond float range: TOML integers are unbounded in tomllib), empty or wrong-length
arrays; keys deleted; keys added. A returned Scenario must also be usable by what comes next
(allocation problem, configuration matrix, the runner's preflight checks).
"""

from __future__ import annotations

import copy
import math
import os
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import allocbench as ab
from conftest import CIRCLE, CIRCLE_CURRENT, SCENARIOS, dump_toml, scenario_data

settings.register_profile(
    "allocbench",
    max_examples=int(os.environ.get("ALLOCBENCH_FUZZ_EXAMPLES", 200)),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=bool(os.environ.get("CI")),
)  # CI: reproducible examples
FUZZ = settings.get_profile("allocbench")


def _bases() -> list[dict]:
    circle = scenario_data(CIRCLE)
    current = scenario_data(CIRCLE_CURRENT)
    standard = scenario_data(SCENARIOS / "bluerov2_standard_hold.toml")
    faults = copy.deepcopy(circle)
    faults["faults"] = [
        {"time": 1.0, "thruster": "T5", "kind": "off"},
        {"time": 2.0, "thruster": "T2", "kind": "efficiency", "value": 0.5},
        {"time": 3.0, "thruster": "T3", "kind": "stuck", "value": 10.0, "known_to_allocator": False},
    ]
    faults["allocation"]["allocators"] = ["pinv", "admm", "plugins:Flaky"]
    faults["controller"]["natural_frequency"] = [1.0, 1.0, 1.5, 2.0, 2.0, 1.0]
    faults["vehicle"]["added_mass"] = np.diag([6.36, 7.12, 18.68, 0.189, 0.135, 0.222]).tolist()
    faults["thrusters"]["unit"][0]["max_thrust"] = 50.0
    waypoints = copy.deepcopy(standard)
    waypoints["trajectory"] = {
        "kind": "waypoints",
        "duration": 4.0,
        "segment_time": 2.0,
        "waypoints": [[0, 0, 0, 0], [1, 0, 0.5, 90], [1, 1, 0.5, 180]],
    }
    waypoints["vehicle"].pop("volume")
    waypoints["vehicle"]["buoyancy"] = 115.9
    waypoints["vehicle"]["inertia"] = [[0.21, 0, 0], [0, 0.245, 0], [0, 0, 0.245]]
    return [circle, current, standard, faults, waypoints]


BASES = _bases()


def test_bases_are_valid():
    for data in BASES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert isinstance(ab.parse_scenario(dump_toml(data)), ab.Scenario)


# --------------------------------------------------------------------------------------------
# values and mutations

HUGE = (1e308, -1e308, 1.7976931348623157e308, 10**19, 10**400, -(10**400), 2**63, 2**63 - 1)
SPECIAL_FLOATS = st.sampled_from(
    [
        math.nan,
        math.inf,
        -math.inf,
        0.0,
        -0.0,
        -1.0,
        1e-308,
        5e-324,
        1e-12,
        1e12,
        *[h for h in HUGE if isinstance(h, float)],
    ]
)
NUMBERS = st.one_of(
    st.integers(min_value=-(10**6), max_value=10**6),
    st.sampled_from(HUGE),
    st.floats(allow_nan=True, allow_infinity=True),
    SPECIAL_FLOATS,
)
TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12)
KEYS = st.one_of(
    st.from_regex(r"[a-z_]{1,12}", fullmatch=True),
    st.sampled_from(
        [
            "name",
            "mass",
            "kind",
            "time",
            "unit",
            "options",
            "faults",
            "value",
            "position",
            "direction",
            "weights",
            "allocators",
            "admm",
            "pinv",
            "rho1",
            "tolerance",
            "waypoints",
            "schema",
            "dt",
            "duration",
        ]
    ),
)
SCALARS = st.one_of(
    NUMBERS, TEXT, st.booleans(), st.sampled_from(["off", "hold", "helix", "fixed", "pinv", "T1", "default", "stuck"])
)


def _values(depth: int = 2):
    if depth == 0:
        return SCALARS
    inner = _values(depth - 1)
    return st.one_of(
        SCALARS,
        st.lists(NUMBERS, max_size=8),  # wrong-length numeric arrays
        st.lists(st.lists(NUMBERS, min_size=0, max_size=7), max_size=7),  # (ragged) matrices
        st.builds(lambda n, x: [x] * n, st.integers(0, 8), SPECIAL_FLOATS),  # [nan]*k, [inf]*k, ...
        st.builds(list),
        st.builds(dict),
        st.builds(lambda: [[]]),  # fresh objects: mutations edit them
        st.lists(inner, max_size=3),
        st.dictionaries(KEYS, inner, max_size=3),
        st.lists(st.dictionaries(KEYS, inner, max_size=3), min_size=1, max_size=2),  # arrays of tables
    )


VALUES = _values()


def _pick(d: dict, draw):
    """(parent, key) of a random node: a random walk down from the top, stopping at each level with
    probability 1/3 (so every section is reached about as often, however many entries it has)."""
    parent, key = d, draw(st.sampled_from(sorted(d, key=str)))
    while True:
        node = parent[key]
        children = list(node) if isinstance(node, dict) else list(range(len(node))) if isinstance(node, list) else []
        if not children or draw(st.integers(0, 2)) == 0:
            return parent, key
        parent, key = node, draw(st.sampled_from(children))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _extreme(v, draw):
    """A value of the same kind pushed to the edge: NaN, inf, negative, zero, huge, wrong length."""
    if _is_number(v):
        return draw(
            st.one_of(
                SPECIAL_FLOATS,
                st.sampled_from(HUGE),
                st.just(-v),
                st.just(0),
                st.just(v * 1e300 if isinstance(v, float) else v * 10**400),
            )
        )
    if isinstance(v, list) and v and all(_is_number(x) for x in v):
        i = draw(st.integers(0, len(v) - 1))
        return draw(
            st.sampled_from(
                [
                    v[:i] + [draw(NUMBERS)] + v[i + 1 :],
                    v[:-1],
                    v + v[-1:],
                    [],
                    [0] * len(v),
                    [-x for x in v],
                    [math.nan] * len(v),
                ]
            )
        )
    if isinstance(v, list) and v and all(isinstance(x, list) and all(_is_number(y) for y in x) for x in v):
        i = draw(st.integers(0, len(v) - 1))
        return draw(
            st.sampled_from(
                [
                    v[:-1],
                    v[:i] + [v[i][:-1]] + v[i + 1 :],
                    [r + [0] for r in v],
                    [[-x for x in r] for r in v],
                    v[:i] + [_extreme(v[i], draw)] + v[i + 1 :],
                ]
            )
        )
    if isinstance(v, str):
        return draw(st.one_of(TEXT, st.just(v + "x"), st.just(v.upper()), st.just("")))
    if isinstance(v, list):  # an array of tables
        return draw(st.sampled_from([[], v[:-1], v + v[-1:], v[:1] * 3]))
    return draw(VALUES)


def _mutate(data: dict, draw) -> dict:
    d = copy.deepcopy(data)
    for _ in range(draw(st.integers(1, 4))):
        if not d:
            d[draw(KEYS)] = draw(VALUES)
            continue
        parent, key = _pick(d, draw)
        op = draw(st.sampled_from(["extreme", "extreme", "extreme", "replace", "replace", "delete", "add"]))
        if op == "extreme":
            parent[key] = _extreme(parent[key], draw)
        elif op == "replace":
            parent[key] = draw(VALUES)
        elif op == "delete":
            del parent[key]
        elif isinstance(parent[key], dict):  # add a key to a table
            parent[key][draw(KEYS)] = draw(VALUES)
        elif isinstance(parent, dict):
            parent[draw(KEYS)] = draw(VALUES)
        else:
            parent.append(draw(VALUES))
    return d


def _check_loaded(sc: ab.Scenario) -> None:
    """A scenario that loads must be usable by what consumes it next."""
    from allocbench.execution.runner import authority_notes, check_resources
    from allocbench.model.thrusters import allocation_problem, configuration_matrix

    K = configuration_matrix(sc)
    assert K.shape == (6, len(sc.thrusters.units)) and np.all(np.isfinite(K))
    for u in sc.thrusters.units:
        assert np.isclose(np.linalg.norm(u.direction), 1.0) and u.min_thrust < u.max_thrust
    assert sc.simulation.steps(sc.trajectory.duration) >= 1
    allocation_problem(sc)
    check_resources(sc, None)
    authority_notes(sc)


def _assert_clean(text: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            sc = ab.parse_scenario(text, "fuzz.toml")
        except ab.ScenarioError as exc:
            assert exc.problems, "a ScenarioError must list at least one problem"
            for p in exc.problems:
                assert "\n" not in p, f"one line per problem: {p!r}"
                assert ": " in p, f"problems are 'key.path: message': {p!r}"
            return
    _check_loaded(sc)


# --------------------------------------------------------------------------------------------


@FUZZ
@given(st.sampled_from(range(len(BASES))), st.data())
def test_mutated_scenarios_load_or_raise_scenario_error(base, data):
    mutated = _mutate(BASES[base], data.draw)
    _assert_clean(dump_toml(mutated))


@settings(FUZZ, max_examples=max(1, FUZZ.max_examples // 2))
@given(st.sampled_from(range(len(BASES))), st.data())
def test_mutated_toml_text_loads_or_raises_scenario_error(base, data):
    """Character-level damage to the file: insertions, deletions, truncation."""
    text = dump_toml(BASES[base])
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(text)))
        op = data.draw(st.sampled_from(["insert", "delete", "truncate"]))
        if op == "insert":
            text = (
                text[:i]
                + data.draw(
                    st.sampled_from(["[", "]", "=", '"', "\n", "nan", "[[x]]", "1e999", ",", "{", "#", "\\", "inf"])
                )
                + text[i:]
            )
        elif op == "delete":
            text = text[:i] + text[i + data.draw(st.integers(1, 20)) :]
        else:
            text = text[:i]
    _assert_clean(text)


@pytest.mark.parametrize("value", [10**400, -(10**400), 10**309, [10**400, 0, 0], [[10**400]]])
def test_integers_beyond_float_range_are_problems(value):
    """tomllib reads arbitrarily large integers; float() of them overflowed (OverflowError)."""
    d = copy.deepcopy(BASES[0])
    d["vehicle"]["mass"] = value
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario(dump_toml(d))
    assert len(info.value.problems) == 1 and info.value.problems[0].startswith("vehicle.mass: ")


def test_huge_matrix_entries_are_not_a_linalg_crash():
    d = copy.deepcopy(BASES[0])
    d["vehicle"]["inertia"] = [[1e308, 1e308, 0], [1e308, 1e308, 0], [0, 0, 1]]
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario(dump_toml(d))
    assert info.value.problems == ["vehicle.inertia: every entry must be within ±1e+09 (docs/scenario-format.md)"]


def test_duration_over_dt_overflow_is_a_problem():
    d = copy.deepcopy(BASES[0])
    d["trajectory"]["duration"] = 1e9  # the largest accepted (docs/scenario-format.md, magnitude bounds)
    d["simulation"]["dt"] = 1e-300
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario(dump_toml(d))
    assert info.value.problems[0].startswith("trajectory.duration: 1e+09 s at dt = 1e-300 s is not a countable")


def test_huge_direction_is_normalised_not_zeroed():
    d = copy.deepcopy(BASES[0])
    d["thrusters"]["unit"][0]["direction"] = [1e308, 1e308, 0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = ab.parse_scenario(dump_toml(d))
    assert np.allclose(sc.thrusters.units[0].direction, [2**-0.5, 2**-0.5, 0.0])


@pytest.mark.parametrize("name", ["", "  ", "../outside", "a/b", "a\\b", ".", "..", "tab\there"])
def test_scenario_name_must_be_a_folder_name(name):
    """The name becomes results/<name>/: '../x' wrote outside --out, '' wrote into --out itself."""
    d = copy.deepcopy(BASES[0])
    d["name"] = name
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario(dump_toml(d))
    assert len(info.value.problems) == 1 and info.value.problems[0].startswith("name: must ")


def test_deeply_nested_toml_is_a_syntax_error():
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario("a = " + "[" * 5000 + "]" * 5000)
    assert "nested too deeply" in str(info.value)
