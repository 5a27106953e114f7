"""Figures of one run's detections and individuals: a map of each label's individuals with
their ids and probability of being real, and the histogram of the detector's scores with the
score threshold the run kept them at."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from reefcensus.report.figures import (
    MAP_DPI,
    MAP_SIZE_IN,
    decorate_map,
    pyplot,
    read_decimated,
    save_figure,
)

#: at most this many individuals get their id written beside them (more would be unreadable)
MAX_ID_LABELS = 150


def plot_label_individuals(
    localised: pd.DataFrame,
    individuals: pd.DataFrame,
    label: str,
    path: str | PathLike[str],
    *,
    mosaic_path: str | PathLike[str] | None = None,
    max_pixels: int = 800,
) -> Path:
    """One label's localised detections (dots) and individuals (rings coloured by
    ``p_real``, the posterior probability that the individual is real; white where the
    method gives none), each written with its ``individual_id``, over the mosaic."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=MAP_SIZE_IN, dpi=MAP_DPI)
    if mosaic_path is not None:
        data, extent = read_decimated(mosaic_path, [1, 2, 3], max_pixels=max_pixels)
        ax.imshow(np.moveaxis(data, 0, -1), extent=extent)
    hit = localised[(localised["status"] == "hit") & (localised["label"] == label)]
    ind = individuals[individuals["label"] == label]
    if len(hit):
        ax.scatter(hit["x"], hit["y"], s=4, c="w", alpha=0.6, label=f"detections ({len(hit)})")
    p = pd.to_numeric(ind.get("p_real", pd.Series(np.nan, index=ind.index)), errors="coerce")
    known = p.notna().to_numpy()
    if known.any():
        import matplotlib as mpl

        norm = mpl.colors.Normalize(vmin=0.0, vmax=1.0)
        cmap = mpl.colormaps["viridis"]
        ax.scatter(
            ind["x"][known],
            ind["y"][known],
            s=36,
            facecolors="none",
            edgecolors=cmap(norm(p[known].to_numpy(float))),
            linewidths=1.4,
            label=f"individuals ({int(known.sum())})",
        )
        scale = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(scale, ax=ax, shrink=0.8, label="p_real (probability it is real)")
    if (~known).any():
        ax.scatter(
            ind["x"][~known],
            ind["y"][~known],
            s=36,
            facecolors="none",
            edgecolors="w",
            linewidths=1.2,
            label=f"individuals ({int((~known).sum())}, no p_real)",
        )
    if len(ind) <= MAX_ID_LABELS:
        import matplotlib.patheffects as pe

        halo = [pe.withStroke(linewidth=1.8, foreground="black")]
        for x, y, i in zip(ind["x"], ind["y"], ind["individual_id"], strict=True):
            ax.annotate(
                str(i),
                (x, y),
                xytext=(3, 3),
                textcoords="offset points",
                fontsize=6,
                color="white",
                path_effects=halo,
            )
    if len(hit) or len(ind):
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    decorate_map(ax, title=f"{label}: {len(ind)} individuals, their ids and p_real")
    return save_figure(fig, path)


def plot_score_histogram(
    detections: pd.DataFrame, threshold: float, path: str | PathLike[str]
) -> Path:
    """The detector's scores (``score``) by ``label``, stacked, in bins of 0.025 from 0 to
    1, and the score threshold as a dashed line."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=MAP_DPI)
    bins = np.linspace(0.0, 1.0, 41)
    scored = detections[np.isfinite(pd.to_numeric(detections["score"], errors="coerce"))]
    groups = [(str(k), g["score"].to_numpy(float)) for k, g in scored.groupby("label")]
    if groups:
        ax.hist(
            [v for _, v in groups],
            bins=bins,
            stacked=True,
            label=[f"{k} ({len(v)})" for k, v in groups],
        )
    ax.axvline(threshold, color="k", linestyle="--", linewidth=1.2)
    ax.annotate(
        f"threshold {threshold:g}",
        (threshold, 0.95),
        xycoords=("data", "axes fraction"),
        xytext=(-4, 0),
        textcoords="offset points",
        ha="right",
        va="top",
        fontsize=8,
    )
    ax.set_xlim(0, 1)
    ax.set_xlabel("detector score")
    ax.set_ylabel("detections")
    if groups:
        ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"scores of the {len(scored)} detections kept")
    return save_figure(fig, path)
