"""Section ``density``: the density to quote for each label (:func:`quoted_densities`), the
mean quadrat density with its t interval, and the abundance estimate over the area surveyed;
the per-quadrat maps and the sortable per-quadrat table (shown under Maps).

Densities are shown to two significant digits: a survey of tens of animals does not know a
density to four decimals."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pandas as pd

from reefcensus.pipeline.report.html import Figure, esc, sig, slug, table
from reefcensus.pipeline.report.section import Section
from reefcensus.pipeline.report.sections.abundance import estimates

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def density_rows(densities: pd.DataFrame) -> list[dict]:
    """Per label: the mean quadrat density with its t-based 95 % interval."""
    from reefcensus.stats import mean_interval

    return [
        {"label": str(k), **mean_interval(g["density_per_m2"].to_numpy(float))}
        for k, g in densities.groupby("label")
    ]


#: why the density over the area surveyed is the one to quote (said in the report)
WHY_AREA = (
    "the abundance estimate over the whole area surveyed: it counts every individual "
    "(also those in the partial quadrats at the edges), its estimate and interval are the "
    "abundance's (corrected for missed and false detections where the model or a verified "
    "set measured them), and it does not assume that neighbouring quadrats are independent "
    "(they are not: the t interval of the quadrat mean is too narrow)"
)
WHY_QUADRATS = "the mean of the quadrat densities (the area surveyed is not known)"


def quoted_densities(ctx: ReportContext) -> dict[str, dict[str, Any]]:
    """Label -> the one density to quote (``value``, ``low``, ``high`` per m², ``which``):
    the abundance estimate over the area surveyed where that area is known, else the mean
    quadrat density with its t interval; labels with neither are left out."""
    out: dict[str, dict[str, Any]] = {}
    for r in estimates(ctx):
        if "density" in r:
            out[r["label"]] = {
                "value": r["density"],
                "low": r["density_low"],
                "high": r["density_high"],
                "which": "over the area surveyed",
            }
    found = quadrat_densities(ctx)
    if found is not None:
        for r in density_rows(found[0]):
            if r["label"] not in out:
                out[r["label"]] = {
                    "value": r["mean"],
                    "low": r["low"],
                    "high": r["high"],
                    "which": "mean of the quadrats",
                }
    return out


def quoted_text(q: dict[str, Any]) -> str:
    """ "0.49 per m² (95 % 0.40–0.58)"."""
    return f"{sig(q['value'])} per m² (95 % {sig(q['low'])}–{sig(q['high'])})"


def quadrat_densities(ctx: ReportContext) -> tuple[pd.DataFrame, Any] | None:
    """``densities.csv`` and the quadrat polygons (``quadrats.gpkg``), read once; none
    without quadrats or without a row."""
    return ctx.once(_quadrat_densities)


def _quadrat_densities(ctx: ReportContext) -> tuple[pd.DataFrame, Any] | None:
    densities_path = ctx.out / "densities.csv"
    if not (densities_path.exists() and (ctx.out / "quadrats.gpkg").exists()):
        return None
    d = pd.read_csv(densities_path)
    if not len(d):
        return None
    import geopandas as gpd

    return d, gpd.read_file(ctx.out / "quadrats.gpkg", layer="quadrats")


def density_maps(ctx: ReportContext) -> list[Figure]:
    """Each label's density in each quadrat, over the mosaic."""
    from reefcensus.report.figures import plot_quadrat_density

    found = quadrat_densities(ctx)
    if found is None:
        return []
    d, q = found
    maps = []
    for label, g in d.groupby("label"):
        layer = q.merge(g[["quadrat_id", "count", "density_per_m2"]], on="quadrat_id")
        path = plot_quadrat_density(
            layer,
            ctx.out / f"fig_density_{slug(str(label))}.png",
            label=str(label),
            background=ctx.survey.mosaic_path,
        )
        caption = (
            f"{label}: density in each quadrat (individuals per m², colour bar), over the mosaic"
        )
        maps.append(Figure(caption, path))
    return maps


def quadrat_table(ctx: ReportContext) -> str:
    """Every quadrat's centre, count and density of each label (folded away)."""
    found = quadrat_densities(ctx)
    if found is None:
        return ""
    d, q = found
    c = q.geometry.centroid
    centre = pd.DataFrame({"quadrat_id": q["quadrat_id"], "x": c.x, "y": c.y})
    wide = d.pivot_table(
        index="quadrat_id", columns="label", values=["count", "density_per_m2"], aggfunc="first"
    )
    wide.columns = [f"{label} {'n' if v == 'count' else 'per m²'}" for v, label in wide.columns]
    t = centre.merge(wide.reset_index(), on="quadrat_id")
    cols = list(t.columns)
    rows = [
        [
            v if k == "quadrat_id" else (f"{v:.2f}" if k in ("x", "y") else f"{v:g}")
            for k, v in r.items()
        ]
        for r in t.to_dict("records")
    ]
    return (
        f"<details><summary>Per-quadrat table ({len(t)} quadrats; also "
        "<a href='densities.csv'>densities.csv</a>, and the polygons with each label's count "
        "and density in <a href='quadrats.gpkg'>quadrats.gpkg</a>, layer densities)</summary>"
        + table(
            ["quadrat", "centre x (m)", "centre y (m)", *cols[3:]],
            rows,
            set(range(1, len(cols))),
            sortable=True,
        )
        + "</details>"
    )


def render(ctx: ReportContext) -> str:
    found = quadrat_densities(ctx)
    parts = []
    quoted = quoted_densities(ctx)
    if quoted:
        which = {q["which"] for q in quoted.values()}
        why = WHY_AREA if "over the area surveyed" in which else WHY_QUADRATS
        parts.append(
            "<p class='quote'><b>The density to quote</b>: "
            + "; ".join(f"{esc(k)} {esc(quoted_text(q))}" for k, q in quoted.items())
            + f". It is {esc(why)}.</p>"
        )
    with_area = [r for r in estimates(ctx) if "density" in r]
    if with_area:
        parts.append(
            table(
                ["label", "over the area surveyed (per m²)", "95 % interval"],
                [
                    [
                        r["label"],
                        sig(r["density"]),
                        f"{sig(r['density_low'])} – {sig(r['density_high'])}",
                    ]
                    for r in with_area
                ],
                numeric={1, 2},
            )
        )
        parts.append(
            f"<p>The abundance estimate and its interval divided by the area surveyed "
            f"({ctx.facts.area_m2:.1f} m²).</p>"
        )
    if found is not None:
        parts.append(
            table(
                ["label", "quadrats", "mean per quadrat", "95 % CI (t)", "SD", "SE"],
                [
                    [
                        r["label"],
                        r["n"],
                        sig(r["mean"]),
                        f"{sig(r['low'])} – {sig(r['high'])}",
                        sig(r["sd"]),
                        sig(r["se"]),
                    ]
                    for r in density_rows(found[0])
                ],
                numeric={1, 2, 3, 4, 5},
            )
        )
        parts.append(
            "<p>Mean of the quadrat densities with the t-based 95 % interval "
            "(mean ± t<sub>0.975, n−1</sub> · SD / √n): how density varies between quadrats; "
            "it counts the detections as they are and treats the quadrats as independent.</p>"
        )
    if not parts:
        parts.append("<p>No quadrats (no mosaic or DEM, or quadrats.grid_m unset).</p>")
    return "".join(parts)


SECTION = Section(name="density", title="Density (individuals per m²)", render=render)
