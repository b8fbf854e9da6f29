"""The allocbench command line (typer + rich). Parses, calls the library, renders; no logic."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Closed-loop benchmark of thrust allocators for over-actuated underwater vehicles.")
# Tables are wide: when the output is not a terminal (a log, a pipe), do not wrap them at 80 columns.
out = Console(width=None if sys.stdout.isatty() else 220)
err = Console(stderr=True)
STATE = {"debug": False}

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2


class InputError(Exception):
    """Bad input already rendered as a list of problems."""

    def __init__(self, problems: list[str]):
        self.problems = problems


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors.")) -> None:
    STATE["debug"] = debug


def _load(paths: list[Path]):
    """Load every scenario; raise InputError listing every problem of every file."""
    from .scenario import ScenarioError, load_scenario

    scenarios, problems = [], []
    for p in paths:
        try:
            scenarios.append(load_scenario(p))
        except ScenarioError as exc:
            problems += [f"{exc.source}: {line}" for line in exc.problems]
    if problems:
        raise InputError(problems)
    return scenarios


def _fmt(value: float, digits: int = 3) -> str:
    import math

    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if value == 0:
        return "0"
    if abs(value) >= 1000 or abs(value) < 1e-3:
        return f"{value:.2e}"
    return f"{value:.{digits}g}"


RUN_TABLE = [
    ("position_rmse_m", "pos RMSE\n[m]"), ("position_max_m", "pos max\n[m]"),
    ("wrench_error_force_rms_N", "wrench err\nF [N]"), ("saturation_fraction", "sat.\nfrac"),
    ("energy_quadratic_N2s", "∫Σf²\n[N²s]"), ("energy_electrical_J", "E_el\n[J]"),
    ("solve_time_p50_us", "p50\n[µs]"), ("solve_time_p99_us", "p99\n[µs]"),
    ("solve_time_max_us", "max\n[µs]"), ("iterations_mean", "iter\nmean"), ("iterations_max", "iter\nmax"),
    ("failed_steps", "failed"), ("cost_gap_rel_max", "cost gap\nrel max"),
    ("thrust_error_max_N", "|f−f*|\nmax [N]"),
]


def _run_table(result):
    from rich.table import Table

    table = Table(title=f"{result.scenario.name}  →  {result.folder}", title_justify="left")
    table.add_column("allocator", style="bold")
    table.add_column("outcome")
    for _, header in RUN_TABLE:
        table.add_column(header, justify="right")
    for o in result.outcomes:
        if o.run is None:
            table.add_row(o.allocator, f"[red]{o.status}[/]", *["–"] * len(RUN_TABLE))
            continue
        style = "" if o.status == "completed" else "[yellow]"
        table.add_row(o.allocator, f"{style}{o.status}", *[_fmt(o.run.metrics.get(k)) for k, _ in RUN_TABLE])
    return table


def _progress_callbacks(progress, width: int = 28):
    """Callbacks for fly() / rerun_baseline() that keep one progress bar per allocator in flight
    (several fly at once) and print every outcome that is not `completed`. They take the same
    leading key as the caller gives: on_start(*key, steps), on_progress(*key, k, steps) and
    on_done(*prefix, outcome) with key = (*prefix, outcome.allocator), e.g. key = (allocator,)
    for fly and (scenario, allocator) for rerun_baseline."""
    tasks: dict[tuple, int] = {}

    def on_start(*args):
        *key, steps = args
        tasks[tuple(key)] = progress.add_task(" ".join(k[:16] for k in key)[:width], total=steps)

    def on_progress(*args):
        *key, k, steps = args
        progress.update(tasks[tuple(key)], completed=k)

    def on_done(*args):
        *prefix, outcome = args
        key = (*prefix, outcome.allocator)
        if key in tasks:
            progress.remove_task(tasks.pop(key))
        if outcome.status != "completed":
            err.print(f"[yellow]{': '.join(key)}: {outcome.status}:[/] {outcome.message}",
                      highlight=False, soft_wrap=True)

    return on_start, on_progress, on_done


@app.command()
def run(scenarios: List[Path] = typer.Argument(..., help="Scenario TOML files."),
        allocator: Optional[List[str]] = typer.Option(None, "--allocator", "-a",
                                                      help="Allocator name (repeatable); default: the scenario's list."),
        out_dir: Path = typer.Option(Path("results"), "--out", help="Parent folder of the run folders."),
        tolerance: Optional[str] = typer.Option(None, "--tolerance", help="default | low | mid | high"),
        resume: bool = typer.Option(False, "--resume", help="Fly only the allocators missing from the folder."),
        report: bool = typer.Option(True, "--report/--no-report", help="Write report.md and figures."),
        isolate: Optional[bool] = typer.Option(None, "--isolate/--no-isolate",
                                               help="Fly each allocator in its own worker process "
                                                    "(default: on with more than one allocator)."),
        timeout: Optional[float] = typer.Option(None, "--timeout", min=0.001,
                                                help="Seconds per allocator flight (start-up not counted)."),
        jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1,
                                           help="Allocators flown at once, each in its own worker "
                                                "(default: the number of cores; 1 for the quietest timing)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar.")) -> None:
    """Fly scenarios once per allocator, print the table, write results and the report."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from .allocators.base import TOLERANCE_PRESETS
    from .runner import fly

    if tolerance is not None and tolerance not in TOLERANCE_PRESETS:
        raise InputError([f"--tolerance: unknown preset {tolerance!r}; expected one of "
                          + ", ".join(TOLERANCE_PRESETS)])
    loaded = _load(scenarios)
    if allocator:
        from .scenario import allocator_name_problem

        bad = [p for p in (allocator_name_problem(a) for a in allocator) if p]
        if bad:
            raise InputError([f"--allocator: {p}" for p in bad])
    failed = False
    progress = Progress(TextColumn("{task.description:<28}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                        TimeRemainingColumn(), console=err, disable=quiet, transient=True)
    if jobs is None:
        from .runner import default_jobs

        jobs = default_jobs() if isolate is not False else 1
    elif jobs > 1 and isolate is False:
        raise InputError(["--jobs: flying allocators at once needs worker processes; drop --no-isolate"])
    with progress:
        for sc in loaded:
            on_start, on_progress, on_done = _progress_callbacks(progress)
            result = fly(sc, list(allocator) if allocator else None, out_dir, tolerance=tolerance,
                         resume=resume, command=sys.argv, on_start=on_start, on_progress=on_progress,
                         on_done=on_done, isolate=isolate, timeout=timeout, jobs=jobs)
            out.print(_run_table(result))
            if report:
                from .report import write_report

                err.print(f"report: {write_report(result.folder, jobs=min(jobs, 2))}")
            failed |= not result.ok
    raise typer.Exit(EXIT_FAILED if failed else EXIT_OK)


def _sweep_problems(exc) -> list[str]:
    """A SweepError's problems, one line each, prefixed with its file."""
    return [f"{exc.source}: {p}" if exc.source else p for p in exc.problems]


@app.command()
def validate(scenarios: List[Path] = typer.Argument(..., help="Scenario or sweep TOML files.")) -> None:
    """Check scenario and sweep files: print every problem (exit 2) or a one-line summary per file.

    A file with a top-level `scenario` key is a sweep file: its scenario and every cell are checked."""
    import warnings

    from .sweep import SweepError, describe, is_sweep_file, prepare
    from .thrusters import DOF_NAMES, summary

    lines, problems = [], []
    for path in scenarios:
        try:
            if is_sweep_file(path):
                spec, cells, _ = prepare(path)
                lines.append(f"{path}: ok, {describe(spec, cells)}")
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                (sc,) = _load([path])
        except SweepError as exc:
            problems += _sweep_problems(exc)
            continue
        except InputError as exc:
            problems += exc.problems
            continue
        s = summary(sc)
        att = s["attainable"]
        axes = " ".join(f"{d}[{_fmt(lo)},{_fmt(hi)}]" for d, (lo, hi) in zip(DOF_NAMES, att))
        line = f"{path}: ok, {s['thrusters']} thrusters, rank K = {s['rank']}, attainable {axes} (N, N m)"
        if s["uncontrollable"]:
            line += f"; uncontrollable: {'; '.join(s['uncontrollable'])}"
        lines.append(line)
    if problems:
        raise InputError(problems)
    for line in lines:
        out.print(line, highlight=False, soft_wrap=True)


@app.command()
def allocators() -> None:
    """List allocators: name, family, backend package and version, availability."""
    from rich.table import Table

    from .allocators.registry import availability, backend_version, specs

    table = Table(title="allocators")
    for col in ("name", "family", "backend", "version", "available"):
        table.add_column(col)
    for name, spec in specs().items():
        ok, why = availability(spec)
        table.add_row(name, spec.family, spec.backend or "allocbench", backend_version(spec.backend) or "–",
                      "yes" if ok else f"[red]no[/]: {why}")
    out.print(table)


@app.command()
def envelope(scenario: Path = typer.Argument(..., help="Scenario TOML file."),
             planes: str = typer.Option("X-Y,X-N,Z-M,Z-K", "--planes", help="Comma-separated DOF pairs."),
             out_file: Optional[Path] = typer.Option(None, "--out", help="PNG file (default: <name>-envelope.png)."),
             slices: bool = typer.Option(False, "--slices", help="Also compute slices (other DOFs held at 0)."),
             directions: int = typer.Option(72, "--directions", min=8, help="LP directions per slice.")) -> None:
    """Attainable-wrench envelopes {K f : f_min <= f <= f_max} projected on planes (paper Fig. 2)."""
    from rich.table import Table

    from .envelope import envelopes, parse_planes, plot_envelopes, summary_rows

    try:
        chosen = parse_planes(planes)
    except ValueError as exc:
        raise InputError([f"--planes: {line}" for line in str(exc).splitlines()])
    (sc,) = _load([scenario])
    result = envelopes(sc, planes=chosen, slices=slices, directions=directions)
    path = plot_envelopes(result, out_file or Path(f"{sc.name}-envelope.png"))
    table = Table(title=f"attainable wrench envelopes: {sc.name}", title_justify="left")
    for col in ("plane", "1st axis range", "2nd axis range", "area", "unit", "slice area", "degraded/nominal"):
        table.add_column(col, justify="right")
    for r in summary_rows(result):
        (a0, a1), (b0, b1) = r["nominal_extent"]
        table.add_row(r["plane"], f"{_fmt(a0)}…{_fmt(a1)}", f"{_fmt(b0)}…{_fmt(b1)}", _fmt(r["nominal_area"]),
                      r["area_unit"], _fmt(r["slice_area"]), _fmt(r["area_ratio"]))
    out.print(table)
    err.print(f"figure: {path}")


@app.command()
def compare(results: List[Path] = typer.Argument(..., help="Results folders (or folders of them)."),
            baseline: Optional[str] = typer.Option(None, "--baseline", help="Add ratios to this allocator."),
            metric: Optional[List[str]] = typer.Option(None, "--metric", "-m", help="Metric column (repeatable)."),
            fmt: str = typer.Option("table", "--format", "-f", help="table | markdown | csv | json")) -> None:
    """One table across runs and scenarios, allocators as rows."""
    from .compare import compare_table, load_runs, render, rich_table

    if fmt not in ("table", "markdown", "csv", "json"):
        raise InputError([f"--format: unknown format {fmt!r}; expected table, markdown, csv or json"])
    table = compare_table(load_runs(results), metrics=metric or None, baseline=baseline)
    if fmt == "table":
        out.print(rich_table(table))
    else:
        sys.stdout.write(render(table, fmt) + ("" if fmt == "csv" else "\n"))


@app.command("report")
def report_cmd(results: List[Path] = typer.Argument(..., help="Results folders.")) -> None:
    """Regenerate report.md and figures/*.png from the files of results folders alone."""
    from .report import write_report

    for folder in results:
        out.print(f"{write_report(folder)}", highlight=False)


@app.command("check")
def check_cmd(results: Optional[List[Path]] = typer.Argument(None, help="Results folders (or folders of them)."),
              baseline: Path = typer.Option(..., "--baseline",
                                            help="The baseline results folder (e.g. results/baseline)."),
              tolerances: Optional[Path] = typer.Option(None, "--tolerances",
                                                        help="TOML overrides of the default tolerances."),
              rerun: bool = typer.Option(False, "--rerun",
                                         help="Re-fly the baseline's scenarios with its allocators, check those."),
              rerun_out: Optional[Path] = typer.Option(None, "--out",
                                                       help="With --rerun: keep the re-flown runs here "
                                                            "(default: a temporary folder, removed)."),
              allow_scenario_change: bool = typer.Option(False, "--allow-scenario-change",
                                                         help="Compare even if a scenario file differs."),
              update: bool = typer.Option(False, "--update-baseline",
                                          help="Make RESULTS (or, with --rerun, fresh runs) the new baseline; "
                                               "print what changed."),
              retries: int = typer.Option(2, "--retries", min=0,
                                          help="With --rerun: re-fly an allocator whose median time regressed up "
                                               "to N more times; it fails only if it regresses every time."),
              show_all: bool = typer.Option(False, "--all", help="Also list every value within tolerance."),
              markdown: Optional[Path] = typer.Option(None, "--markdown",
                                                      help="Append the report as Markdown to this file "
                                                           "(e.g. $GITHUB_STEP_SUMMARY)."),
              jobs: int = typer.Option(1, "--jobs", "-j", min=1,
                                       help="With --rerun: allocators re-flown at once (default 1: the "
                                            "quietest timing; the gate compares timing ratios)."),
              quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar.")) -> None:
    """CI regression gate: accuracy against tight tolerances, solve times as ratios to the calibration.

    Exit 0 when every value holds, 1 on any regression, 2 on unusable input.
    """
    import shutil
    import tempfile

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from .check import check, confirm_timing, load_tolerances, markdown_report, report_sections, rerun_baseline, \
        rich_table, update_baseline

    if rerun and results:
        raise InputError(["give RESULTS or --rerun, not both"])
    if not rerun and not results:
        raise InputError(["nothing to check: give RESULTS folders, or --rerun to re-fly the baseline"])
    if rerun_out is not None and not rerun:
        raise InputError(["--out is only used with --rerun"])
    tol = load_tolerances(tolerances)
    # CI logs are not terminals: rich would wrap the table at 80 columns.
    console = out if out.is_terminal else Console(width=200)
    tmp = progress = None
    try:
        if rerun:
            if rerun_out is None:
                tmp = tempfile.mkdtemp(prefix="allocbench-check-")
            folder = rerun_out or Path(tmp)
            progress = Progress(TextColumn("{task.description:<32}"), BarColumn(),
                                TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(), console=err,
                                disable=quiet, transient=True)
            on_start, on_progress, on_done = _progress_callbacks(progress, width=32)
            callbacks = dict(command=sys.argv, on_start=on_start, on_progress=on_progress, on_done=on_done,
                             jobs=jobs)
            progress.start()
            results = rerun_baseline(baseline, folder, **callbacks)
            if rerun_out is not None:
                err.print(f"re-flown runs: {rerun_out}")
        if update:
            if progress is not None:
                progress.stop()
            upd = update_baseline(results, baseline, tol)
            if upd.diff is not None:
                changes = upd.changes()
                if changes:
                    console.print(rich_table(changes, f"changes to the baseline {baseline} (accuracy: every value "
                                             "not bit-identical; timing: beyond tolerance)", status=True))
                else:
                    console.print("no metric changed (timing within tolerance)")
                for sc, a in upd.added_allocators:
                    console.print(f"new allocator in the baseline: {sc}: {a}", highlight=False)
                for n in upd.diff.notes:
                    err.print(f"note: {n}", highlight=False, soft_wrap=True)
            for sc in upd.added:
                console.print(f"added scenario: {sc}", highlight=False)
            for sc in upd.kept:
                console.print(f"kept (no new run given): {sc}", highlight=False)
            console.print(f"baseline updated: {', '.join(map(str, upd.written))}", highlight=False)
            raise typer.Exit(EXIT_OK)
        report = check(results, baseline, tol, allow_scenario_change=allow_scenario_change)
        if rerun and retries and report.regressions:
            report = confirm_timing(report, baseline, folder, retries=retries, **callbacks)
    finally:
        if progress is not None:
            progress.stop()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    for title, style, findings in report_sections(report, show_all):
        console.print(rich_table(findings, title, style))
    for n in report.notes:
        err.print(f"note: {n}", highlight=False, soft_wrap=True)
    if markdown is not None:
        with open(markdown, "a", encoding="utf-8") as fh:
            fh.write(markdown_report(report, show_all) + "\n")
    style = "bold red" if report.regressions else "bold green"
    console.print(f"[{style}]{report.summary()}[/]", highlight=False)
    raise typer.Exit(report.exit_code)


@app.command()
def bench(scenario: Path = typer.Argument(..., help="Scenario TOML file (vehicle, thrusters, weights)."),
          samples: int = typer.Option(1000, "--samples", min=10, help="Random wrench demands."),
          tolerance: Optional[List[str]] = typer.Option(None, "--tolerance", help="Preset (repeatable); default: default and high."),
          allocator: Optional[List[str]] = typer.Option(None, "--allocator", "-a", help="Allocator (repeatable); default: all available."),
          out_dir: Optional[Path] = typer.Option(None, "--out", help="Folder for bench.csv, summary.csv, bench.md."),
          outside_share: float = typer.Option(0.2, "--outside-share", min=0.0, max=1.0, help="Share of demands outside the attainable set."),
          smooth_steps: int = typer.Option(500, "--smooth-steps", min=0, help="Steps of the smooth (warm-start) sequence."),
          seed: int = typer.Option(0, "--seed"),
          batch: bool = typer.Option(False, "--batch",
                                     help="Random set: one solve_batch call per allocator that has one "
                                          "(throughput; the others per call)."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar.")) -> None:
    """Open-loop benchmark: every allocator on the same sampled demands, checked against the exact reference."""
    from rich.progress import BarColumn, Progress, TextColumn

    from .bench import bench_scenario
    from .compare import fmt_number

    folder = out_dir or Path("results") / f"bench-{scenario.stem}"
    _load([scenario])
    progress = Progress(TextColumn("{task.description:<36}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                        console=err, disable=quiet, transient=True)
    with progress:
        task = progress.add_task("bench", total=None)

        def on_progress(label, done, total):
            progress.update(task, description=str(label)[:36], completed=done, total=total)

        _, summary, _ = bench_scenario(scenario, samples=samples, tolerances=tuple(tolerance or ("default", "high")),
                                       allocators=allocator or None, out=folder, outside_share=outside_share,
                                       seed=seed, smooth_steps=smooth_steps, progress=on_progress, command=sys.argv,
                                       batch=batch)
    from rich.table import Table

    cols = [c for c in ("allocator", "tolerance", "set", "mode", "success_rate_pct", "correct_rate_pct", "time_p50_us", "time_p99_us",
                        "time_shm_us", "cost_gap_rel_max", "thrust_error_max_N") if c in summary.columns]
    headers = {"success_rate_pct": "success\n%", "correct_rate_pct": "correct\n%", "time_p50_us": "p50\n[µs]",
               "time_p99_us": "p99\n[µs]", "time_shm_us": "shm\n[µs]", "cost_gap_rel_max": "cost gap\nrel max",
               "thrust_error_max_N": "|f−f*|\nmax [N]"}
    table = Table(title=f"bench: {scenario}  →  {folder}", title_justify="left")
    for c in cols:
        table.add_column(headers.get(c, c), justify="left" if c in ("allocator", "tolerance", "set", "mode") else "right")
    for _, row in summary.iterrows():
        table.add_row(*[str(row[c]) if c in ("allocator", "tolerance", "set", "mode") else fmt_number(row[c])
                        for c in cols])
    out.print(table)


@app.command("sweep")
def sweep_cmd(sweep_file: Path = typer.Argument(..., help="Sweep TOML file (docs/sweeps.md)."),
              executor: str = typer.Option("local", "--executor", help="local | dask"),
              scheduler: Optional[str] = typer.Option(None, "--scheduler",
                                                      help="Dask scheduler address (tcp://HOST:PORT); "
                                                           "default with --executor dask: a LocalCluster."),
              workers: Optional[int] = typer.Option(None, "--workers", min=1,
                                                    help="Local processes or LocalCluster workers "
                                                         "(default: CPU count)."),
              out_dir: Optional[Path] = typer.Option(None, "--out", help="Sweep folder (default results/sweep-<name>)."),
              resume: bool = typer.Option(False, "--resume", help="Skip the cells whose folder is complete."),
              baseline: Optional[str] = typer.Option(None, "--baseline",
                                                     help="Allocator of the paired differences "
                                                          "(default: the file's, else the first)."),
              timeout: Optional[float] = typer.Option(None, "--timeout", help="Seconds one cell may run."),
              dry_run: bool = typer.Option(False, "--dry-run",
                                           help="Validate, list the cells (id and parameters, one per line) "
                                                "and exit without flying or writing anything."),
              quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar.")) -> None:
    """Parameter sweeps over grid, random draws, faults and seeds, locally or on a Dask cluster."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from .sweep import SweepError, describe, prepare, run_sweep

    if dry_run:
        try:
            spec, cells, _ = prepare(sweep_file)
        except SweepError as exc:
            raise InputError(_sweep_problems(exc))
        for c in cells:
            out.print(f"{c.id}  {c.label()}", highlight=False, soft_wrap=True)
        err.print(f"{sweep_file}: {describe(spec, cells)}; --dry-run: nothing flown", highlight=False,
                  soft_wrap=True)
        raise typer.Exit(EXIT_OK)

    progress = Progress(TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(),
                        TimeRemainingColumn(), console=err, disable=quiet, transient=True)
    task = {"id": None}

    def on_progress(done, total, cell):
        if task["id"] is None:
            task["id"] = progress.add_task("cells", total=total)
        progress.update(task["id"], completed=done)
        if cell is not None and cell.status not in ("completed",):
            bad = ", ".join(f"{a}: {o}" for a, o in cell.outcomes.items() if o != "completed")
            err.print(f"[yellow]{cell.id}[/] {bad}", highlight=False)

    try:
        with progress:
            result = run_sweep(sweep_file, executor=executor, scheduler=scheduler, workers=workers, out=out_dir,
                               resume=resume, baseline=baseline, progress=on_progress, timeout=timeout,
                               command=sys.argv)
    except SweepError as exc:
        raise InputError(_sweep_problems(exc))
    for n in result.notes:
        err.print(f"note: {n}", highlight=False, soft_wrap=True)
    out.print(f"{result.name}: {len(result.ran)} cells flown in {result.wall_s:.1f} s "
              f"({result.executor}), {len(result.skipped)} already complete -> {result.folder}", highlight=False)
    out.print(f"{result.csv}\n{result.markdown}", highlight=False)
    raise typer.Exit(EXIT_OK if result.ok else EXIT_FAILED)


def main() -> None:
    """Console entry point: maps bad input to exit 2 with one line per problem, no traceback."""
    import warnings

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        err.print(f"[yellow]warning:[/] {message}", highlight=False, soft_wrap=True)

    warnings.showwarning = one_line_warning
    interrupted = "interrupted: every allocator that finished is kept; the manifest says the run is incomplete"
    try:
        code = app(standalone_mode=False)
    except typer.Exit as exc:
        if exc.exit_code == 130:
            err.print(interrupted)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        err.print(interrupted)
        sys.exit(130)
    except InputError as exc:
        for p in exc.problems:
            err.print(f"[red]error:[/] {p}", highlight=False, soft_wrap=True)
        sys.exit(EXIT_INPUT)
    except Exception as exc:
        from .allocators.base import AllocatorError     # imported here: numpy/pandas are slow to import
        from .results import ResultsError

        if isinstance(exc, (AllocatorError, ResultsError)) and not STATE["debug"]:
            for line in str(exc).splitlines():
                err.print(f"[red]error:[/] {line}", highlight=False, soft_wrap=True)
            sys.exit(EXIT_INPUT)
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):   # typer/click usage errors
            exc.show()
            sys.exit(EXIT_INPUT)
        if type(exc).__name__ == "Abort":
            err.print("aborted")
            sys.exit(130)
        if STATE["debug"]:
            raise
        err.print(f"[red]error:[/] {type(exc).__name__}: {exc} (run with --debug for the traceback)")
        sys.exit(EXIT_FAILED)
    sys.exit(code if isinstance(code, int) else EXIT_OK)


if __name__ == "__main__":
    main()
