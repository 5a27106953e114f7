"""Progress bars on stderr (stdout stays clean for ``--json``)."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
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
        _console.print(message, highlight=False, soft_wrap=True)


class _Bar:
    def __init__(self, progress, task) -> None:
        self._p, self._t = progress, task

    def advance(self, n: float = 1, *, description: str | None = None) -> None:
        if self._p is not None:
            kw = {} if description is None else {"description": description}
            self._p.update(self._t, advance=n, **kw)


@contextmanager
def progress_bar(total: float, *, description: str, enabled: bool = True) -> Iterator[_Bar]:
    """A bar whose text can change as work goes on (e.g. the training loss); on stderr,
    shown only on a terminal."""
    if not enabled or not sys.stderr.isatty():
        yield _Bar(None, None)
        return
    from rich.progress import Progress

    with Progress(console=_console, transient=False) as p:
        yield _Bar(p, p.add_task(description, total=total))
