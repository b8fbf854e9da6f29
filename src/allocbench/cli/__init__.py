"""The allocbench command line (typer + rich). Parses, calls the library, renders; no logic."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.text import Text

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Closed-loop benchmark of thrust allocators for over-actuated underwater vehicles.")


def _console(**kw) -> Console:
    """A console that prints every string as given: names, messages and file contents come from users
    and files, so no rich markup (`[/]`, `[x, y, z]`) and no emoji codes (`:x:`) are interpreted.
    Styled output goes through `_tagged` (or `Text` cells in tables)."""
    return Console(markup=False, emoji=False, **kw)


def _tagged(tag: str, style: str, text: str = "") -> Text:
    """`tag text` with only the tag styled, e.g. `error: <message>` with `error:` in red."""
    return Text.assemble((tag, style), " " + text if text else "")


# Tables are wide: when the output is not a terminal (a log, a pipe), do not wrap them at 80 columns
# (unless COLUMNS says how wide to be).
out = _console(width=None if sys.stdout.isatty() or os.environ.get("COLUMNS", "").isdigit() else 220)
err = _console(stderr=True)
STATE = {"debug": False}

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2


class InputError(Exception):
    """Bad input already rendered as a list of problems."""

    def __init__(self, problems: list[str]):
        self.problems = problems


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        out.print(f"allocbench {__version__}", highlight=False)
        raise typer.Exit(EXIT_OK)


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
          version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    STATE["debug"] = debug


def _announce_plugins(names) -> None:
    """One stderr line naming the plug-in modules that flying `names` imports (code named by a file)."""
    from ..allocators.registry import plugin_modules

    modules = plugin_modules(names)
    if modules:
        err.print(f"importing plug-in modules: {', '.join(modules)}", highlight=False, soft_wrap=True)


def _plugin_check(sc, check: bool) -> tuple[str, list[str]]:
    """validate's word on the scenario's plug-in allocators: (note for its summary line, problems).
    Without `check` nothing is imported and the note says so; with it each plug-in is imported and
    checked (module, class, options against its constructor's signature)."""
    from ..allocators.registry import is_plugin, plugin_problems

    found = [(i, a) for i, a in enumerate(sc.allocation.allocators) if is_plugin(a)]
    names = ", ".join(a for _, a in found)
    if not found:
        return "", []
    if not check:
        return f"; plug-ins not checked: {names} (use --plugins)", []
    problems = [f"{sc.source_path}: allocation.allocators[{i}]: {p}"
                for i, a in found for p in plugin_problems(a, sc.allocation.options.get(a, {}))]
    return f"; plug-ins checked: {names}", problems


def _load(paths: list[Path]):
    """Load every scenario; raise InputError listing every problem of every file."""
    from ..model.scenario import ScenarioError, load_scenario

    scenarios, problems = [], []
    for p in paths:
        try:
            scenarios.append(load_scenario(p))
        except ScenarioError as exc:
            problems += [f"{exc.source}: {line}" for line in exc.problems]
    if problems:
        raise InputError(problems)
    return scenarios


def _out_folder(path: Path | None) -> None:
    """Refuse an `--out` folder that is, or lies inside, an existing file (before anything is computed)."""
    for p in () if path is None else (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise InputError([f"--out: {p} is an existing file; --out names a folder"])
            return


def _fmt(value: float, digits: int = 3) -> str:
    import math

    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if value == 0:
        return "0"
    if abs(value) >= 1000 or abs(value) < 1e-3:
        return f"{value:.2e}"
    return f"{value:.{digits}g}"


def _run_table(result):
    """The table of one flown scenario: compare's terminal table (its default metrics) of this run."""
    import pandas as pd
    from rich.console import Group

    from ..analysis.compare import DEFAULT_METRICS, compare_table, rich_tables

    rows = []
    for o in result.outcomes:
        metrics = o.run.metrics if o.run is not None else {}
        rows += [(o.allocator, o.status, m, metrics[m]) for m in DEFAULT_METRICS if m in metrics] or \
            [(o.allocator, o.status, "", float("nan"))]
    df = pd.DataFrame(rows, columns=["allocator", "outcome", "metric", "value"])
    df.insert(0, "scenario", result.scenario.name)
    df.insert(0, "run", str(result.folder))
    df["unit"] = ""
    table = compare_table(df)                 # every metric of df: the default ones the run has
    return Group(*rich_tables(table, width=out.width, title=f"{result.scenario.name}  →  {result.folder}"))


def _progress(width: int, *columns, quiet: bool):
    """A transient progress bar on stderr: the task description (allocator and scenario names, shown
    as given) in `width` characters, a bar, then `columns`. Off with --quiet and when stderr is not a
    terminal (a log would only get blank lines from it)."""
    from rich.progress import BarColumn, Progress, TextColumn

    return Progress(TextColumn(f"{{task.description:<{width}}}", markup=False), BarColumn(), *columns,
                    console=err, disable=quiet or not err.is_terminal, transient=True)


def _progress_callbacks(progress):
    """Callbacks for fly() / rerun_baseline() that keep one progress bar per allocator in flight
    (several fly at once) and print every outcome that is not `completed`. They take the same
    leading key as the caller gives: on_start(*key, steps), on_progress(*key, k, steps) and
    on_done(*prefix, outcome) with key = (*prefix, outcome.allocator), e.g. key = (allocator,)
    for fly and (scenario, allocator) for rerun_baseline. With the bar shown, says so on stderr when the
    kernels are about to be compiled (a cold numba cache: the bar would sit at 0 % for ~30 s)."""
    from ..dynamics.compiled import kernel_cache_cold

    if not progress.disable and kernel_cache_cold():
        err.print("compiling kernels (first run only)…", highlight=False)
    tasks: dict[tuple, int] = {}

    def on_start(*args):
        *key, steps = args
        tasks[tuple(key)] = progress.add_task(" ".join(key), total=steps)      # names never cut

    def on_progress(*args):
        *key, k, steps = args
        progress.update(tasks[tuple(key)], completed=k)

    def on_done(*args):
        *prefix, outcome = args
        key = (*prefix, outcome.allocator)
        if key in tasks:
            progress.remove_task(tasks.pop(key))
        if outcome.status != "completed":
            err.print(_tagged(f"{': '.join(key)}: {outcome.status}:", "yellow", outcome.message), soft_wrap=True)

    return on_start, on_progress, on_done


def _print_outside(progress, renderable) -> None:
    """Print to stdout with the progress bars (on stderr) out of the way: stopped (transient bars are
    erased), printed, restarted. Printed beside a live bar on the same terminal, the table would start
    on the bar's line and be partly redrawn over."""
    progress.stop()
    out.print(renderable)
    progress.start()


@app.command()
def run(scenarios: List[Path] = typer.Argument(..., help="Scenario TOML files."),
        allocator: Optional[List[str]] = typer.Option(None, "--allocator", "-a",
                                                      help="Allocator name (repeatable); default: the scenario's list."),
        out_dir: Path = typer.Option(Path("results"), "--out", help="Parent folder of the run folders."),
        tolerance: Optional[str] = typer.Option(None, "--tolerance", help="default | low | mid | high"),
        resume: bool = typer.Option(False, "--resume", help="Fly only the allocators missing from the folder."),
        force: bool = typer.Option(False, "--force",
                                   help="Replace the folder's results even if they are of another scenario "
                                        "file or of allocators not flown now (files allocbench did not write "
                                        "are kept)."),
        report: bool = typer.Option(True, "--report/--no-report", help="Write report.md and figures."),
        isolate: Optional[bool] = typer.Option(None, "--isolate/--no-isolate",
                                               help="Fly each allocator in its own worker process "
                                                    "(default: on with more than one allocator)."),
        timeout: Optional[float] = typer.Option(None, "--timeout", min=0,
                                                help="Seconds per isolated allocator flight (start-up not "
                                                     "counted); default: 20x the flight time expected from the "
                                                     "scenario's steps, at least 60 s; 0: no limit."),
        jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1,
                                           help="Allocators flown at once, each in its own worker "
                                                "(default: the number of cores; 1 for the quietest timing)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar.")) -> None:
    """Fly scenarios once per allocator, print the table, write results and the report."""
    from rich.progress import TextColumn, TimeRemainingColumn

    from ..allocators.base import TOLERANCE_PRESETS
    from ..execution.runner import fly

    if tolerance is not None and tolerance not in TOLERANCE_PRESETS:
        raise InputError([f"--tolerance: unknown preset {tolerance!r}; expected one of "
                          + ", ".join(TOLERANCE_PRESETS)])
    _out_folder(out_dir)
    loaded = _load(scenarios)
    if allocator:
        from ..model.scenario import allocator_name_problem

        bad = [p for p in (allocator_name_problem(a) for a in allocator) if p]
        if bad:
            raise InputError([f"--allocator: {p}" for p in bad])
    _check_distinct_names(scenarios, loaded)
    _announce_plugins(allocator or [a for sc in loaded for a in sc.allocation.allocators])
    failed = False
    progress = _progress(28, TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(), quiet=quiet)
    if jobs is None:
        from ..execution.runner import default_jobs

        jobs = default_jobs() if isolate is not False else 1
    elif jobs > 1 and isolate is False:
        raise InputError(["--jobs: flying allocators at once needs worker processes; drop --no-isolate"])
    from ..results import ResultsError, folder_lock
    from ..execution.runner import default_allocators, run_folder

    sc = None
    try:
        with progress:
            for sc in loaded:
                on_start, on_progress, on_done = _progress_callbacks(progress)
                with folder_lock(run_folder(out_dir, sc)):
                    result = fly(sc, list(allocator) if allocator else None, out_dir, tolerance=tolerance,
                                 resume=resume, force=force, command=sys.argv, on_start=on_start,
                                 on_progress=on_progress, on_done=on_done, isolate=isolate, timeout=timeout,
                                 jobs=jobs)
                    _print_outside(progress, _run_table(result))
                    _saturation_warning(sc.name, result)
                    failed |= not result.ok
                    if report and any(o.run is not None for o in result.outcomes):
                        from ..analysis.report import write_report

                        try:
                            err.print(f"report: {write_report(result.folder, jobs=min(jobs, 2))}")
                        except ResultsError as exc:
                            err.print(_tagged("error:", "red", f"report: {exc}"), highlight=False, soft_wrap=True)
                            failed = True
                    elif report:
                        err.print(f"report: none for {result.folder}: no allocator has results")
    except KeyboardInterrupt:
        if sc is None:
            raise
        err.print(_interrupted(run_folder(out_dir, sc), list(allocator or default_allocators(sc))),
                  highlight=False, soft_wrap=True)
        raise typer.Exit(130)
    raise typer.Exit(EXIT_FAILED if failed else EXIT_OK)


def _saturation_warning(name: str, result) -> None:
    """Say so when pinv never saturated: constrained allocators cannot differ from it then."""
    from ..analysis.report import saturation_note

    pinv = next((o for o in result.outcomes if o.allocator == "pinv" and o.run is not None), None)
    note = pinv and saturation_note(pinv.status, pinv.run.metrics.get("saturation_fraction"))
    if note:
        err.print(_tagged("warning:", "yellow", f"{name}: {note}"), highlight=False, soft_wrap=True)


def _check_distinct_names(paths: list[Path], scenarios) -> None:
    """Two scenario files with the same name would write the same results folder."""
    seen: dict[str, Path] = {}
    problems = []
    for path, sc in zip(paths, scenarios):
        if sc.name in seen:
            problems.append(f"{seen[sc.name]} and {path} have the same name {sc.name!r} (both would write "
                            f"the same results folder); give one another name")
        seen.setdefault(sc.name, path)
    if problems:
        raise InputError(problems)


def _interrupted(folder: Path, names: list[str]) -> str:
    """The line printed on Ctrl-C: what is kept and the command that flies the rest."""
    import shlex

    from ..results import ResultsError, finished_allocators, read_manifest

    try:
        finished = finished_allocators(folder, read_manifest(folder))
    except ResultsError:
        finished = set()
    names = list(dict.fromkeys(names))
    kept = sum(1 for n in names if n in finished)
    args = sys.argv[1:] + ([] if "--resume" in sys.argv else ["--resume"])
    return (f"interrupted: kept {kept} of {len(names)} allocators in {folder}; "
            f"resume with: allocbench {shlex.join(args)}")


def _sweep_problems(exc) -> list[str]:
    """A SweepError's problems, one line each, prefixed with its file."""
    return [f"{exc.source}: {p}" if exc.source else p for p in exc.problems]


@app.command()
def validate(scenarios: List[Path] = typer.Argument(..., help="Scenario or sweep TOML files."),
             plugins: bool = typer.Option(False, "--plugins",
                                          help="Import the plug-in allocators (module:Class) the files name "
                                               "and check them (module, class, options).")) -> None:
    """Check scenario and sweep files: print every problem (exit 2) or a one-line summary per file.

    A file with a top-level `scenario` key is a sweep file: its scenario and every cell are checked."""
    import warnings

    from ..sweep import SweepError, describe, is_sweep_file, prepare
    from ..model.thrusters import DOF_NAMES, summary

    lines, problems, notices = [], [], []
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
        plugin_note, found = _plugin_check(sc, plugins)
        if found:
            problems += found
            continue
        s = summary(sc)
        att = s["attainable"]
        axes = " ".join(f"{d}[{_fmt(lo)},{_fmt(hi)}]" for d, (lo, hi) in zip(DOF_NAMES, att))
        line = f"{path}: ok, {s['thrusters']} thrusters, rank K = {s['rank']}, attainable {axes} (N, N m)"
        if s["uncontrollable"]:
            line += f"; uncontrollable: {'; '.join(s['uncontrollable'])}"
        lines.append(line + plugin_note)
        notices += [f"{path}: {notice}" for notice in sc.plausibility_warnings]
    if problems:
        raise InputError(problems)
    for line in lines:
        out.print(line, highlight=False, soft_wrap=True)
    for notice in notices:
        err.print(_tagged("warning:", "yellow", notice), highlight=False, soft_wrap=True)


@app.command()
def allocators(template: bool = typer.Option(False, "--template",
                                             help="Print a ready-to-edit plug-in allocator module instead "
                                                  "(docs/plugins.md).")) -> None:
    """List allocators: name, family, backend package and version, availability."""
    if template:
        from importlib.resources import files

        sys.stdout.write(files("allocbench.allocators").joinpath("template.py").read_text(encoding="utf-8"))
        raise typer.Exit(EXIT_OK)
    from rich.table import Table

    from ..allocators.registry import availability, backend_version, specs

    table = Table(title="allocators")
    for col in ("name", "family", "backend", "version", "available"):
        table.add_column(col)
    for name, spec in specs().items():
        ok, why = availability(spec)
        table.add_row(name, spec.family, spec.backend or "allocbench", backend_version(spec.backend) or "–",
                      "yes" if ok else _tagged("no:", "red", why))
    out.print(table)


@app.command()
def envelope(scenario: Path = typer.Argument(..., help="Scenario TOML file."),
             planes: str = typer.Option("X-Y,X-N,Z-M,Z-K", "--planes", help="Comma-separated DOF pairs."),
             out_file: Optional[Path] = typer.Option(None, "--out",
                                                     help="Figure file: .png, .svg or .pdf (default: <name>-envelope.png)."),
             slices: bool = typer.Option(False, "--slices", help="Also compute slices (other DOFs held at 0)."),
             directions: int = typer.Option(72, "--directions", min=8, help="LP directions per slice.")) -> None:
    """Attainable-wrench envelopes {K f : f_min <= f <= f_max} projected on planes (paper Fig. 2)."""
    from rich.table import Table

    from ..analysis.envelope import envelopes, figure_format_problem, parse_planes, plot_envelopes, summary_rows

    try:
        chosen = parse_planes(planes)
    except ValueError as exc:
        raise InputError([f"--planes: {line}" for line in str(exc).splitlines()])
    if out_file is not None:
        if figure_format_problem(out_file):
            raise InputError([f"--out: {figure_format_problem(out_file)}"])
        _out_folder(out_file.parent)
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
            baseline: Optional[str] = typer.Option(None, "--baseline",
                                                   help="Add ratios to this allocator (within each scenario)."),
            metric: Optional[List[str]] = typer.Option(None, "--metric", "-m",
                                                       help="Metric column (repeatable), or 'all'; default: a "
                                                            "short set in the terminal, every metric otherwise."),
            aggregate: bool = typer.Option(False, "--aggregate",
                                           help="Only the table aggregated over the scenarios every allocator "
                                                "flew (default: per scenario, then that aggregate)."),
            fmt: str = typer.Option("table", "--format", "-f", help="table | markdown | csv | json")) -> None:
    """Allocators side by side, per scenario, then aggregated over the scenarios they all flew."""
    from ..analysis.compare import DEFAULT_METRICS, aggregate_table, compare_table, load_runs, render, rich_tables

    if fmt not in ("table", "markdown", "csv", "json"):
        raise InputError([f"--format: unknown format {fmt!r}; expected table, markdown, csv or json"])
    df = load_runs(results)
    if metric:
        metrics = list(metric)
    elif fmt == "table":
        metrics = [m for m in DEFAULT_METRICS if m in set(df["metric"])] or None
    else:
        metrics = None
    agg = aggregate_table(df, metrics=metrics, baseline=baseline)
    per = None if aggregate else compare_table(df, metrics=metrics, baseline=baseline)
    if aggregate and agg.empty:
        raise InputError([f"--aggregate: {agg.attrs['note']}"])
    show_agg = per is None or len(per.attrs["scenarios"]) > 1
    tables = ([] if per is None else [per]) + ([agg] if show_agg else [])
    if fmt == "table":
        for t in tables:
            if not t.empty:
                out.print(*rich_tables(t, width=out.width))
    elif fmt == "markdown":
        sys.stdout.write("\n".join(render(t, fmt) for t in tables if not t.empty) + "\n")
    else:
        sys.stdout.write(render(tables[0], fmt) + ("" if fmt == "csv" else "\n"))
    for t in tables:
        for n in t.attrs["notes"]:
            err.print(f"note: {n}", highlight=False, soft_wrap=True)
    if show_agg and (agg.empty or fmt in ("csv", "json")):      # else it is the aggregate's title
        err.print(agg.attrs["note"], highlight=False, soft_wrap=True)


@app.command("report")
def report_cmd(results: List[Path] = typer.Argument(..., help="Results folders."),
               fmt: str = typer.Option("png", "--format",
                                       help="png | svg | pdf: figures as 300 dpi PNG (always, embedded in "
                                            "report.md), plus an SVG or PDF copy of each.")) -> None:
    """Regenerate report.md and figures/*.png from the files of results folders alone."""
    from ..analysis.report import FORMATS, write_report

    if fmt not in FORMATS:
        raise InputError([f"--format: unknown format {fmt!r}; expected one of {', '.join(FORMATS)}"])
    for folder in results:
        out.print(f"{write_report(folder, formats=(fmt,))}", highlight=False)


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
              only_present: bool = typer.Option(False, "--only-present",
                                                help="Check just the baseline allocators and scenarios present in "
                                                     "RESULTS (say which were skipped)."),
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

    from rich.progress import TextColumn, TimeRemainingColumn

    from ..check import check, confirm_timing, load_tolerances, markdown_report, report_sections, rerun_baseline, \
        rich_table, update_baseline

    if rerun and results:
        raise InputError(["give RESULTS or --rerun, not both"])
    if not rerun and not results:
        raise InputError(["nothing to check: give RESULTS folders, or --rerun to re-fly the baseline"])
    if rerun_out is not None and not rerun:
        raise InputError(["--out is only used with --rerun"])
    _out_folder(rerun_out)
    if only_present and rerun:
        raise InputError(["--only-present is only used with RESULTS (--rerun re-flies every baseline allocator)"])
    tol = load_tolerances(tolerances)
    # CI logs are not terminals: rich would wrap the table at 80 columns.
    console = out if out.is_terminal else _console(width=200)
    tmp = progress = None
    try:
        if rerun:
            if rerun_out is None:
                tmp = tempfile.mkdtemp(prefix="allocbench-check-")
            folder = rerun_out or Path(tmp)
            progress = _progress(32, TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(), quiet=quiet)
            on_start, on_progress, on_done = _progress_callbacks(progress)
            callbacks = dict(command=sys.argv, on_start=on_start, on_progress=on_progress, on_done=on_done,
                             jobs=jobs)
            from ..analysis.compare import _expand
            from ..results import read_manifest

            _announce_plugins([a for f in _expand(baseline) for a in read_manifest(f)["allocators"]])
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
        report = check(results, baseline, tol, allow_scenario_change=allow_scenario_change,
                       only_present=only_present)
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
    console.print(report.summary(), style=style, highlight=False)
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
          max_steps: Optional[List[str]] = typer.Option(None, "--max-steps", metavar="PATTERN[@PRESET]=N",
                                                        help="Cap the steps per set of matching allocators "
                                                             "(repeatable; added to the default caps)."),
          no_default_caps: bool = typer.Option(False, "--no-default-caps",
                                               help="Do not apply the default step caps (slow allocators)."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar.")) -> None:
    """Open-loop benchmark: every allocator on the same sampled demands, checked against the exact reference."""
    from rich.progress import TextColumn

    from ..bench import bench_scenario, parse_caps
    from ..analysis.compare import fmt_number

    try:
        caps = parse_caps(max_steps or [], default_caps=not no_default_caps)
    except ValueError as exc:
        raise InputError([str(exc)])
    folder = out_dir or Path("results") / f"bench-{scenario.stem}"
    _out_folder(folder)
    _load([scenario])
    progress = _progress(36, TextColumn("{task.completed}/{task.total}"), quiet=quiet)
    with progress:
        task = progress.add_task("bench", total=None)

        def on_progress(label, done, total):
            progress.update(task, description=str(label)[:36], completed=done, total=total)

        _, summary, _ = bench_scenario(scenario, samples=samples, tolerances=tuple(tolerance or ("default", "high")),
                                       allocators=allocator or None, out=folder, outside_share=outside_share,
                                       seed=seed, smooth_steps=smooth_steps, progress=on_progress, command=sys.argv,
                                       batch=batch, max_steps=caps)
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
    from rich.progress import MofNCompleteColumn, TimeRemainingColumn

    from ..sweep import SweepError, describe, prepare, run_sweep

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

    progress = _progress(24, MofNCompleteColumn(), TimeRemainingColumn(), quiet=quiet)
    task = {"id": None}
    _out_folder(out_dir)

    def on_progress(done, total, cell):
        if task["id"] is None:
            task["id"] = progress.add_task("cells", total=total)
        progress.update(task["id"], completed=done)
        if cell is not None and cell.status not in ("completed",):
            bad = ", ".join(f"{a}: {o}" for a, o in cell.outcomes.items() if o != "completed")
            err.print(_tagged(cell.id, "yellow", bad), highlight=False)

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
        err.print(_tagged("warning:", "yellow", str(message)), highlight=False, soft_wrap=True)

    warnings.showwarning = one_line_warning
    try:
        code = app(standalone_mode=False)
    except typer.Exit as exc:        # `run` prints its own "interrupted: ..." line before exit 130
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)
    except InputError as exc:
        for p in exc.problems:
            err.print(_tagged("error:", "red", p), highlight=False, soft_wrap=True)
        sys.exit(EXIT_INPUT)
    except Exception as exc:
        from ..allocators.base import AllocatorError     # imported here: numpy/pandas are slow to import
        from ..results import ResultsError

        if isinstance(exc, (AllocatorError, ResultsError)) and not STATE["debug"]:
            for line in str(exc).splitlines():
                err.print(_tagged("error:", "red", line), highlight=False, soft_wrap=True)
            sys.exit(EXIT_INPUT)
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):   # typer/click usage errors
            exc.show()
            sys.exit(EXIT_INPUT)
        if type(exc).__name__ == "Abort":
            err.print("aborted")
            sys.exit(130)
        if STATE["debug"]:
            raise
        err.print(_tagged("error:", "red", f"{type(exc).__name__}: {exc} (run with --debug for the traceback)"),
                  soft_wrap=True)
        sys.exit(EXIT_FAILED)
    sys.exit(code if isinstance(code, int) else EXIT_OK)


if __name__ == "__main__":
    main()
