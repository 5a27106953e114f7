"""Stage ``aggregate``: localised detections -> individuals, one method per label (e.g. the
bayes abundance posterior for lobsters, stationary clustering for urchins).  Outputs
``individuals.gpkg`` (layers ``individuals`` and ``tracks``), ``individuals.parquet``,
``hypotheses.csv``, ``aggregate_rejected.csv`` and, for bayes, ``footprints.parquet`` and
``abundance_posterior.csv`` (:mod:`reefcensus.pipeline.aggregation`)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from reefcensus.pipeline.stage import Context, Stage


def run(ctx: Context) -> dict:
    from reefcensus.pipeline.aggregation import aggregate_by_label

    confirmed = ctx.config.detections.confirm_k > 0
    loc = pd.read_parquet(ctx.out / ("confirmed.parquet" if confirmed else "localised.parquet"))
    return aggregate_by_label(
        loc,
        ctx.survey,
        ctx.config.aggregate,
        ctx.out,
        seed=ctx.config.seed,
        base=ctx.base,
        convention=ctx.config.localise.convention,
    )


def _inputs(ctx: Context) -> list[Path]:
    """The verification verdicts, when the false-alarm prior is derived from them."""
    path = ctx.config.aggregate.verdicts
    ac = ctx.config.aggregate
    if path is None or (ac.false_alarm_prior != "from-verdicts" and not ac.scores_from_verdicts):
        return []
    return [path if path.is_absolute() else ctx.base / path]


STAGE = Stage(
    name="aggregate",
    run=run,
    config=lambda cfg: {"aggregate": cfg.aggregate.model_dump(mode="json"), "seed": cfg.seed},
    inputs=_inputs,
    upstream=("detections", "localise", "confirm"),
    outputs=(
        "individuals.gpkg",
        "individuals.parquet",
        "hypotheses.csv",
        "aggregate_rejected.csv",
        "footprints.parquet",
        "abundance_posterior.csv",
    ),
)
