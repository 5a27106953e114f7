"""The small embedded demo survey: a bumpy reef patch with a DEM, a photomosaic, a mesh, a
lawnmower AUV navigation (oplab CSV) and a calibrated downward camera, written in the same
formats a real survey uses.  Deterministic for a given seed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import from_origin

from reefcensus.survey.crs import WGS84, grid_bearing_of_north, local_crs, parse_crs, transformer
from reefcensus.survey.mesh import write_mesh_ply

DEMO_CRS = "EPSG:32755"  # UTM 55S (Lizard Island, Great Barrier Reef)
DEMO_ORIGIN = (-14.6880, 145.4480)  # latitude, longitude of the navigation origin


def _seafloor(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Depth-below-datum elevation (m, negative) of a gently sloping reef with boulders."""
    z = -12.0 + 0.04 * x + 0.02 * y
    for cx, cy, r, h in zip(
        rng.uniform(0, 20, 25),
        rng.uniform(0, 20, 25),
        rng.uniform(0.4, 1.5, 25),
        rng.uniform(0.2, 0.9, 25),
        strict=True,
    ):
        z = z + h * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * r**2))
    return z


def write_demo_survey(out_dir: str | Path, *, seed: int = 0, size_m: float = 20.0) -> Path:
    """Write the demo survey into ``out_dir``; returns the path of its ``survey.toml``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    crs = parse_crs(DEMO_CRS)
    lat0, lon0 = DEMO_ORIGIN
    x0, y0 = transformer(WGS84, crs).transform(lon0, lat0)
    x0, y0 = float(np.floor(x0)), float(np.floor(y0))  # plot's south-west corner

    # DEM: 0.05 m cells; a nodata hole in one corner like an unmapped patch
    res = 0.05
    n = int(size_m / res)
    cols = (np.arange(n) + 0.5) * res
    gx, gy = np.meshgrid(cols, size_m - cols)
    state = rng.bit_generator.state
    dem = _seafloor(gx, gy, rng).astype("float32")
    dem[: n // 10, : n // 10] = -9999.0
    profile = dict(
        driver="GTiff",
        width=n,
        height=n,
        count=1,
        dtype="float32",
        crs=crs.to_wkt(),
        transform=from_origin(x0, y0 + size_m, res, res),
        nodata=-9999.0,
        compress="deflate",
        tiled=True,
        blockxsize=256,
        blockysize=256,
    )
    with rasterio.open(out / "dem.tif", "w", **profile) as ds:
        ds.write(dem, 1)
        ds.set_band_description(1, "elevation (m, up)")

    # Mosaic: 0.025 m RGB, shaded relief in reef colours, nodata 0 where the DEM has none
    mres = res / 2
    m = 2 * n
    mcols = (np.arange(m) + 0.5) * mres
    mx, my = np.meshgrid(mcols, size_m - mcols)
    rng.bit_generator.state = state
    z = _seafloor(mx, my, rng)
    gy_, gx_ = np.gradient(z, mres)
    shade = np.clip(0.6 + 0.4 * (gx_ - gy_) / np.hypot(gx_ - gy_, 1), 0, 1)
    texture = rng.normal(0, 0.05, z.shape)
    rgb = (
        np.stack(
            [
                (90 + 100 * shade + 200 * texture),
                (110 + 90 * shade + 200 * texture),
                (80 + 60 * shade),
            ]
        )
        .clip(1, 255)
        .astype("uint8")
    )
    rgb[:, : m // 10, : m // 10] = 0
    mprofile = dict(
        profile,
        width=m,
        height=m,
        count=3,
        dtype="uint8",
        nodata=0,
        transform=from_origin(x0, y0 + size_m, mres, mres),
        photometric="RGB",
    )
    with rasterio.open(out / "mosaic.tif", "w", **mprofile) as ds:
        ds.write(rgb)

    # Mesh of the seafloor (0.2 m grid) in world coordinates, double precision
    k = int(size_m / 0.2) + 1
    vx, vy = np.meshgrid(np.linspace(0, size_m, k), np.linspace(0, size_m, k))
    rng.bit_generator.state = state
    vz = _seafloor(vx, vy, rng)
    vertices = np.column_stack([vx.ravel() + x0, vy.ravel() + y0, vz.ravel()])
    idx = np.arange(k * k).reshape(k, k)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
    )
    faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    write_mesh_ply(out / "mesh.ply", vertices, faces)

    # Navigation: lawnmower at 2 m altitude, 0.5 m/s, one image per second, oplab CSV
    lines_y = np.arange(2.0, size_m - 1.0, 1.5)
    xs, ys, hs = [], [], []
    for i, ly in enumerate(lines_y):
        track = np.arange(1.0, size_m - 1.0, 0.5)
        if i % 2:
            track = track[::-1]
        xs.append(track)
        ys.append(np.full_like(track, ly))
        hs.append(np.full_like(track, np.pi / 2 if i % 2 == 0 else 3 * np.pi / 2))
    ex, ny, heading = np.concatenate(xs), np.concatenate(ys), np.concatenate(hs)
    rng.bit_generator.state = state
    seabed = _seafloor(ex, ny, rng)
    rng = np.random.default_rng(seed + 1)
    roll = rng.normal(0, np.deg2rad(1.0), ex.size)
    pitch = rng.normal(0, np.deg2rad(1.0), ex.size)
    altitude = 2.0 + rng.normal(0, 0.02, ex.size)
    depth = -(seabed + altitude)
    frame = local_crs(lat0, lon0)
    lon, lat = transformer(crs, WGS84).transform(ex + x0, ny + y0)
    east, north = transformer(WGS84, frame).transform(lon, lat)
    # the file holds true headings; the lawnmower legs run along grid east/west
    heading = np.mod(heading - grid_bearing_of_north(lon, lat, crs), 2 * np.pi)
    t0 = 1_700_000_000.0
    with open(out / "navigation.csv", "w", encoding="utf-8") as fh:
        fh.write(
            "relative_path,northing [m],easting [m],depth [m],roll [deg],pitch [deg],"
            "heading [deg],altitude [m],timestamp [s],latitude [deg],longitude [deg]\n"
        )
        for i in range(ex.size):
            fh.write(
                f"images/img_{i:05d}.png,{north[i]:.4f},{east[i]:.4f},{depth[i]:.4f},"
                f"{np.rad2deg(roll[i]):.4f},{np.rad2deg(pitch[i]):.4f},"
                f"{np.rad2deg(heading[i]):.4f},{altitude[i]:.4f},{t0 + i:.3f},"
                f"{lat[i]:.9f},{lon[i]:.9f}\n"
            )

    (out / "camera.yaml").write_text(
        "%YAML:1.0\n---\nimage_width: 640\nimage_height: 512\n"
        "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
        "   data: [ 560.0, 0., 319.5, 0., 560.0, 255.5, 0., 0., 1. ]\n"
        "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
        "   data: [ -0.12, 0.05, 0.0005, -0.0003, 0. ]\n",
        encoding="utf-8",
    )

    toml = out / "survey.toml"
    toml.write_text(
        f'''# reefcensus demo survey (synthetic; written by `reefcensus demo`)
[survey]
name = "demo reef patch"
crs = "{DEMO_CRS}"
origin_latitude = {lat0}
origin_longitude = {lon0}
mesh = "mesh.ply"
mosaic = "mosaic.tif"
dem = "dem.tif"

[navigation]
path = "navigation.csv"
format = "oplab"

[[cameras]]
id = "down"
calibration = "camera.yaml"
translation = [0.5, 0.0, 0.2]   # 0.5 m forward of and 0.2 m below the navigation centre

[images]
missing_pose = "reject"
''',
        encoding="utf-8",
    )
    return toml
