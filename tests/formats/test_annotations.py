import json

import numpy as np
import pytest

from reefcensus.errors import InputError
from reefcensus.formats.coco import write_coco
from reefcensus.formats.detections import read_annotations
from reefcensus.formats.viame import write_viame_csv


def coco_doc():
    return {
        "images": [{"id": 7, "file_name": "dive1/img_0001.jpg", "width": 640, "height": 480}],
        "annotations": [
            {"id": 1, "image_id": 7, "category_id": 2, "bbox": [10, 20, 30, 40]},
            {"id": 2, "image_id": 7, "category_id": 3, "bbox": [0, 0, 5, 5], "score": 0.4},
            {"id": 3, "image_id": 99, "category_id": 2, "bbox": [0, 0, 5, 5]},
            {"id": 4, "image_id": 7, "category_id": 2, "bbox": [0, 0, -5, 5]},
        ],
        "categories": [{"id": 2, "name": "urchin"}, {"id": 3, "name": "lobster"}],
    }


def test_coco_boxes_shift_to_pixel_centre_origin(write):
    r = read_annotations(write("ann.json", json.dumps(coco_doc())))
    assert r.format == "coco"
    first = r.table.iloc[0]
    # COCO [x, y, w, h] measure from the image corner; reefcensus from the first pixel centre
    assert (first.xmin, first.ymin, first.xmax, first.ymax) == (9.5, 19.5, 39.5, 59.5)
    assert (first.u, first.v) == (24.5, 39.5)
    assert first.label == "urchin" and first.image_id == "img_0001"
    assert r.table["score"].tolist() == [1.0, 0.4]
    assert sorted(r.rejected["field"]) == ["annotations[2].image_id", "annotations[3].bbox"]


def test_coco_round_trip(write, tmp_path):
    r = read_annotations(write("ann.json", json.dumps(coco_doc())))
    out = write_coco(r.table, tmp_path / "out.json")
    again = read_annotations(out)
    cols = ["image_id", "label", "score", "xmin", "ymin", "xmax", "ymax", "u", "v"]
    assert again.table[cols].equals(r.table[cols])


VIAME = (
    "# 1: Detection or Track-id,2: Video or Image Identifier,3: Unique Frame Identifier,"
    "4-7: Img-bbox(TL_x,TL_y,BR_x,BR_y),8: Detection or Length Confidence,"
    "9: Target Length (0 or -1 if invalid),10-11+: Repeated Species,Confidence Pairs\n"
    """# metadata,fps: 1
0,img_0001.png,0,100,120,150,160,0.9,-1,lobster,0.9,urchin,0.05
0,img_0002.png,1,104,121,154,161,0.8,-1,lobster,0.8,(kp) head 120 130
1,img_0002.png,1,300,10,320,30,0.7,-1,urchin,0.3,lobster,0.6
2,img_0003.png,2,300,10
"""
)


def test_viame_label_is_most_confident_species(write):
    r = read_annotations(write("tracks.csv", VIAME))
    assert r.format == "viame"
    assert r.table["label"].tolist() == ["lobster", "lobster", "lobster"]
    assert r.table["track_id"].tolist() == [0, 0, 1]
    assert r.table["xmin"].tolist() == [99.5, 103.5, 299.5]
    assert r.rejected["line"].tolist() == [6]


def test_viame_writer_puts_individual_in_track_column(write, tmp_path):
    r = read_annotations(write("tracks.csv", VIAME))
    table = r.table.assign(individual_id=[5, 5, 9])
    again = read_annotations(write_viame_csv(table, tmp_path / "out.csv"))
    assert again.table["track_id"].tolist() == [5, 5, 9]
    np.testing.assert_allclose(
        again.table[["xmin", "ymin", "xmax", "ymax"]], r.table[["xmin", "ymin", "xmax", "ymax"]]
    )


BIIGLE = (
    "annotation_label_id,label_id,label_name,label_hierarchy,user_id,firstname,lastname,"
    "image_id,filename,shape_id,shape_name,points,attributes,annotation_id,created_at\n"
    '1,10,Urchin,Echinoid > Urchin,3,A,B,55,img_01.jpg,1,Point,"[100,200]",{},900,2024-01-01\n'
    '2,10,Urchin,Echinoid > Urchin,3,A,B,55,img_01.jpg,4,Circle,"[50,60,10]",{},901,2024-01-01\n'
    '3,11,Lobster,Lobster,3,A,B,56,img_02.jpg,5,Rectangle,"[10,10,30,10,30,20,10,20]",{},902,x\n'
    '4,11,Lobster,Lobster,3,A,B,56,img_02.jpg,5,Rectangle,"[10,10,30",{},903,x\n'
    '5,11,Lobster,Lobster,3,A,B,56,img_02.jpg,7,WholeFrame,"[]",{},904,x\n'
)


def test_biigle_shapes(write):
    r = read_annotations(write("biigle.csv", BIIGLE))
    assert r.format == "biigle"
    t = r.table
    assert (t.u[0], t.v[0]) == (99.5, 199.5)
    assert (t.xmin[1], t.ymin[1], t.xmax[1], t.ymax[1]) == (39.5, 49.5, 59.5, 69.5)
    assert (t.xmin[2], t.ymin[2], t.xmax[2], t.ymax[2]) == (9.5, 9.5, 29.5, 19.5)
    assert r.rejected.set_index("line")["field"].to_dict() == {5: "points", 6: "shape_name"}


SQUIDLE = (
    "label.name,point.x,point.y,point.media.key,point.pose.timestamp,point.pose.lat,"
    "point.pose.lon,point.pose.dep,point.id\n"
    "Centrostephanus,0.5,0.25,PR_001.jpg,2024-02-01T03:00:00Z,-33.8,151.3,12.5,1\n"
    ",0.1,0.1,PR_001.jpg,2024-02-01T03:00:00Z,-33.8,151.3,12.5,2\n"
    "Centrostephanus,1.2,0.1,PR_002.jpg,2024-02-01T03:00:01Z,-33.8,151.3,12.5,3\n"
)


def test_squidle_normalised_points_to_pixels(write):
    r = read_annotations(write("squidle.csv", SQUIDLE), image_size=(1000, 800))
    (row,) = r.table.to_dict("records")
    assert (row["u"], row["v"]) == (499.5, 199.5)
    assert row["timestamp"] == 1706756400.0
    assert row["image_id"] == "PR_001"
    reasons = r.rejected["reason"].tolist()
    assert "not annotated" in reasons[0] and "outside 0..1" in reasons[1]


def test_squidle_without_size_keeps_normalised(write):
    r = read_annotations(write("squidle.csv", SQUIDLE))
    assert r.meta["normalised"]
    assert np.isnan(r.table["u"][0]) and r.table["u_norm"][0] == 0.5


def test_point_csv_with_box_size(write):
    r = read_annotations(
        write("points.csv", "image_id,u,v,label\nmosaic,100,50,urchin\nmosaic,3,4,\n"),
        box_size_px=20,
    )
    assert r.format == "points"
    (row,) = r.table.to_dict("records")
    assert (row["xmin"], row["ymin"], row["xmax"], row["ymax"]) == (90, 40, 110, 60)
    assert r.rejected["reason"].tolist() == ["missing label"]


@pytest.mark.parametrize("fmt", ["coco", "viame", "biigle", "squidle", "points"])
def test_every_reader_yields_the_detection_columns(fmt, write):
    from reefcensus.formats.detections import DETECTION_COLUMNS

    files = {
        "coco": ("a.json", json.dumps(coco_doc())),
        "viame": ("a.csv", VIAME),
        "biigle": ("a.csv", BIIGLE),
        "squidle": ("a.csv", SQUIDLE),
        "points": ("a.csv", "image_id,u,v,label\nm,1,2,x\n"),
    }
    r = read_annotations(write(*files[fmt]), fmt)
    assert list(r.table.columns[: len(DETECTION_COLUMNS)]) == DETECTION_COLUMNS
    assert r.table["detection_id"].is_unique


def test_a_parquet_detections_table_reads_back_with_bad_rows_rejected(write, tmp_path):
    """`detect predict -o x.parquet` and a run's detections.parquet are accepted wherever
    detections are (`run --detections`, `localise`), checked row by row like every reader."""
    r = read_annotations(write("a.json", json.dumps(coco_doc())))
    table = r.table.assign(track="t")
    table.loc[1, "score"] = 1.7  # not a probability
    table.to_parquet(tmp_path / "det.parquet")
    back = read_annotations(tmp_path / "det.parquet")
    assert back.format == "parquet"
    assert back.table["detection_id"].tolist() == [table["detection_id"][0]]
    assert back.table.loc[0, ["xmin", "ymin", "xmax", "ymax"]].tolist() == [9.5, 19.5, 39.5, 59.5]
    assert back.table.loc[0, "track"] == "t"  # extra columns travel along
    assert back.rejected["line"].tolist() == [2] and "score" in back.rejected["field"].iloc[0]
    (tmp_path / "pts.parquet").write_bytes(b"PAR1 but not really")
    with pytest.raises(InputError, match=r"pts\.parquet: not a readable Parquet file"):
        read_annotations(tmp_path / "pts.parquet")
    table.drop(columns=["label"]).to_parquet(tmp_path / "nolabel.parquet")
    with pytest.raises(InputError, match=r"nolabel\.parquet: columns"):
        read_annotations(tmp_path / "nolabel.parquet")


def test_point_csv_in_pieces_is_the_whole_file(write, monkeypatch):
    import pandas as pd

    from reefcensus.formats import tables
    from reefcensus.formats.points import read_point_csv

    rows = ["image_id,u,v,label,score,track_id"]
    for i in range(300):
        rows.append(f"img{i % 7},{i % 640}.5,{(3 * i) % 480},urchin,{(i % 10) / 10},{i // 3}")
    rows[40] = "img5,abc,10,urchin,0.5,13"  # line 41: not a number
    rows[200] = "img1,10,10,urchin,1.7,66"  # line 201: score outside [0, 1]
    p = write("points.csv", "\n".join(rows) + "\n")
    whole = read_point_csv(p)
    monkeypatch.setattr(tables, "CHUNK_BYTES", 500)
    pieced = read_point_csv(p)
    pd.testing.assert_frame_equal(pieced.table, whole.table)
    pd.testing.assert_frame_equal(pieced.rejected, whole.rejected)
    assert pieced.rejected["line"].tolist() == [41, 201]
    # detection ids run on across the pieces: numbered after the unreadable row is dropped,
    # before the box and score checks (the 1.7 score keeps its id, 198, unused)
    assert pieced.table["detection_id"].tolist() == [i for i in range(299) if i != 198]
