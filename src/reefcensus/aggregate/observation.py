"""Beyond the thesis: an observation model that does not over-count (issue 5, section 5).

The thesis's scores are log-likelihood ratios against clutter (``dS = ln(V N(Δ; 0, Σ))``,
``S_new = ln(ρV)``) but have no term for the images that *should* have seen an individual and
did not, and no way for a detection to be a false alarm.  With a detection probability
``P_D``, ``λ`` false alarms per image (spread uniformly over its footprint ``V``) and the
survey's image footprints, every association becomes (reference: all detections are false
alarms, score 0):

- a detection that starts a track:  ``ln(ρ V P_D / λ) + Σ_before ln(1 - P_D p_in)``, with
  ``ρ`` constant or read from a density raster at the detection (``birth_density_raster``);
- a link j -> k:  ``dS + ln(P_D / λ) + Σ_between ln(1 - P_D p_in)``, with ``p_in`` the
  probability that the individual, on the random-walk bridge between j and k, was inside the
  footprint of each image taken in between;
- a detection that ends a track:  ``Σ_after ln(1 - P_D p_in)``;
- a false alarm: ``0``.

This stays an assignment (:func:`~reefcensus.aggregate.exact.map_with_false_alarms`: a square
problem with a "source" and a "sink" per detection and a self-loop for "false alarm"), so the
MAP, false alarms included, is exact.  The images between two linked detections are scored
once, by the bridge (neither j's "after" nor k's "before" term applies, as j does not end
and k does not start).  With ``P_D = 1`` and no footprints the link-versus-new-track
trade-off reduces to the thesis's ``dS - S_new``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree
from scipy.special import ndtr

from reefcensus.aggregate.motion import RandomWalkModel


@dataclass(frozen=True, kw_only=True)
class ObservationModel:
    """Detection probability, false-alarm rate and the image footprints of a survey.

    ``footprints``: one row per image with ``timestamp, xmin, ymin, xmax, ymax`` (W, axis
    aligned; the footprint rectangle on the seafloor)."""

    p_detect: float = 0.8
    false_alarms_per_image: float = 0.02
    footprints: pd.DataFrame | None = None
    horizon_s: float = 120.0  # images further apart in time than this are not considered
    #: a GeoTIFF of the expected density of individuals (m^-2), e.g. from the habitat model;
    #: new tracks are scored with its value at the detection instead of the constant density
    birth_density_raster: str | None = None

    def birth_density(self, x: np.ndarray, y: np.ndarray, default: float) -> np.ndarray:
        if self.birth_density_raster is None:
            return np.full(len(x), default)
        import rasterio

        with rasterio.open(self.birth_density_raster) as ds:
            v = np.array(
                [s[0] for s in ds.sample(zip(x, y, strict=True), masked=True)], dtype=float
            )
        return np.where(np.isfinite(v) & (v > 0), v, default)

    def _index(self):
        f = self.footprints
        centres = np.column_stack([(f.xmin + f.xmax) / 2, (f.ymin + f.ymax) / 2])
        half = float(np.hypot(f.xmax - f.xmin, f.ymax - f.ymin).max() / 2)
        return (
            cKDTree(centres),
            half,
            f[["timestamp", "xmin", "ymin", "xmax", "ymax"]].to_numpy(float),
        )


def _p_inside(mx, my, var, box) -> np.ndarray:
    s = np.sqrt(np.maximum(var, 1e-12))
    px = ndtr((box[:, 2] - mx) / s) - ndtr((box[:, 0] - mx) / s)
    py = ndtr((box[:, 3] - my) / s) - ndtr((box[:, 1] - my) / s)
    return px * py


def association_weights(
    det: pd.DataFrame,
    src: np.ndarray,
    dst: np.ndarray,
    ds: np.ndarray,
    model: RandomWalkModel,
    obs: ObservationModel,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(birth, end, link)`` scores of the detections and gated links (see module doc)."""
    xy = det[["x", "y"]].to_numpy(float)
    t = det["timestamp"].to_numpy(float)
    pd_ = obs.p_detect
    lam = obs.false_alarms_per_image
    V = model.footprint_area_m2
    sigma2 = model.sigma2_m2_per_s
    n = len(det)
    before = np.zeros(n)
    after = np.zeros(n)
    between = np.zeros(len(src))
    if obs.footprints is not None and len(obs.footprints):
        tree, half, boxes = obs._index()
        reach = half + 3 * np.sqrt(sigma2 * obs.horizon_s)
        for j, near in enumerate(tree.query_ball_point(xy, reach)):
            if not near:
                continue
            b = boxes[near]
            dt = b[:, 0] - t[j]
            use = (np.abs(dt) > 1e-9) & (np.abs(dt) <= obs.horizon_s)
            p = _p_inside(xy[j, 0], xy[j, 1], sigma2 * np.abs(dt[use]), b[use, 1:])
            miss = np.log1p(-pd_ * np.clip(p, 0, 1 - 1e-12))
            before[j] = miss[dt[use] < 0].sum()
            after[j] = miss[dt[use] > 0].sum()
        mid = (xy[src] + xy[dst]) / 2
        rad = np.linalg.norm(xy[dst] - xy[src], axis=1) / 2 + reach
        for i, (m, r) in enumerate(zip(mid, rad, strict=True)):
            near = tree.query_ball_point(m, r)
            if not near:
                continue
            b = boxes[near]
            tj, tk = t[src[i]], t[dst[i]]
            inside = (b[:, 0] > tj + 1e-9) & (b[:, 0] < tk - 1e-9)
            if not inside.any():
                continue
            b = b[inside]
            f = (b[:, 0] - tj) / (tk - tj)
            mx = xy[src[i], 0] + f * (xy[dst[i], 0] - xy[src[i], 0])
            my = xy[src[i], 1] + f * (xy[dst[i], 1] - xy[src[i], 1])
            var = sigma2 * (b[:, 0] - tj) * (tk - b[:, 0]) / (tk - tj)
            p = _p_inside(mx, my, var, b[:, 1:])
            between[i] = np.log1p(-pd_ * np.clip(p, 0, 1 - 1e-12)).sum()
    rho = obs.birth_density(xy[:, 0], xy[:, 1], model.density_per_m2)
    birth = np.log(rho * V * pd_ / lam) + before
    link = ds + np.log(pd_ / lam) + between
    return birth, after, link
