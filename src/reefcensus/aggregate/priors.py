"""Settings and the survey's evidence -> what an aggregation method takes.

:func:`priors_from_settings` turns :class:`~reefcensus.aggregate.settings.BayesSettings` and
the survey's evidence (the stationary targets' views, verification verdicts) into the bayes
method's :class:`~reefcensus.aggregate.bayes.Priors`, one per label where the evidence is
each label's; :func:`method_options` turns any method's settings into the keyword options of
its function (:data:`~reefcensus.aggregate.aggregate.AGGREGATORS`).  ``reefcensus aggregate``
and the pipeline's aggregate stage both call these two, so a setting means the same in both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.aggregate.bayes import Priors
from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.aggregate.settings import (
    BayesSettings,
    DBSCANSettings,
    ExactSettings,
    MethodSettings,
    MHTSettings,
    StationarySettings,
    given,
)
from reefcensus.errors import InputError


@dataclass
class DerivedPriors:
    """The bayes method's priors: ``priors`` for every label, ``label_priors`` where the
    evidence is a label's own; ``records`` (label -> what was derived, for the record;
    ``"*"``: derived for every label), ``notes`` (one line each, for the user)."""

    priors: Priors
    label_priors: dict[str, Priors] = field(default_factory=dict)
    records: dict[str, dict[str, Any]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def record_of(self, label: str) -> dict[str, Any]:
        return {**self.records.get("*", {}), **self.records.get(label, {})}


def _stationary_note(prior) -> str:
    lo, hi = prior.interval()
    e = prior.evidence
    return (
        f"P_D prior from {e['mosaic_targets']} {e['label']!r} of the mosaic: "
        f"{e['targets']} seen in {e['views']} raw-image views, detected in {e['detected']} "
        f"(design effect {e['design_effect']:.2f}, weight {e['weight']:g}): "
        f"Beta({prior.params[0]:.1f}, {prior.params[1]:.1f}), mean {prior.mean:.2f} "
        f"(95 % {lo:.2f}-{hi:.2f})"
    )


def _verdicts_note(prior, label: str) -> str:
    lo, hi = prior.interval()
    e = prior.evidence
    return (
        f"false-alarm prior of {label!r} from verdicts ({e['verified_true']} true, "
        f"{e['verified_false']} false) with {e['detections']} detections in "
        f"{e['images']} images: Gamma({prior.params[0]:.2f}, {prior.params[1]:.1f}), "
        f"mean {prior.mean:.3f} per image (95 % {lo:.3f}-{hi:.3f})"
    )


def _score_note(model, label: str) -> str:
    e = model.evidence
    (ta, tb), (fa, fb) = model.true_beta, model.false_beta
    return (
        f"scores of {label!r} from verdicts ({e['verified_true']} true, mean score "
        f"{e['mean_score_true']:.2f}; {e['verified_false']} false, mean "
        f"{e['mean_score_false']:.2f}): true Beta({ta:.1f}, {tb:.1f}), false "
        f"Beta({fa:.1f}, {fb:.1f})"
    )


def _no_score_note(gap: dict[str, Any], label: str, flag: str) -> str:
    return (
        f"warning: scores of {label!r} not calibrated ({flag}): {gap['verified_true']} "
        f"verified true and {gap['verified_false']} verified false with a score, "
        f"{gap['min_each']} of each needed; its detections are weighed alike, their scores "
        "unused (as without the option)"
    )


def _covariates_note(covariates) -> str:
    return "density covariates (standardised over the footprints): " + "; ".join(
        f"{r.name} mean {r.mean:.3g}, s.d. {r.sd:.3g}" for r in covariates.rasters
    )


def _p_detect_from_stationary(
    settings: BayesSettings,
    evidence: list[pd.DataFrame],
    survey: Any,
    *,
    names: str,
    field_name: str,
    convention: str,
):
    from reefcensus.aggregate.evidence import p_detect_prior_from_stationary

    if survey is None:
        raise InputError(
            names or None,
            "the P_D prior from the stationary targets needs the survey (its images, "
            "cameras and mesh reproject them into the raw images)",
            field=field_name,
            expected="a survey (--survey SURVEY.toml)",
        )
    prior = p_detect_prior_from_stationary(
        evidence,
        survey,
        label=settings.stationary_label,
        max_px=settings.stationary_match_px,
        weight=settings.stationary_weight,
        convention=convention,
        path=names or None,
        field=field_name,
    )
    if prior.evidence["raw_detections"] == 0:
        raise InputError(
            names or None,
            f"no raw-image detection of {settings.stationary_label!r}: every view would "
            "count as missed",
            field=field_name,
            expected=f"{settings.stationary_label!r} rows of source 'image' (image_id, u, v or "
            "a box) in the table or in the stationary detections (e.g. the run's "
            "detections_rejected.csv)",
        )
    return prior


def _learnt(settings: BayesSettings, flag: str, value: str) -> bool:
    """Whether bayes learns a walk parameter: as ``flag`` says, or (none) unless ``value``
    was given (a value given is taken as known)."""
    chosen = getattr(settings, flag)
    return value not in settings.model_fields_set if chosen is None else bool(chosen)


def priors_from_settings(
    settings: BayesSettings,
    *,
    localised: pd.DataFrame,
    footprints: pd.DataFrame,
    survey: Any = None,
    evidence: list[pd.DataFrame] | None = None,
    names: str = "",
    base: Path | None = None,
    convention: str = "zyx-body",
    name: Callable[[str], str] = str,
    crs: str | None = None,
) -> DerivedPriors:
    """The bayes priors of ``settings`` for the labels of ``localised``.

    ``p_detect_prior = "from-stationary"``: derived once, from the stationary label's
    detections in ``evidence`` (default: ``localised`` alone), reprojected with ``survey``
    (:func:`~reefcensus.aggregate.evidence.p_detect_prior_from_stationary`).
    ``false_alarm_prior = "from-verdicts"``: each label's, from its usable detections
    (status hit) in ``len(footprints)`` images and the verdicts
    (:func:`~reefcensus.aggregate.evidence.false_alarm_prior_from_annotations`);
    ``scores_from_verdicts``: each label's score model; a label with fewer than 5 verified
    true or 5 verified false detections gets none (its scores unused, as without the
    option), a ``warning:`` note and ``score_model = {"dropped": why, ...}`` in its record.
    ``verdicts`` relative to ``base``;
    ``names``: the input files, ``name``: how a setting is called where it was given
    (``"aggregate.verdicts"``, ``"--verdicts"``), both for the errors.
    ``density_covariates``: the rasters read and checked over ``footprints``
    (:func:`~reefcensus.aggregate.covariates.load_covariates`, relative to ``base``; ``crs``
    the detections' CRS where known), in every label's priors."""
    from reefcensus.aggregate.evidence import (
        false_alarm_prior_from_annotations,
        score_models_from_annotations,
    )

    pd_beta = settings.p_detect_prior
    fa_gamma = settings.false_alarm_prior
    out = DerivedPriors(priors=Priors())
    if pd_beta == "from-stationary":
        prior = _p_detect_from_stationary(
            settings,
            evidence if evidence is not None else [localised],
            survey,
            names=names,
            field_name=name("p_detect_prior"),
            convention=convention,
        )
        out.notes.append(_stationary_note(prior))
        out.records["*"] = {"p_detect_prior": prior.record("stationary targets")}
        pd_beta = prior.params
    a, b = pd_beta
    shape, rate = fa_gamma if fa_gamma != "from-verdicts" else (1.0, 10.0)
    base_priors = Priors(
        p_detect_beta=(float(a), float(b)),
        false_alarms_gamma=(float(shape), float(rate)),
        p_detect=settings.p_detect,
        false_alarms_per_image=settings.false_alarms_per_image,
        learn_density=settings.learn_density,
        learn_sigma2=_learnt(settings, "learn_sigma2", "sigma2_m2_per_s"),
        learn_localisation=_learnt(settings, "learn_localisation", "localisation_sd_m"),
    )
    if settings.density_covariates:
        from reefcensus.aggregate.covariates import load_covariates

        covariates = load_covariates(
            list(settings.density_covariates),
            footprints,
            crs=crs,
            base=base,
            field=name("density_covariates"),
        )
        base_priors = replace(base_priors, density_covariates=covariates)
        out.notes.append(_covariates_note(covariates))
    out.priors = base_priors
    verdicts = settings.verdicts
    if verdicts is not None and not verdicts.is_absolute() and base is not None:
        verdicts = base / verdicts
    if fa_gamma != "from-verdicts" and not settings.scores_from_verdicts:
        return out
    assert verdicts is not None  # the settings check it
    if "label" not in localised:
        raise InputError(
            names or None,
            "the table has no 'label' column (the verdicts are counted per label)",
            field=name("verdicts"),
        )
    labels = localised["label"].astype(str)
    usable = (
        localised["status"] == "hit" if "status" in localised else pd.Series(True, labels.index)
    )
    models, dropped = (
        score_models_from_annotations(localised, verdicts, field=name("scores_from_verdicts"))
        if settings.scores_from_verdicts
        else ({}, {})
    )
    for label in sorted(labels.unique()):
        priors, record = base_priors, out.records.setdefault(label, {})
        if fa_gamma == "from-verdicts":
            fa = false_alarm_prior_from_annotations(
                verdicts,
                label,
                detections=int((usable & (labels == label)).sum()),
                images=len(footprints),
                field=name("verdicts"),
            )
            priors = replace(priors, false_alarms_gamma=fa.params)
            out.notes.append(_verdicts_note(fa, label))
            record["false_alarm_prior"] = fa.record("verification verdicts")
        if label in models:
            priors = replace(priors, score_model=models[label])
            out.notes.append(_score_note(models[label], label))
            record["score_model"] = models[label].record()
        elif label in dropped:  # too few verdicts: the scores unused, said and recorded
            note = _no_score_note(dropped[label], label, name("scores_from_verdicts"))
            out.notes.append(note)
            record["score_model"] = {**dropped[label], "note": note}
        out.label_priors[label] = priors
    return out


def footprint_area_m2(footprints: pd.DataFrame) -> float:
    """The median area of the image footprints (m²): the ``V`` of the bayes model, whose
    false alarms spread over an image's footprint."""
    area = (footprints["xmax"] - footprints["xmin"]) * (footprints["ymax"] - footprints["ymin"])
    area = area.to_numpy(float)
    area = area[np.isfinite(area) & (area > 0)]
    if not len(area):
        raise InputError(
            None,
            "no image footprint has an area",
            field="footprints",
            expected="xmax > xmin and ymax > ymin in some rows",
        )
    return float(np.median(area))


def walk_model(settings: MethodSettings, footprints: pd.DataFrame | None = None) -> RandomWalkModel:
    """The random walk and gates of a tracker's or bayes's settings; bayes's footprint area
    is the footprints' (:func:`footprint_area_m2`)."""
    if isinstance(settings, BayesSettings):
        if footprints is None:
            raise InputError(
                None, "the bayes method needs the image footprints", field="footprints"
            )
        return RandomWalkModel(
            sigma2_m2_per_s=settings.sigma2_m2_per_s,
            density_per_m2=settings.density_per_m2,
            footprint_area_m2=footprint_area_m2(footprints),
            gate_d2=settings.gate_d2,
            gate_max_distance_m=settings.gate_max_distance_m,
            gate_max_gap_s=settings.gate_max_gap_s,
            localisation_sd_m=settings.localisation_sd_m,
        )
    assert isinstance(settings, ExactSettings | MHTSettings)
    return RandomWalkModel(
        sigma2_m2_per_s=settings.sigma2_m2_per_s,
        density_per_m2=settings.density_per_m2,
        footprint_area_m2=settings.footprint_area_m2,
        gate_d2=settings.gate_d2,
        gate_max_distance_m=settings.gate_max_distance_m,
    )


def method_options(
    settings: MethodSettings,
    *,
    footprints: pd.DataFrame | None = None,
    priors: DerivedPriors | None = None,
    seed: int = 0,
    name: Callable[[str], str] = str,
) -> dict[str, Any]:
    """The keyword options of the method's function for ``settings`` (bayes: with the
    ``priors`` of :func:`priors_from_settings`)."""
    if isinstance(settings, BayesSettings):
        assert priors is not None
        return {
            "model": walk_model(settings, footprints),
            "footprints": footprints,
            "priors": priors.priors,
            "label_priors": priors.label_priors,
            "sweeps": settings.sweeps,
            "seed": seed,
            "posterior": settings.posterior,
            "chains": settings.chains,
        }
    if isinstance(settings, ExactSettings):
        # false_alarms_per_image alone is bayes's (the pipeline gives both the same section)
        observation = None
        if settings.p_detect is not None:
            from reefcensus.aggregate.observation import ObservationModel

            fa = settings.false_alarms_per_image
            observation = ObservationModel(
                p_detect=settings.p_detect,
                false_alarms_per_image=0.02 if fa is None else fa,
                footprints=footprints,
            )
        return {"model": walk_model(settings), "k": settings.k, "observation": observation}
    if isinstance(settings, MHTSettings):
        return {
            "model": walk_model(settings),
            "n_scan": settings.n_scan,
            "max_track_length": settings.max_track_length,
        }
    if isinstance(settings, DBSCANSettings):
        return {
            "eps_m": settings.eps_m,
            "min_samples": settings.min_samples,
            "keep_noise": settings.keep_noise,
        }
    if isinstance(settings, StationarySettings):
        return {"radius_m": settings.stationary_radius_m}
    return {}


def settings_record(settings: MethodSettings) -> dict[str, Any]:
    """The settings a method was run with, for the record (every field, JSON types)."""
    return {"method": settings.method, **settings.model_dump(mode="json")} | {
        "given": sorted(given(settings))
    }
