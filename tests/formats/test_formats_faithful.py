"""Issue 15: each reader faithful to files as other software writes them, every bad file a
clear one-line error, nothing silently wrong.  One test (or a few) per item of the issue,
on real files (tests/data/real/) or faithful reproductions (tests/data/reproduced/)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pyproj import CRS, Transformer
from typer.testing import CliRunner

from reefcensus.cli import app, main
from reefcensus.cli.common import json_safe
from reefcensus.crs import parse_crs
from reefcensus.errors import InputError
from reefcensus.formats import read_annotations, read_calibration, read_navigation
from reefcensus.formats.geotiff import raster_summary
from reefcensus.formats.inspect import detect_format, inspect_file
from reefcensus.formats.mesh import read_mesh
from reefcensus.frames import rotation_enu_from_ecef
from reefcensus.survey.navigation import navigation_to_world
from reefcensus.survey.survey import IMAGE_COLUMNS, Survey
from reefcensus.types import Camera

REAL = Path(__file__).parents[1] / "data" / "real"
REPRO = Path(__file__).parents[1] / "data" / "reproduced"
UTM55S = parse_crs("EPSG:32755")


def one_line_error(exc: pytest.ExceptionInfo, *fragments: str) -> str:
    text = str(exc.value)
    assert "\n" not in text and "Traceback" not in text
    for f in fragments:
        assert f in text, f"{f!r} not in {text!r}"
    return text


# ---------------------------------------------------------------- 1. ACFR stereo.calib
def test_acfr_calib_with_the_camera_count_line():
    r = read_calibration(REPRO / "acfr_stereo_count.calib")
    left, right = r.meta["cameras"]
    assert (left.camera_id, left.width, left.height, left.fx) == ("left", 1360, 1024, 1739.2)
    assert (right.fx, right.cy) == (1741.0, 508.3)
    np.testing.assert_allclose(right.distortion, [-0.2101, 0.1712, 0.0004, 0.0002, 0])
    R, t = r.meta["rig_from_camera"]["right"]
    np.testing.assert_allclose(t, [0.0752, -0.0004, 0.0011])
    np.testing.assert_allclose(R[0, 2], np.sin(0.0031), atol=1e-12)


def test_acfr_calib_count_that_disagrees(tmp_path):
    text = (REPRO / "acfr_stereo_count.calib").read_text().replace("2\n", "3\n", 1)
    (tmp_path / "s.calib").write_text(text)
    with pytest.raises(InputError) as exc:
        read_calibration(tmp_path / "s.calib")
    one_line_error(exc, "s.calib", "line 1", "3 camera(s) but 54 numbers")


# ---------------------------------------------------------------- 2. Metashape components
def test_metashape_component_transform_is_composed():
    r = read_calibration(REPRO / "metashape2_components.xml", crs=UTM55S)
    assert r.meta["components"] == 1 and len(r.table) == 3 and len(r.rejected) == 0
    assert r.meta["chunk_transform"].startswith("a copy of the active component's")
    # the fixture is laid out as a real 2.x export: the component transform maps the
    # component to ECEF and the chunk transform repeats it (applied once, not twice).  It was
    # built as scale 0.5, 30 deg about z, +(100, -50, 2) into ENU at (-14.688, 145.448, -10 m);
    # independently: that composition -> ECEF -> UTM 55S
    th = np.deg2rad(30.0)
    Rc = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    origin = np.array(ecef.transform(145.448, -14.688, -10.0))
    R_ecef_enu = rotation_enu_from_ecef(np.deg2rad(-14.688), np.deg2rad(145.448))[0].T
    to_utm = Transformer.from_crs("EPSG:4978", "EPSG:32755", always_xy=True)
    for row, cam in zip(r.table.itertuples(), [(0, 0, 20), (10, 0, 20), (10, 10, 20)], strict=True):
        enu = 0.5 * Rc @ np.array(cam, dtype=float) + [100.0, -50.0, 2.0]
        x, y, z = to_utm.transform(*(origin + R_ecef_enu @ enu))
        assert (row.x, row.y, row.z) == pytest.approx((x, y, z), abs=1e-6)
    # the two cameras 10 m apart in the component are 5 m apart in the world
    p = r.table[["x", "y", "z"]].to_numpy()
    assert np.linalg.norm(p[1] - p[0]) == pytest.approx(5.0, rel=1e-3)


# ---------------------------------------------------------------- 3. Metashape bad parts
def test_metashape_bad_parts_lose_only_themselves():
    r = read_calibration(REPRO / "metashape1_bad_parts.xml")
    assert r.table["image"].tolist() == ["G0010001", "G0010002"]
    reasons = dict(zip(r.rejected["field"], r.rejected["reason"], strict=True))
    assert "not numeric" in reasons["camera G0010003"]
    assert "non-finite" in reasons["camera G0010004"]
    assert "singular" in reasons["camera G0010005"]
    assert "sensor 1 has no calibration" in reasons["camera G0010006"]
    assert "not unique" in reasons["camera G0010007"]
    assert "not aligned" in reasons["camera G0010009"]
    assert (r.rejected["field"] == "camera G0010007").sum() == 2  # both copies
    assert set(r.rejected["file"]) == {str(REPRO / "metashape1_bad_parts.xml")}


# ---------------------------------------------------------------- 4. inspect options
def test_inspect_georeferenced_metashape_without_and_with_a_crs():
    plain = inspect_file(REPRO / "metashape2_components.xml")
    assert plain["rows"] == 3 and plain["georeferenced"] and "ECEF" in plain["frame"]
    assert len(plain["cameras"]) == 1
    utm = inspect_file(REPRO / "metashape2_components.xml", crs="EPSG:32755")
    assert utm["frame"] == "WGS 84 / UTM zone 55S"
    assert 300_000 < utm["first_pose"]["xyz"][0] < 400_000


UNIX_JSON = ["--time-format", "unix", "--json"]
MAPPING = "timestamp=time,northing=N,easting=E,depth=D,roll=r,pitch=p,heading=yaw,altitude=alt"


def test_inspect_cli_reads_iso_times_with_a_column_mapping():
    res = CliRunner().invoke(
        app, ["inspect", str(REPRO / "nav_iso8601.csv"), "--columns", MAPPING, "--json"]
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert (out["rows"], out["rejected"], out["time_format"]) == (3, 0, "iso8601")
    assert out["time_span_s"] == [1700000000.0, 1700000002.5]
    res = CliRunner().invoke(
        app,
        ["inspect", str(REPRO / "nav_iso8601.csv"), "--columns", MAPPING, *UNIX_JSON],
    )
    assert json.loads(res.stdout)["rejected"] == 3  # told unix: each row says why


# ---------------------------------------------------------------- 5. sniff from 64 KB
def test_sniffing_reads_only_the_head(tmp_path):
    big = tmp_path / "big.csv"
    with open(big, "wb") as fh:
        fh.write(b"a,b,c\n" + b"1,2,3\n" * 10_000)
        fh.truncate(2 * 1024**3)  # 2 GB, sparse: reading it all would take many seconds
    t0 = time.perf_counter()
    with pytest.raises(InputError) as exc:
        detect_format(big)
    assert time.perf_counter() - t0 < 2.0
    one_line_error(exc, "big.csv", "not a file reefcensus recognises")
    # bytes after the first 64 KB are never looked at by the sniffers
    nav = tmp_path / "nav.csv"
    nav.write_bytes(
        b"timestamp,x,y,depth,roll,pitch,heading\n" + b"1,2,3,4,0,0,0\n" * 6000 + b"\xff"
    )
    assert detect_format(nav) == ("navigation", "csv")


# ---------------------------------------------------------------- 6. no tracebacks
def _write(tmp: Path, name: str, data: bytes | str) -> Path:
    p = tmp / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


OPENCV_BAD_SHAPE = (
    "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n"
    "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240. ]\n"
)
ROS_STRINGS = (
    "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
    "  data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]\ndistortion_model: plumb_bob\n"
)
ROS_SHAPE = (
    "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 4\n"
    "  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n"
)


@pytest.mark.parametrize(
    ("name", "data", "fragments"),
    [
        ("bad.yaml", OPENCV_BAD_SHAPE, ["bad.yaml", "camera_matrix"]),
        ("strings.yaml", ROS_STRINGS, ["strings.yaml", "camera_matrix", "not numbers"]),
        ("shape.yaml", ROS_SHAPE, ["shape.yaml", "rows x cols = 3 x 4", "9 values"]),
        ("latin1.yaml", "camera_matrix: [1]\nname: caf\xe9\n".encode("latin-1"), ["UTF-8"]),
        ("cameras.txt", b"1 PINHOLE 10 10 1 1 5 5 \xff\n", ["cameras.txt", "UTF-8", "line 1"]),
    ],
)
def test_calibration_errors_are_one_line(tmp_path, name, data, fragments):
    with pytest.raises(InputError) as exc:
        read_calibration(_write(tmp_path, name, data))
    one_line_error(exc, *fragments)


def test_colmap_zero_and_nan_quaternions_are_rejected_rows():
    r = read_calibration(REPRO / "colmap" / "cameras.txt")
    assert r.table["image"].tolist() == ["P1180141.JPG", "P1180142.JPG", "frame_0005.png"]
    bad = r.rejected.set_index("line")["reason"]
    assert "norm 0" in bad[9] and "not finite" in bad[11]


@pytest.mark.parametrize(
    ("name", "reader"),
    [
        ("nav.csv", read_navigation),
        ("stereo_pose_est.data", read_navigation),
        ("ann.json", read_annotations),
        ("points.csv", read_annotations),
        ("viame.csv", read_annotations),
    ],
)
def test_non_utf8_files_say_so(tmp_path, name, reader):
    heads = {
        "nav.csv": b"timestamp,x,y,depth,roll,pitch,heading\n1,2,3,4,0,0,0\n",
        "stereo_pose_est.data": b"% ACFR\nORIGIN_LATITUDE -14\nORIGIN_LONGITUDE 145\n",
        "ann.json": b'{"images": [], "annotations": [], "categories": []',
        "points.csv": b"image_id,u,v,label\na,1,1,x\n",
        "viame.csv": b"# 1: Detection or Track-id,2: Video or Image Identifier\n",
    }
    p = _write(tmp_path, name, heads[name] + b"caf\xe9\n")
    fmt = {"ann.json": "coco", "points.csv": "points", "viame.csv": "viame"}.get(name, "auto")
    if name == "stereo_pose_est.data":
        fmt = "acfr"
    with pytest.raises(InputError) as exc:
        reader(p, fmt)
    one_line_error(exc, name, "not a UTF-8 text file", "0xe9")
    with pytest.raises(InputError) as exc:  # auto mode does not call it "not recognised"
        inspect_file(p)
    one_line_error(exc, name, "not a UTF-8 text file")


COCO_BASE = {
    "images": [{"id": 1, "file_name": "a.jpg", "width": 100, "height": 80}],
    "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20]}],
    "categories": [{"id": 1, "name": "urchin"}],
}


def _coco(tmp: Path, **change) -> Path:
    doc = json.loads(json.dumps(COCO_BASE))
    doc.update(change)
    return _write(tmp, "ann.json", json.dumps(doc))


def test_coco_category_without_id_is_one_line(tmp_path):
    with pytest.raises(InputError) as exc:
        read_annotations(_coco(tmp_path, categories=[{"name": "urchin"}]))
    one_line_error(exc, "ann.json", "categories[0]", "without an id")


def test_coco_string_score_and_non_object_are_rejected_rows():
    r = read_annotations(REPRO / "coco_instances_crowd.json")
    reasons = dict(zip(r.rejected["field"], r.rejected["reason"], strict=True))
    assert "is not a number" in reasons["annotations[4].score"]
    assert "not an object" in reasons["annotations[5]"]


def test_truncated_geotiff_is_one_line(tmp_path):
    # uncompressed: the header declares more pixels than the file holds
    data = (REAL / "rasterio_rgb-byte-tenth.tif").read_bytes()
    p = _write(tmp_path, "cut.tif", data[: len(data) // 2])
    with pytest.raises(InputError) as exc:
        raster_summary(p, show_progress=False)
    one_line_error(exc, "cut.tif", "79 x 71 x 3", "16827 bytes", "holds 8724 bytes")
    # deflate-compressed: the first window GDAL cannot decode is named
    data = (REAL / "rasterio_RGBA.uint16.tif").read_bytes()
    p = _write(tmp_path, "cut2.tif", data[: len(data) // 2])
    with pytest.raises(InputError) as exc:
        raster_summary(p, show_progress=False)
    one_line_error(exc, "cut2.tif", "cannot read", "window col 0, row 0")


def test_unwritable_output_is_one_line(tmp_path, monkeypatch, capsys):
    blocker = _write(tmp_path, "not_a_folder", "x")
    monkeypatch.setattr(
        sys,
        "argv",
        [
            *("reefcensus", "complexity-raster", str(REAL / "rasterio_byte.tif")),
            *("--sizes", "240", "--step", "120", "-o", str(blocker / "out.tif")),
        ],
    )
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err and "not_a_folder" in err


# ---------------------------------------------------------------- 7. nothing silently wrong
def test_ply_header_with_more_faces_than_the_file_holds(tmp_path):
    text = (
        (REAL / "trimesh_sphere.ply").read_text().replace("element face 1280", "element face 1300")
    )
    with pytest.raises(InputError) as exc:
        read_mesh(_write(tmp_path, "s.ply", text))
    one_line_error(exc, "s.ply", "1300 faces", "holds 1922")
    raw = (REAL / "trimesh_tet.ply").read_bytes().replace(b"element face 4", b"element face 6")
    with pytest.raises(InputError) as exc:
        read_mesh(_write(tmp_path, "t.ply", raw))
    one_line_error(exc, "t.ply", "cannot read mesh")


def test_ros_equidistant_is_refused():
    with pytest.raises(InputError) as exc:
        read_calibration(REPRO / "ros_equidistant.yaml")
    one_line_error(exc, "ros_equidistant.yaml", "distortion_model", "equidistant", "plumb_bob")


def test_coco_box_passing_its_image_edge_is_clipped_not_rejected(tmp_path):
    r = read_annotations(REPRO / "coco_instances_crowd.json")
    assert "annotations[3].bbox" not in set(r.rejected["field"])
    # image 37777 is 352 x 230 px; the box [300, 200, 80, 50] ends at x = 380, y = 250:
    # clipped to the image's last pixel edges 352, 230 (reefcensus pixels: - 0.5)
    assert r.table["annotation_id"].tolist() == [1, 2, 3, 4]
    row = r.table.set_index("annotation_id").loc[4]
    assert (row["xmin"], row["ymin"], row["xmax"], row["ymax"]) == (299.5, 199.5, 351.5, 229.5)
    assert bool(row["clipped"]) and r.meta["clipped"] == 1
    assert not r.table.set_index("annotation_id").loc[[1, 2, 3], "clipped"].any()
    # a box wholly outside its image is still rejected
    doc = json.loads((REPRO / "coco_instances_crowd.json").read_text())
    doc["annotations"][3]["bbox"] = [400.0, 10.0, 20.0, 20.0]
    path = tmp_path / "out.json"
    path.write_text(json.dumps(doc))
    rejected = read_annotations(path).rejected
    reasons = dict(zip(rejected["field"], rejected["reason"], strict=True))
    assert "outside the image width 352" in reasons["annotations[3].bbox"]


def test_coco_duplicate_image_ids_are_an_error(tmp_path):
    images = [{"id": 1, "file_name": "a.jpg"}, {"id": 1, "file_name": "b.jpg"}]
    with pytest.raises(InputError) as exc:
        read_annotations(_coco(tmp_path, images=images))
    one_line_error(exc, "ann.json", "images[1].id", "used twice", "'a.jpg'", "'b.jpg'")


def test_viame_non_finite_corners_and_confidence(tmp_path):
    rows = [
        "1,a.png,0,10,10,20,20,0.9,-1,fish,0.9",
        "2,a.png,0,nan,10,20,20,0.9,-1,fish,0.9",
        "3,a.png,0,10,10,inf,20,0.9,-1,fish,0.9",
        "4,a.png,0,10,10,20,20,nan,-1,fish,0.9",
        "5,a.png,0,10,10,20,20,-1,-1,fish,nan",
        "6,a.png,0,10,10,20,20,1.5,-1,fish,0.9",
    ]
    r = read_annotations(_write(tmp_path, "v.csv", "\n".join(rows) + "\n"), "viame")
    assert r.table["track_id"].tolist() == [1]
    assert sorted(r.rejected["line"]) == [2, 3, 4, 5, 6]


def test_impossible_navigation_values_are_rejected_rows(tmp_path):
    head = "timestamp,latitude,longitude,depth,roll,pitch,heading,altitude\n"
    rows = [
        "100,-14.6,145.4,10,0,0,90,2",
        "101,123,145.4,10,0,0,90,2",  # latitude 123
        "102,-14.6,145.4,10,720,0,90,2",  # roll 720 deg
        "103,-14.6,145.4,1e308,0,0,90,2",  # depth 1e308
        "104,-14.6,145.4,10,0,0,90,-2",  # negative altitude
        "105,-14.6,200,10,0,0,90,2",  # longitude 200
        "106,-14.6,145.4,10,350,0,-90,2",  # wrapped: roll -10 deg, heading 270 deg
    ]
    r = read_navigation(_write(tmp_path, "n.csv", head + "\n".join(rows) + "\n"), "csv")
    assert r.table["timestamp"].tolist() == [100.0, 106.0]
    fields = r.rejected.set_index("line")["field"].to_dict()
    assert fields == {3: "latitude", 4: "roll", 5: "depth", 6: "altitude", 7: "longitude"}
    assert "720 deg" in r.rejected.set_index("line")["reason"][4]
    last = r.table.iloc[-1]
    assert last.roll == pytest.approx(np.deg2rad(-10)) and last.heading == pytest.approx(
        np.deg2rad(270)
    )


def test_point_csv_pixel_and_score_out_of_range(tmp_path):
    text = "image_id,u,v,label,score\na,5,5,x,0.5\na,-5,5,x,0.5\na,5,5,x,1.7\na,-1.4,5,x,1\n"
    r = read_annotations(_write(tmp_path, "p.csv", text))
    assert r.table["u"].tolist() == [5.0, -1.4]  # -1.4 is within the 1 px tolerance
    reasons = r.rejected.set_index("line")["reason"]
    assert "left of or above the image" in reasons[3] and "1.7" in reasons[4]


def test_corrupt_tile_is_named_by_the_mosaic_reader():
    import rasterio

    from reefcensus.detect.data import read_tile

    with rasterio.open(REAL / "rasterio_corrupt.tif") as ds:
        read_tile(ds, 0, 0, 512)  # a good tile
        with pytest.raises(InputError) as exc:
            read_tile(ds, 512, 512, 512)
    one_line_error(exc, "rasterio_corrupt.tif", "window col 512, row 512, 512 x 512 px")


# ---------------------------------------------------------------- 8. formats users have
def test_coco_iscrowd_is_kept_and_skipped_in_evaluation():
    from reefcensus.detect.evaluate import mean_average_precision

    t = read_annotations(REPRO / "coco_instances_crowd.json").table
    assert t["iscrowd"].tolist() == [0, 0, 1, 0]  # the 4th: a box clipped to its image
    truth = t[t["label"] == "person"]  # one ordinary box and one crowd box
    found = truth[truth["iscrowd"] == 0].assign(score=0.9)
    assert mean_average_precision(found, truth)["map"] == pytest.approx(1.0)
    # the same truth without the flag counts the crowd box as a missed person
    missed = mean_average_precision(found, truth.drop(columns="iscrowd"))["map"]
    assert missed == pytest.approx(0.5, abs=0.01)


def test_opencv_tutorial_keys():
    (cam,) = read_calibration(REPRO / "opencv_tutorial_out_camera_data.yml").meta["cameras"]
    assert (cam.width, cam.height) == (640, 480)
    assert cam.fx == pytest.approx(6.5746697810243404e002)
    np.testing.assert_allclose(
        cam.distortion,
        [-4.1802327018241026e-001, 5.0715243805833121e-001, 0, 0, -5.7843596847939704e-001],
    )


def test_opencv_stereo_with_R_and_T(tmp_path):
    text = (REAL / "opencv_stereo_intrinsics.yml").read_text() + (
        "R: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
        "   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\n"
        "T: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ -0.12, 0., 0. ]\n"
    )
    r = read_calibration(_write(tmp_path, "stereo.yml", text), image_size=(640, 480))
    R, t = r.meta["rig_from_camera"]["right"]
    np.testing.assert_array_equal(R, np.eye(3))
    np.testing.assert_allclose(t, [0.12, 0, 0])  # the right camera sits 12 cm to the right


def test_oplab_vehicle_navigation():
    r = read_navigation(REPRO / "oplab_auv_ekf_vehicle.csv")
    assert r.format == "oplab-vehicle"
    assert r.table["timestamp"].tolist() == [1570026600.0, 1570026600.5, 1570026601.0, 1570026601.5]
    assert r.table["heading"].iloc[0] == pytest.approx(np.deg2rad(92.5))
    assert r.table["vehicle_std_x [m]"].iloc[0] == 0.1
    assert r.rejected["field"].tolist() == ["roll [deg]", "latitude [deg]"]


# ---------------------------------------------------------------- 10. strict JSON
def test_json_output_has_no_nan():
    res = CliRunner().invoke(app, ["inspect", str(REAL / "rasterio_float_nan.tif"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout, parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    # the file's nodata value is NaN: said as "nan", not null (which would mean "no nodata")
    assert out["nodata"] == "nan"
    assert json_safe({"a": [np.float32("nan"), np.inf, 1.5, pd.NA]}) == {
        "a": [None, None, 1.5, None]
    }


# ---------------------------------------------------------------- 11, 12. times, altitude 0
def _survey(images: pd.DataFrame) -> Survey:
    cam = Camera(
        camera_id="down", width=100, height=100, K=[[100, 0, 49.5], [0, 100, 49.5], [0, 0, 1]]
    )
    return Survey(
        name="t",
        config_path=None,
        crs=CRS.from_epsg(32755),
        cameras={"down": cam},
        images=images[IMAGE_COLUMNS],
        rejected=pd.DataFrame(columns=["file", "line", "field", "reason"]),
    )


def test_detections_without_a_time_take_their_images(tmp_path):
    from reefcensus.localise.survey import localise

    images = pd.DataFrame(
        {
            "image_id": ["i1", "i2"],
            "path": ["i1.jpg", "i2.jpg"],
            "timestamp": [100.0, 101.0],
            "camera_id": "down",
            "x": [0.0, 1.0],
            "y": 0.0,
            "z": -10.0,
            "roll": 0.0,
            "pitch": 0.0,
            "heading": 0.0,
            "altitude": [2.0, np.nan],  # i2: the DVL had lost bottom lock
        }
    )
    points = _write(
        tmp_path, "p.csv", "image_id,u,v,label\ni1,49.5,49.5,urchin\ni2,49.5,49.5,urchin\n"
    )
    det = read_annotations(points).table
    assert det["timestamp"].isna().all()
    loc = localise(det, _survey(images), flat_seafloor=True)
    assert loc["timestamp"].tolist() == [100.0, 101.0]
    assert loc["status"].tolist() == ["hit", "no_pose"]  # no altitude: not placed on a plane
    assert loc["z"].iloc[0] == pytest.approx(-12.0)


def test_altitude_zero_is_flagged_not_a_range():
    r = read_navigation(REPRO / "oplab_auv_ekf_vehicle.csv")
    third = r.table.iloc[2]
    assert np.isnan(third.altitude) and third.altitude_status == "no_bottom_lock"
    assert r.table["altitude_status"].tolist() == ["ok", "ok", "no_bottom_lock", "ok"]
    world = navigation_to_world(r.table, UTM55S.__class__.from_epsg(32630))
    assert world["altitude_status"].iloc[2] == "no_bottom_lock"
    summary = inspect_file(REPRO / "oplab_auv_ekf_vehicle.csv")
    assert summary["altitude_no_bottom_lock"] == 1


# ---------------------------------------------------------------- the README's table
def test_readme_validation_table_matches_the_validator():
    from reefcensus.formats.validate import FIELD_RULES, PIXEL_TOLERANCE_PX

    readme = (Path(__file__).parents[2] / "README.md").read_text()
    section = readme.split("## Validation")[1].split("\n## ")[0]
    for name, rule in FIELD_RULES.items():
        row = next(line for line in section.splitlines() if f"`{name}`" in line)
        lo, hi = (
            (np.rad2deg(rule.lo), np.rad2deg(rule.hi)) if rule.unit == "rad" else (rule.lo, rule.hi)
        )
        bracket = "(" if rule.lo_open else "["
        assert f"{bracket}{lo:g}, {hi:g}]" in row, f"README row for {name}: {row}"
        assert "rejected" in row
    assert f"no more than {PIXEL_TOLERANCE_PX:g} px" in section


def test_squidle_pose_fields_are_validated(tmp_path):
    text = (
        "label.name,point.x,point.y,point.media.key,point.pose.lat,point.pose.lon,point.pose.dep\n"
        "Urchin,0.5,0.5,a.jpg,-14.6,145.4,12\nUrchin,0.5,0.5,b.jpg,123,145.4,12\n"
        "Urchin,0.5,0.5,c.jpg,,,\n"
    )
    r = read_annotations(_write(tmp_path, "s.csv", text), image_size=(100, 100))
    assert r.table["image_id"].tolist() == ["a", "c"]  # no pose is fine; latitude 123 is not
    assert r.rejected["field"].tolist() == ["point.pose.lat"]


def test_big_coco_is_recognised_from_its_images_list(tmp_path):
    images = [
        {"id": i, "file_name": f"{i:012d}.jpg", "width": 640, "height": 480} for i in range(3000)
    ]
    doc = {"info": {}, "images": images, "annotations": [], "categories": []}
    p = _write(tmp_path, "instances.json", json.dumps(doc))
    assert p.read_text().index('"annotations"') > 65536
    assert detect_format(p) == ("annotations", "coco")
    assert read_annotations(p).meta["images"] == 3000


# ---------------------------------------------------------------- 13. issue 26
PLY_HEAD = (
    "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
    "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
    "0 0 0\n1 0 0\n0 1 0\n5 5 5\n3 0 1 2\n"
)


@pytest.mark.parametrize("count", ["1e40", "-1e308", "3.0", "2"])
def test_ply_face_vertex_count_must_be_a_whole_number_of_three_or_more(tmp_path, count):
    p = _write(tmp_path, "m.ply", PLY_HEAD + f"{count} 0 2 1\n")
    with pytest.raises(InputError, match=r"line 15, field 'face': face 1: vertex count"):
        read_mesh(p)
    res = CliRunner().invoke(app, ["inspect", str(p)])
    assert res.exit_code == 2 and res.stderr.count("error:") == 1


def test_ply_bounds_hold_every_vertex_and_count_the_unreferenced(tmp_path):
    # the fourth vertex (5, 5, 5) is in no face: trimesh's bounds leave it out
    p = _write(tmp_path, "m.ply", PLY_HEAD + "3 0 2 1\n")
    s = inspect_file(p, show_progress=False)
    assert s["bounds"] == {"min": [0.0, 0.0, 0.0], "max": [5.0, 5.0, 5.0]}
    assert (s["vertices"], s["unreferenced_vertices"], s["triangles"]) == (4, 1, 2)


def test_ply_vertices_without_faces_is_a_point_cloud_not_a_count_mismatch(tmp_path):
    text = PLY_HEAD.replace("element face 2\nproperty list uchar int vertex_indices\n", "")
    p = _write(tmp_path, "cloud.ply", text.replace("3 0 1 2\n", ""))
    with pytest.raises(InputError, match="announces 4 vertices and no faces: a point cloud"):
        read_mesh(p)


VIAME_ROWS = (
    "# 1: Detection or Track-id,2: Video or Image Identifier,3: Unique Frame Identifier\n"
    "1,a.png,0,10,10,20,20,0.9,-1,urchin,0.9,lobster,0.2\n"
    "2,a.png,0,10,10,20,20,0.9,-1,urchin,high,lobster,0.2\n"
    "3,a.png,0,10,10,20,20,0.9,-1,urchin,0.9,lobster\n"
    "4,b\u2028c.png,0,10,10,20,20,0.9,-1,kelp,0.8\n"
    "5,b.png,0,10,10,20,20,7,-1,kelp,0.8\n"
)


def test_viame_broken_species_pair_rejects_the_row_not_the_label(tmp_path):
    # row 2's "urchin,high" used to end the pairs, and the row was kept as "lobster"
    r = read_annotations(_write(tmp_path, "v.csv", VIAME_ROWS), "viame")
    assert r.table["track_id"].tolist() == [1, 4]
    assert r.table["label"].tolist() == ["urchin", "kelp"]
    reasons = r.rejected.set_index("line")["reason"].to_dict()
    assert "'urchin' has confidence 'high'" in reasons[3]
    assert "'lobster' has no confidence" in reasons[4]


def test_unicode_line_separators_stay_inside_their_row(tmp_path):
    # U+2028 in row 4's image name neither splits the row nor shifts line 6's number
    r = read_annotations(_write(tmp_path, "v.csv", VIAME_ROWS), "viame")
    assert r.table["image_file"].tolist()[1] == "b\u2028c.png"
    assert r.rejected.set_index("line")["field"].to_dict()[6] == "confidence"


def test_colmap_text_lines_split_at_newlines_only(tmp_path):
    cams = "# Camera list\u2028with a separator in a comment\n1 PINHOLE 100 80 50 50 50 40\n"
    _write(tmp_path, "cameras.txt", cams)
    images = "1 1 0 0 0 0 0 0 1 a\u2028b.jpg\n\n2 1 0 0 0 0 0 1 9 c.jpg\n\n"
    r = read_calibration(_write(tmp_path, "images.txt", images))
    assert r.table["image"].tolist() == ["a\u2028b.jpg"]
    assert r.rejected[["line", "field"]].values.tolist() == [[3, "CAMERA_ID"]]


def test_colmap_text_model_with_points_reports_its_reprojection(tmp_path):
    # one camera 0.5 m above a point; COLMAP pixel (x, y) = OpenCV pixel + 0.5
    _write(tmp_path, "cameras.txt", "1 SIMPLE_PINHOLE 100 80 200 50 40\n")
    u, v = 200 * 0.1 / 0.5 + 50, 200 * -0.05 / 0.5 + 40  # COLMAP's own centre: cx = 50
    _write(tmp_path, "images.txt", f"1 1 0 0 0 0 0 0 1 a.jpg\n{u} {v} 7 1 1 -1\n")
    _write(tmp_path, "points3D.txt", "7 0.1 -0.05 0.5 0 0 0 0.25 1 0\n")
    rep = read_calibration(tmp_path / "cameras.txt").meta["reprojection"]
    assert rep["observations"] == 1 and rep["mean_px"] == pytest.approx(0.0, abs=1e-9)
    assert rep["colmap_mean_px"] == 0.25 and rep["consistent"] is False  # 0.25 px apart
    _write(tmp_path, "points3D.txt", "7 0.1 -0.05 0.5 0 0 0 0.01 1 0\n")
    assert read_calibration(tmp_path / "cameras.txt").meta["reprojection"]["consistent"]


def test_biigle_rectangle_needs_four_corners(tmp_path):
    head = "label_name,filename,shape_name,points\n"
    rows = 'urchin,a.jpg,Rectangle,"[10,10,30,20]"\nurchin,a.jpg,Rectangle,"[[10,10],[30,20]]"\n'
    r = read_annotations(_write(tmp_path, "b.csv", head + rows), "biigle")
    assert len(r.table) == 0
    assert r.rejected["field"].tolist() == ["points", "points"]
    assert (
        "a Rectangle with 4 coordinates (expected 8 coordinates: 4 corners)"
        in (r.rejected["reason"].iloc[0])
    )


def test_coco_polygon_result_without_a_bbox_gets_the_polygons_box(tmp_path):
    res = [
        {"image_id": 1, "category_id": 2, "score": 0.5, "segmentation": [[10, 20, 30, 20, 20, 50]]}
    ]
    r = read_annotations(_write(tmp_path, "r.json", json.dumps(res)))
    t = r.table
    assert (t.xmin[0], t.ymin[0], t.xmax[0], t.ymax[0]) == (9.5, 19.5, 29.5, 49.5)
    res[0].pop("segmentation")
    r = read_annotations(_write(tmp_path, "r.json", json.dumps(res)), "coco-results")
    assert r.rejected["reason"].tolist() == [
        "no bbox, and no segmentation or keypoints to derive one from"
    ]


def test_opencv_eight_distortion_values():
    K = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    cam = Camera(
        camera_id="c", width=640, height=480, K=K, distortion=[0.1, 0.01, 0, 0, 0.001, 0, 0, 0]
    )
    assert cam.distortion.tolist() == [0.1, 0.01, 0, 0, 0.001]
    with pytest.raises(ValueError, match=r"k4 k5 k6 .* must be 0 here, got \[0.2, 0.0, 0.0\]"):
        Camera(camera_id="c", width=640, height=480, K=K, distortion=[0.1, 0, 0, 0, 0, 0.2, 0, 0])
