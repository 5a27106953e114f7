"""A survey that checks itself (issue 28): each common mistake of units, signs and offsets,
made on the tiny simulated survey, is found with its numbers; the survey as simulated is
clean."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rasterio

from reefcensus.survey import load_survey
from reefcensus.survey.checks import check_survey


@pytest.fixture
def survey_dir(tmp_path, world) -> Path:
    src = Path(world["outputs"]["survey"]).parent
    dst = tmp_path / "survey"
    shutil.copytree(src, dst)
    return dst


def _nav(d: Path) -> pd.DataFrame:
    return pd.read_csv(d / "navigation.csv")


def _write_nav(d: Path, nav: pd.DataFrame) -> None:
    nav.to_csv(d / "navigation.csv", index=False, float_format="%.10g")


def _edit_toml(d: Path, old: str, new: str) -> None:
    p = d / "survey.toml"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new))


def _checks(d: Path, **kw) -> dict[str, list]:
    found: dict[str, list] = {}
    for f in check_survey(load_survey(d / "survey.toml"), **kw):
        found.setdefault(f.check, []).append(f)
    return found


def test_the_simulated_survey_is_clean(survey_dir):
    assert _checks(survey_dir, output_dir=survey_dir / "out") == {}


def test_depth_sign_flipped_puts_the_vehicle_under_the_reef(survey_dir):
    nav = _nav(survey_dir)
    nav["depth [m]"] = -nav["depth [m]"]
    _write_nav(survey_dir, nav)
    found = _checks(survey_dir)["seafloor"]
    (error,) = [f for f in found if f.level == "error"]
    assert "above the water surface" in error.message and "sign flipped" in error.message
    assert len(found) == 2  # and the depth minus altitude misses the DEM by 20 m


def test_a_dem_of_positive_depths_is_found(survey_dir):
    with rasterio.open(survey_dir / "dem.tif") as ds:
        profile, z = ds.profile, ds.read(1)
    with rasterio.open(survey_dir / "dem.tif", "w", **profile) as ds:
        ds.write(np.where(z == profile.get("nodata"), z, -z), 1)
    (f,) = _checks(survey_dir)["seafloor"]
    assert f.level == "error" and "positive depth" in f.message


def test_an_altitude_that_does_not_meet_the_dem_is_a_warning(survey_dir):
    nav = _nav(survey_dir)
    nav["altitude [m]"] += 6.0
    _write_nav(survey_dir, nav)
    (f,) = _checks(survey_dir)["seafloor"]
    assert f.level == "warning" and "-6." in f.message


def test_origin_latitude_with_the_wrong_sign(survey_dir):
    _edit_toml(survey_dir, "origin_latitude = -14.688", "origin_latitude = 14.688")
    nav = _nav(survey_dir)
    nav["latitude [deg]"] = -nav["latitude [deg]"]
    _write_nav(survey_dir, nav)
    (f,) = _checks(survey_dir)["extent"]
    assert f.level == "error" and "none of the" in f.message and "km" in f.message


def test_radians_read_as_degrees(survey_dir):
    nav = _nav(survey_dir)
    for c in ("roll [deg]", "pitch [deg]", "heading [deg]"):
        nav[c] = np.radians(nav[c])
    _write_nav(survey_dir, nav)
    (f,) = _checks(survey_dir)["angles"]
    assert f.level == "warning" and "radians read as degrees" in f.message


def test_a_lever_arm_in_millimetres(survey_dir):
    _edit_toml(
        survey_dir,
        'calibration = "camera.yaml"',
        'calibration = "camera.yaml"\ntranslation = [0, 0, 150]',
    )
    (f,) = _checks(survey_dir)["lever_arm"]
    assert f.level == "error" and "150 m" in f.message


def test_image_size_swapped(survey_dir):
    cam = load_survey(survey_dir / "survey.toml").cameras["down"]
    _edit_toml(
        survey_dir,
        'calibration = "camera.yaml"',
        f'calibration = "camera.yaml"\nimage_size = [{cam.height}, {cam.width}]',
    )
    found = _checks(survey_dir)["image_size"]
    assert {f.level for f in found} == {"error"}
    assert any("swapped" in f.message and "calibration's" in f.message for f in found)


def test_listed_image_files_that_do_not_exist(survey_dir):
    shutil.rmtree(survey_dir / "images")
    (f,) = _checks(survey_dir)["image_files"]
    assert f.level == "warning" and "18 of 18" in f.message


def test_naive_iso_times_are_said_to_be_read_as_utc(tmp_path, write):
    from reefcensus.survey.checks import check_iso_times
    from reefcensus.survey.config import SurveyConfig

    write("nav.csv", "time,x\n2024-03-18T10:00:00,1\n2024-03-18T10:00:01,2\n")
    cfg = SurveyConfig.model_validate({"navigation": {"path": "nav.csv"}})
    survey = type("S", (), {"config_path": tmp_path / "survey.toml"})()
    (f,) = check_iso_times(survey, cfg)  # type: ignore[arg-type]
    assert "read as UTC" in f.message and "2024-03-18T10:00:00" in f.message
    write("nav.csv", "time,x\n2024-03-18T10:00:00Z,1\n2024-03-18T10:00:01+10:00,2\n")
    assert check_iso_times(survey, cfg) == []  # type: ignore[arg-type]


def test_outputs_into_the_survey_folder_are_refused(survey_dir):
    (f,) = _checks(survey_dir, output_dir=survey_dir)["output_dir"]
    assert f.level == "error" and "survey's folder" in f.message
