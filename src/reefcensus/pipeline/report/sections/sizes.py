"""Section ``sizes``: each label's size-frequency histogram (individuals' median sizes from
their boxes, :mod:`reefcensus.aggregate.sizes`), a table of the sizes and, on a simulated
survey, the sizes against the truth (median absolute error per individual)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from reefcensus.pipeline.report.html import Figure, figure, fmt, slug, table
from reefcensus.pipeline.report.section import Section

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def size_check(ctx: ReportContext) -> dict[str, Any] | None:
    """Per label: the sized individuals and, with a simulated survey's truth, their errors
    (computed once); none when no individual has a size."""
    return ctx.once(_size_check)


def _size_check(ctx: ReportContext) -> dict[str, Any] | None:
    path = ctx.out / "individuals.parquet"
    if not path.exists():
        return None
    ind = pd.read_parquet(path)
    if "size_m" not in ind or not np.isfinite(ind["size_m"].to_numpy(float)).any():
        return None
    found: dict[str, Any] = {"labels": {}}
    truth_dir = ctx.survey_dir / "truth"
    errors = true = None
    if (truth_dir / "tracks.csv").exists():
        from reefcensus.simulate.sizes import size_errors

        name = (
            "confirmed.parquet" if (ctx.out / "confirmed.parquet").exists() else "localised.parquet"
        )
        loc, det = ctx.read_parquet(name), ctx.read_parquet("detections.parquet")
        if "size_m" in loc:
            errors = size_errors(loc, det, truth_dir)
        true = pd.read_csv(truth_dir / "tracks.csv").drop_duplicates("individual_id")
    for label, g in ind.groupby("label", sort=True):
        s = g["size_m"].to_numpy(float)
        s = s[np.isfinite(s)]
        if len(s) == 0:
            continue
        entry: dict[str, Any] = {
            "individuals": len(g),
            "sized": len(s),
            "median_m": float(np.median(s)),
            "quartiles_m": [float(np.quantile(s, 0.25)), float(np.quantile(s, 0.75))],
            "with_interval": int(np.isfinite(g["size_lo_m"].to_numpy(float)).sum()),
            "sizes_m": s.tolist(),
        }
        if errors is not None and true is not None:
            e = errors[errors["label"] == label]
            per = e.groupby("individual_id")[["size_m", "true_size_m"]].median()
            if len(per):
                rel = (per["size_m"] / per["true_size_m"] - 1).to_numpy(float)
                entry["truth"] = {
                    "individuals_matched": len(per),
                    "median_abs_error": float(np.median(np.abs(rel))),
                    "median_error": float(np.median(rel)),
                    "sources": sorted(set(e["source"])),
                }
            entry["true_sizes_m"] = (
                true.loc[true["label"] == label, "size_m"].astype(float).tolist()
            )
        found["labels"][str(label)] = entry
    return found if found["labels"] else None


def size_figures(ctx: ReportContext) -> list[Figure]:
    """One size-frequency histogram per label (the true sizes outlined on a simulated survey)."""
    from reefcensus.report.size_figures import plot_size_frequency

    check = size_check(ctx)
    if check is None:
        return []
    figs = []
    for label, e in check["labels"].items():
        path = plot_size_frequency(
            e["sizes_m"],
            label,
            ctx.out / f"fig_sizes_{slug(label)}.png",
            true_sizes_m=e.get("true_sizes_m"),
        )
        figs.append(
            Figure(f"Size frequency of {label} individuals (median of their detections)", path)
        )
    return figs


def render(ctx: ReportContext) -> str | None:
    check = size_check(ctx)
    if check is None:
        return None
    aspect = ctx.config.localise.size_aspect
    rows = []
    for label, e in check["labels"].items():
        lo, hi = e["quartiles_m"]
        t = e.get("truth")
        rows.append(
            [
                label,
                f"{e['sized']} of {e['individuals']}",
                fmt(e["median_m"] * 100, 1),
                f"{lo * 100:.1f}–{hi * 100:.1f}",
                e["with_interval"],
                f"{aspect.get(label, 1.0):.2f}",
                "–"
                if t is None
                else f"{100 * t['median_abs_error']:.1f} % ({t['individuals_matched']})",
            ]
        )
    html = (
        "<p>Each detection's box is measured on the seabed (mosaic: its pixels times the "
        "mosaic's ground sample distance; raw images: the rays through the box's edges, met "
        "on the horizontal plane through the detection's hit on the mesh), and its size is "
        "the box's diagonal over √(1 + aspect²), the length of an animal of that width / "
        "length seen from above whatever way it faces (aspect 1: round, the diameter). An "
        "individual's size is the median of its detections', with a 95 % interval from "
        "their order statistics where it has 2 or more. A box around a lobster is its body "
        "from rostrum to tail, not its carapace length; an urchin's is its test with the "
        "spines.</p>"
    )
    html += table(
        [
            "label",
            "sized individuals",
            "median (cm)",
            "quartiles (cm)",
            "with an interval",
            "aspect",
            "error against the truth (individuals)",
        ],
        rows,
        numeric={2, 4, 5},
    )
    for fig in size_figures(ctx):
        html += figure(fig)
    if any("truth" in e for e in check["labels"].values()):
        html += (
            "<p>Error against the truth: the median over individuals of |measured / true − 1|, "
            "each detection matched to a true animal (raw images: its true box at IoU ≥ 0.5; "
            "mosaic: the true urchin under its centre).</p>"
        )
    return html


def record(ctx: ReportContext) -> dict[str, Any]:
    check = size_check(ctx)
    if check is None:
        return {}
    return {
        "sizes": {
            label: {k: v for k, v in e.items() if k not in ("sizes_m", "true_sizes_m")}
            for label, e in check["labels"].items()
        }
    }


SECTION = Section(name="sizes", title="Sizes", render=render, record=record)
