"""The miss terms of the Bayesian abundance model (:mod:`reefcensus.aggregate.sampler`):
each detection's and each link's log-probability of the images that missed the animal
(``Σ ln(1 - P_D p_in)`` over the images before a track, after it and between two of its
detections), from random walks between the detections; and the random walkers over the
footprints that give the effective sampled area ``A_eff(P_D)``.  Counter-based random
streams (``_mix``): the same numbers whichever thread computes a row."""

from __future__ import annotations

from math import erf, log, sqrt

import numba as nb
import numpy as np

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


#: the images of a row handled jointly at most (the others: independent, to second order)
_CAP = 256
_EPS = 1e-6


@nb.njit(cache=True)
def _select(p, i, p_sim, sel, ns, s1, s2):
    """Image ``i`` (``p``: the animal's chance of being in it) into a row's joint set
    ``sel`` (``p >= p_sim``, up to ``_CAP`` of them), else into the independent sums
    ``s1 = Σp``, ``s2 = Σp²``; returns ``(ns, s1, s2)``."""
    if p >= p_sim and ns < _CAP:
        sel[ns] = i
        ns += 1
    elif p > 1e-9:
        s1 += p
        s2 += p * p
    return ns, s1, s2


@nb.njit(cache=True)
def _escape_row(
    out, row, state, sel, ns, img_t, boxes, xa, ya, ta, xb, yb, tb, bridge, sigma2, loc_sd,
    n_paths, hist, s1, s2, grid,
):  # fmt: skip
    """Row ``row`` of ``out``: the paths (:func:`_paths`, from ``a``, or bridges to ``b``)
    through the ``ns`` images of ``sel``, then the log escape probability on the grid."""
    for c in range(hist.shape[0]):
        hist[c] = 0.0
    if ns:
        _paths(
            sel, ns, img_t, boxes, xa, ya, ta, xb, yb, tb, bridge, sigma2, loc_sd, n_paths,
            hist, state,
        )  # fmt: skip
    else:
        hist[0] = n_paths
    _log_escape(out, row, hist, n_paths, s1, s2, grid)


@nb.njit(cache=True)
def _end_row(
    out, j, side, t, x, y, img_t, boxes, blocks, skip, B, sigma2, loc_sd, horizon_s, grid,
    n_paths, p_sim, base, sel, hist,
):  # fmt: skip
    """Row ``j`` of :func:`miss_terms`'s ``before`` (``side`` 0: backwards in time) or
    ``after`` (1) into ``out``."""
    m = img_t.shape[0]
    bx0, by0, bx1, by1 = boxes
    loc_var = loc_sd * loc_sd
    ns = 0
    s1 = 0.0
    s2 = 0.0
    if side == 0:
        i = _first_after(img_t, t[j] - _EPS) - 1
        step = -1
    else:
        i = _first_after(img_t, t[j] + _EPS)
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
        ns, s1, s2 = _select(p, i, p_sim, sel, ns, s1, s2)
        i += step
    if ns == 0 and s1 == 0.0:
        return
    state = _mix(base + np.uint64(2 * j + side) * np.uint64(0xD1B54A32D192ED03))
    _escape_row(
        out, j, state, sel, ns, img_t, boxes, x[j], y[j], t[j], 0.0, 0.0, 0.0, False, sigma2,
        loc_sd, n_paths, hist, s1, s2, grid,
    )  # fmt: skip


@nb.njit(cache=True)
def _bridge_row(
    between, li, n, src, dst, t, x, y, img_t, boxes, blocks, skip, B, sigma2, loc_sd, grid,
    n_paths, p_sim, base, sel, hist,
):  # fmt: skip
    """Row ``li`` of :func:`miss_terms`'s ``between``: the images between link ``li``'s two
    detections, along Brownian bridges."""
    m = img_t.shape[0]
    bx0, by0, bx1, by1 = boxes
    loc_var = loc_sd * loc_sd
    a, b2 = src[li], dst[li]
    ta, tb = t[a], t[b2]
    span = tb - ta
    ns = 0
    s1 = 0.0
    s2 = 0.0
    i = _first_after(img_t, ta + _EPS)
    # the bridge's mean stays on the segment a-b and its variance is at most
    # sigma2 span / 4 + loc_var: a block beyond 5 sd of the whole segment is skipped
    # (margins far above rounding)
    sx0, sx1 = min(x[a], x[b2]) - 1e-6, max(x[a], x[b2]) + 1e-6
    sy0, sy1 = min(y[a], y[b2]) - 1e-6, max(y[a], y[b2]) + 1e-6
    reach = 5.0 * sqrt(sigma2 * span * 0.25 + loc_var) * (1.0 + 1e-6) + 1e-6
    while i < m and img_t[i] < tb - _EPS:
        if skip and i % B == 0 and i // B < m // B:
            if _rect_gap(sx0, sy0, sx1, sy1, blocks[i // B]) > reach:
                i += B
                continue
        f = (img_t[i] - ta) / span
        mx = x[a] + f * (x[b2] - x[a])
        my = y[a] + f * (y[b2] - y[a])
        var = sigma2 * (img_t[i] - ta) * (tb - img_t[i]) / span + loc_var
        p = _p_inside(mx, my, var, bx0[i], by0[i], bx1[i], by1[i])
        ns, s1, s2 = _select(p, i, p_sim, sel, ns, s1, s2)
        i += 1
    if ns == 0 and s1 == 0.0:
        return
    state = _mix(base + np.uint64(2 * n + li) * np.uint64(0xD1B54A32D192ED03))
    _escape_row(
        between, li, state, sel, ns, img_t, boxes, x[a], y[a], ta, x[b2], y[b2], tb, True,
        sigma2, loc_sd, n_paths, hist, s1, s2, grid,
    )  # fmt: skip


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
    n, G = t.shape[0], grid.shape[0]
    B = max(scan_block, 1)
    skip = p_sim > 0.0 and scan_block > 0  # with p_sim <= 0 an image with p = 0 is simulated
    blocks = _block_boxes(boxes, B) if skip else np.empty((0, 4))
    before = np.zeros((n, G), dtype=np.float32)
    after = np.zeros((n, G), dtype=np.float32)
    between = np.zeros((src.shape[0], G), dtype=np.float32)
    base = _mix(np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(1))
    for j in nb.prange(n):
        sel = np.empty(_CAP, dtype=np.int64)
        hist = np.zeros(33)
        for side in range(2):  # 0: before (backwards in time), 1: after
            _end_row(
                before if side == 0 else after, j, side, t, x, y, img_t, boxes, blocks, skip,
                B, sigma2, loc_sd, horizon_s, grid, n_paths, p_sim, base, sel, hist,
            )  # fmt: skip
    for li in nb.prange(src.shape[0]):
        sel = np.empty(_CAP, dtype=np.int64)
        hist = np.zeros(33)
        _bridge_row(
            between, li, n, src, dst, t, x, y, img_t, boxes, blocks, skip, B, sigma2, loc_sd,
            grid, n_paths, p_sim, base, sel, hist,
        )  # fmt: skip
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
