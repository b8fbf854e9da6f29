"""The lane interface: what lets `sim.lockstep.simulate_many` step many flights of one allocator in
compiled code, each flight (lane) with its own warm-start state.

An allocator opts in with two methods (the compiled built-ins pinv, pinv-scaled, pinv-redistributed,
wls, admm, admm-box and the fielded mixers ardusub, ardusub-vectored, px4-sequential,
sequential-desaturation-6dof and uuv-thruster-manager (on pinv's kernel) have them; anything else is
flown one solve() call per lane and step by the same lockstep driver):

    lane_spec() -> LaneSpec | None
        kind (which compiled kernel of allocators.compiled_tables / compiled_admm), its constant
        table, and the workspace `ws` in the cold state with the warm-start state at ws[state:];
        None when this instance has no compiled kernel (numba off, more than 8 thrusters).
    solve_lanes(taus, bounds, state) -> (F (N, n), iterations (N,), status (N,))
        one demand per lane, lane i continuing from its own workspace state[i] (updated in place;
        `lane_states(N)` makes N fresh ones). bounds must be None (the problem's box): per-step
        bounds are not part of the compiled lanes (sim.lockstep flies a batch with them by per-flight
        calls). The built-ins inherit it (SolveLanes).

A lane's answer is the allocator's own kernel called on the lane's own workspace, so lane i after k
calls is bit-identical to a fresh allocator after k solve() calls on the same demands.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

# kernel kinds (dynamics.lockstep_kernels dispatches on them)
PINV, PINV_SCALED, PINV_REDISTRIBUTED, WLS, ADMM, ADMM_BOX, ARDUSUB, SEQUENTIAL_6DOF, PX4_SEQUENTIAL = range(9)
KIND_NAMES = (
    "pinv_clip",
    "pinv_scaled",
    "pinv_redistributed",
    "wls",
    "admm_paper",
    "admm_box",
    "ardusub_mix",
    "sequential_6dof",
    "px4_sequential",
)


class LaneSpec(NamedTuple):
    """One allocator instance as data for the compiled lockstep driver."""

    kind: int  # PINV .. ADMM_BOX
    table: np.ndarray  # (m, r, c) float64; the pinv family's matrix M is table[0]
    ws: np.ndarray  # (w,) workspace in the cold state (a lane takes a copy)
    state: int  # ws[state:] is the warm-start state (== len(ws): none)
    warm: bool  # keep the state between calls (False: ws[state:] reset to cold before every call)
    iterations: bool  # the kernel's count is an iteration count (False: recorded as None, like solve())
    signed: bool  # a negative count means the iteration cap was hit (status max_iterations)


def closed_form_spec(alloc: Any, kind: int) -> LaneSpec | None:
    """pinv, pinv-scaled, uuv-thruster-manager and the mixers px4-sequential, sequential-desaturation-6dof:
    kernel(M, tau, out), no state, iterations None."""
    if getattr(alloc, "_kernel", None) is None:
        return None
    M = np.ascontiguousarray(alloc._kernel_data, dtype=float)
    return LaneSpec(kind, M[None].copy(), np.zeros(1), 1, True, False, False)


def redistributed_spec(alloc: Any) -> LaneSpec | None:
    """pinv-redistributed: kernel(table, ws, tau, out), scratch only, count = re-solves (always solved)."""
    if getattr(alloc, "_kernel", None) is None:
        return None
    ws = np.array(alloc._ws, dtype=float)
    return LaneSpec(PINV_REDISTRIBUTED, np.ascontiguousarray(alloc._table), ws, ws.shape[0], True, True, False)


def table_kernel_spec(alloc: Any, kind: int) -> LaneSpec | None:
    """wls / admm-box (TableKernelSolve): kernel(table, ws, tau, out), warm start at ws[_ws_state:]."""
    if getattr(alloc, "_kernel", None) is None:
        return None
    table = np.ascontiguousarray(alloc._kernel_table, dtype=float)
    return LaneSpec(kind, table, alloc._cold_ws(), int(alloc._ws_state), bool(alloc.warm_start), True, True)


def admm_spec(alloc: Any) -> LaneSpec | None:
    """admm: kernel(ws, tau, out) (the table is a placeholder), warm start at ws[_ws_state:]."""
    if getattr(alloc, "_kernel", None) is None:
        return None
    return LaneSpec(
        ADMM, np.zeros((1, 1, 1)), alloc._cold_ws(), int(alloc._ws_state), bool(alloc.warm_start), True, True
    )


def lane_states(alloc: Any, N: int) -> list[np.ndarray]:
    """N fresh lane workspaces (cold copies of the allocator's lane_spec().ws)."""
    spec = alloc.lane_spec()
    if spec is None:
        raise ValueError(f"allocator {alloc.name!r} has no compiled lanes here (numba off or too many thrusters)")
    return [spec.ws.copy() for _ in range(N)]


def solve_lanes(
    alloc: Any, taus: np.ndarray, bounds: Any, state: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One demand per lane (taus (N, 6)), lane i on its own workspace state[i] (advanced in place):
    thrust (N, n), iterations (N,; -1 = None) and status (N,) as solve() would give them."""
    from ..dynamics.lockstep_kernels import solve_lanes_kernel

    if bounds is not None:
        raise ValueError("solve_lanes: per-step bounds are not supported by the lanes (pass None: the box)")
    spec = alloc.lane_spec()
    if spec is None:
        raise ValueError(f"allocator {alloc.name!r} has no compiled lanes here (numba off or too many thrusters)")
    taus = np.ascontiguousarray(taus, dtype=float).reshape(-1, 6)
    if len(state) != taus.shape[0]:
        raise ValueError(f"solve_lanes: {taus.shape[0]} demands but {len(state)} lane states")
    N, n = taus.shape[0], alloc.problem.n
    F = np.empty((N, n))
    its = np.empty(N, dtype=np.int64)
    cold = spec.ws
    for i in range(N):
        its[i] = solve_lanes_kernel(spec.kind, spec.table, state[i], cold, spec.state, spec.warm, taus[i], F[i])
    status = np.where(spec.signed & (its <= 0), "max_iterations", "solved")
    counts = np.abs(its) if spec.iterations else np.full(N, -1, dtype=np.int64)
    return F, counts, status


class SolveLanes:
    """Mixin of the allocators with a lane_spec(): their solve_lanes method (the function above)."""

    def solve_lanes(self, taus: np.ndarray, bounds: Any, state: list[np.ndarray]) -> tuple[np.ndarray, ...]:
        """One demand per lane, each on its own workspace state[i] (allocators.lanes.solve_lanes)."""
        return solve_lanes(self, taus, bounds, state)


__all__ = ["LaneSpec", "KIND_NAMES", "SolveLanes", "lane_states", "solve_lanes"]
