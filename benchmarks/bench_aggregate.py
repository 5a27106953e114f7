"""Aggregation: exact MAP association and the bayes abundance posterior against DBSCAN on
the same detections; the MAP at fixed P_D against its previous implementation.  Sizes:
``REEFCENSUS_BENCH_DETECTIONS`` (default 10^4; the README's 10^5 and 10^6 rows set it)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from synthetic import reference_map, tiled_lobster_survey, walkers

N = int(os.environ.get("REEFCENSUS_BENCH_DETECTIONS", 10_000))


@pytest.mark.benchmark(group="exact_association")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_exact_association(timed, side):
    """Exact MAP association (k = 1, no posterior) on N walkers' detections against DBSCAN
    (scikit-learn, eps 1 m)."""
    from reefcensus.aggregate import RandomWalkModel, aggregate

    det = walkers(N, np.random.default_rng(0))
    if side == "baseline":
        timed(
            lambda: aggregate(det, "dbscan", eps_m=1.0, min_samples=1), rounds=1, side=side,
            what="DBSCAN (eps 1 m)",
        )  # fmt: skip
    else:
        model = RandomWalkModel()
        res = timed(
            lambda: aggregate(det, "exact", model=model, k=1, posterior=False),
            rounds=1, side=side, truth=N // 5,
        )  # fmt: skip
        benchmark_abundance = int(res.abundance)
        assert 0.8 * (N // 5) <= benchmark_abundance <= 1.2 * (N // 5)


@pytest.fixture(scope="module")
def lobster():
    from reefcensus.aggregate import aggregate
    from reefcensus.aggregate.bayes import default_model

    model = default_model(sigma2_m2_per_s=0.0094, footprint_area_m2=2.08, density_per_m2=0.03)
    warm, foot, _ = tiled_lobster_survey(500)
    aggregate(warm, "bayes", model=model, footprints=foot, sweeps=20, burn_in=5)  # compile
    det, foot, _ = tiled_lobster_survey(N)
    return model, det, foot


@pytest.mark.benchmark(group="bayes_abundance")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_bayes_abundance(timed, lobster, side):
    """The bayes abundance posterior on a tiled lobster survey of N detections (false
    alarms, missed detections) against DBSCAN on the same detections."""
    from reefcensus.aggregate import aggregate

    model, det, foot = lobster
    truth = int(det.loc[det["individual_id"] >= 0, "individual_id"].nunique())
    if side == "baseline":
        timed(
            lambda: aggregate(det, "dbscan", eps_m=1.0, min_samples=2, keep_noise=False),
            rounds=1, warmup=0, side=side, what="DBSCAN (eps 1 m, 2 samples)",
        )  # fmt: skip
    else:
        res = timed(
            lambda: aggregate(det, "bayes", model=model, footprints=foot),
            rounds=1, warmup=0, side=side, truth=truth, detections=len(det),
        )  # fmt: skip
        lo, hi = res.meta["abundance_low_95"], res.meta["abundance_high_95"]
        assert lo <= truth * 1.1 and hi >= truth * 0.9


@pytest.mark.benchmark(group="map_fixed_parameters")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_map_against_previous_implementation(timed, lobster, side):
    """The MAP association at fixed P_D 0.8 and 0.02 false alarms per image against the
    previous implementation (whole-grid miss terms, one sparse assignment per component):
    the same association."""
    from reefcensus.aggregate.bayes import Priors, label_posterior, sampler_settings

    model, det, foot = lobster
    sub = det.sort_values("timestamp", kind="stable").reset_index(drop=True)
    paths = sampler_settings(len(sub), None, None, None)[2]
    if side == "baseline":
        timed(
            lambda: reference_map(sub, foot, model, 0.8, 0.02, 0, paths), rounds=1, side=side,
            what="previous implementation",
        )  # fmt: skip
    else:
        fixed = Priors(p_detect=0.8, false_alarms_per_image=0.02)
        post = timed(
            lambda: label_posterior(
                sub, foot, model=model, priors=fixed, n_paths=paths, sample=False
            ),
            rounds=1, side=side,
        )  # fmt: skip
        ref = reference_map(sub, foot, model, 0.8, 0.02, 0, paths)
        assert np.array_equal(post.successor, ref[0])
