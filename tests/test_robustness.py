"""Issue 8: crashing and hanging solvers, interruptions, numerical edge cases, resource limits and
bad input through the real command line. Nothing lost, nothing crashes, every problem is named."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import allocbench as ab
from allocbench.execution.runner import OUTCOMES, RunRefused, authority_notes, fly, timeseries_bytes
from allocbench.results import read_manifest, read_metrics, read_timeseries
from allocbench.sim.metrics import is_machine_dependent
from conftest import CIRCLE, SCENARIOS, dump_toml, scenario_data, short

STANDARD = SCENARIOS / "bluerov2_standard_hold.toml"
TIMING_COLUMNS = ["solve_time_ns"]
# The limit counts from the worker's "ready" (its start-up and imports are not counted: about
# 0.05 s with the fork server, 2-4 s with spawn, minutes if numba's cache is cold). A good flight
# of the 2 s scenario below takes 0.2-0.5 s here, 2 s on a loaded machine: 5 s leaves room.
TIMEOUT_S = 5.0


def _quiet_parse(data: dict, source: str | None = None) -> ab.Scenario:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ab.parse_scenario(dump_toml(data), source)


@pytest.fixture(scope="module")
def circle_2s() -> ab.Scenario:
    data = short(scenario_data(CIRCLE), 2.0)
    data["name"] = "robust-circle"
    return _quiet_parse(data)


@pytest.fixture(scope="module")
def reference_run(circle_2s, tmp_path_factory):
    """pinv and wls flown in this process, without the bad plug-ins."""
    result = fly(circle_2s, ["pinv", "wls"], tmp_path_factory.mktemp("reference"), isolate=False)
    assert [o.status for o in result.outcomes] == ["completed", "completed"]
    return result


@pytest.fixture(scope="module")
def isolated_run(circle_2s, tmp_path_factory):
    """The same two allocators with an aborting and a hanging plug-in between them, isolated."""
    out = tmp_path_factory.mktemp("isolated")
    started = time.monotonic()
    result = fly(circle_2s, ["pinv", "plugins:Abort", "plugins:Hang", "wls"], out, isolate=True, timeout=TIMEOUT_S)
    return result, time.monotonic() - started


def assert_same_flight(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Equal bit for bit on every column but the solve times (the same code on the same machine, in
    another process: exact is the contract)."""
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    for col in a.columns:
        if col in TIMING_COLUMNS:
            continue
        x, y = a[col].to_numpy(), b[col].to_numpy()
        if x.dtype == np.float64:
            assert np.array_equal(x.view(np.int64), y.view(np.int64)), col
        else:
            assert a[col].astype(str).tolist() == b[col].astype(str).tolist(), col


def _untimed(metrics: dict) -> dict:
    """Metrics without those of the machine's clock (solve times, deadline misses), as bit patterns
    (NaN == NaN, 0.0 != -0.0)."""
    return {k: np.float64(v).tobytes() for k, v in metrics.items() if not is_machine_dependent(k)}


# --------------------------------------------------------------------------------------------
# isolation


def test_abort_and_hang_are_recorded_and_the_others_are_untouched(isolated_run, reference_run):
    result, elapsed = isolated_run
    by_name = {o.allocator: o for o in result.outcomes}
    assert list(by_name) == ["pinv", "plugins:Abort", "plugins:Hang", "wls"]

    abort = by_name["plugins:Abort"]
    assert abort.status == "crashed" and abort.run is None
    assert "SIGABRT" in abort.message and "signal 6" in abort.message
    assert "plugins.py" in abort.message and "in solve" in abort.message  # where it died

    hang = by_name["plugins:Hang"]
    assert hang.status == "timeout" and hang.run is None
    assert f"no result within the {TIMEOUT_S:g} s limit" in hang.message
    assert "worker killed" in hang.message and "in solve" in hang.message
    assert elapsed < 120  # nobody waited 1e6 s

    manifest = read_manifest(result.folder)
    assert manifest["complete"] is True
    assert manifest["allocators"]["plugins:Abort"] == {
        "outcome": "crashed",
        "message": abort.message,
        "failed_steps": 0,
        "first_error": "",
    }
    assert manifest["allocators"]["plugins:Hang"] == {
        "outcome": "timeout",
        "message": hang.message,
        "failed_steps": 0,
        "first_error": "",
    }
    files = sorted(p.name for p in (result.folder / "timeseries").iterdir())
    assert files == ["pinv.parquet", "wls.parquet"]

    reference = {o.allocator: o for o in reference_run.outcomes}
    for name in ("pinv", "wls"):
        assert by_name[name].status == "completed"
        assert manifest["allocators"][name]["outcome"] == "completed"
        assert_same_flight(by_name[name].run.timeseries, reference[name].run.timeseries)
        assert_same_flight(read_timeseries(result.folder, name), read_timeseries(reference_run.folder, name))
        assert _untimed(by_name[name].run.metrics) == _untimed(reference[name].run.metrics)
    metrics = read_metrics(result.folder)
    assert set(metrics["allocator"]) == {"pinv", "wls"}


def test_the_report_lists_crashed_and_timed_out_allocators(isolated_run):
    from allocbench.analysis.report import write_report

    result, _ = isolated_run
    text = write_report(result.folder).read_text()
    assert "| plugins:Abort | **crashed** |" in text and "SIGABRT" in text
    assert "| plugins:Hang | **timeout** |" in text


def test_parallel_flights_give_the_same_results_in_the_requested_order(circle_2s, reference_run, tmp_path):
    """jobs = 2: two workers fly at once; crash and hang are still recorded, the others are bit for
    bit the in-process flights, and outcomes, manifest and metrics.csv keep the requested order."""
    names = ["pinv", "plugins:Abort", "plugins:Hang", "wls"]
    in_flight, most = set(), [0]

    def on_start(allocator, steps):
        in_flight.add(allocator)
        most[0] = max(most[0], len(in_flight))

    result = fly(
        circle_2s,
        names,
        tmp_path,
        isolate=True,
        timeout=TIMEOUT_S,
        jobs=2,
        on_start=on_start,
        on_done=lambda o: in_flight.discard(o.allocator),
    )
    assert most[0] == 2 and not in_flight
    assert [(o.allocator, o.status) for o in result.outcomes] == [
        ("pinv", "completed"),
        ("plugins:Abort", "crashed"),
        ("plugins:Hang", "timeout"),
        ("wls", "completed"),
    ]
    manifest = read_manifest(result.folder)
    assert list(manifest["allocators"]) == names and manifest["jobs"] == 2 and manifest["complete"] is True
    assert list(dict.fromkeys(read_metrics(result.folder)["allocator"])) == ["pinv", "wls"]
    reference = {o.allocator: o for o in reference_run.outcomes}
    for o in result.outcomes:
        if o.run is not None:
            assert_same_flight(o.run.timeseries, reference[o.allocator].run.timeseries)
            assert _untimed(o.run.metrics) == _untimed(reference[o.allocator].run.metrics)
    (result.folder / "timeseries" / "wls.parquet").unlink()  # resume flies wls alone
    resumed = fly(circle_2s, names, tmp_path, isolate=True, timeout=TIMEOUT_S, jobs=2, resume=True)
    assert [o.allocator for o in resumed.outcomes] == ["plugins:Abort", "plugins:Hang", "wls"]
    manifest = read_manifest(result.folder)
    assert list(manifest["allocators"]) == names and manifest["jobs"] == 2


def test_jobs_settings_are_checked(circle_2s, tmp_path):
    with pytest.raises(RunRefused, match="jobs > 1 needs isolation"):
        fly(circle_2s, ["pinv", "wls"], tmp_path, isolate=False, jobs=2)
    with pytest.raises(RunRefused, match="jobs must be a whole number >= 1, got 0"):
        fly(circle_2s, ["pinv", "wls"], tmp_path, jobs=0)
    assert not (tmp_path / circle_2s.name).exists()


def test_segfault_is_recorded_with_its_signal(circle_2s, tmp_path):
    result = fly(circle_2s, ["plugins:Segfault"], tmp_path, isolate=True)
    (o,) = result.outcomes
    assert o.status == "crashed" and "SIGSEGV" in o.message and "signal 11" in o.message
    assert read_manifest(result.folder)["complete"] is True


def test_exit_and_constructor_errors_in_a_worker_are_failed_and_error(circle_2s, tmp_path):
    result = fly(circle_2s, ["plugins:Exit", "plugins:BadInit"], tmp_path, isolate=True)
    assert [(o.status, o.message) for o in result.outcomes] == [
        ("failed", "failed 200 of 200 steps (100 %); first: raised SystemExit: 3"),
        ("error", "RuntimeError: bad plug-in: no solver licence"),
    ]


def test_progress_reaches_the_parent_from_the_worker(circle_2s, tmp_path):
    calls = []
    fly(circle_2s, ["pinv"], tmp_path, isolate=True, on_progress=lambda a, k, n: calls.append((k, n)))
    steps = circle_2s.simulation.steps(circle_2s.trajectory.duration)
    assert calls and calls[-1] == (steps, steps)
    assert [k for k, _ in calls] == sorted(k for k, _ in calls)


def test_isolation_is_the_default_for_more_than_one_allocator(circle_2s, tmp_path):
    result = fly(circle_2s, ["pinv", "admm"], tmp_path)
    assert all("worker" in o.run.info for o in result.outcomes)
    single = fly(circle_2s, ["pinv"], tmp_path / "single")
    assert "worker" not in single.outcomes[0].run.info


def test_timeout_settings_are_checked(circle_2s, tmp_path):
    with pytest.raises(RunRefused, match="a timeout needs isolation"):
        fly(circle_2s, ["pinv"], tmp_path, isolate=False, timeout=5)
    with pytest.raises(RunRefused, match=r"timeout must be a finite number of seconds >= 0 \(0: no limit\), got -1"):
        fly(circle_2s, ["pinv"], tmp_path, timeout=-1)
    assert not (tmp_path / circle_2s.name).exists()


def test_fork_start_method_is_refused(circle_2s, tmp_path):
    with pytest.raises(RunRefused, match="'fork' start method is not safe"):
        fly(circle_2s, ["pinv"], tmp_path, isolate=True, start_method="fork")
    assert not (tmp_path / circle_2s.name).exists()


# --------------------------------------------------------------------------------------------
# nothing lost: Ctrl-C and resume


def _interrupt_on(name: str):
    """on_start/on_progress pair that raises KeyboardInterrupt once `name` is under way."""
    state = {"current": None, "started": []}

    def on_start(allocator, steps):
        state["current"] = allocator
        state["started"].append(allocator)

    def on_progress(allocator, k, steps):
        if allocator == name and k > 0:
            raise KeyboardInterrupt

    return state, on_start, on_progress


@pytest.mark.parametrize("isolate", [False, True], ids=["in-process", "isolated"])
def test_ctrl_c_keeps_finished_allocators_and_resume_flies_only_the_rest(circle_2s, tmp_path, isolate):
    names = ["pinv", "admm", "wls"]
    state, on_start, on_progress = _interrupt_on("admm")
    with pytest.raises(KeyboardInterrupt):
        fly(circle_2s, names, tmp_path, isolate=isolate, on_start=on_start, on_progress=on_progress)
    folder = tmp_path / circle_2s.name
    manifest = read_manifest(folder)
    assert manifest["complete"] is False
    assert list(manifest["allocators"]) == ["pinv"] and manifest["allocators"]["pinv"]["outcome"] == "completed"
    pinv_file = folder / "timeseries" / "pinv.parquet"
    before = (pinv_file.stat().st_mtime_ns, read_timeseries(folder, "pinv"))
    assert sorted(p.name for p in (folder / "timeseries").iterdir()) == ["pinv.parquet"]  # no temp files

    if not isolate:  # the report of the interrupted folder says so
        from allocbench.analysis.report import write_report

        assert "**no** (interrupted" in write_report(folder).read_text()

    started = []
    result = fly(circle_2s, names, tmp_path, isolate=isolate, resume=True, on_start=lambda a, steps: started.append(a))
    assert started == ["admm", "wls"]  # only what was missing
    assert [o.allocator for o in result.outcomes] == ["admm", "wls"] and result.ok
    manifest = read_manifest(folder)
    assert manifest["complete"] is True and list(manifest["allocators"]) == names
    assert pinv_file.stat().st_mtime_ns == before[0]  # pinv was not rewritten
    assert set(read_metrics(folder)["allocator"]) == set(names)

    # a finished allocator whose timeseries file went missing counts as missing
    (folder / "timeseries" / "wls.parquet").unlink()
    started.clear()
    fly(circle_2s, names, tmp_path, isolate=isolate, resume=True, on_start=lambda a, steps: started.append(a))
    assert started == ["wls"] and (folder / "timeseries" / "wls.parquet").exists()


def test_ctrl_c_inside_a_solver_in_process(circle_2s, tmp_path):
    with pytest.raises(KeyboardInterrupt):
        fly(circle_2s, ["pinv", "plugins:Interrupt"], tmp_path, isolate=False)
    manifest = read_manifest(tmp_path / circle_2s.name)
    assert manifest["complete"] is False and list(manifest["allocators"]) == ["pinv"]


def test_ctrl_c_kills_a_hung_worker(circle_2s, tmp_path):
    """The hang plug-in writes its pid; after KeyboardInterrupt that process must be gone."""
    data = tomllib.loads(circle_2s.source_text)
    pidfile = tmp_path / "hang.pid"
    with warnings.catch_warnings():  # (dump_toml writes bare table names: add this one by hand)
        warnings.simplefilter("ignore")
        sc = ab.parse_scenario(dump_toml(data) + f'[allocation.options."plugins:Hang"]\npidfile = "{pidfile}"\n')
    assert sc.allocation.options["plugins:Hang"] == {"pidfile": str(pidfile)}

    def on_progress(allocator, k, steps):  # the first message comes before the hang
        if pidfile.exists():
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fly(sc, ["plugins:Hang"], tmp_path / "out", isolate=True, on_progress=on_progress)
    pid = int(pidfile.read_text())
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(pid):
        time.sleep(0.05)
    assert not _alive(pid), f"worker {pid} survived Ctrl-C"
    assert read_manifest(tmp_path / "out" / sc.name)["complete"] is False


def test_ctrl_c_with_parallel_flights_kills_every_worker_and_keeps_what_finished(circle_2s, tmp_path):
    """jobs = 2: pinv and a hung plug-in fly together; Ctrl-C once wls is under way (pinv is done)."""
    data = tomllib.loads(circle_2s.source_text)
    pidfile = tmp_path / "hang.pid"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = ab.parse_scenario(dump_toml(data) + f'[allocation.options."plugins:Hang"]\npidfile = "{pidfile}"\n')
    done = []

    def on_progress(allocator, k, steps):
        if allocator == "wls" and pidfile.exists():
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fly(
            sc,
            ["pinv", "plugins:Hang", "wls"],
            tmp_path / "out",
            jobs=2,
            on_progress=on_progress,
            on_done=lambda o: done.append(o.allocator),
        )
    assert done == ["pinv"]
    pid = int(pidfile.read_text())
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(pid):
        time.sleep(0.05)
    assert not _alive(pid), f"worker {pid} survived Ctrl-C"
    manifest = read_manifest(tmp_path / "out" / sc.name)
    assert manifest["complete"] is False and list(manifest["allocators"]) == ["pinv"]


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return not sys.platform.startswith("linux")
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is dead, just not yet reaped


# --------------------------------------------------------------------------------------------
# numerical edge cases


def test_bluerov2_standard_loads_with_the_rank_warning():
    with pytest.warns(UserWarning, match=r"rank 5 < 6; uncontrollable: -0.011 X \+ M"):
        sc = ab.load_scenario(STANDARD)
    assert len(sc.thrusters.units) == 6 and sc.trajectory.kind == "hold" and sc.current.speed > 0
    assert sc.allocation.allocators == ab.model.scenario.DEFAULT_ALLOCATORS  # no list in the file: the default


def test_bluerov2_standard_flies_with_the_default_list_and_the_report_names_the_lost_dof(tmp_path):
    from allocbench.analysis.report import write_report
    from allocbench.execution.runner import default_allocators

    data = short(scenario_data(STANDARD), 1.0)
    sc = _quiet_parse(data)
    result = fly(sc, None, tmp_path, isolate=False)
    flown = [o.allocator for o in result.outcomes]
    assert flown == default_allocators(sc) and {"pinv", "wls"} <= set(flown)
    for o in result.outcomes:
        assert o.status == "completed", (o.allocator, o.message)
        assert o.run.metrics["failed_steps"] == 0 and o.run.metrics["position_max_m"] < 0.05
    text = write_report(result.folder).read_text()
    assert "rank K < 6; uncontrollable wrench directions: -0.011 X + M." in text


def test_a_fault_that_removes_heave_is_reported_not_crashed_on(tmp_path):
    from allocbench.analysis.report import write_report

    data = short(scenario_data(CIRCLE), 2.0)
    data["faults"] = [{"time": 1.0, "thruster": f"T{i}", "kind": "off"} for i in (5, 6, 7, 8)]
    sc = _quiet_parse(data)
    note = "from t = 1 s, with T5, T6, T7, T8 lost: rank K = 3, uncontrollable: pure Z; 0.085 Y + K; -0.085 X + M"
    assert authority_notes(sc) == [note]
    result = fly(sc, ["pinv", "wls", "daqp", "plugins:Flaky"], tmp_path, isolate=False)
    steps = sc.simulation.steps(sc.trajectory.duration)
    for o in result.outcomes:
        assert o.status in ("completed", "diverged", "error"), o
        assert note in o.message
        if o.status == "diverged":  # its partial timeseries is kept
            ts = read_timeseries(result.folder, o.allocator)
            assert 100 < len(ts) < steps and len(ts) == read_manifest(result.folder)["allocators"][o.allocator]["steps"]
    manifest = read_manifest(result.folder)
    assert manifest["complete"] is True
    assert all(note in manifest["allocators"][o.allocator]["message"] for o in result.outcomes)
    assert note in write_report(result.folder).read_text()


def test_far_outside_demands_are_handled_by_every_allocator(tmp_path):
    """3x the per-axis attainable maxima, each axis and sign and all axes at once: every available
    allocator answers in bounds or its failure is recorded; nothing escapes fly()."""
    from allocbench.allocators.registry import available_allocators, make_allocator
    from allocbench.model.thrusters import allocation_problem, attainable_maxima, configuration_matrix, thrust_limits
    from allocbench.sim.loop import check_allocation

    sc = ab.load_scenario(CIRCLE)
    problem = allocation_problem(sc)
    extremes = attainable_maxima(configuration_matrix(sc), *thrust_limits(sc))  # (6, 2)
    demands = [3.0 * extremes[j, c] * np.eye(6)[j] for j in range(6) for c in (0, 1)]
    demands.append(3.0 * extremes[:, 1])
    from allocbench.allocators.registry import specs

    # a firmware mixer is built only for the vehicle of its frame (the 6-thruster one refuses the Heavy)
    names = [n for n in available_allocators() if n != "ardusub-vectored"]
    assert len(names) >= 3 and specs()["ardusub-vectored"].family == "fielded"
    unusable: dict[str, list[str]] = {}
    for name in names:
        alloc = make_allocator(name, problem)
        for tau in demands:
            try:
                f, why = check_allocation(alloc.solve(tau), problem)
            except Exception as exc:  # recorded as a failed step by simulate
                f, why = None, f"{type(exc).__name__}: {exc}"
            if f is None:
                unusable.setdefault(name, []).append(why)
            else:
                assert np.all(f >= problem.f_min) and np.all(f <= problem.f_max)
                assert np.all(np.isfinite(f))
    # In closed loop: a reference far too fast for the thrusters (4 s laps of an 8 m circle).
    data = short(scenario_data(CIRCLE), 1.0)
    data["trajectory"].update(radius=8.0, period=4.0, ramp_time=0.0)
    fast = _quiet_parse(data)
    result = fly(fast, names, tmp_path, isolate=False)
    assert [o.allocator for o in result.outcomes] == names
    for o in result.outcomes:
        assert o.status in OUTCOMES
        if o.run is not None:
            ts = o.run.timeseries
            assert max(ts["tau_des.X"].abs().max(), ts["tau_des.Y"].abs().max()) > 2 * extremes[0, 1]
            f = ts[[c for c in ts.columns if c.startswith("f_cmd.")]].to_numpy()
            assert np.all(np.isfinite(f)) and f.min() >= problem.f_min.min() and f.max() <= problem.f_max.max()
            if o.allocator in unusable:
                assert o.run.metrics["failed_steps"] > 0
    assert read_manifest(result.folder)["complete"] is True


# --------------------------------------------------------------------------------------------
# resource limits


def test_a_timeseries_over_the_limit_is_refused_before_flying(circle_2s, tmp_path):
    first = fly(circle_2s, ["pinv"], tmp_path)  # an earlier run in the same folder
    before = {p: p.stat().st_mtime_ns for p in first.folder.rglob("*")}
    need = timeseries_bytes(circle_2s)
    assert need == 200 * 52 * 8  # t, solve time, iterations, status, 5 x 6 DOF, 2 x 8 thrusters, 2
    with pytest.raises(RunRefused) as info:
        fly(circle_2s, ["pinv", "wls"], tmp_path, max_timeseries_bytes=10_000)
    msg = str(info.value)
    assert msg == (
        "robust-circle: the timeseries would be about 83.2 kB per allocator (200 steps x 52 "
        "columns x 8 bytes), over the limit of 10 kB; shorten trajectory.duration, raise "
        "simulation.dt, or raise the limit"
    )
    assert {p: p.stat().st_mtime_ns for p in first.folder.rglob("*")} == before  # nothing touched
    fly(circle_2s, ["pinv"], tmp_path / "unlimited", max_timeseries_bytes=None)


# --------------------------------------------------------------------------------------------
# bad input through the real command line: exit 2, one line per problem naming the key, no traceback


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("allocbench")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "allocbench.cli"]


def allocbench(*args, cwd=None) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "300", "NO_COLOR": "1", "TERM": "dumb"}
    proc = subprocess.run(
        _cli() + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, env=env, timeout=300
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, list[str]]]:
    """name -> (file, the exact problem lines expected after 'error: <file>: ')."""
    base = scenario_data(CIRCLE)
    files: dict[str, tuple[Path, list[str]]] = {}

    def add(name, mutate, expected, text=None):
        d = copy.deepcopy(base)
        if mutate:
            mutate(d)
        path = tmp_path / f"{name}.toml"
        path.write_text(text if text is not None else dump_toml(d))
        files[name] = (path, expected)

    def setv(*keys, value):
        def f(d):
            node = d
            for k in keys[:-1]:
                node = node[k]
            node[keys[-1]] = value

        return f

    add(
        "syntax",
        None,
        ["TOML syntax error: Expected ']' at the end of a table declaration (at line 3, column 9)"],
        text='schema = 1\nname = "x"\n[vehicle\nmass = 1\n',
    )
    add(
        "missing",
        lambda d: [d.pop(k) for k in ("name", "vehicle", "trajectory")],
        ["name: required key is missing", "vehicle: required key is missing", "trajectory: required key is missing"],
    )
    add(
        "unknown_key",
        setv("thrusters", "unit", 2, "positon", value=[0, 0, 0]),
        ["thrusters.unit[2].positon: unknown key (did you mean 'position'?)"],
    )
    add("wrong_type", setv("trajectory", "radius", value="big"), ["trajectory.radius: expected a number, got a string"])
    add(
        "nan",
        setv("vehicle", "quadratic_damping", value=[141.0, float("nan"), 190.0, 1.19, 0.47, 1.5]),
        ["vehicle.quadratic_damping: all entries must be finite"],
    )
    add("inf", setv("environment", "gravity", value=float("inf")), ["environment.gravity: must be finite"])
    add(
        "shape",
        setv("vehicle", "inertia", value=[[1, 0], [0, 1]]),
        ["vehicle.inertia: expected 3 numbers or a 3x3 matrix, got 2 rows of lengths [2, 2]"],
    )
    add(
        "inertia_spd",
        setv("vehicle", "inertia", value=[0.26, -0.23, 0.37]),
        ["vehicle.inertia: must be symmetric positive definite"],
    )
    add(
        "added_mass_psd",
        setv("vehicle", "added_mass", value=(-np.eye(6)).tolist()),
        ["vehicle.added_mass: must be symmetric positive semidefinite"],
    )
    add(
        "min_max",
        setv("thrusters", "unit", 0, "min_thrust", value=65.0),
        ["thrusters.unit[0]: max_thrust (65) must exceed min_thrust (65)"],
    )
    add(
        "zero_direction",
        setv("thrusters", "unit", 5, "direction", value=[0.0, 0.0, 0.0]),
        ["thrusters.unit[5].direction: must not be the zero vector"],
    )
    add(
        "nonfinite_direction",
        setv("thrusters", "unit", 5, "direction", value=[0.0, float("-inf"), 1.0]),
        ["thrusters.unit[5].direction: all entries must be finite"],
    )
    add(
        "allocator", setv("allocation", "allocators", value=["pinv", "osqpp"]), [None]
    )  # checked below (lists every name)
    add(
        "option",
        lambda d: d["allocation"]["options"]["admm"].update(rho_1=2.0),
        [
            "allocation.options.admm.rho_1: unknown option for allocator 'admm'; valid options: max_iterations, "
            "rho1, rho2, warm_start, tolerance (did you mean 'rho1'?)"
        ],
    )
    add(
        "trajectory_kind",
        setv("trajectory", "kind", value="lawnmower"),
        ["trajectory.kind: unknown value 'lawnmower'; expected one of helix, circle, hold, waypoints"],
    )
    add(
        "fault",
        setv("faults", value=[{"time": 2.0, "thruster": "T9", "kind": "flooded"}]),
        [
            "faults[0].thruster: no thruster named 'T9'; thrusters: T1, T2, T3, T4, T5, T6, T7, T8",
            "faults[0].kind: unknown value 'flooded'; expected one of off, efficiency, stuck",
        ],
    )
    add("dt", setv("simulation", "dt", value=0.0), ["simulation.dt: must be finite and > 0, got 0.0"])
    add(
        "duration",
        setv("trajectory", "duration", value=-5.0),
        ["trajectory.duration: must be finite and > 0, got -5.0"],
    )
    add(
        "dt_divides",
        setv("simulation", "dt", value=0.007),
        ["trajectory.duration: must be a whole number of control periods (dt = 0.007 s); 40 / 0.007 = 5714.29"],
    )
    add("schema", setv("schema", value=3), ["schema: unsupported schema 3; this allocbench reads schema 1"])
    add(
        "name",
        setv("name", value="../elsewhere"),
        [
            "name: must be usable as a folder name (no '/', '\\', control characters; not '.' or '..'), "
            "got '../elsewhere'"
        ],
    )
    add("huge_int", setv("vehicle", "mass", value=10**400), ["vehicle.mass: must be finite"])
    return files


def test_every_bad_input_class_exits_2_with_one_line_per_problem(tmp_path):
    files = _bad_files(tmp_path)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b'schema = 1\nname = "\xff\xfe"\n')
    proc = allocbench("validate", *[p for p, _ in files.values()], binary, tmp_path / "nonexistent.toml", tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    for name, (path, expected) in files.items():
        got = [ln[len(f"error: {path}: ") :] for ln in lines if ln.startswith(f"error: {path}: ")]
        if name == "allocator":
            assert (
                len(got) == 1
                and got[0].startswith("allocation.allocators[1]: unknown allocator 'osqpp'; known: pinv, ")
                and "(did you mean 'osqp'?)" in got[0]
            )
            assert "qpsolvers:osqp" in got[0]
            continue
        assert got == expected, name
    assert f"error: {binary}: not UTF-8 text (byte 19): a scenario is a TOML file" in lines
    assert f"error: {tmp_path / 'nonexistent.toml'}: cannot read file: No such file or directory" in lines
    assert f"error: {tmp_path}: cannot read file: Is a directory" in lines
    assert len(lines) == sum(len(e) for _, e in files.values()) + 3  # nothing else, no wrapped lines


def test_run_refuses_bad_input_before_flying(tmp_path):
    files = _bad_files(tmp_path)
    out = tmp_path / "results"
    proc = allocbench("run", files["option"][0], files["fault"][0], "--out", out, "-q", "--no-report")
    assert proc.returncode == 2
    assert len(proc.stderr.splitlines()) == 3 and "rho_1: unknown option" in proc.stderr
    assert not out.exists()
    good = tmp_path / "good.toml"
    good.write_text(dump_toml(short(scenario_data(CIRCLE), 0.5)))
    proc = allocbench("run", good, "-a", "pinv", "-a", "admmm", "--out", out, "-q")
    assert proc.returncode == 2 and not out.exists()
    (line,) = proc.stderr.splitlines()
    assert line.startswith("error: --allocator: unknown allocator 'admmm'; known: pinv, pinv-scaled, ")
    assert line.endswith("(did you mean 'admm'?)")
    proc = allocbench("run", good, "-a", "pinv", "-a", "wls", "--jobs", "2", "--no-isolate", "--out", out, "-q")
    assert proc.returncode == 2 and not out.exists()
    assert proc.stderr.splitlines() == [
        "error: --jobs: flying allocators at once needs worker processes; drop --no-isolate"
    ]


def test_run_refuses_an_oversized_timeseries(tmp_path):
    data = short(scenario_data(CIRCLE), 3600.0)
    data["simulation"]["dt"] = 0.0001  # 36 M steps x 52 columns x 8 B = 15 GB
    path = tmp_path / "huge.toml"
    path.write_text(dump_toml(data))
    proc = allocbench("run", path, "-a", "pinv", "--out", tmp_path / "results", "-q")
    assert proc.returncode == 2
    (line,) = proc.stderr.splitlines()
    assert line == (
        "error: bluerov2-heavy-circle: the timeseries would be about 15 GB per allocator "
        "(36000000 steps x 52 columns x 8 bytes), over the limit of 2.15 GB; shorten "
        "trajectory.duration, raise simulation.dt, or raise the limit"
    )


def test_bad_results_folders_exit_2(tmp_path, circle_2s):
    flown = fly(circle_2s, ["pinv"], tmp_path / "flown").folder
    text = (flown / "scenario.toml").read_text()
    (flown / "scenario.toml").write_text(text.replace('"mass" = 13.5', '"mass" = "heavy"'))
    proc = allocbench("report", flown)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"error: {flown / 'scenario.toml'}: vehicle.mass: expected a number, got a string"
    ]
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = allocbench("report", empty)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"error: {empty}: not a results folder (no manifest.json)"]
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text("{ not json")
    proc = allocbench("compare", broken)
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"error: {broken / 'manifest.json'}: cannot read: ")
    assert len(proc.stderr.splitlines()) == 1


def test_cli_run_records_a_crash_and_keeps_the_rest(tmp_path):
    """The real `allocbench run` with two allocators isolates by default (fly's default)."""
    data = short(scenario_data(CIRCLE), 1.0)
    data["name"] = "cli-crash"
    path = tmp_path / "crash.toml"
    path.write_text(dump_toml(data))
    env_path = str(Path(__file__).parent)
    proc = subprocess.run(
        _cli()
        + [
            "run",
            str(path),
            "-a",
            "plugins:Abort",
            "-a",
            "pinv",
            "--out",
            str(tmp_path / "results"),
            "-q",
            "--no-report",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": env_path, "COLUMNS": "300"},
    )
    assert proc.returncode == 1, proc.stderr  # a crashed allocator: the run is not ok
    assert "Traceback" not in proc.stderr
    assert "plugins:Abort: crashed: worker killed by SIGABRT (signal 6)" in proc.stderr
    manifest = json.loads((tmp_path / "results" / "cli-crash" / "manifest.json").read_text())
    assert manifest["complete"] is True
    assert manifest["allocators"]["plugins:Abort"]["outcome"] == "crashed"
    assert manifest["allocators"]["pinv"]["outcome"] == "completed"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux-only")
def test_a_killed_benchmark_leaves_no_hung_worker(circle_2s, tmp_path):
    """SIGKILL of the flying process (no cleanup runs): the fork server and the hung worker die too."""
    pidfile = tmp_path / "hang.pid"
    text = circle_2s.source_text + f'[allocation.options."plugins:Hang"]\npidfile = "{pidfile}"\n'
    (tmp_path / "hang.toml").write_text(text)
    script = (
        "import sys, warnings; warnings.simplefilter('ignore')\n"
        "import allocbench as ab; from allocbench.execution.runner import fly\n"
        f"sc = ab.load_scenario({str(tmp_path / 'hang.toml')!r})\n"
        f"fly(sc, ['plugins:Hang'], {str(tmp_path / 'out')!r}, isolate=True)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        cwd=Path(__file__).parent,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parent)},
    )
    try:
        deadline = time.monotonic() + 240
        while not pidfile.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert pidfile.exists(), "the worker never started"
        time.sleep(0.5)  # in its endless sleep now
        worker = int(pidfile.read_text())
        assert _alive(worker)
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _alive(worker):
        time.sleep(0.1)
    assert not _alive(worker), f"worker {worker} outlived the killed benchmark"
