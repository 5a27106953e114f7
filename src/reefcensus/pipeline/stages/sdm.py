"""Stage ``sdm``: two habitat models of one label's individuals against the complexity
rasters, each individual weighted by its p_real (the bayes posterior probability that it is
real; 1 for other methods): MaxEnt on presences and pseudo-absences (drawn with the run's
seed), and an inhomogeneous Poisson point process on the rasters' cells
(:mod:`reefcensus.analyse.ppm`); both refitted over ``[sdm] draws`` draws of which
individuals are real, so the PPM's coefficient intervals and MaxEnt's spread carry the
counting uncertainty.  Output ``sdm_prediction.tif`` (MaxEnt, a Cloud Optimised GeoTIFF)."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from reefcensus.errors import InputError
from reefcensus.pipeline.stage import Context, Methods, Stage

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def run(ctx: Context) -> dict:
    from reefcensus.analyse.sdm import fit_sdm, predict_raster, pseudo_absences, sample_rasters

    sc, out = ctx.config.sdm, ctx.out
    if sc is None or not (out / "complexity.tif").exists():
        return {"skipped": "no sdm section or no complexity raster"}
    individuals = pd.read_parquet(out / "individuals.parquet")
    pts = individuals if sc.label is None else individuals[individuals["label"] == sc.label]
    p_xy = pts[["x", "y"]].to_numpy(float)
    if len(p_xy) < 10:
        return {"skipped": f"{len(p_xy)} presences (need 10)"}
    # each individual counts with its p_real (bayes); other methods: every individual 1
    weighted = "p_real" in pts and bool(pts["p_real"].notna().any())
    p_real = pts["p_real"].to_numpy(float) if weighted else np.ones(len(p_xy))
    paths = [str(out / "complexity.tif")]
    try:
        a_xy = pseudo_absences(
            p_xy,
            min_distance_m=sc.min_distance_m,
            max_distance_m=sc.max_distance_m,
            inside=lambda x, y: sample_rasters(paths, x, y).notna().all(axis=1).to_numpy(),
            rng=np.random.default_rng(ctx.config.seed),
        )
    except InputError as exc:  # a survey too small for its pseudo-absences: a skip, said
        return {"skipped": f"the survey is too small for the model: {exc.reason}"}
    xy = np.concatenate([p_xy, a_xy])
    labels = np.r_[np.ones(len(p_xy)), np.zeros(len(a_xy))]
    cov = sample_rasters(paths, xy[:, 0], xy[:, 1])
    weights = np.r_[p_real, np.ones(len(a_xy))]
    res = fit_sdm(cov, labels, seed=ctx.config.seed, presence_weights=weights)
    predict_raster(res.model, paths, list(cov.columns), str(out / "sdm_prediction.tif"))
    s = res.summary()
    keys = ("auc_mean", "auc_sd", "correlation", "n_presence", "n_absence")
    found = {k: s[k] for k in (*keys, "n_dropped_no_covariates", "expected_real")}
    found["weighted_by"] = "p_real" if weighted else "none (the method gives no p_real)"
    found.update(_point_process(ctx, p_xy, p_real, res, cov, labels, weights))
    return found


def _point_process(ctx: Context, p_xy, p_real, maxent, cov, labels, weights) -> dict:
    """The PPM beside MaxEnt (``ppm``, ``comparison``), both over ``[sdm] draws`` draws of
    which individuals are real.  ``cov``, ``labels``, ``weights``: MaxEnt's points (the
    presences first, then the pseudo-absences).  A survey whose covariates leave too few
    individuals: a note (``ppm_skipped``), MaxEnt stands."""
    from reefcensus.analyse.ppm import compare_with_maxent, fit_ppm, raster_quadrature
    from reefcensus.analyse.sdm import maxent_draws

    sc, seed = ctx.config.sdm, ctx.config.seed
    assert sc is not None  # run() returned early without an [sdm] section
    paths = [str(ctx.out / "complexity.tif")]
    try:
        quad = raster_quadrature(paths)
        p_cov = cov.iloc[: len(p_xy)]
        ppm = fit_ppm(p_xy, p_cov, quad, weights=p_real, draws=sc.draws, seed=seed)
    except InputError as exc:
        return {"ppm_skipped": exc.reason}
    at = quad.covariates
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # elapid's chatter
        suit = maxent.model.predict(at)
    uncertain = bool((p_real < 1).any())  # all 1: every draw the same MaxEnt
    draws = (
        maxent_draws(cov, labels, weights, at, draws=sc.draws, seed=seed)
        if sc.draws and uncertain
        else None
    )
    return {"ppm": ppm.summary(), "comparison": compare_with_maxent(ppm, quad, suit, draws)}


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
