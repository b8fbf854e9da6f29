"""The end of a flight (sim.finish): the timeseries frame built in one construction keeps the schema of
the former column-by-column one, and the metrics read from the recorder's arrays equal the metrics read
back from the frame."""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import allocbench as ab
from allocbench.model.thrusters import configuration_matrix
from allocbench.sim.finish import _EREF, _FCMD, _T, _TACT, _TALLOC, _Recorder, timeseries_columns
from allocbench.sim.metrics import Recorded, compute_metrics
from conftest import SCENARIOS, dump_toml, scenario_data, short

NAMES = ("T1", "T2", "T3")


def _recorder(steps: int = 7) -> _Recorder:
    rng = np.random.default_rng(3)
    rec = _Recorder(steps + 2, len(NAMES))  # two rows never flown
    rec.rows[:] = rng.normal(size=rec.rows.shape)
    rec.solve_ns[:] = rng.integers(1, 10**6, size=steps + 2)
    rec.iterations[:steps] = [3, -1, 0, 7, -1, 2**62, 1]
    rec.status = ["solved", "failed", "max_iterations", "solved", "failed", "solved", "solved"]
    rec.count = steps
    return rec


def _former_frame(rec: _Recorder, gap: np.ndarray, err: np.ndarray, extra: dict) -> pd.DataFrame:
    """The construction the results schema was defined by: a float frame, then the non-float columns
    inserted one by one, the optimality and supply columns appended."""
    k, n = rec.count, rec.n
    cols = timeseries_columns(NAMES)
    keep = np.r_[_T, _EREF:_TALLOC, _TACT : _FCMD + 2 * n]
    df = pd.DataFrame(rec.rows[:k, keep], columns=[cols[0]] + cols[4:-2])
    df.insert(1, "solve_time_ns", rec.solve_ns[:k])
    iterations = rec.iterations[:k].copy()
    df.insert(2, "iterations", pd.arrays.IntegerArray(iterations, iterations < 0))
    df.insert(3, "status", pd.Categorical(rec.status[:k]))
    df["cost_gap_rel"] = gap
    df["thrust_error_N"] = err
    return pd.concat([df, pd.DataFrame(extra)], axis=1) if extra else df


def _schema(df: pd.DataFrame):
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return pq.read_schema(io.BytesIO(buf.getvalue()))


@pytest.mark.parametrize("with_extra", [False, True])
def test_the_frame_keeps_the_former_columns_dtypes_and_parquet_schema(with_extra):
    rec = _recorder()
    k = rec.count
    gap, err = np.linspace(0.0, 1.0, k), np.linspace(2.0, 3.0, k)
    extra = {f"f_min.{t}": np.full(k, -1.0 - i) for i, t in enumerate(NAMES)} if with_extra else {}
    extra |= {"bus_voltage_V": np.linspace(16.0, 15.0, k)} if with_extra else {}
    ts, recorded = rec.timeseries(NAMES, gap, err, extra or None)
    former = _former_frame(rec, gap, err, extra)
    assert list(ts.columns) == list(former.columns)
    assert ts.columns.dtype == former.columns.dtype
    assert list(ts.dtypes) == list(former.dtypes)
    pd.testing.assert_frame_equal(ts, former, check_exact=True)  # the same values, copied, not computed
    assert _schema(ts).equals(_schema(former), check_metadata=True)
    assert recorded.failed.tolist() == [s == "failed" for s in rec.status]
    assert np.isnan(recorded.series["iterations"][[1, 4]]).all()
    assert recorded.series["iterations"][5] == float(2**62)
    assert recorded.blocks["f_act"].shape == (k, len(NAMES))


def test_the_status_column_of_a_single_status():
    rec = _recorder()
    rec.status = ["solved"] * rec.count
    ts, _ = rec.timeseries(NAMES, np.zeros(rec.count), np.zeros(rec.count))
    assert ts["status"].cat.categories.tolist() == ["solved"]
    assert ts["status"].dtype == pd.Categorical(rec.status).dtype


def _metrics_agree(run, scenario) -> None:
    """Every metric of the run (from the recorder's arrays) against the metrics of its frame, to 1e-12
    relative (the same formulas on the same values; the tolerance only covers the memory layout)."""
    again = compute_metrics(run.timeseries, scenario)
    assert list(again) == list(run.metrics)
    for key, value in run.metrics.items():
        if math.isnan(value):
            assert math.isnan(again[key]), key
        else:
            assert again[key] == pytest.approx(value, rel=1e-12, abs=1e-300), key
    frame = Recorded.from_frame(run.timeseries)
    assert frame.steps == len(run.timeseries)


def test_metrics_from_the_arrays_equal_the_metrics_of_the_frame(circle_data):
    data = short(circle_data, 1.5)
    data["faults"] = [{"thruster": "T5", "kind": "off", "time": 0.5}]
    scenario = ab.parse_scenario(dump_toml(data), "finish")
    run = ab.simulate(scenario, "admm")
    assert run.timeseries["iterations"].notna().any()
    _metrics_agree(run, scenario)


def test_metrics_from_the_arrays_on_a_t200_flight():
    data = short(scenario_data(SCENARIOS / "bluerov2_heavy_t200_circle_current.toml"), 0.5)
    scenario = ab.parse_scenario(dump_toml(data), "finish-t200")
    run = ab.simulate(scenario, "wls")
    assert "bus_voltage_V" in run.timeseries.columns
    assert not math.isnan(run.metrics["peak_current_A"])
    _metrics_agree(run, scenario)


def test_configuration_matrix_is_direction_and_moment_of_each_thruster(circle):
    K = configuration_matrix(circle)
    units = circle.thrusters.units
    assert K.shape == (6, len(units))
    for i, u in enumerate(units):
        (rx, ry, rz), (dx, dy, dz) = u.position, u.direction
        moment = [ry * dz - rz * dy, rz * dx - rx * dz, rx * dy - ry * dx]
        np.testing.assert_allclose(K[:, i], [dx, dy, dz, *moment], rtol=0, atol=1e-15)


def test_the_solve_time_column_can_be_named_at_construction():
    rec = _recorder()
    k = rec.count
    ts, recorded = rec.timeseries(NAMES, np.zeros(k), np.ones(k), solve_time_column="batch_solve_time_ns")
    former = _former_frame(rec, np.zeros(k), np.ones(k), {}).rename(columns={"solve_time_ns": "batch_solve_time_ns"})
    pd.testing.assert_frame_equal(ts, former, check_exact=True)
    assert _schema(ts).equals(_schema(former), check_metadata=True)
    assert recorded.series["solve_time_ns"].tolist() == rec.solve_ns[:k].astype(float).tolist()
