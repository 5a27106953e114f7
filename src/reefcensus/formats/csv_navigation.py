"""A generic navigation CSV with a declared column mapping (``[navigation.columns]``)."""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd

from reefcensus.errors import InputError
from reefcensus.formats.navigation import NavigationReader, TimeOrder, header_cells
from reefcensus.formats.registry import Format, register
from reefcensus.formats.tables import (
    ReadResult,
    Rejects,
    iso8601_seconds,
    iter_csv_text,
    numeric_columns,
    refuse_semicolon_csv,
    reject_wrong_width,
)
from reefcensus.formats.validate import validate_fields

#: Canonical names a generic CSV may map its columns to.
CSV_FIELDS = (
    "timestamp",
    "northing",
    "easting",
    "x",
    "y",
    "latitude",
    "longitude",
    "depth",
    "elevation",
    "roll",
    "pitch",
    "heading",
    "altitude",
    "image",
)


# --------------------------------------------------------------------------- generic CSV
def read_csv_navigation(
    path: str | PathLike[str],
    *,
    columns: dict[str, str] | None = None,
    angles: Literal["degrees", "radians"] = "degrees",
    time_format: Literal["unix", "iso8601", "auto"] = "unix",
) -> ReadResult:
    """A navigation CSV with a declared column mapping (see :func:`iter_csv_navigation`)."""
    return iter_csv_navigation(path, columns=columns, angles=angles, time_format=time_format).read()


def iter_csv_navigation(
    path: str | PathLike[str],
    *,
    columns: dict[str, str] | None = None,
    angles: Literal["degrees", "radians"] = "degrees",
    time_format: Literal["unix", "iso8601", "auto"] = "unix",
) -> NavigationReader:
    """A navigation CSV with a declared column mapping.

    Parameters
    ----------
    columns : dict
        ``{field: column name in the file}`` for the fields in :data:`CSV_FIELDS`; fields
        not given are looked up by their own name.  Needed: ``timestamp``, one position pair
        (``northing``/``easting``, ``x``/``y`` or ``latitude``/``longitude``), ``depth`` or
        ``elevation``, ``roll``, ``pitch``, ``heading``; optional: ``altitude``, ``image``.
    angles : 'degrees' or 'radians'
        Unit of roll, pitch and heading in the file.
    time_format : 'unix', 'iso8601' or 'auto'
        Timestamps as seconds since the UNIX epoch or ISO 8601 text (UTC unless an offset
        is given); ``auto`` decides from the first non-empty timestamp cell.
    """
    mapping = dict(columns or {})
    unknown = sorted(set(mapping) - set(CSV_FIELDS))
    if unknown:
        raise InputError(
            path,
            f"unknown navigation field(s) {unknown} in the column mapping",
            field="columns",
            expected=f"fields among {list(CSV_FIELDS)}",
        )
    if angles not in ("degrees", "radians"):
        raise InputError(
            path, f"angles = {angles!r}", field="angles", expected="'degrees' or 'radians'"
        )
    rejects = Rejects(path)
    meta: dict[str, object] = {
        "format": "csv",
        "attitude_convention": "zyx-body",
        "angles": angles,
        "time_format": time_format,
    }
    pieces = _csv_pieces(path, mapping, angles, time_format, rejects, meta)
    return NavigationReader(path, pieces, rejects, meta)


def _csv_header(
    path: str | PathLike[str], raw: pd.DataFrame, mapping: dict[str, str]
) -> tuple[dict[str, str], tuple[str, str], str, list[str]]:
    """``present`` (field: column), the position pair, the vertical field and the needed
    fields, from the first piece's header."""
    present = {f: mapping.get(f, f) for f in CSV_FIELDS if mapping.get(f, f) in raw.columns}
    for f, col in mapping.items():
        if col not in raw.columns:
            refuse_semicolon_csv(path)
            raise InputError(
                path,
                f"mapped column {col!r} (for {f}) is not in the file",
                line=1,
                field=f,
                expected=f"one of {[c for c in raw.columns if c != '_line']}",
            )
    pairs = [("northing", "easting"), ("x", "y"), ("latitude", "longitude")]
    position = next((p for p in pairs if p[0] in present and p[1] in present), None)
    if position is None:
        refuse_semicolon_csv(path)
        raise InputError(
            path,
            "no position columns",
            line=1,
            expected="northing+easting, x+y or latitude+longitude (map them "
            "with [navigation.columns])",
        )
    vertical = "depth" if "depth" in present else "elevation" if "elevation" in present else None
    if vertical is None:
        raise InputError(path, "no vertical column", line=1, expected="depth or elevation")
    needed = ["timestamp", *position, vertical, "roll", "pitch", "heading"]
    missing = [f for f in needed if f not in present]
    if missing:
        raise InputError(
            path,
            f"missing navigation field(s) {missing}",
            line=1,
            expected="a column for each (map them with [navigation.columns])",
        )
    return present, position, vertical, needed


def _csv_pieces(
    path: str | PathLike[str],
    mapping: dict[str, str],
    angles: str,
    time_format: str,
    rejects: Rejects,
    meta: dict[str, object],
):
    order = TimeOrder(path)
    header = None
    numbers = frozenset(mapping.get(f, f) for f in CSV_FIELDS if f not in ("timestamp", "image"))
    if time_format == "unix":
        numbers |= {mapping.get("timestamp", "timestamp")}
    for raw in iter_csv_text(path, floats=numbers):
        if header is None:
            header = _csv_header(path, raw, mapping)
            if time_format == "auto":
                time_format = _guess_time_format(raw[header[0]["timestamp"]])
                meta["time_format"] = time_format
        present, _, vertical, needed = header
        keep = reject_wrong_width(raw, rejects)
        lines = raw["_line"].to_numpy()
        numeric = {f: present[f] for f in needed if f != "timestamp"}
        if "altitude" in present:
            numeric["altitude"] = present["altitude"]
        if time_format == "unix":
            numeric["timestamp"] = present["timestamp"]
        values, ok = numeric_columns(
            raw, numeric, lines, rejects, optional=frozenset({"altitude"}), keep=keep
        )
        keep &= ok
        if time_format == "iso8601":
            text = raw[present["timestamp"]]
            seconds = iso8601_seconds(text)
            for i in np.flatnonzero(keep & np.isnan(seconds)):
                rejects.add(
                    int(lines[i]), present["timestamp"], f"not an ISO 8601 time: {text.iloc[i]!r}"
                )
                keep[i] = False
            values["timestamp"] = seconds
        elif time_format != "unix":
            raise InputError(
                path,
                f"time_format = {time_format!r}",
                field="time_format",
                expected="'unix' or 'iso8601'",
            )
        if angles == "degrees":
            for c in ("roll", "pitch", "heading"):
                values[c] = np.deg2rad(values[c])
        values, keep = validate_fields(values, lines, rejects, keep=keep, columns=present)
        table = values.loc[keep].copy()
        if vertical == "elevation":
            table["z"] = table.pop("elevation")
        if "altitude" not in table:
            table["altitude"] = np.nan
            table["altitude_status"] = "missing"
        if "image" in present:
            table["image"] = raw.loc[keep, present["image"]].fillna("").astype(str)
        table = table.reset_index(drop=True)
        order.check(table["timestamp"].to_numpy(), lines[keep])
        yield table


def _guess_time_format(cells: pd.Series) -> Literal["unix", "iso8601"]:
    first = next((str(c).strip() for c in cells.head(50) if str(c).strip()), "")
    try:
        float(first)
        return "unix"
    except ValueError:
        parsed = pd.to_datetime(pd.Series([first]), errors="coerce", utc=True, format="ISO8601")
        return "iso8601" if parsed.notna().all() else "unix"


def _sniff(path: Path, head: str | None) -> bool:
    if head is None:
        return False
    lowered = {c.lower() for c in header_cells(head)}
    return "timestamp" in lowered and (
        {"northing", "easting"} <= lowered
        or {"x", "y"} <= lowered
        or {"latitude", "longitude"} <= lowered
    )


register(
    Format(
        kind="navigation",
        priority=30,
        name="csv",
        sniff=_sniff,
        read=iter_csv_navigation,
        description="generic navigation CSV (column mapping, degrees or radians, UNIX or ISO 8601)",
    )
)
