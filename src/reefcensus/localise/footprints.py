"""Image footprints on the seafloor: where each image could have seen an animal.

The bayes aggregation (:mod:`reefcensus.aggregate.bayes`) needs, for every image, the ground
it covered, to know which images *should* have seen an individual and did not.  The border of
each image (``points_per_edge`` pixels along each edge, corners included) is cast onto the
mesh (or the flat seafloor) like a detection; the footprint is the axis-aligned bounding box
of the hits in the world frame.  An image with a heading between the axes gets a box larger
than its true footprint (up to 2x at 45°): the miss model then errs towards "could have seen
it", which lowers the learnt P_D a little.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

FOOTPRINT_COLUMNS = ["image_id", "timestamp", "xmin", "ymin", "xmax", "ymax", "border_hits"]


def image_footprints(
    survey,
    *,
    raycaster=None,
    convention: str = "zyx-body",
    points_per_edge: int = 4,
    min_hits: int = 3,
) -> pd.DataFrame:
    """One row per image whose border reaches the seafloor in at least ``min_hits`` of its
    ``4 * points_per_edge`` border rays: ``image_id, timestamp, xmin, ymin, xmax, ymax,
    border_hits`` (world frame, metres)."""
    from reefcensus.localise.localise import localise_images
    from reefcensus.localise.raycast import make_raycaster

    images = survey.images
    if len(images) == 0:
        return pd.DataFrame(columns=FOOTPRINT_COLUMNS)
    rows = []
    for cam_id, imgs in images.groupby("camera_id", sort=False):
        cam = survey.cameras[cam_id]
        s = np.linspace(0.0, 1.0, points_per_edge, endpoint=False)
        w, h = cam.width - 1.0, cam.height - 1.0
        border = np.concatenate(
            [
                np.column_stack([s * w, np.zeros_like(s)]),
                np.column_stack([np.full_like(s, w), s * h]),
                np.column_stack([w - s * w, np.full_like(s, h)]),
                np.column_stack([np.zeros_like(s), h - s * h]),
            ]
        )
        k = len(border)
        ids = imgs["image_id"].to_numpy()
        rows.append(
            pd.DataFrame(
                {
                    "image_id": np.repeat(ids, k),
                    "u": np.tile(border[:, 0], len(ids)),
                    "v": np.tile(border[:, 1], len(ids)),
                }
            )
        )
    pts = pd.concat(rows, ignore_index=True)
    pts["detection_id"] = np.arange(len(pts))
    flat = survey.mesh_path is None
    if raycaster is None and not flat:
        raycaster = make_raycaster(survey.mesh)
    hits = localise_images(
        pts, images, survey.cameras, raycaster=raycaster, convention=convention, flat_seafloor=flat
    )
    hits = hits[hits["status"] == "hit"]
    g = hits.groupby("image_id")
    box = g.agg(
        xmin=("x", "min"),
        ymin=("y", "min"),
        xmax=("x", "max"),
        ymax=("y", "max"),
        border_hits=("x", "size"),
    ).reset_index()
    box = box[box["border_hits"] >= min_hits]
    out = box.merge(images[["image_id", "timestamp"]], on="image_id", how="left")
    return out[FOOTPRINT_COLUMNS].sort_values("timestamp", kind="stable").reset_index(drop=True)
