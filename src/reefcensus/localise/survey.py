"""Localising a survey's detections (DESIGN.md section 4): mosaic rows through the GeoTIFF
and DEM, image rows by ray casting onto the mesh (or the flat-seafloor fallback), serially or
on dask (:mod:`reefcensus.localise.parallel`); and the attitude-convention check built on it.
The geometry itself is in :mod:`reefcensus.localise.localise`."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from reefcensus.errors import InputError
from reefcensus.localise.localise import localise_images, localise_mosaic, localised_frame
from reefcensus.localise.raycast import RayCaster, make_raycaster
from reefcensus.localise.sizes import add_sizes


def localise(
    detections: pd.DataFrame,
    survey,
    *,
    convention: str = "zyx-body",
    raycaster: RayCaster | None = None,
    flat_seafloor: bool | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    size_aspect: Mapping[str, float] | None = None,
) -> pd.DataFrame:
    """Localise a detections table against a :class:`~reefcensus.survey.Survey`: mosaic rows
    through the mosaic/DEM, image rows by ray casting (flat seafloor when there is no mesh),
    each with its box's size on the seabed (:mod:`reefcensus.localise.sizes`; ``size_aspect``:
    width / length per label).

    ``workers`` (a local dask cluster) or ``scheduler`` (a dask.distributed address) run the
    image rows in parallel; the result is the same as the serial run."""
    source = (
        detections["source"]
        if "source" in detections
        else pd.Series("image", index=detections.index)
    )
    parts = []
    mosaic = (source == "mosaic").to_numpy()
    if mosaic.any():
        if survey.mosaic_path is None:
            raise InputError(
                survey.config_path,
                "mosaic detections but the survey has no mosaic",
                field="survey.mosaic",
            )
        parts.append(localise_mosaic(detections[mosaic], survey.mosaic_path, survey.dem_path))
    if (~mosaic).any():
        flat = survey.mesh_path is None if flat_seafloor is None else flat_seafloor
        if workers is not None or scheduler is not None:
            from reefcensus.localise.parallel import localise_images_dask

            parts.append(
                localise_images_dask(
                    detections[~mosaic],
                    survey.images,
                    survey.cameras,
                    mesh_path=survey.mesh_path,
                    convention=convention,
                    flat_seafloor=flat,
                    workers=workers or 2,
                    scheduler=scheduler,
                )
            )
        else:
            if raycaster is None and not flat:
                raycaster = make_raycaster(survey.mesh)
            parts.append(
                localise_images(
                    detections[~mosaic],
                    survey.images,
                    survey.cameras,
                    raycaster=raycaster,
                    convention=convention,
                    flat_seafloor=flat,
                )
            )
    out = (
        (pd.concat(parts) if len(parts) > 1 else parts[0])
        if parts
        else localised_frame(detections, 0)
    )
    order = pd.Index(out["detection_id"]).get_indexer(detections["detection_id"])
    if not np.array_equal(order, np.arange(len(order))):
        out = out.iloc[order]
    out = add_sizes(
        out.reset_index(drop=True), detections, survey, convention=convention, aspect=size_aspect
    )
    return _image_times(out, survey.images)


def _image_times(out: pd.DataFrame, images: pd.DataFrame) -> pd.DataFrame:
    """Detections without a time take their image's time (a point CSV gives none; the
    exact and MHT aggregators need one)."""
    if "image_id" not in out or not len(images):
        return out
    if "timestamp" not in out:
        out["timestamp"] = np.nan
    first = images.drop_duplicates("image_id")
    pos = pd.Index(first["image_id"]).get_indexer(out["image_id"])
    timestamp = out["timestamp"].to_numpy(dtype=float, copy=True)
    missing = np.isnan(timestamp) & (pos >= 0)
    timestamp[missing] = first["timestamp"].to_numpy(float)[pos[missing]]
    out["timestamp"] = timestamp
    return out


def repeat_view_spread(localised: pd.DataFrame, group: str) -> pd.DataFrame:
    """Per target: number of localised views, centroid, and the reprojection error of the
    individual = mean distance of its localised repeat detections to their centroid (m)."""
    hit = localised[localised["status"] == "hit"]
    rows = []
    for key, g in hit.groupby(group, sort=True):
        p = g[["x", "y", "z"]].to_numpy(float)
        c = p.mean(axis=0)
        rows.append(
            {
                group: key,
                "n_views": len(g),
                "x": c[0],
                "y": c[1],
                "z": c[2],
                "spread_m": float(np.linalg.norm(p - c, axis=1).mean()),
            }
        )
    return pd.DataFrame(rows, columns=[group, "n_views", "x", "y", "z", "spread_m"])


def compare_conventions(
    detections: pd.DataFrame,
    survey,
    *,
    group: str,
    conventions: list[str] | None = None,
    raycaster: RayCaster | None = None,
) -> pd.DataFrame:
    """Localise repeat views of the same targets (``group`` names the target) under each
    attitude convention; report the mean multi-view spread (m), best first."""
    from reefcensus.localise.attitude import CONVENTIONS

    if group not in detections:
        raise InputError(
            None,
            f"detections lack the target column {group!r}",
            expected="a column naming which detections are the same target",
        )
    names = conventions or list(CONVENTIONS)
    flat = survey.mesh_path is None
    if raycaster is None and not flat:
        raycaster = make_raycaster(survey.mesh)
    rows = []
    for name in names:
        loc = localise(detections, survey, convention=name, raycaster=raycaster)
        loc[group] = detections[group].to_numpy()
        spread = repeat_view_spread(loc, group)
        multi = spread[spread["n_views"] > 1]
        rows.append(
            {
                "convention": name,
                "targets": len(multi),
                "hits": int((loc["status"] == "hit").sum()),
                "mean_spread_m": float(multi["spread_m"].mean()) if len(multi) else np.nan,
            }
        )
    return pd.DataFrame(rows).sort_values("mean_spread_m", na_position="last", ignore_index=True)
