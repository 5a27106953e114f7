"""Aligned mosaic + DEM tiles with masks for segmentation, and the spatial split.

A tile is read from the mosaic by a rasterio window; the DEM is read over the same ground
bounds and resampled (bilinear) to the tile's pixels, then normalised per tile:

- ``local-min``: height above the tile's lowest valid cell (thesis),
- ``detrend``: height above the tile's best-fit plane (removes the reef's slope).

Masks come from a label raster on the mosaic grid, or from polygons (GeoPackage) rasterised
to it.  The train/validation/test split is *spatial*: tiles are grouped in square blocks of
the survey and whole blocks are assigned (thesis 60/20/20), so neighbouring tiles do not
leak between the sets.  Tiles without data are skipped and counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from reefcensus.detect.data import tile_grid
from reefcensus.errors import InputError

DEM_NORMALISATIONS = ("local-min", "detrend")


@dataclass(kw_only=True, eq=False)
class Tile:
    """image: (3, H, W) float32 in [0, 1]; dem: (1, H, W) float32 metres (normalised);
    mask: (H, W) uint8 class (255 = no data); valid: (H, W) bool."""

    col: int
    row: int
    image: np.ndarray
    dem: np.ndarray
    mask: np.ndarray | None
    valid: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def truth(self) -> np.ndarray:
        """The mask; an error if the tile has none."""
        if self.mask is None:
            raise ValueError(f"tile {self.key} has no mask")
        return self.mask

    @property
    def key(self) -> str:
        return f"c{self.col}_r{self.row}"

    def cover(self) -> float:
        """Share of valid pixels of class 1 (the organism)."""
        if self.mask is None or not self.valid.any():
            return float("nan")
        return float((self.mask[self.valid] == 1).mean())


def normalise_dem(dem: np.ndarray, valid: np.ndarray, how: str = "local-min") -> np.ndarray:
    """Per-tile DEM normalisation (see module docstring); invalid cells become 0."""
    if how not in DEM_NORMALISATIONS:
        raise ValueError(f"unknown DEM normalisation '{how}' (one of {DEM_NORMALISATIONS})")
    out = np.zeros_like(dem, dtype=np.float32)
    ok = valid & np.isfinite(dem)
    if not ok.any():
        return out
    if how == "local-min":
        out[ok] = dem[ok] - dem[ok].min()
    else:
        rr, cc = np.nonzero(ok)
        a = np.column_stack([cc, rr, np.ones(len(rr))]).astype(float)
        coef, *_ = np.linalg.lstsq(a, dem[ok].astype(float), rcond=None)
        out[ok] = dem[ok] - a @ coef
    return out


def rasterise_polygons(polygons: str | PathLike[str], like: str | PathLike[str]) -> np.ndarray:
    """Polygons (a GeoPackage or any vector file) burnt as class 1 on ``like``'s grid."""
    import geopandas as gpd
    import rasterio
    from rasterio import features

    gdf = gpd.read_file(polygons)
    with rasterio.open(like) as ds:
        if gdf.crs is not None and ds.crs is not None and gdf.crs != ds.crs:
            gdf = gdf.to_crs(ds.crs)
        shapes = [(g, 1) for g in gdf.geometry if g is not None and not g.is_empty]
        return features.rasterize(
            shapes, out_shape=(ds.height, ds.width), transform=ds.transform, dtype="uint8"
        )


class TileReader:
    """Reads aligned tiles of a mosaic, its DEM and (optionally) a mask raster or array."""

    def __init__(
        self,
        mosaic: str | PathLike[str],
        dem: str | PathLike[str],
        *,
        mask: str | PathLike[str] | np.ndarray | None = None,
        dem_normalisation: str = "local-min",
    ) -> None:
        import rasterio

        self.mosaic_path, self.dem_path = Path(mosaic), Path(dem)
        self.ds = rasterio.open(self.mosaic_path)
        if self.ds.count < 3:
            raise InputError(mosaic, f"{self.ds.count} band(s)", expected="an RGB GeoTIFF")
        self.dem = rasterio.open(self.dem_path)
        if self.dem.crs != self.ds.crs:
            raise InputError(
                dem,
                f"DEM CRS {self.dem.crs} differs from the mosaic's {self.ds.crs}",
                field="crs",
                expected="the mosaic's CRS",
            )
        self.mask_ds = None
        self.mask_array = None
        if isinstance(mask, np.ndarray):
            self.mask_array = mask
        elif mask is not None:
            self.mask_ds = rasterio.open(mask)
            if (self.mask_ds.width, self.mask_ds.height) != (self.ds.width, self.ds.height):
                raise InputError(
                    mask,
                    f"mask is {self.mask_ds.width} x {self.mask_ds.height} px, the mosaic "
                    f"{self.ds.width} x {self.ds.height}",
                    expected="a label raster on the mosaic grid (or polygons)",
                )
        if dem_normalisation not in DEM_NORMALISATIONS:
            raise ValueError(f"dem_normalisation must be one of {DEM_NORMALISATIONS}")
        self.dem_normalisation = dem_normalisation
        self.width, self.height = self.ds.width, self.ds.height
        self.transform, self.crs = self.ds.transform, self.ds.crs

    def close(self) -> None:
        for d in (self.ds, self.dem, self.mask_ds):
            if d is not None:
                d.close()

    def __enter__(self) -> TileReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def read(self, col: int, row: int, size: int) -> Tile:
        from rasterio.enums import Resampling
        from rasterio.windows import Window, bounds, from_bounds

        from reefcensus.formats.geotiff import read_window

        w = Window(col, row, size, size)
        # a corrupt tile of the mosaic is an error naming its window, not a traceback
        rgb = read_window(self.ds, w, indexes=[1, 2, 3], boundless=True, fill_value=0)
        valid = self.ds.read_masks(1, window=w, boundless=True) > 0
        b = bounds(w, self.transform)
        dw = from_bounds(*b, transform=self.dem.transform)
        dem = self.dem.read(
            1,
            window=dw,
            out_shape=(size, size),
            boundless=True,
            masked=True,
            resampling=Resampling.bilinear,
            fill_value=self.dem.nodata or 0,
        )
        dem_valid = ~np.ma.getmaskarray(dem)
        valid &= dem_valid
        dem_n = normalise_dem(
            np.ma.filled(dem, np.nan).astype(np.float32), valid, self.dem_normalisation
        )
        mask = None
        if self.mask_ds is not None:
            mask = self.mask_ds.read(1, window=w, boundless=True, fill_value=255)
        elif self.mask_array is not None:
            mask = np.full((size, size), 255, np.uint8)
            sub = self.mask_array[row : row + size, col : col + size]
            mask[: sub.shape[0], : sub.shape[1]] = sub
        if mask is not None:
            mask = np.where(valid, mask, 255).astype(np.uint8)
        return Tile(
            col=col,
            row=row,
            image=(rgb.astype(np.float32) / 255.0),
            dem=dem_n[None],
            mask=mask,
            valid=valid,
        )

    def tiles(
        self, size: int, overlap: int = 0, *, min_valid: float = 0.5
    ) -> tuple[list[Tile], dict]:
        """Every tile with at least ``min_valid`` valid pixels; counts of those skipped."""
        out, skipped = [], 0
        for c, r in tile_grid(self.width, self.height, size, overlap):
            t = self.read(c, r, size)
            if t.valid.mean() < min_valid:
                skipped += 1
                continue
            out.append(t)
        return out, {"tiles": len(out) + skipped, "skipped_nodata": skipped}


def spatial_split(
    tiles: Sequence[Tile],
    *,
    block_px: int,
    fractions: tuple[float, float, float] = (0.6, 0.2, 0.2),
    seed: int = 0,
) -> dict[str, list[Tile]]:
    """Train/validation/test sets of whole spatial blocks (``block_px`` square, in mosaic
    pixels, by tile origin); block shares as close to ``fractions`` as the blocks allow."""
    if not np.isclose(sum(fractions), 1) or min(fractions) < 0:
        raise ValueError(f"fractions must be non-negative and sum to 1, got {fractions}")
    block = {id(t): (t.col // block_px, t.row // block_px) for t in tiles}
    keys = sorted(set(block.values()))
    order = np.random.default_rng(seed).permutation(len(keys))
    n = len(keys)
    n_train = max(1, round(fractions[0] * n))
    n_val = round(fractions[1] * n) if n - n_train > 1 else 0
    assign = {}
    for rank, k in enumerate(order):
        assign[keys[k]] = "train" if rank < n_train else "val" if rank < n_train + n_val else "test"
    out: dict[str, list[Tile]] = {"train": [], "val": [], "test": []}
    for t in tiles:
        out[assign[block[id(t)]]].append(t)
    return out
