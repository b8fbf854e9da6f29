"""The typer app and what every command shares: the consoles, styled tags, progress bars, the
exit codes, InputError and main(). Commands live one per module (cli/run.py, cli/compare.py, ...)
and only parse, call the library and render. Heavy imports (numpy, pandas, the solvers) happen
inside the commands so that `allocbench --help` stays fast."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.text import Text

if TYPE_CHECKING:
    from rich.progress import Progress

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Closed-loop benchmark of thrust allocators for over-actuated underwater vehicles.",
)


def make_console(**kw) -> Console:
    """A console that prints every string as given: names, messages and file contents come from users
    and files, so no rich markup (`[/]`, `[x, y, z]`) and no emoji codes (`:x:`) are interpreted.
    Styled output goes through `tagged` (or `Text` cells in tables)."""
    return Console(markup=False, emoji=False, **kw)


def tagged(tag: str, style: str, text: str = "") -> Text:
    """`tag text` with only the tag styled, e.g. `error: <message>` with `error:` in red."""
    return Text.assemble((tag, style), " " + text if text else "")


# Tables are wide: when the output is not a terminal (a log, a pipe), do not wrap them at 80 columns
# (unless COLUMNS says how wide to be).
out = make_console(width=None if sys.stdout.isatty() or os.environ.get("COLUMNS", "").isdigit() else 220)
err = make_console(stderr=True)
# The options of the commands that fly cells on the sweep executors (sweep, suite): one declaration each.
EXECUTOR_OPTION = typer.Option("local", "--executor", help="local | dask")
SCHEDULER_OPTION = typer.Option(
    None,
    "--scheduler",
    help="Dask scheduler address (tcp://HOST:PORT); default with --executor dask: a LocalCluster.",
)
WORKERS_OPTION = typer.Option(
    None,
    "--workers",
    min=1,
    help="Local processes or LocalCluster workers (default and cap: the cores; fewer if short of memory).",
)
TIMEOUT_OPTION = typer.Option(None, "--timeout", help="Seconds one cell may run.")
# every command with a progress bar
QUIET_OPTION = typer.Option(False, "--quiet", "-q", help="No progress bar.")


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
def _main(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    STATE["debug"] = debug


def note(text: str) -> None:
    """`note: text` on stderr."""
    err.print(f"note: {text}", highlight=False, soft_wrap=True)


def warn(text: str) -> None:
    """`warning: text` on stderr, the tag in yellow."""
    err.print(tagged("warning:", "yellow", text), highlight=False, soft_wrap=True)


def announce_plugins(names) -> None:
    """One stderr line naming the plug-in modules that flying `names` imports (code named by a file)."""
    from ..allocators.registry import plugin_modules

    modules = plugin_modules(names)
    if modules:
        err.print(f"importing plug-in modules: {', '.join(modules)}", highlight=False, soft_wrap=True)


def announce_file_plugins(path: Path, override=None) -> None:
    """announce_plugins for a sweep or suite file: `override` (the -a names) if given, else the file's
    top-level `allocators` list. A file that does not read announces nothing: flying it names the problem."""
    from ..model.toml import ProblemsError, read_toml_file

    names = list(override or [])
    if not names:
        try:
            listed = read_toml_file(path).get("allocators")
        except (OSError, UnicodeDecodeError, ProblemsError):
            return
        names = [a for a in listed if isinstance(a, str)] if isinstance(listed, list) else []
    announce_plugins(names)


def load_scenarios(paths: list[Path]):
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


def check_out_folder(path: Path | None) -> None:
    """Refuse an `--out` folder that is, or lies inside, an existing file (before anything is computed)."""
    for p in () if path is None else (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise InputError([f"--out: {p} is an existing file; --out names a folder"])
            return


def sweep_problems(exc) -> list[str]:
    """A SweepError's problems, one line each, prefixed with its file."""
    return [f"{exc.source}: {p}" if exc.source else p for p in exc.problems]


def fmt(value: float, digits: int = 3) -> str:
    """A number for a one-line summary: '–' for missing, 3 significant digits, e-notation beyond."""
    import math

    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if value == 0:
        return "0"
    if abs(value) >= 1000 or abs(value) < 1e-3:
        return f"{value:.2e}"
    return f"{value:.{digits}g}"


def progress_bar(width: int, *columns, quiet: bool):
    """A transient progress bar on stderr: the task description (allocator and scenario names, shown
    as given) in `width` characters, a bar, then `columns`. Off with --quiet and when stderr is not a
    terminal (a log would only get blank lines from it)."""
    from rich.progress import BarColumn, Progress, TextColumn

    return Progress(
        TextColumn(f"{{task.description:<{width}}}", markup=False),
        BarColumn(),
        *columns,
        console=err,
        disable=quiet or not err.is_terminal,
        transient=True,
    )


PROGRESS_LINE_S = 10.0  # without a terminal: at most one "step k of n" line this often


def progress_lines(quiet: bool) -> bool:
    """Print progress as lines on stderr instead of a bar: stderr is not a terminal (a log, a pipe:
    the bar is off, and minutes of silence look like a hang) and --quiet was not given."""
    return not quiet and not err.is_terminal


def progress_line(text: str) -> None:
    """One progress line on stderr (see progress_lines)."""
    err.print(text, highlight=False, soft_wrap=True)


def progress_callbacks(
    progress: Progress, lines: bool = False
) -> tuple[Callable[..., None], Callable[..., None], Callable[..., None]]:
    """Callbacks for fly() / rerun_baseline() that keep one progress bar per allocator in flight
    (several fly at once) and print every outcome that is not `completed`. They take the same
    leading key as the caller gives: on_start(*key, steps), on_progress(*key, k, steps) and
    on_done(*prefix, outcome) with key = (*prefix, outcome.allocator), e.g. key = (allocator,)
    for fly and (scenario, allocator) for rerun_baseline. With the bar shown, says so on stderr when the
    kernels are about to be compiled (a cold numba cache: the bar would sit at 0 % for ~30 s). With
    `lines` (progress_lines), a `completed` outcome is a line too, `<key>: completed in <s> s`, and a
    flight in progress is `<key>: step <k> of <steps>` at most every PROGRESS_LINE_S seconds."""
    import time

    from ..dynamics.compiled import kernel_cache_cold

    if not progress.disable and kernel_cache_cold():
        err.print("compiling kernels (first run only)…", highlight=False)
    tasks: dict[tuple, int] = {}
    started: dict[tuple, float] = {}

    def on_start(*args):
        *key, steps = args
        tasks[tuple(key)] = progress.add_task(" ".join(key), total=steps)  # names never cut
        started[tuple(key)] = time.monotonic()

    last = [time.monotonic()]

    def on_progress(*args):
        *key, k, steps = args
        progress.update(tasks[tuple(key)], completed=k)
        if lines and k < steps and time.monotonic() - last[0] >= PROGRESS_LINE_S:
            last[0] = time.monotonic()
            progress_line(f"{' '.join(key)}: step {k} of {steps}")

    def on_done(*args):
        *prefix, outcome = args
        key = (*prefix, outcome.allocator)
        if key in tasks:
            progress.remove_task(tasks.pop(key))
        if outcome.status != "completed":
            err.print(tagged(f"{': '.join(key)}: {outcome.status}:", "yellow", outcome.message), soft_wrap=True)
        elif lines:
            seconds = time.monotonic() - started.pop(key, time.monotonic())
            progress_line(f"{': '.join(key)}: completed in {seconds:.1f} s")

    return on_start, on_progress, on_done


def print_outside(progress, renderable) -> None:
    """Print to stdout with the progress bars (on stderr) out of the way: stopped (transient bars are
    erased), printed, restarted. Printed beside a live bar on the same terminal, the table would start
    on the bar's line and be partly redrawn over."""
    progress.stop()
    out.print(renderable)
    progress.start()


def _print_errors(lines) -> None:
    for line in lines:
        err.print(tagged("error:", "red", line), highlight=False, soft_wrap=True)


def _exit_on(exc: Exception) -> int:
    """The exit code of an exception no command caught (after printing what it says)."""
    from ..allocators.base import AllocatorError  # imported here: numpy/pandas are slow to import
    from ..results import ResultsError

    if isinstance(exc, (AllocatorError, ResultsError)) and not STATE["debug"]:
        _print_errors(str(exc).splitlines())
        return EXIT_INPUT
    if hasattr(exc, "show") and hasattr(exc, "exit_code"):  # typer/click usage errors
        exc.show()
        return EXIT_INPUT
    if type(exc).__name__ == "Abort":
        err.print("aborted")
        return 130
    if STATE["debug"]:
        raise  # main() calls this while handling `exc`
    if isinstance(exc, OSError) and exc.filename is not None:  # e.g. a read-only or missing destination
        names = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
        _print_errors([f"{names}: {exc.strerror or exc}"])
        return EXIT_INPUT
    err.print(
        tagged("error:", "red", f"{type(exc).__name__}: {exc} (run with --debug for the traceback)"), soft_wrap=True
    )
    return EXIT_FAILED


def main() -> None:
    """Console entry point: maps bad input to exit 2 with one line per problem, no traceback."""
    import warnings

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        warn(str(message))

    warnings.showwarning = one_line_warning
    from ..sim.interrupts import watching_sigint

    try:
        with watching_sigint():  # a KeyboardInterrupt an allocator raises is then its failure, not a Ctrl-C
            code = app(standalone_mode=False)
    except typer.Exit as exc:  # `run` prints its own "interrupted: ..." line before exit 130
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)
    except InputError as exc:
        _print_errors(exc.problems)
        sys.exit(EXIT_INPUT)
    except Exception as exc:
        sys.exit(_exit_on(exc))
    sys.exit(code if isinstance(code, int) else EXIT_OK)
