"""Species distribution model (thesis 6.2.2): MaxEnt (elapid) on presences and
pseudo-absences with raster covariates; cross-validated AUC, point-biserial correlation,
covariate importance, and a prediction raster."""

from __future__ import annotations

import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.stats import pointbiserialr
from sklearn.metrics import roc_auc_score
from sklearn.model_selection import StratifiedKFold

from reefcensus.errors import InputError


def pseudo_absences(
    presences: ArrayLike,
    n: int | None = None,
    *,
    min_distance_m: float = 1.0,
    max_distance_m: float = 3.0,
    inside=None,
    rng: np.random.Generator | None = None,
    max_tries: int = 100,
) -> NDArray[np.float64]:
    """Random points whose nearest presence is between ``min_distance_m`` and
    ``max_distance_m`` away (as many as presences by default); ``inside(x, y) -> bool array``
    restricts them to the valid survey area."""
    p = np.asarray(presences, dtype=float)
    n = len(p) if n is None else n
    rng = rng or np.random.default_rng(0)
    tree = cKDTree(p)
    out: list[NDArray] = []
    got = 0
    for _ in range(max_tries):
        m = max(4 * (n - got), 16)
        base = p[rng.integers(0, len(p), m)]
        r = np.sqrt(rng.uniform(min_distance_m**2, max_distance_m**2, m))
        a = rng.uniform(0, 2 * np.pi, m)
        cand = base + np.column_stack([r * np.cos(a), r * np.sin(a)])
        d, _ = tree.query(cand)
        ok = (d >= min_distance_m) & (d <= max_distance_m)
        if inside is not None:
            ok &= np.asarray(inside(cand[:, 0], cand[:, 1]), dtype=bool)
        out.append(cand[ok][: n - got])
        got += len(out[-1])
        if got >= n:
            break
    pts = np.concatenate(out) if out else np.empty((0, 2))
    if len(pts) < n:
        raise InputError(
            None,
            f"only {len(pts)} of {n} pseudo-absences fit {min_distance_m:g}-{max_distance_m:g} m "
            "from the presences inside the valid area",
            field="sdm.min_distance_m, sdm.max_distance_m",
            expected="a smaller min_distance_m or max_distance_m for a small survey",
        )
    return pts[:n]


def sample_rasters(paths: list[str], x: ArrayLike, y: ArrayLike) -> pd.DataFrame:
    """Covariate values at points: one column per band (named by band description, else
    ``file:band``); NaN where a raster has no data."""
    import rasterio

    cols: dict[str, NDArray] = {}
    xy = list(zip(np.asarray(x, dtype=float), np.asarray(y, dtype=float), strict=True))
    for path in paths:
        with rasterio.open(path) as ds:
            stacked = np.ma.stack(list(ds.sample(xy, masked=True))).astype(float)
            vals = np.ma.filled(stacked, np.nan)
            for b in range(ds.count):
                name = ds.descriptions[b] or f"{path}:{b + 1}"
                cols[name] = vals[:, b]
    return pd.DataFrame(cols)


@dataclass
class SDMResult:
    auc_mean: float
    auc_sd: float
    correlation: float
    n_presence: int
    n_absence: int
    importance: dict[str, float]
    model: Any = field(repr=False, default=None)
    n_dropped_no_covariates: int = 0
    fold_auc: list[float] = field(default_factory=list)
    expected_real: float = float("nan")

    def summary(self) -> dict[str, Any]:
        return {
            "auc_mean": self.auc_mean,
            "auc_sd": self.auc_sd,
            "correlation": self.correlation,
            "n_presence": self.n_presence,
            "n_absence": self.n_absence,
            "fold_auc": self.fold_auc,
            "n_dropped_no_covariates": self.n_dropped_no_covariates,
            "importance": self.importance,
            "expected_real": self.expected_real,
        }


def _maxent(seed: int):
    import elapid

    # liblinear shuffles its coordinates: without a seed two fits differ (by 1e-3 in the
    # prediction raster), so the run's seed goes in too
    return elapid.MaxentModel(random_state=seed)


def fit_sdm(
    covariates: pd.DataFrame,
    labels: ArrayLike,
    *,
    folds: int = 5,
    seed: int = 0,
    presence_weights: ArrayLike | None = None,
) -> SDMResult:
    """MaxEnt (elapid, cloglog output) with ``folds``-fold stratified cross-validation:
    mean and sd of the AUC, the point-biserial correlation of the out-of-fold predictions
    with presence, and permutation importance (drop in AUC) of each covariate on the final
    model fitted to all points.

    ``presence_weights`` (one per row, used where ``labels`` is 1; e.g. each individual's
    p_real): each presence counts that much in the fit, in the AUCs and in the importance
    (pseudo-absences count 1); default 1."""
    x = covariates.astype(float).reset_index(drop=True)
    y = np.asarray(labels, dtype=int)
    w = np.ones(len(y)) if presence_weights is None else np.asarray(presence_weights, float)
    w = np.where((y == 1) & np.isfinite(w), w, 1.0)
    keep = x.notna().all(axis=1).to_numpy()
    x, y, w = x[keep].reset_index(drop=True), y[keep], w[keep]
    oof = np.zeros(len(y))
    aucs = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # elapid/glmnet chatter about convergence
        for tr, te in StratifiedKFold(folds, shuffle=True, random_state=seed).split(x, y):
            m = _maxent(seed)
            m.fit(x.iloc[tr], y[tr], sample_weight=w[tr].copy())
            oof[te] = m.predict(x.iloc[te])
            aucs.append(float(roc_auc_score(y[te], oof[te], sample_weight=w[te])))
        final = _maxent(seed)
        final.fit(x, y, sample_weight=w.copy())
        base = roc_auc_score(y, final.predict(x), sample_weight=w)
        rng = np.random.default_rng(seed)
        importance = {}
        for col in x.columns:
            shuffled = x.copy()
            shuffled[col] = rng.permutation(shuffled[col].to_numpy())
            shuffled_auc = roc_auc_score(y, final.predict(shuffled), sample_weight=w)
            importance[col] = float(base - shuffled_auc)
    r = float(pointbiserialr(y, oof)[0])
    return SDMResult(
        auc_mean=float(np.mean(aucs)),
        auc_sd=float(np.std(aucs)),
        correlation=r,
        n_presence=int(y.sum()),
        n_absence=int((y == 0).sum()),
        importance=importance,
        model=final,
        fold_auc=aucs,
        n_dropped_no_covariates=int((~keep).sum()),
        expected_real=float(w[y == 1].sum()),
    )


def maxent_draws(
    covariates: pd.DataFrame,
    labels: ArrayLike,
    presence_weights: ArrayLike,
    at: pd.DataFrame,
    *,
    draws: int = 20,
    seed: int = 0,
) -> NDArray[np.float64]:
    """MaxEnt over the counting uncertainty: ``draws`` fits, each keeping presence i with
    probability ``presence_weights[i]`` (its p_real; independently, seeded) and every
    pseudo-absence, each predicting suitability at ``at`` (rows with every covariate).
    Returns (draws, len(at)); NaN rows for draws that kept fewer than 2 presences."""
    x = covariates.astype(float).reset_index(drop=True)
    y = np.asarray(labels, dtype=int)
    w = np.where(y == 1, np.asarray(presence_weights, float), 1.0)
    w = np.where(np.isfinite(w), w, 1.0)
    keep = x.notna().all(axis=1).to_numpy()
    x, y, w = x[keep].reset_index(drop=True), y[keep], w[keep]
    rng = np.random.default_rng(seed)
    out = np.full((draws, len(at)), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for d in range(draws):
            rows = (y == 0) | (rng.uniform(size=len(y)) < w)
            if (y[rows] == 1).sum() < 2:
                continue
            m = _maxent(seed)
            m.fit(x[rows], y[rows])
            out[d] = m.predict(at[list(x.columns)])
    return out


def predict_raster(
    model,
    covariate_paths: list[str],
    columns: list[str],
    out_path: str,
    *,
    block: int = 512,
    description: str = "habitat suitability (MaxEnt cloglog)",
) -> str:
    """Apply a fitted model (anything with ``predict(frame)``) to the covariate rasters (same
    grid), block by block, and write the prediction on that grid as a Cloud Optimised
    GeoTIFF (GDAL's COG driver: ``block`` x ``block`` tiles, DEFLATE with the floating-point
    predictor, nodata NaN, average overviews down to one tile, every IFD before the data).

    The blocks go to a tiled GeoTIFF in a temporary file beside ``out_path`` first (a COG
    cannot be written in place), which is then copied with the COG driver; ``out_path``
    appears only when complete."""
    import rasterio
    from rasterio.shutil import copy as rio_copy
    from rasterio.windows import Window

    from reefcensus.fileio import atomic_path

    sources = [rasterio.open(p) for p in covariate_paths]
    try:
        ref = sources[0]
        profile = dict(
            driver="GTiff",
            width=ref.width,
            height=ref.height,
            count=1,
            dtype="float32",
            crs=ref.crs,
            transform=ref.transform,
            nodata=np.nan,
            tiled=True,
            blockxsize=block,
            blockysize=block,
        )
        parent = Path(out_path).parent
        parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=".sdm-blocks-", dir=parent) as folder:
            scratch = Path(folder) / "blocks.tif"
            with rasterio.open(scratch, "w", **profile) as dst:
                for r0 in range(0, ref.height, block):
                    for c0 in range(0, ref.width, block):
                        w = Window(c0, r0, min(block, ref.width - c0), min(block, ref.height - r0))
                        pred = _predict_window(model, sources, columns, w)
                        dst.write(pred, 1, window=w)
                dst.set_band_description(1, description)
            with atomic_path(out_path) as tmp:
                rio_copy(
                    str(scratch),
                    str(tmp),
                    driver="COG",
                    blocksize=block,
                    compress="DEFLATE",
                    predictor=3,
                    overviews="AUTO",
                    overview_resampling="AVERAGE",
                )
    finally:
        for ds in sources:
            ds.close()
    return out_path


def _predict_window(model, sources, columns: list[str], w) -> NDArray[np.float32]:
    """The model's prediction over window ``w`` of the covariate rasters (NaN where any
    covariate has no data)."""
    bands = []
    for ds in sources:
        data = ds.read(window=w, masked=True).astype(float).filled(np.nan)
        bands.extend(data)
    stack = np.stack(bands).reshape(len(bands), -1).T
    frame = pd.DataFrame(stack, columns=columns)
    ok = frame.notna().all(axis=1).to_numpy()
    pred = np.full(len(frame), np.nan)
    if ok.any():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pred[ok] = model.predict(frame[ok])
    return pred.reshape(int(w.height), int(w.width)).astype("float32")
