"""Pieces every command module shares: the consoles, ``--json`` output and error exit."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape

err = Console(stderr=True)
out = Console()

JsonFlag = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


def _emit(result: dict[str, Any], as_json: bool, lines: list[str]) -> None:
    if as_json:
        sys.stdout.write(json.dumps(result, default=str) + "\n")
    else:
        for line in lines:
            out.print(line, highlight=False, soft_wrap=True)


def _fail(exc: Exception) -> None:
    err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False)
    raise typer.Exit(code=2)


def _read_detections(path: Path):
    import pandas as pd

    from reefcensus.survey import read_annotations

    if path.suffix.lower() == ".parquet":
        return pd.read_parquet(path)
    result = read_annotations(path)
    if len(result.rejected):
        err.print(
            f"{len(result.rejected)} annotation rows rejected while reading {path}", highlight=False
        )
    return result.table
