"""Examples that ship with the package: one copy of each bundled file (package data = the clone's folders),
`allocbench examples` / `examples copy`, and `allocbench run NAME` for a bare bundled name."""

from __future__ import annotations

import fnmatch
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from allocbench.model.vehicle_files import EXAMPLES_DIR, bundled_scenario, copy_examples, examples, vehicle_files_of
from conftest import ROOT

EXE = str(Path(sys.executable).with_name("allocbench"))


def allocbench(*args, cwd=None):
    env = {**os.environ, "COLUMNS": "300", "NO_COLOR": "1", "TERM": "dumb"}
    proc = subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=600)
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def test_the_package_examples_are_the_clone_folders():
    for folder in ("scenarios", "vehicles", "suites"):
        assert (EXAMPLES_DIR / folder).resolve() == (ROOT / folder).resolve()
    listed = {rel for rel, _ in examples()}
    on_disk = {
        p.relative_to(ROOT).as_posix() for f in ("scenarios", "vehicles", "suites") for p in (ROOT / f).rglob("*.toml")
    }
    assert listed == on_disk and "suites/standard.toml" in listed and "vehicles/rexrov.toml" in listed


def test_package_data_globs_cover_every_example_file():
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["allocbench"]
    files = [p.relative_to(EXAMPLES_DIR).as_posix() for p in EXAMPLES_DIR.rglob("*") if p.is_file()]
    for rel in files:
        assert any(
            fnmatch.fnmatch(f"examples/{rel}", g) and g.count("/") == f"examples/{rel}".count("/") for g in globs
        ), rel


def test_every_example_has_a_one_line_description():
    rows = dict(examples())
    assert rows["vehicles/bluerov2_heavy.toml"] == "vehicle: BlueROV2 Heavy, 8 thrusters"
    assert rows["scenarios/sweeps/thruster_loss.toml"].startswith("sweep of ../bluerov2_heavy_circle_current.toml: ")
    assert rows["suites/standard.toml"].startswith("suite: Every bundled vehicle")
    assert all(d and "\n" not in d for d in rows.values())


def test_bare_names_of_bundled_scenarios():
    ci = EXAMPLES_DIR / "scenarios" / "ci" / "bluerov2_heavy_circle.toml"
    for name in (
        "ci/bluerov2_heavy_circle",
        "ci/bluerov2_heavy_circle.toml",
        "scenarios/ci/bluerov2_heavy_circle.toml",
    ):
        assert bundled_scenario(name) == ci
    assert bundled_scenario("bluerov2_heavy_circle") == EXAMPLES_DIR / "scenarios" / "bluerov2_heavy_circle.toml"
    for name in ("nope", "../pyproject", "/etc/passwd", ""):
        assert bundled_scenario(name) is None


def test_copy_keeps_the_relative_paths_and_refuses_to_overwrite(tmp_path):
    written = copy_examples(tmp_path / "x")
    assert len(written) == len(examples()) + 1  # + vehicles/README.md
    hold = tmp_path / "x" / "scenarios" / "bluerov2_standard_hold.toml"
    assert vehicle_files_of(hold)[0].resolve() == (tmp_path / "x" / "vehicles" / "bluerov2.toml").resolve()
    with pytest.raises(FileExistsError):
        copy_examples(tmp_path / "x")
    assert copy_examples(tmp_path / "x", force=True) == written


def test_cli_examples_list_and_copy(tmp_path):
    listing = allocbench("examples")
    assert listing.returncode == 0
    lines = listing.stdout.splitlines()
    assert len(lines) == len(examples()) and lines[0].startswith("scenarios/")
    assert allocbench("examples", "copy", tmp_path / "x").returncode == 0
    again = allocbench("examples", "copy", tmp_path / "x")
    assert again.returncode == 2
    assert f"{tmp_path / 'x'}: {len(examples()) + 1} files exist already" in again.stderr


def test_run_a_bare_bundled_name_from_an_empty_folder(tmp_path):
    proc = allocbench("run", "bluerov2_standard_hold", "-a", "pinv", "--no-report", "--no-isolate", "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    bundled = EXAMPLES_DIR / "scenarios" / "bluerov2_standard_hold.toml"
    assert f"bluerov2_standard_hold: no such file here; using the bundled scenario {bundled}" in proc.stderr
    assert (tmp_path / "results" / "bluerov2-standard-hold" / "metrics.csv").exists()
    missing = allocbench("run", "no_such_scenario", cwd=tmp_path)
    assert missing.returncode == 2 and "no_such_scenario: cannot read file" in missing.stderr
