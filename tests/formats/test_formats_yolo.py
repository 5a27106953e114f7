"""The YOLO / Roboflow dataset reader and writer (issue 27), on a dataset written here with
its boxes known in pixels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from reefcensus.errors import InputError
from reefcensus.formats import read_annotations, resolve
from reefcensus.formats.yolo import label_path, read_yolo, write_yolo


def _image(path: Path, width: int, height: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (width, height), (90, 120, 150)).save(path)


def roboflow(root: Path, *, names="['fish', 'star', 'ray']") -> Path:
    """A Roboflow export: data.yaml with ../<split>/images, 200 x 100 px images."""
    for split, stems in {"train": ["a", "b", "c"], "valid": ["v"], "test": ["t"]}.items():
        for s in stems:
            _image(root / split / "images" / f"{s}.jpg", 200, 100)
    (root / "train" / "labels").mkdir(parents=True)
    (root / "valid" / "labels").mkdir(parents=True)
    (root / "test" / "labels").mkdir(parents=True)
    (root / "train" / "labels" / "a.txt").write_text(
        "0 0.5 0.5 0.2 0.4\n"  # 40 x 40 px box centred at (100, 50): corners 80..120, 30..70
        "2 0.95 0.1 0.2 0.4\n"  # 170..210, -10..30: clipped to 170..200, 0..30
        "9 0.5 0.5 0.1 0.1\n"  # class 9: not in names
        "1 0.5 abc 0.1 0.1\n"  # not a number
        "1 0.5 0.5 0 0.1\n"  # zero width
        "\n"
        "1 0.1 0.2 0.3 0.2 0.2 0.4\n"  # polygon (0.1, 0.2) (0.3, 0.2) (0.2, 0.4): 20..60, 20..40
    )
    (root / "train" / "labels" / "b.txt").write_text("")  # annotated: nothing there
    # c has no label file at all
    (root / "valid" / "labels" / "v.txt").write_text("1 0.25 0.5 0.1 0.2\n")
    (root / "test" / "labels" / "t.txt").write_text("0 0.5 0.5 0.5 0.5\n")
    (root / "data.yaml").write_text(
        "train: ../train/images\nval: ../valid/images\ntest: ../test/images\n\n"
        f"nc: 3\nnames: {names}\n"
    )
    return root / "data.yaml"


def test_a_roboflow_export_reads_to_pixel_boxes_with_bad_rows_set_aside(tmp_path):
    path = roboflow(tmp_path)
    assert resolve(path, "annotations").name == "yolo"
    result = read_annotations(path)
    t = result.table
    assert result.format == "yolo" and result.meta["names"] == ["fish", "star", "ray"]
    assert result.meta["splits"] == {"train": 3, "val": 1, "test": 1}
    a = t[t["image_id"] == "a"].sort_values("line")
    assert a["label"].tolist() == ["fish", "ray", "star"]
    # reefcensus pixels: corner-origin coordinates - 0.5
    np.testing.assert_allclose(
        a[["xmin", "ymin", "xmax", "ymax"]].to_numpy(),
        np.array([[80, 30, 120, 70], [170, 0, 200, 30], [20, 20, 60, 40]]) - 0.5,
        atol=1e-9,
    )
    assert a["clipped"].tolist() == [False, True, False] and result.meta["clipped"] == 1
    assert (t["image_width"] == 200).all() and (t["image_height"] == 100).all()
    rej = result.rejected.sort_values("line")
    assert rej["line"].tolist() == [3, 4, 5]
    assert rej["field"].tolist() == ["class", "values", "bbox"]
    assert "class id 9 is not in names" in rej["reason"].iloc[0]
    assert rej["file"].iloc[0].endswith("train/labels/a.txt")
    assert dict(zip(t["image_id"], t["split"], strict=True))["v"] == "val"
    files = result.meta["image_files"]
    assert sorted(files) == ["a", "b", "c", "t", "v"] and files["c"]["boxes"] == 0


def test_names_as_a_mapping_and_bad_data_yaml(tmp_path):
    path = roboflow(tmp_path / "d", names="{0: fish, 1: star, 2: ray}")
    assert set(read_yolo(path).table["label"]) == {"fish", "star", "ray"}
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: nowhere/images\nnames: [fish]\n")
    with pytest.raises(InputError, match="train images not found"):
        read_yolo(bad)
    bad.write_text("train: x\nnc: 2\nnames: [fish]\n")
    with pytest.raises(InputError, match="nc is 2 but 1 names"):
        read_yolo(bad)
    bad.write_text("train: [x\nnames: [fish]\n")
    with pytest.raises(InputError, match="not valid YAML"):
        read_yolo(bad)


def test_label_files_sit_beside_the_images_folder():
    assert label_path(Path("/d/train/images/x.rf.1.jpg")) == Path("/d/train/labels/x.rf.1.txt")
    assert label_path(Path("/d/images/train/x.png")) == Path("/d/labels/train/x.txt")


def test_written_datasets_read_back_to_the_same_boxes(tmp_path):
    original = read_yolo(roboflow(tmp_path / "in")).table
    out = tmp_path / "out"
    data = write_yolo(original, out, names=["fish", "star", "ray"])
    for split, stems in {"train": ["a"], "val": ["v"], "test": ["t"]}.items():
        for s in stems:
            _image(out / split / "images" / f"{s}.jpg", 200, 100)
    again = read_yolo(data).table
    cols = ["xmin", "ymin", "xmax", "ymax"]
    a = original.sort_values(["image_id", *cols]).reset_index(drop=True)
    b = again.sort_values(["image_id", *cols]).reset_index(drop=True)
    assert a["label"].tolist() == b["label"].tolist()
    assert a["split"].tolist() == b["split"].tolist()
    np.testing.assert_allclose(a[cols].to_numpy(), b[cols].to_numpy(), atol=1e-3)


def test_training_from_a_data_yaml_honours_its_splits(tmp_path):
    pytest.importorskip("cv2")
    from reefcensus.detect.data import split_by_meta, training_samples

    path = roboflow(tmp_path)
    samples, summary = training_samples(annotations=path)  # the images come from data.yaml
    assert summary["rejected"]["line"].tolist() == [3, 4, 5]
    assert summary["clipped_boxes"] == 1
    assert sorted(s.key for s in samples) == ["a", "v"]  # t is test; b, c hold no boxes
    assert summary["images"]["test_left_out"] == 1
    train, val = split_by_meta(samples)
    assert [s.key for s in train] == ["a"] and [s.key for s in val] == ["v"]
    samples, summary = training_samples(annotations=path, include_empty=True)
    assert sorted(s.key for s in samples) == ["a", "b", "c", "v"]
    assert summary["negatives"] == 2


def test_evaluate_scores_one_split_of_a_dataset(tmp_path):
    import json

    from typer.testing import CliRunner

    from reefcensus.cli import app

    path = roboflow(tmp_path)
    det = tmp_path / "det.csv"
    # the test image's one fish (corners 50..150 x 25..75 of 200 x 100 px), found exactly
    det.write_text(
        "image_id,label,score,xmin,ymin,xmax,ymax\nt,fish,0.9,49.5,24.5,149.5,74.5\n"
        "t,fish,0.3,170,5,190,20\n"  # a false alarm, scored below the true fish
        "a,star,0.8,0,0,5,5\n"  # a train image: not scored with --split test
    )
    runner = CliRunner()
    args = ["detect", "evaluate", str(det), "--truth", str(path), "--json"]
    r = runner.invoke(app, [*args, "--split", "test"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["split"] == "test" and s["n_truth"] == 1 and s["map50"] == pytest.approx(1.0)
    r = runner.invoke(app, args)  # every split: the train and val boxes were never found
    assert json.loads(r.stdout)["n_truth"] == 5 and json.loads(r.stdout)["map50"] < 0.5
