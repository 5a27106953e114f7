import json

import numpy as np
import pytest
import rasterio
import trimesh
from typer.testing import CliRunner

from reefcensus.analyse.complexity import (
    bin_mesh,
    complexity_rasters,
    dem_window_metrics,
    fractal_dimension_area,
    fractal_dimension_hvar,
    hvar_rugosity,
    jenness_rugosity,
    mesh_window_metrics,
)
from reefcensus.cli import app


def grid_mesh(n=21, size=2.0, height=lambda x, y: 0 * x):
    g = np.linspace(0, size, n)
    x, y = np.meshgrid(g, g)
    v = np.column_stack([x.ravel(), y.ravel(), height(x, y).ravel()])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
    )
    return v, np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def test_flat_plane():
    v, f = grid_mesh()
    m = mesh_window_metrics(v, f, (0.3, 0.2, 1.7, 1.9))
    assert m["rugosity"] == pytest.approx(1.0) and m["height_range"] == 0.0
    assert m["slope_deg"] == pytest.approx(0.0, abs=1e-9)


def test_45_degree_plane_clipped_exactly():
    v, f = grid_mesh(height=lambda x, y: x)
    m = mesh_window_metrics(v, f, (0.33, 0.21, 1.57, 1.9))  # cuts through triangles
    assert m["rugosity"] == pytest.approx(np.sqrt(2), rel=1e-12)
    assert m["slope_deg"] == pytest.approx(45.0)
    assert m["rugosity_best_fit_plane"] == pytest.approx(1.0)
    assert m["height_range"] == pytest.approx(1.57 - 0.33)


def test_pyramid_of_known_area():
    # square base 2 x 2, apex 1 m up: four faces of area sqrt(2) each
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0], [1, 1, 1]], dtype=float)
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    m = mesh_window_metrics(v, f, (0, 0, 2, 2))
    assert m["surface_area_m2"] == pytest.approx(4 * np.sqrt(2))
    assert m["rugosity"] == pytest.approx(np.sqrt(2))
    assert m["height_range"] == pytest.approx(1.0)


def test_real_coral_colony(real_data):
    mesh = trimesh.load(real_data / "mcap_coral_colony.ply", process=False)
    m = mesh_window_metrics(mesh.vertices, mesh.faces)
    assert m["surface_area_m2"] == pytest.approx(0.26981, abs=5e-6)
    lo, hi = mesh.bounds
    assert m["rugosity"] == pytest.approx(0.26981 / ((hi[0] - lo[0]) * (hi[1] - lo[1])), rel=1e-4)


def test_dem_methods_on_a_plane():
    slope = 0.75
    dem = np.tile(np.arange(64) * 0.05 * slope, (64, 1))
    assert np.nanmean(jenness_rugosity(dem, 0.05)) == pytest.approx(np.sqrt(1 + slope**2))
    assert hvar_rugosity(dem, 0.05, 1.0) == pytest.approx(np.sqrt(slope**2 / 2 + 1))
    assert fractal_dimension_hvar(dem, 0.05) == pytest.approx(2.0)
    assert fractal_dimension_area(dem, 0.05) == pytest.approx(2.0)


def test_rougher_surfaces_have_higher_dimension():
    rng = np.random.default_rng(0)
    white = rng.normal(0, 0.05, (128, 128))  # rough at every scale: D near 3
    smooth = np.add.outer(np.sin(np.arange(128) / 20), np.cos(np.arange(128) / 25))
    assert fractal_dimension_hvar(white, 0.01) > 2.6
    assert fractal_dimension_hvar(smooth, 0.01) < 2.2


def test_real_reef_dem(real_data):
    with rasterio.open(real_data / "horseshoe_dem.tif") as ds:
        z = ds.read(1).astype(float)
        r = ds.res[0]
    m = dem_window_metrics(z, r, method="area")
    assert m["height_range"] == pytest.approx(-2.5844 - -3.9536, abs=1e-4)
    assert 1.2 < m["rugosity"] < 3.0 and 2.0 < m["fractal_dimension"] < 3.0
    h = dem_window_metrics(z, r, method="hvar", L0_m=0.5)
    assert 1.0 < h["rugosity"] < m["rugosity"] and 2.0 < h["fractal_dimension"] < 3.0


def test_rasters_by_summed_area_tables_match_clipping():
    v, f = grid_mesh(n=81, size=4.0, height=lambda x, y: 0.5 * x + 0.2 * np.sin(3 * y))
    bins = bin_mesh(v, f, (0, 0, 4, 4), 0.1)
    sizes = [0.6, 1.0]
    rug = complexity_rasters(bins, 0.1, sizes, "rugosity")
    assert rug.shape == (2, 40, 40)
    # a quadrat centred on cell (row 20, col 20) of the 1.0 m band: x 1.5..2.5, y 1.5..2.5
    exact = mesh_window_metrics(v, f, (1.5, 1.5, 2.5, 2.5))["rugosity"]
    assert rug[1, 20, 20] == pytest.approx(exact, rel=0.01)
    assert np.isnan(rug[1, 0, 0])  # the quadrat would leave the grid
    hr = complexity_rasters(bins, 0.1, [1.0], "height_range")
    assert 0.4 < np.nanmedian(hr) < 0.9
    with pytest.raises(ValueError, match="unknown metric"):
        complexity_rasters(bins, 0.1, [1.0], "volume")


def test_cli_complexity(real_data, tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["complexity", str(real_data / "horseshoe_dem.tif"), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    for key in ("rugosity", "height_range", "height_std", "slope_deg", "fractal_dimension"):
        assert np.isfinite(out[key])
    r = runner.invoke(app, ["complexity", str(real_data / "mcap_coral_colony.ply"), "--json"])
    assert json.loads(r.stdout)["surface_area_m2"] == pytest.approx(0.26981, abs=5e-6)
    tif = tmp_path / "rug.tif"
    r = runner.invoke(
        app,
        [
            "complexity-raster",
            str(real_data / "horseshoe_dem.tif"),
            "-o",
            str(tif),
            "--sizes",
            "0.6,1.0",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    with rasterio.open(tif) as ds:
        assert ds.count == 2 and ds.descriptions == (
            "rugosity 0.6 m quadrats",
            "rugosity 1 m quadrats",
        )
        assert ds.crs is not None
    bad = runner.invoke(
        app, ["complexity", str(real_data / "horseshoe_dem.tif"), "--window", "1,2,3"]
    )
    assert bad.exit_code == 2 and "XMIN,YMIN,XMAX,YMAX" in bad.stderr
