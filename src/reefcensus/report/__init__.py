"""Outputs: GeoPackage, Parquet, COCO, VIAME and Darwin Core writers; figures and reports."""

from reefcensus.report.writers import (
    write_coco,
    write_darwin_core,
    write_geopackage,
    write_parquet,
    write_viame_csv,
)

__all__ = [
    "write_coco",
    "write_darwin_core",
    "write_geopackage",
    "write_parquet",
    "write_viame_csv",
]
