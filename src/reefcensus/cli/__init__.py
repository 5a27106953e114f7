"""``reefcensus`` command line: one module per stage group, one error boundary (``app``).

Each command parses, validates, calls one API function and prints a short summary (or, with
``--json``, one JSON object on stdout)."""

from __future__ import annotations

# isort: off
# each module registers its commands on ``app``, in this order (the order of ``--help``)
from reefcensus.cli import survey, localise, aggregate, analyse, sdm, run, simulate  # noqa: F401
from reefcensus.cli import annotate, detect, segment  # noqa: F401
from reefcensus.cli import catalogue  # noqa: F401

# isort: on
from reefcensus.cli.app import app

__all__ = ["app", "main"]


def main() -> None:
    """The ``reefcensus`` entry point."""
    app()
