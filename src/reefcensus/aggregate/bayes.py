"""Abundance with an honest interval: the posterior over associations, detection probability
and false-alarm rate, all learnt from the survey (issue 14).

The model (spatial count thinking, as in Chandler & Royle 2013, with the thesis's random walk
as the movement model):

- individuals are a Poisson process of density ``ρ`` (m^-2); each walks a Gaussian random walk
  (``σ²`` m² s^-1 per axis, :class:`~reefcensus.aggregate.motion.RandomWalkModel`);
- an image sees an individual inside its footprint with probability ``P_D``, and places it
  with Gaussian error ``localisation_sd_m``;
- each image adds Poisson(``λ``) false alarms, uniform over its footprint;
- priors: ``P_D ~ Beta(a, b)`` (on a fine grid), ``λ ~ Gamma(shape, rate)`` per image;
- optionally ``σ²`` too, on a log-spaced grid around the given one (``Priors.learn_sigma2``:
  the link scores and miss terms computed for each grid value, a griddy Gibbs draw);
- optionally the detector's scores: a detection of score ``s`` is ``f_true(s) / f_false(s)``
  times as likely real as false (``Priors.score_model``, fitted to verified detections,
  :mod:`.evidence`), a factor on every detection the association calls real.

The unknowns are which detections are false alarms, how the others chain into tracks, ``P_D``
and ``λ``.  :func:`reefcensus.aggregate.sampler.gibbs` samples them jointly (exact Gibbs moves
plus an MCMCDA switch move); the abundance of a sample is its number of tracks: the number of
distinct real individuals among the detections, which is what an ecologist counts.  Reported:
mean, mode, the central 95 % interval, the MAP association (exact assignment at the posterior
mean of ``P_D`` and ``λ``) and, for every individual of the MAP, the posterior probability that
its detections are real.  ``P_D`` or ``λ`` may be fixed instead of learnt.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

from reefcensus.aggregate.links import gated_links
from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.errors import InputError

#: the P_D grid of the sampler (griddy Gibbs): 0.02 .. 0.99
P_DETECT_GRID = np.round(np.linspace(0.02, 0.99, 50), 4)
#: points of the fine P_D grid over a range (``p_detect_range`` of :func:`label_posterior`)
P_DETECT_FINE = 25


def default_model(**fields: Any) -> RandomWalkModel:
    """The lobster random walk with the gates this method wants: wide enough to keep every
    plausible true link (d^2 <= 13.8, i.e. 99.9 %; 3 m; 600 s), since the posterior, not the
    gate, decides; 0.05 m localisation error."""
    base: dict[str, Any] = {
        "localisation_sd_m": 0.05,
        "gate_d2": 13.8,
        "gate_max_distance_m": 3.0,
        "gate_max_gap_s": 600.0,
    }
    return RandomWalkModel(**{**base, **fields})


@dataclass(frozen=True, kw_only=True)
class Priors:
    """Weak priors of the observation parameters, or fixed values.

    ``p_detect_beta``: Beta(a, b) of the detection probability (default (1, 1): flat);
    ``false_alarms_gamma``: Gamma(shape, rate) of the false alarms per image (default (1, 10):
    mean 0.1 per image, a weight of 10 images against a survey's thousands)."""

    p_detect_beta: tuple[float, float] = (1.0, 1.0)
    false_alarms_gamma: tuple[float, float] = (1.0, 10.0)
    p_detect: float | None = None  # fixed instead of learnt
    false_alarms_per_image: float | None = None  # fixed instead of learnt
    #: learn the density too (Gamma prior of shape ``density_shape`` and mean the model's
    #: nominal density); False: the nominal density is taken as known
    learn_density: bool = True
    density_shape: float = 4.0
    #: learn the walk's σ² too, on a grid of ``sigma2_factors`` times the model's σ² (a flat
    #: prior on the grid; the missed-detection terms are computed for each value: that many
    #: times the time and memory of those terms)
    learn_sigma2: bool = False
    sigma2_factors: tuple[float, ...] = tuple(float(2 ** (k / 2)) for k in range(-4, 5))
    #: the detector's score distributions of true and false detections
    #: (:class:`~reefcensus.aggregate.evidence.ScoreModel`, e.g. from verified detections):
    #: each detection the method calls real is weighed by its score's likelihood ratio; None:
    #: scores are not used
    score_model: Any = None


@dataclass
class LabelPosterior:
    """The posterior of one label's detections."""

    label: str
    abundance_samples: np.ndarray  # (S,) tracks per kept sweep
    p_detect_samples: np.ndarray  # (S,)
    false_alarm_samples: np.ndarray  # (S,) per image
    density_samples: np.ndarray  # (S,) m^-2
    p_real: np.ndarray  # (n,) posterior probability that each detection is real
    successor: np.ndarray  # (n,) successor (-1 none) of the reported association: the best
    # one with the posterior median's number of individuals
    false_alarm: np.ndarray  # (n,) false-alarm flags of that association
    map_score: float  # its score
    map_abundance: int  # individuals in the unconstrained MAP
    sampled: bool = True  # False: the MAP alone (no chain, no interval)
    #: σ² (m² s^-1) per kept sweep: the model's alone unless learnt
    sigma2_samples: np.ndarray | None = None

    def _sigma2_summary(self) -> dict[str, Any]:
        if self.sigma2_samples is None:  # σ² given, not learnt
            return {}
        v = self.sigma2_samples
        return {
            "sigma2_m2_per_s_mean": float(v.mean()),
            "sigma2_m2_per_s_95": [float(q) for q in np.quantile(v, [0.025, 0.975])],
        }

    def pmf(self) -> tuple[int, np.ndarray]:
        s = self.abundance_samples
        lo = int(s.min())
        counts = np.bincount(s - lo).astype(float)
        return lo, counts / counts.sum()

    def summary(self) -> dict[str, Any]:
        from reefcensus.aggregate.posterior import summarise

        lo, pmf = self.pmf()
        out: dict[str, Any] = dict(summarise(lo, pmf))
        n_map = self.map_abundance
        pdq = np.quantile(self.p_detect_samples, [0.025, 0.5, 0.975])
        faq = np.quantile(self.false_alarm_samples, [0.025, 0.5, 0.975])
        if not self.sampled:  # the MAP alone: no interval
            out = {
                "abundance_mean": float(self.map_abundance),
                "abundance_mode": None,
                "abundance_low_95": None,
                "abundance_high_95": None,
            }
        return {
            **out,
            "posterior": self.sampled,
            "abundance_median": int(np.median(self.abundance_samples)),
            "abundance_map": n_map,
            "p_detect_mean": float(self.p_detect_samples.mean()),
            "p_detect_95": [float(pdq[0]), float(pdq[2])],
            "false_alarms_per_image_mean": float(self.false_alarm_samples.mean()),
            "false_alarms_per_image_95": [float(faq[0]), float(faq[2])],
            "density_per_m2_mean": float(self.density_samples.mean()),
            "density_per_m2_95": [
                float(v) for v in np.quantile(self.density_samples, [0.025, 0.975])
            ],
            **self._sigma2_summary(),
            "samples": len(self.abundance_samples),
        }


def sampler_settings(
    n: int, sweeps: int | None, burn_in: int | None, n_paths: int | None
) -> tuple[int, int, int]:
    """The defaults of :func:`label_posterior` for ``n`` detections."""
    if sweeps is None:
        sweeps = 1500 if n <= 10_000 else max(300, int(1500 * 10_000 / n))
    if burn_in is None:
        burn_in = sweeps // 5
    if n_paths is None:
        n_paths = 128 if n <= 10_000 else 64
    return int(sweeps), int(burn_in), int(n_paths)


def count_tracks(successor: np.ndarray, false_alarm: np.ndarray) -> int:
    return int((~_has_pred(successor) & ~false_alarm).sum())


def association_score(
    src: np.ndarray,
    dst: np.ndarray,
    link: np.ndarray,
    birth: np.ndarray,
    end: np.ndarray,
    succ: np.ndarray,
    alarm: np.ndarray,
) -> float:
    """Score of an association: its links, and the start and end of every real track."""
    real = ~alarm
    return float(
        link_sum(src, dst, link, succ)
        + birth[real & ~_has_pred(succ)].sum()
        + end[real & (succ < 0)].sum()
    )


def map_sparse(
    n: int, src: np.ndarray, dst: np.ndarray, link: np.ndarray, birth: np.ndarray, end: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Exact MAP association with false alarms: the assignment of :func:`map_component` on
    every connected component of the links (independent problems), solved as one
    block-diagonal assignment (each component's block exactly as :func:`map_component`
    builds it, its own cost shift included, so the answer is the per-component one), and lone
    detections in one vectorised step (real when ``birth + end > 0``, else a false alarm)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    succ = np.full(n, -1, dtype=np.int64)
    alarm = (birth + end) <= 0
    if n == 0 or len(src) == 0:
        return succ, alarm, association_score(src, dst, link, birth, end, succ, alarm)
    graph = coo_matrix((np.ones(len(src)), (src, dst)), shape=(n, n))
    n_comp, comp = connected_components(graph, directed=False)
    size = np.bincount(comp, minlength=n_comp)
    # the detections of components of two or more, block by block (stable: time order)
    members = np.argsort(comp, kind="stable")
    members = members[size[comp[members]] > 1]
    c_of = comp[members]
    m = size[c_of]  # each member's block size
    start = np.flatnonzero(np.r_[True, c_of[1:] != c_of[:-1]])  # each block's first member
    first = np.repeat(start, np.diff(np.r_[start, len(members)]))
    local = np.arange(len(members)) - first  # index inside the block
    offset = 2 * first  # the block's first row (and column) of the assignment
    row_of = np.full(n, -1, dtype=np.int64)  # detection -> its row as a predecessor
    row_of[members] = offset + local
    m_of = np.zeros(n, dtype=np.int64)
    m_of[members] = m
    # map_component's shift, per component: max(w) + 1 over the block's weights (0 included)
    top = np.zeros(n_comp)
    np.maximum.at(top, comp[src], link)
    np.maximum.at(top, c_of, end[members])
    np.maximum.at(top, c_of, birth[members])
    shift = top + 1.0
    pr, ps = row_of[members], row_of[members] + m  # a member's row, and its source's row
    lr, ld = row_of[src], row_of[dst]
    lm = m_of[src]
    del row_of, m_of
    # the entries, as int32 indices and costs built in place (10^6 detections have some
    # 10^7 entries: every temporary is 80 MB)
    idx = np.int32 if 2 * len(members) < 2**31 else np.int64
    rows = np.concatenate([lr, pr, ps, pr, ld + lm, ps]).astype(idx)
    cols = np.concatenate([ld, pr + m, pr, pr, lr + lm, ps]).astype(idx)
    del lr, ld, lm, ps
    cost = np.concatenate(
        [shift[comp[src]], shift[c_of], shift[c_of], shift[c_of], shift[comp[src]], shift[c_of]]
    )
    k = len(src)
    q = len(members)
    cost[:k] -= link
    cost[k : k + q] -= end[members]
    cost[k + q : k + 2 * q] -= birth[members]
    size_all = 2 * len(members)
    graph = csr_matrix((cost, (rows, cols)), shape=(size_all, size_all))
    del rows, cols, cost
    match = _assign_blocks(graph, 2 * start, 2 * size[c_of[start]])
    cn = match[pr] - offset  # each member's column, local to its block
    linked = (cn < m) & (cn != local)
    succ[members[linked]] = members[first[linked] + cn[linked]]
    alarm[members] = cn == local
    return succ, alarm, association_score(src, dst, link, birth, end, succ, alarm)


#: blocks of the assignment up to this many rows are solved dense (in parallel); larger ones
#: by scipy's sparse solver
DENSE_BLOCK_MAX = 1024


def _assign_blocks(graph: csr_matrix, block_start: np.ndarray, block_size: np.ndarray):
    """Each row's column in the minimum-cost perfect assignment of a block-diagonal sparse
    matrix (blocks ``block_start[b] .. + block_size[b]``): small blocks dense and in
    parallel (:func:`reefcensus.aggregate.sampler.assign_blocks`), the others with
    ``min_weight_full_bipartite_matching``."""
    from reefcensus.aggregate import sampler

    small = block_size <= DENSE_BLOCK_MAX
    match, ok = sampler.assign_blocks(
        graph.indptr,  # int32 or int64, as scipy made them: not copied
        graph.indices,
        graph.data,
        block_start[small].astype(np.int64),
        block_size[small].astype(np.int64),
    )
    if not ok.all():  # cannot happen: every row has its false-alarm or dummy column
        raise RuntimeError("an assignment block has no perfect matching")
    if not small.all():
        idx = np.concatenate(
            [
                np.arange(a, a + k)
                for a, k in zip(block_start[~small], block_size[~small], strict=True)
            ]
        )
        r, c = min_weight_full_bipartite_matching(graph[idx][:, idx])
        match[idx[r]] = idx[c]
    return match


def map_component(
    n: int, src: np.ndarray, dst: np.ndarray, link: np.ndarray, birth: np.ndarray, end: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Exact MAP association with false alarms, as a sparse assignment.

    Rows: detections as predecessors, then one "source" per detection; columns: detections as
    successors, then one "sink" per detection.  Row j -> column k is the link j -> k; j -> sink
    j ends j's track (``end[j]``); source k -> k starts one (``birth[k]``); k -> k makes k a
    false alarm (0).  Left-over sources and sinks pair up at 0: source k with sink k, or, for
    a link j -> k, source k with sink j (the only pairs any valid association needs), so the
    problem stays sparse (``2 L + 4 n`` entries).  Returns ``(successor, false_alarm, score)``.
    """
    ar = np.arange(n)
    rows = np.concatenate([src, ar, n + ar, ar, n + dst, n + ar])
    cols = np.concatenate([dst, n + ar, ar, ar, n + src, n + ar])
    w = np.concatenate([link, end, birth, np.zeros(n), np.zeros(len(src)), np.zeros(n)])
    shift = float(w.max()) + 1.0
    graph = csr_matrix((shift - w, (rows, cols)), shape=(2 * n, 2 * n))
    r, c = min_weight_full_bipartite_matching(graph)
    match = np.empty(2 * n, dtype=np.int64)
    match[r] = c
    cn = match[:n]
    succ = np.where((cn < n) & (cn != ar), cn, -1)
    alarm = cn == ar
    return succ, alarm, association_score(src, dst, link, birth, end, succ, alarm)


def map_with_count(
    n: int,
    src: np.ndarray,
    dst: np.ndarray,
    link: np.ndarray,
    birth: np.ndarray,
    end: np.ndarray,
    target: int,
    *,
    iterations: int = 40,
    tolerance: int = 0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The best association with ``target`` tracks (or the nearest count reachable, or one
    within ``tolerance``): a Lagrange bonus ``c`` on every track start, found by bisection
    (the number of tracks of the MAP grows with ``c``).  The score returned is without the
    bonus."""
    lo, hi = -50.0, 50.0
    best = map_sparse(n, src, dst, link, birth, end)
    best_gap = abs(count_tracks(best[0], best[1]) - target)
    for _ in range(iterations):
        c = (lo + hi) / 2
        succ, alarm, _ = map_sparse(n, src, dst, link, birth + c, end)
        k = count_tracks(succ, alarm)
        if abs(k - target) < best_gap:
            best_gap = abs(k - target)
            best = (succ, alarm, association_score(src, dst, link, birth, end, succ, alarm))
        if abs(k - target) <= tolerance:
            break
        if k < target:
            lo = c
        else:
            hi = c
    return best


def _has_pred(succ: np.ndarray) -> np.ndarray:
    out = np.zeros(len(succ), dtype=bool)
    out[succ[succ >= 0]] = True
    return out


def link_sum(src, dst, link, succ) -> float:
    chosen = succ[src] == dst
    return float(link[chosen].sum())


def _csr(n: int, src: np.ndarray, dst: np.ndarray):
    """Out-links (links are sorted by src) and in-links of each detection."""
    out_ptr = np.searchsorted(src, np.arange(n + 1)).astype(np.int64)
    by_dst = np.argsort(dst, kind="stable")
    in_ptr = np.searchsorted(dst[by_dst], np.arange(n + 1)).astype(np.int64)
    return out_ptr, in_ptr, src[by_dst].astype(np.int64), by_dst.astype(np.int64)


def _footprint_arrays(
    footprints: pd.DataFrame,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Image times (sorted) and boxes, the tuple ``(xmin, ymin, xmax, ymax)`` of (m,)
    arrays; images without a finite time or box, or with an empty box, left out.  The
    table's own columns when they are float, sorted and clean (no copy: a survey of 10^6
    detections has some 10^7 images)."""
    need = ["timestamp", "xmin", "ymin", "xmax", "ymax"]
    missing = [c for c in need if c not in footprints]
    if missing:
        raise InputError(
            None,
            f"image footprints lack column(s) {missing}",
            expected="timestamp, xmin, ymin, xmax, ymax (one row per image, world frame)",
        )
    cols = [footprints[c].to_numpy(float) for c in need]
    t = cols[0]
    if not bool(np.all(t[1:] >= t[:-1])):
        order = np.argsort(t, kind="stable")
        cols = [c[order] for c in cols]
    t, x0, y0, x1, y1 = cols
    bad = ~(np.isfinite(t) & np.isfinite(x0) & np.isfinite(y0) & np.isfinite(x1) & np.isfinite(y1))
    bad |= (x1 <= x0) | (y1 <= y0)
    if bad.any():
        t, x0, y0, x1, y1 = (c[~bad] for c in cols)
    return t, (x0, y0, x1, y1)


def _score_log_ratio(det: pd.DataFrame, priors: Priors) -> np.ndarray:
    """Each detection's score log likelihood ratio, true against false (0 everywhere without
    a score model); a score model needs a ``score`` column."""
    if priors.score_model is None:
        return np.zeros(len(det))
    if "score" not in det:
        raise InputError(
            None,
            "the score model weighs each detection by its score, but the table has no 'score'",
            field="score",
            expected="a detector score in [0, 1] per detection",
        )
    return priors.score_model.log_ratio(det["score"].to_numpy(float))


def label_posterior(
    det: pd.DataFrame,
    footprints: pd.DataFrame,
    *,
    model: RandomWalkModel,
    priors: Priors = Priors(),
    sweeps: int | None = None,
    burn_in: int | None = None,
    horizon_s: float = 600.0,
    n_paths: int | None = None,
    p_simulate: float = 0.01,
    seed: int = 0,
    birth_density: np.ndarray | None = None,
    label: str = "",
    sample: bool = True,
    p_detect_range: tuple[float, float] | None = None,
) -> LabelPosterior:
    """Sample the posterior of one label's detections (``timestamp, x, y``; time-ordered).

    ``sweeps`` (default: 1500 up to 10^4 detections, fewer above, at least 300; the Monte
    Carlo error of a survey's total shrinks as it grows), ``burn_in`` (default a fifth),
    ``n_paths`` simulated paths per missed-detection term (128 up to 10^4 detections, 64
    above).  ``sample=False`` (both parameters fixed in ``priors``) skips the chain: the
    MAP association alone, without an interval.  ``p_detect_range``: the chain draws P_D
    from a fine grid of :data:`P_DETECT_FINE` points over that range instead of the whole
    coarse grid (a large survey's P_D posterior is narrower than the coarse grid's steps);
    should it reach an end of the range in more than 1 % of its sweeps, it is run again on
    the whole grid."""
    from reefcensus.aggregate import sampler

    n = len(det)
    sweeps, burn_in, n_paths = sampler_settings(n, sweeps, burn_in, n_paths)
    if not sample:
        if priors.p_detect is None or priors.false_alarms_per_image is None:
            raise ValueError("sample=False needs P_D and false alarms fixed in priors")
        sweeps = burn_in = 0
    t = det["timestamp"].to_numpy(float)
    x = det["x"].to_numpy(float)
    y = det["y"].to_numpy(float)
    img_t, boxes = _footprint_arrays(footprints)
    # σ² on its grid (learnt), or the model's alone; the links are gated with the widest
    sig_grid = np.array([model.sigma2_m2_per_s])
    if priors.learn_sigma2 and sample:
        sig_grid = model.sigma2_m2_per_s * np.asarray(priors.sigma2_factors, dtype=float)
    models = [replace(model, sigma2_m2_per_s=float(v)) for v in sig_grid]
    links = gated_links(det, models[int(np.argmax(sig_grid))])
    src, dst = links.src.astype(np.int64), links.dst.astype(np.int64)
    score_ratio = _score_log_ratio(det, priors)  # 0 without a score model
    if len(sig_grid) == 1:
        ds_all = links.ds[None, :]
    else:
        ds_all = np.stack(
            [m.link(t[dst] - t[src], x[dst] - x[src], y[dst] - y[src])[0] for m in models]
        )
    ds_all = ds_all + score_ratio[dst]  # a link makes its detection real
    grid = P_DETECT_GRID
    a, b = priors.p_detect_beta
    shape, rate = priors.false_alarms_gamma
    fixed_gi = -1 if priors.p_detect is None else int(np.argmin(np.abs(grid - priors.p_detect)))
    fixed_lam = -1.0 if priors.false_alarms_per_image is None else priors.false_alarms_per_image
    if fixed_lam == 0.0:
        fixed_lam = 1e-9
    gi0 = fixed_gi if fixed_gi >= 0 else int(np.argmin(np.abs(grid - a / (a + b))))
    lam0 = fixed_lam if fixed_lam > 0 else max(len(det) * 0.1 / max(len(img_t), 1), 1e-6)
    fine = sample and p_detect_range is not None and fixed_gi < 0
    if fine:
        assert p_detect_range is not None
        # a fine grid over that range alone (the rest has no posterior mass): a large
        # survey's P_D posterior is narrower than the whole grid's steps, and a chain on
        # coarse steps stays where it starts
        lo, hi = max(p_detect_range[0], 0.01), min(p_detect_range[1], 0.995)
        grid = np.round(np.linspace(lo, hi, P_DETECT_FINE), 6)
        gi0 = int(np.argmin(np.abs(grid - np.clip(a / (a + b), lo, hi))))
    # the miss terms on the whole P_D grid for the chain; at the one fixed P_D without it
    # (each grid point's column is computed alone: the same numbers either way)
    columns = np.arange(len(grid)) if sample else np.array([gi0])
    terms = [
        sampler.miss_terms(
            t,
            x,
            y,
            img_t,
            boxes,
            src,
            dst,
            float(v),
            model.localisation_sd_m,
            horizon_s,
            grid[columns],
            int(n_paths),
            int(seed),
            float(p_simulate),
        )
        for v in sig_grid
    ]
    before, after, between = (np.stack([tm[i] for tm in terms]) for i in range(3))
    del terms
    rho = np.full(n, model.density_per_m2) if birth_density is None else np.asarray(birth_density)
    birth_base = np.log(rho * model.footprint_area_m2) + score_ratio  # so does a start
    rho_ref = float(model.density_per_m2)

    def weights(p_detect: float, gi: int, lam: float, rho: float, si: int = 0):
        """Birth, end and link log-weights (the sampler's B, E, L) at these parameters; the
        miss terms are those of P_D grid point ``gi`` and σ² grid point ``si``."""
        lpd, llam = np.log(p_detect), np.log(lam)
        col = int(np.flatnonzero(columns == gi)[0])
        return (
            birth_base + np.log(rho / rho_ref) + lpd - llam + before[si, :, col],
            after[si, :, col].astype(float),
            ds_all[si] + lpd - llam + between[si, :, col],
        )

    if not sample:  # the MAP association at the fixed parameters alone
        birth, end, link = weights(grid[gi0], gi0, lam0, rho_ref)
        map_succ, map_alarm, score = map_sparse(n, src, dst, link, birth, end)
        map_count = count_tracks(map_succ, map_alarm)
        return LabelPosterior(
            label=label,
            abundance_samples=np.array([map_count]),
            p_detect_samples=grid[[gi0]],
            false_alarm_samples=np.array([float(lam0)]),
            density_samples=np.array([rho_ref]),
            p_real=np.where(map_alarm, 0.0, 1.0),
            successor=map_succ,
            false_alarm=map_alarm,
            map_score=score,
            map_abundance=map_count,
            sampled=False,
        )
    out_ptr, in_ptr, in_src, in_lid = _csr(n, src, dst)
    si0 = int(np.argmin(np.abs(np.log(sig_grid / model.sigma2_m2_per_s))))  # the given σ²
    birth, end, link = weights(grid[gi0], gi0, lam0, rho_ref, si0)
    succ, alarm, _ = map_sparse(n, src, dst, link, birth, end)
    pred = np.full(n, -1, dtype=np.int64)
    pred[succ[succ >= 0]] = np.flatnonzero(succ >= 0)
    succ_link = np.full(n, -1, dtype=np.int64)
    has = succ >= 0
    if has.any():
        # index of each chosen link in the (src, dst)-sorted link arrays
        key = src * (n + 1) + dst
        succ_link[has] = np.searchsorted(key, np.flatnonzero(has) * (n + 1) + succ[has])
    aeff = np.zeros((len(sig_grid), 0))
    if priors.learn_density and len(img_t):
        # A_eff(P_D) from the first 5,000 images, scaled to all (a survey of similar legs)
        w = min(len(img_t), 5000)
        span = max(float(img_t[w - 1] - img_t[0]), 1.0)
        aeff = np.stack(
            [
                sampler.effective_area(
                    img_t[:w],
                    tuple(b[:w] for b in boxes),
                    float(v),
                    grid,
                    4096,
                    int(seed),
                    min(3.0 * np.sqrt(v * span), 10.0),
                )
                * (len(img_t) / w)
                for v in sig_grid
            ]
        )
    k_s, g_s, lam_s, real_count, rho_s, s_s = sampler.gibbs(
        out_ptr,
        dst,
        in_ptr,
        in_src,
        in_lid,
        birth_base,
        ds_all,
        before,
        after,
        between,
        grid,
        float(len(img_t)),
        float(a),
        float(b),
        float(shape),
        float(rate),
        fixed_gi,
        float(fixed_lam),
        succ.astype(np.int64),
        succ_link,
        pred,
        alarm.copy(),
        gi0,
        float(lam0),
        int(sweeps),
        int(burn_in),
        int(seed),
        aeff,
        float(priors.density_shape),
        float(priors.density_shape) / rho_ref,
        rho_ref,
        np.zeros(len(sig_grid)),  # flat on the (log-spaced) σ² grid
        -1 if len(sig_grid) > 1 else 0,
        si0,
    )
    if fine and len(g_s):
        # the chain reached an end of its range that is not P_D's: the range was too
        # narrow, so the whole grid after all
        edge = [g for g in (0, len(grid) - 1) if 0.01 < grid[g] < 0.995]
        if any(np.mean(g_s == g) > 0.01 for g in edge):
            return label_posterior(
                det,
                footprints,
                model=model,
                priors=priors,
                sweeps=sweeps,
                burn_in=burn_in,
                horizon_s=horizon_s,
                n_paths=n_paths,
                p_simulate=p_simulate,
                seed=seed,
                birth_density=birth_density,
                label=label,
                sample=sample,
            )
    kept = max(sweeps - burn_in, 1)
    rho_mean = float(rho_s.mean()) if len(rho_s) else rho_ref
    p_mean = float(grid[g_s].mean()) if len(g_s) else float(grid[gi0])
    lam_mean = float(lam_s.mean()) if len(lam_s) else lam0
    gi_mean = int(np.argmin(np.abs(grid - p_mean)))
    sig_s = sig_grid[s_s] if len(s_s) else sig_grid[[si0]]
    si_mean = int(np.argmin(np.abs(np.log(sig_grid) - np.log(sig_s).mean())))
    birth, end, link = weights(p_mean, gi_mean, lam_mean, rho_mean, si_mean)
    # the MAP association at the posterior mean of the parameters ...
    map_succ, map_alarm, score = map_sparse(n, src, dst, link, birth, end)
    map_count = count_tracks(map_succ, map_alarm)
    # ... and the best one with the posterior median's number of individuals
    target = int(np.median(k_s)) if len(k_s) else map_count
    if target == map_count:
        succ_k, alarm_k, score_k = map_succ, map_alarm, score
    else:
        # within 0.1 % of the target on large surveys (each step is a sparse assignment)
        succ_k, alarm_k, score_k = map_with_count(
            n, src, dst, link, birth, end, target, tolerance=int(0.001 * target)
        )
    return LabelPosterior(
        label=label,
        abundance_samples=k_s,
        p_detect_samples=grid[g_s],
        false_alarm_samples=lam_s,
        density_samples=rho_s if len(rho_s) else np.array([rho_ref]),
        sigma2_samples=sig_s if len(sig_grid) > 1 else None,
        p_real=real_count / kept,
        successor=succ_k,
        false_alarm=alarm_k,
        map_score=score_k,
        map_abundance=map_count,
    )


def _priors_record(priors: Priors) -> dict[str, Any]:
    return {
        "p_detect_beta": list(priors.p_detect_beta),
        "false_alarms_gamma": list(priors.false_alarms_gamma),
        "p_detect_fixed": priors.p_detect,
        "false_alarms_fixed": priors.false_alarms_per_image,
        "score_model": None if priors.score_model is None else priors.score_model.record(),
        "sigma2_factors": list(priors.sigma2_factors) if priors.learn_sigma2 else None,
    }


def aggregate_bayes(
    localised: pd.DataFrame,
    *,
    model: RandomWalkModel | None = None,
    footprints: pd.DataFrame | None = None,
    priors: Priors | None = None,
    label_priors: Mapping[str, Priors] | None = None,
    sweeps: int | None = None,
    burn_in: int | None = None,
    horizon_s: float = 600.0,
    n_paths: int | None = None,
    seed: int = 0,
    posterior: bool = True,
    learn_max: int = 20_000,
) -> Any:
    """Individuals and the abundance posterior of each label (see the module doc).

    ``footprints``: one row per image, ``timestamp, xmin, ymin, xmax, ymax`` (world frame):
    where each image could have seen an animal.  Individuals are the MAP association at the
    posterior mean of ``P_D`` and ``λ``, each with ``p_real`` (the posterior probability that
    its detections are real); detections the MAP calls false alarms go to ``rejected``.

    ``posterior=False`` (for very large surveys): P_D and false alarms are learnt by the chain
    on the first ``learn_max`` detections (in time) only, and the whole survey gets the MAP
    association at those values, without an interval.  With the posterior, a label of more
    than ``learn_max`` detections is sampled on the P_D grid points near those that chain on
    its first ``learn_max`` visited (``p_detect_range`` of :func:`label_posterior`): a tenth
    of the memory of the missed-detection terms at 10^6 detections.

    ``label_priors``: the priors of single labels, in place of ``priors`` for them (e.g. a
    false-alarm prior from each label's verified detections); each label's summary in
    ``meta["labels"]`` records the priors it was given."""
    from reefcensus.aggregate import sampler
    from reefcensus.aggregate.posterior import convolve, summarise
    from reefcensus.aggregate.result import (
        HYPOTHESIS_COLUMNS,
        _by_label,
        _finish,
        _hyp_rows,
        _usable,
    )

    if footprints is None or len(footprints) == 0:
        raise InputError(
            None,
            "the bayes method needs the image footprints (where each image could see an animal)",
            field="footprints",
            expected="a table timestamp, xmin, ymin, xmax, ymax per image (--footprints CSV)",
        )
    model = model or default_model()
    priors = priors or Priors()
    df, rejected = _usable(localised, need_time=True)
    df = df.sort_values("timestamp", kind="stable").reset_index(drop=True)
    per_label = []
    labels: dict[str, dict[str, Any]] = {}
    pmfs = []
    p_real_all: list[float] = []  # per individual, in the order of the members
    alarms: list[pd.DataFrame] = []
    for i, (label, idx) in enumerate(_by_label(df)):
        sub = df.iloc[idx].reset_index(drop=True)
        given = (label_priors or {}).get(label, priors)
        used = given
        label_model = model
        fixed = given.p_detect is not None and given.false_alarms_per_image is not None
        pilot = None  # the chain on the first learn_max detections, for a large survey
        if not fixed and (not posterior or (len(sub) > learn_max and given.p_detect is None)):
            first = sub.iloc[:learn_max]
            t_end = float(first["timestamp"].max()) + horizon_s
            pilot = label_posterior(
                first,
                footprints[footprints["timestamp"] <= t_end],
                model=model,
                priors=given,
                horizon_s=horizon_s,
                seed=seed + i,
                label=label,
            )
        p_range = None
        if posterior and pilot is not None:
            # the whole survey's chain on a fine grid over the P_D values the pilot's chain
            # visited, and 1.5 coarse steps on either side (its P_D posterior is narrower)
            step = float(P_DETECT_GRID[1] - P_DETECT_GRID[0])
            p_range = (
                float(pilot.p_detect_samples.min()) - 1.5 * step,
                float(pilot.p_detect_samples.max()) + 1.5 * step,
            )
        if not posterior and pilot is not None:
            learnt = pilot
            used = replace(
                given,
                p_detect=float(learnt.p_detect_samples.mean()),
                false_alarms_per_image=float(learnt.false_alarm_samples.mean()),
                learn_sigma2=False,
            )
            label_model = replace(model, density_per_m2=float(learnt.density_samples.mean()))
            if learnt.sigma2_samples is not None:  # σ² learnt too: its posterior mean
                label_model = replace(
                    label_model, sigma2_m2_per_s=float(learnt.sigma2_samples.mean())
                )
        post = label_posterior(
            sub,
            footprints,
            model=label_model,
            priors=used,
            sweeps=sweeps,
            burn_in=burn_in,
            horizon_s=horizon_s,
            n_paths=n_paths,
            seed=seed + i,
            label=label,
            sample=posterior,
            p_detect_range=p_range,
        )
        # the tracks of the association (false alarms are lone detections: left out)
        order, ptr = sampler.chain_order(post.successor)
        real = ~post.false_alarm[order[ptr[:-1]]]
        pieces = np.split(order, ptr[1:-1])
        tracks = [p.tolist() for p, r in zip(pieces, real, strict=True) if r]
        members = [idx[p] for p, r in zip(pieces, real, strict=True) if r]
        p_real_all += np.maximum.reduceat(post.p_real[order], ptr[:-1])[real].tolist()
        fa = np.flatnonzero(post.false_alarm)
        if len(fa):
            alarms.append(
                pd.DataFrame(
                    {
                        "detection_id": sub["detection_id"].to_numpy()[fa],
                        "reason": [
                            f"false alarm (posterior MAP; P(real) = {p:.2f})"
                            for p in post.p_real[fa]
                        ],
                    }
                )
            )
        summary = post.summary()
        summary["priors"] = _priors_record(given)
        labels[label] = summary
        pmfs.append(post.pmf())
        hyp = pd.DataFrame(
            _hyp_rows(label, 0, [(post.map_score, tracks)], sub["detection_id"].to_numpy()),
            columns=HYPOTHESIS_COLUMNS,
        )
        per_label.append((members, hyp))
    if alarms:
        rejected = pd.concat([rejected, *alarms], ignore_index=True)
    result = _finish(
        df,
        rejected,
        per_label,
        "bayes",
        {
            "labels": labels,
            "sigma2_m2_per_s": model.sigma2_m2_per_s,
            "density_per_m2": model.density_per_m2,
            "localisation_sd_m": model.localisation_sd_m,
            "priors": _priors_record(priors),
            "sweeps": sampler_settings(len(df), sweeps, burn_in, n_paths)[0],
            "seed": seed,
        },
    )
    # individuals come out in the order of the members: the probability that each is real
    result.individuals["p_real"] = p_real_all
    if pmfs:
        lo, pmf = convolve(pmfs)
        result.meta.update(summarise(lo, pmf))
        cdf = np.cumsum(pmf)
        result.meta["abundance_median"] = int(lo + np.searchsorted(cdf, 0.5))
        result.meta["abundance_map"] = int(sum(v["abundance_map"] for v in labels.values()))
        if not posterior:
            result.meta.update(
                {
                    "abundance_mean": float(result.meta["abundance_map"]),
                    "abundance_mode": None,
                    "abundance_low_95": None,
                    "abundance_high_95": None,
                }
            )
        result.meta["posterior"] = posterior
        result.abundance_pmf = pd.DataFrame(
            {"abundance": lo + np.arange(len(pmf)), "probability": pmf}
        )
    else:  # no usable detection: nobody was seen
        result.meta.update(
            {
                "abundance_mean": 0.0,
                "abundance_mode": 0,
                "abundance_median": 0,
                "abundance_low_95": 0,
                "abundance_high_95": 0,
                "abundance_map": 0,
            }
        )
        result.abundance_pmf = pd.DataFrame({"abundance": [0], "probability": [1.0]})
    return result
