"""The allocbench command line (typer + rich): one module per command, each parsing its arguments,
calling the library and rendering what it returns (no logic of its own). cli/common.py holds the typer
app, the consoles and main(); importing a command module registers its command, in the order below
(the order of `allocbench --help`)."""

from .common import app, main
from . import run, validate, allocators, envelope, compare, report, check, bench, sweep  # noqa: E402,F401

__all__ = ["app", "main"]
