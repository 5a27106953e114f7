"""Experiments on simulated surveys: the thesis's robustness experiment (Fig. 5.13) and an
accuracy table of the aggregation methods."""

from __future__ import annotations

import json
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.aggregate.aggregate import aggregate
from reefcensus.aggregate.exact import k_best
from reefcensus.aggregate.links import gated_links
from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.aggregate.observation import ObservationModel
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


def calibration(
    seeds=(0, 1, 2, 3, 4),
    p_detect=(0.6, 0.7, 0.8, 0.9),
    false_alarms=(0.005, 0.01, 0.02, 0.04),
    show_progress: bool = True,
) -> pd.DataFrame:
    """Observation-model settings against the truth on the lobster preset (true P_D 0.8,
    0.02 false alarms per image): the mean abundance error of each (P_D, λ) given to the
    tracker, to show which settings give unbiased counts."""
    rows = []
    cfg = PRESETS["lobster"]
    sims = [simulate_point_process("lobster", seed=s) for s in seeds]
    jobs = [(pd_, lam) for pd_ in p_detect for lam in false_alarms]
    for pd_, lam in progress(jobs, description="calibration", enabled=show_progress):
        errors = []
        for sim in sims:
            det = sim.detections
            detected = det.loc[det["individual_id"] >= 0, "individual_id"].nunique()
            model = RandomWalkModel(
                sigma2_m2_per_s=cfg.sigma2_m2_per_s,
                footprint_area_m2=cfg.footprint_x_m * cfg.footprint_y_m,
                density_per_m2=cfg.density_per_m2 or 0.03,
            )
            res = aggregate(
                det,
                "exact",
                model=model,
                observation=ObservationModel(
                    p_detect=pd_, false_alarms_per_image=lam, footprints=sim.footprints
                ),
            )
            errors.append(res.abundance - detected)
        rows.append(
            {
                "p_detect_given": pd_,
                "false_alarms_given": lam,
                "mean_error": float(np.mean(errors)),
                "mean_abs_error": float(np.mean(np.abs(errors))),
                "runs": len(sims),
            }
        )
    return pd.DataFrame(rows)
