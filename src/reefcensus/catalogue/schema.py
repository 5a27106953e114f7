"""The catalogue's tables, declared once for both back ends.

Every table has an integer key ``fid`` (the GeoPackage convention, which QGIS and GDAL use as
the feature id) and every table but ``surveys`` a ``survey_id`` pointing at it.  Layers with a
geometry keep it in the column ``geom``, in the catalogue's CRS (one EPSG code per catalogue,
EPSG:4326 unless chosen at creation); positions in the survey's own CRS stay as ``x, y, z``
columns and the survey's CRS as ``surveys.crs``.

==============  ==========  ==========================================================
table           geometry    one row per
==============  ==========  ==========================================================
surveys         Polygon     survey (run): site, year, date, ``run.json`` provenance
images          Polygon     image footprint (``footprints.parquet``)
detections      Point       detection, localised where it was (status), verification
individuals     Point       individual after aggregation, with its size where measured
quadrats        Polygon     quadrat of the run's grid, with its cover where segmented
densities       (none)      quadrat and label: automated (and manual) count and density
complexity      (none)      quadrat and complexity band: the band's mean in the quadrat
info            (none)      catalogue setting (``crs``, ``schema_version``)
==============  ==========  ==========================================================
"""

from __future__ import annotations

from dataclasses import dataclass

#: bumped when a table changes, with a step in :mod:`reefcensus.catalogue.migrations` that
#: upgrades a catalogue of the version before (version 2: the individuals' sizes)
SCHEMA_VERSION = "2"


@dataclass(frozen=True)
class TableSpec:
    name: str
    #: (column, kind) with kind one of ``int``, ``float``, ``text``
    columns: tuple[tuple[str, str], ...]
    #: OGC geometry type of ``geom`` (``Point``, ``Polygon``) or None for a plain table
    geometry: str | None = None
    #: columns with an ordinary (B-tree) index
    indexed: tuple[str, ...] = ("survey_id",)


TABLES: dict[str, TableSpec] = {
    t.name: t
    for t in (
        TableSpec(
            "surveys",
            (
                ("fingerprint", "text"),
                ("site", "text"),
                ("year", "int"),
                ("date", "text"),
                ("name", "text"),
                ("run_dir", "text"),
                ("survey_toml", "text"),
                ("crs", "text"),
                ("t_first", "float"),
                ("t_last", "float"),
                ("n_images", "int"),
                ("area_m2", "float"),
                ("depth_min_m", "float"),
                ("depth_max_m", "float"),
                ("seed", "int"),
                ("reefcensus_version", "text"),
                ("config", "text"),
                ("versions", "text"),
                ("fingerprints", "text"),
                ("summary", "text"),
                ("added_at", "text"),
            ),
            "Polygon",
            indexed=("site", "year"),
        ),
        TableSpec(
            "images",
            (
                ("survey_id", "int"),
                ("image_id", "text"),
                ("timestamp", "float"),
                ("footprint_area_m2", "float"),
            ),
            "Polygon",
        ),
        TableSpec(
            "detections",
            (
                ("survey_id", "int"),
                ("detection_id", "int"),
                ("source", "text"),
                ("image_id", "text"),
                ("timestamp", "float"),
                ("label", "text"),
                ("score", "float"),
                ("status", "text"),
                ("verification", "text"),
                ("individual_id", "int"),
                ("x", "float"),
                ("y", "float"),
                ("z", "float"),
            ),
            "Point",
            indexed=("survey_id", "verification"),
        ),
        TableSpec(
            "individuals",
            (
                ("survey_id", "int"),
                ("individual_id", "int"),
                ("method", "text"),
                ("label", "text"),
                ("n_detections", "int"),
                ("t_first", "float"),
                ("t_last", "float"),
                ("detection_ids", "text"),
                ("x", "float"),
                ("y", "float"),
                ("z", "float"),
                # version 2: the size of the individual (aggregate/sizes.py), NULL if none
                ("size_m", "float"),
                ("size_lo_m", "float"),
                ("size_hi_m", "float"),
                ("size_coverage", "float"),
                ("n_sized", "int"),
            ),
            "Point",
        ),
        TableSpec(
            "quadrats",
            (
                ("survey_id", "int"),
                ("quadrat_id", "text"),
                ("area_m2", "float"),
                ("cover", "float"),
            ),
            "Polygon",
        ),
        TableSpec(
            "densities",
            (
                ("survey_id", "int"),
                ("quadrat_id", "text"),
                ("label", "text"),
                ("count", "int"),
                ("density_per_m2", "float"),
                ("manual_count", "int"),
                ("manual_density_per_m2", "float"),
            ),
        ),
        TableSpec(
            "complexity",
            (
                ("survey_id", "int"),
                ("quadrat_id", "text"),
                ("metric", "text"),
                ("value", "float"),
            ),
        ),
        TableSpec("info", (("key", "text"), ("value", "text")), indexed=()),
    )
}

#: the tables a survey's rows live in (all but ``info``), children first (removal order)
SURVEY_TABLES = ("complexity", "densities", "quadrats", "individuals", "detections", "images")
