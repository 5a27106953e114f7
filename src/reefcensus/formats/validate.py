"""One field validator for every reader: what each field must satisfy, and what happens
otherwise (the README's validation table is generated from :data:`FIELD_RULES`).

Readers call :func:`validate_fields` on their numeric columns (navigation, poses) and
:func:`validate_detections` on the detections table they built.  A value that breaks a rule
rejects its row with ``file, line, field, reason``; nothing is clamped or dropped silently.
Angles inside ±360° are wrapped (heading to [0, 2π), roll to (-π, π]); beyond that they are
taken as a unit mistake and rejected.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
import pandas as pd

from reefcensus.formats.tables import Rejects

#: Pixels may lie this far outside the image (reefcensus' pixel-centre convention: the image
#: spans -0.5 .. width - 0.5) before a point or box is rejected: tools round box edges.
PIXEL_TOLERANCE_PX = 1.0

#: Timestamps (s since the UNIX epoch) must fall in this span (1970 .. 2100): a relative
#: time from the start of a dive (>= 0) is fine, 1e308 is not.
TIME_RANGE_S = (0.0, 4102444800.0)


@dataclass(frozen=True)
class Rule:
    """What one field must satisfy: finite, and within ``[lo, hi]`` (``lo_open``: > lo)."""

    lo: float
    hi: float
    unit: str
    lo_open: bool = False
    note: str = ""

    def describe(self) -> str:
        lo = "(" if self.lo_open else "["
        return f"{lo}{self.lo:g}, {self.hi:g}] {self.unit}".strip()


TWO_PI = 2 * np.pi

#: Rules by canonical field name (angles in radians, as the readers hold them).
FIELD_RULES: dict[str, Rule] = {
    "timestamp": Rule(*TIME_RANGE_S, "s (UNIX)"),
    "latitude": Rule(-90.0, 90.0, "deg"),
    "longitude": Rule(-180.0, 180.0, "deg"),
    "northing": Rule(-2e7, 2e7, "m"),
    "easting": Rule(-2e7, 2e7, "m"),
    "x": Rule(-2e7, 2e7, "m"),
    "y": Rule(-2e7, 2e7, "m"),
    "z": Rule(-11000.0, 9000.0, "m"),
    "elevation": Rule(-11000.0, 9000.0, "m"),
    "depth": Rule(-100.0, 11000.0, "m", note="positive down; a little negative allowed"),
    "altitude": Rule(
        0.0,
        1000.0,
        "m",
        lo_open=True,
        note="0 is a DVL without bottom lock: kept as NaN and flagged",
    ),
    "roll": Rule(-TWO_PI, TWO_PI, "rad", note="wrapped to (-180°, 180°]"),
    "pitch": Rule(-np.pi / 2, np.pi / 2, "rad"),
    "heading": Rule(-TWO_PI, TWO_PI, "rad", note="wrapped to [0°, 360°)"),
    "score": Rule(0.0, 1.0, ""),
}


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    """To (-π, π]."""
    return -np.remainder(-a + np.pi, TWO_PI) + np.pi


def validate_fields(
    values: pd.DataFrame,
    lines: np.ndarray,
    rejects: Rejects,
    *,
    keep: np.ndarray,
    columns: dict[str, str] | None = None,
    optional: frozenset[str] = frozenset(),
) -> tuple[pd.DataFrame, np.ndarray]:
    """Check every column of ``values`` named in :data:`FIELD_RULES`.

    Parameters
    ----------
    values : DataFrame of float
        Canonical field names (angles in radians).
    lines : (n,) int
        File line of each row (1-based), for the rejected table.
    keep : (n,) bool
        Rows still in play; only they are checked and reported.
    columns : dict
        ``{field: column name in the file}``, to name the file's column in the reason.
    optional : set
        Fields that may be NaN (missing) without rejecting the row.

    Returns
    -------
    values : a copy with angles wrapped and ``altitude`` 0 set to NaN; an ``altitude_status``
        column (``ok``, ``missing``, ``no_bottom_lock``) is added when ``altitude`` is present
    keep : (n,) bool
    """
    keep = keep.copy()
    columns = columns or {}
    # every column as it is but altitude, heading and roll, which become floats; one table
    # built at the end (a DataFrame copy and a column set per field cost more than the checks)
    out: dict[str, Any] = {c: values[c].array for c in values.columns}
    checked = {c: values[c].to_numpy(float) for c in values.columns if c in FIELD_RULES}
    if "altitude" in checked:
        alt = checked["altitude"]
        status = np.where(np.isnan(alt), "missing", "ok").astype(object)
        zero = alt == 0
        status[zero] = "no_bottom_lock"
        out["altitude"] = checked["altitude"] = np.where(zero, np.nan, alt)
        out["altitude_status"] = status
    for name in values.columns:
        rule = FIELD_RULES.get(name)
        if rule is None:
            continue
        v = checked[name]
        # altitude 0 (no bottom lock) is NaN by now, so it counts as missing too
        missing = np.isnan(v) & (name in optional or name == "altitude")
        with np.errstate(invalid="ignore"):
            below = v <= rule.lo if rule.lo_open else v < rule.lo
            bad = ~missing & (~np.isfinite(v) | below | (v > rule.hi))
        col = columns.get(name, name)
        for i in np.flatnonzero(bad & keep):
            reason = (
                f"not a finite number: {v[i]!r}"
                if not np.isfinite(v[i])
                else f"{name} {v[i]:.6g} is outside {rule.describe()}"
            )
            if rule.unit == "rad" and np.isfinite(v[i]):
                reason += f" ({np.rad2deg(v[i]):.6g} deg)"
            line = lines[i]
            rejects.add(int(line) if line is not None and line > 0 else None, col, reason)
        keep &= ~bad
    if "heading" in checked:
        out["heading"] = np.remainder(checked["heading"], TWO_PI)
    if "roll" in checked:
        out["roll"] = _wrap_pi(checked["roll"])
    return pd.DataFrame(out, index=values.index), keep


class FileLines(Sequence[tuple[int, str]]):
    """``where`` for :func:`validate_detections` when every row has a file line and no
    field prefix: ``(line, "")`` for row i, made only for the rows rejected (a list of 10^6
    tuples would outweigh the table)."""

    def __init__(self, lines: np.ndarray) -> None:
        self.lines = lines

    def __len__(self) -> int:
        return len(self.lines)

    @overload
    def __getitem__(self, i: int) -> tuple[int, str]: ...
    @overload
    def __getitem__(self, i: slice) -> list[tuple[int, str]]: ...
    def __getitem__(self, i):
        if isinstance(i, slice):
            return [(int(n), "") for n in self.lines[i]]
        return int(self.lines[i]), ""


def validate_detections(
    df: pd.DataFrame,
    where: Sequence,
    rejects: Rejects,
    *,
    keep: np.ndarray | None = None,
    positive_size: bool = False,
    width: np.ndarray | None = None,
    height: np.ndarray | None = None,
) -> np.ndarray:
    """Check a detections table built by a reader (reefcensus pixel convention).

    - ``score`` finite and in [0, 1];
    - box corners and ``u, v`` finite, ``xmax >= xmin`` and ``ymax >= ymin`` (``> `` with
      ``positive_size``, for formats whose boxes are boxes, not points);
    - every coordinate inside the image within :data:`PIXEL_TOLERANCE_PX` where the image
      size is known (``width``/``height`` per row, NaN where unknown), and never left of or
      above the image's first pixel by more than the tolerance.

    ``where`` holds each row's ``(line, field prefix)`` for the rejected table.
    Returns the rows kept.
    """
    n = len(df)
    keep = np.ones(n, dtype=bool) if keep is None else keep.copy()
    tol = PIXEL_TOLERANCE_PX
    lo = -0.5 - tol

    def reject(i: int, field: str, reason: str) -> None:
        line, prefix = where[i]
        rejects.add(line, f"{prefix}{field}" if prefix else field, reason)
        keep[i] = False

    cols = {c: df[c].to_numpy(float) for c in ("xmin", "ymin", "xmax", "ymax", "u", "v")}
    score = df["score"].to_numpy(float) if "score" in df else np.ones(n)
    W = np.full(n, np.nan) if width is None else np.asarray(width, dtype=float)
    H = np.full(n, np.nan) if height is None else np.asarray(height, dtype=float)
    xmin, ymin, xmax, ymax, u, v = (cols[c] for c in ("xmin", "ymin", "xmax", "ymax", "u", "v"))
    # every check on every row at once; the loop below only words the first failure of a row
    with np.errstate(invalid="ignore"):
        bad_score = ~(np.isfinite(score) & (score >= 0.0) & (score <= 1.0))
        finite = np.isfinite(np.column_stack([xmin, ymin, xmax, ymax, u, v])).all(axis=1)
        w, h = xmax - xmin, ymax - ymin
        bad_size = ((w <= 0) | (h <= 0)) if positive_size else ((w < 0) | (h < 0))
        starts_before = np.minimum(np.minimum(xmin, ymin), np.minimum(u, v)) < lo
        far_right, far_bottom = np.maximum(xmax, u), np.maximum(ymax, v)
        past_right = np.isfinite(W) & (far_right > W - 0.5 + tol)
        past_bottom = np.isfinite(H) & (far_bottom > H - 0.5 + tol)
    failing = keep & (bad_score | ~finite | bad_size | starts_before | past_right | past_bottom)
    for i in map(int, np.flatnonzero(failing)):
        if bad_score[i]:
            reject(i, "score", f"score {score[i]!r} is outside [0, 1]")
            continue
        box = [cols[c][i] for c in ("xmin", "ymin", "xmax", "ymax")]
        uv = (cols["u"][i], cols["v"][i])
        if not finite[i]:
            reject(i, "bbox", f"non-finite coordinates {[float(b) for b in box]}")
        elif bad_size[i]:
            need = "positive" if positive_size else "non-negative"
            reject(i, "bbox", f"box size {w[i]:g} x {h[i]:g} px is not {need}")
        elif starts_before[i]:
            reject(
                i,
                "bbox",
                f"box ({box[0]:g}, {box[1]:g}, {box[2]:g}, {box[3]:g}) / point ({uv[0]:g}, "
                f"{uv[1]:g}) starts left of or above the image (tolerance {tol:g} px)",
            )
        else:
            size, far, edge, dim = (
                (W[i], far_right[i], "right", "width")
                if past_right[i]
                else (H[i], far_bottom[i], "bottom", "height")
            )
            reject(
                i,
                "bbox",
                f"box {edge} edge {far:g} is outside the image {dim} {size:g} px "
                f"(tolerance {tol:g} px)",
            )
    return keep


def validation_table() -> list[tuple[str, str, str]]:
    """``(field, rule, otherwise)`` rows of the README's validation table."""
    rows = []
    for name, rule in FIELD_RULES.items():
        shown = rule
        if rule.unit == "rad":
            shown = Rule(np.rad2deg(rule.lo), np.rad2deg(rule.hi), "deg", rule.lo_open)
        text = f"finite, in {shown.describe()}"
        if rule.note:
            text += f"; {rule.note}"
        rows.append((name, text, "row rejected"))
    return rows


def clip_to_image(df: pd.DataFrame, width: np.ndarray, height: np.ndarray) -> np.ndarray:
    """Clip, in place, boxes that pass the image's edge but still overlap it with a positive
    size: corners to ``[-0.5, width - 0.5] x [-0.5, height - 0.5]`` (reefcensus pixels; the
    left and top edges also where the size is unknown, NaN), ``u, v`` to the new centre.
    Boxes wholly outside are left as they are (:func:`validate_detections` rejects them).
    Returns which rows were clipped."""
    n = len(df)
    if n == 0:
        return np.zeros(0, dtype=bool)
    b = df[["xmin", "ymin", "xmax", "ymax"]].to_numpy(float)
    W = np.asarray(width, dtype=float)
    H = np.asarray(height, dtype=float)
    hi_x = np.where(np.isfinite(W), W - 0.5, np.inf)
    hi_y = np.where(np.isfinite(H), H - 0.5, np.inf)
    with np.errstate(invalid="ignore"):
        c = np.column_stack(
            [
                np.clip(b[:, 0], -0.5, hi_x),
                np.clip(b[:, 1], -0.5, hi_y),
                np.clip(b[:, 2], -0.5, hi_x),
                np.clip(b[:, 3], -0.5, hi_y),
            ]
        )
        overlaps = (c[:, 2] > c[:, 0]) & (c[:, 3] > c[:, 1])
        changed = np.isfinite(b).all(axis=1) & overlaps & (c != b).any(axis=1)
    if changed.any():
        idx = df.index[changed]
        df.loc[idx, ["xmin", "ymin", "xmax", "ymax"]] = c[changed]
        df.loc[idx, "u"] = (c[changed, 0] + c[changed, 2]) / 2
        df.loc[idx, "v"] = (c[changed, 1] + c[changed, 3]) / 2
    return changed
