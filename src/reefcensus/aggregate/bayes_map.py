"""The bayes model's MAP association (:mod:`reefcensus.aggregate.bayes`): exact
assignment over the sparse gated links (per component, dense blocks in parallel), the
best association of a given size, and the state's score."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import min_weight_full_bipartite_matching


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
