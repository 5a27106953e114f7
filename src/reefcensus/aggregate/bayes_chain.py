"""The bayes model's chains for one label (:func:`reefcensus.aggregate.bayes.label_posterior`):
the miss terms at a plug-in walk, the MAP start, the seeded chains of
:func:`reefcensus.aggregate.sampler.gibbs_walk` and their summary."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.aggregate.bayes_map import _csr, _has_pred, count_tracks, map_sparse, map_with_count
from reefcensus.aggregate.bayes_model import (
    GATE_WIDEN,
    P_DETECT_FINE,
    P_DETECT_GRID,
    Priors,
    _score_log_ratio,
    walk_bounds,
)
from reefcensus.aggregate.bayes_result import LabelPosterior
from reefcensus.aggregate.covariates import habitat_inputs
from reefcensus.aggregate.density import no_habitat
from reefcensus.aggregate.links import gated_links
from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.aggregate.sampler_state import (
    Association,
    ChainPriors,
    ChainRun,
    LinkGraph,
    ModelTerms,
    WalkInputs,
)
from reefcensus.errors import InputError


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


def _chain_start(
    succ: np.ndarray, alarm: np.ndarray, src: np.ndarray, dst: np.ndarray, *, from_map: bool
) -> Association:
    """A chain's first association: the MAP one ``succ``, ``alarm`` at the plug-in
    parameters (``from_map``), else over-dispersed (every detection an individual of its
    own); ``succ_link`` each chosen link's index in the (src, dst)-sorted link arrays."""
    n = len(succ)
    if from_map:
        c_succ, c_alarm = succ.astype(np.int64), alarm.copy()
    else:
        c_succ, c_alarm = np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=bool)
    pred = np.full(n, -1, dtype=np.int64)
    pred[c_succ[c_succ >= 0]] = np.flatnonzero(c_succ >= 0)
    succ_link = np.full(n, -1, dtype=np.int64)
    has = c_succ >= 0
    if has.any():
        key = src * (n + 1) + dst
        succ_link[has] = np.searchsorted(key, np.flatnonzero(has) * (n + 1) + c_succ[has])
    return Association(c_succ, succ_link, pred, c_alarm)


def _effective_area(
    img_t: np.ndarray, boxes: tuple[np.ndarray, ...], v: float, grid: np.ndarray, seed: int
) -> np.ndarray:
    """``A_eff(P_D)`` (1, G) at σ² ``v`` from the first 5,000 images, scaled to all (a
    survey of similar legs)."""
    from reefcensus.aggregate import sampler

    w = min(len(img_t), 5000)
    span = max(float(img_t[w - 1] - img_t[0]), 1.0)
    return (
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


def _link_terms(
    det: pd.DataFrame,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    model: RandomWalkModel,
    plug_model: RandomWalkModel,
    gate_model: RandomWalkModel,
    score_ratio: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """The gated links (``gate_model``'s gates) and their terms: ``(src, dst, link_dt,
    link_r2, link_const, ds, link_r2max)``, ``ds`` each link's score at the plug-in walk
    (a link makes its detection real: its score ratio counts), ``link_r2max`` the largest
    squared length the gates let through."""
    links = gated_links(det, gate_model)
    src, dst = links.src.astype(np.int64), links.dst.astype(np.int64)
    link_dt = t[dst] - t[src]
    link_r2 = (x[dst] - x[src]) ** 2 + (y[dst] - y[src]) ** 2
    link_const = np.log(model.footprint_area_m2 / (2 * np.pi)) + score_ratio[dst]
    ds = plug_model.link(link_dt, x[dst] - x[src], y[dst] - y[src])[0] + score_ratio[dst]
    gate_var = link_dt * gate_model.sigma2_m2_per_s + 2 * gate_model.localisation_sd_m**2
    link_r2max = np.minimum(gate_model.gate_d2 * gate_var, gate_model.gate_max_distance_m**2)
    return src, dst, link_dt, link_r2, link_const, ds, link_r2max


def _p_detect_start(
    priors: Priors,
    n: int,
    n_images: int,
    *,
    sample: bool,
    p_detect_range: tuple[float, float] | None,
) -> tuple[np.ndarray, int, float, int, float, bool]:
    """The P_D grid and the chain's start: ``(grid, fixed_gi, fixed_lam, gi0, lam0,
    fine)``, ``fixed_gi`` >= 0 and ``fixed_lam`` > 0 where fixed; ``fine``: a fine grid
    over ``p_detect_range`` alone."""
    grid = P_DETECT_GRID
    a, b = priors.p_detect_beta
    fixed_gi = -1 if priors.p_detect is None else int(np.argmin(np.abs(grid - priors.p_detect)))
    fixed_lam = -1.0 if priors.false_alarms_per_image is None else priors.false_alarms_per_image
    if fixed_lam == 0.0:
        fixed_lam = 1e-9
    gi0 = fixed_gi if fixed_gi >= 0 else int(np.argmin(np.abs(grid - a / (a + b))))
    lam0 = fixed_lam if fixed_lam > 0 else max(n * 0.1 / max(n_images, 1), 1e-6)
    fine = sample and p_detect_range is not None and fixed_gi < 0
    if fine:
        assert p_detect_range is not None
        # a fine grid over that range alone (the rest has no posterior mass): a large
        # survey's P_D posterior is narrower than the whole grid's steps, and a chain on
        # coarse steps stays where it starts
        lo, hi = max(p_detect_range[0], 0.01), min(p_detect_range[1], 0.995)
        grid = np.round(np.linspace(lo, hi, P_DETECT_FINE), 6)
        gi0 = int(np.argmin(np.abs(grid - np.clip(a / (a + b), lo, hi))))
    return grid, fixed_gi, fixed_lam, gi0, lam0, fine


def _miss_terms(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    img_t: np.ndarray,
    boxes: tuple[np.ndarray, ...],
    src: np.ndarray,
    dst: np.ndarray,
    plug_model: RandomWalkModel,
    horizon_s: float,
    grid: np.ndarray,
    n_paths: int,
    seed: int,
    p_simulate: float,
) -> tuple[np.ndarray, ...]:
    """:func:`~reefcensus.aggregate.sampler.miss_terms` at the plug-in walk, each with a
    σ² axis of one: ``before``, ``after`` (1, n, G), ``between`` (1, L, G)."""
    from reefcensus.aggregate import sampler

    return tuple(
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
            grid,
            int(n_paths),
            int(seed),
            float(p_simulate),
        )
    )


def _chain_priors(priors: Priors, n_images: int, rho_ref: float) -> ChainPriors:
    """The chain's priors: P_D's Beta, λ's Gamma, ρ's Gamma of mean ``rho_ref``."""
    a, b = priors.p_detect_beta
    shape, rate = priors.false_alarms_gamma
    return ChainPriors(
        float(n_images),
        float(a),
        float(b),
        float(shape),
        float(rate),
        float(priors.density_shape),
        float(priors.density_shape) / rho_ref,
        rho_ref,
        np.zeros(1),
    )


def _run_chains(
    graph: LinkGraph,
    terms: ModelTerms,
    chain_priors: ChainPriors,
    run: ChainRun,
    walk_in: WalkInputs,
    habitat: tuple[np.ndarray, ...],
    start: tuple[np.ndarray, ...],
    *,
    chains: int,
) -> list[tuple[np.ndarray, ...]]:
    """``chains`` chains of :func:`~reefcensus.aggregate.sampler.run_chain`, chain ``c``
    seeded ``run.seed + 7919 c``: the first from the MAP association ``start`` = (succ,
    alarm, src, dst), the others from every detection an individual of its own."""
    from reefcensus.aggregate import sampler

    succ, alarm, src, dst = start
    return [
        sampler.run_chain(
            graph,
            terms,
            chain_priors,
            _chain_start(succ, alarm, src, dst, from_map=c == 0),
            run._replace(seed=run.seed + 7919 * c),
            walk_in,
            habitat,
        )
        for c in range(max(int(chains), 1))
    ]


def _density_inputs(
    priors: Priors,
    n: int,
    det_z: np.ndarray | None,
    img_t: np.ndarray,
    boxes: tuple[np.ndarray, ...],
    sigma2: float,
    grid: np.ndarray,
    seed: int,
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """The chain's ``aeff`` and ``habitat`` (``n`` detections): the habitat covariates' inputs
    (:func:`~reefcensus.aggregate.covariates.habitat_inputs`) where they are learnt, else
    the homogeneous ``A_eff(P_D)`` where the density is learnt, else none."""
    aeff = np.zeros((1, 0))
    habitat = no_habitat(n, len(grid))
    if det_z is not None and priors.density_coefficients is None:
        if not priors.learn_density or not len(img_t):
            raise ValueError("density covariates need the density learnt (learn_density)")
        aeff, habitat = habitat_inputs(
            priors.density_covariates, det_z, img_t, boxes, sigma2, grid, int(seed)
        )
    elif priors.learn_density and len(img_t):
        aeff = _effective_area(img_t, boxes, sigma2, grid, seed)
    return aeff, habitat


def _map_pair(
    n: int,
    src: np.ndarray,
    dst: np.ndarray,
    link: np.ndarray,
    birth: np.ndarray,
    end: np.ndarray,
    k_s: np.ndarray,
) -> tuple[int, np.ndarray, np.ndarray, float]:
    """The MAP association's count at these weights, and the best association with the
    posterior median's number of individuals ``(count, succ, alarm, score)`` (within 0.1 %
    of it on large surveys: each step is a sparse assignment)."""
    map_succ, map_alarm, score = map_sparse(n, src, dst, link, birth, end)
    map_count = count_tracks(map_succ, map_alarm)
    target = int(np.median(k_s)) if len(k_s) else map_count
    if target == map_count:
        return map_count, map_succ, map_alarm, score
    succ_k, alarm_k, score_k = map_with_count(
        n, src, dst, link, birth, end, target, tolerance=int(0.001 * target)
    )
    return map_count, succ_k, alarm_k, score_k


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

    n = len(det)
    plug_model = replace(model, sigma2_m2_per_s=float(plug[0]), localisation_sd_m=float(plug[1]))
    gate_model = replace(
        plug_model,
        sigma2_m2_per_s=plug_model.sigma2_m2_per_s * (GATE_WIDEN if learn[0] else 1.0),
        localisation_sd_m=plug_model.localisation_sd_m * (np.sqrt(GATE_WIDEN) if learn[1] else 1.0),
    )
    score_ratio = _score_log_ratio(det, priors)  # 0 without a score model
    src, dst, link_dt, link_r2, link_const, ds, link_r2max = _link_terms(
        det, t, x, y, model, plug_model, gate_model, score_ratio
    )
    grid, fixed_gi, fixed_lam, gi0, lam0, fine = _p_detect_start(
        priors, n, len(img_t), sample=sample, p_detect_range=p_detect_range
    )
    # the miss terms on the whole P_D grid for the chain; at the one fixed P_D without it
    # (each grid point's column is computed alone: the same numbers either way)
    columns = np.arange(len(grid)) if sample else np.array([gi0])
    before, after, between = _miss_terms(
        t, x, y, img_t, boxes, src, dst, plug_model, horizon_s, grid[columns], n_paths, seed,
        p_simulate,
    )  # fmt: skip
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
    aeff, habitat = _density_inputs(
        priors, n, det_z, img_t, boxes, float(plug_model.sigma2_m2_per_s), grid, seed
    )
    lo_s2, hi_s2 = walk_bounds(model, priors)
    lo_loc, hi_loc = priors.localisation_sd_range_m
    with np.errstate(divide="ignore"):  # a known σ² of 0: ln 0 = -inf, σ² = 0 in the chain
        walk = np.log([plug[0], plug[1], lo_s2, hi_s2, lo_loc, hi_loc])
    results = _run_chains(
        LinkGraph(out_ptr, dst, in_ptr, in_src, in_lid),
        ModelTerms(birth_base, ds[None, :], before, after, between, grid, aeff),
        _chain_priors(priors, len(img_t), rho_ref),
        ChainRun(
            fixed_gi, float(fixed_lam), gi0, float(lam0), 0, 0, int(sweeps), int(burn_in), int(seed)
        ),
        WalkInputs(walk, learn, link_dt, link_r2, link_const, link_r2max),
        habitat,
        (succ, alarm, src, dst),
        chains=chains,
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
    # ... and the best one with the posterior median's number of individuals
    map_count, succ_k, alarm_k, score_k = _map_pair(n, src, dst, link, birth, end, k_s)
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
