"""Training and evaluation samples for the detector: raw images, mosaic tiles, augmentation.

A sample is a :class:`Sample`: an RGB ``uint8`` array and its boxes in reefcensus pixel
coordinates (origin at the centre of the top-left pixel, DESIGN.md section 4).  torchvision
measures from the pixel corner, so :func:`to_torch_target` adds 0.5 and predictions lose it.

Sources:

- raw images with a detections table (any annotation format the readers accept),
- mosaic tiles read through rasterio windows (tile size, overlap), boxes clipped to tiles,
  nodata tiles skipped and counted,
- point annotations turned into fixed-size boxes (the thesis's one-click annotation of
  urchins) by :func:`points_to_boxes`, in pixels or in metres via the mosaic resolution.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
#: reefcensus pixel coordinates + this = torchvision (corner-origin) coordinates
CENTRE_TO_CORNER = 0.5


@dataclass(kw_only=True, eq=False)
class Sample:
    """One image or tile with its boxes.

    image : (H, W, 3) uint8 RGB
    boxes : (n, 4) float, xmin ymin xmax ymax in reefcensus pixel coordinates of ``image``
    labels : (n,) int, indices into the detector's label list
    key : image_id or tile id; offset : (col, row) of the tile in its mosaic
    """

    image: np.ndarray
    boxes: np.ndarray
    labels: np.ndarray
    key: str
    offset: tuple[int, int] = (0, 0)
    meta: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- images
def read_rgb(path: str | PathLike[str]) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB; an :class:`InputError` if it cannot be read."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(path, "cannot read image", expected="a PNG/JPEG/TIFF image file")
    return np.ascontiguousarray(img[..., ::-1])


def image_files(directory: str | PathLike[str]) -> dict[str, Path]:
    """Image files in ``directory`` (recursively), by stem (the detections' image_id)."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "image directory not found", expected="a folder of images")
    files: dict[str, Path] = {}
    for p in sorted(d.rglob("*")):
        if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file():
            if p.stem in files:
                raise InputError(
                    p, f"two images share the id '{p.stem}' ({files[p.stem]})", field="image_id"
                )
            files[p.stem] = p
    if not files:
        raise InputError(d, "no image files found", expected=f"files ending {IMAGE_SUFFIXES}")
    return files


def label_indices(labels: pd.Series, known: Sequence[str], source: str) -> np.ndarray:
    """Label names to indices into ``known``; an error names labels the detector lacks."""
    lookup = {name: i for i, name in enumerate(known)}
    unknown = sorted(set(labels.astype(str)) - set(lookup))
    if unknown:
        raise InputError(
            source,
            f"labels {unknown} are not in the detector",
            field="label",
            expected=str(list(known)),
        )
    return labels.astype(str).map(lookup).to_numpy(dtype=np.int64)


def resize_long_side(image: np.ndarray, long_side: int) -> tuple[np.ndarray, tuple[float, float]]:
    """``image`` resized so that its longer side is ``long_side`` pixels (aspect kept), and
    the scale ``(sx, sy)`` per axis (new size / old size).  Corner-origin coordinates scale
    by it; reefcensus' centre-origin ones with :func:`scale_boxes`."""
    import cv2

    if long_side < 1:
        raise ValueError(f"image size must be a positive number of pixels, got {long_side}")
    h, w = image.shape[:2]
    f = long_side / max(h, w)
    nw, nh = max(1, round(w * f)), max(1, round(h * f))
    if (nw, nh) == (w, h):
        return image, (1.0, 1.0)
    interp = cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR
    out = cv2.resize(image, (nw, nh), interpolation=interp)
    return np.ascontiguousarray(out), (nw / w, nh / h)


def scale_boxes(boxes: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Boxes (n, 4) in reefcensus pixel coordinates (origin at the first pixel's centre) of
    an image resized by ``scale = (sx, sy)``: the corner-origin coordinate ``x + 0.5``
    scales, so ``x' = (x + 0.5) sx - 0.5``.  ``1 / scale`` maps back."""
    sx, sy = scale
    f = np.array([sx, sy, sx, sy], dtype=float)
    return (np.asarray(boxes, dtype=float).reshape(-1, 4) + CENTRE_TO_CORNER) * f - CENTRE_TO_CORNER


def image_samples(
    annotations: pd.DataFrame,
    files: dict[str, Path],
    labels: Sequence[str],
    *,
    include_empty: bool = False,
    keys: Sequence[str] | None = None,
    image_size: int | None = None,
    source: str = "annotations",
) -> list[Sample]:
    """One sample per image: its boxes from ``annotations`` (detections table).

    The images are ``keys`` (default: every annotated image, and with ``include_empty``
    every image in ``files``: images without annotations are then negatives).  With
    ``image_size`` each image is resized so its longer side has that many pixels and its
    boxes with it (``meta["scale"]``).  An annotation whose image is not among ``files`` is
    an error naming it, not silently dropped.
    """
    ann = annotations[annotations["label"].astype(str).isin(labels)]
    missing = sorted(set(ann["image_id"].astype(str)) - set(files))
    if missing:
        raise InputError(
            source,
            f"{len(missing)} annotated images not found, e.g. {missing[:3]}",
            field="image_id",
            expected="an image file with that stem in the image folder",
        )
    groups = {k: g for k, g in ann.groupby(ann["image_id"].astype(str))}
    if keys is None:
        keys = sorted(files) if include_empty else sorted(groups)
    out = []
    for key in keys:
        g = groups.get(key)
        img = read_rgb(files[key])
        if g is None:
            boxes, lab = np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
        else:
            boxes = g[["xmin", "ymin", "xmax", "ymax"]].to_numpy(dtype=float)
            lab = label_indices(g["label"], labels, source)
        meta: dict = {}
        if image_size is not None:
            img, scale = resize_long_side(img, image_size)
            boxes = scale_boxes(boxes, scale)
            meta["scale"] = scale
        out.append(Sample(image=img, boxes=boxes, labels=lab, key=key, meta=meta))
    return out


# --------------------------------------------------------------------------- one click
def points_to_boxes(
    points: pd.DataFrame,
    *,
    box_size_px: float | None = None,
    box_size_m: float | None = None,
    resolution_m: float | None = None,
) -> pd.DataFrame:
    """Point annotations (u, v) to square boxes of a fixed size centred on each point.

    Give the size in pixels, or in metres with the raster's ``resolution_m`` (m per pixel).
    """
    if (box_size_px is None) == (box_size_m is None):
        raise ValueError("give exactly one of box_size_px and box_size_m")
    if box_size_m is not None:
        if resolution_m is None or not resolution_m > 0:
            raise ValueError("box_size_m needs the raster resolution in m per pixel")
        box_size_px = box_size_m / resolution_m
    assert box_size_px is not None
    if not box_size_px > 0:
        raise ValueError(f"box size must be positive, got {box_size_px} px")
    half = box_size_px / 2.0
    out = points.copy()
    out["xmin"], out["xmax"] = out["u"] - half, out["u"] + half
    out["ymin"], out["ymax"] = out["v"] - half, out["v"] + half
    return out


# --------------------------------------------------------------------------- mosaic tiles
def tile_offsets(length: int, tile: int, overlap: int, *, align: int | None = None) -> list[int]:
    """Tile starts along one axis.

    Without ``align``: step ``tile - overlap``, the last tile flush with the end.  With
    ``align`` (a detector's largest feature stride): every start is a multiple of ``align``
    (the step is the largest multiple of ``align`` not above ``tile - overlap``, at least
    ``align``) and the last tile runs past the end, to be padded, instead of being shifted
    back to an unaligned start.  A CNN is translation-equivariant only for shifts that are
    multiples of its stride, so an aligned tile sees an object as a single pass over the
    whole raster does.

    >>> tile_offsets(1000, 256, 64)
    [0, 192, 384, 576, 744]
    >>> tile_offsets(1000, 256, 64, align=32)
    [0, 192, 384, 576, 768]
    """
    if overlap >= tile:
        raise ValueError(f"overlap ({overlap}) must be smaller than the tile ({tile})")
    if align is not None:
        if align < 1 or align > tile:
            raise ValueError(f"align ({align}) must be between 1 and the tile ({tile})")
        step = max(align, (tile - overlap) // align * align)
        starts = [0]
        while starts[-1] + tile < length:
            starts.append(starts[-1] + step)
        return starts
    if length <= tile:
        return [0]
    starts = list(range(0, length - tile, tile - overlap))
    starts.append(length - tile)
    return sorted(set(starts))


def tile_grid(
    width: int, height: int, tile: int, overlap: int, *, align: int | None = None
) -> list[tuple[int, int]]:
    """``(col_off, row_off)`` of every tile covering a ``width`` x ``height`` raster."""
    return [
        (c, r)
        for r in tile_offsets(height, tile, overlap, align=align)
        for c in tile_offsets(width, tile, overlap, align=align)
    ]


def read_tile(ds, col: int, row: int, tile: int) -> tuple[np.ndarray, np.ndarray]:
    """(tile, tile, 3) uint8 RGB and a (tile, tile) valid mask; outside the raster is invalid."""
    from rasterio.windows import Window

    from reefcensus.formats.geotiff import read_mask, read_window

    w = Window(col, row, min(tile, ds.width - col), min(tile, ds.height - row))
    data = read_window(ds, w, indexes=[1, 2, 3])  # a corrupt tile names its window
    mask = read_mask(ds, w) > 0
    rgb = np.zeros((tile, tile, 3), dtype=np.uint8)
    valid = np.zeros((tile, tile), dtype=bool)
    h, wd = data.shape[1:]
    rgb[:h, :wd] = np.moveaxis(np.clip(data, 0, 255).astype(np.uint8), 0, -1)
    valid[:h, :wd] = mask
    return rgb, valid


def check_mosaic(ds, path) -> None:
    if ds.count < 3:
        raise InputError(path, f"mosaic has {ds.count} band(s)", expected="an RGB GeoTIFF")


def clip_boxes_to_tile(
    boxes: np.ndarray, col: int, row: int, tile: int, *, min_visible: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (mosaic pixels) in tile coordinates, clipped to the tile.

    Returns the clipped boxes and the indices of the kept ones: a box is kept when at least
    ``min_visible`` of its area lies inside the tile (a sliver would teach the detector that
    a cut urchin is background, a dropped one does not).
    """
    if len(boxes) == 0:
        return np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
    b = boxes - np.array([col, row, col, row], dtype=float)
    lo, hi = -0.5, tile - 0.5
    c = np.clip(b, lo, hi)
    area = np.maximum(b[:, 2] - b[:, 0], 1e-9) * np.maximum(b[:, 3] - b[:, 1], 1e-9)
    vis = np.maximum(c[:, 2] - c[:, 0], 0) * np.maximum(c[:, 3] - c[:, 1], 0)
    keep = np.flatnonzero(vis / area >= min_visible)
    return c[keep], keep


def mosaic_samples(
    mosaic_path: str | PathLike[str],
    annotations: pd.DataFrame,
    labels: Sequence[str],
    *,
    tile_size: int = 256,
    overlap_px: int = 32,
    min_visible: float = 0.5,
    empty_tiles: float = 0.25,
    annotated_region_only: bool = True,
    only_tiles: Sequence[tuple[int, int]] | None = None,
    seed: int = 0,
) -> tuple[list[Sample], dict]:
    """Training tiles of a photomosaic with the annotations (mosaic pixels) clipped to them.

    Tiles holding no annotation are negatives; a share ``empty_tiles`` of them (seeded) is
    kept.  With ``annotated_region_only`` only tiles inside the bounding box of the
    annotations are used (a site annotated in part does not teach that its unannotated
    animals are background).  ``only_tiles`` restricts the tiles to those ``(col, row)``
    offsets (e.g. the tiles a person annotated completely).  Returns the samples and counts
    (tiles, nodata, empty kept).
    """
    import rasterio

    path = Path(mosaic_path)
    ann = annotations[annotations["label"].astype(str).isin(labels)]
    boxes = ann[["xmin", "ymin", "xmax", "ymax"]].to_numpy(dtype=float)
    lab = label_indices(ann["label"], labels, str(path)) if len(ann) else np.zeros(0, np.int64)
    rng = np.random.default_rng(seed)
    out: list[Sample] = []
    counts = {"tiles": 0, "nodata": 0, "empty_kept": 0, "empty_skipped": 0, "outside": 0}
    with rasterio.open(path) as ds:
        check_mosaic(ds, path)
        grid = tile_grid(ds.width, ds.height, tile_size, overlap_px)
        if only_tiles is not None:
            grid = [tuple(t) for t in only_tiles]  # type: ignore[misc]
        if annotated_region_only and len(boxes):
            x0, y0 = boxes[:, 0].min(), boxes[:, 1].min()
            x1, y1 = boxes[:, 2].max(), boxes[:, 3].max()
        for col, row in grid:
            counts["tiles"] += 1
            if annotated_region_only and len(boxes):
                if col > x1 or row > y1 or col + tile_size < x0 or row + tile_size < y0:
                    counts["outside"] += 1
                    continue
            clipped, keep = clip_boxes_to_tile(boxes, col, row, tile_size, min_visible=min_visible)
            if len(keep) == 0:
                if rng.uniform() >= empty_tiles:
                    counts["empty_skipped"] += 1
                    continue
            rgb, valid = read_tile(ds, col, row, tile_size)
            if not valid.any():
                counts["nodata"] += 1
                continue
            if len(keep) == 0:
                counts["empty_kept"] += 1
            out.append(
                Sample(
                    image=rgb,
                    boxes=clipped,
                    labels=lab[keep],
                    key=f"{path.stem}_c{col}_r{row}",
                    offset=(col, row),
                )
            )
    return out, counts


# --------------------------------------------------------------------------- augmentation
def augment(sample: Sample, rng: np.random.Generator) -> Sample:
    """A random flip / 90-degree rotation and brightness/colour jitter (downward imagery has
    no up, so every orientation is as likely)."""
    img, b = sample.image, sample.boxes.copy()
    h, w = img.shape[:2]
    if rng.uniform() < 0.5:  # left-right
        img = img[:, ::-1]
        b[:, [0, 2]] = (w - 1) - b[:, [2, 0]]
    if rng.uniform() < 0.5:  # up-down
        img = img[::-1]
        b[:, [1, 3]] = (h - 1) - b[:, [3, 1]]
    for _ in range(int(rng.integers(0, 4))):  # np.rot90: (x, y) -> (y, W-1-x)
        h, w = img.shape[:2]
        img = np.rot90(img)
        b = np.column_stack([b[:, 1], (w - 1) - b[:, 2], b[:, 3], (w - 1) - b[:, 0]])
    gain = rng.uniform(0.75, 1.25) * rng.uniform(0.9, 1.1, size=3)
    contrast = rng.uniform(0.8, 1.2)
    f = img.astype(np.float32)
    mean = f.mean()
    f = (f - mean) * contrast + mean
    f = np.clip(f * gain[None, None, :], 0, 255).astype(np.uint8)
    return Sample(
        image=np.ascontiguousarray(f),
        boxes=b.reshape(-1, 4),
        labels=sample.labels,
        key=sample.key,
        offset=sample.offset,
        meta=sample.meta,
    )


# --------------------------------------------------------------------------- torch
def to_tensor(image: np.ndarray):
    import torch

    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)


def to_torch_target(sample: Sample) -> dict:
    import torch

    boxes = torch.as_tensor(sample.boxes + CENTRE_TO_CORNER, dtype=torch.float32).reshape(-1, 4)
    labels = torch.as_tensor(np.array(sample.labels, dtype=np.int64))
    return {"boxes": boxes, "labels": labels}


def batches(items: Sequence, size: int) -> Iterator[Sequence]:
    for i in range(0, len(items), size):
        yield items[i : i + size]


def split_samples(
    samples: list[Sample], val_fraction: float, seed: int
) -> tuple[list[Sample], list[Sample]]:
    """A seeded random split into training and validation samples."""
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = round(len(samples) * val_fraction)
    order = np.random.default_rng(seed).permutation(len(samples))
    val = [samples[i] for i in sorted(order[:n_val])]
    train = [samples[i] for i in sorted(order[n_val:])]
    return train, val


SPLITS = ("train", "val", "test")


def read_splits(path: str | PathLike[str]) -> dict[str, str]:
    """A split file: CSV ``image,split`` (``image`` a file name or its stem, ``split`` one of
    train, val, test) to ``{image stem: split}``.  A row with another split, a missing cell
    or an image listed twice is an error naming its line."""
    from reefcensus.formats.tables import read_csv_text, require_columns

    raw = read_csv_text(path)
    col = "image" if "image" in raw.columns else "image_id"
    require_columns(raw, path, [col, "split"], "split file (image,split)")
    out: dict[str, str] = {}
    for rec in raw.to_dict("records"):
        line = int(rec["_line"])
        image, split = str(rec[col] or "").strip(), str(rec["split"] or "").strip().lower()
        split = {"valid": "val", "validation": "val"}.get(split, split)
        if not image or image == "<NA>":
            raise InputError(path, "missing image", line=line, field=col)
        if split not in SPLITS:
            raise InputError(
                path, f"split {rec['split']!r}", line=line, field="split", expected=str(SPLITS)
            )
        key = Path(image).stem
        if key in out:
            raise InputError(path, f"image '{key}' is listed twice", line=line, field=col)
        out[key] = split
    return out


@dataclass(kw_only=True)
class AnnotationSource:
    """An annotation file read for training: the usable rows, the rows set aside (the
    rejected table) and, for datasets that name their images (YOLO), the image files and
    their splits."""

    table: pd.DataFrame
    rejected: pd.DataFrame
    format: str = ""
    files: dict[str, Path] | None = None
    splits: dict[str, str] | None = None


def _read(path) -> AnnotationSource:
    from reefcensus.formats.detections import read_annotations
    from reefcensus.formats.tables import empty_rejected

    if isinstance(path, pd.DataFrame):
        return AnnotationSource(table=path, rejected=empty_rejected())
    if Path(path).suffix.lower() == ".parquet":
        return AnnotationSource(table=pd.read_parquet(path), rejected=empty_rejected())
    result = read_annotations(path)
    src = AnnotationSource(table=result.table, rejected=result.rejected, format=result.format)
    images = result.meta.get("image_files")
    if images:  # a dataset that lists its images (YOLO data.yaml)
        src.files = {k: Path(v["path"]) for k, v in images.items()}
        splits = {k: v["split"] for k, v in images.items() if v.get("split")}
        src.splits = splits or None
    return src


def _sized(table: pd.DataFrame, path, box_size_px, box_size_m, resolution_m) -> pd.DataFrame:
    """Give zero-size (point) annotations a fixed box size; boxes keep theirs."""
    w = (table["xmax"] - table["xmin"]).to_numpy()
    h = (table["ymax"] - table["ymin"]).to_numpy()
    points = (w <= 0) | (h <= 0)
    if not points.any():
        return table
    if box_size_px is None and box_size_m is None:
        raise InputError(
            path,
            f"{int(points.sum())} annotations are points without a box size",
            field="box_size",
            expected="--box-size PIXELS or --box-size-m METRES for one-click annotations",
        )
    sized = points_to_boxes(
        table[points],
        box_size_px=box_size_px,
        box_size_m=box_size_m,
        resolution_m=resolution_m,
    )
    out = table.copy()
    out.loc[points, ["xmin", "ymin", "xmax", "ymax"]] = sized[["xmin", "ymin", "xmax", "ymax"]]
    return out


def training_samples(
    *,
    labels: Sequence[str] | None = None,
    images: str | PathLike[str] | None = None,
    annotations: str | PathLike[str] | pd.DataFrame | None = None,
    mosaic: str | PathLike[str] | None = None,
    mosaic_annotations: str | PathLike[str] | pd.DataFrame | None = None,
    box_size_px: float | None = None,
    box_size_m: float | None = None,
    tile_size: int = 256,
    overlap_px: int = 64,
    include_empty: bool = False,
    ignore_labels: bool = False,
    image_size: int | None = None,
    splits: str | PathLike[str] | dict[str, str] | None = None,
    seed: int = 0,
) -> tuple[list[Sample], dict]:
    """Samples from raw images with their annotations and/or a mosaic with its annotations.

    Annotation files may be in any format the readers accept (a YOLO ``data.yaml`` names
    its own images and splits, so ``images`` may be left out); rows a reader could not use
    are set aside (``summary["rejected"]``, the rejected table) and the rest train.  Point
    annotations (zero size) get square boxes of ``box_size_px`` pixels or ``box_size_m``
    metres (through the mosaic resolution).  ``labels`` default to those found; an
    annotation with another label is an error naming the labels, unless ``ignore_labels``
    (they are counted in ``summary["ignored_labels"]``).

    Raw images: only annotated images are used, and images without annotations are
    negatives only with ``include_empty``.  ``splits`` (a split file, see
    :func:`read_splits`, or ``{image stem: split}``; default: the dataset's own, if any)
    assigns each image to train, val or test: ``Sample.meta["split"]`` says which, test
    images are never returned, and images the splits do not list are left out (counted).
    ``image_size`` resizes raw images to that long side (boxes scaled with them).

    Returns the samples and a summary (labels, counts per source and split, tile counts,
    median box size in pixels at the size the model sees, rows set aside).
    """
    from reefcensus.formats.tables import empty_rejected

    if images is None and mosaic is None and annotations is None:
        raise ValueError("give raw images with annotations, a mosaic with annotations, or both")
    tables = {}
    sources: dict[str, AnnotationSource] = {}
    summary: dict = {}
    if images is not None or annotations is not None:
        if annotations is None:
            raise ValueError("raw images need an annotations file")
        src = _read(annotations)
        if images is None and src.files is None:
            raise InputError(
                str(annotations),
                "these annotations do not name their image files",
                expected="the folder of their images (--images)",
            )
        sources["images"] = src
        tables["images"] = _sized(src.table, annotations, box_size_px, None, None)
    if mosaic is not None:
        if mosaic_annotations is None:
            raise ValueError("a mosaic needs an annotations file (mosaic pixels)")
        import rasterio

        with rasterio.open(mosaic) as ds:
            res = float(abs(ds.transform.a))
        src = _read(mosaic_annotations)
        sources["mosaic"] = src
        tables["mosaic"] = _sized(src.table, mosaic_annotations, box_size_px, box_size_m, res)
    rejected = [s.rejected for s in sources.values() if len(s.rejected)]
    summary["rejected"] = pd.concat(rejected, ignore_index=True) if rejected else empty_rejected()
    clipped = sum(
        int(t["clipped"].astype(bool).sum()) for t in tables.values() if "clipped" in t.columns
    )
    if clipped:
        summary["clipped_boxes"] = clipped
    found = sorted({str(v) for t in tables.values() for v in t["label"].unique()})
    labels = found if labels is None else list(labels)
    other = {
        lab: int(sum((t["label"].astype(str) == lab).sum() for t in tables.values()))
        for lab in found
        if lab not in labels
    }
    if other and not ignore_labels:
        what = ", ".join(f"{k} ({v})" for k, v in other.items())
        raise InputError(
            ", ".join(str(a) for a in (annotations, mosaic_annotations) if a is not None),
            f"annotations with labels the detector will not learn: {what}",
            field="label",
            expected=f"labels among {labels} (--labels to learn others, or --ignore-labels "
            "to set them aside)",
        )
    if other:
        summary["ignored_labels"] = other
    samples: list[Sample] = []
    summary["labels"] = labels
    if "images" in tables:
        src = sources["images"]
        table = tables["images"]
        files = src.files if src.files is not None else image_files(images)  # type: ignore[arg-type]
        split_of = splits if isinstance(splits, dict) else None
        if splits is not None and split_of is None:
            split_of = read_splits(splits)  # type: ignore[arg-type]
        if split_of is None:
            split_of = src.splits
        annotated = set(table.loc[table["label"].astype(str).isin(labels), "image_id"].astype(str))
        keys = sorted(files) if include_empty else sorted(annotated & set(files))
        counts = {"unannotated_left_out": 0 if include_empty else len(set(files) - annotated)}
        if split_of is not None:
            counts["test_left_out"] = sum(split_of.get(k) == "test" for k in keys)
            counts["not_in_splits"] = sum(k not in split_of for k in keys)
            keys = [k for k in keys if split_of.get(k) in ("train", "val")]
        s = image_samples(
            table,
            files,
            labels,
            keys=keys,
            image_size=image_size,
            source=str(annotations) if not isinstance(annotations, pd.DataFrame) else "images",
        )
        for sample in s:
            if split_of is not None:
                sample.meta["split"] = split_of[sample.key]
        samples += s
        summary["image_samples"] = len(s)
        summary["negatives"] = sum(len(x.boxes) == 0 for x in s)
        if split_of is not None:
            counts.update({f"{k}_images": sum(x.meta["split"] == k for x in s) for k in SPLITS[:2]})
        summary["images"] = counts
    if "mosaic" in tables:
        s, tile_counts = mosaic_samples(
            mosaic,  # type: ignore[arg-type]
            tables["mosaic"],
            labels,
            tile_size=tile_size,
            overlap_px=overlap_px,
            seed=seed,
        )
        samples += s
        summary["mosaic_tiles"] = tile_counts
    boxes = np.concatenate([s.boxes for s in samples]) if samples else np.zeros((0, 4))
    summary["boxes"] = len(boxes)
    if len(boxes):
        size = np.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
        summary["median_box_px"] = float(np.median(size))
    return samples, summary


def split_by_meta(samples: list[Sample]) -> tuple[list[Sample], list[Sample] | None]:
    """Training and validation samples as ``Sample.meta["split"]`` says (samples without a
    split train); None for validation when no sample names a split."""
    if not any("split" in s.meta for s in samples):
        return samples, None
    train = [s for s in samples if s.meta.get("split", "train") == "train"]
    val = [s for s in samples if s.meta.get("split") == "val"]
    return train, val
