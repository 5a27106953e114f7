"""Squidle+ annotation exports: a real flat export of an annotation set (artificial objects
on the seafloor, 22 points on 13 AUV images) read with its own column names, checked against
its rows read with the csv module and one point worked by hand; the dotted names with ``_``
for ``.``."""

from __future__ import annotations

import csv
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from reefcensus.formats import read_annotations
from reefcensus.formats.squidle import read_squidle_csv

EXPORT = (
    Path(__file__).parents[1]
    / "data"
    / "real"
    / "squidle_scivision_annotations_artificial_objects.csv"
)


def _rows() -> list[dict[str, str]]:
    with EXPORT.open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_flat_export_is_found_and_read_whole():
    """Before, this export was "not a file reefcensus recognises": its columns are
    ``class_name, x, y, media_key, pose_lat, ...``, not ``label.name, point.x, ...``."""
    rows = _rows()
    r = read_annotations(EXPORT)
    assert r.format == "squidle" and len(r.rejected) == 0 and r.meta["normalised"]
    assert len(r.table) == len(rows) == 22
    assert Counter(r.table["label"]) == Counter(row["class_name"] for row in rows)
    # every media key ends with a space in the file; the image names do not
    assert all(row["media_key"].endswith(" ") for row in rows)
    assert r.table["image_file"].tolist() == [row["media_key"].strip() for row in rows]
    assert r.table["image_id"].nunique() == 13
    np.testing.assert_allclose(r.table["u_norm"], [float(row["x"]) for row in rows])
    np.testing.assert_allclose(r.table["latitude"], [float(row["pose_lat"]) for row in rows])
    np.testing.assert_allclose(r.table["depth"], [float(row["pose_dep"]) for row in rows])
    assert r.table["annotation_id"].tolist() == [row["point_id"] for row in rows]


def test_one_point_and_its_polygon_by_hand():
    """Row 0: "abandoned research equipment" at x = 0.442355269668481, y = 0.970933828076685
    of sxA180804_image0001582_FC.png; its polygon's offsets run from -0.06877783275606142 to
    0.0712518555170707 in x and -0.08163265306122434 to 0.0278293135435994 in y.  Offsets,
    not coordinates: some are negative.  In a 1000 x 800 px image the box is x 373.58 ..
    513.61, y 711.44 .. 799.01 (less half a pixel: reefcensus pixels are centred)."""
    r = read_squidle_csv(EXPORT, image_size=(1000, 800))
    first = r.table.iloc[0]
    assert (first["label"], first["image_file"]) == (
        "abandoned research equipment",
        "sxA180804_image0001582_FC.png",
    )
    x, y = 0.442355269668481, 0.970933828076685
    assert (first["u"], first["v"]) == pytest.approx((x * 1000 - 0.5, y * 800 - 0.5))
    box = [
        (x - 0.06877783275606142) * 1000,
        (y - 0.08163265306122434) * 800,
        (x + 0.0712518555170707) * 1000,
        (y + 0.0278293135435994) * 800,
    ]
    assert box == pytest.approx([373.5774, 711.4409, 513.6071, 799.0105], abs=1e-4)
    got = [first[c] + 0.5 for c in ("xmin", "ymin", "xmax", "ymax")]
    assert got == pytest.approx(box, abs=1e-9)
    assert not first["clipped"]


def test_polygons_are_boxes_and_points_stay_points():
    rows = _rows()
    with_polygon = ["polygon" in json.loads(row["point_data"]) for row in rows]
    r = read_squidle_csv(EXPORT, image_size=(1000, 800))
    assert r.meta["polygons"] == sum(with_polygon) == 20
    has_box = (r.table["xmax"] > r.table["xmin"]).to_list()
    assert has_box == with_polygon
    points = r.table[~np.array(with_polygon)]
    assert (points["xmin"] == points["u"]).all() and (points["ymax"] == points["v"]).all()
    # every box holds its own point
    boxes = r.table[np.array(with_polygon)]
    assert ((boxes["xmin"] <= boxes["u"]) & (boxes["u"] <= boxes["xmax"])).all()


def test_the_dotted_names_written_with_underscores(tmp_path):
    path = tmp_path / "sq.csv"
    path.write_text(
        "label_name,point_x,point_y,point_media_key,point_pose_lat,point_pose_lon,point_id\n"
        "Ecklonia radiata,0.25,0.5,PR_1.jpg,-43.1,148.0,7\n"
    )
    r = read_annotations(path)
    assert r.format == "squidle"
    row = r.table.iloc[0]
    assert (row["label"], row["image_file"], row["u_norm"], row["latitude"]) == (
        "Ecklonia radiata",
        "PR_1.jpg",
        0.25,
        -43.1,
    )
