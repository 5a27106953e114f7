"""A brute-force check of the habitat-informed density's sampler (issue 31): on tiny problems
whose association is certain, the draws of the coefficients b (and of the density ρ0) match
the exact posterior, computed here by numerical integration on a grid from the model written
out independently in numpy: the individuals an inhomogeneous Poisson process of intensity
``ρ0 e^{b·z(x)} P(detected | x)``, the Gamma prior on the survey's mean density
``ρ0 · mean(e^{b·z})`` over the footprints' cells, Normal(0, 2²) on each b.

The first test runs the coefficients' update alone (:func:`~reefcensus.aggregate.density.
habitat_step`: Metropolis steps with ρ0 integrated out, whose stationary law is b's marginal
posterior) on an effective area given cell by cell, so its target is exact; the second runs
the whole chain (:func:`~reefcensus.aggregate.bayes.label_posterior`) on a survey of four
image footprints, where the effective area comes from the model's random walkers (whose
Monte Carlo error, some 0.05 posterior s.d. here, the tolerance allows)."""

from __future__ import annotations

from pathlib import Path

import numba as nb
import numpy as np
import pandas as pd
import pytest
import rasterio
from rasterio.transform import from_origin
from scipy.stats import kstest

from reefcensus.aggregate.bayes import P_DETECT_GRID, Priors, label_posterior
from reefcensus.aggregate.covariates import load_covariates
from reefcensus.aggregate.density import COEFFICIENT_PRIOR_SD, habitat_step
from reefcensus.aggregate.motion import RandomWalkModel


@nb.njit(cache=True)
def _seed_numba(seed):
    np.random.seed(seed)  # noqa: NPY002  (the kernels draw from numba's own generator)


def exact_posterior(beta_axes, log_rho, z_det, z_cells, weight, shape, rate):
    """The posterior on the grid ``beta_axes`` (one axis per coefficient) × ``log_rho``
    (ln ρ0), normalised: ``z_det`` (K, C) the individuals' covariates, ``z_cells`` (N, C) the
    footprints' cells (equal areas), ``weight`` (N,) each cell's area × P(detected) (the
    integral of the intensity is ``ρ0 Σ weight e^{b·z}``)."""
    grids = np.meshgrid(*beta_axes, indexing="ij")
    b = np.stack([g.ravel() for g in grids], axis=1)  # (B, C)
    e = np.exp(b @ z_cells.T)  # (B, N)
    integral = e @ weight  # ∫ e^{b z} P(det) dx
    mean_e = e.mean(axis=1)  # the survey's mean density is ρ0 × this
    rho = np.exp(log_rho)[None, :]
    k = len(z_det)
    log_lik = k * np.log(rho) + (b @ z_det.sum(axis=0))[:, None] - rho * integral[:, None]
    mean_density = rho * mean_e[:, None]
    # Gamma(shape, rate) density of the mean density, times its Jacobian in ρ0 (mean_e), and
    # ρ0 for the grid in ln ρ0
    log_prior = (
        (shape - 1) * np.log(mean_density)
        - rate * mean_density
        + np.log(mean_e)[:, None]
        + np.log(rho)
        - 0.5 * ((b / COEFFICIENT_PRIOR_SD) ** 2).sum(axis=1)[:, None]
    )
    lp = log_lik + log_prior
    w = np.exp(lp - lp.max())
    return (w / w.sum()).reshape(*[len(a) for a in beta_axes], len(log_rho))


def _moments(axis, p):
    m = float((p * axis).sum())
    return m, float(np.sqrt((p * (axis - m) ** 2).sum()))


def _batch_se(draws, batches=50):
    """The Monte Carlo standard error of the mean of autocorrelated draws (batch means)."""
    means = np.array([b.mean() for b in np.array_split(draws, batches)])
    return float(means.std(ddof=1) / np.sqrt(batches))


def test_the_coefficients_update_samples_their_exact_marginal_posterior():
    # two covariates over 36 equal cells; each cell seen by 1 or 2 images at P_D 0.6 (its
    # weight area × (1 - 0.4^c)); 9 individuals placed mostly where covariate 0 is high
    rng = np.random.default_rng(31)
    z_cells = rng.standard_normal((36, 2))
    z_cells = (z_cells - z_cells.mean(axis=0)) / z_cells.std(axis=0)
    seen = 1 + (np.arange(36) % 3 == 0)
    p_det = 0.6
    weight = 0.25 * (1 - (1 - p_det) ** seen)
    order = np.argsort(-z_cells[:, 0])
    z_det = z_cells[np.r_[order[:6], order[20:23]]]
    shape, rho_ref = 4.0, 0.5
    rate = shape / rho_ref
    k = len(z_det)
    # the sampler's habitat tuple, the walkers being the cells themselves (exact); a second
    # P_D column (another P_D) that the update at column 1 must not use
    walk_acc = np.column_stack([np.full(36, 0.25 * 0.1), weight])
    habitat = (
        z_det.copy(),
        z_cells.copy(),
        walk_acc,
        z_cells.copy(),
        np.zeros((0, 2)),
        np.zeros(2),
        np.array([COEFFICIENT_PRIOR_SD, 0.2]),
    )
    alarm = np.zeros(k, dtype=np.bool_)
    pred = np.full(k, -1, dtype=np.int64)
    beta = np.zeros(2)
    steps = np.full(2, 0.2)
    work = np.zeros(2)
    _seed_numba(2031)
    sweeps, burn = 24_000, 2_000
    draws = np.empty((sweeps - burn, 2))
    for s in range(sweeps):
        got = habitat_step(beta, steps, habitat, alarm, pred, shape, rate, 1, s < burn, work)
        assert got == k
        if s >= burn:
            draws[s - burn] = beta
    axis = np.linspace(-5.0, 5.0, 201)
    post = exact_posterior(
        (axis, axis), np.linspace(-9.0, 4.0, 400), z_det, z_cells, weight, shape, rate
    )
    for c in range(2):
        marginal = post.sum(axis=(1 - c, 2))
        mean, sd = _moments(axis, marginal)
        se = _batch_se(draws[:, c])
        assert abs(draws[:, c].mean() - mean) < 4 * se, (c, draws[:, c].mean(), mean, se)
        assert abs(draws[:, c].std() / sd - 1) < 0.06, (c, draws[:, c].std(), sd)
        cdf = np.cumsum(marginal)
        # thinned to nearly independent draws
        assert kstest(draws[::20, c], lambda q, cdf=cdf: np.interp(q, axis, cdf)).pvalue > 1e-3
    # the effect of covariate 0 is learnt (the individuals sit where it is high) and the
    # correlation of the two coefficients is the exact one
    p_b = post.sum(axis=2)
    m0, s0 = _moments(axis, p_b.sum(axis=1))
    m1, s1 = _moments(axis, p_b.sum(axis=0))
    corr = float((p_b * np.outer(axis - m0, axis - m1)).sum() / (s0 * s1))
    assert m0 > 2 * s0
    assert abs(np.corrcoef(draws.T)[0, 1] - corr) < 0.05, (np.corrcoef(draws.T)[0, 1], corr)


def _quadrant_survey(tmp: Path):
    """A 4 x 4 m raster of 0.5 m cells (a gradient in x and y), four images each over one
    2 x 2 m quadrant, 1000 s apart (no link can join detections of two images: one
    individual per detection), 12 detections, most where the covariate is high."""
    cell, h, w = 0.5, 8, 8
    values = np.tile(np.arange(w, dtype=float), (h, 1)) + 0.3 * np.arange(h)[:, None]
    path = tmp / "gradient.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=w,
        height=h,
        count=1,
        dtype="float32",
        transform=from_origin(0.0, 4.0, cell, cell),
    ) as ds:
        ds.write(values[None].astype(np.float32))
    boxes = [(0, 0, 2, 2), (2, 0, 4, 2), (0, 2, 2, 4), (2, 2, 4, 4)]
    foot = pd.DataFrame(
        [(1000.0 * i, *b) for i, b in enumerate(boxes)],
        columns=["timestamp", "xmin", "ymin", "xmax", "ymax"],
    )
    rng = np.random.default_rng(1)
    rows = []
    for i, (count, b) in enumerate(zip((1, 4, 2, 5), boxes, strict=True)):
        for _ in range(count):
            rows.append((1000.0 * i, rng.uniform(b[0], b[2]), rng.uniform(b[1], b[3])))
    det = pd.DataFrame(rows, columns=["timestamp", "x", "y"])
    det["detection_id"] = np.arange(len(det))
    # each detection's cell's value (row 0 at the top, y 3.5-4)
    col = np.floor(det["x"].to_numpy() / cell).astype(int)
    row = np.floor((4.0 - det["y"].to_numpy()) / cell).astype(int)
    return path, foot, det, values, values[row, col]


@pytest.mark.long
def test_the_chain_samples_b_and_the_density_from_their_exact_posterior(tmp_path):
    path, foot, det, values, det_values = _quadrant_survey(tmp_path)
    covariates = load_covariates([str(path)], foot)
    p_det, rho_ref = float(P_DETECT_GRID[40]), 0.5
    # animals that stay put (the walkers' margin is ~0): every walker is in one footprint
    model = RandomWalkModel(
        sigma2_m2_per_s=1e-9, density_per_m2=rho_ref, gate_max_gap_s=600.0, gate_max_distance_m=0.5
    )
    priors = Priors(
        p_detect=p_det,
        false_alarms_per_image=0.0,
        learn_sigma2=False,
        learn_localisation=False,
        density_covariates=covariates,
    )
    post = label_posterior(
        det, foot, model=model, priors=priors, sweeps=8000, burn_in=500, seed=3, chains=2
    )
    assert (post.abundance_samples == len(det)).all()  # the association is certain
    assert post.coefficient_samples is not None
    b, rho = post.coefficient_samples[:, 0], post.density_samples
    # the model written out: standardised over the footprints' cells (all 64), each cell
    # seen once at P_D
    mean, sd = values.mean(), values.std()
    z_cells = ((values.ravel() - mean) / sd)[:, None]
    z_det = ((det_values - mean) / sd)[:, None]
    axis = np.linspace(-3.0, 5.0, 801)
    log_rho = np.linspace(np.log(rho_ref) - 8, np.log(rho_ref) + 4, 1200)
    weight = np.full(64, 0.25 * p_det)
    post_grid = exact_posterior((axis,), log_rho, z_det, z_cells, weight, 4.0, 4.0 / rho_ref)
    # b: per s.d. of the covariate (the chain's scale)
    m_b, s_b = _moments(axis, post_grid.sum(axis=1))
    m_r, s_r = _moments(np.exp(log_rho), post_grid.sum(axis=0))
    # per chain: the batch means of the two chains apart
    half = len(b) // 2
    se_b = np.hypot(_batch_se(b[:half]), _batch_se(b[half:])) / 2
    se_r = np.hypot(_batch_se(rho[:half]), _batch_se(rho[half:])) / 2
    # the walkers' Monte Carlo error of the effective area moves b's posterior by some
    # 0.05 s.d. on this survey: allowed 0.1 s.d. beside the chain's own error
    assert abs(b.mean() - m_b) < 0.1 * s_b + 4 * se_b, (b.mean(), m_b, se_b)
    assert abs(b.std() / s_b - 1) < 0.08, (b.std(), s_b)
    assert abs(rho.mean() - m_r) < 0.05 * s_r + 4 * se_r, (rho.mean(), m_r, se_r)
    assert abs(rho.std() / s_r - 1) < 0.08, (rho.std(), s_r)
    assert m_b > 0.5 * s_b  # the individuals' habitat is above the survey's mean
