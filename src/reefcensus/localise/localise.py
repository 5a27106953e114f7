"""Localisers: detections -> the localised table (DESIGN.md section 4).

- mosaic detections: pixel -> world through the GeoTIFF affine transform (pixel-centre
  convention), z from the DEM by bilinear interpolation;
- raw-image detections: undistort, cast a ray from the camera centre, first hit on the mesh;
- surveys without a mesh: the flat-seafloor fallback intersects the ray with the horizontal
  plane ``altitude`` metres below the vehicle.

Every detection that enters leaves with a status: ``hit`` (placed), ``miss`` (the ray left
the mesh), ``no_pose`` (its image has no pose in the survey, or no altitude for the flat
fallback) or ``outside`` (beyond the mosaic/DEM, or on nodata).

Geometry notes (the thesis, eqs. 3.2-3.11, has slips that are corrected here): the ray
origin is the camera centre ``p_B + R_W<-B t_B<-C`` (eq. 3.2 omits the camera-to-vehicle
extrinsic), the ray is rotated into W (eq. 3.7 is in the world frame, not the vehicle's),
and the ray-triangle test uses Möller–Trumbore (eqs. 3.9-3.11: the plane offset is
``D = N . p1`` and ``P - A = u AC + v AB``).
"""

from __future__ import annotations

from os import PathLike

import numpy as np
import pandas as pd
import rasterio
from scipy.ndimage import map_coordinates

from reefcensus.errors import InputError
from reefcensus.formats.geotiff import open_raster, pixel_centre_to_world
from reefcensus.localise.attitude import camera_poses
from reefcensus.localise.camera import pixel_to_ray
from reefcensus.localise.raycast import RayCaster, make_raycaster

LOCALISED_COLUMNS = ["detection_id", "x", "y", "z", "triangle_id", "range_m", "status"]
#: columns carried from the detections for the next stages
CARRIED = ["image_id", "source", "label", "score", "timestamp", "u", "v"]
STATUSES = ("hit", "miss", "no_pose", "outside")
#: detections cast per batch in :func:`localise_images`
RAY_BATCH = 2**16


def status_column(codes: np.ndarray) -> pd.api.extensions.ExtensionArray:
    """Status codes (indices into :data:`STATUSES`) as the table's text column, built in
    pyarrow (10^6 Python strings would take a second to convert)."""
    import pyarrow as pa

    names = pa.DictionaryArray.from_arrays(pa.array(codes, type=pa.int8()), pa.array(STATUSES))
    return pd.array(names.cast(pa.string()), dtype=pd.StringDtype("pyarrow", na_value=np.nan))


def localised_frame(detections: pd.DataFrame, n: int) -> pd.DataFrame:
    out = pd.DataFrame(
        {
            "detection_id": detections["detection_id"].to_numpy(),
            "x": np.full(n, np.nan),
            "y": np.full(n, np.nan),
            "z": np.full(n, np.nan),
            "triangle_id": np.full(n, -1, dtype=np.int64),
            "range_m": np.full(n, np.nan),
            "status": status_column(np.full(n, STATUSES.index("no_pose"), dtype=np.int8)),
        }
    )
    for c in CARRIED:
        if c in detections:
            col = detections[c]
            # text stays in its (Arrow) string array: 10^6 labels as Python strings are 60 MB
            out[c] = col.array if isinstance(col.dtype, pd.StringDtype) else col.to_numpy()
    return out


def sample_dem(
    dem_path: str | PathLike[str], x: np.ndarray, y: np.ndarray, *, block: int = 1024
) -> np.ndarray:
    """Bilinear DEM heights at world points; NaN outside the raster or next to nodata.

    Reads only the windows that hold points (blocks of ``block`` cells plus a 1-cell margin).
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    z = np.full(x.shape, np.nan)
    with open_raster(dem_path) as ds:
        inv = ~ds.transform
        col, row = inv @ (x, y)
        # continuous coordinates of pixel centres: centre of (c, r) is at c + 0.5
        fc, fr = np.asarray(col) - 0.5, np.asarray(row) - 0.5
        # inside the raster (up to its outer edges); within half a cell of an edge the
        # nearest cell centre's value is used
        inside = (fc >= -0.5) & (fr >= -0.5) & (fc <= ds.width - 0.5) & (fr <= ds.height - 0.5)
        inside &= np.isfinite(fc) & np.isfinite(fr)
        fc = np.clip(fc, 0, ds.width - 1)
        fr = np.clip(fr, 0, ds.height - 1)
        bc, br = np.floor(fc / block).astype(int), np.floor(fr / block).astype(int)
        keys = np.unique(np.column_stack([bc[inside], br[inside]]), axis=0)
        for kc, kr in keys:
            sel = inside & (bc == kc) & (br == kr)
            c0, r0 = kc * block, kr * block
            w = rasterio.windows.Window(
                c0, r0, min(block + 1, ds.width - c0), min(block + 1, ds.height - r0)
            )
            data = ds.read(1, window=w, masked=True)
            values = np.ma.getdata(data).astype(float)
            bad = np.ma.getmaskarray(data).astype(float)
            coords = np.vstack([fr[sel] - r0, fc[sel] - c0])
            zi = map_coordinates(values, coords, order=1, mode="nearest")
            near_bad = map_coordinates(bad, coords, order=1, mode="nearest") > 0
            z[sel] = np.where(near_bad, np.nan, zi)
    return z


def localise_mosaic(
    detections: pd.DataFrame,
    mosaic_path: str | PathLike[str],
    dem_path: str | PathLike[str] | None = None,
) -> pd.DataFrame:
    """Mosaic detections (``u, v`` in mosaic pixels) to world ``x, y`` and DEM ``z``."""
    out = localised_frame(detections, len(detections))
    with open_raster(mosaic_path) as ds:
        u, v = detections["u"].to_numpy(float), detections["v"].to_numpy(float)
        x, y = pixel_centre_to_world(ds.transform, u, v)
        inside = (u >= -0.5) & (u < ds.width - 0.5) & (v >= -0.5) & (v < ds.height - 0.5)
        if inside.any():
            rows = np.clip(np.round(v[inside]).astype(int), 0, ds.height - 1)
            cols = np.clip(np.round(u[inside]).astype(int), 0, ds.width - 1)
            # nodata under the point: read the mask of the points' bounding window only
            r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
            mask = ds.dataset_mask(window=rasterio.windows.Window(c0, r0, c1 - c0, r1 - r0))
            valid = np.zeros(len(u), dtype=bool)
            valid[np.flatnonzero(inside)] = mask[rows - r0, cols - c0] > 0
        else:
            valid = inside
    out["x"], out["y"] = np.where(valid, x, np.nan), np.where(valid, y, np.nan)
    out["status"] = np.where(valid, "hit", "outside")
    if dem_path is not None:
        z = np.full(len(out), np.nan)
        z[valid] = sample_dem(dem_path, x[valid], y[valid])
        no_z = valid & ~np.isfinite(z)
        out.loc[no_z, ["x", "y"]] = np.nan
        out.loc[no_z, "status"] = "outside"
        out["z"] = z
    return out


def _as_arrow(column: pd.Series):
    import pyarrow as pa

    if isinstance(column.array, pd.arrays.ArrowStringArray):
        return column.array._pa_array.combine_chunks()
    return pa.array(column.to_numpy(), from_pandas=True)


def image_positions(image_ids: pd.Series, wanted: pd.Series) -> np.ndarray:
    """Row of each ``wanted`` id in ``image_ids``, -1 where absent: pyarrow's hash lookup on
    the text itself (pandas would make 10^5 Python strings of it first)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    index = pd.Index(image_ids)
    if not index.is_unique:
        return index.get_indexer(wanted)  # pandas' error: the ids must be unique
    try:
        found = pc.index_in(_as_arrow(wanted), value_set=_as_arrow(image_ids))
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
        return index.get_indexer(wanted)  # ids of mixed types
    return np.asarray(pc.fill_null(found, -1).to_numpy(zero_copy_only=False), dtype=np.int64)


def image_rays(
    detections: pd.DataFrame, images: pd.DataFrame, cameras, *, convention: str = "zyx-body"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World ray origins and unit directions of image detections.

    Returns ``(origins (n, 3), directions (n, 3), has_pose (n,))``; rows without a pose are NaN.
    """
    n = len(detections)
    origins = np.full((n, 3), np.nan)
    dirs = np.full((n, 3), np.nan)
    pos = image_positions(images["image_id"], detections["image_id"])
    has_pose = pos >= 0
    if has_pose.any():
        # one pose per image seen (not one per detection), then indexed per detection
        used, per_detection = np.unique(pos[has_pose], return_inverse=True)
        rows = images.iloc[used].reset_index(drop=True)
        R, centres = camera_poses(rows, cameras, convention)
        uv = np.column_stack(
            [detections["u"].to_numpy(float)[has_pose], detections["v"].to_numpy(float)[has_pose]]
        )
        codes, cam_ids = pd.factorize(rows["camera_id"])
        det_codes = codes[per_detection]
        rays_c = np.empty((len(uv), 3))
        for k, cam_id in enumerate(cam_ids):
            sel = det_codes == k
            rays_c[sel] = pixel_to_ray(cameras[cam_id], uv[sel])
        origins[has_pose] = centres[per_detection]
        dirs[has_pose] = np.einsum("nij,nj->ni", R[per_detection], rays_c)
    return origins, dirs, has_pose


def localise_images(
    detections: pd.DataFrame,
    images: pd.DataFrame,
    cameras,
    *,
    raycaster: RayCaster | None = None,
    mesh=None,
    convention: str = "zyx-body",
    flat_seafloor: bool = False,
) -> pd.DataFrame:
    """Raw-image detections (``image_id, u, v``) to first hits on the mesh.

    Give ``raycaster`` (built once per mesh and reused) or ``mesh``; with
    ``flat_seafloor=True`` no mesh is needed (the plane ``altitude`` below the vehicle).
    """
    out = localised_frame(detections, len(detections))
    if len(detections) == 0:
        return out
    for col in ("image_id", "u", "v"):
        if col not in detections:
            raise InputError(
                None,
                f"detections lack column {col!r}",
                expected="the detections table (image_id, u, v, ...)",
            )
    if raycaster is None and not flat_seafloor:
        if mesh is None:
            raise InputError(
                None, "no mesh to cast rays onto", expected="a survey mesh, or flat_seafloor=True"
            )
        raycaster = make_raycaster(mesh)
    n = len(detections)
    xyz = np.full((n, 3), np.nan)
    range_m = np.full(n, np.nan)
    triangle_id = np.full(n, -1, dtype=np.int64)
    HIT, MISS, NO_POSE = (STATUSES.index(s) for s in ("hit", "miss", "no_pose"))
    status = np.full(n, NO_POSE, dtype=np.int8)
    # in batches: the per-ray arrays (rotations, rays, hits) of 10^6 detections at once
    # would take more memory than the detections themselves
    for a in range(0, n, RAY_BATCH):
        b = min(a + RAY_BATCH, n)
        part = detections.iloc[a:b]
        o, d, has_pose = image_rays(part, images, cameras, convention=convention)
        if flat_seafloor:
            pos = image_positions(images["image_id"], part["image_id"])
            alt = np.where(pos >= 0, images["altitude"].to_numpy(float)[pos], np.nan)
            vehicle_z = np.where(pos >= 0, images["z"].to_numpy(float)[pos], np.nan)
            plane_z = vehicle_z - alt
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (plane_z - o[:, 2]) / d[:, 2]
            ok = has_pose & np.isfinite(alt)
            hit = ok & np.isfinite(t) & (t > 0)
            pts = o + t[:, None] * d
            xyz[a:b][hit] = pts[hit]
            range_m[a:b][hit] = t[hit]
            status[a:b] = np.where(hit, HIT, np.where(ok, MISS, NO_POSE))
            continue
        assert raycaster is not None
        hits = raycaster.first_hit(o[has_pose], d[has_pose])
        idx = a + np.flatnonzero(has_pose)
        h = hits.hit
        xyz[idx[h]] = hits.point[h]
        range_m[idx[h]] = hits.t[h]
        triangle_id[idx] = hits.triangle_id
        status[idx] = np.where(h, HIT, MISS)
    out["x"], out["y"], out["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    out["range_m"] = range_m
    out["triangle_id"] = triangle_id
    out["status"] = status_column(status)
    return out
