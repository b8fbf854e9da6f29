"""Executors: a local process pool or a Dask cluster. Each calls on_result(task, result) in this
process as cells finish.

Owns what is sweep-specific: a task is a cell (sweep.cells.run_task flies it, batch_failure builds a
failed cell), and the Dask executor. The local pool's process machinery (start-up, per-task time
limit, crash handling, ending workers) is execution.pool's."""

from __future__ import annotations

import contextlib
import os
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from ..execution.pool import POLL_S, PoolStartupError, run_pool
from .cells import _worker_info, run_task, run_task_isolated
from .cells import batch_failure as _cell_failure
from .spec import SweepError

EXECUTORS = ("local", "dask")


def _cell_key(task: dict[str, Any]) -> str:
    return task["cell"]


def _run_local(
    tasks: list[dict], workers: int, timeout: float | None, on_result: Callable[[dict, dict], None], notes: list[str]
) -> None:
    """The cells on a local process pool (execution.pool: per-cell time limit, a crashed worker's cells
    flown again one allocator per isolated process)."""

    def lost(suspects: list[dict]) -> None:
        notes.append(
            f"a local worker process died; {len(suspects)} cell(s) that were running "
            f"({', '.join(t['cell'] for t in suspects)}) were flown again one allocator "
            f"per isolated process"
        )
        for task in suspects:
            on_result(task, run_task_isolated(task, timeout))

    try:
        run_pool(
            tasks,
            run_task,
            workers=workers,
            timeout=timeout,
            key=_cell_key,
            on_result=on_result,
            failure=_cell_failure,
            on_lost=lost,
            what="cell",
        )
    except PoolStartupError:
        raise SweepError(
            [
                "the local worker processes die at start-up, before running any cell (a "
                'script that calls run_sweep needs an `if __name__ == "__main__":` guard: '
                "workers are spawned and import the main module)"
            ]
        ) from None


def _end_worker_process() -> None:
    os._exit(75)


def _processing_on(key, dask_scheduler=None) -> str | None:
    ts = dask_scheduler.tasks.get(key)
    return ts.processing_on.address if ts is not None and ts.processing_on is not None else None


def _dask_client(scheduler: str | None, workers: int | None):
    """(client, cluster or None): a Client of the scheduler at `scheduler`, or of a new LocalCluster."""
    from distributed import Client, LocalCluster

    cluster = None
    try:
        if scheduler:
            try:
                return Client(scheduler, timeout=30), None
            except (OSError, TimeoutError) as exc:
                raise SweepError([f"--scheduler {scheduler}: cannot connect: {exc}"]) from None
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        return Client(cluster), cluster
    except BaseException:
        if cluster is not None:
            cluster.close()
        raise


def _check_dask_workers(client, scheduler: str | None, notes: list[str]) -> None:
    """Wait for a worker, warm every worker up, and note version mismatches and multi-threaded workers."""
    try:
        client.wait_for_workers(1, timeout=120)
    except TimeoutError:
        raise SweepError(
            [f"no Dask worker joined the scheduler {scheduler or '(LocalCluster)'} within 120 s"]
        ) from None
    try:
        infos = client.run(_worker_info)
    except Exception as exc:
        raise SweepError(
            [
                f"the Dask workers cannot run allocbench: {type(exc).__name__}: {exc} "
                "(install allocbench, the same version, on every worker)"
            ]
        ) from None
    import allocbench

    other = sorted({i["allocbench"] for i in infos.values()} - {allocbench.__version__})
    if other:
        notes.append(f"some Dask workers run allocbench {', '.join(other)}, this process {allocbench.__version__}")
    nthreads = client.nthreads()
    if any(n > 1 for n in nthreads.values()):
        notes.append(
            "some Dask workers have more than one thread: cells share a process there, so "
            "solve times are less reliable (start workers with --nthreads 1)"
        )


def _dask_result(fut, task: dict) -> dict[str, Any]:
    """The cell's result from a finished Dask future, or its failure (`crashed` for KilledWorker)."""
    from distributed.scheduler import KilledWorker

    if fut.status == "finished":
        return fut.result()
    exc = fut.exception() if fut.status == "error" else None
    if isinstance(exc, KilledWorker):
        first = str(exc).split(". ")[0].replace(f"task {fut.key!r} ", "the cell ")
        return _cell_failure(task, "crashed", f"the Dask worker process died running this cell (KilledWorker: {first})")
    if isinstance(exc, KeyboardInterrupt):
        raise KeyboardInterrupt
    if exc is not None:
        return _cell_failure(task, "error", f"cell failed on Dask: {type(exc).__name__}: {exc}")
    return _cell_failure(task, "error", f"cell {fut.status} on Dask")


def _end_overdue(client, inflight: dict, timeout: float, on_result: Callable[[dict, dict], None]) -> None:
    """Record as `timeout` every cell submitted more than `timeout` s ago, and end its worker process."""
    now = time.monotonic()
    for fut, (task, t0) in list(inflight.items()):
        if now - t0 <= timeout:
            continue
        del inflight[fut]
        address = None
        with contextlib.suppress(Exception):
            address = client.run_on_scheduler(_processing_on, fut.key)
        fut.cancel()
        if address:
            # A hung solver holds the worker's only thread: end its process (the nanny
            # starts a fresh one). Client.restart_workers waits for the worker to come
            # back under its old address, which a LocalCluster worker never does.
            with contextlib.suppress(Exception):
                client.run(_end_worker_process, workers=[address], wait=False)
        what = (
            f"its worker process ({address}) was ended; its nanny starts a new one" if address else "it was cancelled"
        )
        on_result(task, _cell_failure(task, "timeout", f"the cell ran past the {timeout:g} s limit on Dask; {what}"))


def _run_dask(
    tasks: list[dict],
    scheduler: str | None,
    workers: int | None,
    timeout: float | None,
    on_result: Callable[[dict, dict], None],
    notes: list[str],
) -> None:
    try:
        from distributed import wait
    except ImportError as exc:
        raise SweepError(
            [f"--executor dask needs dask.distributed ({exc}); install it with pip install 'allocbench[dask]'"]
        ) from None
    import uuid

    client, cluster = _dask_client(scheduler, workers)
    try:
        _check_dask_workers(client, scheduler, notes)
        pending = deque(tasks)
        inflight: dict[Any, tuple[dict, float]] = {}
        tag = uuid.uuid4().hex[:8]
        while pending or inflight:
            window = max(1, sum(client.nthreads().values()))
            while pending and len(inflight) < window:
                task = pending.popleft()
                fut = client.submit(run_task, task, key=f"allocbench-cell-{task['cell']}-{tag}", pure=False)
                inflight[fut] = (task, time.monotonic())
            try:
                done = wait(list(inflight), timeout=POLL_S, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                done = set()
            for fut in done:
                task, _ = inflight.pop(fut)
                result = _dask_result(fut, task)
                fut.release()
                on_result(task, result)
            if timeout is not None:
                _end_overdue(client, inflight, timeout, on_result)
    finally:
        with contextlib.suppress(Exception):
            client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()
