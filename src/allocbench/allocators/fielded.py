"""The ArduSub mixers ``ardusub`` and ``ardusub-vectored`` (the pseudoinverse-based fielded allocators
``px4-sequential``, ``sequential-desaturation-6dof`` and ``uuv-thruster-manager`` are in
allocators.fielded_pinv).

The mixer of ArduPilot's AP_Motors6DOF (libraries/AP_Motors/AP_Motors6DOF.cpp), frames VECTORED_6DOF
(BlueROV2 Heavy, 8 motors, ``output_armed_stabilizing_vectored_6dof``) and VECTORED (BlueROV2, 6
motors, ``output_armed_stabilizing_vectored``). The factor tables are data: ``data/ardusub/frames.toml``.

- Motor mapping. Firmware motor m with factors a_m = (roll, pitch, yaw, throttle, forward,
  lateral) expects, per unit of positive output, a wrench whose signs on the axes
  (K, M, N, -Z, X, Y) (throttle = up = -Z in NED) are sign(a_m) wherever a_m != 0. Scenario
  thruster i is matched to motor m when sign(K[:, i]) on those axes equals sign(a_m)
  (reverse r_m = +1) or -sign(a_m) (r_m = -1, the firmware's MOT_n_DIRECTION); entries of K
  below 1e-9 of the column's largest count as 0. Every thruster must match exactly one motor
  and every motor exactly one thruster, otherwise AllocatorError.
- Inputs. The six commands are u_j = tau_j / g_j with tau_j the demand on axis j and g_j the
  wrench on axis j that the command u_j = +1 (for tau_j > 0) or u_j = -1 (for tau_j < 0)
  produces through this mixer and this thrust map. That is the mixer's own gain: a demand the
  vehicle reaches at full command maps to exactly full command, a smaller one in proportion,
  with f_max on the pushing side and |f_min| on the pulling side as the vehicle really has. An
  axis the frame does not actuate (g_j = 0, e.g. pitch on VECTORED) gets u_j = 0. Throttle is
  clamped to [-1, 1] as in the firmware (throttle_thrust_max = 1); the other inputs are not.
- Mixing, VECTORED_6DOF: rpt_m = a_roll u_roll + a_pitch u_pitch + a_thr u_thr (vertical
  group), yfl_m = a_yaw u_yaw + a_fwd u_fwd + a_lat u_lat (horizontal group); each group is
  divided by its own max(1, max_m |out_m|); t_m = clamp(r_m (rpt_m + yfl_m), -1, 1).
  VECTORED: t_m = clamp(r_m (rpy_m + lin_m), -1, 1) without normalisation, the forward input
  of the motors with coupling direction c_m != 0 limited to +-max(0, 1 - k |u_thr|) when
  sign(u_fwd) = sign(c_m) (MOT_FV_CPLNG_K = k, firmware default 1.0, option ``fv_coupling``).
- Output. ``output_to_motors`` sends ``calc_thrust_to_pwm(_thrust_rpyt_out)`` of the linear t:
  PWM = int16(1500 + t range), range = MOT_PWM_MAX - 1500 for t > 0, 1500 - MOT_PWM_MIN otherwise
  (400 us each at the defaults 1100 / 1900), the float32 sum converted to int16_t, i.e. truncated
  toward zero: t = 0.3137 gives 1625.48 -> 1625, t = -0.3137 gives 1374.52 -> 1374 (the
  truncation of a PWM above 0 is its floor, for either sign of t). Read at ArduPilot commit adc9ca3c
  (ArduSub 3.x: ``constrain_int16(1500 + thrust_in * 400, ...)``, the same integer) and in the
  4.x form with the per-side range. With ideal thrusters f = t f_max for t > 0, t |f_min| for t < 0.
- ``thrust_expo`` (MOT_THST_EXPO) is a what-if, not the firmware: no upstream ArduSub sends the
  thrust curve on the 6-DOF output path (``output_to_motors`` uses the linear thrust; the curve of
  AP_MotorsMulticopter::apply_thrust_curve_and_volt_scaling is not called there). The default 0 is
  the firmware. With e != 0 the actuator output is x = ((e - 1) + sqrt((1 - e)^2 + 4 e |t|)) / (2 e),
  clamped to [0, 1], sign of t kept (lift_max = 1, no battery scaling), and f, PWM use x for t.
- Thruster loss. The firmware has no fault reconfiguration: a dead motor keeps its row of the
  mix. So the simulator builds these mixers on the intact vehicle even for a fault the scenario
  declares known (registered with extra["reconfigures"] = False): the mixer commands all its
  motors, the plant delivers nothing from the dead one (a stuck one gives its stuck thrust), and
  no offset wrench is subtracted from the demand.
- What it does not know: the table is the ideal decoupled mixer, the scenario's moment arms enter
  only through the signs and the per-axis gains. On the bundled Heavy the horizontal thrusters sit
  8.5 cm below the centre, so 50 N of surge also pitches by 4.25 Nm that the mixer never cancels;
  with the computed-torque controller (natural frequency 1 rad/s) `ardusub` diverges on
  scenarios/bluerov2_heavy_circle.toml (pitch 85 deg at t = 2.96 s). With those thrusters moved
  to z = 0 it completes the circle at 0.032 m position RMSE.

A run without an allocator list flies each mixer only where its frame matches the vehicle
(extra["fits"]: the reason it does not, "" when it does); the CLI says which were left out and why.

Both report status ``solved``, iterations None, have no warm start; ``tolerance`` must be a preset
and has no effect.

Per-step bounds (base.StepBounds: battery sag, rate limits, the T200 at the bus voltage): the mixer
knows only its normalised range [-1, 1] (its gains are the box's); the step's bounds clamp each
motor's thrust at the end, as the firmware's last constrain of every motor output, the mixing
itself is unchanged. On a problem with T200 thrusters (``thruster_models``) the answer also carries
the integer ESC command above, not clamped by the step (the ESC gets the command; the thruster
delivers what the bus allows); on ideal thrusters ``pwm`` is None.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from functools import cache, partial
from importlib.resources import files
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from . import lanes
from ._common import compiled_kernels, preset_only
from .base import Allocation, AllocationProblem, AllocatorError, AllocatorSpec, StepBounds, new_allocation
from .registry import register

__all__ = [
    "ArduSubAllocator",
    "ArduSubVectoredAllocator",
    "ardusub_frame",
    "calc_thrust_to_pwm",
    "frame_problem",
    "match_motors",
]

AXES = ("roll", "pitch", "yaw", "throttle", "forward", "lateral")
# row of tau (X, Y, Z, K, M, N) and sign for each firmware axis: throttle is up = -Z
_AXIS_ROW = np.array([3, 4, 5, 2, 0, 1])
_AXIS_SIGN = np.array([1.0, 1.0, 1.0, -1.0, 1.0, 1.0])


@cache
def ardusub_frame(frame: str) -> dict[str, Any]:
    """The frame's table from data/ardusub/frames.toml: factors (motors, 6) in AXES order, and
    for VECTORED the forward coupling direction per motor."""
    data = tomllib.loads(files("allocbench").joinpath("data/ardusub/frames.toml").read_text())
    table = data[frame]
    factors = np.array(table["factors"], dtype=float)
    factors.setflags(write=False)
    return {
        "factors": factors,
        "coupling": np.array(table.get("forward_coupling_direction", np.zeros(len(factors))), dtype=float),
    }


def match_motors(
    name: str, frame: str, K: np.ndarray, factors: np.ndarray, names: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """(motor index of each thruster, reverse +-1 of each thruster) by the sign rule above."""
    n, motors = K.shape[1], factors.shape[0]
    if n != motors:
        raise AllocatorError(f"{name}: the {frame} frame has {motors} motors; this vehicle has {n} thrusters")
    axis_wrench = _AXIS_SIGN[:, None] * K[_AXIS_ROW]  # (6 axes, n)
    scale = np.abs(axis_wrench).max(axis=0)
    signs = np.sign(np.where(np.abs(axis_wrench) > 1e-9 * scale, axis_wrench, 0.0))
    motor_of, reverse = np.full(n, -1), np.zeros(n)
    for i in range(n):
        hits = []
        for m in range(motors):
            used = factors[m] != 0
            a = np.sign(factors[m, used])
            for r in (1.0, -1.0):
                if np.array_equal(signs[used, i], r * a):
                    hits.append((m, r))
        if len(hits) != 1:
            what = "no" if not hits else "more than one"
            raise AllocatorError(
                f"{name}: thruster {names[i]} matches {what} {frame} motor "
                "(its K column signs on roll, pitch, yaw, up, forward, lateral are "
                f"{signs[:, i].astype(int).tolist()})"
            )
        motor_of[i], reverse[i] = hits[0]
    taken = np.bincount(motor_of, minlength=motors)
    if np.any(taken != 1):
        m = int(np.argmax(taken != 1))
        raise AllocatorError(f"{name}: {frame} motor {m + 1} is matched by {taken[m]} thrusters, expected 1")
    return motor_of, reverse


def thrust_curve(t: np.ndarray, expo: float) -> np.ndarray:
    """|t| through the firmware's thrust curve (expo e; identity for e = 0), sign kept."""
    if expo == 0.0:
        return t
    a = np.abs(t)
    x = ((expo - 1.0) + np.sqrt(np.maximum((1.0 - expo) ** 2 + 4.0 * expo * a, 0.0))) / (2.0 * expo)
    return np.sign(t) * np.clip(x, 0.0, 1.0)


PWM_STOP, PWM_RANGE_UP, PWM_RANGE_DOWN = 1500, 400, 400  # MOT_PWM_MAX - 1500, 1500 - MOT_PWM_MIN (defaults)


def calc_thrust_to_pwm(t: np.ndarray) -> np.ndarray:
    """AP_Motors6DOF::calc_thrust_to_pwm: int16(1500 + t range) in float32, truncated toward zero (us)."""
    t32 = np.asarray(t, dtype=np.float32)
    rng = np.where(t32 > 0, np.float32(PWM_RANGE_UP), np.float32(PWM_RANGE_DOWN)).astype(np.float32)
    return np.trunc(np.float32(PWM_STOP) + t32 * rng).astype(float)


def frame_problem(cls: type[_ArduSubMixer], problem: AllocationProblem) -> str:
    """Why mixer class `cls` cannot fly `problem` (its motor matching's error without the name), "" when it can."""
    try:
        match_motors(cls.name, cls.frame, np.array(problem.K), ardusub_frame(cls.frame)["factors"], problem.names)
    except AllocatorError as exc:
        return str(exc).removeprefix(f"{cls.name}: ")
    return ""


def _fielded_kernels() -> Any:
    """allocators.compiled_fielded, or None when the compiled kernels are off (numba missing, ALLOCBENCH_JIT=0)."""
    if compiled_kernels() is None:
        return None
    from . import compiled_fielded

    return compiled_fielded


class _CompiledMixer(lanes.SolveLanes):
    """A mixer's compiled kernel on the problem's box (allocators.compiled_fielded: same arithmetic as
    the numpy method, dot products summed left to right) and its compiled lane for sim.lockstep."""

    problem: AllocationProblem
    name: ClassVar[str]
    lane_kind: ClassVar[int]
    _kernel: Callable[..., Any] | None = None
    _kernel_data: np.ndarray

    def _use_kernel(self, name: str, data: np.ndarray) -> None:
        kernels = _fielded_kernels()
        self._kernel_data = np.ascontiguousarray(data, dtype=float)
        self._kernel = None if kernels is None else getattr(kernels, name)

    def _solve_box(self, tau: np.ndarray) -> np.ndarray | None:
        """The kernel's answer on the box, or None without a kernel (the numpy method then answers)."""
        if self._kernel is None:
            return None
        out = np.empty(self.problem.n)
        self._kernel(self._kernel_data, np.ascontiguousarray(tau, dtype=float).reshape(6), out)
        return out

    def lane_spec(self) -> lanes.LaneSpec | None:
        """This mixer as a compiled lane of sim.lockstep (allocators.lanes); None without a kernel."""
        if self._kernel is not None and self._kernel_data.ndim == 3:  # ArduSub's table is already (2, R, 12)
            return lanes.LaneSpec(self.lane_kind, self._kernel_data, np.zeros(1), 1, True, False, False)
        return lanes.closed_form_spec(self, self.lane_kind)


class _ArduSubMixer(_CompiledMixer):
    """Shared set-up of the two ArduSub frames; subclasses define `frame` and `_mix(u)`."""

    lane_kind: ClassVar[int] = lanes.ARDUSUB
    fv_coupling: float = 0.0  # MOT_FV_CPLNG_K: only the VECTORED frame has the forward coupling limit

    frame: ClassVar[str]
    name: ClassVar[str]  # set by the subclasses, like `frame`
    if TYPE_CHECKING:  # a stub for the type checker only: shadows no subclass at run time

        def _mix(self, u: np.ndarray) -> np.ndarray: ...

    def __init__(
        self, problem: AllocationProblem, tolerance: str | float = "default", thrust_expo: float = 0.0
    ) -> None:
        self.problem = problem
        self.tolerance = preset_only(self.name, tolerance)
        if isinstance(thrust_expo, bool) or not isinstance(thrust_expo, (int, float)) or not -1.0 <= thrust_expo <= 1.0:
            raise AllocatorError(
                f"allocator {self.name!r}: thrust_expo must be a number in [-1, 1] (MOT_THST_EXPO); got {thrust_expo!r}"
            )
        self.thrust_expo = float(thrust_expo)
        self._options = {"tolerance": tolerance, "thrust_expo": thrust_expo}
        table = ardusub_frame(self.frame)
        K = np.array(problem.K)
        motor_of, reverse = match_motors(self.name, self.frame, K, table["factors"], problem.names)
        # factor rows and coupling in the scenario's thruster order, reverse folded into the factors
        self._A = reverse[:, None] * table["factors"][motor_of]  # (n, 6)
        self._coupling = table["coupling"][motor_of]
        self._hi, self._lo = np.array(problem.f_max), np.array(problem.f_min)
        self._pwm = "t200" in problem.thruster_models  # the ESC command goes with the answer
        self._rows, self._signs = _AXIS_ROW, _AXIS_SIGN
        self._gain_pos, self._gain_neg = np.zeros(6), np.zeros(6)
        for j in range(6):
            for sign, gain in ((1.0, self._gain_pos), (-1.0, self._gain_neg)):
                u = np.zeros(6)
                u[j] = sign
                produced = _AXIS_SIGN[j] * (K[_AXIS_ROW[j]] @ self._thrust(self._mix(u)))
                gain[j] = abs(produced) if sign * produced > 0 else 0.0
        if not self._pwm:  # with T200s the answer carries the PWM: the numpy method gives both
            self._use_kernel("ardusub_mix", self._packed())

    def _packed(self) -> np.ndarray:
        """The constants as allocators.compiled_fielded.ardusub_mix reads them (its module docstring)."""
        n = self.problem.n
        table = np.zeros((2, max(n, 3), 12))
        table[0, :n, :6] = self._A
        table[0, :n, 6], table[0, :n, 7], table[0, :n, 8] = self._lo, self._hi, np.abs(self._lo)
        table[0, :n, 9] = self._coupling
        table[1, 0, :6], table[1, 0, 6:] = self._gain_pos, self._gain_neg
        table[1, 1, :6], table[1, 1, 6:] = self._rows, self._signs
        table[1, 2, :3] = self.thrust_expo, self.fv_coupling, float(self.frame == "VECTORED")
        return table

    def reset(self) -> None:
        pass

    def _thrust(self, t: np.ndarray) -> np.ndarray:
        x = thrust_curve(t, self.thrust_expo)
        return np.where(x > 0, x * self._hi, x * np.abs(self._lo))

    def inputs(self, tau: np.ndarray) -> np.ndarray:
        """The six firmware inputs (AXES order) for the demand tau."""
        d = self._signs * np.asarray(tau, dtype=float)[self._rows]
        gain = np.where(d > 0, self._gain_pos, self._gain_neg)
        u = np.divide(d, gain, out=np.zeros(6), where=gain > 0)
        u[3] = min(1.0, max(-1.0, u[3]))
        return u

    def solve(self, tau: np.ndarray, bounds: StepBounds | None = None) -> Allocation:
        if bounds is None and (f_box := self._solve_box(tau)) is not None:
            return new_allocation(f_box, None, "solved")
        x = thrust_curve(self._mix(self.inputs(tau)), self.thrust_expo)  # the actuator output in [-1, 1]
        f = np.where(x > 0, x * self._hi, x * np.abs(self._lo))
        if bounds is None:
            np.clip(f, self._lo, self._hi, out=f)
        else:
            np.clip(f, bounds.lo, bounds.hi, out=f)
        return new_allocation(f, None, "solved", calc_thrust_to_pwm(x) if self._pwm else None)


class ArduSubAllocator(_ArduSubMixer):
    """``ardusub``: VECTORED_6DOF (BlueROV2 Heavy), two groups each normalised by its largest |out|."""

    name: ClassVar[str] = "ardusub"
    frame: ClassVar[str] = "VECTORED_6DOF"

    def _mix(self, u: np.ndarray) -> np.ndarray:
        A = self._A
        rpt = A[:, 0] * u[0] + A[:, 1] * u[1] + A[:, 3] * u[3]
        yfl = A[:, 2] * u[2] + A[:, 4] * u[4] + A[:, 5] * u[5]
        return np.clip(rpt / max(1.0, np.abs(rpt).max()) + yfl / max(1.0, np.abs(yfl).max()), -1.0, 1.0)


class ArduSubVectoredAllocator(_ArduSubMixer):
    """``ardusub-vectored``: VECTORED (BlueROV2, 6 motors), summed and clamped, forward coupling limit."""

    name: ClassVar[str] = "ardusub-vectored"
    frame: ClassVar[str] = "VECTORED"

    def __init__(
        self,
        problem: AllocationProblem,
        tolerance: str | float = "default",
        thrust_expo: float = 0.0,
        fv_coupling: float = 1.0,
    ) -> None:
        if isinstance(fv_coupling, bool) or not isinstance(fv_coupling, (int, float)) or fv_coupling < 0:
            raise AllocatorError(
                f"allocator {self.name!r}: fv_coupling must be a number >= 0 (MOT_FV_CPLNG_K); got {fv_coupling!r}"
            )
        self.fv_coupling = float(fv_coupling)
        super().__init__(problem, tolerance, thrust_expo)
        self._options["fv_coupling"] = fv_coupling

    def _mix(self, u: np.ndarray) -> np.ndarray:
        A = self._A
        limit = max(0.0, 1.0 - self.fv_coupling * abs(u[3]))
        coupled = (self._coupling != 0) & ((u[4] < 0) == (self._coupling < 0)) & (u[4] != 0)
        fwd = np.where(coupled, min(limit, max(-limit, u[4])), u[4])
        out = A[:, 0] * u[0] + A[:, 1] * u[1] + A[:, 2] * u[2] + A[:, 3] * u[3] + A[:, 4] * fwd + A[:, 5] * u[5]
        return np.clip(out, -1.0, 1.0)


_ARDU = "ArduSub AP_Motors6DOF mixer"
register(
    AllocatorSpec(
        name="ardusub",
        family="fielded",
        factory=ArduSubAllocator,
        options=("thrust_expo",),
        extra={"reconfigures": False, "fits": partial(frame_problem, ArduSubAllocator)},
        description=f"{_ARDU}, VECTORED_6DOF frame (BlueROV2 Heavy): vertical and horizontal "
        "groups normalised separately",
    )
)
register(
    AllocatorSpec(
        name="ardusub-vectored",
        family="fielded",
        factory=ArduSubVectoredAllocator,
        options=("thrust_expo", "fv_coupling"),
        extra={"reconfigures": False, "fits": partial(frame_problem, ArduSubVectoredAllocator)},
        description=f"{_ARDU}, VECTORED frame (BlueROV2, 6 thrusters): summed and clamped",
    )
)
