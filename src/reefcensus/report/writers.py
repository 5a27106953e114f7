"""Writers for the documented tables: GeoPackage layers (with the survey CRS), Parquet and
Darwin Core occurrence CSV (the COCO and VIAME writers are in their format modules,
:mod:`reefcensus.formats.coco` and :mod:`reefcensus.formats.viame`).  Files are written atomically
(a temporary file beside the target, then renamed)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from os import PathLike
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
from pyproj import CRS

from reefcensus.errors import InputError
from reefcensus.fileio import atomic_path
from reefcensus.formats.tables import require_table_columns

#: GeoPackage version written: recent GDAL (3.12 here) writes 1.4 by default, which GDAL 3.6
#: opens with a warning ("may only be partially supported"); 1.2 is read without one
GPKG_VERSION = "1.2"


def to_geodataframe(df: pd.DataFrame, crs: CRS, *, x: str = "x", y: str = "y") -> gpd.GeoDataFrame:
    """Points at ``(x, y)`` unless the table already has a ``geometry`` column."""
    if isinstance(df, gpd.GeoDataFrame) and df.geometry is not None:
        return df.set_crs(crs, allow_override=True)
    require_table_columns(df, [x, y], "point layer")
    plain = pd.DataFrame(df).copy()
    for col in plain.columns:  # GeoPackage stores scalars; lists/arrays go as JSON text
        if (
            plain[col].dtype == object
            and plain[col].map(lambda v: isinstance(v, list | tuple | np.ndarray)).any()
        ):
            plain[col] = plain[col].map(lambda v: json.dumps(np.asarray(v).tolist()))
    points = gpd.points_from_xy(plain[x], plain[y])
    placed = np.isfinite(plain[x].to_numpy(float)) & np.isfinite(plain[y].to_numpy(float))
    geometry = gpd.GeoSeries(np.where(placed, points, None), index=plain.index, crs=crs)
    return gpd.GeoDataFrame(plain, geometry=geometry, crs=crs)  # unplaced rows: no geometry


def write_geopackage(
    df: pd.DataFrame, path: str | PathLike[str], layer: str, crs: CRS, *, x: str = "x", y: str = "y"
) -> Path:
    """Write (or replace) one layer of a GeoPackage in ``crs`` (QGIS opens it)."""
    return write_geopackage_layers(path, {layer: df}, crs, x=x, y=y, keep_other_layers=True)


@contextmanager
def _fixed_gpkg_date() -> Iterator[None]:
    """GDAL stamps each GeoPackage table with the time of writing, so two identical runs
    would give different files: stamp ``SOURCE_DATE_EPOCH`` (reproducible-builds
    convention) or 1970-01-01 instead."""
    import datetime

    import pyogrio

    epoch = int(os.environ.get("SOURCE_DATE_EPOCH", "0") or 0)
    stamp = datetime.datetime.fromtimestamp(epoch, datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S.000Z")
    before = pyogrio.get_gdal_config_option("OGR_CURRENT_DATE")
    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": stamp})
    try:
        yield
    finally:
        pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": before})


def write_geopackage_layers(
    path: str | PathLike[str],
    layers: dict[str, pd.DataFrame],
    crs: CRS,
    *,
    x: str = "x",
    y: str = "y",
    keep_other_layers: bool = False,
) -> Path:
    """Write several layers into one GeoPackage atomically: all of them or, on failure
    (a full disk), none, with the previous file intact.  A table without geometry gets
    points at ``(x, y)``.  ``keep_other_layers`` keeps the file's other layers."""
    path = Path(path)
    with _fixed_gpkg_date(), atomic_path(path, copy_existing=keep_other_layers) as tmp:
        for name, df in layers.items():
            gdf = to_geodataframe(df, crs, x=x, y=y)
            try:
                gdf.to_file(tmp, layer=name, driver="GPKG", engine="pyogrio", VERSION=GPKG_VERSION)
            except Exception as exc:
                if not type(exc).__module__.startswith("pyogrio"):
                    raise
                # GDAL's own errors (a full disk among them) name the temporary file
                raise OSError(f"GDAL could not write layer {name!r}: {exc}") from exc
    return path


def write_table(
    df: pd.DataFrame, path: str | PathLike[str], crs: CRS | None, *, layer: str
) -> Path:
    """Write a table by the file's extension: ``.gpkg`` (layer in ``crs``), ``.parquet`` or
    ``.csv``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".gpkg":
        if crs is None:
            raise InputError(path, "a GeoPackage needs a CRS", expected=".parquet or .csv")
        return write_geopackage(df, path, layer, crs)
    if suffix == ".parquet":
        return write_parquet(df, path)
    if suffix == ".csv":
        with atomic_path(path) as tmp:
            pd.DataFrame(df).to_csv(tmp, index=False)
        return Path(path)
    raise InputError(
        path, f"unsupported output extension {suffix!r}", expected=".gpkg, .parquet or .csv"
    )


def write_table_pieces(
    pieces: Iterable[pd.DataFrame], path: str | PathLike[str], crs: CRS | None, *, layer: str
) -> Path:
    """:func:`write_table` for a table given piece by piece (same columns in every piece):
    Parquet and CSV are written one piece at a time (one row group per piece), so the whole
    table is never in memory; a GeoPackage gets the pieces joined."""
    import pyarrow.parquet as pq

    from reefcensus.report.schemas import arrow_table

    suffix = Path(path).suffix.lower()
    if suffix not in (".parquet", ".csv"):
        parts = list(pieces)
        return write_table(
            pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0],
            path,
            crs,
            layer=layer,
        )
    with atomic_path(path) as tmp:
        writer = None
        for i, piece in enumerate(pieces):
            if suffix == ".csv":
                pd.DataFrame(piece).to_csv(
                    tmp, index=False, mode="w" if i == 0 else "a", header=i == 0
                )
                continue
            table = arrow_table(piece)
            if writer is None:
                writer = pq.ParquetWriter(tmp, table.schema)
            writer.write_table(table.cast(writer.schema))
        if writer is not None:
            writer.close()
    return Path(path)


def write_rejected(df: pd.DataFrame, path: str | PathLike[str]) -> Path:
    """Write a run's rejected table as CSV with its documented columns
    (:data:`reefcensus.report.schemas.REJECTED_COLUMNS`, by file name)."""
    from reefcensus.report.schemas import rejected_table

    with atomic_path(path) as tmp:
        rejected_table(df, Path(path).name).to_csv(tmp, index=False)
    return Path(path)


def write_parquet(df: pd.DataFrame, path: str | PathLike[str], *, table: str | None = None) -> Path:
    """Write a table to Parquet with the Arrow schema of ``table`` (``detections``,
    ``localised``, ``individuals``: :data:`reefcensus.report.schemas.SCHEMAS`); every column
    gets a concrete type, also when the table is empty."""
    import pyarrow.parquet as pq

    from reefcensus.report.schemas import arrow_table

    with atomic_path(path) as tmp:
        pq.write_table(arrow_table(df, table), tmp)
    return Path(path)


def write_darwin_core(
    individuals: pd.DataFrame,
    path: str | PathLike[str],
    crs: CRS,
    *,
    dataset: str = "reefcensus",
    verification: str = "unverified",
    taxa: dict | None = None,
    uncertainty_m: np.ndarray | float | None = None,
) -> Path:
    """Individuals (``individual_id, label, x, y, z [, t_first, n_detections, image_ids]``) to a
    Darwin Core occurrence CSV (basisOfRecord MachineObservation, occurrenceStatus present,
    WGS84 coordinates, occurrenceID ``<dataset>:individual:<id>``); the columns are
    :data:`reefcensus.report.darwin_core.OCCURRENCE_COLUMNS`.  Labels without a taxon in
    ``taxa`` keep the label as the name; the archive for OBIS/GBIF is
    :func:`reefcensus.report.darwin_core.write_darwin_core_archive`."""
    from reefcensus.report.darwin_core import occurrence_table, taxon_table

    out = occurrence_table(
        individuals,
        crs,
        survey_id=dataset,
        taxa=taxon_table(taxa or {}),
        uncertainty_m=uncertainty_m,
        verification=verification,
        strict=False,
    )
    with atomic_path(path) as tmp:
        out.to_csv(tmp, index=False)
    return Path(path)


def write_band_stack(
    path: str | PathLike[str],
    layers: np.ndarray,
    transform,
    crs: CRS | None,
    descriptions: list[str],
    *,
    nodata: float = np.nan,
) -> Path:
    """A multi-band float32 Cloud Optimised GeoTIFF (one band per layer, each with its
    description): 512 x 512 tiles, DEFLATE with the floating-point predictor, ``nodata`` set,
    and overviews (averages) where the raster is larger than 2048 px a side.

    Parameters
    ----------
    layers : (bands, height, width) float
        NaN (or ``nodata``) where there is no value.
    transform : affine.Affine
        Pixel corners to world; pass the grid of the raster the layers derive from.
    """
    from rasterio.io import MemoryFile
    from rasterio.shutil import copy as rio_copy

    layers = np.asarray(layers, dtype="float32")
    bands, height, width = layers.shape
    profile = dict(
        driver="GTiff",
        width=width,
        height=height,
        count=bands,
        dtype="float32",
        transform=transform,
        crs=None if crs is None else crs.to_wkt(),
        nodata=nodata,
    )
    with MemoryFile() as mem, mem.open(**profile) as src:
        src.write(layers)
        for i, d in enumerate(descriptions, start=1):
            src.set_band_description(i, d)
        with atomic_path(path) as tmp:
            rio_copy(
                src,
                tmp,
                driver="COG",
                blocksize=512,
                compress="DEFLATE",
                predictor=3,
                overviews="AUTO" if max(width, height) > 2048 else "NONE",
                overview_resampling="AVERAGE",
                resampling="AVERAGE",
            )
    return Path(path)
