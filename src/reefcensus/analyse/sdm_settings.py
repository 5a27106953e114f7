"""The settings of the habitat models (:mod:`reefcensus.analyse.habitat_models`): one
pydantic model, read by the pipeline (``[sdm]`` of ``pipeline.toml``,
:class:`~reefcensus.pipeline.config.SDMSection` is this model) and by ``reefcensus sdm``
(one flag per field: ``--min-distance-m`` is ``min_distance_m``), so a setting has one name,
one default and one check everywhere.  Imports pydantic alone: the pipeline's configuration,
below every stage, is made of it."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class SDMSettings(BaseModel):
    """The habitat models' settings (``[sdm]``)."""

    model_config = ConfigDict(extra="forbid")
    label: str | None = Field(
        default=None, description="the label whose individuals are modelled (none: all)"
    )
    min_distance_m: float = Field(
        default=1.0, ge=0, description="pseudo-absence: least distance to a presence, m"
    )
    max_distance_m: float = Field(
        default=3.0,
        gt=0,
        description="pseudo-absence: most distance to the nearest presence, m",
    )
    draws: int = Field(
        default=50,
        ge=0,
        description="draws of which individuals are real (each kept with its p_real): the "
        "point process's intervals and MaxEnt's spread; 0: the weighted fits only",
    )
