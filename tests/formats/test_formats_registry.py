"""The format registry: one sniff-or-fail for every kind, and a new format is one module."""

from pathlib import Path

import pandas as pd
import pytest

from reefcensus.errors import InputError
from reefcensus.formats import FORMATS, Format, detect, read_annotations, register, resolve
from reefcensus.formats.registry import formats_of
from reefcensus.formats.tables import ReadResult, empty_rejected


def test_every_kind_sniffs_in_priority_order():
    assert [f.name for f in formats_of("navigation")] == ["acfr", "oplab", "csv"]
    assert [f.name for f in formats_of("calibration")] == ["metashape", "acfr", "colmap", "opencv"]
    names = [f.name for f in formats_of("annotations")]
    assert names == [
        "coco",
        "coco-results",
        "viame",
        "squidle",
        "yolo",
        "biigle",
        "points",
        "parquet",
    ]


def test_sniff_or_fail_is_one_function(write, tmp_path):
    nav = write("nav.csv", "timestamp,x,y,depth,roll,pitch,heading\n1,0,0,10,0,0,0\n")
    assert resolve(nav, "navigation").name == "csv"
    assert detect(nav).kind == "navigation"
    odd = write("odd.csv", "a,b\n1,2\n")
    for kind, noun in (("navigation", "navigation"), ("annotations", "annotation")):
        with pytest.raises(InputError, match=f"cannot tell the {noun} format"):
            resolve(odd, kind)
    with pytest.raises(InputError, match="unknown calibration format 'nope'"):
        resolve(odd, "calibration", "nope")
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"timestamp,x\n\xff\xfe\n")
    with pytest.raises(InputError, match="not a UTF-8 text file: byte 0xff at offset 12"):
        resolve(binary, "annotations")


def test_a_new_format_is_one_registration(write):
    def read_toy(path: Path):
        labels = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln]
        table = pd.DataFrame({"label": labels, "image_id": "img", "u": 1.0, "v": 2.0})
        return ReadResult(table, empty_rejected(), "annotations", "toy", {})

    toy = Format(
        kind="annotations", name="toy", sniff=lambda p, head: p.suffix == ".toy", read=read_toy
    )
    register(toy)
    try:
        result = read_annotations(write("x.toy", "urchin\nlobster\n"))
        assert result.format == "toy" and result.table["label"].tolist() == ["urchin", "lobster"]
        assert detect(write("y.toy", "urchin\n")) is toy
    finally:
        del FORMATS[("annotations", "toy")]
    with pytest.raises(InputError, match="cannot tell the annotation format"):
        read_annotations(write("z.toy", "urchin\n"))


def test_an_empty_file_is_said_to_be_empty(tmp_path):
    empty = tmp_path / "detections.csv"
    empty.write_bytes(b"")
    for read in (detect, read_annotations):
        with pytest.raises(InputError, match=r"detections\.csv: the file is empty \(0 bytes\)"):
            read(empty)
