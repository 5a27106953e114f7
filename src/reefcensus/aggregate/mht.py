"""The thesis's multiple hypothesis tracker (thesis 5.5-5.7), kept faithful.

Tracks are time-ordered chains of detections whose every link passes the gates; each track
scores ``S_new + sum dS``.  Tracks are built scan by scan (one scan per distinct timestamp):
every track may be extended by a gated detection of the new scan, and every detection starts
a track of its own.  Global hypotheses are the maximal independent sets of the conflict graph
(tracks sharing a detection are joined; igraph enumerates them).  Because singleton tracks
are always present, every maximal independent set covers every detection once: a partition.
N-scan pruning (5.7.3): after each scan, the best hypothesis fixes how the detections of N
scans back are associated; tracks that disagree with it there are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import igraph as ig
import numpy as np

from reefcensus.errors import ReefcensusError


class TooManyHypotheses(ReefcensusError):
    """A group has more tracks or hypotheses than the caps allow."""


@dataclass(frozen=True)
class Track:
    detections: tuple[int, ...]
    score: float


def _hypotheses(
    tracks: list[Track], n_det: int, max_hypotheses: int, group: object
) -> list[tuple[float, list[int]]]:
    """Maximal independent sets of the track-conflict graph, best first."""
    by_det: dict[int, list[int]] = {}
    for i, tr in enumerate(tracks):
        for d in tr.detections:
            by_det.setdefault(d, []).append(i)
    edges = {
        (a, b)
        for members in by_det.values()
        for ai, a in enumerate(members)
        for b in members[ai + 1 :]
    }
    g = ig.Graph(n=len(tracks), edges=sorted(edges))
    sets = g.maximal_independent_vertex_sets()
    if len(sets) > max_hypotheses:
        raise TooManyHypotheses(
            f"group {group}: {len(sets)} hypotheses exceed max_hypotheses={max_hypotheses}; "
            "tighten the gates (gate_d2, gate_max_distance_m), lower n_scan, or use "
            "method='exact'"
        )
    scored = [(float(sum(tracks[i].score for i in s)), sorted(s)) for s in sets]
    scored.sort(key=lambda h: (-h[0], h[1]))
    return scored


def track_group(
    times: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    ds: np.ndarray,
    new_track_score: float,
    *,
    n_scan: int | None = 5,
    max_tracks: int = 5000,
    max_hypotheses: int = 200_000,
    max_track_length: int | None = None,
    track_score_gate: float | None = None,
    group: object = 0,
) -> tuple[list[Track], list[tuple[float, list[int]]]]:
    """Tracks and ranked hypotheses of one group.

    Parameters
    ----------
    times : (n,) float, detection times (group-local indices 0..n-1)
    src, dst, ds : gated links (group-local indices) and their scores
    n_scan : int or None
        N of N-scan pruning; None keeps every track (the thesis without pruning).
    max_track_length : int or None
        Longest track (detections) to build.  ``2`` reproduces the 16 hypotheses the thesis
        reports for Table 5.1 (without the limit there are 19: the triple D0-D1-D3 is a
        valid gated chain).
    track_score_gate : float or None
        Score gate on completed tracks: tracks of two or more detections with
        ``S - S_new < track_score_gate`` are dropped (singletons always stay).
    """
    n = len(times)
    link = {(int(a), int(b)): float(s) for a, b, s in zip(src, dst, ds, strict=True)}
    scans = np.unique(times)
    tracks: list[Track] = []
    for k, t in enumerate(scans):
        new = [int(j) for j in np.flatnonzero(times == t)]
        extended = []
        for tr in tracks:
            if max_track_length is not None and len(tr.detections) >= max_track_length:
                continue
            last = tr.detections[-1]
            for j in new:
                s = link.get((last, j))
                if s is not None:
                    extended.append(Track((*tr.detections, j), tr.score + s))
        tracks = tracks + extended + [Track((j,), new_track_score) for j in new]
        if len(tracks) > max_tracks:
            raise TooManyHypotheses(
                f"group {group}: {len(tracks)} tracks exceed max_tracks={max_tracks} at scan "
                f"{k}; tighten the gates, lower n_scan, or use method='exact'"
            )
        if n_scan is not None and k >= n_scan:
            seen = {d for tr in tracks for d in tr.detections}
            best = _hypotheses(tracks, len(seen), max_hypotheses, group)[0][1]
            cutoff = scans[k - n_scan]
            fixed: dict[int, tuple[int, ...]] = {}
            for i in best:  # the best hypothesis's history up to the cutoff, per detection
                head = tuple(d for d in tracks[i].detections if times[d] <= cutoff)
                for d in head:
                    fixed[d] = head
            tracks = [
                tr
                for tr in tracks
                if all(
                    fixed.get(d) == tuple(x for x in tr.detections if times[x] <= cutoff)
                    for d in tr.detections
                    if times[d] <= cutoff
                )
            ]
    if track_score_gate is not None:
        tracks = [
            tr
            for tr in tracks
            if len(tr.detections) == 1 or tr.score - new_track_score >= track_score_gate
        ]
    return tracks, _hypotheses(tracks, n, max_hypotheses, group)
