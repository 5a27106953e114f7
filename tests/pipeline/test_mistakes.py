"""Forty-five ordinary mistakes of units, signs, offsets and files (issue 28, item 6), each made
on a copy of the tiny simulated survey and its pipeline.toml: each gives one clear error or a
named warning, before stage 1 (the survey's checks, ``survey/checks.py``; the settings'
checks, ``pipeline/checks.py``; the readers' and the settings' validation), and each
message names the field or the file that is wrong.  The survey as simulated gives none."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rasterio
import tomli_w

from reefcensus.errors import InputError
from reefcensus.pipeline.checks import check_config
from reefcensus.pipeline.config import load_pipeline_config
from reefcensus.survey import load_survey
from reefcensus.survey.checks import check_survey

NAV = "navigation.csv"
ANGLES = ("roll [deg]", "pitch [deg]", "heading [deg]")


@pytest.fixture
def survey_dir(tmp_path, world) -> Path:
    dst = tmp_path / "survey"
    shutil.copytree(Path(world["outputs"]["survey"]).parent, dst)
    _write_pipeline(dst, {})
    return dst


def _pipeline(d: Path) -> dict:
    return {
        "detections": {"path": str(d / "truth" / "boxes_coco.json")},
        "aggregate": {"methods": {"urchin": "stationary", "lobster": "bayes"}},
        "complexity": {"sizes_m": [0.3, 0.6]},
        "quadrats": {"grid_m": 1.0},
        "sdm": {"label": "urchin"},
    }


def _write_pipeline(d: Path, edits: dict) -> None:
    doc = _pipeline(d)
    for section, values in edits.items():
        doc[section] = {**doc.get(section, {}), **values}
    (d / "pipeline.toml").write_text(tomli_w.dumps(doc))


def _nav(d: Path) -> pd.DataFrame:
    return pd.read_csv(d / NAV)


def _write_nav(d: Path, nav: pd.DataFrame) -> None:
    nav.to_csv(d / NAV, index=False, float_format="%.10g")


def _edit(d: Path, old: str, new: str, name: str = "survey.toml") -> None:
    p = d / name
    text = p.read_text()
    assert old in text, (old, name)
    p.write_text(text.replace(old, new, 1))


def _as_plain_csv(d: Path, angles: str = "degrees", **extra: str) -> None:
    """The navigation as a plain CSV with a [navigation.columns] mapping."""
    cols = {
        "timestamp": "timestamp [s]",
        "northing": "northing [m]",
        "easting": "easting [m]",
        "depth": "depth [m]",
        "altitude": "altitude [m]",
        "roll": "roll [deg]",
        "pitch": "pitch [deg]",
        "heading": "heading [deg]",
        "image": "relative_path",
    }
    mapping = ", ".join(f'{k} = "{v}"' for k, v in cols.items())
    more = "".join(f"\n{k} = {v}" for k, v in extra.items())
    _edit(
        d,
        'format = "oplab"',
        f'format = "csv"\nangles = "{angles}"{more}\ncolumns = {{ {mapping} }}',
    )


def _scale_nav(column: str, factor: float) -> Callable[[Path], None]:
    def edit(d: Path) -> None:
        nav = _nav(d)
        nav[column] = nav[column] * factor
        _write_nav(d, nav)

    return edit


def _raster_times(name: str, factor: float) -> Callable[[Path], None]:
    def edit(d: Path) -> None:
        with rasterio.open(d / name) as ds:
            profile, z = ds.profile, ds.read()
        with rasterio.open(d / name, "w", **profile) as ds:
            ds.write(np.where(z == profile.get("nodata"), z, z * factor))

    return edit


def _settings(**edits: dict) -> Callable[[Path], None]:
    return lambda d: _write_pipeline(d, edits)


def _radians(d: Path) -> None:
    nav = _nav(d)
    for c in ANGLES:
        nav[c] = np.radians(nav[c])
    _write_nav(d, nav)


def _origin_sign(d: Path) -> None:
    _edit(d, "origin_latitude = -14.688", "origin_latitude = 14.688")
    nav = _nav(d)
    nav["latitude [deg]"] = -nav["latitude [deg]"]
    _write_nav(d, nav)


def _swap_lat_lon(d: Path) -> None:
    nav = _nav(d)
    nav[["latitude [deg]", "longitude [deg]"]] = nav[["longitude [deg]", "latitude [deg]"]]
    _write_nav(d, nav)


def _camera(line: str) -> Callable[[Path], None]:
    return lambda d: _edit(d, 'calibration = "camera.yaml"', f'calibration = "camera.yaml"\n{line}')


def _image_size_swapped(d: Path) -> None:
    cam = load_survey(d / "survey.toml").cameras["down"]
    _camera(f"image_size = [{cam.height}, {cam.width}]")(d)


def _european_nav(d: Path) -> None:
    nav = _nav(d)
    text = nav.to_csv(index=False, sep=";", decimal=",")
    (d / NAV).write_text(text)
    _as_plain_csv(d)


def _iso_naive(d: Path) -> None:
    nav = _nav(d)
    t = pd.to_datetime(nav["timestamp [s]"], unit="s").dt.strftime("%Y-%m-%dT%H:%M:%S")
    nav["timestamp [s]"] = t
    _write_nav(d, nav)
    _as_plain_csv(d, time_format='"iso8601"')


def _empty_nav_rows(d: Path) -> None:
    nav = _nav(d)
    nav["altitude [m]"] = -1.0  # every row out of its range
    _write_nav(d, nav)


def _move(name: str, new: str) -> Callable[[Path], None]:
    return lambda d: (d / name).rename(d / new)


def _into_survey(d: Path) -> Path:
    return d


@dataclass(frozen=True)
class Mistake:
    name: str
    make: Callable[[Path], None]
    level: str  # "error" or "warning"
    #: each must be in the error or finding (the field or file it is about, and a word of why)
    says: tuple[str, ...]
    #: the run's output folder (default: beside the survey)
    out: Callable[[Path], Path] | None = None


MISTAKES = [
    # navigation: units, signs, offsets, columns
    Mistake("radians read as degrees", _radians, "warning", ("navigation", "radians")),
    Mistake(
        "degrees declared as radians",
        lambda d: _as_plain_csv(d, angles="radians"),
        "error",
        ("navigation.csv", "pitch", "rad ("),
    ),
    Mistake("depth sign flipped", _scale_nav("depth [m]", -1), "error", ("navigation", "sign")),
    Mistake(
        "depth in cm",
        _scale_nav("depth [m]", 100),
        "error",
        ("navigation", "depth"),
    ),
    Mistake(
        "altitude in cm",
        _scale_nav("altitude [m]", 100),
        "warning",
        ("seafloor", "altitude"),
    ),
    Mistake(
        "altitude in feet",
        _scale_nav("altitude [m]", 3.28),
        "warning",
        ("seafloor", "altitude"),
    ),
    Mistake(
        "every navigation row rejected",
        _empty_nav_rows,
        "error",
        ("navigation.csv", "altitude", "reefcensus inspect"),
    ),
    Mistake(
        "latitude and longitude swapped",
        _swap_lat_lon,
        "error",
        ("navigation.csv", "latitude"),
    ),
    Mistake(
        "timestamps in milliseconds",
        _scale_nav("timestamp [s]", 1000),
        "error",
        ("navigation.csv", "timestamp"),
    ),
    Mistake("ISO times with no offset", _iso_naive, "warning", ("navigation", "UTC")),
    Mistake(
        "a European CSV (';' and decimal comma)",
        _european_nav,
        "error",
        ("navigation.csv", "';'", "decimal mark"),
    ),
    Mistake(
        "a mapped column that is not in the file",
        lambda d: (_as_plain_csv(d), _edit(d, 'depth = "depth [m]"', 'depth = "Depth"')),
        "error",
        ("navigation.csv", "'Depth'", "depth"),
    ),
    Mistake(
        "the navigation file missing",
        lambda d: (d / NAV).unlink(),
        "error",
        ("navigation.csv", "navigation.path"),
    ),
    Mistake(
        "an unknown navigation format",
        lambda d: _edit(d, 'format = "oplab"', 'format = "opelab"'),
        "error",
        ("survey.toml", "navigation.format"),
    ),
    # the survey's place and frame
    Mistake(
        "origin latitude with the wrong sign",
        _origin_sign,
        "error",
        ("extent", "km"),
    ),
    Mistake(
        "a CRS in degrees",
        lambda d: _edit(d, 'crs = "EPSG:32755"', 'crs = "EPSG:4326"'),
        "error",
        ("survey.toml", "survey.crs"),
    ),
    Mistake(
        "only one origin coordinate",
        lambda d: _edit(d, "origin_longitude = 145.448\n", ""),
        "error",
        ("survey.toml", "origin_latitude"),
    ),
    Mistake(
        "a misspelt survey key",
        lambda d: _edit(d, "mosaic = ", "mosiac = "),
        "error",
        ("survey.toml", "mosiac", "did you mean"),
    ),
    Mistake(
        "a DEM of positive depths",
        _raster_times("dem.tif", -1),
        "error",
        ("seafloor", "DEM stored as positive depth"),
    ),
    Mistake(
        "a DEM in cm",
        _raster_times("dem.tif", 100),
        "warning",
        ("seafloor", "DEM unit"),
    ),
    Mistake(
        "the mosaic file missing",
        lambda d: (d / "mosaic.tif").unlink(),
        "error",
        ("mosaic.tif", "survey.mosaic"),
    ),
    # the camera
    Mistake(
        "a lever arm in mm",
        _camera("translation = [0, 0, 150]"),
        "error",
        ("cameras.0.translation", "150 m"),
    ),
    Mistake(
        "a lever arm in cm",
        _camera("translation = [0, 0, 15]"),
        "warning",
        ("camera 'down'", "15 m"),
    ),
    Mistake("image_size swapped", _image_size_swapped, "error", ("image_size", "swapped")),
    Mistake(
        "the calibration file missing",
        lambda d: (d / "camera.yaml").unlink(),
        "error",
        ("camera.yaml", "calibration"),
    ),
    Mistake(
        "a lever arm of two values",
        _camera("translation = [0, 0.1]"),
        "error",
        ("survey.toml", "translation"),
    ),
    # files
    Mistake(
        "image files that do not exist",
        lambda d: shutil.rmtree(d / "images"),
        "warning",
        ("image_files", "images"),
    ),
    Mistake(
        "outputs into the survey folder",
        lambda d: None,
        "error",
        ("output folder", "survey's folder"),
        out=_into_survey,
    ),
    Mistake(
        "the detections file missing",
        lambda d: (d / "truth" / "boxes_coco.json").rename(d / "truth" / "moved.json"),
        "error",
        ("boxes_coco.json",),
    ),
    # the pipeline's settings
    Mistake(
        "a misspelt label in [aggregate] methods",
        _settings(aggregate={"methods": {"urchins": "stationary", "lobster": "bayes"}}),
        "error",
        ("aggregate.methods.urchins", "did you mean 'urchin'"),
    ),
    Mistake(
        "a misspelt [sdm] label",
        _settings(sdm={"label": "urchn"}),
        "error",
        ("sdm.label", "did you mean 'urchin'"),
    ),
    Mistake(
        "a label the detections do not have",
        _settings(aggregate={"methods": {"octopus": "bayes"}}),
        "warning",
        ("aggregate.methods.octopus", "count is 0"),
    ),
    Mistake(
        "an unknown aggregation method",
        _settings(aggregate={"methods": {"urchin": "kmeans"}}),
        "error",
        ("pipeline.toml", "kmeans"),
    ),
    Mistake(
        "a misspelt pipeline key",
        _settings(quadrats={"grid": 2.5}),
        "error",
        ("pipeline.toml", "quadrats.grid", "did you mean"),
    ),
    Mistake("grid_m negative", _settings(quadrats={"grid_m": -2.5}), "error", ("quadrats.grid_m",)),
    Mistake("grid_m zero", _settings(quadrats={"grid_m": 0}), "error", ("quadrats.grid_m",)),
    Mistake(
        "grid_m in cm",
        _settings(quadrats={"grid_m": 250}),
        "error",
        ("quadrats.grid_m", "cm?"),
    ),
    Mistake(
        "grid_m larger than the survey",
        _settings(quadrats={"grid_m": 20}),
        "warning",
        ("quadrats.grid_m", "no whole quadrat fits"),
    ),
    Mistake(
        "complexity sizes in cm",
        _settings(complexity={"sizes_m": [50, 100]}),
        "error",
        ("complexity.sizes_m", "cm?"),
    ),
    Mistake(
        "sigma2 in cm² per second",
        _settings(aggregate={"sigma2_m2_per_s": 94}),
        "error",
        ("aggregate.sigma2_m2_per_s", "cm²/s?"),
    ),
    Mistake(
        "the localisation error in cm",
        _settings(aggregate={"localisation_sd_m": 5}),
        "error",
        ("aggregate.localisation_sd_m", "cm?"),
    ),
    Mistake(
        "the stationary radius in cm",
        _settings(aggregate={"stationary_radius_m": 15}),
        "error",
        ("aggregate.stationary_radius_m", "cm?"),
    ),
    Mistake(
        "a footprint area in cm²",
        _settings(
            aggregate={
                "methods": {"urchin": "stationary", "lobster": "exact"},
                "footprint_area_m2": 20800,
            }
        ),
        "error",
        ("aggregate.footprint_area_m2", "cm²?"),
    ),
    Mistake(
        "a score threshold in per cent",
        _settings(detections={"score_threshold": 50}),
        "error",
        ("pipeline.toml", "score_threshold"),
    ),
    Mistake(
        "a density prior per hectare",
        _settings(aggregate={"density_per_m2": 300}),
        "error",
        ("aggregate.density_per_m2", "per hectare?"),
    ),
]


def _findings(d: Path, out: Path) -> list[tuple[str, str]]:
    """Every error or warning of the survey's and the settings' checks, as run does them
    before stage 1 (the first error ends them, as it ends the run)."""
    try:
        survey = load_survey(d / "survey.toml")
        found = check_survey(survey, output_dir=out)
        errors = [f for f in found if f.level == "error"]
        if not errors:
            cfg, base = load_pipeline_config(d / "pipeline.toml")
            found += check_config(cfg, survey, base=base or d)
    except InputError as e:
        return [("error", str(e))]
    return [(f.level, f"{f.check} {f.field}: {f.message}") for f in found]


def test_there_are_45_and_the_survey_as_simulated_has_none(survey_dir):
    assert len(MISTAKES) == 45 and len({m.name for m in MISTAKES}) == 45
    assert _findings(survey_dir, survey_dir.parent / "out") == []


@pytest.mark.parametrize("mistake", MISTAKES, ids=[m.name for m in MISTAKES])
def test_each_mistake_is_named(mistake, survey_dir):
    mistake.make(survey_dir)
    out = mistake.out(survey_dir) if mistake.out else survey_dir.parent / "out"
    found = _findings(survey_dir, out)
    assert found, "nothing said"
    kind = [text for level, text in found if level == mistake.level]
    assert kind, found
    assert any(all(s in text for s in mistake.says) for text in kind), (mistake.says, found)


#: warnings of the settings' checks: ``info`` reads no pipeline.toml, and a run would go on to
#: the stages, so their warning is checked through the API above only
SETTINGS_WARNINGS = {"a label the detections do not have", "grid_m larger than the survey"}


@pytest.mark.parametrize("mistake", MISTAKES, ids=[m.name for m in MISTAKES])
def test_each_mistake_from_the_command_line(mistake, survey_dir):
    """As a user meets it: an error is one ``error:`` line from ``reefcensus run`` with exit
    code 2, no traceback and no run folder made; a survey warning is a ``warning:`` line from
    ``reefcensus info`` with exit code 0."""
    if mistake.level == "warning" and mistake.name in SETTINGS_WARNINGS:
        pytest.skip("a settings warning: checked through the API (a run would go on)")
    from typer.testing import CliRunner

    from conftest import one_error_line
    from reefcensus.cli import app

    mistake.make(survey_dir)
    out = mistake.out(survey_dir) if mistake.out else survey_dir.parent / "out"
    existed = out.exists()
    if mistake.level == "error":
        args = ["run", str(survey_dir / "survey.toml"), "-o", str(out)]
        args += ["--config", str(survey_dir / "pipeline.toml")]
        one_error_line(CliRunner().invoke(app, args))
        assert existed or not out.exists(), "a run folder was made before the error"
    else:
        result = CliRunner().invoke(app, ["info", str(survey_dir / "survey.toml")])
        assert result.exit_code == 0, result.output
        assert "Traceback" not in result.output
        assert any(ln.startswith("warning: ") for ln in result.output.splitlines()), result.output
