"""The real-file corpus (tests/data/real/, sources in SOURCES.md): what `inspect` reports for
each file written by other software, against facts counted independently of reefcensus —
PLY/OFF headers and OBJ ``v``/``f`` lines counted by hand (quads are two triangles), GeoTIFF
sizes and CRSs as GDAL's own test suites state them, calibration values read off the files'
text, annotation rows counted in the files; COLMAP binary models parsed here with ``struct``
from COLMAP's documented layout, COCO segmentations boxed by pycocotools, VIAME rows read
with the csv module."""

from __future__ import annotations

import csv
import io
import json
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from reefcensus.cli import app
from reefcensus.errors import InputError
from reefcensus.formats import read_annotations, read_calibration
from reefcensus.formats.colmap import reprojection_note
from reefcensus.formats.inspect import inspect_file
from reefcensus.formats.mesh import read_mesh

REAL = Path(__file__).parents[1] / "data" / "real"

#: file -> {summary key: expected}; counted from the files (see module docstring)
FACTS: dict[str, dict] = {
    # meshes: (vertices, triangles) from the header / v and f lines
    "trimesh_fuze.ply": {"format": "ply", "vertices": 502, "triangles": 1000},
    "trimesh_BoxTextured.ply": {"format": "ply", "vertices": 24, "triangles": 12},
    "trimesh_tet.ply": {"format": "ply", "vertices": 4, "triangles": 4},
    "trimesh_plane.ply": {"format": "ply", "vertices": 4, "triangles": 2},  # one quad
    "trimesh_reference.ply": {"format": "ply", "vertices": 845, "triangles": 1610},
    "trimesh_sphere.ply": {"format": "ply", "vertices": 642, "triangles": 1280},
    "trimesh_box.obj": {"format": "obj", "vertices": 8, "triangles": 12},  # 6 quads
    "trimesh_cubevt.obj": {"format": "obj", "vertices": 24, "triangles": 12},
    "trimesh_textured_tetrahedron.obj": {"format": "obj", "vertices": 4, "triangles": 4},
    "trimesh_comments.off": {"format": "off", "vertices": 8, "triangles": 12},
    "trimesh_20mm-xyz-cube.stl": {"format": "stl", "triangles": 260, "vertices": 780},
    "mcap_coral_colony.ply": {"format": "ply", "vertices": 5568, "triangles": 10939},
    # rasters
    "horseshoe_dem.tif": {"width": 800, "height": 800, "bands": 1, "nodata_fraction": 0.0},
    "rasterio_byte.tif": {"width": 20, "height": 20, "bands": 1, "crs": "EPSG:26711"},
    "rasterio_RGBA.uint16.tif": {"width": 634, "height": 411, "bands": 4, "crs": "EPSG:32612"},
    "rasterio_alpha.tif": {"width": 1223, "height": 1223, "bands": 4, "crs": "EPSG:3857"},
    "rasterio_rgb-byte-tenth.tif": {"width": 79, "height": 71, "bands": 3},
    "rasterio_float_raster_with_nodata.tif": {"width": 13, "height": 12, "bands": 1},
    "rasterio_test_esri_wkt.tif": {"width": 2, "height": 2, "crs": "ESRI:102039"},
    "rasterio_corrupt.tif": {"width": 1024, "height": 1024, "bands": 3},
    "rasterio_float.tif": {"width": 3, "height": 2, "not_usable": "raster has no CRS"},
    "rasterio_float32.tif": {"width": 3, "height": 2, "not_usable": "raster has no CRS"},
    "rasterio_float_nan.tif": {"width": 3, "height": 2, "not_usable": "raster has no CRS"},
    "rasterio_rotated.tif": {"width": 10, "height": 15, "not_usable": "raster has no CRS"},
    "rasterio_world.byte.tif": {
        "width": 2880,
        "height": 1200,
        "not_usable": "raster CRS EPSG:4326 is not projected",
    },
    # calibration: (camera id, width, height, fx) read off the files
    "ros_fisheye_ref_mono_ost.yaml": {
        "cameras": [("ros_fisheye_ref_mono_ost", 800, 503, 290.050152)]
    },
    "ros_fisheye_ref_stereo_left.yaml": {
        "cameras": [("ros_fisheye_ref_stereo_left", 800, 503, 290.738946)]
    },
    "ros_fisheye_ref_stereo_right.yaml": {
        "cameras": [("ros_fisheye_ref_stereo_right", 800, 503, 290.519306)]
    },
    "ros_camera_info_manager_test_calibration.yaml": {
        "cameras": [("ros_camera_info_manager_test_calibration", 640, 480, 1168.68)]
    },
    "opencv_tutorial_camera_charuco.yml": {
        "cameras": [("opencv_tutorial_camera_charuco", 640, 480, 452.51072219637672)]
    },
    # OpenCV files without an image size: intrinsics only, and saying so
    "opencv_tutorial_camera_params.yml": {"cameras": [], "missing": "image size"},
    "opencv_stereo_intrinsics.yml": {
        "format": "opencv-stereo",
        "cameras": [],
        "missing": "image size",
    },
    # Metashape 2.0.2 export: 399 <camera>s, 2 without <transform>; two sensors (f read off)
    "kintsugi3d_rodin_cameras.xml": {
        "format": "metashape",
        "rows": 397,
        "rejected": 2,
        "georeferenced": False,
        "cameras": [("0", 8688, 5792, 5998.2593261967422), ("1", 8688, 5792, 12665.259988326428)],
    },
    # annotations: data rows counted in the files
    "dive_viame.csv": {"format": "viame", "rows": 40, "rejected": 0, "images": 14},
    "cocoapi_instances_val2014_fakebbox100_results.json": {
        "format": "coco-results",
        "rows": 734,
        "rejected": 0,
        "images": 99,
    },
    # the same 734 results as RLE segmentations without a bbox (boxes: pycocotools, below)
    "cocoapi_instances_val2014_fakesegm100_results.json": {
        "format": "coco-results",
        "rows": 734,
        "rejected": 0,
        "images": 99,
    },
    # 125 keypoint results; one has all 17 keypoints at one spot (a 0 x 0 box, rejected)
    "cocoapi_person_keypoints_val2014_fakekeypoints100_results.json": {
        "format": "coco-results",
        "rows": 124,
        "rejected": 1,
    },
    # VIAME's own example CSVs: data lines (not '#') counted in the files
    "viame_annotation_and_visualization_example_detections.csv": {
        "format": "viame",
        "rows": 992,
        "rejected": 0,
        "labels": {"fish": 602, "scallop": 390},
    },
    "viame_object_detector_training_groundtruth_arctic_seal_16bit.csv": {
        "format": "viame",
        "rows": 4,
        "images": 2,
    },
    "viame_scoring_and_evaluation_detections.csv": {"format": "viame", "rows": 110},
    # line 40's box starts at x = -6.6: outside the image, rejected with that reason
    "viame_scoring_and_evaluation_groundtruth.csv": {
        "format": "viame",
        "rows": 50,
        "rejected": 1,
    },
    "viame_search_and_rapid_model_generation_query_box.csv": {"format": "viame", "rows": 1},
    # frame-level labels with a (poly) attribute column
    "viame_frame_level_classification_fish_no_fish.csv": {
        "format": "viame",
        "rows": 21,
        "labels": {"has_fish": 12, "no_fish": 9},
    },
    # BIIGLE image annotation report (biigler's example, trimmed): 1,127 rows, none lost; 39
    # shapes pass the image edge and are clipped (tests/test_biigle.py counts them)
    "biigler_ex_annotation_report.csv": {"format": "biigle", "rows": 1127, "rejected": 0},
    # Squidle+ flat annotation-set export: 22 points, 8 labels (tests/test_squidle.py)
    "squidle_scivision_annotations_artificial_objects.csv": {
        "format": "squidle",
        "rows": 22,
        "rejected": 0,
        "labels": {
            "drop weight": 8,
            "abandoned research equipment": 4,
            "footprint": 3,
            "weight": 2,
            "equipment": 2,
            "cable": 1,
            "marine organism": 1,
            "trawl mark": 1,
        },
    },
    # PDAL's PLY writer (float64 vertices); 4 vertices, 2 faces in the header
    "pdal_mesh.ply": {"format": "ply", "vertices": 4, "triangles": 2},
    "pdal_mesh_fixed.ply": {"format": "ply", "vertices": 4, "triangles": 2},
    # COLMAP binary models: counts from the struct parse below (one model read from any of
    # its files); the second and third are a cameras.bin alone (see SOURCES.md)
    "colmap_nerfstudio_fork/cameras.bin": {"format": "colmap", "rows": 8, "points3D": 10160},
    "colmap_nerfstudio_fork/images.bin": {"format": "colmap", "rows": 8, "points3D": 10160},
    "colmap_nerfstudio_fork/points3D.bin": {"format": "colmap", "rows": 8, "points3D": 10160},
    "colmap_splatam_fork/cameras.bin": {"format": "colmap", "rows": 50, "points3D": 5255},
    "colmap_splatam_fork/images.bin": {"format": "colmap", "rows": 50, "points3D": 5255},
    "colmap_splatam_fork/points3D.bin": {"format": "colmap", "rows": 50, "points3D": 5255},
    "colmap_tensorf_fork/cameras.bin": {"format": "colmap", "rows": 0},
    "colmap_snowmiku/cameras.bin": {"format": "colmap", "rows": 0},
}

#: real files reefcensus refuses, and what the one error line must say
REFUSED: dict[str, str] = {
    # point clouds: PLY headers with vertices and no face element (or 0 faces)
    "snowmiku_colmap_points3D.ply": "announces 25784 vertices and no faces: a point cloud",
    "pdal_simple_text.ply": "announces 3 vertices and no faces: a point cloud",
    "pdal_text_extradim.ply": "announces 1 vertex and no faces: a point cloud",
    "pdal_no_vertex.ply": "announces no vertices and no faces",
    # captions, not detections: neither a COCO instances file nor a results list of boxes
    "cocoapi_captions_val2014_fakecap_results.json": "not a file reefcensus recognises",
}


def test_every_corpus_file_has_facts_and_a_source():
    files = sorted(
        p.relative_to(REAL).as_posix()
        for p in REAL.rglob("*")
        if p.is_file() and p.name != "SOURCES.md" and p.relative_to(REAL).parts[0] != "aquarium"
    )
    # the aquarium photographs are one data set, read as a whole (its facts are checked in
    # tests/formats/test_formats_yolo_aquarium.py, its source is a section of SOURCES.md)
    assert "`aquarium/`" in (REAL / "SOURCES.md").read_text()
    assert len(files) >= 54
    assert sorted(FACTS | REFUSED) == files
    sources = (REAL / "SOURCES.md").read_text()
    for name in files:
        assert f"`{name}`" in sources, f"{name} has no row in SOURCES.md"
    # small enough to ship: 1.1 MB of software-written files, the 2.4 MB and 2.4 MB COLMAP
    # models, the 0.7 MB COLMAP point cloud, the Metashape exports and the 1.8 MB habtools
    # DEM and mesh; no file over 2 MB
    assert sum((REAL / name).stat().st_size for name in files) < 12_000_000
    # and the aquarium subset under the 20 MB issue 27 allows a real-imagery benchmark
    aquarium = [p for p in (REAL / "aquarium").rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in aquarium) < 20_000_000
    assert max(p.stat().st_size for p in REAL.rglob("*") if p.is_file()) < 2_000_000


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_refused_files_get_one_error_line_naming_why(name):
    with pytest.raises(InputError, match=REFUSED[name]):
        inspect_file(REAL / name, show_progress=False)
    result = CliRunner().invoke(app, ["inspect", str(REAL / name)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(REAL / name) in lines[0]


@pytest.mark.parametrize("name", sorted(FACTS))
def test_inspect_gives_the_counted_facts(name):
    summary = inspect_file(REAL / name, show_progress=False)
    for key, expected in FACTS[name].items():
        got = summary[key]
        if key == "cameras":
            got = [(c["camera_id"], c["width"], c["height"], c["fx"]) for c in got]
            assert len(got) == len(expected)
            for g, e in zip(got, expected, strict=True):
                assert g[:3] == e[:3] and g[3] == pytest.approx(e[3], rel=1e-12)
        else:
            assert got == expected, f"{name}: {key} = {got!r}, expected {expected!r}"


def test_textured_ply_keeps_the_files_vertices_in_order():
    # fuze.ply's first vertex record (binary little endian float32 x y z after the header)
    raw = (REAL / "trimesh_fuze.ply").read_bytes()
    body = raw[raw.index(b"end_header\n") + len(b"end_header\n") :]
    first = np.frombuffer(body[:12], dtype="<f4")
    mesh = read_mesh(REAL / "trimesh_fuze.ply")
    np.testing.assert_array_equal(mesh.vertices[0], first)
    assert len(mesh.vertices) == 502


def test_obj_quads_keep_the_eight_corners():
    mesh = read_mesh(REAL / "trimesh_box.obj")
    # box.obj's v lines, in order, and its first face "f 1/1/1 5/2/1 7/3/1 3/4/1"
    np.testing.assert_array_equal(mesh.vertices[0], [1, 1, -1])
    np.testing.assert_array_equal(mesh.vertices[-1], [-1, -1, 1])
    np.testing.assert_array_equal(mesh.faces[:2], [[0, 4, 6], [0, 6, 2]])


def test_stereo_sample_with_the_image_size():
    r = read_calibration(REAL / "opencv_stereo_intrinsics.yml", image_size=(640, 480))
    left, right = r.meta["cameras"]
    assert (left.camera_id, right.camera_id) == ("left", "right")
    assert left.fx == pytest.approx(5.3480326845051309e02)
    assert right.cx == pytest.approx(3.3455744527912015e02)
    np.testing.assert_allclose(
        left.distortion, [2.9589439552724328e-01, -1.0354662043042675, 0, 0, 0]
    )


def test_stereo_sample_without_a_size_is_a_clear_error():
    with pytest.raises(InputError, match="image size"):
        read_calibration(REAL / "opencv_stereo_intrinsics.yml")


def test_ros_four_coefficients_and_k3_zero():
    (cam,) = read_calibration(REAL / "ros_fisheye_ref_mono_ost.yaml").meta["cameras"]
    np.testing.assert_allclose(cam.distortion, [-0.030464, -0.019695, 0.002098, 0.001030, 0])
    assert (cam.cx, cam.cy) == (399.938345, 273.885669)


def test_viame_first_track_and_label():
    t = read_annotations(REAL / "dive_viame.csv").table
    first = t.iloc[0]
    # "1,20171027.214851.949.029396.png,0,77,326,418,612,0.894123,-1,seriola,0.894123,..."
    assert (first.track_id, first.label, first.score) == (1, "seriola", 0.894123)
    assert (first.xmin, first.ymin, first.xmax, first.ymax) == (76.5, 325.5, 417.5, 611.5)
    assert sorted(t["track_id"].unique()) == [1, 2, 3, 4]


def test_coco_results_list_first_box():
    rows = json.loads((REAL / "cocoapi_instances_val2014_fakebbox100_results.json").read_text())
    t = read_annotations(REAL / "cocoapi_instances_val2014_fakebbox100_results.json").table
    assert len(t) == len(rows) == 734
    x, y, w, h = rows[0]["bbox"]
    first = t.iloc[0]
    assert (first.image_id, first.label, first.score) == ("42", "18", 0.236)
    assert first.xmin == pytest.approx(x - 0.5) and first.ymax == pytest.approx(y + h - 0.5)
    assert first.xmax == pytest.approx(x + w - 0.5)


def test_corrupt_tiles_pass_only_a_shallow_inspect():
    assert inspect_file(REAL / "rasterio_corrupt.tif", show_progress=False)["width"] == 1024
    with pytest.raises(InputError) as exc:
        inspect_file(REAL / "rasterio_corrupt.tif", deep=True, show_progress=False)
    # rasterio's corrupt.tif: the (1, 1) tile of each of its 3 bands is damaged; 12 tiles
    assert "3 of 12 blocks cannot be read" in str(exc.value)
    assert "band 1, window col 512, row 512, 512 x 512 px" in str(exc.value)


def test_good_rasters_pass_a_deep_inspect():
    s = inspect_file(REAL / "rasterio_byte.tif", deep=True, show_progress=False)
    assert s["blocks_checked"] == 1


# ------------------------------------------------------------------ Metashape 2.x, real export
def _similarity(t):
    R = np.array(t.findtext("rotation").split(), float).reshape(3, 3)
    T = np.array(t.findtext("translation").split(), float)
    return float(t.findtext("scale") or 1.0), R, T


def _metashape_by_definition(path):
    """Camera centres of a Metashape 2.x cameras.xml as Metashape defines them, written here
    apart from reefcensus: each aligned camera's <transform> (camera -> component) is placed
    by its component's <transform> (component -> world) alone; the chunk <transform> is
    only used for a camera without a component.  ``{label: (centre, sensor_id)}``."""
    chunk = ET.parse(path).getroot().find("chunk")
    comps = {
        c.get("id"): _similarity(c.find("transform"))
        for c in chunk.iter("component")
        if c.find("transform") is not None
    }
    chunk_sim = _similarity(chunk.find("transform"))
    out = {}
    for cam in chunk.find("cameras").iter("camera"):
        if cam.find("transform") is None:
            continue
        M = np.array(cam.findtext("transform").split(), float).reshape(4, 4)
        s, R, T = comps.get(cam.get("component_id"), chunk_sim)
        out[cam.get("label")] = (s * R @ M[:3, 3] + T, cam.get("sensor_id"))
    return out


def test_metashape2_real_export_places_each_camera_once():
    path = REAL / "kintsugi3d_rodin_cameras.xml"
    chunk = ET.parse(path).getroot().find("chunk")
    # the file itself: the chunk transform is the active component's written again
    comp_t = chunk.find("components/component/transform")
    assert [e.text for e in chunk.find("transform")] == [e.text for e in comp_t]
    r = read_calibration(path)
    assert r.meta["chunk_transform"].startswith("a copy of the active component's")
    truth = _metashape_by_definition(path)
    assert sorted(r.table["image"]) == sorted(truth)
    for row in r.table.itertuples():
        centre, sensor_id = truth[row.image]
        np.testing.assert_allclose([row.x, row.y, row.z], centre, rtol=0, atol=1e-9)
        assert row.camera_id == sensor_id
    # per sensor, as many images as the file's aligned cameras name it
    counts = r.table["camera_id"].value_counts().to_dict()
    assert counts == {sid: sum(s == sid for _, s in truth.values()) for sid in ("0", "1")}


def test_metashape2_real_export_gives_each_image_its_own_sensor(tmp_path):
    from reefcensus.survey import load_survey

    path = REAL / "kintsugi3d_rodin_cameras.xml"
    f_of = {
        s.get("id"): float(s.findtext("calibration/f"))
        for s in ET.parse(path).getroot().iter("sensor")
    }
    truth = _metashape_by_definition(path)
    toml = tmp_path / "survey.toml"
    toml.write_text(
        "[survey]\norigin_latitude = 0\norigin_longitude = 0\n"
        f'[navigation]\npath = "{path}"\nformat = "metashape"\n'
        f'[[cameras]]\nid = "canon"\ncalibration = "{path}"\n'
    )
    s = load_survey(toml)
    assert sorted(s.cameras) == ["canon-0", "canon-1"]
    assert len(s.images) == len(truth)
    for img in s.images.itertuples():
        sensor_id = truth[img.path][1]
        assert img.camera_id == f"canon-{sensor_id}"
        assert s.cameras[img.camera_id].fx == pytest.approx(f_of[sensor_id], rel=1e-12)


# --------------------------------------------------------------------------- COLMAP binary
def _colmap_cameras(path: Path) -> dict[int, tuple[str, int, int, list[float]]]:
    """cameras.bin by COLMAP's documented layout (doc/format.rst): uint64 count, then per
    camera int32 id, int32 model id, uint64 width, uint64 height, float64 params."""
    n_params = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12}
    f = io.BytesIO(path.read_bytes())
    (n,) = struct.unpack("<Q", f.read(8))
    out = {}
    for _ in range(n):
        cid, model, w, h = struct.unpack("<iiQQ", f.read(24))
        k = n_params[model]
        out[cid] = (model, w, h, list(struct.unpack(f"<{k}d", f.read(8 * k))))
    assert f.read() == b""
    return out


def _colmap_images(path: Path) -> list[dict]:
    """images.bin: uint64 count, then per image int32 id, float64 qw qx qy qz tx ty tz,
    int32 camera id, NUL-terminated name, uint64 m, m x (float64 x, float64 y, int64 id)."""
    f = io.BytesIO(path.read_bytes())
    (n,) = struct.unpack("<Q", f.read(8))
    out = []
    for _ in range(n):
        iid, *qt, cid = struct.unpack("<i7di", f.read(64))
        name = b""
        while (c := f.read(1)) != b"\x00":
            name += c
        (m,) = struct.unpack("<Q", f.read(8))
        pts = [struct.unpack("<ddq", f.read(24)) for _ in range(m)]
        out.append({"id": iid, "q": qt[:4], "t": qt[4:], "camera": cid, "name": name.decode()})
        out[-1]["points2D"] = pts
    assert f.read() == b""
    return out


def _colmap_points(path: Path) -> dict[int, tuple[tuple[float, ...], float, int]]:
    """points3D.bin: uint64 count, then per point uint64 id, float64 xyz, uint8 rgb,
    float64 error, uint64 track length, track x (int32 image id, int32 point2D index)."""
    f = io.BytesIO(path.read_bytes())
    (n,) = struct.unpack("<Q", f.read(8))
    out = {}
    for _ in range(n):
        pid, x, y, z, _r, _g, _b, err, length = struct.unpack("<Q3d3BdQ", f.read(51))
        f.read(8 * length)
        out[pid] = ((x, y, z), err, length)
    assert f.read() == b""
    return out


def _rotation(q) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z), written out."""
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize(
    "model",
    ["colmap_nerfstudio_fork", "colmap_splatam_fork", "colmap_tensorf_fork", "colmap_snowmiku"],
)
def test_colmap_binary_cameras_match_the_documented_layout(model):
    truth = _colmap_cameras(REAL / model / "cameras.bin")
    cams = {c.camera_id: c for c in read_calibration(REAL / model / "cameras.bin").meta["cameras"]}
    assert sorted(cams) == sorted(str(c) for c in truth)
    for cid, (model_id, w, h, p) in truth.items():
        cam = cams[str(cid)]
        assert (cam.width, cam.height) == (w, h)
        # SIMPLE_PINHOLE (0), SIMPLE_RADIAL (2), RADIAL (3): f, cx, cy, ...; PINHOLE (1) and
        # OPENCV (4): fx, fy, cx, cy, ... (COLMAP's src/colmap/sensor/models.h)
        f, fy, cx, cy = (p[0], p[0], p[1], p[2]) if model_id in (0, 2, 3) else p[:4]
        # COLMAP's pixel origin is a corner, OpenCV's a pixel centre: half a pixel apart
        assert (cam.fx, cam.fy, cam.cx, cam.cy) == (f, fy, cx - 0.5, cy - 0.5)
        k1 = p[3] if model_id in (2, 3) else p[4] if model_id == 4 else 0.0
        assert cam.distortion[0] == k1
        if model_id == 4:  # OPENCV: k1 k2 p1 p2, OpenCV's own order
            assert cam.distortion.tolist() == [*p[4:8], 0.0]


#: the two complete binary models: (images, observations, COLMAP's own mean error) counted by
#: the struct parse above, and the first image's name read from images.bin by hand
COMPLETE_MODELS = ["colmap_nerfstudio_fork", "colmap_splatam_fork"]


def test_the_splatam_model_by_hand():
    """One record of each file decoded byte by byte: cameras.bin holds 1 camera, model 4
    (OPENCV), 640 x 480; images.bin's first image (id 50) is "9.307.png" on camera 1, its
    centre -R(q)^T t; the model has 50 images and 5,255 points (the counts at the start of
    images.bin and points3D.bin)."""
    d = REAL / "colmap_splatam_fork"
    raw = (d / "cameras.bin").read_bytes()
    assert len(raw) == 8 + 24 + 8 * 8  # one camera, 8 parameters
    assert struct.unpack_from("<QiiQQ", raw) == (1, 1, 4, 640, 480)
    raw = (d / "images.bin").read_bytes()
    assert struct.unpack_from("<Qi", raw) == (50, 50)  # 50 images, the first has id 50
    qw, qx, qy, qz, *t = struct.unpack_from("<7d", raw, 12)
    centre = -Rotation.from_quat([qx, qy, qz, qw]).as_matrix().T @ np.array(t)
    name_at = 8 + 4 + 7 * 8 + 4  # count, image id, qvec + tvec, camera id
    assert struct.unpack_from("<i", raw, name_at - 4) == (1,)
    assert raw[name_at : raw.index(b"\0", name_at)] == b"9.307.png"
    assert struct.unpack_from("<Q", (d / "points3D.bin").read_bytes()) == (5255,)
    r = read_calibration(d / "images.bin")
    assert (len(r.table), r.table["image"].iloc[0], r.table["camera_id"].iloc[0]) == (
        50,
        "9.307.png",
        "1",
    )
    assert r.meta["points3D"] == 5255
    np.testing.assert_allclose(r.table[["x", "y", "z"]].iloc[0], centre, atol=1e-12)


@pytest.mark.parametrize("model", COMPLETE_MODELS)
def test_colmap_binary_poses_and_the_reprojection_self_check(model):
    d = REAL / model
    images, points = _colmap_images(d / "images.bin"), _colmap_points(d / "points3D.bin")
    r = read_calibration(d / "images.bin")
    assert r.table["image"].tolist() == [im["name"] for im in images]
    for im, (_, row) in zip(images, r.table.iterrows(), strict=True):
        R = _rotation(im["q"])  # world to camera
        np.testing.assert_allclose([row.x, row.y, row.z], -R.T @ im["t"], atol=1e-12)
        np.testing.assert_allclose(row.R_world_from_camera, R.T, atol=1e-12)
    rep = r.meta["reprojection"]
    observed = sum(1 for im in images for *_, pid in im["points2D"] if pid >= 0)
    assert rep["observations"] == observed == sum(p[2] for p in points.values())
    colmap_mean = sum(e * n for _, e, n in points.values()) / sum(n for *_, n in points.values())
    assert rep["colmap_mean_px"] == pytest.approx(colmap_mean, rel=1e-12)
    # the cameras and poses as read reproject COLMAP's points with COLMAP's own error: to
    # 1e-6 px for the SIMPLE_RADIAL model, to 2e-4 px for the OPENCV one (1.28878 px against
    # the 1.28897 px stored in points3D.bin)
    assert rep["mean_px"] == pytest.approx(colmap_mean, abs=1e-3)
    assert rep["consistent"] and rep["not_projected"] == 0
    s = inspect_file(d / "cameras.bin", show_progress=False)
    assert s["reprojection"] == rep and s["points3D"] == len(points)
    assert reprojection_note(rep) == (
        f"COLMAP model: {observed} observations reprojected with a mean error of "
        f"{colmap_mean:.3g} px (COLMAP's own: {colmap_mean:.3g} px)"
    )


def test_the_self_check_catches_a_reader_wrong_about_the_transform(tmp_path):
    """The same model with every pose written camera-to-world (the transform a careless
    reader or writer gets backwards): read as it is, its points land far from where COLMAP
    saw them, and the summary says so."""
    d = REAL / "colmap_nerfstudio_fork"
    for name in ("cameras.bin", "points3D.bin"):
        (tmp_path / name).write_bytes((d / name).read_bytes())
    data = bytearray((d / "images.bin").read_bytes())
    at = 8
    for im in _colmap_images(d / "images.bin"):
        R = _rotation(im["q"])
        t_inv = -R.T @ np.asarray(im["t"])
        w, x, y, z = im["q"]
        struct.pack_into("<7d", data, at + 4, w, -x, -y, -z, *t_inv)  # the inverse pose
        at += 64 + len(im["name"]) + 1 + 8 + 24 * len(im["points2D"])
    (tmp_path / "images.bin").write_bytes(bytes(data))
    rep = read_calibration(tmp_path / "cameras.bin").meta["reprojection"]
    assert rep["consistent"] is False
    assert rep["not_projected"] > 0 or rep["mean_px"] > 100 * rep["colmap_mean_px"]
    assert "they differ by more than 0.05 px" in reprojection_note(rep)


def test_colmap_binary_truncated_is_one_clear_error(tmp_path):
    d = REAL / "colmap_nerfstudio_fork"
    (tmp_path / "cameras.bin").write_bytes((d / "cameras.bin").read_bytes())
    (tmp_path / "images.bin").write_bytes((d / "images.bin").read_bytes()[:100_000])
    with pytest.raises(InputError, match=r"images\.bin.*file ends at byte 100000 inside image"):
        read_calibration(tmp_path / "cameras.bin")


# --------------------------------------------------------------------------- PLY point clouds
def test_a_colmap_point_cloud_holds_its_vertices_and_is_refused_for_that_reason():
    raw = (REAL / "snowmiku_colmap_points3D.ply").read_bytes()
    body = raw[raw.index(b"end_header\n") + len(b"end_header\n") :]
    # x y z nx ny nz float32, red green blue uint8: 27 bytes a vertex, 25784 of them
    assert len(body) == 25784 * 27
    with pytest.raises(InputError, match="25784 vertices and no faces"):
        read_mesh(REAL / "snowmiku_colmap_points3D.ply")


def test_pdal_mesh_bounds_are_those_of_its_vertex_lines():
    text = (REAL / "pdal_mesh.ply").read_text().split("end_header\n")[1].split("\n")
    xyz = np.array([[float(v) for v in ln.split()] for ln in text[:4]])
    s = inspect_file(REAL / "pdal_mesh.ply", show_progress=False)
    assert s["bounds"] == {"min": xyz.min(axis=0).tolist(), "max": xyz.max(axis=0).tolist()}
    assert s["unreferenced_vertices"] == 0


# --------------------------------------------------------------------------- COCO, VIAME
def test_coco_rle_results_get_pycocotools_boxes():
    name = "cocoapi_instances_val2014_fakesegm100_results.json"
    rows = json.loads((REAL / name).read_text())
    assert all("bbox" not in r for r in rows)
    t = read_annotations(REAL / name).table
    boxes = mask_utils.toBbox([r["segmentation"] for r in rows])
    np.testing.assert_allclose(t["xmin"], boxes[:, 0] - 0.5)
    np.testing.assert_allclose(t["ymin"], boxes[:, 1] - 0.5)
    np.testing.assert_allclose(t["xmax"], boxes[:, 0] + boxes[:, 2] - 0.5)
    np.testing.assert_allclose(t["ymax"], boxes[:, 1] + boxes[:, 3] - 0.5)
    assert t["label"].tolist() == [str(r["category_id"]) for r in rows]


def test_coco_keypoint_results_get_the_box_of_their_keypoints():
    name = "cocoapi_person_keypoints_val2014_fakekeypoints100_results.json"
    rows = json.loads((REAL / name).read_text())
    r = read_annotations(REAL / name)
    kept = []
    for k, row in enumerate(rows):
        kp = np.asarray(row["keypoints"], dtype=float).reshape(-1, 3)
        lo, hi = kp[:, :2].min(axis=0), kp[:, :2].max(axis=0)
        if np.all(hi > lo):
            kept.append((lo, hi))
        else:
            assert r.rejected["field"].tolist() == [f"annotations[{k}].bbox"]
    assert len(kept) == len(r.table) == 124
    np.testing.assert_allclose(r.table[["xmin", "ymin"]], [lo - 0.5 for lo, _ in kept])
    np.testing.assert_allclose(r.table[["xmax", "ymax"]], [hi - 0.5 for _, hi in kept])


def test_coco_results_format_by_name_on_the_command_line():
    name = "cocoapi_instances_val2014_fakebbox100_results.json"
    result = CliRunner().invoke(app, ["inspect", str(REAL / name), "--format", "coco-results"])
    assert result.exit_code == 0 and "rows: 734" in result.stdout
    result = CliRunner().invoke(app, ["inspect", str(REAL / "dive_viame.csv"), "--format",
                                      "coco-results"])  # fmt: skip
    assert result.exit_code == 2 and "not a COCO results list" in result.stderr


@pytest.mark.parametrize("name", sorted(n for n in FACTS if n.startswith("viame_")))
def test_viame_examples_read_as_the_csv_module_reads_them(name):
    rows = [
        r
        for r in csv.reader((REAL / name).read_text().split("\n"))
        if r and not r[0].startswith("#")
    ]
    r = read_annotations(REAL / name)
    assert len(r.table) + len(r.rejected) == len(rows)
    rejected = set(r.rejected["line"]) if len(r.rejected) else set()
    kept = [row for n, row in enumerate(rows) if _line_of(name, row) not in rejected]
    for row, (_, got) in zip(kept, r.table.iterrows(), strict=True):
        pairs = [c.strip() for c in row[9:] if not c.strip().startswith("(")]
        best = max(zip(map(float, pairs[1::2]), pairs[0::2], strict=True))
        assert (got.track_id, got.image_file, got.label) == (int(row[0]), row[1], best[1])
        assert got.xmin == float(row[3]) - 0.5 and got.ymax == float(row[6]) - 0.5


def _line_of(name: str, row: list[str]) -> int:
    """The file line of a data row (rows are single lines in these files)."""
    lines = (REAL / name).read_text().split("\n")
    return lines.index(",".join(row)) + 1


def test_a_survey_on_a_real_colmap_model_says_its_reprojection_error(tmp_path):
    """``reefcensus info`` carries the COLMAP reader's self-check: the model's points
    reprojected with the poses as read, beside COLMAP's own mean error."""
    from reefcensus.survey import load_survey

    model = REAL / "colmap_nerfstudio_fork"
    toml = tmp_path / "survey.toml"
    toml.write_text(
        "[survey]\norigin_latitude = 0\norigin_longitude = 0\n"
        f'[navigation]\npath = "{model / "images.bin"}"\nformat = "colmap"\n'
        f'[[cameras]]\nid = "cam"\ncalibration = "{model / "cameras.bin"}"\n'
    )
    s = load_survey(toml)
    rep = s.pose_checks["reprojection"]
    assert rep["consistent"] and abs(rep["mean_px"] - rep["colmap_mean_px"]) < 0.05
    (note,) = [n for n in s.notes if n.startswith("COLMAP model")]
    assert f"{rep['mean_px']:.3g} px (COLMAP's own: {rep['colmap_mean_px']:.3g} px)" in note
