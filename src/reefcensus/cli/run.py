"""``reefcensus run | export | demo``: the whole pipeline on a survey."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, SurveyArg, _emit, err
from reefcensus.cli.survey import _survey_lines


@app.command("run")
def run_cmd(
    survey: SurveyArg,
    output: Annotated[Path, Output(help="output folder")] = Path("reefcensus-run"),
    config: Annotated[Path | None, typer.Option(help="pipeline.toml")] = None,
    detections: Annotated[
        Path | None, typer.Option(help="detections file (overrides the config)")
    ] = None,
    workers: Annotated[int | None, typer.Option(help="local dask workers for localisation")] = (
        None
    ),
    scheduler: Annotated[str | None, typer.Option(help="dask.distributed scheduler address")] = (
        None
    ),
    as_json: JsonFlag = False,
) -> None:
    """Run the pipeline on a survey (resumes an interrupted run in the same folder)."""
    from reefcensus.pipeline.config import load_pipeline_config
    from reefcensus.pipeline.run import run_pipeline

    cfg, cfg_dir = load_pipeline_config(config)
    if detections is not None:
        cfg.detections.path = detections.resolve()
    if workers is not None:
        cfg.localise.workers = cfg.detections.workers = workers
    if scheduler is not None:
        cfg.localise.scheduler = cfg.detections.scheduler = scheduler
    record = run_pipeline(survey, output, cfg, config_dir=cfg_dir)
    lines = [f"report: {output / 'report.html'}"]
    lines += _abundance_lines(record, "")
    dens = record["stages"].get("quadrats", {}).get("density_mean", {})
    lines += [f"{k}: mean density {v:.3f} m^-2" for k, v in dens.items()]
    _emit(
        {
            "summary": record["summary"],
            "stages": record["stages"],
            "report": str(output / "report.html"),
        },
        as_json,
        lines,
    )


@app.command("export")
def export_cmd(
    run_dir: Annotated[Path, typer.Argument(help="a finished run's folder")],
    fmt: Annotated[str, typer.Option("--format", "-f", help="coco | viame | dwc")],
    output: Annotated[Path, Output(help="file to write")],
    config: Annotated[
        Path | None,
        typer.Option(help="pipeline.toml whose \\[export] section to use (default: the run's)"),
    ] = None,
    survey: Annotated[
        Path | None, typer.Option(help="survey.toml (default: the one in run.json)")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Export a run's detections (COCO, VIAME CSV) or individuals (Darwin Core Archive)."""
    from reefcensus.pipeline.config import ExportSection, load_pipeline_config
    from reefcensus.pipeline.export import export_run

    if config is not None:
        options = load_pipeline_config(config)[0].export
    else:
        rec = run_dir / "run.json"
        recorded = json.loads(rec.read_text()) if rec.exists() else {}
        options = ExportSection.model_validate(recorded.get("config", {}).get("export", {}))
    result = export_run(run_dir, fmt, output, survey=survey, options=options)
    _emit(result, as_json, [f"{k}: {v}" for k, v in result.items()])


@app.command()
def demo(
    out_dir: Annotated[Path, typer.Argument(help="folder for the demo survey and outputs")] = Path(
        "demo-output"
    ),
    seed: Annotated[int, typer.Option(help="random seed of the synthetic survey")] = 0,
    checkpoint: Annotated[str, typer.Option(help="detector checkpoint (file or name)")] = "demo",
    score_threshold: Annotated[float, typer.Option(help="detector score threshold")] = 0.5,
    as_json: JsonFlag = False,
) -> None:
    """Render the embedded synthetic survey and run the whole pipeline on it, with the
    report: the bundled 'demo' detector finds urchins in the mosaic and lobsters in the raw
    images; the report compares everything with the survey's truth."""
    from reefcensus.formats import read_annotations
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.pipeline.run import run_pipeline
    from reefcensus.report.figures import write_frame_with_boxes, write_raster_preview
    from reefcensus.simulate.world import simulate_world
    from reefcensus.survey import load_survey

    # a survey already rendered there with this seed is kept: a rerun resumes every stage
    sim = simulate_world(out_dir / "survey", "demo", seed=seed, reuse=True)
    # the frames were rendered on two threads: what they freed in their malloc arenas goes
    # back to the system before the pipeline runs
    from reefcensus.detect.predict import release_freed_memory

    release_freed_memory()
    toml = Path(sim["outputs"]["survey"])
    done = "already rendered (kept)" if sim.get("reused") else "rendered"
    err.print(f"demo survey {done} in {toml.parent}", highlight=False)
    truth_boxes = toml.parent / "truth" / "boxes_coco.json"
    survey = load_survey(toml)
    result = survey.info()
    cfg = PipelineConfig.model_validate(
        {
            "seed": seed,
            "detections": {
                "checkpoint": checkpoint,
                "mosaic_labels": ["urchin"],
                "image_labels": ["lobster"],
                "score_threshold": score_threshold,
            },
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "bayes"}},
            "sdm": {"label": "urchin"},
            "segment": {"checkpoint": "demo-kelp", "tile_size": 128, "overlap_px": 32},
        }
    )
    record = run_pipeline(toml, out_dir / "run", cfg)
    truth = read_annotations(truth_boxes).table
    assert survey.mosaic_path is not None  # the demo always has one
    import pandas as pd

    detections = pd.read_parquet(out_dir / "run" / "detections.parquet")
    in_images = detections[detections["source"] == "image"]
    busiest = (in_images if len(in_images) else truth)["image_id"].value_counts().index[0]
    frame = survey.images.set_index("image_id").loc[busiest, "path"]
    figures = {
        "overview": str(out_dir / "run" / "fig_overview.png"),
        "mosaic": str(write_raster_preview(survey.mosaic_path, out_dir / "mosaic.png")),
        "frame": str(
            write_frame_with_boxes(
                toml.parent / frame,
                detections[detections["image_id"] == busiest],
                out_dir / "frame_with_detections.png",
            )
        ),
    }
    status = record["stages"]["localise"]["status"]
    result.update(
        survey_toml=str(toml),
        figures=figures,
        truth_boxes=len(truth),
        validation=record.get("validation"),
        localised=status,
        summary=record["summary"],
        report=str(out_dir / "run" / "report.html"),
    )
    lines = [
        f"reefcensus info {toml}",
        "",
        *_survey_lines(result),
        "",
        f"reefcensus run {toml} -o {out_dir / 'run'}  (detector: {checkpoint})",
        *_abundance_lines(record, "  "),
        *(
            [
                f"  detector vs truth: mAP@0.5 {v['map50']:.3f} "
                f"({', '.join(f'{k} {a:.3f}' for k, a in v['per_class'].items())}), "
                f"recall {v['recall']:.3f}"
            ]
            if (v := record.get("validation"))
            else []
        ),
        f"report: {result['report']}",
        *(f"figure: {p}" for p in figures.values()),
    ]
    _emit(result, as_json, lines)


def _count(value: float) -> str:
    """A count as a whole number, an interval end of a Poisson mean to one decimal."""
    return str(int(value)) if float(value).is_integer() else f"{float(value):.1f}"


def _abundance_lines(record: dict, indent: str) -> list[str]:
    """One line per label: the count, its method and its 95 % interval (the abundance
    posterior's, or the report's: the count corrected by the detector's measured rates, or a
    Poisson interval; ``run.json``'s ``abundance`` says how each was made)."""
    lines = []
    for label, s in record["summary"].items():
        a = record.get("abundance", {}).get(label, {})
        if "abundance_low_95" in s:
            low, high = (_count(s[k]) for k in ("abundance_low_95", "abundance_high_95"))
            interval = f" (95 % {low}-{high})"
        elif a.get("low") is not None and a.get("high") is not None:
            interval = f" (about {a['estimate']:.0f}, 95 % {a['low']:.0f}-{a['high']:.0f})"
        else:
            interval = ""
        lines.append(f"{indent}{label}: {s['abundance']} individuals by {s['method']}{interval}")
    return lines
