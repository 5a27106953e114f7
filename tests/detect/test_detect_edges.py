"""Tiled mosaic inference at the mosaic's edges and under its mask (issue 20, items 10-11):
tiles start on the detector's stride, so tiling finds what one pass over the whole mosaic
finds; detections centred on masked pixels go to the rejected table."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

torch = pytest.importorskip("torch")

from reefcensus.detect.data import tile_offsets  # noqa: E402
from reefcensus.detect.model import DetectorSpec  # noqa: E402
from reefcensus.detect.predict import (  # noqa: E402
    MASKED_REASON,
    Detector,
    _table,
    feature_stride,
    predict_arrays,
    predict_mosaic,
    predict_mosaic_rejected,
)

BOX = ["xmin", "ymin", "xmax", "ymax"]


def test_aligned_tiles_start_on_the_stride_and_pad_the_last_one():
    assert tile_offsets(1000, 256, 64, align=32) == [0, 192, 384, 576, 768]
    # a step of 80 is not a multiple of 32: it becomes 64 (more overlap, never less)
    starts = tile_offsets(1000, 128, 48, align=32)
    assert starts[:3] == [0, 64, 128] and starts[-1] == 896
    assert all(s % 32 == 0 for s in starts) and starts[-1] + 128 >= 1000
    assert tile_offsets(200, 256, 64, align=64) == [0]
    with pytest.raises(ValueError, match="align"):
        tile_offsets(1000, 64, 16, align=128)


@pytest.fixture(scope="module")
def demo_detector() -> Detector:
    return Detector.load("demo")


def test_the_demo_detector_is_aligned_to_its_pooled_stride_64(demo_detector):
    assert feature_stride(demo_detector) == 64


@pytest.fixture(scope="module")
def urchin_mosaic(tmp_path_factory):
    """A rendered 3 m plot at 1 cm (300 x 300 px: no side a multiple of 64), 37 urchins."""
    from reefcensus.simulate.world import WorldConfig, simulate_world

    cfg = WorldConfig(
        size_m=3.0,
        mosaic_resolution_m=0.01,
        image_width=64,
        image_height=48,
        focal_px=60.0,
        urchin_density_per_m2=4.0,
        lobster_density_per_m2=0.0,
        line_spacing_m=1.5,
        speed_m_per_s=1.0,
        quadrat_m=1.0,
        n_ledges_per_100m2=0.0,
    )
    out = tmp_path_factory.mktemp("urchins")
    simulate_world(out, cfg, seed=1, show_progress=False)
    return out / "mosaic.tif"


def _nearest_box_distance(a: pd.DataFrame, b: pd.DataFrame) -> np.ndarray:
    """For each box of ``a``, the largest coordinate difference (px) to the closest box of
    the same label in ``b`` (inf when ``b`` has none)."""
    out = []
    for r in a.itertuples(index=False):
        cand = b.loc[b["label"] == r.label, BOX].to_numpy(float)
        mine = np.array([r.xmin, r.ymin, r.xmax, r.ymax])
        out.append(np.abs(cand - mine).max(axis=1).min() if len(cand) else np.inf)
    return np.array(out)


@pytest.mark.parametrize(("tile", "overlap", "step"), [(256, 128, 128), (192, 100, 64)])
def test_tiled_and_whole_mosaic_predictions_agree_within_a_pixel(
    demo_detector, urchin_mosaic, tile, overlap, step
):
    import rasterio

    det = demo_detector
    with rasterio.open(urchin_mosaic) as ds:
        rgb = np.moveaxis(ds.read([1, 2, 3]), 0, -1)
    whole = _table(predict_arrays(det, [rgb], score_threshold=0.2), ["m"], det.labels)
    tiled, summary = predict_mosaic(
        det,
        urchin_mosaic,
        tile_size=tile,
        overlap_px=overlap,
        score_threshold=0.2,
        show_progress=False,
    )
    assert summary["align_px"] == 64 and summary["step_px"] == step
    sure_whole, sure_tiled = whole[whole["score"] >= 0.5], tiled[tiled["score"] >= 0.5]
    assert len(sure_whole) >= 20  # the demo detector finds the urchins in one pass
    # every confident box of either pass is within a pixel of a box of the other (scored
    # at least 0.2 there, so a score that straddles 0.5 is no failure)
    assert _nearest_box_distance(sure_whole, tiled).max() <= 1.0
    assert _nearest_box_distance(sure_tiled, whole).max() <= 1.0


# --------------------------------------------------------------------------- masks
class _BrightSquareModel(torch.nn.Module):
    """Every connected bright blob is a detection (score 0.9): isolates the tiler."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))

    def forward(self, images):
        from scipy import ndimage

        out = []
        for im in images:
            lab, n = ndimage.label((im.mean(0) > 0.7).cpu().numpy())
            b = [[s[1].start, s[0].start, s[1].stop, s[0].stop] for s in ndimage.find_objects(lab)]
            out.append(
                {
                    "boxes": torch.tensor(b, dtype=torch.float32).reshape(-1, 4),
                    "scores": torch.full((n,), 0.9),
                    "labels": torch.zeros(n, dtype=torch.int64),
                }
            )
        return out


SQUARES = [(20, 20), (150, 40), (60, 200), (250, 230), (180, 150)]  # (col, row) of 16 px squares


def _masked_mosaic(path, kind: str) -> np.ndarray:
    """A 300 x 300 GeoTIFF with bright squares on texture; the left 100 columns are masked
    (alpha 0, internal mask 0, or nodata) while their RGB is *not* black.  Returns which
    squares are under the mask."""
    import rasterio
    from rasterio.transform import from_origin

    rng = np.random.default_rng(0)
    img = rng.integers(20, 60, size=(3, 300, 300)).astype(np.uint8)
    for c, r in SQUARES:
        img[:, r : r + 16, c : c + 16] = 230
    valid = np.ones((300, 300), bool)
    valid[:, :100] = False
    profile = dict(
        driver="GTiff",
        width=300,
        height=300,
        dtype="uint8",
        crs="EPSG:32755",
        transform=from_origin(500000.0, 8000000.0, 0.01, 0.01),
    )
    if kind == "alpha":
        with rasterio.open(path, "w", count=4, photometric="RGB", alpha="YES", **profile) as ds:
            ds.write(np.concatenate([img, (valid * 255).astype(np.uint8)[None]]))
    elif kind == "internal mask":
        with (
            rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True),
            rasterio.open(path, "w", count=3, **profile) as ds,
        ):
            ds.write(img)
            ds.write_mask(valid)
    else:  # nodata: a nodata value marks single pixels, so hollow squares (rings) left
        # of column 100 have a nodata centre, the solid ones right of it do not
        for c, r in SQUARES:
            if c + 8 < 100:
                img[:, r + 4 : r + 12, c + 4 : c + 12] = 7
        with rasterio.open(path, "w", count=3, nodata=7, **profile) as ds:
            ds.write(img)
    return np.array([c + 8 < 100 for c, _ in SQUARES])


@pytest.mark.parametrize("kind", ["alpha", "internal mask", "nodata"])
def test_detections_centred_under_the_mask_are_rejected(tmp_path, kind):
    import rasterio

    under = _masked_mosaic(tmp_path / "m.tif", kind)
    if kind != "nodata":  # the mask really is there and the RGB under it is not black
        with rasterio.open(tmp_path / "m.tif") as ds:
            assert not ds.dataset_mask()[:, :100].any() and ds.read(1)[:, :100].max() == 230
    det = Detector(_BrightSquareModel(), DetectorSpec(labels=("urchin",), tile_size=128))
    kept, rejected, summary = predict_mosaic_rejected(
        det, tmp_path / "m.tif", overlap_px=32, show_progress=False
    )
    assert len(kept) == (~under).sum() and len(rejected) == under.sum() > 0
    assert (kept["u"] >= 100).all() and (rejected["u"] < 100).all()
    assert (rejected["reason"] == MASKED_REASON).all()
    assert summary["rejected_masked"] == len(rejected)
    assert kept["detection_id"].tolist() == list(range(len(kept)))
    # predict_mosaic returns the kept table alone
    alone, _ = predict_mosaic(det, tmp_path / "m.tif", overlap_px=32, show_progress=False)
    pd.testing.assert_frame_equal(alone, kept)
