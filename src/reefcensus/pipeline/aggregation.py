"""The pipeline's aggregation: one method per label, written as the run's outputs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd


def p_detect_from_stationary(loc: pd.DataFrame, survey, ac, out: Path, *, convention: str):
    """The Beta prior of P_D from the stationary targets (``ac.stationary_label``): their
    mosaic positions (``loc`` rows of source ``mosaic``) reprojected into every raw image
    that saw them (occlusion tested on the survey's mesh), matched to that label's raw-image
    detections: those the detections stage set aside (``detections_rejected.csv``: the
    label is counted in the mosaic) and any in ``loc``."""
    from reefcensus.aggregate.evidence import p_detect_prior_from_views
    from reefcensus.errors import InputError
    from reefcensus.localise.raycast import make_raycaster
    from reefcensus.localise.views import stationary_view_counts

    label = ac.stationary_label
    source = loc["source"] if "source" in loc else pd.Series("image", index=loc.index)
    is_label = loc["label"].astype(str) == label
    targets = loc[is_label & (source == "mosaic") & (loc["status"] == "hit")]
    raw = [loc.loc[is_label & (source == "image"), ["image_id", "u", "v"]]]
    set_aside = out / "detections_rejected.csv"
    if set_aside.exists():
        rej = pd.read_csv(set_aside)
        if {"label", "source", "image_id", "u", "v"} <= set(rej.columns):
            keep = (rej["label"].astype(str) == label) & (rej["source"] == "image")
            raw.append(rej.loc[keep, ["image_id", "u", "v"]])
    where = 'p_detect_prior = "from-stationary"'
    if targets.empty:
        raise InputError(
            None,
            f"no {label!r} was found in the mosaic, so P_D cannot be learnt from it",
            field=f"aggregate.{where}",
            expected=f"mosaic detections of stationary_label = {label!r}",
        )
    cams = survey.cameras
    cams = cams if isinstance(cams, dict) else {c.camera_id: c for c in cams}
    rc = make_raycaster(survey.mesh) if survey.mesh_path is not None else None
    counts = stationary_view_counts(
        targets[["x", "y", "z"]].to_numpy(float),
        pd.concat(raw, ignore_index=True),
        survey.images,
        cams,
        raycaster=rc,
        convention=convention,
        max_px=ac.stationary_match_px,
    )
    if counts["views"].sum() == 0:
        raise InputError(
            None,
            f"no raw image saw any of the {len(targets)} {label!r} of the mosaic",
            field=f"aggregate.{where}",
        )
    return p_detect_prior_from_views(
        counts["views"], counts["detected"], weight=ac.stationary_weight
    )


def false_alarms_from_verdicts(path: Path, label: str, *, detections: int, images: int):
    """The Gamma prior of a label's false alarms per image from the verdicts in ``path``."""
    from reefcensus.aggregate.evidence import false_alarm_prior_from_verdicts
    from reefcensus.annotate.store import verdict_counts
    from reefcensus.errors import InputError

    try:
        counts = verdict_counts(path).set_index("label")
    except ValueError as exc:
        raise InputError(path, str(exc).removeprefix(f"{path}: ")) from None
    if label not in counts.index or counts.loc[label, ["true", "false"]].sum() == 0:
        raise InputError(
            path,
            f"no verdict (true or false) on a {label!r} detection",
            field="aggregate.verdicts",
            expected=f"verified {label!r} detections (reefcensus annotate, verify mode)",
        )
    row = counts.loc[label]
    return false_alarm_prior_from_verdicts(
        int(row["true"]), int(row["false"]), detections=detections, images=images
    )


def _prior_record(source: str, prior) -> dict[str, Any]:
    lo, hi = prior.interval()
    return {
        "from": source,
        prior.kind: list(prior.params),
        "mean": prior.mean,
        "interval_95": [lo, hi],
        **prior.evidence,
    }


def aggregate_by_label(
    loc: pd.DataFrame,
    survey,
    ac,
    out: Path,
    *,
    seed: int = 0,
    base: Path | None = None,
    convention: str = "zyx-body",
) -> dict:
    """Aggregate each label of the localised table with its method (``ac``: the
    ``[aggregate]`` section); writes ``individuals.gpkg`` (+ ``tracks`` layer),
    ``individuals.parquet``, ``hypotheses.csv``, ``aggregate_rejected.csv`` and, for the
    bayes method, ``footprints.parquet`` and ``abundance_posterior.csv``.  Priors given as
    ``from-stationary`` / ``from-verdicts`` are derived from the survey's evidence
    (:func:`p_detect_from_stationary`, :func:`false_alarms_from_verdicts`; ``verdicts``
    relative to ``base``) and recorded per label."""
    from reefcensus.aggregate import RandomWalkModel, aggregate
    from reefcensus.aggregate.bayes import Priors, default_model
    from reefcensus.fileio import atomic_path
    from reefcensus.report.writers import write_geopackage_layers, write_parquet, write_rejected

    walk = {
        "sigma2_m2_per_s": ac.sigma2_m2_per_s,
        "density_per_m2": ac.density_per_m2,
        "footprint_area_m2": ac.footprint_area_m2,
    }
    thesis = RandomWalkModel(**walk)
    individuals, hyps, rejected, posteriors = [], [], [], []
    summary: dict[str, dict[str, Any]] = {}
    next_id = 0
    footprints: pd.DataFrame | None = None
    pd_prior = None  # derived once, for every bayes label
    for label in sorted(loc["label"].astype(str).unique()):
        sub = loc[loc["label"] == label]
        method = ac.methods.get(label, ac.default)
        note = None
        if method == "bayes" and footprints is None:
            from reefcensus.localise.footprints import image_footprints

            footprints = image_footprints(survey)
            write_parquet(footprints, out / "footprints.parquet")
        if method == "bayes" and (footprints is None or len(footprints) == 0):
            note = "no image footprints could be cast onto the seafloor: exact used instead"
            method = "exact"
        opts: dict[str, Any] = {"model": thesis} if method in ("exact", "mht") else {}
        if method == "stationary":
            opts = {"radius_m": ac.stationary_radius_m}
        derived: dict[str, Any] = {}
        if method == "bayes":
            p_beta, fa_gamma = ac.p_detect_prior, ac.false_alarm_prior
            if p_beta == "from-stationary":
                if pd_prior is None:
                    pd_prior = p_detect_from_stationary(loc, survey, ac, out, convention=convention)
                p_beta = pd_prior.params
                derived["p_detect_prior"] = _prior_record("stationary targets", pd_prior)
            if fa_gamma == "from-verdicts":
                path = Path(ac.verdicts)
                path = path if path.is_absolute() or base is None else base / path
                usable = int((sub["status"] == "hit").sum()) if "status" in sub else len(sub)
                assert footprints is not None
                fa_prior = false_alarms_from_verdicts(
                    path, label, detections=usable, images=len(footprints)
                )
                fa_gamma = fa_prior.params
                derived["false_alarm_prior"] = _prior_record("verification verdicts", fa_prior)
            opts = {
                "model": default_model(**walk, localisation_sd_m=ac.localisation_sd_m),
                "footprints": footprints,
                "priors": Priors(
                    p_detect_beta=tuple(p_beta),
                    false_alarms_gamma=tuple(fa_gamma),
                    p_detect=ac.p_detect,
                    false_alarms_per_image=ac.false_alarms_per_image,
                    learn_density=ac.learn_density,
                ),
                "sweeps": ac.sweeps,
                "seed": seed,
            }
        res = aggregate(sub, method, **opts)
        ind = res.individuals.copy()
        ind["individual_id"] += next_id
        next_id += len(ind)
        individuals.append(ind)
        hyps.append(res.hypotheses)
        rejected.append(res.rejected)
        keys = (
            "abundance_mean",
            "abundance_median",
            "abundance_low_95",
            "abundance_high_95",
            "abundance_map",
        )
        summary[label] = {
            "method": method,
            "abundance": res.abundance,
            **{k: res.meta[k] for k in keys if k in res.meta},
        }
        if method == "bayes":
            lab = res.meta["labels"][label]
            summary[label].update(
                {
                    k: lab[k]
                    for k in (
                        "p_detect_mean",
                        "p_detect_95",
                        "false_alarms_per_image_mean",
                        "false_alarms_per_image_95",
                        "density_per_m2_mean",
                    )
                }
            )
        summary[label].update(derived)
        if note:
            summary[label]["note"] = note
        if res.abundance_pmf is not None:
            posteriors.append(res.abundance_pmf.assign(label=label))
    ind = pd.concat(individuals, ignore_index=True)
    layers = {"individuals": ind.drop(columns="track")}
    tracks = ind[ind["track"].notna()]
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
    used = sum(len(i) for i in ind["detection_ids"])
    return {
        "rows_in": len(loc),
        "rows_out": int(used),
        "rejected": len(rej),
        "individuals": len(ind),
        "by_label": summary,
        "notes": [f"{label}: {s['note']}" for label, s in summary.items() if s.get("note")],
    }
