"""A local pool of worker processes for many independent tasks (the sweep's local executor), with a
per-task time limit and crash handling.

Each worker is a spawned interpreter (never "fork": see execution.isolate) that ignores Ctrl-C (the
parent's business), dies with the process that started it (isolate.die_with_parent), and imports and
warms up the closed loop once. Before it runs a task it reports (task key, its pid) on a queue written
synchronously, so the parent knows which tasks had started when a worker dies.

run_pool(tasks, fn, ...) calls on_result(task, result) in this process as tasks finish:
- fn(task) returned: its result; fn raised: failure(task, "error", "task failed: <type>: <message>");
- a task that ran past `timeout` seconds from its start: its worker is ended (isolate.end_process) and
  the task gets failure(task, "timeout", message);
- a worker that died on its own breaks the pool: tasks that had not started (or were innocent
  bystanders of a killed one) go to a fresh pool, the ones that were running when it died go to the
  caller's on_lost (which may re-run them one at a time in isolated processes);
- two pools in a row that break before any task started raise PoolStartupError.
Ctrl-C (any exception in the parent) ends the workers that were running a task, then re-raises.
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .isolate import end_process

POLL_S = 0.2  # how often the parent looks at deadlines and Ctrl-C

Task = dict[str, Any]
Failure = Callable[[Task, str, str], dict[str, Any]]

_START_QUEUE = None


class PoolStartupError(RuntimeError):
    """The worker processes die at start-up, before running any task."""


def _pool_init(queue, parent: int) -> None:
    """Worker start-up: Ctrl-C is the parent's business, and the worker dies with the process
    `parent` (isolate.die_with_parent); import and warm up once."""
    import signal

    from .isolate import die_with_parent

    global _START_QUEUE
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)
    _START_QUEUE = queue
    from ..dynamics import warm_up
    from ..sim.loop import simulate  # noqa: F401

    warm_up()


def _pool_call(fn: Callable[[Task], dict[str, Any]], key: str, task: Task) -> dict[str, Any]:
    """Worker side of one task: say it started (key, pid), then run it."""
    if _START_QUEUE is not None:
        _START_QUEUE.put((key, os.getpid()))
    return fn(task)


class _Pool:
    """One ProcessPoolExecutor and what the parent knows of its tasks (started, killed, suspects)."""

    def __init__(self, ctx, workers: int, fn, key: Callable[[Task], str], what: str):
        from concurrent.futures import ProcessPoolExecutor

        self.starts = ctx.SimpleQueue()  # written synchronously: a task that crashed had said it started
        self.pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_pool_init, initargs=(self.starts, os.getpid())
        )
        self.fn, self.key, self.what = fn, key, what
        self.inflight: dict[Any, Task] = {}
        self.started: dict[str, tuple[int, float]] = {}  # key -> (pid, monotonic start)
        self.killed: dict[str, str] = {}  # key -> timeout message
        self.suspects: list[Task] = []
        self.broken = False

    def submit(self, task: Task) -> None:
        self.inflight[self.pool.submit(_pool_call, self.fn, self.key(task), task)] = task

    def collect(self, pending: deque, on_result, failure: Failure) -> None:
        """Wait up to POLL_S for a task to finish; hand out what finished."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        done, _ = wait(list(self.inflight), timeout=POLL_S, return_when=FIRST_COMPLETED)
        while not self.starts.empty():
            key, pid = self.starts.get()
            self.started[key] = (pid, time.monotonic())
        for fut in done:
            task = self.inflight.pop(fut)
            key = self.key(task)
            try:
                result = fut.result()
            except BrokenProcessPool:
                self.broken = True
                if key in self.killed:
                    on_result(task, failure(task, "timeout", self.killed[key]))
                elif key in self.started and not self.killed:
                    self.suspects.append(task)
                else:
                    pending.appendleft(task)  # had not started, or an innocent bystander
                continue
            except Exception as exc:  # the task function itself failed (a bug)
                result = failure(task, "error", f"{self.what} failed: {type(exc).__name__}: {exc}")
            on_result(task, result)

    def end_overdue(self, timeout: float) -> None:
        """End the worker of every task running for more than `timeout` s."""
        now = time.monotonic()
        for task in self.inflight.values():
            key = self.key(task)
            if key in self.started and key not in self.killed and now - self.started[key][1] > timeout:
                self.killed[key] = f"the {self.what} ran past the {timeout:g} s limit; its worker process was killed"
                end_process(self.started[key][0])

    def abort(self) -> None:
        """No worker outlives the parent (Ctrl-C): end those running a task."""
        running = {self.key(t) for t in self.inflight.values()}
        for key, (pid, _) in self.started.items():
            if key in running:
                end_process(pid)
        self.pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        self.starts.close()


def run_pool(
    tasks: list[Task],
    fn: Callable[[Task], dict[str, Any]],
    *,
    workers: int,
    timeout: float | None,
    key: Callable[[Task], str],
    on_result: Callable[[Task, dict[str, Any]], None],
    failure: Failure,
    on_lost: Callable[[list[Task]], None],
    what: str = "task",
) -> None:
    """Run fn(task) for every task on `workers` local processes (module docstring); `fn` must be a
    module-level function (it is pickled), `key(task)` a unique name of the task, `what` names a task
    in the messages. After each pool that a worker's death broke, on_lost(tasks) gets the tasks that
    were running then (not reported to on_result)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    pending = deque(tasks)
    dead_pools = 0  # consecutive pools that broke before any task started
    while pending:
        pool = _Pool(ctx, workers, fn, key, what)
        try:
            while (pending and not pool.broken) or pool.inflight:
                while pending and not pool.broken and len(pool.inflight) < workers:
                    pool.submit(pending.popleft())
                pool.collect(pending, on_result, failure)
                if timeout is not None:
                    pool.end_overdue(timeout)
        except BaseException:
            pool.abort()
            raise
        pool.close()
        dead_pools = dead_pools + 1 if pool.broken and not pool.started else 0
        if dead_pools >= 2:
            raise PoolStartupError("the local worker processes die at start-up, before running any " + what)
        if pool.suspects:
            on_lost(pool.suspects)


# --------------------------------------------------------------------------------------------
# How many workers: the cores this process may use, and the memory a task needs

# Peak resident memory of a flight, in bytes per value of its timeseries (steps x columns), measured with
# benchmarks/memory_per_step.py (its docstring has the commands): the rise of
# ru_maxrss (resource.getrusage) of one process over a warmed-up interpreter, flying the CI helix
# (scenarios/ci/bluerov2_heavy_circle_current.toml, BlueROV2 Heavy: 52 columns, dt = 0.01 s) with `pinv`
# at two durations, the difference divided by the difference in values (2,270 B per step):
#   one flight (sweep.cells.run_cell, the per-cell path): 300 s 86 MB, 600 s 155 MB, 1200 s 289 MB
#     -> FLYING_BYTES_PER_VALUE (2,300 B per step, 5.5x the 8 B of the timeseries values alone);
#   a lockstep batch (sim.lockstep.simulate_many): 8 x 60 s 89 MB, 8 x 300 s 315 MB, 16 x 300 s 547 MB
#     -> LOCKSTEP_BYTES_PER_VALUE per flight of the batch (1,180 and 965 B per flight-step);
#   each further allocator of the task (`wls` after `pinv`: its finished flights are held until the cell
#     is written): +45 MB for one 600 s flight, +120 MB for 8 x 300 s -> HELD_BYTES_PER_VALUE (755 B per step).
# WORKER_BYTES: ru_maxrss of the warmed-up interpreter itself (279 MB). Measured at commit 4e6aa85 on a 2-core
# AMD EPYC (Linux, the project venv).
FLYING_BYTES_PER_VALUE = 44
LOCKSTEP_BYTES_PER_VALUE = 23
HELD_BYTES_PER_VALUE = 15
WORKER_BYTES = 300 * 1000**2
MEMORY_SHARE = 0.8  # of the memory available that the workers may take together


def task_bytes(flights: int, steps: int, columns: int, allocators: int, lockstep: bool) -> int:
    """Estimated peak memory of a worker flying one task of `flights` flights (cells) of `steps` steps and
    `columns` timeseries columns, once per allocator: WORKER_BYTES + flights x steps x columns x
    (flying + (allocators - 1) x HELD_BYTES_PER_VALUE), flying = LOCKSTEP_BYTES_PER_VALUE for a lockstep
    batch, else FLYING_BYTES_PER_VALUE."""
    flying = LOCKSTEP_BYTES_PER_VALUE if lockstep else FLYING_BYTES_PER_VALUE
    per_value = flying + max(0, allocators - 1) * HELD_BYTES_PER_VALUE
    return WORKER_BYTES + flights * steps * columns * per_value


def available_memory(meminfo: str = "/proc/meminfo", cgroup: str = "/sys/fs/cgroup") -> int | None:
    """Bytes this process may still allocate: MemAvailable of `meminfo`, capped by a cgroup v2 limit
    (memory.max - memory.current); None when neither can be read."""
    found: list[int] = []
    try:
        for line in Path(meminfo).read_text(encoding="ascii").splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = Path(cgroup, "memory.max").read_text(encoding="ascii").strip()
        if limit != "max":
            found.append(int(limit) - int(Path(cgroup, "memory.current").read_text(encoding="ascii")))
    except (OSError, ValueError):
        pass
    return max(0, min(found)) if found else None


def worker_cap(requested: int, cores: int, need: int, memory: int | None) -> tuple[int, str | None]:
    """(the workers to start, or the reason they are fewer than `requested`): at most `cores`, and at most
    MEMORY_SHARE x `memory` / `need` (each worker's peak, task_bytes), at least one."""
    n, why = requested, None
    if n > cores:
        n, why = cores, f"{cores} cores this process may use"
    if memory is not None and need > 0:
        fit = max(1, int(MEMORY_SHARE * memory // need))
        if fit < n:
            n, why = fit, f"{_gb(memory)} of memory available, about {_gb(need)} per worker"
    return n, why


def _gb(n: float) -> str:
    return f"{n / 1000**3:.1f} GB"
