"""The allocbench command line (typer + rich): one module per command, each parsing its arguments,
calling the library and rendering what it returns (no logic of its own). cli/common.py holds the typer
app, the consoles and main(); importing a command module registers its command, in the order below
(the order of `allocbench --help`)."""

from . import allocators, bench, check, compare, envelope, examples, report, run, suite, sweep, validate  # noqa: E402,F401
from .common import app, main

__all__ = ["app", "main"]
