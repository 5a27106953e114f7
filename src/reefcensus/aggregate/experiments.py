"""Experiments on simulated surveys: the thesis's robustness experiment (Fig. 5.13) and an
accuracy table of the aggregation methods."""

from __future__ import annotations

import json
from itertools import pairwise, product
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.aggregate.aggregate import aggregate
from reefcensus.aggregate.bayes import Priors
from reefcensus.aggregate.exact import k_best
from reefcensus.aggregate.links import gated_links
from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.aggregate.observation import ObservationModel
from reefcensus.errors import ReefcensusError
from reefcensus.progress import progress
from reefcensus.simulate.pointprocess import PRESETS, simulate_point_process


def true_links(det: pd.DataFrame) -> set[tuple[int, int]]:
    """Consecutive detections (by time) of each true individual, as detection-id pairs."""
    out = set()
    real = det[det["individual_id"] >= 0].sort_values(["individual_id", "timestamp"])
    for _, g in real.groupby("individual_id"):
        ids = g["detection_id"].tolist()
        out |= set(pairwise(ids))
    return out


def solution_links(individuals: pd.DataFrame) -> set[tuple[int, int]]:
    out = set()
    for ids in individuals["detection_ids"]:
        out |= set(pairwise(ids))
    return out


def robustness(
    runs: int = 50,
    *,
    sigma2_factors=(0.5, 1.0, 2.0),
    density_factors=(0.5, 1.0, 2.0),
    max_hypotheses: int = 5000,
    seed: int = 0,
    show_progress: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Thesis Fig. 5.13: ``runs`` fig5.12 surveys; the tracker is given sigma^2 and density
    around the true values (0.1, 0.12).  Per run and setting: is the truth representable
    (all its links pass the gates), how many wrong hypotheses score above it, and the share
    of the top 10 % of hypotheses with the right abundance."""
    cfg = PRESETS["fig5.12"]
    true_density = (cfg.n_individuals or 0) / (cfg.region_x_m * cfg.region_y_m)
    rows = []
    for run in progress(range(runs), description="robustness runs", enabled=show_progress):
        sim = simulate_point_process("fig5.12", seed=seed + run)
        det = sim.detections.sort_values("timestamp", kind="stable").reset_index(drop=True)
        n = len(det)
        truth_n = det["individual_id"].nunique()
        truth = true_links(det)
        index = {int(d): i for i, d in enumerate(det["detection_id"])}
        for fs in sigma2_factors:
            for fd in density_factors:
                model = RandomWalkModel(
                    sigma2_m2_per_s=cfg.sigma2_m2_per_s * fs,
                    footprint_area_m2=cfg.footprint_x_m * cfg.footprint_y_m,
                    density_per_m2=true_density * fd,
                )
                links = gated_links(det, model)
                w = dict(
                    zip(
                        zip(links.src.tolist(), links.dst.tolist(), strict=True),
                        links.w.tolist(),
                        strict=True,
                    )
                )
                pairs = [(index[a], index[b]) for a, b in truth]
                representable = all(p in w for p in pairs)
                true_total = sum(w[p] for p in pairs) if representable else np.nan
                hyps = k_best(n, links.src, links.dst, links.w, max_hypotheses) if n else []
                totals = np.array([s for s, _ in hyps])
                abund = np.array([n - int((succ >= 0).sum()) for _, succ in hyps])
                top = max(1, int(np.ceil(0.1 * len(hyps)))) if len(hyps) else 0
                rows.append(
                    {
                        "run": run,
                        "sigma2_factor": fs,
                        "density_factor": fd,
                        "detections": n,
                        "true_abundance": truth_n,
                        "hypotheses": len(hyps),
                        "truth_representable": representable,
                        "wrong_above_truth": int((totals > true_total + 1e-9).sum())
                        if representable
                        else np.nan,
                        "best_abundance": int(abund[0]) if len(hyps) else 0,
                        "top10pct_right_abundance": float((abund[:top] == truth_n).mean())
                        if top
                        else np.nan,
                    }
                )
    per_run = pd.DataFrame(rows)
    summary = (
        per_run.groupby(["sigma2_factor", "density_factor"])
        .agg(
            runs=("run", "count"),
            truth_representable=("truth_representable", "mean"),
            mean_wrong_above_truth=("wrong_above_truth", "mean"),
            best_is_truth=("wrong_above_truth", lambda v: float((v == 0).mean())),
            top10pct_right_abundance=("top10pct_right_abundance", "mean"),
            best_abundance_error=("best_abundance", "mean"),
        )
        .reset_index()
    )
    summary["best_abundance_error"] -= (
        per_run.groupby(["sigma2_factor", "density_factor"])["true_abundance"].mean().to_numpy()
    )
    return per_run, summary


def accuracy(
    seeds=(0, 1, 2, 3, 4), presets=("lobster", "fig5.12"), show_progress: bool = True
) -> pd.DataFrame:
    """True abundance vs raw count, DBSCAN, the thesis MHT, the exact MAP (and its 95 %
    interval), on simulated surveys with P_D < 1 and false positives."""
    overrides: dict[str, dict[str, Any]] = {
        "lobster": {},
        "fig5.12": {
            "p_detect": 0.8,
            "false_positives_per_image": 0.05,
            "localisation_noise_m": 0.02,
        },
    }
    rows = []
    jobs = [(p, s) for p in presets for s in seeds]
    for preset, seed in progress(jobs, description="accuracy runs", enabled=show_progress):
        cfg = PRESETS[preset]
        sim = simulate_point_process(preset, seed=seed, **overrides.get(preset, {}))
        det = sim.detections
        present = int(sim.tracks["individual_id"].nunique())
        detected = int(det.loc[det["individual_id"] >= 0, "individual_id"].nunique())
        truth = true_links(det)
        model = RandomWalkModel(
            sigma2_m2_per_s=cfg.sigma2_m2_per_s,
            footprint_area_m2=cfg.footprint_x_m * cfg.footprint_y_m,
            density_per_m2=present / (cfg.region_x_m * cfg.region_y_m),
        )
        results = {
            "raw count": None,
            "dbscan 0.5 m": aggregate(det, "dbscan", eps_m=0.5, min_samples=1),
            "mht (thesis)": aggregate(det, "mht", model=model, n_scan=5),
            "exact MAP": aggregate(det, "exact", model=model, k=1),
            "exact + observation model": aggregate(
                det,
                "exact",
                model=model,
                observation=ObservationModel(
                    p_detect=sim.config.p_detect,
                    false_alarms_per_image=max(sim.config.false_positives_per_image, 1e-6),
                    footprints=sim.footprints,
                ),
            ),
        }
        for name, res in results.items():
            if res is None:
                est, links, lo, hi = len(det), set(), np.nan, np.nan
            else:
                est, links = res.abundance, solution_links(res.individuals)
                lo = res.meta.get("abundance_low_95", np.nan)
                hi = res.meta.get("abundance_high_95", np.nan)
            tp = len(links & truth)
            rows.append(
                {
                    "preset": preset,
                    "seed": seed,
                    "method": name,
                    "detections": len(det),
                    "false_positives": int(det["is_false_positive"].sum()),
                    "true_present": present,
                    "true_detected": detected,
                    "estimate": est,
                    "error_vs_detected": est - detected,
                    "false_alarms_rejected": int(
                        (res.rejected["reason"].str.startswith("false alarm")).sum()
                    )
                    if res is not None and len(res.rejected)
                    else 0,
                    "link_precision": tp / len(links) if links else np.nan,
                    "link_recall": tp / len(truth) if truth else np.nan,
                    "interval_low_95": lo,
                    "interval_high_95": hi,
                    "interval_covers_detected": bool(lo <= detected <= hi)
                    if np.isfinite(lo)
                    else None,
                }
            )
    return pd.DataFrame(rows)


def write_experiment(
    name: str, out_dir: str | Path, tables: dict[str, pd.DataFrame], meta: dict
) -> dict[str, str]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for key, table in tables.items():
        p = out / f"{name}_{key}.csv"
        table.to_csv(p, index=False, float_format="%.4f")
        paths[key] = str(p)
    (out / f"{name}.json").write_text(json.dumps(meta, indent=2, default=str))
    paths["meta"] = str(out / f"{name}.json")
    return paths


#: the presets' observation settings in the calibration experiment (fig5.12 with noise, as
#: in the accuracy experiment)
CALIBRATION_BASE: dict[str, dict[str, Any]] = {
    "lobster": {},
    "fig5.12": {"p_detect": 0.8, "false_positives_per_image": 0.05, "localisation_noise_m": 0.02},
}


def nominal_model(preset: str, *, sigma2_factor: float = 1.0) -> RandomWalkModel:
    """The random-walk model a user would give for a preset: its sigma^2, footprint and
    nominal density (never the simulation's true count), the localisation error it states,
    and the bayes method's wide gates."""
    cfg = PRESETS[preset]
    density = cfg.density_per_m2 or (cfg.n_individuals or 1) / (cfg.region_x_m * cfg.region_y_m)
    noise = CALIBRATION_BASE.get(preset, {}).get("localisation_noise_m", cfg.localisation_noise_m)
    return RandomWalkModel(
        sigma2_m2_per_s=cfg.sigma2_m2_per_s * sigma2_factor,
        footprint_area_m2=cfg.footprint_x_m * cfg.footprint_y_m,
        density_per_m2=density,
        localisation_sd_m=max(noise, 0.01),
        gate_d2=13.8,
        gate_max_distance_m=3.0,
        gate_max_gap_s=600.0,
    )


def detected_truth(det: pd.DataFrame) -> int:
    """Individuals detected at least once: the number an aggregation should recover."""
    return int(det.loc[det["individual_id"] >= 0, "individual_id"].nunique())


#: every method :func:`calibration` runs
CALIBRATION_METHODS = (
    "raw",
    "dbscan",
    "exact",
    "bayes",
    "bayes-urchins",
    "bayes-evidence",
    "bayes-evidence-sigma2",
    "bayes-fixed-walk",
    "stonesoup",
)

#: the calibration's bayes variants: from the detections alone, and given the survey's own
#: evidence (issue 14, 2b)
BAYES_METHODS = {
    "bayes": "bayes (P_D, false alarms learnt)",
    "bayes-urchins": "bayes (P_D prior from 100 urchins' views)",
    "bayes-evidence": "bayes (urchins' P_D prior, 40 verified: λ prior and scores)",
    "bayes-evidence-sigma2": "bayes (the survey's evidence, and σ² learnt)",
    "bayes-fixed-walk": "bayes (σ² and localisation error fixed at the nominal)",
}


def evidence_priors(sim, seed: int, *, urchins: int = 100, verified: int = 0) -> dict[str, Any]:
    """The bayes priors the survey's own evidence gives (the fields of
    :class:`~reefcensus.aggregate.bayes.Priors`): ``urchins`` stationary targets seen in
    3-15 raw images each, detected with the survey's true P_D (the P_D prior), and, with
    ``verified`` > 0, that many of the survey's detections drawn at random and verified (true
    or false as the simulation says): the false-alarm prior from the verdicts, and the score
    distributions of the verified true and false detections (when each has 5 or more, as
    ``--scores-from-verdicts`` asks; otherwise ``score_model_dropped`` says why, and the
    scores are unused)."""
    from reefcensus.aggregate.evidence import (
        false_alarm_prior_from_verdicts,
        p_detect_prior_from_views,
        score_model_from_verdicts,
        score_model_gap,
    )

    rng = np.random.default_rng(seed + 7919)
    views = rng.integers(3, 16, urchins)
    out: dict[str, Any] = {
        "p_detect_beta": p_detect_prior_from_views(
            views, rng.binomial(views, sim.config.p_detect)
        ).params
    }
    det = sim.detections
    if verified and len(det):
        pick = det.iloc[rng.choice(len(det), min(verified, len(det)), replace=False)]
        false = pick["is_false_positive"].to_numpy(bool)
        out["false_alarms_gamma"] = false_alarm_prior_from_verdicts(
            int((~false).sum()), int(false.sum()), detections=len(det), images=len(sim.footprints)
        ).params
        if "score" in pick:  # the command's rule: 5 of each, else the scores unused, said
            scores = pick["score"].to_numpy(float)
            ok = np.isfinite(scores)
            gap = score_model_gap(int((ok & ~false).sum()), int((ok & false).sum()))
            if gap is None:
                out["score_model"] = score_model_from_verdicts(scores[~false], scores[false])
            else:
                out["score_model_dropped"] = gap
    return out


def tune_dbscan_eps(
    preset: str, overrides: dict[str, Any], seeds, eps_grid=(0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0)
) -> float:
    """The DBSCAN eps (min_samples 2, noise dropped) with the smallest RMSE against the truth
    on ``seeds``: what a user who could see the truth would pick (it flatters DBSCAN)."""
    sims = [simulate_point_process(preset, seed=s, **overrides).detections for s in seeds]
    best, best_rmse = eps_grid[0], np.inf
    for eps in eps_grid:
        err = [
            aggregate(d, "dbscan", eps_m=eps, min_samples=2, keep_noise=False).abundance
            - detected_truth(d)
            for d in sims
        ]
        rmse = float(np.sqrt(np.mean(np.square(err))))
        if rmse < best_rmse - 1e-12:
            best, best_rmse = eps, rmse
    return float(best)


#: the misspecification matrix (issue 25): every cell's truth differs from what the
#: default call assumes (the lobster preset's σ² 0.0094 m² s^-1 and 0.05 m localisation
#: error): localisation error x σ² (times the nominal) x P_D x false alarms per image,
#: and a dense (3 x the density) and a tiny (10 m x 10 m) survey
MISSPECIFICATION_CELLS: tuple[dict[str, Any], ...] = (
    *(
        {
            "localisation_noise_m": loc,
            "sigma2_factor": sf,
            "p_detect": pd_,
            "false_alarms": fa,
        }
        for loc in (0.05, 0.15, 0.3, 0.5)
        for sf in (0.0, 1.0, 4.0, 10.0)
        for pd_ in (0.5, 0.8)
        for fa in (0.02, 0.1)
    ),
    {"density_factor": 3.0},
    {"region_m": 10.0},
)

#: the issue's five scenarios (issue 25's table), each a cell of :func:`calibration`
ISSUE_SCENARIOS: tuple[dict[str, Any], ...] = (
    {},
    {"sigma2_factor": 4.0},
    {"localisation_noise_m": 0.3},
    {"p_detect": 0.5, "false_alarms": 0.05, "sigma2_factor": 2.0},
    {"sigma2_factor": 0.0},
)

#: a cell's settings (None or 1: the preset's)
CELL_KEYS = (
    "p_detect",
    "false_alarms",
    "density_factor",
    "sigma2_factor",
    "localisation_noise_m",
    "region_m",
)


def calibration(
    seeds=tuple(range(10)),
    *,
    presets=("lobster", "fig5.12"),
    p_detect=(None,),
    false_alarms=(None,),
    density_factors=(1.0,),
    sigma2_factors=(1.0,),
    localisation_noise=(None,),
    region_m=(None,),
    cells: tuple[dict[str, Any], ...] | None = None,
    tuning_seeds=tuple(range(1000, 1010)),
    methods=("raw", "dbscan", "exact", "bayes"),
    sweeps: int | None = None,
    show_progress: bool = True,
) -> pd.DataFrame:
    """Abundance against the truth on simulated surveys, every method on the same surveys.

    For each preset and each true setting (``p_detect``, ``false_alarms`` per image, the
    preset's density times a factor, its sigma^2 times a factor, the localisation error
    (m), the side of a square survey region (m); None keeps the preset's; ``cells``: a list
    of such settings instead of the product of the axes, e.g.
    :data:`MISSPECIFICATION_CELLS`),
    ``seeds`` surveys are simulated and counted by: the raw count, DBSCAN with the eps tuned
    on ``tuning_seeds`` with the truth, the exact MAP with the thesis score, and the bayes
    posterior with P_D and false alarms learnt (never given).  The models get the preset's
    nominal density and sigma^2, not the true ones.  ``methods`` picks among ``raw``,
    ``dbscan``, ``exact``, ``bayes``, ``bayes-urchins`` (bayes with the Beta prior of P_D
    that 100 urchins seen in 3-15 images each would give, :mod:`.evidence`),
    ``bayes-evidence`` (that prior, and 40 of the survey's detections verified: the
    false-alarm prior and the score model from their verdicts, :func:`evidence_priors`; the
    presets' scores: :data:`~reefcensus.simulate.pointprocess.DETECTOR_SCORES`),
    ``bayes-evidence-sigma2`` (the same with σ² learnt: now the default of every bayes
    variant), ``bayes-fixed-walk`` (σ² and the localisation error fixed at the nominal
    values: the default before issue 25) and
    ``stonesoup`` (Stone Soup's GM-PHD and JPDA, given the true P_D and false-alarm rate).
    One row per survey and method."""
    unknown = sorted(set(methods) - set(CALIBRATION_METHODS))
    if unknown:
        raise ValueError(f"unknown calibration method(s) {unknown}: {CALIBRATION_METHODS}")
    rows = []
    if cells is None:
        cells = tuple(
            dict(zip(CELL_KEYS, v, strict=True))
            for v in product(
                p_detect,
                false_alarms,
                density_factors,
                sigma2_factors,
                localisation_noise,
                region_m,
            )
        )
    unknown_keys = sorted({k for c in cells for k in c} - set(CELL_KEYS))
    if unknown_keys:
        raise ValueError(f"unknown calibration cell setting(s) {unknown_keys}: {CELL_KEYS}")
    jobs = [
        (
            pr,
            c.get("p_detect"),
            c.get("false_alarms"),
            float(c.get("density_factor") or 1.0),
            float(1.0 if c.get("sigma2_factor") is None else c["sigma2_factor"]),
            c.get("localisation_noise_m"),
            c.get("region_m"),
        )
        for pr in presets
        for c in cells
    ]
    eps_cache: dict[tuple, float] = {}
    bar = progress(
        [(j, s) for j in jobs for s in seeds],
        description="calibration surveys",
        enabled=show_progress,
    )
    for (preset, pd_, fa, dfac, sfac, loc, region), seed in bar:
        cfg = PRESETS[preset]
        over: dict[str, Any] = dict(CALIBRATION_BASE.get(preset, {}))
        if pd_ is not None:
            over["p_detect"] = pd_
        if fa is not None:
            over["false_positives_per_image"] = fa
        if dfac != 1.0:
            if cfg.n_individuals is not None:
                over["n_individuals"] = max(1, round(cfg.n_individuals * dfac))
            else:
                over["density_per_m2"] = (cfg.density_per_m2 or 0.03) * dfac
        if sfac != 1.0:
            over["sigma2_m2_per_s"] = cfg.sigma2_m2_per_s * sfac
        if loc is not None:
            over["localisation_noise_m"] = float(loc)
        if region is not None:
            over["region_x_m"] = over["region_y_m"] = float(region)
        key = (preset, pd_, fa, dfac, sfac, loc, region)
        if key not in eps_cache and "dbscan" in methods:
            eps_cache[key] = tune_dbscan_eps(preset, over, tuning_seeds)
        sim = simulate_point_process(preset, seed=seed, **over)
        det = sim.detections
        truth = detected_truth(det)
        model = nominal_model(preset)
        base = {
            "preset": preset,
            "p_detect": sim.config.p_detect,
            "false_alarms_per_image": sim.config.false_positives_per_image,
            "density_factor": dfac,
            "sigma2_factor": sfac,
            "localisation_noise_m": sim.config.localisation_noise_m,
            "region_m": sim.config.region_x_m,
            "seed": seed,
            "detections": len(det),
            "true_detected": truth,
        }
        estimates: list[tuple[str, float, float, float, pd.DataFrame | None, dict]] = []
        if "raw" in methods:
            estimates.append(("raw count", len(det), np.nan, np.nan, None, {}))
        if "dbscan" in methods:
            db = aggregate(det, "dbscan", eps_m=eps_cache[key], min_samples=2, keep_noise=False)
            estimates.append(
                (
                    f"dbscan (tuned eps {eps_cache[key]:g} m)",
                    db.abundance,
                    np.nan,
                    np.nan,
                    db.assignments,
                    {},
                )
            )
        if "exact" in methods:
            thesis = RandomWalkModel(
                sigma2_m2_per_s=model.sigma2_m2_per_s,
                footprint_area_m2=model.footprint_area_m2,
                density_per_m2=model.density_per_m2,
            )
            ex = aggregate(det, "exact", model=thesis, k=1)
            estimates.append(
                (
                    "exact (thesis score)",
                    ex.abundance,
                    ex.meta.get("abundance_low_95", np.nan),
                    ex.meta.get("abundance_high_95", np.nan),
                    ex.assignments,
                    {},
                )
            )
        for name in [m for m in BAYES_METHODS if m in methods]:
            priors: dict[str, Any] = {}  # bayes: the defaults, P_D and λ learnt alone
            if name == "bayes-fixed-walk":  # the default before issue 25
                priors = {"learn_sigma2": False, "learn_localisation": False}
            elif name != "bayes":
                verified = 0 if name == "bayes-urchins" else 40
                priors = evidence_priors(sim, seed, verified=verified)
            scores_dropped = priors.pop("score_model_dropped", None)
            if name == "bayes-evidence-sigma2":
                priors["learn_sigma2"] = True
            by = aggregate(
                det,
                "bayes",
                model=model,
                footprints=sim.footprints,
                priors=Priors(**priors),
                sweeps=sweeps,
                seed=seed,
            )
            lab: dict[str, Any] = next(iter(by.meta["labels"].values()), {})
            extra = {
                "p_detect_learnt": lab.get("p_detect_mean", np.nan),
                "false_alarms_learnt": lab.get("false_alarms_per_image_mean", np.nan),
                "abundance_map": by.meta["abundance_map"],
            }
            if "sigma2_m2_per_s_mean" in lab:
                extra["sigma2_learnt"] = lab["sigma2_m2_per_s_mean"]
            if "localisation_sd_m_mean" in lab:
                extra["localisation_learnt"] = lab["localisation_sd_m_mean"]
            extra["rhat"] = lab.get("abundance_rhat", np.nan)
            check = lab.get("model_check") or {}
            extra["check_p"] = check.get("p_value", np.nan)
            if name.startswith("bayes-evidence"):  # the score model fitted, or why not
                extra["scores_calibrated"] = scores_dropped is None
                extra["scores_dropped"] = scores_dropped or ""
            estimates.append(
                (
                    BAYES_METHODS[name],
                    by.meta["abundance_mean"],
                    by.meta["abundance_low_95"],
                    by.meta["abundance_high_95"],
                    by.assignments,
                    extra,
                )
            )
        if "stonesoup" in methods:
            from reefcensus.aggregate import baselines

            estimates += baselines.calibration_rows(sim, model)
        for name, est, lo, hi, assign, extra in estimates:
            metrics = partition_metrics(det, assign) if assign is not None else {}
            rows.append(
                {
                    **base,
                    "method": name,
                    "estimate": float(est),
                    "error": float(est) - truth,
                    "low_95": lo,
                    "high_95": hi,
                    "covers": bool(lo <= truth <= hi) if np.isfinite(lo) else None,
                    **metrics,
                    **extra,
                }
            )
    return pd.DataFrame(rows)


def partition_metrics(det: pd.DataFrame, assignments: pd.DataFrame) -> dict[str, float]:
    """ARI of the method's partition of the detections against the truth (each false
    positive, and each detection the method dropped, a cluster of its own), IDF1 and MOTA
    (motmetrics) where the ``bench`` extra is installed, and HOTA (trackeval; NaN without
    it), see :func:`~reefcensus.aggregate.baselines.tracking_metrics`."""
    from sklearn.metrics import adjusted_rand_score

    try:
        from reefcensus.aggregate.baselines import tracking_metrics

        m = tracking_metrics(det, assignments)
        return {
            "ari": float(m["ari"]),
            "idf1": float(m["idf1"]),
            "mota": float(m["mota"]),
            "hota": float(m["hota"]),
        }
    except (ImportError, ReefcensusError):  # without motmetrics: ARI alone
        pass

    truth = det.set_index("detection_id")["individual_id"]
    fp = truth < 0
    t = truth.copy()
    t[fp] = -1 - np.arange(int(fp.sum()))
    got = assignments.drop_duplicates("detection_id").set_index("detection_id")["individual_id"]
    m = pd.Series(-1 - np.arange(len(truth)), index=truth.index, dtype=np.int64)
    common = got.index.intersection(m.index)
    m[common] = got[common].astype(np.int64)
    return {"ari": float(adjusted_rand_score(t.to_numpy(), m.to_numpy()))}


def _coverage(covers: pd.Series) -> float:
    """Share of surveys whose interval covered the truth (NaN for methods without one; a
    table read back from CSV has NaN where there was None)."""
    known = [bool(v) for v in covers if v is not None and not pd.isna(v)]
    return float(np.mean(known)) if known else np.nan


def calibration_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Bias, RMSE, coverage and mean width of the 95 % interval per method and setting, and
    the mean ARI, IDF1 and HOTA of the methods that partition the detections."""
    keys = ["preset", "p_detect", "false_alarms_per_image", "density_factor", "sigma2_factor"]
    keys += [k for k in ("localisation_noise_m", "region_m") if k in table]
    g = table.groupby([*keys, "method"], sort=False)
    out = g.agg(
        surveys=("seed", "count"),
        truth=("true_detected", "mean"),
        bias=("error", "mean"),
        rmse=("error", lambda e: float(np.sqrt(np.mean(np.square(e))))),
        coverage=("covers", _coverage),
        mean_width=("high_95", "mean"),
        ari=("ari", "mean") if "ari" in table else ("error", lambda e: np.nan),
        idf1=("idf1", "mean") if "idf1" in table else ("error", lambda e: np.nan),
        hota=("hota", "mean") if "hota" in table else ("error", lambda e: np.nan),
    ).reset_index()
    out["mean_width"] = out["mean_width"] - g["low_95"].mean().to_numpy()
    if "scores_calibrated" in table:  # the share of surveys whose verdicts gave a score model
        out["scores_calibrated"] = g["scores_calibrated"].agg(_coverage).to_numpy()
    out["bias_pct"] = 100 * out["bias"] / out["truth"]
    return out
