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

from math import erf, exp, log, sqrt

import numba as nb
import numpy as np

from reefcensus.aggregate.density import (
    habitat_area,
    habitat_birth,
    habitat_step,
    log_mean_density_factor,
)

_SQRT2 = sqrt(2.0)


@nb.njit(cache=True)
def _first_after(a, v):
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] <= v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@nb.njit(cache=True)
def _mix(z):
    """splitmix64's finaliser: a counter-based random stream, so that each row of the miss
    terms draws the same numbers whichever thread computes it (deterministic in parallel)."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _normal_quantiles(size: int = 4096) -> np.ndarray:
    """The standard normal's quantiles at ``k / size`` (the two ends clamped to the
    ``1 / (2 size)`` quantiles), scaled so that the piecewise-linear quantile function they
    define has unit variance: linear interpolation between them turns a uniform into a normal
    (truncated at 3.8 sd, variance 1 exactly, mean 0 by symmetry)."""
    from scipy.special import ndtri

    u = np.clip(np.arange(size + 1) / size, 0.5 / size, 1.0 - 0.5 / size)
    q = ndtri(u)
    a, b = q[:-1], q[1:]
    return q / np.sqrt(((a * a + a * b + b * b) / 3.0).mean())


_NORMAL_Q = _normal_quantiles()


@nb.njit(cache=True)
def _normals(state):
    """Two standard normals and the next state: one 64-bit draw, each half a 12-bit index
    into :data:`_NORMAL_Q` and a 20-bit fraction between two of its quantiles (a quarter of
    the time of Box-Muller's log, sqrt, cos and sin, which dominated the miss terms)."""
    state = state + np.uint64(0x9E3779B97F4A7C15)
    z = _mix(state)
    h1 = z >> np.uint64(32)
    h2 = z & np.uint64(0xFFFFFFFF)
    i1 = int(h1 >> np.uint64(20))
    i2 = int(h2 >> np.uint64(20))
    f1 = float(h1 & np.uint64(0xFFFFF)) * (1.0 / 1048576.0)
    f2 = float(h2 & np.uint64(0xFFFFF)) * (1.0 / 1048576.0)
    q = _NORMAL_Q
    return q[i1] + f1 * (q[i1 + 1] - q[i1]), q[i2] + f2 * (q[i2 + 1] - q[i2]), state


@nb.njit(cache=True)
def _box_distance(px, py, box) -> float:
    dx = max(box[0] - px, 0.0, px - box[2])
    dy = max(box[1] - py, 0.0, py - box[3])
    return sqrt(dx * dx + dy * dy)


#: the standard normal CDF tabulated on [-_PHI_Z, _PHI_Z] for :func:`_ndtr` (linear
#: interpolation: 1.3e-7 at most, against scipy.special.ndtr)
_PHI_Z = 8.5
_PHI_STEP = 2 * _PHI_Z / 8192
_PHI = 0.5 * (1.0 + np.array([erf(z / _SQRT2) for z in np.linspace(-_PHI_Z, _PHI_Z, 8193)]))


@nb.njit(cache=True)
def _ndtr(z: float) -> float:
    """Φ(z) from :data:`_PHI` (a few times faster than ``erf``: the footprint scan calls it
    four times for each image within reach of every detection and link)."""
    u = (z + _PHI_Z) * (1.0 / _PHI_STEP)
    if u <= 0.0:
        return 0.0
    if u >= 8192.0:
        return 1.0
    k = int(u)
    f = u - k
    return _PHI[k] + f * (_PHI[k + 1] - _PHI[k])


@nb.njit(cache=True)
def _p_inside(mx, my, var, x0, y0, x1, y1) -> float:
    """P(N((mx, my), var I) in the box (x0, y0)-(x1, y1)), 0 beyond 5 sd."""
    s = sqrt(max(var, 1e-12))
    dx = max(x0 - mx, 0.0, mx - x1)
    dy = max(y0 - my, 0.0, my - y1)
    if sqrt(dx * dx + dy * dy) > 5.0 * s:
        return 0.0
    px = _ndtr((x1 - mx) / s) - _ndtr((x0 - mx) / s)
    py = _ndtr((y1 - my) / s) - _ndtr((y0 - my) / s)
    return px * py


@nb.njit(cache=True)
def _log_escape(out, row, hist, n_paths, s1, s2, grid):
    """``out[row, g] = ln mean_paths (1 - g)^c - g s1 - g^2 s2 / 2``: the simulated images
    (``c`` of them a path was inside) and the far ones (``Σ p``, ``Σ p^2``)."""
    for g in range(grid.shape[0]):
        q = 1.0 - grid[g]
        total = 0.0
        qc = 1.0
        for c in range(hist.shape[0]):
            total += hist[c] * qc
            qc *= q
        far = -grid[g] * s1 - 0.5 * grid[g] * grid[g] * s2
        out[row, g] = log(max(total / n_paths, 1e-300)) + far


@nb.njit(cache=True)
def _paths(
    sel, ns, img_t, boxes, x0, y0, t0, x1, y1, t1, bridge, sigma2, loc_sd, n_paths, hist, state
):
    """Histogram of how many of the ``ns`` selected images each simulated path is inside:
    a random walk from (x0, y0) at t0 (times in ``sel`` order), or a Brownian bridge to
    (x1, y1) at t1; both ends blurred by the localisation error.

    Each path draws one pair of normals for its start, one for its end (skipped, not drawn,
    for a walk: the stream is counter-based) and one per image; the step sizes and the
    images' boxes are the same for every path, so they are computed once."""
    hist[:] = 0.0
    max_c = hist.shape[0] - 1
    sd = np.empty(ns)
    pull = np.empty(ns)  # the bridge's pull towards its end
    box = np.empty((ns, 4))
    bx0, by0, bx1, by1 = boxes
    tp = t0
    for q in range(ns):
        i = sel[q]
        h = abs(img_t[i] - tp)
        if bridge:
            rest = t1 - tp
            sd[q] = sqrt(sigma2 * h * (t1 - img_t[i]) / rest)
            pull[q] = h / rest
        else:
            sd[q] = sqrt(sigma2 * h)
        tp = img_t[i]
        box[q, 0], box[q, 1], box[q, 2], box[q, 3] = bx0[i], by0[i], bx1[i], by1[i]
    gamma = np.uint64(0x9E3779B97F4A7C15)
    for _p in range(n_paths):
        n1, n2, state = _normals(state)
        cx = x0 + loc_sd * n1
        cy = y0 + loc_sd * n2
        ex = ey = 0.0
        if bridge:
            n1, n2, state = _normals(state)
            ex = x1 + loc_sd * n1
            ey = y1 + loc_sd * n2
        else:  # the end's pair is not used: step the stream past it
            state = state + gamma
        c = 0
        for q in range(ns):
            if bridge:
                cx += pull[q] * (ex - cx)
                cy += pull[q] * (ey - cy)
            n1, n2, state = _normals(state)
            cx += sd[q] * n1
            cy += sd[q] * n2
            if box[q, 0] <= cx <= box[q, 2] and box[q, 1] <= cy <= box[q, 3]:
                c += 1
        hist[min(c, max_c)] += 1.0


#: images per block of the footprint scan (a block whose bounding box is beyond every image's
#: 5-sd reach is skipped whole)
SCAN_BLOCK = 32


@nb.njit(cache=True, parallel=True)
def _block_boxes(boxes, size):
    """Bounding box (xmin, ymin, xmax, ymax) of each run of ``size`` consecutive images."""
    bx0, by0, bx1, by1 = boxes
    m = bx0.shape[0]
    nb_ = (m + size - 1) // size
    out = np.empty((nb_, 4))
    for k in nb.prange(nb_):
        lo, hi = k * size, min((k + 1) * size, m)
        x0, y0, x1, y1 = bx0[lo], by0[lo], bx1[lo], by1[lo]
        for i in range(lo + 1, hi):
            x0 = min(x0, bx0[i])
            y0 = min(y0, by0[i])
            x1 = max(x1, bx1[i])
            y1 = max(y1, by1[i])
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = x0, y0, x1, y1
    return out


@nb.njit(cache=True)
def _rect_gap(ax0, ay0, ax1, ay1, box) -> float:
    """Distance between the rectangle (ax0, ay0)-(ax1, ay1) and ``box``."""
    dx = max(box[0] - ax1, 0.0, ax0 - box[2])
    dy = max(box[1] - ay1, 0.0, ay0 - box[3])
    return sqrt(dx * dx + dy * dy)


@nb.njit(cache=True, parallel=True)
def miss_terms(
    t,
    x,
    y,
    img_t,
    boxes,
    src,
    dst,
    sigma2,
    loc_sd,
    horizon_s,
    grid,
    n_paths,
    seed,
    p_sim,
    scan_block=SCAN_BLOCK,
):
    """Missed-detection log terms on the ``P_D`` grid: ``(before (n, G), after (n, G),
    between (L, G))``, each ``ln P(no detection in those images)``.

    The images that see overlapping ground are not independent chances to detect an animal:
    the product of per-image miss probabilities would over-penalise every miss (and bias
    ``P_D`` low).  So the images an animal is likely to be in (marginal probability >=
    ``p_sim``) are handled jointly, averaged over ``n_paths`` simulated random-walk paths
    from the detection forwards or backwards in time, or Brownian bridges between two linked
    detections: a path is in ``c`` of them, and ``P(missed by all) = (1 - P_D)^c``.  The walk
    is Markov, so sampling it at those image times alone is exact.  The other images (small
    ``p``, or beyond the first 256 selected) enter as independent, to second order:
    ``-P_D Σp - P_D² Σp² / 2``.  Rows run in parallel, each with its own counter-based random
    stream (the same numbers on any number of threads).  ``img_t`` sorted; ``boxes`` the
    images' (xmin, ymin, xmax, ymax), a tuple of four (m,) arrays (columns of the footprint
    table, not copied).

    The scan skips whole blocks of ``scan_block`` images (0: none) whose bounding box is
    beyond 5 sd of the position at the block's longest lag (every image in it has ``p = 0``,
    so the terms are exactly those of the image-by-image scan)."""
    n, G, m = t.shape[0], grid.shape[0], img_t.shape[0]
    bx0, by0, bx1, by1 = boxes
    B = max(scan_block, 1)
    skip = p_sim > 0.0 and scan_block > 0  # with p_sim <= 0 an image with p = 0 is simulated
    blocks = _block_boxes(boxes, B) if skip else np.empty((0, 4))
    before = np.zeros((n, G), dtype=np.float32)
    after = np.zeros((n, G), dtype=np.float32)
    between = np.zeros((src.shape[0], G), dtype=np.float32)
    eps = 1e-6
    cap = 256
    loc_var = loc_sd * loc_sd
    base = _mix(np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(1))
    for j in nb.prange(n):
        sel = np.empty(cap, dtype=np.int64)
        hist = np.zeros(33)
        for side in range(2):  # 0: before (backwards in time), 1: after
            ns = 0
            s1 = 0.0
            s2 = 0.0
            if side == 0:
                i = _first_after(img_t, t[j] - eps) - 1
                step = -1
            else:
                i = _first_after(img_t, t[j] + eps)
                step = 1
            while 0 <= i < m:
                dt = abs(img_t[i] - t[j])
                if dt > horizon_s:
                    break
                if skip and (i % B == 0 if step > 0 else (i + 1) % B == 0) and i // B < m // B:
                    # a whole block ahead: its longest lag is at its far end
                    far = i + step * (B - 1)
                    s_far = sqrt(max(sigma2 * abs(img_t[far] - t[j]) + loc_var, 1e-12))
                    if _box_distance(x[j], y[j], blocks[i // B]) > 5.0 * s_far:
                        i += step * B
                        continue
                p = _p_inside(x[j], y[j], sigma2 * dt + loc_var, bx0[i], by0[i], bx1[i], by1[i])
                if p >= p_sim and ns < cap:
                    sel[ns] = i
                    ns += 1
                elif p > 1e-9:
                    s1 += p
                    s2 += p * p
                i += step
            if ns == 0 and s1 == 0.0:
                continue
            state = _mix(base + np.uint64(2 * j + side) * np.uint64(0xD1B54A32D192ED03))
            for c in range(hist.shape[0]):
                hist[c] = 0.0
            if ns:
                _paths(
                    sel,
                    ns,
                    img_t,
                    boxes,
                    x[j],
                    y[j],
                    t[j],
                    0.0,
                    0.0,
                    0.0,
                    False,
                    sigma2,
                    loc_sd,
                    n_paths,
                    hist,
                    state,
                )
            else:
                hist[0] = n_paths
            if side == 0:
                _log_escape(before, j, hist, n_paths, s1, s2, grid)
            else:
                _log_escape(after, j, hist, n_paths, s1, s2, grid)
    for li in nb.prange(src.shape[0]):
        sel = np.empty(cap, dtype=np.int64)
        hist = np.zeros(33)
        a, b2 = src[li], dst[li]
        ta, tb = t[a], t[b2]
        span = tb - ta
        ns = 0
        s1 = 0.0
        s2 = 0.0
        i = _first_after(img_t, ta + eps)
        # the bridge's mean stays on the segment a-b and its variance is at most
        # sigma2 span / 4 + loc_var: a block beyond 5 sd of the whole segment is skipped
        # (margins far above rounding)
        sx0, sx1 = min(x[a], x[b2]) - 1e-6, max(x[a], x[b2]) + 1e-6
        sy0, sy1 = min(y[a], y[b2]) - 1e-6, max(y[a], y[b2]) + 1e-6
        reach = 5.0 * sqrt(sigma2 * span * 0.25 + loc_var) * (1.0 + 1e-6) + 1e-6
        while i < m and img_t[i] < tb - eps:
            if skip and i % B == 0 and i // B < m // B:
                if _rect_gap(sx0, sy0, sx1, sy1, blocks[i // B]) > reach:
                    i += B
                    continue
            f = (img_t[i] - ta) / span
            mx = x[a] + f * (x[b2] - x[a])
            my = y[a] + f * (y[b2] - y[a])
            var = sigma2 * (img_t[i] - ta) * (tb - img_t[i]) / span + loc_var
            p = _p_inside(mx, my, var, bx0[i], by0[i], bx1[i], by1[i])
            if p >= p_sim and ns < cap:
                sel[ns] = i
                ns += 1
            elif p > 1e-9:
                s1 += p
                s2 += p * p
            i += 1
        if ns == 0 and s1 == 0.0:
            continue
        state = _mix(base + np.uint64(2 * n + li) * np.uint64(0xD1B54A32D192ED03))
        for c in range(hist.shape[0]):
            hist[c] = 0.0
        if ns:
            _paths(
                sel,
                ns,
                img_t,
                boxes,
                x[a],
                y[a],
                ta,
                x[b2],
                y[b2],
                tb,
                True,
                sigma2,
                loc_sd,
                n_paths,
                hist,
                state,
            )
        else:
            hist[0] = n_paths
        _log_escape(between, li, hist, n_paths, s1, s2, grid)
    return before, after, between


@nb.njit(cache=True, parallel=True)
def walker_visits(img_t, boxes, sigma2, grid, n_walkers, seed, margin):
    """``(acc, first_x, first_y, area)``: ``n_walkers`` random walks started uniformly over
    the footprints' bounding box grown by ``margin`` (its ``area``, m²) and followed through
    every image: each walker's probability of being detected at least once at each P_D of
    the grid, ``acc`` (W, G) (in ``c`` footprints: ``1 - (1 - P_D)^c``), and where it was
    inside a footprint first (W,) each; NaN where never)."""
    m, G = img_t.shape[0], grid.shape[0]
    bx0, by0, bx1, by1 = boxes
    x0, y0 = bx0.min() - margin, by0.min() - margin
    x1, y1 = bx1.max() + margin, by1.max() + margin
    area = (x1 - x0) * (y1 - y0)
    acc = np.zeros((n_walkers, G))
    first_x = np.full(n_walkers, np.nan)
    first_y = np.full(n_walkers, np.nan)
    base = _mix(np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(7))
    for w in nb.prange(n_walkers):
        state = _mix(base + np.uint64(w) * np.uint64(0xD1B54A32D192ED03))
        state = state + np.uint64(0x9E3779B97F4A7C15)
        ux = float(_mix(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
        state = state + np.uint64(0x9E3779B97F4A7C15)
        uy = float(_mix(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
        cx, cy = x0 + ux * (x1 - x0), y0 + uy * (y1 - y0)
        tp = img_t[0]
        c = 0
        for i in range(m):
            h = img_t[i] - tp
            if h > 0:
                n1, n2, state = _normals(state)
                sd = sqrt(sigma2 * h)
                cx += sd * n1
                cy += sd * n2
                tp = img_t[i]
            if bx0[i] <= cx <= bx1[i] and by0[i] <= cy <= by1[i]:
                if c == 0:
                    first_x[w], first_y[w] = cx, cy
                c += 1
        for g in range(G):
            acc[w, g] = 1.0 - (1.0 - grid[g]) ** c
    return acc, first_x, first_y, area


@nb.njit(cache=True, parallel=True)  # parallel: its means summed as they always were
def effective_area(img_t, boxes, sigma2, grid, n_walkers, seed, margin):
    """``A_eff(P_D)`` on the grid (m²): the area over which an animal present at the start
    would be detected at least once, ``∫ P(detected >= 1 | starts at x) dx``, from the
    walkers of :func:`walker_visits`."""
    acc, _, _, area = walker_visits(img_t, boxes, sigma2, grid, n_walkers, seed, margin)
    G = grid.shape[0]
    out = np.zeros(G)
    for g in range(G):
        out[g] = area * acc[:, g].mean()
    return out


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
def gibbs(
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
):
    """Run the chain in place from the given state; returns ``(K per kept sweep, P_D index
    per kept sweep, λ per kept sweep, times each detection was real, ρ per kept sweep, σ²
    index per kept sweep)``.

    The walk's σ² is on a grid of ``S`` values too: ``ds`` (S, L), ``before`` and ``after``
    (S, n, G), ``between`` (S, L, G) and ``aeff`` (S, G) are given for each, with the prior
    ``sig_log_prior`` (S,); ``fixed_si`` >= 0 fixes it (S = 1: σ² known).

    ``aeff``: the effective sampled area ``A_eff(P_D)`` (m²) on the grid, to learn the
    density ``ρ`` (Gamma(``rho_shape``, ``rho_rate``) prior; the Poisson process gives
    ``ρ^K exp(-ρ A_eff(P_D))``); with no columns: ``ρ`` stays ``rho_ref``, the density
    ``birth_base`` was computed with."""
    return _chain(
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
        np.zeros(6),
        np.zeros(2, dtype=np.bool_),
        np.zeros(0),
        np.zeros(0),
        np.zeros(0),
        np.zeros(0),
        (
            np.zeros((succ.shape[0], 0)),
            np.zeros((0, 0)),
            np.zeros((0, grid.shape[0])),
            np.zeros((0, 0)),
            np.zeros((0, 0)),
            np.zeros(0),
            np.array([1.0, 0.2]),
        ),
    )[:6]


@nb.njit(cache=True)
def _chain(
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
    """:func:`gibbs`, and with ``learn_walk`` the walk's σ² and localisation error learnt
    too (see :func:`gibbs_walk`)."""
    np.random.seed(seed)
    learn_rho = aeff.shape[1] > 0
    S = ds.shape[0]
    lps = np.empty(S)
    if fixed_si >= 0:
        si = fixed_si
    rho = rho_ref
    n = succ.shape[0]
    G = grid.shape[0]
    L = ds.shape[1]
    max_deg = 1
    for j in range(n):
        max_deg = max(max_deg, out_ptr[j + 1] - out_ptr[j], in_ptr[j + 1] - in_ptr[j])
    logw = np.empty(max_deg + 2)
    opt = np.empty(max_deg + 2, dtype=np.int64)
    birth = np.empty(n)
    end = np.empty(n)
    link = np.empty(L)
    kept = max(sweeps - burn_in, 0)
    k_out = np.zeros(kept, dtype=np.int64)
    g_out = np.zeros(kept, dtype=np.int64)
    lam_out = np.zeros(kept)
    rho_out = np.zeros(kept)
    s_out = np.zeros(kept, dtype=np.int64)
    real_count = np.zeros(n, dtype=np.int64)
    lpg = np.empty(G)
    # the walk's σ² and localisation error, learnt in the chain (``learn_walk``: flags of
    # σ², localisation): log values, bounds, proposal steps (adapted during the burn-in)
    walk_on = learn_walk[0] or learn_walk[1]
    ls2, lloc = walk[0], walk[1]
    steps = np.array([0.3, 0.3])
    ds_cur = np.empty(L if walk_on else 0)
    if walk_on:
        _walk_scores(ds_cur, link_dt, link_r2, link_const, ls2, lloc)
    s2_out = np.zeros(kept)
    loc_out = np.zeros(kept)
    t_obs = np.zeros(kept, dtype=np.int64)
    t_rep = np.zeros(kept, dtype=np.int64)
    # the habitat's coefficients b (:mod:`.density`): ln ρ(x) = ln ρ + b · z(x)
    n_cov = habitat[0].shape[1]
    hab_on = n_cov > 0 and learn_rho
    beta = habitat[5].copy()
    beta_out = np.zeros((kept, n_cov))
    hab_steps = np.full(n_cov, habitat[6][1])
    hab_lin = np.zeros(n)
    hab_aeff = np.zeros(G)
    hab_work = np.zeros(G)
    if hab_on:
        habitat_birth(hab_lin, habitat, beta)
        habitat_area(hab_aeff, habitat, beta)
    if fixed_gi >= 0:
        gi = fixed_gi
    if fixed_lam > 0:
        lam = fixed_lam
    for sweep in range(sweeps):
        lpd = log(grid[gi])
        llam = log(lam)
        lrho = log(rho / rho_ref)
        for j in range(n):
            birth[j] = birth_base[j] + lrho + lpd - llam + before[si, j, gi]
            if hab_on:
                birth[j] += hab_lin[j]
            end[j] = after[si, j, gi]
        for li in range(L):
            link[li] = (ds_cur[li] if walk_on else ds[si, li]) + lpd - llam + between[si, li, gi]
        # forward: each detection's successor (and its false-alarm flag when it starts), in a
        # systematic scan (time order, alternating direction: every update is an exact
        # conditional draw, so any scan order keeps the posterior; this one is cache-friendly)
        for jj in range(n):
            j = jj if sweep % 2 == 0 else n - 1 - jj
            c = 0
            start = pred[j] < 0
            if start:
                logw[c] = 0.0  # false alarm
                opt[c] = -2
                c += 1
                logw[c] = birth[j] + end[j]
                opt[c] = -1
                c += 1
            else:
                logw[c] = end[j]
                opt[c] = -1
                c += 1
            for li in range(out_ptr[j], out_ptr[j + 1]):
                k = out_dst[li]
                if alarm[k] or (pred[k] >= 0 and pred[k] != j):
                    continue
                logw[c] = link[li] - birth[k] + (birth[j] if start else 0.0)
                opt[c] = li
                c += 1
            pick = opt[_draw(logw, c, np.random.random())]
            old = succ[j]
            if old >= 0:
                pred[old] = -1
            if pick == -2:
                alarm[j] = True
                succ[j] = -1
                succ_link[j] = -1
            elif pick == -1:
                alarm[j] = False
                succ[j] = -1
                succ_link[j] = -1
            else:
                alarm[j] = False
                k = out_dst[pick]
                succ[j] = k
                succ_link[j] = pick
                pred[k] = j
        # backward: each detection's predecessor (and its flag when it ends)
        for kk in range(n):
            k = n - 1 - kk if sweep % 2 == 0 else kk
            c = 0
            last = succ[k] < 0
            if last:
                logw[c] = 0.0
                opt[c] = -2
                c += 1
                logw[c] = birth[k] + end[k]
                opt[c] = -1
                c += 1
            else:
                logw[c] = birth[k]
                opt[c] = -1
                c += 1
            for ii in range(in_ptr[k], in_ptr[k + 1]):
                j = in_src[ii]
                if alarm[j] or (succ[j] >= 0 and succ[j] != k):
                    continue
                logw[c] = link[in_lid[ii]] - end[j] + (end[k] if last else 0.0)
                opt[c] = ii
                c += 1
            pick = opt[_draw(logw, c, np.random.random())]
            old = pred[k]
            if old >= 0:
                succ[old] = -1
                succ_link[old] = -1
            if pick == -2:
                alarm[k] = True
                pred[k] = -1
            elif pick == -1:
                alarm[k] = False
                pred[k] = -1
            else:
                alarm[k] = False
                j = in_src[pick]
                pred[k] = j
                succ[j] = k
                succ_link[j] = in_lid[pick]
        # switch (Metropolis-Hastings): j -> k, j2 -> k2 becomes j -> k2, j2 -> k
        for j in range(n):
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
        if walk_on:  # σ² and the localisation error given the association (Metropolis)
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
                        new = _walk_loglik(
                            succ, succ_link, alarm, link_dt, link_r2, prop_s2, prop_loc
                        )
                        if new >= cur or np.random.random() < exp(new - cur):
                            ls2, lloc, cur, ok, moved = prop_s2, prop_loc, new, True, True
                    if sweep < burn_in:  # towards 30 % acceptance, frozen after the burn-in
                        steps[q] = min(
                            max(steps[q] * exp(0.1 * ((1.0 if ok else 0.0) - 0.3)), 1e-3), 2.0
                        )
            if moved:
                _walk_scores(ds_cur, link_dt, link_r2, link_const, ls2, lloc)
        # parameters
        n_alarm = 0
        for j in range(n):
            if alarm[j]:
                n_alarm += 1
        if fixed_lam <= 0:
            lam = np.random.gamma(fa_shape + n_alarm, 1.0 / (fa_rate + n_images))
            lam = max(lam, 1e-12)
        if fixed_gi < 0:
            n_real = n - n_alarm
            for g in range(G):
                lpg[g] = (
                    (pd_prior_a - 1.0) * log(grid[g])
                    + (pd_prior_b - 1.0) * log(1.0 - grid[g])
                    + n_real * log(grid[g])
                )
            _add_track_terms(
                lpg, before[si], after[si], between[si], ds.T, False, alarm, pred, succ, succ_link
            )
            if learn_rho:  # the animals never detected: exp(-ρ A_eff(P_D))
                for g in range(G):
                    lpg[g] -= rho * (hab_aeff[g] if hab_on else aeff[si, g])
            gi = _draw(lpg, G, np.random.random())
        if fixed_si < 0 and S > 1:  # σ² on its grid, given the association, P_D and ρ
            for q in range(S):
                lps[q] = sig_log_prior[q]
            _add_track_terms(
                lps,
                before[:, :, gi].T,
                after[:, :, gi].T,
                between[:, :, gi].T,
                ds.T,
                True,
                alarm,
                pred,
                succ,
                succ_link,
            )
            if learn_rho:
                for q in range(S):
                    lps[q] -= rho * aeff[q, gi]
            si = _draw(lps, S, np.random.random())
        if hab_on:  # b given the association and P_D, ρ integrated out; then ρ given b
            k_now = habitat_step(
                beta, hab_steps, habitat, alarm, pred, rho_shape, rho_rate, gi,
                sweep < burn_in, hab_work,
            )  # fmt: skip
            habitat_birth(hab_lin, habitat, beta)
            habitat_area(hab_aeff, habitat, beta)
            m_b = exp(log_mean_density_factor(habitat, beta))  # the prior is ρ M(b)'s
            rho = np.random.gamma(rho_shape + k_now, 1.0 / (rho_rate + hab_aeff[gi] / m_b)) / m_b
            rho = max(rho, 1e-12)
        elif learn_rho:
            k_now = 0
            for j in range(n):
                if not alarm[j] and pred[j] < 0:
                    k_now += 1
            rho = np.random.gamma(rho_shape + k_now, 1.0 / (rho_rate + aeff[si, gi]))
            rho = max(rho, 1e-12)
        if sweep >= burn_in:
            s = sweep - burn_in
            tracks = 0
            for j in range(n):
                if not alarm[j]:
                    real_count[j] += 1
                    if pred[j] < 0:
                        tracks += 1
            k_out[s] = tracks
            g_out[s] = gi
            lam_out[s] = lam
            rho_out[s] = rho
            s_out[s] = si
            for c in range(n_cov):
                beta_out[s, c] = beta[c]
            if walk_on:
                s2_out[s] = exp(ls2)
                loc_out[s] = exp(lloc)
                t_obs[s], t_rep[s] = _walk_check(
                    succ, succ_link, alarm, link_dt, link_r2, link_r2max, ls2, lloc
                )
    return (
        k_out, g_out, lam_out, real_count, rho_out, s_out, s2_out, loc_out, t_obs, t_rep,
        beta_out,
    )  # fmt: skip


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
    """:func:`gibbs` with the walk's σ² and the localisation error learnt in the chain.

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
    return _chain(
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
    )


@nb.njit(cache=True)
def _lsap_dense(cost, col4row):
    """Minimum-cost perfect assignment of a square cost matrix (``inf``: forbidden), by
    shortest augmenting paths (Crouse 2016, the algorithm of scipy's
    ``linear_sum_assignment``); writes each row's column into ``col4row``."""
    N = cost.shape[0]
    u = np.zeros(N)
    v = np.zeros(N)
    spc = np.empty(N)
    path = np.full(N, -1, dtype=np.int64)
    row4col = np.full(N, -1, dtype=np.int64)
    col4row[:] = -1
    sr = np.zeros(N, dtype=np.bool_)
    sc = np.zeros(N, dtype=np.bool_)
    remaining = np.empty(N, dtype=np.int64)
    for cur in range(N):
        min_val = 0.0
        i = cur
        n_rem = N
        for it in range(N):
            remaining[it] = N - it - 1
        sr[:] = False
        sc[:] = False
        spc[:] = np.inf
        sink = -1
        while sink == -1:
            index = -1
            lowest = np.inf
            sr[i] = True
            for it in range(n_rem):
                j = remaining[it]
                r = min_val + cost[i, j] - u[i] - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            if min_val == np.inf or index < 0:
                return False  # no perfect assignment
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            sc[j] = True
            n_rem -= 1
            remaining[index] = remaining[n_rem]
        u[cur] += min_val
        for r_ in range(N):
            if sr[r_] and r_ != cur:
                u[r_] += min_val - spc[col4row[r_]]
        for c_ in range(N):
            if sc[c_]:
                v[c_] -= min_val - spc[c_]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            nxt = col4row[i]
            col4row[i] = j
            j = nxt
            if i == cur:
                break
    return True


@nb.njit(cache=True, parallel=True)
def assign_blocks(indptr, indices, data, block_start, block_size):
    """Exact assignment of each diagonal block of a sparse square matrix (CSR ``indptr,
    indices, data``; block ``b`` is rows and columns ``block_start[b] ..
    block_start[b] + block_size[b]``; no entry outside the blocks): each block as a dense
    matrix (absent entries forbidden), the blocks in parallel.  Returns each row's column
    and, per block, whether it has a perfect assignment."""
    n_rows = indptr.shape[0] - 1
    match = np.full(n_rows, -1, dtype=np.int64)
    ok = np.ones(block_start.shape[0], dtype=np.bool_)
    for b in nb.prange(block_start.shape[0]):
        s0, N = block_start[b], block_size[b]
        cost = np.full((N, N), np.inf)
        for r in range(N):
            for e in range(indptr[s0 + r], indptr[s0 + r + 1]):
                cost[r, indices[e] - s0] = data[e]
        col = np.empty(N, dtype=np.int64)
        ok[b] = _lsap_dense(cost, col)
        for r in range(N):
            match[s0 + r] = s0 + col[r]
    return match, ok


@nb.njit(cache=True)
def chain_order(succ):
    """Tracks of a successor array (``-1``: none), as :func:`reefcensus.aggregate.exact.chains`
    gives them but flat: ``order`` (n,) the detections track by track (tracks by their first
    detection, each in time order) and ``ptr`` (tracks + 1,) where each track starts."""
    n = succ.shape[0]
    has_pred = np.zeros(n, dtype=np.bool_)
    for j in range(n):
        if succ[j] >= 0:
            has_pred[succ[j]] = True
    order = np.empty(n, dtype=np.int64)
    ptr = np.empty(n + 1, dtype=np.int64)
    k = 0
    n_tracks = 0
    for j in range(n):
        if has_pred[j]:
            continue
        ptr[n_tracks] = k
        n_tracks += 1
        i = j
        while i >= 0:
            order[k] = i
            k += 1
            i = succ[i]
    ptr[n_tracks] = k
    return order[:k], ptr[: n_tracks + 1]
