"""GeoTIFF mosaics and DEMs: opened with rasterio, read by windows, never whole."""

from __future__ import annotations

from collections.abc import Iterator
from os import PathLike
from pathlib import Path

import numpy as np
import rasterio
from rasterio.windows import Window

from reefcensus.errors import InputError
from reefcensus.progress import progress

RASTER_SUFFIXES = (".tif", ".tiff", ".vrt", ".img")


def open_raster(path: str | PathLike[str], *, require_crs: bool = True):
    """Open a georeferenced raster; raises :class:`InputError` if it is not one."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found", expected="a GeoTIFF")
    try:
        ds = rasterio.open(path)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(path, f"cannot open raster: {exc}", expected="a GeoTIFF") from None
    if require_crs and ds.crs is None:
        ds.close()
        raise InputError(
            path,
            "raster has no CRS",
            field="crs",
            expected="a georeferenced GeoTIFF (assign one with gdal_edit.py -a_srs)",
        )
    if require_crs and ds.transform.is_identity:
        ds.close()
        raise InputError(
            path,
            "raster has no geotransform",
            field="transform",
            expected="a georeferenced GeoTIFF",
        )
    if require_crs and not ds.crs.is_projected:
        ds.close()
        raise InputError(
            path,
            f"raster CRS {ds.crs} is not projected",
            field="crs",
            expected="a projected CRS in metres",
        )
    return ds


def iter_row_windows(ds, rows: int = 1024) -> Iterator[Window]:
    for row in range(0, ds.height, rows):
        yield Window(0, row, ds.width, min(rows, ds.height - row))


def valid_mask(ds, window: Window | None = None) -> np.ndarray:
    """True where any band has data (honours nodata values, internal masks and alpha)."""
    return ds.dataset_mask(window=window) > 0


def nodata_fraction(ds, *, show_progress: bool = True) -> float:
    """Fraction of cells with no data, read in row windows."""
    missing = 0
    windows = list(iter_row_windows(ds))
    for w in progress(
        windows,
        description=f"scanning {Path(ds.name).name}",
        enabled=show_progress and len(windows) > 2,
    ):
        missing += int((~valid_mask(ds, w)).sum())
    return missing / float(ds.width * ds.height)


def raster_summary(path: str | PathLike[str], *, show_progress: bool = True) -> dict:
    with open_raster(path) as ds:
        res_x, res_y = ds.res
        summary = {
            "width": ds.width,
            "height": ds.height,
            "bands": ds.count,
            "dtype": ds.dtypes[0],
            "crs": ds.crs.to_string(),
            "resolution_m": [float(res_x), float(res_y)],
            "bounds": dict(
                zip(("left", "bottom", "right", "top"), map(float, ds.bounds), strict=True)
            ),
            "nodata": None if ds.nodata is None else float(ds.nodata),
            "nodata_fraction": nodata_fraction(ds, show_progress=show_progress),
        }
        if ds.count == 1:
            lo, hi = np.inf, -np.inf
            for w in iter_row_windows(ds):
                band = ds.read(1, window=w, masked=True)
                if band.count():
                    lo, hi = min(lo, float(band.min())), max(hi, float(band.max()))
            summary["value_range"] = [lo, hi] if np.isfinite(lo) else None
    return summary


def pixel_centre_to_world(transform, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, ...]:
    """World x, y of pixel centres (GeoTIFF transforms map pixel corners; the centre of
    pixel (col, row) is (col + 0.5, row + 0.5) in transform space)."""
    from rasterio.transform import xy

    x, y = xy(transform, np.asarray(row), np.asarray(col), offset="center")
    return np.asarray(x, dtype=float), np.asarray(y, dtype=float)
