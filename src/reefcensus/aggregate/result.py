"""What every aggregator returns (:class:`AggregationResult`) and the steps they share:
the usable rows (the rest rejected with a reason), the labels one by one, the individuals
and the ranked hypotheses tables.  Below every method, so that each can use them."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.errors import InputError

INDIVIDUAL_COLUMNS = [
    "individual_id",
    "method",
    "label",
    "x",
    "y",
    "z",
    "n_detections",
    "t_first",
    "t_last",
    "detection_ids",
    "track",
]


HYPOTHESIS_COLUMNS = ["label", "group", "hypothesis_id", "rank", "score", "abundance", "tracks"]


@dataclass
class AggregationResult:
    """Individuals, each detection's individual, ranked hypotheses per group, and rejects."""

    individuals: pd.DataFrame
    assignments: pd.DataFrame  # detection_id, individual_id
    hypotheses: pd.DataFrame
    rejected: pd.DataFrame  # detection_id, reason
    meta: dict[str, Any] = field(default_factory=dict)
    abundance_pmf: pd.DataFrame | None = None  # abundance, probability (exact method)

    @property
    def abundance(self) -> int:
        return len(self.individuals)

    def summary(self) -> dict[str, Any]:
        h = self.hypotheses
        return {
            "method": self.meta.get("method"),
            "abundance": self.abundance,
            "detections": len(self.assignments),
            "rejected": len(self.rejected),
            "groups": int(h["group"].nunique()) if len(h) else 0,
            "hypotheses": len(h),
            **{k: v for k, v in self.meta.items() if k != "method"},
        }


def _usable(localised: pd.DataFrame, need_time: bool) -> tuple[pd.DataFrame, pd.DataFrame]:
    for col in ("detection_id", "x", "y"):
        if col not in localised:
            raise InputError(
                None,
                f"localised table lacks column {col!r}",
                expected="detection_id, timestamp, x, y [, z], label, status",
            )
    df = localised.copy()
    if "label" not in df:
        df["label"] = "target"
    reason = pd.Series("", index=df.index, dtype=object)
    if "status" in df:
        bad = df["status"] != "hit"
        reason[bad] = "status " + df.loc[bad, "status"].astype(str)
    nopos = ~(np.isfinite(df["x"].astype(float)) & np.isfinite(df["y"].astype(float)))
    reason[(reason == "") & nopos] = "no position"
    if need_time:
        if "timestamp" not in df:
            raise InputError(
                None, "the trackers need a timestamp column", expected="timestamp (s) per detection"
            )
        notime = ~np.isfinite(df["timestamp"].astype(float))
        reason[(reason == "") & notime] = "no timestamp"
    rejected = pd.DataFrame(
        {"detection_id": df.loc[reason != "", "detection_id"], "reason": reason[reason != ""]}
    ).reset_index(drop=True)
    return df[reason == ""].reset_index(drop=True), rejected


def _individuals(
    df: pd.DataFrame, members: list[np.ndarray], method: str, start_id: int
) -> pd.DataFrame:
    """One row per member list (row indices into ``df``), vectorised over all of them."""
    import shapely

    if not members:
        return pd.DataFrame(columns=INDIVIDUAL_COLUMNS)
    rows = np.concatenate(members)
    owner = np.repeat(np.arange(len(members)), [len(m) for m in members])
    has_t = "timestamp" in df
    t = df["timestamp"].to_numpy(float)[rows] if has_t else np.zeros(len(rows))
    order = np.lexsort((t, owner))  # by individual, then time
    rows, owner, t = rows[order], owner[order], t[order]
    x, y = df["x"].to_numpy(float)[rows], df["y"].to_numpy(float)[rows]
    counts = np.bincount(owner, minlength=len(members))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    mean = lambda v: np.bincount(owner, weights=v, minlength=len(members)) / counts  # noqa: E731
    z = mean(df["z"].to_numpy(float)[rows]) if "z" in df else np.full(len(members), np.nan)
    ids = df["detection_id"].to_numpy()[rows]
    long = counts[owner] > 1
    tracks = np.full(len(members), None, dtype=object)
    if long.any():
        dense = np.unique(owner[long], return_inverse=True)[1]  # shapely wants 0..k-1
        lines = shapely.linestrings(np.column_stack([x[long], y[long]]), indices=dense)
        tracks[np.flatnonzero(counts > 1)] = lines
    return pd.DataFrame(
        {
            "individual_id": start_id + np.arange(len(members)),
            "method": method,
            "label": df["label"].to_numpy()[rows[starts]],
            "x": mean(x),
            "y": mean(y),
            "z": z,
            "n_detections": counts,
            "t_first": t[starts] if has_t else np.nan,
            "t_last": t[starts + counts - 1] if has_t else np.nan,
            "detection_ids": [a.tolist() for a in np.split(ids, starts[1:])],
            "track": tracks,
        },
        columns=INDIVIDUAL_COLUMNS,
    )


def _finish(
    df, rejected, per_label: list[tuple[list[np.ndarray], pd.DataFrame]], method, meta
) -> AggregationResult:
    individuals, hyps = [], []
    next_id = 0
    for members, h in per_label:
        ind = _individuals(df, members, method, next_id)
        next_id += len(ind)
        individuals.append(ind)
        hyps.append(h)
    ind = (
        pd.concat(individuals, ignore_index=True)
        if individuals
        else pd.DataFrame(columns=INDIVIDUAL_COLUMNS)
    )
    assign = (
        ind[["individual_id", "detection_ids"]]
        .explode("detection_ids")
        .rename(columns={"detection_ids": "detection_id"})[["detection_id", "individual_id"]]
    )
    hyp = pd.concat(hyps, ignore_index=True) if hyps else pd.DataFrame(columns=HYPOTHESIS_COLUMNS)
    return AggregationResult(
        ind, assign.reset_index(drop=True), hyp, rejected, {"method": method, **meta}
    )


def _by_label(df: pd.DataFrame) -> list[tuple[str, np.ndarray]]:
    return [
        (str(lab), np.flatnonzero((df["label"] == lab).to_numpy()))
        for lab in sorted(df["label"].astype(str).unique())
    ]


def _hyp_rows(label, group, scored, det_ids) -> list[dict]:
    return [
        {
            "label": label,
            "group": int(group),
            "hypothesis_id": f"{label}:{group}:{r}",
            "rank": r,
            "score": s,
            "abundance": len(tr),
            "tracks": json.dumps([[int(det_ids[d]) for d in t] for t in tr]),
        }
        for r, (s, tr) in enumerate(scored)
    ]
