"""Priors of the bayes method from evidence the survey itself holds (issue 14, item 2b).

- **Detection probability from stationary targets.**  A target that does not move (an urchin,
  counted once in the mosaic) is inside the view of ``k`` raw images, found by reprojecting
  its mosaic position into every image (:func:`reefcensus.localise.views.views_of_points`),
  and the detector found it in ``m`` of them
  (:func:`reefcensus.localise.views.stationary_view_counts`): ``m`` successes in ``k``
  trials of ``P_D``.
  Repeat views of one target are not independent (a half-hidden urchin is missed in most of
  its frames), so the counts are shrunk by the design effect of clustered binomial data,
  ``D = 1 + (k0 - 1) ICC``, with the intra-class correlation estimated across targets
  (Fleiss's ANOVA estimator), before they enter ``Beta(a + Σm / D, b + Σ(k - m) / D)``.
  The detector's ``P_D`` on one class stands for its ``P_D`` on another only as far as the
  two look alike to it: ``weight`` (0..1) discounts the evidence further.
- **False alarms per image from verification verdicts.**  The annotation tool's verdicts on a
  random sample of a label's detections (``true`` / ``false``) give its precision
  ``~ Beta(a + n_true, b + n_false)``; a survey with ``D`` detections of the label in
  ``N`` images then has ``λ = (1 - precision) D / N`` false alarms per image, whose
  distribution is matched (mean and variance) by a Gamma.

Each function returns a :class:`DerivedPrior`: the prior's parameters and the evidence behind
them, as the pipeline records it in ``run.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class DerivedPrior:
    """``params``: Beta (a, b) of P_D or Gamma (shape, rate) of false alarms per image;
    ``mean``; ``evidence``: the counts and estimates behind them."""

    kind: str  # "beta" or "gamma"
    params: tuple[float, float]
    mean: float
    evidence: dict[str, Any] = field(default_factory=dict)

    def interval(self, level: float = 0.95) -> tuple[float, float]:
        from scipy import stats

        a, b = self.params
        dist = stats.beta(a, b) if self.kind == "beta" else stats.gamma(a, scale=1.0 / b)
        lo, hi = dist.ppf([(1 - level) / 2, (1 + level) / 2])
        return float(lo), float(hi)


def intra_class_correlation(trials: np.ndarray, successes: np.ndarray) -> float:
    """Fleiss's ANOVA estimator of the intra-class correlation of clustered binary outcomes
    (``successes[i]`` of ``trials[i]`` in cluster ``i``), clipped to [0, 1]; 0 when it
    cannot be estimated (fewer than two clusters, or every outcome alike)."""
    k = np.asarray(trials, dtype=float)
    m = np.asarray(successes, dtype=float)
    keep = k > 0
    k, m = k[keep], m[keep]
    N, K = len(k), k.sum()
    if N < 2 or K <= N:
        return 0.0
    p = m.sum() / K
    p_i = m / k
    msb = float((k * (p_i - p) ** 2).sum() / (N - 1))
    msw = float((k * p_i * (1 - p_i)).sum() / (K - N))
    k0 = (K - (k**2).sum() / K) / (N - 1)
    denom = msb + (k0 - 1) * msw
    if denom <= 0:
        return 0.0
    return float(np.clip((msb - msw) / denom, 0.0, 1.0))


def p_detect_prior_from_views(
    views: ArrayLike,
    detected: ArrayLike,
    *,
    base: tuple[float, float] = (1.0, 1.0),
    weight: float = 1.0,
) -> DerivedPrior:
    """Beta prior of P_D from stationary targets: ``views[i]`` images saw target ``i``,
    ``detected[i]`` of them detected it.

    The pooled counts are divided by the design effect (repeat views of one target are
    correlated, see the module doc) and by ``1 / weight``, then added to ``base``.
    """
    k = np.asarray(views, dtype=float)
    m = np.asarray(detected, dtype=float)
    if k.shape != m.shape or k.ndim != 1:
        raise ValueError("views and detected must be 1-D arrays of the same length")
    if (k < 0).any() or (m < 0).any() or (m > k).any():
        raise ValueError("need 0 <= detected <= views for every target")
    if not 0 < weight <= 1:
        raise ValueError(f"weight must be in (0, 1], got {weight}")
    seen = k > 0
    k, m = k[seen], m[seen]
    icc = intra_class_correlation(k, m)
    K = float(k.sum())
    k0 = (K - float((k**2).sum()) / K) / (len(k) - 1) if len(k) > 1 else max(K, 1.0)
    design = 1.0 + (k0 - 1.0) * icc
    shrink = weight / design
    a = base[0] + shrink * float(m.sum())
    b = base[1] + shrink * float((k - m).sum())
    return DerivedPrior(
        kind="beta",
        params=(a, b),
        mean=a / (a + b),
        evidence={
            "targets": len(k),
            "views": int(K),
            "detected": int(m.sum()),
            "pooled_p_detect": float(m.sum() / K) if K else None,
            "intra_class_correlation": icc,
            "design_effect": design,
            "weight": weight,
        },
    )


def false_alarm_prior_from_verdicts(
    n_true: int,
    n_false: int,
    *,
    detections: int,
    images: int,
    base: tuple[float, float] = (1.0, 1.0),
) -> DerivedPrior:
    """Gamma prior of the false alarms per image from verification verdicts: ``n_true`` and
    ``n_false`` of a random sample of the label's ``detections`` (in ``images`` images) were
    judged true and false.  Precision ``~ Beta(base_a + n_true, base_b + n_false)``;
    ``λ = (1 - precision) detections / images``, moment-matched by ``Gamma(shape, rate)``:
    ``shape = β (α + β + 1) / α``, ``rate = (α + β)(α + β + 1) / (α c)`` with ``c =
    detections / images``."""
    if n_true < 0 or n_false < 0:
        raise ValueError("verdict counts must be >= 0")
    if images <= 0 or detections < 0:
        raise ValueError("need images > 0 and detections >= 0")
    alpha = base[0] + n_true
    beta = base[1] + n_false
    c = max(detections, 1) / images
    shape = beta * (alpha + beta + 1) / alpha
    rate = (alpha + beta) * (alpha + beta + 1) / (alpha * c)
    return DerivedPrior(
        kind="gamma",
        params=(float(shape), float(rate)),
        mean=float(shape / rate),
        evidence={
            "verified_true": int(n_true),
            "verified_false": int(n_false),
            "precision_mean": float(alpha / (alpha + beta)),
            "detections": int(detections),
            "images": int(images),
        },
    )
