"""The two habitat models of one label's individuals, as the ``sdm`` pipeline stage and the
``reefcensus sdm`` command both fit them: MaxEnt (:mod:`reefcensus.analyse.sdm`) on the
presences and pseudo-absences (seeded), and the Poisson point-process model
(:mod:`reefcensus.analyse.ppm`) on the covariate rasters' cells, each individual weighted by
its ``p_real`` (the bayes posterior probability that it is real) where the table has one,
both refitted over ``draws`` draws of which individuals are real.

Their settings: :class:`reefcensus.analyse.sdm_settings.SDMSettings`."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from reefcensus.analyse.sdm import SDMResult
from reefcensus.analyse.sdm_settings import SDMSettings

#: presences a habitat model needs at least
MIN_PRESENCES = 10


def presence_weights(table: pd.DataFrame, *, use_p_real: bool = True) -> tuple[NDArray, str]:
    """``(weights, weighted_by)``: each row's ``p_real`` where the table has that column with
    a value (a row without one counts 1), else 1 for every row; ``weighted_by`` says which
    (``use_p_real`` False: every row 1, said so)."""
    has = "p_real" in table and bool(table["p_real"].notna().any())
    if has and use_p_real:
        p = pd.to_numeric(table["p_real"], errors="coerce").to_numpy(float)
        return np.where(np.isfinite(p), p, 1.0), "p_real"
    if has:
        return np.ones(len(table)), "none (--no-weights: every individual counted as real)"
    return np.ones(len(table)), "none (no p_real: every individual counted as real)"


@dataclass
class HabitatModels:
    """The fitted models and the points MaxEnt saw: ``xy`` (n, 2), presences first then the
    pseudo-absences, ``labels`` (1 presence, 0 pseudo-absence), ``covariates`` at them,
    ``weights`` (each presence's p_real, 1 for the pseudo-absences); ``ppm`` and
    ``comparison`` (or ``ppm_skipped``, why not)."""

    maxent: SDMResult
    xy: NDArray[np.float64]
    labels: NDArray[np.float64]
    covariates: pd.DataFrame
    weights: NDArray[np.float64]
    weighted_by: str
    ppm: dict[str, Any] | None = None
    comparison: dict[str, Any] | None = None
    ppm_skipped: str | None = None

    def record(self) -> dict[str, Any]:
        """MaxEnt's summary, ``weighted_by``, and ``ppm`` with ``comparison`` (or
        ``ppm_skipped``): what ``run.json`` keeps under the ``sdm`` stage."""
        out: dict[str, Any] = {**self.maxent.summary(), "weighted_by": self.weighted_by}
        if self.ppm is not None:
            out["ppm"], out["comparison"] = self.ppm, self.comparison
        else:
            out["ppm_skipped"] = self.ppm_skipped
        return out


def fit_habitat_models(
    presence_xy: NDArray[np.float64],
    covariate_paths: list[str],
    settings: SDMSettings,
    *,
    weights: NDArray[np.float64] | None = None,
    weighted_by: str = "none",
    seed: int = 0,
) -> HabitatModels:
    """Fit MaxEnt and the point-process model to the presences ``presence_xy`` (n, 2, in
    the rasters' CRS) against ``covariate_paths`` (GeoTIFFs on one grid), each presence
    weighted by ``weights`` (p_real; default 1).  Raises
    :class:`~reefcensus.errors.InputError` where the pseudo-absences do not fit the area; a
    point process the covariates leave too few individuals for is a note (``ppm_skipped``)."""
    from reefcensus.analyse.sdm import fit_sdm, pseudo_absences, sample_rasters

    p_xy = np.asarray(presence_xy, float).reshape(-1, 2)
    p_real = np.ones(len(p_xy)) if weights is None else np.asarray(weights, float)
    a_xy = pseudo_absences(
        p_xy,
        min_distance_m=settings.min_distance_m,
        max_distance_m=settings.max_distance_m,
        inside=lambda x, y: sample_rasters(covariate_paths, x, y).notna().all(axis=1).to_numpy(),
        rng=np.random.default_rng(seed),
    )
    xy = np.concatenate([p_xy, a_xy])
    labels = np.r_[np.ones(len(p_xy)), np.zeros(len(a_xy))]
    cov = sample_rasters(covariate_paths, xy[:, 0], xy[:, 1])
    w = np.r_[p_real, np.ones(len(a_xy))]
    maxent = fit_sdm(cov, labels, seed=seed, presence_weights=w)
    models = HabitatModels(maxent, xy, labels, cov, w, weighted_by)
    _point_process(models, covariate_paths, settings.draws, seed)
    return models


def _point_process(models: HabitatModels, paths: list[str], draws: int, seed: int) -> None:
    """The PPM beside MaxEnt (``ppm``, ``comparison``), both over ``draws`` draws of which
    individuals are real, into ``models``; covariates that leave too few individuals: a note
    (``ppm_skipped``), MaxEnt stands."""
    from reefcensus.analyse.ppm import compare_with_maxent, fit_ppm, raster_quadrature
    from reefcensus.analyse.sdm import maxent_draws
    from reefcensus.errors import InputError

    n = int(models.labels.sum())
    p_real = models.weights[:n]
    try:
        quad = raster_quadrature(paths)
        p_cov = models.covariates.iloc[:n]
        ppm = fit_ppm(models.xy[:n], p_cov, quad, weights=p_real, draws=draws, seed=seed)
    except InputError as exc:
        models.ppm_skipped = exc.reason
        return
    at = quad.covariates
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # elapid's chatter
        suit = models.maxent.model.predict(at)
    uncertain = bool((p_real < 1).any())  # all 1: every draw the same MaxEnt
    spread = (
        maxent_draws(models.covariates, models.labels, models.weights, at, draws=draws, seed=seed)
        if draws and uncertain
        else None
    )
    models.ppm = ppm.summary()
    models.comparison = compare_with_maxent(ppm, quad, suit, spread)
