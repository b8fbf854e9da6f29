"""Per-step thrust bounds and the T200 stage of the closed loop (flights where Scenario.uses_step_bounds).

Step k, with V_k the bus voltage the loop knows before the allocator runs (the last step's, V_0 = the
no-load supply: battery.voltage or thrusters.voltage):

    bounds   lo, hi = attainable range at V_k (T200: the extremes of the PWM grid's thrust at V_k; ideal:
             the box), cut by the box, then by the rate limit [f_prev - r dt, f_prev + r dt] (clipped
             into the range, so never empty); f_prev = the previous command. Thrusters the allocator
             does not command (known off / stuck faults) get lo = hi = their fixed command.
    command  the allocator's f_cmd (within lo, hi) -> PWM: the PWM whose thrust at V_k is nearest to
             f_cmd (model.t200's inverse at pwm_resolution_us), or its own Allocation.pwm (quantised)
             as long as that PWM's thrust at V_k lies in [lo, hi] (else the PWM nearest to it clipped)
    supply   bus voltage V = V_oc - R sum_i I_i(PWM_i, V), solved exactly (dynamics.supply_kernels:
             the current is piecewise linear in V between the measured sheets, the root is found on
             the sheet interval that holds it, to round-off); without a battery V = thrusters.voltage
    thrust   produced_i = T200 thrust of PWM_i at V (ideal units: f_cmd), the input of the thruster
             lag and faults; V becomes V_k+1.

Charge (a battery with capacity_Ah): V_oc follows the state of charge, V_oc = V_oc(SoC) of model.battery,
starting at the SoC of battery.voltage; each step draws sum_i I_i dt (dynamics.supply_kernels). Without a
capacity V_oc = battery.voltage throughout.

Cut-out: when no V >= 10 V (the lowest measured supply) solves the battery equation (brown-out), or the
pack empties (SoC reaches 0; that step supplies the share of the period the charge lasts), the ESCs cut
out and stay off for the rest of the flight (latched, like an under-voltage cut-out): T200 thrust and
current 0, PWM 1500, bounds [0, 0]; the flight goes on and its message says from when.
"""

from __future__ import annotations

import math

import numpy as np

from ..allocators.base import AllocationProblem, StepBounds
from ..dynamics import layout as sk
from ..model.scenario import Scenario
from ..model.thrusters import DegradedProblem


class Supply:
    """The bounds and T200 stage of one flight, with its recorded columns (one row per step); the packed
    buffers of dynamics.supply_kernels."""

    def __init__(self, scenario: Scenario, problem: AllocationProblem, steps: int):
        units = scenario.thrusters.units
        n = len(units)
        self.dt = scenario.simulation.dt
        self.t200 = np.array([u.model == "t200" for u in units], dtype=bool)
        self.has_t200 = bool(self.t200.any())
        self.units = np.ascontiguousarray(
            np.stack(
                [
                    self.t200.astype(float),
                    problem.f_min,
                    problem.f_max,
                    np.array([u.rate_limit for u in units], dtype=float) * self.dt,
                ]
            )
        )
        battery = scenario.battery
        self.capacity = battery.capacity_Ah if battery is not None else None
        v_oc = scenario.supply_voltage if self.has_t200 else math.nan
        self.state = _state(battery if self.has_t200 else None, self.dt)
        self.state[[sk.STATE_VOC, sk.STATE_V]] = v_oc
        self.state[sk.STATE_R] = battery.internal_resistance if battery is not None else 0.0
        self.state[sk.STATE_RES] = scenario.thrusters.pwm_resolution_us
        self.tables = _tables() if self.has_t200 else np.zeros((2, 6, 801))
        self.work = np.zeros((4, 801))
        self.rec = np.zeros((steps, 5, n))
        self.bus = np.zeros(steps)
        self.charge = np.full(steps, np.nan)  # state of charge at the end of each step (with a capacity)
        self.pwm_in = np.full(n, np.nan)  # the allocator's own PWM of the step (NaN: invert the curve)
        self.own_pwm = False
        self.brown_out: float | None = None  # time of the cut-out on a sag below 10 V
        self.empty: float | None = None  # time of the cut-out on an empty pack
        self.clipped_steps = 0  # steps whose answer (an allocator without bounds) was clipped into them
        from ..dynamics.supply_kernels import supply_start, supply_step

        self._step = supply_step
        if steps:
            f0 = np.clip(np.zeros(n), problem.f_min, problem.f_max)
            supply_start(self.units, self.tables, self.work, self.state, f0, self.rec)

    @property
    def voltage(self) -> float:
        """The present bus voltage (NaN without a T200)."""
        return float(self.state[sk.STATE_V])

    def bounds(self, k: int, seg: DegradedProblem) -> StepBounds:
        """The bounds of step k for the allocator of segment `seg` (its free thrusters); recorded for all."""
        lo, hi = self.rec[k, sk.REC_LO], self.rec[k, sk.REC_HI]
        if seg.free.size == lo.size:
            return StepBounds(lo, hi, self.state[sk.STATE_V])  # views of the recorded rows
        removed = np.ones(lo.size, dtype=bool)
        removed[seg.free] = False
        lo[removed] = hi[removed] = seg.fixed_command[removed]
        return StepBounds(lo[seg.free], hi[seg.free], self.state[sk.STATE_V])

    def deliver(self, k: int, t: float, f_cmd: np.ndarray, pwm: np.ndarray | None, seg: DegradedProblem) -> np.ndarray:
        """The thrust delivered for the full command f_cmd (n) of step k; `pwm` the allocator's own ESC
        command of its free thrusters (or None). Records PWM, current and bus voltage, and the next bounds."""
        if pwm is not None:
            self.pwm_in.fill(np.nan)
            self.pwm_in[seg.free] = pwm
            self.own_pwm = True
        elif self.own_pwm:
            self.pwm_in.fill(np.nan)
            self.own_pwm = False
        verdict = self._step(
            k, f_cmd, self.pwm_in, self.units, self.tables, self.work, self.state, self.rec, self.bus, self.charge
        )
        if verdict == sk.SUPPLY_BROWN_OUT:
            self.brown_out = t
        elif verdict == sk.SUPPLY_EMPTY:
            self.empty = t
        return self.rec[k, sk.REC_F]

    def note(self) -> str:
        """What the run message says about this flight's supply ('' if nothing)."""
        notes = []
        if self.brown_out is not None:
            notes.append(
                f"battery sagged below 10 V at t = {self.brown_out:.2f} s: the T200s cut out and their bounds "
                "collapsed to [0, 0] for the rest of the flight"
            )
        if self.empty is not None:
            notes.append(
                f"battery empty at t = {self.empty:.2f} s (state of charge 0): the T200s cut out and their "
                "bounds collapsed to [0, 0] for the rest of the flight"
            )
        if self.clipped_steps:
            notes.append(
                "the allocator takes no per-step bounds: its thrust was clipped into them on "
                f"{self.clipped_steps} steps"
            )
        return "; ".join(notes)

    def step_bounds(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), each (count, n): the bounds of the first `count` steps."""
        return self.rec[:count, sk.REC_LO], self.rec[:count, sk.REC_HI]

    def columns(self, names: tuple[str, ...], count: int) -> dict[str, np.ndarray]:
        """Timeseries columns of the first `count` steps: f_min.<T>, f_max.<T> (every step-bounds flight);
        pwm_us.<T>, current_A.<T> (NaN for ideal units), bus_voltage_V and, with a battery capacity,
        state_of_charge at the end of the step = SoC_0 - (charge drawn) / capacity, >= 0 (flights with a T200)."""
        rec = self.rec[:count]
        blocks = [("f_min", rec[:, sk.REC_LO]), ("f_max", rec[:, sk.REC_HI])]
        if self.has_t200:
            blocks += [
                (p, np.where(self.t200, rec[:, r], np.nan))
                for p, r in (("pwm_us", sk.REC_PWM), ("current_A", sk.REC_I))
            ]
        out = {f"{prefix}.{name}": block[:, i].copy() for prefix, block in blocks for i, name in enumerate(names)}
        if self.has_t200:
            out["bus_voltage_V"] = self.bus[:count].copy()
            if self.capacity is not None:
                out["state_of_charge"] = self.charge[:count].copy()
        return out


def _state(battery, dt: float) -> np.ndarray:
    """The kernel's state vector (dynamics.supply_kernels) with the battery's charge: a pack with a capacity
    starts at the SoC whose V_oc is battery.voltage (model.battery); STATE_CAP = 0 without one."""
    if battery is None or battery.capacity_Ah is None:
        return np.zeros(sk.STATE_OCV)
    from ..model.battery import ocv_curve

    curve = ocv_curve()
    m = curve.soc.size
    state = np.zeros(sk.STATE_OCV + 2 * m)
    state[sk.STATE_SOC] = curve.soc_at(battery.voltage)
    state[sk.STATE_CAP] = battery.capacity_Ah * 3600.0
    state[sk.STATE_DT] = dt
    state[sk.STATE_NOCV] = m
    state[sk.STATE_OCV : sk.STATE_OCV + m] = curve.soc
    state[sk.STATE_OCV + m :] = curve.volts
    return state


def _tables() -> np.ndarray:
    """(2, 6, 801): the T200's thrust and current tables, sheet-major (dynamics.supply_kernels)."""
    from ..model.t200 import t200_curves

    curves = t200_curves()
    return np.ascontiguousarray(np.stack([curves.thrust_table.T, curves.current_table.T]))
