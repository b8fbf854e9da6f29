"""Telling a real Ctrl-C from a KeyboardInterrupt that an allocator raised itself.

Python turns SIGINT into KeyboardInterrupt, but any code may also `raise KeyboardInterrupt`. A plug-in
that does must fail its step (or its flight), not stop the whole run. The command line runs inside
`watching_sigint()`: a SIGINT handler that records the signal, then raises KeyboardInterrupt as Python's
own handler does. `from_user()` then says whether a KeyboardInterrupt being handled came from a
signal. Where no such handler is installed (a script calling the library), nothing can tell them
apart: every KeyboardInterrupt counts as the user's, as before. A flight worker ignores SIGINT (its
parent decides), so there every KeyboardInterrupt is the allocator's (`ignore_sigint`).
"""

from __future__ import annotations

import contextlib
import signal
import threading

_STATE = {"watching": False, "signalled": False}


def _on_sigint(signum, frame) -> None:
    _STATE["signalled"] = True
    raise KeyboardInterrupt


@contextlib.contextmanager
def watching_sigint():
    """Within the block, SIGINT is recorded before it raises KeyboardInterrupt (main thread only;
    elsewhere nothing changes). The previous handler and state come back after it, so a command run
    in-process (a test, a notebook) leaves no handler behind that would judge later code's interrupts."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) not in (
        signal.default_int_handler,
        _on_sigint,
    ):
        yield
        return
    saved = (signal.getsignal(signal.SIGINT), dict(_STATE))
    signal.signal(signal.SIGINT, _on_sigint)
    _STATE.update(watching=True, signalled=False)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, saved[0])
        _STATE.update(saved[1])


def ignore_sigint() -> None:
    """Ignore SIGINT in this process: every KeyboardInterrupt here is then raised by code."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STATE["watching"] = True


def from_user() -> bool:
    """Is the KeyboardInterrupt being handled the user's (a SIGINT arrived)? True when it cannot be told."""
    return _STATE["signalled"] or not _STATE["watching"]
