"""Stage ``sdm``: two habitat models of one label's individuals against the complexity
rasters, each individual weighted by its p_real (the bayes posterior probability that it is
real; 1 for other methods): MaxEnt on presences and pseudo-absences (drawn with the run's
seed), and an inhomogeneous Poisson point process on the rasters' cells
(:mod:`reefcensus.analyse.ppm`); both refitted over ``[sdm] draws`` draws of which
individuals are real, so the PPM's coefficient intervals and MaxEnt's spread carry the
counting uncertainty.  Output ``sdm_prediction.tif`` (MaxEnt, a Cloud Optimised GeoTIFF)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pandas as pd

from reefcensus.errors import InputError
from reefcensus.pipeline.stage import Context, Methods, Stage

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def run(ctx: Context) -> dict:
    from reefcensus.analyse.habitat_models import (
        MIN_PRESENCES,
        fit_habitat_models,
        presence_weights,
    )
    from reefcensus.analyse.sdm import predict_raster

    sc, out = ctx.config.sdm, ctx.out
    if sc is None or not (out / "complexity.tif").exists():
        return {"skipped": "no sdm section or no complexity raster"}
    individuals = pd.read_parquet(out / "individuals.parquet")
    pts = individuals if sc.label is None else individuals[individuals["label"] == sc.label]
    if len(pts) < MIN_PRESENCES:
        return {"skipped": f"{len(pts)} presences (need {MIN_PRESENCES})"}
    weights, weighted_by = presence_weights(pts)
    if weighted_by != "p_real":
        weighted_by = "none (the method gives no p_real)"
    paths = [str(out / "complexity.tif")]
    try:
        models = fit_habitat_models(
            pts[["x", "y"]].to_numpy(float),
            paths,
            sc,
            weights=weights,
            weighted_by=weighted_by,
            seed=ctx.config.seed,
        )
    except InputError as exc:  # a survey too small for its pseudo-absences: a skip, said
        return {"skipped": f"the survey is too small for the model: {exc.reason}"}
    cov = list(models.covariates.columns)
    predict_raster(models.maxent.model, paths, cov, str(out / "sdm_prediction.tif"))
    found = models.record()
    for key in ("fold_auc", "importance"):  # run.json keeps the stage's record as it was
        found.pop(key)
    return found


def methods(ctx: ReportContext) -> list[tuple[str, str]]:
    sc, st = ctx.config.sdm, ctx.record("sdm")
    if sc is None or "auc_mean" not in st:
        return []
    maxent = [
        (
            "species distribution model",
            f"MaxEnt (elapid, cloglog) of {sc.label or 'all individuals'} against "
            f"the rugosity bands; pseudo-absences {sc.min_distance_m:g}–"
            f"{sc.max_distance_m:g} m from the presences (seed {ctx.seed}); "
            f"{st['n_presence']} presences, {st['n_absence']} pseudo-absences, "
            f"{st.get('n_dropped_no_covariates', 0)} dropped; 5-fold cross-validated AUC; "
            f"presences weighted by {st.get('weighted_by', 'none')}",
        )
    ]
    return maxent + _ppm_methods(st)


def _ppm_methods(st: dict) -> list[tuple[str, str]]:
    if "ppm" not in st:
        return []
    ppm = st["ppm"]
    return [
        (
            "habitat point-process model",
            "inhomogeneous Poisson process, log intensity linear in the standardised rugosity "
            f"bands, fitted by the Berman–Turner device on the {ppm['area_m2']:.0f} m² of "
            f"valid raster cells, individuals weighted by {st.get('weighted_by', 'none')}; "
            f"95 % intervals over {ppm['draws']} draws of which individuals are real (each "
            f"kept with its p_real, seed {ppm['seed']}), MaxEnt refitted over the same draws",
        )
    ]


STAGE = Stage(
    name="sdm",
    run=run,
    config=lambda cfg: {
        "sdm": None if cfg.sdm is None else cfg.sdm.model_dump(mode="json"),
        "seed": cfg.seed,
    },
    upstream=("aggregate", "complexity"),
    outputs={"sdm_prediction.tif": "MaxEnt habitat suitability (cloglog), weighted by p_real"},
    methods=Methods("Analysis", methods),
)
