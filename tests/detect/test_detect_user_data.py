"""The detector on a user's own species and imagery (issue 27): new classes on a bundled
checkpoint, splits, negatives only when asked, image sizes, rows set aside."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")

from typer.testing import CliRunner  # noqa: E402

from reefcensus.cli import app  # noqa: E402
from reefcensus.detect.data import (  # noqa: E402
    read_splits,
    resize_long_side,
    scale_boxes,
    training_samples,
)
from reefcensus.detect.model import load_checkpoint  # noqa: E402
from reefcensus.errors import InputError  # noqa: E402

runner = CliRunner()


def _dataset(folder, *, n=3, width=64, height=48, labels=("crab",), seed=0):
    """Discs on noise in ``n`` PNGs (+ one image with nothing annotated), and their boxes
    as a plain box CSV; the boxes are known exactly."""
    rng = np.random.default_rng(seed)
    (folder / "images").mkdir(parents=True)
    yy, xx = np.mgrid[0:height, 0:width]
    rows = []
    for k in range(n):
        img = rng.normal(170, 15, (height, width, 3)).clip(0, 255)
        for j, lab in enumerate(labels):
            r = 6.0
            cx, cy = rng.uniform(r + 2, width - r - 2), rng.uniform(r + 2, height - r - 2)
            img[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = [40 + 100 * j, 30, 50]
            box = dict(xmin=cx - r, ymin=cy - r, xmax=cx + r, ymax=cy + r)
            rows.append(dict(image_id=f"im{k}", u=cx, v=cy, label=lab, **box))
        cv2.imwrite(str(folder / "images" / f"im{k}.png"), img.astype(np.uint8))
    cv2.imwrite(str(folder / "images" / "blank.png"), np.full((height, width, 3), 170, np.uint8))
    pd.DataFrame(rows).to_csv(folder / "boxes.csv", index=False)
    return folder / "images", folder / "boxes.csv", pd.DataFrame(rows)


def test_finetuning_the_demo_on_a_new_label_replaces_the_head_and_trains_on_boxes(tmp_path):
    images, boxes, _ = _dataset(tmp_path, labels=("crab",))
    out = tmp_path / "crab.pt"
    r = runner.invoke(
        app,
        [
            "detect", "finetune", "demo", "--images", str(images), "--annotations", str(boxes),
            "--max-steps", "2", "--batch-size", "1", "-o", str(out), "--json",
        ],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "new classification head for crab" in r.stderr
    s = json.loads(r.stdout)
    assert s["labels"] == ["crab"] and s["steps"] == 2
    assert s["boxes_seen"] == 2  # two steps of one image with one disc
    assert s["data"]["images"]["unannotated_left_out"] == 1  # blank.png: no negative
    model, spec, meta = load_checkpoint(out, device="cpu")
    demo, demo_spec, _ = load_checkpoint("demo", device="cpu")
    assert spec.labels == ("crab",) and demo_spec.labels == ("lobster", "urchin")
    assert meta["train_config"]["head_replaced"] == {"from": ["lobster", "urchin"], "to": ["crab"]}
    a, b = model.state_dict(), demo.state_dict()
    # one class now: the logits have A x 1 outputs instead of A x 2
    assert (
        a["head.classification_head.cls_logits.weight"].shape[0] * 2
        == (b["head.classification_head.cls_logits.weight"].shape[0])
    )
    # the frozen stem is the demo's own, untouched; the box head started from the demo's
    stem = [k for k in a if k.startswith("backbone.body.0.")]
    assert stem and all(torch.equal(a[k], b[k]) for k in stem)
    assert a["head.regression_head.bbox_reg.weight"].shape == (
        b["head.regression_head.bbox_reg.weight"].shape
    )


def test_labels_the_model_will_not_learn_are_an_error_or_set_aside(tmp_path):
    images, boxes, _ = _dataset(tmp_path, labels=("crab", "star"))
    with pytest.raises(InputError, match=r"will not learn: star \(3\)"):
        training_samples(labels=["crab"], images=images, annotations=boxes)
    samples, summary = training_samples(
        labels=["crab"], images=images, annotations=boxes, ignore_labels=True
    )
    assert summary["ignored_labels"] == {"star": 3}
    assert summary["boxes"] == 3 and all(len(s.boxes) == 1 for s in samples)
    r = runner.invoke(
        app,
        [
            "detect", "finetune", "demo", "--images", str(images), "--annotations", str(boxes),
            "--labels", "crab", "-o", str(tmp_path / "x.pt"),
        ],
    )  # fmt: skip
    assert r.exit_code == 2 and "star" in r.output and "--ignore-labels" in r.output


def test_splits_keep_test_images_out_and_negatives_come_only_when_asked(tmp_path):
    images, boxes, _ = _dataset(tmp_path, n=4)
    split = tmp_path / "split.csv"
    split.write_text(
        "image,split\nim0.png,train\nim1.png,train\nim2.png,val\nim3.png,test\nblank.png,train\n"
    )
    assert read_splits(split)["im3"] == "test"
    samples, summary = training_samples(images=images, annotations=boxes, splits=split)
    assert sorted((s.key, s.meta["split"]) for s in samples) == [
        ("im0", "train"),
        ("im1", "train"),
        ("im2", "val"),
    ]
    assert summary["images"]["test_left_out"] == 1 and summary["negatives"] == 0
    samples, summary = training_samples(
        images=images, annotations=boxes, splits=split, include_empty=True
    )
    assert {s.key for s in samples} == {"im0", "im1", "im2", "blank"}
    assert summary["negatives"] == 1 and "im3" not in {s.key for s in samples}
    split.write_text("image,split\nim0.png,training\n")
    with pytest.raises(InputError, match="line 2"):
        read_splits(split)


def test_resizing_to_a_long_side_scales_boxes_and_back():
    img = np.zeros((300, 400, 3), np.uint8)
    img[100:150, 200:260] = 255  # pixels 200..259 x 100..149: box (200, 100, 259, 149)
    small, scale = resize_long_side(img, 100)
    assert small.shape == (75, 100, 3) and scale == (0.25, 0.25)
    b = scale_boxes(np.array([[200.0, 100.0, 259.0, 149.0]]), scale)
    # corner-origin edges 200 .. 260 become 50 .. 65: pixels 50 .. 64
    np.testing.assert_allclose(b, [[49.625, 24.625, 64.375, 36.875]])
    ys, xs = np.nonzero(small[..., 0] > 127)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (50, 64, 25, 37)
    np.testing.assert_allclose(scale_boxes(b, (4.0, 4.0)), [[200.0, 100.0, 259.0, 149.0]])


def test_image_size_trains_on_resized_images_and_predicts_in_the_originals_pixels(tmp_path):
    from reefcensus.detect.predict import predict_images

    images, boxes, truth = _dataset(tmp_path, n=2, width=128, height=96)
    samples, _ = training_samples(images=images, annotations=boxes, image_size=64)
    assert all(s.image.shape == (48, 64, 3) for s in samples)
    got = np.concatenate([s.boxes for s in samples])
    want = truth.sort_values("image_id")[["xmin", "ymin", "xmax", "ymax"]].to_numpy()
    np.testing.assert_allclose(got, (want + 0.5) * 0.5 - 0.5)
    # predicting at a long side of 64 px gives boxes in the 128 px image: the same as
    # predicting on the image resized by hand and scaling its boxes by 2
    full = predict_images("demo", images, image_size=64, score_threshold=0.0, show_progress=False)
    from reefcensus.detect.data import read_rgb
    from reefcensus.detect.predict import Detector, predict_arrays

    det = Detector.load("demo", device="cpu")
    small, _ = resize_long_side(read_rgb(images / "im0.png"), 64)
    (r,) = predict_arrays(det, [small], score_threshold=0.0)
    mine = full[full["image_id"] == "im0"][["xmin", "ymin", "xmax", "ymax"]].to_numpy()
    assert len(mine) == len(r["boxes"]) > 0
    np.testing.assert_allclose(mine, scale_boxes(r["boxes"], (2.0, 2.0)), atol=1e-4)


def test_evaluate_reads_a_plain_detections_csv(tmp_path):
    det, truth = tmp_path / "det.csv", tmp_path / "truth.csv"
    det.write_text(
        "image_id,label,score,xmin,ymin,xmax,ymax\n"
        "im0,crab,0.9,10,10,20,20\n"  # matches the first true box
        "im0,crab,0.4,40,40,50,52\n"  # a false alarm
    )
    truth.write_text("image_id,label,xmin,ymin,xmax,ymax\nim0,crab,10,10,20,20\nim1,crab,3,3,9,9\n")
    r = runner.invoke(app, ["detect", "evaluate", str(det), "--truth", str(truth), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    # recall 1/2 at precision 1, then no more: COCO's 101-point AP is 51/101
    assert s["n_truth"] == 2 and s["n_detections"] == 2 and s["recall"] == 0.5
    assert s["map50"] == pytest.approx(51 / 101)


def test_coco_boxes_past_the_edge_are_clipped_and_a_bad_row_does_not_stop_training(tmp_path):
    images, _, _ = _dataset(tmp_path, n=2)
    anns = [
        {"id": 1, "image_id": 1, "category_id": 1, "bbox": [50.0, 30.0, 30.0, 30.0]},  # past edge
        {"id": 2, "image_id": 2, "category_id": 1, "bbox": [5.0, 5.0, "x", 5.0]},  # bad
        {"id": 3, "image_id": 2, "category_id": 1, "bbox": [5.0, 5.0, 10.0, 10.0]},
    ]
    doc = {
        "images": [
            {"id": 1, "file_name": "im0.png", "width": 64, "height": 48},
            {"id": 2, "file_name": "im1.png", "width": 64, "height": 48},
        ],
        "annotations": anns,
        "categories": [{"id": 1, "name": "crab"}],
    }
    coco = tmp_path / "coco.json"
    coco.write_text(json.dumps(doc))
    samples, summary = training_samples(images=images, annotations=coco)
    assert summary["rejected"]["field"].tolist() == ["annotations[1].bbox"]
    assert summary["clipped_boxes"] == 1 and summary["boxes"] == 2
    im0 = next(s for s in samples if s.key == "im0")
    np.testing.assert_allclose(im0.boxes, [[49.5, 29.5, 63.5, 47.5]])  # to the last pixel
    r = runner.invoke(
        app,
        [
            "detect", "finetune", "demo", "--images", str(images), "--annotations", str(coco),
            "--labels", "crab", "--max-steps", "1", "--batch-size", "1",
            "-o", str(tmp_path / "c.pt"),
        ],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "1 annotation rows set aside" in r.stderr and "1 boxes clipped" in r.stderr
    rejected = pd.read_csv(tmp_path / "c_rejected.csv")
    assert rejected["field"].tolist() == ["annotations[1].bbox"]
