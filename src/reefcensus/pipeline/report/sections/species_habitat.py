"""Section ``species-habitat``: the species-habitat effect of each label counted with
habitat covariates (``[aggregate] density_covariates``): how its density changes with each
covariate, with the 95 % interval learnt with the count (:mod:`reefcensus.aggregate.density`).
Left out where no label was counted with covariates."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from reefcensus.pipeline.report.html import esc, table
from reefcensus.pipeline.report.section import Section

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def effect_rows(by_label: Mapping[str, dict[str, Any]]) -> list[list[str]]:
    """One row per label and covariate: the covariate, ln density per s.d. with its
    interval, the density's factor per s.d., the coefficient per unit, and what it says."""
    rows = []
    for label, s in by_label.items():
        for e in s.get("density_covariates") or []:
            iv = e.get("coefficient_per_sd_95")
            if iv is None:
                verdict = "no interval (the MAP alone)"
            elif e["excludes_0"]:
                verdict = "denser where higher" if iv[0] > 0 else "sparser where higher"
            else:
                verdict = "no clear effect (the interval covers 0)"
            rows.append(
                [
                    label,
                    e["name"],
                    f"{e['covariate_mean']:.3g} ± {e['covariate_sd']:.3g}",
                    f"{e['coefficient_per_sd_mean']:+.2f}"
                    + ("" if iv is None else f" ({iv[0]:+.2f} to {iv[1]:+.2f})"),
                    f"×{e['density_factor_per_sd']:.2f}",
                    f"{e['coefficient_per_unit_mean']:+.3g}",
                    verdict,
                ]
            )
    return rows


def render(ctx: ReportContext) -> str | None:
    rows = effect_rows(ctx.record("aggregate").get("by_label", {}))
    if not rows:
        return None
    return (
        "<p>The density of the animals was modelled as a function of the habitat: "
        "ln density(x) = ln ρ + Σ b · z(x), each covariate z standardised over the cells "
        "the images saw (mean ± s.d. below). A coefficient b is the change of the log "
        "density per standard deviation of its covariate (e^b: the factor on the density), "
        "learnt with the count, P_D and false alarms; its 95 % interval carries the "
        "counting uncertainty. An interval that covers 0 shows no clear effect.</p>"
        + table(
            [
                "label",
                "covariate",
                "over the footprints",
                "ln density per s.d. (95 %)",
                "density per s.d.",
                "per unit",
                "effect",
            ],
            rows,
            numeric={3, 4, 5},
        )
        + "<p>"
        + esc("Animals move: the effect is that of the habitat where each was first seen.")
        + "</p>"
    )


SECTION = Section(name="species-habitat", title="Species–habitat effect", render=render)
