"""Plausibility checks on valid scenario values that are probably slips.

These are warnings, not errors (PlausibilityWarning, one line each, also kept in
Scenario.plausibility_warnings), collected as notices 'key.path: message' while a file is read:

- a thruster farther from the origin than POSITION_SCALE_FACTOR (10) times the vehicle's size
  scale L = (mass / water_density)^(1/3), the side of a cube of water of the vehicle's mass
  (0.24 m for the BlueROV2 Heavy): positions given in millimetres instead of metres;
- a `_deg` angle that is used (the current's angles with a non-zero speed; heading_deg where the
  trajectory kind uses it; the waypoint headings) and looks like radians: non-zero,
  |value| <= 2 pi and not a multiple of 0.5 degree (for the waypoints: every non-zero heading);
- a thruster direction whose length differs from 1 by more than DIRECTION_LENGTH_TOL (1e-3):
  it is normalised, but the file probably meant something else.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .toml import Table

if TYPE_CHECKING:
    from .scenario import Environment, Thrusters, Vehicle

POSITION_SCALE_FACTOR = 10.0
DIRECTION_LENGTH_TOL = 1e-3


class PlausibilityWarning(UserWarning):
    """A valid scenario value that is probably a slip (see the module docstring)."""


def looks_like_radians(value: float) -> bool:
    """Non-zero, at most 2 pi in magnitude and not a multiple of 0.5 degree."""
    return value != 0 and abs(value) <= 2 * math.pi and abs(2 * value - round(2 * value)) > 1e-9


def degrees_check(t: Table, name: str, value: float | None) -> None:
    """Notice a used `_deg` value that looks like radians."""
    if value is not None and looks_like_radians(value):
        t.notice(
            name,
            f"{value:g} looks like radians (non-zero, at most 2π, not a multiple of 0.5°); "
            f"this key is in degrees ({value:g} rad = {math.degrees(value):.4g}°)",
        )


def waypoint_headings_check(t: Table, headings_deg: np.ndarray) -> None:
    """Notice waypoint headings (degrees) that all look like radians (the zero ones aside)."""
    used = headings_deg[headings_deg != 0]
    if used.size and all(looks_like_radians(h) for h in used):
        t.notice(
            "waypoints",
            f"headings {', '.join(f'{h:g}' for h in used)} look like radians "
            "(non-zero, at most 2π, not multiples of 0.5°); the fourth column is in degrees",
        )


def direction_length_check(t: Table, length: float, normalised: np.ndarray) -> None:
    """Notice a thruster direction whose length is not 1 (it has been normalised)."""
    if not abs(length - 1) <= DIRECTION_LENGTH_TOL:
        t.notice(
            "direction", f"length {length:.6g}, not 1: normalised to [{', '.join(f'{x:.6g}' for x in normalised)}]"
        )


def position_notices(vehicle: Vehicle, thrusters: Thrusters, env: Environment) -> list[str]:
    """Thrusters farther than POSITION_SCALE_FACTOR x (mass / water_density)^(1/3) from the origin."""
    size = (vehicle.mass / env.water_density) ** (1 / 3)
    far = [
        (float(np.linalg.norm(u.position)), u.name)
        for u in thrusters.units
        if np.linalg.norm(u.position) > POSITION_SCALE_FACTOR * size
    ]
    if not far:
        return []
    names = ", ".join(n for _, n in far)
    return [
        f"thrusters.unit.position: {len(far)} of {len(thrusters.units)} thrusters ({names}) farther from "
        f"the origin than {POSITION_SCALE_FACTOR:g} x the vehicle's size (mass / water_density)^(1/3) = "
        f"{size:.3g} m (up to {max(far)[0]:.4g} m); positions are in metres (millimetres given?)"
    ]
