"""Stage ``detections``: run the detector on the survey, or read detections from a file.

Outputs ``detections.parquet`` (every kept detection, ``detection_id`` 0..n-1) and
``detections_rejected.csv`` (with the reason).  The detector runs on mosaic tiles for
``mosaic_labels`` and on raw images, in resumable units of ``chunk_images`` images, for
``image_labels``; labels a source was not asked for go to the rejected table.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from reefcensus.errors import InputError
from reefcensus.pipeline.checks import labels_key, remember_labels
from reefcensus.pipeline.stage import Context, Methods, Stage, file_fingerprint
from reefcensus.progress import progress

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext

#: settings of [detections] that belong to the confirm stage
CONFIRM_KEYS = ("confirm_k", "confirm_window", "confirm_distance_m")


def _settings(cfg) -> dict:
    return cfg.detections.model_dump(mode="json", exclude=set(CONFIRM_KEYS))


def detections_path(ctx: Context) -> Path | None:
    path = ctx.config.detections.path
    if path is None:
        return None
    return path if path.is_absolute() else ctx.base / path


def _inputs(ctx: Context) -> list[Path]:
    files = []
    path = detections_path(ctx)
    if path is not None:
        files.append(path)
    ckpt = ctx.config.detections.checkpoint
    if ckpt is not None:
        from reefcensus.torch_utils import resolve_bundled

        try:
            files.append(resolve_bundled(ckpt, "reefcensus.detect", "checkpoint"))
        except (InputError, OSError, ValueError):
            pass  # the stage itself reports the bad checkpoint
    return files


def run(ctx: Context) -> dict:
    dc = ctx.config.detections
    if dc.path is not None and dc.checkpoint is not None:
        raise InputError(
            None,
            "both a detections path and a detector checkpoint are given",
            field="detections",
            expected="one of path (read detections) and checkpoint (run the detector)",
        )
    if dc.checkpoint is not None:
        return _run_detector(ctx)
    path = detections_path(ctx)
    if path is None:
        raise InputError(
            None,
            "no detections: give [detections] path (a detections or annotations file) "
            "or checkpoint (a detector, e.g. 'demo')",
            field="detections",
        )
    from reefcensus.formats import read_annotations

    res = read_annotations(path, dc.format)
    remember_labels(ctx.out / ".state", labels_key(path, ctx.config), set(res.table["label"]))
    det = res.table.copy()
    det["detection_id"] = np.arange(len(det), dtype=np.int64)
    # detections in raw images take their image's time when the file gives none
    times = ctx.survey.images.set_index("image_id")["timestamp"]
    missing = det["timestamp"].isna() & det["image_id"].isin(times.index)
    det.loc[missing, "timestamp"] = times.reindex(det.loc[missing, "image_id"]).to_numpy()
    ctx.write_parquet(det, ctx.out / "detections.parquet")
    ctx.write_csv(res.rejected, ctx.out / "detections_rejected.csv")
    return {
        "rows_in": len(det) + len(res.rejected),
        "rows_out": len(det),
        "rejected": len(res.rejected),
    }


def _run_detector(ctx: Context) -> dict:
    """Mosaic tiles for mosaic_labels, raw images (in resumable units of whole images) for
    image_labels; other labels go to the rejected table."""
    from reefcensus.detect.predict import Detector, predict_images, predict_mosaic_rejected

    dc, survey, parts_dir = ctx.config.detections, ctx.survey, ctx.work
    detector = Detector.load(dc.checkpoint, device=dc.device)  # type: ignore[arg-type]
    unknown = sorted(set(dc.mosaic_labels + dc.image_labels) - set(detector.labels))
    if unknown:
        raise InputError(
            detector.meta.get("path"),
            f"the detector has no labels {unknown}",
            field="detections.mosaic_labels/image_labels",
            expected=f"labels among {list(detector.labels)}",
        )
    ckpt_path = Path(detector.meta["path"])
    remember_labels(ctx.out / ".state", labels_key(ckpt_path, ctx.config), set(detector.labels))
    found, info = [], {}
    masked_path, rejected_masked = None, pd.DataFrame()
    if dc.mosaic_labels and survey.mosaic_path is not None:
        mpath = parts_dir / "mosaic.parquet"
        masked_path = parts_dir / "mosaic_masked.parquet"  # centred on masked pixels
        if not mpath.exists():
            m, masked, info["mosaic"] = predict_mosaic_rejected(
                detector,
                survey.mosaic_path,
                tile_size=dc.tile_size,
                overlap_px=dc.overlap_px,
                batch_size=dc.batch_size,
                score_threshold=dc.score_threshold,
                show_progress=ctx.show_progress,
            )
            ctx.write_parquet(masked.drop(columns=["x", "y"]), masked_path)
            ctx.write_parquet(m.drop(columns=["x", "y"]), mpath)
        found.append(("mosaic", pd.read_parquet(mpath), dc.mosaic_labels))
    if masked_path is not None and masked_path.exists():
        rejected_masked = pd.read_parquet(masked_path)
    if dc.image_labels and len(survey.images):
        base = survey.image_directory or ctx.survey_toml.parent
        images = survey.images[["image_id", "path", "timestamp"]]
        n = dc.chunk_images
        units = [images.iloc[i : i + n] for i in range(0, len(images), n)]
        todo = [k for k in range(len(units)) if not (parts_dir / f"img-{k:05d}.parquet").exists()]
        if todo and (dc.workers or dc.scheduler):
            from reefcensus.detect.predict import predict_images_dask

            assert dc.checkpoint is not None
            d = predict_images_dask(
                dc.checkpoint,
                pd.concat([units[k] for k in todo]),
                base=base,
                workers=dc.workers or 2,
                scheduler=dc.scheduler,
                chunk_images=n,
                batch_size=dc.batch_size,
                score_threshold=dc.score_threshold,
            )
            for k in todo:
                part = d[d["image_id"].isin(units[k]["image_id"].astype(str))]
                ctx.write_parquet(part.reset_index(drop=True), parts_dir / f"img-{k:05d}.parquet")
            todo = []
        for k in progress(todo, description="detecting in images", enabled=ctx.show_progress):
            d = predict_images(
                detector,
                units[k],
                base=base,
                batch_size=dc.batch_size,
                score_threshold=dc.score_threshold,
                show_progress=False,
            )
            ctx.write_parquet(d, parts_dir / f"img-{k:05d}.parquet")
            delay = os.environ.get("REEFCENSUS_UNIT_DELAY_S")  # lets tests interrupt a unit
            if delay:
                time.sleep(float(delay))
        parts = [pd.read_parquet(parts_dir / f"img-{k:05d}.parquet") for k in range(len(units))]
        found.append(("image", pd.concat(parts, ignore_index=True), dc.image_labels))
    kept, rejected = [], [rejected_masked] if len(rejected_masked) else []
    for source, d, labels in found:
        ok = d["label"].isin(labels)
        kept.append(d[ok])
        rejected.append(
            d[~ok].assign(reason=f"label not detected in the {source} (detections.{source}_labels)")
        )
    det = pd.concat(kept, ignore_index=True) if kept else pd.DataFrame()
    det["detection_id"] = np.arange(len(det), dtype=np.int64)
    rej = pd.concat(rejected, ignore_index=True) if rejected else pd.DataFrame()
    ctx.write_parquet(det, ctx.out / "detections.parquet")
    ctx.write_csv(rej, ctx.out / "detections_rejected.csv")
    return {
        "rows_in": len(det) + len(rej),
        "rows_out": len(det),
        "rejected": len(rej),
        "checkpoint": detector.meta.get("path"),
        "checkpoint_sha256": checkpoint_sha256(detector.meta.get("path")),
        "by_label": {str(k): int(v) for k, v in det["label"].value_counts().items()},
        **info,
    }


def checkpoint_sha256(path: str | Path | None) -> str | None:
    """The checkpoint file's sha256 (hex), which names the weights wherever the file lies."""
    if path is None:
        return None
    found = file_fingerprint(Path(path))
    return found.removeprefix("sha256:") if found.startswith("sha256:") else None


def checkpoint_text(name: str | None, st: dict) -> str:
    """The checkpoint as the report names it: as the settings give it (a bundled name or the
    file's name) and its sha256, not the path it had on the machine of the run."""
    sha = st.get("checkpoint_sha256") or checkpoint_sha256(st.get("checkpoint"))
    shown = Path(str(name)).name if name else Path(str(st.get("checkpoint"))).name
    return f"{shown} (sha256 {sha})" if sha else shown


def methods(ctx: ReportContext) -> list[tuple[str, str]]:
    """The detector and its settings, or the file the detections were read from."""
    dc, st = ctx.config.detections, ctx.record("detections")
    kept = ("detections kept / set aside", f"{st.get('rows_out')} / {st.get('rejected')}")
    if "checkpoint" not in st:
        return [("detections read from", str(dc.path)), ("format", str(dc.format)), kept]
    mosaic = st.get("mosaic", {})
    return [
        ("detector checkpoint", checkpoint_text(dc.checkpoint, st)),
        ("score threshold", f"{dc.score_threshold:g}"),
        ("counted in the mosaic", ", ".join(dc.mosaic_labels) or "none"),
        ("counted in the raw images", ", ".join(dc.image_labels) or "none"),
        (
            "mosaic tiles / overlap (px)",
            f"{mosaic.get('tile_size', dc.tile_size)} / {mosaic.get('overlap_px', dc.overlap_px)}",
        ),
        kept,
    ]


STAGE = Stage(
    name="detections",
    run=run,
    config=_settings,
    inputs=_inputs,
    outputs={
        "detections.parquet": "every kept detection (pixel box, score, label, image or tile)",
        "detections_rejected.csv": "detections set aside, with the reason",
    },
    methods=Methods("Detection", methods),
)
