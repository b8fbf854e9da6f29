"""Fast paths of the closed-loop physics: thin wrappers around the numba kernels in `kernels`.

Importing this module is cheap (numpy only). numba and the kernels are imported on the first call of any
function here (or of `warm_up()`): the first process ever compiles them (~15 s of CPU), later processes
load them from numba's on-disk cache (`cache=True`, in dynamics/__pycache__ or NUMBA_CACHE_DIR), which
is stamped with the hash of every kernel source (KERNEL_MODULES, kernel_stamp): an edit to any of them
recompiles every kernel. Call `warm_up()` before timing anything.

The public dynamics functions dispatch here: plant.rk4_step, plant.eta_from_state, dh.body_wrench and
ComputedTorque.wrench. The numpy implementations stay as the readable references (`*_reference`);
tests/test_compiled.py checks that both agree to 1e-12. If numba cannot be imported the wrappers fall
back to the references (with one warning).

Vehicle parameters are packed once per Vehicle object into one float64 vector (`vehicle_params`, cached
by identity: Vehicle is frozen with read-only arrays), the DH chain once into a (n, 7) table
(`chain_arrays`).
"""

from __future__ import annotations

import math
import operator
import time
import warnings
from functools import lru_cache

import numpy as np

from .layout import N_PARAMS, N_TABLE_COLS

_KERNELS = None  # the kernels module once imported; False if numba is unusable
_CHAIN = None  # chain_arrays() of the vehicle chain
_F64 = np.float64
_EMPTY = np.empty(0)  # "no joint forces wanted"


def kernels():
    """The compiled kernels module (imports numba and compiles / loads the kernels on first call),
    or None if numba is not usable here."""
    global _KERNELS
    if _KERNELS is None:
        try:
            from . import kernels as k
            from . import loop_kernels  # noqa: F401 - the closed-loop step kernels: compiled / loaded with the physics
        except ImportError as exc:  # pragma: no cover - numba is a dependency
            warnings.warn(f"numba unavailable ({exc}); using the numpy reference dynamics", stacklevel=2)
            _KERNELS = False
        else:
            _KERNELS = k
    return _KERNELS or None


def warm_up() -> float:
    """Compile (first run on this machine) or load from numba's cache every kernel and run each once, so
    that nothing is compiled inside a timed loop. Returns the seconds it took (~0 when already warm)."""
    start = time.perf_counter()
    k = kernels()
    if k is not None:
        params = np.zeros(N_PARAMS)
        table, tool = chain_arrays()
        x = np.zeros(13)
        x[3] = 1.0
        six, three = np.zeros(6), np.zeros(3)
        k.dh_inverse_dynamics(table, tool, params, six, six, six, three, np.empty(6), np.empty(6))
        k.forward_dynamics(params, np.eye(3), six, six, three, np.empty(6))
        k.state_derivative(params, x, six, three, np.empty(13))
        k.rk4_step(params, x, six, three, 0.01, 1, np.empty(13))
        k.eta_from_state(x, np.empty(6))
        q = np.zeros(table.shape[0])
        k.dh_chain(table, q, q, q, three, three, np.empty(21), np.empty(table.shape[0]))
        k.computed_torque(
            table, tool, params, three, six, six, six, 0.01, np.zeros(6), six, six, six, six, six, np.empty(6)
        )
    return time.perf_counter() - start


# Every module that compiles numba kernels (package-relative dotted names), and the numba-free modules
# whose functions or constants are compiled into them. numba keys each cached kernel on its own file only;
# dynamics.kernel_options stamps every cache index with kernel_stamp() instead, the hash of all of these
# sources, so an edit to any of them recompiles every kernel (tests/test_kernel_cache.py checks that
# KERNEL_MODULES is exactly the set of modules under src/allocbench that call njit).
KERNEL_MODULES = (
    "dynamics.kernel_math",
    "dynamics.kernels",
    "dynamics.loop_kernels",
    "dynamics.supply_kernels",
    "dynamics.lockstep_kernels",
    "allocators.compiled_tables",
    "allocators.compiled_admm",
    "allocators.compiled_admm_lanes",
    "allocators.compiled_fielded",
    "allocators.compiled_power",
)
KERNEL_INPUTS = ("dynamics.kernel_options", "dynamics.layout", "allocators.layouts")
HELPERS_ONLY = ("dynamics.kernel_math",)  # no cached entry point of its own: no index file to look for


def package_root():
    """The allocbench package directory (absolute: numba keys its cache folders on the absolute path)."""
    import os
    from pathlib import Path

    return Path(os.path.abspath(__file__)).parent.parent


def _source(root, name: str):
    return root.joinpath(*name.split(".")).with_suffix(".py")


def kernel_sources(root=None) -> tuple:
    """The source files of KERNEL_MODULES under the package root `root` (default: this package)."""
    root = package_root() if root is None else root
    return tuple(_source(root, name) for name in KERNEL_MODULES)


@lru_cache(maxsize=8)
def kernel_stamp(root=None) -> str:
    """The cache stamp of every kernel: "allocbench-kernels-" + the sha256 of the sources of
    KERNEL_MODULES and KERNEL_INPUTS (name, length and bytes of each, in that order)."""
    import hashlib

    root = package_root() if root is None else root
    digest = hashlib.sha256()
    for name in KERNEL_MODULES + KERNEL_INPUTS:
        text = _source(root, name).read_bytes()
        digest.update(f"{name}\0{len(text)}\0".encode() + text)
    return "allocbench-kernels-" + digest.hexdigest()


# The kernel modules every closed-loop flight compiles (warm_up and the loop step): a first run compiles them.
EVERY_FLIGHT = ("dynamics.kernels", "dynamics.loop_kernels")


def kernel_cache_cold() -> bool:
    """True when the next flight compiles kernels (~30 s): a module of KERNEL_MODULES with cached entry
    points has numba index files (`<module>.*.nbi`, where numba keeps them: NUMBA_CACHE_DIR, else the
    module's __pycache__ or the user-wide numba cache directory) but none holding the current
    kernel_stamp() (a kernel source changed since they were written), or a module of EVERY_FLIGHT has none
    at all (a first run). A module only some flights use (T200, lockstep, power-optimal, ...) and never
    compiled here is not counted: the notice would otherwise show on every run that never uses it.
    False under NUMBA_DISABLE_JIT (nothing is compiled). Cheap: reads the index files, not numba."""
    import hashlib
    import os
    from pathlib import Path

    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        return False
    root = package_root()
    stamp = kernel_stamp(root).encode()  # a str in numba's pickled index: its utf-8 bytes appear verbatim
    user_dir = os.environ.get("NUMBA_CACHE_DIR")
    xdg = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "numba"
    for name, source in zip(KERNEL_MODULES, kernel_sources(root)):
        if name in HELPERS_ONLY:
            continue
        sub = f"{source.parent.name}_{hashlib.sha1(str(source.parent).encode()).hexdigest()}"
        dirs = [Path(user_dir) / sub] if user_dir else [source.parent / "__pycache__", xdg / sub]
        indexes = [p for d in dirs if d.is_dir() for p in d.glob(f"{source.stem}.*.nbi")]
        if any(stamp in p.read_bytes() for p in indexes):
            continue
        if indexes or name in EVERY_FLIGHT:  # stale (a kernel source changed), or needed and never compiled
            return True
    return False


# ------------------------------------------------------------------------------------- packing


@lru_cache(maxsize=256)
def vehicle_params(vehicle) -> np.ndarray:
    """The vehicle packed for the kernels (layout: dynamics.layout, MASS ... N_PARAMS), cached per object."""
    from .hydro import rigid_body_mass
    from .plant import mass_matrix_inverse

    M_RB, M_A = rigid_body_mass(vehicle), np.asarray(vehicle.added_mass, dtype=float)
    p = np.concatenate(
        (
            [vehicle.mass, vehicle.weight, vehicle.buoyancy],
            vehicle.center_of_gravity,
            vehicle.center_of_buoyancy,
            np.asarray(vehicle.inertia, dtype=float).ravel(),
            M_A.ravel(),
            vehicle.linear_damping,
            vehicle.quadratic_damping,
            mass_matrix_inverse(vehicle).ravel(),
            (0.5 * (M_RB + M_RB.T)).ravel(),
            (0.5 * (M_A + M_A.T)).ravel(),
        )
    ).astype(float)
    assert p.shape == (N_PARAMS,)
    return np.ascontiguousarray(p)


@lru_cache(maxsize=16)
def _chain(table, tool_key, coords) -> tuple[np.ndarray, np.ndarray]:
    from .dh import PRISMATIC, REVOLUTE

    rows = []
    for joint, c in zip(table, coords):
        if joint.kind not in (PRISMATIC, REVOLUTE):
            raise ValueError(f"unknown DH joint kind {joint.kind!r}")
        rows.append(
            [
                0.0 if joint.kind == PRISMATIC else 1.0,
                joint.theta_offset,
                joint.d_offset,
                joint.a,
                math.cos(joint.alpha),
                math.sin(joint.alpha),
                float(c),
            ]
        )
    tool = np.array(tool_key, dtype=float).reshape(3, 3)
    return np.ascontiguousarray(rows, dtype=float).reshape(len(table), N_TABLE_COLS), tool


def chain_arrays(table=None, tool=None, coords=None) -> tuple[np.ndarray, np.ndarray]:
    """(table (n, 7), tool (3, 3)) for the kernels: rows [kind (0 P, 1 R), theta_offset, d_offset, a,
    cos alpha, sin alpha, index into eta of q_i]; defaults: the vehicle chain dh.DH_TABLE, dh.R_6B,
    dh.ETA_INDEX."""
    global _CHAIN
    if table is None and tool is None and coords is None and _CHAIN is not None:
        return _CHAIN
    from . import dh

    default = table is None and tool is None and coords is None
    table = dh.DH_TABLE if table is None else tuple(table)
    tool = dh.R_6B if tool is None else tool
    coords = dh.ETA_INDEX if coords is None else coords
    arrays = _chain(table, tuple(np.asarray(tool, dtype=float).ravel().tolist()), tuple(int(c) for c in coords))
    if default:
        _CHAIN = arrays
    return arrays


def _vec(a, n: int | None = None) -> np.ndarray:
    """A writable C-contiguous float64 copy of `a` (broadcast to (n,) when n is given)."""
    arr = np.asarray(a, dtype=float)
    if n is not None and arr.shape != (n,):
        arr = np.broadcast_to(arr, (n,))
    return np.array(arr, dtype=float, order="C")


# ------------------------------------------------------------------------------------- wrappers


def rk4_step(vehicle, x, tau, current_ned, dt: float, substeps: int = 1) -> np.ndarray:
    """Compiled plant.rk4_step (a new state array)."""
    k = _KERNELS or kernels()
    if k is None:
        from .plant import rk4_step_reference

        return rk4_step_reference(vehicle, x, tau, current_ned, dt, substeps)
    if type(substeps) is not int:
        substeps = operator.index(substeps)  # TypeError for 2.5 (numba would truncate), like range()
    out = np.empty(13)
    try:
        k.rk4_step(vehicle_params(vehicle), x, tau, current_ned, dt, substeps, out)
    except TypeError:  # not float64 C-contiguous writable arrays: convert and retry
        k.rk4_step(vehicle_params(vehicle), _vec(x), _vec(tau), _vec(current_ned), float(dt), substeps, out)
    return out


def eta_from_state(x) -> np.ndarray:
    """Compiled plant.eta_from_state."""
    k = _KERNELS or kernels()
    if k is None:
        from .plant import eta_from_state_reference

        return eta_from_state_reference(x)
    out = np.empty(6)
    try:
        k.eta_from_state(x, out)
    except TypeError:
        k.eta_from_state(_vec(x), out)
    return out


def state_derivative(vehicle, x, tau, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Compiled plant.state_derivative."""
    k = _KERNELS or kernels()
    if k is None:
        from .plant import state_derivative

        return state_derivative(vehicle, x, tau, current_ned)
    out = np.empty(13)
    k.state_derivative(vehicle_params(vehicle), _vec(x), _vec(tau), _vec(current_ned), out)
    return out


def forward_dynamics(vehicle, R, nu, tau, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Compiled plant.forward_dynamics."""
    k = _KERNELS or kernels()
    if k is None:
        from .plant import forward_dynamics

        return forward_dynamics(vehicle, R, nu, tau, current_ned)
    out = np.empty(6)
    R = np.array(R, dtype=float, order="C")
    k.forward_dynamics(vehicle_params(vehicle), R, _vec(nu), _vec(tau), _vec(current_ned), out)
    return out


def inverse_dynamics(vehicle, eta, nu, nu_dot, current_ned=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Compiled DH Newton-Euler inverse dynamics: (body wrench tau_b (6,), joint forces tau_q (6,))."""
    k = _KERNELS or kernels()
    if k is None:
        from .dh import inverse_dynamics

        res = inverse_dynamics(vehicle, eta, nu, nu_dot, current_ned)
        return res.body_wrench, res.joint_forces
    table, tool = chain_arrays()
    tau_b, tau_q = np.empty(6), np.empty(table.shape[0])
    k.dh_inverse_dynamics(
        table, tool, vehicle_params(vehicle), _vec(eta), _vec(nu), _vec(nu_dot), _vec(current_ned), tau_b, tau_q
    )
    return tau_b, tau_q


def chain_recursion(q, q_dot, q_ddot, f_n=(0.0, 0.0, 0.0), n_n=(0.0, 0.0, 0.0), table=None):
    """Compiled dh.forward_recursion + dh.backward_recursion over any DH table (default dh.DH_TABLE):
    (R_0^n (3, 3), w, wd, v, vd (frame-n vectors of the last link), tau_q (n,) of the wrench (f_n, n_n))."""
    k = kernels()
    if k is None:
        raise RuntimeError("numba is not available")
    tab, _ = chain_arrays(table, None, None if table is None else range(len(table)))
    kin, tau_q = np.empty(21), np.empty(tab.shape[0])
    k.dh_chain(tab, _vec(q), _vec(q_dot), _vec(q_ddot), _vec(f_n), _vec(n_n), kin, tau_q)
    return kin[:9].reshape(3, 3), kin[9:12], kin[12:15], kin[15:18], kin[18:21], tau_q


def body_wrench(vehicle, eta, nu, nu_dot, current_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Compiled dh.body_wrench: the DH Newton-Euler body wrench about CO (joint forces skipped)."""
    k = _KERNELS or kernels()
    if k is None:
        from .dh import body_wrench_reference

        return body_wrench_reference(vehicle, eta, nu, nu_dot, current_ned)
    table, tool = _CHAIN or chain_arrays()
    tau_b = np.empty(6)
    params = vehicle_params(vehicle)
    try:
        k.dh_inverse_dynamics(table, tool, params, eta, nu, nu_dot, current_ned, tau_b, _EMPTY)
    except TypeError:
        k.dh_inverse_dynamics(table, tool, params, _vec(eta), _vec(nu), _vec(nu_dot), _vec(current_ned), tau_b, _EMPTY)
    return tau_b


def computed_torque(ctrl, eta, nu, eta_d, eta_d_dot, eta_d_ddot) -> np.ndarray:
    """Compiled ComputedTorque.wrench for controller `ctrl` (advances ctrl.integral in place)."""
    k = _KERNELS or kernels()
    if k is None:
        return ctrl.wrench_reference(eta, nu, eta_d, eta_d_dot, eta_d_ddot)
    table, tool = _CHAIN or chain_arrays()
    tau = np.empty(6)
    params = vehicle_params(ctrl.vehicle)
    try:
        k.computed_torque(
            table,
            tool,
            params,
            ctrl.current_ned,
            ctrl.kp,
            ctrl.kd,
            ctrl.ki,
            ctrl.dt,
            ctrl.integral,
            eta,
            nu,
            eta_d,
            eta_d_dot,
            eta_d_ddot,
            tau,
        )
    except TypeError:
        integral = ctrl.integral
        if not (
            isinstance(integral, np.ndarray)
            and integral.dtype == _F64
            and integral.shape == (6,)
            and integral.flags.c_contiguous
            and integral.flags.writeable
        ):
            ctrl.integral = integral = _vec(integral, 6)  # the kernel updates it in place
        k.computed_torque(
            table,
            tool,
            params,
            _vec(ctrl.current_ned, 3),
            _vec(ctrl.kp, 6),
            _vec(ctrl.kd, 6),
            _vec(ctrl.ki, 6),
            float(ctrl.dt),
            integral,
            _vec(eta),
            _vec(nu),
            _vec(eta_d),
            _vec(eta_d_dot),
            _vec(eta_d_ddot),
            tau,
        )
    return tau
