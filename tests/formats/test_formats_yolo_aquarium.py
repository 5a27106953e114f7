"""The real-imagery benchmark's data (issue 27): 120 photographs from the Roboflow
"Aquarium Combined" export (CC BY 4.0, tests/data/real/SOURCES.md) read through
``formats/yolo.py``, checked against counts taken from the files themselves."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import yaml
from PIL import Image

from reefcensus.formats.yolo import read_yolo

ROOT = Path(__file__).parents[1] / "data" / "real" / "aquarium"
SPLITS = {"train": "train", "valid": "val", "test": "test"}


def _rows() -> dict[str, list[list[str]]]:
    """Every label row, by split folder, split on whitespace (no reefcensus code)."""
    return {
        folder: [
            line.split()
            for f in sorted((ROOT / folder / "labels").glob("*.txt"))
            for line in f.read_text().splitlines()
            if line.strip()
        ]
        for folder in SPLITS
    }


def test_the_subset_reads_with_the_counts_its_files_hold() -> None:
    names = yaml.safe_load((ROOT / "data.yaml").read_text())["names"]
    res = read_yolo(ROOT / "data.yaml")
    assert res.meta["names"] == names == ["fish", "jellyfish", "shark", "starfish", "stingray"]
    images = {f: len(list((ROOT / f / "images").glob("*.jpg"))) for f in SPLITS}
    assert res.meta["splits"] == {SPLITS[f]: n for f, n in images.items()}
    assert sum(images.values()) == res.meta["images"] == 120
    rows = _rows()
    for folder, split in SPLITS.items():
        # the original export has two boxes of zero size: set aside, not read as boxes
        usable = [r for r in rows[folder] if float(r[3]) > 0 and float(r[4]) > 0]
        got = res.table[res.table["split"] == split]
        assert Counter(got["label"]) == Counter(names[int(r[0])] for r in usable)
    zero = sum(1 for rs in rows.values() for r in rs if float(r[3]) <= 0 or float(r[4]) <= 0)
    assert zero == len(res.rejected) == 2
    assert set(res.rejected["reason"].str.contains("not positive")) == {True}
    assert len(res.table) == sum(len(r) for r in rows.values()) - zero


def test_boxes_are_in_the_pixels_of_each_image() -> None:
    res = read_yolo(ROOT / "data.yaml")
    t = res.table
    for image_file, g in t.groupby("image_file"):
        with Image.open(image_file) as im:
            w, h = im.size
        assert max(w, h) == 512  # resized to 512 px on the long side
        assert (g["image_width"] == w).all() and (g["image_height"] == h).all()
        assert (g["xmin"] >= -0.5).all() and (g["xmax"] <= w - 0.5).all()
        assert (g["ymin"] >= -0.5).all() and (g["ymax"] <= h - 0.5).all()


def test_the_subset_stays_small() -> None:
    total = sum(p.stat().st_size for p in ROOT.rglob("*") if p.is_file())
    assert total < 20 * 2**20
    assert max(p.stat().st_size for p in ROOT.rglob("*.jpg")) < 2 * 2**20


def test_training_samples_from_it_keep_every_box() -> None:
    size = 256
    from reefcensus.detect.data import image_samples

    res = read_yolo(ROOT / "data.yaml")
    files = {k: Path(v["path"]) for k, v in res.meta["image_files"].items()}
    test_keys = sorted(k for k, v in res.meta["image_files"].items() if v["split"] == "test")
    samples = image_samples(res.table, files, res.meta["names"], keys=test_keys, image_size=size)
    assert len(samples) == 32
    assert sum(len(s.boxes) for s in samples) == (res.table["split"] == "test").sum()
    assert {max(s.image.shape[:2]) for s in samples} == {size}
