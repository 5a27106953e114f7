"""Small statistics shared by several layers (analysis, evaluation, figures, the report):
intervals for counts, proportions and means, a count corrected by a detector's precision and
recall, and a moving mean.  Arrays and numbers in, numbers or tables out; no I/O, and nothing
here imports a pipeline stage, so every layer may import it."""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike


def moving_average(scores: pd.DataFrame, window: int = 10) -> pd.DataFrame:
    """IoU against true cover: a ``window``-tile moving mean and standard error, tiles
    ordered by cover (thesis Fig. 6.8).

    Parameters
    ----------
    scores : DataFrame
        ``cover, iou`` per tile.

    Returns
    -------
    DataFrame
        ``cover, iou, iou_mean, iou_se`` ordered by cover (NaN where the window holds fewer
        than ``max(2, window // 2)`` tiles).
    """
    s = scores.sort_values("cover", kind="stable").reset_index(drop=True)
    roll = s["iou"].rolling(window, min_periods=max(2, window // 2), center=True)
    return pd.DataFrame(
        {
            "cover": s["cover"],
            "iou": s["iou"],
            "iou_mean": roll.mean(),
            "iou_se": roll.std() / np.sqrt(roll.count()),
        }
    )


def poisson_interval(count: int, level: float = 0.95) -> tuple[float, float]:
    """The exact (Garwood) interval of a Poisson mean from one observed ``count``:
    ``(chi2(a/2, 2k)/2, chi2(1-a/2, 2k+2)/2)``, with 0 as the lower end for ``count == 0``.

    >>> tuple(round(v, 3) for v in poisson_interval(10))
    (4.795, 18.39)
    """
    from scipy.stats import chi2

    if count < 0:
        raise ValueError(f"a count cannot be negative, got {count}")
    a = 1 - level
    low = 0.0 if count == 0 else float(chi2.ppf(a / 2, 2 * count) / 2)
    return low, float(chi2.ppf(1 - a / 2, 2 * count + 2) / 2)


def proportion_interval(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (statsmodels); ``(nan, nan)`` for no
    trials.

    >>> tuple(round(v, 3) for v in proportion_interval(9, 10))
    (0.596, 0.982)
    """
    from statsmodels.stats.proportion import proportion_confint

    if trials == 0:
        return float("nan"), float("nan")
    low, high = proportion_confint(successes, trials, alpha=1 - level, method="wilson")
    return float(low), float(high)


def mean_interval(values: ArrayLike, level: float = 0.95) -> dict[str, float]:
    """Mean of ``values`` with its t-based interval ``mean ± t(1-a/2, n-1) · sd / sqrt(n)``.

    Returns ``mean, sd, se, n, low, high`` (``low``/``high`` NaN with fewer than two values).

    >>> r = mean_interval([1.0, 2.0, 3.0])
    >>> round(r["low"], 3), round(r["high"], 3)
    (-0.484, 4.484)
    """
    from scipy.stats import t

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = len(v)
    mean = float(v.mean()) if n else float("nan")
    sd = float(v.std(ddof=1)) if n > 1 else float("nan")
    se = sd / np.sqrt(n) if n > 1 else float("nan")
    half = float(t.ppf(1 - (1 - level) / 2, n - 1) * se) if n > 1 else float("nan")
    return {"mean": mean, "sd": sd, "se": se, "n": n, "low": mean - half, "high": mean + half}


def corrected_count(
    n_detected: int,
    *,
    true_positives: int,
    false_positives: int,
    false_negatives: int,
    level: float = 0.95,
    draws: int = 20_000,
    seed: int = 0,
) -> dict[str, float]:
    """The number of individuals behind ``n_detected`` detections, given the detector's
    precision and recall measured on a verified set (``true_positives``, ``false_positives``,
    ``false_negatives`` there).

    Monte Carlo over the uncertainty of both rates: precision ``P ~ Beta(tp + ½, fp + ½)`` and
    recall ``R ~ Beta(tp + ½, fn + ½)`` (Jeffreys priors); of the ``n_detected``, ``T ~
    Binomial(n, P)`` are real; with a flat prior on the true number ``N``, the missed ones are
    ``N - T ~ NegativeBinomial(T + 1, R)``.  Returns the point estimate ``n · P̂ / R̂``
    (``estimate``), the ``median``, and the ``low``/``high`` percentiles of ``N`` at ``level``,
    with the measured ``precision`` and ``recall``.

    >>> r = corrected_count(40, true_positives=90, false_positives=10, false_negatives=10)
    >>> r["estimate"], r["low"] <= 40 <= r["high"]
    (40.0, True)
    """
    tp, fp, fn = int(true_positives), int(false_positives), int(false_negatives)
    if min(n_detected, tp, fp, fn) < 0:
        raise ValueError("counts cannot be negative")
    rng = np.random.default_rng(seed)
    p = rng.beta(tp + 0.5, fp + 0.5, draws)
    r = rng.beta(tp + 0.5, fn + 0.5, draws)
    real = rng.binomial(n_detected, p)
    total = real + rng.negative_binomial(real + 1, r)
    a = 1 - level
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    return {
        "estimate": n_detected * precision / recall if recall else float("nan"),
        "median": float(np.median(total)),
        "low": float(np.quantile(total, a / 2)),
        "high": float(np.quantile(total, 1 - a / 2)),
        "precision": precision,
        "recall": recall,
    }
