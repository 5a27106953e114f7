"""Seafloor complexity: six rugosity bands over 30 m x 30 m of a 2 M-triangle mesh."""

from __future__ import annotations

import os
import time

import numpy as np
from synthetic import height_field


def test_complexity_rasters(benchmark):
    """Six rugosity bands (0.6-1.6 m quadrats every 0.1 m: 540,000 quadrats) from the
    binned mesh, against clipping the mesh per quadrat (``mesh_window_metrics``, timed on
    20 quadrats in the same run; ``per_quadrat_speedup`` compares time per quadrat)."""
    from reefcensus.analyse.complexity import bin_mesh, complexity_rasters, mesh_window_metrics

    mesh = height_field(1001)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    x0, y0 = 332_010.0, 8_375_010.0
    sizes = [0.6, 0.8, 1.0, 1.2, 1.4, 1.6]

    def ours():
        bins = bin_mesh(v, f, (x0, y0, x0 + 30, y0 + 30), 0.1)
        return complexity_rasters(bins, 0.1, sizes, "rugosity")

    benchmark.pedantic(ours, rounds=2, warmup_rounds=0)
    corners = np.random.default_rng(0).uniform(0, 28, (20, 2))
    t0 = time.perf_counter()
    for cx, cy in corners:
        mesh_window_metrics(v, f, (x0 + cx, y0 + cy, x0 + cx + 1.0, y0 + cy + 1.0))
    per_quadrat = (time.perf_counter() - t0) / len(corners)
    n_quadrats = 300 * 300 * len(sizes)
    benchmark.extra_info.update(
        quadrats=n_quadrats,
        baseline="mesh_window_metrics (exact clipping) per quadrat, 20 timed",
        baseline_s_per_quadrat=per_quadrat,
        per_quadrat_speedup=(  # None under --benchmark-disable (no timings kept)
            per_quadrat * n_quadrats / benchmark.stats.stats.min if benchmark.stats else None
        ),
        load_average_1min=round(os.getloadavg()[0], 2),
    )
