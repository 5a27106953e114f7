"""Each individual's size from its detections' sizes (issue 31; the detections' sizes are
:mod:`reefcensus.localise.sizes`).

The size is the median of the sizes of its detections that have one (``n_sized``); the
interval is the distribution-free interval for that median from order statistics: the
``j``-th smallest and ``j``-th largest of the ``n`` sizes cover the median with probability
``1 - 2 P(Binomial(n, 1/2) < j)``; ``j`` is the largest whose coverage is at least
``level`` (95 %).  From 6 detections that is a 95 % interval; below, the widest one (the
smallest to the largest size) covers less, and ``size_coverage`` says how much
(``1 - 2**(1 - n)``: 50 % for 2 detections, 94 % for 5).  One detection gives a size and no
interval.  Nothing is random: no seed is needed, the same detections give the same interval.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import binom

INDIVIDUAL_SIZE_COLUMNS = ["size_m", "size_lo_m", "size_hi_m", "size_coverage", "n_sized"]


def median_interval(values, level: float = 0.95) -> tuple[float, float, float, float]:
    """``(median, low, high, coverage)`` of finite ``values`` (order statistics, as above);
    NaN for no value, NaN bounds for one."""
    x = np.sort(np.asarray(values, dtype=float))
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return np.nan, np.nan, np.nan, np.nan
    med = float(np.median(x))
    if n == 1:
        return med, np.nan, np.nan, np.nan
    j = np.arange(1, n // 2 + 1)
    coverage = 1 - 2 * binom.cdf(j - 1, n, 0.5)
    ok = coverage >= level
    k = int(j[ok][-1]) if ok.any() else 1
    return med, float(x[k - 1]), float(x[n - k]), float(coverage[k - 1])


def individual_sizes(
    individuals: pd.DataFrame, localised: pd.DataFrame, *, level: float = 0.95
) -> pd.DataFrame:
    """``individuals`` with :data:`INDIVIDUAL_SIZE_COLUMNS`: the median size of its
    detections (``localised``'s ``size_m`` by ``detection_id``), its interval and coverage
    and how many detections had a size.  Without ``size_m`` in ``localised``: all NaN."""
    sizes = (
        localised.set_index("detection_id")["size_m"].astype(float)
        if "size_m" in localised and len(localised)
        else pd.Series(dtype=float)
    )
    rows = []
    for ids in individuals["detection_ids"]:
        s = sizes.reindex(np.asarray(ids, dtype=np.int64)).to_numpy(float)
        med, lo, hi, cov = median_interval(s, level)
        rows.append((med, lo, hi, cov, int(np.isfinite(s).sum())))
    out = individuals.copy()
    table = pd.DataFrame(rows, columns=INDIVIDUAL_SIZE_COLUMNS, index=out.index)
    for c in INDIVIDUAL_SIZE_COLUMNS:
        out[c] = table[c].astype("int64" if c == "n_sized" else float) if len(out) else []
    return out
