import numpy as np
import pytest
import rasterio
import trimesh
from rasterio.transform import from_origin

from reefcensus.formats.geotiff import (
    open_raster,
    pixel_centre_to_world,
    raster_summary,
    valid_mask,
)
from reefcensus.formats.mesh import mesh_summary, read_mesh, write_mesh_ply


def test_real_coral_mesh(real_data):
    mesh = read_mesh(real_data / "mcap_coral_colony.ply")
    s = mesh_summary(real_data / "mcap_coral_colony.ply", mesh)
    assert (s["vertices"], s["triangles"]) == (5568, 10939)
    assert s["surface_area_m2"] == pytest.approx(0.26981, abs=5e-6)


def test_real_reef_dem(real_data):
    s = raster_summary(real_data / "horseshoe_dem.tif", show_progress=False)
    assert (s["width"], s["height"], s["bands"]) == (800, 800, 1)
    assert s["resolution_m"] == pytest.approx([0.01, 0.01])
    assert s["nodata_fraction"] == 0.0
    assert s["value_range"] == pytest.approx([-3.9536, -2.5844], abs=1e-4)
    assert s["bounds"]["left"] == pytest.approx(-471.8104232)
    assert s["bounds"]["top"] == pytest.approx(1271.62545928)
    with open_raster(real_data / "horseshoe_dem.tif") as ds:
        assert ds.crs.is_projected


def test_double_precision_ply_keeps_utm_millimetres(tmp_path):
    box = trimesh.creation.box()
    offset = np.array([332891.123456, 8375608.654321, -10.0])
    write_mesh_ply(tmp_path / "m.ply", box.vertices + offset, box.faces)
    mesh = read_mesh(tmp_path / "m.ply")
    np.testing.assert_allclose(mesh.vertices, box.vertices + offset, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(mesh.faces, box.faces)
    assert mesh_summary(tmp_path / "m.ply", mesh)["coordinate_precision_m"] < 1e-8


def test_float32_ply_precision_is_reported(tmp_path):
    box = trimesh.creation.box()
    box.vertices += [332891.0, 8375608.0, -10.0]
    box.export(tmp_path / "f32.ply")  # trimesh writes float32 vertices
    s = mesh_summary(tmp_path / "f32.ply")
    assert s["coordinate_precision_m"] == pytest.approx(0.5)  # float32 spacing just under 2**23


def test_pixel_centres_are_half_a_pixel_in(tmp_path):
    t = from_origin(100.0, 200.0, 0.5, 0.25)
    x, y = pixel_centre_to_world(t, np.array([0, 3]), np.array([0, 2]))
    np.testing.assert_allclose(x, [100.25, 101.75])
    np.testing.assert_allclose(y, [199.875, 199.375])


def test_nodata_honoured(tmp_path):
    p = tmp_path / "d.tif"
    data = np.ones((10, 20), dtype="float32")
    data[:2, :5] = -9999
    with rasterio.open(
        p,
        "w",
        driver="GTiff",
        width=20,
        height=10,
        count=1,
        dtype="float32",
        crs="EPSG:32755",
        transform=from_origin(0, 10, 1, 1),
        nodata=-9999,
    ) as ds:
        ds.write(data, 1)
    s = raster_summary(p, show_progress=False)
    assert s["nodata_fraction"] == pytest.approx(10 / 200)
    assert s["value_range"] == [1.0, 1.0]
    with open_raster(p) as ds:
        assert valid_mask(ds).sum() == 190
