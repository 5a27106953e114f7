"""The settings of a pipeline run (``pipeline.toml``): one section per stage, validated by
pydantic when the file is read, before the first stage runs.

This module sits at the bottom of the pipeline: it imports only pydantic,
:mod:`reefcensus.tomlconfig` and the settings models of the aggregation methods and the
habitat models (:mod:`reefcensus.aggregate.settings`, :mod:`reefcensus.analyse.sdm_settings`,
pydantic alone), so the stages, the runner, the
report and the command line all read one typed model (see ``docs/architecture.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from reefcensus.aggregate.settings import (
    SETTINGS,
    BayesSettings,
    DBSCANSettings,
    ExactSettings,
    MethodName,
    MethodSettings,
    MHTSettings,
    StationarySettings,
    exact_unread,
    first_problem,
    given,
    readers,
)
from reefcensus.analyse.sdm_settings import SDMSettings
from reefcensus.tomlconfig import load_toml


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DetectionsSection(_Section):
    #: a detections/annotations file (relative to the pipeline config or survey folder) ...
    path: Path | None = None
    format: str = "auto"
    #: ... or a detector checkpoint (file or bundled name) run on the survey
    checkpoint: str | None = None
    #: stationary targets, detected in the mosaic tiles
    mosaic_labels: list[str] = Field(default_factory=lambda: ["urchin"])
    #: mobile targets, detected in the raw images
    image_labels: list[str] = Field(default_factory=lambda: ["lobster"])
    score_threshold: float = Field(default=0.5, ge=0, le=1)
    tile_size: int | None = Field(default=None, ge=32)
    overlap_px: int | None = Field(default=None, ge=0)
    batch_size: int = Field(default=4, ge=1)
    #: images per unit of work (a resumed run skips finished units)
    chunk_images: int = Field(default=32, ge=1)
    device: str | None = None
    #: temporal-consistency filter of raw-image detections: confirmations needed (0: off)
    confirm_k: int = Field(default=0, ge=0)
    confirm_window: int = Field(default=2, ge=1)
    confirm_distance_m: float = Field(default=0.5, gt=0)
    #: raw-image detection on dask: 0 serial, N a local cluster, or a scheduler address
    workers: int = Field(default=0, ge=0)
    scheduler: str | None = None


class LocaliseSection(_Section):
    convention: str = "zyx-body"
    #: width / length of each label's animal seen from above, for its size from its box
    #: (:mod:`reefcensus.localise.sizes`); labels not listed are round (1)
    size_aspect: dict[str, float] = Field(default_factory=lambda: {"lobster": 1 / 3})
    chunk_size: int = Field(default=200, ge=1)
    workers: int = Field(default=0, ge=0)
    scheduler: str | None = None


class AggregateSection(
    BayesSettings, ExactSettings, MHTSettings, DBSCANSettings, StationarySettings
):
    """``[aggregate]``: the method of each label, and the settings of the methods
    (:mod:`reefcensus.aggregate.settings`; the same names as the flags of ``reefcensus
    aggregate``).  A setting two methods share (``sigma2_m2_per_s``) is given once; a
    setting given (other than its default) must be read by a method in use, and each
    method's settings are checked by its own model (:meth:`settings_for`)."""

    model_config = ConfigDict(extra="forbid", frozen=False)
    #: method of labels not in ``methods``
    default: MethodName = "bayes"
    methods: dict[str, MethodName] = Field(default_factory=dict)  # label -> method

    def methods_in_use(self) -> set[str]:
        return {self.default, *self.methods.values()}

    def settings_for(self, method: str) -> MethodSettings:
        """The settings of ``method``: the fields of this section it reads, where given
        (else the method's own defaults: bayes's gates are wider than the trackers')."""
        model = SETTINGS[method]
        values = {f: getattr(self, f) for f in given(self) if f in model.model_fields}
        if method == "bayes":  # a walk parameter given is known; one not given is learnt
            for flag, value in (
                ("learn_sigma2", "sigma2_m2_per_s"),
                ("learn_localisation", "localisation_sd_m"),
            ):
                if values.get(flag) is None:
                    values[flag] = value not in values
        return model.model_validate(values)

    @model_validator(mode="after")
    def _every_setting_read(self) -> AggregateSection:
        used = self.methods_in_use()
        for field in sorted(given(self) - {"default", "methods"}):
            if not used & set(readers(field)):
                raise ValueError(
                    f"{field} is read by {' and '.join(readers(field))}, not by the methods "
                    f"in use ({', '.join(sorted(used))})"
                )
        if "exact" in used and (why := exact_unread(self, used)):
            raise ValueError(why)
        for method in sorted(used):
            try:
                self.settings_for(method)
            except ValidationError as exc:
                key, problem = first_problem(exc)
                raise ValueError(f"{key} ({method}): {problem}") from None
        return self


class QuadratsSection(_Section):
    #: side of the square quadrats (m); none: no quadrats
    grid_m: float | None = Field(default=2.5, gt=0)


class ComplexitySection(_Section):
    sizes_m: list[Annotated[float, Field(gt=0)]] = Field(default_factory=lambda: [0.5, 1.0, 2.0])
    step_m: float = Field(default=0.1, gt=0)
    #: from a DEM: habtools or exact definitions, area or hvar rugosity, its grain (m)
    convention: Literal["habtools", "exact"] = "habtools"
    method: Literal["area", "hvar"] = "area"
    L0_m: float | None = Field(default=None, gt=0)


#: ``[sdm]``: the habitat models' settings, as ``reefcensus sdm`` reads them
SDMSection = SDMSettings


class SegmentSection(_Section):
    #: segmentation checkpoint (file or bundled name, e.g. 'demo-kelp'); none: no stage
    checkpoint: str | None = None
    tile_size: int = Field(default=256, ge=32)
    overlap_px: int = Field(default=64, ge=0)
    batch_size: int = Field(default=4, ge=1)
    device: str | None = None


class TaxonSection(_Section):
    """What a label is, for OBIS/GBIF: a WoRMS name and its LSID."""

    scientificName: str = Field(min_length=1)
    scientificNameID: str = Field(pattern=r"^urn:lsid:marinespecies\.org:taxname:\d+$")


class ExportSection(_Section):
    #: exports written into the run folder: coco.json, viame.csv, dwca.zip
    formats: list[Literal["coco", "viame", "dwc"]] = Field(default_factory=list)
    #: label -> taxon (needed by dwc)
    taxa: dict[str, TaxonSection] = Field(default_factory=dict)
    #: label -> COCO category id (default: the source's ids, then numbered after them)
    categories: dict[str, int] = Field(default_factory=dict)
    #: globally unique survey id (occurrenceID = <id>:individual:<n>); default from the
    #: survey's name and first day
    dataset_id: str | None = None
    #: the navigation's stated horizontal accuracy (m), part of coordinateUncertaintyInMeters
    navigation_accuracy_m: float = Field(default=1.0, gt=0)
    sampling_protocol: str = (
        "image survey (AUV or diver rig); targets detected automatically by a CNN in the "
        "photomosaic (stationary) or raw images (mobile), localised and aggregated into "
        "individuals by reefcensus"
    )
    verification: str = "unverified"
    creator: str = "reefcensus"


class PipelineConfig(_Section):
    seed: int = 0
    detections: DetectionsSection = Field(default_factory=DetectionsSection)
    localise: LocaliseSection = Field(default_factory=LocaliseSection)
    aggregate: AggregateSection = Field(default_factory=AggregateSection)
    quadrats: QuadratsSection = Field(default_factory=QuadratsSection)
    complexity: ComplexitySection = Field(default_factory=ComplexitySection)
    sdm: SDMSection | None = Field(default_factory=SDMSection)
    segment: SegmentSection = Field(default_factory=SegmentSection)
    export: ExportSection = Field(default_factory=ExportSection)


def load_pipeline_config(path: str | Path | None) -> tuple[PipelineConfig, Path | None]:
    if path is None:
        return PipelineConfig(), None
    path = Path(path)
    return load_toml(path, PipelineConfig, "a pipeline TOML"), path.parent
