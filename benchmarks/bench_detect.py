"""Detection on a mosaic: tiled inference against the bare forward pass on the same tiles;
the nodata tiles it skips, apart; peak memory at 10^8 and 10^10 pixels; OpenMP's wait
policy with two processes on two cores."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from synthetic import child_peak, write_mosaic

TILE = 256


@pytest.fixture(scope="module")
def detector():
    import torch

    from reefcensus.detect.model import DetectorSpec, build_detector
    from reefcensus.detect.predict import Detector

    torch.manual_seed(0)
    spec = DetectorSpec(labels=("urchin",), tile_size=TILE)
    return Detector(build_detector(spec).eval(), spec)


@pytest.fixture(scope="module")
def full_mosaic(tmp_path_factory):
    """1,024 x 1,024 px with data everywhere: every tile is run."""
    path = tmp_path_factory.mktemp("mosaic") / "full.tif"
    write_mosaic(path, 1024, 1024)
    return path


@pytest.mark.benchmark(group="mosaic_inference")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_mosaic_inference(timed, detector, full_mosaic, side):
    """The same tiles both sides (a mosaic with data in every tile, so nothing is skipped):
    ``predict_mosaic`` (read, batch, merge, georeference) against the model's forward pass
    on those tiles already in memory, in batches of 8."""
    import rasterio
    import torch

    from reefcensus.detect.data import read_tile, tile_offsets, to_tensor
    from reefcensus.detect.predict import feature_stride, predict_mosaic

    overlap, align = max(32, 2 * detector.spec.box_size_px), feature_stride(detector)
    if side == "baseline":
        with rasterio.open(full_mosaic) as ds:
            cols = tile_offsets(ds.width, TILE, overlap, align=align)
            rows = tile_offsets(ds.height, TILE, overlap, align=align)
            tiles = [to_tensor(read_tile(ds, c, r, TILE)[0]) for r in rows for c in cols]

        def bare() -> None:
            with torch.inference_mode():
                for i in range(0, len(tiles), 8):
                    detector.model(tiles[i : i + 8])

        timed(
            bare, rounds=2, side=side, what="forward pass on the tiles in memory", tiles=len(tiles)
        )
    else:
        _, summary = timed(
            lambda: predict_mosaic(detector, full_mosaic, batch_size=8, show_progress=False),
            rounds=2,
            side=side,
        )
        assert summary["tiles_nodata"] == 0 and summary["tiles"] > 0


def test_mosaic_tile_skip(benchmark, tmp_path):
    """How long finding the tiles with data takes on a sparse 100,000 x 100,000 px mosaic
    (data in 1,024 x 4,096 px): the tiles skipped without reading them."""
    import rasterio

    from reefcensus.detect.data import tile_offsets
    from reefcensus.detect.mosaic_grid import data_tiles

    path = tmp_path / "sparse.tif"
    write_mosaic(path, 100_000, 100_000, data=(50_176, 51_200, 50_176, 54_272))
    with rasterio.open(path) as ds:
        cols, rows = tile_offsets(ds.width, TILE, 64), tile_offsets(ds.height, TILE, 64)
        flags = benchmark.pedantic(lambda: data_tiles(ds, cols, rows, TILE), rounds=3)
    benchmark.extra_info.update(
        tiles=int(flags.size), tiles_with_data=int(flags.sum()),
        file_mb=path.stat().st_size / 2**20, load_average_1min=round(os.getloadavg()[0], 2),
    )  # fmt: skip


PEAK_CHILD = """
import json, sys, time
import torch
from reefcensus.detect.model import DetectorSpec, build_detector
from reefcensus.detect.predict import Detector, predict_mosaic
torch.manual_seed(0)
spec = DetectorSpec(labels=("urchin",), tile_size=256)
det = Detector(build_detector(spec).eval(), spec)
floor = peak_mb()
t0, c0 = time.perf_counter(), time.process_time()
table, s = predict_mosaic(det, sys.argv[1], show_progress=False)
print(json.dumps({"peak_rss_mb": peak_mb(), "after_imports_and_model_mb": floor,
                  "seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                  "tiles": s["tiles"], "tiles_nodata": s["tiles_nodata"]}))
"""


@pytest.mark.parametrize("side_px", [10_000, 100_000])
def test_mosaic_peak_memory(benchmark, tmp_path, side_px):
    """Peak memory of ``predict_mosaic`` in a fresh process (its own ``VmHWM``) on sparse
    mosaics of 10^8 and 10^10 px with the same data (1,024 x 2,048 px in the middle): the
    peak must not grow with the mosaic.  Goal (issue 32): under 1 GB."""
    path = tmp_path / "m.tif"
    mid = (side_px // 2) // 512 * 512
    write_mosaic(path, side_px, side_px, data=(mid, mid + 1024, mid, mid + 2048))
    run = benchmark.pedantic(lambda: child_peak(PEAK_CHILD, str(path)), rounds=1)
    benchmark.extra_info.update(
        mosaic_px=[side_px, side_px], file_mb=path.stat().st_size / 2**20,
        load_average_1min=round(os.getloadavg()[0], 2), **run,
    )  # fmt: skip
    assert "error" not in run, run


FORWARD = """
import json, time, torch
from reefcensus.detect.predict import Detector
det = Detector.load("demo", device="cpu")
x = [torch.rand(3, 512, 512) for _ in range(2)]
with torch.inference_mode():
    det.model(x)
    c0 = time.process_time()
    for _ in range(4):
        det.model(x)
print(json.dumps({"cpu_s": time.process_time() - c0}))
"""


def _pair(code: str, policy: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if policy is not None:
        env["OMP_WAIT_POLICY"] = policy
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE)
        for _ in range(2)
    ]
    cpu = sum(json.loads(p.communicate()[0])["cpu_s"] for p in procs)
    return {"wall_s": round(time.perf_counter() - t0, 2), "cpu_s": round(cpu, 2)}


def test_omp_wait_policy(benchmark):
    """Two concurrent processes x 4 forward passes of the demo detector on 2 images of
    512 x 512 px: OpenMP's default policy (threads spin) against ``PASSIVE`` and against
    reefcensus (``import reefcensus`` first sets PASSIVE unless the user set a policy)."""
    default = _pair("import torch\n" + FORWARD, None)
    passive = _pair("import torch\n" + FORWARD, "PASSIVE")
    ours = benchmark.pedantic(lambda: _pair("import reefcensus\n" + FORWARD, None), rounds=1)
    benchmark.extra_info.update(
        default_policy=default, passive_policy=passive, as_reefcensus_runs=ours,
        cpu_ratio_passive_vs_default=passive["cpu_s"] / default["cpu_s"],
        wall_ratio_passive_vs_default=passive["wall_s"] / default["wall_s"],
        cpu_ratio_reefcensus_vs_default=ours["cpu_s"] / default["cpu_s"],
        load_average_1min=round(os.getloadavg()[0], 2),
    )  # fmt: skip
    assert np.isfinite(ours["cpu_s"])
