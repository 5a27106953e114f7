"""Localisation: mosaic pixels through the GeoTIFF transform; raw-image pixels by ray casting
onto the mesh (issue: geometry and localisation)."""
