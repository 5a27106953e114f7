"""Which tiles of a mosaic hold data, in memory that does not grow with the mosaic.

A survey mosaic is mostly nodata around the dive's track: a 100,000 x 100,000 px mosaic has
some 270,000 tiles of 256 px, of which a few thousand see the seafloor.  The tiles with data
are found without reading the pixels where the file can tell:

- a tiled, sparse GeoTIFF (GDAL's ``SPARSE_OK``) does not store blocks that are all nodata,
  and GDAL reads them as nodata: the stored blocks (``BLOCK_OFFSET_x_y`` in the ``TIFF``
  metadata domain) are the only places a tile can have data (:func:`stored_blocks`);
- otherwise (every block stored) the mask is read at 1/``scale`` resolution, exact to the
  pixel (one valid pixel marks its tile), one row of tiles at a time (a
  ``width / scale`` x ``tile / scale`` band), so no whole-mosaic array is ever made.

Either way the answer is conservative: a tile marked as having data whose pixels are all
masked is skipped when it is read (``predict_mosaic`` checks every tile it reads).
"""

from __future__ import annotations

import numpy as np
from rasterio.enums import MaskFlags, Resampling

from reefcensus.formats.geotiff import read_mask


def stored_blocks(ds) -> np.ndarray | None:
    """``(block rows, block cols)`` bool: which internal blocks of a tiled GeoTIFF are stored
    (in any band); None where that cannot be told (not a GeoTIFF, bands with other block
    shapes) or where a block left out would not read as masked (no nodata value and no alpha
    band: GDAL fills it with zeros, which are valid pixels)."""
    if ds.driver != "GTiff" or len(set(ds.block_shapes)) != 1:
        return None
    flags = ds.mask_flag_enums
    masked_when_absent = all(f == [MaskFlags.nodata] for f in flags) or any(
        MaskFlags.alpha in f for f in flags
    )
    if not masked_when_absent:
        return None
    bh, bw = ds.block_shapes[0]
    n_rows, n_cols = -(-ds.height // bh), -(-ds.width // bw)
    bands = [1] if ds.interleaving is not None and ds.interleaving.name == "pixel" else ds.indexes
    stored = np.zeros((n_rows, n_cols), dtype=bool)
    for band in bands:
        for i in range(n_rows):
            for j in range(n_cols):
                if not stored[i, j]:
                    offset = ds.get_tag_item(f"BLOCK_OFFSET_{j}_{i}", "TIFF", bidx=band)
                    stored[i, j] = offset not in (None, "", "0")
    return stored


def _any_in_ranges(flags: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """For each ``[lo, hi)`` (at least one element wide), whether ``flags`` has a True in it."""
    total = np.concatenate([[0], np.cumsum(flags, dtype=np.int64)])
    hi = np.maximum(hi, lo + 1)
    return total[hi] - total[lo] > 0


def data_tiles(ds, cols: list[int], rows: list[int], tile: int, *, scale: int = 8) -> np.ndarray:
    """``(len(rows), len(cols))`` bool: whether the tile at ``(cols[j], rows[i])`` (``tile``
    px square, cut at the raster's edge) may hold a valid pixel."""
    c0 = np.asarray(cols, dtype=np.int64)
    c1 = np.minimum(c0 + tile, ds.width)
    r0 = np.asarray(rows, dtype=np.int64)
    r1 = np.minimum(r0 + tile, ds.height)
    stored = stored_blocks(ds)
    if stored is not None and not stored.all():  # a sparse file: its blocks say where
        bh, bw = ds.block_shapes[0]
        # blocks under each tile: a 2-D prefix sum answers every tile at once
        total = np.zeros((stored.shape[0] + 1, stored.shape[1] + 1), dtype=np.int64)
        total[1:, 1:] = stored.cumsum(0).cumsum(1)
        i0, i1 = r0 // bh, (r1 - 1) // bh + 1
        j0, j1 = c0 // bw, (c1 - 1) // bw + 1
        count = (
            total[np.ix_(i1, j1)]
            - total[np.ix_(i0, j1)]
            - total[np.ix_(i1, j0)]
            + total[np.ix_(i0, j0)]
        )
        return count > 0
    from rasterio.windows import Window

    # one band of the mask per row of tiles, at 1/scale with average resampling: one valid
    # pixel of scale^2 averages to 255/64 = 4 > 0, so a cell is valid if any pixel under it is
    width_cells = max(1, -(-ds.width // scale))
    fx = ds.width / width_cells
    lo, hi = (c0 // fx).astype(np.int64), np.ceil(c1 / fx).astype(np.int64)
    out = np.zeros((len(rows), len(cols)), dtype=bool)
    for i, (a, b) in enumerate(zip(r0.tolist(), r1.tolist(), strict=True)):
        band = read_mask(
            ds,
            Window(0, a, ds.width, b - a),
            out_shape=(max(1, -(-(b - a) // scale)), width_cells),
            resampling=Resampling.average,
        )
        columns = np.asarray((band > 0).any(axis=0))
        out[i] = _any_in_ranges(columns, lo, np.minimum(hi, width_cells))
    return out


def tiles_with_data(ds, grid: list[tuple[int, int]], tile: int, *, scale: int = 8) -> list[bool]:
    """:func:`data_tiles` for a list of ``(col_off, row_off)`` tiles."""
    cols = sorted({c for c, _ in grid})
    rows = sorted({r for _, r in grid})
    flags = data_tiles(ds, cols, rows, tile, scale=scale)
    at_col = {c: j for j, c in enumerate(cols)}
    at_row = {r: i for i, r in enumerate(rows)}
    return [bool(flags[at_row[r], at_col[c]]) for c, r in grid]
