"""Writers for the documented tables: GeoPackage layers (with the survey CRS), Parquet,
COCO JSON, VIAME CSV and Darwin Core occurrence CSV.  Files are written atomically
(a temporary file beside the target, then renamed)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from os import PathLike
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
from pyproj import CRS

from reefcensus.errors import InputError
from reefcensus.fileio import atomic_path
from reefcensus.formats.detections import CORNER_TO_CENTRE

#: GeoPackage version written: recent GDAL (3.12 here) writes 1.4 by default, which GDAL 3.6
#: opens with a warning ("may only be partially supported"); 1.2 is read without one
GPKG_VERSION = "1.2"


def _require(df: pd.DataFrame, columns: list[str], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(
            None, f"{what}: table lacks column(s) {missing}", expected=f"columns {columns}"
        )


def to_geodataframe(df: pd.DataFrame, crs: CRS, *, x: str = "x", y: str = "y") -> gpd.GeoDataFrame:
    """Points at ``(x, y)`` unless the table already has a ``geometry`` column."""
    if isinstance(df, gpd.GeoDataFrame) and df.geometry is not None:
        return df.set_crs(crs, allow_override=True)
    _require(df, [x, y], "point layer")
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


def _first_per_image(detections: pd.DataFrame, column: str) -> dict:
    """``image_id -> value`` of ``column`` (its first non-null value per image)."""
    if column not in detections:
        return {}
    d = detections[["image_id", column]].dropna()
    return dict(zip(d["image_id"], d[column], strict=True)) if len(d) else {}


def coco_ids(names: list, known: dict, *, what: str, start: int = 1) -> dict:
    """Integer ids for ``names``: the ``known`` ones kept (the source's ids), the others
    numbered after the largest id in use.  Two names with one id is an error."""
    out: dict = {}
    for n in names:
        if n in known and pd.notna(known[n]):
            out[n] = int(known[n])
    clash = pd.Series(out).duplicated(keep=False) if out else pd.Series(dtype=bool)
    if clash.any():
        raise InputError(
            None,
            f"COCO export: {what} {sorted(map(str, clash[clash].index))} share an id",
            expected=f"one id per {what}",
        )
    nxt = max([start - 1, *out.values()]) + 1
    for n in names:
        if n not in out:
            out[n], nxt = nxt, nxt + 1
    return out


def write_coco(
    detections: pd.DataFrame,
    path: str | PathLike[str],
    *,
    images: pd.DataFrame | None = None,
    categories: dict[str, int] | None = None,
    image_sizes: dict[str, tuple[int, int]] | None = None,
    include_score: bool = True,
) -> Path:
    """Detections to COCO JSON (pixel corner origin; the 0.5 px shift is applied).

    Parameters
    ----------
    detections : DataFrame
        ``image_id, label, xmin, ymin, xmax, ymax`` (+ ``score``; + ``category_id``,
        ``coco_image_id``, ``image_file``, ``image_width``, ``image_height`` and
        ``annotation_id`` as :func:`~reefcensus.formats.coco.read_coco` gives them).
    images : DataFrame, optional
        Every image to list, with or without detections: ``image_id`` and optionally
        ``file_name``, ``width``, ``height``, ``coco_id``.  Images only in ``detections``
        are listed after them.
    categories : dict, optional
        ``label -> category id``; default: the detections' ``category_id`` where they have
        one, the other labels numbered after the largest (in label order).
    image_sizes : dict, optional
        ``image_id -> (width, height)``, for images whose size neither table gives.

    Ids are kept wherever the source gave them (image ``coco_id``/``coco_image_id``,
    ``category_id``, ``annotation_id``), so an export evaluates against its source with the
    ids as written; the others are numbered after the largest in use.
    """
    doc = coco_document(
        detections,
        images=images,
        categories=categories,
        image_sizes=image_sizes,
        include_score=include_score,
    )
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return Path(path)


def coco_document(
    detections: pd.DataFrame,
    *,
    images: pd.DataFrame | None = None,
    categories: dict[str, int] | None = None,
    image_sizes: dict[str, tuple[int, int]] | None = None,
    include_score: bool = True,
) -> dict:
    """The COCO JSON document of :func:`write_coco`, not written anywhere."""
    _require(detections, ["image_id", "label", "xmin", "ymin", "xmax", "ymax"], "COCO export")
    d = detections.reset_index(drop=True)
    listed = (
        pd.DataFrame(columns=["image_id"])
        if images is None
        else images.drop_duplicates("image_id").reset_index(drop=True)
    )
    names = list(dict.fromkeys([*listed["image_id"], *d["image_id"]]))
    by = listed.set_index("image_id")
    known_ids = _first_per_image(d, "coco_image_id")
    if "coco_id" in listed:
        known_ids.update(by["coco_id"].dropna().to_dict())
    image_ids = coco_ids(names, known_ids, what="images")
    files = _first_per_image(d, "image_file")
    widths, heights = _first_per_image(d, "image_width"), _first_per_image(d, "image_height")
    for n, (w, h) in (image_sizes or {}).items():
        widths.setdefault(n, w)
        heights.setdefault(n, h)
    for col, into in (("file_name", files), ("width", widths), ("height", heights)):
        if col in listed:
            into.update(by[col].dropna().to_dict())
    entries = []
    for n in names:
        entry: dict = {"id": image_ids[n], "file_name": str(files.get(n, n))}
        if n in widths and n in heights:
            entry["width"], entry["height"] = int(widths[n]), int(heights[n])
        entries.append(entry)
    labels = sorted(d["label"].astype(str).unique())
    known_cats = dict(categories or {})
    if "category_id" in d:
        cd = d[["label", "category_id"]].dropna().drop_duplicates("label")
        for lab, cid in zip(cd["label"].astype(str), cd["category_id"], strict=True):
            known_cats.setdefault(lab, int(cid))
    cat = coco_ids(
        list(dict.fromkeys([*(categories or {}), *labels])), known_cats, what="categories"
    )
    ann_known = dict(enumerate(d["annotation_id"])) if "annotation_id" in d else {}
    ann_ids = coco_ids(list(range(len(d))), ann_known, what="annotations")
    anns = []
    for k, r in enumerate(d.to_dict("records")):
        x0, y0 = r["xmin"] + CORNER_TO_CENTRE, r["ymin"] + CORNER_TO_CENTRE
        w, h = r["xmax"] - r["xmin"], r["ymax"] - r["ymin"]
        ann = {
            "id": ann_ids[k],
            "image_id": image_ids[r["image_id"]],
            "category_id": cat[str(r["label"])],
            "bbox": [float(x0), float(y0), float(w), float(h)],
            "area": float(w * h),
            "iscrowd": 0,
        }
        if include_score and "score" in r:
            ann["score"] = float(r["score"])
        anns.append(ann)
    doc = {
        "images": entries,
        "annotations": anns,
        "categories": [{"id": i, "name": n} for n, i in sorted(cat.items(), key=lambda t: t[1])],
    }
    return doc


VIAME_HEADER = (
    "# 1: Detection or Track-id,2: Video or Image Identifier,3: Unique Frame Identifier,"
    "4-7: Img-bbox(TL_x,TL_y,BR_x,BR_y),8: Detection or Length Confidence,"
    "9: Target Length (0 or -1 if invalid),10-11+: Repeated Species,Confidence Pairs"
)


def write_viame_csv(
    detections: pd.DataFrame,
    path: str | PathLike[str],
    *,
    frames: dict[str, int] | None = None,
    track_column: str = "individual_id",
) -> Path:
    """Detections to VIAME CSV.

    Column 1 (track id) is ``track_column`` (the pipeline's individual id); column 3 (frame)
    is the image's index in the survey, ``frames[image_id]`` (0 for the first image), or
    the table's ``frame`` column; a detection without either is an error, never a number
    made up from the rows.
    """
    _require(
        detections,
        ["image_id", "label", "score", "xmin", "ymin", "xmax", "ymax", track_column],
        "VIAME export",
    )
    files = detections["image_file"] if "image_file" in detections else detections["image_id"]
    if frames is not None:
        frame = detections["image_id"].map(frames)
    elif "frame" in detections:
        frame = detections["frame"]
    else:
        raise InputError(
            None, "VIAME export: no frame numbers", expected="frames= or a frame column"
        )
    bad = frame.isna() | detections[track_column].isna()
    if bad.any():
        r = detections[bad].iloc[0]
        raise InputError(
            None,
            f"VIAME export: image {r['image_id']!r} has no frame number or a detection has "
            f"no {track_column}",
            expected="every image in the survey, every detection in an individual",
        )
    lines = [VIAME_HEADER]
    rows = zip(detections.to_dict("records"), detections[track_column], frame, files, strict=True)
    for r, tr, fr, fname in rows:
        box = [r[k] + CORNER_TO_CENTRE for k in ("xmin", "ymin", "xmax", "ymax")]
        lines.append(
            ",".join(
                [
                    str(int(tr)),
                    str(fname),
                    str(int(fr)),
                    *(f"{b:.3f}" for b in box),
                    f"{r['score']:.6g}",
                    "-1",
                    str(r["label"]),
                    f"{r['score']:.6g}",
                ]
            )
        )
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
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
