"""Squidle+ annotation export."""

from __future__ import annotations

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
from reefcensus.formats.validate import validate_detections, validate_fields

# --------------------------------------------------------------------------- Squidle+
SQUIDLE_REQUIRED = ["label.name", "point.x", "point.y"]
SQUIDLE_MEDIA = ("point.media.key", "point.media.path_best", "point.media.path")


def read_squidle_csv(
    path: str | PathLike[str], *, image_size: tuple[int, int] | None = None
) -> ReadResult:
    """Squidle+ annotation export: ``label.name``, normalised ``point.x`` / ``point.y``
    (0..1 of the image width/height), the media key or path, and ``point.pose.*`` fields.

    ``image_size=(width, height)`` converts the points to pixels; without it ``u, v`` are
    NaN and the normalised values are kept in ``u_norm, v_norm`` (``meta['normalised']``).
    Rows without a label (unannotated points) are rejected with that reason.
    """
    rejects = Rejects(path)
    raw = read_csv_text(path)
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
    df["image_file"] = raw.loc[keep, media].astype(str)
    df["image_id"] = [Path(p).stem for p in df["image_file"]]
    if "point.pose.timestamp" in raw.columns:
        df["timestamp"] = iso8601_seconds(raw.loc[keep, "point.pose.timestamp"])
    if "point.id" in raw.columns:
        df["annotation_id"] = raw.loc[keep, "point.id"].astype(str)
    if image_size is not None:
        w, h = image_size
        u = df["u_norm"] * w - CORNER_TO_CENTRE
        v = df["v_norm"] * h - CORNER_TO_CENTRE
    else:
        u = v = pd.Series(np.nan, index=df.index)
    df["xmin"] = df["xmax"] = df["u"] = u
    df["ymin"] = df["ymax"] = df["v"] = v
    table = detections_frame(df.reset_index(drop=True))
    if image_size is not None:
        lines_kept = lines[keep]
        w, h = image_size
        ok_rows = validate_detections(
            table,
            [(int(n), "") for n in lines_kept],
            rejects,
            width=np.full(len(table), float(w)),
            height=np.full(len(table), float(h)),
        )
        table = table.loc[ok_rows].reset_index(drop=True)
    return ReadResult(
        table, rejects.frame(), "annotations", "squidle", {"normalised": image_size is None}
    )


def _sniff(path: Path, head: str | None) -> bool:
    first = csv_header(path, head)
    return first is not None and set(SQUIDLE_REQUIRED) <= {c.strip() for c in first.split(",")}


register(
    Format(kind="annotations", priority=30, name="squidle", sniff=_sniff, read=read_squidle_csv)
)
