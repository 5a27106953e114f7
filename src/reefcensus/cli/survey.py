"""``reefcensus info | inspect | check-attitude``: what a survey and its files hold."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, SurveyArg, _emit, _read_detections
from reefcensus.errors import ReefcensusError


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
    checks = info.get("pose_checks", {})
    if "reference_check" in checks:
        rc = checks["reference_check"]
        lines.append(
            f"camera poses vs their GPS references: {rc['cameras']} cameras, median "
            f"{rc['median_m']:.2f} m (horizontal {rc['median_horizontal_m']:.2f} m, vertical "
            f"{rc['median_vertical_m']:+.2f} m), max {rc['max_m']:.2f} m"
            if rc.get("cameras")
            else f"camera poses vs their GPS references: not compared ({rc.get('note')})"
        )
    for r in checks.get("rig", []):
        baseline = r["placed_baseline_m"]
        lines.append(
            f"rig sensor {r['sensor']} ({escape(r['label'])}) on {r['master_sensor']}: "
            + (
                f"<location> {r['location_norm']:.4g} chunk units x scale {r['scale']:.4g} = "
                if "location_norm" in r
                else "offset "
            )
            + f"{r['location_norm_m']:.4f} m, placed baseline "
            + ("-" if baseline is None else f"{baseline:.4f} m")
            + f" over {r['pairs']} pairs"
        )
    lines.extend(f"note: {escape(n)}" for n in info["notes"])
    return lines


#: the format names of the registry (formats/registry.py; a test keeps them equal)
FORMAT_NAMES = (
    "acfr biigle coco coco-results colmap csv geotiff mesh metashape opencv oplab parquet points "
    "squidle viame yolo"
)
FORMAT_HELP = f"auto, or a format name: {', '.join(FORMAT_NAMES.split())}"


@app.command()
def info(
    survey: SurveyArg,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Also draw the track over the mosaic (PNG).")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Summarise and check a survey: images, time span, extent, cameras, mesh, mosaic, DEM.

    The checks (units, signs, offsets) are listed as warnings; an error exits 2."""
    from reefcensus.survey import load_survey
    from reefcensus.survey.checks import check_survey, raise_first_error

    loaded = load_survey(survey)
    result = loaded.info()
    findings = check_survey(loaded)
    result["checks"] = [f.as_dict() for f in findings]
    if plot is not None:
        from reefcensus.report.figures import plot_survey_overview

        result["plot"] = str(plot_survey_overview(loaded, plot))
    lines = _survey_lines(result)
    lines += [f"{f.level}: {escape(f.message)}" for f in findings if f.level == "warning"]
    _emit(result, as_json, lines)
    raise_first_error(findings, survey)  # after the summary: exit 2 with the first error


@app.command()
def inspect(
    file: Annotated[Path, typer.Argument(help="any file reefcensus reads")],
    format: Annotated[str, typer.Option("--format", help=FORMAT_HELP)] = "auto",
    crs: Annotated[
        str | None,
        typer.Option("--crs", help="survey CRS: georeferenced Metashape poses are put in it"),
    ] = None,
    time_format: Annotated[
        str | None,
        typer.Option("--time-format", help="navigation CSV: unix or iso8601 (default: guessed)"),
    ] = None,
    columns: Annotated[
        str | None,
        typer.Option(
            "--columns", help="navigation CSV column mapping: field=column,... (as in survey.toml)"
        ),
    ] = None,
    angles: Annotated[
        str | None, typer.Option("--angles", help="navigation CSV: degrees or radians")
    ] = None,
    image_size: Annotated[
        str | None, typer.Option("--image-size", help="WIDTHxHEIGHT for files without one")
    ] = None,
    deep: Annotated[
        bool, typer.Option("--deep", help="rasters: decode every block (finds corrupt tiles)")
    ] = False,
    chunk: Annotated[
        str | None,
        typer.Option("--chunk", help="Metashape file with several chunks: the label to read"),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Recognise one file (navigation, calibration, mesh, raster, annotations) and summarise it."""
    from reefcensus.formats.inspect import inspect_file

    mapping = None
    if columns:
        pairs = [item.split("=", 1) for item in columns.split(",") if item.strip()]
        if any(len(p) != 2 for p in pairs):
            raise ReefcensusError(f"--columns {columns!r}: expected field=column,...")
        mapping = {k.strip(): v.strip() for k, v in pairs}
    size = None
    if image_size:
        try:
            w, h = (int(v) for v in image_size.lower().split("x"))
        except ValueError:
            raise ReefcensusError(f"--image-size {image_size!r}: expected WIDTHxHEIGHT") from None
        size = (w, h)
    result = inspect_file(
        file,
        format,
        crs=crs,
        time_format=time_format,
        columns=mapping,
        angles=angles,
        image_size=size,
        deep=deep,
        chunk=chunk,
    )
    lines = [f"[bold]{escape(str(file))}[/]: {result['kind']} ({result['format']})"]
    for k, v in result.items():
        if k not in ("path", "kind", "format"):
            lines.append(f"  {k}: {escape(str(v))}")
    _emit(result, as_json, lines)


@app.command("check-attitude")
def check_attitude(
    survey: SurveyArg,
    detections: Annotated[Path, typer.Argument(help="repeat detections of the same targets")],
    group: Annotated[str, typer.Option(help="column naming the target of each detection")] = (
        "track_id"
    ),
    as_json: JsonFlag = False,
) -> None:
    """Compare attitude conventions: which one makes repeat views of a target agree best."""
    from reefcensus.localise import compare_conventions
    from reefcensus.survey import load_survey

    s = load_survey(survey)
    table = compare_conventions(_read_detections(detections), s, group=group)
    rows = table.to_dict("records")
    result = {"best": rows[0]["convention"] if rows else None, "conventions": rows}
    lines = [
        f"{r['convention']:<28} spread {r['mean_spread_m']:.4f} m over {r['targets']} "
        f"targets ({r['hits']} hits)"
        for r in rows
    ]
    _emit(result, as_json, [f"best: {result['best']}", *lines])
