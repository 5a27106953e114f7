"""Section ``summary`` (no heading, at the top): when, where, the area surveyed, every
label's count with its estimate and interval, and the one density to quote
(:func:`~reefcensus.pipeline.report.sections.density.quoted_densities`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from reefcensus.pipeline.report.html import esc
from reefcensus.pipeline.report.section import Section
from reefcensus.pipeline.report.sections.abundance import estimates
from reefcensus.pipeline.report.sections.density import quoted_densities, quoted_text

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def render(ctx: ReportContext) -> str:
    f = ctx.facts
    when = f"{f.start} to {f.end}" if f.start else "time not recorded"
    where = (
        f"{f.latitude:.5f}°, {f.longitude:.5f}° (WGS84, centre of the images)"
        if f.latitude is not None and f.longitude is not None
        else "place not known"
    )
    area = (
        f"{f.area_m2:.1f} m² imaged (valid area of {f.area_from})"
        if f.area_m2 is not None
        else "area not known (no mosaic or DEM)"
    )
    counts = "; ".join(
        f"{r['label']}: {r['count']} counted, about {r['estimate']:.0f} "
        f"(95 % {r['low']:.0f}–{r['high']:.0f})"
        for r in estimates(ctx)
    )
    quoted = quoted_densities(ctx)
    density = (
        "<b>Density</b> (to quote; <a href='#density'>which and why</a>): "
        + esc("; ".join(f"{k} {quoted_text(q)}, {q['which']}" for k, q in quoted.items()))
        + "."
        if quoted
        else ""
    )
    return (
        f"<p><b>When</b>: {esc(when)}. <b>Where</b>: {esc(where)}; CRS {esc(f.crs)} "
        f"({esc(f.crs_name)}). <b>Area surveyed</b>: {esc(area)}. "
        f"<b>Result</b>: {esc(counts)}. {density}</p>"
    )


SECTION = Section(name="summary", title="", render=render)
