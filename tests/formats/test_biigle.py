"""BIIGLE CSV reports: a real image annotation report (biigler's example report, 1,127
annotations of 65 deep-sea images) checked against its own rows read with the csv module and
one annotation worked by hand, shapes that pass the image edge clipped and kept, and a video
annotation report refused with that reason."""

from __future__ import annotations

import csv
import json
from collections import Counter
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reefcensus.cli import app
from reefcensus.errors import InputError
from reefcensus.formats import read_annotations

REPORT = Path(__file__).parents[1] / "data" / "real" / "biigler_ex_annotation_report.csv"


def _rows() -> list[dict[str, str]]:
    with REPORT.open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_real_report_keeps_every_annotation_with_its_label():
    rows = _rows()
    r = read_annotations(REPORT)
    assert r.format == "biigle" and len(r.rejected) == 0
    assert len(r.table) == len(rows) == 1127
    assert Counter(r.table["label"]) == Counter(row["label_name"] for row in rows)
    assert Counter(r.table["shape"]) == {
        "Circle": 1005,
        "Rectangle": 114,
        "Polygon": 7,
        "Ellipse": 1,
    }
    assert r.meta["images"] == len({row["filename"] for row in rows}) == 65
    assert r.table["annotation_id"].astype(str).tolist() == [row["annotation_id"] for row in rows]


def test_one_circle_by_hand():
    """Line 2: an Echinoderm, Circle [1713.34, 953.49, 21.58] (x, y, r in BIIGLE's pixels,
    origin at the top-left corner): box x 1691.76 .. 1734.92, y 931.91 .. 975.07, half a
    pixel less in reefcensus's pixel-centre convention."""
    first = read_annotations(REPORT).table.iloc[0]
    assert (first["label"], first["shape"], first["image_file"]) == (
        "Echinoderms",
        "Circle",
        "1995_05_07_18_03_21.jpg",
    )
    assert [first[c] for c in ("xmin", "ymin", "xmax", "ymax")] == pytest.approx(
        [1691.26, 931.41, 1734.42, 974.57], abs=1e-9
    )
    assert (first["u"], first["v"]) == pytest.approx((1712.84, 952.99), abs=1e-9)
    assert (first["image_width"], first["image_height"]) == (2048, 1536)  # its attributes


def test_shapes_past_the_image_edge_are_clipped_and_kept():
    """BIIGLE lets a circle pass the image edge (an animal half in view).  Before, 25 of these
    1,127 annotations were rejected as "starts left of or above the image": animals lost from
    the counts.  Each shape whose box passes the edge of its image (the width and height in
    its own attributes) is counted here from the file, and each is clipped, its point kept."""
    passing = 0
    for row in _rows():
        pts = json.loads(row["points"])
        size = json.loads(row["attributes"])
        w, h = size["width"], size["height"]
        if row["shape_name"] == "Circle":
            x, y, radius = pts
            box = (x - radius, y - radius, x + radius, y + radius)
        else:
            box = (min(pts[0::2]), min(pts[1::2]), max(pts[0::2]), max(pts[1::2]))
        passing += box[0] < 0 or box[1] < 0 or box[2] > w or box[3] > h
    r = read_annotations(REPORT)
    assert passing == r.meta["clipped"] == int(r.table["clipped"].sum()) == 39
    clipped = r.table[r.table["clipped"]]
    assert (clipped["xmin"] >= -0.5).all() and (clipped["ymin"] >= -0.5).all()
    assert (clipped["xmax"] <= clipped["image_width"] - 0.5).all()
    assert (clipped["ymax"] <= clipped["image_height"] - 0.5).all()
    # line 31: a sea star, Circle [28.7, 503.7, 62.4]: its box starts at x = -33.7, clipped
    # to the image's left edge; the animal stays at the circle's centre
    star = r.table.set_index("annotation_id").loc["19145"]
    assert star["label"] == "Sea stars" and star["clipped"]
    assert (star["xmin"], star["xmax"]) == pytest.approx((-0.5, 90.6))
    assert (star["u"], star["v"]) == pytest.approx((28.2, 503.2))


def test_a_point_outside_its_image_is_still_rejected(tmp_path):
    head = REPORT.read_text().splitlines()[0]
    attrs = '"{""width"":100,""height"":80}"'
    rows = [
        f'1,2,fish,fish,3,A,B,4,a.jpg,0,0,4,Circle,"[95,40,10]",{attrs},5',  # passes the edge
        f'1,2,fish,fish,3,A,B,4,a.jpg,0,0,1,Point,"[120,40]",{attrs},6',  # outside the image
    ]
    path = tmp_path / "report.csv"
    path.write_text("\n".join([head, *rows]) + "\n")
    r = read_annotations(path)
    assert r.table["annotation_id"].tolist() == ["5"] and r.table["clipped"].tolist() == [True]
    (reason,) = r.rejected["reason"]
    assert r.rejected["line"].tolist() == [3] and "outside the image width 100 px" in reason


def test_a_video_annotation_report_is_refused_with_that_reason(tmp_path):
    """A BIIGLE video report (its documented header: shapes per key frame, ``frames`` in
    seconds) is one clear error, not "missing column filename"."""
    path = tmp_path / "video_report.csv"
    path.write_text(
        "video_annotation_label_id,label_id,label_name,label_hierarchy,user_id,firstname,"
        "lastname,video_id,video_filename,shape_id,shape_name,points,frames,annotation_id,"
        "created_at,attributes\n"
        '1,2,fish,fish,3,A,B,4,dive.mp4,5,Rectangle,"[[1,2,3,2,3,4,1,4]]",[6.5],7,'
        '"2023-06-05 16:21:15","{}"\n'
    )
    with pytest.raises(InputError, match="a BIIGLE video annotation report"):
        read_annotations(path)
    result = CliRunner().invoke(app, ["inspect", str(path)])
    assert result.exit_code == 2
    (line,) = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert line.startswith("error: ") and "does not read video annotation tracks" in line
