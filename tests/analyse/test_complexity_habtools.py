"""The two conventions of the complexity metrics against numbers known without the package:
hand-computed values on tiny DEMs, habtools' own numbers on the real horseshoe DEM and mcap
mesh, and a second, deliberately plain implementation of habtools' definitions."""

import json
import math

import numpy as np
import pytest
import rasterio
import trimesh
from scipy.ndimage import minimum_filter
from typer.testing import CliRunner

from reefcensus.analyse import habtools as ht
from reefcensus.analyse.complexity import dem_complexity_rasters, dem_window_metrics, mesh_metrics
from reefcensus.cli import app


def metrics(dem, method, L0, convention):
    return dem_window_metrics(
        dem, 1.0, method=method, L0_m=L0, convention=convention, lvec_m=[1.0, 2.0]
    )


# --------------------------------------------------------------------------- by hand
# sp::surfaceArea pads the grid with its own edge rows/columns, so edge cells are half flat
# across the padded side; reefcensus' exact Jenness rugosity leaves edge cells out instead.


def test_plane_of_slope_three_quarters():
    s = 0.75  # z = s x on 5 x 5 cells of 1 m: the plane's true rugosity is sqrt(1 + s^2) = 1.25
    dem = np.tile(np.arange(5) * s, (5, 1))
    # habtools area: 15 inner-column cells of 1.25, 10 edge-column cells of (1 + 1.25) / 2
    assert metrics(dem, "area", 1.0, "habtools")["rugosity"] == pytest.approx(1.2, rel=1e-12)
    assert metrics(dem, "area", 1.0, "exact")["rugosity"] == pytest.approx(1.25, rel=1e-12)
    # hvar, one 5 m tile of range 3 m: habtools divides by L0 = 5, exact by the 4 m spanned
    assert metrics(dem, "hvar", 5.0, "habtools")["rugosity"] == pytest.approx(
        math.sqrt(9 / 50 + 1), rel=1e-12
    )
    assert metrics(dem, "hvar", 5.0, "exact")["rugosity"] == pytest.approx(
        math.sqrt(9 / 32 + 1), rel=1e-12
    )
    for conv in ("habtools", "exact"):
        m = metrics(dem, "area", 1.0, conv)
        assert m["height_range"] == 3.0 and m["convention"] == conv
        assert m["slope_deg"] == pytest.approx(math.degrees(math.atan(s)))


def test_pyramid():
    h = 1.0  # one raised cell in a 3 x 3 grid of 1 m cells
    dem = np.zeros((3, 3))
    dem[1, 1] = h
    # centre sqrt(1 + h^2); corners 6/8 + 2 sqrt(1 + h^2)/8; edge middles 6/8 + 2 sqrt(1+2h^2)/8
    total = math.sqrt(1 + h * h) + 4 * (0.75 + math.sqrt(1 + h * h) / 4)
    total += 4 * (0.75 + math.sqrt(1 + 2 * h * h) / 4)
    assert metrics(dem, "area", 1.0, "habtools")["rugosity"] == pytest.approx(total / 9)
    assert total / 9 == pytest.approx(1.173386, abs=1e-6)
    assert metrics(dem, "area", 1.0, "exact")["rugosity"] == pytest.approx(math.sqrt(2))
    assert metrics(dem, "hvar", 3.0, "habtools")["rugosity"] == pytest.approx(math.sqrt(1 / 18 + 1))
    assert metrics(dem, "hvar", 3.0, "exact")["rugosity"] == pytest.approx(math.sqrt(1 / 8 + 1))


def test_step():
    h = 1.0  # 4 x 4 cells of 1 m, the right half h higher
    dem = np.zeros((4, 4))
    dem[:, 2:] = h
    # outer columns flat (1 each); the two beside the step 1/2 + sqrt(1 + h^2)/2 each
    assert metrics(dem, "area", 1.0, "habtools")["rugosity"] == pytest.approx(
        (3 + math.sqrt(2)) / 4
    )
    assert metrics(dem, "area", 1.0, "exact")["rugosity"] == pytest.approx((1 + math.sqrt(2)) / 2)
    assert metrics(dem, "hvar", 2.0, "habtools")["rugosity"] == 1.0  # both tiles are flat
    assert metrics(dem, "hvar", 2.0, "exact")["rugosity"] == 1.0
    assert metrics(dem, "hvar", 4.0, "habtools")["rugosity"] == pytest.approx(math.sqrt(1 / 32 + 1))
    assert metrics(dem, "hvar", 4.0, "exact")["rugosity"] == pytest.approx(math.sqrt(1 / 18 + 1))


def test_plane_fractal_dimension():
    s, res = 0.75, 0.05  # z = s x on 64 x 64 cells of 5 cm
    dem = np.tile(np.arange(64) * res * s, (64, 1))
    lvec = np.array([0.1, 0.2, 0.4, 0.8])
    D = {
        (conv, fdm): dem_window_metrics(dem, res, convention=conv, fd_method=fdm, lvec_m=lvec)[
            "fractal_dimension"
        ]
        for conv, fdm in [("habtools", f) for f in ("hvar", "sd", "area")]
        + [("exact", f) for f in ("hvar", "area")]
    }
    # exact: ranges over the span of cell centres, block-averaged areas of interior cells
    assert D["exact", "hvar"] == pytest.approx(2.0, abs=1e-12)
    assert D["exact", "area"] == pytest.approx(2.0, abs=1e-12)
    # habtools sd: a tile of k x k cells has sd s res k / sqrt(12) (n - 1 denominator)
    assert D["habtools", "sd"] == pytest.approx(2.0, abs=1e-12)
    # habtools hvar: a tile of side l spans l - res, so D = 3 - slope(log(l - res), log l)
    b = np.polyfit(np.log10(lvec), np.log10(s * (lvec - res)), 1)[0]
    assert D["habtools", "hvar"] == pytest.approx(3 - b, abs=1e-12)
    assert D["habtools", "hvar"] < 1.9
    # habtools area: n = 3.2 / l cells a side, the two edge columns half flat
    n = 64 * res / lvec
    a = ((n - 1) * math.sqrt(1 + s * s) + 1) / n
    b = np.polyfit(np.log10(lvec), np.log10(a), 1)[0]
    assert D["habtools", "area"] == pytest.approx(2 - b, abs=1e-12)


def test_bad_convention_and_method():
    with pytest.raises(ValueError, match="unknown convention"):
        dem_window_metrics(np.zeros((5, 5)), 1.0, convention="R")
    with pytest.raises(ValueError, match="'sd' exists under convention habtools only"):
        dem_window_metrics(np.zeros((5, 5)), 1.0, convention="exact", fd_method="sd")


# --------------------------------------------------------------------------- horseshoe
# habtools 1.1.1's R code run on dem_crop(horseshoe, x0, y0, L = 2): see
# tests/data/habtools_reference.R for how (R, raster, terra, sp from Debian).
# columns: hr, rg area L0 .01 .05 .1, rg hvar L0 .05 .1 .03,
#          fd hvar lvec (.125 .25 .5 1 2), (.05 .1 .25 .5 1), default; fd sd (.05 ... 1);
#          fd area lvec (.01 .02 .05 .1), default
R_HABTOOLS = {
    (-469, 1267): [1.05967593193054, 1.95878597811538, 1.71572461169081, 1.54514534675275,
                   1.54793490379007, 1.58333182708984, 1.46019067579469,
                   2.2155656779849, 2.01824499721538, 2.14552307894534, 2.14071485675632,
                   2.10286662014151, 2.12649035392918],
    (-466, 1265): [1.18804740905762, 2.13856514127175, 1.79237083505809, 1.57074207895556,
                   1.62753132207282, 1.62114842598256, 1.53599534518031,
                   2.2892898830068, 2.08351124548353, 2.20557703099708, 2.14945598961639,
                   2.13442439843045, 2.18063261514992],
    (-467.5, 1269.3): [1.02810049057007, 1.79673801498283, 1.51958338083156, 1.32862036807393,
                       1.42078462339671, 1.40674139530742, 1.35840289276119,
                       2.22979757936221, 2.08884235221033, 2.16285570255787, 2.23143477500244,
                       2.13116432404078, 2.14452121766904],
}  # fmt: skip


@pytest.fixture(scope="module")
def horseshoe(real_data):
    with rasterio.open(real_data / "horseshoe_dem.tif") as ds:
        return ds.read(1).astype(float), ds.res[0], ds.bounds


def dem_crop(horseshoe, x0, y0, L=2.0):
    z, res, b = horseshoe
    return ht.crop(
        z,
        res,
        (x0 - L / 2 - b.left, y0 - L / 2 - b.bottom, x0 + L / 2 - b.left, y0 + L / 2 - b.bottom),
    )


# rg(dem, L0 = 0.03, method = "area") on the same windows: 0.03 / 0.01 is whole, but terra
# computes the ratio of cell sizes from the coordinates as 2.9999999999999862 and averages by 2
R_AREA_003 = {(-469, 1267): 1.79388751888812, (-466, 1265): 1.90817306977367,
              (-467.5, 1269.3): 1.61339161939956}  # fmt: skip


@pytest.mark.parametrize("centre", list(R_AREA_003))
def test_terra_factor_reproduced_from_the_coordinates(horseshoe, centre):
    z, res, b = horseshoe
    x0, y0 = centre
    bounds = (x0 - 1 - b.left, y0 - 1 - b.bottom, x0 + 1 - b.left, y0 + 1 - b.bottom)
    rows, cols = ht.crop_slices(z.shape, res, bounds)
    d = z[rows, cols]
    origin = (b.left + cols.start * res, b.top - rows.start * res)  # the crop's NW corner
    got = ht.rg_area(d, res, 0.03, origin_m=origin)
    assert got == pytest.approx(R_AREA_003[centre], rel=1e-12)
    intended = ht.rg_area(d, res, 0.03)  # 3 x 3 block means, without the coordinates
    assert 1.009 < intended / got < 1.016


@pytest.mark.parametrize("centre", list(R_HABTOOLS))
def test_horseshoe_windows_match_habtools(horseshoe, centre):
    res = horseshoe[1]
    d = dem_crop(horseshoe, *centre)
    assert d.shape == (200, 200)
    lv5 = [0.05, 0.1, 0.25, 0.5, 1]
    got = [ht.hr(d), ht.rg_area(d, res, 0.01), ht.rg_area(d, res, 0.05), ht.rg_area(d, res, 0.1),
           ht.rg_hvar(d, res, 0.05), ht.rg_hvar(d, res, 0.1), ht.rg_hvar(d, res, 0.03),
           ht.fd_hvar(d, res, [0.125, 0.25, 0.5, 1, 2]), ht.fd_hvar(d, res, lv5),
           ht.fd_hvar(d, res), ht.fd_sd(d, res, lv5),
           ht.fd_area(d, res, [0.01, 0.02, 0.05, 0.1]), ht.fd_area(d, res)]  # fmt: skip
    want = R_HABTOOLS[centre]
    assert got[0] == pytest.approx(want[0], rel=1e-14)  # height range (R printed 15 digits)
    np.testing.assert_allclose(got[1:7], want[1:7], rtol=1e-9)  # rugosity
    np.testing.assert_allclose(got[7:], want[7:], atol=1e-9)  # fractal dimension


def test_habtools_published_numbers(horseshoe):
    """Numbers printed in habtools' own documentation (its vignette "Complexity metrics for
    DEMs" on dem1 = dem_crop(horseshoe, -466, 1269, L = 2), and ?rg)."""
    z, res, _ = horseshoe
    d = dem_crop(horseshoe, -466, 1269)
    assert ht.hr(d) == pytest.approx(0.9766939, abs=5e-8)
    assert ht.rg_hvar(d, res, 0.05) == pytest.approx(1.6123, abs=5e-5)
    # the vignette's rg(dem1, "area", L0 = 0.05) = 1.619947 came from GDAL's warper (habtools
    # before 1.1); habtools 1.1.1's R code on our R set-up gives 1.69685704 (and 1.619947 with
    # gdal = TRUE), see tests/data/habtools_reference.R
    assert ht.rg_area(d, res, 0.05) == pytest.approx(1.69685704, abs=5e-9)
    assert ht.rg_area(d, res) == pytest.approx(2.12501, abs=5e-6)
    assert ht.fd_hvar(d, res, [0.25, 0.5, 1, 2]) == pytest.approx(2.387569, abs=5e-7)
    assert ht.fd_hvar(d, res, [0.125, 0.25, 0.5, 1, 2]) == pytest.approx(2.300395, abs=5e-7)
    assert ht.fd_area(d, res, [0.03125, 0.0625, 0.125, 0.25]) == pytest.approx(2.20583, abs=5e-6)
    assert ht.rg_area(z, res, 0.1) == pytest.approx(1.472467, abs=5e-7)  # rg(horseshoe, L0 = 0.1)


def plain_habtools_rg(dem, res, L0, method):
    """habtools' definitions written again with loops, sharing nothing with the package:
    block means (L0 a multiple of res dividing the window), sp's padded Jenness triangles,
    tiles of L0 for hvar."""
    k = round(L0 / res)
    n = dem.shape[0] // k
    if method == "hvar":
        vals = []
        for i in range(n):
            for j in range(n):
                t = dem[i * k : (i + 1) * k, j * k : (j + 1) * k]
                vals.append(math.sqrt((t.max() - t.min()) ** 2 / (2 * L0 * L0) + 1))
        return sum(vals) / len(vals)
    m = [[dem[i * k : (i + 1) * k, j * k : (j + 1) * k].mean() for j in range(n)] for i in range(n)]

    def at(i, j):
        return m[min(max(i, 0), n - 1)][min(max(j, 0), n - 1)]

    def tri(a, b, c):
        s = (a + b + c) / 2
        return math.sqrt(max(s * (s - a) * (s - b) * (s - c), 0.0))

    ring = [(-1, -1), (0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0)]
    total = 0.0
    for i in range(n):
        for j in range(n):
            c = m[i][j]
            for t in range(8):
                (a1, b1), (a2, b2) = ring[t], ring[(t + 1) % 8]
                z2, z3 = at(i + a1, j + b1), at(i + a2, j + b2)
                d2, d3 = L0 * math.hypot(a1, b1), L0 * math.hypot(a2, b2)
                total += tri(
                    0.5 * math.hypot(d2, c - z2),
                    0.5 * math.hypot(d3, c - z3),
                    0.5 * math.hypot(L0, z2 - z3),
                )
    return total / (n * n * L0 * L0)


@pytest.mark.parametrize("centre", list(R_HABTOOLS))
def test_plain_implementation_agrees(horseshoe, centre):
    res = horseshoe[1]
    d = dem_crop(horseshoe, *centre)
    for method in ("area", "hvar"):
        for L0 in (0.05, 0.1):
            want = plain_habtools_rg(d, res, L0, method)
            got = dem_window_metrics(d, res, method=method, L0_m=L0, lvec_m=[0.5, 1])["rugosity"]
            assert got == pytest.approx(want, rel=1e-9)


# --------------------------------------------------------------------------- mcap mesh
def test_mcap_mesh_matches_habtools(real_data):
    mesh = trimesh.load(real_data / "mcap_coral_colony.ply", process=False)
    m = mesh_metrics(mesh.vertices, mesh.faces)
    # ?planar: "L0 is set to mesh resolution (0.00783124724167033)", planar(mcap) 0.08368526
    assert m["resolution_m"] == pytest.approx(0.00783124724167033, rel=1e-7)
    assert m["planar_area_m2"] == pytest.approx(0.08368526, rel=5e-4)  # concaveman port: 0.018 %
    assert m["surface_area_m2"] == pytest.approx(0.2698101, abs=5e-8)
    assert m["rugosity"] == pytest.approx(0.2698101 / 0.08368526, rel=5e-4)
    # fd(mcap, method = "cubes"): D 2.162501 from counts 1995, 596, 149, 32, 8, 1
    D, lvec, n = ht.fd_cubes(mesh.vertices, mesh.faces)
    assert D == m["fractal_dimension"]
    assert n.tolist() == [1, 8, 32, 149, 596, 1995]
    np.testing.assert_allclose(lvec[-1], 0.01214766, rtol=1e-6)
    assert m["fractal_dimension"] == pytest.approx(2.162501, abs=5e-7)
    assert m["height_range"] == pytest.approx(0.2185397, abs=5e-8)  # hr(mcap)
    exact = mesh_metrics(mesh.vertices, mesh.faces, convention="exact")
    assert exact["planar_area_m2"] == pytest.approx(
        np.ptp(mesh.vertices[:, 0]) * np.ptp(mesh.vertices[:, 1])
    )


# --------------------------------------------------------------------------- CLI
def test_cli_reports_convention_and_L0(real_data):
    runner = CliRunner()
    dem = str(real_data / "horseshoe_dem.tif")
    args = ["complexity", dem, "--window=-470,1266,-468,1268", "--lvec", "0.25,0.5,1,2"]
    r = runner.invoke(app, [*args, "--method", "hvar", "--L0", "0.05", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["convention"] == "habtools" and out["L0_m"] == 0.05
    assert out["rugosity"] == pytest.approx(R_HABTOOLS[(-469, 1267)][4], rel=1e-9)
    assert out["lvec_m"] == [0.25, 0.5, 1.0, 2.0]
    r = runner.invoke(app, [*args, "--method", "area", "--L0", "0.05", "--convention", "exact"])
    assert r.exit_code == 0, r.output
    assert r.stdout.splitlines()[0] == "convention: exact, L0: 0.05 m"
    bad = runner.invoke(app, [*args, "--convention", "R"])
    assert bad.exit_code == 2 and "--convention 'R'" in bad.stderr
    bad = runner.invoke(app, [*args, "--lvec", "0.5,x"])
    assert bad.exit_code == 2 and "--lvec" in bad.stderr


# --------------------------------------------------------------------------- rasters
@pytest.mark.parametrize(
    ("metric", "method", "L0", "convention"),
    [
        ("rugosity", "area", 0.05, "habtools"),
        ("rugosity", "area", 0.01, "habtools"),
        ("rugosity", "hvar", 0.05, "habtools"),
        ("rugosity", "area", 0.05, "exact"),
        ("rugosity", "hvar", 0.05, "exact"),
        ("height_range", "area", None, "habtools"),
        ("height_std", "area", None, "habtools"),
    ],
)
def test_raster_cell_is_the_window_metric(horseshoe, metric, method, L0, convention):
    z, res, _ = horseshoe
    z = z[:300, 100:400]  # 3 m x 3 m
    layers, m, L0_used = dem_complexity_rasters(
        z, res, 0.1, [0.5, 1.0], metric, method=method, L0_m=L0, convention=convention
    )
    assert m == 10 and layers.shape == (2, 30, 30)
    for band, k in ((0, 5), (1, 10)):
        for i, j in ((k // 2, k // 2), (13, 17), (29 - (k - 1 - k // 2), 20)):
            r0, c0 = (i - k // 2) * m, (j - k // 2) * m
            window = z[r0 : r0 + k * m, c0 : c0 + k * m]
            want = dem_window_metrics(
                window, res, method=method, L0_m=L0_used, convention=convention, lvec_m=[0.1, 0.2]
            )[metric]
            assert layers[band, i, j] == pytest.approx(want, rel=1e-10), (band, i, j)
        assert np.isnan(layers[band, k // 2 - 1, 10])  # that quadrat would leave the grid
        assert np.isfinite(layers[band, k // 2 :, k // 2 :][: 30 - k + 1, : 30 - k + 1]).all()


def test_raster_rugosity_never_below_one(horseshoe, tmp_path):
    z, res, _ = horseshoe
    rng = np.random.default_rng(3)
    rough = rng.normal(0, 0.02, (200, 200))  # a simulated surface, with a hole of no data
    rough[50:60, 70:90] = np.nan
    for dem in (z, rough):
        for method, conv in (("area", "habtools"), ("hvar", "habtools"), ("area", "exact")):
            layers, _, _ = dem_complexity_rasters(
                dem, res, 0.1, [0.3, 1.0], method=method, L0_m=0.05, convention=conv
            )
            assert np.nanmin(layers) >= 1.0 and np.isfinite(layers).any()
    # the quadrats over the hole are NaN
    layers, _, _ = dem_complexity_rasters(rough, res, 0.1, [0.3], L0_m=0.05)
    assert np.isnan(layers[0, 5, 7]) and np.isfinite(layers[0, 15, 15])
    with pytest.raises(ValueError, match=r"not a whole number of 0\.01 m"):
        dem_complexity_rasters(z, res, 0.105, [0.5])


def test_mesh_rasters_whole_quadrats_only_and_never_below_one(real_data):
    from reefcensus.analyse.complexity import (
        bin_mesh,
        complexity_rasters,
        dem_to_mesh,
        snapped_bounds,
    )

    with rasterio.open(real_data / "horseshoe_dem.tif") as ds:
        z = ds.read(1, window=((0, 250), (0, 250))).astype(float)
        transform = ds.transform
    v, f = dem_to_mesh(z, transform)  # the real reef as a mesh through the cell centres
    rng = np.random.default_rng(5)
    g = np.linspace(0, 2, 81)
    x, y = np.meshgrid(g, g)  # a simulated surface: a flat plane, noise of a few mm
    flat = np.column_stack([x.ravel(), y.ravel(), rng.normal(0, 1e-4, x.size)])
    idx = np.arange(81 * 81).reshape(81, 81)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
    )
    flat_f = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    for verts, faces in ((v, f), (flat, flat_f)):
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        bounds = snapped_bounds((lo[0], lo[1], hi[0], hi[1]), 0.1)
        # the mesh starts half a DEM cell inside the DEM: the grid is widened to multiples of
        # 0.1 m, and its strip past the mesh is not a whole quadrat
        rug = complexity_rasters(bin_mesh(verts, faces, bounds, 0.1), 0.1, [0.3, 0.6])
        assert np.isfinite(rug).any() and np.nanmin(rug) >= 1.0
        # a 0.3 m quadrat holding a cell less than half on the surface (its footprint here is
        # its bounding box) is NaN; the others are there, renormalised to the covered part
        ny, nx = rug.shape[1:]
        cx = np.clip(
            np.minimum(bounds[0] + (np.arange(nx) + 1) * 0.1, hi[0])
            - np.maximum(bounds[0] + np.arange(nx) * 0.1, lo[0]),
            0,
            None,
        )
        cy = np.clip(
            np.minimum(bounds[3] - np.arange(ny) * 0.1, hi[1])
            - np.maximum(bounds[3] - (np.arange(ny) + 1) * 0.1, lo[1]),
            0,
            None,
        )
        good = np.outer(cy, cx) / 0.01 >= 0.5 + 1e-6
        whole = minimum_filter(good.astype(int), size=3, mode="constant", cval=0) == 1
        assert not whole.all() and whole.any()
        assert np.isnan(rug[0][~whole]).all() and np.isfinite(rug[0][whole]).all()
    assert np.nanmax(rug) < 1.001  # the plane reads flat


def test_derived_rasters_share_the_dem_grid_as_cogs(real_data, tmp_path):
    runner = CliRunner()
    out = tmp_path / "rug.tif"
    dem = real_data / "horseshoe_dem.tif"
    r = runner.invoke(
        app,
        [
            "complexity-raster",
            str(dem),
            "-o",
            str(out),
            "--sizes",
            "0.5,1",
            "--L0",
            "0.05",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["convention"] == "habtools" and res["L0_m"] == 0.05
    with rasterio.open(dem) as src, rasterio.open(out) as ds:
        assert (ds.transform.c, ds.transform.f) == (src.transform.c, src.transform.f)
        assert ds.transform.a == pytest.approx(10 * src.transform.a, rel=1e-12)
        assert ds.crs == src.crs and np.isnan(ds.nodata)
        assert ds.profile["tiled"] and ds.profile["blockxsize"] == 512
        assert ds.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
        assert ds.profile["compress"] == "deflate"
        band = ds.read(2)
        # the cell at row 40, column 40 is the 1 m quadrat of DEM rows/cols 350..450
        z = src.read(1).astype(float)
    want = dem_window_metrics(z[350:450, 350:450], 0.01, L0_m=0.05, lvec_m=[0.1, 0.2])
    assert band[40, 40] == pytest.approx(want["rugosity"], rel=1e-6)  # float32 on disk
    assert np.nanmin(band) >= 1.0
    bad = runner.invoke(app, ["complexity-raster", str(dem), "-o", str(out), "--step", "0.015"])
    assert bad.exit_code == 2 and "step 0.015 m is not a whole number of 0.01 m" in bad.stderr
