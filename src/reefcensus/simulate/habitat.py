"""Habitat covariates for the point-process simulator: smooth random fields over the
simulated region, and the animals' start density following them (issue 31).

Each covariate is a Gaussian random field (white noise smoothed by a Gaussian of s.d.
``habitat_scale_m``), standardised over the region (mean 0, s.d. 1: one unit is one standard
deviation of the habitat).  Animals start with density proportional to
``exp(Σ_c b_c z_c(x))`` (``b = habitat_effect``), so ``b_c`` is the change of the log density
per unit of covariate ``c``; they then walk keeping to the habitat (:func:`habitat_walk`, a
Metropolis walk whose stationary density is that one), so the density follows the habitat at
every time of the survey (a free random walk would smooth it by a few metres over a lobster
survey).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class HabitatRasters:
    """The covariates ``values`` (C, H, W) (row 0 at the top) over ``bounds`` (xmin, ymin,
    xmax, ymax), m; cells of ``cell_m``; ``effect`` the true b."""

    values: np.ndarray
    bounds: tuple[float, float, float, float]
    cell_m: float
    effect: tuple[float, ...]

    def start_weights(self) -> np.ndarray:
        """(H, W): the relative start density, ``exp(b · z)``."""
        return np.exp(np.tensordot(np.asarray(self.effect, float), self.values, axes=1))

    def write(self, path: str | Path) -> Path:
        """A GeoTIFF of the covariates (one band each, float32; no CRS: the simulator's
        local metres, as its detections)."""
        import rasterio
        from rasterio.transform import from_origin

        path = Path(path)
        c, h, w = self.values.shape
        x0, _, _, y1 = self.bounds
        profile = {
            "driver": "GTiff",
            "width": w,
            "height": h,
            "count": c,
            "dtype": "float32",
            "transform": from_origin(x0, y1, self.cell_m, self.cell_m),
            "nodata": np.nan,
        }
        with rasterio.open(path, "w", **profile) as ds:
            ds.write(self.values.astype(np.float32))
        return path


def habitat_rasters(
    region_x_m: float,
    region_y_m: float,
    effect: tuple[float, ...],
    *,
    seed: int,
    scale_m: float = 8.0,
    cell_m: float = 0.25,
) -> HabitatRasters:
    """One standardised smooth covariate per entry of ``effect`` over the region (seeded by
    ``seed``, a stream of its own)."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng([seed, 0x4AB17A7])
    h, w = int(np.ceil(region_y_m / cell_m)), int(np.ceil(region_x_m / cell_m))
    fields = []
    for _ in effect:
        f = gaussian_filter(rng.standard_normal((h, w)), scale_m / cell_m, mode="reflect")
        fields.append((f - f.mean()) / f.std())
    return HabitatRasters(
        values=np.array(fields),
        bounds=(0.0, 0.0, w * cell_m, h * cell_m),
        cell_m=cell_m,
        effect=tuple(float(b) for b in effect),
    )


def habitat_walk(
    start: np.ndarray,
    times: np.ndarray,
    sigma2: float,
    rng: np.random.Generator,
    habitat: HabitatRasters,
    *,
    region: tuple[float, float],
) -> np.ndarray:
    """Positions (n_times, n, 2) of random walkers that keep to the habitat: each step the
    Gaussian random walk's (``N(0, sigma2 * dt * I)``, reflected at the region's borders) is
    taken with probability ``min(1, w(new) / w(old))``, ``w = exp(b · z)`` (a Metropolis
    walk), so a density proportional to ``w`` stays so at every time: the animals' density
    follows the habitat throughout the survey, not only at its start."""

    def reflect(v: np.ndarray, hi: float) -> np.ndarray:  # as the free walk's borders
        v = np.mod(v, 2 * hi)
        return np.where(v > hi, 2 * hi - v, v)

    weights = habitat.start_weights()
    h, w = weights.shape
    x0, _, _, y1 = habitat.bounds

    def log_w(p: np.ndarray) -> np.ndarray:
        col = np.clip(((p[:, 0] - x0) / habitat.cell_m).astype(np.int64), 0, w - 1)
        row = np.clip(((y1 - p[:, 1]) / habitat.cell_m).astype(np.int64), 0, h - 1)
        return np.log(weights[row, col])

    n = len(start)
    out = np.empty((len(times), n, 2))
    pos = np.array(start, dtype=float)
    cur = log_w(pos)
    prev = times[0]
    for k, t in enumerate(times):
        dt = t - prev
        if dt > 0:
            new = pos + rng.normal(0.0, np.sqrt(sigma2 * dt), size=(n, 2))
            new[:, 0] = reflect(new[:, 0], region[0])
            new[:, 1] = reflect(new[:, 1], region[1])
            lw = log_w(new)
            take = np.log(rng.uniform(size=n)) < lw - cur
            pos[take], cur[take] = new[take], lw[take]
        out[k] = pos
        prev = t
    return out
