"""Sizes of detected animals from their boxes (issue 31): each detection's box measured on
the seabed, in metres.

- **Mosaic detections**: the mosaic is orthographic, so a box's extents are its width and
  height in pixels times the ground sample distance of the GeoTIFF's affine transform
  (``hypot(a, d)`` along columns, ``hypot(b, e)`` along rows: a rotated transform included).
- **Raw-image detections**: the rays through the midpoints of the box's left and right (top
  and bottom) edges, undistorted through the camera model and rotated into W from the
  camera centre, meet the horizontal plane through the detection's hit on the mesh (the
  localise stage's ``x, y, z``); the extents are the distances between those points.  The
  horizontal plane, not the hit triangle's plane: a mesh's triangles (5 cm cells) are noisy
  and on a ledge's face nearly vertical, where the rays graze them and the extents blow up;
  an animal on a slope of angle s is measured short by up to ``cos s`` across the slope.
  For a camera looking straight down this is ``extent_px * range / focal`` (the pinhole
  rule, :func:`pinhole_extent_m`); off the axis and with distortion it is exact for a flat
  seabed.
- **Size from the extents**: ``sqrt(w**2 + h**2) / sqrt(1 + aspect**2)``, ``aspect`` the
  animal's width over its length seen from above.  The bounding box of an ellipse of
  semi-axes ``a >= b`` at any heading has ``w**2 + h**2 = 4 (a**2 + b**2)``, so this is its
  length ``2a`` whatever way the animal faces; for a round animal (``aspect`` 1, the
  default) it is the diameter (``sqrt((w**2 + h**2) / 2)``, the mean of ``w`` and ``h``
  when they agree).  The size is not sensitive to the aspect: from 0.25 to 0.4 it changes by
  less than 5 %.

What a box measures is the animal as the detector outlines it: for a lobster the body from
rostrum to tail (not the antennae, not the carapace alone), for an urchin the test with
its spines.  Columns added to the localised table: ``box_width_m``, ``box_height_m`` (the
extents) and ``size_m``; NaN where a detection has no box or no hit.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from reefcensus.errors import InputError

#: width / length of each label's animal seen from above; labels not listed are round (1).
#: 1/3 is the simulator's lobster (an ellipse three times as long as wide); set it from
#: your own animals
DEFAULT_ASPECT: dict[str, float] = {"lobster": 1 / 3}
SIZE_COLUMNS = ["box_width_m", "box_height_m", "size_m"]
BOX = ["xmin", "ymin", "xmax", "ymax"]


def size_from_extents(
    width_m: ArrayLike, height_m: ArrayLike, aspect: ArrayLike = 1.0
) -> NDArray[np.float64]:
    """An animal's length from its box's extents on the seabed (m): ``sqrt(w² + h²) /
    sqrt(1 + aspect²)`` (exact for an ellipse of that aspect at any heading).  (n,) m."""
    w, h = np.asarray(width_m, dtype=float), np.asarray(height_m, dtype=float)
    a = np.asarray(aspect, dtype=float)
    if np.any(~(a > 0) | (a > 1)):
        raise InputError(None, f"aspect {a}", field="size_aspect", expected="0 < aspect <= 1")
    return np.hypot(w, h) / np.sqrt(1 + a * a)


def pinhole_extent_m(extent_px: ArrayLike, range_m: ArrayLike, focal_px: float) -> NDArray:
    """The pinhole rule: a length of ``extent_px`` pixels, facing the camera at ``range_m``,
    is ``extent_px * range_m / focal_px`` metres (NaN where the range is missing)."""
    if not focal_px > 0:
        raise InputError(None, f"focal length {focal_px}", field="focal_px", expected="> 0 px")
    return np.asarray(extent_px, dtype=float) * np.asarray(range_m, dtype=float) / focal_px


def ground_sample_distance(transform, path=None) -> tuple[float, float]:
    """Metres per pixel along columns and rows of a GeoTIFF affine transform."""
    gx, gy = float(np.hypot(transform.a, transform.d)), float(np.hypot(transform.b, transform.e))
    if not (np.isfinite(gx) and np.isfinite(gy) and gx > 0 and gy > 0) or transform.is_identity:
        raise InputError(
            path,
            "the mosaic has no ground sample distance (no geotransform)",
            field="transform",
            expected="a georeferenced GeoTIFF whose pixels are metres on the ground",
        )
    return gx, gy


def _boxes(detections: pd.DataFrame) -> NDArray[np.float64]:
    if not set(BOX) <= set(detections.columns):
        return np.full((len(detections), 4), np.nan)
    return detections[BOX].to_numpy(dtype=float)


def mosaic_extents(detections: pd.DataFrame, transform, path=None) -> NDArray[np.float64]:
    """Extents (width, height) on the ground of mosaic boxes, shape (n, 2) m."""
    gx, gy = ground_sample_distance(transform, path)
    b = _boxes(detections)
    return np.column_stack([(b[:, 2] - b[:, 0]) * gx, (b[:, 3] - b[:, 1]) * gy])


def image_extents(
    detections: pd.DataFrame,
    hit_z: ArrayLike,
    images: pd.DataFrame,
    cameras,
    *,
    convention: str = "zyx-body",
) -> NDArray[np.float64]:
    """Extents (width, height) of raw-image boxes on the horizontal plane through each
    detection's hit (``hit_z``, (n,) m in W), shape (n, 2) m; NaN without a box, a pose or a
    hit, or where an edge's ray does not come down to the plane."""
    from reefcensus.localise.localise import image_rays

    b = _boxes(detections)
    z = np.asarray(hit_z, dtype=float)
    uc, vc = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
    edges = {
        "left": (b[:, 0], vc),
        "right": (b[:, 2], vc),
        "top": (uc, b[:, 1]),
        "bottom": (uc, b[:, 3]),
    }
    ok = np.isfinite(b).all(axis=1) & np.isfinite(z)
    points = {}
    sub = detections[ok]
    for name, (u, v) in edges.items():
        p = np.full((len(detections), 3), np.nan)
        if ok.any():
            o, d, _ = image_rays(
                sub.assign(u=u[ok], v=v[ok]), images, cameras, convention=convention
            )
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (z[ok] - o[:, 2]) / d[:, 2]
            q = o + t[:, None] * d
            q[~(t > 0)] = np.nan
            p[ok] = q
        points[name] = p
    width = np.linalg.norm(points["right"] - points["left"], axis=1)
    height = np.linalg.norm(points["bottom"] - points["top"], axis=1)
    return np.column_stack([width, height])


def add_sizes(
    localised: pd.DataFrame,
    detections: pd.DataFrame,
    survey,
    *,
    convention: str = "zyx-body",
    aspect: Mapping[str, float] | None = None,
) -> pd.DataFrame:
    """The localised table with ``box_width_m``, ``box_height_m`` and ``size_m`` (rows in
    the same order as ``detections``, matched by ``detection_id``).  ``aspect``: width /
    length per label (default :data:`DEFAULT_ASPECT`; other labels 1, round)."""
    from reefcensus.localise.localise import RAY_BATCH

    out = localised.copy()
    det = detections.set_index("detection_id").reindex(out["detection_id"]).reset_index()
    ext = np.full((len(out), 2), np.nan)
    source = det["source"].astype(str).to_numpy() if "source" in det else np.full(len(det), "image")
    hit = (out["status"] == "hit").to_numpy()
    mosaic = (source == "mosaic") & hit
    if mosaic.any():
        from reefcensus.formats.geotiff import open_raster

        with open_raster(survey.mosaic_path) as ds:
            ext[mosaic] = mosaic_extents(det[mosaic], ds.transform, survey.mosaic_path)
    image = np.flatnonzero((source != "mosaic") & hit)
    z = out["z"].to_numpy(float)
    for a in range(0, len(image), RAY_BATCH):  # in batches, as localise_images casts them
        rows = image[a : a + RAY_BATCH]
        ext[rows] = image_extents(
            det.iloc[rows], z[rows], survey.images, survey.cameras, convention=convention
        )
    ratios = {**DEFAULT_ASPECT, **dict(aspect or {})}
    for lab, r in ratios.items():
        if not 0 < float(r) <= 1:
            raise InputError(
                None, f"{r!r}", field=f"localise.size_aspect.{lab}", expected="0 < aspect <= 1"
            )
    labels = out["label"].astype(str) if "label" in out else pd.Series("", index=out.index)
    a = labels.map(lambda lab: ratios.get(lab, 1.0)).to_numpy(float)
    out["box_width_m"], out["box_height_m"] = ext[:, 0], ext[:, 1]
    out["size_m"] = size_from_extents(ext[:, 0], ext[:, 1], a)
    return out
