"""The habitat point-process model (``analyse/ppm.py``) and MaxEnt weighted by p_real, on
small worlds whose habitat effect is known: animals an inhomogeneous Poisson process with
log density b0 + b z, z a smooth standardised covariate raster."""

import numpy as np
import pandas as pd
import pytest
import rasterio
from rasterio.transform import from_origin
from scipy.ndimage import gaussian_filter

from reefcensus.analyse.ppm import compare_with_maxent, fit_ppm, raster_quadrature
from reefcensus.analyse.sdm import fit_sdm, maxent_draws, pseudo_absences, sample_rasters

CELL_M = 0.25
SIDE = 60  # cells: 15 m x 15 m
TRUE_B = 0.8  # per SD of the covariate


def world(path, seed: int, b: float = TRUE_B, density: float = 1.2):
    """The covariate raster at ``path`` (one band, 'rugosity', mean 0, SD 1) and the animals
    (n, 2) of an inhomogeneous Poisson process with log density linear in it, slope ``b``."""
    rng = np.random.default_rng(seed)
    z = gaussian_filter(rng.normal(size=(SIDE, SIDE)), 3)
    z = (z - z.mean()) / z.std()
    with rasterio.open(
        path, "w", driver="GTiff", width=SIDE, height=SIDE, count=1, dtype="float64",
        crs="EPSG:32755", transform=from_origin(0, SIDE * CELL_M, CELL_M, CELL_M),
        nodata=np.nan,
    ) as ds:  # fmt: skip
        ds.write(z[None])
        ds.set_band_description(1, "rugosity")
    lam = np.exp(b * z)
    lam *= density / lam.mean()
    n = rng.poisson(lam * CELL_M**2)
    r, c = np.nonzero(n)
    r, c = np.repeat(r, n[r, c]), np.repeat(c, n[r, c])
    x = (c + rng.uniform(size=len(c))) * CELL_M
    y = SIDE * CELL_M - (r + rng.uniform(size=len(r))) * CELL_M
    return np.column_stack([x, y])


def false_individuals(path, seed: int, n: int = 120):
    """``n`` points where the covariate is low (below -0.8 SD): false alarms placed to pull
    the habitat effect towards zero or below."""
    rng = np.random.default_rng(seed + 1000)
    cand = rng.uniform(0, SIDE * CELL_M, (20 * n, 2))
    z = sample_rasters([str(path)], cand[:, 0], cand[:, 1]).iloc[:, 0].to_numpy()
    return cand[z < -0.8][:n]


def _fit(path, xy, weights=None, draws=60, seed=0):
    q = raster_quadrature([str(path)])
    cov = sample_rasters([str(path)], xy[:, 0], xy[:, 1])
    return fit_ppm(xy, cov, q, weights=weights, draws=draws, seed=seed), q


def test_the_weighted_fit_recovers_the_effect_and_false_individuals_do_not_drive_it(tmp_path):
    """Real animals (p_real 0.97) and false alarms where the habitat is poor (p_real 0.03):
    counted alike, the false ones erase the effect; weighted by p_real, the estimate is
    near the truth and its interval covers it."""
    path = tmp_path / "z.tif"
    real = world(path, seed=3)
    fake = false_individuals(path, seed=3)
    xy = np.vstack([real, fake])
    p_real = np.r_[np.full(len(real), 0.97), np.full(len(fake), 0.03)]
    weighted, _ = _fit(path, xy, p_real)
    w = weighted.coefficients.iloc[0]
    assert len(fake) == 120 and len(real) > 200
    assert w.per_sd_certain < TRUE_B - 0.4  # counted alike, the false alarms drive the fit
    assert w.high_certain < TRUE_B
    assert abs(w.per_sd - TRUE_B) < 0.15
    assert w.low < TRUE_B < w.high and w.low > 0
    assert weighted.expected_real == pytest.approx(p_real.sum())
    assert weighted.n_presence == len(xy) and weighted.n_dropped_no_covariates == 0


def test_the_intervals_cover_the_truth_and_zero_when_there_is_no_effect(tmp_path):
    """Eight worlds with the effect and eight without: the 95 % interval (every animal
    certain: the Wald interval) covers b in at least 7 of 8 of each."""
    covered = {TRUE_B: 0, 0.0: 0}
    for b in covered:
        for seed in range(8):
            path = tmp_path / f"z{b}_{seed}.tif"
            res, _ = _fit(path, world(path, seed, b=b), draws=0)
            c = res.coefficients.iloc[0]
            covered[b] += int(c.low_certain <= b <= c.high_certain)
    assert covered[TRUE_B] >= 7 and covered[0.0] >= 7, covered


def test_uncertain_individuals_widen_the_interval(tmp_path):
    """The same animals, certain (p_real 1) and half of them uncertain (p_real 0.5): the
    interval over the draws is wider than the one counting every individual as real only
    in the second; with every p_real 1 the two agree."""
    path = tmp_path / "z.tif"
    xy = world(path, seed=5)
    certain, _ = _fit(path, xy, np.ones(len(xy)), draws=100)
    half = np.where(np.arange(len(xy)) % 2 == 0, 1.0, 0.5)
    unsure, _ = _fit(path, xy, half, draws=100)
    c, u = certain.coefficients.iloc[0], unsure.coefficients.iloc[0]
    width = lambda r, s="": r[f"high{s}"] - r[f"low{s}"]  # noqa: E731
    assert width(c) == pytest.approx(width(c, "_certain"), rel=0.15)
    assert width(u) > 1.1 * width(u, "_certain")
    assert u.per_sd_certain == c.per_sd == c.per_sd_certain  # the same animals, counted 1


def test_the_fit_is_deterministic_with_its_seed(tmp_path):
    path = tmp_path / "z.tif"
    xy = world(path, seed=7)
    p = np.random.default_rng(0).uniform(0.3, 1.0, len(xy))
    one, _ = _fit(path, xy, p, draws=40, seed=11)
    two, _ = _fit(path, xy, p, draws=40, seed=11)
    other, _ = _fit(path, xy, p, draws=40, seed=12)
    pd.testing.assert_frame_equal(one.coefficients, two.coefficients)
    assert one.coefficients.low[0] != other.coefficients.low[0]
    assert one.coefficients.per_sd[0] == other.coefficients.per_sd[0]  # the weighted fit


def test_blocks_of_cells_when_the_raster_is_large(tmp_path):
    """With fewer quadrature points than cells (blocks of 2 x 2), the area is kept and the
    estimate stays near the one on every cell."""
    path = tmp_path / "z.tif"
    xy = world(path, seed=2)
    full, q_full = _fit(path, xy, draws=0)
    q = raster_quadrature([str(path)], max_points=SIDE * SIDE // 4)
    assert q.stride == 2 and len(q.covariates) == SIDE * SIDE // 4
    assert q.total_area_m2 == pytest.approx(q_full.total_area_m2) == pytest.approx(225.0)
    cov = sample_rasters([str(path)], xy[:, 0], xy[:, 1])
    coarse = fit_ppm(xy, cov, q, draws=0)
    assert coarse.coefficients.per_sd[0] == pytest.approx(full.coefficients.per_sd[0], abs=0.1)


def test_maxent_weighted_by_p_real_and_beside_the_ppm(tmp_path):
    """MaxEnt with the false alarms weighted by their p_real finds suitability rising with
    the covariate, as the PPM does (rank correlation of the two over the area near 1); over
    draws of which individuals are real its suitability moves, by the same amount for one
    seed."""
    path = tmp_path / "z.tif"
    real = world(path, seed=4)
    fake = false_individuals(path, seed=4)
    xy = np.vstack([real, fake])
    p_real = np.r_[np.full(len(real), 0.97), np.full(len(fake), 0.03)]
    inside = lambda x, y: sample_rasters([str(path)], x, y).notna().all(axis=1).to_numpy()  # noqa: E731
    a_xy = pseudo_absences(
        xy, min_distance_m=0.3, max_distance_m=1.5, inside=inside, rng=np.random.default_rng(0)
    )
    pts = np.vstack([xy, a_xy])
    labels = np.r_[np.ones(len(xy)), np.zeros(len(a_xy))]
    cov = sample_rasters([str(path)], pts[:, 0], pts[:, 1])
    weights = np.r_[p_real, np.ones(len(a_xy))]
    me = fit_sdm(cov, labels, folds=3, seed=0, presence_weights=weights)
    alike = fit_sdm(cov, labels, folds=3, seed=0)
    ppm, q = _fit(path, xy, p_real, draws=30)
    suit = me.model.predict(q.covariates)
    draws = maxent_draws(cov, labels, weights, q.covariates, draws=6, seed=0)
    again = maxent_draws(cov, labels, weights, q.covariates, draws=6, seed=0)
    comp = compare_with_maxent(ppm, q, suit, draws)
    assert me.expected_real == pytest.approx(p_real.sum())
    assert me.auc_mean > alike.auc_mean + 0.05  # the false alarms blur the unweighted one
    assert comp["covariates"][0]["maxent_direction"] > 0.8
    assert comp["rank_correlation"] > 0.8
    assert 0 < comp["maxent_range_median"] < 0.5 and comp["maxent_draws"] == 6
    np.testing.assert_array_equal(draws, again)


def test_the_sdm_stage_weighs_by_p_real_and_reports_both_models(tmp_path):
    """The pipeline's ``sdm`` stage on a run folder whose individuals carry p_real (real
    animals 0.97, false alarms in poor habitat 0.03): the PPM's effect near the truth with
    an interval that covers it, the count-everyone fit below it, MaxEnt weighted and its
    prediction a COG; the habitat section and the methods say so."""
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.pipeline.report.sections.habitat import sdm_html
    from reefcensus.pipeline.stage import Context
    from reefcensus.pipeline.stages import sdm

    out = tmp_path / "run"
    out.mkdir()
    real = world(out / "complexity.tif", seed=6)
    fake = false_individuals(out / "complexity.tif", seed=6)
    xy = np.vstack([real, fake])
    pd.DataFrame(
        {
            "x": xy[:, 0],
            "y": xy[:, 1],
            "label": "lobster",
            "p_real": np.r_[np.full(len(real), 0.97), np.full(len(fake), 0.03)],
        }
    ).to_parquet(out / "individuals.parquet")
    cfg = PipelineConfig.model_validate(
        {"sdm": {"label": "lobster", "min_distance_m": 0.3, "max_distance_m": 1.5, "draws": 20}}
    )
    ctx = Context(out, None, tmp_path / "s.toml", cfg, tmp_path, {})  # type: ignore[arg-type]
    rec = sdm.run(ctx)
    assert rec["weighted_by"] == "p_real"
    (c,) = rec["ppm"]["coefficients"]
    assert abs(c["per_sd"] - TRUE_B) < 0.2 and c["low"] < TRUE_B < c["high"]
    assert c["per_sd_certain"] < TRUE_B - 0.4
    assert rec["comparison"]["maxent_draws"] == 20
    assert rec["comparison"]["covariates"][0]["maxent_direction"] > 0.5
    with rasterio.open(out / "sdm_prediction.tif") as ds:  # test_sdm_cog.py: all of a COG
        assert ds.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
    html = sdm_html(rec)
    assert f"{c['low']:.2f} to {c['high']:.2f}" in html and "weighted by its p_real" in html
    assert "counting uncertainty included" in html

    class _Report:
        config, seed = cfg, 0

        def record(self, name):
            return rec

    names = [name for name, _ in sdm.methods(_Report())]  # type: ignore[arg-type]
    assert names == ["species distribution model", "habitat point-process model"]
