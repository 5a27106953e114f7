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
- the walk's ``σ²`` and the localisation error are learnt too (by default; flat priors on
  the log scale over 1/100 to 100 times the given ``σ²`` and 0.02-2 m, so a survey whose
  animals move faster, or whose fixes are worse, than assumed is not over-counted): Metropolis
  steps given the association in the chain, with the missed-detection terms computed at the
  values pilot chains learnt (they depend on the walk far less than the links do);
- optionally the detector's scores: a detection of score ``s`` is ``f_true(s) / f_false(s)``
  times as likely real as false (``Priors.score_model``, fitted to verified detections,
  :mod:`.evidence`), a factor on every detection the association calls real.

The unknowns are which detections are false alarms, how the others chain into tracks, ``P_D``
and ``λ``.  :func:`reefcensus.aggregate.sampler.gibbs` samples them jointly (exact Gibbs moves
plus an MCMCDA switch move); the abundance of a sample is its number of tracks: the number of
distinct real individuals among the detections, which is what an ecologist counts.  Reported:
mean, mode, the central 95 % interval, the MAP association (exact assignment at the posterior
mean of ``P_D`` and ``λ``) and, for every individual of the MAP, the posterior probability that
its detections are real.  ``P_D``, ``λ``, ``σ²`` or the localisation error may be fixed
instead of learnt.  Model checks: two chains (seeded; the second from every detection an
individual of its own) give R-hat and the effective sample size of the abundance; a
posterior predictive check compares the chosen links beyond their displacement's 95 %
point with replicates from the model; each reason to distrust the interval is a note in
the result.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

from reefcensus.aggregate.covariates import habitat_inputs
from reefcensus.aggregate.density import no_habitat
from reefcensus.aggregate.links import gated_links
from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.errors import InputError

#: the P_D grid of the sampler (griddy Gibbs): 0.02 .. 0.99
P_DETECT_GRID = np.round(np.linspace(0.02, 0.99, 50), 4)
#: points of the fine P_D grid over a range (``p_detect_range`` of :func:`label_posterior`)
P_DETECT_FINE = 25
#: fewer kept sweeps per chain than this, or a smaller effective sample size of the
#: abundance, and the result says its interval is not to be trusted
MIN_KEPT_SWEEPS = 100
MIN_ESS = 100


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
    #: learn the walk's σ² (default) within ``sigma2_range_factor`` times the model's σ²
    #: (a flat prior on the log scale: no pull towards the model's value); False: the
    #: model's σ² is taken as known
    learn_sigma2: bool = True
    sigma2_range_factor: tuple[float, float] = (0.01, 100.0)
    #: learn the localisation error (one per survey and label, the s.d. per axis of a
    #: detection's position; default) within ``localisation_sd_range_m`` (flat on the log
    #: scale); False: the model's ``localisation_sd_m`` is taken as known
    learn_localisation: bool = True
    localisation_sd_range_m: tuple[float, float] = (0.02, 2.0)
    #: the detector's score distributions of true and false detections
    #: (:class:`~reefcensus.aggregate.evidence.ScoreModel`, e.g. from verified detections):
    #: each detection the method calls real is weighed by its score's likelihood ratio; None:
    #: scores are not used
    score_model: Any = None
    #: the habitat covariates of the density (:class:`~reefcensus.aggregate.covariates.
    #: DensityCovariates`): ln ρ(x) = ln ρ + b · z(x), b learnt (:mod:`.density`); None:
    #: a homogeneous density
    density_covariates: Any = None
    #: b fixed instead of learnt (one per covariate; the MAP without a chain)
    density_coefficients: tuple[float, ...] | None = None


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
    #: σ² (m² s^-1) and the localisation error (m) per kept sweep: None unless learnt
    sigma2_samples: np.ndarray | None = None
    localisation_samples: np.ndarray | None = None
    #: the abundance per kept sweep of each chain (for R-hat and the effective sample size)
    chain_abundance: list[np.ndarray] | None = None
    #: the posterior predictive check of the links: per kept sweep, how many chosen links
    #: are beyond their displacement's 95 % point, observed and in a replicate
    check_far_links: tuple[np.ndarray, np.ndarray] | None = None
    #: individuals of the reported association seen once: observed, and the model's
    #: expectation and variance
    check_seen_once: tuple[int, float, float] | None = None
    #: the bounds of the learnt σ² and localisation error
    walk_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    #: the (σ², localisation error) the miss terms were computed at
    walk_plug_in: tuple[float, float] | None = None
    #: the habitat coefficients b per kept sweep (S, C) and their covariates; the
    #: detections on nodata cells (given the mean habitat)
    coefficient_samples: np.ndarray | None = None
    covariates: Any = None
    habitat_nodata: int = 0

    def _walk_summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, v in (
            ("sigma2_m2_per_s", self.sigma2_samples),
            ("localisation_sd_m", self.localisation_samples),
        ):
            if v is not None and len(v):
                out[f"{key}_mean"] = float(v.mean())
                out[f"{key}_95"] = [float(q) for q in np.quantile(v, [0.025, 0.975])]
        return out

    def diagnostics(self) -> dict[str, Any]:
        """R-hat (split, Gelman et al. 2013) and effective sample size of the abundance over
        the chains, the posterior predictive p-value of the far links, and ``notes``: one
        line for each reason to distrust the interval."""
        from reefcensus.aggregate.posterior import split_rhat_ess

        notes: list[str] = []
        out: dict[str, Any] = {"chains": 0, "abundance_rhat": None, "abundance_ess": None}
        if not self.sampled:
            return {**out, "model_check": None, "notes": notes}
        chains = self.chain_abundance or [self.abundance_samples]
        per_chain = min(len(c) for c in chains)
        rhat, ess = split_rhat_ess(chains)
        out.update(
            chains=len(chains),
            abundance_rhat=None if not np.isfinite(rhat) else round(float(rhat), 4),
            abundance_ess=None if not np.isfinite(ess) else round(float(ess), 1),
        )
        if per_chain < MIN_KEPT_SWEEPS:
            notes.append(
                f"only {per_chain} kept sweep(s) per chain: too few for an interval "
                f"(use {5 * MIN_KEPT_SWEEPS} sweeps or more)"
            )
        elif not np.isfinite(rhat) or rhat > 1.05:
            notes.append(
                f"the chains disagree on the abundance (R-hat {rhat:.2f} > 1.05): run more sweeps"
            )
        elif np.isfinite(ess) and ess < MIN_ESS:
            notes.append(
                f"effective sample size of the abundance {ess:.0f} (< {MIN_ESS}): the interval "
                "is rough; run more sweeps"
            )
        check = None
        if self.check_far_links is not None and len(self.check_far_links[0]):
            obs, rep = self.check_far_links
            p = float(np.mean(rep > obs) + 0.5 * np.mean(rep == obs))
            far = float(obs.mean())
            check = {
                "statistic": "chosen links beyond their displacement's 95 % point",
                "observed_mean": far,
                "replicated_mean": float(rep.mean()),
                "p_value": round(p, 4),
                "fits": bool(p >= 0.01),
            }
            if p < 0.01:
                notes.append(
                    f"model check: {far:.1f} links beyond their 95 % point, the model expects "
                    f"{rep.mean():.1f} (p = {p:.3f}): positions or motion are not as modelled "
                    "(bad fixes, directed movement?); the count may be too high"
                )
        if self.check_seen_once is not None:
            once, expected, var = self.check_seen_once
            z = (once - expected) / np.sqrt(var + 1.0)
            check = {
                **(check or {}),
                "seen_once_observed": once,
                "seen_once_expected": round(expected, 2),
                "seen_once_z": round(float(z), 2),
            }
            check["fits"] = bool(check.get("fits", True) and z <= 3.0)
            if z > 3.0:
                notes.append(
                    f"model check: {once} individuals seen once, the model expects "
                    f"{expected:.1f}: some may be bad fixes or false alarms counted as animals"
                )
        if self.walk_bounds is not None:
            for name, v, (lo, hi) in (
                ("σ²", self.sigma2_samples, self.walk_bounds[0]),
                ("the localisation error", self.localisation_samples, self.walk_bounds[1]),
            ):
                if v is None or not len(v):
                    continue
                med = float(np.median(v))
                if med < lo * 1.1 or med > hi / 1.1:
                    notes.append(
                        f"{name} learnt at the end of its range ({med:.3g}; range "
                        f"{lo:.3g}-{hi:.3g}): give it, or widen the range"
                    )
        if self.habitat_nodata:
            notes.append(
                f"{self.habitat_nodata} detection(s) on nodata cells of the covariates (outside "
                "the footprints): given the mean habitat"
            )
        out["model_check"] = check
        out["notes"] = notes
        return out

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
            **self._walk_summary(),
            **self._habitat_summary(),
            "samples": len(self.abundance_samples),
            **self.diagnostics(),
        }

    def _habitat_summary(self) -> dict[str, Any]:
        if self.covariates is None or self.coefficient_samples is None:
            return {}
        from reefcensus.aggregate.density import coefficient_summary

        return coefficient_summary(
            self.covariates, self.coefficient_samples, self.habitat_nodata, self.sampled
        )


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
    walk_plug_in: tuple[float, float] | None = None,
    chains: int = 2,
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
    the whole grid.

    The walk's σ² and the localisation error are learnt (``priors.learn_sigma2``,
    ``priors.learn_localisation``; the model's values are then the starting points, its
    σ² the centre of the prior's range): pilot chains of a third of the sweeps (at most
    :data:`WALK_ROUNDS`) learn them with the miss terms at the values the previous one
    learnt, until they stay within 25 % (σ²) and 20 % (localisation error) of them; then
    ``chains`` chains (seeded, the first from the MAP association, the others from every
    detection an individual of its own) sample the posterior with the miss terms at that
    plug-in.  ``walk_plug_in``: (σ², localisation error) for the miss terms, no pilots."""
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
    learn = np.array(
        [priors.learn_sigma2 and sample, priors.learn_localisation and sample], dtype=np.bool_
    )
    lo_s2, hi_s2 = walk_bounds(model, priors)
    run = dict(
        t=t, x=x, y=y, img_t=img_t, boxes=boxes, det=det, model=model, priors=priors,
        horizon_s=horizon_s, p_simulate=p_simulate, seed=seed, birth_density=birth_density,
        sample=sample, p_detect_range=p_detect_range, learn=learn,
    )  # fmt: skip
    plug = walk_plug_in
    if plug is None:
        plug = (
            float(np.clip(model.sigma2_m2_per_s, lo_s2, hi_s2))
            if learn[0]
            else model.sigma2_m2_per_s,
            float(np.clip(model.localisation_sd_m, *priors.localisation_sd_range_m))
            if learn[1]
            else model.localisation_sd_m,
        )
        if learn.any():
            # pilot chains: the miss terms and the gates at the walk the last one learnt,
            # until it stays put (the chain learns the walk from the links; the miss terms
            # move little with it and are computed at one walk, this plug-in)
            pilot_sweeps = min(sweeps, max(300, sweeps // 3))
            for _ in range(WALK_ROUNDS):
                pilot = _sample(
                    **run,
                    plug=plug,
                    sweeps=pilot_sweeps,
                    burn_in=pilot_sweeps // 5,
                    n_paths=min(n_paths, 32),
                    chains=1,
                )
                if pilot is None:  # the fine P_D range too narrow: the final run sees to it
                    break
                s2_p, loc_p = pilot.sigma2_samples, pilot.localisation_samples
                new = (
                    float(np.median(s2_p)) if s2_p is not None else plug[0],
                    float(np.median(loc_p)) if loc_p is not None else plug[1],
                )
                moved = abs(np.log(new[0] / plug[0])) if learn[0] else 0.0
                moved_loc = abs(np.log(new[1] / plug[1])) if learn[1] else 0.0
                plug = new
                if moved < np.log(1.25) and moved_loc < np.log(1.2):
                    break
    out = _sample(**run, plug=plug, sweeps=sweeps, burn_in=burn_in, n_paths=n_paths, chains=chains)
    if out is None:  # the fine P_D range was too narrow: the whole grid after all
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
            walk_plug_in=plug,
            chains=chains,
        )
    out.label = label
    out.walk_plug_in = plug
    return out


#: pilot chains at most, each at the walk the one before learnt, before the final chains
WALK_ROUNDS = 3
#: the gates of a learnt walk: its plug-in σ² times this, its localisation error times the
#: square root (links that far are kept, so that the chain can reach them)
GATE_WIDEN = 4.0


def walk_bounds(model: RandomWalkModel, priors: Priors) -> tuple[float, float]:
    """The range of the learnt σ² (m² s^-1): ``priors.sigma2_range_factor`` times the
    model's (nominal) σ²."""
    nominal = max(model.sigma2_m2_per_s, 1e-6)
    f_lo, f_hi = priors.sigma2_range_factor
    return nominal * f_lo, nominal * f_hi


def _sample(
    *,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    img_t: np.ndarray,
    boxes: tuple[np.ndarray, ...],
    det: pd.DataFrame,
    model: RandomWalkModel,
    priors: Priors,
    horizon_s: float,
    p_simulate: float,
    seed: int,
    birth_density: np.ndarray | None,
    sample: bool,
    p_detect_range: tuple[float, float] | None,
    learn: np.ndarray,
    plug: tuple[float, float],
    sweeps: int,
    burn_in: int,
    n_paths: int,
    chains: int,
) -> LabelPosterior | None:
    """One run of :func:`label_posterior`: the gates, miss terms and effective area at the
    plug-in walk ``plug`` (σ², localisation error), the MAP association there, and
    ``chains`` chains (the first from the MAP, the others from every detection an
    individual of its own), with the walk learnt in them where ``learn`` says.  None: the
    fine P_D range was too narrow (rerun on the whole grid)."""
    from reefcensus.aggregate import sampler

    n = len(det)
    plug_model = replace(model, sigma2_m2_per_s=float(plug[0]), localisation_sd_m=float(plug[1]))
    gate_model = replace(
        plug_model,
        sigma2_m2_per_s=plug_model.sigma2_m2_per_s * (GATE_WIDEN if learn[0] else 1.0),
        localisation_sd_m=plug_model.localisation_sd_m * (np.sqrt(GATE_WIDEN) if learn[1] else 1.0),
    )
    links = gated_links(det, gate_model)
    src, dst = links.src.astype(np.int64), links.dst.astype(np.int64)
    score_ratio = _score_log_ratio(det, priors)  # 0 without a score model
    link_dt = t[dst] - t[src]
    link_r2 = (x[dst] - x[src]) ** 2 + (y[dst] - y[src]) ** 2
    # a link makes its detection real
    link_const = np.log(model.footprint_area_m2 / (2 * np.pi)) + score_ratio[dst]
    ds = plug_model.link(link_dt, x[dst] - x[src], y[dst] - y[src])[0] + score_ratio[dst]
    gate_var = link_dt * gate_model.sigma2_m2_per_s + 2 * gate_model.localisation_sd_m**2
    link_r2max = np.minimum(gate_model.gate_d2 * gate_var, gate_model.gate_max_distance_m**2)
    grid = P_DETECT_GRID
    a, b = priors.p_detect_beta
    shape, rate = priors.false_alarms_gamma
    fixed_gi = -1 if priors.p_detect is None else int(np.argmin(np.abs(grid - priors.p_detect)))
    fixed_lam = -1.0 if priors.false_alarms_per_image is None else priors.false_alarms_per_image
    if fixed_lam == 0.0:
        fixed_lam = 1e-9
    gi0 = fixed_gi if fixed_gi >= 0 else int(np.argmin(np.abs(grid - a / (a + b))))
    lam0 = fixed_lam if fixed_lam > 0 else max(n * 0.1 / max(len(img_t), 1), 1e-6)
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
    before, after, between = (
        v[None]
        for v in sampler.miss_terms(
            t,
            x,
            y,
            img_t,
            boxes,
            src,
            dst,
            float(plug_model.sigma2_m2_per_s),
            float(plug_model.localisation_sd_m),
            horizon_s,
            grid[columns],
            int(n_paths),
            int(seed),
            float(p_simulate),
        )
    )
    rho = np.full(n, model.density_per_m2) if birth_density is None else np.asarray(birth_density)
    birth_base = np.log(rho * model.footprint_area_m2) + score_ratio  # so does a start
    rho_ref = float(model.density_per_m2)
    covariates = priors.density_covariates
    det_z, nodata = (None, 0) if covariates is None else covariates.standardised(x, y)
    fixed_b = priors.density_coefficients
    if det_z is not None and fixed_b is not None:  # b known: a start's term b · z
        birth_base = birth_base + det_z @ np.asarray(fixed_b, float)

    def weights(
        p_detect: float, gi: int, lam: float, rho: float, link_ds: np.ndarray, hab: Any = 0.0
    ):
        """Birth, end and link log-weights (the sampler's B, E, L) at these parameters; the
        miss terms are those of P_D grid point ``gi``; ``hab``: each start's b · z."""
        lpd, llam = np.log(p_detect), np.log(lam)
        col = int(np.flatnonzero(columns == gi)[0])
        return (
            birth_base + np.log(rho / rho_ref) + lpd - llam + before[0, :, col] + hab,
            after[0, :, col].astype(float),
            link_ds + lpd - llam + between[0, :, col],
        )

    if not sample:  # the MAP association at the fixed parameters alone
        birth, end, link = weights(grid[gi0], gi0, lam0, rho_ref, ds)
        map_succ, map_alarm, score = map_sparse(n, src, dst, link, birth, end)
        map_count = count_tracks(map_succ, map_alarm)
        return LabelPosterior(
            label="",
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
            coefficient_samples=None if fixed_b is None else np.asarray([fixed_b], float),
            covariates=covariates,
            habitat_nodata=nodata,
        )
    out_ptr, in_ptr, in_src, in_lid = _csr(n, src, dst)
    birth, end, link = weights(grid[gi0], gi0, lam0, rho_ref, ds)
    succ, alarm, _ = map_sparse(n, src, dst, link, birth, end)
    aeff = np.zeros((1, 0))
    habitat = no_habitat(n, len(grid))
    if det_z is not None and fixed_b is None:
        if not priors.learn_density or not len(img_t):
            raise ValueError("density covariates need the density learnt (learn_density)")
        aeff, habitat = habitat_inputs(
            covariates, det_z, img_t, boxes, float(plug_model.sigma2_m2_per_s), grid, int(seed)
        )
    elif priors.learn_density and len(img_t):
        # A_eff(P_D) from the first 5,000 images, scaled to all (a survey of similar legs)
        w = min(len(img_t), 5000)
        span = max(float(img_t[w - 1] - img_t[0]), 1.0)
        v = float(plug_model.sigma2_m2_per_s)
        aeff = (
            sampler.effective_area(
                img_t[:w],
                tuple(b[:w] for b in boxes),
                v,
                grid,
                4096,
                int(seed),
                min(3.0 * np.sqrt(v * span), 10.0),
            )
            * (len(img_t) / w)
        )[None]
    lo_s2, hi_s2 = walk_bounds(model, priors)
    lo_loc, hi_loc = priors.localisation_sd_range_m
    with np.errstate(divide="ignore"):  # a known σ² of 0: ln 0 = -inf, σ² = 0 in the chain
        walk = np.log([plug[0], plug[1], lo_s2, hi_s2, lo_loc, hi_loc])
    results = []
    for c in range(max(int(chains), 1)):
        if c == 0:  # from the MAP association at the plug-in parameters
            c_succ, c_alarm = succ.astype(np.int64), alarm.copy()
        else:  # over-dispersed: every detection an individual of its own
            c_succ, c_alarm = np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=bool)
        pred = np.full(n, -1, dtype=np.int64)
        pred[c_succ[c_succ >= 0]] = np.flatnonzero(c_succ >= 0)
        succ_link = np.full(n, -1, dtype=np.int64)
        has = c_succ >= 0
        if has.any():
            # index of each chosen link in the (src, dst)-sorted link arrays
            key = src * (n + 1) + dst
            succ_link[has] = np.searchsorted(key, np.flatnonzero(has) * (n + 1) + c_succ[has])
        results.append(
            sampler.gibbs_walk(
                out_ptr,
                dst,
                in_ptr,
                in_src,
                in_lid,
                birth_base,
                ds[None, :],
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
                c_succ,
                succ_link,
                pred,
                c_alarm,
                gi0,
                float(lam0),
                int(sweeps),
                int(burn_in),
                int(seed) + 7919 * c,
                aeff,
                float(priors.density_shape),
                float(priors.density_shape) / rho_ref,
                rho_ref,
                np.zeros(1),
                0,
                0,
                walk,
                learn,
                link_dt,
                link_r2,
                link_const,
                link_r2max,
                habitat,
            )
        )
    k_s, g_s, lam_s, _, rho_s, _, s2_s, loc_s, t_obs, t_rep, b_s = (
        np.concatenate([r[i] for r in results]) for i in range(11)
    )
    real_count = np.sum([r[3] for r in results], axis=0)
    if fine and len(g_s):
        # the chain reached an end of its range that is not P_D's: the range was too
        # narrow, so the whole grid after all
        edge = [g for g in (0, len(grid) - 1) if 0.01 < grid[g] < 0.995]
        if any(np.mean(g_s == g) > 0.01 for g in edge):
            return None
    kept = max(sweeps - burn_in, 1) * len(results)
    rho_mean = float(rho_s.mean()) if len(rho_s) else rho_ref
    p_mean = float(grid[g_s].mean()) if len(g_s) else float(grid[gi0])
    lam_mean = float(lam_s.mean()) if len(lam_s) else lam0
    gi_mean = int(np.argmin(np.abs(grid - p_mean)))
    link_ds = ds
    if learn.any() and len(s2_s):  # the link scores at the posterior mean walk
        link_ds = (
            replace(
                plug_model,
                sigma2_m2_per_s=float(s2_s.mean()) if learn[0] else plug[0],
                localisation_sd_m=float(loc_s.mean()) if learn[1] else plug[1],
            ).link(link_dt, x[dst] - x[src], y[dst] - y[src])[0]
            + score_ratio[dst]
        )
    hab_mean = det_z @ b_s.mean(axis=0) if det_z is not None and len(b_s) else 0.0
    birth, end, link = weights(p_mean, gi_mean, lam_mean, rho_mean, link_ds, hab_mean)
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
    per_chain = [r[0] for r in results]
    walk_learnt = bool(learn.any()) and len(s2_s) > 0
    # detections per individual: the reported association's individuals seen once, against
    # the model's expectation (each individual's chance of no other detection, at its first
    # detection and the posterior mean P_D: exp(before + after))
    col = int(np.flatnonzero(columns == gi_mean)[0])
    first = ~alarm_k & ~_has_pred(succ_k)
    p_once = np.exp(before[0, first, col].astype(float) + after[0, first, col])
    once = int((first & (succ_k < 0)).sum())
    return LabelPosterior(
        label="",
        abundance_samples=k_s,
        p_detect_samples=grid[g_s],
        false_alarm_samples=lam_s,
        density_samples=rho_s if len(rho_s) else np.array([rho_ref]),
        sigma2_samples=s2_s if learn[0] and len(s2_s) else None,
        localisation_samples=loc_s if learn[1] and len(loc_s) else None,
        p_real=real_count / kept,
        successor=succ_k,
        false_alarm=alarm_k,
        map_score=score_k,
        map_abundance=map_count,
        chain_abundance=per_chain,
        check_far_links=(t_obs, t_rep) if walk_learnt else None,
        check_seen_once=(once, float(p_once.sum()), float((p_once * (1 - p_once)).sum())),
        walk_bounds=((lo_s2, hi_s2), (lo_loc, hi_loc)),
        coefficient_samples=b_s if det_z is not None else None,
        covariates=covariates,
        habitat_nodata=nodata,
    )


def _priors_record(priors: Priors) -> dict[str, Any]:
    return {
        "p_detect_beta": list(priors.p_detect_beta),
        "false_alarms_gamma": list(priors.false_alarms_gamma),
        "p_detect_fixed": priors.p_detect,
        "false_alarms_fixed": priors.false_alarms_per_image,
        "score_model": None if priors.score_model is None else priors.score_model.record(),
        "sigma2_range_factor": list(priors.sigma2_range_factor) if priors.learn_sigma2 else None,
        "localisation_sd_range_m": list(priors.localisation_sd_range_m)
        if priors.learn_localisation
        else None,
    } | (
        {}
        if priors.density_covariates is None
        else {"density_covariates": priors.density_covariates.record()}
    )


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
    chains: int = 2,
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
    ``meta["labels"]`` records the priors it was given.

    ``chains``: independent chains per label (seeded; R-hat and the effective sample size
    of the abundance need two or more).  Each label's summary has ``abundance_rhat``,
    ``abundance_ess``, ``model_check`` (the posterior predictive check of the links) and
    ``notes``; ``meta["notes"]`` gathers the notes of every label (empty: nothing to
    distrust)."""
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
    notes: list[str] = []
    for i, (label, idx) in enumerate(_by_label(df)):
        sub = df.iloc[idx].reset_index(drop=True)
        given = (label_priors or {}).get(label, priors)
        used = given
        label_model = model
        fixed = given.p_detect is not None and given.false_alarms_per_image is not None
        # the habitat's coefficients are learnt by a chain, even with P_D and λ fixed
        fixed = fixed and given.density_covariates is None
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
                chains=1,  # its P_D range and walk are what is wanted, not an R-hat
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
                learn_localisation=False,
            )
            if learnt.coefficient_samples is not None:  # the habitat's b: its posterior mean
                used = replace(
                    used,
                    density_coefficients=tuple(
                        float(v) for v in learnt.coefficient_samples.mean(axis=0)
                    ),
                )
            label_model = replace(model, density_per_m2=float(learnt.density_samples.mean()))
            if learnt.sigma2_samples is not None:  # σ² learnt too: its posterior mean
                label_model = replace(
                    label_model, sigma2_m2_per_s=float(learnt.sigma2_samples.mean())
                )
            if learnt.localisation_samples is not None:
                label_model = replace(
                    label_model, localisation_sd_m=float(learnt.localisation_samples.mean())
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
            # a large label: the miss terms at the walk its pilot learnt
            walk_plug_in=pilot.walk_plug_in if posterior and pilot is not None else None,
            chains=chains,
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
        if summary.get("notes"):
            notes += [f"{label}: {v}" for v in summary["notes"]]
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
            "chains": chains,
            "seed": seed,
            "notes": notes,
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
