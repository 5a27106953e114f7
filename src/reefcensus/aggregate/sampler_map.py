"""Compiled kernels of the bayes model's MAP association (:mod:`reefcensus.aggregate.bayes`):
dense exact assignment of the sparse matrix's diagonal blocks in parallel, and the tracks
of a successor array."""

from __future__ import annotations

import numba as nb
import numpy as np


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
