"""Reference trajectories: eta_d(t), eta_d'(t), eta_d''(t) analytically, one function per kind.

Every kind starts from rest: the circle/helix runs on a warped time s(t) whose rate s' rises from 0 to 1
over `ramp_time` with the quintic smoothstep sigma(x) = 10x^3 - 15x^4 + 6x^5 (x = t / ramp_time), so
position, velocity and acceleration demands are continuous at t = 0; waypoint segments use the same
blend between rows; a hold is constant.

TRAJECTORY_KINDS is the one list of kinds. Each kind registers a path function
f(t, params, duration) -> (len(t), 18) rows [eta_d | eta_d' | eta_d''] and a frozen parameter dataclass
whose fields are the kind's `[trajectory]` keys besides `kind` and `duration`: each field's type,
default (none: required) and limits are declared with `number`, `choice` or `waypoint_rows`, and the
scenario loader reads and validates exactly those keys (a key of another kind is an error naming the
kind's keys). Adding a kind = one path function + one parameter dataclass + its TrajectoryKind entry,
here; plus its test (tests/test_control.py) and its row in docs/scenario-format.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

import numpy as np

from ..model.rotations import wrap_angle
from ..model.scenario_types import Trajectory

HEADING_MODES = ("tangent", "fixed")
# At most this many rows in trajectory.waypoints: a path of 10,000 segments is far beyond any test
# flight, and the table of the reference (Waypoints.table) is built row by row in Python.
MAX_WAYPOINTS = 10_000


def _smoothstep(x: float) -> tuple[float, float, float]:
    """Quintic blend b(x) and its first two derivatives, clamped to [0, 1]."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    return (x**3 * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2, 60 * x * (1 - x) * (1 - 2 * x))


def ramped_time(t: float, ramp: float) -> tuple[float, float, float]:
    """Warped time s(t) with s' = smoothstep(t / ramp): (s, s', s'')."""
    if ramp <= 0.0:
        return t, 1.0, 0.0
    x = t / ramp
    if x >= 1.0:
        return t - 0.5 * ramp, 1.0, 0.0
    rate, drate, _ = _smoothstep(x)
    # integral of 10x^3 - 15x^4 + 6x^5 from 0 to x, times ramp
    s = ramp * x**4 * (2.5 - 3.0 * x + x * x)
    return s, rate, drate / ramp


def _ramped_times(t: np.ndarray, ramp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ramped_time at every entry of t (the same operations per element)."""
    if ramp <= 0.0:
        return t.copy(), np.ones_like(t), np.zeros_like(t)
    x = t / ramp
    inside = (x > 0.0) & (x < 1.0)
    xi = x[inside]
    s = np.where(x >= 1.0, t - 0.5 * ramp, 0.0)
    rate = np.where(x >= 1.0, 1.0, 0.0)
    drate = np.zeros_like(t)
    s[inside] = ramp * xi**4 * (2.5 - 3.0 * xi + xi * xi)
    rate[inside] = xi**3 * (10 - 15 * xi + 6 * xi * xi)
    drate[inside] = 30 * xi * xi * (1 - xi) ** 2 / ramp
    return s, rate, drate


@dataclass(frozen=True)
class Key:
    """How the scenario loader reads one trajectory key: `reader` is "number" (a finite real,
    `positive` > 0 or `nonnegative` >= 0), "choice" (one of `choices`) or "waypoints" (rows [x, y, z] or
    [x, y, z, heading_deg], loaded as (m, 4) with the heading in rad)."""

    reader: str
    positive: bool = False
    nonnegative: bool = False
    choices: tuple[str, ...] = ()


def number(default: Any = MISSING, *, positive: bool = False, nonnegative: bool = False) -> Any:
    """A real-valued key (no default: required; default None: optional, absent = None)."""
    return field(default=default, metadata={"key": Key("number", positive, nonnegative)})


def choice(default: str, choices: tuple[str, ...]) -> Any:
    """A string key taking one of `choices`."""
    return field(default=default, metadata={"key": Key("choice", choices=choices)})


def waypoint_rows() -> Any:
    """The required waypoint table of the waypoints kind."""
    return field(metadata={"key": Key("waypoints")})


@dataclass(frozen=True)
class CircleParams:
    """A circle of `radius` [m], one turn per `period` [s] of ramped time, heading tangent or fixed at
    `heading_deg`; the turn rate ramps up over `ramp_time` [s]."""

    radius: float = number(2.0, positive=True)
    period: float = number(40.0, positive=True)
    heading: str = choice("tangent", HEADING_MODES)
    heading_deg: float = number(0.0)
    ramp_time: float = number(5.0, nonnegative=True)

    @property
    def heading_angle(self) -> float:
        """The fixed heading in rad."""
        return math.radians(self.heading_deg)


@dataclass(frozen=True)
class HelixParams(CircleParams):
    """The circle's keys, and the depth rate `vertical_speed` [m/s] (z down: > 0 descends)."""

    vertical_speed: float = number(0.0)


@dataclass(frozen=True)
class HoldParams:
    """A hold keeps the heading `heading_deg`; `heading` can only be "fixed"."""

    heading: str = choice("fixed", ("fixed",))
    heading_deg: float = number(0.0)

    @property
    def heading_angle(self) -> float:
        """The held heading in rad."""
        return math.radians(self.heading_deg)


@dataclass(frozen=True, eq=False)
class WaypointsParams:
    """`waypoints` (m, 4): x, y, z [m], heading [rad]; `segment_time` [s] per segment (None: duration /
    segments)."""

    waypoints: np.ndarray = waypoint_rows()
    segment_time: float | None = number(None, positive=True)


def _circle_table(t: np.ndarray, p: CircleParams, vz: float) -> np.ndarray:
    """theta = 2 pi s(t) / period on the ramped time s; (R sin theta, R (1 - cos theta), vz s), heading
    theta (tangent) or the fixed angle."""
    out = np.zeros((t.size, 18))
    eta, d, dd = out[:, 0:6], out[:, 6:12], out[:, 12:18]
    w = 2 * math.pi / p.period
    s, sd, sdd = _ramped_times(t, p.ramp_time)
    th, thd, thdd = w * s, w * sd, w * sdd
    R = p.radius
    c, sn = np.cos(th), np.sin(th)
    eta[:, 0], eta[:, 1], eta[:, 2] = R * sn, R * (1 - c), vz * s
    d[:, 0], d[:, 1], d[:, 2] = R * c * thd, R * sn * thd, vz * sd
    dd[:, 0] = -R * sn * thd**2 + R * c * thdd
    dd[:, 1] = R * c * thd**2 + R * sn * thdd
    dd[:, 2] = vz * sdd
    if p.heading == "tangent":
        eta[:, 5], d[:, 5], dd[:, 5] = th, thd, thdd
    else:
        eta[:, 5] = p.heading_angle
    return out


def helix(t: np.ndarray, p: HelixParams, duration: float) -> np.ndarray:
    """Circle of `radius` starting at the origin heading north, descending at `vertical_speed`."""
    return _circle_table(t, p, p.vertical_speed)


def circle(t: np.ndarray, p: CircleParams, duration: float) -> np.ndarray:
    """The helix at constant depth."""
    return _circle_table(t, p, 0.0)


def hold(t: np.ndarray, p: HoldParams, duration: float) -> np.ndarray:
    """Station keeping at the origin with heading heading_angle."""
    out = np.zeros((t.size, 18))
    out[:, 5] = p.heading_angle
    return out


def waypoints(t: np.ndarray, p: WaypointsParams, duration: float) -> np.ndarray:
    """Minimum-jerk segments (the quintic blend b) between consecutive rows [x, y, z, heading], each
    T = `segment_time` long (default duration / segments), then a hold at the last row: on segment k,
    eta = w_k + b((t - kT) / T) (w_k+1 - w_k). Headings are unwrapped so that each segment turns the
    short way."""
    wp = np.array(p.waypoints)
    wp[:, 3] = np.concatenate([[wp[0, 3]], wp[0, 3] + np.cumsum(wrap_angle(np.diff(wp[:, 3])))])
    T = p.segment_time or duration / (len(wp) - 1)
    out = np.zeros((t.size, 18))
    for i, ti in enumerate(t.tolist()):  # piecewise: per time (few thousand rows)
        k = min(int(ti // T), len(wp) - 2)
        b, bd, bdd = _smoothstep((ti - k * T) / T)
        delta = wp[k + 1] - wp[k]
        out[i, [0, 1, 2, 5]] = wp[k] + b * delta
        out[i, [6, 7, 8, 11]] = delta * bd / T
        out[i, [12, 13, 14, 17]] = delta * bdd / T**2
    return out


def _fixed_heading_only(heading: str | None) -> bool:
    return heading == "fixed"


@dataclass(frozen=True)
class TrajectoryKind:
    """One value of `trajectory.kind`: its path function, its parameter dataclass (its keys besides
    `kind` and `duration`), and whether `heading_deg` is used given the `heading` mode (a used angle is
    checked for radians)."""

    name: str
    path: Callable[[np.ndarray, Any, float], np.ndarray]
    params: type
    uses_heading_deg: Callable[[str | None], bool] = lambda heading: False

    @property
    def keys(self) -> tuple[str, ...]:
        """The `[trajectory]` keys the kind takes besides `kind`, in declaration order."""
        return ("duration",) + tuple(f.name for f in fields(self.params))

    @property
    def required(self) -> tuple[str, ...]:
        """The parameter keys without a default."""
        return tuple(f.name for f in fields(self.params) if f.default is MISSING)


TRAJECTORY_KINDS: dict[str, TrajectoryKind] = {
    k.name: k
    for k in (
        TrajectoryKind("helix", helix, HelixParams, uses_heading_deg=_fixed_heading_only),
        TrajectoryKind("circle", circle, CircleParams, uses_heading_deg=_fixed_heading_only),
        TrajectoryKind("hold", hold, HoldParams, uses_heading_deg=lambda heading: True),
        TrajectoryKind("waypoints", waypoints, WaypointsParams),
    )
}


def trajectory(kind: str, duration: float, **keys: Any) -> Trajectory:
    """The Trajectory of `kind` with the given parameter keys (heading_deg in degrees, waypoints as
    loaded: rad); a key the kind does not take is a TypeError."""
    return Trajectory(kind=kind, duration=float(duration), params=TRAJECTORY_KINDS[kind].params(**keys))


class Reference:
    """eta_d(t) and its first two derivatives for one Trajectory (see the module docstring)."""

    def __init__(self, trajectory: Trajectory):
        self.traj = trajectory
        self.path = TRAJECTORY_KINDS[trajectory.kind].path

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        row = self.path(np.array([float(t)]), self.traj.params, self.traj.duration)[0]
        return row[0:6].copy(), row[6:12].copy(), row[12:18].copy()

    def table(self, times: np.ndarray) -> np.ndarray:
        """The reference at every time of `times`: (len, 19) rows [eta_d | eta_d' | eta_d'' | t], the
        same numbers as calling the reference at each t (the same float operations, vectorised)."""
        t = np.asarray(times, dtype=float)
        out = np.zeros((t.size, 19))
        out[:, :18] = self.path(t, self.traj.params, self.traj.duration)
        out[:, 18] = t
        return out
