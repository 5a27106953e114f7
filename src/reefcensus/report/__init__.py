"""Outputs: GeoPackage, Parquet, COCO, VIAME and Darwin Core writers; figures and reports."""

from reefcensus.formats.coco import write_coco
from reefcensus.formats.viame import write_viame_csv
from reefcensus.report.writers import write_darwin_core, write_geopackage, write_parquet

__all__ = [
    "write_coco",
    "write_darwin_core",
    "write_geopackage",
    "write_parquet",
    "write_viame_csv",
]
