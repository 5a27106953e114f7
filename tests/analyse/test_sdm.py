import json

import numpy as np
import pandas as pd
import pytest
import rasterio
from typer.testing import CliRunner

from reefcensus.analyse.sdm import fit_sdm, pseudo_absences
from reefcensus.cli import app

runner = CliRunner()


def test_pseudo_absences_keep_their_distance():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 20, (40, 2))
    a = pseudo_absences(p, min_distance_m=1.0, max_distance_m=3.0, rng=rng)
    d = np.min(np.linalg.norm(a[:, None] - p[None], axis=2), axis=1)
    assert len(a) == 40 and (d >= 1.0).all() and (d <= 3.0).all()
    inside = pseudo_absences(p, inside=lambda x, y: x > 10, rng=rng)
    assert (inside[:, 0] > 10).all()
    with pytest.raises(ValueError, match="pseudo-absences fit"):
        pseudo_absences(p, inside=lambda x, y: x > 1e6, rng=rng, max_tries=3)


def test_maxent_finds_a_real_signal():
    rng = np.random.default_rng(1)
    n = 400
    cov = pd.DataFrame({"rugosity": rng.uniform(1, 2, n), "noise": rng.normal(size=n)})
    p = 1 / (1 + np.exp(-8 * (cov.rugosity - 1.5)))
    y = (rng.uniform(size=n) < p).astype(int)
    r = fit_sdm(cov, y, seed=0)
    assert r.auc_mean > 0.8 and r.correlation > 0.4
    assert r.importance["rugosity"] > r.importance["noise"]


def test_sdm_on_elapids_bradypus_sample():
    r = runner.invoke(app, ["sdm", "--sample", "bradypus", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["auc_mean"] == pytest.approx(0.87, abs=0.03)
    assert (out["n_presence"], out["n_absence"]) == (116, 1000)
    for key in ("auc_sd", "correlation"):
        assert np.isfinite(out[key])


def test_sdm_on_a_simulated_survey(world, tmp_path):
    from pathlib import Path

    folder = Path(world["outputs"]["survey"]).parent
    rug = tmp_path / "rug.tif"
    r = runner.invoke(
        app,
        [
            "complexity-raster",
            str(folder / "dem.tif"),
            "-o",
            str(rug),
            "--sizes",
            "0.3,0.6",
            "--step",
            "0.05",
        ],
    )
    assert r.exit_code == 0, r.output
    tracks = pd.read_csv(folder / "truth" / "tracks.csv")
    tracks[tracks.label == "urchin"].to_csv(tmp_path / "urchins.csv", index=False)
    r = runner.invoke(
        app,
        [
            "sdm",
            "--presences",
            str(tmp_path / "urchins.csv"),
            "--covariates",
            str(rug),
            "--truth-raster",
            str(folder / "truth" / "urchin_intensity.tif"),
            "-o",
            str(tmp_path / "sdm"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert 0.0 <= out["auc_mean"] <= 1.0 and 0.0 <= out["oracle_auc"] <= 1.0
    assert out["n_presence"] + out["n_dropped_no_covariates"] >= 10
    assert (tmp_path / "sdm" / "sdm_prediction.tif").exists()
    assert (tmp_path / "sdm" / "sdm_map.png").read_bytes()[:4] == b"\x89PNG"
    # derived rasters keep the DEM's grid: same origin and CRS, a whole multiple of its cell
    with (
        rasterio.open(folder / "dem.tif") as dem,
        rasterio.open(rug) as cov,
        rasterio.open(tmp_path / "sdm" / "sdm_prediction.tif") as pred,
    ):
        for ds in (cov, pred):
            assert (ds.transform.c, ds.transform.f) == (dem.transform.c, dem.transform.f)
            assert ds.transform.a / dem.transform.a == pytest.approx(1.0)  # step 0.05 = 1 cell
            assert ds.crs == dem.crs and ds.profile["tiled"] and np.isnan(ds.nodata)


def test_the_same_seed_gives_the_same_prediction_raster_bytes(tmp_path):
    """Issue 16, item 11: two fits with one seed gave rasters 1.7e-3 apart (liblinear
    shuffles its coordinates unless seeded)."""
    from pathlib import Path

    import rasterio
    from rasterio.transform import from_origin

    from reefcensus.analyse.sdm import predict_raster

    rng = np.random.default_rng(3)
    grid = np.stack([rng.uniform(1, 2, (48, 48)), rng.normal(size=(48, 48))]).astype("float32")
    cov_path = tmp_path / "cov.tif"
    with rasterio.open(
        cov_path, "w", driver="GTiff", width=48, height=48, count=2, dtype="float32",
        crs="EPSG:32755", transform=from_origin(0, 48, 1, 1),
    ) as ds:  # fmt: skip
        ds.write(grid)
    rows, cols = rng.integers(0, 48, 300), rng.integers(0, 48, 300)
    cov = pd.DataFrame({"rugosity": grid[0, rows, cols], "noise": grid[1, rows, cols]})
    y = (rng.uniform(size=300) < 1 / (1 + np.exp(-8 * (cov.rugosity - 1.5)))).astype(int)
    outs = []
    for k in range(2):
        model = fit_sdm(cov, y, folds=2, seed=0).model
        outs.append(
            predict_raster(model, [str(cov_path)], list(cov.columns), f"{tmp_path}/p{k}.tif")
        )
    assert Path(outs[0]).read_bytes() == Path(outs[1]).read_bytes()
