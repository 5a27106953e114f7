# ruff: noqa: NPY002  (numba supports only the legacy np.random API, seeded in each kernel)
"""Compiled kernels of the Bayesian abundance model (:mod:`reefcensus.aggregate.bayes`).

State of one label's detections (time-ordered, ``n`` of them): each detection is a false
alarm or belongs to a track; a track is a chain of gated links ``j -> k``.  With a detection
probability ``P_D`` (on a grid) and ``λ`` false alarms per image, the log-probability of a
state relative to "every detection is a false alarm" is

    Σ_starts B(j) + Σ_ends E(j) + Σ_links L(j, k),
    B(j) = ln(ρ_j V) + ln P_D - ln λ + Σ_{images before j} ln(1 - P_D p_in)
    E(j) = Σ_{images after j} ln(1 - P_D p_in)
    L(j, k) = dS(j, k) + ln P_D - ln λ + Σ_{images between} ln(1 - P_D p_in)

(the thesis score ``dS`` and the observation model of :mod:`.observation`).  The sampler
alternates exact Gibbs draws of each detection's successor (and false-alarm flag), of each
detection's predecessor, a Metropolis-Hastings switch of two links' successors (Oh, Russell
and Sastry's MCMCDA switch move: a symmetric proposal, accepted with ``min(1, e^Δ)``), and
conjugate or griddy Gibbs draws of ``λ`` (Gamma) and ``P_D`` (Beta prior on the grid).
"""

from __future__ import annotations

from math import exp, log
from typing import Any

import numba as nb
import numpy as np

from reefcensus.aggregate.density import (
    habitat_area,
    habitat_birth,
    habitat_step,
    log_mean_density_factor,
    no_habitat,
)
from reefcensus.aggregate.sampler_map import assign_blocks, chain_order
from reefcensus.aggregate.sampler_miss import SCAN_BLOCK, effective_area, miss_terms, walker_visits
from reefcensus.aggregate.sampler_moves import (
    FAR_D2,
    _add_track_terms,
    _draw,
    _walk_check,
    _walk_scores,
    relink_scan,
    state_score,
    switch_move,
    walk_move,
)
from reefcensus.aggregate.sampler_state import (
    Association,
    ChainPriors,
    ChainRun,
    LinkGraph,
    ModelTerms,
    WalkInputs,
    no_walk,
)

__all__ = [
    "FAR_D2",
    "SCAN_BLOCK",
    "assign_blocks",
    "chain_order",
    "effective_area",
    "gibbs",
    "gibbs_walk",
    "miss_terms",
    "run_chain",
    "state_score",
    "walker_visits",
]


def gibbs(*args: Any) -> tuple[np.ndarray, ...]:
    """:func:`gibbs_walk`'s first 34 arguments (``out_ptr`` .. ``si``), the walk not learnt
    and no habitat covariates: returns ``(K per kept sweep, P_D index per kept sweep, λ per
    kept sweep, times each detection was real, ρ per kept sweep, σ² index per kept sweep)``.

    The walk's σ² is on a grid of ``S`` values: ``ds`` (S, L), ``before`` and ``after``
    (S, n, G), ``between`` (S, L, G) and ``aeff`` (S, G) are given for each, with the prior
    ``sig_log_prior`` (S,); ``fixed_si`` >= 0 fixes it (S = 1: σ² known).

    ``aeff``: the effective sampled area ``A_eff(P_D)`` (m²) on the grid, to learn the
    density ``ρ`` (Gamma(``rho_shape``, ``rho_rate``) prior; the Poisson process gives
    ``ρ^K exp(-ρ A_eff(P_D))``); with no columns: ``ρ`` stays ``rho_ref``, the density
    ``birth_base`` was computed with."""
    n, G = args[5].shape[0], args[10].shape[0]  # birth_base, grid
    return gibbs_walk(*args, *no_walk(), no_habitat(n, G))[:6]  # type: ignore[call-arg]  # numba's Dispatcher


@nb.njit(cache=True)
def gibbs_walk(
    out_ptr,
    out_dst,
    in_ptr,
    in_src,
    in_lid,
    birth_base,
    ds,
    before,
    after,
    between,
    grid,
    n_images,
    pd_prior_a,
    pd_prior_b,
    fa_shape,
    fa_rate,
    fixed_gi,
    fixed_lam,
    succ,
    succ_link,
    pred,
    alarm,
    gi,
    lam,
    sweeps,
    burn_in,
    seed,
    aeff,
    rho_shape,
    rho_rate,
    rho_ref,
    sig_log_prior,
    fixed_si,
    si,
    walk,
    learn_walk,
    link_dt,
    link_r2,
    link_const,
    link_r2max,
    habitat,
):
    """:func:`run_chain` with its inputs one by one (see :mod:`.sampler_state`): the chain
    from the given state, run in place, with the walk's σ² and the localisation error
    learnt in it where ``learn_walk`` says.

    The link scores are those of the walk at the current values (``link_dt`` (L,) the
    links' time, ``link_r2`` (L,) their squared length, ``link_const`` (L,) the rest of
    their score); ``walk`` = (ln σ², ln s, then the bounds of each: ln σ² low, high, ln s
    low, high), a flat prior on the log scale within them; ``learn_walk`` (2,) which of the
    two are learnt.  Each sweep makes three Metropolis proposals of each given the
    association (random-walk steps on the log scale, adapted towards 30 % acceptance
    during the burn-in and fixed after it).  The miss terms ``before``, ``after``,
    ``between`` and ``aeff`` stay those given (S = 1: computed at one walk, the caller's
    plug-in).  Returns :func:`gibbs`'s arrays and, per kept sweep, σ², the localisation
    error, and the posterior predictive check's observed and replicated counts of far links
    (``link_r2max`` (L,): each link's largest squared length the gates let through).

    ``habitat``: the density's habitat covariates (:mod:`reefcensus.aggregate.density`), the
    tuple (detections' z (n, C), walkers' z (W, C), walkers' detection weights (W, G), cells
    of all the footprints (K, C) and of the walked ones (K', C), b's start (C,), (prior
    s.d., first step)); with C = 0 (:func:`~reefcensus.aggregate.density.no_habitat`) the
    density is homogeneous and the chain the same, draw for draw.  Returns b per kept sweep
    (S, C) last."""
    return run_chain(
        LinkGraph(out_ptr, out_dst, in_ptr, in_src, in_lid),
        ModelTerms(birth_base, ds, before, after, between, grid, aeff),
        ChainPriors(
            n_images,
            pd_prior_a,
            pd_prior_b,
            fa_shape,
            fa_rate,
            rho_shape,
            rho_rate,
            rho_ref,
            sig_log_prior,
        ),
        Association(succ, succ_link, pred, alarm),
        ChainRun(fixed_gi, fixed_lam, gi, lam, fixed_si, si, sweeps, burn_in, seed),
        WalkInputs(walk, learn_walk, link_dt, link_r2, link_const, link_r2max),
        habitat,
    )


@nb.njit(cache=True)
def _scores(birth, end, link, terms, ds_cur, walk_on, si, gi, lam, rho_ratio, hab_on, hab_lin):
    """The state's weights at the current parameters: ``birth`` and ``end`` (n,) of each
    detection, ``link`` (L,) of each link (the walk's current scores ``ds_cur`` where it is
    learnt)."""
    lpd = log(terms.grid[gi])
    llam = log(lam)
    lrho = log(rho_ratio)
    for j in range(birth.shape[0]):
        birth[j] = terms.birth_base[j] + lrho + lpd - llam + terms.before[si, j, gi]
        if hab_on:
            birth[j] += hab_lin[j]
        end[j] = terms.after[si, j, gi]
    for li in range(link.shape[0]):
        ds = ds_cur[li] if walk_on else terms.ds[si, li]
        link[li] = ds + lpd - llam + terms.between[si, li, gi]


@nb.njit(cache=True)
def _draw_p_detect(lpg, terms, priors, a, si, rho, learn_rho, hab_on, hab_aeff):
    """P_D's grid index given the association, λ and ρ (griddy Gibbs)."""
    grid = terms.grid
    n_alarm = 0
    for j in range(a.alarm.shape[0]):
        if a.alarm[j]:
            n_alarm += 1
    n_real = a.alarm.shape[0] - n_alarm
    for g in range(grid.shape[0]):
        lpg[g] = (
            (priors.pd_prior_a - 1.0) * log(grid[g])
            + (priors.pd_prior_b - 1.0) * log(1.0 - grid[g])
            + n_real * log(grid[g])
        )
    _add_track_terms(
        lpg, terms.before[si], terms.after[si], terms.between[si], terms.ds.T, False,
        a.alarm, a.pred, a.succ, a.succ_link,
    )  # fmt: skip
    if learn_rho:  # the animals never detected: exp(-ρ A_eff(P_D))
        for g in range(grid.shape[0]):
            lpg[g] -= rho * (hab_aeff[g] if hab_on else terms.aeff[si, g])
    return _draw(lpg, grid.shape[0], np.random.random())


@nb.njit(cache=True)
def _draw_sigma2_index(lps, terms, priors, a, gi, rho, learn_rho):
    """σ²'s grid index given the association, P_D and ρ."""
    S = lps.shape[0]
    for q in range(S):
        lps[q] = priors.sig_log_prior[q]
    _add_track_terms(
        lps, terms.before[:, :, gi].T, terms.after[:, :, gi].T, terms.between[:, :, gi].T,
        terms.ds.T, True, a.alarm, a.pred, a.succ, a.succ_link,
    )  # fmt: skip
    if learn_rho:
        for q in range(S):
            lps[q] -= rho * terms.aeff[q, gi]
    return _draw(lps, S, np.random.random())


@nb.njit(cache=True)
def _count_tracks(a):
    k = 0
    for j in range(a.alarm.shape[0]):
        if not a.alarm[j] and a.pred[j] < 0:
            k += 1
    return k


@nb.njit(cache=True)
def _draw_density(priors, a, habitat, beta, hab_steps, hab_on, adapt, hab_work, hab_lin,
                  hab_aeff, aeff_now, gi):  # fmt: skip
    """ρ given the association and P_D (conjugate Gamma); with habitat covariates first b
    given the association and P_D, ρ integrated out (:func:`~.density.habitat_step`), then
    ρ given b."""
    shape, rate = priors.rho_shape, priors.rho_rate
    if hab_on:
        k_now = habitat_step(
            beta, hab_steps, habitat, a.alarm, a.pred, shape, rate, gi, adapt, hab_work
        )
        habitat_birth(hab_lin, habitat, beta)
        habitat_area(hab_aeff, habitat, beta)
        m_b = exp(log_mean_density_factor(habitat, beta))  # the prior is ρ M(b)'s
        rho = np.random.gamma(shape + k_now, 1.0 / (rate + hab_aeff[gi] / m_b)) / m_b
    else:
        rho = np.random.gamma(shape + _count_tracks(a), 1.0 / (rate + aeff_now))
    return max(rho, 1e-12)


@nb.njit(cache=True)
def run_chain(graph, terms, priors, a, run, walk_in, habitat):
    """Run the chain in place from the association ``a``; the inputs are the named tuples
    of :mod:`.sampler_state` (the one-by-one form: :func:`gibbs_walk`, which documents them).
    Each sweep: every detection's successor, then its predecessor (:func:`.relink_scan`),
    the switch move, the walk (where learnt), λ, P_D, σ² on its grid (S > 1), the habitat's
    coefficients and ρ (where learnt).  Returns per kept sweep K, P_D's index, λ, then the
    times each detection was real, then per kept sweep ρ, σ²'s index, σ², the localisation
    error, the far links observed and replicated, and b."""
    np.random.seed(run.seed)
    succ, succ_link, pred, alarm = a
    learn_rho = terms.aeff.shape[1] > 0
    S, L = terms.ds.shape
    n, G = succ.shape[0], terms.grid.shape[0]
    si = run.fixed_si if run.fixed_si >= 0 else run.si
    gi = run.fixed_gi if run.fixed_gi >= 0 else run.gi
    lam = run.fixed_lam if run.fixed_lam > 0 else run.lam
    rho = priors.rho_ref
    max_deg = 1
    for j in range(n):
        max_deg = max(max_deg, graph.out_ptr[j + 1] - graph.out_ptr[j])
        max_deg = max(max_deg, graph.in_ptr[j + 1] - graph.in_ptr[j])
    logw = np.empty(max_deg + 2)
    opt = np.empty(max_deg + 2, dtype=np.int64)
    out_lid = np.arange(L)
    birth, end, link = np.empty(n), np.empty(n), np.empty(L)
    lpg, lps = np.empty(G), np.empty(S)
    kept = max(run.sweeps - run.burn_in, 0)
    k_out = np.zeros(kept, dtype=np.int64)
    g_out = np.zeros(kept, dtype=np.int64)
    lam_out, rho_out = np.zeros(kept), np.zeros(kept)
    s_out = np.zeros(kept, dtype=np.int64)
    real_count = np.zeros(n, dtype=np.int64)
    # the walk's σ² and localisation error, learnt in the chain: log values, bounds,
    # proposal steps (adapted during the burn-in)
    learn_walk = walk_in.learn_walk
    walk_on = learn_walk[0] or learn_walk[1]
    ls2, lloc = walk_in.walk[0], walk_in.walk[1]
    steps = np.array([0.3, 0.3])
    ds_cur = np.empty(L if walk_on else 0)
    if walk_on:
        _walk_scores(ds_cur, walk_in.link_dt, walk_in.link_r2, walk_in.link_const, ls2, lloc)
    s2_out, loc_out = np.zeros(kept), np.zeros(kept)
    t_obs = np.zeros(kept, dtype=np.int64)
    t_rep = np.zeros(kept, dtype=np.int64)
    # the habitat's coefficients b (:mod:`.density`): ln ρ(x) = ln ρ + b · z(x)
    n_cov = habitat[0].shape[1]
    hab_on = n_cov > 0 and learn_rho
    beta = habitat[5].copy()
    beta_out = np.zeros((kept, n_cov))
    hab_steps = np.full(n_cov, habitat[6][1])
    hab_lin, hab_aeff, hab_work = np.zeros(n), np.zeros(G), np.zeros(G)
    if hab_on:
        habitat_birth(hab_lin, habitat, beta)
        habitat_area(hab_aeff, habitat, beta)
    for sweep in range(run.sweeps):
        adapt, odd = sweep < run.burn_in, sweep % 2 != 0
        _scores(birth, end, link, terms, ds_cur, walk_on, si, gi, lam, rho / priors.rho_ref,
                hab_on, hab_lin)  # fmt: skip
        relink_scan(odd, True, graph.out_ptr, graph.out_dst, out_lid, succ, pred, end, birth,
                    link, alarm, succ_link, logw, opt)  # fmt: skip
        relink_scan(not odd, False, graph.in_ptr, graph.in_src, graph.in_lid, pred, succ,
                    birth, end, link, alarm, succ_link, logw, opt)  # fmt: skip
        switch_move(graph.out_ptr, graph.out_dst, succ, succ_link, pred, link)
        if walk_on:  # σ² and the localisation error given the association (Metropolis)
            ls2, lloc, moved = walk_move(walk_in.walk, learn_walk, steps, ls2, lloc, adapt,
                                         succ, succ_link, alarm, walk_in.link_dt,
                                         walk_in.link_r2)  # fmt: skip
            if moved:
                _walk_scores(ds_cur, walk_in.link_dt, walk_in.link_r2, walk_in.link_const,
                             ls2, lloc)  # fmt: skip
        if run.fixed_lam <= 0:
            n_alarm = 0
            for j in range(n):
                if alarm[j]:
                    n_alarm += 1
            lam = np.random.gamma(
                priors.fa_shape + n_alarm, 1.0 / (priors.fa_rate + priors.n_images)
            )
            lam = max(lam, 1e-12)
        if run.fixed_gi < 0:
            gi = _draw_p_detect(lpg, terms, priors, a, si, rho, learn_rho, hab_on, hab_aeff)
        if run.fixed_si < 0 and S > 1:  # σ² on its grid, given the association, P_D and ρ
            si = _draw_sigma2_index(lps, terms, priors, a, gi, rho, learn_rho)
        if learn_rho:  # with habitat covariates: b, ρ integrated out; then ρ given b
            aeff_now = 0.0 if hab_on else terms.aeff[si, gi]
            rho = _draw_density(priors, a, habitat, beta, hab_steps, hab_on, adapt, hab_work,
                                hab_lin, hab_aeff, aeff_now, gi)  # fmt: skip
        if sweep >= run.burn_in:
            s = sweep - run.burn_in
            tracks = 0
            for j in range(n):
                if not alarm[j]:
                    real_count[j] += 1
                    if pred[j] < 0:
                        tracks += 1
            k_out[s], g_out[s], lam_out[s], rho_out[s], s_out[s] = tracks, gi, lam, rho, si
            beta_out[s, :] = beta
            if walk_on:
                s2_out[s], loc_out[s] = exp(ls2), exp(lloc)
                t_obs[s], t_rep[s] = _walk_check(
                    succ, succ_link, alarm, walk_in.link_dt, walk_in.link_r2,
                    walk_in.link_r2max, ls2, lloc,
                )  # fmt: skip
    return (
        k_out, g_out, lam_out, real_count, rho_out, s_out, s2_out, loc_out, t_obs, t_rep,
        beta_out,
    )  # fmt: skip
