"""The results folder's write helpers: the timeseries table built column by column is the table
DataFrame.to_parquet writes, and a deferred RunWriter leaves the same folder as one that writes
after every allocator."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from allocbench.results import RunWriter, read_metrics, timeseries_table, write_timeseries
from allocbench.sim.finish import Run, _Recorder

NAMES = ("T1", "T2")


def _frame(k: int = 9) -> pd.DataFrame:
    rng = np.random.default_rng(7)
    rec = _Recorder(k, len(NAMES))
    rec.rows[:] = rng.normal(size=rec.rows.shape)
    rec.rows[2, 5] = np.nan  # a NaN float is stored as null, as the converter does
    rec.solve_ns[:] = rng.integers(1, 10**6, size=k)
    rec.iterations[:] = rng.integers(-1, 5, size=k)
    rec.status = ["solved", "failed", "max_iterations"] * (k // 3)
    rec.count = k
    ts, _ = rec.timeseries(NAMES, np.full(k, np.nan), rng.normal(size=k), {"bus_voltage_V": np.linspace(16, 15, k)})
    return ts


def test_the_table_is_the_converters_table():
    ts = _frame()
    assert ts["iterations"].isna().any()
    assert timeseries_table(ts).equals(pa.Table.from_pandas(ts, preserve_index=False), check_metadata=True)
    renamed = ts.rename(columns={"solve_time_ns": "batch_solve_time_ns"})  # the lockstep flights' name
    table = timeseries_table(renamed)
    assert table.equals(pa.Table.from_pandas(renamed, preserve_index=False), check_metadata=True)


def test_a_frame_of_other_dtypes_goes_through_the_converter():
    ts = _frame().assign(note="x", flag=True)
    assert timeseries_table(ts).equals(pa.Table.from_pandas(ts, preserve_index=False), check_metadata=True)


def test_the_written_file_reads_back_as_the_frame(tmp_path):
    ts = _frame()
    write_timeseries(tmp_path / "a.parquet", ts)
    ts.to_parquet(tmp_path / "b.parquet", index=False)
    assert pq.read_schema(tmp_path / "a.parquet").equals(pq.read_schema(tmp_path / "b.parquet"), check_metadata=True)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a.parquet"), ts, check_exact=True)
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def _run(scenario, name: str, value: float) -> Run:
    metrics = {"position_rmse_m": value, "failed_steps": 1.0, "cost_gap_rel_max": float("nan")}
    return Run(scenario, name, _frame(), metrics, message=f"{name} flew")


@pytest.mark.parametrize("defer", [False, True])
def test_a_deferred_writer_leaves_the_same_folder(tmp_path, circle, defer):
    folder = tmp_path / "run"
    writer = RunWriter(folder, circle, 123.0, ["cmd"], defer=defer)
    writer.add(_run(circle, "wls", 0.5))
    assert (folder / "metrics.csv").exists() is not defer
    writer.add(_run(circle, "pinv", 0.25))
    writer.add_failure("admm", "error", "could not be built")
    listed = json.loads((folder / "manifest.json").read_text())["allocators"]
    assert list(listed) == ([] if defer else ["wls", "pinv", "admm"])
    writer.close(True, order=["pinv", "wls", "admm"])
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["complete"] is True
    assert list(manifest["allocators"]) == ["pinv", "wls", "admm"]
    assert manifest["allocators"]["admm"]["outcome"] == "error"
    metrics = read_metrics(folder)
    assert metrics["allocator"].tolist() == ["pinv"] * 3 + ["wls"] * 3
    assert metrics["value"].tolist()[:2] == [0.25, 1.0] and np.isnan(metrics["value"].iloc[2])
    assert sorted(p.name for p in (folder / "timeseries").iterdir()) == ["pinv.parquet", "wls.parquet"]


def test_metric_values_are_read_metrics_values(tmp_path, circle):
    from allocbench.results import ResultsError, metric_values

    writer = RunWriter(tmp_path / "run", circle, 1.0, ["cmd"])
    writer.add(_run(circle, "wls", 0.1 + 0.2))  # a value whose text needs all 17 digits
    writer.add(_run(circle, "pinv", 1e-300))
    writer.close(True)
    frame = read_metrics(tmp_path / "run")
    expected: dict[str, dict[str, float]] = {}
    for a, m, v in zip(frame["allocator"], frame["metric"], frame["value"]):
        expected.setdefault(a, {})[m] = v
    got = metric_values(tmp_path / "run")
    assert list(got) == list(expected) == ["wls", "pinv"]
    for a in got:
        assert list(got[a]) == list(expected[a])
        assert np.array_equal(list(got[a].values()), list(expected[a].values()), equal_nan=True)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metrics.csv").write_text("scenario,allocator,metric,value,unit\ns,wls,position_rmse_m,abc,m\n")
    with pytest.raises(ResultsError, match=r"line 2: value 'abc' of 'position_rmse_m' for 'wls' is not a number"):
        metric_values(bad)
    with pytest.raises(ResultsError, match="missing metrics.csv"):
        metric_values(tmp_path)


@pytest.mark.parametrize("order", [None, ["wls", "pinv"]])
def test_deferred_and_immediate_writers_write_the_same_metrics(tmp_path, circle, order):
    texts = []
    for defer in (False, True):
        writer = RunWriter(tmp_path / str(defer), circle, 1.0, ["cmd"], defer=defer)
        writer.add(_run(circle, "wls", 0.5))
        writer.add(_run(circle, "pinv", 0.25))
        writer.add(_run(circle, "wls", 0.75))  # flown again: its old rows go, the new ones come last
        writer.close(True, order=order)
        texts.append((tmp_path / str(defer) / "metrics.csv").read_text())
    assert texts[0] == texts[1]
    first = read_metrics(tmp_path / "True").iloc[0]
    assert (first["allocator"], first["value"]) == (("pinv", 0.25) if order is None else ("wls", 0.75))
