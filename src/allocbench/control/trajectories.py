"""Reference trajectories: eta_d(t), eta_d'(t), eta_d''(t) analytically, one class per kind.

Every kind starts from rest: the circle/helix runs on a warped time s(t) whose rate s' rises from 0 to 1
over `ramp_time` with the quintic smoothstep sigma(x) = 10x^3 - 15x^4 + 6x^5 (x = t / ramp_time), so
position, velocity and acceleration demands are continuous at t = 0; waypoint segments use the same
blend between rows; a hold is constant.

TRAJECTORY_KINDS is the one list of kinds: the scenario loader takes the valid values of
`trajectory.kind`, the keys each kind requires and whether it uses `heading_deg` from it, and Reference
builds the kind's path from it. Adding a kind = one `Path` subclass, its entry in TRAJECTORY_KINDS and its
test (tests/test_control.py), plus its line in docs/scenario-format.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..model.rotations import wrap_angle

if TYPE_CHECKING:
    from ..model.scenario import Trajectory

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


class Path:
    """The reference of one trajectory kind. `table` gives (len, 18) rows [eta_d | eta_d' | eta_d''];
    `at(t)` one time (by default the one-row table)."""

    def __init__(self, trajectory: Trajectory):
        self.traj = trajectory

    def table(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        row = self.table(np.array([float(t)]))[0]
        return row[0:6].copy(), row[6:12].copy(), row[12:18].copy()


class Helix(Path):
    """Circle of `radius` starting at the origin heading north, one turn per `period` (on the ramped
    time), descending at `vertical_speed`; heading tangent to the circle or fixed at heading_angle."""

    vertical = True

    def table(self, t: np.ndarray) -> np.ndarray:
        tr = self.traj
        out = np.zeros((t.size, 18))
        eta, d, dd = out[:, 0:6], out[:, 6:12], out[:, 12:18]
        w = 2 * math.pi / tr.period
        s, sd, sdd = _ramped_times(t, tr.ramp_time)
        th, thd, thdd = w * s, w * sd, w * sdd
        R = tr.radius
        c, sn = np.cos(th), np.sin(th)
        vz = tr.vertical_speed if self.vertical else 0.0
        eta[:, 0], eta[:, 1], eta[:, 2] = R * sn, R * (1 - c), vz * s
        d[:, 0], d[:, 1], d[:, 2] = R * c * thd, R * sn * thd, vz * sd
        dd[:, 0] = -R * sn * thd**2 + R * c * thdd
        dd[:, 1] = R * c * thd**2 + R * sn * thdd
        dd[:, 2] = vz * sdd
        if tr.heading == "tangent":
            eta[:, 5], d[:, 5], dd[:, 5] = th, thd, thdd
        else:
            eta[:, 5] = tr.heading_angle
        return out


class Circle(Helix):
    """The helix at constant depth (vertical_speed ignored)."""

    vertical = False


class Hold(Path):
    """Station keeping at the origin with heading heading_angle."""

    def table(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros((t.size, 18))
        out[:, 5] = self.traj.heading_angle
        return out


class Waypoints(Path):
    """Minimum-jerk segments (the quintic blend) between consecutive rows [x, y, z, heading], each
    `segment_time` long (default duration / segments), then a hold at the last row. Headings are
    unwrapped so that each segment turns the short way."""

    def __init__(self, trajectory: Trajectory):
        super().__init__(trajectory)
        wp = np.array(trajectory.waypoints)
        wp[:, 3] = np.concatenate([[wp[0, 3]], wp[0, 3] + np.cumsum(wrap_angle(np.diff(wp[:, 3])))])
        self.waypoints = wp
        self.segment_time = trajectory.segment_time or trajectory.duration / (len(wp) - 1)

    def table(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros((t.size, 18))
        for i, ti in enumerate(t.tolist()):  # piecewise: per time (few thousand rows)
            out[i] = np.concatenate(self.at(ti))
        return out

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        wp, T = self.waypoints, self.segment_time
        k = min(int(t // T), len(wp) - 2)
        b, bd, bdd = _smoothstep((t - k * T) / T)
        delta = wp[k + 1] - wp[k]
        eta, d, dd = np.zeros(6), np.zeros(6), np.zeros(6)
        eta[[0, 1, 2, 5]] = wp[k] + b * delta
        d[[0, 1, 2, 5]] = delta * bd / T
        dd[[0, 1, 2, 5]] = delta * bdd / T**2
        return eta, d, dd


def _fixed_heading_only(heading: str | None) -> bool:
    return heading == "fixed"


@dataclass(frozen=True)
class TrajectoryKind:
    """One value of `trajectory.kind`: its path, the keys it requires besides `kind` and `duration`,
    and whether `heading_deg` is used given the `heading` mode (a used angle is checked for radians)."""

    name: str
    path: type[Path]
    required: tuple[str, ...] = ()
    uses_heading_deg: Callable[[str | None], bool] = lambda heading: False


TRAJECTORY_KINDS: dict[str, TrajectoryKind] = {
    k.name: k
    for k in (
        TrajectoryKind("helix", Helix, uses_heading_deg=_fixed_heading_only),
        TrajectoryKind("circle", Circle, uses_heading_deg=_fixed_heading_only),
        TrajectoryKind("hold", Hold, uses_heading_deg=lambda heading: True),
        TrajectoryKind("waypoints", Waypoints, required=("waypoints",)),
    )
}


class Reference:
    """eta_d(t) and its first two derivatives for one Trajectory (see the module docstring)."""

    def __init__(self, trajectory: Trajectory):
        self.traj = trajectory
        self.path = TRAJECTORY_KINDS[trajectory.kind].path(trajectory)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.path.at(t)

    def table(self, times: np.ndarray) -> np.ndarray:
        """The reference at every time of `times`: (len, 19) rows [eta_d | eta_d' | eta_d'' | t], the
        same numbers as calling the reference at each t (the same float operations, vectorised)."""
        t = np.asarray(times, dtype=float)
        out = np.zeros((t.size, 19))
        out[:, :18] = self.path.table(t)
        out[:, 18] = t
        return out
