"""The survey: the :class:`Survey` model, ``survey.toml`` and pose interpolation.  The readers
of every file format are in :mod:`reefcensus.formats`; the ones a survey script uses most are
re-exported here."""

from reefcensus.formats.calibration import read_calibration
from reefcensus.formats.detections import read_annotations
from reefcensus.formats.geotiff import open_raster
from reefcensus.formats.mesh import read_mesh
from reefcensus.formats.navigation import read_navigation
from reefcensus.formats.tables import ReadResult
from reefcensus.survey.navigation import interpolate_poses, navigation_to_world
from reefcensus.survey.survey import Survey, load_survey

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
