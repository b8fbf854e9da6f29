"""Wall time of the command line: `allocbench --help` and a full `allocbench run` of the bundled current scenario.

    python benchmarks/bench_run.py                       # --help x 7, then the bundled current scenario
    python benchmarks/bench_run.py --jobs 1              # the run with one flight at a time
    python benchmarks/bench_run.py --help-only

(a) `allocbench --help`: wall time of a fresh process (the installed console script), median of
    --repeats runs; target < 0.5 s.
(b) `allocbench run SCENARIO --out TMP -q` with the scenario's default allocator list (every
    available built-in) and the report: wall time of one run; target < 30 s on 2 cores. Where the
    time went: the run's manifest has each allocator's worker wall time; the slowest are printed,
    with the sum over all flights and the number flown at once (`jobs`).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = ROOT / "scenarios" / "bluerov2_heavy_circle_current.toml"
HELP_TARGET_S = 0.5
RUN_TARGET_S = 30.0


def _cli() -> list[str]:
    exe = shutil.which("allocbench", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "allocbench"]


def _wall(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def bench_help(repeats: int) -> float:
    _wall(_cli() + ["--help"])  # warm the OS file cache, untimed
    runs = [_wall(_cli() + ["--help"]) for _ in range(repeats)]
    median = statistics.median(runs)
    print(
        f"(a) allocbench --help: median {median:.3f} s of {repeats} "
        f"(runs: {', '.join(f'{r:.3f}' for r in runs)}); target < {HELP_TARGET_S:g} s: "
        f"{'met' if median < HELP_TARGET_S else 'NOT met'}"
    )
    return median


def bench_run(scenario: Path, jobs: int | None) -> float:
    out = Path(tempfile.mkdtemp(prefix="allocbench-bench-run-"))
    try:
        cmd = _cli() + ["run", str(scenario), "--out", str(out), "-q"]
        if jobs is not None:
            cmd += ["--jobs", str(jobs)]
        wall = _wall(cmd)
        manifest = json.loads(next(out.glob("*/manifest.json")).read_text())
        flights = {
            name: entry.get("worker", {}).get("wall_s", float("nan")) for name, entry in manifest["allocators"].items()
        }
        print(
            f"(b) {' '.join(cmd[1:3])} ... : {wall:.1f} s wall, {len(flights)} allocators, "
            f"{manifest.get('jobs', 1)} at once; target < {RUN_TARGET_S:g} s: "
            f"{'met' if wall < RUN_TARGET_S else 'NOT met'}"
        )
        total = sum(v for v in flights.values() if v == v)
        slowest = sorted(flights.items(), key=lambda kv: -kv[1])[:5]
        print(
            f"    flights: {total:.1f} s summed over the workers; slowest: "
            + ", ".join(f"{name} {secs:.1f} s" for name, secs in slowest)
        )
        return wall
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    ap.add_argument("--repeats", type=int, default=7, help="--help runs")
    ap.add_argument("--jobs", type=int, default=None, help="passed to allocbench run (default: its own)")
    ap.add_argument("--help-only", action="store_true")
    args = ap.parse_args()
    bench_help(args.repeats)
    if not args.help_only:
        bench_run(args.scenario, args.jobs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
