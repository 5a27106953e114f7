"""A finished run folder (``reefcensus run``) as the catalogue's tables, in the survey's CRS.

What is read: ``run.json`` (config, versions, seed, every stage's fingerprint),
``footprints.parquet`` (cast from the survey where the run has none),
``detections.parquet`` + ``localised.parquet``, ``individuals.parquet``, ``quadrats.gpkg``,
``densities.csv``, ``complexity.tif`` (each band's mean in each quadrat) and
``cover_quadrats.csv`` where the run has them, and the survey's ``survey.toml`` for its
site, date and rasters where it can still be found.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from datetime import UTC, date, datetime
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import shapely
from pyproj import CRS
from shapely.geometry.base import BaseGeometry

from reefcensus.errors import InputError


@dataclass
class RunTables:
    """One survey for the catalogue: its ``surveys`` row and its tables (survey CRS)."""

    survey: dict[str, Any]
    outline: BaseGeometry
    crs: CRS
    #: table name -> DataFrame (with a shapely ``geometry`` column for the layers)
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)


def run_fingerprint(record: dict, path: Path) -> tuple[str, dict[str, str]]:
    """The run's fingerprint: sha256 of every stage's fingerprint (each covers its settings,
    input files, upstream stages and the package version, :mod:`reefcensus.pipeline.stage`),
    so a re-run with the same inputs and settings has the same one."""
    stages = record.get("stages")
    fps = {
        name: str(info["fingerprint"])
        for name, info in (stages or {}).items()
        if isinstance(info, dict) and info.get("fingerprint")
    }
    if not fps:
        raise InputError(
            path, "no stage fingerprints", field="stages", expected="the run.json of a finished run"
        )
    text = json.dumps(fps, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest(), fps


def _survey_section(toml: Path | None) -> dict[str, Any]:
    if toml is None or not toml.is_file():
        return {}
    try:
        return dict(tomllib.loads(toml.read_text(encoding="utf-8")).get("survey", {}))
    except (tomllib.TOMLDecodeError, OSError):
        return {}


def _layer_crs(run: Path) -> CRS:
    import pyogrio

    for name, layer in (("individuals.gpkg", "individuals"), ("quadrats.gpkg", "quadrats")):
        p = run / name
        if p.exists():
            info = pyogrio.read_info(p, layer=layer)
            if info.get("crs"):
                return CRS.from_user_input(info["crs"])
    raise InputError(
        run, "cannot tell the survey's CRS", expected="individuals.gpkg or quadrats.gpkg"
    )


def _read_points(path: Path) -> pd.DataFrame:
    if path.suffix.lower() == ".gpkg":
        import geopandas as gpd

        g = gpd.read_file(path)
        return pd.DataFrame({"x": g.geometry.x, "y": g.geometry.y, "label": g.get("label")})
    if path.suffix.lower() == ".parquet":
        return pd.read_parquet(path)
    return pd.read_csv(path)


def manual_counts(quadrats: pd.DataFrame, manual: str | PathLike[str]) -> pd.DataFrame:
    """Manual counts (points ``x, y, label`` in the survey's CRS, e.g. annotated by hand in
    the mosaic) in each quadrat: ``quadrat_id, label, manual_count, manual_density_per_m2``."""
    from reefcensus.analyse.quadrats import count_in_quadrats

    path = Path(manual)
    if not path.exists():
        raise InputError(path, "file not found", expected="manual points x, y, label")
    pts = _read_points(path)
    missing = [c for c in ("x", "y", "label") if c not in pts]
    if missing:
        raise InputError(path, f"lacks column(s) {missing}", expected="columns x, y, label")
    bad = ~np.isfinite(pd.to_numeric(pts["x"], errors="coerce")) | ~np.isfinite(
        pd.to_numeric(pts["y"], errors="coerce")
    )
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(path, "x or y is not a number", line=row + 2, field="x/y")
    out = []
    for label in sorted(pts["label"].astype(str).unique()):
        t = count_in_quadrats(quadrats, pts[pts["label"].astype(str) == label])
        out.append(
            pd.DataFrame(
                {
                    "quadrat_id": t["quadrat_id"],
                    "label": label,
                    "manual_count": t["count"],
                    "manual_density_per_m2": t["density_per_m2"],
                }
            )
        )
    cols = ["quadrat_id", "label", "manual_count", "manual_density_per_m2"]
    return pd.concat(out, ignore_index=True) if out else pd.DataFrame(columns=cols)


def _complexity(run: Path, quadrats: pd.DataFrame) -> pd.DataFrame:
    """Each band of ``complexity.tif`` averaged over each quadrat (cells whose centre is
    inside; NaN where the quadrat has no valid cell)."""
    path = run / "complexity.tif"
    rows: list[dict[str, Any]] = []
    if not path.exists() or not len(quadrats):
        return pd.DataFrame(rows, columns=["quadrat_id", "metric", "value"])
    import rasterio
    from rasterio.mask import mask as clip

    with rasterio.open(path) as ds:
        names = [d or f"band {i + 1}" for i, d in enumerate(ds.descriptions)]
        for q in quadrats.itertuples(index=False):
            try:
                data, _ = clip(ds, [q.geometry], crop=True, filled=False)
            except ValueError:  # the quadrat lies outside the raster
                data = np.ma.masked_all((ds.count, 1, 1))
            for name, band in zip(names, data, strict=True):
                vals = np.ma.compressed(band).astype(float)
                vals = vals[np.isfinite(vals)]
                rows.append(
                    {
                        "quadrat_id": q.quadrat_id,
                        "metric": name,
                        "value": float(vals.mean()) if len(vals) else np.nan,
                    }
                )
    return pd.DataFrame(rows, columns=["quadrat_id", "metric", "value"])


def _verification(det: pd.DataFrame) -> pd.Series:
    """``verified`` / ``rejected`` from a ``verified`` (or ``verdict``) column of the
    detections (the annotation tool's review), else ``unverified``."""
    marks = {"true": True, "false": False, "1": True, "0": False, "yes": True, "no": False}
    out = pd.Series("unverified", index=det.index, dtype=object)
    for col in ("verified", "verdict"):
        if col in det:
            v = det[col].map(
                lambda x: x if isinstance(x, bool) else marks.get(str(x).strip().lower())
            )
            out[v.eq(True)] = "verified"
            out[v.eq(False)] = "rejected"
            break
    return out


def read_run(
    run_dir: str | PathLike[str],
    *,
    site: str | None = None,
    year: int | None = None,
    manual: str | PathLike[str] | None = None,
) -> RunTables:
    """Read a finished run folder into the catalogue's tables (survey CRS).

    ``site`` and ``year`` override ``[survey] site`` and ``date`` of the survey's TOML; the
    date is the TOML's or the first image's (UTC), the year the given one or the date's."""
    run = Path(run_dir)
    record_path = run / "run.json"
    if not record_path.exists():
        raise InputError(
            record_path, "file not found", expected="the folder of a finished `reefcensus run`"
        )
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(record_path, f"not valid JSON: {exc}") from None
    fingerprint, fps = run_fingerprint(record, record_path)
    toml = Path(record["survey"]) if record.get("survey") else None
    section = _survey_section(toml)
    crs = _layer_crs(run)

    def parquet(name: str) -> pd.DataFrame:
        p = run / name
        return pd.read_parquet(p) if p.exists() else pd.DataFrame()

    foot = parquet("footprints.parquet")
    if foot.empty and toml is not None and toml.is_file():
        # footprints are cast by the bayes aggregation only; else cast them here
        from reefcensus.localise.footprints import image_footprints
        from reefcensus.survey import load_survey

        foot = image_footprints(load_survey(toml))
    det = parquet("detections.parquet")
    loc = parquet("localised.parquet")
    ind = parquet("individuals.parquet")

    times = pd.concat(
        [
            foot.get("timestamp", pd.Series(dtype=float)),
            det.get("timestamp", pd.Series(dtype=float)),
        ]
    ).dropna()
    t_first = float(times.min()) if len(times) else None
    t_last = float(times.max()) if len(times) else None
    day = section.get("date")
    if isinstance(day, datetime):
        day = day.date()
    if day is None and t_first is not None:
        day = datetime.fromtimestamp(t_first, tz=UTC).date()
    site = site or section.get("site")
    if not site:
        raise InputError(
            toml or record_path,
            "no site",
            field="survey.site",
            expected="a [survey] site in survey.toml or --site NAME",
        )
    if year is None:
        if not isinstance(day, date):
            raise InputError(
                toml or record_path,
                "no year: no [survey] date and no image times",
                field="survey.date",
                expected="a [survey] date in survey.toml or --year Y",
            )
        year = day.year

    # ------------------------------------------------------------------ tables
    tables: dict[str, pd.DataFrame] = {}
    boxes = shapely.box(foot["xmin"], foot["ymin"], foot["xmax"], foot["ymax"]) if len(foot) else []
    tables["images"] = pd.DataFrame(
        {
            "image_id": foot.get("image_id", pd.Series(dtype=object)).astype(object),
            "timestamp": foot.get("timestamp", pd.Series(dtype=float)),
            "footprint_area_m2": shapely.area(boxes) if len(foot) else [],
            "geometry": list(boxes),
        }
    )

    owner: dict[int, int] = {}
    for r in ind.itertuples(index=False):
        for d in np.asarray(r.detection_ids).tolist():
            owner[int(d)] = int(r.individual_id)
    if len(det):
        d = det[["detection_id", "source", "image_id", "timestamp", "label", "score"]].copy()
        d["verification"] = _verification(det)
        if len(loc):
            d = d.merge(
                loc[["detection_id", "x", "y", "z", "status"]], on="detection_id", how="left"
            )
        else:
            d[["x", "y", "z", "status"]] = np.nan
        d["status"] = d["status"].astype(object).where(d["status"].notna(), "not localised")
        d["individual_id"] = d["detection_id"].map(owner).astype("Int64")
        placed = np.isfinite(d["x"].to_numpy(float)) & np.isfinite(d["y"].to_numpy(float))
        pts = shapely.points(d["x"].to_numpy(float), d["y"].to_numpy(float))
        d["geometry"] = np.where(placed, pts, None)
        tables["detections"] = d
    else:
        tables["detections"] = pd.DataFrame(columns=["detection_id", "geometry"])

    if len(ind):
        i = ind[
            ["individual_id", "method", "label", "n_detections", "t_first", "t_last", "x", "y", "z"]
        ].copy()
        i["detection_ids"] = [json.dumps(np.asarray(v).tolist()) for v in ind["detection_ids"]]
        i["geometry"] = list(shapely.points(i["x"].to_numpy(float), i["y"].to_numpy(float)))
        tables["individuals"] = i
    else:
        tables["individuals"] = pd.DataFrame(columns=["individual_id", "geometry"])

    quadrats = pd.DataFrame(columns=["quadrat_id", "area_m2", "geometry"])
    if (run / "quadrats.gpkg").exists():
        import geopandas as gpd

        g = gpd.read_file(run / "quadrats.gpkg", layer="quadrats")
        quadrats = pd.DataFrame(
            {
                "quadrat_id": g["quadrat_id"].astype(str),
                "area_m2": g["area_m2"].astype(float),
                "geometry": list(g.geometry),
            }
        )
    if (run / "cover_quadrats.csv").exists():
        cover = pd.read_csv(run / "cover_quadrats.csv", dtype={"quadrat_id": str})
        quadrats = quadrats.merge(cover[["quadrat_id", "cover"]], on="quadrat_id", how="left")
    tables["quadrats"] = quadrats

    dens = pd.DataFrame(columns=["quadrat_id", "label", "count", "density_per_m2"])
    if (run / "densities.csv").exists() and (run / "densities.csv").stat().st_size > 1:
        raw = pd.read_csv(run / "densities.csv", dtype={"quadrat_id": str, "label": str})
        if len(raw.columns):
            dens = raw[["quadrat_id", "label", "count", "density_per_m2"]]
    if manual is not None:
        m = manual_counts(quadrats, manual)
        dens = dens.merge(m, on=["quadrat_id", "label"], how="outer")
        # a label counted by hand but never detected: no automated individual in the quadrat
        area = quadrats.set_index("quadrat_id")["area_m2"]
        dens["count"] = dens["count"].fillna(0).astype(int)
        dens["density_per_m2"] = dens["density_per_m2"].fillna(
            dens["count"] / dens["quadrat_id"].map(area)
        )
        # a label the manual file has is counted (0 where absent); other labels were not
        counted = dens["label"].isin(set(m["label"]))
        dens.loc[counted, "manual_count"] = dens.loc[counted, "manual_count"].fillna(0)
        dens.loc[counted, "manual_density_per_m2"] = dens.loc[
            counted, "manual_density_per_m2"
        ].fillna(0.0)
        dens["manual_count"] = dens["manual_count"].astype("Int64")
    tables["densities"] = dens
    tables["complexity"] = _complexity(run, quadrats)

    # ------------------------------------------------------------------ the survey row
    outline, depth = _outline_and_depth(toml, section, foot, quadrats)
    if outline is None or outline.is_empty:
        raise InputError(run, "no footprints and no quadrats: cannot outline the survey")
    if depth is None and len(ind):
        z = -ind["z"].to_numpy(float)
        z = z[np.isfinite(z)]
        depth = (float(z.min()), float(z.max())) if len(z) else None
    survey = {
        "fingerprint": fingerprint,
        "site": str(site),
        "year": int(year),
        "date": day.isoformat() if isinstance(day, date) else None,
        "name": str(section.get("name", run.name)),
        "run_dir": str(run.resolve()),
        "survey_toml": str(toml) if toml else None,
        "crs": crs.to_string() if crs.to_epsg() else crs.to_wkt(),
        "t_first": t_first,
        "t_last": t_last,
        "n_images": len(foot),
        "area_m2": float(outline.area),
        "depth_min_m": depth[0] if depth else None,
        "depth_max_m": depth[1] if depth else None,
        "seed": record.get("seed"),
        "reefcensus_version": record.get("versions", {}).get("reefcensus"),
        "config": json.dumps(record.get("config", {}), sort_keys=True),
        "versions": json.dumps(record.get("versions", {}), sort_keys=True),
        "fingerprints": json.dumps(fps, sort_keys=True),
        "summary": json.dumps(record.get("summary", {}), sort_keys=True, default=str),
    }
    return RunTables(survey=survey, outline=outline, crs=crs, tables=tables)


def _outline_and_depth(
    toml: Path | None, section: dict, foot: pd.DataFrame, quadrats: pd.DataFrame
) -> tuple[BaseGeometry | None, tuple[float, float] | None]:
    """The surveyed area: the mosaic's (or DEM's) valid area where the survey's rasters are
    still there, else the union of the image footprints (or quadrats); the seabed's depth
    range from the DEM."""
    from shapely.ops import unary_union

    base = toml.parent if toml is not None else Path(".")
    rasters = [base / str(section[k]) for k in ("mosaic", "dem") if section.get(k)]
    rasters = [p for p in rasters if p.is_file()]
    depth = None
    outline: BaseGeometry | None = None
    if rasters:
        from reefcensus.analyse.quadrats import valid_area

        outline = valid_area(rasters[0]).simplify(0.05)
    elif len(foot):
        outline = unary_union(shapely.box(foot["xmin"], foot["ymin"], foot["xmax"], foot["ymax"]))
    elif len(quadrats):
        outline = unary_union(list(quadrats["geometry"]))
    dem = base / str(section["dem"]) if section.get("dem") else None
    if dem is not None and dem.is_file():
        import rasterio

        with rasterio.open(dem) as ds:
            z = -np.ma.compressed(ds.read(1, masked=True)).astype(float)
        z = z[np.isfinite(z)]
        if len(z):
            depth = (float(z.min()), float(z.max()))
    return outline, depth
