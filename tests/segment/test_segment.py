"""Segmentation: the three architectures, Dice loss, tiles, the spatial split, blending,
training to a known answer, and the segment commands on the tiny simulated survey."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from reefcensus.segment.data import Tile, TileReader, normalise_dem, spatial_split  # noqa: E402
from reefcensus.segment.models import build_model  # noqa: E402
from reefcensus.segment.predict import blend_window, predict_raster  # noqa: E402
from reefcensus.segment.train import (  # noqa: E402
    SegmentConfig,
    dice_loss,
    iou,
    train_segmenter,
)


def _params(m) -> int:
    return sum(p.numel() for p in m.parameters())


def test_thesis_architectures_at_full_width():
    unet, rgbd, wnet = (build_model(n) for n in ("unet", "unet-rgbd", "wnet"))
    assert _params(unet) == 7_763_041  # the thesis's 7.76 M
    assert _params(rgbd) - _params(unet) == 3 * 3 * 1 * 32  # one more input channel
    assert _params(wnet) > _params(unet) + 2_000_000  # the DEM arm and the wider fusions
    x = torch.rand(2, 4, 64, 64)
    for m in (rgbd, wnet):
        assert m(x).shape == (2, 1, 64, 64)
    assert unet(x[:, :3]).shape == (2, 1, 64, 64)
    assert build_model("unet", n_classes=3, features=(4, 8))(x[:, :3]).shape == (2, 3, 64, 64)
    with pytest.raises(ValueError, match="unknown model"):
        build_model("segformer")


def test_wnet_uses_the_dem():
    torch.manual_seed(0)
    w = build_model("wnet", features=(4, 8, 16)).eval()
    x = torch.rand(1, 4, 32, 32)
    y = x.clone()
    y[:, 3] += torch.rand(1, 32, 32)
    with torch.no_grad():
        assert not torch.allclose(w(x), w(y))
        u = build_model("unet", features=(4, 8, 16)).eval()
        assert torch.allclose(u(x[:, :3]), u(y[:, :3]))


def test_dice_loss_worked_example():
    logits = torch.zeros(1, 1, 2, 2)  # p = 0.5 everywhere
    target = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]])
    valid = torch.ones(1, 2, 2)
    # 1 - (2 * 0.5 + 1) / (2 + 1 + 1) = 0.5
    assert float(dice_loss(logits, target, valid)) == pytest.approx(0.5)
    valid[0, 1, 1] = 0  # an invalid pixel leaves the sums
    assert float(dice_loss(logits, target, valid)) == pytest.approx(1 - 2 / 3.5)


def test_dem_normalisations():
    rr, cc = np.mgrid[0:8, 0:8]
    plane = (0.1 * cc + 0.05 * rr + 3.0).astype(np.float32)
    valid = np.ones_like(plane, bool)
    np.testing.assert_allclose(normalise_dem(plane, valid, "detrend"), 0, atol=1e-5)
    lm = normalise_dem(plane, valid, "local-min")
    assert lm.min() == 0 and lm.max() == pytest.approx(0.7 + 0.35)
    with pytest.raises(ValueError):
        normalise_dem(plane, valid, "zscore")


def _tile(col, row, cover_box=None, size=32):
    mask = np.zeros((size, size), np.uint8)
    img = np.full((3, size, size), 0.4, np.float32)
    if cover_box is not None:
        r0, r1, c0, c1 = cover_box
        mask[r0:r1, c0:c1] = 1
        img[:, r0:r1, c0:c1] = [[[0.35]], [[0.34]], [[0.13]]]  # kelp colour
    img += np.random.default_rng(col + 7 * row).normal(0, 0.03, img.shape).astype(np.float32)
    return Tile(
        col=col,
        row=row,
        image=img,
        dem=np.zeros((1, size, size), np.float32),
        mask=mask,
        valid=np.ones((size, size), bool),
    )


def test_spatial_split_assigns_whole_blocks():
    tiles = [_tile(c * 32, r * 32) for r in range(10) for c in range(10)]
    split = spatial_split(tiles, block_px=64, seed=1)
    ids = {k: {id(t) for t in v} for k, v in split.items()}
    assert not (ids["train"] & ids["val"]) and not (ids["train"] & ids["test"])
    assert not (ids["val"] & ids["test"])
    assert sum(len(v) for v in split.values()) == len(tiles)
    where = {id(t): k for k, v in split.items() for t in v}
    for t in tiles:  # every tile of a 2 x 2 block is in the same set
        partner = next(
            u for u in tiles if u.col // 64 == t.col // 64 and u.row // 64 == t.row // 64
        )
        assert where[id(t)] == where[id(partner)]
    assert len(split["train"]) == 60 and len(split["val"]) == 20


def test_blending_a_constant_prediction_gives_the_constant(world, tmp_path):
    import rasterio

    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    with TileReader(f"{folder}/mosaic.tif", f"{folder}/dem.tif") as reader:
        info = predict_raster(
            lambda tiles: np.full((len(tiles), 64, 64), 0.37, np.float32),
            reader,
            tmp_path / "p.tif",
            out_mask=tmp_path / "m.tif",
            tile_size=64,
            overlap_px=24,
            show_progress=False,
        )
        with rasterio.open(f"{folder}/mosaic.tif") as ds:
            valid = ds.dataset_mask() > 0
    with rasterio.open(tmp_path / "p.tif") as ds:
        p = ds.read(1)
        assert ds.transform == reader.transform and ds.crs == reader.crs
    np.testing.assert_allclose(p[valid], 0.37, rtol=1e-6)
    assert (p[~valid] == -1).all()
    with rasterio.open(tmp_path / "m.tif") as ds:
        m = ds.read(1)
    assert (m[valid] == 0).all() and (m[~valid] == 255).all()
    assert info["cover"] == 0.0
    w = blend_window(64)
    assert w.min() > 0 and w[32, 32] > 0.9 and w[0, 0] < 0.01


def test_tiny_unet_overfits_a_few_tiles():
    tiles = [
        _tile(0, 0, (4, 20, 6, 30)),
        _tile(32, 0, (10, 28, 2, 12)),
        _tile(64, 0, None),
        _tile(96, 0, (0, 32, 16, 24)),
    ]
    # Dice alone barely penalises a few false pixels on an empty tile; BCE does
    cfg = SegmentConfig(
        model="unet",
        features=(8, 16),
        epochs=100,
        batch_size=4,
        lr=3e-3,
        augment=False,
        bce_weight=1.0,
    )
    seg = train_segmenter(tiles, None, cfg, show_progress=False)
    probs = seg.predict_tiles(tiles)
    scores = [iou(p > 0.5, t.mask, t.mask != 255) for p, t in zip(probs, tiles, strict=True)]
    assert min(scores) > 0.9, scores
    assert seg.history[-1]["loss"] < seg.history[0]["loss"]


def test_tiles_from_the_simulated_survey_are_aligned(world):
    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    with TileReader(
        f"{folder}/mosaic.tif", f"{folder}/dem.tif", mask=f"{folder}/truth/kelp_mask.tif"
    ) as reader:
        tiles, counts = reader.tiles(64)
    assert counts["tiles"] == 16 and len(tiles) + counts["skipped_nodata"] == 16
    t = tiles[0]
    assert t.image.shape == (3, 64, 64) and t.dem.shape == (1, 64, 64)
    assert t.dem[0][t.valid].min() == pytest.approx(0.0)  # local-min normalisation
    covers = [x.cover() for x in tiles]
    assert 0 < np.nanmean(covers) < 1  # the tiny world has some kelp


def test_polygons_rasterise_to_the_mosaic_grid(world, tmp_path):
    import geopandas as gpd
    import rasterio
    from shapely.geometry import box

    from reefcensus.segment.data import rasterise_polygons

    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    with rasterio.open(f"{folder}/mosaic.tif") as ds:
        left, top, res = ds.bounds.left, ds.bounds.top, ds.res[0]
        crs = ds.crs
    square = box(left + 10 * res, top - 30 * res, left + 20 * res, top - 10 * res)
    gpd.GeoDataFrame(geometry=[square], crs=crs).to_file(tmp_path / "kelp.gpkg")
    m = rasterise_polygons(tmp_path / "kelp.gpkg", f"{folder}/mosaic.tif")
    assert m.sum() == 10 * 20 and m[10:30, 10:20].all()


def test_segment_commands(world, tmp_path):
    from typer.testing import CliRunner

    from reefcensus.cli import app

    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    common = ["--mosaic", f"{folder}/mosaic.tif", "--dem", f"{folder}/dem.tif"]
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "segment",
            "train",
            *common,
            "--mask",
            f"{folder}/truth/kelp_mask.tif",
            "--model",
            "wnet",
            "--features",
            "4,8",
            "--tile-size",
            "64",
            "--block-tiles",
            "1",
            "--epochs",
            "1",
            "-o",
            str(tmp_path / "w.pt"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert sum(s["split"].values()) == s["tiles"]["tiles"] - s["tiles"]["skipped_nodata"]
    r = runner.invoke(
        app,
        [
            "segment",
            "predict",
            str(tmp_path / "w.pt"),
            *common,
            "-o",
            str(tmp_path / "pred"),
            "--tile-size",
            "64",
            "--quadrat-m",
            "1",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    p = json.loads(r.stdout)
    assert 0 <= p["cover"] <= 1 and p["quadrats"] > 0
    for name in ("cover_probability.tif", "cover_mask.tif", "cover_quadrats.csv", "overlay.png"):
        assert (tmp_path / "pred" / name).exists()
    r = runner.invoke(
        app,
        [
            "segment",
            "evaluate",
            str(tmp_path / "w.pt"),
            *common,
            "--mask",
            f"{folder}/truth/kelp_mask.tif",
            "--tile-size",
            "64",
            "--plot",
            str(tmp_path / "iou.png"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    assert 0 <= json.loads(r.stdout)["iou"] <= 1
    r = runner.invoke(app, ["segment", "train", *common, "-o", str(tmp_path / "x.pt")])
    assert r.exit_code == 2 and "exactly one of --mask and --polygons" in r.output


_KILLED_MID_SEGMENTATION = """
import os, signal, sys
import numpy as np
from reefcensus.segment.data import TileReader
from reefcensus.segment.predict import predict_raster
folder, out, scratch = sys.argv[1:4]
calls = []
def predict(tiles):
    calls.append(1)
    if len(calls) == 2:
        os.kill(os.getpid(), signal.SIGKILL)  # kill -9 in the middle of the mosaic
    return np.full((len(tiles), 64, 64), 0.37, np.float32)
with TileReader(f"{folder}/mosaic.tif", f"{folder}/dem.tif") as reader:
    predict_raster(predict, reader, f"{out}/p.tif", tile_size=64, overlap_px=24,
                   show_progress=False, scratch_dir=scratch)
"""


def test_kill_during_segmentation_leaves_scratch_only_in_the_run_folder(world, tmp_path):
    """Issue 16, item 10: kill -9 left acc.npy, w.npy, v.npy in the system temp folder."""
    import os
    import subprocess
    import sys

    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    system_tmp, scratch = tmp_path / "system-tmp", tmp_path / "run" / ".state" / "scratch"
    system_tmp.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", _KILLED_MID_SEGMENTATION, folder, str(tmp_path), str(scratch)],
        env={**os.environ, "TMPDIR": str(system_tmp)},
        timeout=120,
    )
    assert proc.returncode == -9
    assert list(system_tmp.iterdir()) == []
    assert sorted(p.name for p in scratch.iterdir()) == ["acc.npy", "v.npy", "w.npy"]
    with TileReader(f"{folder}/mosaic.tif", f"{folder}/dem.tif") as reader:  # the resumed run
        predict_raster(
            lambda tiles: np.full((len(tiles), 64, 64), 0.37, np.float32),
            reader,
            tmp_path / "p.tif",
            tile_size=64,
            overlap_px=24,
            show_progress=False,
            scratch_dir=scratch,
        )
    assert list(scratch.iterdir()) == [] and (tmp_path / "p.tif").exists()
