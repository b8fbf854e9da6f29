"""`python -m allocbench.cli`: the same as the `allocbench` command."""

from . import main

main()
