"""Validation of the habitat-informed density (issue 31): 20 simulated lobster surveys per
habitat effect (b = 0, 0.5, 1 per standard deviation of one smooth covariate), the bayes
model with and without the covariate raster, default settings.  Goals: each coefficient's
95 % interval covers its truth in >= 90 % of the surveys; the abundance RMSE no worse than
the homogeneous model's (better where the effect is strong); with no effect the interval
covers 0.  Writes ``bench-results/density_covariates_validation.json``.

    PYTHONPATH=src python benchmarks/validate_density_covariates.py [--seeds 20]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    from reefcensus.aggregate.habitat_experiment import habitat_validation

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("bench-results"))
    parser.add_argument(
        "--effects", default="0,0.5,1", help="the habitat effects, comma-separated (one each)"
    )
    args = parser.parse_args()
    effects = tuple((float(v),) for v in args.effects.split(","))
    t0 = time.perf_counter()
    out = habitat_validation(effects, seeds=tuple(range(3100, 3100 + args.seeds)))
    out["name"] = "density_covariates_validation"
    out["seconds"] = round(time.perf_counter() - t0, 1)
    args.out.mkdir(parents=True, exist_ok=True)
    tail = "" if args.effects == "0,0.5,1" else "_" + args.effects.replace(",", "_")
    path = args.out / f"density_covariates_validation{tail}.json"
    path.write_text(json.dumps(out, indent=2))
    for key, row in out.items():
        if isinstance(row, dict) and "coefficients" in row:
            h, c = row["homogeneous"], row["covariates"]
            cover = [e["coverage_of_truth_95"] for e in row["coefficients"]]
            print(
                f"{key}: coefficient coverage {cover}"
                f", covers 0 {[e['coverage_of_0_95'] for e in row['coefficients']]}; RMSE "
                f"homogeneous {h['rmse']:.2f}, covariates {c['rmse']:.2f}; abundance coverage "
                f"{h['abundance_coverage_95']:.2f} / {c['abundance_coverage_95']:.2f}"
            )
    print(path)


if __name__ == "__main__":
    main()
