"""Issue 28, item 4: ``sdm_prediction.tif`` is a valid Cloud Optimised GeoTIFF.

rio-cogeo is not a dependency; the checks are those of its validator (and of GDAL's
``validate_cloud_optimized_geotiff.py``), read from the file's bytes: tiled, overviews where
the raster is larger than one tile, every IFD (the full resolution's and the overviews')
before the first tile's data, the overviews' data before the full resolution's, and GDAL's
COG header saying so."""

import struct
from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import from_origin

from reefcensus.analyse.sdm import predict_raster


class _Linear:
    """A model whose prediction is known: 0.5 * a - b."""

    def predict(self, frame):
        return 0.5 * frame["a"].to_numpy() - frame["b"].to_numpy()


def _ifds(path: Path) -> list[dict[int, list[int]]]:
    """Each IFD of a classic little- or big-endian TIFF: tag -> values (SHORT/LONG arrays),
    with the IFD's own offset under key -1."""
    data = path.read_bytes()
    end = "<" if data[:2] == b"II" else ">"
    assert struct.unpack(end + "H", data[2:4])[0] == 42, "not a classic TIFF"
    (offset,) = struct.unpack(end + "I", data[4:8])
    out = []
    sizes = {3: ("H", 2), 4: ("I", 4), 16: ("Q", 8)}
    while offset:
        (n,) = struct.unpack(end + "H", data[offset : offset + 2])
        tags: dict[int, list[int]] = {-1: [offset]}
        for k in range(n):
            entry = data[offset + 2 + 12 * k : offset + 14 + 12 * k]
            tag, typ, count = struct.unpack(end + "HHI", entry[:8])
            if typ not in sizes:
                continue
            fmt, size = sizes[typ]
            raw = entry[8:12]
            if count * size > 4:
                (where,) = struct.unpack(end + "I", raw)
                raw = data[where : where + count * size]
            tags[tag] = list(struct.unpack(end + fmt * count, raw[: count * size]))
        out.append(tags)
        (offset,) = struct.unpack(end + "I", data[offset + 2 + 12 * n : offset + 6 + 12 * n])
    return out


def assert_cloud_optimised(path: Path) -> None:
    header = path.read_bytes()[8:400]
    assert b"GDAL_STRUCTURAL_METADATA_SIZE" in header, "no COG header"
    assert b"LAYOUT=IFDS_BEFORE_DATA" in header and b"BLOCK_ORDER=ROW_MAJOR" in header
    with rasterio.open(path) as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
        assert ds.profile["tiled"]
        big = max(ds.width, ds.height) > ds.block_shapes[0][0]
        assert bool(ds.overviews(1)) == big  # down to one tile, as rio-cogeo asks
    ifds = _ifds(path)
    tile_offsets = [min(v for v in i[324] if v) for i in ifds]  # TileOffsets
    assert all(i[-1][0] < min(tile_offsets) for i in ifds), "an IFD after the data"
    assert all(322 in i and 323 in i for i in ifds), "an IFD is not tiled"
    if len(ifds) > 1:  # the smallest overview's data first, the full resolution's last
        assert tile_offsets == sorted(tile_offsets, reverse=True)


def _covariates(path: Path, size: int) -> np.ndarray:
    rng = np.random.default_rng(5)
    grid = rng.normal(size=(2, size, size)).astype("float32")
    grid[:, :3, :3] = np.nan  # no data in a corner
    with rasterio.open(
        path, "w", driver="GTiff", width=size, height=size, count=2, dtype="float32",
        crs="EPSG:32755", transform=from_origin(500_000, 6_000_000, 0.1, 0.1), nodata=np.nan,
    ) as ds:  # fmt: skip
        ds.write(grid)
        ds.set_band_description(1, "a")
        ds.set_band_description(2, "b")
    return grid


def test_the_prediction_raster_is_a_cloud_optimised_geotiff(tmp_path):
    """A raster of 1,100 px a side (three tiles, two overviews) and one smaller than a tile
    (no overview needed): both COGs, their values the model's, NaN where a covariate has no
    data, on the covariates' grid; no scratch file left beside them."""
    for size in (1100, 200):
        cov = tmp_path / f"cov{size}.tif"
        grid = _covariates(cov, size)
        out = tmp_path / f"pred{size}.tif"
        predict_raster(_Linear(), [str(cov)], ["a", "b"], str(out))
        assert_cloud_optimised(out)
        with rasterio.open(out) as ds, rasterio.open(cov) as src:
            got = ds.read(1)
            assert ds.transform == src.transform and ds.crs == src.crs
            assert np.isnan(ds.nodata) and ds.descriptions[0].startswith("habitat suitability")
            if size > 512:
                assert len(ds.overviews(1)) == 2
        want = (0.5 * grid[0] - grid[1]).astype("float32")
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f"cov{s}.tif" for s in (1100, 200)] + [f"pred{s}.tif" for s in (1100, 200)]
    )


def test_a_plain_tiled_geotiff_with_overviews_added_later_is_not_one(tmp_path):
    """The check fails on what the SDM stage wrote before (tiles, then overviews built into
    the finished file: their IFDs after the data, no COG header)."""
    from rasterio.enums import Resampling

    path = tmp_path / "old.tif"
    with rasterio.open(
        path, "w", driver="GTiff", width=1100, height=1100, count=1, dtype="float32",
        tiled=True, blockxsize=512, blockysize=512, crs="EPSG:32755",
        transform=from_origin(0, 110, 0.1, 0.1),
    ) as ds:  # fmt: skip
        ds.write(np.ones((1, 1100, 1100), "float32"))
        ds.build_overviews([2, 4], Resampling.average)
    try:
        assert_cloud_optimised(path)
    except AssertionError:
        return
    raise AssertionError("a GeoTIFF with overviews written after its data passed the check")
