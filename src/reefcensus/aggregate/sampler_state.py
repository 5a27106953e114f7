"""The Gibbs chain's inputs (:func:`reefcensus.aggregate.sampler.run_chain`), packed by role
into named tuples of arrays and numbers (numba compiles them as typed tuples): the gated
links, the model's terms, the priors, the association, where the chain starts and how long
it runs, and the walk's inputs.  The habitat's tuple is :mod:`reefcensus.aggregate.density`'s."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class LinkGraph(NamedTuple):
    """The gated links ``j -> k`` of one label's time-ordered detections (L of them, sorted
    by ``(src, dst)``): out-links in CSR (``out_ptr`` (n+1,), ``out_dst`` (L,)), in-links
    in CSR (``in_ptr`` (n+1,), ``in_src`` and ``in_lid`` (L,): the source and the link's
    index)."""

    out_ptr: Any
    out_dst: Any
    in_ptr: Any
    in_src: Any
    in_lid: Any


class ModelTerms(NamedTuple):
    """The state's score terms (:mod:`reefcensus.aggregate.sampler`): ``birth_base`` (n,),
    the link scores ``ds`` (S, L), the miss terms ``before``, ``after`` (S, n, G) and
    ``between`` (S, L, G) at each of ``S`` σ² and ``G`` P_D values (``grid`` (G,)), and the
    effective area ``aeff`` (S, G) (no columns: the density is not learnt)."""

    birth_base: Any
    ds: Any
    before: Any
    after: Any
    between: Any
    grid: Any
    aeff: Any


class ChainPriors(NamedTuple):
    """The priors: ``n_images``; P_D's Beta(``pd_prior_a``, ``pd_prior_b``); λ's
    Gamma(``fa_shape``, ``fa_rate``); ρ's Gamma(``rho_shape``, ``rho_rate``) and
    ``rho_ref`` (the density ``birth_base`` was computed with); ``sig_log_prior`` (S,) the
    σ² grid's."""

    n_images: Any
    pd_prior_a: Any
    pd_prior_b: Any
    fa_shape: Any
    fa_rate: Any
    rho_shape: Any
    rho_rate: Any
    rho_ref: Any
    sig_log_prior: Any


class Association(NamedTuple):
    """The association, changed in place: ``succ``, ``succ_link`` (the successor's link),
    ``pred`` (n,) (``-1``: none) and ``alarm`` (n,) the false-alarm flags."""

    succ: Any
    succ_link: Any
    pred: Any
    alarm: Any


class ChainRun(NamedTuple):
    """Where the chain starts and how long it runs: ``gi`` (P_D's grid index), ``lam``,
    ``si`` (σ²'s grid index), each fixed instead where ``fixed_gi`` >= 0, ``fixed_lam`` > 0,
    ``fixed_si`` >= 0; ``sweeps``, ``burn_in`` and the ``seed``."""

    fixed_gi: Any
    fixed_lam: Any
    gi: Any
    lam: Any
    fixed_si: Any
    si: Any
    sweeps: Any
    burn_in: Any
    seed: Any


class WalkInputs(NamedTuple):
    """The walk learnt in the chain (:func:`reefcensus.aggregate.sampler.gibbs_walk`):
    ``walk`` (6,) ln σ², ln s and their bounds; ``learn_walk`` (2,) which are learnt; per
    link ``link_dt``, ``link_r2``, ``link_const`` and ``link_r2max`` (L,)."""

    walk: Any
    learn_walk: Any
    link_dt: Any
    link_r2: Any
    link_const: Any
    link_r2max: Any


def no_walk() -> WalkInputs:
    """The walk not learnt (the link scores are ``ds``'s)."""
    return WalkInputs(
        np.zeros(6), np.zeros(2, dtype=np.bool_), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)
    )
