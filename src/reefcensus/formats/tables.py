"""What every reader returns: the table it could use, and the rows it could not (with reasons)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from os import PathLike
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.errors import InputError

#: Columns of every rejected table.
REJECTED_COLUMNS = ["file", "line", "field", "reason"]

#: Format sniffers read at most this many bytes of a file.
SNIFF_BYTES = 65536

#: Large text files are read in pieces of about this many bytes (cut at line ends).
CHUNK_BYTES = 4 * 2**20


@dataclass
class ReadResult:
    """A table read from a file, its rejected rows, and what the reader learnt about the file.

    Attributes
    ----------
    table : DataFrame
        The usable rows, with the documented columns of its kind.
    rejected : DataFrame
        One row per rejected input row: ``file, line, field, reason``.
    kind : str
        ``navigation``, ``calibration``, ``annotations``, ``mesh`` or ``raster``.
    format : str
        The concrete format recognised (``acfr-stereo-pose``, ``coco``, ...).
    meta : dict
        Format-specific facts (origin, cameras, attitude convention, ...).
    """

    table: pd.DataFrame
    rejected: pd.DataFrame
    kind: str
    format: str
    meta: dict[str, Any] = field(default_factory=dict)


class Rejects:
    """Collects rejected rows of one file."""

    def __init__(self, path: str | PathLike[str]) -> None:
        self.path = str(path)
        self.rows: list[dict[str, Any]] = []

    def add(self, line: int | None, field_name: str | None, reason: str) -> None:
        self.rows.append({"file": self.path, "line": line, "field": field_name, "reason": reason})

    def __len__(self) -> int:
        return len(self.rows)

    def frame(self) -> pd.DataFrame:
        df = pd.DataFrame(self.rows, columns=REJECTED_COLUMNS)
        return df.astype({"line": "Int64"})


def _decode_head(data: bytes, complete: bool) -> str:
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        if not complete and exc.start >= len(data) - 3:  # a character cut by the 64 KB cut
            return data[: exc.start].decode("utf-8")
        raise


def read_head(path: str | PathLike[str], size: int = SNIFF_BYTES) -> str | None:
    """The first ``size`` bytes of a file as UTF-8 text (a BOM dropped); None if the file
    cannot be read or is not UTF-8 text (see :func:`not_utf8_reason`)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(size + 1)
    except OSError:
        return None
    try:
        return _decode_head(data[:size], complete=len(data) <= size)
    except UnicodeDecodeError:
        return None


def not_utf8_reason(path: str | PathLike[str], size: int = SNIFF_BYTES) -> str | None:
    """Why the first ``size`` bytes of a file are not UTF-8 text, or None if they are."""
    found = _first_bad_byte(path, size)
    return None if found is None else found[0]


def _first_bad_byte(path: str | PathLike[str], size: int) -> tuple[str, int | None] | None:
    try:
        with open(path, "rb") as fh:
            data = fh.read(size + 1)
    except OSError as exc:
        return f"cannot read file: {exc.strerror}", None
    try:
        _decode_head(data[:size], complete=len(data) <= size)
    except UnicodeDecodeError as exc:
        text = (
            f"not a UTF-8 text file: byte 0x{data[exc.start]:02x} at offset {exc.start} "
            f"({exc.reason})"
        )
        return text, data[: exc.start].count(b"\n") + 1
    return None


def check_utf8_head(path: str | PathLike[str], expected: str) -> None:
    """:class:`InputError` (with the line) if the first 64 KB of a file are not UTF-8."""
    found = _first_bad_byte(path, SNIFF_BYTES)
    if found is not None:
        raise InputError(path, found[0], line=found[1], expected=expected)


def read_text(path: str | PathLike[str]) -> str:
    """A whole text file as UTF-8 (a BOM dropped), or :class:`InputError` naming the first
    byte that is not UTF-8."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise InputError(path, f"cannot read file: {exc.strerror}") from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError(
            path,
            f"not a UTF-8 text file: byte 0x{data[exc.start]:02x} at offset {exc.start} "
            f"({exc.reason})",
            line=line,
            expected="UTF-8 text",
        ) from None


def split_lines(text: str) -> list[str]:
    """Lines of a text split at ``\n``, ``\r\n`` and a lone ``\r`` (Python's universal
    newlines, what the csv module expects), never at the other breaks
    :meth:`str.splitlines` knows (U+2028, U+2029, U+0085, form feed, ...): those are
    characters inside a row, and splitting there would cut the row in two and shift every
    later line number."""
    lines = _LINE_BREAK.split(text)
    if lines and lines[-1] == "":
        lines.pop()
    return lines


_LINE_BREAK = re.compile(r"\r\n|\n|\r")


def iso8601_seconds(cells: pd.Series) -> np.ndarray:
    """ISO 8601 text to seconds since the UNIX epoch (UTC unless an offset is given); NaN
    where a cell is not a time pandas can represent (years 1677 .. 2262)."""
    parsed = pd.to_datetime(cells, errors="coerce", utc=True, format="ISO8601")
    try:
        seconds = (parsed - pd.Timestamp(0, tz="UTC")).dt.total_seconds()
        return seconds.to_numpy(dtype=float, na_value=np.nan)
    except (OverflowError, pd.errors.OutOfBoundsDatetime):
        out = np.full(len(parsed), np.nan)
        for i, ts in enumerate(parsed):
            try:
                out[i] = float(ts.timestamp()) if ts is not pd.NaT else np.nan
            except (OverflowError, ValueError, pd.errors.OutOfBoundsDatetime):
                pass
        return out


def empty_rejected() -> pd.DataFrame:
    return pd.DataFrame(columns=REJECTED_COLUMNS).astype({"line": "Int64"})


def numeric_columns(
    raw: pd.DataFrame,
    columns: dict[str, str],
    lines: np.ndarray,
    rejects: Rejects,
    *,
    optional: frozenset[str] = frozenset(),
    keep: np.ndarray | None = None,
) -> tuple[pd.DataFrame, np.ndarray]:
    """Convert text columns to floats, rejecting rows whose values are missing or not numbers.

    Parameters
    ----------
    raw : DataFrame of str
        The file's cells as text.
    columns : dict
        ``{output_name: column_in_raw}``.
    lines : (n,) int
        The file line of each row (1-based), for the rejected table.
    optional : set of output names
        Columns that may be empty (they become NaN) instead of rejecting the row.
    keep : (n,) bool, optional
        Rows still in play; rows already rejected are not reported again.

    Returns
    -------
    values : DataFrame of float, one column per output name
    keep : (n,) bool, rows with every required value present and finite
    """
    out = {}
    keep = np.ones(len(raw), dtype=bool) if keep is None else keep.copy()
    for name, col in columns.items():
        column = raw[col]
        if isinstance(column.dtype, pd.ArrowDtype):  # numbers already (_arrow_chunk)
            parsed = column.array._pa_array
            empty = np.asarray(parsed.is_null().to_numpy(zero_copy_only=False), dtype=bool)
            values = np.asarray(parsed.to_numpy(zero_copy_only=False), dtype=float)
        else:
            cells = _stripped_cells(column)
            values, empty = _cells_to_float(cells)
        bad = ~np.isfinite(values)
        if name in optional:
            bad &= ~empty
        for i in np.flatnonzero(bad & keep):
            cell = "" if empty[i] else str(cells[int(i)].as_py())
            reason = "missing value" if empty[i] else f"not a finite number: {cell!r}"
            rejects.add(int(lines[i]), col, reason)
        keep &= ~bad
        out[name] = values
    return pd.DataFrame(out, index=raw.index, copy=False), keep


def _stripped_cells(column: pd.Series):
    """A column of text cells as a stripped pyarrow string array (nulls kept).  A pyarrow
    backed column is :func:`_arrow_chunk`'s, stripped already: taken as it is, no copy."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(column.array, pd.arrays.ArrowStringArray):
        return column.array._pa_array
    return pc.utf8_trim_whitespace(pa.array(column.astype("string").array, type=pa.string()))


def _cells_to_float(cells) -> tuple[np.ndarray, np.ndarray]:
    """Stripped text cells (pyarrow) to floats, NaN where a cell is empty or not a number,
    and whether each cell was empty: pyarrow's cast when every cell is a number (same values
    as pandas' parser, a tenth of the time), else :func:`pandas.to_numeric`."""
    import pyarrow as pa
    import pyarrow.compute as pc

    empty_cells = pc.fill_null(pc.equal(cells, ""), True)
    empty = np.asarray(empty_cells.to_numpy(zero_copy_only=False), dtype=bool)
    try:
        filled = pc.if_else(empty_cells, "nan", cells) if empty.any() else cells
        values = pc.cast(filled, pa.float64()).to_numpy(zero_copy_only=False)
        return np.asarray(values, float), empty
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError):
        text = pd.Series(cells.to_pylist(), dtype=object)
        values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
        return values, empty


def _byte_chunks(path: str | PathLike[str], chunk_bytes: int) -> Iterator[tuple[int, bytes]]:
    """``(byte offset, data)`` pieces of a file of about ``chunk_bytes`` each, cut after a
    ``\n`` (so no line and no UTF-8 character is split); a UTF-8 BOM at the start dropped."""
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise InputError(path, f"cannot read file: {exc.strerror}") from None
    with fh:
        offset, rest = 0, b""
        first = True
        while True:
            try:
                block = fh.read(max(chunk_bytes, 3) if first else chunk_bytes)
            except OSError as exc:
                raise InputError(path, f"cannot read file: {exc.strerror}") from None
            data = rest + block
            if first and data.startswith(b"\xef\xbb\xbf"):
                data, offset = data[3:], 3
            first = False
            if not block:
                if data:
                    yield offset, data
                return
            cut = data.rfind(b"\n") + 1
            if cut == 0:  # a line longer than the chunk: read on
                rest = data
                continue
            yield offset, data[:cut]
            offset += cut
            rest = data[cut:]


def _decode_chunk(path: str | PathLike[str], data: bytes, offset: int, newlines: int) -> str:
    """A chunk of :func:`_byte_chunks` as text, or the error :func:`read_text` gives (byte
    offset and line counted from the start of the file; ``newlines`` before the chunk)."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = newlines + data[: exc.start].count(b"\n") + 1
        raise InputError(
            path,
            f"not a UTF-8 text file: byte 0x{data[exc.start]:02x} at offset "
            f"{offset + exc.start} ({exc.reason})",
            line=line,
            expected="UTF-8 text",
        ) from None


def iter_text_lines(
    path: str | PathLike[str], *, chunk_bytes: int | None = None
) -> Iterator[tuple[int, list[str]]]:
    """A text file as ``(line number of the first, lines)`` pieces of about ``chunk_bytes``:
    the lines and numbers of ``split_lines(read_text(path))``, without the whole file in
    memory."""
    line, newlines = 1, 0
    for offset, data in _byte_chunks(path, chunk_bytes or CHUNK_BYTES):
        lines = split_lines(_decode_chunk(path, data, offset, newlines))
        yield line, lines
        line += len(lines)
        newlines += data.count(b"\n")


#: Bytes that :meth:`str.splitlines` would take for a line break besides ``\n`` (UTF-8
#: encoded); a piece holding one (or a ``\r`` not followed by ``\n``) is read by the csv
#: module (which splits rows at ``\n`` only, :func:`split_lines`).
_OTHER_LINE_BREAKS = (
    b"\x0b",
    b"\x0c",
    b"\x1c",
    b"\x1d",
    b"\x1e",
    b"\xc2\x85",
    b"\xe2\x80\xa8",
    b"\xe2\x80\xa9",
)


def _other_line_break(data: bytes) -> bool:
    """Whether ``data`` holds one of :data:`_OTHER_LINE_BREAKS` (the multi-byte ones are
    looked for only in text that is not ASCII: one memchr per byte otherwise)."""
    single = [b for b in _OTHER_LINE_BREAKS if len(b) == 1]
    if any(b in data for b in single):
        return True
    return not data.isascii() and any(b in data for b in _OTHER_LINE_BREAKS if len(b) > 1)


def _blank_line(data: bytes) -> bool:
    """Whether ``data`` holds ``\n\n`` or ``\n\r\n`` (one vectorised pass over the newlines:
    ``bytes.__contains__`` with a two-byte needle is several times slower)."""
    nl = np.frombuffer(data, dtype=np.uint8) == 10
    if bool(np.any(nl[1:] & nl[:-1])):
        return True
    return b"\r" in data and b"\n\r\n" in data


def _simple_chunk(data: bytes, commas: int | None, comment_prefix: str | None) -> bool:
    """True if ``data`` may go to :func:`_arrow_chunk`: no quote, comment or other line
    break, and a first line with at least one comma (``commas``: the header's count when
    known).  Rows of another width are found by pyarrow's parser, which then refuses the
    chunk (:func:`_arrow_chunk` returns None)."""
    if not data or b'"' in data or _other_line_break(data):
        return False
    if b"\r" in data and data.count(b"\r") != data.count(b"\r\n"):
        return False
    if data[:1] in (b"\n", b"\r") or _blank_line(data):
        return False  # a blank line (pyarrow would make it a row of empty cells)
    if comment_prefix and re.search(rb"(?m)^\s*" + re.escape(comment_prefix.encode()), data):
        return False
    if commas is None:
        commas = data[: data.find(b"\n") if b"\n" in data else len(data)].count(b",")
    return commas >= 1


def _arrow_chunk(
    data: bytes, header: list[str], skip_header: bool, floats: frozenset[str] = frozenset()
) -> pd.DataFrame | None:
    """A simple chunk (:func:`_simple_chunk`) parsed by pyarrow's CSV reader: every cell as
    stripped text, but the columns named in ``floats`` parsed as numbers when every cell
    of theirs in the chunk is a finite number or empty (pandas ``double[pyarrow]``, empty
    cells null; else the chunk is read as text, so a rejected cell is quoted as written).
    None if a row's width is not the header's (the caller reads the chunk with the csv
    module, which says which rows)."""
    import io

    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    if skip_header:
        data = data[data.find(b"\n") + 1 :] if b"\n" in data else b""
    if not data:
        return pd.DataFrame({h: pd.Series([], dtype="string") for h in header})

    def parse(numbers: frozenset[str]):
        return pacsv.read_csv(
            io.BytesIO(data),
            read_options=pacsv.ReadOptions(column_names=header, use_threads=False),
            parse_options=pacsv.ParseOptions(
                quote_char=False, double_quote=False, ignore_empty_lines=False
            ),
            convert_options=pacsv.ConvertOptions(
                column_types={h: pa.float64() if h in numbers else pa.string() for h in header},
                strings_can_be_null=False,
                null_values=[""],
            ),
        )

    numbers = floats & set(header)
    table = None
    if numbers:
        try:
            table = parse(numbers)
        except pa.ArrowInvalid:  # a cell that is not a number (or a row of another width)
            table = None
        if table is not None and not all(
            pc.all(pc.is_finite(table.column(h)), skip_nulls=True).as_py() is not False
            for h in numbers
        ):
            table = None  # "nan", "inf": rejected quoting the cell's text
    if table is None:
        numbers = frozenset()
        try:
            table = parse(numbers)
        except pa.ArrowInvalid:  # a row of another width
            return None
    return pd.DataFrame(
        {
            h: pd.Series(pd.arrays.ArrowExtensionArray(table.column(h)))
            if h in numbers
            else pd.Series(
                pd.arrays.ArrowStringArray(pc.utf8_trim_whitespace(table.column(h))),
                dtype="string",
            )
            for h in header
        }
    )


def _careful_rows(
    path: str | PathLike[str],
    lines: list[str],
    first_line: int,
    header: list[str] | None,
    comment_prefix: str | None,
) -> tuple[list[str] | None, list[list[str]], list[int], dict[int, int]]:
    """Rows of a chunk through the csv module: quotes, blank and comment lines, rows of the
    wrong width (padded or cut, and listed so the caller rejects them).  The header is the
    first row when not yet known."""
    import csv

    numbered = [
        (first_line + i, row)
        for i, row in enumerate(csv.reader(lines))
        if row
        and not (comment_prefix and row[0].lstrip().startswith(comment_prefix))
        and any(cell.strip() for cell in row)
    ]
    if header is None and numbered:
        header_line, first = numbered.pop(0)
        header = [h.strip() for h in first]
        if len(set(header)) != len(header):
            dup = sorted({h for h in header if header.count(h) > 1})
            raise InputError(path, f"duplicate column names {dup}", line=header_line)
    rows, line_numbers, width_errors = [], [], {}
    for line, row in numbered:
        assert header is not None
        if len(row) != len(header):
            width_errors[line] = len(row)
            row = (row + [""] * len(header))[: len(header)]
            # kept (marked) so the caller rejects it with a reason, not silently
        rows.append([cell.strip() for cell in row])
        line_numbers.append(line)
    return header, rows, line_numbers, width_errors


def iter_csv_text(
    path: str | PathLike[str],
    *,
    comment_prefix: str | None = None,
    chunk_bytes: int | None = None,
    floats: frozenset[str] = frozenset(),
) -> Iterator[pd.DataFrame]:
    """A CSV as pieces of text cells (about ``chunk_bytes`` of the file each), every piece
    with a ``_line`` column holding each row's file line and the attributes
    ``width_errors`` (``{line: cells}`` of rows whose width differs from the header's) and
    ``header_width``.

    A piece without quotes, blank or comment lines, in which every row is as wide as the
    header, is parsed by pyarrow's CSV reader; any other by the csv module.  Either way the
    cells are stripped text (pandas ``string``), and the header comes from the first piece.
    ``floats`` names the columns the caller will read as numbers (:func:`numeric_columns`):
    the pyarrow path parses them as numbers directly where it can (:func:`_arrow_chunk`).
    """
    header: list[str] | None = None
    line, newlines = 1, 0
    for offset, data in _byte_chunks(path, chunk_bytes or CHUNK_BYTES):
        first = header is None
        # ASCII is UTF-8: a later ASCII piece is decoded only if the csv module reads it
        text = None if not first and data.isascii() else _decode_chunk(path, data, offset, newlines)
        fast = False
        if first:
            assert text is not None
            head = text.split("\n", 1)[0].rstrip("\r").split(",")
            names = [h.strip() for h in head]
            if all(names) and len(set(names)) == len(names):
                fast = _simple_chunk(data, None, comment_prefix)
                if fast:
                    header = names
        elif header is not None:
            fast = _simple_chunk(data, len(header) - 1, comment_prefix)
        lines: list[str] | None = None
        df = None
        if fast:
            assert header is not None
            df = _arrow_chunk(data, header, skip_header=first, floats=floats)
            if df is None and first:
                header = None  # the csv module reads the header again
        if df is not None:
            start = line + 1 if first else line
            df["_line"] = np.arange(start, start + len(df), dtype=int)
            width_errors: dict[int, int] = {}
            n_lines = len(df) + (1 if first else 0)
        else:
            if text is None:
                text = _decode_chunk(path, data, offset, newlines)
            lines = split_lines(text)
            header, rows, numbers, width_errors = _careful_rows(
                path, lines, line, header, comment_prefix
            )
            n_lines = len(lines)
            df = None
            if header is not None:
                df = pd.DataFrame(rows, columns=header, dtype="string")
                df["_line"] = np.array(numbers, dtype=int)
        line += n_lines
        # a pyarrow piece has no blank line and no other line break: one \n per line (the
        # last piece may lack its final one, and no piece follows it)
        newlines += n_lines if lines is None else data.count(b"\n")
        if df is not None:
            assert header is not None
            df.attrs["width_errors"] = width_errors
            df.attrs["header_width"] = len(header)
            yield df
    if header is None:
        raise InputError(path, "file is empty", expected="a header line and data rows")


def read_csv_text(path: str | PathLike[str], *, comment_prefix: str | None = None) -> pd.DataFrame:
    """Read a CSV as text cells, with a ``_line`` column holding each row's file line (the
    pieces of :func:`iter_csv_text`, joined)."""
    pieces = list(iter_csv_text(path, comment_prefix=comment_prefix))
    if len(pieces) == 1:
        return pieces[0]
    df = pd.concat(pieces, ignore_index=True)
    df.attrs["width_errors"] = {k: v for p in pieces for k, v in p.attrs["width_errors"].items()}
    df.attrs["header_width"] = pieces[0].attrs["header_width"]
    return df


def reject_wrong_width(df: pd.DataFrame, rejects: Rejects) -> np.ndarray:
    """Reject rows of :func:`read_csv_text` whose cell count differs from the header's."""
    errors: dict[int, int] = df.attrs.get("width_errors", {})
    lines = df["_line"].to_numpy()
    keep = np.ones(len(df), dtype=bool)
    if not errors:
        return keep
    for i in np.flatnonzero(np.isin(lines, np.fromiter(errors, dtype=np.int64))):
        line = lines[i]
        if int(line) in errors:
            rejects.add(
                int(line),
                None,
                f"{errors[int(line)]} cells, expected {df.attrs['header_width']} as in the header",
            )
            keep[i] = False
    return keep


#: what a CSV saved by a spreadsheet in a European locale must become
COMMA_CSV_EXPECTED = (
    "a CSV with ',' between columns and '.' as the decimal mark: save it again with ',' as "
    "the field delimiter and '.' as the decimal separator (LibreOffice: Save As, Text CSV, "
    "Edit filter settings; Excel: CSV in an English locale), or convert it with pandas: "
    "pd.read_csv(path, sep=';', decimal=',').to_csv(new_path, index=False)"
)


def refuse_semicolon_csv(path: str | PathLike[str]) -> None:
    """An :class:`InputError` for a CSV whose columns are separated by ``;`` (a spreadsheet's
    CSV in a European locale, usually with ``,`` as the decimal mark), saying what was found
    and what to do; nothing for any other file."""
    head = read_head(path)
    if head is None:
        return
    lines = [line for line in split_lines(head)[:20] if line.strip()]
    if not lines or lines[0].count(";") == 0 or lines[0].count(";") <= lines[0].count(","):
        return
    comma = next((m.group(0) for line in lines[1:] if (m := re.search(r"\d+,\d+", line))), None)
    decimal = f", and ',' as the decimal mark ({comma!r} on line 2 or after)" if comma else ""
    raise InputError(
        path,
        f"the columns are separated by ';' (line 1 is {lines[0][:60]!r}){decimal}: a "
        "European-locale CSV, which reefcensus does not read",
        line=1,
        expected=COMMA_CSV_EXPECTED,
    )


def require_columns(
    df: pd.DataFrame, path: str | PathLike[str], required: list[str], what: str
) -> None:
    """Raise naming the first missing column of a table read from ``path`` (saying so when
    the file is a ``;``-separated European CSV)."""
    missing = [c for c in required if c not in df.columns]
    if missing:
        refuse_semicolon_csv(path)
        found = [c for c in df.columns if c != "_line"]
        raise InputError(
            path,
            f"{what}: missing column(s) {missing}; found {found}",
            line=1,
            expected=f"columns {required}",
        )


def require_table_columns(df: pd.DataFrame, columns: list[str], what: str) -> None:
    """:class:`InputError` naming the columns a table to be written lacks."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(
            None, f"{what}: table lacks column(s) {missing}", expected=f"columns {columns}"
        )
