"""Fielded allocators built on a pseudoinverse: ``px4-sequential``, ``sequential-desaturation-6dof``,
``uuv-thruster-manager``.

``px4-sequential``: PX4's ``ControlAllocationSequentialDesaturation`` as ``ActuatorEffectivenessUUV``
selects it (normalise roll/pitch/yaw on), MC_AIRMODE = 0 (disabled). Source read: PX4-Autopilot
src/lib/control_allocation/control_allocation/ControlAllocationSequentialDesaturation.cpp (commit
37fe2557: ``mixAirmodeDisabled``, ``mixYaw``, ``desaturateActuators``, ``computeDesaturationGain``;
``MINIMUM_YAW_MARGIN`` 0.15 in the .hpp) and ControlAllocationPseudoInverse.cpp (commit a9210cd3:
``updateControlAllocationMatrixScale``, ``normalizeControlAllocationMatrix``); the same algorithm
sits under src/modules/control_allocator/ControlAllocation/ in older releases (commit 1bdcb161).

- Units. Actuator a_i in [-1, 1] gives thrust c_i a_i, c_i = max(f_max,i, |f_min,i|) (PX4's rotor
  thrust coefficient: the thrust at full command); the actuator limits are the thruster's box in
  those units, [f_min / c, f_max / c] (the step's bounds / c when given). The effectiveness is
  B = K diag(c), rows in PX4's axis order (roll, pitch, yaw, thrust X, Y, Z = K, M, N, X, Y, Z of
  the body wrench, both FRD: thrust Z > 0 pushes down).
- Mix. P = pinv(B) (plain Moore-Penrose, H is not used); scales s: roll = pitch =
  max over roll, pitch of sqrt(|P_j|^2 / (n_j / 2)) (n_j = entries above 1e-3), yaw = max_i P_i,yaw,
  thrust X, Y, Z = mean |P_ij| over the entries above FLT_EPSILON (Z first; an axis without any
  takes Z's scale, 1 without Z); each column is divided by its scale when the scale exceeds
  FLT_EPSILON (X, Y, Z together, on X's), then entries below 1e-3 are set to 0: the normalised mix N.
- Setpoint. The body wrench tau becomes PX4's normalised setpoint u_j = s_j tau_j (s_j = 1 where a
  column was not divided), so that N u = P tau: the unsaturated answer is the pseudoinverse's.
  Trims are 0; u is not clamped (the controller's saturation is not the allocator's).
- Algorithm (airmode disabled). a = N_roll u_roll + N_pitch u_pitch + N_X u_X + N_Y u_Y + N_Z u_Z;
  desaturate along N_Z, increase only; along N_roll; along N_pitch; then a += N_yaw u_yaw,
  desaturate along N_yaw with the upper limits raised by 0.15 (a_max - a_min); along N_Z again,
  increase only; clip into [a_min, a_max]; f = c a (clipped into the box, for the rounding of
  c (f / c)). Desaturating along d: gain k = k_min + k_max over
  the actuators outside their limits with |d_i| >= 0.2 (k_i = (limit_i - a_i) / d_i, k_min <= 0 <=
  k_max); increase only: stop if k < 0; a += k d, then a += (k' / 2) d with k' recomputed. There is
  no desaturation along thrust X or Y: a saturated surge or sway is only clipped. The final clip is
  ControlAllocator's ``clipActuatorSetpoint`` after ``allocate()``. Not modelled: in between,
  ``ActuatorEffectivenessUUV::updateSetpoint`` marks the motors with |a| < 0.02 as stopped
  (``stopMaskedMotorsWithZeroThrust``), which ControlAllocator then sends the disarmed value.
- Arithmetic in float64 (PX4: float32; last-digit differences).

``sequential-desaturation-6dof``: this project's generalisation of the same idea to six axes (not
PX4's): with T the H-weighted pseudoinverse, f = sum over j != yaw of T_j tau_j, desaturate along T_Z,
T_X, T_Y, T_roll, T_pitch; then add T_N tau_N, desaturate along T_N, then along T_Z, T_X, T_Y again;
gain as above with every thruster whose |d_i| >= FLT_EPSILON, in newtons, against the box itself
(no yaw headroom, no increase-only rule), then clipped.

``uuv-thruster-manager``: UUV Simulator's thruster manager (uuvsimulator/uuv_simulator,
uuv_control/uuv_thruster_manager/src/uuv_thrusters/thruster_manager.py, commit fb9228db:
``update_tam``, ``compute_thruster_forces``; every release 0.5.1-0.6.13 does the same): the TAM K
with entries below 1e-3 set to 0, T = numpy.linalg.pinv(K) (unweighted), f_i = T_i tau clipped to
+-max_thrust_i, each thruster on its own. max_thrust is the manager's one symmetric limit; here
max_thrust_i = min(|f_min,i|, f_max,i), the largest thrust the thruster gives both ways (45 N on the
bundled Heavy, 2000 N on RexROV, whose box is its manager's max_thrust). The thruster then clamps to
its own box (a no-op: the symmetric limit lies inside it), or to the step's bounds when given.

All report status ``solved``, iterations None, have no options and no warm start; ``tolerance``
must be a preset and has no effect.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from . import lanes
from ._common import preset_only
from .base import Allocation, AllocationProblem, AllocatorSpec, StepBounds, new_allocation
from .fielded import _CompiledMixer
from .pseudoinverse import PseudoinverseAllocator, weighted_pseudoinverse
from .registry import register

__all__ = [
    "PX4SequentialAllocator",
    "SequentialDesaturation6DOFAllocator",
    "UUVThrusterManagerAllocator",
    "desaturation_gain",
    "px4_mix",
]

FLT_EPSILON = 1.1920929e-07
PX4_WEAK = 0.2  # computeDesaturationGain: actuators with |d_i| < 0.2 do not take part
PX4_YAW_MARGIN = 0.15  # MINIMUM_YAW_MARGIN
ROLL, PITCH, YAW, X, Y, Z = 3, 4, 5, 0, 1, 2  # PX4's axes as rows of tau (X, Y, Z, K, M, N)


def px4_mix(K: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PX4's normalised mix N (n, 6; columns in tau's order X, Y, Z, K, M, N) of the effectiveness
    K diag(c), and the scales s (6, tau's order) with N = pinv(K diag(c)) / s, small entries zeroed."""
    P = np.linalg.pinv(np.asarray(K, dtype=float) * c)
    s = np.ones(6)
    rp = []
    for j in (ROLL, PITCH):
        count = int(np.sum(np.abs(P[:, j]) > 1e-3))
        rp.append(np.sqrt(float(P[:, j] @ P[:, j]) / (count / 2.0)) if count > 0 else 1.0)
    s[ROLL] = s[PITCH] = max(rp)
    s[YAW] = float(P[:, YAW].max())
    s[Z] = 1.0
    for j in (Z, Y, X):
        col = np.abs(P[:, j])
        count = int(np.sum(col > FLT_EPSILON))
        s[j] = float(col.sum()) / count if count > 0 else s[Z]
    used = np.ones(6)
    if s[ROLL] > FLT_EPSILON:
        used[ROLL], used[PITCH] = s[ROLL], s[PITCH]
    if s[YAW] > FLT_EPSILON:
        used[YAW] = s[YAW]
    if s[X] > FLT_EPSILON:
        used[X], used[Y], used[Z] = s[X], s[Y], s[Z]
    N = P / used
    N[np.abs(N) < 1e-3] = 0.0
    return N, used


def desaturation_gain(f: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, weak: float = FLT_EPSILON) -> float:
    """PX4's computeDesaturationGain: k_min + k_max over the thrusters outside [lo, hi] whose |d_i| >= weak
    (PX4 today: PX4_WEAK; the 6-DOF generalisation, as PX4's older releases: FLT_EPSILON)."""
    k_min = k_max = 0.0
    for i in range(f.shape[0]):
        if abs(d[i]) < weak:  # this thruster cannot help
            continue
        for bound, out in ((lo[i], f[i] < lo[i]), (hi[i], f[i] > hi[i])):
            if out:
                k = (bound - f[i]) / d[i]
                k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def desaturate(
    a: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, weak: float = FLT_EPSILON, increase_only: bool = False
) -> None:
    """PX4's desaturateActuators (in place): a += k d, then a += (k' / 2) d; none if increase_only and k < 0."""
    k = desaturation_gain(a, d, lo, hi, weak)
    if increase_only and k < 0.0:
        return
    a += k * d
    a += (0.5 * desaturation_gain(a, d, lo, hi, weak)) * d


class PX4SequentialAllocator(_CompiledMixer):
    """``px4-sequential``: PX4's sequential desaturation, airmode disabled (module docstring)."""

    name: ClassVar[str] = "px4-sequential"
    lane_kind: ClassVar[int] = lanes.PX4_SEQUENTIAL

    def __init__(self, problem: AllocationProblem, tolerance: str | float = "default") -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        self._options = {"tolerance": tolerance}
        lo, hi = np.array(problem.f_min), np.array(problem.f_max)
        self.c = np.maximum(hi, np.abs(lo))
        self.mix, self.scale = px4_mix(problem.K, self.c)
        self._f_lo, self._f_hi = lo, hi
        self._lo, self._hi = lo / self.c, hi / self.c
        scales = np.tile(self.scale, (problem.n, 1))
        self._use_kernel("px4_sequential", np.column_stack([self.mix, self._lo, self._hi, self.c, scales, lo, hi]))

    def reset(self) -> None:
        pass

    def actuators(self, tau: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The actuator setpoint a (clipped into [lo, hi]) for the body wrench tau."""
        N, u = self.mix, self.scale * np.asarray(tau, dtype=float)
        a = N[:, ROLL] * u[ROLL] + N[:, PITCH] * u[PITCH] + N[:, X] * u[X] + N[:, Y] * u[Y] + N[:, Z] * u[Z]
        desaturate(a, N[:, Z], lo, hi, PX4_WEAK, increase_only=True)
        desaturate(a, N[:, ROLL], lo, hi, PX4_WEAK)
        desaturate(a, N[:, PITCH], lo, hi, PX4_WEAK)
        a += N[:, YAW] * u[YAW]  # mixYaw
        desaturate(a, N[:, YAW], lo, hi + (hi - lo) * PX4_YAW_MARGIN, PX4_WEAK)
        desaturate(a, N[:, Z], lo, hi, PX4_WEAK, increase_only=True)
        return np.clip(a, lo, hi)

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is None and (f_box := self._solve_box(tau)) is not None:
            return new_allocation(f_box, None, "solved")
        f_lo, f_hi = (self._f_lo, self._f_hi) if bounds is None else (bounds.lo, bounds.hi)
        f = self.actuators(tau, f_lo / self.c, f_hi / self.c) * self.c
        return new_allocation(np.clip(f, f_lo, f_hi, out=f), None, "solved")  # c (f / c) may miss f by an ulp


class SequentialDesaturation6DOFAllocator(_CompiledMixer):
    """``sequential-desaturation-6dof``: the six-axis generalisation (module docstring), not PX4's."""

    name: ClassVar[str] = "sequential-desaturation-6dof"
    lane_kind: ClassVar[int] = lanes.SEQUENTIAL_6DOF
    ORDER_BEFORE_YAW = (Z, X, Y, ROLL, PITCH)
    ORDER_AFTER_YAW = (YAW, Z, X, Y)

    def __init__(self, problem: AllocationProblem, tolerance: str | float = "default") -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        self._options = {"tolerance": tolerance}
        self.T = weighted_pseudoinverse(problem.K, problem.H)
        self._lo, self._hi = np.array(problem.f_min), np.array(problem.f_max)
        self._use_kernel("sequential_6dof", np.column_stack([self.T, self._lo, self._hi]))

    def reset(self) -> None:
        pass

    @staticmethod
    def _desaturate(f: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        desaturate(f, d, lo, hi)

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is None and (f_box := self._solve_box(tau)) is not None:
            return new_allocation(f_box, None, "solved")
        tau = np.asarray(tau, dtype=float)
        lo, hi = (self._lo, self._hi) if bounds is None else (bounds.lo, bounds.hi)
        T = self.T
        f = T[:, :5] @ tau[:5]
        for j in self.ORDER_BEFORE_YAW:
            self._desaturate(f, T[:, j], lo, hi)
        f += T[:, 5] * tau[5]
        for j in self.ORDER_AFTER_YAW:
            self._desaturate(f, T[:, j], lo, hi)
        np.clip(f, lo, hi, out=f)
        return new_allocation(f, None, "solved")


class UUVThrusterManagerAllocator(PseudoinverseAllocator):
    """``uuv-thruster-manager``: f = clip(pinv(K') tau, -max_thrust, max_thrust) per thruster, K' = K
    with entries below 1e-3 zeroed, max_thrust = min(|f_min|, f_max) (module docstring)."""

    name: ClassVar[str] = "uuv-thruster-manager"

    def __init__(self, problem: AllocationProblem, tolerance: str | float = "default") -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        K = np.array(problem.K, dtype=float)
        K[np.abs(K) < 1e-3] = 0.0
        self.T = np.ascontiguousarray(np.linalg.pinv(K))
        self.max_thrust = np.minimum(np.abs(problem.f_min), problem.f_max)
        self._lo, self._hi = -self.max_thrust, self.max_thrust.copy()
        self._n = problem.n
        self._options = {"tolerance": tolerance}
        self._kernel_data = np.ascontiguousarray(np.column_stack([self.T, self._lo, self._hi]))
        self._set_kernels("pinv_clip", "pinv_clip_batch")

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        """The manager's clip to +-max_thrust, then the step's bounds when given."""
        result = super().solve(tau)
        if bounds is not None:
            np.clip(result.thrust, bounds.lo, bounds.hi, out=result.thrust)
        return result


register(
    AllocatorSpec(
        name="px4-sequential",
        family="fielded",
        factory=PX4SequentialAllocator,
        description="PX4 sequential desaturation (airmode disabled): normalised pseudoinverse mix, "
        "desaturated along thrust Z (only one way), roll, pitch, then yaw with 15 % headroom",
    )
)
register(
    AllocatorSpec(
        name="sequential-desaturation-6dof",
        family="fielded",
        factory=SequentialDesaturation6DOFAllocator,
        description="PX4-style sequential desaturation generalised to all six axes (not PX4's): "
        "Z, X, Y, roll, pitch, then yaw, then Z, X, Y",
    )
)
register(
    AllocatorSpec(
        name="uuv-thruster-manager",
        family="fielded",
        factory=UUVThrusterManagerAllocator,
        description="UUV Simulator thruster manager: pseudoinverse, each thruster clipped to one "
        "symmetric limit min(|f_min|, f_max)",
    )
)
