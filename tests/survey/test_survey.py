import numpy as np
import pandas as pd
import pytest

from reefcensus.errors import InputError
from reefcensus.formats.navigation import read_navigation
from reefcensus.frames import rotation_world_from_body
from reefcensus.survey import load_survey


def test_demo_survey_loads_with_poses(demo_survey):
    s = load_survey(demo_survey)
    nav = read_navigation(demo_survey.parent / "navigation.csv").table
    assert len(s.images) == len(nav) and len(s.rejected) == 0
    assert s.crs.to_epsg() == 32755
    assert list(s.images.columns) == [
        "image_id",
        "path",
        "timestamp",
        "camera_id",
        "x",
        "y",
        "z",
        "roll",
        "pitch",
        "heading",
        "altitude",
    ]
    truth = pd.read_csv(demo_survey.parent / "truth" / "poses.csv")
    # the file holds true headings and NED offsets; the survey turns them back into grid W
    np.testing.assert_allclose(s.images[["x", "y", "z"]], truth[["x", "y", "z"]], atol=1e-4)
    dh = np.angle(np.exp(1j * (s.images["heading"] - truth["heading"])))
    assert np.abs(dh).max() < 1e-6
    assert s.images["image_id"][0] == "img_00000"
    cam = s.cameras["down"]
    R = rotation_world_from_body(0, 0, 0)[0] @ cam.R_body_from_camera
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1])  # the camera looks down


def test_demo_info_summary(demo_survey, world):
    info = load_survey(demo_survey).info(show_progress=False)
    assert info["images"] == world["images"] == info["image_files_found"]
    assert info["mesh"]["triangles"] == world["triangles"]
    assert info["mosaic"]["width"] == 200 and info["dem"]["width"] == 80
    assert info["dem"]["nodata_fraction"] == 0.0
    assert info["time_span"]["duration_s"] == info["images"] - 1


def _write_survey(tmp_path, body: str, nav: str | None = None, images: str | None = None):
    (tmp_path / "cam.json").write_text(
        '{"camera_matrix": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]],'
        ' "distortion_coefficients": [0, 0, 0, 0], "image_size": [640, 480]}'
    )
    if nav is not None:
        (tmp_path / "nav.csv").write_text(nav)
    if images is not None:
        (tmp_path / "images.csv").write_text(images)
    p = tmp_path / "survey.toml"
    p.write_text(body)
    return p


NAV = (
    "timestamp,x,y,depth,roll,pitch,heading\n100,0,0,10,0,0,0\n101,1,0,10,0,0,0\n102,2,0,10,0,0,0\n"
)
BASE = """
[survey]
crs = "EPSG:32755"
[navigation]
path = "nav.csv"
format = "csv"
[[cameras]]
id = "down"
calibration = "cam.json"
"""


def test_image_list_interpolated_and_outside_rejected(tmp_path):
    p = _write_survey(
        tmp_path,
        BASE + '[images]\nlist = "images.csv"\n',
        NAV,
        "path,timestamp\na.jpg,100.5\nb.jpg,101.25\nc.jpg,150\nd.jpg,xx\n",
    )
    s = load_survey(p)
    assert s.images["image_id"].tolist() == ["a", "b"]
    np.testing.assert_allclose(s.images["x"], [0.5, 1.25])
    reasons = s.rejected.set_index("line")["reason"]
    assert reasons[4].startswith("no_pose") and "not a finite number" in reasons[5]
    assert len(s.images) + len(s.rejected) == 4


def test_missing_pose_error_mode(tmp_path):
    p = _write_survey(
        tmp_path,
        BASE + '[images]\nlist = "images.csv"\nmissing_pose = "error"\n',
        NAV,
        "path,timestamp\na.jpg,100.5\nc.jpg,150\n",
    )
    with pytest.raises(InputError, match="outside the navigation span"):
        load_survey(p)


def test_duplicate_image_ids_rejected(tmp_path):
    p = _write_survey(
        tmp_path,
        BASE + '[images]\nlist = "images.csv"\n',
        NAV,
        "path,timestamp\nx/a.jpg,100.5\ny/a.jpg,101\n",
    )
    s = load_survey(p)
    assert s.images["path"].tolist() == ["x/a.jpg"]
    assert "duplicate image_id 'a'" in s.rejected["reason"][0]


def test_local_frame_from_origin(tmp_path):
    body = BASE.replace('crs = "EPSG:32755"', "origin_latitude = -14.7\norigin_longitude = 145.4")
    nav = NAV.replace("x,y", "easting,northing")
    p = _write_survey(tmp_path, body, nav)
    with pytest.raises(InputError, match="names no images") as exc:
        load_survey(p)  # navigation names no images and there is no image list
    assert exc.value.field == "images.list"
    p = _write_survey(
        tmp_path, body + '[images]\nlist = "images.csv"\n', nav, "path,timestamp\na.jpg,101.5\n"
    )
    s = load_survey(p)
    assert s.crs.coordinate_operation.method_name == "Transverse Mercator"
    # in the local frame of the origin, easting/northing are x/y (to float precision)
    assert s.images["x"][0] == pytest.approx(1.5, abs=1e-6)
    assert s.images["y"][0] == pytest.approx(0.0, abs=1e-6)


def test_metashape_survey(tmp_path):
    from conftest import metashape_xml

    (tmp_path / "cameras.xml").write_text(metashape_xml())
    p = tmp_path / "survey.toml"
    p.write_text(
        '[survey]\ncrs = "EPSG:32755"\n[navigation]\npath = "cameras.xml"\n'
        'format = "metashape"\n[[cameras]]\nid = "gopro"\ncalibration = "cameras.xml"\n'
    )
    s = load_survey(p)
    (img,) = s.images.to_dict("records")
    assert img["image_id"] == "IMG_0001" and abs(img["roll"]) < 1e-6
    assert s.rejected["reason"].tolist() == ["not aligned (no <transform>)"]
    assert s.cameras["gopro"].fx == pytest.approx(1002.0)


def test_images_table_is_a_dataframe_with_no_nan_poses(demo_survey):
    s = load_survey(demo_survey)
    assert isinstance(s.images, pd.DataFrame)
    assert not s.images[["x", "y", "z", "roll", "pitch", "heading"]].isna().any().any()


def test_long_navigation_is_read_in_pieces_with_the_same_poses(tmp_path, monkeypatch):
    """With an image list the navigation is read a piece at a time and interpolated at the
    image times only: the same images, poses and rejections as one whole read."""
    from reefcensus.formats import tables

    n = 300  # 1 Hz, x = t - 100 (m), heading 0.5 rad
    nav = "timestamp,x,y,depth,roll,pitch,heading,altitude\n" + "".join(
        f"{100 + i},{i},0,10,0,0,0.5,2\n" if i != 150 else "250,abc,0,10,0,0,0.5,2\n"
        for i in range(n)
    )
    body = BASE.replace('format = "csv"', 'format = "csv"\nangles = "radians"')
    images = "path,timestamp\n" + "".join(f"i{k}.jpg,{100 + 2.75 * k}\n" for k in range(120))
    p = _write_survey(tmp_path, body + '[images]\nlist = "images.csv"\n', nav, images)
    whole = load_survey(p)
    monkeypatch.setattr(tables, "CHUNK_BYTES", 256)  # about ten rows a piece
    pieced = load_survey(p)
    pd.testing.assert_frame_equal(pieced.images, whole.images, rtol=0, atol=1e-9)
    pd.testing.assert_frame_equal(pieced.rejected, whole.rejected)
    # hand-computed truth: x = t - 100; images after t = 399 have no pose
    assert len(whole.images) == 109  # 100 + 2.75 k <= 399
    np.testing.assert_allclose(whole.images["x"], 2.75 * np.arange(109), atol=1e-9)
    np.testing.assert_allclose(whole.images["heading"], 0.5, atol=1e-12)
    reasons = pieced.rejected["reason"]
    assert reasons.str.contains("abc").sum() == 1
    assert reasons.str.startswith("no_pose").sum() == 11


def test_localise_command_reads_detections_in_pieces(tmp_path, monkeypatch):
    """`reefcensus localise` reads a point CSV a piece at a time and writes the Parquet
    output piece by piece: the same rows as localising the whole table through the API."""
    import json

    from typer.testing import CliRunner

    from reefcensus.cli import app
    from reefcensus.formats import read_annotations, tables
    from reefcensus.localise import localise

    nav = "timestamp,x,y,depth,roll,pitch,heading,altitude\n" + "".join(
        f"{100 + i},{i},0,10,0,0,0,2\n" for i in range(20)
    )
    images = "path,timestamp\n" + "".join(f"i{k}.jpg,{100 + k}\n" for k in range(20))
    p = _write_survey(tmp_path, BASE + '[images]\nlist = "images.csv"\n', nav, images)
    rows = ["image_id,u,v,label"] + [
        f"i{k % 25},{(37 * k) % 640},{(11 * k) % 480},urchin" for k in range(400)
    ]  # images i20..i24 are not in the survey: no_pose
    dets = tmp_path / "dets.csv"
    dets.write_text("\n".join(rows) + "\n")
    expected = localise(read_annotations(dets).table, load_survey(p), flat_seafloor=True)
    monkeypatch.setattr(tables, "CHUNK_BYTES", 1000)  # about 60 detections a piece
    out = tmp_path / "loc.parquet"
    r = CliRunner().invoke(app, ["localise", str(p), str(dets), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["detections"] == 400
    assert summary["status"] == {"hit": 320, "miss": 0, "no_pose": 80, "outside": 0}
    back = pd.read_parquet(out)
    pd.testing.assert_frame_equal(back, expected, check_dtype=False)
    hit = back[back["status"] == "hit"]
    # 2 m above a flat seafloor, looking down: the image centre lands under the vehicle
    np.testing.assert_allclose(hit["z"], -12.0, atol=1e-9)
