"""``reefcensus simulate ... | experiment ...``: surveys with known truth, and the experiments
on them."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, _about, _emit
from reefcensus.errors import ReefcensusError

experiment_app = typer.Typer(no_args_is_help=True, help="Experiments on simulated surveys.")


app.add_typer(experiment_app, name="experiment")


@experiment_app.command("robustness")
def experiment_robustness(
    runs: Annotated[int, typer.Option(help="simulated fig5.12 surveys")] = 50,
    seed: Annotated[int, typer.Option(help="first seed")] = 0,
    output: Annotated[Path, Output(help="output folder")] = Path("robustness"),
    as_json: JsonFlag = False,
) -> None:
    """Thesis Fig. 5.13: tracker sigma^2 and density varied around the truth; how often do
    wrong hypotheses outscore the true one?"""
    from reefcensus.aggregate.experiments import robustness, write_experiment

    per_run, summary = robustness(runs, seed=seed)
    paths = write_experiment(
        "robustness", output, {"runs": per_run, "summary": summary}, {"runs": runs, "seed": seed}
    )
    from reefcensus.report.figures import plot_robustness

    paths["plot"] = str(plot_robustness(summary, output / "robustness.png"))
    result = {"outputs": paths, "summary": summary.to_dict("records")}
    _emit(
        result, as_json, [summary.to_string(index=False), *(f"wrote {p}" for p in paths.values())]
    )


@experiment_app.command("accuracy")
def experiment_accuracy(
    seeds: Annotated[int, typer.Option(help="seeds per preset")] = 5,
    output: Annotated[Path, Output(help="output folder")] = Path("accuracy"),
    as_json: JsonFlag = False,
) -> None:
    """Abundance from raw counts, DBSCAN, the thesis MHT, the exact MAP and the exact MAP with
    the observation model, against the truth, on simulated lobster and fig5.12 surveys."""
    from reefcensus.aggregate.experiments import accuracy, write_experiment

    table = accuracy(seeds=tuple(range(seeds)))
    summary = (
        table.groupby(["preset", "method"], sort=False)
        .agg(
            runs=("seed", "count"),
            mean_true_detected=("true_detected", "mean"),
            mean_estimate=("estimate", "mean"),
            mean_error=("error_vs_detected", "mean"),
            mean_abs_error=("error_vs_detected", lambda v: float(np.abs(v).mean())),
            link_precision=("link_precision", "mean"),
            link_recall=("link_recall", "mean"),
        )
        .reset_index()
    )
    paths = write_experiment(
        "accuracy", output, {"runs": table, "summary": summary}, {"seeds": seeds}
    )
    result = {"outputs": paths, "summary": summary.to_dict("records")}
    _emit(
        result, as_json, [summary.to_string(index=False), *(f"wrote {p}" for p in paths.values())]
    )


def _grid_values(text: str | None, option: str) -> tuple:
    """A comma-separated list of an experiment's true settings; (None,): the preset's own."""
    if text is None:
        return (None,)
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ReefcensusError(
            f"{option}: expected numbers separated by commas, got {text!r}"
        ) from None


@experiment_app.command("calibration")
def experiment_calibration(
    seeds: Annotated[int, typer.Option(help="surveys per setting")] = 20,
    presets: Annotated[str, typer.Option(help="presets, comma-separated")] = "lobster,fig5.12",
    p_detect: Annotated[
        str | None, typer.Option(help="true P_D values, e.g. 0.6,0.8,0.95 (default: preset's)")
    ] = None,
    false_alarms: Annotated[
        str | None, typer.Option(help="true false alarms per image, e.g. 0,0.02,0.05")
    ] = None,
    density_factors: Annotated[str, typer.Option(help="true density x preset's")] = "1",
    sigma2_factors: Annotated[str, typer.Option(help="true sigma^2 x preset's")] = "1",
    localisation_noise: Annotated[
        str | None, typer.Option(help="true localisation error, m, e.g. 0.05,0.3")
    ] = None,
    region: Annotated[
        str | None, typer.Option(help="side of a square survey region, m (default: preset's)")
    ] = None,
    grid: Annotated[
        str | None,
        typer.Option(
            help="a named set of settings instead of the axes above: misspecification (issue "
            "25: localisation error x sigma^2 x P_D x false alarms, a dense and a tiny survey; "
            "66 cells) or scenarios (the issue's five)"
        ),
    ] = None,
    methods: Annotated[
        str,
        typer.Option(
            help="raw, dbscan, exact, bayes, bayes-urchins (P_D prior from urchins), "
            "bayes-evidence (that, and 40 verified detections: false-alarm prior and scores), "
            "bayes-evidence-sigma2 (that, and σ² learnt), stonesoup (comma-separated)"
        ),
    ] = "raw,dbscan,exact,bayes",
    output: Annotated[Path, Output(help="output folder")] = Path("calibration"),
    as_json: JsonFlag = False,
) -> None:
    """Bias, RMSE, 95 % coverage and interval width of every method on the same simulated
    surveys, with P_D and false alarms learnt by bayes (never given), across true settings."""
    from reefcensus.aggregate.experiments import (
        CALIBRATION_METHODS,
        ISSUE_SCENARIOS,
        MISSPECIFICATION_CELLS,
        calibration,
        calibration_summary,
        write_experiment,
    )

    chosen = tuple(m.strip() for m in methods.split(","))
    unknown = [m for m in chosen if m not in CALIBRATION_METHODS]
    if unknown:
        raise ReefcensusError(
            f"--methods: unknown method(s) {', '.join(unknown)} "
            f"(choose from {', '.join(CALIBRATION_METHODS)})"
        )
    named = {"misspecification": MISSPECIFICATION_CELLS, "scenarios": ISSUE_SCENARIOS}
    if grid is not None and grid not in named:
        raise ReefcensusError(f"--grid: unknown grid {grid!r} (choose from {', '.join(named)})")
    table = calibration(
        seeds=tuple(range(seeds)),
        localisation_noise=_grid_values(localisation_noise, "--localisation-noise"),
        region_m=_grid_values(region, "--region"),
        cells=named[grid] if grid is not None else None,
        presets=tuple(p.strip() for p in presets.split(",")),
        p_detect=_grid_values(p_detect, "--p-detect"),
        false_alarms=_grid_values(false_alarms, "--false-alarms"),
        density_factors=_grid_values(density_factors, "--density-factors"),
        sigma2_factors=_grid_values(sigma2_factors, "--sigma2-factors"),
        methods=chosen,
    )
    summary = calibration_summary(table)
    paths = write_experiment(
        "calibration", output, {"runs": table, "summary": summary}, {"seeds": seeds}
    )
    result = {"outputs": paths, "summary": summary.to_dict("records")}
    shown = summary[
        [
            "preset",
            "p_detect",
            "false_alarms_per_image",
            "density_factor",
            "sigma2_factor",
            "localisation_noise_m",
            "region_m",
            "method",
            "surveys",
            "truth",
            "bias",
            "bias_pct",
            "rmse",
            "coverage",
            "mean_width",
            "ari",
            "hota",
        ]
    ].rename(  # short headers keep the printed table narrow; the CSV and JSON keep the names
        columns={
            "p_detect": "P_D",
            "false_alarms_per_image": "fa/image",
            "density_factor": "density x",
            "sigma2_factor": "sigma2 x",
            "localisation_noise_m": "loc m",
            "region_m": "region m",
            "bias_pct": "bias %",
            "mean_width": "width",
        }
    )
    # the localisation error and region only where they vary (the table stays narrow)
    shown = shown.drop(columns=[c for c in ("loc m", "region m") if shown[c].nunique() <= 1])
    _emit(
        result,
        as_json,
        [shown.round(3).to_string(index=False), *(f"wrote {p}" for p in paths.values())],
    )


@experiment_app.command("finetune")
def experiment_finetune(
    checkpoint: Annotated[str, typer.Argument(help="generic checkpoint (file or bundled name)")],
    surveys: Annotated[
        list[str], typer.Argument(help="NAME=FOLDER or NAME=MOSAIC.tif of simulated surveys")
    ],
    annotations: Annotated[int, typer.Option(help="one-click site annotations")] = 43,
    steps: Annotated[int, typer.Option(help="fine-tuning steps")] = 60,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    output: Annotated[Path | None, Output(help="CSV of the table")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Thesis Table 4.1 in miniature: mAP@0.5 of a generic detector and of the same detector
    fine-tuned on a few one-click annotations, per simulated survey."""
    from reefcensus.detect.experiments import finetune_experiment

    try:
        pairs = dict(s.split("=", 1) for s in surveys)
    except ValueError:
        raise ReefcensusError(f"surveys must be NAME=PATH, got {surveys}") from None
    with _about(checkpoint, surveys):
        table = finetune_experiment(
            checkpoint, pairs, n_annotations=annotations, max_steps=steps, seed=seed
        )
    if output is not None:
        table.to_csv(output, index=False)
    _emit(
        {"table": table.to_dict("records"), "output": None if output is None else str(output)},
        as_json,
        [
            "mAP@0.5 on the held-out half of each survey",
            table[["survey", "generic", "finetuned", "gain", "n_annotations", "steps"]]
            .round(3)
            .to_string(index=False),
        ],
    )


simulate_app = typer.Typer(no_args_is_help=True, help="Simulated surveys with known truth.")


app.add_typer(simulate_app, name="simulate")


@simulate_app.command("detections")
def simulate_detections(
    preset: Annotated[str, typer.Option(help="table5.1, fig5.12 or lobster")] = "lobster",
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    output: Annotated[Path, Output(help="output folder")] = Path("simulated-detections"),
    habitat_effect: Annotated[
        str | None,
        typer.Option(
            help="the animals keep to habitat covariates: b per covariate, comma-separated "
            "(ln density per unit of each smooth standardised covariate, written as "
            "habitat.tif, one band each); e.g. 1.0 or 1.0,-0.5"
        ),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Point-process survey (thesis 5.6): detections with truth, tracks and footprints."""
    from reefcensus.simulate.pointprocess import (
        PRESETS,
        simulate_point_process,
        write_point_process,
    )

    if preset not in PRESETS:
        raise ReefcensusError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    overrides: dict[str, Any] = {}
    if habitat_effect is not None:
        try:
            overrides["habitat_effect"] = tuple(float(v) for v in habitat_effect.split(","))
        except ValueError:
            raise ReefcensusError(
                f"--habitat-effect: expected numbers 'B[,B...]', got {habitat_effect!r}"
            ) from None
    sim = simulate_point_process(preset, seed=seed, **overrides)
    paths = write_point_process(sim, output)
    summary = sim.summary()
    result = {
        k: summary[k] for k in ("detections", "individuals", "images", "false_positives", "seed")
    }
    result["outputs"] = paths
    _emit(
        result,
        as_json,
        [
            f"{result['detections']} detections of {result['individuals']} "
            f"individuals in {result['images']} images -> {output}"
        ],
    )


@simulate_app.command("shift")
def simulate_shift(
    mosaic: Annotated[Path, typer.Argument(help="mosaic GeoTIFF of a simulated survey")],
    output: Annotated[Path, Output(help="shifted GeoTIFF")],
    blur: Annotated[float, typer.Option(help="Gaussian blur sigma (px)")] = 1.5,
    as_json: JsonFlag = False,
) -> None:
    """A darker, bluer, blurred copy of a mosaic: another "site" for fine-tuning tests."""
    from reefcensus.simulate.shift import shift_domain

    path = shift_domain(mosaic, output, blur_sigma_px=blur)
    _emit({"output": str(path)}, as_json, [f"shifted mosaic -> {path}"])


@simulate_app.command("survey")
def simulate_survey(
    preset: Annotated[str, typer.Option(help="demo, full or tiny")] = "demo",
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    output: Annotated[Path, Output(help="output folder")] = Path("simulated-survey"),
    stereo_baseline: Annotated[
        float | None, typer.Option(help="render a stereo rig with this baseline (m); default mono")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="override a world parameter, e.g. --set lobster_density_per_m2=0.3"
        ),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Render a synthetic reef survey (images, navigation, calibration, mesh, mosaic, DEM and
    truth) that `reefcensus info` and every reader accept."""
    import dataclasses

    from reefcensus.simulate.world import PRESETS, WorldConfig, simulate_world

    if preset not in PRESETS:
        raise ReefcensusError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    overrides: dict[str, Any] = {"stereo_baseline_m": stereo_baseline} if stereo_baseline else {}
    fields = {f.name: f for f in dataclasses.fields(WorldConfig)}
    for item in set_ or []:
        key, _, value = item.partition("=")
        if key not in fields or not value:
            raise ReefcensusError(
                f"--set {item!r}: expected NAME=VALUE, NAME one of {sorted(fields)}"
            )
        default = getattr(PRESETS[preset], key)
        try:
            overrides[key] = (
                type(default)(value) if isinstance(default, (int, float, str)) else float(value)
            )
        except ValueError:
            raise ReefcensusError(
                f"--set {item!r}: {value!r} is not a {type(default).__name__}"
            ) from None
    result = simulate_world(output, preset, seed=seed, **overrides)
    _emit(
        result,
        as_json,
        [
            f"{result['images']} images of {result['urchins']} urchins and {result['lobsters']} "
            f"lobsters ({result['detections']} visible in frames) -> {output}",
            f"survey: {result['outputs']['survey']}",
        ],
    )
