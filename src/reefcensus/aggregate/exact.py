"""Exact global association: the best hypothesis of the random-walk tracker as an assignment.

The score of a hypothesis (a partition of the detections into tracks) is
``N_tracks S_new + sum over links dS = N S_new + sum over links w``, ``w = dS - S_new``: it
depends only on consecutive detections.  So the best hypothesis picks, for each detection, at
most one successor and at most one predecessor, maximising the summed ``w`` of the chosen
links: a bipartite assignment, solved exactly.  ``k``-best hypotheses come from Murty's
partitioning of the assignment space.
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

FORBIDDEN = -1e12


def _matrix(
    n: int, src: np.ndarray, dst: np.ndarray, w: np.ndarray, end: np.ndarray | None = None
) -> np.ndarray:
    """N x 2N weights: column k < N = "k follows j", column N + j = "j ends its track"
    (weight ``end[j]``, 0 by default)."""
    m = np.full((n, 2 * n), FORBIDDEN)
    m[src, dst] = w
    m[np.arange(n), n + np.arange(n)] = 0.0 if end is None else end
    return m


def _solve(m: np.ndarray) -> tuple[float, np.ndarray] | None:
    rows, cols = linear_sum_assignment(m, maximize=True)
    total = m[rows, cols].sum()
    if total <= FORBIDDEN / 2:
        return None
    return float(total), cols


def successors_from_columns(n: int, cols: np.ndarray) -> np.ndarray:
    """Successor of each detection (-1 for none) from an assignment."""
    return np.where(cols < n, cols, -1)


def map_successors(
    n: int, src: np.ndarray, dst: np.ndarray, w: np.ndarray, end: np.ndarray | None = None
) -> np.ndarray:
    """The maximum-weight set of links; ``end[j]`` is the weight of j ending its track (0 by
    default, when links with ``w <= 0`` can never help and are left out).  Dense for small
    groups, sparse (scipy's bipartite matching) for large ones.  Returns the successor of
    each detection (-1 for none)."""
    if end is None:
        keep = w > 0
        src, dst, w = src[keep], dst[keep], w[keep]
    succ = np.full(n, -1, dtype=np.int64)
    if len(src) == 0:
        return succ
    if n <= 300:
        found = _solve(_matrix(n, src, dst, w, end))
        assert found is not None
        return successors_from_columns(n, found[1])
    # sparse: rows = detections, columns = successors + one private "end" column per row;
    # costs shifted positive (every row is matched once, so the shift is a constant)
    end_w = np.zeros(n) if end is None else np.asarray(end, dtype=float)
    shift = float(max(w.max(), end_w.max())) + 1.0
    r = np.concatenate([src, np.arange(n)])
    c = np.concatenate([dst, n + np.arange(n)])
    cost = np.concatenate([shift - w, shift - end_w])
    graph = csr_matrix((cost, (r, c)), shape=(n, 2 * n))
    rows, cols = min_weight_full_bipartite_matching(graph)
    matched = np.empty(n, dtype=np.int64)
    matched[rows] = cols
    return successors_from_columns(n, matched)


def k_best(
    n: int, src: np.ndarray, dst: np.ndarray, w: np.ndarray, k: int
) -> list[tuple[float, np.ndarray]]:
    """The ``k`` best assignments (all gated links allowed, negative ones too) by Murty's
    method, best first: ``[(sum of w, successor array), ...]``."""
    base = _matrix(n, src, dst, w)
    first = _solve(base)
    if first is None:
        return []
    heap: list[tuple[float, int, np.ndarray, np.ndarray, list[tuple[int, int]]]] = []
    counter = 0
    heapq.heappush(heap, (-first[0], counter, first[1], base, []))
    out: list[tuple[float, np.ndarray]] = []
    while heap and len(out) < k:
        neg, _, cols, m, forced = heapq.heappop(heap)
        out.append((-neg, successors_from_columns(n, cols)))
        # partition: for each row not yet forced, forbid its current column while forcing
        # the columns of the rows before it
        sub = m.copy()
        forced_rows = {r for r, _ in forced}
        free = [r for r in range(n) if r not in forced_rows]
        for r in free:
            child = sub.copy()
            child[r, cols[r]] = FORBIDDEN
            solved = _solve(child)
            if solved is not None:
                counter += 1
                heapq.heappush(heap, (-solved[0], counter, solved[1], child, forced))
            # force (r, cols[r]) in the following subproblems
            keep_val = sub[r, cols[r]]
            sub[r, :] = FORBIDDEN
            sub[:, cols[r]] = FORBIDDEN
            sub[r, cols[r]] = keep_val
            forced = [*forced, (r, int(cols[r]))]
    return out


def chains(succ: np.ndarray) -> list[list[int]]:
    """Tracks (lists of detection indices in time order) from a successor array."""
    n = len(succ)
    has_pred = np.zeros(n, dtype=bool)
    has_pred[succ[succ >= 0]] = True
    out = []
    for start in np.flatnonzero(~has_pred):
        track = [int(start)]
        while succ[track[-1]] >= 0:
            track.append(int(succ[track[-1]]))
        out.append(track)
    return out


def map_with_false_alarms(
    n: int, src: np.ndarray, dst: np.ndarray, link: np.ndarray, birth: np.ndarray, end: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Exact MAP when every detection may also be a false alarm (score 0).

    Square assignment: rows are the detections (as predecessors) and one "source" per
    detection; columns the detections (as successors) and one "sink" per detection.  Row j ->
    column k is the link j -> k; row j -> sink j ends j's track (``end[j]``); source k ->
    column k starts a track at k (``birth[k]``); row k -> column k (a self-loop) makes k a
    false alarm (0); sources and sinks left over pair up at 0.  A detection that is linked
    cannot be a false alarm, and an isolated one is the better of singleton (birth + end) and
    false alarm, chosen jointly with all links.

    Returns ``(successor (-1 none), is_false_alarm, total score)``.
    """
    m = np.full((2 * n, 2 * n), FORBIDDEN)
    m[src, dst] = link
    ar = np.arange(n)
    m[ar, n + ar] = end
    m[n + ar, ar] = birth
    m[n:, n:] = 0.0
    m[ar, ar] = 0.0
    rows, cols = linear_sum_assignment(m, maximize=True)
    total = float(m[rows, cols].sum())
    c = cols[:n]
    succ = np.where((c < n) & (c != ar), c, -1)
    return succ, c == ar, total
