"""Suites and sweeps that never lose results: the folder is locked (a second process exits 2 naming the
holder), a re-run with other allocators is refused naming --resume/--force, a forced re-run keeps the files
the tool did not write, an interrupted suite (SIGKILL, Ctrl-C) resumes to the leaderboard of an uninterrupted
run, colliding or unsafe entry names are refused at validation, local workers are capped at the cores and the
memory a task needs, and a suite or sweep piped to a log says how far it is."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from allocbench.sweep import dump_toml
from conftest import ROOT, SCENARIOS

EXE = str(Path(sys.executable).with_name("allocbench"))
BOUNDED_S = 300.0  # every wait on a subprocess is bounded
ENV = os.environ | {"PYTHONPATH": str(ROOT / "src")}
CELL = "t-tiny-bluerov2_heavy"  # the sweep of the suites below


def _suite(folder: Path, duration: float = 0.5, speeds=(0.0, 0.2), allocators=("pinv", "wls")) -> Path:
    """A suite of one helix (`duration` s) on the BlueROV2 Heavy, one cell per current speed."""
    folder.mkdir(parents=True, exist_ok=True)
    data = tomllib.loads((SCENARIOS / "ci" / "bluerov2_heavy_circle_current.toml").read_text())
    data["trajectory"] |= {"duration": duration, "ramp_time": min(0.25, duration / 2)}
    data["vehicle"]["file"] = str((ROOT / "vehicles" / "bluerov2_heavy.toml").resolve())
    (folder / "tiny.toml").write_text(dump_toml(data))
    names = ", ".join(f'"{a}"' for a in allocators)
    (folder / "suite.toml").write_text(
        f'schema = 1\nname = "t"\nallocators = [{names}]\n'
        '[[scenarios]]\nscenario = "tiny.toml"\nvehicles = ["bluerov2_heavy"]\n'
        f'[scenarios.grid]\n"current.speed" = {list(speeds)}\n'
    )
    return folder / "suite.toml"


def _cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    """`allocbench ARGS` in a subprocess, stdout and stderr piped (not a terminal)."""
    return subprocess.run([EXE, *map(str, args)], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=BOUNDED_S)


def _deterministic(csv: Path) -> pd.DataFrame:
    """A leaderboard without its timing rows (solve times differ from run to run), sorted."""
    df = pd.read_csv(csv)
    df = df[~df["metric"].str.startswith("solve_time")]
    return df.sort_values(["scenario", "allocator", "metric"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A finished two-cell suite of pinv and wls (flown in this process, one worker)."""
    from allocbench.suite import run_suite

    folder = tmp_path_factory.mktemp("flown")
    path = _suite(folder)
    run_suite(path, out=folder / "out", workers=1, command=["allocbench", "suite"])
    return folder


# --------------------------------------------------------------------------------------------
# 1, 2: the folder lock; refusal naming --resume/--force; never deleting a file the tool did not write


def _hold_lock(folder: Path) -> subprocess.Popen:
    """Another process that holds the folder's lock (results.folder_lock) until it is killed."""
    code = (
        "import sys, time\nfrom pathlib import Path\nfrom allocbench.results import folder_lock\n"
        f"with folder_lock(Path({str(folder)!r})):\n    print('held', flush=True)\n    time.sleep(600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], env=ENV, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.parametrize("command", ["suite", "sweep"])
def test_a_second_suite_or_sweep_into_a_locked_folder_exits_2_naming_the_holder(tmp_path, command):
    from test_sweep import _write_sweep

    if command == "suite":
        path = _suite(tmp_path / "in")
    else:
        path = _write_sweep(tmp_path / "in", 'allocators = ["pinv"]\nseeds = [0]\n', duration=0.5)
    out = tmp_path / "out"
    holder = _hold_lock(out)
    try:
        proc = _cli(command, path, "--out", out, cwd=tmp_path)
    finally:
        holder.kill()
        holder.wait()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"error: results folder {out} is in use by another allocbench run (pid {holder.pid})" in proc.stderr
    assert [p.name for p in out.iterdir() if not p.name.startswith(".")] == []  # nothing written


def test_a_rerun_with_other_allocators_is_refused_and_force_keeps_a_users_file(flown):
    out = flown / "out"
    cell = out / "sweeps" / CELL / "cells" / "0000-s0"
    (cell / "notes.txt").write_text("mine")
    proc = _cli("suite", flown / "suite.toml", "--out", out, "-a", "pinv", cwd=flown)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        f"error: suite folder {out} holds results of allocators not flown now (wls); "
        "add to them with --resume or replace them with --force"
    )
    assert (cell / "timeseries" / "wls.parquet").exists() and (cell / "notes.txt").read_text() == "mine"

    from allocbench.suite import run_suite

    run_suite(flown / "suite.toml", out=out, allocators=["pinv"], workers=1, force=True)
    assert (cell / "notes.txt").read_text() == "mine"  # the user's file stays
    assert sorted(p.name for p in (cell / "timeseries").iterdir()) == ["pinv.parquet"]
    assert set(pd.read_csv(out / "leaderboard.csv")["allocator"]) == {"pinv"}
    assert json.loads((cell / "manifest.json").read_text())["allocators"].keys() == {"pinv"}


def test_clearing_a_sweeps_cells_removes_only_the_tools_files(tmp_path):
    from allocbench.sweep.run import clear_cells

    out = tmp_path / "sweep"
    for cell, extra in (("0000-s0", "notes.txt"), ("0001-s0", None)):
        folder = out / "cells" / cell
        (folder / "timeseries").mkdir(parents=True)
        (folder / "manifest.json").write_text(json.dumps({"complete": True, "allocators": {"a:b": {}}}))
        for name in ("metrics.csv", "scenario.toml", "timeseries/a__b.parquet", ".worker-1.log"):
            (folder / name).write_text("x")
        if extra:
            (folder / extra).write_text("mine")
    clear_cells(out)
    kept = out / "cells" / "0000-s0"
    assert sorted(p.name for p in kept.iterdir()) == ["manifest.json", "notes.txt"]
    assert json.loads((kept / "manifest.json").read_text())["allocators"] == {}  # a folder the tool may reuse
    assert not (out / "cells" / "0001-s0").exists()


# --------------------------------------------------------------------------------------------
# 3: an interrupted suite resumes


def _start_and_stop(path: Path, out: Path, sig: int) -> subprocess.Popen:
    """Start `allocbench suite` (one worker), send `sig` once the first cell is on disk, wait for it."""
    proc = subprocess.Popen(
        [EXE, "suite", str(path), "--out", str(out), "--workers", "1"],
        cwd=path.parent,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + BOUNDED_S
    cells = out / "sweeps" / CELL / "cells"
    while not any(_complete(m) for m in cells.glob("*/manifest.json")):
        assert proc.poll() is None and time.monotonic() < deadline, "the suite ended before a cell was on disk"
        time.sleep(0.02)
    proc.send_signal(sig)
    proc.wait(timeout=BOUNDED_S)
    return proc


def _complete(manifest: Path) -> bool:
    try:
        return bool(json.loads(manifest.read_text()).get("complete"))
    except (OSError, ValueError):
        return False


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The leaderboard of the six-cell suite of the interruption tests, flown without interruption."""
    from allocbench.suite import run_suite

    folder = tmp_path_factory.mktemp("reference")
    path = _suite(folder, duration=30.0, speeds=(0.0, 0.05, 0.1, 0.15, 0.2, 0.25))
    return _deterministic(run_suite(path, out=folder / "out", workers=1).csv)


def test_a_killed_suite_resumes_to_the_leaderboard_of_an_uninterrupted_run(tmp_path, reference):
    path = _suite(tmp_path, duration=30.0, speeds=(0.0, 0.05, 0.1, 0.15, 0.2, 0.25))
    out = tmp_path / "out"
    proc = _start_and_stop(path, out, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    index = json.loads((out / "suite.json").read_text())  # written before the first cell flew
    assert index["complete"] is False and len(index["groups"][CELL]) == 6
    done = {
        m.parent.name: m.stat().st_mtime_ns for m in out.glob(f"sweeps/{CELL}/cells/*/manifest.json") if _complete(m)
    }
    assert 1 <= len(done) < 6

    resumed = _cli("suite", path, "--out", out, "--workers", "1", "--resume", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert f"cells: {6 - len(done)} to fly" in resumed.stderr  # piped: a line per finished cell or few seconds
    assert f"cells: {6 - len(done)} of {6 - len(done)} flown (100 %)" in resumed.stderr
    for cell, mtime in done.items():  # the kept cells were not flown again
        assert (out / "sweeps" / CELL / "cells" / cell / "manifest.json").stat().st_mtime_ns == mtime
    pd.testing.assert_frame_equal(_deterministic(out / "leaderboard.csv"), reference)
    assert json.loads((out / "suite.json").read_text())["complete"] is True


def test_ctrl_c_prints_what_was_kept_and_the_resume_command(tmp_path, reference):
    path = _suite(tmp_path, duration=30.0, speeds=(0.0, 0.05, 0.1, 0.15, 0.2, 0.25))
    out = tmp_path / "out"
    proc = _start_and_stop(path, out, signal.SIGINT)
    assert proc.returncode == 130
    stderr = proc.stderr.read() if proc.stderr else ""
    kept = sum(_complete(m) for m in out.glob(f"sweeps/{CELL}/cells/*/manifest.json"))
    assert "Traceback" not in stderr and 1 <= kept < 6
    assert stderr.strip().splitlines()[-1] == (
        f"interrupted: kept {kept} of 6 cells in {out}; resume with: allocbench suite {path} --out {out} "
        "--workers 1 --resume"
    )


# --------------------------------------------------------------------------------------------
# 4, 5: entry names that collide or leave the folder


def _suite_text(entries: str) -> str:
    return 'schema = 1\nname = "t"\nallocators = ["pinv"]\n' + entries


def test_two_vehicle_files_of_one_stem_are_refused_naming_both(tmp_path):
    from allocbench.suite import SuiteError, parse_suite

    (tmp_path / "s.toml").write_text("")
    text = _suite_text('[[scenarios]]\nscenario = "s.toml"\nvehicles = ["one/rov.toml", "two/rov.toml"]\n')
    with pytest.raises(SuiteError) as exc:
        parse_suite(text, tmp_path / "suite.toml")
    assert exc.value.problems == [
        "scenarios[0].vehicles[1]: entry 's' on vehicle 'two/rov.toml' makes the scenario 't-s-rov', as "
        "scenarios[0].vehicles[0] (entry 's' on vehicle 'one/rov.toml') does (both would write one inputs file "
        "and one sweep folder); give one entry another `name` or rename one vehicle file"
    ]


def test_entry_and_vehicle_names_that_join_to_one_name_exit_2_creating_nothing(tmp_path):
    (tmp_path / "s.toml").write_text("")
    entries = (
        '[[scenarios]]\nname = "a"\nscenario = "s.toml"\nvehicles = ["b-x"]\n'
        '[[scenarios]]\nname = "a-b"\nscenario = "s.toml"\nvehicles = ["x"]\n'
    )
    (tmp_path / "suite.toml").write_text(_suite_text(entries))
    proc = _cli("suite", "suite.toml", "--out", "out", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "error: suite.toml: scenarios[1].vehicles[0]: entry 'a-b' on vehicle 'x' makes the scenario 't-a-b-x', as "
        "scenarios[0].vehicles[0] (entry 'a' on vehicle 'b-x') does (both would write one inputs file and one "
        "sweep folder); give one entry another `name` or rename one vehicle file"
    )
    assert not (tmp_path / "out").exists()


def test_an_entry_name_with_a_path_is_refused_at_validation_creating_nothing(tmp_path):
    (tmp_path / "s.toml").write_text("")
    (tmp_path / "suite.toml").write_text(_suite_text('[[scenarios]]\nname = "a/../../b"\nscenario = "s.toml"\n'))
    proc = _cli("suite", "suite.toml", "--out", "deep/out", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "error: suite.toml: scenarios[0].name: must be usable as a folder name (no '/', '\\', control "
        "characters; not '.' or '..'), got 'a/../../b'"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml", "suite.toml"]


# --------------------------------------------------------------------------------------------
# 6: worker caps and memory estimates


def test_task_memory_estimate_is_flights_times_steps_times_the_measured_bytes():
    from allocbench.execution.pool import (
        FLYING_BYTES_PER_VALUE,
        HELD_BYTES_PER_VALUE,
        LOCKSTEP_BYTES_PER_VALUE,
        WORKER_BYTES,
        task_bytes,
    )

    assert (FLYING_BYTES_PER_VALUE, LOCKSTEP_BYTES_PER_VALUE, HELD_BYTES_PER_VALUE) == (44, 23, 15)
    # a lockstep batch of 64 600-s flights (60,000 steps, 52 columns), one allocator: 4.89 GB
    assert task_bytes(64, 60_000, 52, 1, True) == 300_000_000 + 64 * 60_000 * 52 * 23 == 4_892_640_000
    # one 13,000-s flight, three allocators: 1.3e6 x 52 x (44 + 2 x 15) = 5.0 GB
    assert task_bytes(1, 1_300_000, 52, 3, False) == WORKER_BYTES + 1_300_000 * 52 * 74


def test_lockstep_batches_fit_the_batch_budget():
    from allocbench.sweep.run import BATCH_BYTES, batch_cells, lockstep_tasks

    long = [
        {"cell": f"c{i}", "allocators": ["pinv"], "tolerance": None, "steps": 60_000, "columns": 52} for i in range(64)
    ]
    assert batch_cells(long) == BATCH_BYTES // (60_000 * 52 * 23) == 29
    assert [len(b["cells"]) for b in lockstep_tasks(long, workers=1)] == [29, 29, 6]
    short = [t | {"steps": 800} for t in long]
    assert batch_cells(short) == 64  # BATCH_MAX


def test_workers_are_capped_at_the_cores_and_the_memory_and_the_cap_is_named(monkeypatch):
    import allocbench.execution.pool as pool
    import allocbench.execution.runner as runner
    from allocbench.execution.pool import worker_cap
    from allocbench.sweep.run import worker_count

    assert worker_cap(48, 2, 10**9, 100 * 10**9) == (2, "2 cores this process may use")
    assert worker_cap(8, 16, 2 * 10**9, 10 * 10**9) == (4, "10.0 GB of memory available, about 2.0 GB per worker")
    assert worker_cap(8, 16, 20 * 10**9, 10 * 10**9)[0] == 1  # never fewer than one
    assert worker_cap(4, 16, 10**9, None) == (4, None)
    monkeypatch.setattr(runner, "default_jobs", lambda: 2)
    monkeypatch.setattr(pool, "available_memory", lambda: 64 * 10**9)
    tasks = [{"cell": f"c{i}", "allocators": ["pinv"], "steps": 800, "columns": 52} for i in range(50)]
    assert worker_count(48, tasks) == (2, "--workers 48: 2 started (capped by the 2 cores this process may use)")
    assert worker_count(None, tasks[:1]) == (1, None)  # one task: one worker, nothing to say


def test_available_memory_is_meminfo_capped_by_the_cgroup_limit(tmp_path):
    from allocbench.execution.pool import available_memory

    (tmp_path / "meminfo").write_text("MemTotal: 4000 kB\nMemAvailable: 1000 kB\n")
    (tmp_path / "memory.max").write_text("500000\n")
    (tmp_path / "memory.current").write_text("100000\n")
    assert available_memory(str(tmp_path / "meminfo"), str(tmp_path)) == 400_000
    (tmp_path / "memory.max").write_text("max\n")
    assert available_memory(str(tmp_path / "meminfo"), str(tmp_path)) == 1_024_000
    assert available_memory(str(tmp_path / "none"), str(tmp_path / "none")) is None


# --------------------------------------------------------------------------------------------
# 7: a sweep piped to a log says how far it is, and names the worker cap


def test_a_piped_sweep_prints_progress_lines_and_the_worker_cap(tmp_path):
    from allocbench.execution.runner import default_jobs
    from test_sweep import _write_sweep

    body = 'allocators = ["pinv"]\nseeds = [0]\n[grid]\n"current.speed" = [0.0, 0.1, 0.2, 0.3]\n'
    path = _write_sweep(tmp_path / "in", body, duration=0.5)
    proc = _cli("sweep", path, "--out", tmp_path / "out", "--workers", "48", "--no-lockstep", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines[0] == "cells: 4 to fly"
    assert any(line.startswith("cells: 4 of 4 flown (100 %), ") for line in lines)
    cap = min(4, default_jobs())
    if cap < 4:
        assert f"note: --workers 48: {cap} started (capped by the {cap} cores this process may use)" in lines


def test_a_cell_whose_measured_peak_exceeds_the_limit_is_refused_at_validation(tmp_path):
    """13,000 s at dt = 0.01 s: 1.3e6 steps x 52 columns x 8 B = 541 MB of timeseries (under the runner's
    2 GiB limit), but a peak of 1.3e6 x 52 x (44 + 15) B = 3.99 GB with two allocators."""
    from allocbench import sweep
    from test_sweep import _write_sweep

    path = _write_sweep(tmp_path, 'allocators = ["pinv", "wls"]\nseeds = [0]\n', duration=13_000.0)
    with pytest.raises(sweep.SweepError) as exc:
        sweep.prepare(path)
    assert exc.value.problems == [
        "cell 0000-s* (the only variant): a cell would need about 3.99 GB of memory at its peak (1300000 steps x "
        "52 columns x 59 bytes, measured), over the limit of 2.15 GB; shorten trajectory.duration or raise "
        "simulation.dt"
    ]
