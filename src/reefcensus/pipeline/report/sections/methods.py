"""Section ``methods``: the survey (its navigation and its format, each camera's calibration,
the images' overlap), what each stage did with which settings (each stage's ``methods``,
:class:`reefcensus.pipeline.stage.Methods`), the software and the command that repeats the
run, as printed, from the run folder."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from reefcensus.pipeline.report.html import esc, items, table
from reefcensus.pipeline.report.section import Section

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def survey_items(ctx: ReportContext) -> list[tuple[str, str]]:
    """The survey: its files, CRS, time span, images used and rows rejected."""
    survey, f = ctx.survey, ctx.facts
    rej = survey.rejected
    reasons = (
        "; ".join(f"{n} {r}" for r, n in rej["reason"].value_counts().items()) if len(rej) else ""
    )
    found = [
        ("survey", f"{survey.name} ({ctx.survey_toml})"),
        ("CRS", f"{f.crs} ({f.crs_name})"),
        ("time", f"{f.start} to {f.end}"),
        ("images used", f"{f.images} with a pose"),
        ("rejected", f"{len(rej)} navigation rows or images" + (f": {reasons}" if reasons else "")),
        *navigation_items(ctx),
        ("mesh", Path(survey.mesh_path).name if survey.mesh_path else "none (flat seafloor)"),
        ("mosaic", Path(survey.mosaic_path).name if survey.mosaic_path else "none"),
        ("DEM", Path(survey.dem_path).name if survey.dem_path else "none"),
    ]
    if f.area_m2 is not None:
        found.append(("area surveyed", f"{f.area_m2:.1f} m² (cells with data in {f.area_from})"))
    overlap = image_overlap(ctx)
    if overlap is not None:
        found.append(("image overlap", overlap))
    return found


def navigation_items(ctx: ReportContext) -> list[tuple[str, str]]:
    """The navigation file and the format it was read as; each camera's calibration file,
    its format and the intrinsics it gave."""
    from reefcensus.errors import InputError
    from reefcensus.formats.registry import resolve

    survey, cfg = ctx.survey, ctx.survey.config
    if cfg is None:
        return []
    base = ctx.survey_toml.parent
    found = []

    def read_as(path: Path, kind: str, given: str) -> str:
        """The format the file was read as: the one given, or the one ``auto`` finds."""
        if given != "auto":
            return given
        try:
            return resolve(base / path, kind).name
        except (InputError, OSError):
            return "auto"

    if cfg.navigation is not None:
        nav = cfg.navigation
        fmt = "csv" if nav.columns else read_as(nav.path, "navigation", nav.format)
        angles = f", angles in {nav.angles}" if fmt == "csv" else ""
        times = f", times {nav.time_format}" if fmt == "csv" else ""
        found.append(("navigation", f"{nav.path.name} (format {fmt}{angles}{times})"))
    for sec in cfg.cameras:
        cams = [c for k, c in survey.cameras.items() if k == sec.id or k.startswith(f"{sec.id}-")]
        intr = "; ".join(
            f"{c.camera_id}: {c.width} x {c.height} px, f = {c.K[0, 0]:.1f}/{c.K[1, 1]:.1f} px, "
            f"c = ({c.K[0, 2]:.1f}, {c.K[1, 2]:.1f}), distortion "
            + ", ".join(f"{v:.3g}" for v in c.distortion)
            for c in cams
        )
        found.append(
            (
                f"calibration of camera {sec.id}",
                f"{sec.calibration.name} (format "
                f"{read_as(sec.calibration, 'calibration', sec.format)}; OpenCV pinhole and "
                f"Brown distortion k1, k2, p1, p2, k3); {intr or 'no camera placed'}",
            )
        )
    return found


def image_overlap(ctx: ReportContext) -> str | None:
    """The median overlap of consecutive images (the share of an image's ground the next one
    also sees), from the images' footprints on the seafloor (``footprints.parquet`` where the
    run wrote it, else cast here); none without images or footprints."""
    path = ctx.out / "footprints.parquet"
    if path.exists():
        fp = pd.read_parquet(path)
    elif len(ctx.survey.images) >= 2:
        from reefcensus.localise.footprints import image_footprints

        fp = image_footprints(ctx.survey, convention=ctx.config.localise.convention)
    else:
        return None
    if len(fp) < 2:
        return None
    overlap = consecutive_overlap(fp.sort_values("timestamp"))
    return (
        f"median {np.median(overlap):.0%} of an image's ground is seen by the next image "
        f"(10–90 %: {np.quantile(overlap, 0.1):.0%}–{np.quantile(overlap, 0.9):.0%}, over "
        f"{len(overlap)} consecutive pairs; from the footprints' bounding boxes on the seafloor)"
    )


def consecutive_overlap(fp: pd.DataFrame) -> np.ndarray:
    """(n - 1,) share of each footprint box (``xmin, ymin, xmax, ymax``) covered by the
    next one."""
    a, b = fp.iloc[:-1], fp.iloc[1:]
    w = np.minimum(a["xmax"].to_numpy(), b["xmax"].to_numpy()) - np.maximum(
        a["xmin"].to_numpy(), b["xmin"].to_numpy()
    )
    h = np.minimum(a["ymax"].to_numpy(), b["ymax"].to_numpy()) - np.maximum(
        a["ymin"].to_numpy(), b["ymin"].to_numpy()
    )
    area = (a["xmax"] - a["xmin"]).to_numpy() * (a["ymax"] - a["ymin"]).to_numpy()
    inter = np.clip(w, 0, None) * np.clip(h, 0, None)
    return np.divide(inter, area, out=np.zeros_like(inter), where=area > 0)


#: where :func:`repeat_command` writes, beside the run folder
REPEAT_FOLDER = "../repeat-of-this-run"


def repeat_command(ctx: ReportContext) -> str:
    """The command that repeats the run into a new folder beside this one, typed in the run
    folder: the survey by its absolute path (``pipeline.toml``'s own paths are absolute), so
    the page names no path of the run folder and two runs of the same survey and settings
    give the same page."""
    survey = ctx.survey_toml.resolve().as_posix()
    return f"reefcensus run {shlex.quote(survey)} --config pipeline.toml -o {REPEAT_FOLDER}"


def stage_methods(ctx: ReportContext) -> dict[str, list[tuple[str, str]]]:
    """Heading -> what the run's enabled stages say under it, in the order of the stages."""
    groups: dict[str, list[tuple[str, str]]] = {}
    for stage in ctx.stages:
        if stage.methods is not None and stage.enabled(ctx.config):
            groups.setdefault(stage.methods.heading, []).extend(stage.methods.items(ctx))
    return {k: v for k, v in groups.items() if v}


def render(ctx: ReportContext) -> str:
    parts = ["<h3>Survey</h3>" + items(survey_items(ctx))]
    parts += [f"<h3>{esc(h)}</h3>" + items(pairs) for h, pairs in stage_methods(ctx).items()]
    versions = [[k, v] for k, v in ctx.versions.items()]
    parts.append("<h3>Software</h3>" + table(["package", "version"], versions))
    toml = (ctx.out / "pipeline.toml").read_text(encoding="utf-8")
    parts.append(
        "<h3>To repeat this run</h3><p>In the run folder (the folder of this page), with the "
        "survey where it was and these exact settings (<a href='pipeline.toml'>pipeline.toml"
        f"</a>; seed {esc(ctx.seed)}); the outputs go to a new folder beside this one:</p>"
        f"<pre>{esc(repeat_command(ctx))}</pre>"
        f"<pre>{esc(toml)}</pre>"
    )
    return "".join(parts)


SECTION = Section(name="methods", title="Methods and parameters", render=render)
