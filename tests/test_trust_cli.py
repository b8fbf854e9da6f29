"""Results you can trust at first sight, through the real command line: names and messages printed as
given (no rich markup, no emoji codes), every invalid input exits 2 with one line, the plug-in
protocol (docs/plugins.md, `allocators --template`, `validate --plugins`, a class for `simulate`) and
plug-in modules imported only where flying needs them, and said so."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import allocbench as ab
from allocbench.analysis.envelope import envelopes, plot_envelopes
from allocbench.execution.runner import fly
from conftest import CIRCLE, ROOT, dump_toml, scenario_data, short

PLUGINS_DOC = ROOT / "docs" / "plugins.md"


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("allocbench")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "allocbench.cli"]


def allocbench(*args, cwd=None, pythonpath: Path | None = None, env: dict | None = None):
    extra = {"COLUMNS": "300", "NO_COLOR": "1", "TERM": "dumb", **(env or {})}
    if pythonpath is not None:
        extra["PYTHONPATH"] = os.pathsep.join(p for p in (str(pythonpath), os.environ.get("PYTHONPATH")) if p)
    proc = subprocess.run(
        _cli() + [str(a) for a in args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, **extra},
        timeout=300,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def _tiny_data(name: str = "trust-tiny", allocators: list[str] | None = None) -> dict:
    data = short(scenario_data(CIRCLE), 0.5)
    data["name"] = name
    if allocators is not None:
        data["allocation"]["allocators"] = allocators
    return data


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "tiny.toml"
    path.write_text(dump_toml(_tiny_data()))
    return path


@pytest.fixture(scope="module")
def flown(tiny_path, tmp_path_factory) -> Path:
    """A results folder of the tiny scenario with pinv, flown in this process."""
    return fly(ab.load_scenario(tiny_path), ["pinv"], tmp_path_factory.mktemp("flown"), isolate=False).folder


def _copy(folder: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(folder, dest)
    return dest


# --------------------------------------------------------------------------------------------
# 10. names and messages are printed as given


def test_markup_and_emoji_codes_in_allocator_names_are_printed_as_given(tiny_path, tmp_path):
    proc = allocbench(
        "run", tiny_path, "-a", "x[/]:Y", "-a", "pinv", "-a", "mod:smile:", "--out", tmp_path, "--no-report"
    )
    assert proc.returncode == 1, proc.stderr  # two allocators could not be built; pinv flew
    lines = proc.stderr.splitlines()
    assert "x[/]:Y: error: cannot load allocator 'x[/]:Y': No module named 'x[/]'" in lines
    assert "mod:smile:: error: cannot load allocator 'mod:smile:': No module named 'mod'" in lines
    table = proc.stdout
    assert re.search(r"│ x\[/\]:Y \(error\) +│", table) and re.search(r"│ mod:smile: \(error\) +│", table)
    assert "😄" not in table + proc.stderr
    manifest = json.loads((tmp_path / "trust-tiny" / "manifest.json").read_text())
    assert {a: e["outcome"] for a, e in manifest["allocators"].items()} == {
        "x[/]:Y": "error",
        "pinv": "completed",
        "mod:smile:": "error",
    }


@pytest.mark.parametrize(
    "trajectory, why",
    [
        # the bracketed text of a message is printed as it is
        (
            {"kind": "waypoints", "waypoints": [[0.0, 0.0, 0.0]], "duration": 0.5},
            "trajectory.waypoints: expected at least 2 rows of [x, y, z] or [x, y, z, heading_deg], "
            "got 1 rows of lengths [3]",
        ),
        # a key the trajectory kind does not take names the kind's keys
        (
            {"kind": "hold", "duration": 0.5, "radius": 5.0},
            'trajectory.radius: kind "hold" takes no key radius; its keys: duration, heading, heading_deg',
        ),
    ],
    ids=["bracketed-text", "key-of-another-kind"],
)
def test_validation_messages_of_a_bad_trajectory_exit_2(tmp_path, trajectory, why):
    data = _tiny_data()
    data["trajectory"] = trajectory
    path = tmp_path / "bad_trajectory.toml"
    path.write_text(dump_toml(data))
    proc = allocbench("validate", path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"error: {path}: {why}"]


# --------------------------------------------------------------------------------------------
# 11. every invalid input exits 2, one line


@pytest.mark.parametrize("command", ["run", "bench", "sweep", "check", "envelope"])
def test_out_naming_an_existing_file_exits_2(command, tiny_path, flown, tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'schema = 1\nname = "s"\nscenario = "{tiny_path}"\nallocators = ["pinv"]\n[grid]\n"current.speed" = [0.0]\n'
    )
    args = {
        "run": ["run", tiny_path, "-a", "pinv", "--out", a_file],
        "bench": ["bench", tiny_path, "--out", a_file / "sub"],
        "sweep": ["sweep", sweep, "--out", a_file],
        "check": ["check", "--rerun", "--baseline", flown, "--out", a_file],
        "envelope": ["envelope", tiny_path, "--out", a_file / "env.png"],
    }[command]
    proc = allocbench(*args)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"error: --out: {a_file} is an existing file; --out names a folder"]
    assert a_file.read_text() == "not a folder"


def test_envelope_out_must_be_a_png_svg_or_pdf_file(tiny_path, tmp_path):
    proc = allocbench("envelope", tiny_path, "--out", tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"error: --out: {tmp_path} is a folder; --out names the figure file (.png, .svg or .pdf)"
    ]
    for name, shown in (("env.jpg", "'.jpg'"), ("env", "'(no suffix)'")):
        proc = allocbench("envelope", tiny_path, "--out", tmp_path / name)
        assert proc.returncode == 2
        assert proc.stderr.splitlines() == [
            f"error: --out: {tmp_path / name}: unknown figure format {shown}; the suffix must be .png, .svg or .pdf"
        ]
    assert list(tmp_path.iterdir()) == []


def test_envelope_writes_the_format_its_suffix_names(tiny_path, tmp_path):
    res = envelopes(ab.load_scenario(tiny_path), planes=(("X", "Y"),), directions=12)
    assert plot_envelopes(res, tmp_path / "e.pdf").read_bytes()[:5] == b"%PDF-"
    assert b"<svg" in plot_envelopes(res, tmp_path / "e.SVG").read_bytes()[:400]
    assert plot_envelopes(res, tmp_path / "e.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match=r"unknown figure format '\.eps'; the suffix must be \.png, \.svg or \.pdf"):
        plot_envelopes(res, tmp_path / "e.eps")


@pytest.mark.parametrize(
    "allocators, why",
    [
        ([], "allocators must be an object, got a list"),
        ("pinv", "allocators must be an object, got a string"),
        (None, "allocators must be an object, got null"),
        ({"pinv": 3}, "allocators['pinv'] must be an object, got a number"),
    ],
)
def test_report_on_a_malformed_manifest_exits_2(allocators, why, flown, tmp_path):
    folder = _copy(flown, tmp_path / "run")
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["allocators"] = allocators
    (folder / "manifest.json").write_text(json.dumps(manifest))
    proc = allocbench("report", folder)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"error: {folder / 'manifest.json'}: {why}"]


def test_report_and_compare_refuse_a_non_numeric_metric_value(flown, tmp_path):
    folder = _copy(flown, tmp_path / "run")
    lines = (folder / "metrics.csv").read_text().splitlines()
    assert lines[3].startswith("trust-tiny,pinv,attitude_rmse_deg,")
    lines[3] = "trust-tiny,pinv,attitude_rmse_deg,abc,deg"
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    for command in ("report", "compare"):
        proc = allocbench(command, folder)
        assert proc.returncode == 2
        assert proc.stderr.splitlines() == [
            f"error: {folder / 'metrics.csv'}: line 4: value 'abc' of 'attitude_rmse_deg' for 'pinv' is not a number"
        ]


def test_a_byte_order_mark_is_named(tiny_path, tmp_path):
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + tiny_path.read_bytes())
    message = "starts with a UTF-8 byte-order mark: remove the byte-order mark (TOML files are plain UTF-8)"
    proc = allocbench("validate", bom)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"error: {bom}: {message}"]
    sweep = tmp_path / "sweep.toml"
    sweep.write_bytes(b"\xef\xbb\xbf" + f'schema = 1\nname = "s"\nscenario = "{tiny_path}"\n'.encode())
    proc = allocbench("sweep", sweep, "--out", tmp_path / "out")
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"error: {sweep}: {message}"]
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------------
# 16. plug-ins: the protocol, the template, validate --plugins, a class for simulate, --version


def _doc_example() -> str:
    text = PLUGINS_DOC.read_text(encoding="utf-8")
    section = text.split("## Example", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_documented_example_is_the_template_and_flies_like_pinv(tiny_path, tmp_path, monkeypatch):
    proc = allocbench("allocators", "--template")
    assert proc.returncode == 0 and proc.stderr == ""
    assert proc.stdout == _doc_example()
    (tmp_path / "my_allocator.py").write_text(proc.stdout)
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_allocator

    sc = ab.load_scenario(tiny_path)
    mine = ab.simulate(sc, my_allocator.ClippedPinv)  # a class, not a name
    by_name = ab.simulate(sc, "my_allocator:ClippedPinv", rcond=1e-12)
    pinv = ab.simulate(sc, "pinv")
    assert mine.allocator == "my_allocator:ClippedPinv" and mine.status == "completed"
    cols = [c for c in pinv.timeseries.columns if c.startswith("f_cmd")]
    assert len(cols) == 8
    for run in (mine, by_name):
        np.testing.assert_allclose(run.timeseries[cols].to_numpy(), pinv.timeseries[cols].to_numpy(), atol=1e-9)
    prob = ab.allocation_problem(sc)
    assert isinstance(ab.make_allocator(my_allocator.ClippedPinv, prob, rcond=1e-9), my_allocator.ClippedPinv)
    with pytest.raises(
        ab.AllocatorError,
        match=r"^allocator 'my_allocator:ClippedPinv': unknown option\(s\) "
        r"gain; valid options: rcond$",
    ):
        ab.make_allocator(my_allocator.ClippedPinv, prob, gain=2.0)


def test_validate_says_plugins_were_not_checked_and_checks_them_with_plugins(tmp_path):
    data = _tiny_data(allocators=["pinv", "plugins:Flaky", "plugins:Nope", "nomod:X"])
    path = tmp_path / "plugged.toml"
    path.write_text(dump_toml(data) + '[allocation.options."plugins:Flaky"]\ngain = 2.0\n')
    tests_dir = Path(__file__).parent
    proc = allocbench("validate", path, pythonpath=tests_dir)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip("\n").endswith(
        "; plug-ins not checked: plugins:Flaky, plugins:Nope, nomod:X (use --plugins)"
    )
    proc = allocbench("validate", path, "--plugins", pythonpath=tests_dir)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"error: {path}: allocation.allocators[1]: allocator 'plugins:Flaky': unknown option(s) gain; "
        "valid options: none",
        f"error: {path}: allocation.allocators[2]: cannot load allocator 'plugins:Nope': "
        "module 'plugins' has no attribute 'Nope'",
        f"error: {path}: allocation.allocators[3]: cannot load allocator 'nomod:X': No module named 'nomod'",
    ]
    good = tmp_path / "good.toml"
    good.write_text(dump_toml(_tiny_data(allocators=["pinv", "plugins:Flaky"])))
    proc = allocbench("validate", good, "--plugins", pythonpath=tests_dir)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip("\n").endswith("; plug-ins checked: plugins:Flaky")


def test_version():
    proc = allocbench("--version")
    assert (proc.returncode, proc.stdout, proc.stderr) == (0, f"allocbench {ab.__version__}\n", "")


# --------------------------------------------------------------------------------------------
# 20. plug-in modules are imported only where flying needs them, and said so

MARKER_PLUGIN = """import os
from pathlib import Path

with open(os.environ["MARKER_FILE"], "a") as fh:      # one line per import
    fh.write("imported\\n")

from allocbench.allocators.template import ClippedPinv as Marked
"""


def test_plugin_modules_are_imported_only_to_fly_and_named_first(tmp_path):
    plugin_dir = tmp_path / "plugin"
    plugin_dir.mkdir()
    (plugin_dir / "marker_plugin.py").write_text(MARKER_PLUGIN)
    marker = tmp_path / "marker"
    env = {"MARKER_FILE": str(marker)}
    path = tmp_path / "marked.toml"
    path.write_text(dump_toml(_tiny_data("marked", allocators=["pinv", "marker_plugin:Marked"])))

    def cli(*args):
        return allocbench(*args, pythonpath=plugin_dir, env=env, cwd=tmp_path)

    proc = cli("run", path, "--out", tmp_path / "results", "--no-report", "-q")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines()[0] == "importing plug-in modules: marker_plugin"
    assert marker.exists()
    marker.unlink()
    folder = tmp_path / "results" / "marked"
    for args in (
        ("compare", folder),
        ("report", folder),
        ("check", folder, "--baseline", folder),
        ("validate", path),
        ("validate", folder / "scenario.toml"),
    ):
        proc = cli(*args)
        assert proc.returncode == 0, (args, proc.stderr)
        assert "importing plug-in modules" not in proc.stderr
        assert not marker.exists(), args
    proc = cli("validate", path, "--plugins")
    assert proc.returncode == 0 and marker.read_text() == "imported\n"
    marker.unlink()
    proc = cli("check", "--rerun", "--baseline", folder, "--retries", "0", "-q")
    assert proc.returncode in (0, 1), proc.stderr  # 1 only for a timing regression on a busy machine
    assert proc.stderr.splitlines()[0] == "importing plug-in modules: marker_plugin"
    assert marker.exists()
