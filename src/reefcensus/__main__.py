"""``python -m reefcensus``: the command line."""

from reefcensus.cli import main

main()
