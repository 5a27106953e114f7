"""Fuzz every reader with damaged copies of its fixtures (hypothesis).

Mutations: truncation at a random offset, byte flips, a numeric field replaced by NaN, inf,
1e308, -1, an empty string, a long string or non-UTF-8 bytes, random bytes inserted.  The
only allowed outcomes are a result that keeps the documented invariants, or a
:class:`ReefcensusError` whose message is one line naming the file; each within 5 s.  Any
other exception fails the test.

Cases: at least ``REEFCENSUS_FUZZ_CASES`` in all (default 2,000, spread over the 32 seeds:
2,016 cases, 144 s on a shared 2-core machine, 41 s of it the three COLMAP binary seeds),
counted, not assumed.  Deterministic unless ``REEFCENSUS_FUZZ_RANDOM=1`` (then a fresh
draw each run; 6,000 cases took 26-60 s before the COLMAP seeds).  Marked ``slow`` so
``-m "not slow"`` leaves it out.
"""

from __future__ import annotations

import os
import re
import resource
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from reefcensus.crs import parse_crs
from reefcensus.errors import ReefcensusError
from reefcensus.formats import read_annotations, read_calibration, read_navigation
from reefcensus.formats.geotiff import raster_summary
from reefcensus.formats.inspect import inspect_file
from reefcensus.formats.mesh import read_mesh
from reefcensus.formats.tables import ReadResult
from reefcensus.formats.validate import PIXEL_TOLERANCE_PX

DATA = Path(__file__).parents[1] / "data"
REAL, REPRO = DATA / "real", DATA / "reproduced"
COLMAP_BIN = REAL / "colmap_nerfstudio_fork"  # a binary model: each file damaged in turn

ACFR_NAV = (
    "% stereo pose estimates\nORIGIN_LATITUDE  -14.688\nORIGIN_LONGITUDE 145.448\n"
    "0 1500000000.0 -14.688 145.448 0.0 0.0 10.0 0.01 -0.02 0.5 L0.tif R0.tif 2.1 1.5 0\n"
    "1 1500000001.0 -14.68791 145.448 10.0 0.0 10.5 0.0 0.0 0.6 L1.tif R1.tif 2.0 1.5 0\n"
)
OPLAB = (
    "relative_path,northing [m],easting [m],depth [m],roll [deg],pitch [deg],heading [deg],"
    "altitude [m],timestamp [s],latitude [deg],longitude [deg]\n"
    "img0.jpg,0.0,0.0,10.0,1.0,2.0,90.0,2.0,1700000000.0,-14.688,145.448\n"
    "img1.jpg,1.0,0.5,10.1,1.0,2.0,91.0,2.1,1700000001.0,-14.68799,145.44801\n"
)
CSV_NAV = (
    "timestamp,northing,easting,depth,roll,pitch,heading,altitude\n"
    "1700000000,0,0,10,1,2,90,2\n1700000001,1,0.5,10.1,1,2,91,0\n"
)
BIIGLE = (
    "annotation_label_id,label_id,label_name,label_hierarchy,user_id,firstname,lastname,"
    "image_id,filename,image_longitude,image_latitude,shape_id,shape_name,points,attributes,"
    "annotation_id,created_at\n"
    '1,2,urchin,urchin,3,A,B,4,img1.jpg,,,1,Point,"[100,200]",[],9,2024-01-01\n'
    '2,2,urchin,urchin,3,A,B,4,img1.jpg,,,4,Circle,"[50,60,10]",[],10,2024-01-01\n'
)
SQUIDLE = (
    "label.name,point.x,point.y,point.media.key,point.pose.dep,point.pose.lat,point.pose.lon\n"
    "Urchin,0.25,0.5,img1.jpg,12.5,-14.6,145.4\nKelp,0.9,0.1,img2.jpg,13.0,-14.6,145.4\n"
)
POINTS = (
    "image_id,u,v,label,score,timestamp\nimg1,10,20,urchin,0.9,1700000000\nimg2,5,5,lobster,1,\n"
)
OPENCV_JSON = (
    '{"camera_matrix": [[800, 0, 320.5], [0, 810, 240.25], [0, 0, 1]],'
    ' "distortion_coefficients": [-0.1, 0.02, 0.001, -0.002], "image_size": [640, 480]}'
)


def _reader(kind: str, **kw) -> Callable[[Path], object]:
    fn = {
        "navigation": read_navigation,
        "calibration": read_calibration,
        "annotations": read_annotations,
    }[kind]
    return lambda p: fn(p, **kw)


#: (seed name, file name, content or path, reader)
SEEDS: list[tuple[str, str, str | Path, Callable[[Path], object]]] = [
    ("acfr-nav", "stereo_pose_est.data", ACFR_NAV, _reader("navigation")),
    ("oplab", "nav.csv", OPLAB, _reader("navigation")),
    ("oplab-vehicle", "auv.csv", REPRO / "oplab_auv_ekf_vehicle.csv", _reader("navigation")),
    ("csv-nav", "nav.csv", CSV_NAV, _reader("navigation", format="csv")),
    (
        "csv-iso",
        "nav.csv",
        REPRO / "nav_iso8601.csv",
        _reader(
            "navigation",
            format="csv",
            time_format="auto",
            columns=dict(
                timestamp="time",
                northing="N",
                easting="E",
                depth="D",
                roll="r",
                pitch="p",
                heading="yaw",
                altitude="alt",
            ),
        ),
    ),
    ("opencv-yaml", "cam.yml", REAL / "opencv_tutorial_camera_charuco.yml", _reader("calibration")),
    (
        "opencv-tutorial",
        "cam.yml",
        REPRO / "opencv_tutorial_out_camera_data.yml",
        _reader("calibration"),
    ),
    (
        "opencv-stereo",
        "cam.yml",
        REAL / "opencv_stereo_intrinsics.yml",
        _reader("calibration", image_size=(640, 480)),
    ),
    (
        "ros-yaml",
        "ost.yaml",
        REAL / "ros_camera_info_manager_test_calibration.yaml",
        _reader("calibration"),
    ),
    ("opencv-json", "cam.json", OPENCV_JSON, _reader("calibration")),
    ("acfr-calib", "stereo.calib", REPRO / "acfr_stereo_count.calib", _reader("calibration")),
    ("metashape2", "cameras.xml", REPRO / "metashape2_components.xml", _reader("calibration")),
    (
        "metashape2-crs",
        "cameras.xml",
        REPRO / "metashape2_components.xml",
        _reader("calibration", crs=parse_crs("EPSG:32755")),
    ),
    ("metashape1", "cameras.xml", REPRO / "metashape1_bad_parts.xml", _reader("calibration")),
    ("metashape-rig", "cameras.xml", REPRO / "metashape2_stereo_rig.xml", _reader("calibration")),
    ("colmap-cameras", "cameras.txt", REPRO / "colmap" / "cameras.txt", _reader("calibration")),
    (
        "colmap-images",
        "images.txt",
        REPRO / "colmap" / "images.txt",
        _reader("calibration", format="colmap"),
    ),
    *(
        (f"colmap-bin-{stem}", f"{stem}.bin", COLMAP_BIN / f"{stem}.bin", _reader("calibration"))
        for stem in ("cameras", "images", "points3D")
    ),
    ("coco", "ann.json", REPRO / "coco_instances_crowd.json", _reader("annotations")),
    (
        "coco-results",
        "res.json",
        REAL / "cocoapi_instances_val2014_fakebbox100_results.json",
        _reader("annotations"),
    ),
    ("viame", "viame.csv", REAL / "dive_viame.csv", _reader("annotations")),
    ("biigle", "biigle.csv", BIIGLE, _reader("annotations")),
    ("squidle", "squidle.csv", SQUIDLE, _reader("annotations", image_size=(1000, 800))),
    ("points", "points.csv", POINTS, _reader("annotations")),
    ("ply-ascii", "m.ply", REAL / "trimesh_plane.ply", read_mesh),
    ("ply-binary", "m.ply", REAL / "trimesh_tet.ply", read_mesh),
    ("ply-textured", "m.ply", REAL / "trimesh_BoxTextured.ply", read_mesh),
    ("obj", "m.obj", REAL / "trimesh_box.obj", read_mesh),
    ("off", "m.off", REAL / "trimesh_comments.off", read_mesh),
    (
        "geotiff",
        "r.tif",
        REAL / "rasterio_byte.tif",
        lambda p: raster_summary(p, show_progress=False, deep=True),
    ),
    ("inspect-auto", "nav.csv", OPLAB, lambda p: inspect_file(p, show_progress=False)),
]

TOTAL = int(os.environ.get("REEFCENSUS_FUZZ_CASES", "2000"))
PER_SEED = -(-TOTAL // len(SEEDS))  # at least TOTAL in all
REPLACEMENTS = [b"NaN", b"nan", b"inf", b"-inf", b"1e308", b"-1", b"", b"x" * 5000, b"\xff\xfe\x00"]
NUMBER = re.compile(rb"-?\d+(\.\d+)?(e[-+]?\d+)?")


def _seed_bytes(content: str | Path) -> bytes:
    return content.read_bytes() if isinstance(content, Path) else content.encode()


@st.composite
def mutations(draw, data: bytes) -> bytes:
    kind = draw(st.sampled_from(["truncate", "flip", "field", "insert", "field", "flip"]))
    if kind == "truncate":
        return data[: draw(st.integers(0, max(0, len(data) - 1)))]
    if kind == "flip":
        out = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(out) - 1))
            out[i] ^= draw(st.integers(1, 255))
        return bytes(out)
    if kind == "insert":
        i = draw(st.integers(0, len(data)))
        return data[:i] + draw(st.binary(min_size=1, max_size=64)) + data[i:]
    numbers = list(NUMBER.finditer(data[:65536]))
    if not numbers:
        return data
    m = numbers[draw(st.integers(0, len(numbers) - 1))]
    return data[: m.start()] + draw(st.sampled_from(REPLACEMENTS)) + data[m.end() :]


def _check_result(result: object) -> None:
    """Invariants of what a reader may return (nothing silently wrong)."""
    if isinstance(result, ReadResult):
        t = result.table
        assert set(result.rejected.columns) == {"file", "line", "field", "reason"}
        if result.kind == "navigation" and len(t):
            assert np.all(np.isfinite(t["timestamp"])) and np.all(np.diff(t["timestamp"]) > 0)
            for c in ("roll", "pitch", "heading"):
                assert np.all(np.abs(t[c]) <= 2 * np.pi + 1e-9)
            alt = t["altitude"].to_numpy(float)
            assert np.all(np.isnan(alt) | (alt > 0))
        if result.kind == "annotations" and len(t):
            assert t["score"].between(0, 1).all()
            lo = -0.5 - PIXEL_TOLERANCE_PX - 1e-9
            finite = np.isfinite(t[["xmin", "ymin", "xmax", "ymax"]].to_numpy(float))
            if finite.all():
                assert (t["xmin"] >= lo).all() and (t["xmax"] >= t["xmin"]).all()
        if result.kind == "calibration":
            for cam in result.meta["cameras"]:
                assert cam.width > 0 and np.all(np.isfinite(cam.K))
            if len(t):
                assert np.all(np.isfinite(t[["x", "y", "z"]].to_numpy(float)))
    elif isinstance(result, trimesh.Trimesh):
        assert len(result.faces) and result.faces.max() < len(result.vertices)
        assert np.all(np.isfinite(result.vertices))
    else:
        assert isinstance(result, dict)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [s[0] for s in SEEDS])
def test_damaged_files_give_a_result_or_a_one_line_error(seed):
    _, name, content, reader = next(s for s in SEEDS if s[0] == seed)
    data = _seed_bytes(content)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if seed == "colmap-images":  # COLMAP reads images.txt with the cameras.txt beside it
            (folder / "cameras.txt").write_bytes((REPRO / "colmap" / "cameras.txt").read_bytes())
        if seed == "colmap-cameras":
            (folder / "images.txt").write_bytes((REPRO / "colmap" / "images.txt").read_bytes())
        if seed.startswith("colmap-bin-"):  # the model's other files, undamaged, beside it
            for other in COLMAP_BIN.iterdir():
                if other.name != name:
                    (folder / other.name).write_bytes(other.read_bytes())
        path = folder / name
        ran: list[int] = []

        @settings(
            max_examples=PER_SEED,
            deadline=None,
            database=None,
            derandomize=os.environ.get("REEFCENSUS_FUZZ_RANDOM") != "1",
            suppress_health_check=list(HealthCheck),
        )
        @given(mutations(data))
        def case(mutated: bytes) -> None:
            ran.append(1)
            path.write_bytes(mutated)
            t0 = time.perf_counter()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    result = reader(path)
            except ReefcensusError as exc:
                text = str(exc)
                assert "\n" not in text, f"multi-line error: {text!r}"
                assert name in text, f"error does not name the file: {text!r}"
            else:
                _check_result(result)
            assert time.perf_counter() - t0 < 5.0, "a read took more than 5 s"

        case()
    # hypothesis runs max_examples cases unless it rejects some (none here) or runs out of
    # distinct inputs; count them so "2,000 cases" is a fact, not a setting
    assert len(ran) >= PER_SEED, f"only {len(ran)} cases ran"
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    assert grown_mb < 500, f"peak memory grew by {grown_mb:.0f} MB"
