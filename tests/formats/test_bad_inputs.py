"""The bad-input corpus: each case must raise InputError naming the file and where/what."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from reefcensus.crs import parse_crs
from reefcensus.errors import InputError
from reefcensus.formats import read_annotations, read_calibration
from reefcensus.formats.geotiff import open_raster
from reefcensus.formats.inspect import inspect_file
from reefcensus.formats.mesh import read_mesh
from reefcensus.formats.navigation import read_navigation
from reefcensus.survey import load_survey
from reefcensus.survey.navigation import navigation_to_world

ACFR_ROW = "0 100.0 0 0 10 0 0 0 L0.tif R0.tif 2.0 1.5 0\n"
CSV_HEAD = "timestamp,x,y,depth,roll,pitch,heading\n"
CAM_JSON = (
    '{"camera_matrix": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]], '
    '"distortion_coefficients": [0, 0, 0, 0], "image_size": [640, 480]}'
)
TOML_OK = (
    '[survey]\ncrs = "EPSG:32755"\n[navigation]\npath = "nav.csv"\nformat = "csv"\n'
    '[[cameras]]\nid = "down"\ncalibration = "cam.json"\n'
)


def geotiff(path, crs="EPSG:32755"):
    kw = {"crs": crs} if crs else {}
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=4,
        height=4,
        count=1,
        dtype="float32",
        transform=from_origin(0, 10, 1, 1),
        **kw,
    ) as ds:
        ds.write(np.zeros((1, 4, 4), dtype="float32"))
    return path


def survey(tmp, toml: str, nav: str = CSV_HEAD + "100,0,0,10,0,0,0\n"):
    (tmp / "cam.json").write_text(CAM_JSON)
    (tmp / "nav.csv").write_text(nav)
    (tmp / "survey.toml").write_text(toml)
    return load_survey(tmp / "survey.toml")


def nav(tmp, name, text, **kw):
    (tmp / name).write_text(text)
    return read_navigation(tmp / name, **kw)


def cal(tmp, name, text, **kw):
    (tmp / name).write_text(text)
    return read_calibration(tmp / name, **kw)


def ann(tmp, name, text, **kw):
    (tmp / name).write_text(text)
    return read_annotations(tmp / name, **kw)


CASES = {
    # navigation
    "acfr-wrong-width": (
        lambda t: nav(t, "p.data", "%\n1 2 3 4 5 6 7 8 9 10\n"),
        ["p.data", "line 2", "10 columns", "15 columns"],
    ),
    "acfr-one-origin-line": (
        lambda t: nav(t, "p.data", "ORIGIN_LATITUDE -14\n" + ACFR_ROW),
        ["p.data", "ORIGIN_LONGITUDE"],
    ),
    "acfr-bad-origin-value": (
        lambda t: nav(t, "p.data", "ORIGIN_LATITUDE abc\n" + ACFR_ROW),
        ["p.data", "line 1", "ORIGIN_LATITUDE", "number"],
    ),
    "acfr-no-origin": (
        lambda t: navigation_to_world(
            nav(t, "p.data", "%\n" + ACFR_ROW).table, parse_crs(32755), source=t / "p.data"
        ),
        ["p.data", "origin", "ORIGIN_LATITUDE"],
    ),
    "nav-out-of-order": (
        lambda t: nav(t, "n.csv", CSV_HEAD + "100,0,0,1,0,0,0\n99,0,0,1,0,0,0\n"),
        ["n.csv", "line 3", "earlier than", "increasing"],
    ),
    "nav-repeated-time": (
        lambda t: nav(t, "n.csv", CSV_HEAD + "100,0,0,1,0,0,0\n100,0,0,1,0,0,0\n"),
        ["n.csv", "line 3", "repeats"],
    ),
    "nav-empty": (lambda t: nav(t, "n.csv", "\n", format="csv"), ["n.csv", "empty"]),
    "oplab-missing-column": (
        lambda t: nav(
            t,
            "o.csv",
            "relative_path,northing [m],easting [m],depth [m],roll [deg],pitch [deg],"
            "altitude [m],timestamp [s],latitude [deg],longitude [deg]\n",
            format="oplab",
        ),
        ["o.csv", "line 1", "heading [deg]"],
    ),
    "csv-no-position": (
        lambda t: nav(t, "n.csv", "timestamp,depth,roll,pitch,heading\n1,1,0,0,0\n", format="csv"),
        ["n.csv", "no position columns", "northing+easting"],
    ),
    "csv-unknown-field": (
        lambda t: nav(t, "n.csv", CSV_HEAD, format="csv", columns={"yaw": "h"}),
        ["n.csv", "unknown navigation field", "yaw"],
    ),
    "csv-mapped-column-absent": (
        lambda t: nav(t, "n.csv", CSV_HEAD, format="csv", columns={"heading": "hdg"}),
        ["n.csv", "'hdg'", "heading"],
    ),
    # calibration
    "opencv-no-matrix": (
        lambda t: cal(
            t,
            "c.json",
            '{"image_size": [10, 10], "K": null}'.replace('"K": null', '"camera_matrix_typo": 1'),
        ),
        ["c.json", "camera"],
    ),
    "opencv-k-8-values": (
        lambda t: cal(t, "c.json", '{"camera_matrix": [1,0,0,0,1,0,0,0], "image_size": [10, 10]}'),
        ["c.json", "8 values", "9 values"],
    ),
    "opencv-no-size": (
        lambda t: cal(t, "c.json", '{"camera_matrix": [[1,0,0],[0,1,0],[0,0,1]]}'),
        ["c.json", "image size", "image_width"],
    ),
    "opencv-negative-focal": (
        lambda t: cal(
            t, "c.json", '{"camera_matrix": [[-5,0,0],[0,1,0],[0,0,1]], "image_size": [10, 10]}'
        ),
        ["c.json", "fx, fy > 0"],
    ),
    "opencv-yaml-non-numeric": (
        lambda t: cal(
            t,
            "c.yaml",
            "%YAML:1.0\n---\nimage_width: 10\nimage_height: 10\n"
            "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [ x, 0., 1., 0., 1., 1., 0., 0., 1. ]\n",
        ),
        ["c.yaml", "OpenCV"],
    ),
    "acfr-calib-incomplete": (
        lambda t: cal(t, "s.calib", " ".join(["1"] * 26)),
        ["s.calib", "26 numbers", "27 numbers per camera"],
    ),
    "metashape-not-xml": (
        lambda t: cal(t, "cameras.xml", "<document><chunk>", format="metashape"),
        ["cameras.xml", "not valid XML"],
    ),
    "metashape-k4": (
        lambda t: cal(
            t,
            "cameras.xml",
            __import__("conftest").metashape_xml(k4=0.1),
            crs=parse_crs(32755),
        ),
        ["cameras.xml", "k4", "Brown model"],
    ),
    "colmap-unsupported-model": (
        lambda t: cal(t, "cameras.txt", "1 FISHEYE 10 10 1 2 3 4\n"),
        ["cameras.txt", "line 1", "FISHEYE", "not supported"],
    ),
    "colmap-bad-params": (
        lambda t: cal(t, "cameras.txt", "1 PINHOLE 10 10 1 2 3\n"),
        ["cameras.txt", "line 1", "PARAMS", "fx fy cx cy"],
    ),
    # meshes and rasters
    "mesh-garbage": (
        lambda t: (t / "m.ply").write_bytes(b"ply\ngarbage\x00\x01") and read_mesh(t / "m.ply"),
        ["m.ply", "mesh"],
    ),
    "mesh-extension": (
        lambda t: (t / "m.xyz").write_text("1 2 3") and read_mesh(t / "m.xyz"),
        ["m.xyz", ".xyz"],
    ),
    "raster-no-crs": (lambda t: open_raster(geotiff(t / "r.tif", crs=None)), ["r.tif", "no CRS"]),
    "raster-geographic": (
        lambda t: open_raster(geotiff(t / "r.tif", "EPSG:4326")),
        ["r.tif", "not projected"],
    ),
    # annotations
    "coco-malformed": (
        lambda t: ann(t, "a.json", '{"images": [\n  {"id": 1,}\n]}', format="coco"),
        ["a.json", "line 2", "JSON"],
    ),
    "coco-missing-key": (
        lambda t: ann(t, "a.json", json.dumps({"images": [], "annotations": []}), format="coco"),
        ["a.json", "categories"],
    ),
    "biigle-missing-columns": (
        lambda t: ann(t, "b.csv", "label_name,filename\nx,y\n", format="biigle"),
        ["b.csv", "line 1", "shape_name", "points"],
    ),
    "squidle-no-media": (
        lambda t: ann(t, "s.csv", "label.name,point.x,point.y\na,0.1,0.1\n"),
        ["s.csv", "media"],
    ),
    "points-bad-box-size": (
        lambda t: ann(t, "p.csv", "image_id,u,v,label\na,1,1,x\n", box_size_px=-3),
        ["p.csv", "box_size_px", "positive"],
    ),
    "inspect-unknown": (
        lambda t: (t / "notes.txt").write_text("hello") and inspect_file(t / "notes.txt"),
        ["notes.txt", "not a file reefcensus"],
    ),
    # survey.toml
    "toml-invalid": (lambda t: survey(t, "[survey\n"), ["survey.toml", "not valid TOML"]),
    "toml-unknown-key": (
        lambda t: survey(t, '[survey]\ncrss = "EPSG:32755"\n'),
        ["survey.toml", "survey.crss", "unknown key"],
    ),
    "toml-wrong-type": (
        lambda t: survey(
            t, TOML_OK.replace('format = "csv"', 'format = "csv"\nextrapolate = "maybe"')
        ),
        ["survey.toml", "navigation.extrapolate", "maybe"],
    ),
    "toml-bad-format-name": (
        lambda t: survey(t, TOML_OK.replace('"csv"', '"gpx"')),
        ["survey.toml", "navigation.format", "gpx"],
    ),
    "toml-missing-mesh": (
        lambda t: survey(
            t, TOML_OK.replace('crs = "EPSG:32755"', 'crs = "EPSG:32755"\nmesh = "no.ply"')
        ),
        ["survey.toml", "survey.mesh", "no.ply"],
    ),
    "toml-unknown-crs": (
        lambda t: survey(t, TOML_OK.replace("EPSG:32755", "EPSG:999999")),
        ["survey.toml", "survey.crs", "unknown CRS"],
    ),
    "toml-geographic-crs": (
        lambda t: survey(t, TOML_OK.replace("EPSG:32755", "EPSG:4326")),
        ["survey.toml", "survey.crs", "not projected"],
    ),
    "toml-no-crs": (
        lambda t: survey(t, TOML_OK.replace('crs = "EPSG:32755"', "")),
        ["survey.toml", "survey.crs", "origin_latitude"],
    ),
    "toml-raster-crs-mismatch": (
        lambda t: (
            geotiff(t / "d.tif", "EPSG:32756")
            and survey(
                t, TOML_OK.replace('crs = "EPSG:32755"', 'crs = "EPSG:32755"\ndem = "d.tif"')
            )
        ),
        ["d.tif", "survey.dem", "differs from the survey CRS"],
    ),
    "toml-bad-rotation": (
        lambda t: survey(t, TOML_OK + "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]\n"),
        ["survey.toml", "cameras.0.rotation", "not a rotation"],
    ),
    "toml-duplicate-camera": (
        lambda t: survey(t, TOML_OK + '[[cameras]]\nid = "down"\ncalibration = "cam.json"\n'),
        ["survey.toml", "cameras.1.id", "duplicate camera id"],
    ),
    "toml-no-images": (
        lambda t: survey(t, TOML_OK),
        ["survey.toml", "images.list", "names no images"],
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_a_clear_error(case, tmp_path):
    make, expected = CASES[case]
    with pytest.raises(InputError) as exc:
        make(tmp_path)
    message = str(exc.value)
    for fragment in expected:
        assert fragment in message, f"{fragment!r} not in: {message}"
