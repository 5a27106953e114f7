"""Arrow schemas of the documented tables (DESIGN.md section 4), applied when a table is
written to Parquet, so every column has a concrete type even when the table is empty or a
column is all null (pandas would write Arrow ``null``, which other tools cannot type).

Columns a table carries beyond its schema (format extras such as ``track_id``) keep the type
pandas gives them, except that an all-null column becomes ``string``.
"""

from __future__ import annotations

import pandas as pd
import pyarrow as pa

_DETECTION = [
    ("detection_id", pa.int64()),
    ("source", pa.string()),
    ("image_id", pa.string()),
    ("tile_id", pa.string()),
    ("timestamp", pa.float64()),
    ("label", pa.string()),
    ("score", pa.float64()),
    ("xmin", pa.float64()),
    ("ymin", pa.float64()),
    ("xmax", pa.float64()),
    ("ymax", pa.float64()),
    ("u", pa.float64()),
    ("v", pa.float64()),
]

#: table name -> the Arrow types of its documented columns
SCHEMAS: dict[str, list[tuple[str, pa.DataType]]] = {
    "detections": _DETECTION,
    "localised": [
        *_DETECTION,
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
        ("triangle_id", pa.int64()),
        ("range_m", pa.float64()),
        ("status", pa.string()),
        ("box_width_m", pa.float64()),  # the box's extents on the seabed and the size
        ("box_height_m", pa.float64()),  # (localise/sizes.py)
        ("size_m", pa.float64()),
    ],
    "individuals": [
        ("individual_id", pa.int64()),
        ("method", pa.string()),
        ("label", pa.string()),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
        ("n_detections", pa.int64()),
        ("t_first", pa.float64()),
        ("t_last", pa.float64()),
        ("detection_ids", pa.list_(pa.int64())),
        ("p_real", pa.float64()),  # bayes: posterior probability that it is real
        ("size_m", pa.float64()),  # median of its detections' sizes (aggregate/sizes.py)
        ("size_lo_m", pa.float64()),
        ("size_hi_m", pa.float64()),
        ("size_coverage", pa.float64()),
        ("n_sized", pa.int64()),
    ],
}

#: Parquet file name in a run folder -> its table's schema name
RUN_FILES: dict[str, str] = {
    "detections.parquet": "detections",
    "localised.parquet": "localised",
    "confirmed.parquet": "localised",
    "individuals.parquet": "individuals",
}


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and v != v)


def _to_int(series: pd.Series, name: str) -> pd.Series:
    if series.isna().any():
        # nullable ints (e.g. triangle_id of a ray that missed) stay ints, with nulls
        return series.astype("Int64")
    return series.astype("int64")


def arrow_table(df: pd.DataFrame, table: str | None = None) -> pa.Table:
    """``df`` as an Arrow table, its documented columns cast to ``SCHEMAS[table]``.

    Every column gets a concrete type: an all-null extra column is typed ``string``.
    """
    documented = dict(SCHEMAS[table]) if table is not None else {}
    df = pd.DataFrame(df).reset_index(drop=True)
    fields, arrays = [], []
    for name in df.columns:
        col = df[name]
        want = documented.get(str(name))
        if want is not None and pa.types.is_integer(want) and len(col):
            col = _to_int(col, str(name))
        if want is not None and pa.types.is_string(want):
            col = col.map(lambda v: None if _missing(v) else str(v))
        if want is None:
            arr = pa.array(col, from_pandas=True)
            if pa.types.is_null(arr.type):
                arr = arr.cast(pa.string())
        else:
            arr = pa.array(col, type=want, from_pandas=True)
        fields.append(pa.field(str(name), arr.type))
        arrays.append(arr)
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


#: Columns of each rejected table, in order.  Readers (survey, navigation, annotations)
#: reject *input rows*: ``file, line, field, reason``.  Stages reject *detections*: the
#: detection's id and what identifies it, then the reason.  ``detections_rejected.csv``
#: holds both kinds (a reader's rows when detections are read from a file, the detector's
#: detections otherwise), so it has both sets of columns; the other set is empty.
REJECTED_COLUMNS: dict[str, list[str]] = {
    "input": ["file", "line", "field", "reason"],
    "detections_rejected.csv": [
        "detection_id",
        "source",
        "image_id",
        "tile_id",
        "label",
        "score",
        "xmin",
        "ymin",
        "xmax",
        "ymax",
        "file",
        "line",
        "field",
        "reason",
    ],
    "confirm_rejected.csv": [
        "detection_id",
        "image_id",
        "timestamp",
        "label",
        "score",
        "x",
        "y",
        "status",
        "confirmations",
        "reason",
    ],
    "aggregate_rejected.csv": ["detection_id", "reason"],
}


def rejected_table(df: pd.DataFrame, name: str) -> pd.DataFrame:
    """``df`` with exactly the columns of rejected table ``name`` (missing ones empty)."""
    return pd.DataFrame(df).reindex(columns=REJECTED_COLUMNS[name])
