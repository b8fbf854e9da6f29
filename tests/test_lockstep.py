"""Lockstep flights (sim.lockstep.simulate_many) against N separate `simulate` calls, the lane
interface of the compiled allocators, and the sweep's lockstep batches."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

import allocbench as ab
from allocbench.allocators.base import Allocation
from allocbench.sim import lockstep
from allocbench.sim.lockstep import TIMING_LABEL, TIMING_TICKS, group_scenarios, tick_clock
from allocbench.sweep.edit import dump_toml
from conftest import scenario_data

ROOT = Path(__file__).resolve().parents[1]
BASE = scenario_data(ROOT / "scenarios" / "bluerov2_heavy_circle_current.toml")  # its vehicle file merged in
LANE_ALLOCATORS = ["pinv", "pinv-scaled", "pinv-redistributed", "wls", "admm", "admm-box"]
REL = 1e-9  # the contract: equal to simulate to 1e-9 relative (module docstring of sim.lockstep)


def scenario(i: int, duration: float = 3.0, **edits) -> ab.Scenario:
    """Variant i of the current helix: its own current direction, controller model and faults."""
    d = tomllib.loads(dump_toml(BASE))
    d["trajectory"]["duration"], d["trajectory"]["ramp_time"] = duration, 1.0
    d["current"]["sideslip_deg"] = float((67 * i) % 360)
    d["controller"]["model_error"] = 0.1 if i % 2 else 0.0
    d["simulation"]["seed"] = i
    if i % 4 == 1:  # one thruster off at 1 s, the allocator told
        d["faults"] = [{"time": 1.0, "thruster": f"T{1 + i % 8}", "kind": "off"}]
    elif i % 4 == 2:  # stuck, then a weaker one: two fault segments
        d["faults"] = [
            {"time": 0.5, "thruster": "T5", "kind": "stuck", "value": 10.0},
            {"time": 1.5, "thruster": "T2", "kind": "efficiency", "value": 0.5},
        ]
    elif i % 4 == 3 and i > 4:  # both right vertical thrusters lost early: rank 5, diverges with some allocators
        d["faults"] = [{"time": 0.3, "thruster": "T5", "kind": "off"}, {"time": 0.3, "thruster": "T7", "kind": "off"}]
    for key, value in edits.items():
        section, name = key.split("__")
        d[section][name] = value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ab.parse_scenario(dump_toml(d))


def assert_same_run(lock: ab.Run, single: ab.Run) -> None:
    """Equal to 1e-9 relative on every timeseries column and metric but the solve times."""
    assert (lock.status, lock.message, lock.failed_steps, lock.first_error) == (
        single.status,
        single.message,
        single.failed_steps,
        single.first_error,
    )
    timing = "batch_solve_time_ns" if "batch_solve_time_ns" in lock.timeseries else "solve_time_ns"
    a = lock.timeseries.drop(columns=[timing, "status", "iterations"])
    b = single.timeseries.drop(columns=["solve_time_ns", "status", "iterations"])
    assert list(a.columns) == list(b.columns)
    np.testing.assert_allclose(a.to_numpy(float), b.to_numpy(float), rtol=REL, atol=0.0)
    assert lock.timeseries["status"].astype(str).tolist() == single.timeseries["status"].astype(str).tolist()
    assert lock.timeseries["iterations"].equals(single.timeseries["iterations"])
    for key, value in single.metrics.items():
        if key.startswith("solve_time_") or key == "deadline_misses":
            continue
        np.testing.assert_allclose(lock.metrics[key], value, rtol=REL, atol=0.0, err_msg=key)


@pytest.fixture(scope="module")
def batch() -> list[ab.Scenario]:
    return [scenario(i) for i in range(8)]


@pytest.mark.parametrize("name", LANE_ALLOCATORS)
def test_lanes_equal_simulate(name, batch):
    runs = ab.simulate_many(batch, name)
    assert len(runs) == len(batch)
    for sc, run in zip(batch, runs):
        assert run.info["lockstep"]["path"] == "lanes"
        assert run.info["lockstep"]["batch"] == len(batch)
        assert_same_run(run, ab.simulate(sc, name))


@pytest.mark.parametrize("name", ["px4-sequential", "sequential-desaturation-6dof", "uuv-thruster-manager", "ardusub"])
def test_fielded_mixers_fly_compiled_lanes(name, batch):
    """The fielded mixers have compiled lanes too (ArduSub's mixer, which the firmware cannot reconfigure,
    flies its intact mixer through the known loss of flight 1)."""
    flights = [batch[i] for i in (0, 1, 4)] if name == "ardusub" else batch
    runs = ab.simulate_many(flights, name)
    for sc, run in zip(flights, runs):
        assert run.info["lockstep"]["path"] == "lanes"
        assert_same_run(run, ab.simulate(sc, name))


def test_a_diverging_lane_is_retired_alone(batch):
    runs = ab.simulate_many(batch, "wls", optimality=False)
    statuses = [r.status for r in runs]
    assert "diverged" in statuses and "completed" in statuses  # the double loss at 0.3 s diverges, the rest fly
    for sc, run in zip(batch, runs):
        single = ab.simulate(sc, "wls", optimality=False)
        assert len(run.timeseries) == len(single.timeseries)
        assert_same_run(run, single)


def test_solve_time_is_labelled_batch_time(batch):
    run = ab.simulate_many(batch[:3], "admm", optimality=False)[0]
    assert "solve_time_ns" not in run.timeseries and "batch_solve_time_ns" in run.timeseries
    assert not any(k.startswith("solve_time_") for k in run.metrics) and "deadline_misses" not in run.metrics
    assert {"batch_solve_time_p50_us", "batch_solve_time_max_us", "batch_deadline_misses"} <= set(run.metrics)
    expected = TIMING_TICKS if tick_clock() is not None else TIMING_LABEL
    assert run.info["lockstep"]["timing"] == expected
    assert (run.timeseries["batch_solve_time_ns"] >= 0).all()
    assert run.timeseries["batch_solve_time_ns"].median() > 0  # each call timed (an ADMM call is not free)


@pytest.mark.parametrize("name", ["wls", "admm"])
def test_step_by_step_driver_equals_simulate(name, batch, monkeypatch):
    """The driver used where there is no cycle counter (one compiled call per step for all lanes, timed as
    a batch) flies the same flights, diverging lane included, and says how it was timed (serial kernels:
    the parallel ones are the same code under prange and would only add their compile time here)."""
    monkeypatch.setattr(lockstep, "tick_clock", lambda: None)
    runs = ab.simulate_many(batch, name, optimality=False, parallel=False)
    assert {r.info["lockstep"]["timing"] for r in runs} == {TIMING_LABEL} == {"batch allocation time / N"}
    for sc, run in zip(batch, runs):
        assert_same_run(run, ab.simulate(sc, name, optimality=False))


class HalfBroken:
    """A plug-in without lanes: pinv + clip, but every 7th call leaves the box (a failed step)."""

    name = "half-broken"

    def __init__(self, problem, tolerance="default"):
        self.T = np.linalg.pinv(problem.K)
        self.lo, self.hi = np.array(problem.f_min), np.array(problem.f_max)
        self.calls = 0

    def solve(self, tau):
        self.calls += 1
        f = np.clip(self.T @ tau, self.lo, self.hi)
        if self.calls % 7 == 0:
            f = f + 2.0 * (self.hi - self.lo)
        return Allocation(f, None, "solved")

    def reset(self):
        self.calls = 0


def test_plugin_without_lanes_flies_per_flight_calls(batch):
    runs = ab.simulate_many(batch[:4], HalfBroken, optimality=False)
    for sc, run in zip(batch[:4], runs):
        assert run.info["lockstep"]["path"] == "per-flight calls"
        assert "solve_time_ns" in run.timeseries  # per-call times: the per-call column
        single = ab.simulate(sc, HalfBroken, optimality=False)
        assert run.failed_steps == single.failed_steps > 0
        assert run.first_error == "thrust outside the bounds"
        assert_same_run(run, single)


def test_scenarios_of_other_structures_are_grouped():
    scs = [scenario(0, 2.0), scenario(1, 3.0), scenario(2, 2.0)]
    assert group_scenarios(scs) == ([[0, 2], [1]], [])
    notes: list[str] = []
    runs = ab.simulate_many(scs, "pinv", optimality=False, notes=notes)
    assert notes == ["simulate_many: 3 flights in 2 lockstep batches (thruster count, dt, substeps or duration differ)"]
    assert [r.info["lockstep"]["batch"] for r in runs] == [2, 1, 2]
    assert [len(r.timeseries) for r in runs] == [200, 300, 200]
    with pytest.warns(UserWarning, match="2 lockstep batches"):
        ab.simulate_many(scs, "pinv", optimality=False)
    assert ab.simulate_many([], "pinv") == []


@pytest.mark.parametrize("name", ["wls", "admm", "admm-box", "pinv-redistributed", "pinv-scaled"])
def test_solve_lanes_continue_each_lanes_state(name):
    sc = scenario(0)
    problem = ab.allocation_problem(sc)
    rng = np.random.default_rng(3)
    taus = rng.normal(scale=[40, 40, 40, 5, 5, 5], size=(5, 3, 6))  # 5 steps x 3 lanes
    alloc = ab.make_allocator(name, problem)
    state = [alloc.lane_spec().ws.copy() for _ in range(3)]
    fresh = [ab.make_allocator(name, problem) for _ in range(3)]
    for step in taus:
        F, its, status = alloc.solve_lanes(step, None, state)
        for lane in range(3):
            r = fresh[lane].solve(step[lane])
            np.testing.assert_allclose(F[lane], r.thrust, rtol=1e-12, atol=1e-12)
            assert its[lane] == (-1 if r.iterations is None else r.iterations)
            assert status[lane] == r.status
    with pytest.raises(ValueError, match="per-step bounds are not supported"):
        alloc.solve_lanes(taus[0], object(), state)


def test_sweep_batches_equal_cells():
    from allocbench.sweep.cells import run_batch, run_cell
    from allocbench.sweep.run import lockstep_note, lockstep_tasks

    texts = [dump_toml(tomllib.loads(dump_toml(BASE)) | {"trajectory": BASE["trajectory"] | {"duration": 1.0}})]
    texts.append(texts[0].replace("sideslip_deg = 30.0", "sideslip_deg = 120.0"))
    tasks = [
        {"cell": f"c{i}", "text": t, "allocators": ["pinv", "admm"], "tolerance": None} for i, t in enumerate(texts)
    ]
    assert [len(b["cells"]) for b in lockstep_tasks(tasks * 70, workers=1)] == [64, 64, 12]
    assert [len(b["cells"]) for b in lockstep_tasks(tasks, workers=2)] == [1, 1]
    result = run_batch({"cell": "b", "cells": tasks, "allocators": ["pinv", "admm"], "tolerance": None})
    assert [r["cell"] for r in result["batch"]] == ["c0", "c1"]
    assert result["paths"] == {"pinv": ["lanes"], "admm": ["lanes"]}
    assert lockstep_note({"pinv": {"lanes"}, "daqp": {"per-flight calls"}}) == (
        "lockstep batches (pinv: lanes; daqp: per-flight calls); on the lanes path solve times are the allocator "
        "calls timed in compiled code, recorded as batch_solve_time_* (--no-lockstep for per-call solve_time_*)"
    )
    for task, res in zip(tasks, result["batch"]):
        ref = run_cell(task)
        for a, b in zip(res["runs"], ref["runs"]):
            assert (a["allocator"], a["status"], a["message"]) == (b["allocator"], b["status"], b["message"])
            for key, value in b["metrics"].items():
                if not key.startswith("solve_time_") and key != "deadline_misses":
                    np.testing.assert_allclose(a["metrics"][key], value, rtol=REL, atol=0.0, err_msg=key)


def test_serial_and_parallel_kernels_have_their_own_cache_entries():
    """numba keys its on-disk cache by qualified name and line, not by the parallel flag: the two builds
    of a lockstep kernel must not share a name, or one would be loaded for both."""
    from allocbench.dynamics import lockstep_kernels as lk

    for serial, parallel in [
        (lk.lanes_run, lk.lanes_run_parallel),
        (lk.lanes_allocate, lk.lanes_allocate_parallel),
        (lk.lanes_advance, lk.lanes_advance_parallel),
    ]:
        assert serial.py_func.__qualname__ + "_parallel" == parallel.py_func.__qualname__
        assert not serial.targetoptions.get("parallel") and parallel.targetoptions.get("parallel")


def test_with_numba_jit_disabled_the_step_by_step_driver_flies_the_same_flights():
    """NUMBA_DISABLE_JIT=1 (the kernels run as Python; there is no cycle counter): simulate_many takes the
    step-by-step driver and still equals simulate, both run as Python in one fresh process; that driver
    never reads the cycle counter (where it is unusable, reading it may trap)."""
    import os
    import subprocess
    import sys

    code = f"""
import warnings
import allocbench as ab
from allocbench.sim import lockstep
from allocbench.dynamics import lockstep_kernels
from test_lockstep import scenario, assert_same_run
warnings.simplefilter("ignore")
assert lockstep.tick_clock() is None
def no_counter():
    raise AssertionError("the step-by-step driver read the cycle counter")
lockstep_kernels._ticks = no_counter
batch = [scenario(i, duration=0.4) for i in (0, 1, 3)]
for name in ("wls", "admm"):
    runs = ab.simulate_many(batch, name, optimality=False)
    assert {{r.info["lockstep"]["timing"] for r in runs}} == {{{TIMING_LABEL!r}}}
    for sc, run in zip(batch, runs):
        assert_same_run(run, ab.simulate(sc, name, optimality=False))
print("ok")
"""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=os.pathsep.join([str(ROOT / "tests"), *sys.path]))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


T200_BASE = scenario_data(ROOT / "scenarios" / "bluerov2_heavy_t200_circle_current.toml")
T200_RATE_BASE = scenario_data(ROOT / "scenarios" / "bluerov2_heavy_t200_rate_limited.toml")


def supplied(base: dict, duration: float = 1.5, **battery) -> ab.Scenario:
    """A short T200 flight (with its [battery], updated by `battery`), T1 off at 0.5 s (a fault switch)."""
    d = tomllib.loads(dump_toml(base))
    d["trajectory"]["duration"], d["trajectory"]["ramp_time"] = duration, 0.75
    d["battery"].update(battery)
    d["faults"] = [{"time": 0.5, "thruster": "T1", "kind": "off"}]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ab.parse_scenario(dump_toml(d))


def rate_limited_ideal() -> ab.Scenario:
    """The ideal-thruster helix with a thrust rate limit (per-step bounds, no T200)."""
    d = tomllib.loads(dump_toml(BASE))
    d["trajectory"]["duration"], d["trajectory"]["ramp_time"] = 1.5, 0.75
    d["thrusters"]["rate_limit"] = 50.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ab.parse_scenario(dump_toml(d))


@pytest.mark.parametrize("name", ["pinv", "admm", "daqp"])
def test_t200_battery_and_rate_limited_flights_fly_in_lockstep_equal_to_simulate(name):
    """One batch: a T200 + battery flight, the same whose small pack empties, the rate-limited T200 one and
    an ideal flight with a rate limit and one without (the mix shares a structure: 8 thrusters, dt, steps)."""
    plain = tomllib.loads(dump_toml(BASE))
    plain["trajectory"]["duration"], plain["trajectory"]["ramp_time"] = 1.5, 0.75
    scs = [
        supplied(T200_BASE),
        supplied(T200_BASE, capacity_Ah=2e-3),  # empties within the flight
        supplied(T200_RATE_BASE),
        rate_limited_ideal(),
        ab.parse_scenario(dump_toml(plain)),
    ]
    assert group_scenarios(scs) == ([[0, 1, 2, 3, 4]], [])
    notes: list[str] = []
    runs = ab.simulate_many(scs, name, optimality=False, notes=notes)
    assert notes == []
    assert {r.info["lockstep"]["path"] for r in runs} == {"per-flight calls"}
    assert {r.info["lockstep"]["batch"] for r in runs} == {5}
    assert "battery empty at t = " in runs[1].message
    assert "pwm_us.T1" in runs[0].timeseries and "f_min.T1" in runs[3].timeseries
    for sc, run in zip(scs, runs):
        assert_same_run(run, ab.simulate(sc, name, optimality=False))


def test_ideal_batches_keep_the_compiled_lanes(batch):
    runs = ab.simulate_many(batch[:2], "pinv", optimality=False)
    assert {r.info["lockstep"]["path"] for r in runs} == {"lanes"}
