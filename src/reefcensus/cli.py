"""``reefcensus`` command line.  Each command parses, validates, calls one API function and
prints a short summary (or, with ``--json``, one JSON object on stdout)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape

from reefcensus import __version__
from reefcensus.errors import ReefcensusError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="Detect, localise, count and map reef animals and habitat.",
)
err = Console(stderr=True)
out = Console()

JsonFlag = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


def _version(value: bool) -> None:
    if value:
        print(f"reefcensus {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Show the version and exit."
        ),
    ] = False,
) -> None:
    """reefcensus: benthic survey images to maps and counts."""


def _emit(result: dict[str, Any], as_json: bool, lines: list[str]) -> None:
    if as_json:
        sys.stdout.write(json.dumps(result, default=str) + "\n")
    else:
        for line in lines:
            out.print(line, highlight=False)


def _fail(exc: Exception) -> None:
    err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False)
    raise typer.Exit(code=2)


def _survey_lines(info: dict[str, Any]) -> list[str]:
    lines = [
        f"[bold]{escape(info['name'])}[/]  CRS {info['crs']} ({info['crs_name']})",
        f"images: {info['images']} with poses ({info['image_files_found']} files found), "
        f"{info['rejected']} rejected",
    ]
    for reason, n in list(info["rejected_reasons"].items())[:5]:
        lines.append(f"  rejected x{n}: {escape(str(reason))}")
    if info["time_span"]:
        ts = info["time_span"]
        lines.append(f"time: {ts['start']} .. {ts['end']} ({ts['duration_s']:.0f} s)")
    if info["extent"]:
        e = info["extent"]
        lines.append(
            f"extent: x {e['xmin']:.2f} .. {e['xmax']:.2f}, "
            f"y {e['ymin']:.2f} .. {e['ymax']:.2f}, z {e['zmin']:.2f} .. {e['zmax']:.2f}"
        )
    for c in info["cameras"]:
        lines.append(
            f"camera {c['camera_id']}: {c['width']} x {c['height']} px, "
            f"f = {c['fx']:.1f}/{c['fy']:.1f}, c = ({c['cx']:.1f}, {c['cy']:.1f})"
        )
    if "mesh" in info:
        m = info["mesh"]
        lines.append(f"mesh: {m['triangles']} triangles, {m['surface_area_m2']:.2f} m^2 surface")
    for key in ("mosaic", "dem"):
        if key in info:
            r = info[key]
            lines.append(
                f"{key}: {r['width']} x {r['height']} px x {r['bands']} band(s), "
                f"{r['resolution_m'][0]:.4g} m/px, nodata {100 * r['nodata_fraction']:.1f} %"
            )
    lines.extend(f"note: {escape(n)}" for n in info["notes"])
    return lines


@app.command()
def info(
    survey: Annotated[Path, typer.Argument(help="survey.toml")],
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Also draw the track over the mosaic (PNG).")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Summarise a survey: images, time span, extent, cameras, mesh, mosaic and DEM."""
    from reefcensus.survey import load_survey

    try:
        loaded = load_survey(survey)
        result = loaded.info()
    except ReefcensusError as exc:
        _fail(exc)
    if plot is not None:
        from reefcensus.report.figures import plot_survey_overview

        result["plot"] = str(plot_survey_overview(loaded, plot))
    _emit(result, as_json, _survey_lines(result))


@app.command()
def inspect(
    file: Annotated[Path, typer.Argument(help="any file reefcensus reads")],
    format: Annotated[str, typer.Option("--format", help="auto, or a format name")] = "auto",
    as_json: JsonFlag = False,
) -> None:
    """Recognise one file (navigation, calibration, mesh, raster, annotations) and summarise it."""
    from reefcensus.survey.inspect import inspect_file

    try:
        result = inspect_file(file, format)
    except ReefcensusError as exc:
        _fail(exc)
    lines = [f"[bold]{escape(str(file))}[/]: {result['kind']} ({result['format']})"]
    for k, v in result.items():
        if k not in ("path", "kind", "format"):
            lines.append(f"  {k}: {escape(str(v))}")
    _emit(result, as_json, lines)


@app.command()
def demo(
    out_dir: Annotated[Path, typer.Argument(help="folder for the demo survey and outputs")] = Path(
        "demo-output"
    ),
    seed: Annotated[int, typer.Option(help="random seed of the synthetic survey")] = 0,
    as_json: JsonFlag = False,
) -> None:
    """Write the embedded synthetic survey and summarise it (the full pipeline comes later)."""
    from reefcensus.report.figures import plot_survey_overview
    from reefcensus.simulate.demo import write_demo_survey
    from reefcensus.survey import load_survey

    toml = write_demo_survey(out_dir / "survey", seed=seed)
    err.print(f"demo survey written to {toml.parent}", highlight=False)
    try:
        loaded = load_survey(toml)
        result = loaded.info()
    except ReefcensusError as exc:
        _fail(exc)
    result["survey_toml"] = str(toml)
    result["plot"] = str(plot_survey_overview(loaded, out_dir / "survey_overview.png"))
    _emit(
        result,
        as_json,
        [f"reefcensus info {toml}", "", *_survey_lines(result), f"figure: {result['plot']}"],
    )


def main() -> None:
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
