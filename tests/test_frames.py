import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from reefcensus.crs import grid_bearing_of_north, parse_crs
from reefcensus.frames import (
    R_BODY_FROM_DOWNWARD_CAMERA,
    euler_from_rotation_world,
    ned_to_world,
    rotation_enu_from_ecef,
    rotation_world_from_body,
    rotation_world_from_enu,
)


def test_ned_to_world_swaps_and_negates():
    assert ned_to_world(1.0, 2.0, 3.0).tolist() == [[2.0, 1.0, -3.0]]


@pytest.mark.parametrize(
    ("roll", "pitch", "heading", "body", "world"),
    [
        (0, 0, 0, [1, 0, 0], [0, 1, 0]),  # forward = north
        (0, 0, 90, [1, 0, 0], [1, 0, 0]),  # heading 90 deg: forward = east
        (0, 0, 0, [0, 1, 0], [1, 0, 0]),  # starboard = east at heading 0
        (0, 0, 0, [0, 0, 1], [0, 0, -1]),  # body down = world down
        (90, 0, 0, [0, 1, 0], [0, 0, -1]),  # roll 90 deg (starboard down)
        (0, 90, 0, [1, 0, 0], [0, 0, 1]),  # pitch 90 deg: nose up
    ],
)
def test_rotation_world_from_body_by_hand(roll, pitch, heading, body, world):
    R = rotation_world_from_body(np.deg2rad(roll), np.deg2rad(pitch), np.deg2rad(heading))[0]
    np.testing.assert_allclose(R @ body, world, atol=1e-12)


def test_downward_camera_axes():
    # image right -> starboard, image down -> aft, optical axis -> down (DESIGN.md section 3)
    R = R_BODY_FROM_DOWNWARD_CAMERA
    np.testing.assert_array_equal(R[:, 0], [0, 1, 0])
    np.testing.assert_array_equal(R[:, 1], [-1, 0, 0])
    np.testing.assert_array_equal(R[:, 2], [0, 0, 1])
    Rw = rotation_world_from_body(0, 0, 0)[0] @ R
    np.testing.assert_allclose(Rw @ [0, 0, 1], [0, 0, -1])  # looks down
    np.testing.assert_allclose(Rw @ [0, -1, 0], [0, 1, 0])  # image top is north


@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(0, 2 * np.pi - 1e-9))
def test_euler_round_trip(roll, pitch, heading):
    R = rotation_world_from_body(roll, pitch, heading)
    r, p, h = euler_from_rotation_world(R)
    np.testing.assert_allclose([r[0], p[0]], [roll, pitch], atol=1e-9)
    assert abs(np.angle(np.exp(1j * (h[0] - heading)))) < 1e-9


def test_rotation_world_from_enu():
    beta = np.deg2rad(2.0)
    R = rotation_world_from_enu(beta)[0]
    np.testing.assert_allclose(R @ [0, 1, 0], [np.sin(beta), np.cos(beta), 0])
    np.testing.assert_allclose(R @ [1, 0, 0], [np.cos(beta), -np.sin(beta), 0])


def test_enu_from_ecef_at_equator_and_meridian():
    R = rotation_enu_from_ecef(0.0, 0.0)[0]
    # at (0, 0): east = +Y, north = +Z, up = +X of ECEF
    np.testing.assert_allclose(R, [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-15)


def test_grid_convergence_matches_formula():
    utm55s = parse_crs("EPSG:32755")  # central meridian 147 E
    lat, lon = -14.688, 145.448
    expected = -np.deg2rad(lon - 147.0) * np.sin(np.deg2rad(lat))  # gamma ~ dlon sin(lat)
    got = grid_bearing_of_north(lon, lat, utm55s)[0]
    assert got == pytest.approx(expected, abs=np.deg2rad(0.005))
    assert grid_bearing_of_north(147.0, lat, utm55s)[0] == pytest.approx(0.0, abs=1e-9)
