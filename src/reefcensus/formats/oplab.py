"""oplab navigation CSVs: the per-image camera file and oplab-pipeline's vehicle navigation."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np

from reefcensus.formats.navigation import NavigationReader, TimeOrder, header_cells
from reefcensus.formats.registry import Format, register
from reefcensus.formats.tables import (
    ReadResult,
    Rejects,
    iter_csv_text,
    numeric_columns,
    reject_wrong_width,
    require_columns,
)
from reefcensus.formats.validate import validate_fields

#: oplab-pipeline's vehicle navigation CSV (``auv_ekf_*.csv``/``auv_dr_*.csv``): no image
#: names, ``timestamp`` in seconds, then the ``vehicle_std_*`` uncertainties (kept).
OPLAB_VEHICLE_COLUMNS = [
    "timestamp",
    "northing [m]",
    "easting [m]",
    "depth [m]",
    "roll [deg]",
    "pitch [deg]",
    "heading [deg]",
    "altitude [m]",
    "latitude [deg]",
    "longitude [deg]",
]

OPLAB_COLUMNS = [
    "relative_path",
    "northing [m]",
    "easting [m]",
    "depth [m]",
    "roll [deg]",
    "pitch [deg]",
    "heading [deg]",
    "altitude [m]",
    "timestamp [s]",
    "latitude [deg]",
    "longitude [deg]",
]


# --------------------------------------------------------------------------- oplab
def read_oplab_navigation(path: str | PathLike[str]) -> ReadResult:
    """oplab navigation CSV (see :func:`iter_oplab_navigation`)."""
    return iter_oplab_navigation(path).read()


def iter_oplab_navigation(path: str | PathLike[str]) -> NavigationReader:
    """oplab navigation CSV: the per-image camera file (``relative_path``, ...,
    ``timestamp [s]``) or oplab-pipeline's vehicle navigation (``timestamp, northing [m],
    ..., longitude [deg], vehicle_std_x [m], ...``; format ``oplab-vehicle``, no images).
    Degrees; northing/easting from the origin."""
    rejects = Rejects(path)
    meta: dict[str, object] = {"format": "oplab", "attitude_convention": "zyx-body"}
    return NavigationReader(path, _oplab_pieces(path, rejects, meta), rejects, meta)


#: The columns read as numbers (both layouts), parsed as numbers by pyarrow where it can.
_OPLAB_NUMBERS = frozenset(OPLAB_VEHICLE_COLUMNS + OPLAB_COLUMNS) - {"relative_path"}


def _oplab_pieces(path: str | PathLike[str], rejects: Rejects, meta: dict[str, object]):
    order = TimeOrder(path)
    vehicle: bool | None = None
    for raw in iter_csv_text(path, floats=_OPLAB_NUMBERS):
        if vehicle is None:
            vehicle = "relative_path" not in raw.columns and "timestamp" in raw.columns
            if vehicle:
                require_columns(raw, path, OPLAB_VEHICLE_COLUMNS, "oplab vehicle navigation")
                meta["format"] = "oplab-vehicle"
            else:
                require_columns(raw, path, OPLAB_COLUMNS, "oplab navigation")
        keep = reject_wrong_width(raw, rejects)
        mapping = {
            "northing": "northing [m]",
            "easting": "easting [m]",
            "depth": "depth [m]",
            "roll": "roll [deg]",
            "pitch": "pitch [deg]",
            "heading": "heading [deg]",
            "altitude": "altitude [m]",
            "timestamp": "timestamp" if vehicle else "timestamp [s]",
            "latitude": "latitude [deg]",
            "longitude": "longitude [deg]",
        }
        std = [c for c in raw.columns if c.startswith("vehicle_std_")] if vehicle else []
        lines = raw["_line"].to_numpy()
        values, ok = numeric_columns(
            raw,
            {**mapping, **{c: c for c in std}},
            lines,
            rejects,
            optional=frozenset({"altitude", *std}),
            keep=keep,
        )
        keep &= ok
        for c in ("roll", "pitch", "heading"):
            values[c] = np.deg2rad(values[c])
        values, keep = validate_fields(values, lines, rejects, keep=keep, columns=mapping)
        if not vehicle:
            image = raw["relative_path"].fillna("")
            for i in np.flatnonzero(keep & (image == "").to_numpy()):
                rejects.add(int(lines[i]), "relative_path", "missing image path")
                keep[i] = False
        every = bool(keep.all())  # the usual case: no copy of what validate_fields copied
        table = values if every else values.loc[keep].copy()
        if not vehicle:
            table["image"] = (image if every else image[keep]).astype(str)
        table = table.reset_index(drop=True)
        order.check(table["timestamp"].to_numpy(), lines[keep])
        yield table


def _sniff(path: Path, head: str | None) -> bool:
    if head is None:
        return False
    cols = header_cells(head)
    return (
        cols[:2] == OPLAB_COLUMNS[:2]
        or set(OPLAB_COLUMNS) <= set(cols)
        or set(OPLAB_VEHICLE_COLUMNS) <= set(cols)
    )


register(
    Format(
        kind="navigation",
        priority=20,
        name="oplab",
        sniff=_sniff,
        read=iter_oplab_navigation,
        description="oplab camera navigation CSV and oplab-pipeline vehicle navigation",
    )
)
