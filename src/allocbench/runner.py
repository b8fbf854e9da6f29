"""Fly a scenario with a list of allocators and write the results folder (`allocbench run`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .allocators.base import AllocatorError
from .results import RunWriter
from .scenario import Scenario
from .simulation import Run, simulate
from .timing import calibration_ns


@dataclass
class Outcome:
    """What happened to one allocator in a run."""

    allocator: str
    status: str                 # completed | diverged | error
    message: str = ""
    run: Run | None = None


@dataclass
class ScenarioResult:
    scenario: Scenario
    folder: Path
    outcomes: list[Outcome] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(o.status == "completed" for o in self.outcomes)


def default_allocators(scenario: Scenario) -> list[str]:
    """The scenario's list, or every available built-in allocator when the file gives none."""
    from .allocators.registry import available_allocators

    listed = scenario.allocation.allocators
    return list(listed) if listed else available_allocators()


def run_folder(out: Path, scenario: Scenario) -> Path:
    return Path(out) / scenario.name


def fly(scenario: Scenario, allocators: list[str] | None, out: Path, *, tolerance: str | None = None,
        resume: bool = False, command: list[str] | None = None,
        on_start: Callable[[str, int], None] | None = None,
        on_progress: Callable[[int, int], None] | None = None,
        on_done: Callable[[Outcome], None] | None = None) -> ScenarioResult:
    """Fly `scenario` once per allocator, writing each one's results as soon as it finishes."""
    names = allocators or default_allocators(scenario)
    folder = run_folder(out, scenario)
    writer = RunWriter(folder, scenario, calibration_ns(), command, resume=resume)
    done = writer.finished() if resume else set()
    result = ScenarioResult(scenario, folder)
    steps = scenario.simulation.steps(scenario.trajectory.duration)
    complete = False
    try:
        for name in names:
            if name in done:
                continue
            if on_start:
                on_start(name, steps)
            try:
                run = simulate(scenario, name, tolerance=tolerance, progress=on_progress)
            except Exception as exc:            # a broken allocator is recorded, the run goes on
                message = str(exc) if isinstance(exc, AllocatorError) else f"{type(exc).__name__}: {exc}"
                outcome = Outcome(name, "error", message)
                writer.add_failure(name, "error", message)
            else:
                writer.add(run)
                outcome = Outcome(name, run.status, run.message, run)
            result.outcomes.append(outcome)
            if on_done:
                on_done(outcome)
        complete = True
    finally:
        writer.close(complete)
    return result
