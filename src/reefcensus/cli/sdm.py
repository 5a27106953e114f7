"""``reefcensus sdm``: the habitat models of a table of presences against covariate rasters,
fitted as the pipeline's ``sdm`` stage fits them (:func:`reefcensus.analyse.habitat_models.
fit_habitat_models`): MaxEnt and the Poisson point-process model, each presence weighted by
its ``p_real`` where the table has that column.  The flags are the fields of ``[sdm]``
(:class:`reefcensus.analyse.sdm_settings.SDMSettings`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from reefcensus.analyse.sdm_settings import SDMSettings
from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, _about, _emit, _read_table
from reefcensus.errors import ReefcensusError

if TYPE_CHECKING:
    import pandas as pd

    from reefcensus.analyse.habitat_models import HabitatModels

_FIELDS = SDMSettings.model_fields


def _setting(name: str) -> Any:
    return typer.Option(help=f"{_FIELDS[name].description} ([sdm] {name})")


@app.command()
def sdm(
    presences: Annotated[
        Path | None,
        typer.Option(help="points with x, y (.csv, .gpkg, .parquet): detections or individuals"),
    ] = None,
    covariates: Annotated[
        str | None,
        typer.Option(
            help="covariate GeoTIFFs on one grid, comma separated (e.g. a complexity-raster stack)"
        ),
    ] = None,
    sample: Annotated[str | None, typer.Option(help="run on elapid's sample: bradypus")] = None,
    label: Annotated[str | None, _setting("label")] = None,
    min_distance_m: Annotated[float, _setting("min_distance_m")] = _FIELDS[
        "min_distance_m"
    ].default,
    max_distance_m: Annotated[float, _setting("max_distance_m")] = _FIELDS[
        "max_distance_m"
    ].default,
    draws: Annotated[int, _setting("draws")] = _FIELDS["draws"].default,
    no_weights: Annotated[
        bool,
        typer.Option("--no-weights", help="count every presence as real (ignore p_real)"),
    ] = False,
    truth_raster: Annotated[
        Path | None, typer.Option(help="true intensity (simulated surveys): report the oracle AUC")
    ] = None,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    output: Annotated[Path | None, Output(help="output folder")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Habitat models of presences against covariate rasters, as the pipeline's sdm stage fits
    them: MaxEnt (cross-validated AUC, point-biserial correlation, covariate importance, a
    prediction map; thesis 6.2.2) and a Poisson point-process model whose coefficients have
    95 % intervals; each presence weighted by its p_real where the table has one."""
    settings = _settings(label, min_distance_m, max_distance_m, draws)
    with _about(presences):
        if sample is not None:
            out = _bradypus(sample, seed)
        else:
            if presences is None or covariates is None:
                raise ReefcensusError("give --presences and --covariates (or --sample)")
            out = _fit_presences(
                presences, covariates, settings, not no_weights, truth_raster, seed, output
            )
    if output is not None:
        output.mkdir(parents=True, exist_ok=True)
        (output / "sdm.json").write_text(json.dumps(out, indent=2, default=float))
    _emit(out, as_json, summary_lines(out))


def _settings(label, min_distance_m, max_distance_m, draws) -> SDMSettings:
    """The flags as ``[sdm]`` settings; a value out of range: one error naming its flag."""
    from pydantic import ValidationError

    from reefcensus.aggregate.settings import first_problem

    values = dict(
        label=label, min_distance_m=min_distance_m, max_distance_m=max_distance_m, draws=draws
    )
    try:
        return SDMSettings.model_validate(values)
    except ValidationError as exc:
        key, problem = first_problem(exc)
        flag = f"--{key.replace('_', '-')}" if key else "sdm"
        raise ReefcensusError(f"{flag}: {problem}") from None


def _bradypus(sample: str, seed: int) -> dict[str, Any]:
    """MaxEnt on elapid's Bradypus sample (its own presences and background points)."""
    from reefcensus.analyse.sdm import fit_sdm

    if sample != "bradypus":
        raise ReefcensusError(f"unknown sample {sample!r}; elapid ships 'bradypus'")
    import elapid

    x, y = elapid.load_sample_data("bradypus")
    found = fit_sdm(x.astype(float), y, seed=seed).summary()
    return {**found, "weighted_by": "none (elapid's sample)"}


def _read_presences(path: Path, label: str | None) -> pd.DataFrame:
    """The rows of ``path`` that are presences: hits (a localised table), of ``label``
    (where given and the table has labels), with finite x, y; at least the models' least."""
    from reefcensus.analyse.habitat_models import MIN_PRESENCES

    pts = _read_table(path)
    if "status" in pts:
        pts = pts[pts["status"] == "hit"]
    if label is not None and "label" in pts:
        pts = pts[pts["label"] == label]
    pts = pts[np.isfinite(pts[["x", "y"]].to_numpy(float)).all(axis=1)]
    if len(pts) < MIN_PRESENCES:
        raise ReefcensusError(f"{path}: {len(pts)} presences; need at least {MIN_PRESENCES}")
    return pts


def _fit_presences(
    presences: Path,
    covariates: str,
    settings: SDMSettings,
    use_p_real: bool,
    truth_raster: Path | None,
    seed: int,
    output: Path | None,
) -> dict[str, Any]:
    """Both habitat models of the presences in ``presences`` (the sdm stage's code), with
    the oracle AUC and the files in ``output`` where asked."""
    from reefcensus.analyse.habitat_models import fit_habitat_models, presence_weights

    pts = _read_presences(presences, settings.label)
    weights, weighted_by = presence_weights(pts, use_p_real=use_p_real)
    paths = [c.strip() for c in covariates.split(",")]
    models = fit_habitat_models(
        pts[["x", "y"]].to_numpy(float),
        paths,
        settings,
        weights=weights,
        weighted_by=weighted_by,
        seed=seed,
    )
    found = models.record()
    if truth_raster is not None:
        found["oracle_auc"] = _oracle_auc(truth_raster, models)
    if output is not None:
        found.update(_write_outputs(output, models, paths))
    return found


def _oracle_auc(truth_raster: Path, models: HabitatModels) -> float:
    """The AUC of the true intensity at MaxEnt's presences and pseudo-absences."""
    from sklearn.metrics import roc_auc_score

    from reefcensus.analyse.sdm import sample_rasters

    xy = models.xy
    truth = sample_rasters([str(truth_raster)], xy[:, 0], xy[:, 1]).iloc[:, 0]
    ok = truth.notna().to_numpy()
    return float(roc_auc_score(models.labels[ok], truth[ok]))


def _write_outputs(output: Path, models: HabitatModels, paths: list[str]) -> dict[str, str]:
    """``sdm_points.csv`` (MaxEnt's points, their weights and covariates), the prediction
    GeoTIFF and its map in ``output``; returns their paths (``prediction``, ``map``)."""
    import pandas as pd

    from reefcensus.analyse.sdm import predict_raster
    from reefcensus.report.figures import plot_raster

    output.mkdir(parents=True, exist_ok=True)
    xy = models.xy
    points = pd.DataFrame(
        {"x": xy[:, 0], "y": xy[:, 1], "presence": models.labels, "weight": models.weights}
    )
    points.join(models.covariates).to_csv(output / "sdm_points.csv", index=False)
    columns = list(models.covariates.columns)
    tif = predict_raster(models.maxent.model, paths, columns, str(output / "sdm_prediction.tif"))
    figure = plot_raster(
        Path(tif),
        output / "sdm_map.png",
        "habitat suitability (MaxEnt)",
        "suitability (cloglog)",
        xy[models.labels == 1],
    )
    return {"prediction": tif, "map": str(figure)}


def summary_lines(found: dict[str, Any]) -> list[str]:
    """What the command prints: the weighting, MaxEnt's scores, the oracle AUC, and the
    point process's coefficients with their intervals."""
    lines = [_weighting_line(found)]
    lines.append(
        f"MaxEnt: AUC {found['auc_mean']:.3f} +/- {found['auc_sd']:.3f} (5-fold), "
        f"point-biserial r {found['correlation']:.3f}, {found['n_presence']} presences, "
        f"{found['n_absence']} absences"
    )
    if "oracle_auc" in found:
        lines.append(f"oracle AUC (true intensity): {found['oracle_auc']:.3f}")
    return lines + _ppm_lines(found)


def _weighting_line(found: dict[str, Any]) -> str:
    by = found["weighted_by"]
    if by != "p_real":
        return f"presences weighted by {by}"
    return (
        f"presences weighted by p_real: {found['expected_real']:.1f} expected real of "
        f"{found['n_presence'] + found['n_dropped_no_covariates']}"
    )


def _ppm_lines(found: dict[str, Any]) -> list[str]:
    if "ppm_skipped" in found:
        return [f"point process: not fitted ({found['ppm_skipped']})"]
    if "ppm" not in found:
        return []
    ppm, comparison = found["ppm"], found["comparison"]
    over = (
        f"over {ppm['draws']} draws of which individuals are real (seed {ppm['seed']})"
        if found["weighted_by"] == "p_real"
        else "(every individual real: the fit's normal approximation)"
    )
    lines = [
        f"point process: log density linear in each covariate per SD over {ppm['area_m2']:.0f} "
        f"m^2, 95 % intervals {over}; rank correlation with MaxEnt "
        f"{comparison['rank_correlation']:.2f}"
    ]
    for c in ppm["coefficients"]:
        line = f"  {c['covariate']}: b {c['per_sd']:.2f} ({_interval(c['low'], c['high'])})"
        if found["weighted_by"] == "p_real":  # beside it, one association at face value
            line += (
                f"; every individual real: {c['per_sd_certain']:.2f} "
                f"({_interval(c['low_certain'], c['high_certain'])})"
            )
        lines.append(line)
    return lines + [f"  note: {note}" for note in ppm["notes"]]


def _interval(low: float, high: float) -> str:
    if not (np.isfinite(low) and np.isfinite(high)):
        return "no interval"
    return f"{low:.2f} to {high:.2f}"
