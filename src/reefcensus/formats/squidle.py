"""Squidle+ annotation export."""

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
    iso8601_seconds,
    numeric_columns,
    read_csv_text,
    reject_wrong_width,
    require_columns,
)
from reefcensus.formats.validate import clip_to_image, validate_detections, validate_fields

# --------------------------------------------------------------------------- Squidle+
SQUIDLE_REQUIRED = ["label.name", "point.x", "point.y"]
SQUIDLE_MEDIA = ("point.media.key", "point.media.path_best", "point.media.path")

#: The other column names Squidle+ exports are found with, mapped to the dotted ones above:
#: the flat export of an annotation set (``class_name, x, y, media_key, pose_lat, ...,
#: point_data``; e.g. tests/data/real/squidle_scivision_annotations_artificial_objects.csv)
#: and the dotted names flattened with ``_`` (``label_name, point_x, point_media_key, ...``,
#: as pandas' ``json_normalize(sep="_")`` writes them).
SQUIDLE_FLAT = {
    "class_name": "label.name",
    "x": "point.x",
    "y": "point.y",
    "media_key": "point.media.key",
    "media_path": "point.media.path",
    "pose_timestamp": "point.pose.timestamp",
    "pose_lat": "point.pose.lat",
    "pose_lon": "point.pose.lon",
    "pose_dep": "point.pose.dep",
    "pose_alt": "point.pose.alt",
    "point_id": "point.id",
    "point_data": "point.data",
}
SQUIDLE_UNDERSCORED = {
    c.replace(".", "_"): c
    for c in (
        *SQUIDLE_REQUIRED,
        *SQUIDLE_MEDIA,
        "point.pose.timestamp",
        "point.pose.lat",
        "point.pose.lon",
        "point.pose.dep",
        "point.pose.alt",
        "point.id",
        "point.data",
    )
}
_SCHEMES = (SQUIDLE_FLAT, SQUIDLE_UNDERSCORED)


def _scheme(columns) -> dict[str, str]:
    """The renaming that gives a header Squidle+'s dotted names ({} when it has them)."""
    names = {str(c).strip() for c in columns}
    if set(SQUIDLE_REQUIRED) <= names:
        return {}
    for scheme in _SCHEMES:
        wanted = {k for k, v in scheme.items() if v in SQUIDLE_REQUIRED}
        media = {k for k, v in scheme.items() if v in SQUIDLE_MEDIA}
        if wanted <= names and media & names:
            return scheme
    return {}


def _polygon_box(data: object, x: float, y: float) -> tuple[float, float, float, float]:
    """The normalised box of a point's polygon (``point.data`` JSON: ``polygon`` as offsets
    from the point, in image widths and heights); NaN where the point has none."""
    try:
        poly = np.asarray(json.loads(str(data))["polygon"], dtype=float).reshape(-1, 2)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        return (np.nan,) * 4
    if len(poly) < 3 or not np.all(np.isfinite(poly)):
        return (np.nan,) * 4
    return (
        x + poly[:, 0].min(),
        y + poly[:, 1].min(),
        x + poly[:, 0].max(),
        y + poly[:, 1].max(),
    )


def read_squidle_csv(
    path: str | PathLike[str], *, image_size: tuple[int, int] | None = None
) -> ReadResult:
    """Squidle+ annotation export: ``label.name``, normalised ``point.x`` / ``point.y``
    (0..1 of the image width/height), the media key or path, and ``point.pose.*`` fields;
    also with the column names of Squidle+'s flat export (``class_name, x, y, media_key``)
    or with ``_`` for ``.`` (:data:`SQUIDLE_FLAT`, :data:`SQUIDLE_UNDERSCORED`).  Media
    names lose the spaces around them (flat exports end each with one).

    ``image_size=(width, height)`` converts the points to pixels; without it ``u, v`` are
    NaN and the normalised values are kept in ``u_norm, v_norm`` (``meta['normalised']``).
    A point with a polygon (``point.data``) gets the polygon's box (``xmin_norm`` ...
    ``ymax_norm``; in pixels with ``image_size``, clipped to the image, ``clipped``), its
    ``u, v`` staying the point.  Rows without a label (unannotated points) are rejected with
    that reason.
    """
    rejects = Rejects(path)
    raw = read_csv_text(path)
    raw = raw.rename(columns=_scheme(raw.columns))
    require_columns(raw, path, SQUIDLE_REQUIRED, "Squidle+ export")
    media = next((c for c in SQUIDLE_MEDIA if c in raw.columns), None)
    if media is None:
        raise InputError(path, "no media column", line=1, expected=f"one of {list(SQUIDLE_MEDIA)}")
    keep = reject_wrong_width(raw, rejects)
    lines = raw["_line"].to_numpy()
    numeric = {"u_norm": "point.x", "v_norm": "point.y"}
    pose_fields = {
        "timestamp": "point.pose.timestamp",
        "latitude": "point.pose.lat",
        "longitude": "point.pose.lon",
        "depth": "point.pose.dep",
        "altitude": "point.pose.alt",
    }
    optional = {k: c for k, c in pose_fields.items() if c in raw.columns and k != "timestamp"}
    values, ok = numeric_columns(
        raw, {**numeric, **optional}, lines, rejects, optional=frozenset(optional), keep=keep
    )
    keep &= ok
    # the pose fields follow the validation rules too (latitude 123 is not a position)
    values, keep = validate_fields(
        values, lines, rejects, keep=keep, columns=optional, optional=frozenset(optional)
    )
    label = raw["label.name"].fillna("")
    for i in np.flatnonzero(keep & (label == "").to_numpy()):
        rejects.add(int(lines[i]), "label.name", "point has no label (not annotated)")
        keep[i] = False
    out_of_range = ~values["u_norm"].between(0, 1) | ~values["v_norm"].between(0, 1)
    for i in np.flatnonzero(keep & out_of_range.to_numpy()):
        rejects.add(
            int(lines[i]),
            "point.x",
            "normalised point outside 0..1: "
            f"({values['u_norm'].iloc[i]}, {values['v_norm'].iloc[i]})",
        )
        keep[i] = False
    df = values.loc[keep].copy()
    df["label"] = label[keep].astype(str)
    df["image_file"] = raw.loc[keep, media].astype(str).str.strip()
    df["image_id"] = [Path(p).stem for p in df["image_file"]]
    if "point.pose.timestamp" in raw.columns:
        df["timestamp"] = iso8601_seconds(raw.loc[keep, "point.pose.timestamp"])
    if "point.id" in raw.columns:
        df["annotation_id"] = raw.loc[keep, "point.id"].astype(str)
    data = raw.loc[keep, "point.data"] if "point.data" in raw.columns else None
    box_norm = np.array(
        [
            _polygon_box(d, x, y)
            for d, x, y in zip(
                data if data is not None else [None] * len(df),
                df["u_norm"],
                df["v_norm"],
                strict=True,
            )
        ],
        dtype=float,
    ).reshape(-1, 4)
    for k, c in enumerate(("xmin_norm", "ymin_norm", "xmax_norm", "ymax_norm")):
        df[c] = box_norm[:, k]
    if image_size is not None:
        w, h = image_size
        u = df["u_norm"] * w - CORNER_TO_CENTRE
        v = df["v_norm"] * h - CORNER_TO_CENTRE
        has_box = np.isfinite(box_norm).all(axis=1)
        df["xmin"] = np.where(has_box, box_norm[:, 0] * w - CORNER_TO_CENTRE, u)
        df["ymin"] = np.where(has_box, box_norm[:, 1] * h - CORNER_TO_CENTRE, v)
        df["xmax"] = np.where(has_box, box_norm[:, 2] * w - CORNER_TO_CENTRE, u)
        df["ymax"] = np.where(has_box, box_norm[:, 3] * h - CORNER_TO_CENTRE, v)
    else:
        u = v = pd.Series(np.nan, index=df.index)
        df["xmin"] = df["xmax"] = u
        df["ymin"] = df["ymax"] = v
    df["u"], df["v"] = u, v
    table = detections_frame(df.reset_index(drop=True))
    table["clipped"] = False
    if image_size is not None:
        lines_kept = lines[keep]
        w, h = image_size
        point = table[["u", "v"]].to_numpy(float)
        n = len(table)
        table["clipped"] = clip_to_image(table, np.full(n, float(w)), np.full(n, float(h)))
        table[["u", "v"]] = point  # the annotated point, not the clipped box's centre
        ok_rows = validate_detections(
            table,
            [(int(n), "") for n in lines_kept],
            rejects,
            width=np.full(len(table), float(w)),
            height=np.full(len(table), float(h)),
        )
        table = table.loc[ok_rows].reset_index(drop=True)
    meta = {"normalised": image_size is None, "clipped": int(table["clipped"].sum())}
    meta["polygons"] = int(np.isfinite(table["xmin_norm"].to_numpy(float)).sum())
    return ReadResult(table, rejects.frame(), "annotations", "squidle", meta)


def _sniff(path: Path, head: str | None) -> bool:
    first = csv_header(path, head)
    return first is not None and bool(
        set(SQUIDLE_REQUIRED) <= {c.strip() for c in first.split(",")} or _scheme(first.split(","))
    )


register(
    Format(kind="annotations", priority=30, name="squidle", sniff=_sniff, read=read_squidle_csv)
)
