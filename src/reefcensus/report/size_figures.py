"""Size-frequency histograms (issue 31): how many individuals of each label fall in each
size class, with the true sizes of a simulated survey beside them."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np

from reefcensus.report.figures import pyplot, save_figure


def size_bins(values, width_cm: float | None = None) -> np.ndarray:
    """Bin edges (m) on whole centimetres: ``width_cm`` wide (default: about 12 classes over
    the sizes' range, at least 1 cm)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return np.array([0.0, 0.01])
    lo, hi = np.floor(x.min() * 100), np.ceil(x.max() * 100) + 1e-9
    step = width_cm or max(1.0, float(np.ceil((hi - lo) / 12)))
    return np.arange(lo, hi + step, step) / 100


def plot_size_frequency(
    sizes_m, label: str, path: str | PathLike[str], *, true_sizes_m=None
) -> Path:
    """A histogram of individuals' sizes (cm classes); the true sizes as a step outline."""
    plt = pyplot()
    both = np.concatenate([np.asarray(sizes_m, float), np.asarray(true_sizes_m or [], float)])
    bins = size_bins(both)
    fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=120)
    ax.hist(
        np.asarray(sizes_m, float) * 100,
        bins=bins * 100,
        color="C0",
        alpha=0.8,
        label=f"measured ({np.isfinite(np.asarray(sizes_m, float)).sum()})",
    )
    if true_sizes_m is not None:
        t = np.asarray(true_sizes_m, float)
        ax.hist(
            t * 100, bins=bins * 100, histtype="step", color="k", lw=1.2, label=f"true ({len(t)})"
        )
    ax.set_xlabel(f"{label} size (cm)")
    ax.set_ylabel("individuals")
    ax.set_title(f"Size frequency: {label}")
    ax.legend(fontsize=8)
    return save_figure(fig, path)
