import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rasterio
from rasterio.transform import from_origin
from shapely.geometry import box
from typer.testing import CliRunner

from reefcensus.analyse.quadrats import (
    anova_site_year,
    compare_counts,
    count_in_quadrats,
    grid_quadrats,
    mean_se,
    presence_vs_random,
    random_quadrats,
    valid_area,
)
from reefcensus.cli import app

runner = CliRunner()


def holed_raster(path):
    data = np.full((1, 100, 100), 50, dtype="uint8")
    data[0, 40:60, 40:60] = 0  # a 2 m x 2 m hole of nodata
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=100,
        height=100,
        count=1,
        dtype="uint8",
        crs="EPSG:32755",
        transform=from_origin(0, 10, 0.1, 0.1),
        nodata=0,
    ) as ds:
        ds.write(data)
    return path


def test_valid_area_and_grid_quadrats(tmp_path):
    valid = valid_area(holed_raster(tmp_path / "m.tif"))
    assert valid.area == pytest.approx(100 - 4)
    kept, rejected = grid_quadrats(valid.bounds, 2.0, valid)
    assert len(kept) + len(rejected) == 25
    assert len(rejected) == 1 and rejected.reason[0] == "not wholly inside the valid area"


def test_random_quadrats_lie_inside_and_do_not_overlap(tmp_path):
    valid = valid_area(holed_raster(tmp_path / "m.tif"))
    q, redrawn = random_quadrats(valid, 6, 1.0, 3.0, rng=np.random.default_rng(1))
    assert len(q) == 6 and redrawn >= 0
    assert all(valid.contains(g) for g in q.geometry)
    assert all(not a.intersects(b) for i, a in enumerate(q.geometry) for b in q.geometry[i + 1 :])
    again, _ = random_quadrats(valid, 6, 1.0, 3.0, rng=np.random.default_rng(1))
    assert [g.wkt for g in again.geometry] == [g.wkt for g in q.geometry]  # seeded
    with pytest.raises(ValueError, match="too small"):
        random_quadrats(valid, 1, 50.0, 50.0, max_tries=20)


def test_counts_and_densities():
    q = pd.DataFrame(
        {
            "quadrat_id": ["a", "b"],
            "geometry": [box(0, 0, 2, 2), box(2, 0, 4, 2)],
            "area_m2": [4.0, 4.0],
        }
    )
    pts = pd.DataFrame({"x": [0.5, 1.5, 3.0, 9.0], "y": [0.5, 1.0, 1.0, 9.0]})
    out = count_in_quadrats(q, pts)
    assert out["count"].tolist() == [2, 1] and out["density_per_m2"].tolist() == [0.5, 0.25]


def test_statistics_match_hand_computation():
    df = pd.DataFrame(
        {
            "site": ["A"] * 4 + ["B"] * 4,
            "year": [1, 1, 2, 2] * 2,
            "density_per_m2": [1.0, 3.0, 2.0, 4.0, 5.0, 7.0, 6.0, 10.0],
        }
    )
    s = mean_se(df, "density_per_m2", ["site", "year"])
    row = s[(s.site == "B") & (s.year == 2)].iloc[0]
    assert row["mean"] == 8.0 and row["se"] == pytest.approx(np.std([6, 10], ddof=1) / np.sqrt(2))
    aov = anova_site_year(df)
    assert aov.loc["C(site)", "df"] == 1 and aov.loc["Residual", "df"] == 4
    # site effect: means 2.5 vs 7 -> SS = 8 * (2.25^2) = 40.5
    assert aov.loc["C(site)", "sum_sq"] == pytest.approx(40.5)
    c = compare_counts([3, 5, 2, 7], [2, 5, 1, 6])
    assert c["mean_error"] == 0.75 and c["n"] == 4 and 0 < c["p"] < 1


def test_presence_vs_random_finds_the_preference(tmp_path):
    noise = np.random.default_rng(5).normal(0, 0.05, (1, 100, 100))
    rug = (np.ones((1, 100, 100)) + noise).astype("float32")
    rug[0, :, 50:] += 1.0  # the east half is rugose
    path = tmp_path / "rug.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=100,
        height=100,
        count=1,
        dtype="float32",
        crs="EPSG:32755",
        transform=from_origin(0, 10, 0.1, 0.1),
    ) as ds:
        ds.write(rug)
        ds.set_band_description(1, "rugosity 1 m quadrats")
    rng = np.random.default_rng(0)
    pres = np.column_stack([rng.uniform(5.1, 9.9, 40), rng.uniform(0.1, 9.9, 40)])
    t = presence_vs_random(str(path), pres, min_distance_m=0.2, rng=rng)
    row = t.iloc[0]
    assert row["covariate"] == "rugosity 1 m quadrats"
    assert row["mean_presence"] == pytest.approx(2.0, abs=0.05)
    assert row["mean_random"] < 1.8 and row["p"] < 0.01


def test_cli_quadrats_density_stats(world, tmp_path):
    folder = Path(world["outputs"]["survey"]).parent
    r = runner.invoke(
        app,
        [
            "quadrats",
            str(folder / "mosaic.tif"),
            "--grid",
            "1.0",
            "-o",
            str(tmp_path / "q.gpkg"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["quadrats"] > 4
    tracks = pd.read_csv(folder / "truth" / "tracks.csv")
    tracks[tracks.label == "urchin"].to_csv(tmp_path / "u.csv", index=False)
    r = runner.invoke(
        app,
        [
            "density",
            str(tmp_path / "q.gpkg"),
            str(tmp_path / "u.csv"),
            "-o",
            str(tmp_path / "d.csv"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    d = pd.read_csv(tmp_path / "d.csv")
    assert (d["density_per_m2"] == d["count"] / d["area_m2"]).all()
    d["site"] = np.where(np.arange(len(d)) % 2, "north", "south")
    d["year"] = np.where(np.arange(len(d)) % 3, 2024, 2025)
    d["manual"] = d["count"] + (np.arange(len(d)) % 2)
    d.to_csv(tmp_path / "d2.csv", index=False)
    r = runner.invoke(
        app,
        [
            "stats",
            str(tmp_path / "d2.csv"),
            "--site",
            "site",
            "--year",
            "year",
            "--automated",
            "count",
            "--manual",
            "manual",
            "-o",
            str(tmp_path / "st"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["automated_vs_manual"]["mean_error"] < 0
    assert (tmp_path / "st" / "trend.png").read_bytes()[:4] == b"\x89PNG"
    r = runner.invoke(app, ["quadrats", str(folder / "mosaic.tif"), "-o", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--grid" in r.stderr
