"""Recognise any single file the readers accept and summarise it (``reefcensus inspect``)."""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from reefcensus.crs import parse_crs
from reefcensus.errors import InputError
from reefcensus.formats.calibration import read_calibration
from reefcensus.formats.detections import read_annotations
from reefcensus.formats.geotiff import raster_summary
from reefcensus.formats.mesh import mesh_summary
from reefcensus.formats.navigation import NavigationReader, iter_navigation
from reefcensus.formats.registry import detect, formats_of

NAVIGATION_FORMATS = tuple(f.name for f in formats_of("navigation"))
CALIBRATION_FORMATS = tuple(f.name for f in formats_of("calibration") if f.name != "acfr")
ANNOTATION_FORMATS = tuple(f.name for f in formats_of("annotations"))
FORMATS = (
    "auto",
    "mesh",
    "raster",
    *NAVIGATION_FORMATS,
    "acfr-calib",
    *CALIBRATION_FORMATS,
    *ANNOTATION_FORMATS,
)


def detect_format(path: Path) -> tuple[str, str]:
    """``(kind, format)`` of a file, from its extension and first 64 KB (the registry's
    sniffers); a mesh's format is its suffix."""
    fmt = detect(path)
    if fmt.kind == "mesh":
        return "mesh", path.suffix.lower().lstrip(".")
    return fmt.kind, fmt.name


def inspect_file(
    path: str | PathLike[str],
    format: str = "auto",
    *,
    show_progress: bool = True,
    crs: str | None = None,
    time_format: str | None = None,
    columns: dict[str, str] | None = None,
    angles: str | None = None,
    image_size: tuple[int, int] | None = None,
    deep: bool = False,
    chunk: str | None = None,
) -> dict[str, Any]:
    """Summary of one file: ``kind``, ``format`` and kind-specific keys (``rows``,
    ``rejected``, ``cameras``, ``triangles``, ``width``/``height``/``crs``).

    The options are the ones a survey would give the reader: ``crs`` (a georeferenced
    Metashape chunk's poses are converted into it; without it they stay in ECEF and the
    summary says so), ``time_format``, ``columns`` and ``angles`` (generic navigation CSV;
    the time format is guessed from the first row when not given), ``image_size`` (OpenCV
    files without one), ``deep`` (rasters: decode every block) and ``chunk`` (the label of
    the chunk to read in a Metashape file with several).  A Metashape summary adds what the
    reader checked: ``reference_check`` (the placed cameras against their own GPS
    ``<reference>``: median and maximum distance in metres), ``rig`` (each slave sensor's
    placed baseline beside its ``<location>``, in chunk units and in metres) and
    ``chunk_transform``."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if format == "auto" and columns:  # a column mapping means the generic navigation CSV
        kind, fmt = "navigation", "csv"
    elif format == "auto":
        kind, fmt = detect_format(path)
    elif format == "mesh":
        kind, fmt = "mesh", path.suffix.lstrip(".")
    elif format == "raster":
        kind, fmt = "raster", "geotiff"
    elif format in NAVIGATION_FORMATS:
        kind, fmt = "navigation", format
    elif format == "acfr-calib":
        kind, fmt = "calibration", "acfr"
    elif format in CALIBRATION_FORMATS:
        kind, fmt = "calibration", format
    elif format in ANNOTATION_FORMATS:
        kind, fmt = "annotations", format
    else:
        raise InputError(
            path, f"unknown format {format!r}", field="format", expected=f"one of {list(FORMATS)}"
        )
    out: dict[str, Any] = {"path": str(path), "kind": kind}
    if kind == "mesh":
        out.update(format=fmt, **mesh_summary(path))
        return out
    if kind == "raster":
        out.update(
            format=fmt,
            **raster_summary(path, show_progress=show_progress, deep=deep, require_crs=False),
        )
        return out
    if kind == "navigation":
        options: dict[str, Any] = {}
        if fmt == "csv":
            options = {
                "columns": columns,
                "angles": angles or "degrees",
                "time_format": time_format or "auto",
            }
        return {**out, **_navigation_summary(iter_navigation(path, fmt, **options))}
    elif kind == "calibration":
        parsed = parse_crs(crs, source=path, field="crs") if crs else None
        result = read_calibration(
            path, fmt, crs=parsed, image_size=image_size, require_size=False, chunk=chunk
        )
    else:
        result = read_annotations(path, fmt)
    out.update(format=result.format, rows=len(result.table), rejected=len(result.rejected))
    if len(result.rejected):
        out["rejected_examples"] = result.rejected.head(5).to_dict("records")
    if kind == "calibration":
        labels = result.meta.get("sensor_labels", {})
        out["cameras"] = [
            {**c.summary(), **({"label": labels[c.camera_id]} if c.camera_id in labels else {})}
            for c in result.meta["cameras"]
        ]
        for key in (
            "intrinsics",
            "missing",
            "georeferenced",
            "frame",
            "chunk",
            "components",
            "chunk_transform",
            "reference_check",
            "rig",
            "points3D",
            "reprojection",
        ):
            if key in result.meta:
                out[key] = result.meta[key]
        if result.meta.get("sensors_rejected"):
            out["sensors_rejected"] = result.meta["sensors_rejected"]
        if len(result.table):
            first = result.table.iloc[0]
            out["first_pose"] = {
                "image": str(first["image"]),
                "xyz": [float(first["x"]), float(first["y"]), float(first["z"])],
            }
    else:
        out["labels"] = result.table["label"].value_counts().to_dict()
        out["images"] = int(result.table["image_id"].nunique())
    return out


def _navigation_summary(reader: NavigationReader) -> dict[str, Any]:
    """The navigation part of :func:`inspect_file`, one piece of the file at a time."""
    rows, lost = 0, 0
    t_min, t_max = np.inf, -np.inf
    for piece in reader:
        rows += len(piece)
        if len(piece):
            t = piece["timestamp"].to_numpy(float)
            t_min, t_max = min(t_min, float(t.min())), max(t_max, float(t.max()))
        if "altitude_status" in piece:
            lost += int((piece["altitude_status"] == "no_bottom_lock").sum())
    rejected = reader.rejects.frame()
    out: dict[str, Any] = {"format": reader.meta["format"], "rows": rows, "rejected": len(rejected)}
    if len(rejected):
        out["rejected_examples"] = rejected.head(5).to_dict("records")
    out["time_span_s"] = [t_min, t_max] if rows else None
    origin = reader.meta.get("origin")
    if origin is not None:
        out["origin"] = {"latitude": origin.latitude, "longitude": origin.longitude}
    if "time_format" in reader.meta:
        out["time_format"] = reader.meta["time_format"]
    if lost:
        out["altitude_no_bottom_lock"] = lost
    return out
