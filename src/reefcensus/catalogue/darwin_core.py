"""A Darwin Core Archive of a whole catalogue (for OBIS and GBIF): one event per survey in
the event core (site as ``locality``, ``year``, date range, footprint in WGS84, sampling
protocol and effort in images and area) and one occurrence per individual in the extension,
and, for the individuals with a size, one row each in the extended measurement-or-fact
extension, with :mod:`reefcensus.report.darwin_core` (the tables and the archive a single
run exports).

``eventID`` is ``<site>:<date>:<first 12 characters of the run's fingerprint>``: unique per
survey and the same for the same run however often it is added or exported;
``occurrenceID`` is ``<eventID>:individual:<id>``."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import shapely
from pyproj import CRS

from reefcensus.catalogue.backends import CatalogueError
from reefcensus.catalogue.store import Catalogue
from reefcensus.crs import WGS84, transformer

DEFAULT_PROTOCOL = (
    "image survey (AUV or diver rig); targets detected automatically by a CNN in the "
    "photomosaic (stationary) or raw images (mobile), localised and aggregated into "
    "individuals by reefcensus; densities in virtual quadrats"
)


def event_id(site: str, date: str | None, fingerprint: str) -> str:
    slug = re.sub(r"[^a-z0-9]+", "-", str(site).lower()).strip("-") or "site"
    return f"{slug}:{date or 'undated'}:{fingerprint[:12]}"


def export_darwin_core(
    catalogue: Catalogue,
    path: str | PathLike[str],
    *,
    taxa: Mapping[str, Any] | None = None,
    navigation_accuracy_m: float = 1.0,
    protocol: str | None = None,
    creator: str = "reefcensus",
    title: str | None = None,
) -> dict[str, Any]:
    """Write the catalogue as one Darwin Core Archive at ``path``.

    ``taxa`` (``label -> {scientificName, scientificNameID}``) adds to, and overrides, the
    ``[export.taxa]`` each run recorded in its config; every label needs one (OBIS needs a
    WoRMS name and LSID).  Returns ``{"path", "events", "occurrences", "measurements"}``."""
    from reefcensus.report.darwin_core import write_darwin_core_archive

    records = catalogue.survey_records()
    if not records:
        raise CatalogueError(f"catalogue {catalogue.url}: no surveys to export")
    individuals = catalogue.table("individuals")
    detections = catalogue.table("detections")
    to_wgs84 = transformer(catalogue.crs, WGS84)
    events, occurrences, measurements = [], [], []
    for rec in records:
        sid = rec["survey_id"]
        if rec["t_first"] is None or pd.isna(rec["t_first"]):
            raise CatalogueError(
                f"catalogue {catalogue.url}: survey {sid} has no image times, so no eventDate"
            )
        eid = event_id(rec["site"], rec["date"], rec["fingerprint"])
        events.append(_event(rec, eid, to_wgs84, protocol))
        ind = pd.DataFrame(individuals[individuals["survey_id"] == sid].drop(columns="geometry"))
        if ind.empty:
            continue
        det = detections[detections["survey_id"] == sid]
        occ, mof = _occurrences(rec, eid, ind, det, taxa, navigation_accuracy_m)
        occurrences.append(occ)
        measurements += [mof] if len(mof) else []
    ev_all = pd.concat(events, ignore_index=True)
    if not occurrences:
        raise CatalogueError(f"catalogue {catalogue.url}: no individuals to export")
    occ_all = pd.concat(occurrences, ignore_index=True)
    mof_all = pd.concat(measurements, ignore_index=True) if measurements else None
    sites = sorted({str(r["site"]) for r in records})
    years = sorted({int(r["year"]) for r in records})
    write_darwin_core_archive(
        path,
        ev_all,
        occ_all,
        title=title or f"reef animals detected in image surveys of {', '.join(sites)}",
        abstract=(
            f"Occurrences of {', '.join(sorted(set(occ_all['scientificName'])))} detected "
            f"automatically by reefcensus in {len(records)} surveys of {len(sites)} site(s) "
            f"({', '.join(sites)}) in {', '.join(map(str, years))}."
        ),
        creator=creator,
        measurements=mof_all,
        package_id=f"reefcensus-catalogue:{'+'.join(e.split(':')[2] for e in ev_all['eventID'])}"[
            :200
        ],
    )
    return {
        "path": str(Path(path)),
        "events": len(ev_all),
        "occurrences": len(occ_all),
        "measurements": 0 if mof_all is None else len(mof_all),
    }


def _event(rec: dict[str, Any], eid: str, to_wgs84, protocol: str | None) -> pd.DataFrame:
    """The event row of one survey (its record in the catalogue)."""
    from reefcensus.report.darwin_core import event_table

    outline = shapely.transform(
        rec["geometry"], lambda xy: np.column_stack(to_wgs84.transform(xy[:, 0], xy[:, 1]))
    )
    centre = outline.centroid
    depth = (rec["depth_min_m"], rec["depth_max_m"])
    ev = event_table(
        survey_id=eid,
        t_first=float(rec["t_first"]),
        t_last=float(rec["t_last"]),
        footprint_wkt=shapely.to_wkt(outline, rounding_precision=7),
        centre_lonlat=(centre.x, centre.y),
        n_images=int(rec["n_images"]),
        area_m2=float(rec["area_m2"]),
        protocol=protocol
        or rec["config"].get("export", {}).get("sampling_protocol")
        or DEFAULT_PROTOCOL,
        depth_range_m=None if depth[0] is None or pd.isna(depth[0]) else depth,
    )
    ev.insert(1, "locality", rec["site"])
    ev.insert(2, "year", int(rec["year"]))
    return ev


def _occurrences(
    rec: dict[str, Any],
    eid: str,
    ind: pd.DataFrame,
    det: pd.DataFrame,
    taxa: Mapping[str, Any] | None,
    navigation_accuracy_m: float,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The occurrences of one survey's individuals ``ind`` (its detections ``det``) and the
    eMoF rows of those with a size, as the run's own export writes them."""
    from reefcensus.report.darwin_core import (
        coordinate_uncertainty,
        measurement_table,
        occurrence_table,
        taxon_table,
    )

    export = rec["config"].get("export", {})
    table = taxon_table({**dict(export.get("taxa", {})), **dict(taxa or {})})
    ind = ind.assign(detection_ids=[json.loads(v) for v in ind["detection_ids"]])
    loc = pd.DataFrame(det[["detection_id", "x", "y"]]).dropna()
    occ = occurrence_table(
        ind,
        CRS.from_user_input(rec["crs"]),
        survey_id=eid,
        taxa=table,
        uncertainty_m=coordinate_uncertainty(ind, loc, navigation_accuracy_m=navigation_accuracy_m),
        verification=export.get("verification", "unverified"),
    )
    aspect = rec["config"].get("localise", {}).get("size_aspect")
    return occ, measurement_table(ind, survey_id=eid, aspect=aspect)
