"""Poisson point-process habitat model (an inhomogeneous Poisson process of individuals):
log λ(x) = b0 + b · z(x), z the covariate rasters at x, fitted by the Berman–Turner device
as a weighted Poisson GLM (scikit-learn) on a quadrature of the rasters' cells.

Each individual counts with its weight (``p_real``: the posterior probability that it is a
real animal, from the bayes aggregation), so the log-likelihood is the expected one over
which individuals are real:

    sum_i p_i log λ(x_i)  -  ∫ λ(x) dx.

The intervals carry the counting uncertainty: each of ``draws`` draws keeps individual i
with probability p_i (independently, seeded), refits, and draws ``NORMAL_PER_DRAW`` b from
that fit's normal approximation; the 2.5 and 97.5 percentiles of those b are the interval
(with every p_i = 1 it is the usual Wald interval).  Beside it: the fit counting every
individual as real (what one association taken at face value gives) with its Wald
interval, so the difference shows.

Coefficients are per standard deviation of each covariate over the surveyed area (the
quadrature), ``exp(b)`` the ratio of densities one SD apart; per unit: ``b / sd``.

Quadrature (Berman & Turner 1992, counting weights): one dummy point per block of
``stride x stride`` valid cells (the block's mean covariates; ``stride`` 1 unless there are
more than ``max_points`` valid cells), each individual a quadrature point of its block, and
each point of a block weighted by the block's area over its number of points.  With stride
1 the integral is exact for covariates constant over a cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import threadpool_limits

from reefcensus.errors import InputError

#: dummy points of the quadrature at most (beyond: blocks of stride x stride cells)
MAX_QUADRATURE_POINTS = 50_000
#: coefficient vectors drawn from each draw's normal approximation (cheap: no refit; they
#: steady the interval's percentiles)
NORMAL_PER_DRAW = 20


@dataclass
class Quadrature:
    """Dummy points of the surveyed area: ``covariates`` (one row per block, the mean of its
    valid cells), ``area_m2`` (the block's valid area); ``block_of(x, y)`` gives the block
    of points (-1 outside the valid area)."""

    covariates: pd.DataFrame
    area_m2: NDArray[np.float64]
    transform: Any
    stride: int
    block_index: NDArray[np.int64]  # (rows // stride, cols // stride) -> block, -1 if none

    @property
    def total_area_m2(self) -> float:
        return float(self.area_m2.sum())

    def block_of(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.int64]:
        from rasterio.transform import rowcol

        rows, cols = rowcol(self.transform, np.asarray(x, float), np.asarray(y, float))
        br, bc = np.asarray(rows) // self.stride, np.asarray(cols) // self.stride
        h, w = self.block_index.shape
        ok = (br >= 0) & (br < h) & (bc >= 0) & (bc < w)
        out = np.full(len(br), -1, dtype=np.int64)
        out[ok] = self.block_index[br[ok], bc[ok]]
        return out


def raster_quadrature(paths: list[str], *, max_points: int = MAX_QUADRATURE_POINTS) -> Quadrature:
    """The quadrature of the covariate rasters ``paths`` (one grid): every cell where all
    bands have data, in blocks when there are more than ``max_points`` such cells.  Bands are
    named as :func:`reefcensus.analyse.sdm.sample_rasters` names them."""
    import rasterio

    bands, names = [], []
    transform = None
    for path in paths:
        with rasterio.open(path) as ds:
            transform = transform or ds.transform
            data = ds.read(masked=True).astype(float).filled(np.nan)
            for b in range(ds.count):
                bands.append(data[b])
                names.append(ds.descriptions[b] or f"{path}:{b + 1}")
    stack = np.stack(bands)  # (k, h, w)
    valid = np.isfinite(stack).all(axis=0)
    n_valid = int(valid.sum())
    if n_valid == 0:
        raise InputError(
            paths[0], "no cell has a value in every covariate band", field="sdm covariates"
        )
    stride = max(1, math.ceil(math.sqrt(n_valid / max_points)))
    h, w = stack.shape[1:]
    hb, wb = -(-h // stride), -(-w // stride)
    pad = ((0, 0), (0, hb * stride - h), (0, wb * stride - w))
    vals = np.pad(np.where(valid, stack, 0.0), pad)
    ok = np.pad(valid, pad[1:]).astype(float)
    blocks = lambda a: a.reshape(*a.shape[:-2], hb, stride, wb, stride).sum(axis=(-3, -1))  # noqa: E731
    count = blocks(ok)
    sums = blocks(vals)
    has = count > 0
    index = np.full((hb, wb), -1, dtype=np.int64)
    index[has] = np.arange(int(has.sum()))
    assert transform is not None  # paths is not empty: the first raster's grid
    cell_area = abs(transform.a * transform.e - transform.b * transform.d)
    cov = pd.DataFrame((sums[:, has] / count[has]).T, columns=names)
    return Quadrature(cov, count[has] * cell_area, transform, stride, index)


@dataclass
class PPMResult:
    """The fitted point-process model.  ``coefficients``: one row per covariate with
    ``per_sd`` (b of the p_real-weighted fit), ``low``/``high`` (95 % over the draws of which
    individuals are real: counting uncertainty included), ``per_sd_certain`` with
    ``low_certain``/``high_certain`` (the fit counting every individual as real, as one
    association taken at face value would, and its Wald interval), ``sd`` (of the covariate
    over the area) and ``per_unit``."""

    coefficients: pd.DataFrame
    intercept: float
    mean: NDArray[np.float64]
    sd: NDArray[np.float64]
    n_presence: int
    expected_real: float
    n_dropped_no_covariates: int
    draws: int
    area_m2: float
    seed: int
    notes: list[str] = field(default_factory=list)

    def predict(self, frame: pd.DataFrame) -> NDArray[np.float64]:
        """Intensity (individuals per m², as detected) at covariates ``frame``."""
        z = (frame[list(self.coefficients["covariate"])].to_numpy(float) - self.mean) / self.sd
        return np.exp(self.intercept + z @ self.coefficients["per_sd"].to_numpy(float))

    def summary(self) -> dict[str, Any]:
        return {
            "model": "inhomogeneous Poisson point process (Berman-Turner, weighted by p_real)",
            "coefficients": self.coefficients.to_dict(orient="records"),
            "intercept": self.intercept,
            "n_presence": self.n_presence,
            "expected_real": self.expected_real,
            "n_dropped_no_covariates": self.n_dropped_no_covariates,
            "draws": self.draws,
            "area_m2": self.area_m2,
            "seed": self.seed,
            "notes": self.notes,
        }


def _glm(z_pres, w_pres, block_pres, z_quad, area_quad):
    """The Berman–Turner fit (scikit-learn's Poisson GLM, unpenalised, Newton–Cholesky):
    the coefficients with the intercept first, and their covariance (the inverse of the
    Fisher information, X' diag(w mu) X)."""
    from sklearn.linear_model import PoissonRegressor

    m = 1.0 + np.bincount(block_pres, minlength=len(area_quad))  # points per block
    w_q = area_quad / m
    w_p = w_q[block_pres]
    x = np.vstack([z_quad, z_pres])
    w = np.r_[w_q, w_p]
    y = np.r_[np.zeros(len(w_q)), w_pres / w_p]
    glm = PoissonRegressor(alpha=0.0, solver="newton-cholesky", max_iter=200, tol=1e-10)
    glm.fit(x, y, sample_weight=w)
    beta = np.r_[glm.intercept_, glm.coef_]
    design = np.column_stack([np.ones(len(x)), x])
    info = design.T @ (design * (w * np.exp(design @ beta))[:, None])
    return beta, np.linalg.inv(info)


def _fits(zp, p, block, zq, a, draws: int, seed: int):
    """The weighted fit, the fit counting every individual as real, and ``draws``
    coefficient vectors over which individuals are real (each draw: keep individual i with
    probability p_i, refit, draw from the fit's normal approximation; NaN where a draw keeps
    fewer than 2)."""
    beta, _ = _glm(zp, p, block, zq, a)
    certain = _glm(zp, np.ones(len(p)), block, zq, a)
    rng = np.random.default_rng(seed)
    samples = np.full((max(draws, 0), NORMAL_PER_DRAW, len(beta)), np.nan)
    for d in range(len(samples)):
        real = rng.uniform(size=len(p)) < p
        if real.sum() >= 2:
            b_d, c_d = _glm(zp[real], np.ones(int(real.sum())), block[real], zq, a)
            samples[d] = rng.multivariate_normal(b_d, c_d, NORMAL_PER_DRAW, method="cholesky")
    return beta, certain, samples.reshape(-1, len(beta))


def fit_ppm(
    presence_xy: ArrayLike,
    presence_covariates: pd.DataFrame,
    quadrature: Quadrature,
    *,
    weights: ArrayLike | None = None,
    draws: int = 200,
    seed: int = 0,
) -> PPMResult:
    """Fit the point-process model to individuals at ``presence_xy`` (n, 2) with covariates
    ``presence_covariates`` (columns those of the quadrature), each weighted by ``weights``
    (p_real in [0, 1]; default 1: every individual certain); see the module doc.
    Individuals without covariates are left out and counted."""
    xy = np.asarray(presence_xy, float).reshape(-1, 2)
    cols = list(quadrature.covariates.columns)
    zp_raw = presence_covariates[cols].to_numpy(float)
    p = np.ones(len(xy)) if weights is None else np.asarray(weights, float).copy()
    p[~np.isfinite(p)] = 1.0  # methods other than bayes: no p_real, every individual counts
    if ((p < 0) | (p > 1)).any():
        raise InputError(None, "p_real outside [0, 1]", field="individuals.p_real")
    block = quadrature.block_of(xy[:, 0], xy[:, 1])
    keep = np.isfinite(zp_raw).all(axis=1) & (block >= 0)
    zp_raw, p, block = zp_raw[keep], p[keep], block[keep]
    if p.sum() < 2:
        raise InputError(
            None, f"{p.sum():.1f} expected real individuals with covariates (need 2)",
            field="sdm",
        )  # fmt: skip
    zq_raw = quadrature.covariates.to_numpy(float)
    a = quadrature.area_m2
    mean = np.average(zq_raw, axis=0, weights=a)
    sd = np.sqrt(np.average((zq_raw - mean) ** 2, axis=0, weights=a))
    notes = []
    flat = sd <= 0
    if flat.any():
        notes.append("constant over the area (no effect estimable): " + ", ".join(
            c for c, f in zip(cols, flat, strict=True) if f))  # fmt: skip
        sd = np.where(flat, 1.0, sd)
    zq, zp = (zq_raw - mean) / sd, (zp_raw - mean) / sd
    use = np.r_[True, ~flat]  # the intercept, and the covariates that vary
    beta, b_all = np.full(len(use), np.nan), np.full(len(use), np.nan)
    cov = np.full((len(use), len(use)), np.nan)
    samples = np.full((max(draws, 0) * NORMAL_PER_DRAW, len(use)), np.nan)
    with threadpool_limits(1):  # small matrices: BLAS threads only contend (10x slower)
        b, (b1, c1), s = _fits(zp[:, ~flat], p, block, zq[:, ~flat], a, draws, seed)
    beta[use], b_all[use], cov[np.ix_(use, use)], samples[:, use] = b, b1, c1, s
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    z95 = 1.959963984540054
    rows = []
    for j, name in enumerate(cols, start=1):
        got = samples[:, j][np.isfinite(samples[:, j])]
        enough = len(got) >= 20 * NORMAL_PER_DRAW
        lo, hi = np.percentile(got, [2.5, 97.5]) if enough else (np.nan, np.nan)
        rows.append(
            {
                "covariate": name,
                "per_sd": float(beta[j]),
                "low": float(lo),
                "high": float(hi),
                "per_sd_certain": float(b_all[j]),
                "low_certain": float(b_all[j] - z95 * se[j]),
                "high_certain": float(b_all[j] + z95 * se[j]),
                "sd": float(sd[j - 1]),
                "per_unit": float(beta[j] / sd[j - 1]),
            }
        )
    if 0 < draws < 20:
        notes.append(f"{draws} draws: too few for a 95 % interval (need 20)")
    return PPMResult(
        coefficients=pd.DataFrame(rows),
        intercept=float(beta[0]),
        mean=mean,
        sd=sd,
        n_presence=int(keep.sum()),
        expected_real=float(p.sum()),
        n_dropped_no_covariates=int((~keep).sum()),
        draws=int(draws),
        area_m2=quadrature.total_area_m2,
        seed=seed,
        notes=notes,
    )


def compare_with_maxent(
    ppm: PPMResult,
    quadrature: Quadrature,
    maxent_weighted: ArrayLike,
    maxent_draws: ArrayLike | None = None,
) -> dict[str, Any]:
    """How the two habitat models agree over the surveyed area (the quadrature's points):
    ``rank_correlation`` (Spearman) of MaxEnt's suitability with the PPM's intensity;
    per covariate, ``maxent_direction`` (Spearman of MaxEnt's suitability with the
    covariate: its sign is MaxEnt's direction of effect) beside the PPM's coefficient; with
    ``maxent_draws`` (draws, points), ``maxent_range_median``: the median over the area of
    the width of the 95 % range of the suitability over the draws (0-1 scale)."""
    from scipy.stats import spearmanr

    m = np.asarray(maxent_weighted, float)
    cov = quadrature.covariates
    ok = np.isfinite(m)
    intensity = ppm.predict(cov)
    out: dict[str, Any] = {
        "rank_correlation": float(spearmanr(m[ok], intensity[ok])[0]),
        "covariates": [],
    }
    for row in ppm.coefficients.itertuples():
        z = cov[row.covariate].to_numpy(float)
        out["covariates"].append(
            {
                "covariate": row.covariate,
                "ppm_per_sd": row.per_sd,
                "ppm_low": row.low,
                "ppm_high": row.high,
                "maxent_direction": float(spearmanr(m[ok], z[ok])[0]),
            }
        )
    if maxent_draws is not None:
        d = np.asarray(maxent_draws, float)
        d = d[np.isfinite(d).all(axis=1)]
        if len(d) >= 2:
            lo, hi = np.percentile(d, [2.5, 97.5], axis=0)
            out["maxent_range_median"] = float(np.median(hi - lo))
            out["maxent_draws"] = len(d)
    return out
