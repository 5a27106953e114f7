"""The run's HTML report and its figures (PNG beside it), written for the ecologist who
reads it: the results with their uncertainty, the maps, the caveats in plain words, and the
methods and parameters needed to repeat the analysis (with ``pipeline.toml``, the run's exact
settings, beside it)."""

from __future__ import annotations

import html
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.fileio import write_text

#: what each file of a run folder holds, for the report's list of outputs
RUN_FILE_DESCRIPTIONS = {
    "report.html": "this report",
    "run.json": "the run record: settings, package versions, seeds, timings, rows per stage",
    "pipeline.toml": "the run's settings, to repeat it with reefcensus run --config",
    "detections.parquet": "every kept detection (pixel box, score, label, image or tile)",
    "detections_rejected.csv": "detections set aside, with the reason",
    "localised.parquet": "detections in the world frame (x, y, z, status)",
    "localised.gpkg": "detections in the world frame, as points (QGIS)",
    "confirmed.parquet": "localised detections that passed the temporal-consistency filter",
    "confirm_rejected.csv": "detections the temporal-consistency filter set aside",
    "individuals.gpkg": "individuals (points) and the tracks of mobile ones (QGIS)",
    "individuals.parquet": "individuals: position, label, detections aggregated",
    "hypotheses.csv": "ranked association hypotheses (abundance, score) per group",
    "aggregate_rejected.csv": "detections not aggregated into an individual, with the reason",
    "footprints.parquet": "each image's footprint on the seafloor (the bayes model's area)",
    "abundance_posterior.csv": "the posterior probability of each abundance (bayes)",
    "quadrats.gpkg": "the quadrat grid over the valid area (QGIS)",
    "densities.csv": "count and density of each label in each quadrat",
    "complexity.tif": "rugosity rasters, one band per quadrat size",
    "sdm_prediction.tif": "MaxEnt habitat suitability (cloglog)",
    "cover_probability.tif": "segmentation: probability of cover per pixel",
    "cover_mask.tif": "segmentation: predicted cover (1), background (0), no data (255)",
    "cover_quadrats.csv": "predicted cover in each quadrat",
    "coco.json": "detections as COCO JSON",
    "viame.csv": "detections as VIAME CSV",
    "dwca.zip": "individuals as a Darwin Core Archive (OBIS/GBIF)",
}

#: plain words for the localise statuses that are not a hit
STATUS_WORDS = {
    "miss": "their ray from the camera met no seafloor (mesh) within the survey",
    "no_pose": "their image has no position or attitude (or no altitude, on a flat seafloor)",
    "outside": "they fall outside the mosaic or on its no-data pixels",
}

_STYLE = """body{font-family:system-ui,sans-serif;max-width:62em;margin:auto;padding:0 0.8em;
line-height:1.45}
p,li,figcaption,dd{overflow-wrap:anywhere}
h2{border-bottom:1px solid #ddd;margin-top:1.6em}
.scroll{overflow-x:auto;max-width:100%;margin:0.4em 0}
table{border-collapse:collapse;font-size:0.92em}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}
td.n{text-align:right;white-space:nowrap}
figure{display:inline-block;vertical-align:top;margin:0.6em 0.5em 0.6em 0;width:29em;
max-width:100%}
figure img{width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:0.9em;color:#333}
pre{overflow-x:auto;background:#f6f6f6;padding:0.6em;font-size:0.85em}
.caveat{background:#fff8e5}"""


def _prior_text(family: str, given, derived: dict | None) -> str:
    """A bayes prior as the report says it: the numbers given, or the prior derived from the
    survey's evidence (``derived``: its record in run.json) with where it came from."""
    if isinstance(given, str):
        if derived:
            params = derived.get("beta") or derived.get("gamma") or []
            nums = ", ".join(f"{v:.4g}" for v in params)
            return f"prior {family}({nums}) {given} ({derived.get('from', '')})"
        return f"prior {given}"
    return f"prior {family}{tuple(given)}"


def _e(v: Any) -> str:
    return html.escape(str(v))


def _table(header: list[str], rows: list[list[Any]], numeric: set[int] | None = None) -> str:
    """An HTML table (cells escaped) in a horizontally scrolling container."""
    numeric = numeric or set()
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join(
        "<tr>"
        + "".join(
            f"<td class='n'>{_e(c)}</td>" if i in numeric else f"<td>{_e(c)}</td>"
            for i, c in enumerate(r)
        )
        + "</tr>"
        for r in rows
    )
    return f"<div class='scroll'><table><tr>{head}</tr>{body}</table></div>"


def _fmt(v: float, digits: int = 3) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _interval(lo: float, hi: float, digits: int = 0) -> str:
    return f"{lo:.{digits}f}–{hi:.{digits}f}"


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, tz=UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def survey_facts(survey, record: dict) -> dict[str, Any]:
    """Name, time span, place (WGS84 of the image centroid), CRS and area surveyed."""
    img = survey.images
    t = img["timestamp"].dropna() if len(img) else pd.Series(dtype=float)
    facts: dict[str, Any] = {
        "name": survey.name,
        "crs": f"EPSG:{survey.crs.to_epsg()}" if survey.crs.to_epsg() else "local frame",
        "crs_name": survey.crs.name,
        "start": _iso(float(t.min())) if len(t) else None,
        "end": _iso(float(t.max())) if len(t) else None,
        "images": len(img),
    }
    if len(img):
        from pyproj import Transformer

        tr = Transformer.from_crs(survey.crs, "EPSG:4326", always_xy=True)
        lon, lat = tr.transform(float(img["x"].mean()), float(img["y"].mean()))
        if np.isfinite(lon) and np.isfinite(lat):
            facts["latitude"], facts["longitude"] = float(lat), float(lon)
    q = record["stages"].get("quadrats", {})
    if "valid_area_m2" in q:
        facts["area_m2"], facts["area_from"] = q["valid_area_m2"], Path(q["valid_area_from"]).name
    elif survey.mosaic_path or survey.dem_path:
        from reefcensus.analyse.quadrats import valid_area

        raster = survey.mosaic_path or survey.dem_path
        facts["area_m2"], facts["area_from"] = float(valid_area(raster).area), Path(raster).name
    return facts


def abundance_rows(
    record: dict, validation: dict | None, area_m2: float | None, seed: int
) -> list[dict]:
    """One row per label: the count, an estimate with its 95 % interval and how that interval
    was computed, and the survey-wide density (count / area surveyed) with its interval.

    - bayes: the abundance posterior (its 95 % credible interval; it learns the detection
      probability and the false alarms itself);
    - a label counted in the mosaic with the detector measured against a verified set (here
      the simulated truth): the count corrected by the measured precision and recall
      (:func:`reefcensus.stats.corrected_count`);
    - otherwise: the exact Poisson interval of the count (the sampling variation of a count
      over this area; it does not correct for missed or false detections)."""
    from reefcensus.stats import corrected_count, poisson_interval

    rows = []
    by_label = record["stages"].get("aggregate", {}).get("by_label", {})
    measured = (validation or {}).get("by_label", {})
    for label, s in by_label.items():
        n = int(s["abundance"])
        row: dict[str, Any] = {"label": label, "method": s["method"], "count": n}
        m = measured.get(label)
        if "abundance_low_95" in s:
            row.update(
                estimate=float(s.get("abundance_mean", n)),
                low=float(s["abundance_low_95"]),
                high=float(s["abundance_high_95"]),
                how="95 % credible interval of the abundance posterior (MCMC, seed "
                f"{seed}); the model learns P_D and the false alarms from the survey",
            )
        elif m is not None and m["source"] == "mosaic" and m["truth"] and m["true_positives"]:
            c = corrected_count(
                n,
                true_positives=m["true_positives"],
                false_positives=m["false_positives"],
                false_negatives=m["false_negatives"],
                seed=seed,
            )
            row.update(
                estimate=c["estimate"],
                low=c["low"],
                high=c["high"],
                how=(
                    f"count corrected by the detector's precision {c['precision']:.3f} and "
                    f"recall {c['recall']:.3f} measured against the truth "
                    f"({m['true_positives']} true, {m['false_positives']} false, "
                    f"{m['false_negatives']} missed); 95 % interval by Monte Carlo over both "
                    f"rates (Jeffreys Beta, binomial / negative binomial, seed {seed})"
                ),
            )
        else:
            lo, hi = poisson_interval(n)
            if m is not None and m["truth"] and not m["true_positives"]:
                why = (
                    f"the detector matched none of the {m['truth']} true {label}s, so the "
                    "count cannot be corrected and says little about how many there are"
                )
            else:
                why = "missed and false detections are not corrected, no verified set measured them"
            row.update(
                estimate=float(n),
                low=lo,
                high=hi,
                how=f"exact Poisson 95 % interval of the count (sampling variation only: {why})",
            )
        if area_m2:
            row["density"] = row["estimate"] / area_m2
            row["density_low"], row["density_high"] = row["low"] / area_m2, row["high"] / area_m2
        if s.get("note"):
            row["note"] = s["note"]
        rows.append(row)
    return rows


def density_rows(densities: pd.DataFrame) -> list[dict]:
    """Per label: the mean quadrat density with its t-based 95 % interval."""
    from reefcensus.stats import mean_interval

    return [
        {"label": str(k), **mean_interval(g["density_per_m2"].to_numpy(float))}
        for k, g in densities.groupby("label")
    ]


def detector_sentences(
    validation: dict | None, rows: list[dict], record: dict, threshold: float | None
) -> list[str]:
    """What the detector's measured recall and precision mean for each label's count."""
    from reefcensus.stats import proportion_interval

    if not validation or not validation.get("by_label"):
        return []
    by_row = {r["label"]: r for r in rows}
    out = []
    summary = record["stages"].get("aggregate", {}).get("by_label", {})
    for label, m in validation["by_label"].items():
        if not m["truth"] and not m["detections"]:
            continue
        tp, nd, nt = m["true_positives"], m["detections"], m["truth"]
        where = "in the mosaic" if m["source"] == "mosaic" else "in the raw images"
        r_lo, r_hi = proportion_interval(tp, nt) if nt else (np.nan, np.nan)
        p_lo, p_hi = proportion_interval(tp, nd) if nd else (np.nan, np.nan)
        text = (
            f"{label} ({where}, score ≥ {threshold:g}): the detector found {tp} of {nt} true "
            f"{'boxes' if m['source'] == 'image' else 'individuals'} (recall "
            f"{_fmt(tp / nt if nt else np.nan)}, Wilson 95 % {_fmt(r_lo)}–{_fmt(r_hi)}) and "
            f"{tp} of its {nd} detections were real (precision "
            f"{_fmt(tp / nd if nd else np.nan)}, 95 % {_fmt(p_lo)}–{_fmt(p_hi)})."
        )
        row, s = by_row.get(label), summary.get(label, {})
        if row is not None and s.get("method") == "bayes" and "p_detect_mean" in s:
            lo, hi = s["p_detect_95"]
            text += (
                f" A {label} is seen in several images, so this is a per-image rate: the "
                f"abundance model learns its own detection probability P_D "
                f"{s['p_detect_mean']:.2f} (95 % {lo:.2f}–{hi:.2f}) and false-alarm rate, and "
                f"its interval {row['low']:.0f}–{row['high']:.0f} already allows for missed "
                "and false detections."
            )
        elif row is not None and m["source"] == "mosaic":
            text += (
                f" So the {row['count']} {label}s counted stand for about "
                f"{row['estimate']:.0f} on the surveyed area (95 % {row['low']:.0f}–"
                f"{row['high']:.0f})."
            )
        out.append(text)
    return out


def caveats(out: Path, survey, record: dict) -> list[str]:
    """Everything set aside, skipped or assumed, in plain words."""
    items: list[str] = []
    cfg = record["config"]
    st = record["stages"]
    rej_path = out / "detections_rejected.csv"
    if rej_path.exists():
        rej = pd.read_csv(rej_path)
        if len(rej):
            for (label, reason), g in rej.groupby(["label", "reason"], dropna=False):
                if "not detected in the image" in str(reason):
                    items.append(
                        f"{len(g)} {label} detections in the raw images were set aside: "
                        f"{label}s are counted in the mosaic (detections.mosaic_labels), where "
                        "each animal appears once; counting raw images too would count the "
                        "same animals again."
                    )
                elif "not detected in the mosaic" in str(reason):
                    items.append(
                        f"{len(g)} {label} detections in the mosaic were set aside: {label}s "
                        "move, so they are counted from the raw images and aggregated "
                        "(detections.image_labels)."
                    )
                else:
                    items.append(f"{len(g)} {label} detections set aside: {reason}.")
    status = st.get("localise", {}).get("status", {})
    for k, v in sorted(status.items()):
        if k != "hit" and v:
            items.append(
                f"{v} detections could not be placed on the seafloor: "
                f"{STATUS_WORDS.get(k, k)} (status {k} in localised.parquet)."
            )
    agg_rej = out / "aggregate_rejected.csv"
    if agg_rej.exists():
        a = pd.read_csv(agg_rej)
        if len(a) and "reason" in a:
            # one line per kind of reason: "false alarm (posterior MAP; P(real) = 0.14)" and
            # "... = 0.18" are one kind, the values per row stay in the CSV
            kind = a["reason"].astype(str).str.replace(r"\s*\(.*\)$", "", regex=True)
            for reason, g in a.groupby(kind):
                detail = (
                    " (per detection in aggregate_rejected.csv)"
                    if g["reason"].nunique() > 1
                    else ""
                )
                items.append(
                    f"{len(g)} localised detections not aggregated into an individual: "
                    f"{reason}{detail}."
                )
    if len(survey.rejected):
        for reason, n in survey.rejected["reason"].value_counts().items():
            items.append(f"{n} navigation rows or images of the survey not used: {reason}.")
    for note in survey.notes:
        items.append(f"Survey: {note}.")
    # every fallback and skip the stages recorded (run.json's notes: {"stage", "note"})
    for n in record.get("notes", []):
        stage, note = n.get("stage", "?"), str(n.get("note", ""))
        if note.startswith("skipped: "):
            items.append(f"Stage {stage} skipped: {note.removeprefix('skipped: ')}.")
        else:
            items.append(f"Fallback in {stage}: {note}.")
    sdm = st.get("sdm", {})
    if sdm.get("n_dropped_no_covariates"):
        items.append(
            f"The SDM dropped {sdm['n_dropped_no_covariates']} presences that have no "
            "covariate value (outside the rugosity rasters or on their edges)."
        )
    q = st.get("quadrats", {})
    if q.get("rejected_quadrats"):
        items.append(
            f"{q['rejected_quadrats']} quadrats of the grid were left out: not wholly inside "
            "the valid (imaged) area; densities use the "
            f"{q.get('quadrats', 0)} whole quadrats only."
        )
    if q.get("quadrats"):
        items.append(
            "Density intervals treat the quadrats as independent samples; adjacent quadrats "
            "of one survey are spatially correlated, so the true uncertainty is larger."
        )
    det = st.get("detections", {})
    if "checkpoint" in det:
        ckpt = Path(str(det["checkpoint"]))
        if ckpt.parent.name == "checkpoints" and ckpt.parent.parent.name == "detect":
            items.append(
                f"The detector is the bundled {ckpt.stem!r} checkpoint, trained on simulated "
                "surveys, not on this survey's imagery: on a real survey fine-tune it "
                "(reefcensus detect finetune) and check its precision and recall on "
                "annotations of that survey before trusting the counts."
            )
        else:
            items.append(
                f"The detector ({ckpt.name}) was trained elsewhere; its precision and recall "
                "on this survey are known only where a verified set measured them (below)."
            )
    elif cfg.get("detections", {}).get("path"):
        items.append(
            f"Detections were read from {Path(cfg['detections']['path']).name}, not produced "
            "by a detector in this run: their quality is that of their source."
        )
    if (Path(record["survey"]).parent / "truth").exists():
        items.append(
            "This is a simulated survey: the truth columns and the precision and recall come "
            "from the simulator's ground truth."
        )
    return items


def pipeline_toml(config: dict, base: Path | None) -> str:
    """The run's settings as a ``pipeline.toml`` that ``reefcensus run --config`` reads back
    (absolute paths; unset values left out; a section switched off noted as a comment)."""
    import tomli_w

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    doc = clean(config)
    path = doc.get("detections", {}).get("path")
    if path is not None and base is not None and not Path(path).is_absolute():
        doc["detections"]["path"] = str((base / path).resolve())
    off = [k for k, v in config.items() if v is None]
    head = "".join(
        f"# [{k}] was switched off in this run (in the Python API: {k}=None)\n" for k in off
    )
    return head + tomli_w.dumps(doc)


def write_report(out: Path, survey, record: dict, *, base: Path | None = None) -> Path:
    """``report.html`` (and ``pipeline.toml``) in the run folder ``out``."""
    from reefcensus.report.figures import (
        plot_abundance_posterior,
        plot_hypotheses,
        plot_individuals_map,
        plot_quadrat_density,
        plot_raster,
        plot_survey_overview,
    )

    figs: dict[str, Path] = {}
    maps: dict[str, Path] = {}
    cfg = record["config"]
    seed = int(record.get("seed", cfg.get("seed", 0)))
    write_text(out / "pipeline.toml", pipeline_toml(cfg, base))
    facts = survey_facts(survey, record)
    maps["Survey: the vehicle's track over the mosaic, coloured by time"] = plot_survey_overview(
        survey, out / "fig_overview.png"
    )
    individuals = pd.read_parquet(out / "individuals.parquet")
    localised = pd.read_parquet(out / "localised.parquet")
    maps["Localised detections (dots) and the individuals they were aggregated into (rings)"] = (
        plot_individuals_map(
            localised, individuals, out / "fig_individuals.png", mosaic_path=survey.mosaic_path
        )
    )
    validation = _detector_figures(out, survey, record, figs, maps, localised)
    seg_line = _segment_figures(out, survey, record, figs, maps)

    rows = abundance_rows(record, validation, facts.get("area_m2"), seed)
    record["abundance"] = {
        r["label"]: {k: r[k] for k in ("method", "count", "estimate", "low", "high", "how")}
        for r in rows
    }
    truth = _truth_counts(Path(record["survey"]).parent)
    post_path = out / "abundance_posterior.csv"
    if post_path.exists():
        post = pd.read_csv(post_path)
        summary = record["stages"].get("aggregate", {}).get("by_label", {})
        for label, pmf in post.groupby("label"):
            s = summary.get(str(label), {})
            if "abundance_low_95" in s and "abundance_mean" in s:
                name = f"fig_posterior_{_slug(str(label))}.png"
                figs[
                    f"{label}: posterior probability of the abundance, its 95 % interval "
                    "(shaded), mean and MAP"
                ] = plot_abundance_posterior(pmf, s, out / name, truth=truth.get(str(label)))
    hyp = pd.read_csv(out / "hypotheses.csv")
    if len(hyp):
        figs["Hypothesis score against abundance (thesis Fig. 5.15)"] = plot_hypotheses(
            hyp, out / "fig_hypotheses.png"
        )
    dens_rows: list[dict] = []
    quadrat_table = ""
    densities_path = out / "densities.csv"
    if densities_path.exists() and (out / "quadrats.gpkg").exists():
        d = pd.read_csv(densities_path)
        if len(d):
            import geopandas as gpd

            dens_rows = density_rows(d)
            q = gpd.read_file(out / "quadrats.gpkg", layer="quadrats")
            for label, g in d.groupby("label"):
                layer = q.merge(g[["quadrat_id", "count", "density_per_m2"]], on="quadrat_id")
                maps[
                    f"{label}: density in each quadrat (individuals per m², colour bar), over "
                    "the mosaic"
                ] = plot_quadrat_density(
                    layer,
                    out / f"fig_density_{_slug(str(label))}.png",
                    label=str(label),
                    background=survey.mosaic_path,
                )
            quadrat_table = _quadrat_table(d, q)
    if (out / "complexity.tif").exists():
        maps["Rugosity at the smallest quadrat size (surface area / planar area)"] = plot_raster(
            out / "complexity.tif", out / "fig_complexity.png", "rugosity", "rugosity (ratio)"
        )
    sdm_cfg = cfg.get("sdm") or {}
    if (out / "sdm_prediction.tif").exists():
        lab = sdm_cfg.get("label")
        pts = individuals if not lab else individuals[individuals["label"] == lab]
        maps["Species distribution model (MaxEnt): habitat suitability, with the presences"] = (
            plot_raster(
                out / "sdm_prediction.tif",
                out / "fig_sdm.png",
                "habitat suitability",
                "suitability (cloglog, 0–1)",
                pts[["x", "y"]].to_numpy(float),
                points_label=f"{lab or 'individual'} presences",
            )
        )
    threshold = cfg.get("detections", {}).get("score_threshold")
    body = [
        _summary_html(facts, rows, truth),
        _abundance_html(rows, truth),
        _meaning_html(validation, rows, record, threshold),
        _density_html(dens_rows, rows, facts),
        _caveats_html(caveats(out, survey, record)),
        _spatial_html(maps, quadrat_table),
        _habitat_html(record, seg_line),
        _validation_html(validation),
        _figures_html(figs),
        _methods_html(out, survey, record, facts, base),
        _stages_html(record),
        _files_html(out),
    ]
    page = (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        # no favicon: a browser would ask the server for /favicon.ico and log a 404
        '<link rel="icon" href="data:,">\n'
        f"<title>reefcensus report: {_e(survey.name)}</title>\n<style>{_STYLE}</style>\n"
        f"</head><body><h1>{_e(survey.name)}</h1>\n" + "\n".join(body) + "\n</body></html>\n"
    )
    path = out / "report.html"
    write_text(path, page)
    return path


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text)


def _figure(caption: str, p: Path) -> str:
    return (
        f"<figure><a href='{_e(p.name)}'><img src='{_e(p.name)}' alt='{_e(caption)}'></a>"
        f"<figcaption>{_e(caption)}</figcaption></figure>"
    )


def _summary_html(facts: dict, rows: list[dict], truth: dict) -> str:
    when = f"{facts['start']} to {facts['end']}" if facts.get("start") else "time not recorded"
    where = (
        f"{facts['latitude']:.5f}°, {facts['longitude']:.5f}° (WGS84, centre of the images)"
        if "latitude" in facts
        else "place not known"
    )
    area = (
        f"{facts['area_m2']:.1f} m² imaged (valid area of {facts['area_from']})"
        if "area_m2" in facts
        else "area not known (no mosaic or DEM)"
    )
    counts = "; ".join(
        f"{r['label']}: {r['count']} counted, about {r['estimate']:.0f} "
        f"(95 % {r['low']:.0f}–{r['high']:.0f})"
        for r in rows
    )
    return (
        f"<p><b>When</b>: {_e(when)}. <b>Where</b>: {_e(where)}; CRS {_e(facts['crs'])} "
        f"({_e(facts['crs_name'])}). <b>Area surveyed</b>: {_e(area)}. "
        f"<b>Result</b>: {_e(counts)}.</p>"
    )


def _abundance_html(rows: list[dict], truth: dict) -> str:
    table = _table(
        ["label", "method", "counted", "estimate", "95 % interval", "truth (simulated)"],
        [
            [
                r["label"],
                r["method"],
                r["count"],
                f"{r['estimate']:.1f}",
                _interval(r["low"], r["high"]),
                truth.get(r["label"], "–"),
            ]
            for r in rows
        ],
        numeric={2, 3, 4, 5},
    )
    how = "".join(
        f"<li><b>{_e(r['label'])}</b>: {_e(r['how'])}"
        + (f"; {_e(r['note'])}" if r.get("note") else "")
        + ".</li>"
        for r in rows
    )
    return (
        f"<h2 id='abundance'>Abundance</h2>{table}"
        f"<p>How each estimate and interval was computed:</p><ul>{how}</ul>"
    )


def _meaning_html(validation, rows, record, threshold) -> str:
    sentences = detector_sentences(validation, rows, record, threshold)
    if not sentences:
        return (
            "<h2>What the counts mean</h2><p>The detector's recall and precision were not "
            "measured on this survey (no verified or simulated truth): the counts are of what "
            "was detected, and their intervals hold the sampling variation only. Verify a "
            "sample of detections (reefcensus annotate) to measure them.</p>"
        )
    items = "".join(f"<li>{_e(s)}</li>" for s in sentences)
    return f"<h2>What the counts mean</h2><ul>{items}</ul>"


def _density_html(dens_rows: list[dict], rows: list[dict], facts: dict) -> str:
    parts = ["<h2>Density (individuals per m²)</h2>"]
    if dens_rows:
        parts.append(
            _table(
                ["label", "quadrats", "mean per quadrat", "95 % CI (t)", "SD", "SE"],
                [
                    [
                        r["label"],
                        r["n"],
                        _fmt(r["mean"]),
                        f"{_fmt(r['low'])} – {_fmt(r['high'])}",
                        _fmt(r["sd"]),
                        _fmt(r["se"]),
                    ]
                    for r in dens_rows
                ],
                numeric={1, 2, 3, 4, 5},
            )
        )
        parts.append(
            "<p>Mean of the quadrat densities with the t-based 95 % interval "
            "(mean ± t<sub>0.975, n−1</sub> · SD / √n).</p>"
        )
    with_area = [r for r in rows if "density" in r]
    if with_area:
        parts.append(
            _table(
                ["label", "over the area surveyed", "95 % interval"],
                [
                    [
                        r["label"],
                        _fmt(r["density"], 4),
                        f"{_fmt(r['density_low'], 4)} – {_fmt(r['density_high'], 4)}",
                    ]
                    for r in with_area
                ],
                numeric={1, 2},
            )
        )
        parts.append(
            f"<p>The abundance estimate and its interval divided by the area surveyed "
            f"({facts['area_m2']:.1f} m²).</p>"
        )
    if len(parts) == 1:
        parts.append("<p>No quadrats (no mosaic or DEM, or quadrats.grid_m unset).</p>")
    return "".join(parts)


def _quadrat_table(d: pd.DataFrame, q) -> str:
    c = q.geometry.centroid
    centre = pd.DataFrame({"quadrat_id": q["quadrat_id"], "x": c.x, "y": c.y})
    wide = d.pivot_table(
        index="quadrat_id", columns="label", values=["count", "density_per_m2"], aggfunc="first"
    )
    wide.columns = [f"{label} {'n' if v == 'count' else 'per m²'}" for v, label in wide.columns]
    t = centre.merge(wide.reset_index(), on="quadrat_id")
    cols = list(t.columns)
    rows = [
        [
            v if k == "quadrat_id" else (f"{v:.2f}" if k in ("x", "y") else f"{v:g}")
            for k, v in r.items()
        ]
        for r in t.to_dict("records")
    ]
    return (
        f"<details><summary>Per-quadrat table ({len(t)} quadrats; also "
        "<a href='densities.csv'>densities.csv</a>, polygons in "
        "<a href='quadrats.gpkg'>quadrats.gpkg</a>)</summary>"
        + _table(["quadrat", "centre x (m)", "centre y (m)", *cols[3:]], rows, set(range(1, 99)))
        + "</details>"
    )


def _spatial_html(maps: dict[str, Path], quadrat_table: str) -> str:
    figures = "".join(_figure(t, p) for t, p in maps.items())
    return (
        "<h2>Maps</h2><p>Every map is in the survey CRS (Easting and Northing in metres), with "
        "a scale bar and a north arrow (grid north). Click a map for its full size.</p>"
        f"{figures}{quadrat_table}"
    )


def _habitat_html(record: dict, seg_line: str) -> str:
    sdm = record["stages"].get("sdm", {})
    sdm_line = ""
    if "auc_mean" in sdm:
        sdm_line = (
            f"<p>MaxEnt: cross-validated AUC {sdm['auc_mean']:.3f} ± {sdm['auc_sd']:.3f} (SD "
            f"over 5 folds), point-biserial r {sdm['correlation']:.3f} "
            f"({sdm['n_presence']} presences, {sdm['n_absence']} pseudo-absences).</p>"
        )
    if not (seg_line or sdm_line):
        return ""
    return (seg_line or "<h2>Habitat</h2>") + sdm_line


def _validation_html(validation: dict | None) -> str:
    if not validation:
        return ""
    per = ", ".join(f"{k} {v:.3f}" for k, v in validation["per_class"].items())
    line = (
        f"<h2>Detector against the truth</h2><p>mAP@0.5 {validation['map']:.3f} ({per}); "
        f"recall {validation['recall']:.3f} of {validation['n_truth']} true boxes"
    )
    if validation.get("roc"):
        r = validation["roc"]
        line += f"; ROC AUC {r['auc']:.3f}, threshold nearest (0, 1) {r['best_threshold']:.2f}"
    return line + ".</p>"


def _caveats_html(items: list[str]) -> str:
    if not items:
        return "<h2>Caveats</h2><p>Nothing was set aside, skipped or assumed.</p>"
    li = "".join(f"<li>{_e(i)}</li>" for i in items)
    return f"<h2 id='caveats'>Caveats</h2><div class='caveat'><ul>{li}</ul></div>"


def _figures_html(figs: dict[str, Path]) -> str:
    if not figs:
        return ""
    return "<h2>Figures</h2>" + "".join(_figure(t, p) for t, p in figs.items())


def _dl(items: list[tuple[str, str]]) -> str:
    return "<ul>" + "".join(f"<li><b>{_e(k)}</b>: {_e(v)}</li>" for k, v in items) + "</ul>"


def _methods_html(out: Path, survey, record: dict, facts: dict, base: Path | None) -> str:
    cfg, st = record["config"], record["stages"]
    parts = ["<h2 id='methods'>Methods and parameters</h2>"]
    rej = survey.rejected
    reasons = (
        "; ".join(f"{n} {r}" for r, n in rej["reason"].value_counts().items()) if len(rej) else ""
    )
    survey_items = [
        ("survey", f"{survey.name} ({record['survey']})"),
        ("CRS", f"{facts['crs']} ({facts['crs_name']})"),
        ("time", f"{facts.get('start')} to {facts.get('end')}"),
        ("images used", f"{facts['images']} with a pose"),
        ("rejected", f"{len(rej)} navigation rows or images" + (f": {reasons}" if reasons else "")),
        ("mesh", Path(survey.mesh_path).name if survey.mesh_path else "none (flat seafloor)"),
        ("mosaic", Path(survey.mosaic_path).name if survey.mosaic_path else "none"),
        ("DEM", Path(survey.dem_path).name if survey.dem_path else "none"),
    ]
    if "area_m2" in facts:
        survey_items.append(
            (
                "area surveyed",
                f"{facts['area_m2']:.1f} m² (cells with data in {facts['area_from']})",
            )
        )
    parts.append("<h3>Survey</h3>" + _dl(survey_items))

    dc, dst = cfg["detections"], st.get("detections", {})
    if "checkpoint" in dst:
        det_items = [
            ("detector checkpoint", str(dst["checkpoint"])),
            ("score threshold", f"{dc['score_threshold']:g}"),
            ("counted in the mosaic", ", ".join(dc["mosaic_labels"]) or "none"),
            ("counted in the raw images", ", ".join(dc["image_labels"]) or "none"),
            (
                "mosaic tiles / overlap (px)",
                f"{dst.get('mosaic', {}).get('tile_size', dc.get('tile_size'))} / "
                f"{dst.get('mosaic', {}).get('overlap_px', dc.get('overlap_px'))}",
            ),
            ("detections kept / set aside", f"{dst.get('rows_out')} / {dst.get('rejected')}"),
        ]
    else:
        det_items = [
            ("detections read from", str(dc.get("path"))),
            ("format", str(dc.get("format"))),
            ("detections kept / set aside", f"{dst.get('rows_out')} / {dst.get('rejected')}"),
        ]
    if dc.get("confirm_k"):
        det_items.append(
            (
                "temporal confirmation",
                f"{dc['confirm_k']} confirmations within {dc['confirm_window']} images and "
                f"{dc['confirm_distance_m']} m",
            )
        )
    parts.append("<h3>Detection</h3>" + _dl(det_items))

    lc, lst = cfg["localise"], st.get("localise", {})
    loc_items = [
        ("mosaic detections", "pixel centre to world through the mosaic's GeoTIFF transform"),
        (
            "raw-image detections",
            "ray from the camera (undistorted) to its first hit on the mesh"
            if survey.mesh_path
            else "ray from the camera onto a flat seafloor at the vehicle's altitude (no mesh)",
        ),
        ("attitude convention", lc["convention"]),
        ("status", ", ".join(f"{k} {v}" for k, v in sorted(lst.get("status", {}).items()))),
    ]
    parts.append("<h3>Localisation</h3>" + _dl(loc_items))

    ac = cfg["aggregate"]
    agg_items = []
    for label, s in st.get("aggregate", {}).get("by_label", {}).items():
        method = s["method"]
        if method == "stationary":
            text = f"stationary: detections within {ac['stationary_radius_m']:g} m are one"
        elif method == "bayes":
            fixed_pd = ac.get("p_detect")
            fixed_fa = ac.get("false_alarms_per_image")
            text = (
                f"bayes abundance posterior: random walk σ² {ac['sigma2_m2_per_s']:g} m² s⁻¹, "
                f"localisation SD {ac['localisation_sd_m']:g} m, density prior mean "
                f"{ac['density_per_m2']:g} m⁻² ("
                + ("learnt" if ac["learn_density"] else "fixed")
                + "), P_D "
                + (
                    f"fixed {fixed_pd:g}"
                    if fixed_pd
                    else _prior_text("Beta", ac["p_detect_prior"], s.get("p_detect_prior"))
                )
                + ", false alarms per image "
                + (
                    f"fixed {fixed_fa:g}"
                    if fixed_fa is not None
                    else _prior_text(
                        "Gamma(shape, rate)", ac["false_alarm_prior"], s.get("false_alarm_prior")
                    )
                )
                + f", sweeps {ac.get('sweeps') or 'default'}, seed {record.get('seed')}"
            )
            if s.get("score_model"):
                sm = s["score_model"]
                text += (
                    ", detector scores weighed by the score distributions of the verified "
                    f"detections ({sm['verified_true']} true: Beta"
                    f"({sm['true_beta'][0]:.2f}, {sm['true_beta'][1]:.2f}); "
                    f"{sm['verified_false']} false: Beta({sm['false_beta'][0]:.2f}, "
                    f"{sm['false_beta'][1]:.2f}))"
                )
            if "p_detect_mean" in s:
                lo, hi = s["p_detect_95"]
                flo, fhi = s["false_alarms_per_image_95"]
                text += (
                    f". Learnt: P_D {s['p_detect_mean']:.3f} (95 % {lo:.3f}–{hi:.3f}), false "
                    f"alarms per image {s['false_alarms_per_image_mean']:.4f} (95 % "
                    f"{flo:.4f}–{fhi:.4f}), density {s['density_per_m2_mean']:.4f} m⁻²"
                )
        else:
            text = (
                f"{method}: random walk σ² {ac['sigma2_m2_per_s']:g} m² s⁻¹, density "
                f"{ac['density_per_m2']:g} m⁻², footprint {ac['footprint_area_m2']:g} m² "
                "(thesis chapter 5)"
            )
        agg_items.append((label, text))
    parts.append("<h3>Aggregation into individuals</h3>" + _dl(agg_items))

    qst, cst = st.get("quadrats", {}), st.get("complexity", {})
    ana_items = []
    if cfg.get("quadrats", {}).get("grid_m") is not None:
        ana_items.append(
            (
                "quadrats",
                f"{cfg['quadrats']['grid_m']:g} m squares on a regular grid, kept when wholly "
                f"inside the valid area ({qst.get('quadrats', 0)} kept, "
                f"{qst.get('rejected_quadrats', 0)} left out)",
            )
        )
    cc = cfg["complexity"]
    if "bands" in cst:
        ana_items.append(
            (
                "rugosity",
                f"quadrat sizes {', '.join(f'{v:g}' for v in cc['sizes_m'])} m every "
                f"{cc['step_m']:g} m, from the {cst.get('source', 'mesh')}"
                + (
                    f" ({cst['convention']} {cst['method']} rugosity, grain {cst['L0_m']} m)"
                    if cst.get("source") == "dem"
                    else ""
                ),
            )
        )
    sdm, sst = cfg.get("sdm"), st.get("sdm", {})
    if sdm and "auc_mean" in sst:
        ana_items.append(
            (
                "species distribution model",
                f"MaxEnt (elapid, cloglog) of {sdm.get('label') or 'all individuals'} against "
                f"the rugosity bands; pseudo-absences {sdm['min_distance_m']:g}–"
                f"{sdm['max_distance_m']:g} m from the presences (seed {record.get('seed')}); "
                f"{sst['n_presence']} presences, {sst['n_absence']} pseudo-absences, "
                f"{sst.get('n_dropped_no_covariates', 0)} dropped; 5-fold cross-validated AUC",
            )
        )
    sc = cfg.get("segment", {})
    if sc.get("checkpoint") and "cover" in st.get("segment", {}):
        ana_items.append(
            (
                "segmentation",
                f"checkpoint {sc['checkpoint']}, tiles {sc['tile_size']} px with "
                f"{sc['overlap_px']} px overlap",
            )
        )
    if ana_items:
        parts.append("<h3>Analysis</h3>" + _dl(ana_items))

    versions = record.get("versions", {})
    parts.append(
        "<h3>Software</h3>" + _table(["package", "version"], [[k, v] for k, v in versions.items()])
    )
    toml = (out / "pipeline.toml").read_text(encoding="utf-8")
    parts.append(
        "<h3>To repeat this run</h3><p>With the survey folder and these exact settings "
        "(<a href='pipeline.toml'>pipeline.toml</a>; seed "
        f"{_e(record.get('seed'))}):</p><pre>reefcensus run {_e(record['survey'])} "
        "--config pipeline.toml -o NEW_FOLDER</pre>"
        f"<pre>{_e(toml)}</pre>"
    )
    return "".join(parts)


def _stages_html(record: dict) -> str:
    rows = [
        [name, info.get("rows_in", ""), info.get("rows_out", ""), info.get("rejected", "")]
        for name, info in record["stages"].items()
    ]
    return (
        "<h2>Stages</h2>"
        + _table(["stage", "rows in", "rows out", "set aside"], rows, {1, 2, 3})
        + "<p>Timings and what was resumed are in <a href='run.json'>run.json</a> (the report "
        "holds no times, so that two runs with the same seed and inputs give the same "
        "bytes).</p>"
    )


def _files_html(out: Path) -> str:
    names = sorted(
        {p.name for p in out.iterdir() if p.is_file() and not p.name.startswith(".")}
        | {"run.json", "report.html"}
    )
    rows = "".join(
        f"<tr><td><a href='{_e(n)}'>{_e(n)}</a></td>"
        f"<td>{_e(RUN_FILE_DESCRIPTIONS.get(n, _by_suffix(n)))}</td></tr>"
        for n in names
    )
    return (
        "<h2 id='files'>Output files</h2><p>All in the run folder, beside this page; "
        "GeoPackages and GeoTIFFs are in the survey CRS and open in QGIS.</p>"
        f"<div class='scroll'><table><tr><th>file</th><th>what it holds</th></tr>{rows}"
        "</table></div>"
    )


def _by_suffix(name: str) -> str:
    if name.startswith("fig_") and name.endswith(".png"):
        return "a figure of this report"
    return {".csv": "table (CSV)", ".gpkg": "GeoPackage", ".tif": "GeoTIFF"}.get(
        Path(name).suffix, ""
    )


def _detector_figures(
    out: Path, survey, record: dict, figs: dict, maps: dict, loc: pd.DataFrame
) -> dict | None:
    """Detections over the mosaic; with a simulated survey's truth, the PR and ROC curves.
    Only when the detector ran in this pipeline."""
    from reefcensus.detect.evaluate import simulated_truth, validate_detections
    from reefcensus.report.figures import plot_detection_map, plot_precision_recall, plot_roc

    stage = record["stages"].get("detections", {})
    if "checkpoint" not in stage:
        return None
    det = pd.read_parquet(out / "detections.parquet")
    if survey.mosaic_path is not None:
        m = loc[(loc["source"] == "mosaic") & (loc["status"] == "hit")]
        tracks = Path(record["survey"]).parent / "truth" / "tracks.csv"
        true_xy = None
        if tracks.exists():  # simulated: the stationary targets' true positions
            t = pd.read_csv(tracks)
            labels = record["config"]["detections"]["mosaic_labels"]
            true_xy = t[t["label"].isin(labels) & t["timestamp"].isna()]
        maps["Detections in the mosaic tiles (squares) and, simulated, the truth (circles)"] = (
            plot_detection_map(
                survey.mosaic_path, m, out / "fig_detections.png", max_pixels=800, truth=true_xy
            )
        )
    truth = simulated_truth(Path(record["survey"]).parent, Path(survey.mosaic_path or "m").stem)
    if truth is None:
        return None
    dc = record["config"]["detections"]
    result = validate_detections(
        det, truth, labels_by_source={"mosaic": dc["mosaic_labels"], "image": dc["image_labels"]}
    )
    roc = result.get("roc") or {}
    record["validation"] = {
        "map50": result["map"],
        "per_class": result["per_class"],
        "recall": result["recall"],
        "n_truth": result["n_truth"],
        "by_label": result["by_label"],
        **{k: roc[k] for k in ("auc", "best_threshold", "best_fpr", "best_tpr") if k in roc},
    }
    if result["pr"]:
        figs["Detector precision-recall at IoU 0.5 (truth)"] = plot_precision_recall(
            result, out / "fig_pr.png"
        )
    if result.get("roc"):
        figs["ROC of the detections verified against the truth"] = plot_roc(
            result["roc"], out / "fig_roc.png"
        )
    return result


def _segment_figures(out: Path, survey, record: dict, figs: dict, maps: dict) -> str:
    """The predicted cover over the mosaic and, with a simulated survey's kelp truth, the
    IoU of the whole prediction; returns the report's paragraph."""
    from reefcensus.report.figures import plot_cover_overlay

    if not (out / "cover_mask.tif").exists() or survey.mosaic_path is None:
        return ""
    maps["Segmentation: predicted cover (magenta) over the mosaic"] = plot_cover_overlay(
        survey.mosaic_path, out / "cover_mask.tif", out / "fig_cover.png", max_pixels=800
    )
    cover = record["stages"].get("segment", {}).get("cover", float("nan"))
    line = f"<h2>Habitat</h2><p>Predicted cover {100 * cover:.1f} % of the surveyed area"
    truth = Path(record["survey"]).parent / "truth" / "kelp_mask.tif"
    if truth.exists():
        import rasterio

        from reefcensus.segment.evaluate import LOW_COVER
        from reefcensus.segment.train import iou

        with rasterio.open(out / "cover_mask.tif") as p, rasterio.open(truth) as t:
            pred, true = p.read(1), t.read(1)
        ok = pred != 255
        value = iou(pred == 1, true, ok)
        true_cover = float((true[ok] == 1).mean()) if ok.any() else float("nan")
        record["validation_segment"] = {"iou": value, "true_cover": true_cover, "cover": cover}
        line += f"; true kelp cover {100 * true_cover:.1f} %, IoU {value:.3f}"
        from reefcensus.report.figures import plot_iou_vs_cover

        size, rows = 128, []
        for r0 in range(0, pred.shape[0], size):
            for c0 in range(0, pred.shape[1], size):
                p_, t_ = pred[r0 : r0 + size, c0 : c0 + size], true[r0 : r0 + size, c0 : c0 + size]
                v_ = p_ != 255
                if v_.any():
                    rows.append({"cover": float((t_[v_] == 1).mean()), "iou": iou(p_ == 1, t_, v_)})
        if rows:
            name = str(record["config"].get("segment", {}).get("checkpoint"))
            figs["Segmentation IoU against true cover, 128 px tiles (truth)"] = plot_iou_vs_cover(
                pd.DataFrame(rows).assign(model=name),
                out / "fig_iou_cover.png",
                low_cover=LOW_COVER,
            )
    return line + ".</p>"


def _truth_counts(survey_dir: Path) -> dict[str, int]:
    """Individuals per label in a simulated survey's truth (empty for real surveys)."""
    tracks = survey_dir / "truth" / "tracks.csv"
    boxes = survey_dir / "truth" / "boxes_coco.json"
    if not tracks.exists() or not boxes.exists():
        return {}
    coco = json.loads(boxes.read_text())
    cats = {c["id"]: c["name"] for c in coco["categories"]}
    seen: dict[str, set] = {}
    for a in coco["annotations"]:
        seen.setdefault(cats[a["category_id"]], set()).add(a.get("individual_id"))
    return {k: len(v) for k, v in seen.items()}
