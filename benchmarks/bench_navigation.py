"""Navigation: reading with validation against ``pandas.read_csv``; pose interpolation
against a per-image scipy ``Slerp``; peak memory of a long dive against ``pyarrow``."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
import pytest
from synthetic import child_peak, write_csv

from reefcensus.formats.navigation import read_navigation
from reefcensus.survey.navigation import interpolate_poses

ROWS = 100_000


@pytest.fixture(scope="module")
def oplab_csv(tmp_path_factory):
    """An oplab camera navigation CSV of 10^5 rows (11 columns, as pandas writes it)."""
    n = ROWS
    rng = np.random.default_rng(1)
    p = tmp_path_factory.mktemp("nav") / "nav.csv"
    pd.DataFrame(
        {
            "relative_path": [f"img_{i:06d}.png" for i in range(n)],
            "northing [m]": rng.normal(0, 10, n),
            "easting [m]": rng.normal(0, 10, n),
            "depth [m]": 10 + rng.normal(0, 1, n),
            "roll [deg]": rng.normal(0, 1, n),
            "pitch [deg]": rng.normal(0, 1, n),
            "heading [deg]": rng.uniform(0, 360, n),
            "altitude [m]": 2 + rng.normal(0, 0.1, n),
            "timestamp [s]": 1.7e9 + np.arange(n),
            "latitude [deg]": -14.688,
            "longitude [deg]": 145.448,
        }
    ).to_csv(p, index=False)
    return p


@pytest.mark.benchmark(group="navigation_read")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_navigation_read(timed, oplab_csv, side):
    """10^5 oplab rows read and validated (every rejected cell named by file, line and
    field) against a bare ``pandas.read_csv`` of the same file."""
    if side == "baseline":
        out = timed(lambda: pd.read_csv(oplab_csv), rounds=5, side=side, what="pandas.read_csv")
    else:
        out = timed(lambda: read_navigation(oplab_csv).table, rounds=5, side=side)
    assert len(out) == ROWS


@pytest.fixture(scope="module")
def walk():
    rng = np.random.default_rng(0)
    n, m = 100_000, 10_000
    t = np.arange(n) * 0.1
    nav = pd.DataFrame(
        {
            "timestamp": t,
            "x": np.cumsum(rng.normal(0, 0.05, n)),
            "y": np.cumsum(rng.normal(0, 0.05, n)),
            "z": -10 + rng.normal(0, 0.1, n),
            "roll": rng.normal(0, 0.02, n),
            "pitch": rng.normal(0, 0.02, n),
            "heading": np.mod(np.cumsum(rng.normal(0, 0.01, n)), 2 * np.pi),
            "altitude": 2 + rng.normal(0, 0.05, n),
        }
    )
    return nav, np.sort(rng.uniform(t[0], t[-1], m))


@pytest.mark.benchmark(group="pose_interpolation")
@pytest.mark.parametrize("side", ["baseline", "reefcensus"])
def test_pose_interpolation(timed, walk, side):
    """Poses of 10^4 images on a 10^5-sample walk: vectorised slerp against one scipy
    ``Slerp`` per image over its bracketing samples."""
    from scipy.spatial.transform import Slerp

    from reefcensus.frames import rotation_ned_from_body

    nav, times = walk
    t = nav["timestamp"].to_numpy()

    def per_image() -> None:
        rot = rotation_ned_from_body(nav["roll"], nav["pitch"], nav["heading"])
        for ti in times:
            i = min(int(np.searchsorted(t, ti, side="right")) - 1, len(t) - 2)
            Slerp(t[i : i + 2], rot[i : i + 2])([ti])

    if side == "baseline":
        timed(per_image, rounds=1, warmup=0, side=side, what="scipy Slerp per image")
    else:
        timed(lambda: interpolate_poses(nav, times), side=side)


MEMORY_CHILD = """
import json, sys, time
floor = peak_mb()
what, path = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
if what == "pyarrow":
    import pyarrow.csv
    rows = pyarrow.csv.read_csv(path).num_rows
else:
    from reefcensus.formats.navigation import read_navigation
    rows = len(read_navigation(path).table)
print(json.dumps({"rows": rows, "peak_rss_mb": peak_mb(), "import_rss_mb": floor,
                  "seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}))
"""


def test_navigation_peak_memory(benchmark, tmp_path):
    """Peak memory (each in a fresh process, its own ``VmHWM``) of reading a 50 Hz vehicle
    navigation of ``REEFCENSUS_BENCH_NAV_ROWS`` rows (default 10^6; issue 16 measured 10^7)
    against ``pyarrow.csv.read_csv`` of the same file.  Target (issue 16): under 500 MB."""
    n = int(os.environ.get("REEFCENSUS_BENCH_NAV_ROWS", 1_000_000))
    rng = np.random.default_rng(1)
    t = 1.7e9 + np.arange(n) * 0.02
    walk = np.cumsum(rng.normal(0, 0.01, (n, 2)), axis=0)
    path = tmp_path / "auv_ekf.csv"
    write_csv(
        path,
        {
            "timestamp": t.round(3),
            "northing [m]": walk[:, 0].round(4),
            "easting [m]": walk[:, 1].round(4),
            "depth [m]": (10 + rng.normal(0, 0.1, n)).round(3),
            "roll [deg]": rng.normal(0, 1, n).round(3),
            "pitch [deg]": rng.normal(0, 1, n).round(3),
            "heading [deg]": rng.uniform(0, 360, n).round(3),
            "altitude [m]": (2 + rng.normal(0, 0.05, n)).round(3),
            "latitude [deg]": np.full(n, -14.688),
            "longitude [deg]": np.full(n, 145.448),
        },
    )
    base = child_peak(MEMORY_CHILD, "pyarrow", str(path))
    ours = benchmark.pedantic(
        lambda: child_peak(MEMORY_CHILD, "read", str(path)), rounds=1, iterations=1
    )
    benchmark.extra_info.update(
        rows=n,
        file_mb=path.stat().st_size / 2**20,
        baseline="pyarrow.csv.read_csv, no validation",
        baseline_peak_rss_mb=base.get("peak_rss_mb"),
        peak_rss_mb=ours.get("peak_rss_mb"),
        peak_ratio=ours["peak_rss_mb"] / base["peak_rss_mb"],
        seconds=ours.get("seconds"),
        cpu_s=ours.get("cpu_s"),
        baseline_seconds=base.get("seconds"),
        load_average_1min=round(os.getloadavg()[0], 2),
        target_peak_rss_mb=500,
    )
    assert ours["rows"] == n
