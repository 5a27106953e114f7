"""Stage ``localise``: detections -> world coordinates, in units of whole images
(``chunk_size`` detections), each unit a Parquet part written as soon as it is done; serial or
on dask (``workers`` / ``scheduler``), same result.  Outputs ``localised.parquet`` and
``localised.gpkg``."""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from reefcensus.pipeline.stage import Context, Methods, Stage
from reefcensus.progress import progress
from reefcensus.report.writers import write_geopackage

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def run(ctx: Context) -> dict:
    from reefcensus.localise.parallel import chunks_by_image
    from reefcensus.localise.raycast import make_raycaster
    from reefcensus.localise.survey import localise

    survey, parts_dir, lc = ctx.survey, ctx.work, ctx.config.localise
    det = pd.read_parquet(ctx.out / "detections.parquet")
    units = chunks_by_image(det, lc.chunk_size)
    todo = [k for k in range(len(units)) if not (parts_dir / f"part-{k:05d}.parquet").exists()]
    if todo and (lc.workers or lc.scheduler):
        rows = np.concatenate([units[k] for k in todo])
        loc = localise(
            det.iloc[rows],
            survey,
            convention=lc.convention,
            size_aspect=lc.size_aspect,
            workers=lc.workers or None,
            scheduler=lc.scheduler,
        )
        by_id = loc.set_index("detection_id")
        for k in todo:
            ids = det["detection_id"].iloc[units[k]]
            ctx.write_parquet(by_id.loc[ids].reset_index(), parts_dir / f"part-{k:05d}.parquet")
    elif todo:
        rc = make_raycaster(survey.mesh) if survey.mesh_path is not None else None
        for k in progress(todo, description="localising", enabled=ctx.show_progress):
            loc = localise(
                det.iloc[units[k]],
                survey,
                convention=lc.convention,
                raycaster=rc,
                size_aspect=lc.size_aspect,
            )
            ctx.write_parquet(loc, parts_dir / f"part-{k:05d}.parquet")
            delay = os.environ.get("REEFCENSUS_UNIT_DELAY_S")  # lets tests interrupt a unit
            if delay:
                time.sleep(float(delay))
    loc = pd.concat(
        [pd.read_parquet(parts_dir / f"part-{k:05d}.parquet") for k in range(len(units))],
        ignore_index=True,
    )
    loc = loc.sort_values("detection_id", kind="stable").reset_index(drop=True)
    if loc["detection_id"].duplicated().any() or len(loc) != len(det):  # never mix units
        raise RuntimeError(f"localise: {len(loc)} rows from {len(det)} detections")
    ctx.write_parquet(loc, ctx.out / "localised.parquet")
    write_geopackage(loc, ctx.out / "localised.gpkg", "localised", survey.crs)
    counts = loc["status"].value_counts().to_dict()
    notes = []
    if survey.mesh_path is None and (det["source"] == "image").any():
        notes.append(
            "the survey has no mesh: detections in raw images were placed on a flat "
            "seafloor at the vehicle's altitude (less accurate over rough reef)"
        )
    return {
        "notes": notes,
        "rows_in": len(det),
        "rows_out": int(counts.get("hit", 0)),
        "rejected": int(len(loc) - counts.get("hit", 0)),
        "status": {k: int(v) for k, v in counts.items()},
        "units": len(units),
    }


def methods(ctx: ReportContext) -> list[tuple[str, str]]:
    status = ctx.record("localise").get("status", {})
    return [
        ("mosaic detections", "pixel centre to world through the mosaic's GeoTIFF transform"),
        (
            "raw-image detections",
            "ray from the camera (undistorted) to its first hit on the mesh"
            if ctx.survey.mesh_path
            else "ray from the camera onto a flat seafloor at the vehicle's altitude (no mesh)",
        ),
        ("attitude convention", ctx.config.localise.convention),
        (
            "sizes",
            "each box measured on the seabed (mosaic: pixels x the ground sample distance; raw "
            "images: edge rays on the horizontal plane through the hit), size = diagonal / "
            "sqrt(1 + aspect^2), aspect (width / length) "
            + (
                ", ".join(
                    f"{k} {v:.2f}" for k, v in sorted(ctx.config.localise.size_aspect.items())
                )
                or "none"
            )
            + ", other labels 1 (round)",
        ),
        ("status", ", ".join(f"{k} {v}" for k, v in sorted(status.items()))),
    ]


STAGE = Stage(
    name="localise",
    run=run,
    config=lambda cfg: cfg.localise.model_dump(mode="json"),
    upstream=("detections",),
    outputs={
        "localised.parquet": "detections in the world frame (x, y, z, status)",
        "localised.gpkg": "detections in the world frame, as points (QGIS)",
    },
    methods=Methods("Localisation", methods),
)
