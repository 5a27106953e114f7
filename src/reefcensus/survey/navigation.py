"""Navigation in the world frame, and poses at image times.

The readers (:mod:`reefcensus.formats.navigation` and the format modules) give the *raw
navigation* table; :func:`navigation_to_world` turns it into the world navigation table
``timestamp, x, y, z, roll, pitch, heading, altitude`` (+ image columns), and
:func:`interpolate_poses` / :func:`interpolate_poses_streamed` give the poses at image times.
"""

from __future__ import annotations

from collections.abc import Iterable
from os import PathLike

import numpy as np
import pandas as pd
from pyproj import CRS
from scipy.spatial.transform import Rotation, Slerp

from reefcensus.crs import (
    WGS84,
    grid_bearing_of_north,
    local_crs,
    lonlat_to_world,
    transformer,
)
from reefcensus.errors import InputError
from reefcensus.formats.navigation import Origin
from reefcensus.frames import euler_from_rotation_ned, rotation_ned_from_body

WORLD_NAV_COLUMNS = ["timestamp", "x", "y", "z", "roll", "pitch", "heading", "altitude"]
IMAGE_COLUMNS = ("image", "image_right")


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
