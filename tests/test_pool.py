"""execution.pool.run_pool: results, a task that raises, one past its time limit, a worker that dies."""

from __future__ import annotations

import os
import time

import pytest

from allocbench.execution.pool import run_pool


def _act(task: dict) -> dict:
    """The pool's task function (module level: the spawned workers unpickle it)."""
    if task["do"] == "raise":
        raise ValueError("nope")
    if task["do"] == "sleep":
        time.sleep(60)
    if task["do"] == "die":
        os._exit(3)
    return {"value": task["value"], "pid": os.getpid()}


def _failure(task: dict, status: str, message: str) -> dict:
    return {"status": status, "message": message}


def _run(tasks: list[dict], workers: int, timeout: float | None):
    results: dict[str, dict] = {}
    lost: list[list[str]] = []
    run_pool(
        tasks,
        _act,
        workers=workers,
        timeout=timeout,
        key=lambda t: t["key"],
        on_result=lambda t, r: results.__setitem__(t["key"], r),
        failure=_failure,
        on_lost=lambda ts: lost.append([t["key"] for t in ts]),
        what="cell",
    )
    return results, lost


def test_results_and_a_failing_task_function():
    tasks = [{"key": "a", "do": "ok", "value": 1.5}, {"key": "b", "do": "raise", "value": 0}]
    results, lost = _run(tasks, workers=2, timeout=None)
    assert results["a"]["value"] == 1.5 and results["a"]["pid"] != os.getpid()
    assert results["b"] == {"status": "error", "message": "cell failed: ValueError: nope"}
    assert lost == []


def test_a_task_past_the_limit_is_a_timeout_and_its_worker_is_ended():
    tasks = [{"key": "slow", "do": "sleep", "value": 0}, {"key": "after", "do": "ok", "value": 2.0}]
    results, lost = _run(tasks, workers=1, timeout=1.0)
    assert results["slow"] == {
        "status": "timeout",
        "message": "the cell ran past the 1 s limit; its worker process was killed",
    }
    assert results["after"]["value"] == 2.0  # flown by a fresh pool after the kill broke the first one
    assert lost == []


def test_a_dead_worker_gives_its_running_task_to_on_lost_and_the_rest_still_run():
    tasks = [{"key": "dies", "do": "die", "value": 0}, {"key": "next", "do": "ok", "value": 3.0}]
    results, lost = _run(tasks, workers=1, timeout=None)
    assert lost == [["dies"]] and "dies" not in results
    assert results["next"]["value"] == 3.0


@pytest.mark.parametrize(
    "text, limit",
    [("150000 100000\n", 2), ("200000 100000\n", 2), ("50000 100000\n", 1), ("max 100000\n", None), ("", None),
     ("abc 100000\n", None), ("100000 0\n", None)],
)  # fmt: skip
def test_a_cgroup_cpu_quota_caps_the_default_jobs(tmp_path, text, limit):
    """cpu.max "quota period" (cgroup v2): ceil(quota / period) cores; no quota, no file or garbage: None."""
    from allocbench.execution.runner import cgroup_cpu_limit

    f = tmp_path / "cpu.max"
    f.write_text(text)
    assert cgroup_cpu_limit(str(f)) == limit
    assert cgroup_cpu_limit(str(tmp_path / "missing")) is None
