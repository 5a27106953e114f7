"""Segmentation evaluation (thesis 6.3): IoU per tile against the truth, IoU against true
cover with a 10-tile moving average and its standard error (Fig. 6.8), and the comparison
of the three models on the same spatial split."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.segment.data import Tile, TileReader, spatial_split
from reefcensus.segment.train import SegmentConfig, Segmenter, iou, train_segmenter
from reefcensus.stats import moving_average

__all__ = ["LOW_COVER", "compare_models", "moving_average", "summarise", "tile_scores"]

#: the cover below which the thesis found the W-Net better than the U-Net
LOW_COVER = 0.065


def tile_scores(seg: Segmenter, tiles: list[Tile]) -> pd.DataFrame:
    """One row per tile: ``tile, cover (true), predicted_cover, iou``."""
    probs = seg.predict_tiles(tiles)
    rows = []
    for t, p in zip(tiles, probs, strict=True):
        ok = t.truth != 255
        pred = p > 0.5
        rows.append(
            {
                "tile": t.key,
                "cover": t.cover(),
                "predicted_cover": float(pred[ok].mean()) if ok.any() else float("nan"),
                "iou": iou(pred, t.truth, ok),
            }
        )
    return pd.DataFrame(rows)


def summarise(scores: pd.DataFrame, low_cover: float = LOW_COVER) -> dict:
    """Mean IoU overall, over tiles with the organism below ``low_cover``, and above."""
    present = scores[scores["cover"] > 0]
    low = present[present["cover"] < low_cover]
    high = present[present["cover"] >= low_cover]
    return {
        "tiles": len(scores),
        "iou": float(scores["iou"].mean()),
        "iou_with_organism": float(present["iou"].mean()) if len(present) else float("nan"),
        "iou_low_cover": float(low["iou"].mean()) if len(low) else float("nan"),
        "iou_high_cover": float(high["iou"].mean()) if len(high) else float("nan"),
        "n_low_cover": len(low),
        "n_high_cover": len(high),
    }


def compare_models(
    mosaic: str | PathLike[str],
    dem: str | PathLike[str],
    mask: str | PathLike[str] | np.ndarray,
    *,
    models: tuple[str, ...] = ("unet", "unet-rgbd", "wnet"),
    features: tuple[int, ...] = (8, 16, 32, 64),
    tile_size: int = 128,
    block_tiles: int = 2,
    epochs: int = 20,
    seed: int = 0,
    out_dir: str | PathLike[str] | None = None,
    show_progress: bool = True,
) -> dict:
    """Train every model with the same budget on the same spatial split and score each on
    the test blocks: overall IoU and IoU below :data:`LOW_COVER`.  With ``out_dir``, writes
    ``comparison.csv``, ``tile_scores.csv``, the checkpoints and the Fig. 6.8 plot."""
    with TileReader(mosaic, dem, mask=mask) as reader:
        tiles, counts = reader.tiles(tile_size)
    split = spatial_split(tiles, block_px=block_tiles * tile_size, seed=seed)
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    rows, all_scores = [], []
    for name in models:
        cfg = SegmentConfig(model=name, features=features, epochs=epochs, seed=seed)
        seg = train_segmenter(split["train"], split["val"], cfg, show_progress=show_progress)
        scores = tile_scores(seg, split["test"]).assign(model=name)
        all_scores.append(scores)
        rows.append(
            {
                "model": name,
                **summarise(scores),
                "best_val_iou": max(
                    (h.get("val_iou", np.nan) for h in seg.history), default=np.nan
                ),
                "parameters": int(sum(p.numel() for p in seg.model.parameters())),
                "train_seconds": seg.history[-1]["seconds"] if seg.history else 0.0,
            }
        )
        if out is not None:
            seg.save(out / f"{name}.pt")
    table = pd.DataFrame(rows)
    scores = pd.concat(all_scores, ignore_index=True)
    result = {
        "table": table,
        "scores": scores,
        "split": {k: len(v) for k, v in split.items()},
        "tiles": counts,
    }
    if out is not None:
        from reefcensus.report.figures import plot_iou_vs_cover

        table.to_csv(out / "comparison.csv", index=False)
        scores.to_csv(out / "tile_scores.csv", index=False)
        result["figure"] = plot_iou_vs_cover(scores, out / "iou_vs_cover.png", low_cover=LOW_COVER)
    return result
