"""Compile the bayes sampler's numba kernels once, at install (``make setup`` runs
``python -m reefcensus.aggregate.warmup``), so that a newcomer's first ``make demo`` or
``reefcensus aggregate`` does not spend half a minute compiling.  The compiled kernels are
numba's on-disk cache (``cache=True``, in ``__pycache__`` beside ``sampler*.py``); a warm-up
on a tiny simulated survey reaches every kernel the default call uses."""

from __future__ import annotations

import time


def warm_up(*, seed: int = 0) -> float:
    """Run the default bayes call on the tiny ``fig5.12`` point-process survey; returns the
    seconds it took (the compilation, the first time)."""
    from reefcensus.aggregate import aggregate
    from reefcensus.simulate.pointprocess import simulate_point_process

    t0 = time.perf_counter()
    sim = simulate_point_process("fig5.12", seed=seed)
    aggregate(sim.detections, "bayes", footprints=sim.footprints, sweeps=20, seed=seed)
    return time.perf_counter() - t0


def warm_up_undistortion() -> float:
    """Compile the camera model's undistortion (``localise.camera``), also a numba kernel
    cached on disk; returns the seconds it took."""
    import numpy as np

    from reefcensus.localise.camera import undistort_normalised

    t0 = time.perf_counter()
    undistort_normalised(np.zeros((1, 2)), np.array([-0.2, 0.1, 0.0, 0.0, 0.0]))
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"numba kernels of the bayes sampler ready ({warm_up():.1f} s)")
    print(f"numba kernel of the camera undistortion ready ({warm_up_undistortion():.1f} s)")
