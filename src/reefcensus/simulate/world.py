"""Rendered survey world: a procedural reef, its fauna and habitat, and an AUV survey of it
rendered by ray casting, written in the formats the readers accept, with the truth.

Pipeline (all deterministic for a seed):
1. terrain: multi-octave noise + boulders + ledges (plateaus whose rock shelf overhangs the
   seafloor), kelp patches with a slight relief of their own;
2. texture at mosaic resolution: sand, rock, encrusting colour variation, kelp; urchins are
   painted in (they do not move);
3. fauna: urchins and lobsters placed with a density that rises with rugosity, a share of the
   lobsters under the ledges; lobsters walk a Gaussian random walk during the survey;
4. survey: lawnmower at a set altitude, 1 image/s; navigation as oplab CSV (vehicle angles)
   and ACFR ``stereo_pose_est.data`` (the camera's XYZ Euler angles), optional noise;
5. rendering: every pixel's ray (through the distorted camera model) is cast onto the mesh;
   colour from the texture, lobsters at the image time, water attenuation and a light cone;
6. orthomosaic: each cell takes the frame whose centre is nearest (the moment the vehicle
   was overhead), so moving lobsters are ghosted or duplicated at seams, urchins appear once;
7. truth: COCO boxes per image, every individual's track, the kelp mask, counts per quadrat.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
import rasterio
from rasterio.transform import from_origin
from scipy.ndimage import gaussian_filter, map_coordinates
from scipy.spatial import cKDTree

from reefcensus.crs import WGS84, grid_bearing_of_north, local_crs, parse_crs, transformer
from reefcensus.formats.mesh import grid_faces, write_mesh_ply
from reefcensus.localise.attitude import camera_poses
from reefcensus.localise.camera import pixel_to_ray, project
from reefcensus.localise.raycast import make_raycaster
from reefcensus.progress import progress
from reefcensus.types import Camera


@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    """Parameters of a rendered survey (metres, seconds, pixels)."""

    size_m: float = 30.0
    dem_resolution_m: float = 0.05
    mosaic_resolution_m: float = 0.005
    relief_m: float = 1.0
    n_boulders_per_100m2: float = 6.0
    n_ledges_per_100m2: float = 1.0
    kelp_cover: float = 0.25
    urchin_density_per_m2: float = 0.4
    lobster_density_per_m2: float = 0.03
    lobster_hide_fraction: float = 0.2
    lobster_sigma2_m2_per_s: float = 0.0094
    altitude_m: float = 2.0
    line_spacing_m: float = 1.0
    speed_m_per_s: float = 0.5
    image_interval_s: float = 1.0
    image_width: int = 1360
    image_height: int = 1024
    focal_px: float = 1700.0
    distortion: tuple[float, float, float, float, float] = (-0.08, 0.02, 0.0005, -0.0003, 0.0)
    nav_noise_m: float = 0.0
    #: distance between the two cameras of a stereo rig (m, along image x); None: mono
    stereo_baseline_m: float | None = None
    quadrat_m: float = 5.0
    crs: str = "EPSG:32755"
    origin_latitude: float = -14.6880
    origin_longitude: float = 145.4480
    start_time_s: float = 1_700_000_000.0


PRESETS: dict[str, WorldConfig] = {
    "full": WorldConfig(),
    # renders in well under 2 minutes on 2 cores: a 10 m plot, 340 x 272 px frames
    "demo": WorldConfig(
        size_m=10.0,
        mosaic_resolution_m=0.01,
        image_width=340,
        image_height=272,
        focal_px=425.0,
        lobster_density_per_m2=0.08,
        quadrat_m=2.5,
        n_ledges_per_100m2=3.0,
    ),
    # for tests: a 4 m plot, a handful of small frames
    "tiny": WorldConfig(
        size_m=4.0,
        dem_resolution_m=0.05,
        mosaic_resolution_m=0.02,
        image_width=160,
        image_height=128,
        focal_px=200.0,
        urchin_density_per_m2=1.0,
        lobster_density_per_m2=0.4,
        n_ledges_per_100m2=12.0,
        quadrat_m=2.0,
        line_spacing_m=1.2,
        speed_m_per_s=0.6,
    ),
}

URCHIN, LOBSTER = "urchin", "lobster"
WATER = np.array([15.0, 55.0, 70.0])  # backscatter colour
ATTENUATION = np.array([0.10, 0.035, 0.045])  # per metre, R G B (red goes first)


# --------------------------------------------------------------------------- terrain
def _noise(shape, scale_cells: float, rng) -> np.ndarray:
    n = gaussian_filter(rng.normal(size=shape), sigma=max(scale_cells, 0.5), mode="wrap")
    n = n - n.mean()
    return n / (n.std() + 1e-12)


@dataclass
class Terrain:
    x: np.ndarray  # cell-centre coordinates (local, m) along columns
    y: np.ndarray  # along rows (row 0 = north)
    ground: np.ndarray  # seafloor height (m), no overhangs
    kelp: np.ndarray  # bool, kelp cover on the DEM grid
    slabs: list[tuple[float, float, float, float, float]]  # overhangs: x0, y0, x1, y1, z


def make_terrain(cfg: WorldConfig, rng: np.random.Generator) -> Terrain:
    res = cfg.dem_resolution_m
    n = round(cfg.size_m / res)
    x = (np.arange(n) + 0.5) * res
    y = cfg.size_m - (np.arange(n) + 0.5) * res
    gx, gy = np.meshgrid(x, y)
    z = np.sum(
        [
            a * _noise((n, n), s / res, rng)
            for a, s in ((1.0, 4.0), (0.5, 2.0), (0.25, 1.0), (0.12, 0.5))
        ],
        axis=0,
    )
    z = z / (z.max() - z.min()) * cfg.relief_m * 0.6 - 12.0  # seafloor about 12 m deep
    area = cfg.size_m**2 / 100.0
    for _ in range(rng.poisson(cfg.n_boulders_per_100m2 * area)):
        cx, cy = rng.uniform(0, cfg.size_m, 2)
        r, h = rng.uniform(0.3, 1.0), rng.uniform(0.15, 0.45) * cfg.relief_m
        z = z + h * np.exp(-((gx - cx) ** 2 + (gy - cy) ** 2) / (2 * r * r))
    slabs = []
    for _ in range(max(1, rng.poisson(cfg.n_ledges_per_100m2 * area))):
        w, d = rng.uniform(0.8, 2.0), rng.uniform(0.6, 1.5)
        x0, y0 = rng.uniform(0.5, cfg.size_m - w - 0.5), rng.uniform(0.8, cfg.size_m - d - 0.5)
        h = rng.uniform(0.25, 0.45) * cfg.relief_m
        # a plateau with a steep southern face ...
        edge = 1 / (1 + np.exp(-(gy - y0) / 0.03)) * (gx > x0) * (gx < x0 + w) * (gy < y0 + d)
        z = z + h * edge
        top = float(np.percentile(z[(gx > x0) & (gx < x0 + w) & (gy > y0) & (gy < y0 + d)], 90))
        # ... and its rock shelf overhanging the seafloor south of the face by 0.3 m
        slabs.append((x0, y0 - 0.3, x0 + w, y0 + 0.05, top + 0.02))
    kelp_field = gaussian_filter(rng.normal(size=(n, n)), sigma=0.8 / res, mode="wrap")
    kelp = kelp_field > np.quantile(kelp_field, 1 - cfg.kelp_cover)
    # kelp's own relief: a few centimetres of canopy, rough
    z = z + kelp * (0.05 + 0.015 * np.clip(_noise((n, n), 0.1 / res, rng), -2, 2))
    return Terrain(x, y, z, kelp, slabs)


def terrain_height(t: Terrain, res: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear seafloor height at local (x, y)."""
    col = np.asarray(x) / res - 0.5
    row = (t.y[0] + 0.5 * res - np.asarray(y)) / res - 0.5
    return map_coordinates(t.ground, [row, col], order=1, mode="nearest")


def terrain_mesh(t: Terrain, res: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Local-coordinate vertices and faces: the height field, then two faces per slab (top and
    underside).  Returns ``(vertices, faces, n_ground_faces)``."""
    n = len(t.x)
    gx, gy = np.meshgrid(t.x, t.y)
    v = np.column_stack([gx.ravel(), gy.ravel(), t.ground.ravel()])
    # the grid's rows run north to south: reversed winding keeps the normals up
    faces = [grid_faces(n, n)[:, ::-1]]
    n_ground = 2 * (n - 1) ** 2
    verts = [v]
    base = len(v)
    for x0, y0, x1, y1, z in t.slabs:
        quad = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
        verts.append(quad)
        faces.append(np.array([[base, base + 1, base + 2], [base, base + 2, base + 3]]))
        base += 4
    return np.concatenate(verts), np.concatenate(faces), n_ground


def rugosity(ground: np.ndarray, res: float, window_m: float = 1.0) -> np.ndarray:
    """Surface-area rugosity of the height field, smoothed over ``window_m``."""
    gy, gx = np.gradient(ground, res)
    local = np.sqrt(1 + gx**2 + gy**2)
    return gaussian_filter(local, sigma=window_m / res / 2)


# --------------------------------------------------------------------------- texture
def make_texture(cfg: WorldConfig, t: Terrain, rng: np.random.Generator) -> np.ndarray:
    """RGB float texture (rows north to south) at mosaic resolution, before fauna."""
    res, scale = cfg.mosaic_resolution_m, cfg.dem_resolution_m / cfg.mosaic_resolution_m
    m = round(cfg.size_m / res)
    rows = (np.arange(m) + 0.5) / scale - 0.5
    rr, cc = np.meshgrid(rows, rows, indexing="ij")
    z = map_coordinates(t.ground, [rr, cc], order=1, mode="nearest")
    kelp = map_coordinates(t.kelp.astype(float), [rr, cc], order=1, mode="nearest") > 0.5
    gy, gx = np.gradient(z, res)
    slope = np.hypot(gx, gy)
    rockiness = np.clip(
        gaussian_filter(slope, 3) * 2.5 + 0.35 * _noise((m, m), 0.3 / res, rng), 0, 1
    )
    sand = np.array([196.0, 182.0, 148.0])
    rock = np.array([112.0, 102.0, 92.0])
    tex = sand * (1 - rockiness[..., None]) + rock * rockiness[..., None]
    encrust = np.clip(_noise((m, m), 0.15 / res, rng) - 1.0, 0, 1)[..., None] * rockiness[..., None]
    tex = tex * (1 - 0.6 * encrust) + np.array([170.0, 90.0, 140.0]) * 0.6 * encrust
    grain = 1 + 0.06 * rng.normal(size=(m, m))
    strands = 0.75 + 0.25 * np.sin(_noise((m, m), 0.02 / res, rng) * 6)
    kelp_rgb = np.array([92.0, 88.0, 34.0])[None, None, :] * strands[..., None]
    tex = np.where(kelp[..., None], kelp_rgb, tex) * grain[..., None]
    shade = np.clip(0.85 + 0.6 * (gx - gy) / np.sqrt(1 + gx**2 + gy**2), 0.4, 1.2)
    return tex * shade[..., None]


def paint_urchins(tex: np.ndarray, urchins: pd.DataFrame, res: float, size_m: float) -> None:
    """Dark spined discs, in place (the urchins do not move)."""
    m = tex.shape[0]
    for u in urchins.itertuples(index=False):
        r = u.size_m / 2
        c0, c1 = int((u.x - r) / res), int(np.ceil((u.x + r) / res))
        r0, r1 = int((size_m - u.y - r) / res), int(np.ceil((size_m - u.y + r) / res))
        c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, m), min(r1, m)
        if c0 >= c1 or r0 >= r1:
            continue
        cx = (np.arange(c0, c1) + 0.5) * res - u.x
        cy = size_m - (np.arange(r0, r1) + 0.5) * res - u.y
        dx, dy = np.meshgrid(cx, cy)
        d = np.hypot(dx, dy) / r
        spines = 0.5 + 0.5 * np.cos(np.arctan2(dy, dx) * 18)
        body = d < 0.55
        spine = (d < 1.0) & (spines > 0.6)
        patch = tex[r0:r1, c0:c1]
        patch[body] = [28, 18, 34]
        patch[spine & ~body] = patch[spine & ~body] * 0.25 + np.array([40, 25, 45]) * 0.75


# --------------------------------------------------------------------------- fauna
def placement_weight(t: Terrain, res: float) -> np.ndarray:
    """Relative density of fauna on the DEM grid (mean 1): rises with rugosity, never zero."""
    rug = rugosity(t.ground, res)
    weight = (rug - rug.min()) / (np.ptp(rug) + 1e-12) + 0.15  # sand has a few
    return weight / weight.mean()


def place_fauna(
    cfg: WorldConfig, t: Terrain, rng: np.random.Generator, times: np.ndarray
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Urchins (static) and lobster tracks, with density rising with rugosity."""
    res = cfg.dem_resolution_m
    weight = placement_weight(t, res)
    area = cfg.size_m**2

    def draw(density: float) -> np.ndarray:
        n = rng.poisson(density * area)
        p = weight.ravel() / weight.sum()
        cells = rng.choice(p.size, size=n, p=p)
        r, c = np.unravel_index(cells, weight.shape)
        return np.column_stack(
            [(c + rng.uniform(size=n)) * res, cfg.size_m - (r + rng.uniform(size=n)) * res]
        )

    u = draw(cfg.urchin_density_per_m2)
    urchins = pd.DataFrame(
        {
            "individual_id": np.arange(len(u)),
            "label": URCHIN,
            "x": u[:, 0],
            "y": u[:, 1],
            "size_m": rng.uniform(0.15, 0.30, len(u)),
            "heading": 0.0,
        }
    )
    start = draw(cfg.lobster_density_per_m2)
    n_hide = round(cfg.lobster_hide_fraction * len(start))
    for k in range(min(n_hide, len(start))):
        x0, y0, x1, y1, _ = t.slabs[k % len(t.slabs)]
        start[k] = [rng.uniform(x0 + 0.2, x1 - 0.2), rng.uniform(y0 + 0.05, y1 - 0.1)]
    from reefcensus.simulate.pointprocess import random_walk

    walk = random_walk(
        start, times, cfg.lobster_sigma2_m2_per_s, rng, region=(cfg.size_m, cfg.size_m)
    )
    ids = len(urchins) + np.arange(len(start))
    lobsters = pd.DataFrame(
        {
            "individual_id": np.repeat(ids, len(times)),
            "label": LOBSTER,
            "timestamp": np.tile(times, len(start)),
            "x": walk[:, :, 0].T.ravel(),
            "y": walk[:, :, 1].T.ravel(),
            "size_m": np.repeat(rng.uniform(0.2, 0.4, len(start)), len(times)),
            "heading": np.repeat(rng.uniform(0, 2 * np.pi, len(start)), len(times)),
        }
    )
    return urchins, lobsters


def lobster_colour(
    px: np.ndarray, py: np.ndarray, lobsters: pd.DataFrame
) -> tuple[np.ndarray, np.ndarray]:
    """Which points fall on a lobster (body, head or antennae) and their colour."""
    hit = np.zeros(len(px), dtype=bool)
    rgb = np.zeros((len(px), 3))
    if not len(px):
        return hit, rgb
    # the points' bounding box: a lobster clearly outside it (by more than any rounding of
    # the test below) touches none of them, so its arithmetic over every point is skipped
    x_lo, x_hi, y_lo, y_hi = px.min(), px.max(), py.min(), py.max()
    for lob in lobsters.itertuples(index=False):
        L = lob.size_m
        reach = 1.2 * L + 1e-6
        if lob.x - reach > x_hi or lob.x + reach < x_lo:
            continue
        if lob.y - reach > y_hi or lob.y + reach < y_lo:
            continue
        near = (np.abs(px - lob.x) < 1.2 * L) & (np.abs(py - lob.y) < 1.2 * L)
        if not near.any():
            continue
        idx = np.flatnonzero(near)
        c, s = np.cos(lob.heading), np.sin(lob.heading)
        dx, dy = px[idx] - lob.x, py[idx] - lob.y
        a = dx * s + dy * c  # along the body (heading clockwise from north)
        b = dx * c - dy * s  # across
        body = (a / (L / 2)) ** 2 + (b / (L / 6)) ** 2 <= 1
        head = body & (a > 0.25 * L)
        ant = (
            (a > 0.4 * L)
            & (a < 1.1 * L)
            & (np.abs(np.abs(b) - 0.08 * (a - 0.4 * L) - 0.02 * L) < 0.006 + 0.004 * L)
        )
        on = body | ant
        hit[idx[on]] = True
        colour = np.where(head[on, None], [120, 40, 30], [178, 70, 45])
        antenna_only = (ant & ~body)[on, None]
        rgb[idx[on]] = np.where(antenna_only, [150, 80, 60], colour)
    return hit, rgb


# --------------------------------------------------------------------------- survey
def survey_path(cfg: WorldConfig, t: Terrain, rng: np.random.Generator) -> pd.DataFrame:
    """Lawnmower at ``altitude_m`` above the smoothed terrain; local coordinates."""
    margin = 0.5
    lines = np.arange(margin, cfg.size_m - margin + 1e-9, cfg.line_spacing_m)
    along = np.arange(margin, cfg.size_m - margin + 1e-9, cfg.speed_m_per_s * cfg.image_interval_s)
    xs, ys, hs = [], [], []
    for i, ly in enumerate(lines):
        leg = along if i % 2 == 0 else along[::-1]
        xs.append(leg)
        ys.append(np.full(len(leg), ly))
        hs.append(np.full(len(leg), np.pi / 2 if i % 2 == 0 else 3 * np.pi / 2))
    x, y, heading = np.concatenate(xs), np.concatenate(ys), np.concatenate(hs)
    smooth = Terrain(
        t.x, t.y, gaussian_filter(t.ground, 1.0 / cfg.dem_resolution_m), t.kelp, t.slabs
    )
    z = terrain_height(smooth, cfg.dem_resolution_m, x, y) + cfg.altitude_m
    n = len(x)
    return pd.DataFrame(
        {
            "image_id": [f"img_{i:05d}" for i in range(n)],
            "path": [f"images/img_{i:05d}.png" for i in range(n)],
            "timestamp": cfg.start_time_s + np.arange(n) * cfg.image_interval_s,
            "camera_id": "down",
            "x": x,
            "y": y,
            "z": z,
            "roll": rng.normal(0, np.deg2rad(1.0), n),
            "pitch": rng.normal(0, np.deg2rad(1.0), n),
            "heading": np.mod(heading + rng.normal(0, np.deg2rad(2.0), n), 2 * np.pi),
            "altitude": z - terrain_height(t, cfg.dem_resolution_m, x, y),
        }
    )


def make_camera(cfg: WorldConfig) -> Camera:
    K = np.array(
        [
            [cfg.focal_px, 0.0, (cfg.image_width - 1) / 2],
            [0.0, cfg.focal_px, (cfg.image_height - 1) / 2],
            [0.0, 0.0, 1.0],
        ]
    )
    return Camera(
        camera_id="down",
        width=cfg.image_width,
        height=cfg.image_height,
        K=K,
        distortion=np.array(cfg.distortion, dtype=float),
    )


# --------------------------------------------------------------------------- writing
def _sample_texture(
    tex: np.ndarray, res: float, size_m: float, x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    col = x / res - 0.5
    row = (size_m - y) / res - 0.5
    return bilinear_nearest(tex, row, col)


def bilinear_nearest(grid: np.ndarray, row: np.ndarray, col: np.ndarray) -> np.ndarray:
    """``map_coordinates(grid[..., k], [row, col], order=1, mode="nearest")`` for every
    channel ``k`` of a float (h, w, c) grid at once, (n, c), bit for bit: scipy's weights
    (``1 - frac`` and one minus that, from the coordinate as given), its taps clamped to
    the grid, and its sum in its order, ``t += (value * w_row) * w_col``."""
    h, w = grid.shape[:2]
    r0, c0 = np.floor(row), np.floor(col)
    wr0 = 1.0 - (row - r0)
    wc0 = 1.0 - (col - c0)
    wr1, wc1 = (1.0 - wr0)[:, None], (1.0 - wc0)[:, None]
    wr0, wc0 = wr0[:, None], wc0[:, None]
    i, j = r0.astype(np.intp), c0.astype(np.intp)
    i0, i1 = np.clip(i, 0, h - 1), np.clip(i + 1, 0, h - 1)
    j0, j1 = np.clip(j, 0, w - 1), np.clip(j + 1, 0, w - 1)
    t = (grid[i0, j0] * wr0) * wc0
    t += (grid[i0, j1] * wr0) * wc1
    t += (grid[i1, j0] * wr1) * wc0
    t += (grid[i1, j1] * wr1) * wc1
    return t


def _write_geotiff(path: Path, data: np.ndarray, transform, crs, nodata=None) -> None:
    data = data if data.ndim == 3 else data[None]
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=data.shape[2],
        height=data.shape[1],
        count=data.shape[0],
        dtype=data.dtype,
        crs=crs.to_wkt(),
        transform=transform,
        nodata=nodata,
        compress="deflate",
        tiled=True,
        blockxsize=256,
        blockysize=256,
    ) as ds:
        ds.write(data)


def _outputs(out: Path) -> dict[str, str]:
    return {
        "survey": str(out / "survey.toml"),
        "mosaic": str(out / "mosaic.tif"),
        "dem": str(out / "dem.tif"),
        "mesh": str(out / "mesh.ply"),
        "images": str(out / "images"),
        "truth": str(out / "truth"),
    }


def rendered_world(out_dir: str | Path, preset: str, cfg: WorldConfig, seed: int) -> dict | None:
    """The summary of the survey already rendered in ``out_dir`` with this very preset, seed
    and settings (its ``simulation.json``, written last, says so, and its files are there),
    or None."""
    out = Path(out_dir)
    try:
        meta = json.loads((out / "simulation.json").read_text())
    except (OSError, ValueError):
        return None
    same = (
        meta.get("preset") == preset
        and meta.get("seed") == seed
        and meta.get("config") == json.loads(json.dumps(asdict(cfg)))
        and "summary" in meta
    )
    if not same or not all(Path(p).exists() for p in _outputs(out).values()):
        return None
    return {**meta["summary"], "outputs": _outputs(out), "reused": True}


def simulate_world(
    out_dir: str | Path,
    preset: str | WorldConfig = "demo",
    *,
    seed: int = 0,
    show_progress: bool = True,
    reuse: bool = False,
    **overrides,
) -> dict:
    """Write a rendered survey into ``out_dir``; returns a summary with the output paths.

    With ``reuse``, a survey already rendered there with the same preset, seed and settings
    is kept as it is (same seed, same bytes: rendering again would only change the files'
    times, and with them the fingerprints a resumed ``reefcensus run`` compares); the summary
    then has ``reused = True``."""
    cfg = PRESETS[preset] if isinstance(preset, str) else preset
    if overrides:
        cfg = replace(cfg, **overrides)
    out = Path(out_dir)
    name = preset if isinstance(preset, str) else "custom"
    if reuse and (done := rendered_world(out, name, cfg, seed)) is not None:
        return done
    # written last: while it is missing, the folder does not hold a finished survey
    (out / "simulation.json").unlink(missing_ok=True)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    crs = parse_crs(cfg.crs)
    ox, oy = transformer(WGS84, crs).transform(cfg.origin_longitude, cfg.origin_latitude)
    x0, y0 = float(np.floor(ox)), float(np.floor(oy))  # the plot's south-west corner in W

    terrain = make_terrain(cfg, rng)
    path = survey_path(cfg, terrain, rng)
    times = path["timestamp"].to_numpy()
    urchins, lobsters = place_fauna(cfg, terrain, rng, times)
    texture = make_texture(cfg, terrain, rng)
    paint_urchins(texture, urchins, cfg.mosaic_resolution_m, cfg.size_m)

    res = cfg.dem_resolution_m
    verts, faces, n_ground = terrain_mesh(terrain, res)
    world_verts = verts + np.array([x0, y0, 0.0])
    write_mesh_ply(out / "mesh.ply", world_verts, faces)
    dem = terrain.ground.copy()
    gx, gy = np.meshgrid(terrain.x, terrain.y)
    for sx0, sy0, sx1, sy1, sz in terrain.slabs:  # the DEM sees the shelf from above
        under = (gx >= sx0) & (gx <= sx1) & (gy >= sy0) & (gy <= sy1)
        dem[under] = np.maximum(dem[under], sz)
    _write_geotiff(
        out / "dem.tif", dem.astype("float32"), from_origin(x0, y0 + cfg.size_m, res, res), crs
    )
    intensity = (placement_weight(terrain, res) * cfg.urchin_density_per_m2).astype("float32")
    _write_geotiff(
        out / "truth" / "urchin_intensity.tif",
        intensity,
        from_origin(x0, y0 + cfg.size_m, res, res),
        crs,
    )

    camera = make_camera(cfg)
    images = path.copy()
    images["x"] += x0
    images["y"] += y0
    cameras = {"down": camera}
    frames = images
    if cfg.stereo_baseline_m:
        right = camera.with_extrinsic(
            camera.R_body_from_camera, camera.R_body_from_camera @ [cfg.stereo_baseline_m, 0, 0]
        )
        cameras["right"] = Camera(
            camera_id="right",
            width=right.width,
            height=right.height,
            K=right.K,
            distortion=right.distortion,
            R_body_from_camera=right.R_body_from_camera,
            t_body_from_camera=right.t_body_from_camera,
        )
        right_rows = images.assign(
            camera_id="right",
            image_id=images["image_id"] + "_R",
            path=images["path"].str.replace(".png", "_R.png", regex=False),
        )
        frames = pd.concat([images, right_rows], ignore_index=True)
    R, centres = camera_poses(frames, cameras)
    import trimesh

    caster = make_raycaster(trimesh.Trimesh(world_verts, faces, process=False))

    def shade(points: np.ndarray, tri: np.ndarray, at_time: float) -> np.ndarray:
        lx, ly = points[:, 0] - x0, points[:, 1] - y0
        rgb = _sample_texture(texture, cfg.mosaic_resolution_m, cfg.size_m, lx, ly)
        on_slab = tri >= n_ground
        rgb[on_slab] = [105, 98, 90]
        now = lobsters[lobsters["timestamp"] == at_time]
        on, colour = lobster_colour(lx, ly, now)
        on &= ~on_slab
        rgb[on] = colour[on]
        return rgb

    # rendering
    uu, vv = np.meshgrid(
        np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float)
    )
    pix = np.column_stack([uu.ravel(), vv.ravel()])
    rays_by_camera = {cid: pixel_to_ray(cam, pix) for cid, cam in cameras.items()}
    cos3_by_camera = {cid: rays[:, 2:3] ** 3 for cid, rays in rays_by_camera.items()}
    frame_times = frames["timestamp"].to_numpy()
    frame_cameras = frames["camera_id"].tolist()
    frame_paths = frames["path"].tolist()
    import cv2

    def render(k: int) -> None:
        rays_c = rays_by_camera[frame_cameras[k]]
        d = rays_c @ R[k].T
        hits = caster.first_hit(np.repeat(centres[k][None], len(d), 0), d)
        rgb = np.zeros((len(d), 3))
        h = hits.hit
        rgb[h] = shade(hits.point[h], hits.triangle_id[h], frame_times[k])
        rng_m = np.where(h, hits.t, 20.0)[:, None]
        light = np.clip(
            cos3_by_camera[frame_cameras[k]] * (cfg.altitude_m / rng_m) ** 2 * 1.15, 0, 1.3
        )
        trans = np.exp(-ATTENUATION * 2 * rng_m)  # down to the seafloor and back
        img = rgb * trans * light + WATER * (1 - np.exp(-0.08 * rng_m))
        img = np.clip(img, 0, 255).astype(np.uint8).reshape(camera.height, camera.width, 3)
        cv2.imwrite(str(out / frame_paths[k]), img[..., ::-1])

    # frames are independent: one per core (Embree, numpy, scipy and OpenCV release the
    # GIL), each written by its own thread; the pixels do not depend on the order
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max(1, min(2, os.cpu_count() or 1))) as pool:
        frames_done = pool.map(render, range(len(frames)))
        for _ in progress(
            frames_done, description="rendering frames", total=len(frames), enabled=show_progress
        ):
            pass

    # orthomosaic: nearest frame centre, rendered without the water column
    mres = cfg.mosaic_resolution_m
    m = round(cfg.size_m / mres)
    cx = (np.arange(m) + 0.5) * mres
    cgx, cgy = np.meshgrid(cx, cfg.size_m - cx)
    cells = np.column_stack([cgx.ravel(), cgy.ravel()])
    tree = cKDTree(path[["x", "y"]].to_numpy())
    dist, nearest = tree.query(cells)
    half = 0.5 * cfg.altitude_m * min(camera.width, camera.height) / camera.fx
    covered = dist <= half * np.sqrt(2)
    mosaic = np.zeros((len(cells), 3))
    top_z = map_coordinates(
        dem,
        [(cfg.size_m - cells[:, 1]) / res - 0.5, cells[:, 0] / res - 0.5],
        order=1,
        mode="nearest",
    )
    slab_cells = top_z > terrain_height(terrain, res, cells[:, 0], cells[:, 1]) + 0.01
    for k in np.unique(nearest[covered]):
        sel = np.flatnonzero(covered & (nearest == k))
        pts = np.column_stack([cells[sel] + [x0, y0], top_z[sel]])
        tri = np.where(slab_cells[sel], n_ground, 0)
        mosaic[sel] = shade(pts, tri, times[k])
    mosaic_img = np.clip(mosaic, 1, 255).astype(np.uint8)
    mosaic_img[~covered] = 0
    mosaic_img = np.moveaxis(mosaic_img.reshape(m, m, 3), -1, 0)
    mt = from_origin(x0, y0 + cfg.size_m, mres, mres)
    _write_geotiff(out / "mosaic.tif", mosaic_img, mt, crs, nodata=0)
    kelp_m = map_coordinates(
        terrain.kelp.astype(float),
        [(cfg.size_m - cgy) / res - 0.5, cgx / res - 0.5],
        order=0,
        mode="nearest",
    ).astype("uint8")
    _write_geotiff(out / "truth" / "kelp_mask.tif", kelp_m, mt, crs)

    # truth: tracks, COCO boxes of visible individuals, counts per quadrat
    ground_z = lambda x, y: terrain_height(terrain, res, x - x0, y - y0)  # noqa: E731
    urchins_w = urchins.assign(x=urchins.x + x0, y=urchins.y + y0)
    urchins_w["z"] = ground_z(urchins_w.x.to_numpy(), urchins_w.y.to_numpy())
    lob_w = lobsters.assign(x=lobsters.x + x0, y=lobsters.y + y0)
    lob_w["z"] = ground_z(lob_w.x.to_numpy(), lob_w.y.to_numpy())
    tracks = pd.concat([urchins_w.assign(timestamp=np.nan), lob_w], ignore_index=True)[
        ["individual_id", "label", "timestamp", "x", "y", "z", "size_m", "heading"]
    ]
    tracks.to_csv(out / "truth" / "tracks.csv", index=False, float_format="%.6f")
    # urchins in mosaic pixels (reefcensus convention), for one-click style training data;
    # only those a person could click: imaged by the mosaic and not under a ledge's shelf
    uc = urchins.x.to_numpy() / mres - 0.5
    ur = (cfg.size_m - urchins.y.to_numpy()) / mres - 0.5
    ic = np.clip(np.round(uc).astype(int), 0, m - 1)
    ir = np.clip(np.round(ur).astype(int), 0, m - 1)
    seen = covered.reshape(m, m)[ir, ic] & ~slab_cells.reshape(m, m)[ir, ic]
    pd.DataFrame(
        {
            "image_id": "mosaic",
            "u": uc[seen],
            "v": ur[seen],
            "label": URCHIN,
            "individual_id": urchins.individual_id.to_numpy()[seen],
            "size_px": urchins.size_m.to_numpy()[seen] / mres,
        }
    ).to_csv(out / "truth" / "mosaic_points.csv", index=False, float_format="%.3f")
    coco = _truth_boxes(frames, cameras, R, centres, urchins_w, lob_w, caster)
    (out / "truth" / "boxes_coco.json").write_text(json.dumps(coco, indent=1))
    q = cfg.quadrat_m
    nq = int(np.ceil(cfg.size_m / q))
    qrows = []
    lob0 = lob_w[lob_w["timestamp"] == times[0]]
    for i in range(nq):
        for j in range(nq):
            qx0, qy0 = x0 + i * q, y0 + j * q

            def inside(df: pd.DataFrame, qx0=qx0, qy0=qy0) -> int:
                return int(
                    ((df.x >= qx0) & (df.x < qx0 + q) & (df.y >= qy0) & (df.y < qy0 + q)).sum()
                )

            qrows.append(
                {
                    "quadrat_id": f"q{i}_{j}",
                    "xmin": qx0,
                    "ymin": qy0,
                    "xmax": qx0 + q,
                    "ymax": qy0 + q,
                    "urchins": inside(urchins_w),
                    "lobsters_at_start": inside(lob0),
                }
            )
    pd.DataFrame(qrows).to_csv(out / "truth" / "quadrat_counts.csv", index=False)
    pd.DataFrame(
        [(x0 + a, y0 + b, x0 + c, y0 + d, z) for a, b, c, d, z in terrain.slabs],
        columns=["xmin", "ymin", "xmax", "ymax", "z"],
    ).to_csv(out / "truth" / "ledges.csv", index=False, float_format="%.6f")
    truth_poses = frames.copy()
    truth_poses.to_csv(out / "truth" / "poses.csv", index=False, float_format="%.6f")

    nav = images.copy()
    if cfg.nav_noise_m > 0:
        nav[["x", "y"]] += rng.normal(0, cfg.nav_noise_m, (len(nav), 2))
    _write_navigation(out, cfg, nav, crs, camera, stereo=bool(cfg.stereo_baseline_m))
    _write_calibration(out / "camera.yaml", camera)
    camera_toml = 'id = "down"\ncalibration = "camera.yaml"\n'
    images_toml = 'directory = "."\n'
    if cfg.stereo_baseline_m:
        _write_stereo_calib(out / "stereo.calib", camera, cfg.stereo_baseline_m)
        frames[["path", "timestamp", "camera_id"]].to_csv(
            out / "images.csv", index=False, float_format="%.3f"
        )
        camera_toml = (
            'id = "down"\ncalibration = "stereo.calib"\nname = "LEFT"\n\n'
            '[[cameras]]\nid = "right"\ncalibration = "stereo.calib"\n'
            'name = "RIGHT"\n'
        )
        images_toml = 'list = "images.csv"\ndirectory = "."\n'

    toml = out / "survey.toml"
    toml.write_text(
        f'''# reefcensus simulated survey (preset {preset if isinstance(preset, str) else "custom"},
# seed {seed}); truth in truth/
[survey]
name = "simulated reef ({preset if isinstance(preset, str) else "custom"}, seed {seed})"
crs = "{cfg.crs}"
origin_latitude = {cfg.origin_latitude}
origin_longitude = {cfg.origin_longitude}
mesh = "mesh.ply"
mosaic = "mosaic.tif"
dem = "dem.tif"

[navigation]
path = "navigation.csv"
format = "oplab"

[[cameras]]
{camera_toml}
[images]
{images_toml}''',
        encoding="utf-8",
    )
    summary = {
        "images": len(frames),
        "individuals": int(tracks["individual_id"].nunique()),
        "urchins": len(urchins),
        "lobsters": int(lobsters["individual_id"].nunique()),
        "detections": len(coco["annotations"]),
        "triangles": len(faces),
    }
    (out / "simulation.json").write_text(
        json.dumps(
            {"preset": name, "seed": seed, "config": asdict(cfg), "summary": summary},
            indent=2,
            sort_keys=True,
        )
    )
    return {**summary, "outputs": _outputs(out)}


def _truth_boxes(images, cameras, R, centres, urchins, lobsters, caster) -> dict:
    """COCO boxes of every individual whose centre is visible (in the image, unoccluded)."""
    cats = {URCHIN: 1, LOBSTER: 2}
    coco = {
        "images": [],
        "annotations": [],
        "categories": [{"id": v, "name": k} for k, v in cats.items()],
    }
    ring = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    for k, im in enumerate(images.itertuples(index=False)):
        camera = cameras[im.camera_id]
        coco["images"].append(
            {"id": k + 1, "file_name": im.path, "width": camera.width, "height": camera.height}
        )
        now = pd.concat([urchins, lobsters[lobsters["timestamp"] == im.timestamp]])
        if now.empty:
            continue
        centre = now[["x", "y", "z"]].to_numpy()
        uv, _, inside = project(camera, R[k], centres[k], centre)
        sel = np.flatnonzero(inside)
        if sel.size == 0:
            continue
        dirs = centre[sel] - centres[k]
        hits = caster.first_hit(np.repeat(centres[k][None], len(sel), 0), dirs)
        visible = hits.hit & (hits.t >= np.linalg.norm(dirs, axis=1) - 0.03)
        for j in sel[visible]:
            ind = now.iloc[j]
            half = ind.size_m / 2
            if ind.label == LOBSTER:
                a = np.array([np.sin(ind.heading), np.cos(ind.heading)])
                b = np.array([np.cos(ind.heading), -np.sin(ind.heading)])
                outline = np.array([half * np.cos(t) * a + half / 3 * np.sin(t) * b for t in ring])
            else:
                outline = np.column_stack([half * np.cos(ring), half * np.sin(ring)])
            pts = np.column_stack([outline + np.array([ind.x, ind.y]), np.full(len(ring), ind.z)])
            puv, _, _ = project(camera, R[k], centres[k], pts)
            x0, y0 = np.clip(puv.min(axis=0), -0.5, [camera.width - 0.5, camera.height - 0.5])
            x1, y1 = np.clip(puv.max(axis=0), -0.5, [camera.width - 0.5, camera.height - 0.5])
            coco["annotations"].append(
                {
                    "id": len(coco["annotations"]) + 1,
                    "image_id": k + 1,
                    "category_id": cats[ind.label],
                    "individual_id": int(ind.individual_id),
                    "bbox": [
                        round(float(x0) + 0.5, 3),
                        round(float(y0) + 0.5, 3),
                        round(float(x1 - x0), 3),
                        round(float(y1 - y0), 3),
                    ],
                    "centre_uv": [round(float(uv[j, 0]), 4), round(float(uv[j, 1]), 4)],
                    "area": round(float((x1 - x0) * (y1 - y0)), 3),
                    "iscrowd": 0,
                }
            )
    return coco


def _write_navigation(
    out: Path, cfg: WorldConfig, nav: pd.DataFrame, crs, camera: Camera, *, stereo: bool = False
) -> None:
    """oplab CSV (vehicle angles, true north) and ACFR stereo_pose_est.data (camera angles)."""
    from scipy.spatial.transform import Rotation

    from reefcensus.frames import rotation_ned_from_body

    lon, lat = transformer(crs, WGS84).transform(nav.x.to_numpy(), nav.y.to_numpy())
    frame = local_crs(cfg.origin_latitude, cfg.origin_longitude)
    east, north = transformer(WGS84, frame).transform(lon, lat)
    true_heading = np.mod(nav.heading.to_numpy() - grid_bearing_of_north(lon, lat, crs), 2 * np.pi)
    depth = -nav.z.to_numpy()
    with open(out / "navigation.csv", "w", encoding="utf-8") as fh:
        fh.write(
            "relative_path,northing [m],easting [m],depth [m],roll [deg],pitch [deg],"
            "heading [deg],altitude [m],timestamp [s],latitude [deg],longitude [deg]\n"
        )
        for i, r in enumerate(nav.itertuples(index=False)):
            fh.write(
                f"{r.path},{north[i]:.5f},{east[i]:.5f},{depth[i]:.5f},"
                f"{np.rad2deg(r.roll):.6f},{np.rad2deg(r.pitch):.6f},"
                f"{np.rad2deg(true_heading[i]):.6f},{r.altitude:.5f},{r.timestamp:.3f},"
                f"{lat[i]:.10f},{lon[i]:.10f}\n"
            )
    # ACFR: the camera's orientation from NED as XYZ Euler angles about the fixed axes
    r_ned_c = (
        rotation_ned_from_body(nav.roll, nav.pitch, true_heading).as_matrix()
        @ camera.R_body_from_camera
    )
    xyz = Rotation.from_matrix(r_ned_c).as_euler("xyz")
    with open(out / "stereo_pose_est.data", "w", encoding="utf-8") as fh:
        fh.write(
            "% reefcensus simulated survey: camera pose estimates\n"
            "% pose id, time, lat, lon, X north, Y east, Z depth, roll, pitch, yaw "
            "(camera XYZ from NED), left image, right image, altitude, radius, crossover\n"
            f"ORIGIN_LATITUDE {cfg.origin_latitude:.10f}\n"
            f"ORIGIN_LONGITUDE {cfg.origin_longitude:.10f}\n"
        )
        for i, r in enumerate(nav.itertuples(index=False)):
            fh.write(
                f"{i} {r.timestamp:.3f} {lat[i]:.10f} {lon[i]:.10f} {north[i]:.5f} "
                f"{east[i]:.5f} {depth[i]:.5f} {xyz[i, 0]:.8f} {xyz[i, 1]:.8f} "
                f"{xyz[i, 2]:.8f} {Path(r.path).name} "
                f"{Path(r.path).name.replace('.png', '_R.png') if stereo else Path(r.path).name} "
                f"{r.altitude:.5f} 1.5 0\n"
            )


def _write_calibration(path: Path, camera: Camera) -> None:
    k = camera.K
    d = camera.distortion
    path.write_text(
        f"%YAML:1.0\n---\nimage_width: {camera.width}\nimage_height: {camera.height}\n"
        "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
        f"   data: [ {float(k[0, 0])!r}, 0., {float(k[0, 2])!r}, 0., {float(k[1, 1])!r}, "
        f"{float(k[1, 2])!r}, 0., 0., 1. ]\n"
        "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
        f"   data: [ {', '.join(repr(float(v)) for v in d)} ]\n",
        encoding="utf-8",
    )


def _write_stereo_calib(path: Path, camera: Camera, baseline_m: float) -> None:
    """ACFR ``stereo.calib``: both cameras with the same intrinsics; the right one
    ``baseline_m`` along the left camera's x axis (``X_left = R X_right + t``)."""
    k = camera.K
    blocks = []
    for name, t in (("LEFT", 0.0), ("RIGHT", baseline_m)):
        blocks.append(
            "\n".join(
                [
                    name,
                    f"{camera.width} {camera.height}",
                    *(" ".join(repr(float(v)) for v in row) for row in k),
                    " ".join(repr(float(v)) for v in camera.distortion[:4]),
                    "1 0 0",
                    "0 1 0",
                    "0 0 1",
                    f"{t!r} 0 0",
                ]
            )
        )
    path.write_text(
        "% reefcensus simulated stereo rig\n" + "\n".join(blocks) + "\n", encoding="utf-8"
    )
