"""``reefcensus catalogue add | list | remove | query | export`` and ``reefcensus report
--catalogue``: many runs (sites x years) in one catalogue, a GeoPackage file
(``catalogue.gpkg``, the default) or a PostgreSQL + PostGIS database
(``postgresql://user@host:port/database``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, err
from reefcensus.cli.common import _emit as _emit_markup
from reefcensus.errors import ReefcensusError

catalogue_app = typer.Typer(
    no_args_is_help=True,
    help="Many surveys (sites x years) in one catalogue: GeoPackage or PostGIS.",
)
app.add_typer(catalogue_app, name="catalogue")

CatalogueOpt = Annotated[
    str,
    typer.Option(
        "--catalogue",
        "-c",
        help="catalogue.gpkg (a GeoPackage file) or postgresql://user@host:port/database",
    ),
]


def _emit(result: dict[str, Any], as_json: bool, lines: list[str]) -> None:
    """:func:`reefcensus.cli.common._emit`, the lines taken literally (a ``[`` in a name or
    a table is not rich markup)."""
    _emit_markup(result, as_json, [escape(line) for line in lines])


def _open(url: str, crs: str | None = None, *, create: bool = False):
    """The catalogue, upgraded to this reefcensus's schema where it was older (said on
    stderr)."""
    from reefcensus.catalogue import Catalogue

    cat = Catalogue.open(url, crs=crs, create=create)
    for step in cat.upgraded:
        err.print(f"catalogue {cat.url} upgraded: {step}", highlight=False, markup=False)
    return cat


def _survey_rows(df) -> list[dict[str, Any]]:
    return [
        {k: (v if k != "year" else int(v)) for k, v in rec.items()} for rec in df.to_dict("records")
    ]


@catalogue_app.command("add")
def add(
    run_dir: Annotated[Path, typer.Argument(help="a finished run's folder (reefcensus run)")],
    site: Annotated[
        str | None, typer.Option(help="monitoring site (default: site in survey.toml's \\[survey])")
    ] = None,
    year: Annotated[
        int | None, typer.Option(help="survey year (default: from the survey's date)")
    ] = None,
    manual: Annotated[
        Path | None,
        typer.Option(help="manual counts: points x, y, label in the survey's CRS (.csv/.gpkg)"),
    ] = None,
    crs: Annotated[
        str | None, typer.Option(help="CRS of a new catalogue (EPSG code; default EPSG:4326)")
    ] = None,
    catalogue: CatalogueOpt = "catalogue.gpkg",
    as_json: JsonFlag = False,
) -> None:
    """Add a run as one survey, in one transaction (a run already there changes nothing)."""
    from reefcensus.catalogue.runs import read_run

    # the run is read (and refused) first: a run that cannot be added creates no catalogue
    run = read_run(run_dir, site=site, year=year, manual=manual)
    with _open(catalogue, crs, create=True) as cat:
        result = cat.add_run(run, run_dir)
    rows = ", ".join(f"{n} {k}" for k, n in result["rows"].items())
    line = (
        f"survey {result['survey_id']} ({result['site']}, {result['year']}) added: {rows}"
        if result["added"]
        else f"already in the catalogue as survey {result['survey_id']} "
        f"({result['site']}, {result['year']}): nothing changed"
    )
    _emit({**result, "catalogue": catalogue}, as_json, [line])


@catalogue_app.command("list")
def list_cmd(catalogue: CatalogueOpt = "catalogue.gpkg", as_json: JsonFlag = False) -> None:
    """The surveys in the catalogue."""
    with _open(catalogue) as cat:
        df = cat.surveys()
    rows = _survey_rows(df)
    lines = [
        f"{r['survey_id']:>4}  {r['site']}  {r['year']}  {r['date']}  {r['name']}  "
        f"{', '.join(f'{k} {v}' for k, v in sorted(r['individuals'].items()))}  "
        f"(fingerprint {r['fingerprint'][:12]})"
        for r in rows
    ] or [f"{catalogue}: no surveys"]
    _emit({"catalogue": catalogue, "surveys": rows}, as_json, lines)


@catalogue_app.command("remove")
def remove(
    survey: Annotated[
        str, typer.Argument(help="survey id or (a unique prefix of) its fingerprint")
    ],
    catalogue: CatalogueOpt = "catalogue.gpkg",
    as_json: JsonFlag = False,
) -> None:
    """Remove a survey and all its rows, in one transaction."""
    with _open(catalogue) as cat:
        result = cat.remove(survey)
    rows = ", ".join(f"{n} {k}" for k, n in result["rows"].items())
    _emit(result, as_json, [f"survey {result['survey_id']} removed: {rows}"])


def _polygon(text: str):
    import shapely

    path = Path(text)
    if path.suffix.lower() in (".gpkg", ".geojson", ".json", ".shp") and path.exists():
        import geopandas as gpd

        g = gpd.read_file(path)
        return g.geometry.union_all(), g.crs
    try:
        return shapely.from_wkt(text), None
    except shapely.errors.GEOSException as exc:
        raise ReefcensusError(
            f"--polygon {text!r}: not WKT ({exc}) and not a .gpkg/.geojson file"
        ) from None


@catalogue_app.command("query")
def query(
    what: Annotated[str, typer.Argument(help="densities | individuals | detections")],
    label: Annotated[str | None, typer.Option(help="only this label")] = None,
    polygon: Annotated[
        str | None,
        typer.Option(help="individuals: inside this polygon (WKT, or a .gpkg/.geojson file)"),
    ] = None,
    crs: Annotated[
        str | None,
        typer.Option(help="the polygon's CRS (default: the file's, else the catalogue's)"),
    ] = None,
    verification: Annotated[
        str | None,
        typer.Option(help="detections: only verified | rejected | unverified"),
    ] = None,
    output: Annotated[Path | None, Output(help="write the rows (.csv, or .gpkg)")] = None,
    catalogue: CatalogueOpt = "catalogue.gpkg",
    as_json: JsonFlag = False,
) -> None:
    """Densities per site, year and label with their 95 % intervals; individuals inside a
    polygon; detections per verification status."""
    import pandas as pd

    with _open(catalogue) as cat:
        if what == "densities":
            df = cat.density_summary()
            if label is not None:
                df = df[df["label"] == label]
        elif what == "individuals":
            if polygon is None:
                raise ReefcensusError("catalogue query individuals: give --polygon WKT or FILE")
            shape, file_crs = _polygon(polygon)
            df = cat.individuals_within(shape, crs=crs or file_crs, label=label)
        elif what == "detections":
            if verification not in (None, "verified", "rejected", "unverified"):
                raise ReefcensusError(
                    f"--verification {verification!r}: expected verified, rejected or unverified"
                )
            df = cat.detections_by_verification(verification)
            if label is not None:
                df = df[df["label"] == label]
        else:
            raise ReefcensusError(
                f"catalogue query {what!r}: expected densities, individuals or detections"
            )
    if output is not None:
        if output.suffix.lower() == ".gpkg" and hasattr(df, "geometry"):
            df.to_file(output, layer=what, driver="GPKG", engine="pyogrio")
        else:
            pd.DataFrame(df.drop(columns="geometry", errors="ignore")).to_csv(output, index=False)
    plain = pd.DataFrame(df.drop(columns="geometry", errors="ignore"))
    if "geometry" in df:
        plain["geometry"] = df.geometry.to_wkt()
    rows = plain.to_dict("records")
    _emit(
        {"catalogue": catalogue, "query": what, "rows": rows},
        as_json,
        [plain.to_string(index=False) if len(plain) else "no rows"],
    )


@catalogue_app.command("export")
def export(
    output: Annotated[Path, Output(help="the archive to write (.zip)")],
    fmt: Annotated[str, typer.Option("--format", "-f", help="dwc (Darwin Core Archive)")] = "dwc",
    config: Annotated[
        Path | None,
        typer.Option(help="pipeline.toml whose \\[export] taxa add to those the runs recorded"),
    ] = None,
    catalogue: CatalogueOpt = "catalogue.gpkg",
    as_json: JsonFlag = False,
) -> None:
    """The whole catalogue as a Darwin Core Archive (event core: one event per survey;
    occurrence extension: one per individual) for OBIS and GBIF."""
    from reefcensus.catalogue.darwin_core import export_darwin_core

    if fmt != "dwc":
        raise ReefcensusError(f"--format {fmt!r}: the catalogue exports dwc")
    options: dict[str, Any] = {}
    if config is not None:
        from reefcensus.pipeline.config import load_pipeline_config

        ex = load_pipeline_config(config)[0].export
        options = {
            "taxa": {k: v.model_dump() for k, v in ex.taxa.items()},
            "navigation_accuracy_m": ex.navigation_accuracy_m,
            "creator": ex.creator,
        }
    with _open(catalogue) as cat:
        result = export_darwin_core(cat, output, **options)
    _emit(
        result,
        as_json,
        [
            f"{result['events']} events, {result['occurrences']} occurrences, "
            f"{result['measurements']} measurements (sizes) -> {output}"
        ],
    )


@app.command("report")
def report(
    catalogue: Annotated[
        str,
        typer.Option(
            "--catalogue",
            "-c",
            help="catalogue.gpkg or postgresql://user@host:port/database",
        ),
    ],
    output: Annotated[Path, Output(help="folder for report.html")] = Path("catalogue-report"),
    as_json: JsonFlag = False,
) -> None:
    """An HTML report of a catalogue: its surveys and, per label, the mean density per site
    over the years with 95 % intervals."""
    from reefcensus.catalogue.analysis import write_catalogue_report

    with _open(catalogue) as cat:
        path = write_catalogue_report(cat, output)
    _emit({"report": str(path)}, as_json, [f"report: {path}"])
