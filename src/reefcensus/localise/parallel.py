"""Image-level localisation on dask: a local cluster by default, any dask.distributed
scheduler by address.  Detections are split into chunks of whole images; each worker loads
the mesh once (cached per process) and builds its own ray-casting scene.  Results are
identical to the serial path (same code on the same rows, reassembled in input order)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.cluster import dask_client, require_dask


@lru_cache(maxsize=4)
def _worker_raycaster(mesh_path: str, mtime: float, backend: str):
    from reefcensus.formats.mesh import read_mesh
    from reefcensus.localise.raycast import make_raycaster

    return make_raycaster(read_mesh(mesh_path), backend)


def _localise_chunk(detections, images, cameras, mesh_path, mtime, convention, flat, backend):
    from reefcensus.localise.localise import localise_images

    rc = None if flat else _worker_raycaster(mesh_path, mtime, backend)
    return localise_images(
        detections, images, cameras, raycaster=rc, convention=convention, flat_seafloor=flat
    )


def chunks_by_image(detections: pd.DataFrame, chunk_size: int) -> list[np.ndarray]:
    """Row indices split into chunks of about ``chunk_size`` rows, never splitting an image."""
    codes, _ = pd.factorize(detections["image_id"], sort=False)
    order = np.argsort(codes, kind="stable")
    boundaries = np.flatnonzero(np.diff(codes[order])) + 1
    groups = np.split(order, boundaries)
    out, current, size = [], [], 0
    for g in groups:
        current.append(g)
        size += len(g)
        if size >= chunk_size:
            out.append(np.concatenate(current))
            current, size = [], 0
    if current:
        out.append(np.concatenate(current))
    return out


def localise_images_dask(
    detections: pd.DataFrame,
    images: pd.DataFrame,
    cameras,
    *,
    mesh_path: str | Path | None,
    convention: str = "zyx-body",
    flat_seafloor: bool = False,
    workers: int = 2,
    scheduler: str | None = None,
    chunk_size: int = 20_000,
    backend: str = "auto",
) -> pd.DataFrame:
    """:func:`~reefcensus.localise.localise.localise_images` split over dask workers."""
    require_dask("Parallel localisation")
    if not flat_seafloor and mesh_path is None:
        raise ValueError("a mesh path is needed unless flat_seafloor=True")
    if len(detections) == 0:  # nothing to distribute: the (empty) localised table
        from reefcensus.localise.localise import localise_images

        return localise_images(detections, images, cameras, flat_seafloor=True)
    mesh = None if mesh_path is None else str(Path(mesh_path).resolve())
    mtime = Path(mesh).stat().st_mtime if mesh else 0.0
    parts = chunks_by_image(detections, chunk_size)
    with dask_client(workers, scheduler, feature="Parallel localisation") as client:
        futures = []
        for rows in parts:
            sub = detections.iloc[rows]
            needed = images[images["image_id"].isin(sub["image_id"])]
            futures.append(
                client.submit(
                    _localise_chunk,
                    sub,
                    needed,
                    cameras,
                    mesh,
                    mtime,
                    convention,
                    flat_seafloor,
                    backend,
                    pure=False,
                )
            )
        results = client.gather(futures)
    out = pd.concat(results, ignore_index=True)
    position = np.concatenate(parts)
    return out.iloc[np.argsort(position, kind="stable")].reset_index(drop=True)
