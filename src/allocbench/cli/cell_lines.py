"""Progress of `suite` and `sweep` when stderr is not a terminal (a log, a pipe), where the progress bar is
off (cli.common.progress_bar): one line on stderr when the cells to fly are known, then one per finished
cell, at most one every EVERY_S seconds (the last cell always has its line)."""

from __future__ import annotations

import time

from .common import progress_line, progress_lines

EVERY_S = 5.0


class CellLines:
    """on(done, total): 'cells: 0 of 48 to fly' at first, then 'cells: 12 of 48 flown (25 %), 41 s'."""

    def __init__(self, quiet: bool):
        self.enabled = progress_lines(quiet)
        self.start = time.monotonic()
        self.last = -float("inf")

    def on(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if done == 0:
            progress_line(f"cells: {total} to fly")
        elif done == total or now - self.last >= EVERY_S:
            pct = 100 * done / total if total else 100.0
            progress_line(f"cells: {done} of {total} flown ({pct:.0f} %), {now - self.start:.0f} s")
        else:
            return
        self.last = now
