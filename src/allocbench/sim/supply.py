"""Per-step thrust bounds and the T200 stage of the closed loop (flights where Scenario.uses_step_bounds).

Step k, with V_k the bus voltage the loop knows before the allocator runs (the last step's, V_0 = the
no-load supply: battery.voltage or thrusters.voltage):

    bounds   lo, hi = attainable range at V_k (T200: the extremes of the PWM grid's thrust at V_k; ideal:
             the box), cut by the box, then by the rate limit [f_prev - r dt, f_prev + r dt] (clipped
             into the range, so never empty); f_prev = the previous command. Thrusters the allocator
             does not command (known off / stuck faults) get lo = hi = their fixed command.
    command  the allocator's f_cmd (within lo, hi) -> PWM: its own Allocation.pwm where given, else the
             PWM whose thrust at V_k is nearest to f_cmd (model.t200's inverse at pwm_resolution_us)
    supply   bus voltage V = V_oc - R sum_i I_i(PWM_i, V), solved exactly (dynamics.supply_kernels:
             the current is piecewise linear in V between the measured sheets, the root is found on
             the sheet interval that holds it, to round-off); without a battery V = thrusters.voltage
    thrust   produced_i = T200 thrust of PWM_i at V (ideal units: f_cmd), the input of the thruster
             lag and faults; V becomes V_k+1.

Brown-out: when no V >= 10 V (the lowest measured supply) solves the battery equation, the ESCs cut
out and stay off for the rest of the flight (latched, like an under-voltage cut-out): T200 thrust and
current 0, PWM 1500, bounds [0, 0]; the flight goes on and its message says from when.
"""

from __future__ import annotations

import math

import numpy as np

from ..allocators.base import AllocationProblem, StepBounds
from ..dynamics import supply_kernels as sk
from ..model.scenario import Scenario
from ..model.thrusters import DegradedProblem


class Supply:
    """The bounds and T200 stage of one flight, with its recorded columns (one row per step)."""

    def __init__(self, scenario: Scenario, problem: AllocationProblem, steps: int):
        units = scenario.thrusters.units
        n = len(units)
        self.dt = scenario.simulation.dt
        self.is_t200 = np.array([u.model == "t200" for u in units], dtype=float)
        self.has_t200 = bool(self.is_t200.any())
        self.box_lo = np.array(problem.f_min, dtype=float)
        self.box_hi = np.array(problem.f_max, dtype=float)
        self.rate_dt = np.array([u.rate_limit for u in units], dtype=float) * self.dt
        self.resolution = float(scenario.thrusters.pwm_resolution_us)
        battery = scenario.battery
        self.v_oc = scenario.supply_voltage if self.has_t200 else math.nan
        self.resistance = battery.internal_resistance if battery is not None else 0.0
        self.capacity = battery.capacity_Ah if battery is not None else None
        if self.has_t200:
            from ..model.t200 import t200_curves

            curves = t200_curves()
            self.thrust_table = np.ascontiguousarray(curves.thrust_table)
            self.current_table = np.ascontiguousarray(curves.current_table)
        else:
            self.thrust_table = self.current_table = np.zeros((1, 6))
        self.cand_pwm, self.cand_thrust, self.mids = sk.scratch()
        self.m, self.cand_voltage = 0, math.nan
        self.f_low = self.f_high = 0.0
        self.voltage = self.v_oc
        self.f_prev = np.clip(np.zeros(n), self.box_lo, self.box_hi)
        self.pwm_in = np.full(n, np.nan)
        self.produced = np.zeros(n)
        self.brown_out: float | None = None  # time of the cut-out
        self.clipped_steps = 0  # steps whose answer (an allocator without bounds) was clipped into them
        self.lo, self.hi = np.zeros((steps, n)), np.zeros((steps, n))
        self.pwm, self.current = np.zeros((steps, n)), np.zeros((steps, n))
        self.bus = np.zeros(steps)
        self._candidates()

    def _candidates(self) -> None:
        """The inverse's candidates at the present voltage (rebuilt only when it changed)."""
        if not self.has_t200 or self.voltage == self.cand_voltage or self.brown_out is not None:
            return
        self.m = sk.t200_candidates(
            self.voltage, self.resolution, self.thrust_table, self.cand_pwm, self.cand_thrust, self.mids
        )
        self.cand_voltage = self.voltage
        self.f_low, self.f_high = float(self.cand_thrust[0]), float(self.cand_thrust[self.m - 1])

    def bounds(self, k: int, seg: DegradedProblem) -> StepBounds:
        """The bounds of step k for the allocator of segment `seg` (its free thrusters); recorded for all."""
        lo, hi = self.lo[k], self.hi[k]
        sk.t200_bounds(self.is_t200, self.f_low, self.f_high, self.box_lo, self.box_hi, self.rate_dt, self.f_prev, lo, hi)
        if seg.free.size < lo.size:
            removed = np.ones(lo.size, dtype=bool)
            removed[seg.free] = False
            lo[removed] = hi[removed] = seg.fixed_command[removed]
        return StepBounds(lo[seg.free], hi[seg.free], self.voltage)

    def deliver(self, k: int, t: float, f_cmd: np.ndarray, pwm: np.ndarray | None, seg: DegradedProblem) -> np.ndarray:
        """The thrust produced for the full command f_cmd (n) of step k; `pwm` the allocator's own ESC
        command of its free thrusters (or None). Records PWM, current and bus voltage."""
        self.f_prev = f_cmd
        if not self.has_t200:
            return f_cmd
        self.pwm_in.fill(np.nan)
        if pwm is not None:
            self.pwm_in[seg.free] = pwm
        pwm_row, current_row = self.pwm[k], self.current[k]
        volts = sk.BROWN_OUT
        if self.brown_out is None:
            volts = sk.t200_deliver(
                f_cmd, self.pwm_in, self.is_t200, self.resolution, self.cand_pwm, self.cand_thrust, self.mids,
                self.m, self.v_oc, self.resistance, self.thrust_table, self.current_table,
                pwm_row, self.produced, current_row,
            )  # fmt: skip
        if volts == sk.BROWN_OUT:
            if self.brown_out is None:
                self.brown_out = t
                self.f_low = self.f_high = 0.0
            t200 = self.is_t200 != 0.0
            pwm_row[:] = np.where(t200, sk.PWM_STOP, np.nan)
            current_row[:] = 0.0
            self.produced[:] = np.where(t200, 0.0, f_cmd)
            volts = self.v_oc
        self.bus[k] = volts
        self.voltage = volts
        self._candidates()
        return self.produced

    def note(self) -> str:
        """What the run message says about this flight's supply ('' if nothing)."""
        notes = []
        if self.brown_out is not None:
            notes.append(
                f"battery sagged below 10 V at t = {self.brown_out:.2f} s: the T200s cut out and their bounds "
                "collapsed to [0, 0] for the rest of the flight"
            )
        if self.clipped_steps:
            notes.append(
                f"the allocator takes no per-step bounds: its thrust was clipped into them on {self.clipped_steps} steps"
            )
        return "; ".join(notes)

    def columns(self, names: tuple[str, ...], count: int) -> dict[str, np.ndarray]:
        """Timeseries columns of the first `count` steps: f_min.<T>, f_max.<T> (every step-bounds flight);
        pwm_us.<T>, current_A.<T> (NaN for ideal units), bus_voltage_V and, with a battery capacity,
        state_of_charge = 1 - (charge drawn up to the end of the step) / capacity (flights with a T200)."""
        out: dict[str, np.ndarray] = {}
        for prefix, block in (("f_min", self.lo), ("f_max", self.hi)):
            out.update({f"{prefix}.{name}": block[:count, i] for i, name in enumerate(names)})
        if not self.has_t200:
            return out
        ideal = self.is_t200 == 0.0
        for prefix, block in (("pwm_us", self.pwm), ("current_A", self.current)):
            values = np.where(ideal, np.nan, block[:count])
            out.update({f"{prefix}.{name}": values[:, i] for i, name in enumerate(names)})
        out["bus_voltage_V"] = self.bus[:count].copy()
        if self.capacity is not None:
            drawn_Ah = np.cumsum(self.current[:count].sum(axis=1)) * self.dt / 3600.0
            out["state_of_charge"] = 1.0 - drawn_Ah / self.capacity
        return out
