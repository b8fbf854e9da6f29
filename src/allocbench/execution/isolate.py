"""Fly one allocator in a worker process (`allocbench run --isolate`).

A segfault, an abort or a hang in a native solver then ends only that worker: the parent records
the allocator as `crashed` (with the signal) or `timeout` (with the limit) and goes on with the
next one. Every other allocator's Run is the one an in-process flight gives, bit for bit: the
worker sends the Run back pickled, through a pipe.

Start method: "forkserver" where the platform has it, else "spawn"; never plain "fork", because
native solver libraries (OpenMP pools, HiGHS threads) and numba's threading layers are not
fork-safe once used. The fork server is a fresh interpreter that preloads only pure-Python and
numpy-level modules (the closed loop, the metrics, the exact reference, the compiled dynamics
kernels) and never runs a solver, so each worker is forked from a clean process in a few tens of
milliseconds instead of paying a full interpreter start and imports (about 3 s here) per
allocator. Solver backends are imported in the worker, after the fork.

Protocol on a one-way pipe, worker -> parent:
    ("ready", pid)            imports done, the timeout clock starts
    ("progress", k, steps)    throttled to one per PROGRESS_INTERVAL_S, and the last one
    ("done", run)             the Run, with run.scenario set to None (the parent re-attaches its own)
    ("error", message)        simulate raised (the allocator could not be built, or a bug)
End of file without ("done" | "error") means the worker died: its exit code or signal says how.

No helper outlives the process that started it: on Linux each asks the kernel for SIGKILL when its
parent dies (prctl PR_SET_PDEATHSIG), elsewhere a watchdog thread ends it once its parent pid
changes (die_with_parent). The crash log of a flight is `.allocbench-worker-*.log` in `log_dir`
(the results folder for `allocbench run`), removed when the flight ends; a run that was killed
leaves it there and the next run into the folder removes it. A warning in a worker is one line on
stderr, "warning: <allocator>: <message>".
"""

from __future__ import annotations

import contextlib
import errno
import faulthandler
import math
import multiprocessing as mp
import os
import re
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..sim.interrupts import ignore_sigint

PROGRESS_INTERVAL_S = 0.1  # at most this often a progress message from the worker
STARTUP_LIMIT_S = 600.0  # a worker that has not reported "ready" by then is a timeout
# (generous: a cold numba cache compiles the kernels, minutes)
POLL_S = 0.05  # parent's wait granularity (Ctrl-C and deadlines are this prompt)
DUMP_WAIT_S = 0.5  # after SIGUSR1, how long a hung worker gets to write its stack
PRELOAD = (
    "allocbench.execution.isolate",
    "allocbench.sim.loop",
    "allocbench.sim.metrics",
    "allocbench.allocators.exact",
    "allocbench.dynamics.kernels",
    "allocbench.dynamics.loop_kernels",
    "allocbench.allocators.compiled_tables",
    "allocbench.allocators.compiled_admm",
    "allocbench.allocators.compiled_admm_lanes",
)
GUARD_ENV = "ALLOCBENCH_ISOLATE_PARENT"  # pid of the process whose helpers must die with it
WORKER_LOG_PREFIX = ".allocbench-worker-"  # crash logs: <log_dir>/.allocbench-worker-XXXX.log
WATCHDOG_S = 0.5  # where prctl is missing: how often a helper checks its parent


@dataclass
class WorkerResult:
    """What one isolated flight gave: status is ok | error | crashed | timeout."""

    status: str
    run: Any = None  # the Run when status == "ok"
    message: str = ""
    wall_s: float = 0.0  # parent-side wall time, start of the process to its end
    startup_s: float = 0.0  # process start to "ready"


def default_start_method() -> str:
    return "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


def context(method: str | None = None):
    method = method or os.environ.get("ALLOCBENCH_START_METHOD") or default_start_method()
    if method == "fork":
        raise ValueError(
            "the 'fork' start method is not safe with native solver libraries; use 'forkserver' or 'spawn'"
        )
    ctx = mp.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(preload_modules())
    return ctx


def _socket_path_error(exc: OSError) -> OSError:
    """The fork server's socket lives at <temp dir>/pymp-*/listener-* (about 32 characters more), and an
    AF_UNIX path holds at most 107 bytes: a long TMPDIR cannot host it. Say so, with what to do."""
    if "AF_UNIX path too long" not in str(exc):
        return exc
    why = (
        "too long a path for the flight workers' socket (multiprocessing adds about 32 characters; a socket "
        "path holds 107 bytes): set TMPDIR to a shorter folder, or fly with --no-isolate"
    )
    return OSError(errno.ENAMETOOLONG, why, tempfile.gettempdir())


def preload_modules() -> list[str]:
    """PRELOAD and the allocator family modules (pure Python: they import solver packages lazily)."""
    from ..allocators.registry import FAMILY_MODULES

    return list(PRELOAD) + [f"allocbench.allocators.{m}" for m in FAMILY_MODULES]


# --------------------------------------------------------------------------------------------
# worker side


def die_with_parent(parent: int) -> None:
    """End this process when `parent` (the pid it was started by) dies: Linux SIGKILLs it
    (PR_SET_PDEATHSIG), elsewhere a watchdog thread exits once the parent pid changes. A parent
    already gone (the pid is not our parent any more) ends this process at once."""
    if not _parent_death_signal():
        _watch_parent(parent, WATCHDOG_S)
    if os.getppid() != parent:
        os._exit(1)


def _parent_death_signal() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(1, signal.SIGKILL) == 0  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int, interval: float) -> None:
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="allocbench-parent-watchdog", daemon=True).start()


def _guard_helper_process() -> None:
    """Run at import. In the fork server (started by the flying process, which set GUARD_ENV to its
    pid), ask to be killed with that process: every worker holds the server's "alive" pipe, so a
    hung worker would otherwise keep the server, and itself (its death signal is tied to the
    server), alive for ever after the flying process is killed (SIGTERM/SIGKILL run no cleanup)."""
    parent = os.environ.get(GUARD_ENV)
    if parent == str(os.getppid()):
        die_with_parent(int(parent))


def remove_worker_logs(folder: Path) -> None:
    """Remove the crash logs that flights killed with their parent left in `folder`."""
    for path in Path(folder).glob(f"{WORKER_LOG_PREFIX}*.log"):
        path.unlink(missing_ok=True)


def _one_line_warnings(allocator: str) -> None:
    """Show each warning as one line on stderr, naming the allocator (no source path or code line)."""
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        sys.stderr.write(f"warning: {allocator}: {message}\n")

    warnings.showwarning = show


_guard_helper_process()


def _worker(conn, scenario, allocator: str, tolerance: str | None, crash_log: str, interval: float) -> None:
    # Ctrl-C goes to the whole foreground process group; the parent decides, the worker ignores it.
    ignore_sigint()  # so every KeyboardInterrupt in the worker is one the allocator raised
    die_with_parent(os.getppid())  # the fork server (it dies with the flying process), or that process
    _one_line_warnings(allocator)
    log = open(crash_log, "w", encoding="utf-8")
    faulthandler.enable(file=log, all_threads=False)  # SIGSEGV/SIGABRT/...: where it died
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, file=log, all_threads=False)  # a hang: where it hangs
    try:
        import importlib

        for module in preload_modules():  # already there under the fork server; spawn imports them
            try:  # here, so a timeout never counts imports (or numba compiling)
                importlib.import_module(module)
            except ImportError:
                pass
        from ..sim.loop import simulate

        conn.send(("ready", os.getpid()))
        last = [-math.inf]

        def progress(k: int, steps: int) -> None:
            now = time.monotonic()
            if k >= steps or now - last[0] >= interval:
                last[0] = now
                conn.send(("progress", k, steps))

        try:
            run = simulate(scenario, allocator, tolerance=tolerance, progress=progress)
        except BaseException as exc:  # same text as an in-process flight records; SIGINT is ignored
            from .runner import error_text  # here, so a KeyboardInterrupt is the allocator's own

            conn.send(("error", error_text(exc)))
            return
        # The parent has it and re-attaches its own (fly_here): do not ship it back. Run.scenario stays typed
        # Scenario since every Run a caller sees has one.
        run.scenario = None  # type: ignore[assignment]
        try:
            conn.send(("done", run))
        except Exception as exc:  # e.g. an allocator put something unpicklable in info
            conn.send(("error", f"cannot send the result back: {type(exc).__name__}: {exc}"))
    except BrokenPipeError:  # the parent is gone or gave up on us
        pass
    finally:
        with contextlib.suppress(Exception):
            conn.close()


# --------------------------------------------------------------------------------------------
# parent side


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


_FRAME = re.compile(r'File "(?P<file>[^"]+)", line (?P<line>\d+) in (?P<func>\S+)')


def where(log_text: str) -> str:
    """The innermost Python frame of a faulthandler dump, as 'file.py:LINE in func', or ''."""
    m = _FRAME.search(log_text)
    if not m:
        return ""
    return f"{Path(m['file']).name}:{m['line']} in {m['func']}"


def _read(path: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


@contextlib.contextmanager
def _helper_env():
    """GUARD_ENV = this pid while a helper process (fork server, spawned worker) is started."""
    old = os.environ.get(GUARD_ENV)
    os.environ[GUARD_ENV] = str(os.getpid())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(GUARD_ENV, None)
        else:
            os.environ[GUARD_ENV] = old


@contextlib.contextmanager
def _sigint_ignored(enabled: bool):
    """Start a spawned child with SIGINT ignored (inherited across exec; Python keeps SIG_IGN)."""
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def end_process(proc: mp.process.BaseProcess | int) -> None:
    """End a worker process with SIGKILL (a worker holds nothing to clean up; its crash log stays).
    `proc` is a multiprocessing Process (then reaped, up to 5 s) or the pid of one whose owner reaps
    it (a pool worker: execution.pool); a pid already gone is fine."""
    if isinstance(proc, int):
        with contextlib.suppress(OSError):
            os.kill(proc, signal.SIGKILL)
        return
    if proc.pid is None:  # never started (e.g. Ctrl-C while the fork server preloads)
        return
    if proc.is_alive():
        proc.kill()
    proc.join(5.0)


class _Flight:
    """One allocator flying in its worker process, serviced without blocking by fly_many."""

    def __init__(
        self,
        ctx,
        scenario,
        allocator: str,
        tolerance: str | None,
        timeout: float | None,
        startup_limit: float,
        on_progress: Callable[[int, int], None] | None,
        log_dir: Path | None,
    ):
        self.allocator = allocator
        self.on_progress = on_progress
        self.timeout = timeout
        self.startup_limit = startup_limit
        self.reader, writer = ctx.Pipe(duplex=False)
        fd, self.crash_log = tempfile.mkstemp(prefix=WORKER_LOG_PREFIX, suffix=".log", dir=log_dir)
        os.close(fd)
        self.proc = ctx.Process(
            target=_worker,
            name=f"allocbench:{allocator}",
            daemon=True,
            args=(writer, scenario, allocator, tolerance, self.crash_log, PROGRESS_INTERVAL_S),
        )
        self.t_start = time.monotonic()
        self.ready_at: float | None = None
        try:
            with _sigint_ignored(ctx.get_start_method() == "spawn"), _helper_env():
                self.proc.start()
        finally:
            writer.close()  # the worker holds the only write end now

    @property
    def deadline(self) -> float:
        if self.ready_at is None:
            return self.t_start + self.startup_limit
        return self.ready_at + self.timeout if self.timeout is not None else math.inf

    def service(self) -> WorkerResult | None:
        """Read what the worker sent; the WorkerResult once the flight is over, else None."""
        if time.monotonic() >= self.deadline:
            return _timed_out(self.proc, self.crash_log, self.ready_at, self.timeout, self.startup_limit, self.t_start)
        while self.reader.poll(0):
            try:
                msg = self.reader.recv()
            except (EOFError, OSError):  # the worker ended without a result
                return self._finish(None)
            if msg[0] == "ready":
                self.ready_at = time.monotonic()
            elif msg[0] == "progress":
                if self.on_progress is not None:
                    self.on_progress(msg[1], msg[2])
            else:
                return self._finish(msg)
        return None

    def _finish(self, message: tuple | None) -> WorkerResult:
        self.proc.join(5.0 if message is not None else 10.0)
        wall = time.monotonic() - self.t_start
        startup = (self.ready_at - self.t_start) if self.ready_at is not None else wall
        if message is not None and message[0] == "done":
            return WorkerResult("ok", run=message[1], wall_s=wall, startup_s=startup)
        if message is not None:
            return WorkerResult("error", message=message[1], wall_s=wall, startup_s=startup)
        return WorkerResult("crashed", message=_crash_text(self.proc, self.crash_log), wall_s=wall, startup_s=startup)

    def close(self) -> None:
        """Kill the worker if it still runs and release the pipe and the crash log."""
        end_process(self.proc)
        with contextlib.suppress(Exception):
            self.reader.close()
        Path(self.crash_log).unlink(missing_ok=True)


def fly_many(
    scenario,
    allocators: list[str],
    *,
    jobs: int = 1,
    tolerance: str | None = None,
    timeout: float | None = None,
    start_method: str | None = None,
    on_start: Callable[[str], None] | None = None,
    on_progress: Callable[[str, int, int], None] | None = None,
    startup_limit: float = STARTUP_LIMIT_S,
    log_dir: Path | None = None,
) -> Iterator[tuple[str, WorkerResult]]:
    """Fly each allocator in its own worker, at most `jobs` at once, started in list order; yield
    (allocator, WorkerResult) as each flight ends (completion order).

    Everything happens in the calling thread: `on_start(allocator)` just before a worker starts,
    `on_progress(allocator, k, steps)` as progress arrives. `timeout` (s) limits each flight from
    its worker's "ready" (start-up and imports are not counted; they have `startup_limit`). A
    worker past its limit is sent SIGUSR1 (its stack goes to the message) and then SIGKILL. Crash
    logs go to `log_dir` (default: the system temporary folder) and are removed as each flight ends.
    KeyboardInterrupt (or any exception from a callback, or closing the generator early) kills
    every running worker and propagates.
    """
    from multiprocessing.connection import wait

    if timeout is not None and not timeout > 0:
        raise ValueError(f"timeout must be > 0 s, got {timeout}")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    ctx = context(start_method)
    if ctx.get_start_method() == "forkserver":
        # Start the server (and the resource tracker) with SIGINT ignored, so that Ctrl-C does not
        # hit them mid-preload; the preload itself is waited for in Process.start(), interruptibly.
        from multiprocessing import forkserver

        with _sigint_ignored(True), _helper_env():
            try:
                forkserver.ensure_running()
            except OSError as exc:
                raise _socket_path_error(exc) from None
    queue = list(allocators)
    active: list[_Flight] = []
    try:
        while queue or active:
            while queue and len(active) < jobs:
                name = queue.pop(0)
                if on_start is not None:
                    on_start(name)
                report = None if on_progress is None else (lambda k, steps, name=name: on_progress(name, k, steps))
                active.append(_Flight(ctx, scenario, name, tolerance, timeout, startup_limit, report, log_dir))
            wait_s = min(POLL_S, max(0.0, min(f.deadline for f in active) - time.monotonic()))
            wait([f.reader for f in active], timeout=wait_s)
            for flight in list(active):
                result = flight.service()
                if result is not None:
                    active.remove(flight)
                    flight.close()
                    yield flight.allocator, result
    finally:
        for flight in active:
            flight.close()


def fly_one(
    scenario,
    allocator: str,
    *,
    tolerance: str | None = None,
    timeout: float | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    start_method: str | None = None,
    startup_limit: float = STARTUP_LIMIT_S,
) -> WorkerResult:
    """Fly `allocator` on `scenario` in a worker process and wait for it (fly_many with one job);
    `on_progress(k, steps)` is called in this process."""
    report = None if on_progress is None else (lambda _name, k, steps: on_progress(k, steps))
    for _, result in fly_many(
        scenario,
        [allocator],
        tolerance=tolerance,
        timeout=timeout,
        start_method=start_method,
        on_progress=report,
        startup_limit=startup_limit,
    ):
        return result
    raise AssertionError("fly_many yielded no result")


def _crash_text(proc, crash_log: str) -> str:
    code = proc.exitcode
    at = where(_read(crash_log))
    at = f" at {at}" if at else ""
    if code is None:
        return "worker closed its pipe and did not exit"
    if code < 0:
        name = signal_name(-code)
        hint = " (the kernel's out-of-memory killer sends SIGKILL)" if -code == signal.SIGKILL else ""
        return f"worker killed by {name} (signal {-code}){at}{hint}"
    return f"worker exited with code {code} without a result{at}"


def _timed_out(proc, crash_log: str, ready_at, timeout, startup_limit, t_start) -> WorkerResult:
    if ready_at is None:
        text = f"worker did not start within {startup_limit:g} s"
    else:
        text = f"no result within the {timeout:g} s limit"
    if proc.is_alive() and hasattr(signal, "SIGUSR1") and proc.pid:
        with contextlib.suppress(OSError):
            os.kill(proc.pid, signal.SIGUSR1)  # faulthandler writes the stack, even in C code
            end = time.monotonic() + DUMP_WAIT_S
            while time.monotonic() < end and not _FRAME.search(_read(crash_log)):
                time.sleep(0.02)
    at = where(_read(crash_log))
    end_process(proc)
    wall = time.monotonic() - t_start
    return WorkerResult(
        "timeout",
        message=text + (f"; it was at {at}" if at else "") + "; worker killed",
        wall_s=wall,
        startup_s=(ready_at - t_start) if ready_at is not None else wall,
    )


__all__ = [
    "WorkerResult",
    "fly_one",
    "fly_many",
    "context",
    "default_start_method",
    "signal_name",
    "where",
    "die_with_parent",
    "end_process",
    "remove_worker_logs",
    "PRELOAD",
    "STARTUP_LIMIT_S",
]
