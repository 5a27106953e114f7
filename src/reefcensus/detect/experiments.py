"""Thesis Table 4.1 in miniature, on simulated surveys with truth: mAP@0.5 of a generic
detector and of the same detector fine-tuned on a few site annotations.

Protocol (per survey): the mosaic is split into a west half, where a person annotates every
urchin in a few randomly chosen tiles until ``n_annotations`` are reached (one click per
urchin, a fixed box size), and an east half that only tests.  Both models are scored on the
east half against the true boxes.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.detect.data import mosaic_samples, points_to_boxes, tile_grid
from reefcensus.detect.evaluate import mean_average_precision, mosaic_point_boxes
from reefcensus.detect.predict import Detector, predict_mosaic
from reefcensus.detect.train import TrainConfig, train_detector


def annotate_tiles(
    points: pd.DataFrame,
    width: int,
    height: int,
    *,
    tile_size: int,
    overlap_px: int,
    n_annotations: int,
    max_col: float,
    seed: int,
) -> tuple[list[tuple[int, int]], pd.DataFrame]:
    """Random whole tiles west of ``max_col``, every point in them annotated, until at least
    ``n_annotations`` points are (a person annotating a few tiles completely)."""
    rng = np.random.default_rng(seed)
    grid = [(c, r) for c, r in tile_grid(width, height, tile_size, overlap_px)]
    grid = [(c, r) for c, r in grid if c + tile_size <= max_col]
    chosen: list[tuple[int, int]] = []
    taken = np.zeros(len(points), dtype=bool)
    u, v = points["u"].to_numpy(), points["v"].to_numpy()
    for k in rng.permutation(len(grid)):
        if taken.sum() >= n_annotations:
            break
        c, r = grid[k]
        inside = (u >= c) & (u < c + tile_size) & (v >= r) & (v < r + tile_size)
        if inside.any():
            chosen.append((c, r))
            taken |= inside
    return chosen, points[taken]


def _east_map(det: Detector, mosaic: Path, truth: pd.DataFrame, min_u: float) -> float:
    d, _ = predict_mosaic(det, mosaic, score_threshold=0.01, show_progress=False)
    d = d[d["u"] >= min_u]
    return mean_average_precision(d, truth, labels=["urchin"])["map"]


def finetune_experiment(
    checkpoint: str | PathLike[str],
    surveys: Mapping[str, str | PathLike[str]],
    *,
    n_annotations: int = 43,
    box_size_m: float = 0.22,
    epochs: int = 15,
    max_steps: int | None = 60,
    seed: int = 0,
    show_progress: bool = True,
) -> pd.DataFrame:
    """One Table 4.1 row per survey: ``survey, generic, finetuned, gain, n_annotations,
    n_test, steps, seconds``.  ``surveys`` maps a name to a simulated survey folder, or to
    a mosaic GeoTIFF inside one (e.g. a domain-shifted copy); truth comes from the folder's
    ``truth/mosaic_points.csv``.
    """
    import rasterio

    generic = Detector.load(checkpoint)
    rows = []
    for name, where in surveys.items():
        where = Path(where)
        mosaic = where if where.suffix.lower() in (".tif", ".tiff") else where / "mosaic.tif"
        folder = mosaic.parent
        points = pd.read_csv(folder / "truth" / "mosaic_points.csv")
        with rasterio.open(mosaic) as ds:
            width, height, res = ds.width, ds.height, abs(ds.transform.a)
        tile, overlap = generic.spec.tile_size, 64
        split = width / 2
        test = points[points["u"] >= split + box_size_m / res]
        truth = mosaic_point_boxes(test, mosaic.stem)
        tiles, annotated = annotate_tiles(
            points,
            width,
            height,
            tile_size=tile,
            overlap_px=overlap,
            n_annotations=n_annotations,
            max_col=split,
            seed=seed,
        )
        clicks = points_to_boxes(annotated, box_size_m=box_size_m, resolution_m=res)
        clicks = clicks.assign(image_id=mosaic.stem, score=1.0)

        east = split + box_size_m / res
        before = _east_map(generic, mosaic, truth, east)
        samples, _ = mosaic_samples(
            mosaic, clicks, generic.labels, tile_size=tile, overlap_px=overlap, only_tiles=tiles
        )
        t0 = time.perf_counter()
        result = train_detector(
            samples,
            checkpoint=checkpoint,
            config=TrainConfig(
                epochs=epochs,
                max_steps=max_steps,
                lr=1e-4,
                val_fraction=0.0,
                patience=None,
                seed=seed,
            ),
            show_progress=show_progress,
        )
        seconds = time.perf_counter() - t0
        after = _east_map(result.detector, mosaic, truth, east)
        rows.append(
            {
                "survey": name,
                "generic": before,
                "finetuned": after,
                "gain": after - before,
                "n_annotations": len(annotated),
                "annotated_tiles": len(tiles),
                "n_test": len(truth),
                "steps": result.history[-1]["step"] if result.history else 0,
                "seconds": seconds,
            }
        )
    return pd.DataFrame(rows)
