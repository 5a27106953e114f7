"""``reefcensus segment train|predict|evaluate|compare``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, _emit
from reefcensus.errors import ReefcensusError

segment_app = typer.Typer(
    no_args_is_help=True, help="Kelp/coral cover from mosaic + DEM: uNet, uNet-RGBD, wNet."
)

MosaicOpt = Annotated[Path, typer.Option(help="RGB GeoTIFF photomosaic")]
DemOpt = Annotated[Path, typer.Option(help="DEM GeoTIFF (same CRS; any resolution)")]
MaskOpt = Annotated[
    Path | None, typer.Option(help="label raster on the mosaic grid (1 = organism)")
]
PolygonsOpt = Annotated[
    Path | None, typer.Option(help="polygons of the organism (GeoPackage), instead of --mask")
]
Features = Annotated[
    str, typer.Option(help="filters per level, e.g. 32,64,128,256,512 (the thesis)")
]
TileOpt = Annotated[int, typer.Option(help="tile size (px)")]
ERRORS = (ReefcensusError, ValueError, FileNotFoundError)


def _mask(mosaic: Path, mask: Path | None, polygons: Path | None):
    if (mask is None) == (polygons is None):
        raise ReefcensusError("give exactly one of --mask and --polygons")
    if polygons is not None:
        from reefcensus.segment.data import rasterise_polygons

        return rasterise_polygons(polygons, mosaic)
    return mask


def _features(text: str) -> tuple[int, ...]:
    try:
        f = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise ReefcensusError(f"--features {text!r}: expected integers like 32,64,128") from None
    if len(f) < 2 or min(f) < 1:
        raise ReefcensusError(f"--features {text!r}: need at least two positive widths")
    return f


@segment_app.command("train")
def train(
    mosaic: MosaicOpt,
    dem: DemOpt,
    output: Annotated[Path, Output(help="checkpoint to write (.pt)")],
    mask: MaskOpt = None,
    polygons: PolygonsOpt = None,
    model: Annotated[str, typer.Option(help="unet, unet-rgbd or wnet")] = "unet",
    features: Features = "32,64,128,256,512",
    tile_size: TileOpt = 256,
    block_tiles: Annotated[int, typer.Option(help="tiles per side of a split block")] = 2,
    epochs: Annotated[int, typer.Option(help="passes over the training tiles")] = 30,
    dem_normalisation: Annotated[str, typer.Option(help="local-min or detrend")] = "local-min",
    bce_weight: Annotated[
        float, typer.Option(help="BCE added to the Dice loss (0: Dice only, as the thesis)")
    ] = 0.0,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    device: Annotated[str | None, typer.Option(help="cpu, cuda (default: CUDA if any)")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Train on a spatial 60/20/20 split; reports the test IoU."""
    from reefcensus.segment.data import TileReader, spatial_split
    from reefcensus.segment.evaluate import summarise, tile_scores
    from reefcensus.segment.train import SegmentConfig, train_segmenter

    m = _mask(mosaic, mask, polygons)
    with TileReader(mosaic, dem, mask=m, dem_normalisation=dem_normalisation) as reader:
        tiles, counts = reader.tiles(tile_size)
    split = spatial_split(tiles, block_px=block_tiles * tile_size, seed=seed)
    cfg = SegmentConfig(
        model=model,
        features=_features(features),
        epochs=epochs,
        dem_normalisation=dem_normalisation,
        bce_weight=bce_weight,
        seed=seed,
        device=device,
    )
    seg = train_segmenter(split["train"], split["val"], cfg)
    seg.save(output)
    test = summarise(tile_scores(seg, split["test"])) if split["test"] else {}
    result: dict[str, Any] = {
        "model": model,
        "checkpoint": str(output),
        "tiles": counts,
        "split": {k: len(v) for k, v in split.items()},
        "test": test,
        "history": seg.history,
    }
    lines = [
        f"{model}: {result['split']['train']} train / {result['split']['val']} validation / "
        f"{result['split']['test']} test tiles of {tile_size} px "
        f"({counts['skipped_nodata']} without data skipped)",
        f"test IoU {test.get('iou', float('nan')):.3f}; checkpoint: {output}",
    ]
    _emit(result, as_json, lines)


@segment_app.command("predict")
def predict(
    checkpoint: Annotated[Path, typer.Argument(help="segmentation checkpoint")],
    mosaic: MosaicOpt,
    dem: DemOpt,
    output: Annotated[Path, Output(help="output folder")] = Path("segmentation"),
    tile_size: TileOpt = 256,
    overlap: Annotated[
        int | None, typer.Option(help="tile overlap (px), blended; default a quarter tile")
    ] = None,
    quadrat_m: Annotated[float | None, typer.Option(help="cover per grid quadrat (m)")] = None,
    plot: Annotated[bool, typer.Option(help="write overlay.png")] = True,
    device: Annotated[str | None, typer.Option(help="cpu, cuda")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Cover rasters for a whole mosaic (probability and mask GeoTIFFs on its grid)."""
    from reefcensus.segment.predict import segment_mosaic

    result = segment_mosaic(
        checkpoint,
        mosaic,
        dem,
        output,
        tile_size=tile_size,
        overlap_px=tile_size // 4 if overlap is None else overlap,
        device=device,
    )
    if quadrat_m is not None:
        from reefcensus.analyse.quadrats import grid_quadrats, valid_area
        from reefcensus.segment.predict import cover_in_quadrats

        valid = valid_area(mosaic)
        q, _ = grid_quadrats(valid.bounds, quadrat_m, valid)
        cov = cover_in_quadrats(output / "cover_mask.tif", q)
        cov.to_csv(output / "cover_quadrats.csv", index=False)
        result["quadrats"] = len(cov)
        result["quadrat_cover_mean"] = float(cov["cover"].mean())
    if plot:
        from reefcensus.report.figures import plot_cover_overlay

        result["overlay"] = str(
            plot_cover_overlay(mosaic, output / "cover_mask.tif", output / "overlay.png")
        )
    lines = [f"cover {100 * result['cover']:.1f} % of the surveyed area -> {output}"]
    if "quadrats" in result:
        lines.append(
            f"{result['quadrats']} quadrats, mean cover {100 * result['quadrat_cover_mean']:.1f} %"
        )
    _emit(result, as_json, lines)


@segment_app.command("evaluate")
def evaluate(
    checkpoint: Annotated[Path, typer.Argument(help="segmentation checkpoint")],
    mosaic: MosaicOpt,
    dem: DemOpt,
    mask: MaskOpt = None,
    polygons: PolygonsOpt = None,
    tile_size: TileOpt = 256,
    plot: Annotated[Path | None, typer.Option(help="PNG: IoU against cover")] = None,
    output: Annotated[Path | None, Output(help="CSV of tile scores")] = None,
    as_json: JsonFlag = False,
) -> None:
    """IoU of every tile against the truth, and IoU against cover (thesis Fig. 6.8)."""
    from reefcensus.segment.data import TileReader
    from reefcensus.segment.evaluate import LOW_COVER, summarise, tile_scores
    from reefcensus.segment.train import Segmenter

    seg = Segmenter.load(checkpoint)
    m = _mask(mosaic, mask, polygons)
    with TileReader(mosaic, dem, mask=m, dem_normalisation=seg.config.dem_normalisation) as r:
        tiles, _ = r.tiles(tile_size)
    scores = tile_scores(seg, tiles).assign(model=seg.config.model)
    result: dict[str, Any] = summarise(scores)
    if output is not None:
        scores.to_csv(output, index=False)
    if plot is not None:
        from reefcensus.report.figures import plot_iou_vs_cover

        result["plot"] = str(plot_iou_vs_cover(scores, plot, low_cover=LOW_COVER))
    _emit(
        result,
        as_json,
        [
            f"{result['tiles']} tiles: IoU {result['iou']:.3f}; below 6.5 % cover "
            f"{result['iou_low_cover']:.3f} ({result['n_low_cover']} tiles), above "
            f"{result['iou_high_cover']:.3f} ({result['n_high_cover']} tiles)"
        ],
    )


@segment_app.command("compare")
def compare(
    mosaic: MosaicOpt,
    dem: DemOpt,
    mask: MaskOpt = None,
    polygons: PolygonsOpt = None,
    models: Annotated[str, typer.Option(help="comma-separated")] = "unet,unet-rgbd,wnet",
    features: Features = "8,16,32,64",
    tile_size: TileOpt = 128,
    block_tiles: Annotated[int, typer.Option(help="tiles per side of a split block")] = 2,
    epochs: Annotated[int, typer.Option(help="the same budget for every model")] = 20,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    output: Annotated[Path, Output(help="output folder")] = Path("segment-comparison"),
    as_json: JsonFlag = False,
) -> None:
    """Train the three models on the same spatial split with the same budget; test IoU
    overall and below 6.5 % cover (where the thesis found the DEM helps)."""
    from reefcensus.segment.evaluate import compare_models

    r = compare_models(
        mosaic,
        dem,
        _mask(mosaic, mask, polygons),
        models=tuple(s.strip() for s in models.split(",")),
        features=_features(features),
        tile_size=tile_size,
        block_tiles=block_tiles,
        epochs=epochs,
        seed=seed,
        out_dir=output,
    )
    table = r["table"]
    _emit(
        {"table": table.to_dict("records"), "split": r["split"], "figure": str(r["figure"])},
        as_json,
        [
            f"test IoU on {r['split']['test']} tiles (trained on {r['split']['train']})",
            table[["model", "iou", "iou_low_cover", "iou_high_cover", "n_low_cover", "parameters"]]
            .round(3)
            .to_string(index=False),
            f"figure: {r['figure']}",
        ],
    )


app.add_typer(segment_app, name="segment")
