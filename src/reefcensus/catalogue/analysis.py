"""The thesis's analysis across surveys (chapter 4.5.3), straight from a catalogue: mean
density and SE per site and year, the paired t-test of automated vs manual counts per quadrat,
the two-way Site x Year ANOVA and the trend plot (thesis Fig. 4.8), with the functions of
:mod:`reefcensus.analyse.quadrats` that ``reefcensus stats`` uses on a hand-assembled table."""

from __future__ import annotations

import html
import re
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.catalogue.backends import CatalogueError
from reefcensus.catalogue.store import Catalogue
from reefcensus.fileio import write_text


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", str(text).lower()).strip("-") or "label"


def _records(df: pd.DataFrame) -> list[dict[str, Any]]:
    """Rows as plain Python values (full precision; NaN as None), for JSON."""
    from reefcensus.catalogue.store import _plain

    return [{str(k): _plain(v) for k, v in row.items()} for row in df.to_dict("records")]


def catalogue_stats(
    catalogue: Catalogue,
    *,
    label: str | None = None,
    value: str = "density_per_m2",
    output: str | PathLike[str] | None = None,
) -> dict[str, Any]:
    """Per label: mean and SE per site and year, the Site x Year ANOVA (where there are at
    least two sites or two years), and automated vs manual (paired t-test over quadrats with
    a manual count).  With ``output``: ``summary.csv``, ``anova_<label>.csv`` and
    ``trend_<label>.png`` there.

    Returns ``{"labels": {label: {"summary", "anova", "anova_model",
    "automated_vs_manual"}}, "quadrats": n}``."""
    from reefcensus.analyse.quadrats import anova_site_year, compare_counts, mean_se

    table = catalogue.quadrat_table(label)
    if table.empty:
        what = f" of label {label!r}" if label else ""
        raise CatalogueError(f"catalogue {catalogue.url}: no quadrat densities{what} to analyse")
    out_dir = Path(output) if output is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"quadrats": len(table), "labels": {}}
    summaries = []
    for lab, t in table.groupby("label", sort=True):
        entry: dict[str, Any] = {}
        summary = mean_se(t, value, ["site", "year"])
        summaries.append(summary.assign(label=lab))
        entry["summary"] = _records(summary)
        if t["site"].nunique() > 1 and t["year"].nunique() > 1:
            aov = anova_site_year(t, value, "site", "year")
            entry["anova"] = _records(aov.reset_index().rename(columns={"index": "term"}))
            entry["anova_model"] = aov.attrs["model"]
            if out_dir is not None:
                aov.to_csv(out_dir / f"anova_{_slug(lab)}.csv")
        else:
            entry["anova"] = None
            entry["anova_model"] = "needs at least two sites and two years"
        manual = t.dropna(subset=["manual_count"])
        if len(manual) >= 2:
            entry["automated_vs_manual"] = compare_counts(
                manual["count"].to_numpy(float), manual["manual_count"].to_numpy(float)
            )
        if out_dir is not None:
            from reefcensus.report.figures import plot_trend

            entry["plot"] = str(
                plot_trend(summary, "site", "year", out_dir / f"trend_{_slug(lab)}.png")
            )
        result["labels"][str(lab)] = entry
    if out_dir is not None:
        pd.concat(summaries).to_csv(out_dir / "summary.csv", index=False)
    return result


def write_catalogue_report(catalogue: Catalogue, output: str | PathLike[str]) -> Path:
    """``OUT/report.html``: the catalogue's surveys and, per label, the time series of mean
    density per site with its 95 % interval (table and figure ``series_<label>.png``)."""
    from reefcensus.report.figures import plot_trend

    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    surveys = catalogue.surveys()
    summary = catalogue.density_summary()
    e = html.escape
    rows = "".join(
        f"<tr><td>{int(r.survey_id)}</td><td>{e(str(r.site))}</td><td>{int(r.year)}</td>"
        f"<td>{e(str(r.date))}</td><td>{e(str(r.name))}</td><td>{int(r.n_images)}</td>"
        f"<td>{float(r.area_m2):.1f}</td>"
        f"<td>{e(', '.join(f'{k} {v}' for k, v in sorted(r.individuals.items())))}</td></tr>"
        for r in surveys.itertuples(index=False)
    )
    sections = []
    for lab, s in summary.groupby("label", sort=True):
        fig = plot_trend(s, "site", "year", out / f"series_{_slug(lab)}.png", interval=True)
        cells = "".join(
            f"<tr><td>{e(str(r.site))}</td><td>{int(r.year)}</td><td>{r.mean:.4f}</td>"
            f"<td>{_fmt(r.low)} – {_fmt(r.high)}</td><td>{_fmt(r.se)}</td><td>{int(r.n)}</td>"
            f"<td>{int(r.surveys)}</td></tr>"
            for r in s.sort_values(["site", "year"]).itertuples(index=False)
        )
        sections.append(
            f"<h2>{e(str(lab))}: density per site over the years (individuals m<sup>-2</sup>)"
            f"</h2><table><tr><th>site</th><th>year</th><th>mean</th><th>95 % interval</th>"
            f"<th>SE</th><th>quadrats</th><th>surveys</th></tr>{cells}</table>"
            f"<figure><img src='{fig.name}' alt='{e(str(lab))} time series'><figcaption>"
            f"mean density per site and year, bars the 95 % t interval over quadrats"
            f"</figcaption></figure>"
        )
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>reefcensus catalogue: {e(catalogue.url)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto;padding:1em}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 8px}}
figure{{display:inline-block;margin:0.5em;max-width:600px}}img{{max-width:100%}}</style>
</head><body><h1>Catalogue {e(catalogue.url)}</h1>
<h2>Surveys</h2><table><tr><th>id</th><th>site</th><th>year</th><th>date</th><th>name</th>
<th>images</th><th>area m<sup>2</sup></th><th>individuals</th></tr>{rows}</table>
{"".join(sections)}
</body></html>"""
    path = out / "report.html"
    write_text(path, page)
    return path


def _fmt(v: float) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.4f}"
