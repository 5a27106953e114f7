"""Stage ``report``: ``report.html`` with its PNG figures, from every stage's outputs and
records (and, for simulated surveys, validation against the truth), and ``pipeline.toml``,
the run's settings that ``reefcensus run --config`` reads back."""

from __future__ import annotations

from reefcensus.pipeline.stage import Context, Stage

#: what the report adds to the run record (kept in its stage record, so a resumed report
#: still gives them to run.json): the validation against a simulated truth and every label's
#: abundance estimate with its 95 % interval and how it was computed
VALIDATION_KEYS = ("validation", "validation_segment", "abundance")


def run(ctx: Context) -> dict:
    from reefcensus.pipeline.report import write_report

    info: dict = {"report": str(write_report(ctx.out, ctx.survey, ctx.record, base=ctx.base))}
    info.update({k: ctx.record[k] for k in VALIDATION_KEYS if k in ctx.record})
    return info


STAGE = Stage(
    name="report",
    run=run,
    config=lambda cfg: {},
    upstream=(
        "detections",
        "localise",
        "confirm",
        "aggregate",
        "quadrats",
        "complexity",
        "sdm",
        "segment",
        "export",
    ),
    outputs=("report.html", "pipeline.toml"),
)
