"""Synthetic worlds for the benchmarks (seeded): meshes, images and detections, walkers,
tiled lobster surveys, mosaics; and :func:`child_peak`, a child process's own peak memory."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

PEAK = """
def peak_mb():  # VmHWM: this process's own high-water mark (ru_maxrss keeps the parent's)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
"""


def child_peak(code: str, *args: str) -> dict:
    """Run ``code`` (which may call ``peak_mb()`` and must print one JSON line last) in a
    fresh Python; its JSON, or ``{"error": ...}``."""
    child = subprocess.run(
        [sys.executable, "-c", PEAK + code, *args], capture_output=True, text=True
    )
    if child.returncode != 0:
        return {"error": child.stderr.strip().splitlines()[-3:], "returncode": child.returncode}
    return json.loads(child.stdout.strip().splitlines()[-1])


def write_mosaic(
    path: str | Path,
    width: int,
    height: int,
    data: tuple[int, int, int, int] | None = None,
) -> None:
    """A textured RGB GeoTIFF (tiled 512 px, deflate, sparse: blocks never written are not
    stored and read as nodata 0), data only in ``(row0, row1, col0, col1)`` when given: a
    100,000 x 100,000 px mosaic is a few MB on disk."""
    import rasterio
    from rasterio.transform import from_origin
    from rasterio.windows import Window

    rng = np.random.default_rng(0)
    block = rng.integers(30, 220, size=(3, 512, 512)).astype(np.uint8)
    r0, r1, c0, c1 = data or (0, height, 0, width)
    with rasterio.open(
        path, "w", driver="GTiff", width=width, height=height, count=3, dtype="uint8",
        crs="EPSG:32755", transform=from_origin(500000, 8000000, 0.005, 0.005), nodata=0,
        tiled=True, blockxsize=512, blockysize=512, compress="deflate", SPARSE_OK=True,
        BIGTIFF="IF_SAFER",
    ) as ds:  # fmt: skip
        for r in range(r0, r1, 512):
            for c in range(c0, c1, 512):
                h, w = min(512, r1 - r), min(512, c1 - c)
                ds.write(block[:, :h, :w], window=Window(c, r, w, h))


def write_csv(path: Path, columns: dict) -> None:
    """A plain CSV (no quotes) through pyarrow's writer: 10^7 rows in seconds."""
    import pyarrow as pa
    import pyarrow.csv

    pyarrow.csv.write_csv(
        pa.table(columns),
        path,
        write_options=pyarrow.csv.WriteOptions(quoting_style="none", quoting_header="none"),
    )


def height_field(n_side: int):
    """A 2 (n_side - 1)^2-triangle bumpy height field, 50 m x 50 m, in UTM coordinates."""
    import trimesh

    from reefcensus.formats.mesh import grid_faces

    g = np.linspace(0, 50, n_side)
    x, y = np.meshgrid(g, g)
    z = -10 + 0.3 * np.sin(x) * np.cos(0.7 * y) + 0.05 * x
    v = np.column_stack([x.ravel() + 332_000, y.ravel() + 8_375_000, z.ravel()])
    f = grid_faces(n_side, n_side)
    return trimesh.Trimesh(v, f, process=False)


def images_and_detections(rng, n_img: int, n: int, *, attitude_sd: float = 0.0):
    """Synthetic images over the ``_height_field`` (2 m above it) and detections in them."""
    from reefcensus.types import Camera

    images = pd.DataFrame(
        {
            "image_id": [f"i{k}" for k in range(n_img)],
            "path": "",
            "timestamp": 0.0,
            "camera_id": "c",
            "x": rng.uniform(332_005, 332_045, n_img),
            "y": rng.uniform(8_375_005, 8_375_045, n_img),
            "z": -8.0,
            "roll": rng.normal(0, attitude_sd, n_img),
            "pitch": rng.normal(0, attitude_sd, n_img),
            "heading": rng.uniform(0, 2 * np.pi, n_img),
            "altitude": 2.0,
        }
    )
    cam = Camera(
        camera_id="c",
        width=1360,
        height=1024,
        K=np.array([[1200.0, 0, 679.5], [0, 1200.0, 511.5], [0, 0, 1]]),
        distortion=np.array([-0.2, 0.1, 0.001, 0.001, 0.0]),
    )
    det = pd.DataFrame(
        {
            "detection_id": np.arange(n),
            "image_id": rng.choice(images.image_id, n),
            "u": rng.uniform(0, 1359, n),
            "v": rng.uniform(0, 1023, n),
        }
    )
    return images, cam, det


def walkers(n_detections: int, rng: np.random.Generator) -> pd.DataFrame:
    """Synthetic localised detections: individuals 4 m apart on a grid, each seen 5 times
    on a random walk (sigma^2 = 0.0094 m^2/s) at 10 s intervals."""
    n_ind = n_detections // 5
    side = int(np.ceil(np.sqrt(n_ind)))
    gx, gy = np.meshgrid(np.arange(side) * 4.0, np.arange(side) * 4.0)
    start = np.column_stack([gx.ravel(), gy.ravel()])[:n_ind]
    t = np.arange(5) * 10.0
    steps = rng.normal(0, np.sqrt(0.0094 * 10), (n_ind, 5, 2))
    steps[:, 0] = 0
    pos = start[:, None, :] + np.cumsum(steps, axis=1)
    return pd.DataFrame(
        {
            "detection_id": np.arange(n_ind * 5),
            "timestamp": np.tile(t, n_ind) + np.repeat(rng.uniform(0, 5, n_ind), 5),
            "x": pos[:, :, 0].ravel(),
            "y": pos[:, :, 1].ravel(),
            "label": "lobster",
            "status": "hit",
        }
    )


def tiled_lobster_survey(
    n_detections: int, *, distinct: int = 40, seed: int = 0
) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """A realistic survey of ``n_detections``: lobster-preset tiles (30 m x 30 m, P_D 0.8,
    0.02 false alarms per image, 0.05 m localisation error), ``distinct`` different
    simulations repeated side by side 40 m apart and one after another in time, as one long
    dive.  Returns ``(detections, footprints, tiles)``."""
    _, det, foot, k = lobster_tiles(n_detections, distinct=distinct, seed=seed)
    return det, foot, k


def lobster_tiles(n_detections: int, *, distinct: int = 40, seed: int = 0, **overrides):
    """:func:`tiled_lobster_survey` with the ``distinct`` simulations it tiles (made with
    ``simulate_point_process("lobster", ..., **overrides)``; tile ``i`` is simulation
    ``i % distinct``, placed at ``((i % 100) * 40 m, (i // 100) * 40 m)``).  Returns
    ``(simulations, detections, footprints, tiles)``."""
    from reefcensus.simulate.pointprocess import simulate_point_process

    base = [simulate_point_process("lobster", seed=seed + i, **overrides) for i in range(distinct)]
    duration = max(float(b.footprints["timestamp"].max()) for b in base) + 1000.0
    dets, n, k = [], 0, 0
    while n < n_detections:
        b = base[k % distinct]
        dx, dy, dt = (k % 100) * 40.0, (k // 100) * 40.0, k * duration
        d = b.detections.assign(
            x=b.detections["x"] + dx,
            y=b.detections["y"] + dy,
            timestamp=b.detections["timestamp"] + dt,
            individual_id=np.where(
                b.detections["individual_id"] >= 0, b.detections["individual_id"] + k * 10**5, -1
            ),
        )
        dets.append(d)
        n += len(d)
        k += 1
    det = pd.concat(dets, ignore_index=True)
    det["detection_id"] = np.arange(len(det))
    # the footprints (some 15 per detection) filled in place: one copy in memory, not two
    cols = ["timestamp", "xmin", "ymin", "xmax", "ymax"]
    sizes = [len(base[i % distinct].footprints) for i in range(k)]
    out = np.empty((len(cols), sum(sizes)))
    at = 0
    for i in range(k):
        f = base[i % distinct].footprints
        dx, dy, dt = (i % 100) * 40.0, (i // 100) * 40.0, i * duration
        for c, (col, shift) in enumerate(zip(cols, (dt, dx, dy, dx, dy), strict=True)):
            out[c, at : at + sizes[i]] = f[col].to_numpy() + shift
        at += sizes[i]
    return base, det, pd.DataFrame(out.T, columns=cols, copy=False), k


def reference_map(det: pd.DataFrame, foot: pd.DataFrame, model, p_detect, lam, seed, n_paths):
    """The MAP alone as the implementation before this benchmark's MAP rows were measured
    did it: the miss terms on the whole 50-point P_D grid, images scanned one by one, and one
    sparse assignment (scipy's LAPJVsp) per connected component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from reefcensus.aggregate import sampler
    from reefcensus.aggregate.bayes import P_DETECT_GRID, _footprint_arrays, map_component
    from reefcensus.aggregate.links import gated_links

    img_t, boxes = _footprint_arrays(foot)
    links = gated_links(det, model)
    src, dst = links.src.astype(np.int64), links.dst.astype(np.int64)
    xyz = [det[c].to_numpy(float) for c in ("timestamp", "x", "y")]
    before, after, between = sampler.miss_terms(
        *xyz, img_t, boxes, src, dst, model.sigma2_m2_per_s, model.localisation_sd_m,
        600.0, P_DETECT_GRID, n_paths, seed, 0.01, 0,
    )  # fmt: skip
    gi = int(np.argmin(np.abs(P_DETECT_GRID - p_detect)))
    lpd, llam = np.log(P_DETECT_GRID[gi]), np.log(lam)
    birth_base = np.log(np.full(len(det), model.density_per_m2) * model.footprint_area_m2)
    birth = birth_base + np.log(1.0) + lpd - llam + before[:, gi]
    end = after[:, gi].astype(float)
    link = links.ds + lpd - llam + between[:, gi]
    n = len(det)
    succ = np.full(n, -1, dtype=np.int64)
    alarm = (birth + end) <= 0
    comp = connected_components(coo_matrix((np.ones(len(src)), (src, dst)), shape=(n, n)))[1]
    order = np.argsort(comp, kind="stable")
    bounds = np.flatnonzero(np.diff(comp[order])) + 1
    link_order = np.argsort(comp[src], kind="stable")
    link_comp = comp[src][link_order]
    local = np.empty(n, dtype=np.int64)
    for members in np.split(order, bounds):
        if len(members) == 1:
            continue
        g = comp[members[0]]
        lo, hi = np.searchsorted(link_comp, np.array([g, g + 1], dtype=link_comp.dtype))
        sel = link_order[lo:hi]
        local[members] = np.arange(len(members))
        s_g, a_g, _ = map_component(
            len(members), local[src[sel]], local[dst[sel]], link[sel], birth[members], end[members]
        )
        succ[members] = np.where(s_g >= 0, members[np.maximum(s_g, 0)], -1)
        alarm[members] = a_g
    return succ, alarm
