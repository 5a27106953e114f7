"""The cost of the habitat-informed density (issue 31) at 10^5 detections: the bayes
posterior with one covariate raster beside the homogeneous model, on the same detections in
the same process (the ratio of their times), with the abundance and the learnt coefficient.

The survey is tiles of the lobster preset with a habitat effect (b = 1 per s.d. of one
smooth covariate; ``distinct`` simulations repeated side by side 40 m apart and one after
another in time: ``benchmarks/synthetic.py``'s ``lobster_tiles``), and one GeoTIFF
covering every tile (each tile's own covariate, 0.5 m cells).  Writes
``bench-results/density_covariates.json``.

    PYTHONPATH=src python benchmarks/bench_density_covariates.py [--detections 100000]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def tiled_habitat_survey(
    n_detections: int, raster: Path, *, distinct: int = 40, effect: float = 1.0, seed: int = 0
) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """``(detections, footprints, tiles)`` of lobster tiles with a habitat effect, and the
    covariate of every tile written to ``raster`` (0.5 m cells, 0 between the tiles)."""
    import rasterio
    from rasterio.transform import from_origin
    from synthetic import lobster_tiles

    base, det, foot, k = lobster_tiles(
        n_detections, distinct=distinct, seed=seed, habitat_effect=(effect,)
    )
    cell = 0.5
    cols, rows = 100 if k > 100 else k, (k - 1) // 100 + 1
    width, height = int(cols * 40 / cell), int(rows * 40 / cell)
    grid = np.zeros((height, width), np.float32)
    for i in range(k):
        hab = base[i % distinct].habitat
        v = hab.values[0]
        v = v.reshape(v.shape[0] // 2, 2, v.shape[1] // 2, 2).mean(axis=(1, 3))  # 0.5 m
        c0, r_top = int((i % 100) * 40 / cell), height - int((i // 100) * 40 / cell)
        grid[r_top - v.shape[0] : r_top, c0 : c0 + v.shape[1]] = v
    with rasterio.open(
        raster,
        "w",
        driver="GTiff",
        width=width,
        height=height,
        count=1,
        dtype="float32",
        transform=from_origin(0.0, height * cell, cell, cell),
    ) as ds:
        ds.write(grid[None])
    return det, foot, k


def main() -> None:
    from reefcensus.aggregate import aggregate
    from reefcensus.aggregate.bayes import Priors, default_model
    from reefcensus.aggregate.covariates import load_covariates

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detections", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=Path("bench-results"))
    args = parser.parse_args()
    model = default_model(sigma2_m2_per_s=0.0094, footprint_area_m2=2.08, density_per_m2=0.03)
    out: dict = {
        "name": "density_covariates",
        "baseline": "the homogeneous bayes model on the same detections, same process",
        "cpu_count": os.cpu_count(),
        "load_average_at_start": list(os.getloadavg()),
    }
    with tempfile.TemporaryDirectory() as tmp:
        warm_tif = Path(tmp) / "warm.tif"
        warm, wfoot, _ = tiled_habitat_survey(500, warm_tif)
        wcov = load_covariates([str(warm_tif)], wfoot)
        for priors in (Priors(), Priors(density_covariates=wcov)):  # compile
            aggregate(warm, "bayes", model=model, footprints=wfoot, priors=priors, sweeps=20)
        tif = Path(tmp) / "habitat.tif"
        det, foot, tiles = tiled_habitat_survey(args.detections, tif)
        t0 = time.perf_counter()
        cov = load_covariates([str(tif)], foot)
        load_s = time.perf_counter() - t0
        truth = int(det.loc[det["individual_id"] >= 0, "individual_id"].nunique())
        out.update(detections=len(det), images=len(foot), tiles=tiles, truth=truth)
        out["raster_read_and_checked_seconds"] = round(load_s, 2)
        for name, priors in (
            ("homogeneous", Priors()),
            ("covariates", Priors(density_covariates=cov)),
        ):
            t0, c0 = time.perf_counter(), time.process_time()
            res = aggregate(det, "bayes", model=model, footprints=foot, priors=priors)
            entry = {
                "seconds": round(time.perf_counter() - t0, 2),
                "cpu_seconds": round(time.process_time() - c0, 2),
                "abundance_mean": res.meta["abundance_mean"],
                "interval_95": [res.meta["abundance_low_95"], res.meta["abundance_high_95"]],
            }
            lab = res.meta["labels"]["individual"]
            if "density_covariates" in lab:
                (e,) = lab["density_covariates"]
                entry["coefficient_truth_per_unit"] = 1.0
                entry["coefficient_per_unit_mean"] = e["coefficient_per_unit_mean"]
                entry["coefficient_per_unit_95"] = e["coefficient_per_unit_95"]
            out[name] = entry
    out["ratio_covariates_to_homogeneous"] = round(
        out["covariates"]["seconds"] / out["homogeneous"]["seconds"], 3
    )
    out["ratio_including_raster_read"] = round(
        (out["covariates"]["seconds"] + out["raster_read_and_checked_seconds"])
        / out["homogeneous"]["seconds"],
        3,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "density_covariates.json"
    path.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
