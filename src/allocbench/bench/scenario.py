"""`allocbench bench` end to end on one scenario file: validate, run, summarise, note, write."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ..allocators.base import TOLERANCE_PRESETS, AllocatorError
from ..allocators.registry import available_allocators, frame_mismatches, resolve
from .report import bench_meta, write_bench
from .run import DEFAULT_MAX_STEPS, Progress, run_bench, step_cap
from .summary import summarise

__all__ = ["bench_scenario"]


def _notes(
    df: pd.DataFrame, summary: pd.DataFrame, max_steps: Mapping[str, int], samples: int, smooth_steps: int
) -> list[str]:
    """The report's notes: the step caps that applied (per cap) and the allocators with unusable answers."""
    notes = []
    by_cap: dict[str, list[str]] = {}
    full = {"random": samples, "smooth": smooth_steps}
    for (alloc, tol), g in summary.groupby(["allocator", "tolerance"], sort=False):
        if any(int(r.steps) < full[r.set] for r in g.itertuples()):
            runs = ", ".join(f"{r.set} {int(r.steps)}" for r in g.itertuples())
            by_cap.setdefault(str(step_cap(max_steps, alloc, tol)), []).append(f"`{alloc}` [{tol}]: {runs}")
    for cap, items in by_cap.items():
        notes.append(
            f"Subsampled to at most {cap} steps per set (slow per-call path; random set: "
            f"stratified to the same share outside; smooth set: the first steps), steps run: " + "; ".join(items) + "."
        )
    failed = df[df["error"].astype(str) != ""].groupby(["allocator", "tolerance"])["error"].first()
    for (alloc, tol), msg in failed.items():
        notes.append(f"`{alloc}` [{tol}]: unusable answers, e.g. {msg}")
    return notes


def bench_scenario(
    scenario_path: Path | str,
    *,
    samples: int = 1000,
    tolerances: Sequence[str] = ("default", "high"),
    allocators: Sequence[str] | None = None,
    out: Path | str | None = None,
    outside_share: float = 0.2,
    seed: int = 0,
    smooth_steps: int = 500,
    max_steps: Mapping[str, int] | None = None,
    progress: Progress | None = None,
    command: Sequence[str] | None = None,
    batch: bool = False,
) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """Load a scenario, bench it, summarise, and write the folder `out` if given.

    Raises ScenarioError for a bad scenario and AllocatorError for an unknown or unavailable
    allocator name or preset (bad input: checked before anything runs). Allocators default to
    `available_allocators()` less the firmware mixers whose frame does not match the vehicle (named in
    the notes); each is used with its own defaults for the preset (the scenario's [allocation.options]
    tables are not applied: the bench compares presets,
    and admm's "default" preset already is the paper's setting). `max_steps` defaults to
    `DEFAULT_MAX_STEPS` (pass {} to run every allocator on every step); the caps that applied are
    listed in the report's notes.
    """
    from ..model.scenario import load_scenario
    from ..model.thrusters import allocation_problem
    from ..sim.timing import calibration_ns

    sc = load_scenario(scenario_path)
    problem = allocation_problem(sc)
    left_out = [] if allocators else frame_mismatches(problem)
    names = list(allocators) if allocators else [n for n in available_allocators() if n not in dict(left_out)]
    for name in names:  # a typo or an unavailable backend is bad input, not a failed row
        resolve(name)
    for tol in tolerances:
        if tol not in TOLERANCE_PRESETS:
            raise AllocatorError(f"unknown tolerance preset {tol!r}; expected one of {', '.join(TOLERANCE_PRESETS)}")
    max_steps = dict(DEFAULT_MAX_STEPS if max_steps is None else max_steps)
    start = time.perf_counter()
    calibration = calibration_ns()
    df = run_bench(
        problem,
        names,
        tolerances=tolerances,
        samples=samples,
        outside_share=outside_share,
        seed=seed,
        smooth_steps=smooth_steps,
        progress=progress,
        max_steps=max_steps,
        batch=batch,
    )
    summary = summarise(df)
    wall = time.perf_counter() - start
    meta = bench_meta(
        sc.name,
        samples=samples,
        outside_share=outside_share,
        seed=seed,
        smooth_steps=smooth_steps,
        tolerances=tolerances,
        allocators=names,
        calibration_ns=calibration,
        command=command,
        notes=[f"{name} left out: {why}" for name, why in left_out]
        + _notes(df, summary, max_steps, samples, smooth_steps),
    )
    meta["wall_time_s"] = wall
    meta["batch"] = batch
    if out is not None:
        write_bench(out, df, summary, meta)
    return df, summary, meta
