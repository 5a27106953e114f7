"""``reefcensus aggregate``: repeat detections into individuals, with the abundance.

The command is thin: its flags are the fields of the chosen method's settings model
(:mod:`reefcensus.aggregate.settings`: ``--sigma2-m2-per-s`` is ``sigma2_m2_per_s``, as in
the pipeline's ``[aggregate]``), checked by that model; the priors come from
:func:`reefcensus.aggregate.priors.priors_from_settings`, as in the pipeline."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Annotated, Any

import typer

from reefcensus.aggregate.settings import (
    SETTINGS,
    MethodSettings,
    exact_unread,
    first_problem,
    readers,
)
from reefcensus.cli.app import app
from reefcensus.cli.common import JsonFlag, Output, _emit, _read_table, err
from reefcensus.errors import ReefcensusError

METHOD_HELP = (
    "bayes (the default: moving animals, with the image footprints --footprints or --survey; "
    "abundance posterior with P_D and false alarms learnt), exact (the thesis score, exact "
    "MAP; no footprints needed), mht (the thesis tracker), dbscan (a clustering baseline), "
    "stationary (repeat views of animals that do not move), unique (mosaic detections: one "
    "each)"
)
#: the command's flags that are settings (the fields of the methods' settings models)
SETTING_FIELDS = sorted({f for model in SETTINGS.values() for f in model.model_fields})
#: bayes's learn flags, and the value whose flag, when given, makes it known
WALK_LEARNT = {"learn_sigma2": "sigma2_m2_per_s", "learn_localisation": "localisation_sd_m"}
#: the keyword a prior flag takes besides 'A,B'
_DERIVED = {"p_detect_prior": "from-stationary", "false_alarm_prior": "from-verdicts"}
_USE = {
    "p_detect_prior": ". Use from-stationary on small surveys or with many false alarms, where "
    "the data alone pin P_D down poorly, and where the detector finds those targets about as "
    "well as the animals counted (else lower --stationary-weight); it needs --survey",
    "false_alarm_prior": ". Use it when a person has verified a random sample of the detections",
    "scores_from_verdicts": " (5 of each with a score; a label with fewer: its scores unused, "
    "with a warning). Use it when the detector's scores separate true from false detections",
    "learn_sigma2": ". Use it when σ² is not known from tagged or tracked animals",
    "density_covariates": ". Use it to learn how the animals' density follows the habitat "
    "(the species-habitat effect) and to count with it",
}


def _flag(field: str) -> str:
    return "--" + field.replace("_", "-")


def _default_text(field: str) -> str:
    """``(default 0.0094)``, or each method's where they differ."""

    def shown(method: str) -> str:
        value = SETTINGS[method].model_fields[field].get_default(call_default_factory=True)
        if isinstance(value, tuple):
            return ",".join(f"{v:g}" for v in value)
        if isinstance(value, list):
            return ""
        return (
            ""
            if value is None or isinstance(value, bool)
            else f"{value:g}"
            if isinstance(value, float)
            else str(value)
        )

    values = {m: shown(m) for m in readers(field)}
    if not any(values.values()):
        return ""
    if len(set(values.values())) == 1:
        return f" (default {next(iter(values.values()))})"
    return " (default " + ", ".join(f"{m} {v}" for m, v in values.items()) + ")"


def _setting(field: str) -> Any:
    """The option of a settings field: its flag, and its help from the settings model
    (the methods that read it, the description, the default)."""
    info = SETTINGS[readers(field)[0]].model_fields[field]
    text = (
        f"{', '.join(readers(field))}: {_flags_in(str(info.description))}{_default_text(field)}"
        f"{_USE.get(field, '')}"
    )
    if info.annotation in (bool, bool | None):
        return typer.Option(f"{_flag(field)}/--no-{field.replace('_', '-')}", help=text)
    return typer.Option(_flag(field), help=text)


def _pair(text: str, field: str) -> list[float] | str:
    """A prior's two numbers 'A,B' (checked by the settings), or its keyword."""
    if text == _DERIVED[field]:
        return text
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise ReefcensusError(
            f"{_flag(field)}: expected two numbers 'A,B' or {_DERIVED[field]}, got {text!r}"
        ) from None
    return [a, b]


def method_settings(
    method: str, values: dict[str, Any], defaults: dict[str, Any] | None = None
) -> MethodSettings:
    """The settings of ``method`` from the flags given (``values``, field -> value) over
    ``defaults`` (a preset's); one error naming the flag for a value out of range or a flag
    the method does not read."""
    from pydantic import ValidationError

    model = SETTINGS[method]
    for field in values:
        if field not in model.model_fields:
            raise ReefcensusError(
                f"{_flag(field)} is a setting of {' and '.join(readers(field))}, not of "
                f"--method {method}"
            )
    values = {k: _pair(v, k) if k in _DERIVED else v for k, v in values.items()}
    if isinstance(values.get("density_covariates"), str):  # 'a.tif:2,b.tif'
        values["density_covariates"] = [
            v.strip() for v in values["density_covariates"].split(",") if v.strip()
        ]
    known = {k: v for k, v in (defaults or {}).items() if k in model.model_fields}
    try:
        settings = model.model_validate(known | values)
    except ValidationError as exc:
        key, problem = first_problem(exc)
        problem = _flags_in(problem)
        raise ReefcensusError(f"{_flag(key)}: {problem}" if key else problem) from None
    if method == "exact" and (why := exact_unread(settings, {method})):
        raise ReefcensusError(_flags_in(why))
    return settings


_FIELD = re.compile(
    r'\b[a-z][a-z0-9]*(?:_[a-z0-9]+)+\b|"(from-stationary|from-verdicts)"|\bverdicts\b'
)


def _flags_in(text: str) -> str:
    """``text`` with the settings' names as the command's flags (``p_detect`` ->
    ``--p-detect``) and their keywords unquoted."""

    def flag(m: re.Match) -> str:
        word = m.group(0)
        if word.startswith('"'):
            return word.strip('"')
        return _flag(word) if word in SETTING_FIELDS else word

    for toml, flag_text in ((" = true", ""), (' = "FILE.json"', " FILE.json"), (" = ", " ")):
        text = text.replace(toml, flag_text)
    return _FIELD.sub(flag, text)


def _check_files(
    method: str,
    *,
    p_detect: Any,
    survey: Path | None,
    stationary: Path | None,
    footprints: Path | None,
    from_stationary: bool,
) -> None:
    """The files given are read by ``method``."""
    if footprints is not None and not (method == "bayes" or (method == "exact" and p_detect)):
        raise ReefcensusError(
            f"--footprints is read by bayes (and exact with --p-detect), not by --method {method}"
        )
    if survey is not None and method != "bayes":
        raise ReefcensusError(f"--survey is read by bayes, not by --method {method}")
    if stationary is not None and not from_stationary:
        raise ReefcensusError("--stationary is read only with --p-detect-prior from-stationary")


def _read_footprints(path: Path):
    import pandas as pd

    from reefcensus.aggregate.inputs import check_footprints

    if not path.is_file():
        raise ReefcensusError(f"{path}: footprints file not found")
    foot = pd.read_csv(path)
    check_footprints(foot, path)
    return foot


def _footprints(
    method: str,
    foot: Any,
    *,
    footprints: Path | None,
    survey_obj: Any,
    survey: Path | None,
    convention: str,
    notes: list[str],
):
    """The image footprints: --footprints, else the preset's, else cast from --survey; bayes
    refuses to run without them."""
    if footprints is not None:
        foot = _read_footprints(footprints)
    if foot is None and survey_obj is not None:
        from reefcensus.localise.footprints import image_footprints

        foot = image_footprints(survey_obj, convention=convention)
        notes.append(f"image footprints cast from {survey}: {len(foot)} images")
    if method == "bayes" and (foot is None or len(foot) == 0):
        raise ReefcensusError(
            "the bayes method needs the image footprints (where each image could see an "
            "animal): give --footprints CSV (timestamp, xmin, ymin, xmax, ymax per image) or "
            "--survey SURVEY.toml, or choose --method exact (the thesis score: it cannot "
            "learn P_D or false alarms)"
        )
    return foot


def _bayes_priors(
    settings: Any,
    table: Any,
    foot: Any,
    *,
    survey_obj: Any,
    stationary: Path | None,
    names: str,
    convention: str,
    notes: list[str],
    crs: str | None = None,
):
    """``(priors, table)``: the priors of the settings and the survey's evidence, and the
    table less the stationary targets' rows when they are evidence of P_D."""
    from reefcensus.aggregate.priors import priors_from_settings

    evidence = [table] if stationary is None else [table, _read_table(stationary)]
    left_out = []
    if settings.p_detect_prior == "from-stationary" and "label" in table:
        label = settings.stationary_label
        rows = table["label"].astype(str) == label
        if rows.any():
            left_out.append(
                f"{int(rows.sum())} {label!r} rows of the table are evidence of P_D: not aggregated"
            )
            table = table[~rows].reset_index(drop=True)
        if table.empty:
            raise ReefcensusError(
                f"{names}: no detections left to aggregate besides the stationary {label!r}"
            )
    found = priors_from_settings(
        settings,
        localised=table,
        footprints=foot,
        survey=survey_obj,
        evidence=evidence,
        names=names,
        convention=convention,
        name=_flag,
        crs=crs,
    )
    # the P_D prior's note first, then what it left out, then each label's
    notes += found.notes[:1] + left_out + found.notes[1:] if left_out else found.notes
    return found, table


def _plot(result, plot: Path, bayes: bool) -> str | None:
    if bayes and result.abundance_pmf is not None:
        from reefcensus.report.figures import plot_abundance_posterior

        return str(plot_abundance_posterior(result.abundance_pmf, result.meta, plot))
    if len(result.hypotheses):
        from reefcensus.report.figures import plot_hypotheses

        return str(plot_hypotheses(result.hypotheses, plot))
    return None


def _record(result, found: Any) -> dict[str, Any]:
    """What ``--json`` prints: the summary, the best hypothesis, the derived priors."""
    h = result.hypotheses
    best = None
    if len(h):
        tops = h[h["rank"] == 0]
        best = {
            "score": float(tops["score"].sum()),
            "abundance": int(tops["abundance"].sum()),
            "tracks": [t for js in tops["tracks"] for t in json.loads(js)],
        }
    out = {**result.summary(), "best": best}
    for label, entry in out.get("labels", {}).items():
        if found is not None:
            entry.update(found.record_of(label))
    return out


def _input_table(preset: str | None, seed: int, localised: Path | None):
    """``(table, footprints or None, the walk's defaults, notes)``: the simulated preset's
    detections (and footprints), or the localised table."""
    notes: list[str] = []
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
            notes.append(
                f"simulated {preset} survey (seed {seed}): {len(table)} detections, "
                f"{true_n} individuals detected at least once (the truth)"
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
    return table, foot, defaults, notes


def _detections_crs(crs: str | None, localised: Path | None) -> str | None:
    """The detections' CRS: --crs, else the input GeoPackage's, else unknown (None)."""
    if crs is None and localised is not None and localised.suffix.lower() == ".gpkg":
        import pyogrio

        crs = pyogrio.read_info(localised)["crs"]
    return crs


def _write_outputs(result, output: Path, crs: str | None, localised: Path | None) -> dict:
    """The individuals GeoPackage and, beside it, the hypotheses, assignments, rejected and
    abundance tables; returns their paths."""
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
    outputs = {"individuals": str(output)}
    if result.abundance_pmf is not None:
        pmf_path = output.with_name(output.stem + "_abundance_pmf.csv")
        result.abundance_pmf.to_csv(pmf_path, index=False)
        outputs["abundance_pmf"] = str(pmf_path)
    return outputs


def _habitat_line(h: dict) -> str:
    """One covariate's species-habitat effect, as printed."""
    iv = h["coefficient_per_sd_95"]
    within = f" (95 % {iv[0]:+.2f} to {iv[1]:+.2f})" if iv is not None else " (no interval)"
    return (
        f"  habitat effect of {h['name']}: ln density {h['coefficient_per_sd_mean']:+.2f} per s.d. "
        f"({h['covariate_sd']:.3g}){within}, density x{h['density_factor_per_sd']:.2f} per "
        f"s.d.; {h['coefficient_per_unit_mean']:+.3g} per unit"
        + ("" if iv is None else "" if h["excludes_0"] else "; the interval covers 0")
    )


def _summary_lines(summary: dict, m: dict, bayes: bool) -> list[str]:
    """What ``aggregate`` prints: the count, and for bayes the posterior of each label."""
    lines = [
        f"{summary['method']}: {summary['abundance']} individuals from {summary['detections']} "
        f"detections ({summary['rejected']} rejected), {summary['groups']} groups, "
        f"{summary['hypotheses']} hypotheses"
    ]
    if bayes:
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
                + (
                    f", σ² {v['sigma2_m2_per_s_mean']:.4f} m^2/s "
                    f"({v['sigma2_m2_per_s_95'][0]:.4f}-{v['sigma2_m2_per_s_95'][1]:.4f})"
                    if "sigma2_m2_per_s_mean" in v
                    else ""
                )
                + (
                    f", localisation {v['localisation_sd_m_mean']:.3f} m "
                    f"({v['localisation_sd_m_95'][0]:.3f}-{v['localisation_sd_m_95'][1]:.3f})"
                    if "localisation_sd_m_mean" in v
                    else ""
                )
            )
            lines += [_habitat_line(h) for h in v.get("density_covariates", [])]
            lines += [f"  note: {n}" for n in v.get("notes", [])]
    elif "abundance_low_95" in m:
        lines.append(f"  95 % interval {m['abundance_low_95']}-{m['abundance_high_95']}")
    return lines


def _run(
    localised: Path | None,
    method: str,
    values: dict[str, Any],
    *,
    preset: str | None,
    seed: int,
    survey: Path | None,
    stationary: Path | None,
    convention: str,
    footprints: Path | None,
    crs: str | None = None,
):
    """``(result, settings, derived priors or None)``: every input checked, then the method
    run."""
    from reefcensus.aggregate.aggregate import get_aggregator
    from reefcensus.aggregate.inputs import check_against_footprints, check_detections
    from reefcensus.aggregate.priors import method_options

    if method not in SETTINGS:
        raise ReefcensusError(
            f"--method {method!r}: unknown aggregation method (expected one of "
            f"{', '.join(sorted(SETTINGS))})"
        )
    table, foot, defaults, notes = _input_table(preset, seed, localised)
    settings = method_settings(method, values, defaults)
    from_stationary = values.get("p_detect_prior") == "from-stationary"
    _check_files(
        method,
        p_detect=values.get("p_detect"),
        survey=survey,
        stationary=stationary,
        footprints=footprints,
        from_stationary=from_stationary,
    )
    survey_obj = None
    if survey is not None:
        from reefcensus.survey import load_survey

        survey_obj = load_survey(survey)
    if not (method == "bayes" or getattr(settings, "p_detect", None) is not None):
        foot = None  # read by bayes and by exact's observation model alone
    foot = _footprints(
        method,
        foot,
        footprints=footprints,
        survey_obj=survey_obj,
        survey=survey,
        convention=convention,
        notes=notes,
    )
    if foot is not None:
        check_against_footprints(table, foot, path=localised, footprints_path=footprints)
    found = None
    if method == "bayes":
        names = ", ".join(str(p) for p in (localised, stationary) if p is not None)
        found, table = _bayes_priors(
            settings,
            table,
            foot,
            survey_obj=survey_obj,
            stationary=stationary,
            names=names or f"--preset {preset}",
            convention=convention,
            notes=notes,
            crs=_detections_crs(crs, localised),
        )
    check_detections(table, localised)  # the rows aggregated (not the evidence of P_D)
    for note in notes:
        err.print(note, highlight=False, soft_wrap=True)
    options = method_options(settings, footprints=foot, priors=found, seed=seed, name=_flag)
    from reefcensus.aggregate.sizes import individual_sizes

    result = get_aggregator(method).run(table, **options)
    result.individuals = individual_sizes(result.individuals, table)  # sizes, where given
    return result, found


@app.command()
def aggregate(
    localised: Annotated[
        Path | None, typer.Argument(help="localised table (.gpkg, .parquet, .csv); or use --preset")
    ] = None,
    method: Annotated[str, typer.Option(help=METHOD_HELP)] = "bayes",
    preset: Annotated[
        str | None, typer.Option(help="simulated detections instead: table5.1, fig5.12 or lobster")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of the --preset simulation and the sampler")] = 0,
    sigma2_m2_per_s: Annotated[float | None, _setting("sigma2_m2_per_s")] = None,
    density_per_m2: Annotated[float | None, _setting("density_per_m2")] = None,
    footprint_area_m2: Annotated[float | None, _setting("footprint_area_m2")] = None,
    gate_d2: Annotated[float | None, _setting("gate_d2")] = None,
    gate_max_distance_m: Annotated[float | None, _setting("gate_max_distance_m")] = None,
    gate_max_gap_s: Annotated[float | None, _setting("gate_max_gap_s")] = None,
    n_scan: Annotated[int | None, _setting("n_scan")] = None,
    max_track_length: Annotated[int | None, _setting("max_track_length")] = None,
    k: Annotated[int | None, _setting("k")] = None,
    eps_m: Annotated[float | None, _setting("eps_m")] = None,
    min_samples: Annotated[int | None, _setting("min_samples")] = None,
    keep_noise: Annotated[bool | None, _setting("keep_noise")] = None,
    stationary_radius_m: Annotated[float | None, _setting("stationary_radius_m")] = None,
    localisation_sd_m: Annotated[float | None, _setting("localisation_sd_m")] = None,
    p_detect: Annotated[float | None, _setting("p_detect")] = None,
    false_alarms_per_image: Annotated[float | None, _setting("false_alarms_per_image")] = None,
    p_detect_prior: Annotated[str | None, _setting("p_detect_prior")] = None,
    false_alarm_prior: Annotated[str | None, _setting("false_alarm_prior")] = None,
    verdicts: Annotated[Path | None, _setting("verdicts")] = None,
    scores_from_verdicts: Annotated[bool | None, _setting("scores_from_verdicts")] = None,
    stationary_label: Annotated[str | None, _setting("stationary_label")] = None,
    stationary_match_px: Annotated[float | None, _setting("stationary_match_px")] = None,
    stationary_weight: Annotated[float | None, _setting("stationary_weight")] = None,
    learn_density: Annotated[bool | None, _setting("learn_density")] = None,
    learn_sigma2: Annotated[bool | None, _setting("learn_sigma2")] = None,
    learn_localisation: Annotated[bool | None, _setting("learn_localisation")] = None,
    density_covariates: Annotated[str | None, _setting("density_covariates")] = None,
    chains: Annotated[int | None, _setting("chains")] = None,
    sweeps: Annotated[int | None, _setting("sweeps")] = None,
    posterior: Annotated[bool | None, _setting("posterior")] = None,
    survey: Annotated[
        Path | None,
        typer.Option(
            help="bayes: survey.toml: its cameras, navigation and mesh reproject the "
            "stationary targets into the raw images (--p-detect-prior from-stationary); the "
            "image footprints are cast from it when --footprints is not given"
        ),
    ] = None,
    stationary: Annotated[
        Path | None,
        typer.Option(
            help="from-stationary: a table of the stationary label's detections besides the "
            "table's own (.gpkg, .parquet or .csv; mosaic ones localised, raw-image ones with "
            "image_id and u, v or a box), e.g. a run's detections_rejected.csv"
        ),
    ] = None,
    convention: Annotated[
        str, typer.Option(help="attitude convention of --survey (as given to localise)")
    ] = "zyx-body",
    footprints: Annotated[
        Path | None,
        typer.Option(
            help="image footprints CSV (timestamp,xmin,ymin,xmax,ymax; one row per image, "
            "timestamps in seconds), for bayes (and exact with --p-detect)"
        ),
    ] = None,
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
    given = locals()
    values = {f: given[f] for f in SETTING_FIELDS if given[f] is not None}
    if method == "bayes":  # a walk parameter given is known; one not given is learnt
        for flag, value in WALK_LEARNT.items():
            values.setdefault(flag, value not in values)
    result, found = _run(
        localised,
        method,
        values,
        preset=preset,
        seed=seed,
        survey=survey,
        stationary=stationary,
        convention=convention,
        footprints=footprints,
        crs=crs,
    )
    out = _record(result, found)
    if output is not None:
        out["outputs"] = _write_outputs(result, output, crs, localised)
    if plot is not None:
        out["plot"] = _plot(result, plot, method == "bayes")
    _emit(out, as_json, _summary_lines(result.summary(), result.meta, method == "bayes"))
