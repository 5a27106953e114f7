"""Small HTML pieces the report's sections are made of; every value passed in is escaped
(see ``docs/architecture.md``)."""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Figure:
    """A PNG in the run folder and its caption."""

    caption: str
    path: Path


def esc(v: Any) -> str:
    """``str(v)``, HTML-escaped."""
    return html.escape(str(v))


def table(
    header: list[str],
    rows: list[list[Any]],
    numeric: set[int] | None = None,
    *,
    sortable: bool = False,
) -> str:
    """An HTML table (cells escaped); the columns in ``numeric`` are right-aligned.

    On a narrow screen (a phone) each row is stacked as a card of "header: value" lines, so
    that no column (an interval) hides in a box that scrolls sideways.  A ``sortable`` table
    (a wide one: the per-quadrat table) keeps its columns, scrolls inside its box with a hint,
    and sorts by a column when its header is clicked (:data:`SORT_SCRIPT`)."""
    numeric = numeric or set()
    head = "".join(
        f"<th>{esc(h)}</th>" if not sortable else f"<th tabindex='0'>{esc(h)} ⇅</th>"
        for h in header
    )

    def cell(i: int, c: Any) -> str:
        label = f" data-label='{esc(header[i])}'" if i < len(header) and not sortable else ""
        cls = " class='n'" if i in numeric else ""
        return f"<td{cls}{label}>{esc(c)}</td>"

    body = "".join("<tr>" + "".join(cell(i, c) for i, c in enumerate(r)) + "</tr>" for r in rows)
    kind = "sortable" if sortable else "stack"
    hint = (
        "<p class='hint'>Click a column's header to sort by it; the table scrolls sideways.</p>"
        if sortable
        else ""
    )
    return (
        f"{hint}<div class='scroll'><table class='{kind}'><thead><tr>{head}</tr></thead>"
        f"<tbody>{body}</tbody></table></div>"
    )


#: sorts a ``sortable`` table by the column whose header is clicked (numbers as numbers, a
#: second click the other way); inline, so the page needs no network
SORT_SCRIPT = """document.querySelectorAll('table.sortable').forEach(function (t) {
  t.querySelectorAll('th').forEach(function (th, col) {
    function sort() {
      var body = t.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      var up = th.getAttribute('aria-sort') !== 'ascending';
      t.querySelectorAll('th').forEach(function (h) { h.removeAttribute('aria-sort'); });
      th.setAttribute('aria-sort', up ? 'ascending' : 'descending');
      function key(r) {
        var s = r.cells[col].textContent, v = parseFloat(s);
        return isNaN(v) ? s : v;
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        var c = typeof x === 'number' && typeof y === 'number' ? x - y
          : String(x).localeCompare(String(y));
        return up ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    }
    th.addEventListener('click', sort);
    th.addEventListener('keydown', function (e) { if (e.key === 'Enter') { sort(); } });
  });
});"""


def items(pairs: list[tuple[str, str]]) -> str:
    """A list of "**name**: text" items."""
    return "<ul>" + "".join(f"<li><b>{esc(k)}</b>: {esc(v)}</li>" for k, v in pairs) + "</ul>"


def figure(fig: Figure) -> str:
    """The figure, linked to its full size, with its caption."""
    name, caption = esc(fig.path.name), esc(fig.caption)
    return (
        f"<figure><a href='{name}'><img src='{name}' alt='{caption}'></a>"
        f"<figcaption>{caption}</figcaption></figure>"
    )


def fmt(v: float | None, digits: int = 3) -> str:
    """``v`` with ``digits`` decimals; a dash for none or not finite."""
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def interval(lo: float, hi: float, digits: int = 0) -> str:
    return f"{lo:.{digits}f}–{hi:.{digits}f}"


def sig(v: float | None, digits: int = 2) -> str:
    """``v`` to ``digits`` significant digits (a density of 0.0812 is "0.081", 12.3 "12"); a
    dash for none or not finite.  More digits than the data's precision read as precision
    the survey does not have."""
    if v is None or not np.isfinite(v):
        return "–"
    if v == 0:
        return "0"
    if abs(v) >= 10 ** (digits - 1):
        return f"{v:.0f}"
    return f"{v:#.{digits}g}"


def slug(text: str) -> str:
    """``text`` usable in a file name (every character but letters and digits: ``_``)."""
    return "".join(c if c.isalnum() else "_" for c in text)
