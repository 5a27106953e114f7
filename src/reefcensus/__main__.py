"""``python -m reefcensus``: the ``reefcensus`` command, for environments without the script."""

from reefcensus.cli import main

main()
