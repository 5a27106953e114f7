"""Localisation: the ray caster against calling Embree directly; the whole localisation
of 10^5 detections against its ray casting alone; dask workers against one process, with
the job size at which they break even."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from synthetic import height_field, images_and_detections

from reefcensus.localise.localise import image_rays, localise_images
from reefcensus.localise.raycast import make_raycaster


@pytest.fixture(scope="module")
def mesh():
    return height_field(1001)  # 2 x 1000^2 = 2 M triangles


@pytest.fixture(scope="module")
def raycaster(mesh):
    return make_raycaster(mesh, "embree")


@pytest.fixture(scope="module")
def rays():
    rng = np.random.default_rng(0)
    n = 1_000_000
    o = np.column_stack(
        [rng.uniform(332_005, 332_045, n), rng.uniform(8_375_005, 8_375_045, n), np.full(n, -7.5)]
    )
    d = np.column_stack([rng.normal(0, 0.4, n), rng.normal(0, 0.4, n), -np.ones(n)])
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.benchmark(group="first_hit")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_first_hit(timed, mesh, raycaster, rays, side):
    """10^6 incoherent rays on 2 M triangles: ``first_hit`` (float64 distances, barycentric
    weights, points) against embreex's ``scene.run(output=1)`` on the same float32 arrays."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    o, d = rays
    if side == "baseline":
        scene = rtcore_scene.EmbreeScene()
        off = mesh.vertices.min(axis=0)
        TriangleMesh(scene, (mesh.vertices - off).astype(np.float32), mesh.faces.astype(np.int32))
        o32, d32 = (o - off).astype(np.float32), d.astype(np.float32)
        timed(lambda: scene.run(o32, d32, output=1), side=side, what="embreex scene.run")
    else:
        hits = timed(lambda: raycaster.first_hit(o, d), side=side)
        assert hits.hit.mean() > 0.99


@pytest.fixture(scope="module")
def survey_detections():
    rng = np.random.default_rng(1)
    return images_and_detections(rng, 2000, 100_000, attitude_sd=0.05)


@pytest.mark.benchmark(group="localise_end_to_end")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_localise_end_to_end(timed, raycaster, survey_detections, side):
    """10^5 raw-image detections in 2,000 images localised on 2 M triangles (poses,
    undistortion, rays, first hit, the table) against ``first_hit`` alone on the same rays."""
    images, cam, det = survey_detections
    if side == "baseline":
        o, d, _ = image_rays(det, images, {"c": cam})
        timed(lambda: raycaster.first_hit(o, d), side=side, what="first_hit alone")
    else:
        out = timed(
            lambda: localise_images(det, images, {"c": cam}, raycaster=raycaster), side=side
        )
        assert (out["status"] == "hit").mean() > 0.8  # the rest look past the mesh's edge


def test_localise_dask_break_even(benchmark, tmp_path):
    """Localisation on a LocalCluster of ``REEFCENSUS_BENCH_DASK_WORKERS`` processes
    (default 3, one thread each) against one process, at two job sizes on a 500,000-triangle
    mesh: the fixed cost and the cost per detection of each, and from them the job size at
    which the cluster breaks even (the cluster's start is reported apart: a survey pays it
    once)."""
    from dask.distributed import LocalCluster

    from reefcensus.formats.mesh import write_mesh_ply
    from reefcensus.localise.parallel import localise_images_dask

    workers = int(os.environ.get("REEFCENSUS_BENCH_DASK_WORKERS", 3))
    sizes = (50_000, 200_000)
    mesh = height_field(501)
    path = tmp_path / "mesh.ply"
    write_mesh_ply(path, mesh.vertices, mesh.faces)
    rc = make_raycaster(mesh)
    rng = np.random.default_rng(2)
    images, cam, det = images_and_detections(rng, 4000, sizes[-1])
    t0 = time.perf_counter()
    cluster = LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
        scheduler_kwargs={"dashboard_address": ":0"},
    )  # fmt: skip
    start_s = time.perf_counter() - t0

    def dask_run(n):
        return localise_images_dask(
            det.iloc[:n], images, {"c": cam}, mesh_path=path, scheduler=cluster.scheduler_address,
            chunk_size=max(5_000, n // (2 * workers)),
        )  # fmt: skip

    try:
        dask_run(sizes[0])  # every worker loads the mesh once (cached after): not timed
        serial, parallel = [], []
        for n in sizes:
            t0 = time.perf_counter()
            ref = localise_images(det.iloc[:n], images, {"c": cam}, raycaster=rc)
            serial.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            got = (
                benchmark.pedantic(lambda n=n: dask_run(n), rounds=1)
                if n == sizes[-1]
                else dask_run(n)
            )
            parallel.append(time.perf_counter() - t0)
            assert got.reset_index(drop=True).equals(ref.reset_index(drop=True))
    finally:
        cluster.close()
    per_s = (serial[1] - serial[0]) / (sizes[1] - sizes[0])
    per_d = (parallel[1] - parallel[0]) / (sizes[1] - sizes[0])
    fixed_s, fixed_d = serial[0] - per_s * sizes[0], parallel[0] - per_d * sizes[0]
    benchmark.extra_info.update(
        workers=workers,
        cpu_count=os.cpu_count(),
        load_average_1min=round(os.getloadavg()[0], 2),
        sizes=list(sizes),
        serial_s=serial,
        dask_s=parallel,
        cluster_start_s=start_s,
        serial_us_per_detection=per_s * 1e6,
        dask_us_per_detection=per_d * 1e6,
        serial_fixed_s=fixed_s,
        dask_fixed_s=fixed_d,
        break_even_detections=(fixed_d - fixed_s) / (per_s - per_d) if per_s > per_d else None,
    )
