"""Gated candidate links between detections and the independent groups they form."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Links:
    """Gated links ``src -> dst`` (row indices into the detections, time-ordered) with their
    score ``ds`` and assignment weight ``w = ds - S_new``."""

    src: np.ndarray
    dst: np.ndarray
    ds: np.ndarray
    new_track_score: float

    @property
    def w(self) -> np.ndarray:
        return self.ds - self.new_track_score


def gated_links(det: pd.DataFrame, model) -> Links:
    """All pairs (j, k) with ``t_j < t_k`` that pass the model's gates (KD-tree on x, y within
    the maximum distance, so this scales to 10^5 detections)."""
    xy = det[["x", "y"]].to_numpy(float)
    t = det["timestamp"].to_numpy(float)
    tree = cKDTree(xy)
    pairs = tree.query_pairs(model.gate_max_distance_m, output_type="ndarray")
    if len(pairs) == 0:
        e = np.array([], dtype=np.int64)
        return Links(e, e, np.array([]), model.new_track_score)
    a, b = pairs[:, 0], pairs[:, 1]
    first = t[a] <= t[b]
    src = np.where(first, a, b)
    dst = np.where(first, b, a)
    ds, ok = model.link(t[dst] - t[src], xy[dst, 0] - xy[src, 0], xy[dst, 1] - xy[src, 1])
    order = np.lexsort((dst[ok], src[ok]))
    return Links(src[ok][order], dst[ok][order], ds[ok][order], model.new_track_score)


def groups(n: int, links: Links) -> np.ndarray:
    """Group label of each detection: connected components of the gated-link graph."""
    graph = coo_matrix((np.ones(len(links.src)), (links.src, links.dst)), shape=(n, n))
    return connected_components(graph, directed=False)[1]
