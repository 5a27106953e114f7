"""The bayes model's constants, priors and settings (:mod:`reefcensus.aggregate.bayes`):
the P_D grid, :class:`Priors`, the default random walk and its bounds, the sampler's
sweeps and the detector score's odds."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.errors import InputError

#: the P_D grid of the sampler (griddy Gibbs): 0.02 .. 0.99
P_DETECT_GRID = np.round(np.linspace(0.02, 0.99, 50), 4)


#: points of the fine P_D grid over a range (``p_detect_range`` of :func:`label_posterior`)
P_DETECT_FINE = 25


#: fewer kept sweeps per chain than this, or a smaller effective sample size of the
#: abundance, and the result says its interval is not to be trusted
MIN_KEPT_SWEEPS = 100


MIN_ESS = 100


def default_model(**fields: Any) -> RandomWalkModel:
    """The lobster random walk with the gates this method wants: wide enough to keep every
    plausible true link (d^2 <= 13.8, i.e. 99.9 %; 3 m; 600 s), since the posterior, not the
    gate, decides; 0.05 m localisation error."""
    base: dict[str, Any] = {
        "localisation_sd_m": 0.05,
        "gate_d2": 13.8,
        "gate_max_distance_m": 3.0,
        "gate_max_gap_s": 600.0,
    }
    return RandomWalkModel(**{**base, **fields})


@dataclass(frozen=True, kw_only=True)
class Priors:
    """Weak priors of the observation parameters, or fixed values.

    ``p_detect_beta``: Beta(a, b) of the detection probability (default (1, 1): flat);
    ``false_alarms_gamma``: Gamma(shape, rate) of the false alarms per image (default (1, 10):
    mean 0.1 per image, a weight of 10 images against a survey's thousands)."""

    p_detect_beta: tuple[float, float] = (1.0, 1.0)
    false_alarms_gamma: tuple[float, float] = (1.0, 10.0)
    p_detect: float | None = None  # fixed instead of learnt
    false_alarms_per_image: float | None = None  # fixed instead of learnt
    #: learn the density too (Gamma prior of shape ``density_shape`` and mean the model's
    #: nominal density); False: the nominal density is taken as known
    learn_density: bool = True
    density_shape: float = 4.0
    #: learn the walk's σ² (default) within ``sigma2_range_factor`` times the model's σ²
    #: (a flat prior on the log scale: no pull towards the model's value); False: the
    #: model's σ² is taken as known
    learn_sigma2: bool = True
    sigma2_range_factor: tuple[float, float] = (0.01, 100.0)
    #: learn the localisation error (one per survey and label, the s.d. per axis of a
    #: detection's position; default) within ``localisation_sd_range_m`` (flat on the log
    #: scale); False: the model's ``localisation_sd_m`` is taken as known
    learn_localisation: bool = True
    localisation_sd_range_m: tuple[float, float] = (0.02, 2.0)
    #: the detector's score distributions of true and false detections
    #: (:class:`~reefcensus.aggregate.evidence.ScoreModel`, e.g. from verified detections):
    #: each detection the method calls real is weighed by its score's likelihood ratio; None:
    #: scores are not used
    score_model: Any = None
    #: the habitat covariates of the density (:class:`~reefcensus.aggregate.covariates.
    #: DensityCovariates`): ln ρ(x) = ln ρ + b · z(x), b learnt (:mod:`.density`); None:
    #: a homogeneous density
    density_covariates: Any = None
    #: b fixed instead of learnt (one per covariate; the MAP without a chain)
    density_coefficients: tuple[float, ...] | None = None


def sampler_settings(
    n: int, sweeps: int | None, burn_in: int | None, n_paths: int | None
) -> tuple[int, int, int]:
    """The defaults of :func:`label_posterior` for ``n`` detections."""
    if sweeps is None:
        sweeps = 1500 if n <= 10_000 else max(300, int(1500 * 10_000 / n))
    if burn_in is None:
        burn_in = sweeps // 5
    if n_paths is None:
        n_paths = 128 if n <= 10_000 else 64
    return int(sweeps), int(burn_in), int(n_paths)


#: pilot chains at most, each at the walk the one before learnt, before the final chains
WALK_ROUNDS = 3


#: the gates of a learnt walk: its plug-in σ² times this, its localisation error times the
#: square root (links that far are kept, so that the chain can reach them)
GATE_WIDEN = 4.0


def walk_bounds(model: RandomWalkModel, priors: Priors) -> tuple[float, float]:
    """The range of the learnt σ² (m² s^-1): ``priors.sigma2_range_factor`` times the
    model's (nominal) σ²."""
    nominal = max(model.sigma2_m2_per_s, 1e-6)
    f_lo, f_hi = priors.sigma2_range_factor
    return nominal * f_lo, nominal * f_hi


def _score_log_ratio(det: pd.DataFrame, priors: Priors) -> np.ndarray:
    """Each detection's score log likelihood ratio, true against false (0 everywhere without
    a score model); a score model needs a ``score`` column."""
    if priors.score_model is None:
        return np.zeros(len(det))
    if "score" not in det:
        raise InputError(
            None,
            "the score model weighs each detection by its score, but the table has no 'score'",
            field="score",
            expected="a detector score in [0, 1] per detection",
        )
    return priors.score_model.log_ratio(det["score"].to_numpy(float))
