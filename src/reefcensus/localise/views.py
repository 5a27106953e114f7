"""Reprojection of world points into every image that sees them.

For each point: candidate images from a KD-tree over camera centres (within
``max_range_m``), projection into each candidate (in front, inside the image), then an
occlusion test: a ray from the camera centre towards the point must first hit the mesh
within ``tolerance_m`` of the point.  This gives the thesis's checks: repeat views of one
target (Fig. 4.10) and the number of views per point (Table 4.2).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from reefcensus.localise.attitude import camera_poses
from reefcensus.localise.camera import project
from reefcensus.localise.raycast import RayCaster

VIEW_COLUMNS = ["point_id", "image_id", "camera_id", "u", "v", "distance_m"]


def default_max_range(images: pd.DataFrame, cameras) -> float:
    """A search radius that holds every camera's footprint: the largest slant range to the
    image corners at the highest altitude (10 m when altitude is unknown)."""
    alt = images["altitude"].to_numpy(float) if "altitude" in images else np.array([])
    alt = alt[np.isfinite(alt)]
    height = float(alt.max()) if alt.size else 10.0
    worst = 1.0
    for cam in cameras.values():
        half_w = max(cam.cx + 0.5, cam.width - 0.5 - cam.cx) / cam.fx
        half_h = max(cam.cy + 0.5, cam.height - 0.5 - cam.cy) / cam.fy
        worst = max(worst, float(np.sqrt(1 + half_w**2 + half_h**2)))
    return 1.5 * height * worst


def views_of_points(
    points: ArrayLike,
    images: pd.DataFrame,
    cameras,
    *,
    raycaster: RayCaster | None = None,
    convention: str = "zyx-body",
    max_range_m: float | None = None,
    tolerance_m: float = 0.02,
) -> pd.DataFrame:
    """Every (point, image) pair where the image sees the point; :data:`VIEW_COLUMNS`.

    Parameters
    ----------
    points : (m, 3) float, world coordinates
    raycaster : RayCaster, optional
        The mesh for the occlusion test; without it no occlusion is tested.
    tolerance_m : float
        How far before the point the first mesh hit may be and still count as the point.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    if len(images) == 0 or len(pts) == 0:
        return pd.DataFrame(columns=VIEW_COLUMNS)
    R, centres = camera_poses(images, cameras, convention)
    radius = max_range_m if max_range_m is not None else default_max_range(images, cameras)
    tree = cKDTree(centres)
    candidates = tree.query_ball_point(pts, r=radius)
    pid = np.concatenate([np.full(len(c), i) for i, c in enumerate(candidates)]).astype(int)
    iid = np.concatenate([np.asarray(c, dtype=int) for c in candidates]).astype(int)
    if pid.size == 0:
        return pd.DataFrame(columns=VIEW_COLUMNS)
    uv = np.full((pid.size, 2), np.nan)
    seen = np.zeros(pid.size, dtype=bool)
    cam_ids = images["camera_id"].to_numpy()
    for k in np.unique(iid):  # project each image's candidate points at once
        sel = np.flatnonzero(iid == k)
        cam = cameras[cam_ids[k]]
        uv_k, _, ok = project(cam, R[k], centres[k], pts[pid[sel]])
        uv[sel], seen[sel] = uv_k, ok
    pid, iid, uv = pid[seen], iid[seen], uv[seen]
    dist = np.linalg.norm(pts[pid] - centres[iid], axis=1)
    if raycaster is not None and pid.size:
        hits = raycaster.first_hit(centres[iid], pts[pid] - centres[iid])
        visible = ~hits.hit | (hits.t >= dist - tolerance_m)
        pid, iid, uv, dist = pid[visible], iid[visible], uv[visible], dist[visible]
    out = pd.DataFrame(
        {
            "point_id": pid,
            "image_id": images["image_id"].to_numpy()[iid],
            "camera_id": cam_ids[iid],
            "u": uv[:, 0],
            "v": uv[:, 1],
            "distance_m": dist,
        }
    )
    return out.sort_values(["point_id", "image_id"], ignore_index=True)


def view_counts(views: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Thesis Table 4.2 style counts: views per point and points per image."""
    per_point = views.groupby("point_id").size().rename("n_views").reset_index()
    per_image = views.groupby("image_id").size().rename("n_points").reset_index()
    return {"per_point": per_point, "per_image": per_image}


def pixel_reprojection_errors(
    detections: pd.DataFrame,
    localised: pd.DataFrame,
    images: pd.DataFrame,
    cameras,
    *,
    group: str,
    convention: str = "zyx-body",
) -> pd.DataFrame:
    """Reproject each target's centroid (mean of its localised hits) into every image where
    it was detected; the pixel distance to the detection is the reprojection error.

    Returns one row per detection: ``detection_id, group, image_id, u, v, u_proj, v_proj,
    error_px`` (NaN where the target has no hit or the image no pose)."""
    loc = localised.set_index("detection_id")
    hits = loc[loc["status"] == "hit"]
    g = detections.set_index("detection_id")[group]
    centroids = hits[["x", "y", "z"]].groupby(g.reindex(hits.index)).mean()
    R, centres = camera_poses(images, cameras, convention)
    index = pd.Index(images["image_id"])
    out = detections[["detection_id", group, "image_id", "u", "v"]].copy()
    out["u_proj"] = np.nan
    out["v_proj"] = np.nan
    pos = index.get_indexer(out["image_id"])
    for k in np.unique(pos[pos >= 0]):
        rows = np.flatnonzero(pos == k)
        keys = out[group].to_numpy()[rows]
        have = np.isin(keys, centroids.index)
        if not have.any():
            continue
        cam = cameras[images["camera_id"].iloc[k]]
        uv, _, _ = project(cam, R[k], centres[k], centroids.loc[keys[have]].to_numpy())
        out.iloc[rows[have], out.columns.get_loc("u_proj")] = uv[:, 0]
        out.iloc[rows[have], out.columns.get_loc("v_proj")] = uv[:, 1]
    out["error_px"] = np.hypot(out["u"] - out["u_proj"], out["v"] - out["v_proj"])
    return out


def detected_views(views: pd.DataFrame, detections: pd.DataFrame, *, max_px: float) -> pd.DataFrame:
    """Which views of stationary targets the detector found: a view (``point_id, image_id,
    u, v``) is detected when a detection in that image (``image_id, u, v``) lies within
    ``max_px`` pixels, each detection matched to at most one view and each view to at most
    one detection (nearest pairs first).  Returns ``point_id, views, detected`` per target."""
    v = views[["point_id", "image_id", "u", "v"]].reset_index(drop=True)
    v["view"] = np.arange(len(v))
    d = detections[["image_id", "u", "v"]].reset_index(drop=True)
    d["det"] = np.arange(len(d))
    v["image_id"] = v["image_id"].astype(str)
    d["image_id"] = d["image_id"].astype(str)
    pairs = v.merge(d, on="image_id", suffixes=("", "_det"))
    dist = np.hypot(pairs["u"] - pairs["u_det"], pairs["v"] - pairs["v_det"]).to_numpy()
    close = dist <= max_px
    pairs, dist = pairs[close], dist[close]
    found = np.zeros(len(v), dtype=bool)
    used = np.zeros(len(d), dtype=bool)
    order = np.lexsort((pairs["det"].to_numpy(), pairs["view"].to_numpy(), dist))
    for i, j in zip(pairs["view"].to_numpy()[order], pairs["det"].to_numpy()[order], strict=True):
        if not found[i] and not used[j]:
            found[i] = used[j] = True
    out = (
        pd.DataFrame({"point_id": v["point_id"].to_numpy(), "detected": found})
        .groupby("point_id", sort=True)["detected"]
        .agg(["size", "sum"])
        .rename(columns={"size": "views", "sum": "detected"})
        .reset_index()
    )
    out["detected"] = out["detected"].astype(int)
    return out


def stationary_view_counts(
    points: ArrayLike,
    detections: pd.DataFrame,
    images: pd.DataFrame,
    cameras,
    *,
    raycaster: RayCaster | None = None,
    convention: str = "zyx-body",
    max_px: float = 20.0,
    edge_px: float | None = None,
) -> pd.DataFrame:
    """For each stationary target (``points`` (m, 3), world): the raw images that saw it
    (:func:`views_of_points`, occlusion tested on the mesh when ``raycaster`` is given) and
    how many of them detected it (:func:`detected_views`: a detection of the target's label
    in that image within ``max_px``).  Views within ``edge_px`` (default ``max_px``) of the
    image border are left out: a target cut by the border is not a fair trial.  Returns
    ``point_id, views, detected`` (targets no image saw are left out)."""
    views = views_of_points(points, images, cameras, raycaster=raycaster, convention=convention)
    edge = max_px if edge_px is None else edge_px
    if len(views):
        w = np.array([cameras[c].width for c in views["camera_id"]], dtype=float)
        h = np.array([cameras[c].height for c in views["camera_id"]], dtype=float)
        u, v = views["u"].to_numpy(float), views["v"].to_numpy(float)
        inner = (
            (u >= edge - 0.5) & (v >= edge - 0.5) & (u <= w - 0.5 - edge) & (v <= h - 0.5 - edge)
        )
        views = views[inner]
    return detected_views(views, detections, max_px=max_px)
