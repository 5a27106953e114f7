"""CRS parsing, the local ENU frame, and transforms between geographic and world coordinates."""

from __future__ import annotations

from functools import lru_cache
from os import PathLike

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError

from reefcensus.errors import InputError

WGS84 = CRS.from_epsg(4326)
ECEF = CRS.from_epsg(4978)


def parse_crs(
    text: str | int, *, source: str | PathLike[str] | None = None, field: str | None = None
) -> CRS:
    """A projected CRS (metres) from an EPSG code, ``"EPSG:n"``, PROJ string or WKT."""
    try:
        crs = CRS.from_user_input(text)
    except CRSError as exc:
        raise InputError(
            source,
            f"unknown CRS {text!r} ({exc})",
            field=field,
            expected="an EPSG code such as 'EPSG:32755', a PROJ string or WKT",
        ) from None
    if not crs.is_projected:
        raise InputError(
            source,
            f"CRS {crs.name!r} is not projected",
            field=field,
            expected="a projected CRS in metres (x = Easting, y = Northing), e.g. a UTM zone",
        )
    unit = crs.axis_info[0].unit_name if crs.axis_info else "metre"
    if unit not in ("metre", "meter"):
        raise InputError(
            source, f"CRS {crs.name!r} has units {unit!r}", field=field, expected="metres"
        )
    return crs


def local_crs(origin_latitude: float, origin_longitude: float) -> CRS:
    """The local ENU frame of a survey without a CRS: transverse Mercator centred on the origin.

    Within a survey's extent (a few km) this matches a tangent-plane ENU frame to well under
    a centimetre horizontally, and it is a real CRS, so outputs open in QGIS at the right place.
    """
    return CRS.from_proj4(
        f"+proj=tmerc +lat_0={origin_latitude:.10f} +lon_0={origin_longitude:.10f} "
        "+k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    )


@lru_cache(maxsize=32)
def _transformer(src: str, dst: str) -> Transformer:
    return Transformer.from_crs(CRS.from_user_input(src), CRS.from_user_input(dst), always_xy=True)


def transformer(src: CRS, dst: CRS) -> Transformer:
    """Cached ``always_xy`` transformer (lon/lat order for geographic CRSs)."""
    return _transformer(src.to_wkt(), dst.to_wkt())


def lonlat_to_world(
    longitude: ArrayLike, latitude: ArrayLike, crs: CRS
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x, y = transformer(WGS84, crs).transform(np.asarray(longitude), np.asarray(latitude))
    return np.asarray(x, dtype=float), np.asarray(y, dtype=float)


def world_to_lonlat(
    x: ArrayLike, y: ArrayLike, crs: CRS
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    lon, lat = transformer(crs, WGS84).transform(np.asarray(x), np.asarray(y))
    return np.asarray(lon, dtype=float), np.asarray(lat, dtype=float)


def grid_bearing_of_north(longitude: ArrayLike, latitude: ArrayLike, crs: CRS) -> NDArray:
    """Angle (radians, clockwise from grid north) at which true north points in ``crs``.

    Computed numerically by projecting a point 1e-5 degrees north of each location, so it
    holds for any projection.  Add it to a true heading to get the grid heading.
    """
    lon = np.ravel(np.asarray(longitude, dtype=float))
    lat = np.ravel(np.asarray(latitude, dtype=float))
    x0, y0 = lonlat_to_world(lon, lat, crs)
    x1, y1 = lonlat_to_world(lon, lat + 1e-5, crs)
    return np.arctan2(x1 - x0, y1 - y0)
