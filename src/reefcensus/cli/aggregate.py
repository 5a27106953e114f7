"""``reefcensus aggregate``: repeat detections into individuals, with the abundance."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, _emit, _read_table, err
from reefcensus.errors import ReefcensusError


def _pair(text: str | None, option: str) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise ReefcensusError(f"{option}: expected two numbers 'A,B', got {text!r}") from None
    if not (a > 0 and b > 0):
        raise ReefcensusError(f"{option}: both numbers must be positive, got {text!r}")
    return a, b


METHOD_HELP = (
    "bayes (moving animals, with image footprints: abundance posterior with P_D and false "
    "alarms learnt; the default when footprints are known), exact (the thesis score, exact "
    "MAP), mht (the thesis tracker), dbscan (a clustering baseline), stationary (repeat views "
    "of animals that do not move), unique (mosaic detections: one each)"
)


@app.command()
def aggregate(
    localised: Annotated[
        Path | None, typer.Argument(help="localised table (.gpkg, .parquet, .csv); or use --preset")
    ] = None,
    method: Annotated[str, typer.Option(help=METHOD_HELP)] = "auto",
    preset: Annotated[
        str | None, typer.Option(help="simulated detections instead: table5.1, fig5.12 or lobster")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of the --preset simulation and the sampler")] = 0,
    sigma2: Annotated[float | None, typer.Option(help="random-walk variance, m^2/s")] = None,
    density: Annotated[float | None, typer.Option(help="expected density, m^-2")] = None,
    footprint_area: Annotated[float | None, typer.Option(help="image footprint V, m^2")] = None,
    gate_d2: Annotated[
        float | None,
        typer.Option(help="Mahalanobis gate (chi-square; default 9.21, bayes 13.8)"),
    ] = None,
    gate_distance: Annotated[
        float | None, typer.Option(help="maximum link length, m (default 2, bayes 3)")
    ] = None,
    n_scan: Annotated[int, typer.Option(help="MHT N-scan pruning depth (0: none)")] = 5,
    max_track_length: Annotated[int | None, typer.Option(help="MHT: longest track")] = None,
    k: Annotated[int, typer.Option(help="exact: number of best hypotheses per group")] = 10,
    eps: Annotated[
        float | None,
        typer.Option(help="dbscan eps (default 1.0 m) / stationary radius (default 0.15 m)"),
    ] = None,
    min_samples: Annotated[int, typer.Option(help="dbscan min_samples")] = 2,
    keep_noise: Annotated[
        bool, typer.Option(help="dbscan: keep noise points as individuals")
    ] = False,
    p_detect: Annotated[
        float | None,
        typer.Option(
            help="detection probability: bayes fixes it instead of learning it; exact uses "
            "the observation model with it"
        ),
    ] = None,
    false_alarms: Annotated[
        float | None,
        typer.Option(help="false alarms per image: fixed instead of learnt (exact: 0.02)"),
    ] = None,
    p_detect_prior: Annotated[
        str | None, typer.Option(help="bayes: Beta prior 'a,b' of P_D (default 1,1: flat)")
    ] = None,
    false_alarm_prior: Annotated[
        str | None,
        typer.Option(help="bayes: Gamma prior 'shape,rate' of false alarms per image (1,10)"),
    ] = None,
    localisation_sd: Annotated[
        float | None,
        typer.Option(help="bayes: position error of a detection per axis, m (default 0.05)"),
    ] = None,
    sweeps: Annotated[
        int | None,
        typer.Option(
            help="bayes: MCMC sweeps, a fifth of them burn-in (default 1500; fewer "
            "above 10^4 detections)"
        ),
    ] = None,
    footprints: Annotated[
        Path | None,
        typer.Option(help="image footprints CSV (timestamp,xmin,ymin,xmax,ymax), for bayes"),
    ] = None,
    learn_density: Annotated[
        bool,
        typer.Option(
            help="bayes: learn the density (prior: exponential with mean --density); "
            "--no-learn-density takes --density as known"
        ),
    ] = True,
    posterior: Annotated[
        bool,
        typer.Option(
            help="bayes: sample the posterior (--no-posterior: P_D and false alarms learnt "
            "from the first 20,000 detections, then the MAP of all, no interval)"
        ),
    ] = True,
    output: Annotated[Path | None, Output(help="individuals .gpkg (+ CSVs beside it)")] = None,
    plot: Annotated[
        Path | None, typer.Option(help="hypothesis scores or the abundance posterior (PNG)")
    ] = None,
    crs: Annotated[
        str | None,
        typer.Option(help="CRS of x, y for the output (default: the input GeoPackage's)"),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Repeat detections -> individuals, with the abundance and its 95 % interval."""
    import pandas as pd

    from reefcensus.aggregate import RandomWalkModel
    from reefcensus.aggregate import aggregate as run_aggregate
    from reefcensus.aggregate.aggregate import AGGREGATORS

    if method != "auto" and method not in AGGREGATORS:
        raise ReefcensusError(
            f"--method {method!r}: unknown aggregation method (expected auto or one of "
            f"{', '.join(sorted(AGGREGATORS))})"
        )

    defaults = {"sigma2_m2_per_s": 0.0094, "footprint_area_m2": 1.6 * 1.3, "density_per_m2": 0.03}
    foot = None
    if preset is not None:
        from reefcensus.simulate.pointprocess import (
            PRESETS,
            simulate_point_process,
            table51_detections,
        )

        if preset not in PRESETS:
            raise ReefcensusError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
        cfg = PRESETS[preset]
        sim = simulate_point_process(preset, seed=seed)
        table = table51_detections() if preset == "table5.1" else sim.detections
        foot = sim.footprints if preset != "table5.1" else None
        if preset != "table5.1":
            true_n = int(table.loc[table["individual_id"] >= 0, "individual_id"].nunique())
            err.print(
                f"simulated {preset} survey (seed {seed}): {len(table)} detections, "
                f"{true_n} individuals detected at least once (the truth)",
                highlight=False,
                soft_wrap=True,
            )
        area = cfg.region_x_m * cfg.region_y_m
        defaults = {
            "sigma2_m2_per_s": cfg.sigma2_m2_per_s,
            "footprint_area_m2": cfg.footprint_x_m * cfg.footprint_y_m,
            # the preset's nominal density: never the simulation's own count
            "density_per_m2": cfg.density_per_m2 or (cfg.n_individuals or 1) / area,
            "localisation_sd_m": max(cfg.localisation_noise_m, 0.01),
        }
    elif localised is not None:
        table = _read_table(localised)
    else:
        raise ReefcensusError("give a localised table or --preset")
    if footprints is not None:
        if not footprints.is_file():
            raise ReefcensusError(f"{footprints}: footprints file not found")
        foot = pd.read_csv(footprints)
    if method == "auto":
        method = "bayes" if foot is not None else "exact"
        if foot is None:
            err.print(
                "no image footprints (--footprints): using the exact method, which "
                "cannot learn P_D or false alarms",
                highlight=False,
                soft_wrap=True,
            )
    bayes = method == "bayes"
    model = RandomWalkModel(
        sigma2_m2_per_s=sigma2 if sigma2 is not None else defaults["sigma2_m2_per_s"],
        footprint_area_m2=footprint_area
        if footprint_area is not None
        else defaults["footprint_area_m2"],
        density_per_m2=density if density is not None else defaults["density_per_m2"],
        gate_d2=gate_d2 if gate_d2 is not None else (13.8 if bayes else 9.21),
        gate_max_distance_m=gate_distance if gate_distance is not None else (3.0 if bayes else 2.0),
        localisation_sd_m=(
            localisation_sd
            if localisation_sd is not None
            else defaults.get("localisation_sd_m", 0.05)
        )
        if bayes
        else 0.0,
        gate_max_gap_s=600.0 if bayes else None,
    )
    observation = None
    if p_detect is not None and method == "exact":
        from reefcensus.aggregate.observation import ObservationModel

        observation = ObservationModel(
            p_detect=p_detect,
            false_alarms_per_image=false_alarms if false_alarms is not None else 0.02,
            footprints=foot,
        )
    by_method: dict[str, dict[str, Any]] = {
        "exact": {"model": model, "k": k, "observation": observation},
        "mht": {"model": model, "n_scan": n_scan or None, "max_track_length": max_track_length},
        "dbscan": {
            "eps_m": eps if eps is not None else 1.0,
            "min_samples": min_samples,
            "keep_noise": keep_noise,
        },
        "stationary": {"radius_m": eps if eps is not None else 0.15},
        "unique": {},
    }
    if bayes:
        from reefcensus.aggregate.bayes import Priors

        prior_kw: dict[str, Any] = {
            "p_detect": p_detect,
            "false_alarms_per_image": false_alarms,
        }
        pd_prior = _pair(p_detect_prior, "--p-detect-prior")
        fa_prior = _pair(false_alarm_prior, "--false-alarm-prior")
        if pd_prior:
            prior_kw["p_detect_beta"] = pd_prior
        if fa_prior:
            prior_kw["false_alarms_gamma"] = fa_prior
        by_method["bayes"] = {
            "model": model,
            "footprints": foot,
            "priors": Priors(**prior_kw),
            "sweeps": sweeps,
            "seed": seed,
            "posterior": posterior,
        }
    result = run_aggregate(table, method, **by_method.get(method, {}))
    summary = result.summary()
    h = result.hypotheses
    best = None
    if len(h):
        tops = h[h["rank"] == 0]
        best = {
            "score": float(tops["score"].sum()),
            "abundance": int(tops["abundance"].sum()),
            "tracks": [t for js in tops["tracks"] for t in json.loads(js)],
        }
    out = {**summary, "best": best}
    if output is not None:
        from reefcensus.crs import local_crs, parse_crs
        from reefcensus.report.writers import write_geopackage

        crs_text = crs
        if crs_text is None and localised is not None and localised.suffix.lower() == ".gpkg":
            import pyogrio

            crs_text = pyogrio.read_info(localised)["crs"]
        if crs_text is None:
            err.print(
                "no --crs given: individuals are written in a local frame at (0, 0)",
                highlight=False,
            )
        crs_obj = parse_crs(crs_text) if crs_text else local_crs(0.0, 0.0)
        ind = result.individuals.drop(columns="track")
        write_geopackage(ind, output, "individuals", crs_obj)
        result.hypotheses.to_csv(output.with_name(output.stem + "_hypotheses.csv"), index=False)
        result.assignments.to_csv(output.with_name(output.stem + "_assignments.csv"), index=False)
        result.rejected.to_csv(output.with_name(output.stem + "_rejected.csv"), index=False)
        out["outputs"] = {"individuals": str(output)}
        if result.abundance_pmf is not None:
            pmf_path = output.with_name(output.stem + "_abundance_pmf.csv")
            result.abundance_pmf.to_csv(pmf_path, index=False)
            out["outputs"]["abundance_pmf"] = str(pmf_path)
    if plot is not None:
        if bayes and result.abundance_pmf is not None:
            from reefcensus.report.figures import plot_abundance_posterior

            out["plot"] = str(plot_abundance_posterior(result.abundance_pmf, result.meta, plot))
        elif len(h):
            from reefcensus.report.figures import plot_hypotheses

            out["plot"] = str(plot_hypotheses(h, plot))
    lines = [
        f"{summary['method']}: {summary['abundance']} individuals from {summary['detections']} "
        f"detections ({summary['rejected']} rejected), {summary['groups']} groups, "
        f"{summary['hypotheses']} hypotheses"
    ]
    if bayes:
        m = result.meta
        interval = (
            f"95 % {m['abundance_low_95']}-{m['abundance_high_95']}"
            if m.get("abundance_low_95") is not None
            else "no interval: --no-posterior"
        )
        lines = [
            f"bayes: abundance {m['abundance_mean']:.1f} (median {m['abundance_median']}, "
            f"{interval}, MAP "
            f"{m['abundance_map']}) from {summary['detections'] + summary['rejected']} "
            f"detections ({summary['rejected']} judged false alarms)"
        ]
        for label, v in m["labels"].items():
            head = (
                f"  {label}: {v['abundance_mean']:.1f} (95 % {v['abundance_low_95']}-"
                f"{v['abundance_high_95']})"
                if v["posterior"]
                else f"  {label}: {v['abundance_mean']:.0f} (MAP)"
            )
            lines.append(
                f"{head}; P_D {v['p_detect_mean']:.2f} "
                f"({v['p_detect_95'][0]:.2f}-{v['p_detect_95'][1]:.2f}), false alarms per "
                f"image {v['false_alarms_per_image_mean']:.3f} "
                f"({v['false_alarms_per_image_95'][0]:.3f}-"
                f"{v['false_alarms_per_image_95'][1]:.3f}), "
                f"density {v['density_per_m2_mean']:.3f} m^-2"
            )
    elif "abundance_low_95" in result.meta:
        m = result.meta
        lines.append(f"  95 % interval {m['abundance_low_95']}-{m['abundance_high_95']}")
    _emit(out, as_json, lines)
