"""The bench's files: bench.csv (per step), summary.csv, bench.json (meta) and bench.md.

bench.md is rendered from summary.csv and bench.json alone, so `read_bench` + `render_markdown`
regenerate it from the folder.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ..allocators.registry import backend_version, specs
from ..analysis.compare import markdown_table
from .run import ACCURACY
from .summary import FAILURE_PENALTY_US, SHM_SHIFT_US

__all__ = ["bench_meta", "read_bench", "render_markdown", "write_bench"]


def bench_meta(
    scenario: str,
    *,
    samples: int,
    outside_share: float,
    seed: int,
    smooth_steps: int,
    tolerances: Sequence[str],
    allocators: Sequence[str],
    calibration_ns: float | None,
    command: Sequence[str] | None = None,
    notes: Sequence[str] = (),
) -> dict[str, Any]:
    """Everything the report header needs, gathered once (versions, machine, date, settings)."""
    from .. import __version__
    from ..results import cpu_model, versions

    return {
        "allocbench_version": __version__,
        "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "cpu_model": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "scenario": scenario,
        "samples": samples,
        "outside_share": outside_share,
        "seed": seed,
        "smooth_steps": smooth_steps,
        "tolerances": list(tolerances),
        "allocators": list(allocators),
        "calibration_ns": calibration_ns,
        "versions": versions(),
        "command": list(command) if command is not None else list(sys.argv),
        "notes": list(notes),
    }


def _fmt(v: Any, kind: str = "g") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if kind == "pct":
        return f"{v:.1f}"
    if kind == "us":
        return f"{v:.1f}" if v < 1000 else f"{v:.0f}"
    if kind == "ratio":
        return f"{v:.2f}"
    if kind == "int":
        return f"{int(v)}"
    return f"{v:.1e}"


def _solver_rows(allocators: Sequence[str]) -> list[list[str]]:
    registry = specs()
    rows = []
    for name in allocators:
        spec = registry.get(name)
        if spec is None:
            rows.append([name, "plug-in", "–", "–"])
            continue
        backend = spec.backend or "allocbench"
        version = backend_version(spec.backend) if spec.backend else None
        if version is None:
            from .. import __version__

            version = __version__ if spec.backend is None else "–"
        rows.append([name, spec.family, backend, version])
    return rows


def _settings_rows(meta: Mapping[str, Any]) -> list[list[str]]:
    cal = meta.get("calibration_ns")
    return [
        ["allocbench version", str(meta.get("allocbench_version", "?"))],
        ["Date (UTC)", str(meta.get("date_utc", "?"))],
        ["CPU", f"{meta.get('cpu_model', '?')}"],
        ["Cores", str(meta.get("cpu_cores", "?"))],
        ["Scenario", str(meta.get("scenario", "?"))],
        ["Random demands (samples)", str(meta.get("samples", "?"))],
        ["Share outside the attainable set", f"{meta.get('outside_share', float('nan')):.0%}"],
        ["Smooth sequence steps", str(meta.get("smooth_steps", "?"))],
        ["Seed", str(meta.get("seed", "?"))],
        ["Calibration time", "–" if cal is None else f"{cal:.0f} ns"],
        ["Wall time", "–" if meta.get("wall_time_s") is None else f"{meta['wall_time_s']:.0f} s"],
        ["Command", "`" + " ".join(map(str, meta.get("command", []))) + "`"],
    ]


RESULT_HEADER = [
    "allocator",
    "set",
    "success (%)",
    "correct (%)",
    "success inside / outside (%)",
    "failed",
    "p50 (µs)",
    "p99 (µs)",
    "max (µs)",
    "shm (µs)",
    "shm ratio",
    "max cost gap",
    "max |f−f*| (N)",
    "mean iter.",
]


def _result_row(r: Any) -> list[str]:
    """One summary row (an itertuples record) as the cells of RESULT_HEADER."""
    return [
        r.allocator,
        r.set if getattr(r, "mode", "call") == "call" else f"{r.set} (batch)",
        _fmt(r.success_rate_pct, "pct"),
        _fmt(r.correct_rate_pct, "pct"),
        f"{_fmt(r.success_inside_pct, 'pct')} / {_fmt(r.success_outside_pct, 'pct')}",
        _fmt(r.failed_steps, "int"),
        _fmt(r.time_p50_us, "us"),
        _fmt(r.time_p99_us, "us"),
        _fmt(r.time_max_us, "us"),
        _fmt(r.time_shm_us, "us"),
        _fmt(r.time_shm_ratio, "ratio"),
        _fmt(r.cost_gap_rel_max),
        _fmt(r.thrust_error_max_N),
        "–" if math.isnan(r.iterations_mean) else f"{r.iterations_mean:.1f}",
    ]


def _results_sections(summary: pd.DataFrame) -> list[str]:
    L = [
        "## Results by tolerance preset\n",
        "Rows are allocators and demand sets (random: cold start per demand; smooth: warm starts "
        "kept). Times are per `solve` call in µs; shm = shifted geometric mean "
        f"(shift {SHM_SHIFT_US:g} µs, non-success steps charged at least {FAILURE_PENALTY_US:g} µs), "
        "shm ratio = shm / best shm of the same preset and set (1.0 is best).\n",
    ]
    for tol in dict.fromkeys(summary["tolerance"]):
        tol_f, tol_J = ACCURACY[tol]
        sub = summary[summary["tolerance"] == tol]
        L.append(f"### Tolerance preset `{tol}`\n")
        L.append(f"Results for tolerance preset `{tol}` (success: |f−f*| ≤ {tol_f:g}·range or cost gap ≤ {tol_J:g}):\n")
        L.append(markdown_table(RESULT_HEADER, [_result_row(r) for r in sub.itertuples()]))
    return L


def _definitions() -> list[str]:
    return [
        "## Definitions\n",
        "Accuracy tolerances of the reference check per preset:\n",
        markdown_table(
            ["preset", "tol_f (× max thrust range)", "tol_J (relative cost gap)"],
            [[p, f"{a:g}", f"{b:g}"] for p, (a, b) in ACCURACY.items()],
        ),
        "- **success**: the answer is usable (an `Allocation`, right shape, finite, inside the box) "
        "**and** max|f − f*| ≤ tol_f · max(f_max − f_min) **or** (J(f) − J*)/max(1, |J*|) ≤ tol_J, "
        "with f* the exact reference solution of problem (6) (`allocators.exact`, KKT-verified). "
        "The allocator's own status does not enter it.\n"
        "- **correct**: the allocator's status is `solved` exactly when the step is a success "
        '(qpbenchmark\'s correct rate: how often the "solved" flag was right).\n'
        f"- **shm**: exp(mean(log(t + s))) − s with s = {SHM_SHIFT_US:g} µs over all steps, a step "
        f"that is not a success counted as max(t, {FAILURE_PENALTY_US:g} µs). A µs shift, not "
        "qpbenchmark's 10 s (which would reduce it to an arithmetic mean at this scale).\n"
        "- **p50 / p99 / max**: over every timed call, successful or not. Timed region: "
        "`perf_counter_ns` around `solve` only; garbage collector off; 5 untimed warm-up calls.\n"
        "- **random** set: every demand solved cold (`reset()` untimed before each solve); "
        "**smooth** set: one sequence, warm starts kept. **(batch)**: the random set solved by one "
        "`solve_batch` call, every demand from the cold start; its times are the call's wall time / N "
        "(throughput: p50 = p99 = max).\n"
        "- **inside / outside**: demand attainable or not (exact LP test).\n",
    ]


def render_markdown(summary: pd.DataFrame, meta: Mapping[str, Any]) -> str:
    """bench.md from the summary and the meta dict alone (qpbenchmark-style layout)."""
    L: list[str] = [
        f"# allocbench bench: {meta.get('scenario', '?')}\n",
        "Benchmark settings:\n",
        markdown_table(["", "value"], _settings_rows(meta), align=["l", "l"]),
        "## Solvers\n",
    ]
    allocs = list(dict.fromkeys(summary["allocator"])) if not summary.empty else list(meta.get("allocators", []))
    L.append("Allocators and the versions of their backends:\n")
    L.append(
        markdown_table(["allocator", "family", "backend", "version"], _solver_rows(allocs), align=["l", "l", "l", "l"])
    )
    other = {k: v for k, v in (meta.get("versions") or {}).items() if v}
    if other:
        L.append("Library versions:\n")
        L.append(markdown_table(["package", "version"], [[k, v] for k, v in other.items()], align=["l", "l"]))
    L += _results_sections(summary)
    L += _definitions()
    notes = list(meta.get("notes", []))
    if notes:
        L.append("## Notes\n")
        L.extend(f"- {n}" for n in notes)
        L.append("")
    return "\n".join(L).rstrip() + "\n"


def write_bench(folder: Path | str, df: pd.DataFrame, summary: pd.DataFrame, meta: Mapping[str, Any]) -> None:
    """bench.csv (per step), summary.csv, bench.json (meta), bench.md in `folder`, each atomically.

    bench.md is rendered from summary + meta only, so `read_bench` + `render_markdown` regenerate it.
    """
    from ..results import atomic_write, atomic_write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(folder / "bench.csv", lambda p: df.to_csv(p, index=False))
    atomic_write(folder / "summary.csv", lambda p: summary.to_csv(p, index=False))
    atomic_write_text(folder / "bench.json", json.dumps(dict(meta), indent=2, default=str) + "\n")
    atomic_write_text(folder / "bench.md", render_markdown(summary, meta))


def read_bench(folder: Path | str) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """(per-step df, summary, meta) back from a folder written by `write_bench`."""
    folder = Path(folder)
    df = pd.read_csv(folder / "bench.csv", converters={"error": str, "status": str})
    summary = pd.read_csv(folder / "summary.csv")
    meta = json.loads((folder / "bench.json").read_text(encoding="utf-8"))
    return df, summary, meta
