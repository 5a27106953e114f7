"""The annotation store behind ``reefcensus annotate``: every change is validated, written
atomically to one JSON file (so a reload or a restarted server loses nothing), and can be
undone and redone.  Exports COCO JSON and the point CSV; imports any annotation format the
readers accept (and detections to verify).

Coordinates are reefcensus pixel coordinates (origin at the centre of the top-left pixel).
"""

from __future__ import annotations

import copy
import json
import threading
from os import PathLike
from pathlib import Path
from typing import Any

import pandas as pd

from reefcensus.report.writers import atomic_path

FORMAT = "reefcensus-annotations"
VERDICTS = ("true", "false", "skip")


class AnnotationError(ValueError):
    """A request that cannot be applied; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


class AnnotationStore:
    """Annotations of a set of images (or one mosaic) with their sizes, saved to ``path``.

    ``images`` maps image_id -> (width, height) in pixels; ``box_size_px`` is the size a
    one-click point gets in exports for detectors.
    """

    def __init__(
        self,
        path: str | PathLike[str],
        images: dict[str, tuple[int, int]],
        labels: list[str],
        *,
        box_size_px: float = 24.0,
    ) -> None:
        if not labels:
            raise ValueError("at least one label is needed")
        self.path = Path(path)
        self.images = dict(images)
        self.labels = list(labels)
        self.box_size_px = float(box_size_px)
        self._lock = threading.Lock()
        self.items: dict[int, dict[str, Any]] = {}
        self.undo_stack: list[dict] = []
        self.redo_stack: list[dict] = []
        self.next_id = 1
        if self.path.exists():
            self._load()

    # ------------------------------------------------------------------ persistence
    def _load(self) -> None:
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise ValueError(f"{self.path}: not valid JSON ({e})") from None
        if doc.get("format") != FORMAT:
            raise ValueError(f"{self.path}: not a reefcensus annotation file (format {FORMAT})")
        self.items = {int(a["id"]): a for a in doc["annotations"]}
        self.undo_stack, self.redo_stack = doc.get("undo", []), doc.get("redo", [])
        self.next_id = int(doc.get("next_id", max(self.items, default=0) + 1))
        for label in doc.get("labels", []):
            if label not in self.labels:
                self.labels.append(label)

    def _save(self) -> None:
        doc = {
            "format": FORMAT,
            "labels": self.labels,
            "annotations": [self.items[k] for k in sorted(self.items)],
            "undo": self.undo_stack[-200:],
            "redo": self.redo_stack[-200:],
            "next_id": self.next_id,
        }
        with atomic_path(self.path) as tmp:
            tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")

    # ------------------------------------------------------------------ validation
    def _check_image(self, image_id: Any) -> tuple[int, int]:
        if not isinstance(image_id, str) or image_id not in self.images:
            raise AnnotationError(f"unknown image {image_id!r}", status=404)
        return self.images[image_id]

    def _check_label(self, label: Any) -> str:
        if label not in self.labels:
            raise AnnotationError(f"unknown label {label!r}; labels are {self.labels}")
        return str(label)

    def _geometry(self, image_id: str, body: dict) -> dict[str, Any]:
        w, h = self._check_image(image_id)

        def num(key: str) -> float:
            v = body.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise AnnotationError(f"field {key!r} must be a number, got {v!r}", status=400)
            return float(v)

        if "xmin" in body:  # a box
            x0, y0, x1, y1 = num("xmin"), num("ymin"), num("xmax"), num("ymax")
            if not (x1 > x0 and y1 > y0):
                raise AnnotationError(f"box has max <= min: {[x0, y0, x1, y1]}")
            if x0 < -0.5 or y0 < -0.5 or x1 > w - 0.5 or y1 > h - 0.5:
                raise AnnotationError(
                    f"box {[x0, y0, x1, y1]} is outside the {w} x {h} px image {image_id}"
                )
            return {
                "kind": "box",
                "xmin": x0,
                "ymin": y0,
                "xmax": x1,
                "ymax": y1,
                "u": (x0 + x1) / 2,
                "v": (y0 + y1) / 2,
            }
        u, v = num("u"), num("v")
        if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
            raise AnnotationError(f"point ({u}, {v}) is outside the {w} x {h} px image {image_id}")
        return {"kind": "point", "u": u, "v": v}

    def _get(self, ann_id: Any) -> dict:
        if not isinstance(ann_id, int) or ann_id not in self.items:
            raise AnnotationError(f"no annotation with id {ann_id!r}", status=404)
        return self.items[ann_id]

    # ------------------------------------------------------------------ operations
    def _apply(self, op: dict, *, record: bool = True) -> None:
        kind = op["op"]
        if kind == "add":
            self.items[op["item"]["id"]] = copy.deepcopy(op["item"])
        elif kind == "delete":
            self.items.pop(op["item"]["id"], None)
        elif kind == "update":
            self.items[op["after"]["id"]] = copy.deepcopy(op["after"])
        if record:
            self.undo_stack.append(op)
            self.redo_stack.clear()
        self._save()

    def _new_item(self, body: dict) -> dict:
        image_id = body.get("image_id")
        geom = self._geometry(image_id, body)  # type: ignore[arg-type]
        item = {
            "id": self.next_id,
            "image_id": image_id,
            "label": self._check_label(body.get("label")),
            **geom,
        }
        for key in ("score", "detection_id"):
            if key in body:
                item[key] = body[key]
        self.next_id += 1
        return item

    def add(self, body: dict) -> dict:
        """A point (``u, v``) or a box (``xmin, ymin, xmax, ymax``) with ``image_id, label``."""
        with self._lock:
            item = self._new_item(body)
            self._apply({"op": "add", "item": item})
            return item

    def update(self, ann_id: int, body: dict) -> dict:
        """Move (new geometry), relabel (``label``) or verify (``verdict``) one annotation."""
        with self._lock:
            before = self._get(ann_id)
            after = copy.deepcopy(before)
            if any(k in body for k in ("u", "v", "xmin")):
                for k in ("u", "v", "xmin", "ymin", "xmax", "ymax", "kind"):
                    after.pop(k, None)
                after.update(self._geometry(before["image_id"], body))
            if "label" in body:
                after["label"] = self._check_label(body["label"])
            if "verdict" in body:
                if body["verdict"] not in VERDICTS:
                    raise AnnotationError(f"verdict must be one of {VERDICTS}", status=400)
                after["verdict"] = body["verdict"]
            self._apply({"op": "update", "before": before, "after": after})
            return after

    def delete(self, ann_id: int) -> None:
        with self._lock:
            self._apply({"op": "delete", "item": self._get(ann_id)})

    def undo(self) -> bool:
        with self._lock:
            if not self.undo_stack:
                return False
            op = self.undo_stack.pop()
            inverse = {
                "add": lambda o: {"op": "delete", "item": o["item"]},
                "delete": lambda o: {"op": "add", "item": o["item"]},
                "update": lambda o: {"op": "update", "before": o["after"], "after": o["before"]},
            }[op["op"]](op)
            self.redo_stack.append(op)
            self._apply(inverse, record=False)
            return True

    def redo(self) -> bool:
        with self._lock:
            if not self.redo_stack:
                return False
            op = self.redo_stack.pop()
            self.undo_stack.append(op)
            self._apply(op, record=False)
            return True

    # ------------------------------------------------------------------ import / export
    def box(self, a: dict) -> tuple[float, float, float, float]:
        """An annotation's box; a point gets the one-click box size around it."""
        if a["kind"] == "point":
            half = self.box_size_px / 2
            return (a["u"] - half, a["v"] - half, a["u"] + half, a["v"] + half)
        return (a["xmin"], a["ymin"], a["xmax"], a["ymax"])

    def table(self) -> pd.DataFrame:
        """The annotations as a detections table (points get the one-click box size)."""
        from reefcensus.survey.annotations import detections_frame

        rows = []
        for a in (self.items[k] for k in sorted(self.items)):
            box = self.box(a)
            rows.append(
                {
                    "annotation_id": a["id"],
                    "image_id": a["image_id"],
                    "label": a["label"],
                    "score": float(a.get("score", 1.0)),
                    "xmin": box[0],
                    "ymin": box[1],
                    "xmax": box[2],
                    "ymax": box[3],
                    "u": a["u"],
                    "v": a["v"],
                    "verdict": a.get("verdict"),
                }
            )
        cols = [
            "annotation_id",
            "image_id",
            "label",
            "score",
            "xmin",
            "ymin",
            "xmax",
            "ymax",
            "u",
            "v",
            "verdict",
        ]
        return detections_frame(pd.DataFrame(rows, columns=cols))

    def export(self, fmt: str, path: str | PathLike[str]) -> Path:
        """``coco`` (boxes; points as fixed-size boxes) or ``points`` (the point CSV)."""
        from reefcensus.report.writers import write_coco

        t = self.table()
        if fmt == "coco":
            return write_coco(t, path, image_sizes=self.images, include_score=False)
        if fmt == "points":
            with atomic_path(path) as tmp:
                out = t[["image_id", "u", "v", "label", "score"]].copy()
                if t["verdict"].notna().any():
                    out["verified"] = t["verdict"].map({"true": True, "false": False})
                out.to_csv(tmp, index=False)
            return Path(path)
        raise AnnotationError(f"unknown export format {fmt!r} (coco or points)", status=400)

    def import_table(self, table: pd.DataFrame) -> int:
        """Add every row of a detections/annotations table (e.g. detections to verify)."""
        n = 0
        for r in table.itertuples(index=False):
            if r.label not in self.labels:
                self.labels.append(str(r.label))
            zero = (r.xmax - r.xmin) <= 0 or (r.ymax - r.ymin) <= 0
            body: dict[str, Any] = {
                "image_id": str(r.image_id),
                "label": str(r.label),
                "score": float(r.score),
            }
            if zero:
                body.update(u=float(r.u), v=float(r.v))
            else:
                body.update(
                    xmin=float(r.xmin), ymin=float(r.ymin), xmax=float(r.xmax), ymax=float(r.ymax)
                )
            if hasattr(r, "detection_id"):
                body["detection_id"] = int(r.detection_id)
            with self._lock:
                item = self._new_item(body)
                self.items[item["id"]] = item
            n += 1
        with self._lock:
            self._save()  # one write for the whole import (not undoable item by item)
        return n
