"""The outcomes of one allocator's flight: the one definition, in display order.

A flight ends as exactly one outcome, the manifest's `allocators.<name>.outcome`:
- completed: flown to the end;
- diverged: the state was not finite or strayed too far (the data up to there is written);
- failed: more than FAILED_STEP_SHARE of the steps had unusable allocations (its data is written);
- error: the allocator or its flight raised; no data;
- crashed: the worker process flying it died (a signal or an exit); no data;
- timeout: the worker ran past its time limit; no data.

Every list of outcome names (the valid manifest values, the outcomes with data on disk, those that
make a sweep exit 1, the order of outcome tables, a sweep cell's worst outcome) is derived from
OUTCOME_BY_NAME. Two names are shown in tables but never written to a manifest: MISSING (an allocator
without a manifest entry) and INVALID (a suite scenario that could not be built).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Outcome:
    """One outcome: its name, whether its timeseries and metrics are written (`has_data`), whether the
    flight ran to an end of its own (`flown`: a Run exists; else a sweep exits 1) and its `severity`
    (a sweep cell's status is the most severe outcome of its allocators)."""

    name: str
    has_data: bool
    flown: bool
    severity: int


# in display order (outcome tables, the valid values listed in messages)
OUTCOME_BY_NAME: dict[str, Outcome] = {
    o.name: o
    for o in (
        Outcome("completed", has_data=True, flown=True, severity=0),
        Outcome("diverged", has_data=True, flown=True, severity=1),
        Outcome("failed", has_data=True, flown=True, severity=2),
        Outcome("error", has_data=False, flown=False, severity=3),
        Outcome("crashed", has_data=False, flown=False, severity=5),
        Outcome("timeout", has_data=False, flown=False, severity=4),
    )
}
OUTCOMES: tuple[str, ...] = tuple(OUTCOME_BY_NAME)
COMPLETED = "completed"
WITH_DATA: tuple[str, ...] = tuple(n for n, o in OUTCOME_BY_NAME.items() if o.has_data)
NOT_FLOWN: tuple[str, ...] = tuple(n for n, o in OUTCOME_BY_NAME.items() if not o.flown)
MISSING = "missing"  # no manifest entry for the allocator (tables only)
INVALID = "invalid"  # a suite scenario that could not be built or validated (leaderboard rows only)


def severity(name: str) -> int:
    """The severity of outcome `name`; any other name (MISSING) is above every outcome."""
    o = OUTCOME_BY_NAME.get(name)
    return o.severity if o is not None else len(OUTCOME_BY_NAME)


def worst(names: Iterable[str]) -> str:
    """The most severe of `names` (the first of equals); MISSING when there is none."""
    return max(names, key=severity, default=MISSING)


def display_order(names: Iterable[str]) -> list[str]:
    """The outcomes among `names` in display order, then MISSING if present."""
    present = set(names)
    return [n for n in (*OUTCOMES, MISSING) if n in present]
