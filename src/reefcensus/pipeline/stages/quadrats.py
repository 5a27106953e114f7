"""Stage ``quadrats``: a grid of quadrats over the valid area of the mosaic (or DEM) and the
density of individuals of each label in each.  Outputs ``quadrats.gpkg`` (layer
``quadrats``, the grid, and layer ``densities``, the same polygons with each label's count
and density as columns ``<label>_count`` and ``<label>_per_m2``, for a map in QGIS without a
join) and ``densities.csv`` (one row per quadrat and label)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pandas as pd

from reefcensus.pipeline.stage import Context, Methods, Stage
from reefcensus.report.writers import write_geopackage_layers

if TYPE_CHECKING:
    from reefcensus.pipeline.report.context import ReportContext


def run(ctx: Context) -> dict:
    import geopandas as gpd

    from reefcensus.analyse.quadrats import count_in_quadrats, grid_quadrats, valid_area

    survey = ctx.survey
    raster = survey.mosaic_path or survey.dem_path
    if raster is None or ctx.config.quadrats.grid_m is None:
        return {"skipped": "no mosaic/DEM or no grid"}
    individuals = pd.read_parquet(ctx.out / "individuals.parquet")
    valid = valid_area(raster)
    grid_m = ctx.config.quadrats.grid_m
    q, rejected = grid_quadrats(valid.bounds, grid_m, valid)
    if len(q) == 0:
        return {"skipped": f"no whole {grid_m:g} m quadrat fits inside the valid area"}
    layer = gpd.GeoDataFrame(q, geometry="geometry", crs=survey.crs)
    tables = []
    # every label counted, those with no individual too (nothing found is a density of 0)
    counted = ctx.record["stages"].get("aggregate", {}).get("by_label", {})
    for label in sorted({*individuals["label"].astype(str).unique(), *counted}):
        t = count_in_quadrats(q, individuals[individuals["label"] == label])
        tables.append(t.assign(label=label))
    if not tables:  # no label at all: the table's header, no rows
        empty = individuals.iloc[:0]
        tables = [count_in_quadrats(q, empty).iloc[:0].assign(label=pd.Series(dtype=str))]
    dens = pd.concat(tables, ignore_index=True)
    layers = {"quadrats": layer, "densities": density_layer(layer, dens)}
    write_geopackage_layers(ctx.out / "quadrats.gpkg", layers, survey.crs)
    ctx.write_csv(dens, ctx.out / "densities.csv")
    return {
        "grid_m": ctx.config.quadrats.grid_m,
        "valid_area_m2": float(valid.area),
        "valid_area_from": str(raster),
        "quadrats": len(q),
        "rejected_quadrats": len(rejected),
        "density_mean": dens.groupby("label")["density_per_m2"].mean().to_dict()
        if len(dens)
        else {},
    }


def density_layer(quadrats, densities: pd.DataFrame):
    """The quadrat polygons with, per label, ``<label>_count`` and ``<label>_per_m2``
    (labels in sorted order; a quadrat without a row of a label: 0)."""
    layer = quadrats[["quadrat_id", "geometry"]].copy()
    for label, g in densities.groupby("label", sort=True):
        values = g.set_index("quadrat_id")
        for column, suffix in (("count", "count"), ("density_per_m2", "per_m2")):
            v = layer["quadrat_id"].map(values[column])
            layer[f"{label}_{suffix}"] = v.fillna(0).astype(values[column].dtype)
    return layer


def methods(ctx: ReportContext) -> list[tuple[str, str]]:
    grid_m, st = ctx.config.quadrats.grid_m, ctx.record("quadrats")
    if grid_m is None:
        return []
    return [
        (
            "quadrats",
            f"{grid_m:g} m squares on a regular grid, kept when wholly inside the valid area "
            f"({st.get('quadrats', 0)} kept, {st.get('rejected_quadrats', 0)} left out)",
        )
    ]


STAGE = Stage(
    name="quadrats",
    run=run,
    config=lambda cfg: cfg.quadrats.model_dump(mode="json"),
    upstream=("aggregate",),
    outputs={
        "quadrats.gpkg": "the quadrat grid over the valid area (layer quadrats) and the same "
        "polygons with each label's count and density per m² (layer densities: "
        "<label>_count, <label>_per_m2) (QGIS)",
        "densities.csv": "count and density of each label in each quadrat",
    },
    methods=Methods("Analysis", methods),
)
