"""Detector inference on raw images and on photomosaics of any size, and the temporal
consistency filter for raw-image detections.

Mosaics are read tile by tile through rasterio windows, so memory is bounded by the tile
batch, not the mosaic.  Detections are merged across tile borders by *ownership*: every
tile owns the pixels nearer its centre than any other tile's (per axis), and a detection is
kept only from the tile that owns its centre.  When the overlap is at least the object size,
the owning tile saw the whole object, so no object is lost or counted twice; a class-wise
NMS then removes duplicates within a tile.

Every tile starts at a multiple of the detector's largest feature stride (the last tile of a
row or column runs past the mosaic's edge and is padded by the model, as a single pass over
the whole mosaic is): a CNN sees an object the same way only under shifts by its stride, so
an unaligned start changes its scores (an urchin scored 0.197 in a tile flush with the edge
at 744 px and 0.916 at 736 px).  Detections whose box centre falls on a masked pixel (alpha
band, internal mask or nodata value) are rejected with that reason.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.cluster import dask_client, require_dask
from reefcensus.detect.data import (
    CENTRE_TO_CORNER,
    batches,
    check_mosaic,
    read_rgb,
    read_tile,
    resize_long_side,
    scale_boxes,
    tile_offsets,
    to_tensor,
)
from reefcensus.detect.model import DetectorSpec, load_checkpoint
from reefcensus.detect.mosaic_grid import data_tiles
from reefcensus.errors import InputError
from reefcensus.formats.detections import detections_frame
from reefcensus.progress import progress


class Detector:
    """A loaded detector: the torchvision model, its spec and where it came from."""

    def __init__(self, model, spec: DetectorSpec, meta: dict | None = None) -> None:
        self.model, self.spec, self.meta = model, spec, meta or {}

    @classmethod
    def load(cls, name_or_path: str | PathLike[str], *, device=None) -> Detector:
        model, spec, meta = load_checkpoint(name_or_path, device=device)
        return cls(model, spec, meta)

    @property
    def labels(self) -> tuple[str, ...]:
        return self.spec.labels

    @property
    def device(self):
        return next(self.model.parameters()).device


def feature_stride(detector: Detector) -> int:
    """The largest stride (pixels) among the model's feature maps (64 for the MobileNetV2 and
    ResNet-18 FPNs, whose pooled level halves the stride-32 map; 128 for ResNet-50 FPN v2);
    1 for a model without a ``backbone`` (nothing to align)."""
    cached = detector.meta.get("feature_stride")
    if cached is not None:
        return int(cached)
    backbone = getattr(detector.model, "backbone", None)
    stride = 1
    if backbone is not None:
        import torch

        size = 256
        with torch.inference_mode():
            was_training = backbone.training
            backbone.eval()
            feats = backbone(torch.zeros(1, 3, size, size, device=detector.device))
            backbone.train(was_training)
        stride = max(size // int(f.shape[-1]) for f in feats.values())
    detector.meta["feature_stride"] = stride
    return stride


def _as_detector(detector: Detector | str | PathLike[str], device=None) -> Detector:
    return detector if isinstance(detector, Detector) else Detector.load(detector, device=device)


def predict_arrays(
    detector: Detector,
    images: list[np.ndarray],
    *,
    batch_size: int = 4,
    score_threshold: float = 0.3,
) -> list[dict[str, np.ndarray]]:
    """Run the model on RGB uint8 arrays; per image ``boxes`` (n, 4) in reefcensus pixel
    coordinates, ``scores`` (n,) and ``labels`` (n,) indices into ``detector.labels``."""
    import torch

    model, dev = detector.model, detector.device
    was_training = model.training
    model.eval()
    out = []
    with torch.inference_mode():
        for chunk in batches(images, batch_size):
            res = model([to_tensor(im).to(dev) for im in chunk])
            for r in res:
                keep = r["scores"] >= score_threshold
                out.append(
                    {
                        "boxes": r["boxes"][keep].cpu().numpy().astype(float) - CENTRE_TO_CORNER,
                        "scores": r["scores"][keep].cpu().numpy().astype(float),
                        "labels": r["labels"][keep].cpu().numpy().astype(np.int64),
                    }
                )
    if was_training:
        model.train()
    return out


def _table(results: list[dict], keys: list[str], labels, **columns) -> pd.DataFrame:
    rows: dict[str, list] = {k: [] for k in ("image_id", "label", "score", "xmin", "ymin")}
    rows.update({"xmax": [], "ymax": []})
    for key, r in zip(keys, results, strict=True):
        n = len(r["scores"])
        rows["image_id"] += [key] * n
        rows["label"] += [labels[i] for i in r["labels"]]
        rows["score"] += r["scores"].tolist()
        for j, c in enumerate(("xmin", "ymin", "xmax", "ymax")):
            rows[c] += r["boxes"][:, j].tolist()
    return detections_frame(pd.DataFrame(rows), **columns)


# --------------------------------------------------------------------------- raw images
def image_table(images: pd.DataFrame | str | PathLike[str], base: Path | None = None):
    """``image_id, path, timestamp`` from a survey images table or an image folder."""
    from reefcensus.detect.data import image_files

    if isinstance(images, pd.DataFrame):
        t = images[["image_id", "path"]].copy()
        t["timestamp"] = images["timestamp"] if "timestamp" in images else np.nan
        if base is not None:
            t["path"] = [str(base / p) for p in t["path"]]
        return t.reset_index(drop=True)
    files = image_files(images)
    return pd.DataFrame(
        {"image_id": list(files), "path": [str(p) for p in files.values()], "timestamp": np.nan}
    )


def predict_images(
    detector: Detector | str | PathLike[str],
    images: pd.DataFrame | str | PathLike[str],
    *,
    base: str | PathLike[str] | None = None,
    batch_size: int = 4,
    score_threshold: float = 0.3,
    image_size: int | None = None,
    device=None,
    show_progress: bool = True,
) -> pd.DataFrame:
    """Detections on raw images (source = image), in the images' order.

    ``images`` is a survey images table (``image_id, path[, timestamp]``, paths relative to
    ``base``) or an image folder.  Each image is resized to the long side ``image_size``
    (default: the size the detector was trained at, if it was) and the boxes scaled back to
    the image's own pixels.  A missing or unreadable image is an error naming it.
    """
    det = _as_detector(detector, device)
    if image_size is None:
        image_size = det.spec.extra.get("image_size")
    table = image_table(images, None if base is None else Path(base))
    parts = []
    n = max(batch_size * 4, 1)
    chunks = [table.iloc[i : i + n] for i in range(0, len(table), n)]
    for chunk in progress(chunks, description="detecting in images", enabled=show_progress):
        arrays = [read_rgb(p) for p in chunk["path"]]
        scales = [(1.0, 1.0)] * len(arrays)
        if image_size is not None:
            resized = [resize_long_side(a, int(image_size)) for a in arrays]
            arrays, scales = [r[0] for r in resized], [r[1] for r in resized]
        res = predict_arrays(det, arrays, batch_size=batch_size, score_threshold=score_threshold)
        for r, (sx, sy) in zip(res, scales, strict=True):
            if (sx, sy) != (1.0, 1.0):
                r["boxes"] = scale_boxes(r["boxes"], (1.0 / sx, 1.0 / sy))
        t = _table(res, chunk["image_id"].astype(str).tolist(), det.labels, source="image")
        stamp = dict(zip(chunk["image_id"].astype(str), chunk["timestamp"], strict=True))
        t["timestamp"] = t["image_id"].map(stamp).astype(float)
        parts.append(t)
    out = pd.concat(parts, ignore_index=True) if parts else _table([], [], det.labels)
    out["detection_id"] = np.arange(len(out), dtype=np.int64)
    return out


@lru_cache(maxsize=2)
def _worker_detector(path: str, mtime: float) -> Detector:
    return Detector.load(path, device="cpu")


def _predict_chunk(path, mtime, table, batch_size, score_threshold, image_size) -> pd.DataFrame:
    return predict_images(
        _worker_detector(path, mtime),
        table,
        batch_size=batch_size,
        score_threshold=score_threshold,
        image_size=image_size,
        show_progress=False,
    )


def predict_images_dask(
    checkpoint: str | PathLike[str],
    images: pd.DataFrame | str | PathLike[str],
    *,
    base: str | PathLike[str] | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    chunk_images: int = 64,
    batch_size: int = 4,
    score_threshold: float = 0.3,
    image_size: int | None = None,
) -> pd.DataFrame:
    """:func:`predict_images` over dask workers (each loads the checkpoint once, on CPU);
    the result equals the serial one."""
    require_dask("Parallel detection")
    from reefcensus.detect.model import resolve_checkpoint

    path = str(resolve_checkpoint(checkpoint).resolve())
    mtime = Path(path).stat().st_mtime
    table = image_table(images, None if base is None else Path(base))
    with dask_client(workers, scheduler, feature="Parallel detection") as client:
        futures = [
            client.submit(
                _predict_chunk,
                path,
                mtime,
                chunk,
                batch_size,
                score_threshold,
                image_size,
                pure=False,
            )
            for chunk in (
                table.iloc[i : i + chunk_images] for i in range(0, len(table), chunk_images)
            )
        ]
        parts = client.gather(futures)
    out = pd.concat(parts, ignore_index=True)
    out["detection_id"] = np.arange(len(out), dtype=np.int64)
    return out


# --------------------------------------------------------------------------- mosaics
def _owner_bounds(offsets: list[int], tile: int, length: int) -> dict[int, tuple[float, float]]:
    """Per tile start, the pixel range [lo, hi) it owns: nearer its centre than any other's."""
    centres = np.array(offsets, float) + tile / 2.0
    mids = (centres[1:] + centres[:-1]) / 2.0
    lo = np.concatenate([[-np.inf], mids])
    hi = np.concatenate([mids, [np.inf]])
    return {o: (float(a), float(b)) for o, a, b in zip(offsets, lo, hi, strict=True)}


MASKED_REASON = "box centre on a masked mosaic pixel (alpha band, internal mask or nodata)"


def predict_mosaic(
    detector: Detector | str | PathLike[str],
    mosaic_path: str | PathLike[str],
    *,
    tile_size: int | None = None,
    overlap_px: int | None = None,
    align_px: int | None = None,
    batch_size: int = 8,
    score_threshold: float = 0.3,
    nms_iou: float = 0.5,
    device=None,
    gdal_cache_mb: int = 256,
    show_progress: bool = True,
) -> tuple[pd.DataFrame, dict]:
    """Detections on a photomosaic of any size (source = mosaic), georeferenced.

    Tiles of ``tile_size`` (default: the detector's) overlapping by at least ``overlap_px``
    (default: twice the detector's box size, at least 32) start at multiples of
    ``align_px`` (default: the detector's largest feature stride, :func:`feature_stride`)
    and are run in batches; all-nodata tiles are skipped.  Box centres are georeferenced
    through the GeoTIFF transform (``x``, ``y`` in the mosaic CRS).  Returns the table and a
    summary (tiles run, tiles skipped, detections rejected under the mask, seconds, tiles
    per second); :func:`predict_mosaic_rejected` also returns the rejected detections.
    """
    table, _, summary = predict_mosaic_rejected(
        detector,
        mosaic_path,
        tile_size=tile_size,
        overlap_px=overlap_px,
        align_px=align_px,
        batch_size=batch_size,
        score_threshold=score_threshold,
        nms_iou=nms_iou,
        device=device,
        gdal_cache_mb=gdal_cache_mb,
        show_progress=show_progress,
    )
    return table, summary


def _centre_valid(valid: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether each box centre (tile pixels, centre-of-pixel origin) falls on a valid pixel."""
    if len(boxes) == 0:
        return np.zeros(0, dtype=bool)
    u, v = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
    col = np.clip(np.floor(u + 0.5).astype(np.int64), 0, valid.shape[1] - 1)
    row = np.clip(np.floor(v + 0.5).astype(np.int64), 0, valid.shape[0] - 1)
    return valid[row, col]


def release_freed_memory() -> None:
    """Hand memory freed by the batch back to the system (glibc's ``malloc_trim``): tiles
    read in one thread and freed in another would otherwise pile up in malloc's arenas, and
    the resident memory would grow with the number of tiles run.  A no-op elsewhere."""
    import ctypes
    import ctypes.util
    import sys

    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim(0)
        except (OSError, AttributeError):
            pass


def _detect_in_tiles(
    det: Detector,
    ds,
    tile: int,
    overlap: int,
    align: int,
    batch_size: int,
    score_threshold: float,
    show_progress: bool,
    summary: dict,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The detector over the tiles of ``ds`` that hold data, each box kept by the tile that
    owns its centre: ``(boxes (k, 4) mosaic px, scores, labels, masked, tile of each box,
    tile offsets (m, 2))``.  Memory is the tiles with data (two ints each) and the boxes:
    the tiles are read in batches by one reader thread, at most one batch ahead."""
    cols = tile_offsets(ds.width, tile, overlap, align=align)
    rows = tile_offsets(ds.height, tile, overlap, align=align)
    summary["step_px"] = cols[1] - cols[0] if len(cols) > 1 else tile
    own_c, own_r = _owner_bounds(cols, tile, ds.width), _owner_bounds(rows, tile, ds.height)
    has_data = data_tiles(ds, cols, rows, tile)
    at = np.argwhere(has_data)  # (row index, col index), row-major
    offsets = np.column_stack([np.asarray(cols)[at[:, 1]], np.asarray(rows)[at[:, 0]]])
    summary["tiles_nodata"] = int(has_data.size - len(at))
    width, height = ds.width, ds.height

    def load(first: int):  # runs in the reader thread, overlapping the forward pass
        arrays, valids, where, empty = [], [], [], 0
        for k in range(first, min(first + batch_size, len(offsets))):
            c, r = (int(v) for v in offsets[k])
            rgb, valid = read_tile(ds, c, r, tile)
            if valid.any():
                # an edge tile goes in at its real size: the model pads it as it pads
                # the whole mosaic, not with black
                h, w = min(tile, height - r), min(tile, width - c)
                arrays.append(np.ascontiguousarray(rgb[:h, :w]))
                valids.append(valid[:h, :w])
                where.append(k)
            else:
                empty += 1
        return arrays, valids, where, empty

    boxes, scores, labels, masked, tile_of = [], [], [], [], []
    starts = range(0, len(offsets), batch_size)
    with ThreadPoolExecutor(max_workers=1) as reader:
        pending = reader.submit(load, 0) if len(starts) else None
        for i in progress(
            range(len(starts)), description="detecting in mosaic tiles", enabled=show_progress
        ):
            assert pending is not None
            arrays, valids, where, empty = pending.result()
            pending = reader.submit(load, starts[i + 1]) if i + 1 < len(starts) else None
            summary["tiles_nodata"] += empty
            if not arrays:
                continue
            summary["tiles"] += len(arrays)
            res = predict_arrays(
                det, arrays, batch_size=batch_size, score_threshold=score_threshold
            )
            release_freed_memory()
            for k, valid, p in zip(where, valids, res, strict=True):
                c, r = (int(v) for v in offsets[k])
                on_data = _centre_valid(valid, p["boxes"])
                b = p["boxes"] + np.array([c, r, c, r], float)
                u, v = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
                (clo, chi), (rlo, rhi) = own_c[c], own_r[r]
                keep = (u >= clo) & (u < chi) & (v >= rlo) & (v < rhi)
                boxes.append(b[keep])
                scores.append(p["scores"][keep])
                labels.append(p["labels"][keep])
                masked.append(~on_data[keep])
                tile_of.append(np.full(int(keep.sum()), k, dtype=np.int64))
    if not boxes:
        return (
            np.zeros((0, 4)),
            np.zeros(0),
            np.zeros(0, int),
            np.zeros(0, bool),
            np.zeros(0, np.int64),
            offsets,
        )
    return (
        np.concatenate(boxes),
        np.concatenate(scores),
        np.concatenate(labels),
        np.concatenate(masked),
        np.concatenate(tile_of),
        offsets,
    )


def predict_mosaic_rejected(
    detector: Detector | str | PathLike[str],
    mosaic_path: str | PathLike[str],
    *,
    tile_size: int | None = None,
    overlap_px: int | None = None,
    align_px: int | None = None,
    batch_size: int = 8,
    score_threshold: float = 0.3,
    nms_iou: float = 0.5,
    device=None,
    gdal_cache_mb: int = 256,
    show_progress: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """:func:`predict_mosaic`, also returning the detections rejected because their box
    centre is on a masked pixel (same columns plus ``reason``): ``(kept, rejected,
    summary)``."""
    import rasterio
    import torch
    from torchvision.ops import batched_nms

    from reefcensus.formats.geotiff import pixel_centre_to_world

    det = _as_detector(detector, device)
    tile = int(tile_size or det.spec.tile_size)
    overlap = int(overlap_px if overlap_px is not None else max(32, 2 * det.spec.box_size_px))
    align = int(align_px or feature_stride(det))
    path = Path(mosaic_path)
    if not path.is_file():
        raise InputError(path, "mosaic not found", expected="an RGB GeoTIFF")
    t0 = time.perf_counter()
    summary: dict = {
        "tiles": 0,
        "tiles_nodata": 0,
        "tile_size": tile,
        "overlap_px": overlap,
        "align_px": align,
    }
    # GDAL's block cache defaults to 5 % of RAM; a bounded one keeps memory to the batch
    with rasterio.Env(GDAL_CACHEMAX=gdal_cache_mb * 2**20), rasterio.open(path) as ds:
        check_mosaic(ds, path)
        found = _detect_in_tiles(
            det, ds, tile, overlap, align, batch_size, score_threshold, show_progress, summary
        )
        transform, crs = ds.transform, ds.crs
    boxes, scores, labels, masked, tile_of, offsets = found
    if len(boxes):
        keep = batched_nms(
            torch.as_tensor(boxes), torch.as_tensor(scores), torch.as_tensor(labels), nms_iou
        ).numpy()
        keep = np.sort(keep)
        result = {"boxes": boxes[keep], "scores": scores[keep], "labels": labels[keep]}
        tile_ids = [f"c{c}_r{r}" for c, r in offsets[tile_of[keep]].tolist()]
        is_masked = masked[keep]
        summary["suppressed_by_nms"] = int(len(boxes) - len(keep))
    else:
        result = {"boxes": np.zeros((0, 4)), "scores": np.zeros(0), "labels": np.zeros(0, int)}
        tile_ids, is_masked = [], np.zeros(0, dtype=bool)
        summary["suppressed_by_nms"] = 0
    table = _table([result], [path.stem], det.labels, source="mosaic")
    table["tile_id"] = pd.Series(tile_ids, dtype=object)
    x, y = pixel_centre_to_world(transform, table["u"].to_numpy(), table["v"].to_numpy())
    table["x"], table["y"] = x, y
    rejected = table[is_masked].assign(reason=MASKED_REASON).reset_index(drop=True)
    table = table[~is_masked].reset_index(drop=True)
    table["detection_id"] = np.arange(len(table), dtype=np.int64)
    seconds = time.perf_counter() - t0
    summary.update(
        detections=len(table),
        rejected_masked=len(rejected),
        seconds=seconds,
        tiles_per_s=summary["tiles"] / seconds if seconds > 0 else float("nan"),
        crs=None if crs is None else crs.to_string(),
    )
    return table, rejected, summary


# --------------------------------------------------------------------------- temporal
def temporal_filter(
    localised: pd.DataFrame,
    *,
    k: int = 1,
    window_frames: int = 2,
    max_distance_m: float = 0.5,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Keep raw-image detections confirmed in ``k`` neighbouring frames (thesis 5.3.2).

    False positives are sporadic; true detections recur in successive frames.  A detection
    is kept when at least ``k`` other frames within ``window_frames`` of its own (frames
    ordered by timestamp) hold a localised detection of the same label within
    ``max_distance_m``.  ``localised`` needs ``image_id, timestamp, label, x, y`` (and
    ``status``: rows not 'hit' are rejected as not localised).  Returns ``(kept, rejected)``
    with a ``reason`` column on the rejected rows.
    """
    from scipy.spatial import cKDTree

    if k < 0 or window_frames < 1 or not max_distance_m > 0:
        raise ValueError("need k >= 0, window_frames >= 1 and max_distance_m > 0")
    df = localised.reset_index(drop=True)
    ok = np.isfinite(df["x"].to_numpy(float)) & np.isfinite(df["y"].to_numpy(float))
    if "status" in df:
        ok &= (df["status"] == "hit").to_numpy()
    frames = df[["image_id", "timestamp"]].drop_duplicates("image_id").sort_values("timestamp")
    frame_no = dict(zip(frames["image_id"], np.arange(len(frames)), strict=True))
    f = df["image_id"].map(frame_no).to_numpy()
    confirmations = np.zeros(len(df), dtype=np.int64)
    for _, g in df[ok].groupby("label"):
        idx = g.index.to_numpy()
        xy = g[["x", "y"]].to_numpy(float)
        tree = cKDTree(xy)
        for i, near in zip(idx, tree.query_ball_point(xy, max_distance_m), strict=True):
            df_ = np.abs(f[idx[near]] - f[i])
            confirmations[i] = len(set(f[idx[near]][(df_ > 0) & (df_ <= window_frames)]))
    df["confirmations"] = confirmations
    keep = ok & (confirmations >= k)
    rejected = df[~keep].copy()
    rejected["reason"] = np.where(
        ok[~keep],
        f"confirmed in fewer than {k} of the {window_frames} neighbouring frames each side "
        f"within {max_distance_m} m",
        "not localised",
    )
    return df[keep].reset_index(drop=True), rejected.reset_index(drop=True)
