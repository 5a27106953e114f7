"""Section ``habitat``: the predicted cover (against a simulated survey's kelp truth: its IoU),
the species distribution model's cross-validated AUC and the point-process model's
species-habitat effects with intervals that carry the counting uncertainty, beside MaxEnt's;
the cover, rugosity and SDM maps and the IoU figure."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from reefcensus.pipeline.report.html import Figure, esc, fmt, table
from reefcensus.pipeline.report.section import Section

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext

#: tiles of the IoU-against-cover figure (pixels)
IOU_TILE_PX = 128


def segment_check(ctx: ReportContext) -> dict[str, Any] | None:
    """The predicted cover (``cover``) and, with a simulated survey's kelp truth, the IoU of
    the whole prediction (``iou``, ``true_cover``) and of each tile (``tiles``: cover, iou),
    computed once; none without a segmentation over a mosaic."""
    return ctx.once(_segment_check)


def _segment_check(ctx: ReportContext) -> dict[str, Any] | None:
    if not (ctx.out / "cover_mask.tif").exists() or ctx.survey.mosaic_path is None:
        return None
    found: dict[str, Any] = {"cover": ctx.record("segment").get("cover", float("nan"))}
    truth = ctx.survey_dir / "truth" / "kelp_mask.tif"
    if not truth.exists():
        return found
    import rasterio

    from reefcensus.segment.train import iou

    with rasterio.open(ctx.out / "cover_mask.tif") as p, rasterio.open(truth) as t:
        pred, true = p.read(1), t.read(1)
    ok = pred != 255
    found["iou"] = iou(pred == 1, true, ok)
    found["true_cover"] = float((true[ok] == 1).mean()) if ok.any() else float("nan")
    size, tiles = IOU_TILE_PX, []
    for r0 in range(0, pred.shape[0], size):
        for c0 in range(0, pred.shape[1], size):
            p_, t_ = pred[r0 : r0 + size, c0 : c0 + size], true[r0 : r0 + size, c0 : c0 + size]
            v_ = p_ != 255
            if v_.any():
                tiles.append({"cover": float((t_[v_] == 1).mean()), "iou": iou(p_ == 1, t_, v_)})
    found["tiles"] = tiles
    return found


def cover_maps(ctx: ReportContext) -> list[Figure]:
    """The predicted cover over the mosaic."""
    from reefcensus.report.figures import plot_cover_overlay

    mosaic = ctx.survey.mosaic_path
    if segment_check(ctx) is None or mosaic is None:
        return []
    path = plot_cover_overlay(
        mosaic,
        ctx.out / "cover_mask.tif",
        ctx.out / "fig_cover.png",
        max_pixels=800,
    )
    return [Figure("Segmentation: predicted cover (magenta) over the mosaic", path)]


def iou_figures(ctx: ReportContext) -> list[Figure]:
    """The segmentation's IoU against the true cover of each tile (simulated surveys)."""
    from reefcensus.report.figures import plot_iou_vs_cover
    from reefcensus.segment.evaluate import LOW_COVER

    check = segment_check(ctx)
    if not check or not check.get("tiles"):
        return []
    tiles = pd.DataFrame(check["tiles"]).assign(model=str(ctx.config.segment.checkpoint))
    path = plot_iou_vs_cover(tiles, ctx.out / "fig_iou_cover.png", low_cover=LOW_COVER)
    return [Figure(f"Segmentation IoU against true cover, {IOU_TILE_PX} px tiles (truth)", path)]


def raster_maps(ctx: ReportContext) -> list[Figure]:
    """Rugosity at the smallest quadrat size, and the SDM's suitability with its presences."""
    from reefcensus.report.figures import plot_raster

    out, maps = ctx.out, []
    if (out / "complexity.tif").exists():
        path = plot_raster(
            out / "complexity.tif", out / "fig_complexity.png", "rugosity", "rugosity (ratio)"
        )
        caption = "Rugosity at the smallest quadrat size (surface area / planar area)"
        maps.append(Figure(caption, path))
    if (out / "sdm_prediction.tif").exists():
        lab = ctx.config.sdm.label if ctx.config.sdm is not None else None
        individuals = ctx.read_parquet("individuals.parquet")
        pts = individuals if not lab else individuals[individuals["label"] == lab]
        path = plot_raster(
            out / "sdm_prediction.tif",
            out / "fig_sdm.png",
            "habitat suitability",
            "suitability (cloglog, 0–1)",
            pts[["x", "y"]].to_numpy(float),
            points_label=f"{lab or 'individual'} presences",
        )
        weighted = ctx.record("sdm").get("weighted_by") == "p_real"
        caption = "Species distribution model (MaxEnt): habitat suitability, with the presences"
        caption += " (weighted by p_real in the fit)" if weighted else ""
        maps.append(Figure(caption, path))
    return maps


def render(ctx: ReportContext) -> str | None:
    parts = []
    check = segment_check(ctx)
    if check is not None:
        line = f"<p>Predicted cover {100 * check['cover']:.1f} % of the surveyed area"
        if "iou" in check:
            line += f"; true kelp cover {100 * check['true_cover']:.1f} %, IoU {check['iou']:.3f}"
        parts.append(line + ".</p>")
    sdm = ctx.record("sdm")
    if "auc_mean" in sdm:
        parts.append(sdm_html(sdm))
    return "".join(parts) or None


def sdm_html(sdm: dict[str, Any]) -> str:
    """MaxEnt's cross-validated AUC, and the point-process model's species-habitat effects
    beside MaxEnt's direction, from the ``sdm`` stage's record."""
    weighted = sdm.get("weighted_by") == "p_real"
    by = (
        f"each presence weighted by its p_real ({sdm['expected_real']:.1f} expected real)"
        if weighted
        else "every presence counted 1: the aggregation gives no p_real"
    )
    parts = [
        f"<p>MaxEnt: cross-validated AUC {sdm['auc_mean']:.3f} ± {sdm['auc_sd']:.3f} (SD "
        f"over 5 folds), point-biserial r {sdm['correlation']:.3f} "
        f"({sdm['n_presence']} presences, {sdm['n_absence']} pseudo-absences; {esc(by)}).</p>"
    ]
    if "ppm_skipped" in sdm:
        parts.append(f"<p>Point-process model not fitted: {esc(sdm['ppm_skipped'])}.</p>")
    if "ppm" not in sdm:
        return "".join(parts)
    ppm, comp = sdm["ppm"], sdm.get("comparison", {})
    direction = {c["covariate"]: c["maxent_direction"] for c in comp.get("covariates", [])}
    rows = []
    for c in ppm["coefficients"]:
        rows.append(
            [
                c["covariate"],
                fmt(c["per_sd"], 2),
                f"{fmt(c['low'], 2)} to {fmt(c['high'], 2)}",
                f"{fmt(c['per_sd_certain'], 2)} ({fmt(c['low_certain'], 2)} to "
                f"{fmt(c['high_certain'], 2)})",
                fmt(float(np.exp(c["per_sd"])), 2),
                fmt(c["sd"], 3),
                fmt(direction.get(c["covariate"], float("nan")), 2),
            ]
        )
    header = [
        "covariate",
        "effect b per SD",
        "95 % (counting uncertainty included)",
        "every individual counted as real: b (95 %)",
        "density ratio per SD",
        "SD of covariate",
        "MaxEnt suitability vs covariate (rank r)",
    ]
    parts.append(
        f"<p>Point-process model (inhomogeneous Poisson, log density linear in the "
        f"standardised covariates, over {ppm['area_m2']:.0f} m²): b is the change in log "
        f"density per standard deviation of the covariate (a partial effect: the others "
        f"held fixed; MaxEnt's column is the plain rank correlation). "
        + (
            f"Its first interval comes from {ppm['draws']} draws of which individuals are "
            "real (each kept with its p_real); beside it, the fit that counts every "
            "individual as real, as one association taken at face value would. An interval "
            "that excludes 0 is an effect the survey supports whatever its uncertain "
            "individuals turn out to be.</p>"
            if weighted
            else "Every individual is counted as real (no p_real), so both intervals are the "
            "fit's own.</p>"
        )
        + table(header, rows, set(range(1, 7)))
    )
    if "rank_correlation" in comp:
        line = (
            f"<p>MaxEnt and the point-process model agree over the area with rank "
            f"correlation {comp['rank_correlation']:.2f}"
        )
        if "maxent_range_median" in comp:
            line += (
                f"; over {comp['maxent_draws']} draws MaxEnt's suitability moves by a median "
                f"{comp['maxent_range_median']:.3f} (95 % range, 0–1 scale)"
            )
        parts.append(line + ".</p>")
    return "".join(parts)


def record(ctx: ReportContext) -> dict[str, Any]:
    """The segmentation against the truth, for run.json (``validation_segment``)."""
    check = segment_check(ctx)
    if not check or "iou" not in check:
        return {}
    keys = ("iou", "true_cover", "cover")
    return {"validation_segment": {k: check[k] for k in keys}}


SECTION = Section(name="habitat", title="Habitat", render=render, record=record)
