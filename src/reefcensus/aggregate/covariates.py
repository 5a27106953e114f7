"""Habitat covariates of the bayes model's density (:mod:`.density`): rasters read, checked
against the image footprints, and sampled.

A covariate is a band of a GeoTIFF (``complexity.tif``, ``cover.tif:2``: band 2).  Only the
window over the footprints is read.  Each covariate is standardised over the raster cells
whose centres the images saw (inside the union of the footprints): ``z = (v - mean) / sd``,
so a coefficient is the change of ``ln ρ`` per standard deviation of the habitat the survey
saw.  Refused with one error each: a raster not found or not readable, a band out of range,
a CRS other than the detections', a rotated raster, footprints beyond the raster, nodata
cells inside the footprints (how many, and where: the model needs the habitat wherever an
animal could have been seen), a covariate constant over the footprints.

Conventions: GeoTIFF affine transforms map pixel corners; cell ``(row, col)``'s centre is
``transform * (col + 0.5, row + 0.5)``; a position takes the value of the cell it falls in
(nearest cell at the window's edge).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from reefcensus.errors import InputError

#: cells of the footprints' union sampled for the habitat of the whole survey (``R(b)`` of
#: :mod:`.density`)
CELL_SAMPLE = 4096


def parse_covariate(spec: str) -> tuple[str, int]:
    """``"cover.tif:2"`` -> ``("cover.tif", 2)``; ``"cover.tif"`` -> band 1."""
    head, sep, tail = spec.rpartition(":")
    if sep and tail.isdigit() and head:
        return head, int(tail)
    return spec, 1


@dataclass(frozen=True)
class CovariateRaster:
    """One covariate: its ``values`` (H, W) over the window read (NaN: nodata), the
    window's affine ``transform`` (a, b, c, d, e, f), and its mean and s.d. over the cells
    inside the footprints."""

    name: str
    path: str
    band: int
    values: np.ndarray
    transform: tuple[float, float, float, float, float, float]
    mean: float
    sd: float

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the cells at ``x, y`` (clamped to the window)."""
        a, _, c, _, e, f = self.transform
        h, w = self.values.shape
        col = np.clip(np.floor((np.asarray(x, float) - c) / a), 0, w - 1).astype(np.int64)
        row = np.clip(np.floor((np.asarray(y, float) - f) / e), 0, h - 1).astype(np.int64)
        return row, col

    def at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The raw values at ``x, y`` (NaN where nodata)."""
        row, col = self.cell_of(x, y)
        return self.values[row, col]


@dataclass(frozen=True)
class DensityCovariates:
    """The covariates of the density, standardised over the footprints."""

    rasters: tuple[CovariateRaster, ...]

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.rasters]

    def standardised(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, int]:
        """``(z (n, C), nodata)``: the standardised covariates at ``x, y``; a position on a
        nodata cell (outside the footprints: inside them there is none) takes the mean
        habitat (z = 0), and ``nodata`` counts them."""
        z = np.column_stack([(r.at(x, y) - r.mean) / r.sd for r in self.rasters])
        bad = ~np.isfinite(z)
        z[bad] = 0.0
        return z, int(bad.any(axis=1).sum())

    def cells(self, boxes: tuple[np.ndarray, ...], size: int, seed: int) -> np.ndarray:
        """The standardised covariates (size, C) at ``size`` cells drawn (seeded) from the
        first raster's cells inside the union of ``boxes`` (xmin, ymin, xmax, ymax)."""
        first = self.rasters[0]
        rows, cols = np.nonzero(union_mask(first.transform, first.values.shape, boxes))
        if not len(rows):
            return np.zeros((0, len(self.rasters)))
        pick = np.random.default_rng(seed).integers(0, len(rows), size)
        a, _, c, _, e, f = first.transform
        x = c + (cols[pick] + 0.5) * a
        y = f + (rows[pick] + 0.5) * e
        return self.standardised(x, y)[0]

    def record(self) -> list[dict[str, Any]]:
        return [
            {"name": r.name, "path": r.path, "band": r.band, "mean": r.mean, "sd": r.sd}
            for r in self.rasters
        ]


def union_mask(
    transform: tuple[float, ...], shape: tuple[int, int], boxes: tuple[np.ndarray, ...]
) -> np.ndarray:
    """(H, W) bool: the cells whose centres are inside any of the axis-aligned ``boxes``
    (``(xmin, ymin, xmax, ymax)`` arrays; a north-up grid, ``e < 0``)."""
    a, _, c, _, e, f = transform
    h, w = shape
    x0, y0, x1, y1 = (np.asarray(b, float) for b in boxes)
    c0 = np.clip(np.ceil((x0 - c) / a - 0.5), 0, w).astype(np.int64)
    c1 = np.clip(np.floor((x1 - c) / a - 0.5), -1, w - 1).astype(np.int64)
    r0 = np.clip(np.ceil((y1 - f) / e - 0.5), 0, h).astype(np.int64)
    r1 = np.clip(np.floor((y0 - f) / e - 0.5), -1, h - 1).astype(np.int64)
    ok = (c1 >= c0) & (r1 >= r0)
    c0, c1, r0, r1 = c0[ok], c1[ok] + 1, r0[ok], r1[ok] + 1
    diff = np.zeros((h + 1, w + 1), dtype=np.int64)
    np.add.at(diff, (r0, c0), 1)
    np.add.at(diff, (r0, c1), -1)
    np.add.at(diff, (r1, c0), -1)
    np.add.at(diff, (r1, c1), 1)
    return np.cumsum(np.cumsum(diff, axis=0), axis=1)[:h, :w] > 0


def _same_crs(a: Any, b: str) -> bool:
    from pyproj import CRS

    return CRS.from_user_input(a.to_wkt()) == CRS.from_user_input(b)


def _open_band(path: Path, band: int, spec: str, field: str):
    import rasterio

    if not path.is_file():
        raise InputError(
            path, "covariate raster not found", field=field, expected="a GeoTIFF (FILE.tif[:band])"
        )
    try:
        ds = rasterio.open(path)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(
            path, f"not a readable raster ({exc})", field=field, expected="a GeoTIFF"
        ) from None
    if not 1 <= band <= ds.count:
        ds.close()
        raise InputError(
            path,
            f"band {band} out of range ({spec!r}): the raster has {ds.count} band(s)",
            field=field,
            expected=f"a band 1..{ds.count}",
        )
    t = ds.transform
    if t.b != 0 or t.d != 0 or t.e >= 0:
        ds.close()
        raise InputError(
            path, "a rotated or south-up raster", field=field, expected="a north-up GeoTIFF"
        )
    return ds


def _read_window(ds, boxes: tuple[np.ndarray, ...], path: Path, field: str):
    """The band's window over the footprints (values with NaN for nodata, transform);
    footprints beyond the raster refused."""
    from rasterio.windows import Window

    x0, y0, x1, y1 = boxes
    left, bottom, right, top = ds.bounds
    tol = 0.5 * max(abs(ds.transform.a), abs(ds.transform.e))
    beyond = (x0 < left - tol) | (x1 > right + tol) | (y0 < bottom - tol) | (y1 > top + tol)
    if beyond.any():
        i = int(np.flatnonzero(beyond)[0])
        raise InputError(
            path,
            f"{int(beyond.sum())} of {len(x0)} image footprints reach beyond the raster "
            f"(x {left:.2f}-{right:.2f}, y {bottom:.2f}-{top:.2f}); the first: x "
            f"{x0[i]:.2f}-{x1[i]:.2f}, y {y0[i]:.2f}-{y1[i]:.2f}",
            field="footprints",
            expected="a covariate raster covering every image footprint (the same CRS)",
        )
    inv = ~ds.transform
    c_lo, r_lo = inv * (float(x0.min()), float(y1.max()))
    c_hi, r_hi = inv * (float(x1.max()), float(y0.min()))
    c_lo, r_lo = max(int(np.floor(c_lo)) - 1, 0), max(int(np.floor(r_lo)) - 1, 0)
    c_hi, r_hi = min(int(np.ceil(c_hi)) + 1, ds.width), min(int(np.ceil(r_hi)) + 1, ds.height)
    window = Window(c_lo, r_lo, c_hi - c_lo, r_hi - r_lo)
    return window, ds.window_transform(window)


def load_covariates(
    specs: list[str],
    footprints: Any,
    *,
    crs: str | None = None,
    base: Path | None = None,
    field: str = "density_covariates",
) -> DensityCovariates:
    """The covariates ``specs`` (``FILE.tif[:band]``, relative to ``base``) over the image
    ``footprints`` (``xmin, ymin, xmax, ymax``, world frame), read and checked (module doc);
    ``crs``: the detections' CRS, where known (a raster in another is refused)."""
    boxes = tuple(footprints[c].to_numpy(float) for c in ("xmin", "ymin", "xmax", "ymax"))
    good = np.all([np.isfinite(b) for b in boxes], axis=0)
    good &= (boxes[2] > boxes[0]) & (boxes[3] > boxes[1])
    boxes = tuple(b[good] for b in boxes)
    rasters = []
    stems = [Path(parse_covariate(s)[0]).stem for s in specs]
    for spec, stem in zip(specs, stems, strict=True):
        name, band = parse_covariate(spec)
        path = Path(name)
        if not path.is_absolute() and base is not None:
            path = base / path
        with _open_band(path, band, spec, field) as ds:
            if crs is not None and ds.crs is not None and not _same_crs(ds.crs, crs):
                raise InputError(
                    path,
                    f"the raster's CRS ({ds.crs.to_string()}) is not the detections' ({crs})",
                    field=field,
                    expected="a covariate raster in the detections' CRS (reproject it, e.g. "
                    "gdalwarp -t_srs)",
                )
            window, transform = _read_window(ds, boxes, path, field)
            data = ds.read(band, window=window, masked=True).astype(float)
            count = ds.count
        values = np.ma.filled(data, np.nan)
        t = (transform.a, transform.b, transform.c, transform.d, transform.e, transform.f)
        inside = union_mask(t, values.shape, boxes)
        bad = inside & ~np.isfinite(values)
        if bad.any():
            rows, cols = np.nonzero(bad)
            xs = t[2] + (cols + 0.5) * t[0]
            ys = t[5] + (rows + 0.5) * t[4]
            raise InputError(
                path,
                f"{int(bad.sum())} nodata cell(s) of band {band} inside the image footprints "
                f"(of {int(inside.sum())}; the first at x {xs[0]:.2f}, y {ys[0]:.2f}; all "
                f"within x {xs.min():.2f}-{xs.max():.2f}, y {ys.min():.2f}-{ys.max():.2f})",
                field=field,
                expected="a value in every cell the images saw: fill the gaps (e.g. "
                "gdal_fillnodata) or leave the images over them out of the footprints",
            )
        seen = values[inside]
        sd = float(seen.std()) if len(seen) else 0.0
        if not sd > 0:
            raise InputError(
                path,
                f"band {band} is constant over the image footprints ({len(seen)} cells)",
                field=field,
                expected="a covariate that varies where the images looked",
            )
        label = stem if stems.count(stem) == 1 else Path(name).as_posix()
        if count > 1 or band != 1:
            label = f"{label}:{band}"
        rasters.append(
            CovariateRaster(
                name=label,
                path=str(path),
                band=band,
                values=values,
                transform=t,
                mean=float(seen.mean()),
                sd=sd,
            )
        )
    return DensityCovariates(tuple(rasters))


#: random walkers of the effective area (as the homogeneous model's) and the images they
#: follow (the survey's first ones)
WALKERS = 4096
WALKED_IMAGES = 5000


def habitat_inputs(
    covariates: Any,
    det_z: np.ndarray,
    img_t: np.ndarray,
    boxes: tuple[np.ndarray, ...],
    sigma2: float,
    grid: np.ndarray,
    seed: int,
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """``(aeff (1, G), habitat)``: the homogeneous effective area and the sampler's habitat
    tuple (:func:`reefcensus.aggregate.sampler.gibbs_walk`) for detections of covariates
    ``det_z`` (n, C), from the walkers of the homogeneous model (same seed, images and
    margin: at b = 0 the same area)."""
    from reefcensus.aggregate import sampler
    from reefcensus.aggregate.density import COEFFICIENT_PRIOR_SD

    w = min(len(img_t), WALKED_IMAGES)
    span = max(float(img_t[w - 1] - img_t[0]), 1.0)
    walked = tuple(b[:w] for b in boxes)
    acc, fx, fy, area = sampler.walker_visits(
        img_t[:w], walked, sigma2, grid, WALKERS, seed, min(3.0 * np.sqrt(sigma2 * span), 10.0)
    )
    scale = len(img_t) / w
    aeff = (area * acc.mean(axis=0) * scale)[None]
    seen = np.isfinite(fx)  # walkers never inside a footprint weigh nothing
    walk_z = covariates.standardised(fx[seen], fy[seen])[0]
    walk_acc = acc[seen] * (area * scale / WALKERS)
    n_cov = det_z.shape[1]
    # the footprints' habitat: M(b), the mean of e^{b z} (the density prior's), and where
    # the walkers followed only the first images, R(b) (the habitat of the others)
    cells_all = covariates.cells(boxes, CELL_SAMPLE, seed)
    cells_walked = np.zeros((0, n_cov))
    if w < len(img_t):
        cells_walked = covariates.cells(walked, CELL_SAMPLE, seed + 1)
    habitat = (
        np.ascontiguousarray(det_z, dtype=float),
        np.ascontiguousarray(walk_z, dtype=float),
        np.ascontiguousarray(walk_acc),
        cells_all,
        cells_walked,
        np.zeros(n_cov),
        np.array([COEFFICIENT_PRIOR_SD, 0.2]),
    )
    return aeff, habitat
