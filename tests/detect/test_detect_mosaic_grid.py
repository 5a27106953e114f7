"""Which mosaic tiles hold data (``detect.mosaic_grid``): a sparse GeoTIFF is answered from
its stored blocks, a dense one from the coarse mask, and both agree with the pixels."""

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin
from rasterio.windows import Window

from reefcensus.detect.data import tile_offsets
from reefcensus.detect.mosaic_grid import data_tiles, stored_blocks


def _mosaic(path, *, sparse: bool, nodata: float | None = 0):
    """1,024 x 768 px, 128 px blocks; data (value 99) only in the block at rows 256-383,
    cols 640-767, and one valid pixel at (row 700, col 10)."""
    img = np.zeros((3, 768, 1024), np.uint8)
    img[:, 256:384, 640:768] = 99
    img[:, 700, 10] = 99
    with rasterio.open(
        path, "w", driver="GTiff", width=1024, height=768, count=3, dtype="uint8",
        crs="EPSG:32755", transform=from_origin(0, 0, 1, 1), nodata=nodata, tiled=True,
        blockxsize=128, blockysize=128, SPARSE_OK=sparse,
    ) as ds:  # fmt: skip
        if sparse:  # write only the blocks that hold data: the others are left out
            for r, c in ((256, 640), (640, 0)):
                ds.write(img[:, r : r + 128, c : c + 128], window=Window(c, r, 128, 128))
        else:
            ds.write(img)
    return img


def _truth(img, cols, rows, tile):
    valid = img.any(axis=0)
    return np.array([[valid[r : r + tile, c : c + tile].any() for c in cols] for r in rows])


@pytest.mark.parametrize("sparse", [True, False])
def test_tiles_with_data_match_the_pixels(tmp_path, sparse):
    img = _mosaic(tmp_path / "m.tif", sparse=sparse)
    cols, rows = tile_offsets(1024, 192, 64), tile_offsets(768, 192, 64)
    with rasterio.open(tmp_path / "m.tif") as ds:
        blocks = stored_blocks(ds)
        flags = data_tiles(ds, cols, rows, 192)
    truth = _truth(img, cols, rows, 192)
    if sparse:  # two of 48 blocks stored; a tile over a stored block may still be all nodata
        assert blocks is not None and blocks.sum() == 2 and blocks[2, 5] and blocks[5, 0]
        assert (flags >= truth).all() and flags.sum() <= truth.sum() + 4
    else:  # every block stored: the coarse mask, exact to the pixel
        assert blocks is not None and blocks.all()
        assert (flags == truth).all()
    assert truth.any() and not truth.all()


def test_blocks_left_out_of_a_file_without_nodata_are_data(tmp_path):
    _mosaic(tmp_path / "m.tif", sparse=True, nodata=None)
    with rasterio.open(tmp_path / "m.tif") as ds:
        assert stored_blocks(ds) is None  # GDAL reads them as zeros, which are valid pixels
        assert data_tiles(ds, [0, 512], [0, 384], 256).all()
