"""Virtual quadrats, counts and densities, and the statistics of thesis chapter 4."""

from __future__ import annotations

import numpy as np
import pandas as pd
from shapely.geometry import box
from shapely.ops import unary_union


def valid_area(raster_path, *, max_pixels: int = 2000):
    """The surveyed area of a raster (mosaic or DEM) as a (multi)polygon: cells with data,
    read decimated to at most ``max_pixels`` on a side, polygonised (rasterio.features)."""
    import rasterio
    from rasterio import features
    from rasterio.enums import Resampling

    with rasterio.open(raster_path) as ds:
        scale = max(1.0, max(ds.width, ds.height) / max_pixels)
        out_shape = (max(1, int(ds.height / scale)), max(1, int(ds.width / scale)))
        mask = ds.dataset_mask(out_shape=out_shape, resampling=Resampling.nearest) > 0
        transform = ds.transform @ ds.transform.scale(
            ds.width / out_shape[1], ds.height / out_shape[0]
        )
    from shapely.geometry import shape

    polys = [
        shape(g)
        for g, v in features.shapes(mask.astype("uint8"), mask=mask, transform=transform)
        if v == 1
    ]
    return unary_union(polys)


def grid_quadrats(
    bounds: tuple[float, float, float, float], size_m: float, valid=None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A regular grid of ``size_m`` squares over ``bounds``; ``(kept, rejected)``: a square
    is kept only if it lies wholly inside ``valid`` (when given)."""
    x0, y0, x1, y1 = bounds
    xs = np.arange(x0, x1 - size_m + 1e-9, size_m)
    ys = np.arange(y0, y1 - size_m + 1e-9, size_m)
    rows, rejected = [], []
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            g = box(x, y, x + size_m, y + size_m)
            rec = {"quadrat_id": f"g{i}_{j}", "geometry": g, "area_m2": g.area}
            if valid is None or valid.contains(g):
                rows.append(rec)
            else:
                rejected.append({**rec, "reason": "not wholly inside the valid area"})
    cols = ["quadrat_id", "geometry", "area_m2"]
    return pd.DataFrame(rows, columns=cols), pd.DataFrame(rejected, columns=[*cols, "reason"])


def random_quadrats(
    valid,
    n: int,
    width_m: float,
    height_m: float,
    *,
    rng: np.random.Generator | None = None,
    max_tries: int = 10_000,
) -> tuple[pd.DataFrame, int]:
    """``n`` axis-aligned rectangles placed at random wholly inside ``valid`` (redrawn until
    they fit); returns the quadrats and the number of draws rejected."""
    rng = rng or np.random.default_rng(0)
    x0, y0, x1, y1 = valid.bounds
    rows: list[dict] = []
    tries = 0
    if width_m > x1 - x0 or height_m > y1 - y0:
        raise ValueError(
            f"a {width_m} x {height_m} m quadrat is larger than the valid area "
            f"({x1 - x0:.1f} x {y1 - y0:.1f} m): the valid area is too small"
        )
    while len(rows) < n:
        if tries >= max_tries:
            raise ValueError(
                f"placed {len(rows)} of {n} {width_m} x {height_m} m quadrats in "
                f"{max_tries} draws: the valid area is too small or too broken"
            )
        tries += 1
        cx = rng.uniform(x0 + width_m / 2, x1 - width_m / 2)
        cy = rng.uniform(y0 + height_m / 2, y1 - height_m / 2)
        g = box(cx - width_m / 2, cy - height_m / 2, cx + width_m / 2, cy + height_m / 2)
        if valid.contains(g) and not any(g.intersects(r["geometry"]) for r in rows):
            rows.append({"quadrat_id": f"r{len(rows)}", "geometry": g, "area_m2": g.area})
    return pd.DataFrame(rows), tries - n


def count_in_quadrats(quadrats: pd.DataFrame, points: pd.DataFrame) -> pd.DataFrame:
    """Count and density (m^-2) of points (x, y) in each quadrat."""
    import shapely

    pts = shapely.points(points["x"].to_numpy(float), points["y"].to_numpy(float))
    tree = shapely.STRtree(pts)
    counts = [len(tree.query(g, predicate="contains")) for g in quadrats["geometry"]]
    out = quadrats.drop(columns="geometry").copy()
    out["count"] = counts
    out["density_per_m2"] = out["count"] / out["area_m2"]
    return out


def mean_se(table: pd.DataFrame, value: str, by: list[str]) -> pd.DataFrame:
    """Mean, standard error and n of ``value`` per group."""
    g = table.groupby(by)[value]
    out = g.agg(["mean", "std", "count"]).reset_index()
    out["se"] = out["std"] / np.sqrt(out["count"])
    return out.rename(columns={"count": "n"}).drop(columns="std")


def compare_counts(automated: np.ndarray, manual: np.ndarray) -> dict:
    """Automated vs manual per quadrat: mean error, and a paired t-test."""
    from scipy.stats import ttest_rel

    a, m = np.asarray(automated, dtype=float), np.asarray(manual, dtype=float)
    t = ttest_rel(a, m)
    return {
        "n": len(a),
        "mean_error": float((a - m).mean()),
        "mean_abs_error": float(np.abs(a - m).mean()),
        "t": float(t.statistic),
        "p": float(t.pvalue),
    }


def anova_site_year(
    table: pd.DataFrame,
    value: str = "density_per_m2",
    site: str = "site",
    year: str = "year",
    *,
    interaction: bool | None = None,
) -> pd.DataFrame:
    """Two-way fixed-effects ANOVA of ``value`` on Site x Year (statsmodels, type II).

    ``interaction`` None: the Site x Year term is fitted when every site was surveyed in
    every year (else it cannot be estimated, and the additive model ``Site + Year`` is
    fitted); the model used is in ``result.attrs["model"]``."""
    import statsmodels.api as sm
    from statsmodels.formula.api import ols

    df = table[[value, site, year]].rename(columns={value: "y", site: "site", year: "year"})
    if interaction is None:
        cells = df.groupby(["site", "year"]).size()
        interaction = len(cells) == df["site"].nunique() * df["year"].nunique()
    formula = "y ~ C(site) * C(year)" if interaction else "y ~ C(site) + C(year)"
    model = ols(formula, data=df).fit()
    out = sm.stats.anova_lm(model, typ=2)
    out.attrs["model"] = formula
    return out


def presence_vs_random(
    raster_path: str,
    presences: np.ndarray,
    *,
    n_random: int | None = None,
    min_distance_m: float = 0.5,
    rng: np.random.Generator | None = None,
    valid=None,
) -> pd.DataFrame:
    """Thesis Fig. 6.1: a complexity raster's bands at presences vs random points at least
    ``min_distance_m`` from every presence (inside ``valid``); Welch's t-test per band."""
    from scipy.spatial import cKDTree
    from scipy.stats import ttest_ind

    from reefcensus.analyse.sdm import sample_rasters

    rng = rng or np.random.default_rng(0)
    p = np.asarray(presences, dtype=float)
    n = len(p) if n_random is None else n_random
    import rasterio

    with rasterio.open(raster_path) as ds:
        b = ds.bounds
    tree = cKDTree(p)
    picks: list[np.ndarray] = []
    for _ in range(200):
        c = np.column_stack(
            [rng.uniform(b.left, b.right, 4 * n), rng.uniform(b.bottom, b.top, 4 * n)]
        )
        ok = tree.query(c)[0] >= min_distance_m
        if valid is not None:
            import shapely

            ok &= shapely.contains_xy(valid, c[:, 0], c[:, 1])
        picks.append(c[ok])
        if sum(len(x) for x in picks) >= n:
            break
    random_xy = np.concatenate(picks)[:n]
    pres = sample_rasters([raster_path], p[:, 0], p[:, 1])
    rand = sample_rasters([raster_path], random_xy[:, 0], random_xy[:, 1])
    rows = []
    for col in pres.columns:
        a, r = pres[col].dropna().to_numpy(), rand[col].dropna().to_numpy()
        t = ttest_ind(a, r, equal_var=False)
        rows.append(
            {
                "covariate": col,
                "n_presence": len(a),
                "n_random": len(r),
                "mean_presence": float(a.mean()),
                "mean_random": float(r.mean()),
                "welch_t": float(t.statistic),
                "p": float(t.pvalue),
            }
        )
    out = pd.DataFrame(rows)
    out.attrs["values"] = (pres, rand)
    return out
