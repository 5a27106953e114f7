"""Section ``figures``: the figures that are not maps (the detector's scores, detector curves,
segmentation IoU, abundance posteriors, hypotheses), from the sections that own them, in the
order of ``FIGURES``."""

from __future__ import annotations

from typing import TYPE_CHECKING

from reefcensus.pipeline.report.html import Figure, figure
from reefcensus.pipeline.report.section import Section
from reefcensus.pipeline.report.sections import abundance, habitat, validation

if TYPE_CHECKING:
    from collections.abc import Callable

    from reefcensus.pipeline.report.context import ReportContext


def score_figures(ctx: ReportContext) -> list[Figure]:
    """The histogram of the kept detections' scores with the run's score threshold."""
    import pandas as pd

    from reefcensus.report.run_figures import plot_score_histogram

    det = ctx.read_parquet("detections.parquet")
    if not len(det) or "score" not in det or not pd.to_numeric(det["score"]).notna().any():
        return []
    threshold = ctx.config.detections.score_threshold
    path = plot_score_histogram(det, threshold, ctx.out / "fig_scores.png")
    caption = (
        f"The detector's scores of the detections kept, by label, and the score threshold "
        f"{threshold:g} (dashed; detections below it are not kept): scores piled against "
        "the threshold mean that a lower threshold would add many detections"
    )
    return [Figure(caption, path)]


#: the figures, in the order shown
FIGURES: list[Callable[[ReportContext], list[Figure]]] = [
    score_figures,
    validation.detector_figures,
    habitat.iou_figures,
    abundance.posterior_figures,
    abundance.hypotheses_figures,
]


def render(ctx: ReportContext) -> str | None:
    figs = [f for make in FIGURES for f in make(ctx)]
    return "".join(figure(f) for f in figs) or None


SECTION = Section(name="figures", title="Figures", render=render)
