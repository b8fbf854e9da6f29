"""The rough edges of the command line and of the input contract: plug-ins found in the working folder
(in workers too) and announced by every command that flies them, input caps (file size, vehicle-file
chains, nesting, waypoints, the run's resource limit in validate) that exit 2 with one line, no
writing through symbolic links, progress lines without a terminal, invisible characters in names,
bounds on physical quantities, and a KeyboardInterrupt an allocator raises failing only its flight."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import allocbench as ab
from allocbench.cli.common import announce_file_plugins, main
from allocbench.control.trajectories import MAX_WAYPOINTS
from allocbench.model.toml import MAX_FILE_BYTES
from allocbench.model.vehicle_files import EXAMPLES_DIR, MAX_CHAIN
from allocbench.sim import interrupts
from conftest import dump_toml
from test_trust_cli import _tiny_data, allocbench

TEMPLATE = (Path(ab.__file__).parent / "allocators" / "template.py").read_text(encoding="utf-8")
HEAVY = EXAMPLES_DIR / "vehicles" / "bluerov2_heavy.toml"


def _env_without_cwd() -> dict:
    """PYTHONPATH of this test run (allocbench's src), never the plug-in's folder."""
    return {"PYTHONPATH": os.environ.get("PYTHONPATH", "")}


def _cli_main(monkeypatch, capsys, *args) -> tuple[int, str]:
    """allocbench.cli.main() in this process: (exit code, stderr)."""
    monkeypatch.setattr(sys, "argv", ["allocbench", *map(str, args)])
    handler = signal.getsignal(signal.SIGINT)
    try:
        with pytest.raises(SystemExit) as info:
            main()
    finally:
        signal.signal(signal.SIGINT, handler)  # main() installs its own
    return info.value.code, capsys.readouterr().err


def _problems(text: str) -> list[str]:
    with pytest.raises(ab.ScenarioError) as info:
        ab.parse_scenario(text)
    return info.value.problems


@pytest.fixture
def tiny_path(tmp_path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(dump_toml(_tiny_data()))
    return path


# --------------------------------------------------------------------------------------------
# 1-2. plug-ins in the working folder, announced by every command


@pytest.mark.parametrize("isolation", ["--isolate", "--no-isolate"])
def test_a_plugin_in_the_working_folder_flies_without_pythonpath(isolation, tmp_path):
    (tmp_path / "my_allocator.py").write_text(TEMPLATE)
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(dump_toml(_tiny_data("here")))
    proc = allocbench(
        "run", "tiny.toml", "-a", "my_allocator:ClippedPinv", isolation, "--out", "out", "--no-report", "-q",
        cwd=tmp_path,
        env=_env_without_cwd(),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == ["importing plug-in modules: my_allocator"]
    manifest = json.loads((tmp_path / "out" / "here" / "manifest.json").read_text())
    assert [a["outcome"] for a in manifest["allocators"].values()] == ["completed"], manifest["allocators"]


def test_bench_announces_its_plugins_and_prints_progress_lines(tmp_path):
    (tmp_path / "my_allocator.py").write_text(TEMPLATE)
    (tmp_path / "tiny.toml").write_text(dump_toml(_tiny_data("bench-here")))
    proc = allocbench(
        "bench", "tiny.toml", "-a", "my_allocator:ClippedPinv", "--samples", "10", "--smooth-steps", "0",
        "--tolerance", "default", "--out", "b",
        cwd=tmp_path,
        env=_env_without_cwd(),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [  # no terminal: a line per finished block instead of the bar
        "importing plug-in modules: my_allocator",
        "my_allocator:ClippedPinv [default, random]: 1/1",
    ]


def test_sweep_and_suite_files_announce_their_plugins(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text('schema = 1\nallocators = ["pinv", "pkg.mod:Alloc", "other:B"]\n')
    announce_file_plugins(path)
    announce_file_plugins(path, ["pinv", "given:X"])  # -a replaces the file's list
    announce_file_plugins(tmp_path / "missing.toml")  # flying it names the problem
    assert capsys.readouterr().err.splitlines() == [
        "importing plug-in modules: pkg.mod, other",
        "importing plug-in modules: given",
    ]


# --------------------------------------------------------------------------------------------
# 3. input caps: exit 2 with one line, no traceback, no memory


def _validate_with_vehicle_file(folder: Path, vehicle_file: str):
    """`allocbench validate s.toml` in `folder`, s.toml being the tiny scenario on `vehicle_file`."""
    data = _tiny_data("on-a-file")
    data["vehicle"] = {"file": vehicle_file}
    data.pop("thrusters")
    (folder / "s.toml").write_text(dump_toml(data))
    return allocbench("validate", "s.toml", cwd=folder)


def test_a_long_chain_of_vehicle_files_is_refused(tmp_path):
    (tmp_path / "v0.toml").write_text(HEAVY.read_text())
    for i in range(1, 1200):
        (tmp_path / f"v{i}.toml").write_text(f'[vehicle]\nfile = "v{i - 1}.toml"\n')
    proc = _validate_with_vehicle_file(tmp_path, "v1199.toml")
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"error: v{1199 - MAX_CHAIN + 1}.toml: vehicle.file: more than {MAX_CHAIN} vehicle files in a chain (each "
        f"naming the next as its base): {tmp_path / 'v1199.toml'} -> ... -> {tmp_path / f'v{1199 - MAX_CHAIN}.toml'}"
    ]


@pytest.mark.parametrize("depth", [40, 3000])
def test_validate_of_a_deeply_nested_file_exits_2(depth, tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text('schema = 1\nscenario = "x.toml"\na = ' + "[" * depth + "]" * depth + "\n")
    proc = allocbench("validate", path)
    assert proc.returncode == 2
    where = "a" + "[0]" * 32 if depth == 40 else None  # tomllib itself overflows its stack on 3000
    why = "arrays or tables nested too deeply (more than 32 levels)"
    assert proc.stderr.splitlines() == [f"error: {path}: {where + ': ' if where else ''}{why}"]


def test_a_destination_that_cannot_be_written_exits_2(tiny_path, tmp_path):
    proc = allocbench("run", tiny_path, "-a", "pinv", "--out", "/proc/allocbench-test", "-q")
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == ["error: /proc/allocbench-test: No such file or directory"]


def test_a_read_only_destination_exits_2(monkeypatch, capsys, tmp_path):
    import errno
    import shutil

    def read_only(src, dst, *a, **kw):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dst))

    monkeypatch.setattr(shutil, "copyfile", read_only)
    code, stderr = _cli_main(monkeypatch, capsys, "examples", "copy", tmp_path / "ro")
    first = sorted(EXAMPLES_DIR.joinpath("scenarios").rglob("*.toml"))[0].relative_to(EXAMPLES_DIR)
    assert code == 2
    assert stderr.splitlines() == [f"error: {tmp_path / 'ro' / first}: Read-only file system"]


def test_an_oversized_scenario_file_is_refused_unread(tmp_path, monkeypatch):
    path = tmp_path / "huge.toml"
    with open(path, "wb") as fh:  # sparse: no disk used
        fh.truncate(MAX_FILE_BYTES + 1)

    def no_read(self, *a, **kw):
        raise AssertionError("read an oversized file")

    monkeypatch.setattr(Path, "read_text", no_read)
    with pytest.raises(ab.ScenarioError) as info:
        ab.load_scenario(path)
    assert info.value.problems == [
        f"cannot read file: {MAX_FILE_BYTES + 1} bytes is over the limit of {MAX_FILE_BYTES} bytes for an input file"
    ]


@pytest.mark.parametrize("kind", ["sweep", "suite"])
def test_an_oversized_sweep_or_suite_file_is_refused_unread(tmp_path, monkeypatch, kind):
    from allocbench.suite import SuiteError, load_suite
    from allocbench.sweep import SweepError, load_sweep

    path = tmp_path / f"huge.{kind}.toml"
    with open(path, "wb") as fh:  # sparse: no disk used
        fh.truncate(MAX_FILE_BYTES + 1)

    def no_read(self, *a, **kw):
        raise AssertionError("read an oversized file")

    monkeypatch.setattr(Path, "read_text", no_read)
    load, error = (load_sweep, SweepError) if kind == "sweep" else (load_suite, SuiteError)
    with pytest.raises(error) as info:
        load(path)
    assert info.value.problems == [
        f"cannot read file: {MAX_FILE_BYTES + 1} bytes is over the limit of {MAX_FILE_BYTES} bytes for an input file"
    ]


def test_an_oversized_vehicle_file_is_refused_by_validate(tmp_path):
    with open(tmp_path / "huge.toml", "wb") as fh:
        fh.truncate(2 * 1024**3)  # sparse 2 GB
    proc = _validate_with_vehicle_file(tmp_path, "huge.toml")
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"error: s.toml: vehicle.file: cannot read vehicle file huge.toml: {2 * 1024**3} bytes is over the limit of "
        f"{MAX_FILE_BYTES} bytes for an input file"
    ]


def test_too_many_waypoints_are_refused():
    data = _tiny_data("many")
    data["trajectory"] = {"kind": "waypoints", "duration": 0.5, "waypoints": [[0.0, 0.0, 0.0]] * (MAX_WAYPOINTS + 1)}
    why = f"trajectory.waypoints: at most {MAX_WAYPOINTS} rows, got {MAX_WAYPOINTS + 1}"
    assert _problems(dump_toml(data)) == [why]


@pytest.mark.parametrize(
    "duration, why",
    [
        (
            1e9,
            "the timeseries would be about 41.6 TB per allocator (100000000000 steps x 52 columns x 8 bytes), "
            "over the limit of 2.15 GB; shorten trajectory.duration, raise simulation.dt, or raise the limit",
        ),
        (  # a timeseries of 0.54 GB, under the limit, but a flight peaks at 44 B a value (execution.pool)
            13_000.0,
            "a flight would need about 2.97 GB of memory at its peak (1300000 steps x 52 columns x 44 bytes, "
            "measured), over the limit of 2.15 GB; shorten trajectory.duration, raise simulation.dt, or raise the "
            "limit",
        ),
    ],
)
def test_validate_refuses_what_run_refuses_and_run_makes_no_folder(tmp_path, duration, why):
    data = _tiny_data("long")
    data["trajectory"]["duration"] = duration
    path = tmp_path / "long.toml"
    path.write_text(dump_toml(data))
    validate = allocbench("validate", path)
    run = allocbench("run", path, "-a", "pinv", "--out", tmp_path / "out", "-q")
    assert validate.returncode == run.returncode == 2
    assert validate.stderr.splitlines() == [f"error: {path}: long: {why}"]
    assert run.stderr.splitlines() == [f"error: long: {why}"]
    assert not (tmp_path / "out" / "long").exists()


# --------------------------------------------------------------------------------------------
# 4. examples copy never writes through a symbolic link


def test_examples_copy_refuses_a_dangling_symlink_in_the_destination(tmp_path):
    dest, outside = tmp_path / "dest", tmp_path / "outside"
    (dest / "scenarios").mkdir(parents=True)
    outside.mkdir()
    link = dest / "scenarios" / "bluerov2_heavy_circle.toml"
    link.symlink_to(outside / "created.toml")
    proc = allocbench("examples", "copy", dest)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"error: {link}: a symbolic link; examples copy writes only plain files and folders (remove it)"
    ]
    assert not (outside / "created.toml").exists()
    assert list(dest.rglob("*")) == [dest / "scenarios", link]


# --------------------------------------------------------------------------------------------
# 5. progress without a terminal


def test_run_without_a_terminal_prints_a_line_per_finished_flight(tiny_path, tmp_path):
    proc = allocbench("run", tiny_path, "-a", "pinv", "-a", "wls", "--no-isolate", "--out", tmp_path, "--no-report")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert [line.split(" in ")[0] for line in lines] == ["pinv: completed", "wls: completed"], lines
    assert all(line.endswith(" s") for line in lines)
    quiet = allocbench("run", tiny_path, "-a", "pinv", "--no-isolate", "--out", tmp_path / "q", "--no-report", "-q")
    assert quiet.returncode == 0 and quiet.stderr == ""


# --------------------------------------------------------------------------------------------
# 6. small ones


def test_dir_lists_the_lazy_api():
    assert set(ab.__all__) <= set(dir(ab))
    assert {"load_scenario", "simulate", "make_allocator", "StepBounds"} <= set(dir(ab))


@pytest.mark.parametrize(
    "char, what",
    [
        ("\u0085", "U+0085 control"),
        ("\u2028", "U+2028 LINE SEPARATOR"),
        ("\u2029", "U+2029 PARAGRAPH SEPARATOR"),
        ("\u202e", "U+202E RIGHT-TO-LEFT OVERRIDE"),
        ("\u200b", "U+200B ZERO WIDTH SPACE"),
        ("\u2066", "U+2066 LEFT-TO-RIGHT ISOLATE"),
        ("\u3164", "U+3164 HANGUL FILLER"),
    ],
)
def test_names_with_invisible_characters_are_refused(char, what):
    data = _tiny_data(f"run{char}gpj.exe")
    assert _problems(dump_toml(data)) == [
        f"name: must not contain control or invisible characters, got {data['name']!r} ({what})"
    ]
    data = _tiny_data("ok", allocators=["pinv", f"mod:Cls{char}"])
    assert _problems(dump_toml(data)) == [
        f"allocation.allocators[1]: allocator name must not contain control or invisible characters, "
        f"got {data['allocation']['allocators'][1]!r} ({what})"
    ]


@pytest.mark.parametrize("name", ["....", ".hidden"])
def test_a_name_starting_with_a_dot_is_refused(name):
    assert _problems(dump_toml(_tiny_data(name))) == [
        f"name: must not start with '.' (it names the results folder, which would be hidden), got {name!r}"
    ]


def test_an_integer_over_a_limit_names_the_limit():
    data = _tiny_data("pwm")
    data["thrusters"]["pwm_resolution_us"] = 99999999999999999999
    assert _problems(dump_toml(data)) == [
        "thrusters.pwm_resolution_us: must be at most 100 us, got 99999999999999999999"
    ]


def test_physical_quantities_have_an_upper_bound():
    data = _tiny_data("heavy")
    data["vehicle"]["mass"] = 1e308
    data["vehicle"]["inertia"] = [0.26, 1e12, 0.37]
    assert _problems(dump_toml(data)) == [
        "vehicle.mass: must be within ±1e+09 (docs/scenario-format.md), got 1e+308",
        "vehicle.inertia: every entry must be within ±1e+09 (docs/scenario-format.md)",
    ]
    data = _tiny_data("heavy")
    data["vehicle"]["mass"] = 1e9  # the bound itself is accepted
    data["vehicle"]["volume"] = 1e9 / 1000.0
    assert ab.parse_scenario(dump_toml(data)).vehicle.mass == 1e9


RAISING_PLUGIN = """
from allocbench.allocators.template import ClippedPinv


class Solve(ClippedPinv):
    def solve(self, tau, bounds=None):
        raise KeyboardInterrupt


class Build(ClippedPinv):
    def __init__(self, problem):
        raise KeyboardInterrupt
"""


@pytest.mark.parametrize("isolation", ["--isolate", "--no-isolate"])
def test_a_keyboard_interrupt_an_allocator_raises_fails_only_its_flight(isolation, tmp_path):
    (tmp_path / "raising.py").write_text(RAISING_PLUGIN)
    (tmp_path / "tiny.toml").write_text(dump_toml(_tiny_data("ki")))
    names = ["raising:Solve", "raising:Build", "pinv"]
    proc = allocbench(
        "run", "tiny.toml", *[x for n in names for x in ("-a", n)], isolation, "--out", "out", "--no-report", "-q",
        cwd=tmp_path,
        env=_env_without_cwd(),
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    first, *outcomes = proc.stderr.splitlines()  # isolated flights end in any order
    assert first == "importing plug-in modules: raising"
    assert sorted(outcomes) == [
        "raising:Build: error: KeyboardInterrupt: raised by the allocator (not a Ctrl-C)",
        "raising:Solve: failed: failed 50 of 50 steps (100 %); first: raised KeyboardInterrupt "
        "(not a Ctrl-C: the allocator raised it)",
    ]
    manifest = json.loads((tmp_path / "out" / "ki" / "manifest.json").read_text())
    assert {n: a["outcome"] for n, a in manifest["allocators"].items()} == {
        "raising:Solve": "failed",
        "raising:Build": "error",
        "pinv": "completed",
    }


def test_only_a_real_sigint_counts_as_the_users(monkeypatch):
    monkeypatch.setattr(interrupts, "_STATE", {"watching": False, "signalled": False})
    assert interrupts.from_user()  # no handler installed: cannot be told apart, the user's
    old = signal.getsignal(signal.SIGINT)
    with interrupts.watching_sigint():
        assert not interrupts.from_user()  # a KeyboardInterrupt raised by code
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        assert interrupts.from_user()
    # the block leaves nothing behind: a command run in-process does not judge later code's interrupts
    assert signal.getsignal(signal.SIGINT) is old
    assert interrupts.from_user() and interrupts._STATE == {"watching": False, "signalled": False}


def test_the_worker_counts_every_keyboard_interrupt_as_the_allocators(tmp_path):
    code = (
        "from allocbench.sim import interrupts\n"
        "interrupts.ignore_sigint()\n"
        "import os, signal\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"  # ignored
        "print(interrupts.from_user())\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stdout == "False\n", proc.stderr
