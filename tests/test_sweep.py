"""Issue 9: sweeps. Expansion and sampling are deterministic, invalid cells are named before anything
runs, the same sweep gives the same non-timing results locally, on a Dask LocalCluster and on a
`dask scheduler` + two `dask worker` processes, --resume flies only what is missing, and crashed or
hung cells are recorded, not fatal."""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from allocbench import sweep
from allocbench.results import read_manifest, read_metrics, read_timeseries
from allocbench.sim.metrics import is_machine_dependent
from conftest import CIRCLE_CURRENT, SCENARIOS, dump_toml, scenario_data, short

SWEEPS = SCENARIOS / "sweeps"
DASK = Path(sys.executable).with_name("dask")
BOUNDED_S = 120.0  # every wait on a subprocess or a cluster is bounded


def _write_sweep(folder: Path, body: str, duration: float = 1.5, name: str = "small") -> Path:
    """A short copy of the current circle next to a sweep file that points at it."""
    folder.mkdir(parents=True, exist_ok=True)
    data = short(scenario_data(CIRCLE_CURRENT), duration)
    data["name"] = "short-circle"
    (folder / "scenario.toml").write_text(dump_toml(data))
    path = folder / f"{name}.toml"
    path.write_text(f'schema = 1\nname = "{name}"\nscenario = "scenario.toml"\n' + body)
    return path


SMALL = """allocators = ["pinv", "wls"]
seeds = [0, 1]
[grid]
"current.speed" = [0.0, 0.25]
"controller.model_error" = [0.1]
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    return _write_sweep(tmp_path_factory.mktemp("small"), SMALL)


def _non_timing(df: pd.DataFrame) -> pd.DataFrame:
    timing = ("solve_time_ns", "batch_solve_time_ns")
    return df[[c for c in df.columns if not is_machine_dependent(c) and c not in timing]]


def _same_results(a: Path, b: Path) -> None:
    """Identical sweep.csv and cell folders (metrics and timeseries), timings excepted (the same cells
    flown by the same code on another executor: exact is the contract)."""
    pd.testing.assert_frame_equal(
        _non_timing(pd.read_csv(a / "sweep.csv")), _non_timing(pd.read_csv(b / "sweep.csv")), check_exact=True
    )
    for cell in sorted(p.name for p in (a / "cells").iterdir()):
        fa, fb = a / "cells" / cell, b / "cells" / cell
        ma, mb = read_metrics(fa), read_metrics(fb)
        keep = ~ma["metric"].map(is_machine_dependent)
        pd.testing.assert_frame_equal(
            ma[keep].reset_index(drop=True), mb[keep].reset_index(drop=True), check_exact=True
        )
        assert (fa / "scenario.toml").read_text() == (fb / "scenario.toml").read_text()
        for alloc in ("pinv", "wls"):
            pd.testing.assert_frame_equal(
                _non_timing(read_timeseries(fa, alloc)), _non_timing(read_timeseries(fb, alloc)), check_exact=True
            )
        outcomes = lambda f: {k: (v["outcome"], v["message"]) for k, v in read_manifest(f)["allocators"].items()}
        assert outcomes(fa) == outcomes(fb)


# --------------------------------------------------------------------------------------------
# the sweep file, expansion, sampling, validation


def test_dump_toml_round_trips_every_bundled_scenario():
    for path in sorted(SCENARIOS.rglob("*.toml")):
        data = tomllib.loads(path.read_text())
        assert tomllib.loads(sweep.dump_toml(data)) == data, path
    odd = {
        "a key": 'quote " and \\ and \n\x7f',
        "x": [1, 2.5, [True, "s"]],
        "inf": float("inf"),
        "t": {"u": [{"v": 1e-300, "w": {"deep": -0.0}}, {"v": 2}], "i": {"k": 1}},
    }
    back = tomllib.loads(sweep.dump_toml(odd))
    assert back == odd and math.copysign(1, back["t"]["u"][0]["w"]["deep"]) == -1


def test_grid_expansion_is_deterministic_and_ordered(tmp_path):
    path = _write_sweep(
        tmp_path,
        """allocators = ["pinv"]
seeds = [3, 1]
[grid]
"current.speed" = [0.0, 0.1]
"current.sideslip_deg" = [0, 90, 180]
"allocation.options.admm.max_iterations" = [7]
"thrusters.unit[2].max_thrust" = [60.0]
""",
    )
    cells = sweep.expand(sweep.load_sweep(path))
    again = sweep.expand(sweep.load_sweep(path))
    assert [(c.id, c.text) for c in cells] == [(c.id, c.text) for c in again]
    assert len(cells) == 2 * 3 * 2
    assert [c.id for c in cells[:4]] == ["0000-s3", "0000-s1", "0001-s3", "0001-s1"]
    assert [(c.params["current.speed"], c.params["current.sideslip_deg"]) for c in cells[::2]] == [
        (0.0, 0),
        (0.0, 90),
        (0.0, 180),
        (0.1, 0),
        (0.1, 90),
        (0.1, 180),
    ]  # last key fastest
    for c in cells:
        d = tomllib.loads(c.text)
        assert d["current"]["speed"] == c.params["current.speed"]
        assert d["current"]["sideslip_deg"] == c.params["current.sideslip_deg"]
        assert d["allocation"]["options"]["admm"]["max_iterations"] == 7
        assert d["thrusters"]["unit"][2]["max_thrust"] == 60.0
        assert d["simulation"]["seed"] == c.seed
        assert d["name"] == f"small-{c.id}"
    sweep.validate(sweep.load_sweep(path), cells)


def test_random_sampling_is_deterministic_for_a_seed(tmp_path):
    body = """allocators = ["pinv"]
seeds = [0]
[grid]
"current.speed" = [0.1, 0.2]
[random]
samples = 6
seed = {seed}
"current.sideslip_deg" = {{ uniform = [0.0, 360.0] }}
"controller.model_error" = {{ normal = [0.05, 0.1], min = 0.0, max = 0.2 }}
"trajectory.heading" = {{ choice = ["fixed", "tangent"] }}
"""

    def draws(seed, name):
        spec = sweep.load_sweep(_write_sweep(tmp_path / name, body.format(seed=seed)))
        return spec, sweep.expand(spec)

    spec, a = draws(7, "a")
    _, b = draws(7, "b")
    _, c = draws(8, "c")
    key = lambda cells: [
        (x.sample, x.params["current.sideslip_deg"], x.params["controller.model_error"], x.params["trajectory.heading"])
        for x in cells
    ]
    assert key(a) == key(b)
    assert key(a) != key(c)
    assert len(a) == 2 * 6
    assert sweep.sample_random(spec) == sweep.sample_random(spec)
    # the same draws at every grid point (common random numbers)
    assert key(a[:6]) == key(a[6:])
    for x in a:
        assert 0.0 <= x.params["current.sideslip_deg"] <= 360.0
        assert 0.0 <= x.params["controller.model_error"] <= 0.2
        assert x.params["trajectory.heading"] in ("fixed", "tangent")
    assert len({x.params["controller.model_error"] for x in a}) > 2
    sweep.validate(spec, a)


def test_fault_generators_make_the_full_loss_matrix():
    spec = sweep.load_sweep(SWEEPS / "thruster_loss.toml")
    cells = sweep.expand(spec)
    labels = list(dict.fromkeys(c.params["faults"] for c in cells))
    assert len(labels) == 1 + 8 + 28
    assert labels[:3] == ["none", "T1", "T2"] and "T1+T2" in labels and "T7+T8" in labels
    assert len(cells) == 37 * 4 * len(spec.seeds)  # 4 current directions
    by_label = {c.params["faults"]: tomllib.loads(c.text) for c in cells}
    assert "faults" not in by_label["none"]
    assert by_label["T3+T6"]["faults"] == [
        {"time": 2.0, "thruster": "T3", "kind": "off"},
        {"time": 2.0, "thruster": "T6", "kind": "off"},
    ]
    sweep.validate(spec, cells)


def test_bundled_sweeps_are_valid_and_small():
    sizes = {}
    for path in sorted(SWEEPS.glob("*.toml")):
        spec = sweep.load_sweep(path)
        cells = sweep.expand(spec)
        sweep.validate(spec, cells)
        sizes[path.stem] = (len(cells), len(spec.allocators))
    assert sizes == {"admm_iterations_rate": (30, 2), "circle_current": (48, 3), "thruster_loss": (1184, 3)}


def test_sweep_file_problems_are_all_named_with_their_key_paths(tmp_path):
    path = _write_sweep(
        tmp_path,
        """allocators = ["pinv", "wlss"]
seeds = [0, -1]
baseline = "admm"
metrics = ["position_rmse"]
gird = 1
[grid]
"current.speed" = []
"thrusters.unit[9].max_thrust" = [1.0]
"simulation.seed" = [1]
[random]
samples = 0
"current.sideslip_deg" = { uniform = [1.0, 0.0] }
"controller.model_error" = { gauss = [0.0, 1.0] }
[[faults]]
generator = "triple_thruster_loss"
[[faults]]
generator = "single_thruster_loss"
thrusters = ["T9"]
""",
    )
    with pytest.raises(sweep.SweepError) as info:
        sweep.load_sweep(path)
    text = "\n".join(info.value.problems)
    for needle in [
        "allocators[1]: unknown allocator 'wlss'",
        "seeds: every seed must be in",
        "baseline: 'admm' is not one of the sweep's allocators",
        "metrics[0]: unknown metric",
        "gird: unknown key (did you mean 'grid'?)",
        'grid."current.speed": expected a non-empty array',
        "random.samples: must be finite and > 0",
        'random."current.sideslip_deg".uniform: expected [low, high]',
        'random."controller.model_error": give exactly one of',
        "faults[0].generator: unknown value 'triple_thruster_loss'",
    ]:
        assert needle in text, needle
    # structural problems of grid keys are checked against the scenario once the file itself is valid
    path = _write_sweep(
        tmp_path / "b",
        """allocators = ["pinv"]
[grid]
"thrusters.unit[9].max_thrust" = [1.0]
"simulation.seed" = [1]
"current.speed.x" = [1]
[[faults]]
generator = "single_thruster_loss"
thrusters = ["T9"]
""",
    )
    with pytest.raises(sweep.SweepError) as info:
        sweep.load_sweep(path)
    text = "\n".join(info.value.problems)
    assert 'grid."thrusters.unit[9].max_thrust": thrusters.unit has 8 entries' in text
    assert 'grid."simulation.seed": cannot be swept (use `seeds`)' in text
    assert 'grid."current.speed.x": current.speed is not a table' in text
    assert "faults[0].thrusters: no thruster named 'T9'" in text


def test_invalid_cells_are_reported_by_their_parameters_before_anything_runs(tmp_path):
    path = _write_sweep(
        tmp_path,
        """allocators = ["pinv", "wls"]
seeds = [0, 1]
[grid]
"current.speed" = [0.1, -0.5]
"simulation.dt" = [0.01, 0.02, 0.04]
"current.sped" = [1.0]
""",
    )
    calls = []
    out = tmp_path / "out"
    with pytest.raises(sweep.SweepError) as info:
        sweep.run_sweep(path, out=out, progress=lambda *a: calls.append(a))
    problems = info.value.problems
    assert "every cell (6 variants): current.sped: unknown key (did you mean 'speed'?)" in problems
    assert any(
        p.startswith("cell 0003-s* (current.speed=-0.5, simulation.dt=0.01): current.speed: must be >= 0")
        for p in problems
    ), problems
    assert any(
        "simulation.dt=0.04" in p and "trajectory.duration: must be a whole number of control periods" in p
        for p in problems
    ), problems
    assert not any("simulation.dt=0.02): trajectory" in p for p in problems)
    assert not out.exists() and calls == []  # nothing ran, nothing was written


def test_run_sweep_options_are_checked_before_anything_runs(tmp_path, small):
    with pytest.raises(sweep.SweepError) as info:
        sweep.run_sweep(small, executor="spark", workers=0, timeout=-1.0, scheduler="tcp://x:1", out=tmp_path / "o")
    assert len(info.value.problems) == 4
    with pytest.raises(sweep.SweepError, match="--baseline: 'admm' is not one of"):
        sweep.run_sweep(small, baseline="admm", out=tmp_path / "o")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "precious.txt").write_text("keep me")
    with pytest.raises(sweep.SweepError, match="not a sweep folder"):
        sweep.run_sweep(small, out=tmp_path / "taken")
    assert not (tmp_path / "o").exists() and (tmp_path / "taken" / "precious.txt").exists()


def test_t_interval():
    mean, lo, hi, n = sweep.t_interval([1.0, 2.0, 3.0, float("nan")])
    p = 0.975  # t(p, 2) has a closed form; s = 1
    half = (2 * p - 1) * math.sqrt(2 / (4 * p * (1 - p))) / math.sqrt(3)
    assert (mean, n) == (2.0, 3) and lo == pytest.approx(2 - half, rel=1e-12) and hi == pytest.approx(2 + half)
    assert math.isnan(sweep.t_interval([5.0])[1]) and sweep.t_interval([5.0])[0] == 5.0
    assert sweep.t_interval([])[3] == 0


# --------------------------------------------------------------------------------------------
# executing: local, Dask LocalCluster, dask CLI cluster


@pytest.fixture(scope="module")
def local_run(small, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    seen = []
    result = sweep.run_sweep(
        small, out=out, workers=2, progress=lambda d, t, c: seen.append((d, t, c)), keep_timeseries=True
    )
    return result, seen


def test_local_sweep_writes_cells_csv_and_report(local_run):
    result, seen = local_run
    out = result.folder
    assert result.ok and sorted(result.ran) == ["0000-s0", "0000-s1", "0001-s0", "0001-s1"]
    assert seen[0] == (0, 4, None) and [d for d, _, _ in seen[1:]] == [1, 2, 3, 4]
    for cell in result.ran:  # results folders
        folder = out / "cells" / cell
        m = read_manifest(folder)
        assert m["complete"] and set(m["allocators"]) == {"pinv", "wls"}
        assert m["sweep_cell"]["id"] == cell and (folder / "scenario.toml").exists()
        assert len(read_timeseries(folder, "wls")) == 150
    df = pd.read_csv(out / "sweep.csv")
    assert len(df) == 4 * 2
    assert list(df.columns[:5]) == ["cell", "variant", "seed", "current.speed", "controller.model_error"]
    # lockstep batches (the default): solve times under the batch_ names, never the per-call column
    assert {"position_rmse_m", "batch_solve_time_p50_us", "cost_gap_rel_max"} <= set(df.columns)
    assert "solve_time_p50_us" not in df.columns
    assert (df["outcome"] == "completed").all()
    # the seed changes the controller's model error signs: the two seeds differ
    a = df[(df["allocator"] == "wls") & (df["current.speed"] == 0.25)]["position_rmse_m"].to_numpy()
    assert a[0] != a[1]
    # aggregates: mean and t-interval over the seeds, paired differences against the baseline (pinv)
    s = pd.read_csv(out / "summary.csv")
    row = s[
        (s["kind"] == "mean")
        & (s["allocator"] == "wls")
        & (s["metric"] == "position_rmse_m")
        & (s["current.speed"] == 0.25)
    ].iloc[0]
    mean, lo, hi, n = sweep.t_interval(a)
    assert (row["n"], row["mean"], row["ci_low"], row["ci_high"]) == pytest.approx(
        (2, mean, lo, hi), rel=1e-12, nan_ok=True
    )  # n = 2: no interval (NaN bounds)
    b = df[(df["allocator"] == "pinv") & (df["current.speed"] == 0.25)]["position_rmse_m"].to_numpy()
    d = s[
        (s["kind"] == "diff")
        & (s["allocator"] == "wls")
        & (s["metric"] == "position_rmse_m")
        & (s["current.speed"] == 0.25)
    ].iloc[0]
    assert d["mean"] == pytest.approx(float(np.mean(a - b)), rel=1e-12)
    md = (out / "sweep.md").read_text()
    assert "## position_rmse_m [m]" in md and "Mean [95 % CI]" in md and "wls − pinv" in md
    assert "![current.speed](figures/current_speed.png)" in md
    assert "95 % t-interval (band, clipped to the metric's range)" in md
    png = out / "figures" / "current_speed.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # sweep.md and the CSVs are rebuilt from the files alone
    before = (out / "sweep.csv").read_bytes()
    sweep.write_sweep_report(out, baseline="wls")
    assert (out / "sweep.csv").read_bytes() == before and "pinv − wls" in (out / "sweep.md").read_text()
    sweep.write_sweep_report(out)


def test_dask_local_cluster_gives_the_same_results(local_run, small, tmp_path):
    pytest.importorskip("distributed")
    result = sweep.run_sweep(small, executor="dask", workers=2, out=tmp_path / "dask", keep_timeseries=True)
    assert result.ok and sorted(result.ran) == sorted(local_run[0].ran)
    _same_results(local_run[0].folder, result.folder)


@contextlib.contextmanager
def dask_cli_cluster(tmp: Path, workers: int = 2):
    """`dask scheduler` and `workers` x `dask worker` on 127.0.0.1, stopped (bounded) at the end."""
    from distributed import Client

    scheduler_file = tmp / "scheduler.json"
    procs = []
    logs = []

    def start(args, name):
        log = open(tmp / f"{name}.log", "w")
        logs.append(log)
        procs.append(
            subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT, cwd=tmp, start_new_session=True)
        )

    try:
        start(
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
            ],
            "scheduler",
        )
        deadline = time.monotonic() + BOUNDED_S
        while not scheduler_file.exists():
            assert procs[0].poll() is None, (tmp / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.2)
        time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(workers):
            start(
                [
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                    "--death-timeout",
                    "60",
                    "--name",
                    f"w{i}",
                ],
                f"worker{i}",
            )
        with Client(address, timeout=60) as client:
            client.wait_for_workers(workers, timeout=BOUNDED_S)
        yield address
    finally:
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, 15)
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, 9)
                p.wait(timeout=15)
        for log in logs:
            log.close()


def test_dask_cli_cluster_gives_the_same_results(local_run, small, tmp_path):
    pytest.importorskip("distributed")
    assert DASK.exists(), f"{DASK}: the dask CLI comes with dask[distributed]"
    with dask_cli_cluster(tmp_path) as address:
        result = sweep.run_sweep(
            small, executor="dask", scheduler=address, out=tmp_path / "cluster", keep_timeseries=True
        )
    assert result.ok and sorted(result.ran) == sorted(local_run[0].ran)
    assert result.workers is None and result.notes == []
    _same_results(local_run[0].folder, result.folder)
    assert "executor dask (tcp://127.0.0.1:" in (result.folder / "sweep.md").read_text()


# --------------------------------------------------------------------------------------------
# --resume


def test_resume_flies_only_the_missing_cells(local_run, small, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(local_run[0].folder, out)
    shutil.rmtree(out / "cells" / "0000-s1")  # interrupted before it finished
    manifest = out / "cells" / "0001-s0" / "manifest.json"  # interrupted while writing it
    m = json.loads(manifest.read_text())
    m["complete"] = False
    manifest.write_text(json.dumps(m))
    kept = {c: (out / "cells" / c / "manifest.json").read_bytes() for c in ("0000-s0", "0001-s1")}
    seen = []
    result = sweep.run_sweep(
        small, out=out, workers=2, resume=True, progress=lambda d, t, c: seen.append(t), keep_timeseries=True
    )
    assert sorted(result.ran) == ["0000-s1", "0001-s0"] and sorted(result.skipped) == ["0000-s0", "0001-s1"]
    assert set(seen) == {2}
    for c, text in kept.items():  # not flown again
        assert (out / "cells" / c / "manifest.json").read_bytes() == text
    _same_results(local_run[0].folder, out)
    again = sweep.run_sweep(small, out=out, resume=True, keep_timeseries=True)  # nothing left to fly
    assert again.ran == [] and len(again.skipped) == 4
    assert [c.skipped for c in again.cells] == [True] * 4 and again.ok


def test_resume_after_ctrl_c(small, tmp_path):
    out = tmp_path / "out"

    def interrupt(done, total, cell):
        if done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(small, out=out, workers=1, progress=interrupt, lockstep=False)  # a lockstep batch ends together
    finished = [c.name for c in (out / "cells").iterdir() if read_manifest(c)["complete"]]
    assert finished == ["0000-s0"]
    result = sweep.run_sweep(small, out=out, workers=2, resume=True)
    assert sorted(result.ran) == ["0000-s1", "0001-s0", "0001-s1"] and result.skipped == ["0000-s0"]
    assert len(pd.read_csv(out / "sweep.csv")) == 8


def test_a_sweep_without_resume_starts_over(local_run, small, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(local_run[0].folder, out)
    (out / "cells" / "9999-s0").mkdir()  # a stale cell of an older sweep
    result = sweep.run_sweep(small, out=out, workers=2)
    assert len(result.ran) == 4 and not (out / "cells" / "9999-s0").exists()


# --------------------------------------------------------------------------------------------
# crashes and hangs

ONE_CELL = """allocators = ["pinv", "{plugin}", "wls"]
seeds = [0]
"""


def test_local_worker_crash_is_recorded_and_the_others_kept(tmp_path):
    path = _write_sweep(
        tmp_path,
        ONE_CELL.format(plugin="plugins:Segfault")
        + """[grid]
"current.speed" = [0.0, 0.25]
""",
    )
    result = sweep.run_sweep(path, out=tmp_path / "out", workers=2)
    assert not result.ok
    for cell in result.cells:
        assert cell.outcomes == {"pinv": "completed", "plugins:Segfault": "crashed", "wls": "completed"}
        assert "SIGSEGV" in cell.messages["plugins:Segfault"]
    assert any("flown again one allocator per isolated process" in n for n in result.notes)
    df = pd.read_csv(tmp_path / "out" / "sweep.csv")
    assert df.set_index("allocator").loc["plugins:Segfault", "outcome"].tolist() == ["crashed", "crashed"]
    assert "crashed" in (tmp_path / "out" / "sweep.md").read_text()


def test_local_cell_past_the_timeout_is_recorded(tmp_path):
    path = _write_sweep(
        tmp_path,
        ONE_CELL.format(plugin="plugins:Hang")
        + """[grid]
"current.speed" = [0.0]
""",
    )
    started = time.monotonic()
    result = sweep.run_sweep(path, out=tmp_path / "out", workers=1, timeout=6.0)
    assert time.monotonic() - started < BOUNDED_S
    (cell,) = result.cells
    assert set(cell.outcomes.values()) == {"timeout"} and "6 s limit" in cell.messages["pinv"]


def test_dask_worker_death_is_recorded(tmp_path):
    pytest.importorskip("distributed")
    import dask

    path = _write_sweep(tmp_path, ONE_CELL.format(plugin="plugins:Segfault"))
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        result = sweep.run_sweep(path, executor="dask", workers=1, out=tmp_path / "out")
    (cell,) = result.cells
    assert set(cell.outcomes.values()) == {"crashed"} and "KilledWorker" in cell.messages["pinv"]
    assert not result.ok


def test_dask_cell_past_the_timeout_is_recorded_and_its_worker_restarted(tmp_path):
    pytest.importorskip("distributed")
    path = _write_sweep(
        tmp_path,
        ONE_CELL.format(plugin="plugins:Hang")
        + """[grid]
"current.speed" = [0.0, 0.25]
""",
    )
    started = time.monotonic()
    result = sweep.run_sweep(path, executor="dask", workers=1, out=tmp_path / "out", timeout=8.0)
    assert time.monotonic() - started < 2 * BOUNDED_S
    for cell in result.cells:  # the second one waits for the worker's replacement
        assert set(cell.outcomes.values()) == {"timeout"}
        assert "8 s limit on Dask; its worker process (tcp://127.0.0.1:" in cell.messages["wls"]


def test_attainable_extremes_cache_gives_the_uncached_answer():
    """The sweep's cache of degraded sets: variants that differ only in the current share one entry,
    and the cached answer is the one computed afresh."""
    import allocbench as ab
    from allocbench.sweep.expand import attainable_extremes

    d = scenario_data(CIRCLE_CURRENT)
    d["faults"] = [{"time": 1.0, "thruster": "T3", "kind": "off"}]
    variants = []
    for sideslip in (0.0, 90.0):
        d["current"]["sideslip_deg"] = sideslip
        variants.append(ab.parse_scenario(dump_toml(d)))
    cache: dict = {}
    answers = [attainable_extremes(sc, cache) for sc in variants]
    assert len(cache) == 1
    assert answers[0] == answers[1] == attainable_extremes(variants[1])
    assert answers[0]["attainable_rank"] == 6.0
