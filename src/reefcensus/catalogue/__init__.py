"""Many runs (sites x years) in one catalogue: a GeoPackage by default, PostgreSQL + PostGIS
for a team, chosen by URL (``catalogue.gpkg`` or ``postgresql://...``)."""

from reefcensus.catalogue.backends import BACKENDS, CatalogueError
from reefcensus.catalogue.store import DEFAULT_CRS, Catalogue, open_catalogue

__all__ = ["BACKENDS", "DEFAULT_CRS", "Catalogue", "CatalogueError", "open_catalogue"]
