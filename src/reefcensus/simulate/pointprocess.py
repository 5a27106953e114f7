"""Point-process survey simulator (thesis section 5.6): individuals on a Gaussian random
walk, an imaging platform with a rectangular footprint, and an observation model.

The world is a rectangle ``[0, region_x_m] x [0, region_y_m]`` (metres).  Individual
positions follow ``X_t ~ N(X_{t-dt}, sigma2 * dt * I)`` between image times.  Each image sees
the individuals inside its footprint (axis-aligned, centred on the platform) at its time,
detects each with probability ``p_detect``, adds Gaussian localisation noise and a Poisson
number of false positives spread uniformly over the footprint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np
import pandas as pd


@dataclass(frozen=True, kw_only=True)
class PointProcessConfig:
    """Parameters of a point-process survey (units: metres, seconds)."""

    region_x_m: float = 30.0
    region_y_m: float = 30.0
    n_individuals: int | None = None
    density_per_m2: float | None = 0.03
    sigma2_m2_per_s: float = 0.0094
    border: Literal["reflect", "absorb"] = "reflect"
    path: Literal["single", "lawnmower"] = "lawnmower"
    speed_m_per_s: float = 0.5
    image_interval_s: float = 1.0
    footprint_x_m: float = 1.6
    footprint_y_m: float = 1.3
    line_spacing_m: float = 1.0
    p_detect: float = 1.0
    false_positives_per_image: float = 0.0
    localisation_noise_m: float = 0.0
    start_time_s: float = 0.0
    #: detector scores, Beta(a, b) for real detections and for false positives (a ``score``
    #: column, drawn from a stream of their own: the detections are those without scores);
    #: None: no scores
    score_true_beta: tuple[float, float] | None = None
    score_false_beta: tuple[float, float] | None = None
    #: habitat covariates (:mod:`reefcensus.simulate.habitat`): one smooth standardised
    #: field per entry b_c, the animals' density proportional to exp(Σ b_c z_c) at the start
    #: and, as they walk keeping to it, throughout the survey; None: no habitat
    habitat_effect: tuple[float, ...] | None = None
    habitat_scale_m: float = 8.0
    habitat_cell_m: float = 0.25

    def count(self, rng: np.random.Generator) -> int:
        if self.n_individuals is not None:
            return int(self.n_individuals)
        if self.density_per_m2 is None:
            raise ValueError("give n_individuals or density_per_m2")
        return int(rng.poisson(self.density_per_m2 * self.region_x_m * self.region_y_m))


#: the presets' detector scores: Beta(5, 2) for real detections (mean 0.71), Beta(2, 3) for
#: false positives (mean 0.40), an assumed detector of moderate skill (the bayes method uses
#: scores only when given a score model, e.g. from verified detections)
DETECTOR_SCORES: dict[str, Any] = {"score_true_beta": (5.0, 2.0), "score_false_beta": (2.0, 3.0)}

PRESETS: dict[str, PointProcessConfig] = {
    # thesis Table 5.1: 1 m x 5 m strip, 3 individuals, single pass
    "table5.1": PointProcessConfig(
        region_x_m=5.0,
        region_y_m=1.0,
        n_individuals=3,
        density_per_m2=None,
        sigma2_m2_per_s=0.1,
        path="single",
        speed_m_per_s=0.6,
        footprint_x_m=1.0,
        footprint_y_m=1.0,
    ),
    # thesis Fig. 5.12: 5 m x 5 m, lawnmower from bottom-left to top-right
    "fig5.12": PointProcessConfig(
        region_x_m=5.0,
        region_y_m=5.0,
        n_individuals=3,
        density_per_m2=None,
        sigma2_m2_per_s=0.1,
        path="lawnmower",
        speed_m_per_s=0.6,
        footprint_x_m=1.0,
        footprint_y_m=1.0,
        line_spacing_m=1.0,
        **DETECTOR_SCORES,
    ),
    # rock lobsters: 0.03 m^-2, sigma^2 = 0.0094 m^2/s, 1.6 m x 1.3 m footprint with overlap
    "lobster": PointProcessConfig(
        region_x_m=30.0,
        region_y_m=30.0,
        density_per_m2=0.03,
        sigma2_m2_per_s=0.0094,
        path="lawnmower",
        speed_m_per_s=0.5,
        footprint_x_m=1.6,
        footprint_y_m=1.3,
        line_spacing_m=1.0,
        p_detect=0.8,
        false_positives_per_image=0.02,
        localisation_noise_m=0.05,
        **DETECTOR_SCORES,
    ),
}

#: Thesis Table 5.1: the six detections (t s, x m, y m) and their true grouping.
TABLE_5_1 = [
    (0, 0.800, 0.752),
    (1, 0.957, 0.823),
    (2, 2.155, 0.532),
    (3, 2.129, 0.602),
    (5, 3.901, 0.051),
    (6, 3.843, 0.006),
]
TABLE_5_1_TRUTH = [0, 0, 1, 1, 2, 2]


def table51_detections() -> pd.DataFrame:
    """The exact six detections of thesis Table 5.1 with their truth (individual_id)."""
    t, x, y = (np.array(c, dtype=float) for c in zip(*TABLE_5_1, strict=True))
    return pd.DataFrame(
        {
            "detection_id": np.arange(6),
            "timestamp": t,
            "x": x,
            "y": y,
            "image_id": [f"img_{int(v):05d}" for v in t],
            "label": "individual",
            "individual_id": TABLE_5_1_TRUTH,
            "is_false_positive": False,
        }
    )


def platform_path(cfg: PointProcessConfig) -> pd.DataFrame:
    """Image centres and times: ``image_id, timestamp, x, y``."""
    fx, fy = cfg.footprint_x_m / 2, cfg.footprint_y_m / 2
    step = cfg.speed_m_per_s * cfg.image_interval_s
    if cfg.path == "single":
        lines = [cfg.region_y_m / 2]
    else:
        lines = list(np.arange(fy, cfg.region_y_m - fy + 1e-9, cfg.line_spacing_m)) or [
            cfg.region_y_m / 2
        ]
    xs, ys = [], []
    along = np.arange(fx, cfg.region_x_m - fx + 1e-9, step)
    for i, ly in enumerate(lines):
        leg = along if i % 2 == 0 else along[::-1]
        xs.append(leg)
        ys.append(np.full(len(leg), ly))
    x, y = np.concatenate(xs), np.concatenate(ys)
    t = cfg.start_time_s + np.arange(len(x)) * cfg.image_interval_s
    return pd.DataFrame(
        {"image_id": [f"img_{i:05d}" for i in range(len(x))], "timestamp": t, "x": x, "y": y}
    )


def _reflect(v: np.ndarray, hi: float) -> np.ndarray:
    period = 2 * hi
    v = np.mod(v, period)
    return np.where(v > hi, period - v, v)


def random_walk(
    start: np.ndarray,
    times: np.ndarray,
    sigma2: float,
    rng: np.random.Generator,
    *,
    region: tuple[float, float] | None = None,
    border: str = "reflect",
) -> np.ndarray:
    """Positions (n_times, n, 2) of a Gaussian random walk sampled at ``times``.

    Between samples the displacement is ``N(0, sigma2 * dt * I)``.  With a region, walkers
    reflect at the borders or are absorbed (NaN from then on)."""
    n = len(start)
    out = np.empty((len(times), n, 2))
    pos = np.array(start, dtype=float)
    alive = np.ones(n, dtype=bool)
    prev = times[0]
    for k, t in enumerate(times):
        dt = t - prev
        if dt > 0:
            pos = pos + rng.normal(0.0, np.sqrt(sigma2 * dt), size=(n, 2))
            if region is not None:
                if border == "reflect":
                    pos[:, 0] = _reflect(pos[:, 0], region[0])
                    pos[:, 1] = _reflect(pos[:, 1], region[1])
                else:
                    outside = (
                        (pos < 0).any(axis=1) | (pos[:, 0] > region[0]) | (pos[:, 1] > region[1])
                    )
                    alive &= ~outside
        out[k] = np.where(alive[:, None], pos, np.nan)
        prev = t
    return out


@dataclass
class PointProcessSurvey:
    """What :func:`simulate_point_process` returns."""

    detections: pd.DataFrame  # detection_id, timestamp, x, y, image_id, label, truth columns
    tracks: pd.DataFrame  # individual_id, timestamp, x, y (at every image time)
    footprints: pd.DataFrame  # image_id, timestamp, x, y, xmin, ymin, xmax, ymax
    config: PointProcessConfig
    seed: int
    #: the habitat covariates the start density followed (``habitat_effect``), else None
    habitat: Any = None

    def summary(self) -> dict:
        return {
            "detections": len(self.detections),
            "individuals": int(self.tracks["individual_id"].nunique()),
            "images": len(self.footprints),
            "false_positives": int(self.detections["is_false_positive"].sum()),
            "seed": self.seed,
            "config": asdict(self.config),
        }


def simulate_point_process(
    config: PointProcessConfig | str = "lobster",
    *,
    seed: int = 0,
    start_density: tuple[np.ndarray, tuple[float, float, float, float]] | None = None,
    **overrides,
) -> PointProcessSurvey:
    """Simulate a survey of moving individuals.

    Parameters
    ----------
    config : a :class:`PointProcessConfig` or a preset name (:data:`PRESETS`)
    seed : int
    start_density : (raster, (xmin, ymin, xmax, ymax)), optional
        Start positions drawn with probability proportional to the raster's cells (row 0 at
        the top, as in a GeoTIFF) instead of uniformly.
    overrides : fields of the config to change
    """
    cfg = PRESETS[config] if isinstance(config, str) else config
    if overrides:
        cfg = replace(cfg, **overrides)
    rng = np.random.default_rng(seed)
    n = cfg.count(rng)
    habitat = None
    if cfg.habitat_effect is not None:
        from reefcensus.simulate.habitat import habitat_rasters

        if start_density is not None:
            raise ValueError("give habitat_effect or start_density, not both")
        habitat = habitat_rasters(
            cfg.region_x_m,
            cfg.region_y_m,
            cfg.habitat_effect,
            seed=seed,
            scale_m=cfg.habitat_scale_m,
            cell_m=cfg.habitat_cell_m,
        )
        start_density = (habitat.start_weights(), habitat.bounds)
    if start_density is None:
        start = rng.uniform([0, 0], [cfg.region_x_m, cfg.region_y_m], size=(n, 2))
    else:
        raster, (x0, y0, x1, y1) = start_density
        p = np.clip(np.asarray(raster, dtype=float), 0, None).ravel()
        cells = rng.choice(p.size, size=n, p=p / p.sum())
        rows, cols = np.unravel_index(cells, np.shape(raster))
        h, w = np.shape(raster)
        cx = x0 + (cols + rng.uniform(size=n)) * (x1 - x0) / w
        cy = y1 - (rows + rng.uniform(size=n)) * (y1 - y0) / h
        start = np.column_stack([cx, cy])
    path = platform_path(cfg)
    times = path["timestamp"].to_numpy()
    if habitat is not None:  # the animals keep to their habitat as they walk
        from reefcensus.simulate.habitat import habitat_walk

        if cfg.border != "reflect":
            raise ValueError("habitat_effect needs border = 'reflect'")
        walk = habitat_walk(
            start,
            times,
            cfg.sigma2_m2_per_s,
            rng,
            habitat,
            region=(cfg.region_x_m, cfg.region_y_m),
        )
    else:
        walk = random_walk(
            start,
            times,
            cfg.sigma2_m2_per_s,
            rng,
            region=(cfg.region_x_m, cfg.region_y_m),
            border=cfg.border,
        )
    fx, fy = cfg.footprint_x_m / 2, cfg.footprint_y_m / 2
    records: list[tuple] = []
    for k, im in enumerate(path.itertuples(index=False)):
        pos = walk[k]
        inside = (np.abs(pos[:, 0] - im.x) <= fx) & (np.abs(pos[:, 1] - im.y) <= fy)
        seen = np.flatnonzero(inside & (rng.uniform(size=n) < cfg.p_detect))
        noise = rng.normal(0, cfg.localisation_noise_m, size=(len(seen), 2))
        for j, e in zip(seen, noise, strict=True):
            records.append(
                (im.timestamp, pos[j, 0] + e[0], pos[j, 1] + e[1], im.image_id, j, False)
            )
        for _ in range(rng.poisson(cfg.false_positives_per_image)):
            records.append(
                (
                    im.timestamp,
                    im.x + rng.uniform(-fx, fx),
                    im.y + rng.uniform(-fy, fy),
                    im.image_id,
                    -1,
                    True,
                )
            )
    det = pd.DataFrame(
        records, columns=["timestamp", "x", "y", "image_id", "individual_id", "is_false_positive"]
    )
    det.insert(0, "detection_id", np.arange(len(det), dtype=np.int64))
    det.insert(5, "label", "individual")
    det = det.astype({"individual_id": np.int64, "is_false_positive": bool})
    if cfg.score_true_beta is not None or cfg.score_false_beta is not None:
        if cfg.score_true_beta is None or cfg.score_false_beta is None:
            raise ValueError("give both score_true_beta and score_false_beta, or neither")
        srng = np.random.default_rng([seed, 0x5C0E])
        fp = det["is_false_positive"].to_numpy()
        score = srng.beta(*cfg.score_true_beta, size=len(det))
        score[fp] = srng.beta(*cfg.score_false_beta, size=int(fp.sum()))
        det["score"] = score
    tracks = pd.DataFrame(
        {
            "individual_id": np.repeat(np.arange(n), len(times)),
            "timestamp": np.tile(times, n),
            "x": walk[:, :, 0].T.ravel(),
            "y": walk[:, :, 1].T.ravel(),
        }
    )
    foot = path.assign(xmin=path.x - fx, ymin=path.y - fy, xmax=path.x + fx, ymax=path.y + fy)
    return PointProcessSurvey(det, tracks, foot, cfg, seed, habitat)


def write_point_process(survey: PointProcessSurvey, out_dir) -> dict[str, str]:
    """Write ``detections.csv``, ``tracks.csv``, ``footprints.csv``, ``simulation.json``
    (config and seed) and, with a habitat, ``habitat.tif`` (one band per covariate) into
    ``out_dir``; returns the paths."""
    import json
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, table in (
        ("detections", survey.detections),
        ("tracks", survey.tracks),
        ("footprints", survey.footprints),
    ):
        p = out / f"{name}.csv"
        table.to_csv(p, index=False, float_format="%.6f")
        paths[name] = str(p)
    if survey.habitat is not None:
        paths["habitat"] = str(survey.habitat.write(out / "habitat.tif"))
    meta = out / "simulation.json"
    meta.write_text(json.dumps(survey.summary(), indent=2, sort_keys=True))
    paths["summary"] = str(meta)
    return paths
