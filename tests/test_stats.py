"""reefcensus.stats: intervals checked against hand-computed values and by their coverage on
seeded simulations with a known truth."""

import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from reefcensus.stats import (
    corrected_count,
    mean_interval,
    moving_average,
    poisson_interval,
    proportion_interval,
)


def test_poisson_interval_matches_the_garwood_table():
    # Garwood (1936) exact 95 % limits: k = 0 -> (0, 3.689), k = 10 -> (4.795, 18.390)
    assert poisson_interval(0) == (0.0, pytest.approx(3.6889, abs=1e-4))
    lo, hi = poisson_interval(10)
    assert lo == pytest.approx(4.7954, abs=1e-4) and hi == pytest.approx(18.3904, abs=1e-4)
    with pytest.raises(ValueError, match="negative"):
        poisson_interval(-1)


def test_wilson_interval_by_hand():
    k, n, z = 9, 10, 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert proportion_interval(k, n) == (
        pytest.approx(centre - half, abs=1e-12),
        pytest.approx(centre + half, abs=1e-12),
    )
    assert all(math.isnan(v) for v in proportion_interval(0, 0))


def test_mean_interval_is_the_t_interval():
    r = mean_interval([1.0, 2.0, 3.0, np.nan])  # NaN ignored: n = 3, sd = 1
    assert (r["n"], r["mean"], r["sd"]) == (3, 2.0, 1.0)
    half = 4.302652729911275 / math.sqrt(3)  # t(0.975, 2)
    assert r["low"] == pytest.approx(2 - half) and r["high"] == pytest.approx(2 + half)
    assert math.isnan(mean_interval([5.0])["low"])


def test_corrected_count_covers_the_true_number():
    """A detector with recall 0.8 and precision 0.9 counts N = 60 individuals; its rates are
    measured on a verified set of 150 true targets.  The 95 % interval must hold N in about
    95 % of seeded replicates, and the count alone (no correction) must not."""
    rng = np.random.default_rng(1)
    n_true, recall, precision = 60, 0.8, 0.9
    covered, naive, reps = 0, 0, 120
    for k in range(reps):
        found = rng.binomial(n_true, recall)
        false = rng.binomial(round(found / precision), 1 - precision)  # about 10 % false
        tp = rng.binomial(150, recall)
        fp = rng.binomial(round(tp / precision), 1 - precision)
        r = corrected_count(
            found + false,
            true_positives=tp,
            false_positives=fp,
            false_negatives=150 - tp,
            seed=k,
            draws=4000,
        )
        covered += r["low"] <= n_true <= r["high"]
        naive += found + false >= n_true
    assert covered / reps >= 0.88
    assert naive / reps < 0.2  # the raw count is biased low by the missed 20 %


def test_corrected_count_is_seeded_and_exact_without_errors():
    a = corrected_count(40, true_positives=90, false_positives=10, false_negatives=10, seed=3)
    b = corrected_count(40, true_positives=90, false_positives=10, false_negatives=10, seed=3)
    assert a == b and a["estimate"] == pytest.approx(40.0)
    perfect = corrected_count(30, true_positives=500, false_positives=0, false_negatives=0)
    assert 29 <= perfect["low"] <= 30 <= perfect["high"] <= 31


def test_moving_average_orders_by_cover():
    s = pd.DataFrame({"cover": [0.3, 0.1, 0.2, 0.4], "iou": [3.0, 1.0, 2.0, 4.0]})
    m = moving_average(s, window=2)
    assert m["cover"].tolist() == [0.1, 0.2, 0.3, 0.4]
    assert m["iou_mean"].tolist()[1:] == [1.5, 2.5, 3.5]


def test_figures_import_no_stage():
    """report.figures depends on nothing above it (issue 17: it imported segment.evaluate,
    which imported it back)."""
    code = (
        "import sys, reefcensus.report.figures\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[:2] in "
        "[['reefcensus', s] for s in ('segment', 'detect', 'aggregate', 'analyse', "
        "'localise', 'pipeline', 'simulate')])\n"
        "print(bad); assert not bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
