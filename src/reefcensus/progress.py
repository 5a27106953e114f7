"""Progress on stderr (stdout stays clean for ``--json``).

On a terminal: rich progress bars.  Anywhere else (a log file, CI, ``2>log``): plain lines,
never more than :data:`LOG_INTERVAL_S` seconds apart while a loop runs, saying what is being
done, how far it is and the time left, e.g.
``detecting in images: 3/6 (50 %), 31 s elapsed, ETA 31 s``.  The lines come from a
background thread, so a single slow step (one chunk of images) still leaves a trace; a loop
that ends before the first interval prints nothing.  :func:`heartbeat` covers what lies
between loops (the pipeline runs every stage inside one).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

from rich.console import Console
from rich.progress import track

T = TypeVar("T")

_console = Console(stderr=True)

#: when stderr is not a terminal, it never stays silent longer than this (seconds): a loop
#: prints a line every 0.8 times this, :func:`heartbeat` fills what lies between loops
LOG_INTERVAL_S = 10.0

#: when the last line went to stderr (monotonic clock), for :func:`heartbeat`
_last_line_at = [time.monotonic()]


def _print(text: str, *, markup: bool = False) -> None:
    _console.print(text, highlight=False, markup=markup, soft_wrap=True)
    _last_line_at[0] = time.monotonic()


def _duration(seconds: float) -> str:
    s = round(seconds)
    return f"{s} s" if s < 120 else f"{s // 60} min {s % 60:02d} s"


class _LogLines:
    """Plain progress lines for a stderr that is not a terminal, every ``interval_s``."""

    def __init__(self, description: str, total: float | None, interval_s: float) -> None:
        self.description, self.total, self.interval_s = description, total, interval_s
        self.done = 0.0
        self.printed = False
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="reefcensus-progress", daemon=True)

    def start(self) -> _LogLines:
        self._t0 = time.monotonic()
        self._thread.start()
        return self

    def _beat(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._line()

    def line_text(self) -> str:
        elapsed = time.monotonic() - self._t0
        done, total = self.done, self.total
        if total:
            how_far = f"{done:g}/{total:g} ({100 * done / total:.0f} %)"
            eta = f"ETA {_duration(elapsed * (total - done) / done)}" if done > 0 else "ETA unknown"
        else:
            how_far, eta = f"{done:g} done", "ETA unknown"
        return f"{self.description}: {how_far}, {_duration(elapsed)} elapsed, {eta}"

    def _line(self) -> None:
        self.printed = True
        _print(self.line_text())

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self.printed:  # a loop that was reported on says that it ended, and when
            elapsed = _duration(time.monotonic() - self._t0)
            how_far = f"{self.done:g}/{self.total:g}" if self.total else f"{self.done:g}"
            _print(f"{self.description}: {how_far} done in {elapsed}")


def _log_lines(description: str, total: float | None) -> _LogLines:
    return _LogLines(description, total, 0.8 * LOG_INTERVAL_S).start()


def progress(
    items: Iterable[T], *, description: str, total: float | None = None, enabled: bool = True
) -> Iterator[T]:
    """Iterate ``items`` with a progress bar on stderr (a terminal) or a plain line every
    0.8 x :data:`LOG_INTERVAL_S` seconds (anything else)."""
    if not enabled:
        yield from items
        return
    if not sys.stderr.isatty():
        if total is None and hasattr(items, "__len__"):
            total = len(items)  # type: ignore[arg-type]
        log = _log_lines(description, total)
        try:
            for item in items:
                yield item
                log.done += 1
        finally:
            log.stop()
        return
    yield from track(items, description=description, total=total, console=_console)


def say(message: str, *, enabled: bool = True) -> None:
    """A one-line status message on stderr (never wrapped, whatever the width)."""
    if enabled:
        _print(message, markup=True)


@contextmanager
def heartbeat(description: str, *, enabled: bool = True) -> Iterator[None]:
    """While the block runs, when stderr is not a terminal: a line ``DESCRIPTION, 20 s
    elapsed`` whenever nothing else went to stderr for :data:`LOG_INTERVAL_S` seconds (a
    stage's set-up, or a step without a loop of its own), so a log never falls silent for
    longer.  On a terminal the bars show the progress, and this prints nothing."""
    if not enabled or sys.stderr.isatty():
        yield
        return
    t0 = time.monotonic()
    stop = threading.Event()

    def beat() -> None:
        while True:
            due = max(_last_line_at[0], t0) + LOG_INTERVAL_S
            if stop.wait(max(0.0, due - time.monotonic())):
                return
            now = time.monotonic()
            if now >= max(_last_line_at[0], t0) + LOG_INTERVAL_S:  # nothing came meanwhile
                _print(f"{description}, {_duration(now - t0)} elapsed")

    thread = threading.Thread(target=beat, name="reefcensus-heartbeat", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


class _Bar:
    def __init__(self, progress: Any = None, task: Any = None, log: _LogLines | None = None):
        self._p, self._t, self._log = progress, task, log

    def advance(self, n: float = 1, *, description: str | None = None) -> None:
        if self._p is not None:
            kw = {} if description is None else {"description": description}
            self._p.update(self._t, advance=n, **kw)
        if self._log is not None:
            self._log.done += n
            if description is not None:
                self._log.description = description


@contextmanager
def progress_bar(total: float, *, description: str, enabled: bool = True) -> Iterator[_Bar]:
    """A bar whose text can change as work goes on (e.g. the training loss); on stderr, a bar
    on a terminal, plain lines elsewhere (as :func:`progress`)."""
    if not enabled:
        yield _Bar()
        return
    if not sys.stderr.isatty():
        log = _log_lines(description, total)
        try:
            yield _Bar(log=log)
        finally:
            log.stop()
        return
    from rich.progress import Progress

    with Progress(console=_console, transient=False) as p:
        yield _Bar(p, p.add_task(description, total=total))
