"""``reefcensus export RUN_DIR --format coco|viame|dwc -o OUT``: a finished run's
detections and individuals in formats other tools read.

- ``coco``: every survey image (with or without detections) and the mosaic, with sizes; the
  source's image, category and annotation ids kept where the detections came from a COCO
  file, the others numbered after them; categories from ``[export] categories`` first.
- ``viame``: detections that belong to an individual, the individual id as the track id and
  the image's index in the survey (0 for the first) as the frame; mosaic detections are
  frame ``len(images)`` (one past the last image).
- ``dwc``: a Darwin Core Archive (event core + occurrence extension, ``meta.xml``,
  ``eml.xml``) for OBIS and GBIF; needs a taxon for every label (``[export.taxa]``).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.errors import InputError

EXPORT_FORMATS = ("coco", "viame", "dwc")
#: file each format is written to inside a run folder by the pipeline's export stage
RUN_EXPORT_FILES = {"coco": "coco.json", "viame": "viame.csv", "dwc": "dwca.zip"}


@dataclass
class RunTables:
    """What an export reads from a run folder."""

    survey: Any
    detections: pd.DataFrame
    individuals: pd.DataFrame
    localised: pd.DataFrame
    record: dict


def load_run(run_dir: str | PathLike[str], survey: str | PathLike[str] | None = None) -> RunTables:
    """The survey (from ``run.json``, or ``survey``), detections, localised detections and
    individuals of a finished run."""
    from reefcensus.survey import load_survey

    run = Path(run_dir)
    rec_path = run / "run.json"
    record = json.loads(rec_path.read_text(encoding="utf-8")) if rec_path.exists() else {}
    if survey is None:
        if "survey" not in record:
            raise InputError(rec_path, "no finished run here", expected="a run folder (run.json)")
        survey = record["survey"]
    path = Path(survey)
    if not path.is_absolute() and not path.exists() and (run.parent / path).exists():
        path = run.parent / path
    tables = {}
    for name in ("detections", "individuals", "localised"):
        p = run / f"{name}.parquet"
        if not p.exists():
            raise InputError(p, "missing", expected=f"the run's {name}.parquet")
        tables[name] = pd.read_parquet(p)
    return RunTables(load_survey(path), record=record, **tables)


def individual_of_detection(individuals: pd.DataFrame) -> dict[int, int]:
    """``detection_id -> individual_id`` from the individuals' ``detection_ids``."""
    out: dict[int, int] = {}
    for iid, ids in zip(individuals["individual_id"], individuals["detection_ids"], strict=True):
        for d in np.asarray(ids).tolist():
            out[int(d)] = int(iid)
    return out


def survey_images(survey, detections: pd.DataFrame) -> pd.DataFrame:
    """Every survey image (``image_id, file_name, width, height``) in the survey's order,
    then the mosaic when detections were made on it."""
    im = survey.images
    rows = [
        {
            "image_id": str(r.image_id),
            "file_name": str(r.path),
            "width": survey.cameras[r.camera_id].width if r.camera_id in survey.cameras else None,
            "height": survey.cameras[r.camera_id].height if r.camera_id in survey.cameras else None,
        }
        for r in im[["image_id", "path", "camera_id"]].itertuples(index=False)
    ]
    mosaic_ids = detections.loc[detections["source"] == "mosaic", "image_id"].dropna().unique()
    if len(mosaic_ids) and survey.mosaic_path is not None:
        import rasterio

        with rasterio.open(survey.mosaic_path) as ds:
            size = (ds.width, ds.height)
        for m in mosaic_ids:
            rows.append(
                {
                    "image_id": str(m),
                    "file_name": Path(survey.mosaic_path).name,
                    "width": size[0],
                    "height": size[1],
                }
            )
    return pd.DataFrame(rows, columns=["image_id", "file_name", "width", "height"])


def _source_coco_images(t: RunTables) -> pd.DataFrame | None:
    """The images of the COCO file the run read its detections from, if it did."""
    from reefcensus.formats.coco import read_coco_images

    given = t.record.get("config", {}).get("detections", {}).get("path")
    if not given:
        return None
    path = Path(given)
    if not path.is_absolute() and t.survey.config_path is not None:
        path = Path(t.survey.config_path).parent / path
    if path.suffix.lower() != ".json" or not path.exists():
        return None
    try:
        images = read_coco_images(path)
    except (ValueError, KeyError, TypeError):
        return None
    return images.drop_duplicates("image_id") if len(images) else None


def survey_id(survey, first_time: float | None) -> str:
    """A stable id for a survey: its name as a slug and its first day (UTC)."""
    from reefcensus.report.darwin_core import iso

    slug = re.sub(r"[^a-z0-9]+", "-", survey.name.lower()).strip("-") or "survey"
    return f"{slug}-{iso(first_time)[:10]}" if first_time is not None else slug


def export_run(
    run_dir: str | PathLike[str],
    fmt: str,
    output: str | PathLike[str],
    *,
    survey: str | PathLike[str] | None = None,
    options: Any | None = None,
    tables: RunTables | None = None,
) -> dict:
    """Write one export of a finished run; returns a summary (format, path, rows).

    ``options`` is the pipeline's ``[export]`` section (:class:`ExportSection`): taxa,
    categories, dataset id, navigation accuracy.
    """
    from reefcensus.pipeline.config import ExportSection

    opts = options if options is not None else ExportSection()
    if fmt not in EXPORT_FORMATS:
        raise InputError(
            None, f"unknown export format {fmt!r}", expected=" | ".join(EXPORT_FORMATS)
        )
    t = tables if tables is not None else load_run(run_dir, survey)
    det = t.detections
    out = Path(output)
    if fmt == "coco":
        from reefcensus.formats.coco import write_coco

        images = survey_images(t.survey, det)
        source = _source_coco_images(t)
        if source is not None:  # the detections came from a COCO file: keep its image ids
            images["coco_id"] = images["image_id"].map(source.set_index("image_id")["coco_id"])
        write_coco(det, out, images=images, categories=dict(opts.categories))
        return {"format": fmt, "path": str(out), "images": len(images), "annotations": len(det)}
    if fmt == "viame":
        from reefcensus.formats.viame import write_viame_csv

        owner = individual_of_detection(t.individuals)
        images = survey_images(t.survey, det)
        frames = {str(i): k for k, i in enumerate(images["image_id"])}
        d = det.assign(
            individual_id=det["detection_id"].map(owner),
            image_file=det["image_id"].map(images.set_index("image_id")["file_name"]),
        )
        d = d[d["individual_id"].notna()]
        write_viame_csv(d, out, frames=frames)
        return {
            "format": fmt,
            "path": str(out),
            "rows": len(d),
            "tracks": int(d["individual_id"].nunique()),
            "detections_in_no_individual": int(len(det) - len(d)),
        }
    return _export_dwc(t, out, opts)


def _export_dwc(t: RunTables, out: Path, opts) -> dict:
    import shapely
    from shapely.geometry import MultiPoint

    from reefcensus.crs import world_to_lonlat
    from reefcensus.report.darwin_core import (
        coordinate_uncertainty,
        event_table,
        measurement_table,
        occurrence_table,
        taxon_table,
        write_darwin_core_archive,
    )

    s, ind = t.survey, t.individuals
    times = s.images["timestamp"].dropna() if len(s.images) else pd.Series(dtype=float)
    if len(times) == 0:
        times = pd.concat([ind["t_first"], ind["t_last"]]).dropna()
    if len(times) == 0:
        raise InputError(None, "no dates: the survey has no image times", field="eventDate")
    sid = opts.dataset_id or survey_id(s, float(times.min()))
    raster = s.mosaic_path or s.dem_path
    if raster is not None:
        from reefcensus.analyse.quadrats import valid_area

        area = valid_area(raster)
    else:
        area = MultiPoint(s.images[["x", "y"]].to_numpy(float)).convex_hull
    # the raster's valid area follows its pixels; 5 cm is finer than any navigation
    outline = area.simplify(0.05)
    lonlat = shapely.transform(
        outline, lambda x, y: world_to_lonlat(x, y, s.crs), interleaved=False
    )
    centre = lonlat.centroid
    depth = np.array([])  # of the seabed, from the DEM (the vehicle's depth is not it)
    if s.dem_path is not None:
        import rasterio

        with rasterio.open(s.dem_path) as ds:
            z = ds.read(1, masked=True).astype(float)
        depth = -np.ma.compressed(z)
        depth = depth[np.isfinite(depth)]
    events = event_table(
        survey_id=sid,
        t_first=float(times.min()),
        t_last=float(times.max()),
        footprint_wkt=shapely.to_wkt(lonlat, rounding_precision=7),
        centre_lonlat=(centre.x, centre.y),
        n_images=len(s.images),
        area_m2=float(area.area),
        protocol=opts.sampling_protocol,
        depth_range_m=(float(depth.min()), float(depth.max())) if len(depth) else None,
    )
    names = s.images.set_index(s.images["image_id"].astype(str))["path"].astype(str).to_dict()
    det = t.detections.set_index("detection_id")
    media = []
    for ids in ind["detection_ids"]:
        imgs = det["image_id"].reindex(np.asarray(ids)).dropna().astype(str)
        media.append(" | ".join(dict.fromkeys(names.get(i, i) for i in imgs)))
    occ = occurrence_table(
        ind.assign(associatedMedia=media),
        s.crs,
        survey_id=sid,
        taxa=taxon_table(opts.taxa),
        uncertainty_m=coordinate_uncertainty(
            ind, t.localised, navigation_accuracy_m=opts.navigation_accuracy_m
        ),
        verification=opts.verification,
    )
    aspect = t.record.get("config", {}).get("localise", {}).get("size_aspect")
    mof = measurement_table(ind, survey_id=sid, aspect=aspect)
    write_darwin_core_archive(
        out,
        events,
        occ,
        title=f"{s.name}: reef animals detected in images ({sid})",
        abstract=(
            f"Occurrences of {', '.join(sorted(set(occ['scientificName'])))} detected "
            f"automatically by reefcensus in {len(s.images)} images "
            f"({float(area.area):.1f} m2) of the survey {s.name}."
        ),
        creator=opts.creator,
        measurements=mof,
    )
    return {
        "format": "dwc",
        "path": str(out),
        "event_id": sid,
        "occurrences": len(occ),
        "events": len(events),
        "measurements": len(mof),
    }
