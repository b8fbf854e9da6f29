"""Readers of a scenario's [thrusters] (units, power model, T200 supply and PWM grid) and [battery]
tables, and the warnings on the T200 supply (supply_notices); called by model.scenario.parse_scenario.

A T200 unit's box is the attainable thrust range at the supply voltage (model.t200, no extrapolation
outside the measured 10-20 V), cut by the file's min_thrust / max_thrust.
"""

from __future__ import annotations

import math

import numpy as np

from ..allocators.base import THRUSTER_MODELS
from .plausibility import direction_length_check
from .scenario_types import POSITION_MAX_M, PWM_RESOLUTION_MAX_US, Battery, PowerModel, Thrusters, ThrusterUnit
from .toml import Table


def _supply_voltage_check(t: Table, name: str, volts: float | None) -> float | None:
    """A T200 supply must lie in the measured range (no extrapolation): `volts`, or None after an error."""
    from .t200 import VOLTAGES

    if volts is not None and not VOLTAGES[0] <= volts <= VOLTAGES[-1]:
        t.error(name, f"{volts:g} V is outside the T200 data's range [{VOLTAGES[0]}, {VOLTAGES[-1]}] V")
        return None
    return volts


def _read_battery(t: Table) -> Battery | None:
    n_before = len(t.problems)
    volts = _supply_voltage_check(t, "voltage", t.number("voltage", required=True, positive=True))
    resistance = t.number("internal_resistance", 0.0, nonnegative=True)
    capacity = t.number("capacity_Ah", None, positive=True)
    if capacity is not None and volts is not None:
        from .battery import ocv_curve

        full = ocv_curve().full
        if volts > full:
            t.error(
                "voltage",
                f"{volts:g} V is above a full 4S pack ({full:g} V open circuit): with capacity_Ah the "
                "open-circuit voltage follows the state of charge (model.battery)",
            )
            volts = None
    t.finish()
    if len(t.problems) > n_before or volts is None or resistance is None:
        return None
    return Battery(float(volts), float(resistance), None if capacity is None else float(capacity))


def _declares_t200(t: Table, model: str | None) -> bool:
    """Does any unit (by its own `model` or the table's) use the T200 model? Read from the raw table."""
    raw = t.data.get("unit") if isinstance(t.data, dict) else None
    units = [u for u in raw if isinstance(u, dict)] if isinstance(raw, list) else []
    return any(u.get("model", model) == "t200" for u in units) or (model == "t200" and not units)


def _t200_range(u: Table, lo: float | None, hi: float | None, supply: float, resolution: int):
    """A T200 unit's box: the attainable range at `supply` (PWM grid of `resolution`), cut by the file's
    min_thrust / max_thrust, which must keep 0 N (1500 us) inside; (None, None) after an error."""
    from .t200 import t200_curves

    if lo is not None and lo > 0:
        u.error("min_thrust", f"must be <= 0 for a T200 (1500 us gives 0 N), got {lo:g}")
        return None, None
    if hi is not None and hi < 0:
        u.error("max_thrust", f"must be >= 0 for a T200 (1500 us gives 0 N), got {hi:g}")
        return None, None
    thrust = t200_curves().inverse_table(supply, float(resolution)).thrust
    return (
        float(thrust[0]) if lo is None else max(lo, float(thrust[0])),
        float(thrust[-1]) if hi is None else min(hi, float(thrust[-1])),
    )


def _read_thrusters(t: Table, battery_voltage: float | None) -> Thrusters | None:
    """[thrusters]; `battery_voltage` is the [battery] open-circuit voltage (NaN: a battery whose voltage is
    invalid, None: no battery), the T200s' supply instead of thrusters.voltage."""
    n_before = len(t.problems)
    model = t.string("model", "ideal", choices=THRUSTER_MODELS)
    t200 = _declares_t200(t, model)
    all_ideal = model == "ideal" and not t200
    f_min = t.number("min_thrust", required=all_ideal)
    f_max = t.number("max_thrust", required=all_ideal)
    if f_min is not None and f_max is not None and f_max <= f_min:
        t.error(None, f"max_thrust ({f_max:g}) must exceed min_thrust ({f_min:g})")
    lag = t.number("time_constant", 0.0, nonnegative=True)
    rate = t.number("rate_limit", 0.0, nonnegative=True)
    resolution = t.number("pwm_resolution_us", 1, integer=True, positive=True, maximum=PWM_RESOLUTION_MAX_US, unit="us")
    volts = _supply_voltage_check(t, "voltage", t.number("voltage", None, positive=True))
    if "voltage" in t.data and battery_voltage is not None:
        t.error("voltage", "not used with a [battery] table: battery.voltage supplies the T200s")
    elif "voltage" not in t.data and battery_voltage is None and t200:
        t.error("voltage", "required for T200 thrusters without a [battery] table (their supply in V)")
    supply = battery_voltage if battery_voltage is not None else volts
    p = t.table("power")
    power = PowerModel(
        exponent=p.number("exponent", 1.5, positive=True) or 1.5,
        c_forward=p.number("c_forward", 1.163, nonnegative=True) or 0.0,
        c_reverse=p.number("c_reverse", 1.774, nonnegative=True) or 0.0,
    )
    p.finish()
    units = []
    seen: set[str] = set()
    for i, u in enumerate(t.tables("unit", required=True)):
        name = u.string("name", f"T{i + 1}")
        if name is not None and (not name.strip() or not name.isprintable() or len(name) > 64):
            u.error("name", f"must be 1 to 64 printable characters (it names timeseries columns), got {name!r}")
            name = None
        if name is not None and name in seen:
            u.error("name", f"duplicate thruster name {name!r}")
        seen.add(name)
        unit_model = u.string("model", model, choices=THRUSTER_MODELS)
        pos = u.array("position", ((3,),), required=True, bound=POSITION_MAX_M)
        d = u.array("direction", ((3,),), required=True, capped=False)  # normalised: any scale
        if d is not None and np.linalg.norm(d) < 1e-9:
            u.error("direction", "must not be the zero vector")
            d = None
        elif d is not None:
            raw = d
            d = d / np.abs(d).max()  # scale first: the norm of huge entries overflows
            length = float(np.abs(raw).max() * np.linalg.norm(d))
            d = d / np.linalg.norm(d)
            direction_length_check(u, length, d)
        lo = u.number("min_thrust", f_min)
        hi = u.number("max_thrust", f_max)
        if lo is not None and hi is not None and hi <= lo:
            u.error(None, f"max_thrust ({hi:g}) must exceed min_thrust ({lo:g})")
        elif unit_model == "ideal" and not all_ideal:
            for key, value in (("min_thrust", lo), ("max_thrust", hi)):
                if value is None and key not in t.data:
                    u.error(key, f"required for an ideal thruster (here or as thrusters.{key})")
        elif unit_model == "t200" and supply is not None and math.isfinite(supply) and resolution is not None:
            lo, hi = _t200_range(u, lo, hi, supply, int(resolution))
        tc = u.number("time_constant", lag, nonnegative=True)
        unit_rate = u.number("rate_limit", rate, nonnegative=True)
        u.finish()
        if (
            name is not None
            and unit_model is not None
            and pos is not None
            and d is not None
            and lo is not None
            and hi is not None
            and tc is not None
            and unit_rate is not None
        ):
            units.append(ThrusterUnit(name, pos, d, float(lo), float(hi), float(tc), unit_model, float(unit_rate)))
    t.finish()
    if len(t.problems) > n_before or len(units) < len(t.data.get("unit", [])):
        return None  # a T200 without a valid supply: the supply's problem is recorded
    return Thrusters(units=tuple(units), power=power, pwm_resolution_us=int(resolution), voltage=volts)


def supply_notices(thrusters: Thrusters, battery: Battery | None, dt: float) -> list[str]:
    """Warnings on the T200 supply: a rate limit finer than one PWM step (r dt below the largest thrust
    step between neighbouring PWM commands at the supply voltage), a battery without a T200 to feed."""
    from .t200 import t200_curves

    out = []
    if battery is not None and not thrusters.has_t200:
        out.append('battery: no thruster has model = "t200"; only T200s draw from the battery')
    volts = battery.voltage if battery is not None else thrusters.voltage
    resolution = thrusters.pwm_resolution_us
    for i, u in enumerate(thrusters.units):
        if u.model != "t200" or u.rate_limit <= 0 or volts is None:
            continue
        step = float(np.diff(t200_curves().inverse_table(volts, float(resolution)).thrust).max())
        per_step = u.rate_limit * dt
        if per_step < step:
            out.append(
                f"thrusters.unit[{i}].rate_limit: r dt = {per_step:.3g} N per control period is below the thrust "
                f"step of one PWM step ({step:.3g} N at {volts:g} V, {resolution} us): "
                "rate-limited commands round to the same PWM"
            )
    return out
