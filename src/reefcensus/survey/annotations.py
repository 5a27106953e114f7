"""Annotation readers: COCO JSON, VIAME CSV, BIIGLE CSV report, Squidle+ export and a plain
point CSV, all to the detections table (DESIGN.md section 4).

Pixel convention: reefcensus uses OpenCV's (origin at the centre of the top-left pixel).
COCO, VIAME, BIIGLE and Squidle+ measure from the top-left *corner*, so their coordinates
lose 0.5 px on reading (and gain it back on writing).  The plain point CSV is in reefcensus'
own convention.
"""

from __future__ import annotations

import json
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.errors import InputError
from reefcensus.survey.tables import (
    ReadResult,
    Rejects,
    check_utf8_head,
    iso8601_seconds,
    numeric_columns,
    read_csv_text,
    read_head,
    read_text,
    reject_wrong_width,
    require_columns,
)
from reefcensus.survey.validate import validate_detections, validate_fields

DETECTION_COLUMNS = [
    "detection_id",
    "source",
    "image_id",
    "tile_id",
    "timestamp",
    "label",
    "score",
    "xmin",
    "ymin",
    "xmax",
    "ymax",
    "u",
    "v",
]

#: Corner-origin pixel coordinates (COCO, VIAME, BIIGLE) minus this = reefcensus coordinates.
CORNER_TO_CENTRE = 0.5


def detections_frame(rows: dict[str, object] | pd.DataFrame, **extra_columns) -> pd.DataFrame:
    """A detections table with the documented columns and dtypes (missing ones filled)."""
    df = pd.DataFrame(rows).copy()
    n = len(df)
    defaults = {
        "source": "image",
        "image_id": None,
        "tile_id": None,
        "timestamp": np.nan,
        "score": 1.0,
    }
    for c, v in defaults.items():
        if c not in df:
            df[c] = [v] * n
    for a, b, c in (("u", "xmin", "xmax"), ("v", "ymin", "ymax")):
        if a not in df:
            df[a] = (df[b] + df[c]) / 2.0
    if "detection_id" not in df:
        df["detection_id"] = np.arange(n, dtype=np.int64)
    for c, v in extra_columns.items():
        df[c] = v
    cols = DETECTION_COLUMNS + [c for c in df.columns if c not in DETECTION_COLUMNS]
    df = df[cols]
    return df.astype(
        {c: float for c in ("timestamp", "score", "xmin", "ymin", "xmax", "ymax", "u", "v")}
    )


def _validate_boxes(df: pd.DataFrame, lines: np.ndarray, rejects: Rejects) -> np.ndarray:
    bad = (df["xmax"] < df["xmin"]).to_numpy() | (df["ymax"] < df["ymin"]).to_numpy()
    for i in np.flatnonzero(bad):
        rejects.add(
            int(lines[i]),
            "bbox",
            "box has max < min "
            f"({df['xmin'].iloc[i]}, {df['ymin'].iloc[i]}, {df['xmax'].iloc[i]}, "
            f"{df['ymax'].iloc[i]})",
        )
    return ~bad


# --------------------------------------------------------------------------- COCO
_COCO_KNOWN = {"id", "image_id", "category_id", "bbox", "score", "area", "segmentation"}


def _coco_id(value, path, field: str):
    """A COCO id: an integer or a string (never a float, list or missing)."""
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise InputError(path, f"id {value!r} is not an integer or string", field=field)
    return value


def read_coco(path: str | PathLike[str]) -> ReadResult:
    """COCO object-detection JSON (``images``, ``annotations`` with ``bbox [x, y, w, h]``,
    ``categories``), or a COCO *results* list (``[{image_id, category_id, bbox, score}]``,
    as detectors write for ``COCO.loadRes``: labels are the category ids, images the image
    ids).  ``score`` is kept when present, and ``iscrowd`` (evaluation skips crowd boxes as
    pycocotools does).

    Whole-file errors: not JSON, a missing list, an image or category without a valid id,
    repeated image or category ids.  Rejected annotations (file, ``annotations[k].field``,
    reason): not an object, unknown image or category, a bbox that is not 4 finite numbers
    with positive size inside the image, a score that is not a number in [0, 1].
    """
    path = Path(path)
    try:
        data = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON: {exc.msg}", line=exc.lineno) from None
    results = isinstance(data, list)
    if results:
        data = {"images": None, "annotations": data, "categories": None}
    elif not isinstance(data, dict):
        raise InputError(path, "top level is not an object", expected="a COCO JSON object")
    keys = ("annotations",) if results else ("images", "annotations", "categories")
    for key in keys:
        if not isinstance(data.get(key), list):
            raise InputError(
                path,
                f"no '{key}' list",
                field=key,
                expected="COCO keys images, annotations, categories (or a results list)",
            )
    rejects = Rejects(path)
    images: dict = {}
    categories: dict = {}
    if not results:
        for k, im in enumerate(data["images"]):
            if not isinstance(im, dict) or "id" not in im or "file_name" not in im:
                raise InputError(
                    path,
                    f"image entry without id/file_name: {str(im)[:80]}",
                    field=f"images[{k}]",
                    expected="{id, file_name[, width, height]}",
                )
            iid = _coco_id(im["id"], path, f"images[{k}].id")
            if iid in images:
                raise InputError(
                    path,
                    f"image id {iid!r} is used twice (file names {images[iid]['file_name']!r}, "
                    f"{im['file_name']!r}): its annotations cannot be told apart",
                    field=f"images[{k}].id",
                    expected="unique image ids",
                )
            images[iid] = im
        for k, c in enumerate(data["categories"]):
            if not isinstance(c, dict) or "id" not in c:
                raise InputError(
                    path,
                    f"category without an id: {str(c)[:80]}",
                    field=f"categories[{k}]",
                    expected="{id, name}",
                )
            cid = _coco_id(c["id"], path, f"categories[{k}].id")
            if cid in categories:
                raise InputError(
                    path, f"category id {cid!r} is used twice", field=f"categories[{k}].id"
                )
            categories[cid] = str(c.get("name", cid))
    rows = []
    where = []
    for k, ann in enumerate(data["annotations"]):
        at = f"annotations[{k}]"
        if not isinstance(ann, dict):
            rejects.add(None, at, f"annotation is not an object: {str(ann)[:60]!r}")
            continue
        image_id, category_id = ann.get("image_id"), ann.get("category_id")
        if not isinstance(image_id, int | str) or isinstance(image_id, bool):
            rejects.add(None, f"{at}.image_id", f"image_id {image_id!r} is not an id")
            continue
        if not isinstance(category_id, int | str) or isinstance(category_id, bool):
            rejects.add(None, f"{at}.category_id", f"category_id {category_id!r} is not an id")
            continue
        if not results and image_id not in images:
            rejects.add(None, f"{at}.image_id", f"unknown image_id {image_id!r}")
            continue
        if not results and category_id not in categories:
            rejects.add(None, f"{at}.category_id", f"unknown category_id {category_id!r}")
            continue
        bbox = ann.get("bbox")
        try:
            if not isinstance(bbox, list) or len(bbox) != 4:
                raise TypeError
            x, y, w, h = (float(b) for b in bbox)
        except (TypeError, ValueError):
            rejects.add(None, f"{at}.bbox", f"bbox is not [x, y, w, h]: {str(bbox)[:60]}")
            continue
        score = ann.get("score", 1.0)
        if isinstance(score, bool) or not isinstance(score, int | float):
            rejects.add(None, f"{at}.score", f"score {str(score)[:40]!r} is not a number")
            continue
        crowd = ann.get("iscrowd", 0)
        if crowd not in (0, 1):
            rejects.add(None, f"{at}.iscrowd", f"iscrowd {str(crowd)[:20]!r} is not 0 or 1")
            continue
        im = images.get(image_id, {})
        file_name = str(im.get("file_name", image_id))
        size = []
        for dim in ("width", "height"):
            v = im.get(dim)
            size.append(
                float(v) if isinstance(v, int | float) and not isinstance(v, bool) else np.nan
            )
        rows.append(
            {
                **{key: v for key, v in ann.items() if key not in _COCO_KNOWN | {"iscrowd"}},
                "annotation_id": ann.get("id", k),
                "coco_image_id": image_id,
                "category_id": category_id,
                "image_id": Path(file_name).stem if not results else str(image_id),
                "image_file": file_name if not results else None,
                "label": categories[category_id] if not results else str(category_id),
                "score": float(score),
                "iscrowd": int(crowd),
                "xmin": x - CORNER_TO_CENTRE,
                "ymin": y - CORNER_TO_CENTRE,
                "xmax": x + w - CORNER_TO_CENTRE,
                "ymax": y + h - CORNER_TO_CENTRE,
                "image_width": size[0],
                "image_height": size[1],
            }
        )
        where.append((None, f"{at}."))
    base = [
        "annotation_id",
        "coco_image_id",
        "category_id",
        "image_id",
        "image_file",
        "label",
        "score",
        "iscrowd",
        "xmin",
        "ymin",
        "xmax",
        "ymax",
        "image_width",
        "image_height",
    ]
    extra = sorted({key for r in rows for key in r} - set(base))
    table = detections_frame(pd.DataFrame(rows, columns=base + extra))
    keep = validate_detections(
        table,
        where,
        rejects,
        positive_size=True,
        width=table["image_width"].to_numpy(float),
        height=table["image_height"].to_numpy(float),
    )
    table = table.loc[keep].reset_index(drop=True)
    meta = (
        {"images": int(table["image_id"].nunique()), "categories": sorted(set(table["label"]))}
        if results
        else {"images": len(images), "categories": sorted(categories.values())}
    )
    return ReadResult(
        table, rejects.frame(), "annotations", "coco-results" if results else "coco", meta
    )


def read_coco_images(path: str | PathLike[str]) -> pd.DataFrame:
    """The ``images`` of a COCO file, with or without annotations: ``image_id`` (the file
    name's stem, as :func:`read_coco` gives it), ``file_name``, ``width``, ``height`` and
    ``coco_id`` (the file's own id), for writing every image back with its id."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    rows = [
        {
            "image_id": Path(im["file_name"]).stem,
            "file_name": im["file_name"],
            "width": im.get("width"),
            "height": im.get("height"),
            "coco_id": im["id"],
        }
        for im in data.get("images", [])
    ]
    return pd.DataFrame(rows, columns=["image_id", "file_name", "width", "height", "coco_id"])


# --------------------------------------------------------------------------- VIAME
def read_viame_csv(path: str | PathLike[str]) -> ReadResult:
    """VIAME CSV: ``track id, image, frame, TL_x, TL_y, BR_x, BR_y, confidence, length``,
    then ``species, confidence`` pairs (the most confident is the label) and optional
    attribute columns starting with ``(``.  Lines starting with ``#`` are comments."""
    import csv

    path = Path(path)
    rejects = Rejects(path)
    rows = []
    where = []
    for n, row in enumerate(csv.reader(read_text(path).splitlines()), 1):
        if not row or row[0].lstrip().startswith("#") or not "".join(row).strip():
            continue
        cells = [c.strip() for c in row]
        if len(cells) < 9:
            rejects.add(n, None, f"{len(cells)} columns, expected at least 9")
            continue
        try:
            track = int(cells[0])
            frame = int(cells[2])
            x0, y0, x1, y1, conf = (float(c) for c in cells[3:8])
        except ValueError as exc:
            rejects.add(n, None, f"not a number: {exc}")
            continue
        if not (np.isfinite(conf) and (0.0 <= conf <= 1.0 or conf == -1.0)):
            rejects.add(n, "confidence", f"confidence {conf!r} is not in [0, 1] (or -1: none)")
            continue
        pairs = []
        rest = [c for c in cells[9:] if not c.startswith("(")]
        for name, score in zip(rest[0::2], rest[1::2], strict=False):
            try:
                pairs.append((float(score), name))
            except ValueError:
                break
        if not pairs:
            rejects.add(n, "species", "no species/confidence pair")
            continue
        bad = [(v, name) for v, name in pairs if not (np.isfinite(v) and 0.0 <= v <= 1.0)]
        if bad:
            rejects.add(
                n, "species", f"species {bad[0][1]!r} has confidence {bad[0][0]!r}, not in [0, 1]"
            )
            continue
        best_score, label = max(pairs)
        rows.append(
            {
                "track_id": track,
                "image_id": Path(cells[1]).stem,
                "image_file": cells[1],
                "frame": frame,
                "label": label,
                "score": conf if conf >= 0 else best_score,
                "xmin": x0 - CORNER_TO_CENTRE,
                "ymin": y0 - CORNER_TO_CENTRE,
                "xmax": x1 - CORNER_TO_CENTRE,
                "ymax": y1 - CORNER_TO_CENTRE,
            }
        )
        where.append((n, ""))
    if not rows and not len(rejects):
        raise InputError(path, "no detection rows", expected="VIAME CSV rows")
    table = detections_frame(
        pd.DataFrame(
            rows,
            columns=[
                "track_id",
                "image_id",
                "image_file",
                "frame",
                "label",
                "score",
                "xmin",
                "ymin",
                "xmax",
                "ymax",
            ],
        )
    )
    keep = validate_detections(table, where, rejects)
    table = table.loc[keep].reset_index(drop=True)
    return ReadResult(table, rejects.frame(), "annotations", "viame", {})


# --------------------------------------------------------------------------- BIIGLE
BIIGLE_COLUMNS = ["label_name", "filename", "shape_name", "points"]


def read_biigle_csv(path: str | PathLike[str]) -> ReadResult:
    """BIIGLE image-annotation CSV report (columns include ``label_name, image_id, filename,
    shape_name, points, annotation_id``; ``points`` is a JSON list of pixel coordinates).
    Point -> a zero-size box; Circle ``[x, y, r]`` -> its bounding box; Rectangle, Polygon,
    LineString, Ellipse -> the bounding box of their points."""
    rejects = Rejects(path)
    raw = read_csv_text(path)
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
        if shape == "Circle" and pts.size == 3:
            x, y, r = pts
            box = (x - r, y - r, x + r, y + r)
        elif (
            shape in ("Point", "Rectangle", "Polygon", "LineString", "Line", "Ellipse")
            and pts.size >= 2
            and pts.size % 2 == 0
        ):
            xs, ys = pts[0::2], pts[1::2]
            box = (xs.min(), ys.min(), xs.max(), ys.max())
        else:
            rejects.add(
                line, "shape_name", f"shape {shape!r} with {pts.size} coordinates is not understood"
            )
            continue
        if not np.all(np.isfinite(box)):
            rejects.add(line, "points", "non-finite coordinates")
            continue
        u = pts[0] if shape in ("Point", "Circle") else (box[0] + box[2]) / 2
        v = pts[1] if shape in ("Point", "Circle") else (box[1] + box[3]) / 2
        label = str(rec["label_name"])
        if not label or label == "<NA>":
            rejects.add(line, "label_name", "missing label")
            continue
        rows.append(
            {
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
            ],
        )
    )
    keep_rows = validate_detections(table, where, rejects)
    table = table.loc[keep_rows].reset_index(drop=True)
    return ReadResult(table, rejects.frame(), "annotations", "biigle", {})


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


# --------------------------------------------------------------------------- point CSV
POINT_COLUMNS = ["image_id", "u", "v", "label"]


def read_point_csv(path: str | PathLike[str], *, box_size_px: float | None = None) -> ReadResult:
    """reefcensus point CSV: ``image_id, u, v, label`` [``score, timestamp, source``,
    ``xmin, ymin, xmax, ymax`` (a detections table saved as CSV keeps its boxes), any other
    columns, kept as text], pixels in reefcensus' convention.  ``box_size_px`` turns each
    point into a square box centred on it (the thesis's one-click annotation); without it
    boxes have zero size."""
    rejects = Rejects(path)
    raw = read_csv_text(path)
    require_columns(raw, path, POINT_COLUMNS, "point CSV")
    keep = reject_wrong_width(raw, rejects)
    lines = raw["_line"].to_numpy()
    num = {"u": "u", "v": "v"}
    opt = {c: c for c in ("score", "timestamp") if c in raw.columns}
    box_cols = ("xmin", "ymin", "xmax", "ymax")
    has_boxes = box_size_px is None and all(c in raw.columns for c in box_cols)
    if has_boxes:  # a detections table written as CSV keeps its boxes
        num.update({c: c for c in box_cols})
    values, ok = numeric_columns(
        raw, {**num, **opt}, lines, rejects, optional=frozenset(opt), keep=keep
    )
    keep &= ok
    for col in ("image_id", "label"):
        empty = (raw[col].fillna("") == "").to_numpy()
        for i in np.flatnonzero(keep & empty):
            rejects.add(int(lines[i]), col, f"missing {col}")
            keep[i] = False
    if box_size_px is not None and not box_size_px > 0:
        raise InputError(
            path,
            f"box_size_px = {box_size_px}",
            field="box_size_px",
            expected="a positive size in pixels",
        )
    half = 0.0 if box_size_px is None else box_size_px / 2.0
    df = values.loc[keep].copy()
    if "score" in df:
        df["score"] = df["score"].fillna(1.0)
    df["image_id"] = raw.loc[keep, "image_id"].astype(str)
    df["label"] = raw.loc[keep, "label"].astype(str)
    if "source" in raw.columns:
        df["source"] = raw.loc[keep, "source"].astype(str)
    if not has_boxes:
        df["xmin"], df["xmax"] = df["u"] - half, df["u"] + half
        df["ymin"], df["ymax"] = df["v"] - half, df["v"] + half
    for col in raw.columns:  # extra columns (e.g. a target or track id) travel along
        if col not in df.columns and col != "_line":
            df[col] = raw.loc[keep, col].astype(str)
    table = detections_frame(df.reset_index(drop=True))
    ok_rows = validate_detections(table, [(int(n), "") for n in lines[keep]], rejects)
    table = table.loc[ok_rows].reset_index(drop=True)
    return ReadResult(table, rejects.frame(), "annotations", "points", {})


def read_detections_parquet(path: str | PathLike[str]) -> ReadResult:
    """A detections table saved as Parquet (``detect predict -o x.parquet``, a run's
    ``detections.parquet``): ``label`` and ``u, v`` or the box corners, in reefcensus' pixel
    convention; every row checked as in the other readers (rows are numbered from 1)."""
    rejects = Rejects(path)
    try:
        raw = pd.read_parquet(path)
    except Exception as exc:  # pyarrow's errors: not Parquet, truncated, unreadable
        first = next((ln for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)
        raise InputError(path, f"not a readable Parquet file ({first[:160]})") from None
    cols = set(raw.columns)
    box = {"xmin", "ymin", "xmax", "ymax"}
    if "label" not in cols or not ({"u", "v"} <= cols or box <= cols):
        raise InputError(
            path,
            f"columns {sorted(cols)}",
            expected="a detections table: label, and u, v or xmin, ymin, xmax, ymax",
        )
    df = raw.copy()
    if not box <= cols:  # points: boxes of zero size
        df["xmin"], df["xmax"], df["ymin"], df["ymax"] = df["u"], df["u"], df["v"], df["v"]
    df["label"] = df["label"].astype(str)
    table = detections_frame(df.reset_index(drop=True))
    ok_rows = validate_detections(table, [(i + 1, "") for i in range(len(table))], rejects)
    table = table.loc[ok_rows].reset_index(drop=True)
    return ReadResult(table, rejects.frame(), "annotations", "parquet", {})


def sniff_annotation_format(path: str | PathLike[str]) -> str | None:
    """The annotation format from a file's name and first 64 KB (never the whole file)."""
    path = Path(path)
    if path.suffix.lower() == ".parquet":
        return "parquet"
    head = read_head(path)
    if head is None:
        return None
    if path.suffix.lower() == ".json":
        start = head.lstrip()[:1]
        if start == "{" and (
            '"annotations"' in head or ('"images"' in head and '"file_name"' in head)
        ):  # a big COCO file's "annotations" may start after its first 64 KB of images
            return "coco"  # the reader says what is wrong, if anything
        if start == "[" and '"image_id"' in head and '"bbox"' in head:
            return "coco"  # a COCO results list
        return None
    first = next((ln for ln in head.splitlines() if ln.strip()), "")
    cols = {c.strip() for c in first.split(",")}
    if first.startswith("#") and ("Track-id" in first or "Detection" in first):
        return "viame"
    if set(SQUIDLE_REQUIRED) <= cols:
        return "squidle"
    if set(BIIGLE_COLUMNS) <= cols:
        return "biigle"
    if set(POINT_COLUMNS) <= cols:
        return "points"
    cells = first.split(",")
    if len(cells) >= 10:
        try:
            int(cells[0]), int(cells[2]), [float(c) for c in cells[3:8]]
            return "viame"
        except ValueError:
            return None
    return None


READERS = {
    "coco": read_coco,
    "viame": read_viame_csv,
    "biigle": read_biigle_csv,
    "squidle": read_squidle_csv,
    "points": read_point_csv,
    "parquet": read_detections_parquet,
}


def read_annotations(path: str | PathLike[str], format: str = "auto", **options) -> ReadResult:
    """Read any supported annotation file to the detections table."""
    if not Path(path).exists():
        raise InputError(path, "file not found")
    if format == "auto":
        format = sniff_annotation_format(path) or ""
        if not format:
            check_utf8_head(path, "a UTF-8 text annotation file")
        if not format:
            raise InputError(
                path,
                "cannot tell the annotation format",
                field="format",
                expected=f"one of {sorted(READERS)}",
            )
    if format not in READERS:
        raise InputError(
            path,
            f"unknown annotation format {format!r}",
            field="format",
            expected=f"one of {sorted(READERS)}",
        )
    return READERS[format](path, **options)
