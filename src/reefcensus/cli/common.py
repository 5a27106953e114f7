"""Pieces every command module shares: the consoles, the shared option types, ``--json``
output and the readers of the tables that several commands take."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape

from reefcensus.errors import ReefcensusError

err = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)

JsonFlag = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
SurveyArg = Annotated[Path, typer.Argument(help="survey.toml")]


def Output(help: str) -> Any:
    """The ``-o/--output`` option, with this command's help text."""
    return typer.Option("-o", "--output", help=help)


def err_line(message: str) -> None:
    """One ``error:`` line on stderr, never wrapped (a log keeps it whole)."""
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)


def json_safe(value: Any) -> Any:
    """Plain JSON types: NaN and infinities become null (JSON has no NaN), numpy scalars and
    arrays become numbers and lists, anything else its string."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str):  # numpy
        return json_safe(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    try:
        import pandas as pd

        if pd.isna(value):
            return None
    except (TypeError, ValueError):
        pass
    return str(value)


def _emit(result: dict[str, Any], as_json: bool, lines: list[str]) -> None:
    if as_json:
        sys.stdout.write(json.dumps(json_safe(result), allow_nan=False) + "\n")
    else:
        for line in lines:
            out.print(line, highlight=False, soft_wrap=True)


@contextmanager
def _about(*inputs: object) -> Iterator[None]:
    """Errors that pandas, numpy or a parser raise on the user's inputs (a missing column, a
    value that is not a number), as one error naming those inputs."""
    try:
        yield
    except ReefcensusError:
        raise
    except KeyError as exc:
        names = ", ".join(str(i) for i in inputs if i is not None) or "input"
        raise ReefcensusError(f"{names}: no column or key {exc.args[0]!r}") from exc
    except ValueError as exc:
        names = ", ".join(str(i) for i in inputs if i is not None) or "input"
        raise ReefcensusError(f"{names}: {exc}") from exc


def _read_detections(path: Path):
    from reefcensus.formats import read_annotations

    result = read_annotations(path)
    _say_rejected(len(result.rejected), path)
    return result.table


def _say_rejected(n: int, path: Path) -> None:
    if n:
        err.print(f"{n} annotation rows rejected while reading {path}", highlight=False)


def _detection_pieces(path: Path):
    """The detections of a file in pieces (a point CSV is read a piece at a time; any other
    format whole), and a function giving the number of rows rejected once they are read."""
    from reefcensus.formats import read_annotations, resolve
    from reefcensus.formats.points import iter_point_csv
    from reefcensus.formats.tables import Rejects

    if path.exists() and resolve(path, "annotations").name == "points":
        rejects = Rejects(path)
        return iter_point_csv(path, rejects), lambda: len(rejects)
    result = read_annotations(path)
    return iter([result.table]), lambda: len(result.rejected)


def _must_be_file(path: Path, what: str) -> None:
    if not path.exists():
        raise ReefcensusError(f"{path}: file not found (expected {what})")
    if path.is_dir():
        raise ReefcensusError(f"{path}: is a folder (expected {what})")


def _read_table(path: Path):
    import geopandas as gpd
    import pandas as pd

    suffix = path.suffix.lower()
    if not path.exists():
        raise ReefcensusError(f"{path}: file not found")
    if suffix == ".parquet":
        return pd.read_parquet(path)
    if suffix == ".csv":
        return pd.read_csv(path)
    if suffix == ".gpkg":
        import pyogrio

        layers = [name for name, _ in pyogrio.list_layers(path)]
        layer = "localised" if "localised" in layers else layers[0]
        return pd.DataFrame(gpd.read_file(path, layer=layer).drop(columns="geometry"))
    raise ReefcensusError(f"{path}: expected a .gpkg, .parquet or .csv localised table")


def _read_layer(path: Path, layer: str, what: str):
    """One layer of a GeoPackage, or an error naming the file and what was expected."""
    import geopandas as gpd
    import pyogrio

    _must_be_file(path, what)
    try:
        layers = [name for name, _ in pyogrio.list_layers(path)]
    except pyogrio.errors.DataSourceError:
        raise ReefcensusError(f"{path}: not a GeoPackage (expected {what})") from None
    if layer not in layers:
        raise ReefcensusError(f"{path}: no layer '{layer}' (expected {what}; it has {layers})")
    return gpd.read_file(path, layer=layer)
