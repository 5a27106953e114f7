"""The detector on real underwater photographs against bare torchvision (issue 27).

Data: ``tests/data/real/aquarium`` (120 photographs from the Roboflow "Aquarium Combined"
dataset, CC BY 4.0, 5 classes: fish, jellyfish, shark, starfish, stingray; source in
``tests/data/real/SOURCES.md``), read through ``formats/yolo.py``.  Training uses the
``train`` split, scores come from the ``test`` split (pycocotools mAP@0.5, the same
``evaluate_samples`` for every model).  Every image is used at ``SIZE`` px on its long side.

Models, each trained for ``STEPS`` optimiser steps of ``BATCH`` images (AdamW, the
reefcensus recipe: warm-up, clipping, augmentation), all from ImageNet MobileNetV2 weights
(the offline file ``make setup`` installs) except the second:

- ``reefcensus_imagenet``: reefcensus' detector (FPN strides 8/16/32 + pooled, 128 channels).
- ``reefcensus_imagenet_s16``: the same with ``min_stride=16`` (no stride-8 level).
- ``reefcensus_checkpoint``: fine-tuned from the bundled ``demo`` checkpoint, new head
  (``train_detector``, the public path).
- ``torchvision_fpn``: torchvision ``BackboneWithFPN`` on MobileNetV2's stride-16 and -32
  blocks + a pooled level, 256 channels (torchvision's default), torchvision's first three
  anchor levels.

The torchvision models use ``FrozenBatchNorm2d`` (torchvision's default for pretrained
detection backbones) and their own transform with ``min_size = max_size = SIZE`` (so no
resizing).  Step times are measured interleaved: every step the same augmented batch goes
to each model in turn, so the shared machine's load falls on all alike; the table reports
each model's median step time and its ratio to the baselines'.

    PYTHONPATH=src python benchmarks/bench_detector_real.py --out bench-results
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "real" / "aquarium" / "data.yaml"
SIZE = 256
STEPS = 40
BATCH = 4
SEED = 0


def load_splits(size: int = SIZE):
    """``(labels, train samples, test samples)`` from the YOLO dataset, at ``size`` px."""
    from reefcensus.detect.data import image_samples
    from reefcensus.formats.yolo import read_yolo

    res = read_yolo(DATA)
    labels = tuple(res.meta["names"])
    files = {k: Path(v["path"]) for k, v in res.meta["image_files"].items()}
    out = {}
    for split in ("train", "test"):
        keys = sorted(k for k, v in res.meta["image_files"].items() if v["split"] == split)
        out[split] = image_samples(res.table, files, labels, keys=keys, image_size=size)
    return labels, out["train"], out["test"]


def _imagenet_features(norm_layer):
    from torchvision.models import mobilenet_v2

    from reefcensus.detect.model import imagenet_weights_file
    from reefcensus.torch_utils import require_torch

    torch, _ = require_torch("the benchmark")
    net = mobilenet_v2(weights=None, norm_layer=norm_layer)
    path = imagenet_weights_file("mobilenet_v2")
    if path is None:
        raise SystemExit("the ImageNet MobileNetV2 weights are not installed (make setup)")
    net.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    return net.features


def torchvision_fpn(n_classes: int, size: int = SIZE):
    """torchvision's FPN (256 channels) on MobileNetV2's stride-16/32 blocks + a pooled level."""
    from torchvision.models.detection import RetinaNet
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.backbone_utils import BackboneWithFPN
    from torchvision.ops.feature_pyramid_network import LastLevelMaxPool
    from torchvision.ops.misc import FrozenBatchNorm2d

    body = _imagenet_features(FrozenBatchNorm2d)
    backbone = BackboneWithFPN(
        body, {"13": "0", "17": "1"}, [96, 320], 256, extra_blocks=LastLevelMaxPool()
    )
    # torchvision's default RetinaNet anchors (32-512 px, 3 scales), its first three levels
    sizes = tuple((x, int(x * 2 ** (1 / 3)), int(x * 2 ** (2 / 3))) for x in (32, 64, 128))
    anchors = AnchorGenerator(sizes, ((0.5, 1.0, 2.0),) * 3)
    return RetinaNet(
        backbone, num_classes=n_classes, anchor_generator=anchors, min_size=size, max_size=size
    )


def _median_box(samples) -> float:
    sides = [
        np.sqrt((b[:, 2] - b[:, 0] + 1) * (b[:, 3] - b[:, 1] + 1))
        for b in (s.boxes for s in samples)
    ]
    return float(np.median(np.concatenate(sides)))


def paired_runs(labels, train, test, *, steps: int = STEPS, batch: int = BATCH) -> dict:
    """Train the reefcensus and torchvision models side by side on the same batches,
    alternating their steps; their step times and test mAP@0.5."""
    from reefcensus.detect.data import augment
    from reefcensus.detect.model import DetectorSpec
    from reefcensus.detect.predict import Detector
    from reefcensus.detect.train import (
        TrainConfig,
        evaluate_samples,
        optimizer_for,
        prepare_model,
        set_training_mode,
        train_step,
    )
    from reefcensus.torch_utils import seed_everything

    cfg = TrainConfig(batch_size=batch, max_steps=steps, val_fraction=0, patience=None, seed=SEED)
    seed_everything(SEED)
    spec = DetectorSpec(labels=labels, box_size_px=round(_median_box(train), 1))
    runs = {}
    for name, s in (
        ("reefcensus_imagenet", spec),
        ("reefcensus_imagenet_s16", replace(spec, min_stride=16)),
    ):
        model, s, init, _ = prepare_model(spec=s, imagenet=True)
        set_training_mode(model, s, cfg, init)
        runs[name] = {"model": model, "spec": s}
    model = torchvision_fpn(len(labels))
    model.train()
    runs["torchvision_fpn"] = {
        "model": model,
        "spec": replace(spec, extra={"built": "torchvision"}),
    }
    for r in runs.values():
        r["opt"], r["params"] = optimizer_for(r["model"], cfg)
        r["times"], r["losses"] = [], []
    rng = np.random.default_rng(SEED)
    order: list[int] = []
    names = list(runs)
    for step in range(steps):
        if len(order) < batch:
            order += list(rng.permutation(len(train)))
        idx, order = order[:batch], order[batch:]
        samples = [augment(train[i], rng) for i in idx]
        # a different model goes first each step, so no model always follows another
        for name in names[step % len(names) :] + names[: step % len(names)]:
            r = runs[name]
            t0 = time.perf_counter()
            out = train_step(r["model"], r["opt"], r["params"], samples, cfg, step, "cpu")
            r["times"].append(time.perf_counter() - t0)
            r["losses"].append(out["loss"])
    result = {}
    for name, r in runs.items():
        det = Detector(r["model"], r["spec"])
        score = evaluate_samples(det, test)
        times = np.array(r["times"][2:])  # the first steps allocate
        result[name] = {
            "test_map50": round(score["map"], 4),
            "per_class_ap50": {k: round(v, 4) for k, v in score["per_class"].items()},
            "median_step_s": round(float(np.median(times)), 4),
            "mean_step_s": round(float(times.mean()), 4),
            "final_loss": round(float(np.mean(r["losses"][-5:])), 4),
            "trainable_parameters": int(sum(p.numel() for p in r["params"])),
        }
    for ours in ("reefcensus_imagenet", "reefcensus_imagenet_s16"):
        paired = np.array(runs[ours]["times"][2:]) / np.array(runs["torchvision_fpn"]["times"][2:])
        result[ours]["step_time_ratio_vs_torchvision"] = round(float(np.median(paired)), 3)
    result["box_size_px"] = spec.box_size_px
    return result


def checkpoint_run(labels, train, test, *, steps: int = STEPS, batch: int = BATCH) -> dict:
    """Fine-tuning the bundled ``demo`` checkpoint on the new labels (``train_detector``)."""
    from reefcensus.detect.train import TrainConfig, evaluate_samples, train_detector

    cfg = TrainConfig(
        batch_size=batch, max_steps=steps, epochs=10**6, val_fraction=0, patience=None, seed=SEED
    )
    t0 = time.perf_counter()
    res = train_detector(train, checkpoint="demo", labels=labels, config=cfg, show_progress=False)
    wall = time.perf_counter() - t0
    score = evaluate_samples(res.detector, test)
    return {
        "test_map50": round(score["map"], 4),
        "per_class_ap50": {k: round(v, 4) for k, v in score["per_class"].items()},
        "mean_step_s": round(wall / steps, 4),
        "note": "not interleaved (the public train_detector, run after the paired models)",
    }


def bench_detector_real(steps: int = STEPS, size: int = SIZE, batch: int = BATCH) -> dict:
    import torch

    labels, train, test = load_splits(size)
    out = {
        "name": "detector_real",
        "data": "tests/data/real/aquarium (Roboflow Aquarium Combined, CC BY 4.0)",
        "labels": list(labels),
        "train_images": len(train),
        "test_images": len(test),
        "test_boxes": int(sum(len(s.boxes) for s in test)),
        "image_size": size,
        "steps": steps,
        "batch": batch,
        "torch_threads": torch.get_num_threads(),
        "metric": "mAP@0.5 on the test split (pycocotools)",
    }
    t0 = time.perf_counter()
    out["models"] = paired_runs(labels, train, test, steps=steps, batch=batch)
    out["models"]["reefcensus_checkpoint"] = checkpoint_run(
        labels, train, test, steps=steps, batch=batch
    )
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-results")
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--size", type=int, default=SIZE)
    ap.add_argument("--batch", type=int, default=BATCH)
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default: torch's; 1 on a busy machine)",
    )
    args = ap.parse_args(argv)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    res = bench_detector_real(args.steps, args.size, args.batch)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "detector_real.json").write_text(json.dumps(res, indent=2) + "\n")
    json.dump(res, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
