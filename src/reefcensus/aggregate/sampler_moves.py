# ruff: noqa: NPY002  (numba supports only the legacy np.random API, seeded in each kernel)
"""The Gibbs chain's small kernels (:func:`reefcensus.aggregate.sampler.gibbs_walk`): a
draw from log-weights, the score of a state, the track terms summed over a parameter grid,
and the walk's link scores, log-likelihood and posterior predictive check."""

from __future__ import annotations

from math import exp, log

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _draw(logw, k, u):
    top = logw[0]
    for i in range(1, k):
        if logw[i] > top:
            top = logw[i]
    total = 0.0
    for i in range(k):
        logw[i] = exp(logw[i] - top)
        total += logw[i]
    acc = 0.0
    target = u * total
    for i in range(k):
        acc += logw[i]
        if target < acc:
            return i
    return k - 1


@nb.njit(cache=True)
def state_score(succ, succ_link, pred, alarm, birth, end, link):
    """Log-score of a state, given the current weight arrays."""
    total = 0.0
    for j in range(succ.shape[0]):
        if alarm[j]:
            continue
        if pred[j] < 0:
            total += birth[j]
        if succ[j] < 0:
            total += end[j]
        else:
            total += link[succ_link[j]]
    return total


@nb.njit(cache=True)
def _add_track_terms(
    out, before, after, between, link_score, with_links, alarm, pred, succ, succ_link
):
    """``out[c] +=`` the state's terms at each of ``C`` parameter values: ``before`` (n, C)
    at every track start, ``after`` (n, C) at every end and ``between`` (L, C) at every
    chosen link, plus ``link_score`` (L, C) there when ``with_links`` (the link scores
    depend on σ², not on P_D).  False alarms add nothing."""
    C = out.shape[0]
    for j in range(alarm.shape[0]):
        if alarm[j]:
            continue
        if pred[j] < 0:
            for c in range(C):
                out[c] += before[j, c]
        if succ[j] < 0:
            for c in range(C):
                out[c] += after[j, c]
        else:
            li = succ_link[j]
            if with_links:
                for c in range(C):
                    out[c] += link_score[li, c] + between[li, c]
            else:
                for c in range(C):
                    out[c] += between[li, c]


@nb.njit(cache=True)
def _walk_scores(out, link_dt, link_r2, link_const, ls2, lloc):
    """Each link's score at σ² = e^ls2 and localisation error e^lloc:
    ``const - ln v - r² / (2 v)``, ``v = Δt σ² + 2 s²`` (:meth:`RandomWalkModel.link`)."""
    s2, v2 = exp(ls2), 2.0 * exp(2.0 * lloc)
    for li in range(out.shape[0]):
        v = link_dt[li] * s2 + v2
        out[li] = link_const[li] - log(v) - link_r2[li] / (2.0 * v)


@nb.njit(cache=True)
def _walk_loglik(succ, succ_link, alarm, link_dt, link_r2, ls2, lloc):
    """The chosen links' log density at these walk parameters (the terms that depend on
    them: ``Σ -ln v - r² / (2 v)``)."""
    s2, v2 = exp(ls2), 2.0 * exp(2.0 * lloc)
    total = 0.0
    for j in range(succ.shape[0]):
        if alarm[j] or succ[j] < 0:
            continue
        li = succ_link[j]
        v = link_dt[li] * s2 + v2
        total += -log(v) - link_r2[li] / (2.0 * v)
    return total


#: the chi-square (2 dof) 95 % point: a link "far" for the posterior predictive check
FAR_D2 = 5.991


@nb.njit(cache=True)
def _walk_check(succ, succ_link, alarm, link_dt, link_r2, link_r2max, ls2, lloc):
    """Posterior predictive check of the walk and the localisation error: how many chosen
    links are beyond the 95 % point of their displacement's distribution (d² > 5.99), and
    how many of a replicate are, each link's d² drawn from the model (chi-square with 2 dof,
    truncated at its gate)."""
    s2, v2 = exp(ls2), 2.0 * exp(2.0 * lloc)
    obs = 0
    rep = 0
    for j in range(succ.shape[0]):
        if alarm[j] or succ[j] < 0:
            continue
        li = succ_link[j]
        v = link_dt[li] * s2 + v2
        if link_r2[li] / v > FAR_D2:
            obs += 1
        top = 1.0 - exp(-0.5 * link_r2max[li] / v)
        if -2.0 * log(1.0 - np.random.random() * top) > FAR_D2:
            rep += 1
    return obs, rep


@nb.njit(cache=True)
def relink(j, forward, ptr, nbr, lid, mine, other, here, there, link, alarm, succ_link, logw, opt):
    """One exact Gibbs draw of detection ``j``'s neighbour on one side (and of its
    false-alarm flag when it has none on the other side), the two directions one move with
    the roles swapped: forward (``forward``) the successor, with ``mine`` = succ, ``other`` =
    pred, ``here`` = end, ``there`` = birth and the out-links (``ptr``, ``nbr``, ``lid`` the
    links' index); backward the predecessor, with pred, succ, birth, end and the in-links.
    ``succ_link`` stays the successor's link, whichever side moved."""
    c = 0
    lone = other[j] < 0
    if lone:
        logw[c] = 0.0  # false alarm
        opt[c] = -2
        c += 1
        logw[c] = there[j] + here[j]
        opt[c] = -1
        c += 1
    else:
        logw[c] = here[j]
        opt[c] = -1
        c += 1
    for e in range(ptr[j], ptr[j + 1]):
        k = nbr[e]
        if alarm[k] or (other[k] >= 0 and other[k] != j):
            continue
        logw[c] = link[lid[e]] - there[k] + (there[j] if lone else 0.0)
        opt[c] = e
        c += 1
    pick = opt[_draw(logw, c, np.random.random())]
    old = mine[j]
    if old >= 0:
        other[old] = -1
        if not forward:
            succ_link[old] = -1
    if pick < 0:
        alarm[j] = pick == -2
        mine[j] = -1
        if forward:
            succ_link[j] = -1
    else:
        alarm[j] = False
        k = nbr[pick]
        mine[j] = k
        other[k] = j
        if forward:
            succ_link[j] = lid[pick]
        else:
            succ_link[k] = lid[pick]


@nb.njit(cache=True)
def relink_scan(
    reverse, forward, ptr, nbr, lid, mine, other, here, there, link, alarm, succ_link, logw, opt
):
    """:func:`relink` of every detection, a systematic scan in time order (``reverse``:
    backwards; every update is an exact conditional draw, so any scan order keeps the
    posterior; this one is cache-friendly)."""
    n = mine.shape[0]
    for jj in range(n):
        j = n - 1 - jj if reverse else jj
        relink(
            j, forward, ptr, nbr, lid, mine, other, here, there, link, alarm, succ_link, logw, opt
        )


@nb.njit(cache=True)
def switch_move(out_ptr, out_dst, succ, succ_link, pred, link):
    """Metropolis-Hastings switch of every linked detection: j -> k, j2 -> k2 becomes
    j -> k2, j2 -> k (a symmetric proposal, accepted with ``min(1, e^Δ)``)."""
    for j in range(succ.shape[0]):
        k = succ[j]
        deg = out_ptr[j + 1] - out_ptr[j]
        if k < 0 or deg < 2:
            continue
        l2 = out_ptr[j] + int(np.random.random() * deg)
        k2 = out_dst[l2]
        j2 = pred[k2]
        if k2 == k or j2 < 0 or j2 == j:
            continue
        lback = -1
        for li in range(out_ptr[j2], out_ptr[j2 + 1]):
            if out_dst[li] == k:
                lback = li
                break
        if lback < 0:
            continue
        delta = link[l2] + link[lback] - link[succ_link[j]] - link[succ_link[j2]]
        if delta >= 0 or np.random.random() < exp(delta):
            succ[j], succ_link[j] = k2, l2
            succ[j2], succ_link[j2] = k, lback
            pred[k2], pred[k] = j, j2


@nb.njit(cache=True)
def walk_move(walk, learn_walk, steps, ls2, lloc, adapt, succ, succ_link, alarm, link_dt, link_r2):
    """σ² and the localisation error given the association: three Metropolis proposals of
    each learnt one (random-walk steps on the log scale, flat prior within ``walk``'s
    bounds); ``adapt`` (the burn-in): ``steps`` towards 30 % acceptance.  Returns
    ``(ln σ², ln s, whether either moved)``."""
    cur = _walk_loglik(succ, succ_link, alarm, link_dt, link_r2, ls2, lloc)
    moved = False
    for _rep in range(3):
        for q in range(2):
            if not learn_walk[q]:
                continue
            prop_s2, prop_loc = ls2, lloc
            if q == 0:
                prop_s2 = ls2 + steps[0] * np.random.standard_normal()
                inside = walk[2] <= prop_s2 <= walk[3]
            else:
                prop_loc = lloc + steps[1] * np.random.standard_normal()
                inside = walk[4] <= prop_loc <= walk[5]
            ok = False
            if inside:  # flat prior on the log scale within the bounds
                new = _walk_loglik(succ, succ_link, alarm, link_dt, link_r2, prop_s2, prop_loc)
                if new >= cur or np.random.random() < exp(new - cur):
                    ls2, lloc, cur, ok, moved = prop_s2, prop_loc, new, True, True
            if adapt:  # towards 30 % acceptance, frozen after the burn-in
                steps[q] = min(max(steps[q] * exp(0.1 * ((1.0 if ok else 0.0) - 0.3)), 1e-3), 2.0)
    return ls2, lloc, moved
