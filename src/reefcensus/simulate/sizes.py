"""Sizes measured on a rendered survey against its truth (issue 31): which true animal each
detection is, and how far its size is from the animal's.

A raw-image detection is the true animal whose box in that image (``truth/boxes_coco.json``)
overlaps it most, at IoU 0.5 or more; a mosaic detection is the true urchin
(``truth/mosaic_points.csv``) nearest its centre, within the urchin's radius.  The true
size is the animal's ``size_m`` in ``truth/tracks.csv``: a lobster's body length (the
ellipse the renderer draws, antennae excluded), an urchin's diameter with its spines.
"""

from __future__ import annotations

import json
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from reefcensus.errors import InputError

#: IoU at which a raw-image detection is a true box's animal
MATCH_IOU = 0.5


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes ``a`` (n, 4) with boxes ``b`` (m, 4), (n, m)."""
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda z: (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])  # noqa: E731
    return inter / (area(a)[:, None] + area(b)[None, :] - inter)


def true_boxes(truth_dir: Path) -> pd.DataFrame:
    """The truth's raw-image boxes: ``image_id`` (the file's stem, as the survey names its
    images), ``individual_id`` and the box in reefcensus pixels."""
    coco = json.loads((truth_dir / "boxes_coco.json").read_text(encoding="utf-8"))
    names = {im["id"]: Path(im["file_name"]).stem for im in coco["images"]}
    rows = []
    for a in coco["annotations"]:
        x, y, w, h = a["bbox"]
        rows.append(
            (names[a["image_id"]], a["individual_id"], x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5)
        )
    return pd.DataFrame(rows, columns=["image_id", "individual_id", "xmin", "ymin", "xmax", "ymax"])


def size_errors(
    localised: pd.DataFrame, detections: pd.DataFrame, truth_dir: str | PathLike[str]
) -> pd.DataFrame:
    """Per sized detection (``localised`` with ``size_m``; ``detections`` for the boxes):
    ``detection_id, source, label, individual_id, size_m, true_size_m, error`` (relative:
    ``size_m / true_size_m - 1``); detections that match no true animal are left out."""
    truth = Path(truth_dir)
    if not (truth / "tracks.csv").exists():
        raise InputError(truth / "tracks.csv", "missing", expected="a rendered survey's truth")
    tracks = pd.read_csv(truth / "tracks.csv").drop_duplicates("individual_id")
    true_size = tracks.set_index("individual_id")["size_m"]
    det = detections.set_index("detection_id")
    sized = localised[np.isfinite(localised["size_m"].to_numpy(float))]
    rows = []
    mosaic = sized[sized["source"] == "mosaic"]
    if len(mosaic) and (truth / "mosaic_points.csv").exists():
        pts = pd.read_csv(truth / "mosaic_points.csv")
        d, k = cKDTree(pts[["u", "v"]].to_numpy(float)).query(
            det.loc[mosaic["detection_id"], ["u", "v"]].to_numpy(float)
        )
        ok = d <= pts["size_px"].to_numpy(float)[k] / 2
        ids = pts["individual_id"].to_numpy()[k]
        for r, good, iid in zip(mosaic.itertuples(index=False), ok, ids, strict=True):
            if good:
                rows.append((r.detection_id, "mosaic", r.label, int(iid), r.size_m))
    image = sized[sized["source"] != "mosaic"]
    if len(image) and (truth / "boxes_coco.json").exists():
        boxes = true_boxes(truth)
        by_image = dict(tuple(boxes.groupby("image_id")))
        for r in image.itertuples(index=False):
            tb = by_image.get(str(r.image_id))
            if tb is None:
                continue
            box = det.loc[[r.detection_id], ["xmin", "ymin", "xmax", "ymax"]].to_numpy(float)
            iou = _iou(box, tb[["xmin", "ymin", "xmax", "ymax"]].to_numpy(float))[0]
            j = int(np.argmax(iou))
            if iou[j] >= MATCH_IOU:
                rows.append(
                    (r.detection_id, "image", r.label, int(tb["individual_id"].iloc[j]), r.size_m)
                )
    out = pd.DataFrame(rows, columns=["detection_id", "source", "label", "individual_id", "size_m"])
    out["true_size_m"] = true_size.reindex(out["individual_id"]).to_numpy(float)
    out["error"] = out["size_m"] / out["true_size_m"] - 1
    return out
