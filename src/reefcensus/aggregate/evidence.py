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

- **Detector scores from verification verdicts.**  The scores of the verified true and the
  verified false detections give a Beta distribution each (maximum likelihood); a detection
  of score ``s`` is then ``f_true(s) / f_false(s)`` times as likely under "real" as under
  "false alarm" (:class:`ScoreModel`), which the bayes method multiplies into every
  detection it calls real.

Each prior function returns a :class:`DerivedPrior`: the prior's parameters and the evidence behind
them, as the pipeline records it in ``run.json``.  :func:`p_detect_prior_from_stationary` and
:func:`false_alarm_prior_from_annotations` go from a survey's tables and files to those
priors; the pipeline (``[aggregate]``) and ``reefcensus aggregate`` both call them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import pandas as pd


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

    def record(self, source: str) -> dict[str, Any]:
        """The prior as ``run.json`` and ``--json`` record it: ``from`` (``source``), its
        parameters under ``beta`` or ``gamma``, ``mean``, ``interval_95`` and the evidence."""
        lo, hi = self.interval()
        return {
            "from": source,
            self.kind: list(self.params),
            "mean": self.mean,
            "interval_95": [lo, hi],
            **self.evidence,
        }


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


def _image_points(rows: pd.DataFrame, path: str | PathLike[str] | None) -> pd.DataFrame:
    """``image_id, u, v`` of raw-image detections: ``u, v`` where given, else the box centre
    (a run's ``detections_rejected.csv`` keeps the boxes only)."""
    from reefcensus.errors import InputError

    box = ["xmin", "ymin", "xmax", "ymax"]
    has_box = set(box) <= set(rows.columns)
    if "image_id" not in rows or not ({"u", "v"} <= set(rows.columns) or has_box):
        raise InputError(
            path,
            "raw-image detections without image_id and a pixel",
            expected="image_id with u, v or xmin, ymin, xmax, ymax",
        )
    out = rows.reindex(columns=["image_id", "u", "v"]).astype({"u": float, "v": float})
    if has_box:
        centre_u = (rows["xmin"].astype(float) + rows["xmax"].astype(float)) / 2
        centre_v = (rows["ymin"].astype(float) + rows["ymax"].astype(float)) / 2
        out["u"] = out["u"].fillna(centre_u)
        out["v"] = out["v"].fillna(centre_v)
    return out


def p_detect_prior_from_stationary(
    detections: pd.DataFrame | Sequence[pd.DataFrame],
    survey: Any,
    *,
    label: str = "urchin",
    max_px: float = 20.0,
    weight: float = 1.0,
    convention: str = "zyx-body",
    path: str | PathLike[str] | None = None,
    field: str | None = None,
) -> DerivedPrior:
    """The Beta prior of P_D from the stationary targets of ``label`` in ``detections`` (one
    table or several, e.g. the localised table and the detections set aside).

    The targets are the label's mosaic detections placed on the reef (``source`` "mosaic",
    ``status`` "hit"; ``x, y, z``), the trials' outcomes its raw-image detections (``source``
    "image", or no ``source`` column; ``image_id, u, v``, or the box centre where no ``u, v``
    is given).  Each target is reprojected into
    every raw image of ``survey`` that saw it (occlusion tested on the survey's mesh when it
    has one; views within ``max_px`` of the border left out) and matched to the label's
    raw-image detections within ``max_px`` pixels
    (:func:`reefcensus.localise.views.stationary_view_counts`); the view counts give the prior
    (:func:`p_detect_prior_from_views`, ``weight``).  Rows of other labels are ignored.

    ``convention``: the attitude convention the detections were localised with.  ``path`` and
    ``field`` (the table, the setting that asked for this prior) are named in the errors:
    an :class:`~reefcensus.errors.InputError` when no target is in the mosaic or no image saw
    any.  The evidence records ``label``, ``mosaic_targets`` (all, seen or not) and
    ``raw_detections`` beside the view counts.
    """
    import pandas as pd

    from reefcensus.errors import InputError
    from reefcensus.localise.raycast import make_raycaster
    from reefcensus.localise.views import stationary_view_counts

    tables = [detections] if isinstance(detections, pd.DataFrame) else list(detections)
    found: dict[str, list[pd.DataFrame]] = {"targets": [], "raw": []}
    for table in tables:

        def column(name: str, default: str, table: pd.DataFrame = table) -> pd.Series:
            if name in table:
                return table[name].astype(str)
            return pd.Series(default, index=table.index)

        source = column("source", "image")
        is_label = column("label", "") == label
        rows = {
            "targets": is_label & (source == "mosaic") & (column("status", "") == "hit"),
            "raw": is_label & (source == "image"),
        }
        if rows["targets"].any():
            missing = [c for c in ("x", "y", "z") if c not in table]
            if missing:
                raise InputError(path, f"no column {missing[0]!r}", expected="x, y, z")
            found["targets"].append(table.loc[rows["targets"], ["x", "y", "z"]])
        if rows["raw"].any():
            found["raw"].append(_image_points(table.loc[rows["raw"]], path))
    targets = (
        pd.concat(found["targets"], ignore_index=True)
        if found["targets"]
        else pd.DataFrame(columns=["x", "y", "z"], dtype=float)
    )
    raw = (
        pd.concat(found["raw"], ignore_index=True)
        if found["raw"]
        else pd.DataFrame(columns=["image_id", "u", "v"])
    )
    if targets.empty:
        raise InputError(
            path,
            f"no {label!r} was found in the mosaic, so P_D cannot be learnt from it",
            field=field,
            expected=f"{label!r} detections of source 'mosaic' with status 'hit' and x, y, z",
        )
    rc = make_raycaster(survey.mesh) if survey.mesh_path is not None else None
    counts = stationary_view_counts(
        targets[["x", "y", "z"]].to_numpy(float),
        raw,
        survey.images,
        survey.cameras,
        raycaster=rc,
        convention=convention,
        max_px=max_px,
    )
    if counts["views"].sum() == 0:
        raise InputError(
            path,
            f"no raw image of the survey saw any of the {len(targets)} {label!r} of the mosaic",
            field=field,
        )
    prior = p_detect_prior_from_views(counts["views"], counts["detected"], weight=weight)
    prior.evidence.update(
        {
            "label": label,
            "mosaic_targets": len(targets),
            "raw_detections": len(raw),
        }
    )
    return prior


def false_alarm_prior_from_annotations(
    path: str | PathLike[str],
    label: str,
    *,
    detections: int,
    images: int,
    field: str | None = None,
) -> DerivedPrior:
    """The Gamma prior of ``label``'s false alarms per image from the verdicts in the
    annotation file ``path`` (``reefcensus annotate --mode verify``; read by
    :func:`reefcensus.annotate.store.verdict_counts`): :func:`false_alarm_prior_from_verdicts`
    for the survey's ``detections`` of the label in ``images`` images.  An unreadable file or
    a label without a true or false verdict is an :class:`~reefcensus.errors.InputError`
    naming the file (and ``field``, the setting that named it)."""
    from pathlib import Path

    from reefcensus.annotate.store import verdict_counts
    from reefcensus.errors import InputError

    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder", field=field, expected="an annotation file (JSON)")
    try:
        counts = verdict_counts(path).set_index("label")
    except ValueError as exc:
        raise InputError(path, str(exc).removeprefix(f"{path}: "), field=field) from None
    if label not in counts.index or counts.loc[label, ["true", "false"]].sum() == 0:
        raise InputError(
            path,
            f"no verdict (true or false) on a {label!r} detection",
            field=field,
            expected=f"verified {label!r} detections (reefcensus annotate, verify mode)",
        )
    row = counts.loc[label]
    return false_alarm_prior_from_verdicts(
        int(row["true"]), int(row["false"]), detections=detections, images=images
    )


#: the most a score may weigh, as a log likelihood ratio (a factor of 20 either way): a Beta
#: fitted to a few dozen verdicts is least sure in the tails
SCORE_LOG_RATIO_MAX = 3.0


@dataclass(frozen=True)
class ScoreModel:
    """Score distributions of true and false detections: ``Beta(*true_beta)`` and
    ``Beta(*false_beta)`` on (0, 1); ``evidence``: the verdicts behind them."""

    true_beta: tuple[float, float]
    false_beta: tuple[float, float]
    evidence: dict[str, Any] = field(default_factory=dict)

    def log_ratio(self, scores: ArrayLike) -> np.ndarray:
        """``ln f_true(s) - ln f_false(s)`` per detection, within ±:data:`SCORE_LOG_RATIO_MAX`
        (a missing score: 0, no evidence either way)."""
        from scipy import stats

        s = np.asarray(scores, dtype=float)
        out = np.zeros(s.shape)
        ok = np.isfinite(s)
        c = np.clip(s[ok], 1e-4, 1 - 1e-4)
        r = stats.beta.logpdf(c, *self.true_beta) - stats.beta.logpdf(c, *self.false_beta)
        out[ok] = np.clip(r, -SCORE_LOG_RATIO_MAX, SCORE_LOG_RATIO_MAX)
        return out

    def record(self) -> dict[str, Any]:
        return {
            "true_beta": list(self.true_beta),
            "false_beta": list(self.false_beta),
            "max_log_ratio": SCORE_LOG_RATIO_MAX,
            **self.evidence,
        }


def _beta_fit(x: np.ndarray) -> tuple[float, float]:
    from scipy import stats

    c = np.clip(x, 1e-4, 1 - 1e-4)
    a, b, _, _ = stats.beta.fit(c, floc=0, fscale=1)
    return float(a), float(b)


#: verified detections of each kind (true and false, with a score) that a label's score
#: model needs; with fewer, the label's scores are not used (see :func:`score_model_gap`)
SCORE_MODEL_MIN_EACH = 5


def score_model_gap(n_true: int, n_false: int, min_each: int = SCORE_MODEL_MIN_EACH) -> str | None:
    """Why ``n_true`` verified true and ``n_false`` verified false detections (with a score)
    support no score model; ``None`` when they do (``min_each`` of each or more)."""
    if n_true >= min_each and n_false >= min_each:
        return None
    return (
        f"need at least {min_each} verified true and {min_each} verified false detections "
        f"with a score (got {n_true} and {n_false})"
    )


def score_model_from_verdicts(
    true_scores: ArrayLike, false_scores: ArrayLike, *, min_each: int = SCORE_MODEL_MIN_EACH
) -> ScoreModel:
    """The :class:`ScoreModel` of verified detections' scores (``true_scores`` of those judged
    true, ``false_scores`` of those judged false; scores in [0, 1]): a Beta of each, fitted
    by maximum likelihood (scipy).  Needs ``min_each`` verdicts of each kind (a
    ``ValueError`` saying so otherwise; :func:`score_model_gap` asks first)."""
    t = np.asarray(true_scores, dtype=float)
    f = np.asarray(false_scores, dtype=float)
    t, f = t[np.isfinite(t)], f[np.isfinite(f)]
    gap = score_model_gap(len(t), len(f), min_each)
    if gap is not None:
        raise ValueError(gap)
    if ((t < 0) | (t > 1)).any() or ((f < 0) | (f > 1)).any():
        raise ValueError("scores must be in [0, 1]")
    return ScoreModel(
        _beta_fit(t),
        _beta_fit(f),
        {
            "verified_true": len(t),
            "verified_false": len(f),
            "mean_score_true": float(t.mean()),
            "mean_score_false": float(f.mean()),
        },
    )


def score_models_from_annotations(
    table, path: str | PathLike[str], *, field: str | None = None
) -> tuple[dict[str, ScoreModel], dict[str, dict[str, Any]]]:
    """Each label's :class:`ScoreModel` from the scores of its detections in ``table``
    (``detection_id, label, score``) judged true and false in the annotation file ``path``
    (matched on ``detection_id``), and the labels whose verdicts support none: label ->
    ``{"dropped": why, "verified_true", "verified_false", "min_each"}`` (fewer than
    :data:`SCORE_MODEL_MIN_EACH` of a kind: that label's scores are not used, its
    detections weighed alike).  A missing column, an unreadable file or a score outside
    [0, 1] is an :class:`~reefcensus.errors.InputError` naming the file and ``field``."""
    from pathlib import Path

    from reefcensus.annotate.store import detection_verdicts
    from reefcensus.errors import InputError

    path = Path(path)
    for col in ("detection_id", "label", "score"):
        if col not in table:
            raise InputError(
                None,
                f"the detections have no {col!r} column: the verdicts are matched to them by "
                "detection_id, per label, and their scores fitted",
                field=field,
            )
    if path.is_dir():
        raise InputError(path, "is a folder", field=field, expected="an annotation file (JSON)")
    try:
        judged = detection_verdicts(path)
    except ValueError as exc:
        raise InputError(path, str(exc).removeprefix(f"{path}: "), field=field) from None
    judged = judged[judged["verdict"].isin(["true", "false"])]
    rows = table[["detection_id", "label", "score"]].merge(
        judged[["detection_id", "verdict"]], on="detection_id"
    )
    models, dropped = {}, {}
    for label in sorted(table["label"].astype(str).unique()):
        mine = rows[rows["label"].astype(str) == label]
        score = mine["score"].to_numpy(float)
        true = (mine["verdict"] == "true").to_numpy()
        n_true = int(np.isfinite(score[true]).sum())
        n_false = int(np.isfinite(score[~true]).sum())
        gap = score_model_gap(n_true, n_false)
        if gap is not None:
            dropped[label] = {
                "dropped": gap,
                "verified_true": n_true,
                "verified_false": n_false,
                "min_each": SCORE_MODEL_MIN_EACH,
            }
            continue
        try:
            models[label] = score_model_from_verdicts(score[true], score[~true])
        except ValueError as exc:
            raise InputError(path, f"{label!r}: {exc}", field=field) from None
    return models, dropped
