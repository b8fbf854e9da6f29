"""The one registry of allocators: built-in families, `module.path:Class` and entry points.

Family modules call `register(AllocatorSpec(...))` at import. They are imported lazily the
first time the registry is consulted, so `import allocbench` stays cheap. A plug-in named
`module.path:Class` (docs/plugins.md) is imported only when it is built or checked
(`plugin_problems`); `plugin_modules` names the modules that flying a list of names imports.
"""

from __future__ import annotations

import importlib
import importlib.metadata as metadata
import inspect
import os
import sys
from functools import cache
from typing import Any

from .base import TOLERANCE_PRESETS, AllocationProblem, Allocator, AllocatorError, AllocatorSpec

ENTRY_POINT_GROUP = "allocbench.allocators"
FAMILY_MODULES = (
    "pseudoinverse",
    "admm",
    "admm_box",
    "active_set",
    "native",
    "qpsolvers_backend",
    "fielded",
    "fielded_pinv",
    "power",
)

_SPECS: dict[str, AllocatorSpec] = {}
_loaded = False


def register(spec: AllocatorSpec) -> AllocatorSpec:
    if spec.name in _SPECS and _SPECS[spec.name].factory is not spec.factory:
        raise AllocatorError(f"allocator name {spec.name!r} registered twice")
    _SPECS[spec.name] = spec
    return spec


def _load_families() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in FAMILY_MODULES:
        try:
            importlib.import_module(f"{__package__}.{module}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__package__}.{module}":
                raise


FAMILY_ORDER = ("pseudoinverse", "active-set", "admm", "native", "qpsolvers", "fielded", "power")


def specs() -> dict[str, AllocatorSpec]:
    """Every registered built-in allocator, available or not, by name (families in FAMILY_ORDER)."""
    _load_families()
    rank = {f: i for i, f in enumerate(FAMILY_ORDER)}
    ordered = sorted(_SPECS.values(), key=lambda s: rank.get(s.family, len(rank)))
    return {s.name: s for s in ordered}


@cache
def backend_version(distribution: str | None) -> str | None:
    if distribution is None:
        return None
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def availability(spec: AllocatorSpec) -> tuple[bool, str]:
    """(usable here, reason when not)."""
    if spec.backend is None:
        return True, ""
    if backend_version(spec.backend) is None:
        return False, f"package {spec.backend!r} is not installed"
    probe = spec.extra.get("probe")
    if probe is not None:
        try:
            probe()
        except Exception as exc:  # a broken install is "unavailable", not a crash
            return False, f"{spec.backend} does not import: {exc}"
    return True, ""


def available_allocators() -> list[str]:
    """Names of the built-in allocators usable on this machine, in registry order."""
    return [name for name, spec in specs().items() if availability(spec)[0]]


def frame_mismatches(problem: AllocationProblem) -> list[tuple[str, str]]:
    """(name, why) of each available built-in mixer registered with extra["fits"] (a check that returns
    why its frame does not match, "" when it does) whose frame is not the problem's vehicle's."""
    checks = [(name, specs()[name].extra["fits"]) for name in available_allocators() if "fits" in specs()[name].extra]
    return [(name, why) for name, fits in checks if (why := fits(problem))]


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def reconfigures(allocator: str | Any) -> bool:
    """Does the allocator take a known fault into account? False for a built-in registered with
    extra["reconfigures"] = False: a firmware mixer without fault reconfiguration, always flown on
    the intact vehicle (the plant still applies the fault)."""
    spec = specs().get(allocator) if isinstance(allocator, str) else None
    return spec is None or bool(spec.extra.get("reconfigures", True))


def allocator_name(allocator: str | Any) -> str:
    """The name of an allocator given by name or as a class: `module:QualName` for a class, the name
    a scenario would give it."""
    return allocator if isinstance(allocator, str) else f"{allocator.__module__}:{allocator.__qualname__}"


def is_plugin(name: str) -> bool:
    """Is `name` a `module.path:Class` plug-in (not a built-in, not a `qpsolvers:` solver)?"""
    return ":" in name and not name.startswith("qpsolvers:") and name not in specs()


def plugin_modules(names) -> list[str]:
    """The modules that building these allocators imports (each once, in order)."""
    return list(dict.fromkeys(n.partition(":")[0] for n in names if is_plugin(n)))


def import_plugin_module(module_name: str) -> Any:
    """Import a plug-in's module from sys.path or, after it, the working folder (docs/plugins.md): the
    `allocbench` script's sys.path has its own folder first, not the one it is run from. Appended, not
    prepended, so a file in the working folder never shadows an installed package. Workers resolve
    names the same way, in their own working folder (the one they were started in)."""
    here = os.getcwd()
    if not any(os.path.abspath(p or os.curdir) == here for p in sys.path):
        sys.path.append(here)
        importlib.invalidate_caches()
    return importlib.import_module(module_name)


def resolve(name: str | Any) -> tuple[Any, AllocatorSpec | None]:
    """The factory (class or callable) for `name`, and its spec if it is a built-in. A class (or
    any callable) given instead of a name is its own factory."""
    if not isinstance(name, str):
        return name, None
    registry = specs()
    if name in registry:
        spec = registry[name]
        ok, why = availability(spec)
        if not ok:
            raise AllocatorError(f"allocator {name!r} is not available here: {why}")
        return spec.factory, spec
    plugins = _entry_points()
    if name in plugins:
        return plugins[name].load(), None
    if ":" in name and not name.startswith("qpsolvers:"):
        module_name, _, attr = name.partition(":")
        try:
            module = import_plugin_module(module_name)
            return getattr(module, attr), None
        except (ImportError, AttributeError) as exc:
            raise AllocatorError(f"cannot load allocator {name!r}: {exc}") from exc
    known = ", ".join(available_allocators() + sorted(plugins))
    raise AllocatorError(f"unknown allocator {name!r}; available: {known}")


def _accepted_options(factory: Any, spec: AllocatorSpec | None) -> set[str] | None:
    """Option names the factory takes, or None if it takes any (**kwargs)."""
    if spec is not None:
        return set(spec.options)
    target = factory.__init__ if inspect.isclass(factory) else factory
    params = list(inspect.signature(target).parameters.values())
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    return {p.name for p in params if p.name not in ("self", "problem")}


def _option_problem(name: str, accepted: set[str] | None, options) -> str | None:
    """Why `options` do not fit a factory taking `accepted` (None: any), or None."""
    if accepted is None:
        return None
    unknown = sorted(set(options) - accepted - {"tolerance"})
    if not unknown:
        return None
    valid = ", ".join(sorted(accepted - {"tolerance"})) or "none"
    return f"allocator {name!r}: unknown option(s) {', '.join(unknown)}; valid options: {valid}"


def plugin_problems(name: str, options: dict) -> list[str]:
    """Import plug-in `name` and check it can be built: module importable, class found, `options`
    accepted by its constructor's signature. [] when it can."""
    try:
        factory, spec = resolve(name)
    except AllocatorError as exc:
        return [str(exc)]
    except Exception as exc:  # the module raised while importing
        return [f"cannot load allocator {name!r}: {type(exc).__name__}: {exc}"]
    try:
        accepted = _accepted_options(factory, spec)
    except (TypeError, ValueError) as exc:  # not callable, or no readable signature
        return [f"allocator {name!r}: {factory!r} cannot be called as a constructor: {exc}"]
    why = _option_problem(name, accepted, options)
    return [why] if why else []


def make_allocator(
    name: str | Any, problem: AllocationProblem, tolerance: str | float = "default", **options: Any
) -> Allocator:
    """Build allocator `name` (a registry name, `module.path:Class`, or an allocator class itself)
    for `problem` with a tolerance preset and its own options.

    `tolerance` is a preset name (default | low | mid | high); allocators with a native numeric
    tolerance (e.g. the paper's ADMM step tolerance) also accept a number.
    """
    if isinstance(tolerance, str) and tolerance not in TOLERANCE_PRESETS:
        raise AllocatorError(f"unknown tolerance preset {tolerance!r}; expected one of {', '.join(TOLERANCE_PRESETS)}")
    factory, spec = resolve(name)
    accepted = _accepted_options(factory, spec)
    why = _option_problem(allocator_name(name), accepted, options)
    if why:
        raise AllocatorError(why)
    if spec is not None or accepted is None or "tolerance" in accepted:
        options["tolerance"] = tolerance
    return factory(problem, **options)
