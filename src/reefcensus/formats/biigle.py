"""BIIGLE CSV report."""

from __future__ import annotations

import json
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.errors import InputError
from reefcensus.formats.detections import (
    CORNER_TO_CENTRE,
    csv_header,
    detections_frame,
)
from reefcensus.formats.registry import Format, register
from reefcensus.formats.tables import (
    ReadResult,
    Rejects,
    read_csv_text,
    reject_wrong_width,
    require_columns,
)
from reefcensus.formats.validate import clip_to_image, validate_detections

# --------------------------------------------------------------------------- BIIGLE
BIIGLE_COLUMNS = ["label_name", "filename", "shape_name", "points"]
#: a BIIGLE *video* annotation report: one row per annotation track, ``points`` one shape per
#: key frame and ``frames`` their times (s); not read (refused with that reason)
BIIGLE_VIDEO_COLUMNS = ["label_name", "video_filename", "shape_name", "points", "frames"]

#: How many coordinates each BIIGLE shape has (BIIGLE's ``Shape`` table): a Rectangle and
#: an Ellipse are 4 points (a rectangle's corners, possibly rotated; an ellipse's axis
#: ends), a Circle ``x, y, r``, a Point one point, a line 2 or more, a polygon 3 or more.
_SHAPE_COORDINATES = {
    "Point": lambda n: n == 2,
    "Circle": lambda n: n == 3,
    "Rectangle": lambda n: n == 8,
    "Ellipse": lambda n: n == 8,
    "LineString": lambda n: n >= 4 and n % 2 == 0,
    "Line": lambda n: n >= 4 and n % 2 == 0,
    "Polygon": lambda n: n >= 6 and n % 2 == 0,
}
_SHAPE_EXPECTED = {
    "Point": "2 coordinates [x, y]",
    "Circle": "3 numbers [x, y, r]",
    "Rectangle": "8 coordinates: 4 corners",
    "Ellipse": "8 coordinates: 4 axis ends",
    "LineString": "2 or more points",
    "Line": "2 or more points",
    "Polygon": "3 or more points",
}


def _image_size(attributes: object) -> tuple[float, float]:
    """``(width, height)`` from a report row's ``attributes`` JSON (BIIGLE writes the image's
    ``width`` and ``height`` there); NaN where absent or not numbers."""
    try:
        a = json.loads(str(attributes))
        w, h = float(a["width"]), float(a["height"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        return np.nan, np.nan
    return (w, h) if w > 0 and h > 0 else (np.nan, np.nan)


def read_biigle_csv(path: str | PathLike[str]) -> ReadResult:
    """BIIGLE image-annotation CSV report (columns include ``label_name, image_id, filename,
    shape_name, points, annotation_id``; ``points`` is a JSON list of pixel coordinates).
    Point -> a zero-size box; Circle ``[x, y, r]`` -> its bounding box; Rectangle (4
    corners), Ellipse (4 axis ends), Polygon, LineString -> the bounding box of their points.
    A shape with the wrong number of coordinates (a Rectangle of 2 points) is rejected.

    BIIGLE lets a shape pass the image edge (a circle around an animal half in view): its
    box is clipped to the image (``clipped``, counted in ``meta["clipped"]``) and its point
    kept (a Circle's or Point's own centre), not rejected.  The image size comes from the
    ``attributes`` column (BIIGLE's ``width``, ``height``); without it only the left and top
    edges are known.  A BIIGLE *video* annotation report is refused with that reason."""
    rejects = Rejects(path)
    raw = read_csv_text(path)
    if "video_filename" in raw.columns and "filename" not in raw.columns:
        raise InputError(
            path,
            "a BIIGLE video annotation report (video_filename, frames: shapes per key frame)",
            line=1,
            expected="a BIIGLE image annotation CSV report (columns "
            f"{BIIGLE_COLUMNS}); reefcensus does not read video annotation tracks",
        )
    require_columns(raw, path, BIIGLE_COLUMNS, "BIIGLE CSV report")
    keep = reject_wrong_width(raw, rejects)
    rows = []
    where = []
    for i, rec in enumerate(raw.to_dict("records")):
        line = int(rec["_line"])
        if not keep[i]:
            continue
        shape = str(rec["shape_name"])
        try:
            pts = np.asarray(json.loads(str(rec["points"])), dtype=float).ravel()
        except (json.JSONDecodeError, ValueError, TypeError):
            rejects.add(line, "points", f"not a JSON list of numbers: {rec['points']!r}")
            continue
        counts = _SHAPE_COORDINATES.get(shape)
        if counts is None:
            rejects.add(
                line, "shape_name", f"shape {shape!r} is not one of {sorted(_SHAPE_COORDINATES)}"
            )
            continue
        if not counts(pts.size):
            rejects.add(
                line,
                "points",
                f"a {shape} with {pts.size} coordinates (expected {_SHAPE_EXPECTED[shape]})",
            )
            continue
        if shape == "Circle":
            x, y, r = pts
            box = (x - r, y - r, x + r, y + r)
        else:
            xs, ys = pts[0::2], pts[1::2]
            box = (xs.min(), ys.min(), xs.max(), ys.max())
        if not np.all(np.isfinite(box)):
            rejects.add(line, "points", "non-finite coordinates")
            continue
        u = pts[0] if shape in ("Point", "Circle") else (box[0] + box[2]) / 2
        v = pts[1] if shape in ("Point", "Circle") else (box[1] + box[3]) / 2
        label = str(rec["label_name"])
        if not label or label == "<NA>":
            rejects.add(line, "label_name", "missing label")
            continue
        w, h = _image_size(rec.get("attributes"))
        rows.append(
            {
                "image_width": w,
                "image_height": h,
                "annotation_id": rec.get("annotation_id"),
                "image_id": Path(str(rec["filename"])).stem,
                "image_file": str(rec["filename"]),
                "label": label,
                "shape": shape,
                "xmin": box[0] - CORNER_TO_CENTRE,
                "ymin": box[1] - CORNER_TO_CENTRE,
                "xmax": box[2] - CORNER_TO_CENTRE,
                "ymax": box[3] - CORNER_TO_CENTRE,
                "u": u - CORNER_TO_CENTRE,
                "v": v - CORNER_TO_CENTRE,
            }
        )
        where.append((line, ""))
    table = detections_frame(
        pd.DataFrame(
            rows,
            columns=[
                "annotation_id",
                "image_id",
                "image_file",
                "label",
                "shape",
                "xmin",
                "ymin",
                "xmax",
                "ymax",
                "u",
                "v",
                "image_width",
                "image_height",
            ],
        )
    )
    W, H = table["image_width"].to_numpy(float), table["image_height"].to_numpy(float)
    centre = table[["u", "v"]].to_numpy(float)
    table["clipped"] = clip_to_image(table, W, H)
    pointed = (table["shape"].isin(["Point", "Circle"]) & table["clipped"]).to_numpy()
    table.loc[pointed, ["u", "v"]] = centre[pointed]  # the animal is the shape's own centre
    keep_rows = validate_detections(table, where, rejects, width=W, height=H)
    table = table.loc[keep_rows].reset_index(drop=True)
    meta = {"clipped": int(table["clipped"].sum()), "images": int(table["image_id"].nunique())}
    return ReadResult(table, rejects.frame(), "annotations", "biigle", meta)


def _sniff(path: Path, head: str | None) -> bool:
    first = csv_header(path, head)
    columns = {c.strip() for c in first.split(",")} if first is not None else set()
    return set(BIIGLE_COLUMNS) <= columns or set(BIIGLE_VIDEO_COLUMNS) <= columns


register(Format(kind="annotations", priority=40, name="biigle", sniff=_sniff, read=read_biigle_csv))
