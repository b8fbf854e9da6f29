"""The kernel list, the one numba options definition and the cache stamped with every kernel source."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from allocbench.dynamics import compiled

ROOT = compiled.package_root()
CACHED = [m for m in compiled.KERNEL_MODULES if m not in compiled.HELPERS_ONLY]


def _modules() -> dict[str, ast.Module]:
    """Every module under src/allocbench, parsed: {dotted name relative to the package: tree}."""
    out = {}
    for path in ROOT.rglob("*.py"):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        out[name] = ast.parse(path.read_text(encoding="utf-8"))
    return out


def _njit_calls(tree: ast.Module) -> list[ast.Call | ast.expr]:
    """The njit calls and bare @njit decorators in `tree` (njit(...) or numba.njit(...))."""

    def is_njit(node):
        return getattr(node, "id", None) == "njit" or getattr(node, "attr", None) == "njit"

    found: list[ast.Call | ast.expr] = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and is_njit(n.func)]
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef):
            found += [d for d in node.decorator_list if is_njit(d)]
    return found


def _imported(name: str, tree: ast.Module) -> set[str]:
    """The allocbench modules `name` imports by relative imports (package-relative dotted names)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = name.split(".")[: -node.level]
            if node.module:
                out.add(".".join(base + node.module.split(".")))
            else:
                out |= {".".join(base + [a.name]) for a in node.names}
    return out


def test_kernel_modules_are_exactly_the_modules_that_call_njit():
    users = {name for name, tree in _modules().items() if _njit_calls(tree)}
    assert len(compiled.KERNEL_MODULES) == len(set(compiled.KERNEL_MODULES))
    assert set(compiled.KERNEL_MODULES) == users
    assert set(compiled.HELPERS_ONLY) <= users
    assert [p.name for p in compiled.kernel_sources()] == [m.split(".")[-1] + ".py" for m in compiled.KERNEL_MODULES]


def test_every_njit_takes_its_options_from_kernel_options():
    """No njit call spells an option itself (parallel=True, a difference named at the call, aside): each
    passes **one of kernel_options' dicts or a name its module derives from them."""
    modules = _modules()
    for name in compiled.KERNEL_MODULES:
        tree = modules[name]
        assert "dynamics.kernel_options" in _imported(name, tree), name
        for call in _njit_calls(tree):
            assert isinstance(call, ast.Call), f"{name}: bare @njit at line {call.lineno}"
            spelled = [k.arg for k in call.keywords if k.arg not in (None, "parallel")]
            assert spelled == [], f"{name} line {call.lineno}: {spelled}"
            assert any(k.arg is None for k in call.keywords), f"{name} line {call.lineno}: no options"


def test_the_stamp_covers_every_module_the_kernels_import():
    modules = _modules()
    hashed = set(compiled.KERNEL_MODULES + compiled.KERNEL_INPUTS)
    for name in compiled.KERNEL_MODULES:
        assert _imported(name, modules[name]) <= hashed, name


def test_options_are_one_definition_with_named_differences():
    from allocbench.dynamics import kernel_options as ko

    assert ko.KERNEL == dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False)
    assert {k: v for k, v in ko.HELPER.items() if k not in ("no_cpython_wrapper", "forceinline")} == {
        k: v for k, v in ko.KERNEL.items() if k != "cache"
    }
    assert ko.HELPER["forceinline"] and ko.HELPER["no_cpython_wrapper"] and "cache" not in ko.HELPER
    assert ko.KERNEL_RAISING == ko.KERNEL | {"error_model": "python"}


def test_the_locator_claims_kernel_files_only():
    from allocbench.dynamics.kernel_options import KernelCacheLocator

    def f():
        return 0

    assert KernelCacheLocator.from_function(f, __file__) is None  # not a kernel module: numba's own stamp
    loc = KernelCacheLocator.from_function(f, str(compiled.kernel_sources()[1]))
    assert loc is not None and loc.get_source_stamp() == compiled.kernel_stamp()


_PROBE = """
import sys
from numba import njit
from allocbench.dynamics import compiled, kernel_options
ns = {"__name__": "__main__"}  # numba rebuilds a cached function's globals from its module
exec(compile("def probe(x):\\n    return x + 1\\n", sys.argv[1], "exec"), ns)
probe = njit(**kernel_options.KERNEL)(ns["probe"])
assert probe(1) == 2
print(compiled.kernel_stamp(), len(probe.stats.cache_hits), len(probe.stats.cache_misses))
"""


def test_a_comment_in_kernel_math_recompiles_every_kernel(tmp_path):
    """A copy of the package: a function compiled as if it were in dynamics/kernels.py is cached (run 1
    misses, run 2 hits), a comment added to kernel_math changes the stamp and the next run misses, the
    one after hits; numba's index holds the stamp verbatim (what kernel_cache_cold reads), in the user's
    NUMBA_CACHE_DIR."""
    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT, pkg / "allocbench", ignore=shutil.ignore_patterns("__pycache__"))
    kernels_py = pkg / "allocbench" / "dynamics" / "kernels.py"
    env = {**os.environ, "PYTHONPATH": str(pkg), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("NUMBA_DISABLE_JIT", None)

    def run():
        done = subprocess.run([sys.executable, "-c", _PROBE, str(kernels_py)], env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        out = done.stdout.split()
        return out[0], (int(out[1]), int(out[2]))

    first, counts = run()
    assert counts == (0, 1)
    assert run() == (first, (1, 0))
    math_py = pkg / "allocbench" / "dynamics" / "kernel_math.py"
    math_py.write_text(math_py.read_text() + "# a comment\n")
    second, counts = run()
    assert second != first and second.startswith("allocbench-kernels-")
    assert counts == (0, 1)
    assert run() == (second, (1, 0))
    (index,) = (tmp_path / "cache").rglob("kernels.probe-1.py*.nbi")
    assert second.encode() in index.read_bytes() and first.encode() not in index.read_bytes()


def _index(folder: Path, name: str, stamp: str) -> Path:
    from numba.core.caching import _CacheLocator

    source = compiled.kernel_sources()[compiled.KERNEL_MODULES.index(name)]
    sub = folder / _CacheLocator.get_suitable_cache_subpath(str(source))
    sub.mkdir(exist_ok=True)
    path = sub / f"{source.stem}.entry-1.py311.nbi"
    path.write_bytes(b"\x80\x05numba version" + stamp.encode() + b"overloads")
    return path


@pytest.mark.parametrize("missing", CACHED)
def test_kernel_cache_is_cold_when_a_kernel_modules_index_is_stale_or_a_first_run_needs_it(
    tmp_path, monkeypatch, missing
):
    """Cold: an index of any kernel module whose stamp is another source's, or no index of a module every
    flight compiles. Not cold: a module only some flights use that was never compiled here."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    stamp = compiled.kernel_stamp()
    assert compiled.kernel_cache_cold()
    for name in CACHED:
        if name != missing:
            _index(tmp_path, name, stamp)
    assert compiled.kernel_cache_cold() == (missing in compiled.EVERY_FLIGHT)
    stale = _index(tmp_path, missing, "allocbench-kernels-" + "0" * 64)  # another source's stamp
    assert compiled.kernel_cache_cold()
    stale.unlink()
    _index(tmp_path, missing, stamp)
    assert not compiled.kernel_cache_cold()
    shutil.rmtree(tmp_path)
    assert compiled.kernel_cache_cold()
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "1")
    assert not compiled.kernel_cache_cold()  # nothing is compiled without the JIT


def test_every_flight_modules_are_kernel_modules_with_cached_entry_points():
    assert set(compiled.EVERY_FLIGHT) <= set(CACHED)


def test_helpers_only_modules_have_no_cached_entry_point():
    """HELPERS_ONLY is what the cold check skips: exactly the kernel modules without a cached dispatcher."""
    import importlib

    from numba.core.caching import NullCache
    from numba.core.registry import CPUDispatcher

    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        pytest.skip("no dispatchers without the JIT")
    for name in compiled.KERNEL_MODULES:
        module = importlib.import_module(f"allocbench.{name}")
        cached = [
            v for v in vars(module).values() if isinstance(v, CPUDispatcher) and not isinstance(v._cache, NullCache)
        ]
        assert (name in compiled.HELPERS_ONLY) == (not cached), name
