"""The whole ``pipeline.toml`` checked against the survey before stage 1 (issue 28): a label
named in a section that no detection will carry, sizes that do not fit the survey, a σ² in
the wrong unit.  A mistake found here costs a second, not a run that stops (or, worse, ends)
after the detector has worked for minutes.

Errors are :class:`~reefcensus.survey.checks.Finding` objects like the survey's own checks;
``run_pipeline`` raises the first error and records the warnings as notes.
"""

from __future__ import annotations

import difflib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from reefcensus.survey.checks import Finding

if TYPE_CHECKING:
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.survey import Survey

#: a random walk's σ² over this (m² per second: 1.4 m/s at 95 %) is a unit mistake (cm²/s?)
SIGMA2_MAX_M2_PER_S = 1.0


#: the labels the detections stage found, by the fingerprint of its input (``.state/``)
LABELS_CACHE = "labels.json"


def check_config(
    cfg: PipelineConfig, survey: Survey, *, base: Path, state: Path | None = None
) -> list[Finding]:
    """Every check of the settings against the survey and the labels the detections will
    carry (the detector's, or the detections file's; read from ``state``'s
    :data:`LABELS_CACHE` when the input's content is the one they were found in)."""
    found = check_inputs(cfg, base)
    found += check_sizes(cfg, survey)
    found += check_sigma2(cfg)
    found += check_aggregate_units(cfg, survey)
    labels, source = detection_labels(cfg, base, state=state)
    if labels is not None:
        detector = cfg.detections.checkpoint is not None and cfg.detections.path is None
        found += check_labels(cfg, labels, source, detector=detector)
    return found


def check_inputs(cfg: PipelineConfig, base: Path) -> list[Finding]:
    """The detections file the settings name exists, and the settings name a detections file
    or a detector, not both (found at second zero, not by the detections stage)."""
    path = cfg.detections.path
    if path is not None and cfg.detections.checkpoint is not None:
        message = (
            "both a detections path and a detector checkpoint are given (expected one of path "
            "(read detections) and checkpoint (run the detector))"
        )
        return [Finding("error", "inputs", message, "detections")]
    if path is None:
        return []
    full = _detections_file(path, base)
    if full.is_file():
        return []
    what = "a folder, not a file" if full.is_dir() else "file not found"
    return [Finding("error", "inputs", f"{full}: {what}", "detections.path")]


def labels_input(cfg: PipelineConfig, base: Path) -> tuple[Path, str] | None:
    """The file the detections' labels come from (the checkpoint, or the detections file)
    and what it is ("detector NAME", "detections file NAME"); none when neither is set or
    the checkpoint is not found (the detections stage then says why)."""
    from reefcensus.errors import InputError

    dc = cfg.detections
    if dc.checkpoint is not None and dc.path is None:
        from reefcensus.torch_utils import resolve_bundled

        ckpt = Path(dc.checkpoint)
        if not ckpt.is_absolute() and (base / ckpt).is_file():
            ckpt = base / ckpt
        try:
            return resolve_bundled(ckpt, "reefcensus.detect", "checkpoint"), (
                f"detector {dc.checkpoint}"
            )
        except (InputError, OSError):
            return None
    if dc.path is not None:
        path = _detections_file(dc.path, base)
        return path, f"detections file {path.name}"
    return None


def _detections_file(path: Path, base: Path) -> Path:
    """``[detections] path`` as the run reads it: relative to the settings' folder."""
    return path if path.is_absolute() else base / path


def labels_key(path: Path, cfg: PipelineConfig) -> str:
    """What the labels found in ``path`` depend on: its content and the format it is read as."""
    from reefcensus.pipeline.stage import file_fingerprint

    return f"{file_fingerprint(path)}|{cfg.detections.format}"


def remember_labels(state: Path, key: str, labels: set[str]) -> None:
    """Keep the labels found in an input (by :func:`labels_key`) for the next run's checks."""
    from reefcensus.fileio import write_text

    state.mkdir(parents=True, exist_ok=True)
    write_text(state / LABELS_CACHE, json.dumps({"key": key, "labels": sorted(labels)}))


def _remembered(state: Path | None, key: str) -> set[str] | None:
    try:
        found = json.loads((state / LABELS_CACHE).read_text()) if state is not None else None
    except (OSError, ValueError):
        return None
    if isinstance(found, dict) and found.get("key") == key:
        return {str(x) for x in found.get("labels", [])}
    return None


def detection_labels(
    cfg: PipelineConfig, base: Path, *, state: Path | None = None
) -> tuple[set[str] | None, str]:
    """The labels the detections stage can give: the detector checkpoint's (from its spec,
    no model built), or those in the detections file; the ones a run in ``state`` found
    when the input's content has not changed since; None where neither can be read here
    (the detections stage then says why)."""
    from reefcensus.errors import InputError

    found = labels_input(cfg, base)
    if found is None:
        return None, ""
    path, source = found
    key = labels_key(path, cfg)
    cached = _remembered(state, key)
    if cached is not None:
        return cached, source
    try:
        if cfg.detections.path is None:
            from reefcensus.detect.model import checkpoint_spec

            return set(checkpoint_spec(path).labels), source
        from reefcensus.formats import read_annotations

        table = read_annotations(path, cfg.detections.format).table
        return set(table["label"].astype(str)), source
    except (InputError, OSError):
        return None, ""  # the detections stage gives the error, with its context


def _did_you_mean(label: str, labels: set[str]) -> str:
    close = difflib.get_close_matches(label, sorted(labels), n=1)
    return f"did you mean {close[0]!r}? " if close else ""


def check_labels(
    cfg: PipelineConfig, labels: set[str], source: str, *, detector: bool = False
) -> list[Finding]:
    """Every label a section names is one the detections carry.  A label the detector cannot
    give, or one a detections file lacks but nearly has (a misspelling), is an error; one a
    detections file simply lacks is a warning: nothing of it was found, its count is 0."""
    named: list[tuple[str, str]] = [
        (f"aggregate.methods.{lab}", lab) for lab in cfg.aggregate.methods
    ]
    if cfg.sdm is not None and cfg.sdm.label is not None:
        named.append(("sdm.label", cfg.sdm.label))
    if detector:
        named += [("detections.mosaic_labels", lab) for lab in cfg.detections.mosaic_labels]
        named += [("detections.image_labels", lab) for lab in cfg.detections.image_labels]
    out = []
    for where, lab in named:
        if lab in labels:
            continue
        hint = _did_you_mean(lab, labels)
        level: Literal["warning", "error"] = "error" if detector or hint else "warning"
        has = f"the {source} has {sorted(labels)}" if labels else f"the {source} is empty"
        tail = "" if level == "error" else ": nothing of it was found, its count is 0"
        out.append(
            Finding(
                level,
                "labels",
                ("" if level == "error" else f"{where}: ")  # an error names it as its field
                + f"no detection has the label {lab!r} ({hint}{has}){tail}",
                where,
            )
        )
    return out


def _survey_size_m(survey: Survey) -> tuple[float, float] | None:
    """Width and height (m) of the area the stages work on: the DEM, else the mosaic."""
    from reefcensus.formats.geotiff import open_raster

    for path in (survey.dem_path, survey.mosaic_path):
        if path is not None:
            with open_raster(path) as ds:
                b = ds.bounds
                return float(b.right - b.left), float(b.top - b.bottom)
    return None


def check_sizes(cfg: PipelineConfig, survey: Survey) -> list[Finding]:
    """Complexity window sizes and the quadrat grid against the mapped area (sizes given in
    cm are 100 times too large)."""
    size = _survey_size_m(survey)
    if size is None:
        return []
    short, long_ = min(size), max(size)
    out = []
    too_big = [s for s in cfg.complexity.sizes_m if s > short]
    if too_big and (survey.dem_path is not None or survey.mesh_path is not None):
        out.append(
            Finding(
                "error",
                "sizes",
                f"complexity.sizes_m {too_big} are larger than the survey's DEM/mosaic "
                f"({size[0]:.1f} m x {size[1]:.1f} m): sizes in metres expected (cm?)",
                "complexity.sizes_m",
            )
        )
    grid = cfg.quadrats.grid_m
    if grid is not None and grid > long_:
        level = "error" if grid > 10 * long_ else "warning"
        out.append(
            Finding(
                level,  # type: ignore[arg-type]
                "sizes",
                f"quadrats.grid_m = {grid:g} m is larger than the survey "
                f"({size[0]:.1f} m x {size[1]:.1f} m): "
                + ("metres expected (cm?)" if level == "error" else "no whole quadrat fits"),
                "quadrats.grid_m",
            )
        )
    return out


def check_sigma2(cfg: PipelineConfig) -> list[Finding]:
    """A random walk's σ² over 1 m²/s is a lobster walking 1.4 m every second for ever: a
    value in cm²/s (0.0094 m²/s is 94 cm²/s)."""
    sigma2 = float(getattr(cfg.aggregate, "sigma2_m2_per_s", np.nan))
    if not sigma2 > SIGMA2_MAX_M2_PER_S:
        return []
    return [
        Finding(
            "error",
            "sigma2",
            f"aggregate.sigma2_m2_per_s = {sigma2:g} m² per second (a speed of "
            f"{1.96 * np.sqrt(sigma2):.2g} m/s at 95 %): m²/s expected (cm²/s?)",
            "aggregate.sigma2_m2_per_s",
        )
    ]


#: the largest value of each [aggregate] setting that is not a unit mistake, with the unit
#: expected and the mistake it would be (the localisation error's learnt range ends at 2 m)
AGGREGATE_MAX = {
    "localisation_sd_m": (2.0, "m", "cm?"),
    "stationary_radius_m": (5.0, "m", "cm?"),
    "density_per_m2": (100.0, "per m²", "per hectare?"),
}


def check_aggregate_units(cfg: PipelineConfig, survey: Survey) -> list[Finding]:
    """[aggregate] lengths, areas and densities in the wrong unit: a localisation error or a
    stationary radius in cm (100 times too large), a density per hectare (10,000 times), a
    footprint area in cm² (larger than the whole survey)."""
    ac, out = cfg.aggregate, []
    given = ac.model_fields_set
    for key, (most, unit, mistake) in AGGREGATE_MAX.items():
        v = getattr(ac, key, None)
        if key in given and v is not None and float(v) > most:
            out.append(
                Finding(
                    "error",
                    "units",
                    f"aggregate.{key} = {float(v):g} is over {most:g} {unit}: {unit} "
                    f"expected ({mistake})",
                    f"aggregate.{key}",
                )
            )
    area = getattr(ac, "footprint_area_m2", None)
    size = _survey_size_m(survey)
    if "footprint_area_m2" in given and area is not None and size is not None:
        if float(area) > size[0] * size[1]:
            out.append(
                Finding(
                    "error",
                    "units",
                    f"aggregate.footprint_area_m2 = {float(area):g} m² is larger than the whole "
                    f"survey ({size[0]:.1f} m x {size[1]:.1f} m): m² expected (cm²?)",
                    "aggregate.footprint_area_m2",
                )
            )
    return out
