"""The real Metashape 2.0.2 export (Kintsugi 3D Builder's Rodin scan, 399 cameras, two
sensors, a local frame): one camera placed by hand from the numbers in the file, and every
camera where the chunk's own ``<region>`` says the scene is (not 136,000 km away)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from reefcensus.formats import read_calibration

RODIN = Path(__file__).parents[1] / "data" / "real" / "kintsugi3d_rodin_cameras.xml"

# the component's <transform> (its <rotation> and <translation>; no <scale>: 1), lines 72-75
R_COMP = np.array(
    [
        [-0.018560033512641488, -0.99975592822652748, 0.011983702763517037],
        [0.99585764783455988, -0.017417951222959804, 0.089242143769704602],
        [-0.089011630731200858, 0.013590399225530349, 0.99593786485074631],
    ]
)
T_COMP = np.array([-4.4470442155682575, 4.2906599388270266, -0.38572762464686594])


def test_one_camera_by_hand():
    """Camera 1 (231016_miaEURO_9506, sensor 0): its <transform>'s last column, the centre
    in the component frame, is (-6.4807023901121381, -0.21704101931558362,
    0.20100363617832698); placed once by the component: R t + T = (-4.10737, -2.14148,
    0.38837)."""
    r = read_calibration(RODIN)
    row = r.table.set_index("image").loc["231016_miaEURO_9506"]
    t = np.array([-6.4807023901121381, -0.21704101931558362, 0.20100363617832698])
    centre = R_COMP @ t + T_COMP
    np.testing.assert_allclose(centre, [-4.10737, -2.14148, 0.38837], atol=5e-6)
    np.testing.assert_allclose(row[["x", "y", "z"]].to_numpy(float), centre, atol=1e-12)
    assert row["camera_id"] == "0" and r.meta["frame"] == "chunk"


def test_every_camera_is_around_the_chunk_region():
    """The chunk's <region> (centre (-3.838, 0.170, -7.699), size 15.93 x 6.84 x 7.14, in the
    component frame) is where Metashape put the scene; an object scan's cameras ring it.
    Every placed camera is within two half-diagonals (18.7) of its centre, none on it."""
    centre = R_COMP @ np.array([-3.8381002916917377, 0.17035850221296525, -7.6990939091613315])
    centre = centre + T_COMP
    half_diagonal = np.linalg.norm([15.928825012543522, 6.8433835605668483, 7.1377487491952376])
    half_diagonal /= 2
    assert half_diagonal == pytest.approx(9.3743, abs=1e-4)
    r = read_calibration(RODIN)
    d = np.linalg.norm(r.table[["x", "y", "z"]].to_numpy(float) - centre, axis=1)
    assert len(d) == 397 and d.max() < 2 * half_diagonal and d.min() > 1.0
