"""The habitat-informed density of the bayes model (issue 31): on simulated surveys whose
animals follow a covariate raster with a known effect, the coefficient's interval covers the
truth and excludes 0 where the effect is strong, and covers 0 where there is none; the
covariate rasters are checked (one clear error for each way they cannot be used)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rasterio
from rasterio.transform import from_origin
from typer.testing import CliRunner

from conftest import one_error_line  # shared by the CLI tests
from reefcensus.aggregate import aggregate
from reefcensus.aggregate.bayes import Priors
from reefcensus.aggregate.covariates import load_covariates, parse_covariate, union_mask
from reefcensus.cli import app
from reefcensus.errors import InputError
from reefcensus.pipeline.report.sections.species_habitat import effect_rows
from reefcensus.simulate.pointprocess import simulate_point_process, write_point_process

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _raster(path: Path, values: np.ndarray, *, x0=0.0, y1=30.0, cell=0.5, crs=None, nodata=None):
    """A GeoTIFF of ``values`` (bands, rows, cols), north up, top-left corner (x0, y1)."""
    values = np.atleast_3d(values) if values.ndim == 3 else values[None]
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=values.shape[2],
        height=values.shape[1],
        count=values.shape[0],
        dtype="float32",
        transform=from_origin(x0, y1, cell, cell),
        crs=crs,
        nodata=nodata,
    ) as ds:
        ds.write(values.astype(np.float32))
    return path


def _footprints(boxes):
    return pd.DataFrame(
        [(float(i), *b) for i, b in enumerate(boxes)],
        columns=["timestamp", "xmin", "ymin", "xmax", "ymax"],
    )


def test_union_mask_marks_the_cells_whose_centres_the_boxes_cover():
    # 1 m cells over x 0-4, y 0-3 (row 0 at the top, y 2-3); a box over x 0.4-1.6, y 0-1.2
    # holds the centres (0.5, 0.5), (1.5, 0.5): the bottom row's first two cells
    t = (1.0, 0.0, 0.0, 0.0, -1.0, 3.0)
    mask = union_mask(t, (3, 4), tuple(np.array([v]) for v in (0.4, 0.0, 1.6, 1.2)))
    want = np.zeros((3, 4), bool)
    want[2, :2] = True
    assert (mask == want).all()
    # two full-height boxes: x 0.4-1.6 (columns 0, 1) and x 2.6-3.9 (column 3's centre only)
    boxes = (np.array([0.4, 2.6]), np.zeros(2), np.array([1.6, 3.9]), np.full(2, 3.0))
    two = union_mask(t, (3, 4), boxes)
    assert two[:, [0, 1, 3]].all() and not two[:, 2].any()


def test_parse_covariate_band():
    assert parse_covariate("cover.tif:2") == ("cover.tif", 2)
    assert parse_covariate("cover.tif") == ("cover.tif", 1)
    assert parse_covariate("C:/data/cover.tif") == ("C:/data/cover.tif", 1)


def test_simulator_writes_the_habitat_its_animals_follow(tmp_path):
    sim = simulate_point_process("lobster", seed=5, habitat_effect=(1.5,))
    paths = write_point_process(sim, tmp_path)
    with rasterio.open(paths["habitat"]) as ds:
        z = ds.read(1)
        start = sim.tracks.groupby("individual_id").first()
        inv = ~ds.transform
        cols, rows = (
            np.floor(v).astype(int) for v in inv * (start["x"].to_numpy(), start["y"].to_numpy())
        )
    # standardised over the region; the animals start where the habitat is high
    assert abs(z.mean()) < 1e-5 and abs(z.std() - 1) < 1e-4
    assert z[np.clip(rows, 0, z.shape[0] - 1), np.clip(cols, 0, z.shape[1] - 1)].mean() > 0.5
    # without a habitat effect the simulation is the one it always was
    plain = simulate_point_process("lobster", seed=5)
    again = simulate_point_process("lobster", seed=5, habitat_effect=None)
    assert plain.habitat is None and plain.detections.equals(again.detections)


@pytest.mark.parametrize(("b", "seed"), [(1.5, 11), (0.0, 12)])
def test_coefficient_interval_covers_the_truth(tmp_path, b, seed):
    sim = simulate_point_process("lobster", seed=seed, habitat_effect=(b,), density_per_m2=0.06)
    paths = write_point_process(sim, tmp_path)
    covariates = load_covariates([paths["habitat"]], sim.footprints)
    res = aggregate(
        sim.detections,
        "bayes",
        footprints=sim.footprints,
        priors=Priors(density_covariates=covariates),
        sweeps=400,
        chains=1,
    )
    (effect,) = res.meta["labels"]["individual"]["density_covariates"]
    lo, hi = effect["coefficient_per_unit_95"]
    assert lo <= b <= hi
    assert effect["excludes_0"] == (b != 0.0)
    truth = sim.detections.loc[sim.detections["individual_id"] >= 0, "individual_id"].nunique()
    assert res.meta["abundance_low_95"] <= truth <= res.meta["abundance_high_95"]
    # the report's species-habitat section says what the interval says
    (row,) = effect_rows({"lobster": res.meta["labels"]["individual"]})
    assert row[:2] == ["lobster", "habitat"]
    assert row[-1] == (
        "denser where higher" if b > 0 else "no clear effect (the interval covers 0)"
    )


def test_pipeline_setting_is_the_flag(tmp_path):
    from pydantic import ValidationError

    from reefcensus.pipeline.config import AggregateSection

    section = AggregateSection(density_covariates=["complexity.tif:2", "cover.tif"])
    assert section.settings_for("bayes").density_covariates == ["complexity.tif:2", "cover.tif"]
    with pytest.raises(ValidationError, match="density_covariates is read by bayes"):
        AggregateSection(default="dbscan", density_covariates=["cover.tif"])


def test_cli_reports_the_habitat_effect(tmp_path):
    sim = simulate_point_process("lobster", seed=11, habitat_effect=(1.5,), density_per_m2=0.06)
    paths = write_point_process(sim, tmp_path)
    r = run(
        "aggregate", paths["detections"], "--footprints", paths["footprints"],
        "--density-covariates", paths["habitat"], "--sweeps", 200, "--chains", 1, "--json",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    (effect,) = json.loads(r.stdout)["labels"]["individual"]["density_covariates"]
    assert effect["name"] == "habitat" and effect["coefficient_per_sd_95"][0] > 0
    text = run(
        "aggregate", paths["detections"], "--footprints", paths["footprints"],
        "--density-covariates", paths["habitat"], "--sweeps", 200, "--chains", 1,
    )  # fmt: skip
    assert "habitat effect of habitat: ln density +" in text.stdout


@pytest.fixture
def survey(tmp_path):
    sim = simulate_point_process("lobster", seed=3, region_x_m=10.0, region_y_m=10.0)
    paths = write_point_process(sim, tmp_path / "sim")
    return sim, paths


def _cli_error(paths, *extra):
    return run(
        "aggregate", paths["detections"], "--footprints", paths["footprints"], "--sweeps", 20,
        *extra,
    )  # fmt: skip


def test_raster_not_found(survey, tmp_path):
    _, paths = survey
    one_error_line(
        _cli_error(paths, "--density-covariates", tmp_path / "nope.tif"),
        "nope.tif",
        "not found",
        "--density-covariates",
    )


def test_band_out_of_range(survey, tmp_path):
    _, paths = survey
    tif = _raster(tmp_path / "two.tif", np.random.default_rng(0).random((2, 24, 24)), y1=11.0)
    line = one_error_line(
        _cli_error(paths, "--density-covariates", f"{tif}:3"), "two.tif", "band 3"
    )
    assert "2 band(s)" in line


def test_crs_other_than_the_detections(survey, tmp_path):
    _, paths = survey
    tif = _raster(
        tmp_path / "utm56.tif", np.random.default_rng(0).random((24, 24)), y1=11.0, crs="EPSG:32756"
    )
    one_error_line(
        _cli_error(paths, "--density-covariates", tif, "--crs", "EPSG:32755"),
        "utm56.tif",
        "EPSG:32756",
        "EPSG:32755",
    )


def test_footprints_beyond_the_raster(survey, tmp_path):
    _, paths = survey
    small = _raster(tmp_path / "small.tif", np.random.default_rng(0).random((10, 10)), y1=10.0)
    line = one_error_line(_cli_error(paths, "--density-covariates", small), "small.tif")
    assert "reach beyond the raster" in line


def test_nodata_inside_the_footprints(survey, tmp_path):
    sim, paths = survey
    v = np.random.default_rng(0).random((24, 24))
    v[10:12, 5:7] = -9999.0  # 4 cells, x 2.5-3.5, y 5-6 (inside the lawnmower's strips)
    tif = _raster(tmp_path / "holes.tif", v, y1=11.0, nodata=-9999.0)
    line = one_error_line(_cli_error(paths, "--density-covariates", tif), "holes.tif", "nodata")
    assert "4 nodata cell(s)" in line and "x 2.75-3.25" in line
    with pytest.raises(InputError, match="nodata"):
        load_covariates([str(tif)], sim.footprints)


def test_constant_covariate(survey, tmp_path):
    _, paths = survey
    flat = _raster(tmp_path / "flat.tif", np.ones((24, 24)), y1=11.0)
    one_error_line(_cli_error(paths, "--density-covariates", flat), "flat.tif", "constant")


def test_covariates_need_the_density_learnt(survey, tmp_path):
    _, paths = survey
    tif = _raster(tmp_path / "z.tif", np.random.default_rng(0).random((24, 24)), y1=11.0)
    one_error_line(
        _cli_error(paths, "--density-covariates", tif, "--no-learn-density"), "--learn-density"
    )


def test_no_posterior_takes_the_coefficients_its_pilot_learnt(tmp_path):
    sim = simulate_point_process(
        "lobster", seed=4, region_x_m=12.0, region_y_m=12.0, habitat_effect=(1.0,)
    )
    paths = write_point_process(sim, tmp_path)
    covariates = load_covariates([paths["habitat"]], sim.footprints)
    res = aggregate(
        sim.detections,
        "bayes",
        footprints=sim.footprints,
        priors=Priors(density_covariates=covariates),
        sweeps=100,
        posterior=False,
    )
    lab = res.meta["labels"]["individual"]
    (effect,) = lab["density_covariates"]
    assert effect["coefficient_per_sd_95"] is None and not effect["excludes_0"]
    assert np.isfinite(effect["coefficient_per_sd_mean"])
    assert res.meta["abundance_mean"] == res.meta["abundance_map"] == len(res.individuals)
