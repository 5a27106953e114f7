"""The settings of each aggregation method: one pydantic model per method, its typed and
documented fields (units in the names), checked when they are made.

The command line (``reefcensus aggregate``: one flag per field, ``--sigma2-m2-per-s``) and
the pipeline (``[aggregate]`` of ``pipeline.toml``, :class:`~reefcensus.pipeline.config.
AggregateSection`, which is made of these models) read the same models, so a setting has one
name, one default and one check everywhere.  A value out of range is refused, never clipped;
a setting the chosen method does not read is refused too (``extra="forbid"``).

This module imports pydantic alone: the pipeline's configuration, which sits below every
stage, is made of it.  :func:`reefcensus.aggregate.priors.priors_from_settings` turns these
settings and the survey's evidence into what the methods take.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

MethodName = Literal["bayes", "exact", "mht", "dbscan", "stationary", "unique"]

_Positive = Annotated[float, Field(gt=0)]


class MethodSettings(BaseModel):
    """The settings every method shares: none; each method adds its own fields."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    #: the method's name in :data:`reefcensus.aggregate.aggregate.AGGREGATORS`
    method: ClassVar[str] = ""


class _WalkSettings(MethodSettings):
    """The thesis's Gaussian random walk and its gates (the trackers and bayes)."""

    sigma2_m2_per_s: float = Field(
        default=0.0094,
        gt=0,
        description="variance of the animals' random walk per second and axis, m^2/s "
        "(0.0094: lobsters, 0.19 m/s at 95 %)",
    )
    density_per_m2: float = Field(
        default=0.03,
        gt=0,
        description="expected density of individuals, m^-2 (the score of a new track; for "
        "bayes the mean of the density prior)",
    )
    gate_d2: float = Field(
        default=9.21,
        gt=0,
        description="largest Mahalanobis distance squared of a link (chi-square, 2 dof; "
        "9.21: 99 %)",
    )
    gate_max_distance_m: float = Field(
        default=2.0, gt=0, description="longest link between two detections, m"
    )


class _ThesisWalkSettings(_WalkSettings):
    footprint_area_m2: float = Field(
        default=1.6 * 1.3,
        gt=0,
        description="V, the area an image covers on the seafloor, m^2 (the thesis score "
        "ln(V/2π) of a link and ln(ρV) of a new track)",
    )


class ExactSettings(_ThesisWalkSettings):
    """``exact``: the thesis score maximised exactly (Murty's ``k`` best hypotheses); with
    ``p_detect``, the observation model (missed detections and false alarms)."""

    method: ClassVar[str] = "exact"
    k: int = Field(default=10, ge=1, description="best hypotheses per group (Murty)")
    p_detect: float | None = Field(
        default=None,
        gt=0,
        lt=1,
        description="detection probability: scores with the observation model (missed "
        "detections, false alarms); none: the thesis score",
    )
    false_alarms_per_image: float | None = Field(
        default=None,
        ge=0,
        description="false alarms per image of the observation model (read only with "
        "p_detect; default 0.02)",
    )


class MHTSettings(_ThesisWalkSettings):
    """``mht``: the thesis's multiple hypothesis tracker."""

    method: ClassVar[str] = "mht"
    n_scan: int = Field(default=5, ge=0, description="N-scan pruning depth (0: none)")
    max_track_length: int | None = Field(
        default=None, ge=1, description="longest track, in detections (none: no limit)"
    )


class BayesSettings(_WalkSettings):
    """``bayes``: the abundance posterior, with P_D, false alarms and the density learnt
    (:mod:`reefcensus.aggregate.bayes`).  The footprint area is not a setting: it is each
    image's, from the footprints."""

    method: ClassVar[str] = "bayes"
    gate_d2: float = Field(
        default=13.8,
        gt=0,
        description="largest Mahalanobis distance squared of a link (chi-square, 2 dof; "
        "bayes's 13.8 = 99.9 % is wide: the posterior, not the gate, decides)",
    )
    gate_max_distance_m: float = Field(
        default=3.0, gt=0, description="longest link between two detections, m"
    )
    gate_max_gap_s: float = Field(
        default=600.0, gt=0, description="longest time between two linked detections, s"
    )
    localisation_sd_m: float = Field(
        default=0.05, ge=0, description="position error of a detection per axis, m"
    )
    p_detect: float | None = Field(
        default=None,
        ge=0.02,
        le=0.99,
        description="detection probability, fixed instead of learnt (the sampler's grid: "
        "0.02 to 0.99)",
    )
    false_alarms_per_image: float | None = Field(
        default=None, ge=0, description="false alarms per image, fixed instead of learnt"
    )
    p_detect_prior: tuple[_Positive, _Positive] | Literal["from-stationary"] = Field(
        default=(1.0, 1.0),
        description="Beta(a, b) prior of P_D (1,1: flat), or from-stationary: from how often "
        "the detector found the stationary targets (stationary_label, counted in the mosaic) "
        "in the raw images that saw them",
    )
    false_alarm_prior: tuple[_Positive, _Positive] | Literal["from-verdicts"] = Field(
        default=(1.0, 10.0),
        description="Gamma(shape, rate) prior of the false alarms per image, or "
        "from-verdicts: each label's, from the true/false verdicts in verdicts",
    )
    stationary_label: str = Field(
        default="urchin",
        min_length=1,
        description="from-stationary: the label of the stationary targets (its rows are "
        "evidence of P_D, not aggregated)",
    )
    stationary_match_px: float = Field(
        default=20.0,
        gt=0,
        description="from-stationary: a view counts as detected with a detection this close "
        "(px); views this close to the image border are left out",
    )
    stationary_weight: float = Field(
        default=1.0,
        gt=0,
        le=1,
        description="from-stationary: how much the stationary targets' evidence counts for "
        "the aggregated labels (0..1]",
    )
    verdicts: Path | None = Field(
        default=None,
        description="an annotation file of 'reefcensus annotate --mode verify' (true/false "
        "verdicts on a random sample of the detections)",
    )
    scores_from_verdicts: bool = Field(
        default=False,
        description="weigh each detection by its detector score, from the scores of the "
        "detections judged true and false in verdicts (a Beta fitted to each)",
    )
    learn_density: bool = Field(
        default=True,
        description="learn the density (Gamma prior of shape 4 with mean density_per_m2); "
        "false: density_per_m2 is known",
    )
    learn_sigma2: bool | None = Field(
        default=None,
        description="learn σ² (flat on the log scale, 1/100 to 100 times sigma2_m2_per_s); "
        "none: learnt unless sigma2_m2_per_s is given (then known); false: sigma2_m2_per_s "
        "is known",
    )
    learn_localisation: bool | None = Field(
        default=None,
        description="learn the localisation error (flat on the log scale, 0.02-2 m); none: "
        "learnt unless localisation_sd_m is given (then known); false: localisation_sd_m is "
        "known",
    )
    density_covariates: list[str] = Field(
        default_factory=list,
        description="habitat covariates of the density, GeoTIFFs FILE.tif[:band] in the "
        "detections' CRS covering the footprints: ln ρ(x) = ln ρ + b · z(x), each b (per "
        "standard deviation of its covariate over the footprints) learnt with a 95 % "
        "interval; none: one density everywhere",
    )
    chains: int = Field(
        default=2,
        ge=1,
        description="MCMC chains, each seeded from the seed (two or more give R-hat and the "
        "effective sample size of the abundance)",
    )
    sweeps: int | None = Field(
        default=None,
        ge=10,
        description="MCMC sweeps, a fifth of them burn-in (none: 1500 up to 10^4 "
        "detections, fewer above)",
    )
    posterior: bool = Field(
        default=True,
        description="sample the posterior (false: P_D and false alarms learnt from the "
        "first 20,000 detections, then the MAP of all, no interval)",
    )

    @model_validator(mode="after")
    def _evidence_consistent(self) -> BayesSettings:
        from_verdicts = self.false_alarm_prior == "from-verdicts"
        if from_verdicts and self.verdicts is None:
            raise ValueError('false_alarm_prior = "from-verdicts" needs verdicts = "FILE.json"')
        if self.scores_from_verdicts and self.verdicts is None:
            raise ValueError('scores_from_verdicts = true needs verdicts = "FILE.json"')
        if self.verdicts is not None and not (from_verdicts or self.scores_from_verdicts):
            raise ValueError(
                'verdicts is read only with false_alarm_prior = "from-verdicts" or '
                "scores_from_verdicts = true"
            )
        if self.density_covariates and not self.learn_density:
            raise ValueError("density_covariates needs learn_density = true (b is learnt with ρ)")
        if self.p_detect_prior != "from-stationary":
            unread = [f for f in _STATIONARY_EVIDENCE if f in given(self)]
            if unread:
                raise ValueError(
                    f'{unread[0]} is read only with p_detect_prior = "from-stationary"'
                )
        return self


_STATIONARY_EVIDENCE = ("stationary_label", "stationary_match_px", "stationary_weight")


class DBSCANSettings(MethodSettings):
    """``dbscan``: scikit-learn DBSCAN on the positions (a clustering baseline)."""

    method: ClassVar[str] = "dbscan"
    eps_m: float = Field(
        default=1.0, gt=0, description="DBSCAN eps, m (1.0: the best on simulated lobsters)"
    )
    min_samples: int = Field(default=2, ge=1, description="DBSCAN min_samples")
    keep_noise: bool = Field(
        default=False, description="keep the noise points as individuals (else rejected)"
    )


class StationarySettings(MethodSettings):
    """``stationary``: repeat views of animals that do not move: detections within
    ``stationary_radius_m`` of each other (single linkage) are one individual."""

    method: ClassVar[str] = "stationary"
    stationary_radius_m: float = Field(
        default=0.15,
        gt=0,
        description="detections this close are one individual, m (about an urchin's radius)",
    )


class UniqueSettings(MethodSettings):
    """``unique``: each detection is an individual (mosaic detections)."""

    method: ClassVar[str] = "unique"


#: method name -> its settings model
SETTINGS: dict[str, type[MethodSettings]] = {
    s.method: s
    for s in (
        BayesSettings,
        ExactSettings,
        MHTSettings,
        DBSCANSettings,
        StationarySettings,
        UniqueSettings,
    )
}


def settings_for(method: str, values: dict[str, Any]) -> MethodSettings:
    """The settings of ``method`` from ``values`` (field -> value); raises pydantic's
    ValidationError (see :func:`first_problem`) or KeyError for an unknown method."""
    return SETTINGS[method].model_validate(values)


def exact_unread(settings: BaseModel, methods: set[str]) -> str | None:
    """Why ``false_alarms_per_image`` does nothing, where ``methods`` use it only for exact
    and ``p_detect`` is not given (the observation model needs both), else None."""
    if (
        "false_alarms_per_image" in given(settings)
        and getattr(settings, "p_detect", None) is None
        and "bayes" not in methods
    ):
        return "false_alarms_per_image is read by exact only with p_detect (the observation model)"
    return None


def given(settings: BaseModel) -> set[str]:
    """The fields of ``settings`` set to something other than their default (a settings file
    written back from a run's record sets every field, most to their defaults)."""
    fields = type(settings).model_fields
    return {
        f
        for f in settings.model_fields_set
        if f in fields and getattr(settings, f) != fields[f].get_default(call_default_factory=True)
    }


def readers(field: str) -> list[str]:
    """The methods that read ``field``."""
    return [name for name, model in SETTINGS.items() if field in model.model_fields]


def first_problem(exc: ValidationError) -> tuple[str | None, str]:
    """``(field or None, what was wrong and expected)`` of the first problem pydantic found:
    ``("sigma2_m2_per_s", "must be greater than 0, got -1.0")``."""
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    err = errors[0]
    loc = [str(p) for p in err["loc"] if not isinstance(p, int)]
    field = loc[0] if loc else None
    message = str(err["msg"])
    if message.startswith("Value error, "):
        message = message[len("Value error, ") :]
    elif message.startswith("Input should be "):
        message = "must be " + message[len("Input should be ") :]
    if err["type"] == "extra_forbidden":
        message = "not a setting of this method"
    elif "input" in err and not isinstance(err["input"], dict):
        message += f", got {err['input']!r}"
    return field, message
