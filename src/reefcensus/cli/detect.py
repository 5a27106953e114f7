"""``reefcensus detect train|finetune|predict|evaluate|filter|checkpoints``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, _about, _emit, _read_detections, err
from reefcensus.errors import ReefcensusError

detect_app = typer.Typer(
    no_args_is_help=True, help="RetinaNet detection: train, predict, evaluate."
)

Images = Annotated[Path | None, typer.Option(help="folder of raw images")]
Annotations = Annotated[
    Path | None,
    typer.Option(help="annotations of the raw images (COCO, YOLO data.yaml, VIAME, points, ...)"),
]
Mosaic = Annotated[Path | None, typer.Option(help="RGB GeoTIFF photomosaic")]
MosaicAnnotations = Annotated[
    Path | None, typer.Option(help="annotations of the mosaic, in mosaic pixels")
]
BoxSize = Annotated[
    float | None, typer.Option(help="box size (px) given to point annotations (one click)")
]
BoxSizeM = Annotated[float | None, typer.Option(help="box size (m) for mosaic point annotations")]
Epochs = Annotated[int, typer.Option(help="passes over the training samples")]
Seed = Annotated[int, typer.Option(help="random seed (split, augmentation, initialisation)")]
Device = Annotated[str | None, typer.Option(help="cpu, cuda, cuda:1 (default: CUDA if any)")]


ImageSize = Annotated[
    int | None,
    typer.Option(help="resize raw images to this long side (px); boxes scaled back"),
]
Splits = Annotated[
    Path | None,
    typer.Option(help="CSV image,split (train/val/test); test images are never trained on"),
]
Negatives = Annotated[
    bool, typer.Option(help="use images without annotations as negatives (background)")
]
IgnoreLabels = Annotated[
    bool, typer.Option(help="set aside annotations whose labels the model will not learn")
]


def _train(
    *,
    output: Path,
    images,
    annotations,
    mosaic,
    mosaic_annotations,
    box_size,
    box_size_m,
    labels: str | None,
    checkpoint: str | None,
    backbone: str | None,
    target_size: float | None,
    tile_size: int,
    overlap: int,
    weights: Path | None,
    imagenet: bool,
    epochs: int,
    max_steps: int | None,
    batch_size: int,
    lr: float,
    val_fraction: float,
    patience: int | None,
    seed: int,
    device: str | None,
    half: bool,
    as_json: bool,
    image_size: int | None = None,
    splits: Path | None = None,
    negatives: bool = False,
    ignore_labels: bool = False,
    min_stride: int = 8,
) -> None:
    import numpy as np

    from reefcensus.detect.data import split_by_meta, training_samples
    from reefcensus.detect.model import DetectorSpec, default_backbone, load_checkpoint
    from reefcensus.detect.train import TrainConfig, train_detector
    from reefcensus.report.writers import write_table

    if image_size is not None and image_size < 16:
        raise ReefcensusError(f"--image-size {image_size}: expected a long side of 16 px or more")
    if min_stride not in (8, 16):
        raise ReefcensusError(f"--min-stride {min_stride}: expected 8 or 16")
    with _about():
        known = None
        if checkpoint is not None:
            _, spec0, _ = load_checkpoint(checkpoint, device="cpu")
            known = list(spec0.labels)
            tile_size = spec0.tile_size
            if image_size is None:
                image_size = spec0.extra.get("image_size")
        wanted = None if labels is None else [s.strip() for s in labels.split(",") if s.strip()]
        samples, data = training_samples(
            labels=wanted,
            images=images,
            annotations=annotations,
            mosaic=mosaic,
            mosaic_annotations=mosaic_annotations,
            box_size_px=box_size,
            box_size_m=box_size_m,
            tile_size=tile_size,
            overlap_px=overlap,
            include_empty=negatives,
            ignore_labels=ignore_labels,
            image_size=image_size,
            splits=splits,
            seed=seed,
        )
        rejected = data.pop("rejected")
        if len(rejected):
            rej_path = output.with_name(output.stem + "_rejected.csv")
            write_table(rejected, rej_path, None, layer="rejected")
            data["rejected_rows"], data["rejected_output"] = len(rejected), str(rej_path)
            err.print(
                f"{len(rejected)} annotation rows set aside (first: line "
                f"{rejected['line'].iloc[0]}, {rejected['reason'].iloc[0]}) -> {rej_path}",
                highlight=False,
            )
        if data.get("clipped_boxes"):
            err.print(f"{data['clipped_boxes']} boxes clipped to the image edge", highlight=False)
        if data.get("ignored_labels"):
            what = ", ".join(f"{k} ({v})" for k, v in data["ignored_labels"].items())
            err.print(f"annotations set aside (--ignore-labels): {what}", highlight=False)
        counts = data.get("images", {})
        if counts.get("unannotated_left_out"):
            err.print(
                f"{counts['unannotated_left_out']} images without annotations left out "
                "(--negatives uses them as background)",
                highlight=False,
            )
        if counts.get("not_in_splits"):
            n_out = counts["not_in_splits"]
            err.print(f"{n_out} images not in the splits left out", highlight=False)
        if not samples:
            raise ReefcensusError("no training samples were found in the given data")
        found = list(data["labels"])
        new_labels = None
        if known is not None:
            if wanted is None and set(found) <= set(known):
                remap = np.array([known.index(lab) for lab in found], dtype=np.int64)
                for sample in samples:  # indices into the checkpoint's labels
                    sample.labels = remap[sample.labels]
            else:
                new_labels = found
        train_samples, val_samples = split_by_meta(samples)
        if not train_samples:
            raise ReefcensusError("no training images: the splits hold only val/test images")
        spec = None
        if checkpoint is None:
            spec = DetectorSpec(
                labels=tuple(data["labels"]),
                backbone=backbone or default_backbone(),
                box_size_px=float(target_size or data.get("median_box_px", 32.0)),
                tile_size=tile_size,
                min_stride=min_stride,
            )
        cfg = TrainConfig(
            epochs=epochs,
            max_steps=max_steps,
            batch_size=batch_size,
            lr=lr,
            val_fraction=val_fraction,
            patience=patience,
            seed=seed,
            device=device,
        )
        result = train_detector(
            train_samples,
            spec=spec,
            checkpoint=checkpoint,
            labels=new_labels,
            image_size=image_size,
            val_samples=val_samples,
            weights=weights,
            imagenet=imagenet,
            config=cfg,
        )
        result.save(output, half=half)
    summary: dict[str, Any] = {**result.summary(), "data": data, "checkpoint": str(output)}
    summary["image_size"] = image_size
    summary["history"] = result.history
    lines = [
        f"{summary['n_train']} training / {summary['n_val']} validation samples, "
        f"{data['boxes']} boxes of {', '.join(data['labels'])}",
        f"{summary['backbone']} from {summary['init']}: {summary['steps']} steps, "
        f"{summary['epochs_run']} epochs, {summary['boxes_seen']} boxes seen, "
        f"final loss {summary['final_loss']:.3f}",
        f"best validation mAP@0.5 {summary['best_val_map50']:.3f} (epoch {summary['best_epoch']})",
        f"checkpoint: {output}",
    ]
    if result.head_replaced:
        lines.insert(1, f"new classification head: {', '.join(result.head_replaced['to'])}")
    _emit(summary, as_json, lines)


@detect_app.command("train")
def train(
    output: Annotated[Path, Output(help="checkpoint to write (.pt)")],
    images: Images = None,
    annotations: Annotations = None,
    mosaic: Mosaic = None,
    mosaic_annotations: MosaicAnnotations = None,
    box_size: BoxSize = None,
    box_size_m: BoxSizeM = None,
    labels: Annotated[
        str | None, typer.Option(help="comma-separated labels (default: found)")
    ] = None,
    backbone: Annotated[
        str | None,
        typer.Option(help="mobilenet_v2, resnet18 or resnet50_fpn_v2 (default: by device)"),
    ] = None,
    target_size: Annotated[
        float | None, typer.Option(help="typical box size in px for the anchors (default: median)")
    ] = None,
    tile_size: Annotated[int, typer.Option(help="mosaic tile size (px)")] = 256,
    overlap: Annotated[int, typer.Option(help="mosaic tile overlap (px)")] = 64,
    weights: Annotated[
        Path | None, typer.Option(help="local torchvision/ImageNet weights to start from")
    ] = None,
    imagenet: Annotated[
        bool, typer.Option(help="start from installed ImageNet backbone weights")
    ] = False,
    epochs: Epochs = 30,
    max_steps: Annotated[int | None, typer.Option(help="stop after this many steps")] = None,
    batch_size: Annotated[int, typer.Option(help="images per step")] = 4,
    lr: Annotated[float, typer.Option(help="AdamW learning rate")] = 2e-4,
    val_fraction: Annotated[float, typer.Option(help="share held out for validation")] = 0.2,
    patience: Annotated[int | None, typer.Option(help="early stopping patience (epochs)")] = 5,
    seed: Seed = 0,
    device: Device = None,
    half: Annotated[bool, typer.Option(help="store float16 weights (half the size)")] = False,
    image_size: ImageSize = None,
    splits: Splits = None,
    negatives: Negatives = False,
    ignore_labels: IgnoreLabels = False,
    min_stride: Annotated[
        int,
        typer.Option(help="finest feature map: 8 (animals of 10-20 px) or 16 (faster per step)"),
    ] = 8,
    as_json: JsonFlag = False,
) -> None:
    """Train a RetinaNet from scratch or from local weights on raw images and/or a mosaic."""
    _train(**locals(), checkpoint=None)


@detect_app.command("finetune")
def finetune(
    checkpoint: Annotated[str, typer.Argument(help="checkpoint file or bundled name")],
    output: Annotated[Path, Output(help="checkpoint to write (.pt)")],
    images: Images = None,
    annotations: Annotations = None,
    mosaic: Mosaic = None,
    mosaic_annotations: MosaicAnnotations = None,
    box_size: BoxSize = None,
    box_size_m: BoxSizeM = None,
    overlap: Annotated[int, typer.Option(help="mosaic tile overlap (px)")] = 64,
    epochs: Epochs = 15,
    max_steps: Annotated[int | None, typer.Option(help="stop after this many steps")] = None,
    batch_size: Annotated[int, typer.Option(help="images per step")] = 4,
    lr: Annotated[float, typer.Option(help="AdamW learning rate")] = 1e-4,
    val_fraction: Annotated[float, typer.Option(help="share held out for validation")] = 0.0,
    patience: Annotated[int | None, typer.Option(help="early stopping patience (epochs)")] = None,
    seed: Seed = 0,
    device: Device = None,
    half: Annotated[bool, typer.Option(help="store float16 weights")] = False,
    labels: Annotated[
        str | None,
        typer.Option(
            help="comma-separated labels to learn; others than the checkpoint's replace its "
            "classification head (default: the checkpoint's, or those found if they differ)"
        ),
    ] = None,
    image_size: ImageSize = None,
    splits: Splits = None,
    negatives: Negatives = False,
    ignore_labels: IgnoreLabels = False,
    as_json: JsonFlag = False,
) -> None:
    """Fine-tune a checkpoint on a few site annotations (thesis: 30-50 per survey), or on
    new species (a new classification head)."""
    _train(
        **locals(),
        backbone=None,
        target_size=None,
        tile_size=256,
        weights=None,
        imagenet=False,
    )


@detect_app.command("predict")
def predict(
    checkpoint: Annotated[str, typer.Argument(help="checkpoint file or bundled name")],
    output: Annotated[Path, Output(help=".csv, .parquet, .gpkg (mosaic) or .json (COCO)")],
    images: Images = None,
    survey: Annotated[Path | None, typer.Option(help="survey.toml: its images")] = None,
    mosaic: Mosaic = None,
    score_threshold: Annotated[
        float, typer.Option(help="keep detections scoring at least (the pipeline's default too)")
    ] = 0.5,
    tile_size: Annotated[
        int | None, typer.Option(help="mosaic tile (px; default: model's)")
    ] = None,
    overlap: Annotated[int | None, typer.Option(help="mosaic overlap (px)")] = None,
    batch_size: Annotated[int, typer.Option(help="images or tiles per forward pass")] = 4,
    workers: Annotated[int | None, typer.Option(help="raw images on a local dask cluster")] = None,
    scheduler: Annotated[str | None, typer.Option(help="dask.distributed address")] = None,
    plot: Annotated[Path | None, typer.Option(help="PNG: detections over the mosaic")] = None,
    image_size: Annotated[
        int | None,
        typer.Option(help="resize raw images to this long side (px; default: as trained)"),
    ] = None,
    device: Device = None,
    as_json: JsonFlag = False,
) -> None:
    """Detect targets in raw images (a folder or a survey's images) or in a photomosaic."""
    from reefcensus.detect.predict import predict_images, predict_images_dask, predict_mosaic
    from reefcensus.formats.coco import write_coco
    from reefcensus.report.writers import write_table

    if sum(x is not None for x in (images, survey, mosaic)) != 1:
        raise ReefcensusError("give exactly one of --images, --survey and --mosaic")
    if image_size is not None and (mosaic is not None or image_size < 16):
        raise ReefcensusError(
            f"--image-size {image_size}: expected 16 px or more, for raw images (a mosaic is "
            "tiled at the model's scale)"
        )
    summary: dict[str, Any] = {}
    with _about(checkpoint):
        crs = None
        if mosaic is not None:
            table, summary = predict_mosaic(
                checkpoint,
                mosaic,
                tile_size=tile_size,
                overlap_px=overlap,
                batch_size=batch_size,
                score_threshold=score_threshold,
                device=device,
            )
            from pyproj import CRS

            crs = CRS.from_user_input(summary["crs"]) if summary.get("crs") else None
        else:
            source: Any = images
            base = None
            if survey is not None:
                from reefcensus.survey import load_survey

                s = load_survey(survey)
                source, base = s.images, s.image_directory or survey.parent
            if workers or scheduler:
                table = predict_images_dask(
                    checkpoint,
                    source,
                    base=base,
                    workers=workers or 2,
                    scheduler=scheduler,
                    batch_size=batch_size,
                    score_threshold=score_threshold,
                    image_size=image_size,
                )
            else:
                table = predict_images(
                    checkpoint,
                    source,
                    base=base,
                    batch_size=batch_size,
                    score_threshold=score_threshold,
                    image_size=image_size,
                    device=device,
                )
        suffix = output.suffix.lower()
        if suffix == ".json":
            write_coco(table, output)
        elif suffix == ".gpkg" and crs is None:
            raise ReefcensusError("a .gpkg output needs a mosaic (georeferenced detections)")
        else:
            write_table(table, output, crs, layer="detections")
        if plot is not None:
            if mosaic is None:
                raise ReefcensusError("--plot draws over a mosaic; give --mosaic")
            from reefcensus.report.figures import plot_detection_map

            summary["plot"] = str(plot_detection_map(mosaic, table, plot))
    counts = {str(k): int(v) for k, v in table["label"].value_counts().items()}
    summary.update(detections=len(table), per_label=counts, output=str(output))
    lines = [
        f"{len(table)} detections ({', '.join(f'{k} {v}' for k, v in counts.items()) or 'none'})"
        f" -> {output}"
    ]
    if "tiles" in summary:
        lines.append(
            f"{summary['tiles']} tiles of {summary['tile_size']} px "
            f"({summary['tiles_nodata']} nodata skipped), {summary['tiles_per_s']:.1f} tiles/s"
        )
    if "plot" in summary:
        lines.append(f"map: {summary['plot']}")
    _emit(summary, as_json, lines)


def _only_split(det, tru, truth: Path, split: str):
    """The detections and true boxes of the images of one split of the truth: a YOLO
    dataset's splits (images without boxes included), or a ``split`` column."""
    from reefcensus.formats import read_annotations

    images = read_annotations(truth).meta.get("image_files")
    if images:
        ids = {k for k, v in images.items() if v.get("split") == split}
    elif "split" in tru.columns:
        ids = set(tru.loc[tru["split"].astype(str) == split, "image_id"].astype(str))
    else:
        raise ReefcensusError(f"{truth}: no splits (a YOLO data.yaml or a 'split' column)")
    if not ids:
        raise ReefcensusError(f"{truth}: no images in split '{split}'")
    keep = det["image_id"].astype(str).isin(ids)
    return det[keep], tru[tru["image_id"].astype(str).isin(ids)]


@detect_app.command("evaluate")
def evaluate(
    detections: Annotated[Path, typer.Argument(help="detections (any annotation format)")],
    truth: Annotated[
        Path | None, typer.Option(help="true boxes; without it a 'verified' column is needed")
    ] = None,
    iou: Annotated[float, typer.Option(help="IoU for a match")] = 0.5,
    split: Annotated[
        str | None,
        typer.Option(help="score only the images of this split of the truth (train/val/test)"),
    ] = None,
    roc_plot: Annotated[Path | None, typer.Option(help="PNG of the ROC curve")] = None,
    pr_plot: Annotated[Path | None, typer.Option(help="PNG of the precision-recall curves")] = None,
    as_json: JsonFlag = False,
) -> None:
    """mAP@0.5 and precision-recall against truth; ROC of verified detections with the
    threshold nearest (FPR=0, TPR=1)."""
    from reefcensus.detect.evaluate import (
        match_detections,
        mean_average_precision,
        roc_from_verified,
    )
    from reefcensus.report.figures import plot_precision_recall, plot_roc

    result: dict[str, Any] = {}
    lines = []
    with _about(detections):
        det = _read_detections(detections)
        if split is not None and truth is None:
            raise ReefcensusError("--split needs --truth (a dataset with splits)")
        if truth is not None:
            tru = _read_detections(truth)
            if split is not None:
                det, tru = _only_split(det, tru, truth, split)
                result["split"] = split
            other = ~det["label"].isin(set(tru["label"]))
            if other.any():  # labels the truth does not cover cannot be verified by it
                result["left_out_labels"] = sorted(set(det.loc[other, "label"].astype(str)))
                result["left_out_detections"] = int(other.sum())
                det = det[~other]
            m = mean_average_precision(det, tru, iou=iou)
            result.update(
                map50=m["map"],
                per_class=m["per_class"],
                n_truth=m["n_truth"],
                n_detections=m["n_detections"],
            )
            lines.append(
                f"mAP@{iou:g} {m['map']:.3f} over {m['n_truth']} true boxes: "
                + ", ".join(f"{k} {v:.3f}" for k, v in m["per_class"].items())
            )
            if pr_plot is not None:
                result["pr_plot"] = str(plot_precision_recall(m, pr_plot))
            det, tru = match_detections(det, tru, iou=iou)
            result["recall"] = float(tru["detected"].mean()) if len(tru) else float("nan")
        if "verified" not in det:
            raise ReefcensusError(
                f"{detections}: no 'verified' column and no --truth: nothing to evaluate against"
            )
        verified = det["verified"].astype(str).str.lower().isin(["true", "1", "yes", "t"])
        n_true = int(verified.sum())
        if truth is not None and (n_true == 0 or n_true == len(verified)) and roc_plot is None:
            # mAP stands on its own; an ROC needs both true and false detections
            lines.append(
                f"no ROC: {n_true} true and {len(verified) - n_true} false detections "
                "(it needs both)"
            )
            result.update(auc=None, n_true=n_true, n_false=len(verified) - n_true)
            _emit(result, as_json, lines)
            return
        roc = roc_from_verified(det["score"].to_numpy(float), verified.to_numpy())
        result.update(
            auc=roc["auc"],
            best_threshold=roc["best_threshold"],
            best_fpr=roc["best_fpr"],
            best_tpr=roc["best_tpr"],
            n_true=roc["n_true"],
            n_false=roc["n_false"],
        )
        lines.append(
            f"ROC of {roc['n_true'] + roc['n_false']} verified detections: AUC {roc['auc']:.3f}, "
            f"threshold nearest (0, 1): {roc['best_threshold']:.3f} "
            f"(FPR {roc['best_fpr']:.3f}, TPR {roc['best_tpr']:.3f})"
        )
        if roc_plot is not None:
            result["roc_plot"] = str(plot_roc(roc, roc_plot))
    lines += [f"figure: {result[k]}" for k in ("pr_plot", "roc_plot") if k in result]
    _emit(result, as_json, lines)


@detect_app.command("filter")
def filter_temporal(
    localised: Annotated[
        Path, typer.Argument(help="localised raw-image detections (.parquet/.csv/.gpkg)")
    ],
    output: Annotated[Path, Output(help=".parquet or .csv")],
    k: Annotated[int, typer.Option(help="neighbouring frames that must confirm")] = 1,
    window: Annotated[int, typer.Option(help="frames each side to look in")] = 2,
    distance: Annotated[float, typer.Option(help="max distance of a confirmation (m)")] = 0.5,
    as_json: JsonFlag = False,
) -> None:
    """Temporal-consistency filter: keep detections that recur in neighbouring frames."""
    import pandas as pd

    from reefcensus.detect.predict import temporal_filter
    from reefcensus.report.writers import write_table

    with _about(localised):
        suffix = localised.suffix.lower()
        if suffix == ".parquet":
            table = pd.read_parquet(localised)
        elif suffix == ".gpkg":
            import geopandas as gpd

            table = pd.DataFrame(gpd.read_file(localised).drop(columns="geometry"))
        else:
            table = pd.read_csv(localised)
        kept, rejected = temporal_filter(table, k=k, window_frames=window, max_distance_m=distance)
        write_table(kept, output, None, layer="detections")
        rej_path = output.with_name(output.stem + "_rejected" + output.suffix)
        write_table(rejected, rej_path, None, layer="rejected")
    result: dict[str, Any] = {"in": len(table), "kept": len(kept), "rejected": len(rejected)}
    result.update(output=str(output), rejected_output=str(rej_path))
    _emit(
        result,
        as_json,
        [f"{len(table)} detections: {len(kept)} kept -> {output}, {len(rejected)} -> {rej_path}"],
    )


@detect_app.command("checkpoints")
def checkpoints(as_json: JsonFlag = False) -> None:
    """Checkpoints that ship with reefcensus."""
    from reefcensus.detect.model import bundled_checkpoints, load_checkpoint

    result = {}
    for name, path in bundled_checkpoints().items():
        _, spec, meta = load_checkpoint(path, device="cpu")
        result[name] = {
            "path": str(path),
            "labels": list(spec.labels),
            "backbone": spec.backbone,
            "box_size_px": spec.box_size_px,
            "tile_size": spec.tile_size,
            "trained": meta["train_config"].get("init"),
        }
    if not result:
        err.print("no bundled checkpoints", highlight=False)
    _emit(
        result,
        as_json,
        [f"{n}: {', '.join(r['labels'])} ({r['backbone']}) {r['path']}" for n, r in result.items()],
    )


app.add_typer(detect_app, name="detect")
