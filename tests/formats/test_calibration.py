import cv2
import numpy as np
import pytest
from pyproj import Transformer

from conftest import LAT, LON, H, metashape_xml  # shared with the survey tests
from reefcensus.crs import grid_bearing_of_north, parse_crs
from reefcensus.formats.calibration import read_calibration
from reefcensus.frames import (
    R_BODY_FROM_DOWNWARD_CAMERA,
    euler_from_rotation_world,
)

K = np.array([[800.0, 0.0, 320.5], [0.0, 810.0, 240.25], [0.0, 0.0, 1.0]])
DIST = np.array([-0.1, 0.02, 0.001, -0.002, 0.003])


def test_opencv_filestorage_yaml(tmp_path):
    p = tmp_path / "cam.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", DIST.reshape(1, 5))
    fs.release()
    r = read_calibration(p)
    (cam,) = r.meta["cameras"]
    assert r.format == "opencv" and (cam.width, cam.height) == (640, 480)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.distortion, DIST)


def test_ros_camera_info_yaml(write):
    p = write(
        "ost.yaml",
        "image_width: 1280\nimage_height: 800\ncamera_name: narrow\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [800, 0, 320.5, 0, 810, 240.25, 0, 0, 1]\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n"
        "  data: [-0.1, 0.02, 0.001, -0.002, 0.003]\n",
    )
    (cam,) = read_calibration(p).meta["cameras"]
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.distortion, DIST)


def test_json_with_four_coefficients(write):
    p = write(
        "cam.json",
        '{"camera_matrix": [[800, 0, 320.5], [0, 810, 240.25], [0, 0, 1]],'
        ' "distortion_coefficients": [-0.1, 0.02, 0.001, -0.002], "image_size": [640, 480]}',
    )
    (cam,) = read_calibration(p).meta["cameras"]
    np.testing.assert_array_equal(cam.distortion, [-0.1, 0.02, 0.001, -0.002, 0.0])


def _acfr_block(name, w, h, k, dist, R, t):
    rows = [f"{name}", f"{w} {h}", *(" ".join(map(str, r)) for r in k), " ".join(map(str, dist))]
    rows += [" ".join(map(str, r)) for r in R] + [" ".join(map(str, t))]
    return "\n".join(rows) + "\n"


def test_acfr_stereo_calib(write):
    R_right = np.round(cv2.Rodrigues(np.array([0.0, 0.01, 0.0]))[0], 12)
    text = (
        "% ACFR stereo calibration\n"
        + _acfr_block("LEFT", 1360, 1024, K, DIST[:4], np.eye(3), [0, 0, 0])
        + _acfr_block("RIGHT", 1360, 1024, K, DIST[:4], R_right, [0.1, 0, 0])
    )
    r = read_calibration(write("stereo.calib", text))
    left, right = r.meta["cameras"]
    assert (left.camera_id, right.camera_id) == ("LEFT", "RIGHT")
    assert (left.width, left.height) == (1360, 1024)
    np.testing.assert_array_equal(right.distortion, [*DIST[:4], 0.0])
    np.testing.assert_allclose(r.meta["rig_from_camera"]["RIGHT"][1], [0.1, 0, 0])
    np.testing.assert_allclose(r.meta["rig_from_camera"]["RIGHT"][0], R_right)


def test_metashape_intrinsics_to_opencv(write):
    r = read_calibration(write("cameras.xml", metashape_xml()), crs=parse_crs("EPSG:32755"))
    (cam,) = r.meta["cameras"]
    # fx = f + b1, skew = b2, cx = w/2 + cx - 0.5, cy = h/2 + cy - 0.5 (corner -> centre origin)
    np.testing.assert_allclose(cam.K, [[1002, 0.5, 1009.5], [0, 1000, 494.5], [0, 0, 1]])
    # tangential terms swap: OpenCV (p1, p2) = Metashape (p2, p1)
    np.testing.assert_allclose(cam.distortion, [-0.1, 0.05, 0.002, 0.001, 0.01])


def test_metashape_chunk_to_crs(write):
    crs = parse_crs("EPSG:32755")
    r = read_calibration(write("cameras.xml", metashape_xml()), crs=crs)
    assert r.meta["georeferenced"]
    assert len(r.table) == 1
    assert r.rejected["reason"].tolist() == ["not aligned (no <transform>)"]
    pose = r.table.iloc[0]
    # the chunk transform (scale 2) puts chunk point (1, 2, 3) on (LAT, LON, H) by construction
    utm = Transformer.from_crs("EPSG:4979", crs, always_xy=True)
    exp_x, exp_y, exp_z = utm.transform(LON, LAT, H)
    assert pose["x"] == pytest.approx(exp_x, abs=1e-6)
    assert pose["y"] == pytest.approx(exp_y, abs=1e-6)
    assert pose["z"] == pytest.approx(exp_z, abs=1e-6)
    beta = grid_bearing_of_north(LON, LAT, crs)[0]
    # looking down, image top to true north: a level body heading true north (= beta on grid)
    R_wb = pose["R_world_from_camera"] @ R_BODY_FROM_DOWNWARD_CAMERA.T
    roll, pitch, heading = euler_from_rotation_world(R_wb[None])
    assert abs(roll[0]) < 1e-6 and abs(pitch[0]) < 1e-6
    assert np.angle(np.exp(1j * (heading[0] - beta))) == pytest.approx(0.0, abs=1e-6)


def test_colmap_text_model(write):
    write(
        "sparse/images.txt",
        "# Image list with two lines of data per image:\n"
        "1 1 0 0 0 0 0 5 1 frame_0001.jpg\n"
        "100.0 200.0 -1\n"
        "2 0.7071067811865476 0 0 0.7071067811865476 1 2 3 1 frame_0002.jpg\n"
        "\n",
    )
    p = write(
        "sparse/cameras.txt",
        "# Camera list with one line of data per camera:\n"
        "1 OPENCV 640 480 800 810 321 240.75 -0.1 0.02 0.001 -0.002\n",
    )
    r = read_calibration(p)
    (cam,) = r.meta["cameras"]
    np.testing.assert_allclose(cam.K, K)  # cx, cy lose 0.5 (COLMAP corner origin)
    np.testing.assert_allclose(cam.distortion, [-0.1, 0.02, 0.001, -0.002, 0.0])
    first, second = r.table.to_dict("records")
    np.testing.assert_allclose([first["x"], first["y"], first["z"]], [0, 0, -5])  # -R^T t
    # 90 deg about z: R_cw maps world x to camera y; centre = -R^T (1, 2, 3) = (-2, 1, -3)
    np.testing.assert_allclose([second["x"], second["y"], second["z"]], [-2, 1, -3], atol=1e-12)
    assert second["image"] == "frame_0002.jpg"
