"""Recognise any single file the readers accept and summarise it (``reefcensus inspect``)."""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any

from reefcensus.errors import InputError
from reefcensus.survey.annotations import READERS as ANNOTATION_READERS
from reefcensus.survey.annotations import read_annotations, sniff_annotation_format
from reefcensus.survey.calibration import read_calibration, sniff_calibration_format
from reefcensus.survey.mesh import MESH_SUFFIXES, mesh_summary
from reefcensus.survey.navigation import read_navigation, sniff_navigation_format
from reefcensus.survey.raster import RASTER_SUFFIXES, raster_summary

NAVIGATION_FORMATS = ("acfr", "oplab", "csv")
CALIBRATION_FORMATS = ("opencv", "metashape", "colmap")
FORMATS = (
    "auto",
    "mesh",
    "raster",
    *NAVIGATION_FORMATS,
    "acfr-calib",
    *CALIBRATION_FORMATS,
    *ANNOTATION_READERS,
)


def detect_format(path: Path) -> tuple[str, str]:
    """``(kind, format)`` of a file, from its extension and first lines."""
    suffix = path.suffix.lower()
    if suffix in MESH_SUFFIXES:
        return "mesh", suffix.lstrip(".")
    if suffix in RASTER_SUFFIXES:
        return "raster", "geotiff"
    cal = sniff_calibration_format(path)
    if cal is not None:
        return "calibration", cal
    ann = sniff_annotation_format(path)
    if ann is not None:
        return "annotations", ann
    nav = sniff_navigation_format(path)
    if nav is not None:
        return "navigation", nav
    raise InputError(
        path,
        "not a file reefcensus recognises",
        field="format",
        expected="a mesh, GeoTIFF, navigation, calibration or annotation file (or pass --format)",
    )


def inspect_file(
    path: str | PathLike[str], format: str = "auto", *, show_progress: bool = True
) -> dict[str, Any]:
    """Summary of one file: ``kind``, ``format`` and kind-specific keys (``rows``,
    ``rejected``, ``cameras``, ``triangles``, ``width``/``height``/``crs``)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if format == "auto":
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
    elif format in ANNOTATION_READERS:
        kind, fmt = "annotations", format
    else:
        raise InputError(
            path, f"unknown format {format!r}", field="format", expected=f"one of {list(FORMATS)}"
        )
    out: dict[str, Any] = {"path": str(path), "kind": kind}
    if kind == "mesh":
        out.update(format=fmt, **mesh_summary(path))
    elif kind == "raster":
        out.update(format=fmt, **raster_summary(path, show_progress=show_progress))
    else:
        reader = {
            "navigation": read_navigation,
            "calibration": read_calibration,
            "annotations": read_annotations,
        }[kind]
        result = reader(path, fmt)
        out.update(format=result.format, rows=len(result.table), rejected=len(result.rejected))
        if len(result.rejected):
            out["rejected_examples"] = result.rejected.head(5).to_dict("records")
        if kind == "navigation":
            t = result.table["timestamp"]
            out["time_span_s"] = [float(t.min()), float(t.max())] if len(t) else None
            origin = result.meta.get("origin")
            if origin is not None:
                out["origin"] = {"latitude": origin.latitude, "longitude": origin.longitude}
        elif kind == "calibration":
            out["cameras"] = [c.summary() for c in result.meta["cameras"]]
        else:
            out["labels"] = result.table["label"].value_counts().to_dict()
            out["images"] = int(result.table["image_id"].nunique())
    return out
