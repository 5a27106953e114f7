"""Darwin Core for OBIS and GBIF: a label -> taxon table, occurrence and event tables, and a
Darwin Core Archive (``meta.xml`` + ``eml.xml`` + tab-separated tables in one zip).

The archive has an **event core** (one event per survey: date range, footprint as WKT in
WGS84, sampling protocol, effort in images and area), an **occurrence extension** (one row
per individual, linked by ``eventID``) and, where individuals have sizes, an **extended
measurement-or-fact extension** (OBIS's eMoF: one row per sized individual, linked by
``eventID`` and ``occurrenceID``: its size in metres, how it was measured, its interval).
``occurrenceID`` is ``<survey id>:individual:<id>``:
unique across surveys as long as survey ids are, and the same for a re-run of the same survey.
"""

from __future__ import annotations

import os
import re
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from os import PathLike
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np
import pandas as pd
from pyproj import CRS

from reefcensus.crs import world_to_lonlat
from reefcensus.errors import InputError

DWC = "http://rs.tdwg.org/dwc/terms/"
#: OBIS's required occurrence terms (OBIS manual, "Darwin Core" chapter)
OBIS_REQUIRED = (
    "occurrenceID",
    "eventDate",
    "decimalLatitude",
    "decimalLongitude",
    "scientificName",
    "scientificNameID",
    "occurrenceStatus",
    "basisOfRecord",
)
WORMS_LSID = re.compile(r"^urn:lsid:marinespecies\.org:taxname:\d+$")

OCCURRENCE_COLUMNS = [
    "occurrenceID",
    "eventID",
    "basisOfRecord",
    "occurrenceStatus",
    "scientificName",
    "scientificNameID",
    "vernacularName",
    "organismID",
    "eventDate",
    "decimalLatitude",
    "decimalLongitude",
    "geodeticDatum",
    "coordinateUncertaintyInMeters",
    "minimumDepthInMeters",
    "maximumDepthInMeters",
    "individualCount",
    "associatedMedia",
    "identificationVerificationStatus",
    "identificationRemarks",
]
MEASUREMENT_COLUMNS = [
    "eventID",
    "occurrenceID",
    "measurementID",
    "measurementType",
    "measurementValue",
    "measurementUnit",
    "measurementUnitID",
    "measurementMethod",
    "measurementRemarks",
]
#: OBIS's extended measurement-or-fact row type (an event core's measurements of occurrences)
EMOF = "http://rs.iobis.org/obis/terms/ExtendedMeasurementOrFact"
#: metres in the NERC vocabulary of units (P06) that OBIS asks for
METRE_ID = "http://vocab.nerc.ac.uk/collection/P06/current/ULAA/"
EVENT_COLUMNS = [
    "eventID",
    "eventDate",
    "samplingProtocol",
    "sampleSizeValue",
    "sampleSizeUnit",
    "samplingEffort",
    "footprintWKT",
    "footprintSRS",
    "decimalLatitude",
    "decimalLongitude",
    "geodeticDatum",
    "minimumDepthInMeters",
    "maximumDepthInMeters",
]


@dataclass(frozen=True, kw_only=True)
class Taxon:
    """What a detector label is, for OBIS: a WoRMS name and its LSID."""

    scientificName: str
    scientificNameID: str

    def __post_init__(self) -> None:
        if not WORMS_LSID.match(self.scientificNameID):
            raise ValueError(
                f"scientificNameID {self.scientificNameID!r} is not a WoRMS LSID "
                "(urn:lsid:marinespecies.org:taxname:<AphiaID>)"
            )


def taxon_table(taxa: Mapping[str, Taxon | Mapping[str, str]]) -> dict[str, Taxon]:
    """``label -> Taxon`` from a config mapping: ``{label: {scientificName, scientificNameID}}``."""
    out = {}
    for label, t in taxa.items():
        try:
            out[str(label)] = t if isinstance(t, Taxon) else Taxon(**dict(t))
        except (TypeError, ValueError) as exc:
            raise InputError(None, str(exc), field=f"export.taxa.{label}") from None
    return out


def iso(t: float) -> str:
    return datetime.fromtimestamp(float(t), tz=UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _join(v) -> str:
    if isinstance(v, list | tuple | np.ndarray):
        return " | ".join(map(str, v))
    return "" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v)


def occurrence_table(
    individuals: pd.DataFrame,
    crs: CRS,
    *,
    survey_id: str,
    taxa: Mapping[str, Taxon] | None = None,
    uncertainty_m: pd.Series | np.ndarray | float | None = None,
    verification: str = "unverified",
    strict: bool = True,
) -> pd.DataFrame:
    """One Darwin Core occurrence per individual.

    Parameters
    ----------
    individuals : DataFrame
        ``individual_id, label, x, y`` (+ ``z``, ``t_first``, ``n_detections``,
        ``associatedMedia`` or ``image_ids``, ``method``), in ``crs``.
    survey_id : str
        Globally unique id of the survey: ``occurrenceID`` is ``<survey_id>:individual:<id>``
        and ``eventID`` is ``survey_id``.
    taxa : mapping, optional
        ``label -> Taxon``.  With ``strict``, a label without a taxon is an error (OBIS needs
        a scientific name and its WoRMS LSID); without, the label is the name.
    uncertainty_m : (n,) float or float, optional
        ``coordinateUncertaintyInMeters`` per individual (see :func:`coordinate_uncertainty`).
    """
    need = ["individual_id", "label", "x", "y"]
    missing = [c for c in need if c not in individuals]
    if missing:
        raise InputError(None, f"Darwin Core: individuals lack {missing}", expected=str(need))
    ind = individuals.reset_index(drop=True)
    labels = ind["label"].astype(str)
    taxa = dict(taxa or {})
    unknown = sorted(set(labels) - set(taxa))
    if strict and unknown:
        raise InputError(
            None,
            f"no taxon for label(s) {unknown}",
            field="export.taxa",
            expected="a scientificName and a WoRMS scientificNameID per label",
        )
    lon, lat = world_to_lonlat(ind["x"], ind["y"], crs)
    depth = -ind["z"].to_numpy(float) if "z" in ind else np.full(len(ind), np.nan)
    when = ind.get("t_first", ind.get("timestamp"))
    dates = [iso(t) if pd.notna(t) else "" for t in when] if when is not None else ""
    media = ind.get("associatedMedia", ind.get("image_ids"))
    media = media.map(_join) if isinstance(media, pd.Series) else ""
    unc = (
        np.full(len(ind), np.nan)
        if uncertainty_m is None
        else np.broadcast_to(np.asarray(uncertainty_m, float), (len(ind),))
    )
    remarks = [
        f"detected by reefcensus ({m}); {int(n)} detection(s)"
        for m, n in zip(
            ind.get("method", pd.Series("automated", index=ind.index)),
            ind.get("n_detections", pd.Series(1, index=ind.index)),
            strict=True,
        )
    ]
    return pd.DataFrame(
        {
            "occurrenceID": [f"{survey_id}:individual:{int(i)}" for i in ind["individual_id"]],
            "eventID": survey_id,
            "basisOfRecord": "MachineObservation",
            "occurrenceStatus": "present",
            "scientificName": [taxa[lab].scientificName if lab in taxa else lab for lab in labels],
            "scientificNameID": [
                taxa[lab].scientificNameID if lab in taxa else "" for lab in labels
            ],
            "vernacularName": labels,
            "organismID": [f"{survey_id}:individual:{int(i)}" for i in ind["individual_id"]],
            "eventDate": dates,
            "decimalLatitude": np.round(lat, 8),
            "decimalLongitude": np.round(lon, 8),
            "geodeticDatum": "EPSG:4326",
            "coordinateUncertaintyInMeters": np.round(unc, 3),
            "minimumDepthInMeters": np.round(depth, 3),
            "maximumDepthInMeters": np.round(depth, 3),
            "individualCount": 1,
            "associatedMedia": media,
            "identificationVerificationStatus": verification,
            "identificationRemarks": remarks,
        },
        columns=OCCURRENCE_COLUMNS,
    )


def coordinate_uncertainty(
    individuals: pd.DataFrame,
    localised: pd.DataFrame,
    *,
    navigation_accuracy_m: float,
) -> np.ndarray:
    """``coordinateUncertaintyInMeters`` per individual: the largest horizontal distance
    from the individual's position to one of its localised detections (the spread of its
    detections), combined in quadrature with the navigation's stated accuracy (so a single
    detection is as uncertain as the navigation).  (n,) metres."""
    xy = localised.set_index("detection_id")[["x", "y"]]
    out = np.empty(len(individuals))
    for k, r in enumerate(individuals.itertuples(index=False)):
        ids = [i for i in np.asarray(r.detection_ids).tolist() if i in xy.index]
        d = xy.loc[ids].to_numpy(float) - np.array([r.x, r.y]) if ids else np.zeros((0, 2))
        spread = float(np.hypot(d[:, 0], d[:, 1]).max()) if len(d) else 0.0
        out[k] = np.hypot(spread, navigation_accuracy_m)
    return out


def event_table(
    *,
    survey_id: str,
    t_first: float,
    t_last: float,
    footprint_wkt: str,
    centre_lonlat: tuple[float, float],
    n_images: int,
    area_m2: float,
    protocol: str,
    depth_range_m: tuple[float, float] | None = None,
) -> pd.DataFrame:
    """The event core: one row for the survey (dates as an ISO 8601 interval)."""
    lo, hi = depth_range_m if depth_range_m is not None else (np.nan, np.nan)
    return pd.DataFrame(
        [
            {
                "eventID": survey_id,
                "eventDate": f"{iso(t_first)}/{iso(t_last)}",
                "samplingProtocol": protocol,
                "sampleSizeValue": round(float(area_m2), 2),
                "sampleSizeUnit": "square metre",
                "samplingEffort": f"{n_images} images; {area_m2:.2f} m2 mapped",
                "footprintWKT": footprint_wkt,
                "footprintSRS": "EPSG:4326",
                "decimalLatitude": round(centre_lonlat[1], 8),
                "decimalLongitude": round(centre_lonlat[0], 8),
                "geodeticDatum": "EPSG:4326",
                "minimumDepthInMeters": round(float(lo), 3),
                "maximumDepthInMeters": round(float(hi), 3),
            }
        ],
        columns=EVENT_COLUMNS,
    )


def measurement_table(
    individuals: pd.DataFrame, *, survey_id: str, aspect: Mapping[str, float] | None = None
) -> pd.DataFrame:
    """One eMoF row per individual with a size (``size_m``, ``size_lo_m``, ``size_hi_m``,
    ``size_coverage``, ``n_sized``; :mod:`reefcensus.aggregate.sizes`): its ``body length``
    (labels with an ``aspect`` below 1) or ``diameter`` (round ones) in metres."""
    if "size_m" not in individuals:
        return pd.DataFrame(columns=MEASUREMENT_COLUMNS)
    ind = individuals[np.isfinite(individuals["size_m"].to_numpy(float))]
    ratios = dict(aspect or {})
    rows = []
    for r in ind.itertuples(index=False):
        a = float(ratios.get(str(r.label), 1.0))
        n = int(getattr(r, "n_sized", 1))
        lo, hi = float(getattr(r, "size_lo_m", np.nan)), float(getattr(r, "size_hi_m", np.nan))
        cov = float(getattr(r, "size_coverage", np.nan))
        remark = (
            f"{100 * cov:.0f} % interval {lo:.4f}-{hi:.4f} m (order statistics of {n} detections)"
            if np.isfinite(lo)
            else "one detection: no interval"
        )
        occ = f"{survey_id}:individual:{int(r.individual_id)}"
        rows.append(
            {
                "eventID": survey_id,
                "occurrenceID": occ,
                "measurementID": f"{occ}:size",
                "measurementType": "body length" if a < 1 else "diameter",
                "measurementValue": round(float(r.size_m), 4),
                "measurementUnit": "m",
                "measurementUnitID": METRE_ID,
                "measurementMethod": (
                    f"reefcensus: median over {n} detection box(es) measured on the seabed, "
                    f"size = box diagonal / sqrt(1 + aspect^2), aspect (width / length) {a:.2f}; "
                    "a box spans the whole animal as the detector outlines it"
                ),
                "measurementRemarks": remark,
            }
        )
    return pd.DataFrame(rows, columns=MEASUREMENT_COLUMNS)


def _meta_xml(core: list[str], extension: list[str], measurements: list[str] | None = None) -> str:
    def fields(cols: list[str]) -> str:
        return "\n".join(f'    <field index="{i}" term="{DWC}{c}"/>' for i, c in enumerate(cols))

    attrs = (
        'encoding="UTF-8" fieldsTerminatedBy="\\t" linesTerminatedBy="\\n" '
        'fieldsEnclosedBy="" ignoreHeaderLines="1"'
    )
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<archive xmlns="http://rs.tdwg.org/dwc/text/" metadata="eml.xml">
  <core {attrs} rowType="{DWC}Event">
    <files><location>event.txt</location></files>
    <id index="0"/>
{fields(core)}
  </core>
  <extension {attrs} rowType="{DWC}Occurrence">
    <files><location>occurrence.txt</location></files>
    <coreid index="{extension.index("eventID")}"/>
{fields(extension)}
  </extension>
{_emof_xml(attrs, measurements, fields) if measurements else ""}</archive>
"""


def _emof_xml(attrs: str, cols: list[str], fields) -> str:
    return f"""  <extension {attrs} rowType="{EMOF}">
    <files><location>extendedmeasurementorfact.txt</location></files>
    <coreid index="{cols.index("eventID")}"/>
{fields(cols)}
  </extension>
"""


#: the earliest time a zip entry can carry (the format's epoch)
_ZIP_EPOCH = datetime(1980, 1, 1, tzinfo=UTC)


def _source_date() -> datetime | None:
    """``SOURCE_DATE_EPOCH`` (the reproducible-builds convention) as a time, if set."""
    text = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if not text:
        return None
    if not text.isdigit():
        raise InputError(
            None, f"{text[:40]!r}", field="SOURCE_DATE_EPOCH", expected="seconds since 1970"
        )
    return datetime.fromtimestamp(int(text), tz=UTC)


def _eml_xml(survey_id: str, title: str, abstract: str, creator: str) -> str:
    today = (_source_date() or datetime.now(tz=UTC)).strftime("%Y-%m-%d")
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<eml:eml xmlns:eml="eml://ecoinformatics.org/eml-2.1.1"
         xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
         xsi:schemaLocation="eml://ecoinformatics.org/eml-2.1.1 http://rs.gbif.org/schema/eml-gbif-profile/1.1/eml.xsd"
         packageId={quoteattr(survey_id)} system="reefcensus" scope="system" xml:lang="en">
  <dataset>
    <title>{escape(title)}</title>
    <creator><organizationName>{escape(creator)}</organizationName></creator>
    <pubDate>{today}</pubDate>
    <language>en</language>
    <abstract><para>{escape(abstract)}</para></abstract>
    <contact><organizationName>{escape(creator)}</organizationName></contact>
  </dataset>
</eml:eml>
"""


def _tsv(df: pd.DataFrame) -> str:
    clean = df.astype(object).where(df.notna(), "")
    for c in clean.columns:  # a tab or newline in a value would break the table
        clean[c] = clean[c].map(lambda v: re.sub(r"[\t\r\n]+", " ", str(v)))
    return clean.to_csv(sep="\t", index=False, lineterminator="\n")


def write_darwin_core_archive(
    path: str | PathLike[str],
    events: pd.DataFrame,
    occurrences: pd.DataFrame,
    *,
    title: str,
    abstract: str,
    creator: str = "reefcensus",
    package_id: str | None = None,
    measurements: pd.DataFrame | None = None,
) -> Path:
    """A Darwin Core Archive (zip): ``meta.xml``, ``eml.xml``, ``event.txt`` (core),
    ``occurrence.txt`` (extension, linked by ``eventID``) and, with ``measurements``
    (:func:`measurement_table`, rows), ``extendedmeasurementorfact.txt``; tab-separated
    UTF-8.  The EML's ``packageId`` is ``package_id`` (default: the first event's id, for
    one survey)."""
    from reefcensus.fileio import atomic_path

    survey_id = package_id or str(events["eventID"].iloc[0])
    emof = measurements is not None and len(measurements) > 0
    files = {
        "meta.xml": _meta_xml(
            list(events.columns),
            list(occurrences.columns),
            list(measurements.columns) if emof and measurements is not None else None,
        ),
        "eml.xml": _eml_xml(survey_id, title, abstract, creator),
        "event.txt": _tsv(events),
        "occurrence.txt": _tsv(occurrences),
    }
    if emof and measurements is not None:
        files["extendedmeasurementorfact.txt"] = _tsv(measurements)
    # every entry stamped SOURCE_DATE_EPOCH, else 1980-01-01, not the time of writing (and
    # fixed permissions), so two identical runs write the same bytes
    stamp = max(_source_date() or _ZIP_EPOCH, _ZIP_EPOCH).timetuple()[:6]
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name, text in files.items():
            info = zipfile.ZipInfo(name, date_time=stamp)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, text)
    return Path(path)
