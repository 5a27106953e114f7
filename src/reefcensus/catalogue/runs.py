"""A finished run folder (``reefcensus run``) as the catalogue's tables, in the survey's CRS.

What is read: ``run.json`` (config, versions, seed, every stage's fingerprint),
``footprints.parquet`` (cast from the survey where the run has none),
``detections.parquet`` + ``localised.parquet``, ``individuals.parquet``, ``quadrats.gpkg``,
``densities.csv``, ``complexity.tif`` (each band's mean in each quadrat) and
``cover_quadrats.csv`` where the run has them, and the survey's ``survey.toml`` for its
site, date and rasters where it can still be found.

Everything is read before the catalogue is touched, and any file that cannot be used is one
:class:`~reefcensus.errors.InputError` naming it: a file ``run.json`` lists as a stage's
output must be there, ``run.json``'s fields must have their types, and ``densities.csv`` must
be what the quadrats stage wrote from the run's individuals (a row per quadrat and label, the
same counts).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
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

from reefcensus.aggregate.sizes import INDIVIDUAL_SIZE_COLUMNS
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
    if stages is not None and not isinstance(stages, dict):
        raise InputError(
            path,
            f"is a {type(stages).__name__}",
            field="stages",
            expected="an object of stage name -> its record",
        )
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


#: what each field of run.json must be (``None`` allowed for all), for the error
_RECORD_FIELDS: dict[str, tuple[tuple[type, ...], str]] = {
    "survey": ((str,), "the survey TOML's path (a string)"),
    "config": ((dict,), "the run's settings (an object)"),
    "versions": ((dict,), "package -> version (an object)"),
    "seed": ((int,), "an integer"),
    "summary": ((dict,), "an object"),
    "stages": ((dict,), "an object of stage name -> its record"),
}

#: the run files the catalogue reads (they must be there when run.json lists them)
RUN_FILES = (
    "footprints.parquet",
    "detections.parquet",
    "localised.parquet",
    "individuals.parquet",
    "individuals.gpkg",
    "quadrats.gpkg",
    "densities.csv",
    "complexity.tif",
    "cover_quadrats.csv",
)


def check_record(record: Any, path: Path) -> dict[str, Any]:
    """``run.json`` as read, or an :class:`InputError` naming the first field of the wrong
    type (a record that says ``"seed": "zero"`` is not a finished run's)."""
    if not isinstance(record, dict):
        raise InputError(path, f"is a JSON {type(record).__name__}", expected="a JSON object")
    for name, (types, expected) in _RECORD_FIELDS.items():
        v = record.get(name)
        if v is not None and (not isinstance(v, types) or isinstance(v, bool)):
            raise InputError(path, f"is {_shown(v)}", field=name, expected=expected)
    for name, v in (record.get("versions") or {}).items():
        if not isinstance(v, str):
            raise InputError(path, f"is {_shown(v)}", field=f"versions.{name}", expected="a string")
    for stage, info in (record.get("stages") or {}).items():
        if not isinstance(info, dict):
            raise InputError(
                path, f"is {_shown(info)}", field=f"stages.{stage}", expected="an object"
            )
        fp = info.get("fingerprint")
        if not isinstance(fp, str) or not fp:
            raise InputError(
                path,
                f"is {_shown(fp)}",
                field=f"stages.{stage}.fingerprint",
                expected="the stage's fingerprint (a string)",
            )
        outputs = info.get("outputs", [])
        if not isinstance(outputs, list) or not all(isinstance(o, str) for o in outputs):
            raise InputError(
                path,
                f"is {_shown(outputs)}",
                field=f"stages.{stage}.outputs",
                expected="a list of file names",
            )
    return record


def _shown(v: Any) -> str:
    text = json.dumps(v, default=str)
    return f"{type(v).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


def _check_outputs(run: Path, record: dict[str, Any]) -> None:
    """Every run file the catalogue reads that a stage recorded as its output is there (a
    run without its detections.parquet is not the run run.json describes)."""
    for stage, info in (record.get("stages") or {}).items():
        for name in info.get("outputs", []):
            if name in RUN_FILES and not (run / name).is_file():
                raise InputError(
                    run / name,
                    "file not found",
                    expected=f"the output of stage {stage} that run.json lists",
                )


@contextmanager
def reading(path: Path, expected: str) -> Iterator[None]:
    """Any failure while reading ``path`` (a truncated Parquet file, garbage in a CSV, a
    column of the wrong type) as one :class:`InputError` naming the file."""
    try:
        yield
    except InputError:
        raise
    except Exception as exc:  # each reader (pyarrow, GDAL, pandas) fails in its own way
        reason = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise InputError(path, f"cannot be read ({reason})", expected=expected) from None


def _need(df: pd.DataFrame, path: Path, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in df]
    if missing:
        raise InputError(
            path, f"lacks column(s) {missing}", expected=f"columns {', '.join(columns)}"
        )


def _survey_section(toml: Path | None) -> dict[str, Any]:
    """``[survey]`` of the survey's TOML where it can still be found ({} where not)."""
    if toml is None or not toml.is_file():
        return {}
    with reading(toml, "the survey's TOML"):
        section = tomllib.loads(toml.read_text(encoding="utf-8")).get("survey", {})
    if not isinstance(section, dict):
        raise InputError(toml, f"is {_shown(section)}", field="survey", expected="a table")
    return dict(section)


def _layer_crs(run: Path) -> CRS:
    import pyogrio

    for name, layer in (("individuals.gpkg", "individuals"), ("quadrats.gpkg", "quadrats")):
        p = run / name
        if p.exists():
            with reading(p, f"a GeoPackage with the layer {layer}"):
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
    with reading(path, "manual points x, y, label (.csv, .parquet or .gpkg)"):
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

    with reading(path, "the run's complexity GeoTIFF"), rasterio.open(path) as ds:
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


def run_record_path(run_dir: str | PathLike[str]) -> Path:
    """``run.json`` of a finished run folder, or an error naming what is missing."""
    record_path = Path(run_dir) / "run.json"
    if not record_path.is_file():
        raise InputError(
            record_path, "file not found", expected="the folder of a finished `reefcensus run`"
        )
    return record_path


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
    record_path = run_record_path(run)
    with reading(record_path, "the run.json of a finished run (JSON, UTF-8)"):
        text = record_path.read_text(encoding="utf-8")
    try:
        record = check_record(json.loads(text), record_path)
    except json.JSONDecodeError as exc:
        raise InputError(record_path, f"not valid JSON: {exc}") from None
    fingerprint, fps = run_fingerprint(record, record_path)
    _check_outputs(run, record)
    toml = Path(record["survey"]) if record.get("survey") else None
    section = _survey_section(toml)
    crs = _layer_crs(run)

    def parquet(name: str, columns: Sequence[str]) -> pd.DataFrame:
        p = run / name
        if not p.exists():
            return pd.DataFrame()
        with reading(p, "a Parquet table written by `reefcensus run`"):
            df = pd.read_parquet(p)
        _need(df, p, columns)
        return df

    foot = parquet("footprints.parquet", ["image_id", "timestamp", "xmin", "ymin", "xmax", "ymax"])
    if foot.empty and toml is not None and toml.is_file():
        # footprints are cast by the bayes aggregation only; else cast them here
        from reefcensus.localise.footprints import image_footprints
        from reefcensus.survey import load_survey

        foot = image_footprints(load_survey(toml))
    det = parquet(
        "detections.parquet", ["detection_id", "source", "image_id", "timestamp", "label", "score"]
    )
    loc = parquet("localised.parquet", ["detection_id", "x", "y", "z", "status"])
    ind = parquet(
        "individuals.parquet",
        [
            "individual_id",
            "method",
            "label",
            "n_detections",
            "t_first",
            "t_last",
            "x",
            "y",
            "z",
            "detection_ids",
        ],
    )

    foot_path = run / "footprints.parquet" if (run / "footprints.parquet").exists() else toml
    times = pd.concat([_times(foot, foot_path), _times(det, run / "detections.parquet")]).dropna()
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
    with reading(foot_path or run, "image footprints xmin, ymin, xmax, ymax (numbers)"):
        boxes = (
            shapely.box(*(foot[c].to_numpy(float) for c in ("xmin", "ymin", "xmax", "ymax")))
            if len(foot)
            else []
        )
        tables["images"] = pd.DataFrame(
            {
                "image_id": foot.get("image_id", pd.Series(dtype=object)).astype(object),
                "timestamp": foot.get("timestamp", pd.Series(dtype=float)),
                "footprint_area_m2": shapely.area(boxes) if len(foot) else [],
                "geometry": list(boxes),
            }
        )

    owner: dict[int, int] = {}
    with reading(run / "individuals.parquet", "detection_ids: a list of integers per individual"):
        for r in ind.itertuples(index=False):
            for d in np.asarray(r.detection_ids).ravel().tolist():
                owner[int(d)] = int(r.individual_id)
    with reading(run / "detections.parquet", "the run's detections, localised"):
        tables["detections"] = _detections(det, loc, owner)
    with reading(run / "individuals.parquet", "the run's individuals"):
        tables["individuals"] = _individuals(ind)
    quadrats = pd.DataFrame(columns=["quadrat_id", "area_m2", "geometry"])
    if (run / "quadrats.gpkg").exists():
        import geopandas as gpd

        with reading(run / "quadrats.gpkg", "a GeoPackage with the layer quadrats"):
            g = gpd.read_file(run / "quadrats.gpkg", layer="quadrats")
            _need(g, run / "quadrats.gpkg", ["quadrat_id", "area_m2"])
            quadrats = pd.DataFrame(
                {
                    "quadrat_id": g["quadrat_id"].astype(str),
                    "area_m2": g["area_m2"].astype(float),
                    "geometry": list(g.geometry),
                }
            )
    if (run / "cover_quadrats.csv").exists():
        p = run / "cover_quadrats.csv"
        with reading(p, "columns quadrat_id, cover (a number)"):
            cover = pd.read_csv(p, dtype={"quadrat_id": str})
            _need(cover, p, ["quadrat_id", "cover"])
            cover["cover"] = pd.to_numeric(cover["cover"], errors="raise").astype(float)
            quadrats = quadrats.merge(cover[["quadrat_id", "cover"]], on="quadrat_id", how="left")
    tables["quadrats"] = quadrats

    dens = pd.DataFrame(columns=["quadrat_id", "label", "count", "density_per_m2"])
    p = run / "densities.csv"
    if p.exists() and p.stat().st_size > 1:
        with reading(p, "columns quadrat_id, label, count, density_per_m2"):
            raw = pd.read_csv(p, dtype={"quadrat_id": str, "label": str})
        if len(raw.columns):
            _need(raw, p, ["quadrat_id", "label", "count", "density_per_m2"])
            dens = raw[["quadrat_id", "label", "count", "density_per_m2"]].copy()
            with reading(p, "each row a quadrat_id, label, count (integer), density_per_m2"):
                counts = pd.to_numeric(dens["count"], errors="raise")
                if not np.all(np.isfinite(counts)) or not np.all(counts == np.round(counts)):
                    raise ValueError("a count is not a whole number")
                dens["count"] = counts.astype(int)
                dens["density_per_m2"] = pd.to_numeric(dens["density_per_m2"], errors="raise")
                if not np.all(np.isfinite(dens["density_per_m2"].to_numpy(float))):
                    raise ValueError("a density is missing or not finite")
                if dens["label"].isna().any() or dens["quadrat_id"].isna().any():
                    raise ValueError("a row has no quadrat_id or no label")
    if len(quadrats):
        _check_densities(dens, quadrats, ind, run)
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


def _check_densities(
    dens: pd.DataFrame, quadrats: pd.DataFrame, ind: pd.DataFrame, run: Path
) -> None:
    """densities.csv is what the quadrats stage wrote from the run's individuals: a row per
    quadrat and label of an individual, each count the individuals of that label in the
    quadrat.  A densities.csv cut short at a line, or a count, quadrat or position that
    changed after the run, is refused (naming the three files) instead of filed."""
    from reefcensus.analyse.quadrats import count_in_quadrats

    files = f"{run / 'densities.csv'}, {run / 'quadrats.gpkg'}, {run / 'individuals.parquet'}"
    labels = sorted(ind["label"].astype(str).unique()) if len(ind) else []
    have = [(str(q), str(lab)) for q, lab in zip(dens["quadrat_id"], dens["label"], strict=True)]
    want = [(str(q), label) for label in labels for q in quadrats["quadrat_id"]]
    if sorted(have) != sorted(want):
        raise InputError(
            run / "densities.csv",
            f"has {len(have)} rows of quadrat and label, the run's {len(quadrats)} quadrats "
            f"and labels {labels} make {len(want)} (one of {files} changed after the run)",
            expected="a row per quadrat and label",
        )
    with reading(run / "individuals.parquet", "positions x, y (numbers)"):
        for label in labels:
            counted = count_in_quadrats(quadrats, ind[ind["label"].astype(str) == label])
            got = dens[dens["label"].astype(str) == label].set_index("quadrat_id")["count"]
            for q, n in zip(counted["quadrat_id"], counted["count"], strict=True):
                if int(got[str(q)]) != int(n):
                    raise InputError(
                        run / "densities.csv",
                        f"counts {int(got[str(q)])} {label} in quadrat {q}, the run's "
                        f"individuals {int(n)} (one of {files} changed after the run)",
                        field="count",
                    )


def _times(df: pd.DataFrame, path: Path | None) -> pd.Series:
    if "timestamp" not in df:
        return pd.Series(dtype=float)
    with reading(path or Path("."), "timestamp in seconds (a number)"):
        return pd.to_numeric(df["timestamp"], errors="raise").astype(float)


def _detections(det: pd.DataFrame, loc: pd.DataFrame, owner: dict[int, int]) -> pd.DataFrame:
    """The ``detections`` rows: each detection with its localised position (where it was
    localised), its verification and its individual."""
    if not len(det):
        return pd.DataFrame(columns=["detection_id", "geometry"])
    d = det[["detection_id", "source", "image_id", "timestamp", "label", "score"]].copy()
    d["verification"] = _verification(det)
    if len(loc):
        d = d.merge(loc[["detection_id", "x", "y", "z", "status"]], on="detection_id", how="left")
    else:
        d[["x", "y", "z", "status"]] = np.nan
    d["status"] = d["status"].astype(object).where(d["status"].notna(), "not localised")
    d["individual_id"] = d["detection_id"].map(owner).astype("Int64")
    placed = np.isfinite(d["x"].to_numpy(float)) & np.isfinite(d["y"].to_numpy(float))
    pts = shapely.points(d["x"].to_numpy(float), d["y"].to_numpy(float))
    d["geometry"] = np.where(placed, pts, None)
    return d


def _individuals(ind: pd.DataFrame) -> pd.DataFrame:
    if not len(ind):
        return pd.DataFrame(columns=["individual_id", "geometry"])
    cols = ["individual_id", "method", "label", "n_detections", "t_first", "t_last", "x", "y", "z"]
    i = ind[cols + [c for c in INDIVIDUAL_SIZE_COLUMNS if c in ind]].copy()
    i["detection_ids"] = [json.dumps(np.asarray(v).ravel().tolist()) for v in ind["detection_ids"]]
    i["geometry"] = list(shapely.points(i["x"].to_numpy(float), i["y"].to_numpy(float)))
    return i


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

        with reading(rasters[0], "the survey's mosaic or DEM (GeoTIFF)"):
            outline = valid_area(rasters[0]).simplify(0.05)
    elif len(foot):
        outline = unary_union(shapely.box(foot["xmin"], foot["ymin"], foot["xmax"], foot["ymax"]))
    elif len(quadrats):
        outline = unary_union(list(quadrats["geometry"]))
    dem = base / str(section["dem"]) if section.get("dem") else None
    if dem is not None and dem.is_file():
        import rasterio

        with reading(dem, "the survey's DEM (GeoTIFF)"), rasterio.open(dem) as ds:
            z = -np.ma.compressed(ds.read(1, masked=True)).astype(float)
        z = z[np.isfinite(z)]
        if len(z):
            depth = (float(z.min()), float(z.max()))
    return outline, depth
