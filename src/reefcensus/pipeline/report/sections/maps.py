"""Section ``maps``: every map of the run, in the survey CRS, and the per-quadrat table.

The maps come from the sections that own them (their ``*_maps(ctx)`` functions), in the
order of ``MAPS``."""

from __future__ import annotations

from typing import TYPE_CHECKING

from reefcensus.pipeline.report.html import Figure, figure, slug
from reefcensus.pipeline.report.section import Section
from reefcensus.pipeline.report.sections import density, habitat, validation

if TYPE_CHECKING:
    from collections.abc import Callable

    from reefcensus.pipeline.report.context import ReportContext


def survey_maps(ctx: ReportContext) -> list[Figure]:
    """The vehicle's track, and the localised detections with their individuals."""
    from reefcensus.report.figures import plot_individuals_map, plot_survey_overview

    out = ctx.out
    overview = plot_survey_overview(ctx.survey, out / "fig_overview.png")
    individuals = plot_individuals_map(
        ctx.read_parquet("localised.parquet"),
        ctx.read_parquet("individuals.parquet"),
        out / "fig_individuals.png",
        mosaic_path=ctx.survey.mosaic_path,
    )
    return [
        Figure("Survey: the vehicle's track over the mosaic, coloured by time", overview),
        Figure(
            "Localised detections (dots) and the individuals they were aggregated into (rings)",
            individuals,
        ),
    ]


def label_individual_maps(ctx: ReportContext) -> list[Figure]:
    """Each label's individuals with their ids (individuals.parquet's ``individual_id``) and
    p_real, over its localised detections."""
    from reefcensus.report.run_figures import plot_label_individuals

    loc, ind = ctx.read_parquet("localised.parquet"), ctx.read_parquet("individuals.parquet")
    figs = []
    for label in sorted(ind["label"].astype(str).unique()):
        path = plot_label_individuals(
            loc,
            ind,
            label,
            ctx.out / f"fig_individuals_{slug(label)}.png",
            mosaic_path=ctx.survey.mosaic_path,
        )
        caption = (
            f"{label}: each individual (ring) with its id in individuals.parquet/.gpkg, "
            "coloured by p_real, the probability that it is real (white: the method gives "
            "none), over its localised detections (dots)"
        )
        figs.append(Figure(caption, path))
    return figs


#: the maps, in the order shown
MAPS: list[Callable[[ReportContext], list[Figure]]] = [
    survey_maps,
    label_individual_maps,
    validation.detection_maps,
    habitat.cover_maps,
    density.density_maps,
    habitat.raster_maps,
]


def render(ctx: ReportContext) -> str:
    figures = "".join(figure(f) for maps in MAPS for f in maps(ctx))
    return (
        "<p>Every map is in the survey CRS (Easting and Northing in metres), with "
        "a scale bar and a north arrow (grid north). Click a map for its full size.</p>"
        f"{figures}{density.quadrat_table(ctx)}"
    )


SECTION = Section(name="maps", title="Maps", render=render)
