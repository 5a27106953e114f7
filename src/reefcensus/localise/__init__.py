"""Localisation: mosaic pixels through the GeoTIFF transform; raw-image pixels by ray casting
onto the mesh; reprojection of world points into every view."""

from reefcensus.localise.attitude import CONVENTIONS, camera_poses, rotation_world_from_camera
from reefcensus.localise.camera import pixel_to_ray, project, undistort_pixels
from reefcensus.localise.localise import localise_images, localise_mosaic
from reefcensus.localise.raycast import RAYCASTERS, Hits, RayCaster, make_raycaster
from reefcensus.localise.survey import compare_conventions, localise, repeat_view_spread
from reefcensus.localise.views import views_of_points

__all__ = [
    "CONVENTIONS",
    "RAYCASTERS",
    "Hits",
    "RayCaster",
    "camera_poses",
    "compare_conventions",
    "localise",
    "localise_images",
    "localise_mosaic",
    "make_raycaster",
    "pixel_to_ray",
    "project",
    "repeat_view_spread",
    "rotation_world_from_camera",
    "undistort_pixels",
    "views_of_points",
]
