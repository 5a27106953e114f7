"""The one registry of file formats: each format module registers a :class:`Format` (its
sniffer, its reader and, where there is one, its writer) under its kind, and every caller
(``reefcensus inspect``, ``load_survey``, the pipeline, the annotation tool) picks readers
through :func:`resolve` or :func:`detect` instead of knowing the modules.

A new format is one new module in ``reefcensus.formats`` that calls :func:`register` (and
is imported in ``reefcensus/formats/__init__.py``), plus its tests.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

from reefcensus.errors import InputError
from reefcensus.formats.tables import check_utf8_head, read_head, refuse_semicolon_csv


@dataclass(frozen=True, kw_only=True)
class Kind:
    """What the formats of one kind are for, and how a file that is none of them is told."""

    name: str
    #: the word in messages ("cannot tell the <noun> format")
    noun: str
    #: sniffed from the first 64 KB as text (after a UTF-8 check); else by name only
    text: bool = True
    #: what a file of this kind must be when it is not UTF-8 text
    utf8_expected: str = ""
    #: ``expected`` of the error for a file not recognised; None lists the format names
    expected: str | None = None
    #: the error for an unknown format name lists the names (else says ``expected``)
    list_unknown: bool = True


@dataclass(frozen=True, kw_only=True)
class Format:
    """One file format: ``sniff(path, head)`` says from the name and the first 64 KB (``head``,
    None when not UTF-8 text) whether a file is in it; ``read(path, **options)`` reads it."""

    kind: str
    name: str
    sniff: Callable[[Path, str | None], bool]
    read: Callable[..., Any]
    write: Callable[..., Any] | None = None
    description: str = ""
    #: sniffing order within the kind (lower first): a more specific format before a looser
    priority: int = 50


#: The kinds, in the order :func:`detect` tries them.
KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind(name="mesh", noun="mesh", text=False),
        Kind(name="raster", noun="raster", text=False),
        Kind(
            name="calibration",
            noun="calibration",
            utf8_expected="a UTF-8 text calibration file (or COLMAP's cameras.bin, images.bin, "
            "points3D.bin)",
            expected="opencv, acfr, metashape or colmap",
            list_unknown=False,
        ),
        Kind(
            name="annotations",
            noun="annotation",
            utf8_expected="a UTF-8 text annotation file",
        ),
        Kind(
            name="navigation",
            noun="navigation",
            utf8_expected="a UTF-8 text navigation file",
            expected="acfr, oplab or csv (set [navigation] format)",
        ),
    )
}

#: Every registered format by ``(kind, name)``.
FORMATS: dict[tuple[str, str], Format] = {}


def register(fmt: Format) -> Format:
    """Add a format to the registry (a module calls this once, at import)."""
    if fmt.kind not in KINDS:
        raise ValueError(f"unknown kind {fmt.kind!r}; kinds: {list(KINDS)}")
    FORMATS[(fmt.kind, fmt.name)] = fmt
    return fmt


def formats_of(kind: str) -> list[Format]:
    """The formats of one kind, in sniffing order."""
    return sorted((f for (k, _), f in FORMATS.items() if k == kind), key=lambda f: f.priority)


def sniff(path: str | PathLike[str], kind: str) -> Format | None:
    """The first format of ``kind`` whose sniffer recognises the file, or None."""
    path = Path(path)
    head = read_head(path) if KINDS[kind].text else None
    return next((f for f in formats_of(kind) if f.sniff(path, head)), None)


def _refuse_empty(path: Path) -> None:
    """A zero-byte file is said to be empty (not "a format nobody recognises")."""
    if path.is_file() and path.stat().st_size == 0:
        raise InputError(
            path,
            "the file is empty (0 bytes): no format can be told",
            expected="a file with its header (an annotation file with no rows is a result: "
            "e.g. COCO with an empty 'annotations' list, or a CSV header line)",
        )


def resolve(path: str | PathLike[str], kind: str, format: str = "auto") -> Format:
    """The format of ``kind`` named ``format``, or the sniffed one for ``auto``; a clear
    :class:`InputError` when the file is not UTF-8 text, not recognised, or the name is not
    a format of that kind."""
    k = KINDS[kind]
    names = [f.name for f in formats_of(kind)]
    expected = k.expected or f"one of {sorted(names)}"
    if format == "auto":
        found = sniff(path, kind)
        if found is None:
            check_utf8_head(path, k.utf8_expected)
            _refuse_empty(Path(path))
            refuse_semicolon_csv(path)
            raise InputError(
                path, f"cannot tell the {k.noun} format", field="format", expected=expected
            )
        return found
    fmt = FORMATS.get((kind, format))
    if fmt is None:
        raise InputError(
            path,
            f"unknown {k.noun} format {format!r}",
            field="format",
            expected=f"one of {sorted(names)}" if k.list_unknown else expected,
        )
    return fmt


def detect(path: str | PathLike[str]) -> Format:
    """The format of any file: the name-only kinds (mesh, raster) first, then the
    calibration, annotation and navigation sniffers in turn (a file that is not UTF-8 text
    reaches them with no head: only a binary format recognised by its name, COLMAP's
    ``cameras.bin`` or a Parquet table, takes it)."""
    path = Path(path)
    for kind in sorted(KINDS.values(), key=lambda k: k.text):  # name-only kinds first
        found = sniff(path, kind.name)
        if found is not None:
            return found
    check_utf8_head(path, "a text format (navigation, calibration, annotations; or pass --format)")
    _refuse_empty(path)
    refuse_semicolon_csv(path)
    raise InputError(
        path,
        "not a file reefcensus recognises",
        field="format",
        expected="a mesh, GeoTIFF, navigation, calibration or annotation file (or pass --format)",
    )
