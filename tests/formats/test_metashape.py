"""Metashape ``cameras.xml`` as Metashape defines it: one similarity per camera, stereo/multi-
camera rigs (slave cameras placed from their master and the slave sensor's offset), several
chunks, camera ids that are sensor ids, and the reader's own check against the cameras' GPS
``<reference>``s.  Every expected value is computed here, with numpy and pyproj, from the
numbers written into the file."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from reefcensus.cli import app
from reefcensus.errors import InputError
from reefcensus.formats import read_calibration
from reefcensus.formats.inspect import inspect_file
from reefcensus.survey import load_survey

REPRO = Path(__file__).parents[1] / "data" / "reproduced"
LOCAL = 'LOCAL_CS["Local Coordinates (m)",LOCAL_DATUM["Local Datum",0],UNIT["metre",1]]'


def _numbers(a) -> str:
    return " ".join(f"{v:.17g}" for v in np.ravel(a))


def _sensor(sid: str, label: str, f: float, extra: str = "", attrs: str = "") -> str:
    return f"""
      <sensor id="{sid}" label="{label}" type="frame"{attrs}>
        <resolution width="1600" height="1200"/>
        <calibration type="frame" class="adjusted">
          <resolution width="1600" height="1200"/>
          <f>{f}</f><cx>3</cx><cy>-2</cy><k1>-0.1</k1>
        </calibration>{extra}
      </sensor>"""


def _pose(R, c) -> str:
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, c
    return _numbers(M)


def _document(chunks: list[str]) -> str:
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<document version="2.1.0">'
        + "".join(chunks)
        + "\n</document>\n"
    )


# ------------------------------------------------------------------------ stereo rig
SCALE = 0.0625  # component -> world scale: a scale applied twice would show 16x
R_COMP = Rotation.from_euler("z", 40, degrees=True).as_matrix()
T_COMP = np.array([12.0, -7.0, 3.0])
R_SLAVE = Rotation.from_euler("y", 4, degrees=True).as_matrix()  # slave -> master
LOCATION = np.array([0.35, 0.01, -0.02])  # slave optical centre, master frame, chunk units
MASTERS = [  # (camera -> component rotation, centre in component units)
    (Rotation.from_euler("xz", [180, 10 * k], degrees=True).as_matrix(), [8.0 * k, 2.0, 40.0])
    for k in range(3)
]


def _rig_chunk(label: str = "Chunk 1", *, unaligned_master: bool = False) -> str:
    comp = (
        f"<rotation>{_numbers(R_COMP)}</rotation><translation>{_numbers(T_COMP)}</translation>"
        f"<scale>{SCALE!r}</scale>"
    )
    offset = (
        f"\n        <rotation>{_numbers(R_SLAVE)}</rotation>"
        f"<location>{_numbers(LOCATION)}</location>"
    )
    slave = _sensor("1", "stereo", 1510.0, offset, ' master_id="0"')
    cams = []
    for k, (R, c) in enumerate(MASTERS):
        transform = "" if (unaligned_master and k == 1) else f"<transform>{_pose(R, c)}</transform>"
        cams.append(
            f'<camera id="{2 * k}" sensor_id="0" component_id="0" label="L{k}">{transform}</camera>'
            f'<camera id="{2 * k + 1}" sensor_id="1" component_id="0" master_id="{2 * k}" '
            f'label="R{k}"/>'
        )
    return f"""
  <chunk label="{label}" enabled="true">
    <sensors next_id="2">{_sensor("0", "stereo", 1500.0)}{slave}
    </sensors>
    <components next_id="1" active_id="0">
      <component id="0" label="Component 1"><transform>{comp}</transform></component>
    </components>
    <cameras next_id="6" next_group_id="0">{"".join(cams)}
    </cameras>
    <transform>{comp}</transform>
    <reference>{LOCAL}</reference>
  </chunk>"""


def _rig_truth():
    """World centres and rotations: master = component similarity once; slave = master
    centre + SCALE * R_master @ location (chunk units, scaled by the master's similarity),
    rotation R_master @ R_slave."""
    out = {}
    for k, (R, c) in enumerate(MASTERS):
        p_m = SCALE * R_COMP @ np.array(c) + T_COMP
        R_m = R_COMP @ R
        out[f"L{k}"] = (p_m, R_m)
        out[f"R{k}"] = (p_m + SCALE * R_m @ LOCATION, R_m @ R_SLAVE)
    return out


def test_stereo_rig_slaves_are_placed_from_their_master(tmp_path):
    path = tmp_path / "cameras.xml"
    path.write_text(_document([_rig_chunk()]))
    r = read_calibration(path)
    assert len(r.rejected) == 0 and len(r.table) == 6  # no slave lost as "not aligned"
    assert sorted(c.camera_id for c in r.meta["cameras"]) == ["0", "1"]  # same label, two ids
    assert r.meta["sensor_labels"] == {"0": "stereo", "1": "stereo"}
    truth = _rig_truth()
    for row in r.table.itertuples():
        p, R = truth[row.image]
        np.testing.assert_allclose([row.x, row.y, row.z], p, atol=1e-9)
        np.testing.assert_allclose(row.R_world_from_camera, R, atol=1e-9)
        assert row.camera_id == ("0" if row.image.startswith("L") else "1")
    (rig,) = r.meta["rig"]
    assert rig["sensor"] == "1" and rig["master_sensor"] == "0" and rig["pairs"] == 3
    assert rig["location_norm"] == pytest.approx(np.linalg.norm(LOCATION), rel=1e-12)
    assert rig["scale"] == SCALE and rig["location_units"] == "chunk internal units"
    assert rig["location_norm_m"] == pytest.approx(SCALE * np.linalg.norm(LOCATION), rel=1e-12)
    assert rig["placed_baseline_m"] == pytest.approx(SCALE * np.linalg.norm(LOCATION), rel=1e-9)
    # the first pair's baseline by hand: |(0.35, 0.01, -0.02)| = 0.350714 chunk units, times
    # the scale 1/16 = 0.021920 m (not the 0.3507 m of reading <location> as metres)
    p = r.table.set_index("image")[["x", "y", "z"]]
    assert np.linalg.norm(p.loc["R0"] - p.loc["L0"]) == pytest.approx(0.021920, abs=1e-6)
    R_off, t_off = r.meta["rig_from_camera"]["1"]  # the lever arm the survey mounts, metres
    np.testing.assert_allclose(t_off, SCALE * LOCATION, rtol=1e-12)
    np.testing.assert_allclose(R_off, R_SLAVE, atol=1e-15)


def test_a_slave_whose_master_is_not_aligned_is_rejected_alone(tmp_path):
    path = tmp_path / "cameras.xml"
    path.write_text(_document([_rig_chunk(unaligned_master=True)]))
    r = read_calibration(path)
    reasons = dict(zip(r.rejected["field"], r.rejected["reason"], strict=True))
    assert reasons == {
        "camera L1": "not aligned (no <transform>)",
        "camera R1": "its master camera (id 2) is not placed",
    }
    assert sorted(r.table["image"]) == ["L0", "L2", "R0", "R2"]


def test_survey_mounts_the_slave_on_the_master(tmp_path):
    """One [[cameras]] entry for the rig: one survey camera per sensor, the slave mounted by
    its offset, so the body pose from a slave image is the one from its master image."""
    path = tmp_path / "cameras.xml"
    path.write_text(_document([_rig_chunk()]))
    toml = tmp_path / "survey.toml"
    toml.write_text(
        "[survey]\norigin_latitude = 0\norigin_longitude = 0\n"
        '[navigation]\npath = "cameras.xml"\nformat = "metashape"\n'
        '[[cameras]]\nid = "rig"\ncalibration = "cameras.xml"\n'
    )
    s = load_survey(toml)
    assert sorted(s.cameras) == ["rig-0", "rig-1"]
    assert s.cameras["rig-1"].fx == pytest.approx(1510.0) and s.cameras["rig-0"].fx == 1500.0
    img = s.images.set_index("image_id")
    cols = ["x", "y", "z", "roll", "pitch", "heading"]
    for k in range(3):
        np.testing.assert_allclose(img.loc[f"R{k}", cols], img.loc[f"L{k}", cols], atol=1e-9)
        assert img.loc[f"R{k}", "camera_id"] == "rig-1"
    assert s.pose_checks["rig"][0]["pairs"] == 3
    info = s.info(show_progress=False)
    assert info["pose_checks"]["rig"][0]["sensor"] == "1"


# ------------------------------------------------------------------------ sensor ids
def _many_sensors(n: int) -> str:
    sensors = "".join(_sensor(str(i), "unknown", 1000.0 + 10 * i) for i in range(n))
    cams = "".join(
        f'<camera id="{i}" sensor_id="{i}" label="IMG_{i:03d}">'
        f"<transform>{_pose(np.diag([1.0, -1.0, -1.0]), [float(i), 0.0, 10.0])}</transform>"
        "</camera>"
        for i in range(n)
    )
    return f"""
  <chunk label="Chunk 1" enabled="true">
    <sensors next_id="{n}">{sensors}
    </sensors>
    <cameras next_id="{n}" next_group_id="0">{cams}</cameras>
  </chunk>"""


def test_47_sensors_labelled_unknown_are_47_cameras(tmp_path):
    path = tmp_path / "cameras.xml"
    path.write_text(_document([_many_sensors(47)]))
    summary = inspect_file(path)
    assert [c["camera_id"] for c in summary["cameras"]] == [str(i) for i in range(47)]
    assert {c["label"] for c in summary["cameras"]} == {"unknown"}
    toml = tmp_path / "survey.toml"
    toml.write_text(
        "[survey]\norigin_latitude = 0\norigin_longitude = 0\n"
        '[navigation]\npath = "cameras.xml"\nformat = "metashape"\n'
        '[[cameras]]\nid = "cam"\ncalibration = "cameras.xml"\n'
    )
    s = load_survey(toml)
    assert len(s.cameras) == 47 and len(s.images) == 47
    for img in s.images.itertuples():  # IMG_i was taken by sensor i, f = 1000 + 10 i
        i = int(img.image_id.split("_")[1])
        assert s.cameras[img.camera_id].fx == pytest.approx(1000.0 + 10 * i)


def test_a_label_shared_by_sensors_cannot_name_one(tmp_path):
    path = tmp_path / "cameras.xml"
    path.write_text(_document([_many_sensors(3)]))
    toml = tmp_path / "survey.toml"
    base = '[survey]\norigin_latitude = 0\norigin_longitude = 0\n[[cameras]]\nid = "c"\n'
    toml.write_text(base + 'calibration = "cameras.xml"\nname = "unknown"\n')
    with pytest.raises(InputError) as exc:
        load_survey(toml)
    assert "3 sensors have that label" in str(exc.value) and "0 (unknown)" in str(exc.value)
    toml.write_text(base + 'calibration = "cameras.xml"\nname = "2"\n')
    assert load_survey(toml).cameras["c"].fx == pytest.approx(1020.0)


# ------------------------------------------------------------------------ several chunks
def test_several_chunks_need_a_label(tmp_path):
    path = tmp_path / "cameras.xml"
    path.write_text(_document([_many_sensors(2), _rig_chunk("stereo dive")]))
    with pytest.raises(InputError) as exc:
        read_calibration(path)
    text = str(exc.value)
    assert str(path) in text and "2 chunks: ['Chunk 1', 'stereo dive']" in text
    assert len(read_calibration(path, chunk="stereo dive").table) == 6
    assert len(read_calibration(path, chunk="Chunk 1").table) == 2
    with pytest.raises(InputError, match=r"no chunk labelled 'dive 2'.*one of \['Chunk 1'"):
        read_calibration(path, chunk="dive 2")
    runner = CliRunner()
    res = runner.invoke(app, ["inspect", str(path)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1
    assert res.stderr.startswith("error: ") and "Traceback" not in res.output
    res = runner.invoke(app, ["inspect", str(path), "--chunk", "stereo dive", "--json"])
    assert res.exit_code == 0 and '"chunk": "stereo dive"' in res.stdout


# ------------------------------------------------------------------------ reference check
def test_reference_check_on_the_2x_fixture():
    r = read_calibration(REPRO / "metashape2_components.xml")
    rc = r.meta["reference_check"]
    assert rc["cameras"] == 3 and rc["max_m"] < 0.01  # references written to 1e-9 deg, 1 mm


def _fixture_with(tmp_path: Path, old: str, new: str) -> Path:
    text = (REPRO / "metashape2_components.xml").read_text()
    assert old in text
    path = tmp_path / "cameras.xml"
    path.write_text(text.replace(old, new))
    return path


def test_cameras_far_from_their_references_are_refused(tmp_path):
    # the references 1 degree of longitude (about 108 km) east of where the transforms say
    path = _fixture_with(tmp_path, 'x="145.448', 'x="146.448')
    with pytest.raises(InputError) as exc:
        read_calibration(path)
    text = str(exc.value)
    assert "\n" not in text and str(path) in text and "camera <reference>" in text
    ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    a = np.array(ecef.transform(145.448928465, -14.688451891, 2.001))
    b = np.array(ecef.transform(146.448928465, -14.688451891, 2.001))
    assert f"median {np.linalg.norm(a - b):.4g} m" in text
    res = CliRunner().invoke(app, ["inspect", str(path)])
    assert res.exit_code == 2 and res.stderr.startswith("error: ")
    assert res.stderr.count("\n") == 1


def test_a_chunk_transform_composed_onto_the_component_would_be_refused(tmp_path):
    """The layout the old reader assumed (a component transform into the chunk frame, then
    the chunk transform into ECEF) does not place the cameras near their references when
    read as Metashape 2.x defines it: the reader says so rather than placing them."""
    text = (REPRO / "metashape2_components.xml").read_text()
    comp = re.search(r'<component id="0".*?<transform>(.*?)</transform>', text, re.S)
    assert comp is not None
    small = (
        '<rotation locked="true">0.86602540378443871 -0.49999999999999994 0 '
        "0.49999999999999994 0.86602540378443871 0 0 0 1</rotation>"
        '<translation locked="true">100 -50 2</translation><scale locked="true">0.5</scale>'
    )
    path = tmp_path / "cameras.xml"
    path.write_text(text[: comp.start(1)] + small + text[comp.end(1) :])
    with pytest.raises(InputError, match="placed a median"):
        read_calibration(path)


def test_info_reports_the_pose_checks(tmp_path):
    (tmp_path / "cameras.xml").write_text((REPRO / "metashape2_components.xml").read_text())
    (tmp_path / "survey.toml").write_text(
        '[survey]\ncrs = "EPSG:32755"\n[navigation]\npath = "cameras.xml"\nformat = "metashape"\n'
        '[[cameras]]\nid = "cam"\ncalibration = "cameras.xml"\n'
    )
    runner = CliRunner()
    text = runner.invoke(app, ["info", str(tmp_path / "survey.toml")])
    assert text.exit_code == 0
    assert "camera poses vs their GPS references: 3 cameras, median 0.00 m" in text.stdout
    res = runner.invoke(app, ["info", str(tmp_path / "survey.toml"), "--json"])
    checks = json.loads(res.stdout)["pose_checks"]
    assert checks["reference_check"]["cameras"] == 3 and checks["reference_check"]["max_m"] < 0.01
    assert checks["chunk_transform"].startswith("a copy")
    # the rig survey: each slave sensor's placed baseline beside its offset
    (tmp_path / "cameras.xml").write_text(_document([_rig_chunk()]))
    (tmp_path / "survey.toml").write_text(
        '[survey]\norigin_latitude = 0\norigin_longitude = 0\n[navigation]\npath = "cameras.xml"\n'
        'format = "metashape"\n[[cameras]]\nid = "rig"\ncalibration = "cameras.xml"\n'
    )
    text = runner.invoke(app, ["info", str(tmp_path / "survey.toml")])
    assert (
        "rig sensor 1 (stereo) on 0: <location> 0.3507 chunk units x scale 0.0625 = 0.0219 m, "
        "placed baseline 0.0219 m over 3 pairs"
    ) in " ".join(text.stdout.split())  # rich may wrap the long line


def test_the_rig_fixture_is_this_rig():
    """``tests/data/reproduced/metashape2_stereo_rig.xml`` (fuzzed with the other readers'
    fixtures) is the rig these tests build."""
    assert (REPRO / "metashape2_stereo_rig.xml").read_text() == _document([_rig_chunk()])


def test_each_component_places_its_own_cameras(tmp_path):
    """Two components (an alignment split in two): each camera is placed by its own
    component's transform; the chunk transform (a copy of the active one's) by neither."""
    text = _document([_rig_chunk()])
    R1 = Rotation.from_euler("x", 25, degrees=True).as_matrix()
    T1, s1 = np.array([-40.0, 5.0, 1.0]), 0.5
    second = (
        f'<component id="1" label="Component 2"><transform><rotation>{_numbers(R1)}</rotation>'
        f"<translation>{_numbers(T1)}</translation><scale>{s1!r}</scale></transform>"
        "<partition><camera_ids>4 5</camera_ids></partition></component>"
    )
    text = text.replace("</component>\n", "</component>" + second + "\n", 1)
    text = text.replace('component_id="0" label="L2"', 'component_id="1" label="L2"')
    text = text.replace('component_id="0" master_id="4"', 'component_id="1" master_id="4"')
    path = tmp_path / "cameras.xml"
    path.write_text(text)
    r = read_calibration(path)
    assert r.meta["components"] == 2 and len(r.table) == 6
    p = r.table.set_index("image")
    R, c = MASTERS[2]
    np.testing.assert_allclose(p.loc["L2", ["x", "y", "z"]], s1 * R1 @ np.array(c) + T1, atol=1e-9)
    np.testing.assert_allclose(
        p.loc["R2", ["x", "y", "z"]],
        s1 * R1 @ np.array(c) + T1 + s1 * R1 @ R @ LOCATION,  # the offset in its master's scale
        atol=1e-9,
    )
    truth = _rig_truth()
    np.testing.assert_allclose(p.loc["L0", ["x", "y", "z"]], truth["L0"][0], atol=1e-9)
