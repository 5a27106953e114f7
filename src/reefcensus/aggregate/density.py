# ruff: noqa: NPY002  (numba supports only the legacy np.random API, seeded in each kernel)
"""Habitat-informed density: the bayes model's individuals as an inhomogeneous Poisson
process, ``ln ρ(x) = ln ρ0 + b · z(x)`` (issue 31).

``z(x)`` are the habitat covariates at ``x`` (:mod:`.covariates`: sampled from rasters,
standardised over the cells the images saw, so ``ρ0`` is the density at the survey's mean
habitat and ``b`` the change of ``ln ρ`` per standard deviation of each covariate).  The
Poisson process gives, for the ``K`` individuals of an association (track starts ``i``),

    K ln ρ0 + b · Σ_i z(x_i) - ∫ ρ(x) P(detected | x; P_D) dx

with ``x_i`` an individual's first detection.  The integral is the effective area of the
homogeneous model (:func:`reefcensus.aggregate.sampler.effective_area`: random walkers over
the footprints, each ``1 - (1 - P_D)^c`` in ``c`` footprints), each walker weighed by
``e^{b z}`` at the place it is first inside a footprint:
``A_eff(b, P_D) = area / W Σ_w e^{b z_w} (1 - (1 - P_D)^{c_w}) × scale × R(b)``.  Where the
walkers follow only the survey's first images (``scale`` images all / images walked),
``R(b)`` (the mean of ``e^{b z}`` over the cells of all the footprints / over those of the
walked ones; 1 at ``b = 0``) carries the habitat of the rest of the survey.  At ``b = 0`` this
is the homogeneous model's ``ρ0 A_eff(P_D)`` exactly.

The sampler's update of ``b`` (:func:`habitat_step`, called by the chain once a sweep) is
Metropolis on each coefficient with ``ρ0`` integrated out (its Gamma prior is conjugate:
``p(b | ·) ∝ e^{b·Σz} M^{-K} (rate + A_eff(b, P_D) / M)^{-(shape + K)} N(b; 0, sd²)``, the
density's Gamma prior placed on the survey's mean density ``ρ̄ = ρ0 M(b)``, ``M(b)`` the mean
of ``e^{b z}`` over the footprints' cells, as the homogeneous model's is on its one density),
followed by the chain's exact Gamma draw of ``ρ̄`` given ``b`` (``ρ0 = ρ̄ / M``): a collapsed
(blocked) update, so ``b`` is not held back by its correlation with ``ρ0``.
"""

from __future__ import annotations

from math import exp, log
from typing import Any

import numba as nb
import numpy as np

#: the prior of each coefficient: Normal(0, sd) on ln ρ per standard deviation of the
#: covariate (2: a density 7 times higher one s.d. up is within one prior s.d.)
COEFFICIENT_PRIOR_SD = 2.0
#: Metropolis proposals per coefficient and sweep
HABITAT_PROPOSALS = 3


def no_habitat(n: int, grid_size: int) -> tuple[np.ndarray, ...]:
    """The sampler's habitat argument without covariates (every array with 0 columns)."""
    return (
        np.zeros((n, 0)),
        np.zeros((0, 0)),
        np.zeros((0, grid_size)),
        np.zeros((0, 0)),
        np.zeros((0, 0)),
        np.zeros(0),
        np.array([COEFFICIENT_PRIOR_SD, 0.2]),
    )


@nb.njit(cache=True)
def _log_mean_exp(cells, beta):
    """ln of the mean of ``e^{b·z}`` over ``cells`` (K, C)."""
    K, C = cells.shape
    if K == 0:
        return 0.0
    vals = np.empty(K)
    top = -1e300
    for k in range(K):
        s = 0.0
        for c in range(C):
            s += beta[c] * cells[k, c]
        vals[k] = s
        top = max(top, s)
    total = 0.0
    for k in range(K):
        total += exp(vals[k] - top)
    return top + log(total / K)


@nb.njit(cache=True)
def habitat_area(out, habitat, beta):
    """``out[g] = A_eff(b, P_D grid g)`` (m²) for the habitat tuple of the sampler (see
    :func:`reefcensus.aggregate.sampler.gibbs_walk`)."""
    walk_z, walk_acc, cells_all, cells_walked = habitat[1], habitat[2], habitat[3], habitat[4]
    W, C = walk_z.shape
    G = walk_acc.shape[1]
    log_r = 0.0
    if cells_walked.shape[0] > 0:
        log_r = _log_mean_exp(cells_all, beta) - _log_mean_exp(cells_walked, beta)
    for g in range(G):
        out[g] = 0.0
    for w in range(W):
        s = 0.0
        for c in range(C):
            s += beta[c] * walk_z[w, c]
        e = exp(s + log_r)
        for g in range(G):
            out[g] += e * walk_acc[w, g]


@nb.njit(cache=True)
def _area_at(habitat, beta, gi):
    """:func:`habitat_area` at the one P_D grid index ``gi`` (the same sum)."""
    walk_z, walk_acc, cells_all, cells_walked = habitat[1], habitat[2], habitat[3], habitat[4]
    W, C = walk_z.shape
    log_r = 0.0
    if cells_walked.shape[0] > 0:
        log_r = _log_mean_exp(cells_all, beta) - _log_mean_exp(cells_walked, beta)
    out = 0.0
    for w in range(W):
        s = 0.0
        for c in range(C):
            s += beta[c] * walk_z[w, c]
        out += exp(s + log_r) * walk_acc[w, gi]
    return out


@nb.njit(cache=True)
def log_mean_density_factor(habitat, beta):
    """ln M(b), M(b) the mean of ``e^{b·z}`` over the footprints' cells: the survey's mean
    density is ``ρ M(b)``, on which the density's prior is placed."""
    return _log_mean_exp(habitat[3], beta)


@nb.njit(cache=True)
def _collapsed(beta, sum_z, k_now, rho_shape, rho_rate, gi, habitat, work, prior_sd):
    # the Gamma prior is the mean density's, ρ̄ = ρ M(b): integrated out,
    # M^-K (rate + A(b) / M)^-(shape + K)
    area = _area_at(habitat, beta, gi)
    log_m = log_mean_density_factor(habitat, beta)
    lp = -k_now * log_m - (rho_shape + k_now) * log(rho_rate + area / exp(log_m))
    for c in range(beta.shape[0]):
        lp += beta[c] * sum_z[c] - 0.5 * (beta[c] / prior_sd) ** 2
    return lp


@nb.njit(cache=True)
def habitat_step(beta, steps, habitat, alarm, pred, rho_shape, rho_rate, gi, adapt, work):
    """One sweep's update of the coefficients ``beta`` (C,) in place, given the association
    (track starts: not ``alarm``, no ``pred``) and the P_D grid index ``gi``: Metropolis
    proposals on each, ``ρ0`` integrated out (module doc).  ``steps`` (C,) are adapted
    towards 30 % acceptance while ``adapt``.  Returns the number of track starts."""
    det_z = habitat[0]
    C = beta.shape[0]
    prior_sd = habitat[6][0]
    sum_z = np.zeros(C)
    k_now = 0
    for j in range(alarm.shape[0]):
        if not alarm[j] and pred[j] < 0:
            k_now += 1
            for c in range(C):
                sum_z[c] += det_z[j, c]
    cur = _collapsed(beta, sum_z, k_now, rho_shape, rho_rate, gi, habitat, work, prior_sd)
    prop = beta.copy()
    for _rep in range(HABITAT_PROPOSALS):
        for c in range(C):
            prop[c] = beta[c] + steps[c] * np.random.standard_normal()
            new = _collapsed(prop, sum_z, k_now, rho_shape, rho_rate, gi, habitat, work, prior_sd)
            ok = new >= cur or np.random.random() < exp(new - cur)
            if ok:
                beta[c] = prop[c]
                cur = new
            else:
                prop[c] = beta[c]
            if adapt:
                steps[c] = min(max(steps[c] * exp(0.1 * ((1.0 if ok else 0.0) - 0.3)), 1e-3), 2.0)
    return k_now


@nb.njit(cache=True)
def habitat_birth(out, habitat, beta):
    """``out[j] = b · z_j`` at every detection (its term in a track start's weight)."""
    det_z = habitat[0]
    for j in range(det_z.shape[0]):
        s = 0.0
        for c in range(det_z.shape[1]):
            s += beta[c] * det_z[j, c]
        out[j] = s


def coefficient_summary(
    covariates: Any, samples: np.ndarray, nodata: int, sampled: bool
) -> dict[str, Any]:
    """The habitat effects for a label's summary: per covariate, b (per s.d. of the
    covariate over the footprints) and b per unit of the raster's values, each with its
    posterior mean and central 95 % interval, ``e^b`` (the density's factor per s.d.) and
    whether the interval excludes 0 (no effect)."""
    out = []
    for c, r in enumerate(covariates.rasters):
        v = samples[:, c]
        lo, hi = (float(q) for q in np.quantile(v, [0.025, 0.975]))
        entry: dict[str, Any] = {
            "name": r.name,
            "path": r.path,
            "band": r.band,
            "covariate_mean": r.mean,
            "covariate_sd": r.sd,
            "coefficient_per_sd_mean": float(v.mean()),
            "coefficient_per_sd_95": [lo, hi] if sampled else None,
            "coefficient_per_unit_mean": float(v.mean()) / r.sd,
            "coefficient_per_unit_95": [lo / r.sd, hi / r.sd] if sampled else None,
            "density_factor_per_sd": float(np.exp(v).mean()),
            "excludes_0": bool(sampled and (lo > 0 or hi < 0)),
        }
        out.append(entry)
    return {"density_covariates": out, "habitat_nodata_detections": nodata}
