"""Detector evaluation with the thesis's measures.

- mAP at IoU 0.5, COCO-style, per class, with precision-recall curves (pycocotools; the
  per-image detection cap is raised from COCO's 100, which would cap recall on mosaics);
- matching detections to truth boxes (each detection becomes true or false, as a person
  verifying them would mark it);
- ROC from verified detections, its AUC and the threshold nearest (FPR=0, TPR=1)
  (thesis Fig. 5.4: 0.82, AUC 0.92);
- the Table 4.1 comparison of a generic and a fine-tuned model per survey;
- densities in virtual quadrats from automated vs manual detections (thesis 4.4.2).

Tables are detections tables (DESIGN.md section 4): ``image_id, label, score, xmin, ymin,
xmax, ymax`` in reefcensus pixel coordinates.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence

import numpy as np
import pandas as pd

BOX = ["xmin", "ymin", "xmax", "ymax"]


def _crowd(value) -> int:
    """COCO's iscrowd of a truth row: 1 or 0 (missing, NaN: not a crowd box)."""
    return 1 if pd.notna(value) and int(value) == 1 else 0


def _coco(table: pd.DataFrame, image_ids: dict[str, int], cats: dict[str, int], dets: bool):
    rows = []
    for k, r in enumerate(table.itertuples(index=False)):
        w, h = r.xmax - r.xmin, r.ymax - r.ymin
        row = {
            "id": k + 1,
            "image_id": image_ids[str(r.image_id)],
            "category_id": cats[str(r.label)],
            "bbox": [float(r.xmin), float(r.ymin), float(w), float(h)],
            "area": float(w * h),
            # crowd truth boxes (COCO iscrowd = 1) are ignored by pycocotools' matching
            "iscrowd": 0 if dets else _crowd(getattr(r, "iscrowd", 0)),
        }
        if dets:
            row["score"] = float(r.score)
        rows.append(row)
    return rows


def mean_average_precision(
    detections: pd.DataFrame,
    truth: pd.DataFrame,
    *,
    iou: float = 0.5,
    max_detections: int = 1000,
    labels: Sequence[str] | None = None,
) -> dict:
    """COCO-style average precision at one IoU threshold, per class and averaged.

    Returns ``{"map", "per_class": {label: ap}, "pr": {label: (recall, precision)},
    "n_truth", "n_detections"}``.  Classes without truth boxes are left out of the mean
    (COCO marks them -1).  Images are the union of both tables' image_ids.
    """
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    labels = sorted(set(truth["label"].astype(str))) if labels is None else list(labels)
    detections = detections[detections["label"].astype(str).isin(labels)]
    truth = truth[truth["label"].astype(str).isin(labels)]
    keys = sorted(set(truth["image_id"].astype(str)) | set(detections["image_id"].astype(str)))
    image_ids = {k: i + 1 for i, k in enumerate(keys)}
    cats = {name: i + 1 for i, name in enumerate(labels)}
    gt = COCO()
    gt.dataset = {
        "images": [{"id": i} for i in image_ids.values()],
        "categories": [{"id": i, "name": n} for n, i in cats.items()],
        "annotations": _coco(truth, image_ids, cats, dets=False),
    }
    per_class: dict[str, float] = {}
    pr: dict[str, tuple] = {}
    result: dict = {"map": float("nan"), "per_class": per_class, "pr": pr}
    result["n_truth"] = len(truth)
    result["n_detections"] = len(detections)
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        gt.createIndex()
        if len(detections) == 0:
            result["per_class"] = {n: 0.0 for n in labels if (truth["label"] == n).any()}
            result["map"] = float(np.mean(list(result["per_class"].values()) or [np.nan]))
            return result
        dt = gt.loadRes(_coco(detections, image_ids, cats, dets=True))
        ev = COCOeval(gt, dt, iouType="bbox")
        ev.params.iouThrs = np.array([iou])
        ev.params.maxDets = [max_detections]
        ev.params.areaRng = [[0, 1e10]]
        ev.params.areaRngLbl = ["all"]
        ev.evaluate()
        ev.accumulate()
    precision = ev.eval["precision"][0, :, :, 0, 0]  # (recall points, classes)
    recall_points = ev.params.recThrs
    for name, k in cats.items():
        p = precision[:, k - 1]
        if (p < 0).all():  # no truth of this class
            continue
        result["per_class"][name] = float(p[p >= 0].mean())
        result["pr"][name] = (recall_points[p >= 0], p[p >= 0])
    if result["per_class"]:
        result["map"] = float(np.mean(list(result["per_class"].values())))
    return result


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) IoU of boxes ``a`` (n, 4) and ``b`` (m, 4), xmin ymin xmax ymax."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def match_detections(
    detections: pd.DataFrame, truth: pd.DataFrame, *, iou: float = 0.5
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Greedy matching by score, per image and label, as COCO does.

    Returns the detections with ``verified`` (True: matched a truth box at IoU >= ``iou``)
    and ``truth_index``, and the truth with ``detected``.
    """
    det = detections.copy()
    det["verified"] = False
    det["truth_index"] = -1
    tru = truth.copy()
    tru["detected"] = False
    t_groups = {k: g.index.to_numpy() for k, g in tru.groupby(["image_id", "label"])}
    for key, g in det.groupby(["image_id", "label"]):
        t_idx = t_groups.get(key)
        if t_idx is None:
            continue
        order = g.sort_values("score", ascending=False, kind="stable").index.to_numpy()
        ious = box_iou(det.loc[order, BOX].to_numpy(), tru.loc[t_idx, BOX].to_numpy())
        taken = np.zeros(len(t_idx), dtype=bool)
        for i, row in enumerate(ious):
            cand = np.where(taken, -1.0, row)
            j = int(np.argmax(cand))
            if cand[j] >= iou:
                taken[j] = True
                det.loc[order[i], ["verified", "truth_index"]] = [True, int(t_idx[j])]
        tru.loc[t_idx[taken], "detected"] = True
    return det, tru


def roc_from_verified(scores: np.ndarray, verified: np.ndarray) -> dict:
    """ROC of detection scores against true/false verification marks (thesis 5.3.2).

    Returns ``fpr, tpr, thresholds, auc`` and the threshold whose (FPR, TPR) is nearest
    (0, 1), with its FPR and TPR.
    """
    from sklearn.metrics import roc_auc_score, roc_curve

    s = np.asarray(scores, float)
    y = np.asarray(verified, bool)
    if y.all() or not y.any():
        raise ValueError(
            f"an ROC needs both true and false detections (found {int(y.sum())} true of {len(y)})"
        )
    fpr, tpr, thr = roc_curve(y, s, drop_intermediate=False)
    finite = np.isfinite(thr)
    d = np.hypot(fpr, 1 - tpr)
    d[~finite] = np.inf
    k = int(np.argmin(d))
    return {
        "fpr": fpr,
        "tpr": tpr,
        "thresholds": thr,
        "auc": float(roc_auc_score(y, s)),
        "best_threshold": float(thr[k]),
        "best_fpr": float(fpr[k]),
        "best_tpr": float(tpr[k]),
        "n_true": int(y.sum()),
        "n_false": int((~y).sum()),
    }


def compare_models(results: dict[str, dict[str, pd.DataFrame]], truth: dict[str, pd.DataFrame]):
    """Thesis Table 4.1: per survey, mAP@0.5 of each model (e.g. generic vs fine-tuned).

    ``results[survey][model]`` is that model's detections on the survey; ``truth[survey]``
    its truth.  Returns one row per survey with a column per model (and the gain of the
    last model over the first).
    """
    rows = []
    for survey, by_model in results.items():
        row: dict[str, object] = {"survey": survey, "n_truth": len(truth[survey])}
        for model, det in by_model.items():
            row[model] = mean_average_precision(det, truth[survey])["map"]
        names = list(by_model)
        if len(names) > 1:
            row["gain"] = float(row[names[-1]]) - float(row[names[0]])  # type: ignore[arg-type]
        rows.append(row)
    return pd.DataFrame(rows)


def density_validation(
    automated: pd.DataFrame,
    manual: pd.DataFrame,
    *,
    bounds: tuple[float, float, float, float],
    quadrat_m: float = 5.0,
) -> dict:
    """Densities in virtual quadrats from automated vs manual points (x, y in W).

    ``bounds`` (xmin, ymin, xmax, ymax) is the surveyed area; quadrats are a grid of
    ``quadrat_m`` squares inside it.  Returns the per-quadrat table and the mean error and
    paired t-test of the densities (thesis 4.4.2: mean error 0.26 m^-2 over 25 quadrats).
    """
    from reefcensus.analyse.quadrats import compare_counts, count_in_quadrats, grid_quadrats

    quads, _ = grid_quadrats(bounds, quadrat_m)
    if len(quads) == 0:
        raise ValueError(f"no {quadrat_m} m quadrat fits in bounds {bounds}")
    a = count_in_quadrats(quads, automated)
    m = count_in_quadrats(quads, manual)
    table = pd.DataFrame(
        {
            "quadrat_id": a["quadrat_id"],
            "automated_per_m2": a["density_per_m2"],
            "manual_per_m2": m["density_per_m2"].to_numpy(),
        }
    )
    stats = compare_counts(table["automated_per_m2"], table["manual_per_m2"])
    return {"quadrats": table, **stats}


def mosaic_point_boxes(points: pd.DataFrame, image_id: str) -> pd.DataFrame:
    """True boxes (source mosaic) from the simulator's mosaic points: ``u, v, label`` and the
    true ``size_px`` of each individual."""
    from reefcensus.formats.detections import detections_frame

    half = points["size_px"].to_numpy() / 2
    u, v = points["u"].to_numpy(), points["v"].to_numpy()
    m = pd.DataFrame(
        {
            "image_id": image_id,
            "label": points["label"].to_numpy(),
            "xmin": u - half,
            "ymin": v - half,
            "xmax": u + half,
            "ymax": v + half,
            "source": "mosaic",
        }
    )
    return detections_frame(m)


def simulated_truth(survey_dir, mosaic_stem: str = "mosaic") -> pd.DataFrame | None:
    """True boxes of a simulated survey: raw-image boxes (``truth/boxes_coco.json``) and
    mosaic urchins (``truth/mosaic_points.csv``, true sizes); None for a real survey."""
    from pathlib import Path

    from reefcensus.formats.coco import read_coco

    truth = Path(survey_dir) / "truth"
    if not (truth / "boxes_coco.json").exists():
        return None
    parts = [read_coco(truth / "boxes_coco.json").table.assign(source="image")]
    points = truth / "mosaic_points.csv"
    if points.exists():
        parts.append(mosaic_point_boxes(pd.read_csv(points), mosaic_stem))
    return pd.concat(parts, ignore_index=True)


def validate_detections(
    detections: pd.DataFrame, truth: pd.DataFrame, *, labels_by_source: dict[str, list[str]]
) -> dict:
    """mAP@0.5 with PR curves and the ROC of truth-verified detections, counting for each
    source (mosaic, image) only the labels detected there.

    ``by_label`` gives, per label, what the count of that label rests on at the detections'
    own score threshold (they are scored as given): ``source``, ``detections``,
    ``true_positives`` (matched a true box at IoU 0.5), ``false_positives``, ``truth`` (true
    boxes) and ``false_negatives`` (true boxes no detection matched)."""
    keep_t = np.zeros(len(truth), bool)
    keep_d = np.zeros(len(detections), bool)
    for source, labels in labels_by_source.items():
        keep_t |= ((truth["source"] == source) & truth["label"].isin(labels)).to_numpy()
        keep_d |= ((detections["source"] == source) & detections["label"].isin(labels)).to_numpy()
    t, d = truth[keep_t], detections[keep_d]
    result = mean_average_precision(d, t)
    matched, found = match_detections(d, t)
    result["recall"] = float(found["detected"].mean()) if len(found) else float("nan")
    by_label = {}
    for source, labels in labels_by_source.items():
        for label in labels:
            dm = matched[(matched["source"] == source) & (matched["label"] == label)]
            tm = found[(found["source"] == source) & (found["label"] == label)]
            tp = int(dm["verified"].sum())
            by_label[str(label)] = {
                "source": source,
                "detections": len(dm),
                "true_positives": tp,
                "false_positives": len(dm) - tp,
                "truth": len(tm),
                "false_negatives": int((~tm["detected"]).sum()),
            }
    result["by_label"] = by_label
    try:
        result["roc"] = roc_from_verified(matched["score"].to_numpy(), matched["verified"])
    except ValueError:
        result["roc"] = None
    return result
