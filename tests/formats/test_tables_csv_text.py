"""The pyarrow path of ``formats.tables.iter_csv_text`` hands a piece with a blank line or a
row of another width to the csv module, which names the rows: the same table and the same
rejections as the file read in one careful pass."""

import numpy as np
import pytest

from reefcensus.formats import tables
from reefcensus.formats.tables import iter_csv_text, numeric_columns, reject_wrong_width

HEADER = "t,a,b\n"


def _read(path):
    rejects = tables.Rejects(path)
    values = []
    for raw in iter_csv_text(path):
        keep = reject_wrong_width(raw, rejects)
        v, ok = numeric_columns(
            raw, {"t": "t", "a": "a"}, raw["_line"].to_numpy(), rejects, keep=keep
        )
        values.append(v[keep & ok])
    return values, sorted((r["line"], r["field"], r["reason"]) for r in rejects.rows)


@pytest.mark.parametrize("chunk_bytes", [64, tables.CHUNK_BYTES])
def test_wide_narrow_and_blank_rows_are_rejected_on_their_lines(write, monkeypatch, chunk_bytes):
    rows = [f"{i},{2 * i},x" for i in range(40)]
    rows[5] = "5,10,x,extra"  # line 7: four cells
    rows[20] = "20"  # line 22: one cell
    rows[30] = "30, nan ,x"  # line 32: not a finite number
    p = write("t.csv", HEADER + "\n".join(rows) + "\n\n")  # a blank last line, skipped
    monkeypatch.setattr(tables, "CHUNK_BYTES", chunk_bytes)
    values, rejected = _read(p)
    t = np.concatenate([v["t"].to_numpy() for v in values])
    assert list(t) == [i for i in range(40) if i not in (5, 20, 30)]
    assert rejected == [
        (7, None, "4 cells, expected 3 as in the header"),
        (22, None, "1 cells, expected 3 as in the header"),
        (32, "a", "not a finite number: 'nan'"),
    ]
