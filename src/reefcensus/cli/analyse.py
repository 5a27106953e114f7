"""``reefcensus complexity | complexity-raster | quadrats | density | stats |
presence-vs-random``: the analyses on localised individuals, rasters and meshes (``sdm``:
:mod:`reefcensus.cli.sdm`)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, _about, _emit, _read_layer, _read_table
from reefcensus.errors import InputError, ReefcensusError


def _load_surface(path: Path):
    """``(kind, payload)``: ("mesh", (vertices, faces)) or ("dem", (array, transform, crs))."""
    from reefcensus.formats.geotiff import open_raster
    from reefcensus.formats.mesh import MESH_SUFFIXES, read_mesh

    if path.suffix.lower() in MESH_SUFFIXES:
        mesh = read_mesh(path)
        return "mesh", (np.asarray(mesh.vertices), np.asarray(mesh.faces))
    try:
        ds = open_raster(path)
    except InputError as exc:  # say that a mesh would do as well
        expected = f"a DEM GeoTIFF, or a mesh ({', '.join(MESH_SUFFIXES)})"
        raise InputError(path, exc.reason, expected=expected) from None
    with ds:
        z = ds.read(1, masked=True).astype(float).filled(np.nan)
        return "dem", (z, ds.transform, ds.crs)


def _window(text: str | None):
    if text is None:
        return None
    try:
        w = tuple(float(v) for v in text.split(","))
        if len(w) != 4 or w[2] <= w[0] or w[3] <= w[1]:
            raise ValueError
    except ValueError:
        raise ReefcensusError(f"--window {text!r}: expected XMIN,YMIN,XMAX,YMAX") from None
    return w


def _floats(text: str | None, option: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
        if not values or min(values) <= 0:
            raise ValueError
    except ValueError:
        raise ReefcensusError(
            f"{option} {text!r}: expected positive numbers, comma separated"
        ) from None
    return values


def _crop_dem(z, transform, w, surface: Path):
    """``(cells, (x_left, y_top))``: the DEM cells of window ``w`` as habtools' ``dem_crop``
    takes them (edges snapped to the nearest grid line), and the crop's north-west corner
    (``w`` None: the whole DEM)."""
    from reefcensus.analyse.habtools import crop_slices

    if transform.b != 0 or transform.d != 0 or transform.e >= 0:
        raise ReefcensusError(f"{surface}: expected a north-up DEM (no rotation)")
    if w is None:
        return z, (transform.c, transform.f)
    left = transform.c
    bottom = transform.f + transform.e * z.shape[0]
    try:
        rows, cols = crop_slices(
            z.shape, abs(transform.a), (w[0] - left, w[1] - bottom, w[2] - left, w[3] - bottom)
        )
    except ValueError:
        raise ReefcensusError(f"{surface}: --window {w} does not overlap the DEM") from None
    origin = (transform.c + cols.start * transform.a, transform.f + rows.start * transform.e)
    return z[rows, cols], origin


ConventionOption = Annotated[
    str,
    typer.Option(
        help="habtools (definitions and defaults of the R package habtools 1.1.1) or exact "
        "(reefcensus' geometric definitions)"
    ),
]


@app.command()
def complexity(
    surface: Annotated[Path, typer.Argument(help="mesh (PLY/OBJ) or DEM (GeoTIFF)")],
    window: Annotated[str | None, typer.Option(help="XMIN,YMIN,XMAX,YMAX (default: all)")] = (None),
    method: Annotated[str, typer.Option(help="DEM rugosity: area (Jenness) or hvar")] = "area",
    L0: Annotated[
        float | None,
        typer.Option(
            "--L0", help="rugosity grain, m (default: DEM cell for area, 5 cells for hvar)"
        ),
    ] = None,
    convention: ConventionOption = "habtools",
    lvec: Annotated[
        str | None, typer.Option(help="fractal dimension scales, m, comma separated")
    ] = None,
    fd_method: Annotated[
        str | None, typer.Option(help="DEM fractal dimension: hvar, area or sd (default: --method)")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Structural complexity of a window: rugosity, height range and std, slope, fractal
    dimension (thesis 6.2), under the habtools or the exact convention."""
    from reefcensus.analyse.complexity import (
        CONVENTIONS,
        dem_to_mesh,
        dem_window_metrics,
        mesh_metrics,
        mesh_window_metrics,
    )
    from reefcensus.analyse.habtools import HABTOOLS_VERSION

    with _about(surface):
        if convention not in CONVENTIONS:
            raise ReefcensusError(f"--convention {convention!r}: expected one of {CONVENTIONS}")
        w = _window(window)
        lv = _floats(lvec, "--lvec")
        kind, data = _load_surface(surface)
        if kind == "mesh":
            v, f = data
            if L0 is not None:
                raise ReefcensusError(
                    f"{surface}: --L0 for a mesh is not supported: habtools decimates the mesh "
                    "to L0 (Rvcg::vcgQEdecim), which reefcensus does not reproduce; leave it "
                    "out to measure at the mesh's own resolution"
                )
            result = mesh_metrics(v, f, w, convention=convention, lvec_m=lv)
            result["method"] = "mesh"
            result["L0_m"] = result["resolution_m"]
        else:
            z, transform, _ = data
            z, origin = _crop_dem(z, transform, w, surface)
            if z.size == 0 or min(z.shape) < 4:
                raise ReefcensusError(f"{surface}: the window holds fewer than 4 x 4 cells")
            result = dem_window_metrics(
                z,
                abs(transform.a),
                method=method,
                L0_m=L0,
                convention=convention,
                lvec_m=lv,
                fd_method=fd_method,
                origin_m=origin,
            )
            v, f = dem_to_mesh(z, transform)
            result["rugosity_surface_area"] = mesh_window_metrics(v, f)["rugosity"]
    result = {k: (float(v) if isinstance(v, np.floating) else v) for k, v in result.items()}
    head = f"convention: {result['convention']}, L0: {result['L0_m']:.6g} m" + (
        f" (habtools {HABTOOLS_VERSION} definitions)" if result["convention"] == "habtools" else ""
    )
    _emit(
        result,
        as_json,
        [head, *(f"{k}: {v}" for k, v in result.items() if k not in ("convention", "L0_m"))],
    )


@app.command("complexity-raster")
def complexity_raster(
    surface: Annotated[Path, typer.Argument(help="mesh (PLY/OBJ) or DEM (GeoTIFF)")],
    output: Annotated[Path, Output(help="multi-band GeoTIFF")],
    sizes: Annotated[str, typer.Option(help="quadrat sides, m, comma separated")] = (
        "0.6,0.8,1.0,1.2,1.4,1.6"
    ),
    step: Annotated[
        float, typer.Option(help="grid step, m (a DEM: a whole number of its cells)")
    ] = 0.1,
    metric: Annotated[str, typer.Option(help="rugosity, height_range or height_std")] = (
        "rugosity"
    ),
    method: Annotated[str, typer.Option(help="DEM rugosity: area (Jenness) or hvar")] = "area",
    L0: Annotated[
        float | None,
        typer.Option("--L0", help="DEM rugosity grain, m (default: DEM cell for area, 5 for hvar)"),
    ] = None,
    convention: ConventionOption = "habtools",
    window: Annotated[str | None, typer.Option(help="XMIN,YMIN,XMAX,YMAX (default: all)")] = (None),
    crs: Annotated[str | None, typer.Option(help="CRS of a mesh (DEMs carry theirs)")] = None,
    as_json: JsonFlag = False,
) -> None:
    """A metric on moving quadrats of several sizes, one band per size (thesis: 3 m every
    0.5 m; 0.6-1.6 m every 0.1 m).  From a DEM every value is the `complexity` metric of its
    quadrat, on the DEM's grid (step a whole number of cells, same origin); from a mesh, on a
    grid whose origin is a whole multiple of the step."""
    from affine import Affine
    from rasterio.transform import from_origin

    from reefcensus.analyse.complexity import (
        CONVENTIONS,
        bin_mesh,
        complexity_rasters,
        dem_complexity_rasters,
        snapped_bounds,
    )
    from reefcensus.crs import parse_crs
    from reefcensus.report.writers import write_band_stack

    with _about(surface):
        if convention not in CONVENTIONS:
            raise ReefcensusError(f"--convention {convention!r}: expected one of {CONVENTIONS}")
        size_list = _floats(sizes, "--sizes") or []
        kind, data = _load_surface(surface)
        w = _window(window)
        L0_used: float | None = None
        if kind == "mesh":
            v, f = data
            out_crs = parse_crs(crs) if crs else None
            bounds = snapped_bounds(
                w
                or (
                    float(v[:, 0].min()),
                    float(v[:, 1].min()),
                    float(v[:, 0].max()),
                    float(v[:, 1].max()),
                ),
                step,
            )
            layers = complexity_rasters(bin_mesh(v, f, bounds, step), step, size_list, metric)
            transform = from_origin(bounds[0], bounds[3], step, step)
            used = "mesh (3D area / projected area)"
        else:
            z, transform, ds_crs = data
            out_crs = parse_crs(crs) if crs else parse_crs(ds_crs.to_wkt())
            if w is not None:
                from rasterio.windows import from_bounds

                win = from_bounds(*w, transform=transform).round_offsets().round_lengths()
                r0, c0 = max(int(win.row_off), 0), max(int(win.col_off), 0)
                z = z[r0 : r0 + int(win.height), c0 : c0 + int(win.width)]
                transform = transform * Affine.translation(c0, r0)
            layers, m, L0_used = dem_complexity_rasters(
                z,
                abs(transform.a),
                step,
                size_list,
                metric,
                method=method,
                L0_m=L0,
                convention=convention,
            )
            transform = transform * Affine.scale(m)  # the DEM's grid, m cells a step
            used = f"convention {convention}, method {method}, L0 {L0_used:g} m"
        write_band_stack(
            output, layers, transform, out_crs, [f"{metric} {s:g} m quadrats" for s in size_list]
        )
    with warnings.catch_warnings():  # a band with no whole quadrat is all NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        stats = [
            {"size_m": s, "mean": float(np.nanmean(layer)), "min": float(np.nanmin(layer))}
            for s, layer in zip(size_list, layers, strict=True)
        ]
    result = {
        "output": str(output),
        "metric": metric,
        "convention": convention if kind == "dem" else "mesh",
        "method": method if kind == "dem" else "mesh",
        "L0_m": L0_used,
        "origin": [transform.c, transform.f],
        "step_m": abs(transform.a),
        "bands": stats,
        "width": int(layers.shape[2]),
        "height": int(layers.shape[1]),
    }
    _emit(
        result,
        as_json,
        [
            f"{output}: {metric}, {len(size_list)} bands "
            f"({layers.shape[2]} x {layers.shape[1]} cells of {abs(transform.a):g} m "
            f"from ({transform.c:.6f}, {transform.f:.6f})); {used}",
            *(f"  {b['size_m']:g} m: mean {b['mean']:.4f}" for b in stats),
        ],
    )


@app.command()
def quadrats(
    raster: Annotated[Path, typer.Argument(help="mosaic or DEM whose data defines the valid area")],
    output: Annotated[Path, Output(help="quadrats .gpkg")],
    grid: Annotated[float | None, typer.Option(help="regular grid of squares of this side, m")] = (
        None
    ),
    random: Annotated[int | None, typer.Option(help="this many random rectangles")] = None,
    size: Annotated[str, typer.Option(help="random rectangle WIDTHxHEIGHT, m")] = "2x25",
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    as_json: JsonFlag = False,
) -> None:
    """Virtual quadrats inside the surveyed area (a quadrat must lie wholly inside)."""
    from reefcensus.analyse.quadrats import grid_quadrats, random_quadrats, valid_area
    from reefcensus.crs import parse_crs
    from reefcensus.formats.geotiff import open_raster

    with _about(raster):
        with open_raster(raster) as ds:
            crs = parse_crs(ds.crs.to_wkt())
        valid = valid_area(raster)
        if (grid is None) == (random is None):
            raise ReefcensusError("give one of --grid SIZE or --random N")
        if grid is not None:
            table, rejected = grid_quadrats(valid.bounds, grid, valid)
            redrawn = len(rejected)
        else:
            w, h = (float(v) for v in size.lower().split("x"))
            table, redrawn = random_quadrats(
                valid, int(random or 0), w, h, rng=np.random.default_rng(seed)
            )
        import geopandas as gpd

        from reefcensus.report.writers import GPKG_VERSION

        gdf = gpd.GeoDataFrame(table, geometry="geometry", crs=crs)
        output.parent.mkdir(parents=True, exist_ok=True)
        gdf.to_file(output, layer="quadrats", driver="GPKG", engine="pyogrio", VERSION=GPKG_VERSION)
    result = {
        "quadrats": len(table),
        "rejected_or_redrawn": int(redrawn),
        "valid_area_m2": float(valid.area),
        "output": str(output),
    }
    _emit(
        result,
        as_json,
        [
            f"{len(table)} quadrats -> {output} ({redrawn} rejected/redrawn; "
            f"valid area {valid.area:.1f} m^2)"
        ],
    )


@app.command()
def density(
    quadrats_file: Annotated[Path, typer.Argument(help="quadrats .gpkg")],
    points: Annotated[Path, typer.Argument(help="individuals or detections (.gpkg/.csv/...)")],
    label: Annotated[str | None, typer.Option(help="keep only this label")] = None,
    output: Annotated[Path | None, Output(help="densities .csv")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Counts and densities (m^-2) per quadrat."""

    from reefcensus.analyse.quadrats import count_in_quadrats

    with _about(quadrats_file, points):
        q = _read_layer(quadrats_file, "quadrats", "quadrats from `reefcensus quadrats`")
        pts = _read_table(points)
        if "status" in pts:
            pts = pts[pts["status"] == "hit"]
        if label is not None and "label" in pts:
            pts = pts[pts["label"] == label]
        table = count_in_quadrats(q, pts)
    if output is not None:
        table.to_csv(output, index=False)
    d = table["density_per_m2"]
    result = {
        "quadrats": len(table),
        "individuals": int(table["count"].sum()),
        "density_mean": float(d.mean()),
        "density_se": float(d.std() / np.sqrt(len(d))) if len(d) > 1 else None,
        "output": str(output) if output else None,
    }
    _emit(
        result,
        as_json,
        [f"{len(table)} quadrats: mean density {d.mean():.4f} m^-2 (SE {result['density_se']})"],
    )


@app.command()
def stats(
    table: Annotated[
        Path | None, typer.Argument(help="per-quadrat table (.csv); or give --catalogue")
    ] = None,
    catalogue: Annotated[
        str | None,
        typer.Option(
            "--catalogue",
            "-c",
            help="analyse a catalogue's surveys (catalogue.gpkg or postgresql://...)",
        ),
    ] = None,
    label: Annotated[str | None, typer.Option(help="with --catalogue: only this label")] = None,
    value: Annotated[str, typer.Option(help="column to analyse")] = "density_per_m2",
    site: Annotated[str | None, typer.Option(help="site column (ANOVA, summaries)")] = None,
    year: Annotated[str | None, typer.Option(help="year column (ANOVA, summaries)")] = None,
    automated: Annotated[str | None, typer.Option(help="automated count column")] = None,
    manual: Annotated[str | None, typer.Option(help="manual count column")] = None,
    output: Annotated[Path | None, Output(help="folder for tables and the trend plot")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Mean and SE per site and year, automated vs manual (paired t-test), and a two-way
    Site x Year ANOVA (thesis 4.5.3), with the trend plot (thesis Fig. 4.8): of a per-quadrat
    table, or of every survey in a catalogue (per label; manual counts where added)."""
    from reefcensus.analyse.quadrats import anova_site_year, compare_counts, mean_se

    if (table is None) == (catalogue is None):
        raise ReefcensusError("give a per-quadrat TABLE or --catalogue URL (one of them)")
    if catalogue is not None:
        _catalogue_stats(catalogue, label, value, output, as_json)
        return
    assert table is not None
    with _about(table):
        df = _read_table(table)
        result: dict[str, Any] = {}
        lines = []
        if automated and manual:
            result["automated_vs_manual"] = compare_counts(df[automated], df[manual])
            c = result["automated_vs_manual"]
            lines.append(
                f"automated vs manual: mean error {c['mean_error']:.3f}, paired t "
                f"{c['t']:.3f}, p {c['p']:.3g} (n {c['n']})"
            )
        if site and year:
            summary = mean_se(df, value, [site, year])
            aov = anova_site_year(df, value, site, year)
            result["summary"] = summary.to_dict("records")
            result["anova"] = aov.reset_index().rename(columns={"index": "term"}).to_dict("records")
            lines += [summary.to_string(index=False), aov.to_string()]
            if output is not None:
                output.mkdir(parents=True, exist_ok=True)
                summary.to_csv(output / "summary.csv", index=False)
                aov.to_csv(output / "anova.csv")
                from reefcensus.report.figures import plot_trend

                result["plot"] = str(plot_trend(summary, site, year, output / "trend.png"))
        if not result:
            raise ReefcensusError(
                "nothing to do: give --site and --year, or --automated and --manual"
            )
    _emit(result, as_json, lines)


def _catalogue_stats(
    url: str, label: str | None, value: str, output: Path | None, as_json: bool
) -> None:
    from reefcensus.catalogue import Catalogue
    from reefcensus.catalogue.analysis import catalogue_stats

    with Catalogue.open(url, create=False) as cat:
        result = catalogue_stats(cat, label=label, value=value, output=output)
    lines = []
    for lab, entry in result["labels"].items():
        lines.append(f"{lab}: mean {value} per site and year (SE, quadrats)")
        lines += [
            f"  {r['site']} {r['year']}: {r['mean']:.4f} (SE {r['se']:.4f}, n {r['n']})"
            if r["se"] is not None
            else f"  {r['site']} {r['year']}: {r['mean']:.4f} (n {r['n']})"
            for r in entry["summary"]
        ]
        if entry["anova"] is not None:
            lines.append(f"  ANOVA {entry['anova_model']}:")
            lines += [
                f"    {a['term']}: F {a['F']:.3f}, p {a['PR(>F)']:.3g}"
                for a in entry["anova"]
                if a["F"] is not None
            ]
        else:
            lines.append(f"  no ANOVA: {entry['anova_model']}")
        c = entry.get("automated_vs_manual")
        if c:
            lines.append(
                f"  automated vs manual: mean error {c['mean_error']:.3f}, paired t "
                f"{c['t']:.3f}, p {c['p']:.3g} (n {c['n']})"
            )
    _emit({"catalogue": url, **result}, as_json, lines)


@app.command("presence-vs-random")
def presence_random(
    raster: Annotated[Path, typer.Argument(help="complexity raster (bands = metrics/sizes)")],
    points: Annotated[Path, typer.Argument(help="presences with x, y")],
    min_distance: Annotated[
        float, typer.Option(help="random points at least this far from a presence, m")
    ] = 0.5,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    output: Annotated[Path | None, Output(help="folder for the table and plot")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Complexity at presences vs random points, Welch's t-test per band (thesis Fig. 6.1)."""
    from reefcensus.analyse.quadrats import presence_vs_random

    with _about(raster, points):
        pts = _read_table(points)
        xy = pts[["x", "y"]].to_numpy(float)
        table = presence_vs_random(
            str(raster),
            xy[np.isfinite(xy).all(axis=1)],
            min_distance_m=min_distance,
            rng=np.random.default_rng(seed),
        )
    result: dict[str, Any] = {"tests": table.to_dict("records")}
    if output is not None:
        output.mkdir(parents=True, exist_ok=True)
        table.to_csv(output / "presence_vs_random.csv", index=False)
        from reefcensus.report.figures import plot_presence_random

        result["plot"] = str(plot_presence_random(table, output / "presence_vs_random.png"))
    _emit(result, as_json, [table.to_string(index=False)])
