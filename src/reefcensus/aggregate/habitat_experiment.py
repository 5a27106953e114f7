"""The habitat-informed density on simulated surveys with a known habitat effect (issue 31):
does the 95 % interval of each coefficient cover its truth, and is the abundance as good as
the homogeneous model's?

Each survey is the lobster preset (``simulate_point_process('lobster', seed,
habitat_effect=(b, ...))``: the animals' start density proportional to ``exp(b · z)``, ``z``
smooth standardised covariates written as ``habitat.tif``); both models run on it with the
default settings, the covariate model given that raster.  The truth of a coefficient is the
simulator's ``b`` per unit of the raster, compared with the model's coefficient per unit
(the model standardises over the footprints, not the whole region).  The abundance's truth is
the number of individuals detected at least once (what the model counts).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from reefcensus.aggregate.aggregate import aggregate
from reefcensus.aggregate.bayes import Priors
from reefcensus.aggregate.covariates import load_covariates
from reefcensus.progress import progress
from reefcensus.simulate.pointprocess import simulate_point_process, write_point_process


def one_survey(
    seed: int, effect: tuple[float, ...], *, sweeps: int | None = None, **overrides: Any
) -> dict[str, Any]:
    """Both models on one simulated survey: the truth, each model's abundance and interval,
    the covariate model's coefficients (per unit) and whether each interval covers its
    truth, and the seconds each took."""
    sim = simulate_point_process("lobster", seed=seed, habitat_effect=effect, **overrides)
    det = sim.detections
    truth = int(det.loc[det["individual_id"] >= 0, "individual_id"].nunique())
    out: dict[str, Any] = {"seed": seed, "truth": truth, "detections": len(det)}
    with tempfile.TemporaryDirectory() as tmp:
        paths = write_point_process(sim, Path(tmp))
        n_cov = len(effect)
        specs = [f"{paths['habitat']}:{c + 1}" for c in range(n_cov)]
        covariates = load_covariates(specs, sim.footprints)
        for name, priors in (
            ("homogeneous", Priors()),
            ("covariates", Priors(density_covariates=covariates)),
        ):
            t0 = time.perf_counter()
            res = aggregate(det, "bayes", footprints=sim.footprints, priors=priors, sweeps=sweeps)
            seconds = time.perf_counter() - t0
            m = res.meta
            entry: dict[str, Any] = {
                "abundance_mean": m["abundance_mean"],
                "interval_95": [m["abundance_low_95"], m["abundance_high_95"]],
                "covers": bool(m["abundance_low_95"] <= truth <= m["abundance_high_95"]),
                "seconds": round(seconds, 2),
            }
            if name == "covariates":
                eff = m["labels"]["individual"]["density_covariates"]
                entry["coefficients"] = [
                    {
                        "truth_per_unit": float(b),
                        "mean_per_unit": e["coefficient_per_unit_mean"],
                        "interval_95_per_unit": e["coefficient_per_unit_95"],
                        "covers_truth": bool(
                            e["coefficient_per_unit_95"][0] <= b <= e["coefficient_per_unit_95"][1]
                        ),
                        "covers_0": not e["excludes_0"],
                    }
                    for b, e in zip(effect, eff, strict=True)
                ]
            out[name] = entry
    return out


def habitat_validation(
    effects: tuple[tuple[float, ...], ...] = ((0.0,), (0.5,), (1.0,)),
    seeds: tuple[int, ...] = tuple(range(3100, 3120)),
    *,
    sweeps: int | None = None,
    show_progress: bool = True,
    **overrides: Any,
) -> dict[str, Any]:
    """:func:`one_survey` on every seed for each habitat effect; per effect the coverage
    of each coefficient's interval (of its truth, and of 0), and each model's abundance
    bias, RMSE and interval coverage."""
    out: dict[str, Any] = {"seeds": list(seeds), "sweeps": sweeps, "overrides": overrides}
    for effect in effects:
        runs = [
            one_survey(s, effect, sweeps=sweeps, **overrides)
            for s in progress(seeds, description=f"habitat effect {effect}", enabled=show_progress)
        ]
        truth = np.array([r["truth"] for r in runs], float)
        row: dict[str, Any] = {"effect_per_unit": list(effect), "surveys": len(runs)}
        for name in ("homogeneous", "covariates"):
            est = np.array([r[name]["abundance_mean"] for r in runs])
            row[name] = {
                "bias": float(np.mean(est - truth)),
                "relative_bias": float(np.mean(est - truth) / np.mean(truth)),
                "rmse": float(np.sqrt(np.mean((est - truth) ** 2))),
                "abundance_coverage_95": float(np.mean([r[name]["covers"] for r in runs])),
                "seconds_mean": float(np.mean([r[name]["seconds"] for r in runs])),
            }
        row["coefficients"] = [
            {
                "truth_per_unit": b,
                "mean_of_means": float(
                    np.mean([r["covariates"]["coefficients"][c]["mean_per_unit"] for r in runs])
                ),
                "coverage_of_truth_95": float(
                    np.mean([r["covariates"]["coefficients"][c]["covers_truth"] for r in runs])
                ),
                "coverage_of_0_95": float(
                    np.mean([r["covariates"]["coefficients"][c]["covers_0"] for r in runs])
                ),
            }
            for c, b in enumerate(effect)
        ]
        row["runs"] = runs
        out[f"effect_{'_'.join(f'{b:g}' for b in effect)}"] = row
    return out
