"""Results you can trust at first sight: a run never replaces or deletes what it did not write,
two runs never share a folder, an interrupted or failed run says what it kept and how to go on,
and no worker, log or hang outlives the run."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import pytest

import allocbench as ab
from allocbench.execution import runner
from allocbench.execution.runner import fly
from allocbench.results import FolderInUse, ResultsError, read_manifest
from conftest import CIRCLE, dump_toml, scenario_data, short

TESTS = Path(__file__).parent
BOUNDED_S = 240.0  # every wait on a subprocess is bounded (a cold numba cache compiles)


def _scenario(name: str = "safe-circle", duration: float = 1.0) -> tuple[dict, ab.Scenario]:
    data = short(scenario_data(CIRCLE), duration)
    data["name"] = name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return data, ab.parse_scenario(dump_toml(data))


def _hang_writes(data: dict, pidfile: Path) -> str:
    """The scenario's TOML with plugins:Hang writing its worker's pid to `pidfile` when built."""
    return dump_toml(data) + f'[allocation.options."plugins:Hang"]\npidfile = "{pidfile}"\n'


def _env() -> dict[str, str]:
    src = str(Path(ab.__file__).parents[1])
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([src, str(TESTS)]),
        "COLUMNS": "400",
        "NO_COLOR": "1",
        "TERM": "dumb",
    }


def _cli(*args, **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, "-m", "allocbench.cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=BOUNDED_S,
        **kw,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _descendants(pid: int) -> set[int]:
    parents: dict[int, int] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                parents[int(p.name)] = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    found, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def _wait_dead(pids, limit: float = 15.0) -> set[int]:
    """The pids still alive after `limit` seconds (each killed then, so no test leaves one behind)."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    alive = {p for p in pids if _alive(p)}
    for p in alive:
        os.kill(p, signal.SIGKILL)
    return alive


# --------------------------------------------------------------------------------------------
# an existing results folder


def test_results_of_another_scenario_or_allocator_are_not_replaced_and_foreign_files_never_deleted(tmp_path):
    _, sc = _scenario()
    folder = tmp_path / sc.name
    fly(sc, ["pinv"], tmp_path, isolate=False)
    foreign = {"figures/diagram.svg": "<svg/>", "timeseries/raw_log.csv": "t,x\n", "notes.md": "mine\n"}
    for name, text in foreign.items():
        (folder / name).parent.mkdir(exist_ok=True)
        (folder / name).write_text(text)
    _, other = _scenario(duration=0.8)
    assert other.name == sc.name and other.sha256 != sc.sha256

    with pytest.raises(ResultsError) as exc:
        fly(other, ["pinv"], tmp_path, isolate=False)
    assert str(exc.value) == (
        f"results folder {folder} holds results of another scenario file (sha256 "
        f"{sc.sha256[:12]}, this one {other.sha256[:12]}); --resume cannot add to them: "
        f"replace them with --force or choose another --out"
    )
    with pytest.raises(ResultsError) as exc:
        fly(sc, ["wls"], tmp_path, isolate=False)
    assert str(exc.value) == (
        f"results folder {folder} holds results of allocators not flown now (pinv); "
        f"add to them with --resume or replace them with --force"
    )
    assert list(read_manifest(folder)["allocators"]) == ["pinv"]  # nothing was touched

    fly(sc, ["pinv"], tmp_path, isolate=False)  # the same flight again: fine
    fly(other, ["wls"], tmp_path, isolate=False, force=True)
    manifest = read_manifest(folder)
    assert list(manifest["allocators"]) == ["wls"] and manifest["scenario_sha256"] == other.sha256
    assert not (folder / "timeseries" / "pinv.parquet").exists()
    assert (folder / "timeseries" / "wls.parquet").exists()
    for name, text in foreign.items():
        assert (folder / name).read_text() == text
    assert not (folder / ".allocbench.lock").exists()


def test_a_folder_without_manifest_that_holds_files_is_not_written_into(tmp_path):
    _, sc = _scenario()
    (tmp_path / sc.name).mkdir()
    (tmp_path / sc.name / "report.md").write_text("my own report\n")
    with pytest.raises(ResultsError) as exc:
        fly(sc, ["pinv"], tmp_path, isolate=False)
    assert str(exc.value) == (
        f"results folder {tmp_path / sc.name} holds files allocbench did not write "
        f"(no manifest.json); choose another --out"
    )
    assert sorted(p.name for p in (tmp_path / sc.name).iterdir()) == ["report.md"]


def test_cli_refuses_another_scenario_and_two_files_of_one_name(tmp_path):
    data, _ = _scenario("same-name")
    (tmp_path / "a.toml").write_text(dump_toml(data))
    data["trajectory"]["duration"] = 0.8
    (tmp_path / "b.toml").write_text(dump_toml(data))
    out = tmp_path / "results"
    proc = _cli("run", tmp_path / "a.toml", tmp_path / "b.toml", "-a", "pinv", "--out", out, "-q")
    assert proc.returncode == 2
    assert proc.stderr == (
        f"error: {tmp_path / 'a.toml'} and {tmp_path / 'b.toml'} have the same name 'same-name' "
        f"(both would write the same results folder); give one another name\n"
    )
    assert not out.exists()

    assert _cli("run", tmp_path / "a.toml", "-a", "pinv", "--out", out, "-q", "--no-report").returncode == 0
    proc = _cli("run", tmp_path / "b.toml", "-a", "pinv", "--out", out, "-q", "--no-report")
    assert proc.returncode == 2
    assert (
        proc.stderr.startswith(
            f"error: results folder {out / 'same-name'} holds results of another scenario file (sha256 "
        )
        and proc.stderr.count("\n") == 1
    )
    assert proc.stderr.endswith("--resume cannot add to them: replace them with --force or choose another --out\n")
    proc = _cli("run", tmp_path / "b.toml", "-a", "pinv", "--out", out, "-q", "--no-report", "--force")
    assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------------------------------------
# two runs into one folder


def test_a_second_run_into_a_folder_in_use_fails_at_once(tmp_path):
    data, sc = _scenario("locked")
    (tmp_path / "locked.toml").write_text(dump_toml(data))
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom allocbench.results import folder_lock\n"
            f"with folder_lock({str(tmp_path / 'locked')!r}):\n    print('held', flush=True)\n    time.sleep(60)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert holder.stdout.readline() == "held\n"
        message = f"results folder {tmp_path / 'locked'} is in use by another allocbench run (pid {holder.pid})"
        with pytest.raises(FolderInUse) as exc:
            fly(sc, ["pinv"], tmp_path, isolate=False)
        assert str(exc.value) == message
        proc = _cli("run", tmp_path / "locked.toml", "-a", "pinv", "--out", tmp_path, "-q")
        assert (proc.returncode, proc.stderr) == (2, f"error: {message}\n")
        assert sorted(p.name for p in (tmp_path / "locked").iterdir()) == [".allocbench.lock"]
    finally:
        holder.kill()
        holder.wait()
    fly(sc, ["pinv"], tmp_path, isolate=False)  # the lock died with its holder
    assert read_manifest(tmp_path / "locked")["complete"] is True


# --------------------------------------------------------------------------------------------
# resume and failures


def test_resume_of_a_folder_with_no_finished_allocator_is_a_run_to_start(tmp_path):
    _, sc = _scenario()
    fly(sc, ["plugins:BadInit"], tmp_path, isolate=False)  # a manifest, no metrics.csv
    assert not (tmp_path / sc.name / "metrics.csv").exists()
    result = fly(sc, ["pinv"], tmp_path, isolate=False, resume=True)
    assert [o.status for o in result.outcomes] == ["completed"]
    assert list(read_manifest(tmp_path / sc.name)["allocators"]) == ["pinv"]


def test_every_allocator_failing_exits_1_and_flies_the_other_scenarios(tmp_path):
    for name in ("first", "second"):
        (tmp_path / f"{name}.toml").write_text(dump_toml(_scenario(name)[0]))
    out = tmp_path / "results"
    proc = _cli("run", tmp_path / "first.toml", tmp_path / "second.toml", "-a", "plugins:BadInit", "--out", out, "-q")
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.splitlines() == [
        "importing plug-in modules: plugins",
        "plugins:BadInit: error: RuntimeError: bad plug-in: no solver licence",
        f"report: none for {out / 'first'}: no allocator has results",
        "plugins:BadInit: error: RuntimeError: bad plug-in: no solver licence",
        f"report: none for {out / 'second'}: no allocator has results",
    ]
    for name in ("first", "second"):
        assert read_manifest(out / name)["allocators"]["plugins:BadInit"]["outcome"] == "error"


# --------------------------------------------------------------------------------------------
# time-out, Ctrl-C and warnings


def test_isolated_flights_get_a_default_timeout(monkeypatch, tmp_path):
    _, sc = _scenario()
    assert runner.default_timeout(sc) == 60.0
    _, long = _scenario(duration=2000.0)
    steps = long.simulation.steps(long.trajectory.duration)
    assert runner.default_timeout(long) == pytest.approx(20 * steps * 2e-3)
    monkeypatch.setattr(runner, "MIN_TIMEOUT_S", 1.0)  # 100 steps: 20 x 100 x 2 ms = 4 s
    result = fly(sc, ["plugins:Hang"], tmp_path, isolate=True)
    assert result.outcomes[0].status == "timeout"
    assert result.outcomes[0].message.startswith("no result within the 4 s limit; it was at plugins.py:")
    assert fly(sc, ["pinv"], tmp_path / "none", isolate=False, timeout=0).ok  # 0: no limit
    assert "0: no limit" in _cli("run", "--help").stdout


def test_ctrl_c_says_what_was_kept_and_worker_warnings_are_one_line(tmp_path):
    data, _ = _scenario("interrupted")
    pidfile = tmp_path / "hang.pid"
    path = tmp_path / "int.toml"
    path.write_text(_hang_writes(data, pidfile))
    args = [
        "run",
        str(path),
        "-a",
        "safety_plugins:Warn",
        "-a",
        "plugins:Hang",
        "--jobs",
        "1",
        "--out",
        str(tmp_path),
        "-q",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "allocbench.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        deadline = time.monotonic() + BOUNDED_S
        while not pidfile.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert pidfile.exists(), proc.communicate()[1]
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert stderr.splitlines() == [
        "importing plug-in modules: safety_plugins, plugins",
        "warning: safety_plugins:Warn: invalid value encountered in log",
        f"interrupted: kept 1 of 2 allocators in {tmp_path / 'interrupted'}; resume with: allocbench "
        + " ".join(args[:-1] + ["-q", "--resume"]),
    ]
    assert read_manifest(tmp_path / "interrupted")["complete"] is False


# --------------------------------------------------------------------------------------------
# nothing outlives the run


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def _pid_in(path) -> bool:
    """Whether `path` holds a whole pid yet (a file is created before its text is written)."""
    return path.exists() and path.read_text().strip().isdigit()


def test_a_killed_run_leaves_its_worker_log_in_the_results_folder_only(tmp_path, request):
    data, _ = _scenario("killed")
    pidfile = tmp_path / "hang.pid"
    (tmp_path / "killed.toml").write_text(_hang_writes(data, pidfile))
    # a short TMPDIR of its own: the fork server's socket path must fit 107 bytes (tmp_path may not)
    tmp = Path(tempfile.mkdtemp(prefix="abk", dir="/tmp"))
    request.addfinalizer(lambda: shutil.rmtree(tmp, ignore_errors=True))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "allocbench.cli",
            "run",
            str(tmp_path / "killed.toml"),
            "-a",
            "plugins:Hang",
            "--isolate",
            "--out",
            str(tmp_path / "out"),
            "-q",
        ],
        env={**_env(), "TMPDIR": str(tmp)},
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + BOUNDED_S
        # the plug-in creates the file, then writes its pid: wait for the pid, not for the file
        while not _pid_in(pidfile) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        started = _pid_in(pidfile)
    finally:
        proc.kill()
        _, stderr = proc.communicate(timeout=60)
    assert started, f"no pid from the hanging plug-in (the run exited {proc.returncode}): {stderr[-3000:]}"
    assert _wait_dead([int(pidfile.read_text())]) == set()
    assert not list(tmp.rglob("*allocbench-worker-*"))
    folder = tmp_path / "out" / "killed"
    assert len(list(folder.glob(".allocbench-worker-*.log"))) == 1
    _, sc = _scenario("killed")
    fly(sc, ["pinv"], tmp_path / "out", isolate=False, resume=True)  # the next run removes it
    assert not list(folder.glob(".allocbench-worker-*.log"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_sweep_leaves_no_pool_worker_or_resource_tracker(tmp_path):
    data, _ = _scenario("sweep-circle")
    pidfile = tmp_path / "hang.pid"
    (tmp_path / "scenario.toml").write_text(_hang_writes(data, pidfile))
    (tmp_path / "hang.toml").write_text(
        'schema = 1\nname = "hang"\nscenario = "scenario.toml"\n'
        'allocators = ["plugins:Hang"]\nseeds = [0]\n[grid]\n'
        '"current.speed" = [0.0, 0.1]\n'
    )
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "allocbench.cli",
            "sweep",
            str(tmp_path / "hang.toml"),
            "--workers",
            "2",
            "--out",
            str(tmp_path / "out"),
            "-q",
        ],
        env=_env(),
    )
    try:
        deadline = time.monotonic() + BOUNDED_S
        while not pidfile.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert pidfile.exists()
        time.sleep(0.5)
        helpers = _descendants(proc.pid)
        assert len(helpers) >= 3  # two pool workers and the resource tracker
    finally:
        proc.kill()
        proc.wait()
    assert _wait_dead(helpers) == set()


def test_the_watchdog_ends_a_helper_whose_parent_died(tmp_path):
    """Where prctl is missing the helper watches its parent pid (run here on purpose)."""
    script = (
        "import os, sys, subprocess, time\n"
        "child = subprocess.Popen([sys.executable, '-c', 'import os, time\\n"
        "from allocbench.execution import isolate\\nisolate._watch_parent(os.getppid(), 0.05)\\n"
        "print(os.getpid(), flush=True)\\ntime.sleep(60)\\n'], stdout=subprocess.PIPE, text=True)\n"
        "print(child.stdout.readline().strip(), flush=True)\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=_env(), timeout=BOUNDED_S)
    child = int(proc.stdout.strip())
    assert _wait_dead([child], 10.0) == set()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="AF_UNIX path limit of Linux")
def test_a_temp_folder_too_long_for_the_workers_socket_is_a_clear_error(tmp_path):
    data, _ = _scenario("longtmp")
    (tmp_path / "s.toml").write_text(dump_toml(data))
    deep = tmp_path / ("d" * 100)
    deep.mkdir()
    env = {**_env(), "TMPDIR": str(deep)}
    proc = subprocess.run(
        [sys.executable, "-m", "allocbench.cli", "run", tmp_path / "s.toml", "-a", "pinv", "-a", "wls"]
        + ["--isolate", "--out", tmp_path / "out", "-q"],
        capture_output=True,
        text=True,
        env=env,
        timeout=BOUNDED_S,
    )
    assert proc.returncode == 2
    assert proc.stderr.splitlines()[-1] == (
        f"error: {deep}: too long a path for the flight workers' socket (multiprocessing adds about 32 characters; "
        "a socket path holds 107 bytes): set TMPDIR to a shorter folder, or fly with --no-isolate"
    )
