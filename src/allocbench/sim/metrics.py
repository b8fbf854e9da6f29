"""Run metrics (DESIGN §7), computed from a recorded timeseries alone.

Conventions: f_cmd is the allocator's command, f_act the thrust produced (after faults and lag).
- at a bound: |f_cmd - bound| <= 1e-4 (f_max - f_min)
- thrust_variation_N = sum_k sum_i |f_cmd[k] - f_cmd[k-1]|
- thrust_reversals: sign changes of f_cmd with hysteresis, ignoring |f| < 1 % of max(|f_min|, f_max)
- energies integrate f_act with the rectangle rule over the control period dt
- optimality metrics exclude failed steps (they are counted in failed_steps)
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..model.scenario import Scenario
from ..model.thrusters import configuration_matrix, electrical_power, thrust_limits

UNITS = {
    "position_rmse_m": "m", "position_max_m": "m", "attitude_rmse_deg": "deg",
    "wrench_error_force_rms_N": "N", "wrench_error_moment_rms_Nm": "N m",
    "saturation_fraction": "1", "energy_quadratic_N2s": "N^2 s", "energy_electrical_J": "J",
    "thrust_variation_N": "N", "thrust_reversals": "1",
    "solve_time_p50_us": "us", "solve_time_p90_us": "us", "solve_time_p99_us": "us",
    "solve_time_max_us": "us", "solve_time_mean_us": "us",
    "iterations_mean": "1", "iterations_max": "1", "failed_steps": "1", "deadline_misses": "1",
    "cost_gap_rel_max": "1", "thrust_error_max_N": "N", "setup_time_ms": "ms",
}
SATURATION_TOL = 1e-4
REVERSAL_DEAD_BAND = 0.01


def columns(ts: pd.DataFrame, prefix: str) -> np.ndarray:
    """The block of columns '<prefix>.*' as an array, in column order."""
    cols = [c for c in ts.columns if c.startswith(prefix + ".")]
    return ts[cols].to_numpy(dtype=float)


def attitude_errors_rad(eta_ref: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Angle of R_ref^T R per row, from zyx Euler angles (rows of 6)."""
    from ..model.rotations import rotation_angle_between

    return rotation_angle_between(eta_ref[:, 3:], eta[:, 3:])


def count_reversals(f: np.ndarray, band: np.ndarray) -> int:
    """Sign changes per column of f, outside a dead band |f| < band (hysteresis)."""
    total = 0
    for i in range(f.shape[1]):
        sign = np.where(f[:, i] > band[i], 1, np.where(f[:, i] < -band[i], -1, 0))
        sign = sign[sign != 0]
        total += int(np.count_nonzero(np.diff(sign)))
    return total


def compute_metrics(ts: pd.DataFrame, scenario: Scenario) -> dict[str, float]:
    """Every DESIGN §7 metric from the timeseries (see module docstring for conventions)."""
    dt = scenario.simulation.dt
    K = configuration_matrix(scenario)
    f_min, f_max = thrust_limits(scenario)
    eta_ref, eta = columns(ts, "eta_ref"), columns(ts, "eta")
    tau_des = columns(ts, "tau_des")
    f_cmd, f_act = columns(ts, "f_cmd"), columns(ts, "f_act")
    steps = len(ts)
    m: dict[str, float] = {}
    nan = float("nan")

    pos_err = np.linalg.norm(eta[:, :3] - eta_ref[:, :3], axis=1)
    m["position_rmse_m"] = float(np.sqrt(np.mean(pos_err**2))) if steps else nan
    m["position_max_m"] = float(pos_err.max()) if steps else nan
    att = attitude_errors_rad(eta_ref, eta)
    m["attitude_rmse_deg"] = float(np.degrees(np.sqrt(np.mean(att**2)))) if steps else nan

    werr = f_cmd @ K.T - tau_des
    m["wrench_error_force_rms_N"] = float(np.sqrt(np.mean(np.sum(werr[:, :3] ** 2, axis=1)))) if steps else nan
    m["wrench_error_moment_rms_Nm"] = float(np.sqrt(np.mean(np.sum(werr[:, 3:] ** 2, axis=1)))) if steps else nan

    tol = SATURATION_TOL * (f_max - f_min)
    at_bound = (f_cmd <= f_min + tol) | (f_cmd >= f_max - tol)
    m["saturation_fraction"] = float(np.mean(at_bound.any(axis=1))) if steps else nan
    m["energy_quadratic_N2s"] = float(np.sum(f_act**2) * dt)
    m["energy_electrical_J"] = float(np.sum(electrical_power(f_act, scenario.thrusters.power)) * dt)
    m["thrust_variation_N"] = float(np.abs(np.diff(f_cmd, axis=0)).sum())
    band = REVERSAL_DEAD_BAND * np.maximum(np.abs(f_min), np.abs(f_max))
    m["thrust_reversals"] = float(count_reversals(f_cmd, band))

    t_us = ts["solve_time_ns"].to_numpy(dtype=float) / 1e3
    for q, name in ((50, "p50"), (90, "p90"), (99, "p99")):
        m[f"solve_time_{name}_us"] = float(np.percentile(t_us, q)) if steps else nan
    m["solve_time_max_us"] = float(t_us.max()) if steps else nan
    m["solve_time_mean_us"] = float(t_us.mean()) if steps else nan

    it = ts["iterations"].to_numpy(dtype=float, na_value=np.nan)
    has_it = np.isfinite(it)
    m["iterations_mean"] = float(it[has_it].mean()) if has_it.any() else nan
    m["iterations_max"] = float(it[has_it].max()) if has_it.any() else nan
    failed = (ts["status"].astype(str) == "failed").to_numpy()
    m["failed_steps"] = float(failed.sum())
    m["deadline_misses"] = float(np.count_nonzero(t_us > dt * 1e6))

    ok = ~failed
    gap = ts["cost_gap_rel"].to_numpy(dtype=float)[ok]
    err = ts["thrust_error_N"].to_numpy(dtype=float)[ok]
    m["cost_gap_rel_max"] = float(np.max(gap)) if gap.size and np.isfinite(gap).all() else nan
    m["thrust_error_max_N"] = float(np.max(err)) if err.size and np.isfinite(err).all() else nan
    return m
