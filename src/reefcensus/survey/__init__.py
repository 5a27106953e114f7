"""Read and validate survey data: navigation, calibration, meshes, rasters, annotations."""

from reefcensus.survey.annotations import read_annotations
from reefcensus.survey.calibration import read_calibration
from reefcensus.survey.mesh import read_mesh
from reefcensus.survey.navigation import interpolate_poses, navigation_to_world, read_navigation
from reefcensus.survey.raster import open_raster
from reefcensus.survey.survey import Survey, load_survey
from reefcensus.survey.tables import ReadResult

__all__ = [
    "ReadResult",
    "Survey",
    "interpolate_poses",
    "load_survey",
    "navigation_to_world",
    "open_raster",
    "read_annotations",
    "read_calibration",
    "read_mesh",
    "read_navigation",
]
