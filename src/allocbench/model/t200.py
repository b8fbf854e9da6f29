"""Blue Robotics T200 thruster: measured thrust and current vs PWM and supply voltage.

Data: `data/t200/T200-<V>V.csv`, one sheet per supply V in {10, 12, 14, 16, 18, 20} V, PWM 1100..1900 us in
4 us steps (1500 = stop); thrust F = force_kgf * 9.80665 N (negative = reverse), current I in A.

Model, built once at load (`t200_curves()`):

* in PWM, each sheet is interpolated by shape-preserving PCHIP (monotone between samples, no overshoot:
  every value lies between its two neighbouring samples) and tabulated on the 1 us grid 1100..1900
  (`pwm_grid`, `thrust_table`, `current_table`: 801 x 6);
* in voltage, linearly between the two neighbouring sheets: X(p, v) = (1 - w) X(p, V_j) + w X(p, V_j+1),
  w = (v - V_j) / (V_j+1 - V_j). A supply outside [10, 20] V raises ValueError.

Dead band: the measured thrust (and current) is exactly 0 on a PWM interval around 1500 that narrows with
the supply: 1460..1540 us at 10 V, 1464..1536 at 12 V, 1468..1532 at 14 V, 1472..1528 at 16 and 18 V,
1476..1528 at 20 V (`dead_band`).

Monotonicity: the data are not strictly monotone in PWM. Outward from the dead band one sample falls back
by 0.045 N at 10 V (1700 us), by 0.126 N and 0.133 N at 12 V (1100 and 1896 us), by 0.030 N at 14 V
(1900 us) and by 0.133 N at 18 V (1128 us); 16 V and 20 V are monotone. The inverse therefore follows the
running maximum of the thrust outward from 1500 on the forward side and the running minimum on the reverse
side; that monotone curve differs from the data by at most 0.134 N, from a dip until the thrust recovers
(`InverseTable`).

Electrical power P = v I (one thruster). `power_of_thrust` follows the monotone curve continuously;
`convex_power_envelope` is the lower convex hull of (F, P) at v, a convex piecewise-linear under-estimate for
a power-optimal allocator. At the six sheets its largest gap below the data is 3.2 W (10 V) to 17.7 W
(18 V), 1.2-3.5 % of the sheet's full power.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files

import numpy as np
from scipy.interpolate import PchipInterpolator

KGF_N = 9.80665
VOLTAGES = (10, 12, 14, 16, 18, 20)
PWM_MIN, PWM_STOP, PWM_MAX = 1100, 1500, 1900


@dataclass(frozen=True)
class InverseTable:
    """Candidate PWMs of the inverse at one supply and PWM resolution, thrust strictly increasing.

    The resolution grid 1500 + k r (clipped to 1100..1900) is reduced to its records: 1500, each forward PWM
    whose thrust exceeds that of every grid PWM between it and 1500, each reverse PWM whose thrust is below
    that of every grid PWM between it and 1500 (the running max / min outward from the dead band). Skipped
    are the rest of the dead band (thrust 0, like 1500) and the PWMs from a dip until the thrust recovers (a
    record nearer to 1500 gives at least as much thrust). `bounds` are the midpoints
    between neighbouring thrusts, so `index(f)` is the nearest candidate; a tie goes to the PWM nearer 1500
    (the negative midpoints are moved one float down for that).
    """

    pwm: np.ndarray  # (m,) us
    thrust: np.ndarray  # (m,) N, strictly increasing
    current: np.ndarray  # (m,) A
    bounds: np.ndarray  # (m - 1,) N

    def index(self, f):
        """Index of the candidate nearest to thrust f (array or scalar)."""
        return self.bounds.searchsorted(f)


@dataclass(frozen=True)
class PowerEnvelope:
    """Convex piecewise-linear P(f) <= measured P, vertices (thrust, power); np.interp between them.

    `max_gap_w` = max over the 1 us table of P_data - P_env(F_data); `max_gap_pct` the same gap in percent of
    the data's largest power at that supply.
    """

    thrust: np.ndarray  # (m,) N, increasing, contains 0
    power: np.ndarray  # (m,) W
    max_gap_w: float
    max_gap_pct: float

    def __call__(self, f):
        return np.interp(f, self.thrust, self.power)


@dataclass(frozen=True, eq=False)
class T200Curves:
    """The six measured sheets and their 1 us PCHIP tables; columns follow `voltages`."""

    voltages: np.ndarray  # (6,) V
    pwm_data: np.ndarray  # (201,) us, measured PWMs
    thrust_data: np.ndarray  # (201, 6) N
    current_data: np.ndarray  # (201, 6) A
    pwm_grid: np.ndarray  # (801,) us, 1100..1900
    thrust_table: np.ndarray  # (801, 6) N
    current_table: np.ndarray  # (801, 6) A
    thrust_pchip: PchipInterpolator
    current_pchip: PchipInterpolator

    def voltage_weights(self, v: float) -> tuple[int, float]:
        """(j, w): X(v) = (1 - w) X[:, j] + w X[:, j + 1]; ValueError outside [10, 20] V."""
        _check_voltage(v)
        V = self.voltages
        j = min(int(np.searchsorted(V, v, side="right")) - 1, len(V) - 2)
        return j, (v - V[j]) / (V[j + 1] - V[j])

    def _at(self, table, pchip, pwm, v):
        j, w = self.voltage_weights(v)
        pwm = np.asarray(pwm, dtype=float)
        if pwm.size and not (pwm.min() >= PWM_MIN and pwm.max() <= PWM_MAX):
            raise ValueError(f"T200 PWM must be within [{PWM_MIN}, {PWM_MAX}] us")
        k = pwm - PWM_MIN
        rows = table[k.astype(np.intp)] if np.array_equal(k, np.round(k)) else pchip(pwm)
        return (1.0 - w) * rows[..., j] + w * rows[..., j + 1]

    def thrust(self, pwm, v: float):
        """Thrust in N at PWM `pwm` (us, 1100..1900; non-integer: PCHIP) and supply v."""
        return self._at(self.thrust_table, self.thrust_pchip, pwm, v)

    def current(self, pwm, v: float):
        """Current in A of one thruster at PWM `pwm` and supply v."""
        return self._at(self.current_table, self.current_pchip, pwm, v)

    def thrust_range(self, v: float) -> tuple[float, float]:
        """(f_min, f_max) in N: extremes of the thrust at v (not always at 1100 / 1900 us)."""
        col = self.thrust(self.pwm_grid, v)
        return float(col.min()), float(col.max())

    def dead_band(self, v: float) -> tuple[int, int]:
        """(pwm_lo, pwm_hi) in us: the 1 us interval around 1500 on which the thrust at v is exactly 0."""
        col = self.thrust(self.pwm_grid, v)
        k0 = PWM_STOP - PWM_MIN
        moving = np.flatnonzero(col != 0.0)
        lo = moving[moving < k0].max() + 1
        hi = moving[moving > k0].min() - 1
        return int(self.pwm_grid[lo]), int(self.pwm_grid[hi])

    def inverse_table(self, v: float, resolution_us: float = 1.0) -> InverseTable:
        """The inverse's candidates at supply v and PWM resolution (cached per (v, resolution))."""
        return _inverse_table(self, v, resolution_us)

    def pwm_for_thrust(self, f, v: float, resolution_us: float = 1.0):
        """PWM on the grid 1500 + k resolution_us (clipped to 1100..1900) whose thrust at v is nearest to f.

        Ties go to the PWM nearer 1500, so f = 0 gives 1500; the search runs on the monotone records
        (`InverseTable`).
        """
        table = self.inverse_table(v, resolution_us)
        return table.pwm[table.index(f)]

    def produced_thrust(self, f_cmd, v: float, resolution_us: float = 1.0):
        """Thrust in N the T200 really produces for a command f_cmd: thrust(pwm_for_thrust(f_cmd))."""
        table = self.inverse_table(v, resolution_us)
        return table.thrust[table.index(f_cmd)]

    def power_of_thrust(self, f, v: float):
        """Electrical power in W to produce thrust f at v: v I, I linear in f between the 1 us records.

        Continuous in f; f outside thrust_range(v) is clipped to it.
        """
        table = self.inverse_table(v)
        return v * np.interp(f, table.thrust, table.current)

    def convex_power_envelope(self, v: float) -> PowerEnvelope:
        """Lower convex hull of the points (F(p), v I(p)) of the 1 us table at v.

        (0, 0) is a vertex (the dead band has P = 0 and elsewhere P > 0), so the reverse and forward
        branches join at f = 0; the slopes are non-decreasing and the hull lies on or below every point.
        """
        f = self.thrust(self.pwm_grid, v)
        p = v * self.current(self.pwm_grid, v)
        hull = _lower_hull(f, p)
        env = np.interp(f, f[hull], p[hull])
        gap = float(np.max(p - env))
        return PowerEnvelope(thrust=f[hull], power=p[hull], max_gap_w=gap, max_gap_pct=100.0 * gap / p.max())


def _check_voltage(v: float) -> None:
    if not VOLTAGES[0] <= v <= VOLTAGES[-1]:
        raise ValueError(f"T200 supply voltage {v:g} V is outside the measured range [{VOLTAGES[0]}, {VOLTAGES[-1]}] V")


def _lower_hull(x: np.ndarray, y: np.ndarray) -> list[int]:
    """Indices of the lower convex hull of the points (x, y), x increasing (Andrew's monotone chain)."""
    hull: list[int] = []
    for i in np.lexsort((y, x)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a]) > 0:
                break
            hull.pop()
        hull.append(int(i))
    return hull


@lru_cache(maxsize=256)
def _inverse_table(curves: T200Curves, v: float, resolution_us: float) -> InverseTable:
    _check_voltage(v)
    if not (math.isfinite(resolution_us) and resolution_us > 0):
        raise ValueError(f"T200 PWM resolution must be a positive number of us, got {resolution_us!r}")
    k_max = math.ceil((PWM_STOP - PWM_MIN) / resolution_us)
    grid = np.unique(np.clip(PWM_STOP + np.arange(-k_max, k_max + 1) * resolution_us, PWM_MIN, PWM_MAX))
    f = curves.thrust(grid, v)
    k0 = int(np.searchsorted(grid, PWM_STOP))
    fwd = f[k0:]
    rev = f[k0::-1]
    keep_fwd = np.r_[True, fwd[1:] > np.maximum.accumulate(fwd)[:-1]]
    keep_rev = np.r_[True, rev[1:] < np.minimum.accumulate(rev)[:-1]]
    keep = np.r_[keep_rev[:0:-1], keep_fwd]
    pwm, thrust = grid[keep], f[keep]
    mid = 0.5 * (thrust[:-1] + thrust[1:])
    bounds = np.where(mid < 0.0, np.nextafter(mid, -np.inf), mid)
    return InverseTable(
        pwm=_frozen(pwm), thrust=_frozen(thrust), current=_frozen(curves.current(pwm, v)), bounds=_frozen(bounds)
    )


def _read_sheet(volts: int) -> dict[str, np.ndarray]:
    text = (files("allocbench") / "data" / "t200" / f"T200-{volts}V.csv").read_text()
    names = text.splitlines()[0].strip().split(",")
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1)
    return {name: data[:, i] for i, name in enumerate(names)}


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@lru_cache(maxsize=1)
def t200_curves() -> T200Curves:
    """The T200 curves from the package data, loaded and tabulated once."""
    sheets = [_read_sheet(v) for v in VOLTAGES]
    pwm = sheets[0]["pwm_us"]
    if not all(np.array_equal(s["pwm_us"], pwm) for s in sheets):
        raise ValueError("T200 data: the sheets do not share one PWM column")
    thrust = np.column_stack([s["force_kgf"] for s in sheets]) * KGF_N
    current = np.column_stack([s["current_A"] for s in sheets])
    thrust_pchip = PchipInterpolator(pwm, thrust, axis=0)
    current_pchip = PchipInterpolator(pwm, current, axis=0)
    grid = np.arange(PWM_MIN, PWM_MAX + 1, dtype=float)
    return T200Curves(
        voltages=_frozen(np.array(VOLTAGES, dtype=float)),
        pwm_data=_frozen(pwm),
        thrust_data=_frozen(thrust),
        current_data=_frozen(current),
        pwm_grid=_frozen(grid),
        thrust_table=_frozen(thrust_pchip(grid)),
        current_table=_frozen(current_pchip(grid)),
        thrust_pchip=thrust_pchip,
        current_pchip=current_pchip,
    )
