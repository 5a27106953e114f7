"""Stage ``aggregate``: localised detections -> individuals, one method per label (e.g. the
bayes abundance posterior for lobsters, stationary clustering for urchins).  Outputs
``individuals.gpkg`` (layers ``individuals`` and ``tracks``), ``individuals.parquet``,
``hypotheses.csv``, ``aggregate_rejected.csv`` and, for bayes, ``footprints.parquet`` and
``abundance_posterior.csv``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from reefcensus.pipeline.stage import Context, Methods, Stage

if TYPE_CHECKING:
    from reefcensus.pipeline.config import AggregateSection
    from reefcensus.pipeline.report.context import ReportContext


def run(ctx: Context) -> dict:
    confirmed = ctx.config.detections.confirm_k > 0
    loc = pd.read_parquet(ctx.out / ("confirmed.parquet" if confirmed else "localised.parquet"))
    dc = ctx.config.detections
    expected = set(ctx.config.aggregate.methods)
    if dc.checkpoint is not None and dc.path is None:
        expected |= {*dc.mosaic_labels, *dc.image_labels}
    return aggregate_by_label(
        loc,
        ctx.survey,
        ctx.config.aggregate,
        ctx.out,
        expected_labels=expected,
        seed=ctx.config.seed,
        base=ctx.base,
        convention=ctx.config.localise.convention,
    )


def _set_aside(out: Path) -> list[pd.DataFrame]:
    """The raw-image detections the detections stage set aside (``detections_rejected.csv``:
    labels counted in the mosaic, with their boxes), where there are any."""
    path = out / "detections_rejected.csv"
    if not path.exists():
        return []
    rej = pd.read_csv(path)
    if not {"label", "source", "image_id"} <= set(rej.columns):
        return []
    return [rej[rej["source"] == "image"]]


def _bayes_footprints(survey, out: Path) -> pd.DataFrame:
    from reefcensus.aggregate.inputs import check_footprints
    from reefcensus.localise.footprints import image_footprints
    from reefcensus.report.writers import write_parquet

    footprints = image_footprints(survey)
    write_parquet(footprints, out / "footprints.parquet")
    check_footprints(footprints, out / "footprints.parquet")
    return footprints


def _label_summary(res, label: str, method: str, settings, derived: dict) -> dict[str, Any]:
    """One label's entry of the stage's ``by_label``: its method, count and interval (bayes:
    the learnt P_D, false alarms, density), what was derived for it, its settings."""
    from reefcensus.aggregate.priors import settings_record

    keys = (
        "abundance_mean",
        "abundance_median",
        "abundance_low_95",
        "abundance_high_95",
        "abundance_map",
    )
    entry: dict[str, Any] = {
        "method": method,
        "abundance": res.abundance,
        **{k: res.meta[k] for k in keys if k in res.meta},
    }
    if method == "bayes":
        lab = res.meta["labels"][label]
        learnt = (
            "p_detect_mean",
            "p_detect_95",
            "false_alarms_per_image_mean",
            "false_alarms_per_image_95",
            "density_per_m2_mean",
        )
        entry.update({k: lab[k] for k in learnt})
        # the walk learnt, the chains' agreement and the model checks, where there are any
        checks = (
            "sigma2_m2_per_s_mean",
            "sigma2_m2_per_s_95",
            "localisation_sd_m_mean",
            "localisation_sd_m_95",
            "chains",
            "abundance_rhat",
            "abundance_ess",
            "model_check",
            "density_covariates",  # the species-habitat effects
        )
        entry.update({k: lab[k] for k in checks if k in lab})
        if lab.get("notes"):
            entry["note"] = "; ".join(lab["notes"])
    entry.update(derived)
    entry["settings"] = settings_record(settings)
    return entry


def _nothing_found(label: str, method: str) -> dict[str, Any]:
    """A label asked for with no detection at all: 0 individuals, with the exact Poisson
    interval of a count of 0 (it holds animals the survey saw; not those a detector of
    unknown P_D would miss)."""
    from reefcensus.stats import poisson_interval

    high = poisson_interval(0)[1]
    return {
        "method": method,
        "abundance": 0,
        "abundance_mean": 0.0,
        "abundance_low_95": 0.0,
        "abundance_high_95": high,
        "note": f"no detections: nothing found, 0 individuals (95 % 0-{high:.1f}, the exact "
        "Poisson interval of a count of 0; animals the detector would miss are not in it)",
    }


def _write(
    out: Path, survey, individuals, hyps, rejected, posteriors, still: set[str]
) -> tuple[Any, Any]:
    """The stage's outputs; returns (individuals, rejected).  No label at all (nothing was
    found) writes the same files, empty.  The ``tracks`` layer holds the mobile labels'
    individuals seen more than once; a stationary label (``still``) has none: an urchin's
    detections are one place, not a path."""
    from reefcensus.aggregate.result import HYPOTHESIS_COLUMNS, INDIVIDUAL_COLUMNS
    from reefcensus.fileio import atomic_path
    from reefcensus.formats.tables import empty_rejected
    from reefcensus.report.writers import write_geopackage_layers, write_parquet, write_rejected

    individuals = individuals or [pd.DataFrame(columns=INDIVIDUAL_COLUMNS)]
    hyps = hyps or [pd.DataFrame(columns=HYPOTHESIS_COLUMNS)]
    rejected = rejected or [empty_rejected()]
    ind = pd.concat(individuals, ignore_index=True)
    layers = {"individuals": ind.drop(columns="track")}
    tracks = ind[ind["track"].notna() & ~ind["label"].astype(str).isin(still)]
    if len(tracks):
        import geopandas as gpd

        layers["tracks"] = gpd.GeoDataFrame(
            tracks.drop(columns="track"), geometry=list(tracks["track"]), crs=survey.crs
        )
    write_geopackage_layers(out / "individuals.gpkg", layers, survey.crs)
    with atomic_path(out / "hypotheses.csv") as tmp:
        pd.concat(hyps, ignore_index=True).to_csv(tmp, index=False)
    rej = pd.concat(rejected, ignore_index=True)
    write_rejected(rej, out / "aggregate_rejected.csv")
    if posteriors:
        with atomic_path(out / "abundance_posterior.csv") as tmp:
            pd.concat(posteriors, ignore_index=True)[["label", "abundance", "probability"]].to_csv(
                tmp, index=False
            )
    write_parquet(ind.drop(columns="track"), out / "individuals.parquet", table="individuals")
    return ind, rej


def aggregate_by_label(
    loc: pd.DataFrame,
    survey,
    ac,
    out: Path,
    *,
    expected_labels: set[str] | frozenset[str] = frozenset(),
    seed: int = 0,
    base: Path | None = None,
    convention: str = "zyx-body",
) -> dict:
    """Aggregate each label of the localised table with its method (``ac``: the
    ``[aggregate]`` section, :class:`~reefcensus.pipeline.config.AggregateSection`; each
    method's settings from :meth:`~AggregateSection.settings_for`); writes
    ``individuals.gpkg`` (+ ``tracks`` layer), ``individuals.parquet``, ``hypotheses.csv``,
    ``aggregate_rejected.csv`` and, for the bayes method, ``footprints.parquet`` and
    ``abundance_posterior.csv``.  The bayes priors come from
    :func:`~reefcensus.aggregate.priors.priors_from_settings` (as in ``reefcensus
    aggregate``): ``from-stationary`` from the localised table and the detections the
    detections stage set aside, ``from-verdicts`` per label (``verdicts`` relative to
    ``base``); each label records what was derived for it and its settings."""
    from reefcensus.aggregate.aggregate import get_aggregator
    from reefcensus.aggregate.inputs import check_against_footprints, check_detections
    from reefcensus.aggregate.priors import method_options, priors_from_settings
    from reefcensus.aggregate.sizes import individual_sizes

    check_detections(loc, out / "localised.parquet")
    found_labels = set(loc["label"].astype(str).unique())
    labels = sorted(found_labels)
    nothing = sorted(set(expected_labels) - found_labels)  # asked for, none found: a count of 0
    method_of = {label: ac.methods.get(label, ac.default) for label in labels}
    bayes = [label for label in labels if method_of[label] == "bayes"]
    footprints = _bayes_footprints(survey, out) if bayes else None
    notes: dict[str, str] = {}
    if bayes and (footprints is None or len(footprints) == 0):
        for label in bayes:
            method_of[label] = "exact"
            notes[label] = "no image footprints could be cast onto the seafloor: exact used instead"
        bayes = []
    found = None
    if bayes:
        assert footprints is not None
        mobile = loc[loc["label"].astype(str).isin(bayes)]
        check_against_footprints(
            mobile, footprints, path=out / "localised.parquet", footprints_path="the survey"
        )
        found = priors_from_settings(
            ac.settings_for("bayes"),
            localised=mobile,
            footprints=footprints,
            survey=survey,
            evidence=[loc, *_set_aside(out)],
            base=base,
            convention=convention,
            name=lambda f: f"aggregate.{f}",
            crs=survey.crs.to_wkt(),
        )
    individuals, hyps, rejected, posteriors = [], [], [], []
    summary: dict[str, dict[str, Any]] = {}
    next_id = 0
    for label in labels:
        sub = loc[loc["label"] == label]
        method = method_of[label]
        settings = ac.settings_for(method)
        priors = None
        if found is not None and method == "bayes":
            priors = replace(found, priors=found.label_priors.get(label, found.priors))
            priors.label_priors = {}
        options = method_options(
            settings,
            footprints=footprints,
            priors=priors,
            seed=seed,
            name=lambda f: f"aggregate.{f}",
        )
        res = get_aggregator(method).run(sub, **options)
        ind = individual_sizes(res.individuals, sub)  # a copy, with each one's size
        ind["individual_id"] += next_id
        next_id += len(ind)
        individuals.append(ind)
        hyps.append(res.hypotheses)
        rejected.append(res.rejected)
        derived = found.record_of(label) if priors is not None and found is not None else {}
        summary[label] = _label_summary(res, label, method, settings, derived)
        if label in notes:
            summary[label]["note"] = notes[label]
        uncalibrated = derived.get("score_model", {}).get("note")  # too few verdicts: said
        if uncalibrated:
            said = summary[label].get("note")
            summary[label]["note"] = f"{said}; {uncalibrated}" if said else uncalibrated
        if res.abundance_pmf is not None:
            posteriors.append(res.abundance_pmf.assign(label=label))
    for label in nothing:
        summary[label] = _nothing_found(label, ac.methods.get(label, ac.default))
    still = {  # counted as stationary, or only ever seen in the mosaic
        label
        for label in labels
        if method_of[label] == "stationary"
        or ("source" in loc and (loc.loc[loc["label"] == label, "source"] == "mosaic").all())
    }
    ind, rej = _write(out, survey, individuals, hyps, rejected, posteriors, still)
    used = sum(len(i) for i in ind["detection_ids"])
    return {
        "rows_in": len(loc),
        "rows_out": int(used),
        "rejected": len(rej),
        "individuals": len(ind),
        "by_label": summary,
        "notes": [f"{label}: {s['note']}" for label, s in summary.items() if s.get("note")],
    }


def _inputs(ctx: Context) -> list[Path]:
    """The verification verdicts, when the false-alarm prior is derived from them, and the
    density's covariate rasters."""
    from reefcensus.aggregate.covariates import parse_covariate

    ac = ctx.config.aggregate
    rasters = [Path(parse_covariate(spec)[0]) for spec in ac.density_covariates]
    files = [p if p.is_absolute() else ctx.base / p for p in dict.fromkeys(rasters)]
    path = ac.verdicts
    if path is None or (ac.false_alarm_prior != "from-verdicts" and not ac.scores_from_verdicts):
        return files
    return [path if path.is_absolute() else ctx.base / path, *files]


def prior_text(family: str, given, derived: dict | None) -> str:
    """A bayes prior as the report says it: the numbers given, or the prior derived from the
    survey's evidence (``derived``: its record in run.json) with where it came from."""
    if isinstance(given, str):
        if derived:
            params = derived.get("beta") or derived.get("gamma") or []
            nums = ", ".join(f"{v:.4g}" for v in params)
            return f"prior {family}({nums}) {given} ({derived.get('from', '')})"
        return f"prior {given}"
    return f"prior {family}{tuple(given)}"


def _bayes_text(ac: AggregateSection, s: dict, seed: int) -> str:
    """The bayes model's settings and what it learnt (``s``: the label's record)."""
    p_d = (
        f"fixed {ac.p_detect:g}"
        if ac.p_detect
        else prior_text("Beta", ac.p_detect_prior, s.get("p_detect_prior"))
    )
    fa = (
        f"fixed {ac.false_alarms_per_image:g}"
        if ac.false_alarms_per_image is not None
        else prior_text("Gamma(shape, rate)", ac.false_alarm_prior, s.get("false_alarm_prior"))
    )
    text = (
        f"bayes abundance posterior: random walk σ² {ac.sigma2_m2_per_s:g} m² s⁻¹, "
        f"localisation SD {ac.localisation_sd_m:g} m, density prior mean "
        f"{ac.density_per_m2:g} m⁻² ({'learnt' if ac.learn_density else 'fixed'}), P_D {p_d}, "
        f"false alarms per image {fa}, sweeps {ac.sweeps or 'default'}, seed {seed}"
    )
    if s.get("score_model"):
        sm = s["score_model"]
        text += (
            ", detector scores weighed by the score distributions of the verified "
            f"detections ({sm['verified_true']} true: Beta"
            f"({sm['true_beta'][0]:.2f}, {sm['true_beta'][1]:.2f}); "
            f"{sm['verified_false']} false: Beta({sm['false_beta'][0]:.2f}, "
            f"{sm['false_beta'][1]:.2f}))"
        )
    if "p_detect_mean" in s:
        lo, hi = s["p_detect_95"]
        flo, fhi = s["false_alarms_per_image_95"]
        text += (
            f". Learnt: P_D {s['p_detect_mean']:.3f} (95 % {lo:.3f}–{hi:.3f}), false "
            f"alarms per image {s['false_alarms_per_image_mean']:.4f} (95 % "
            f"{flo:.4f}–{fhi:.4f}), density {s['density_per_m2_mean']:.4f} m⁻²"
        )
    if "sigma2_m2_per_s_mean" in s:
        lo, hi = s["sigma2_m2_per_s_95"]
        text += f", σ² {s['sigma2_m2_per_s_mean']:.4f} m²/s (95 % {lo:.4f}–{hi:.4f})"
    if "localisation_sd_m_mean" in s:
        lo, hi = s["localisation_sd_m_95"]
        text += f", localisation error {s['localisation_sd_m_mean']:.3f} m (95 % {lo:.3f}–{hi:.3f})"
    if s.get("abundance_rhat") is not None:
        text += (
            f"; {s.get('chains', 2)} chains: R-hat {s['abundance_rhat']:.3f}, effective sample "
            f"size {s.get('abundance_ess', float('nan')):.0f}"
        )
    return text


def methods(ctx: ReportContext) -> list[tuple[str, str]]:
    """Each label's method and its settings (and, for bayes, what it learnt)."""
    ac, found = ctx.config.aggregate, []
    for label, s in ctx.record("aggregate").get("by_label", {}).items():
        method = s["method"]
        if method == "stationary":
            text = f"stationary: detections within {ac.stationary_radius_m:g} m are one"
        elif method == "bayes":
            text = _bayes_text(ac, s, ctx.seed)
        else:
            text = (
                f"{method}: random walk σ² {ac.sigma2_m2_per_s:g} m² s⁻¹, density "
                f"{ac.density_per_m2:g} m⁻², footprint {ac.footprint_area_m2:g} m² "
                "(thesis chapter 5)"
            )
        found.append((label, text))
    return found


STAGE = Stage(
    name="aggregate",
    run=run,
    config=lambda cfg: {"aggregate": cfg.aggregate.model_dump(mode="json"), "seed": cfg.seed},
    inputs=_inputs,
    upstream=("detections", "localise", "confirm"),
    outputs={
        "individuals.gpkg": "individuals (points) and, layer tracks, the paths of the mobile "
        "labels' individuals seen more than once (not of stationary labels) (QGIS)",
        "individuals.parquet": "individuals: position, label, detections aggregated",
        "hypotheses.csv": "ranked association hypotheses (abundance, score) per group",
        "aggregate_rejected.csv": "detections not aggregated into an individual, with the reason",
        "footprints.parquet": "each image's footprint on the seafloor (the bayes model's area)",
        "abundance_posterior.csv": "the posterior probability of each abundance (bayes)",
    },
    methods=Methods("Aggregation into individuals", methods),
)
