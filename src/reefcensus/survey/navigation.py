"""Navigation readers (generic CSV, ACFR ``stereo_pose_est.data``, oplab CSV), conversion to
the world frame, and pose interpolation at image times.

Every reader returns a :class:`ReadResult` whose table has the *raw navigation* columns

``timestamp`` (s, UNIX), position as ``northing, easting`` (m from the origin) or ``x, y``
(world) or ``latitude, longitude`` (degrees), ``depth`` (m, positive down) or ``z`` (m, up),
``roll, pitch, heading`` (radians, heading clockwise from north), ``altitude`` (m above the
seafloor, NaN when unknown) and optional image names (``image``, ``image_right``).

:func:`navigation_to_world` turns it into the world navigation table
``timestamp, x, y, z, roll, pitch, heading, altitude`` (+ image columns).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from pyproj import CRS
from scipy.spatial.transform import Rotation, Slerp

from reefcensus.errors import InputError
from reefcensus.frames import euler_from_rotation_ned, rotation_ned_from_body
from reefcensus.survey.crs import (
    WGS84,
    grid_bearing_of_north,
    local_crs,
    lonlat_to_world,
    transformer,
)
from reefcensus.survey.tables import (
    ReadResult,
    Rejects,
    check_utf8_head,
    iso8601_seconds,
    iter_csv_text,
    iter_text_lines,
    numeric_columns,
    read_head,
    reject_wrong_width,
    require_columns,
)
from reefcensus.survey.validate import validate_fields

WORLD_NAV_COLUMNS = ["timestamp", "x", "y", "z", "roll", "pitch", "heading", "altitude"]
IMAGE_COLUMNS = ("image", "image_right")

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


@dataclass(frozen=True, kw_only=True)
class Origin:
    """Origin of a local NED frame (degrees)."""

    latitude: float
    longitude: float


def _check_time_order(path: str | PathLike[str], t: np.ndarray, lines: np.ndarray) -> None:
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = int(bad[0])
        what = "repeats" if steps[i] == 0 else "is earlier than"
        raise InputError(
            path,
            f"timestamp {float(t[i + 1])} {what} {float(t[i])} on line {lines[i]}; "
            "navigation must be in strictly increasing time order",
            line=int(lines[i + 1]),
            field="timestamp",
            expected="increasing timestamps (sort the file, or remove the repeated sample)",
        )


class _TimeOrder:
    """:func:`_check_time_order` over a file read piece by piece (the last kept sample of
    one piece is checked against the first of the next)."""

    def __init__(self, path: str | PathLike[str]) -> None:
        self.path = path
        self.last: tuple[float, int] | None = None

    def check(self, t: np.ndarray, lines: np.ndarray) -> None:
        if not len(t):
            return
        if self.last is not None:
            t = np.concatenate([[self.last[0]], t])
            lines = np.concatenate([[self.last[1]], lines])
        _check_time_order(self.path, t, lines)
        self.last = (float(t[-1]), int(lines[-1]))


class NavigationReader:
    """A navigation file read piece by piece (about :data:`~reefcensus.survey.tables.CHUNK_BYTES`
    of the file each), so a 10^7-row file never sits in memory whole.

    Iterating yields the validated pieces of the table :func:`read_navigation` returns (same
    columns, rows in file order, time order checked across pieces); :attr:`rejects` collects
    the rejected rows and :attr:`meta` (with ``format``) is complete once the pieces are
    exhausted.  :meth:`read` joins them into the :class:`ReadResult`.
    """

    def __init__(self, path: str | PathLike[str], pieces, rejects: Rejects, meta: dict) -> None:
        self.path = Path(path)
        self._pieces = pieces
        self.rejects = rejects
        self.meta = meta

    def __iter__(self):
        return iter(self._pieces)

    def read(self) -> ReadResult:
        pieces = list(self)
        full = [p for p in pieces if len(p)] or pieces[:1]
        table = full[0] if len(full) == 1 else pd.concat(full, ignore_index=True)
        meta = dict(self.meta)
        fmt = meta.pop("format")
        return ReadResult(table, self.rejects.frame(), "navigation", fmt, meta)


# --------------------------------------------------------------------------- ACFR
def read_acfr_navigation(path: str | PathLike[str]) -> ReadResult:
    """ACFR ``stereo_pose_est.data`` (see :func:`iter_acfr_navigation`)."""
    return iter_acfr_navigation(path).read()


_ACFR_NAMES = [
    "pose_id",
    "timestamp",
    "latitude",
    "longitude",
    "northing",
    "easting",
    "depth",
    "roll",
    "pitch",
    "heading",
    "image",
    "image_right",
    "altitude",
    "bounding_radius",
    "crossover",
]


def iter_acfr_navigation(path: str | PathLike[str]) -> NavigationReader:
    """ACFR ``stereo_pose_est.data``.

    Header lines start with ``%``; ``ORIGIN_LATITUDE`` / ``ORIGIN_LONGITUDE`` lines give the
    origin of the local NED frame.  Data lines have 15 columns (pose id, time s, latitude,
    longitude, X north m, Y east m, Z depth m, roll, pitch, yaw rad, left image, right image,
    altitude m, bounding radius m, crossover flag) or, in the older form, 13 (without latitude
    and longitude).  The angles are the stereo rig's XYZ Euler angles from NED
    (``meta['attitude_convention'] == 'acfr-camera-xyz'``); they are kept as given.
    """
    path = Path(path)
    rejects = Rejects(path)
    meta: dict[str, object] = {"format": "acfr-stereo-pose"}
    return NavigationReader(path, _acfr_pieces(path, rejects, meta), rejects, meta)


def _acfr_pieces(path: Path, rejects: Rejects, meta: dict[str, object]):
    origin: dict[str, float] = {}
    width: int | None = None
    order = _TimeOrder(path)
    yielded = False
    for first, text_lines in iter_text_lines(path):
        rows: list[list[str]] = []
        lines: list[int] = []
        for n, raw in enumerate(text_lines, start=first):
            line = raw.strip()
            if not line or line.startswith("%"):
                continue
            tokens = line.split()
            key = tokens[0].upper()
            if key in ("ORIGIN_LATITUDE", "ORIGIN_LONGITUDE"):
                try:
                    origin[key] = float(tokens[1])
                except (IndexError, ValueError):
                    raise InputError(
                        path,
                        f"cannot read {tokens[0]} value in {line!r}",
                        line=n,
                        field=tokens[0],
                        expected="a number in degrees",
                    ) from None
                continue
            if width is None:
                if len(tokens) not in (13, 15):
                    raise InputError(
                        path,
                        f"first data line has {len(tokens)} columns",
                        line=n,
                        expected="15 columns (or 13 in the older form)",
                    )
                width = len(tokens)
            if len(tokens) != width:
                rejects.add(n, None, f"{len(tokens)} columns, expected {width} like the first row")
                continue
            rows.append(tokens)
            lines.append(n)
        if width is not None and rows:
            yielded = True
            yield _acfr_table(rows, lines, width, rejects, order)
    if width is None:
        raise InputError(path, "no data lines", expected="pose lines after the % header")
    if not yielded:
        yield _acfr_table([], [], width, rejects, order)
    meta.update(columns=width, attitude_convention="acfr-camera-xyz")
    if origin:
        if len(origin) != 2:
            raise InputError(
                path,
                "only one of ORIGIN_LATITUDE / ORIGIN_LONGITUDE is given",
                expected="both origin lines",
            )
        meta["origin"] = Origin(
            latitude=origin["ORIGIN_LATITUDE"], longitude=origin["ORIGIN_LONGITUDE"]
        )
    elif width == 13:
        meta["origin"] = None


def _acfr_table(
    rows: list[list[str]], lines: list[int], width: int, rejects: Rejects, order: _TimeOrder
) -> pd.DataFrame:
    names = (
        _ACFR_NAMES
        if width == 15
        else [c for c in _ACFR_NAMES if c not in ("latitude", "longitude")]
    )
    raw = pd.DataFrame(rows, columns=names, dtype="string")
    line_arr = np.array(lines, dtype=int)
    numeric = [c for c in names if c not in ("image", "image_right", "pose_id")]
    values, keep = numeric_columns(
        raw, {c: c for c in numeric}, line_arr, rejects, optional=frozenset({"altitude"})
    )
    values, keep = validate_fields(values, line_arr, rejects, keep=keep)
    table = values.loc[keep].copy()
    for c in ("pose_id", "image", "image_right"):
        table[c] = raw.loc[keep, c].astype(str)
    table = table.reset_index(drop=True)
    order.check(table["timestamp"].to_numpy(), line_arr[keep])
    return table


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


def _oplab_pieces(path: str | PathLike[str], rejects: Rejects, meta: dict[str, object]):
    order = _TimeOrder(path)
    vehicle: bool | None = None
    for raw in iter_csv_text(path):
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
        table = values.loc[keep].copy()
        if not vehicle:
            table["image"] = image[keep].astype(str)
        table = table.reset_index(drop=True)
        order.check(table["timestamp"].to_numpy(), lines[keep])
        yield table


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
    order = _TimeOrder(path)
    header = None
    for raw in iter_csv_text(path):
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


def sniff_navigation_format(path: str | PathLike[str]) -> str | None:
    """``acfr``, ``oplab`` or ``csv`` from the first 64 KB of a file; None if not navigation."""
    path = Path(path)
    text = read_head(path)
    if text is None:
        return None
    head = text.splitlines()[:40] or [""]
    if "ORIGIN_LATITUDE" in text or (head[0].startswith("%") and path.suffix == ".data"):
        return "acfr"
    first = next((h for h in head if h.strip()), "")
    cols = [c.strip() for c in first.split(",")]
    if cols[:2] == OPLAB_COLUMNS[:2] or set(OPLAB_COLUMNS) <= set(cols):
        return "oplab"
    if set(OPLAB_VEHICLE_COLUMNS) <= set(cols):
        return "oplab"
    lowered = {c.lower() for c in cols}
    if "timestamp" in lowered and (
        {"northing", "easting"} <= lowered
        or {"x", "y"} <= lowered
        or {"latitude", "longitude"} <= lowered
    ):
        return "csv"
    return None


def read_navigation(path: str | PathLike[str], format: str = "auto", **options) -> ReadResult:
    """Read navigation in any supported format (``auto`` sniffs it)."""
    return iter_navigation(path, format, **options).read()


def iter_navigation(path: str | PathLike[str], format: str = "auto", **options) -> NavigationReader:
    """Navigation in any supported format, piece by piece (:class:`NavigationReader`)."""
    if format == "auto":
        sniffed = sniff_navigation_format(path)
        if not sniffed is not None:
            check_utf8_head(path, "a UTF-8 text navigation file")
        if sniffed is None:
            raise InputError(
                path,
                "cannot tell the navigation format",
                field="format",
                expected="acfr, oplab or csv (set [navigation] format)",
            )
        format = sniffed
    readers = {
        "acfr": iter_acfr_navigation,
        "oplab": iter_oplab_navigation,
        "csv": iter_csv_navigation,
    }
    if format not in readers:
        raise InputError(
            path,
            f"unknown navigation format {format!r}",
            field="format",
            expected=f"one of {sorted(readers)}",
        )
    if format != "csv" and options:
        raise InputError(
            path, f"options {sorted(options)} apply only to format 'csv'", field="format"
        )
    return readers[format](path, **options)


# --------------------------------------------------------------------------- world frame
def navigation_to_world(
    nav: pd.DataFrame,
    crs: CRS,
    *,
    origin: Origin | None = None,
    source: str | PathLike[str] | None = None,
) -> pd.DataFrame:
    """Raw navigation (module docstring) to the world table in ``crs``.

    Positions relative to an origin (``northing``/``easting``) are placed through the local
    transverse Mercator frame of that origin; geographic positions are projected.  Headings
    are turned from true north to grid north (the meridian convergence, from pyproj) whenever
    positions pass through geographic coordinates.  ``z = -depth``.
    """
    out = pd.DataFrame({"timestamp": nav["timestamp"].to_numpy(dtype=float)})
    heading = nav["heading"].to_numpy(dtype=float)
    if {"x", "y"} <= set(nav.columns):
        x, y = nav["x"].to_numpy(float), nav["y"].to_numpy(float)
    elif {"northing", "easting"} <= set(nav.columns) and origin is not None:
        frame = local_crs(origin.latitude, origin.longitude)
        lon, lat = transformer(frame, WGS84).transform(
            nav["easting"].to_numpy(float), nav["northing"].to_numpy(float)
        )
        x, y = lonlat_to_world(lon, lat, crs)
        heading = heading + grid_bearing_of_north(lon, lat, crs)
    elif {"latitude", "longitude"} <= set(nav.columns):
        lon, lat = nav["longitude"].to_numpy(float), nav["latitude"].to_numpy(float)
        x, y = lonlat_to_world(lon, lat, crs)
        heading = heading + grid_bearing_of_north(lon, lat, crs)
    else:
        raise InputError(
            source,
            "navigation positions are northing/easting from an origin, but no origin is known",
            field="origin",
            expected="ORIGIN_LATITUDE/ORIGIN_LONGITUDE in the file, or [survey] "
            "origin_latitude / origin_longitude in survey.toml",
        )
    out["x"], out["y"] = x, y
    out["z"] = -nav["depth"].to_numpy(float) if "depth" in nav else nav["z"].to_numpy(float)
    out["roll"] = nav["roll"].to_numpy(float)
    out["pitch"] = nav["pitch"].to_numpy(float)
    out["heading"] = np.mod(heading, 2 * np.pi)
    out["altitude"] = (
        nav["altitude"].to_numpy(float) if "altitude" in nav else np.full(len(nav), np.nan)
    )
    if "altitude_status" in nav:
        out["altitude_status"] = nav["altitude_status"].to_numpy()
    for c in IMAGE_COLUMNS:
        if c in nav:
            out[c] = nav[c].to_numpy()
    return out


# --------------------------------------------------------------------------- interpolation
def interpolate_poses(
    nav: pd.DataFrame,
    times: np.ndarray,
    *,
    extrapolate: bool = False,
    source: str | PathLike[str] | None = None,
) -> pd.DataFrame:
    """Poses of the world navigation table at ``times``.

    Positions and altitude are interpolated linearly, attitude by spherical linear
    interpolation (slerp) of ``R_NED<-B``.  A time outside the navigation span raises
    :class:`InputError` unless ``extrapolate`` (then positions are extended linearly from the
    end segments and the attitude is held).

    Parameters
    ----------
    nav : DataFrame with :data:`WORLD_NAV_COLUMNS`, strictly increasing timestamps
    times : (m,) float, seconds

    Returns
    -------
    DataFrame with :data:`WORLD_NAV_COLUMNS`, one row per time.
    """
    t = nav["timestamp"].to_numpy(float)
    times = np.asarray(times, dtype=float)
    if len(t) == 0:
        raise InputError(source, "navigation has no usable samples")
    outside = (times < t[0]) | (times > t[-1]) | ~np.isfinite(times)
    if outside.any() and not extrapolate:
        raise outside_span_error(times, outside, t[0], t[-1], source)
    out = pd.DataFrame({"timestamp": times})
    for c in ("x", "y", "z", "altitude"):
        v = nav[c].to_numpy(float)
        out[c] = np.interp(times, t, v)
        if extrapolate and len(t) > 1:
            lo, hi = times < t[0], times > t[-1]
            out.loc[lo, c] = v[0] + (times[lo] - t[0]) * (v[1] - v[0]) / (t[1] - t[0])
            out.loc[hi, c] = v[-1] + (times[hi] - t[-1]) * (v[-1] - v[-2]) / (t[-1] - t[-2])
    rotations = rotation_ned_from_body(nav["roll"], nav["pitch"], nav["heading"])
    clipped = np.clip(times, t[0], t[-1])
    if len(t) == 1:
        r = Rotation.concatenate([rotations] * len(times)) if len(times) else rotations[:0]
    else:
        r = Slerp(t, rotations)(clipped)
    roll, pitch, heading = euler_from_rotation_ned(r)
    out["roll"], out["pitch"], out["heading"] = roll, pitch, heading
    return out[WORLD_NAV_COLUMNS]


def outside_span_error(
    times: np.ndarray,
    outside: np.ndarray,
    t0: float,
    t1: float,
    source: str | PathLike[str] | None,
) -> InputError:
    """The error for ``times[outside]``, which lie outside the navigation span ``t0 .. t1``."""
    first = times[outside][0]
    return InputError(
        source,
        f"{int(outside.sum())} time(s) outside the navigation span "
        f"{float(t0)} .. {float(t1)} (first: {float(first)})",
        field="timestamp",
        expected="times within the navigation, or extrapolate = true",
    )


def interpolate_poses_streamed(
    pieces: Iterable[pd.DataFrame],
    times: np.ndarray,
    *,
    extrapolate: bool = False,
    source: str | PathLike[str] | None = None,
) -> tuple[pd.DataFrame, np.ndarray, tuple[float, float]]:
    """:func:`interpolate_poses` over a world navigation table given piece by piece (in time
    order, e.g. from :class:`NavigationReader`), holding one piece at a time: each time is
    interpolated between the same two samples as over the whole table.

    Returns
    -------
    poses : DataFrame with :data:`WORLD_NAV_COLUMNS`, one row per time; NaN where a time is
        outside the navigation span and not ``extrapolate``
    placed : (m,) bool, the times that have a pose
    span : ``(t0, t1)``, the navigation's first and last time
    """
    times = np.asarray(times, dtype=float)
    order = np.argsort(times, kind="stable")  # NaN last
    sorted_times = times[order]
    poses = pd.DataFrame(np.nan, index=np.arange(len(times)), columns=WORLD_NAV_COLUMNS)
    poses["timestamp"] = times
    placed = np.zeros(len(times), dtype=bool)
    previous = pd.DataFrame(columns=WORLD_NAV_COLUMNS)  # the last sample of the piece before
    head: pd.DataFrame | None = None  # the first two samples and the last two, with their
    tail: pd.DataFrame | None = None  # row numbers (for extrapolation)
    done = 0  # sorted_times[:done] are placed or before the navigation
    n_rows = 0
    for piece in pieces:
        if not len(piece):
            continue
        piece = piece[WORLD_NAV_COLUMNS].reset_index(drop=True)
        ends = sorted({0, 1, len(piece) - 2, len(piece) - 1} & set(range(len(piece))))
        numbered = piece.iloc[ends].assign(_row=np.add(ends, n_rows))
        head = numbered.iloc[:2] if head is None else pd.concat([head, numbered]).iloc[:2]
        tail = numbered.iloc[-2:] if tail is None else pd.concat([tail, numbered]).iloc[-2:]
        segment = piece if n_rows == 0 else pd.concat([previous, piece], ignore_index=True)
        t = segment["timestamp"].to_numpy(float)
        lo = max(done, int(np.searchsorted(sorted_times, t[0], side="left")))
        hi = int(np.searchsorted(sorted_times, t[-1], side="right"))
        if hi > lo:
            rows = order[lo:hi]
            values = interpolate_poses(segment, sorted_times[lo:hi], source=source)
            poses.iloc[rows, 1:] = values.to_numpy()[:, 1:]
            placed[rows] = True
        done = max(done, hi)
        n_rows += len(piece)
        previous = piece.iloc[-1:]
    if head is None or tail is None:
        raise InputError(source, "navigation has no usable samples")
    nav_ends = pd.concat([head, tail]).drop_duplicates("_row")
    nav_ends = nav_ends.drop(columns="_row").reset_index(drop=True)
    span = (float(nav_ends["timestamp"].iloc[0]), float(nav_ends["timestamp"].iloc[-1]))
    if extrapolate and not placed.all():
        rows = np.flatnonzero(~placed)
        values = interpolate_poses(nav_ends, times[rows], extrapolate=True, source=source)
        poses.iloc[rows, 1:] = values.to_numpy()[:, 1:]
        placed[rows] = True
    return poses, placed, span
