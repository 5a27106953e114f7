"""Progress bars on stderr (stdout stays clean for ``--json``)."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from rich.console import Console
from rich.progress import track

T = TypeVar("T")

_console = Console(stderr=True)


def progress(
    items: Iterable[T], *, description: str, total: float | None = None, enabled: bool = True
) -> Iterator[T]:
    """Iterate ``items`` with a progress bar on stderr (shown only on a terminal)."""
    if not enabled or not sys.stderr.isatty():
        yield from items
        return
    yield from track(items, description=description, total=total, console=_console)


def say(message: str, *, enabled: bool = True) -> None:
    """A one-line status message on stderr."""
    if enabled:
        _console.print(message, highlight=False)
