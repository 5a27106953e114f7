"""reefcensus benchmarks: each writes one JSON file with its figures, a baseline measured in
the same run, and their ratio.  Run with ``make bench``."""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd


def best_of(fn: Callable[[], object], repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_pose_interpolation() -> dict:
    """Vectorised slerp interpolation of 10^4 image poses vs a per-image loop."""
    from scipy.spatial.transform import Slerp

    from reefcensus.frames import rotation_ned_from_body
    from reefcensus.survey.navigation import interpolate_poses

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
    times = np.sort(rng.uniform(t[0], t[-1], m))

    def baseline() -> None:  # one slerp per image over its bracketing samples
        rot = rotation_ned_from_body(nav["roll"], nav["pitch"], nav["heading"])
        for ti in times[:1000]:
            i = min(int(np.searchsorted(t, ti, side="right")) - 1, n - 2)
            Slerp(t[i : i + 2], rot[i : i + 2])([ti])

    base = best_of(baseline) * (m / 1000)
    ours = best_of(lambda: interpolate_poses(nav, times))
    return {
        "name": "pose_interpolation",
        "navigation_samples": n,
        "images": m,
        "seconds": ours,
        "baseline": "per-image scipy Slerp loop (scaled from 1000 images)",
        "baseline_seconds": base,
        "speedup": base / ours,
    }


def bench_navigation_read() -> dict:
    """Reading and validating a 10^5-row oplab CSV vs a bare pandas.read_csv of it."""
    from reefcensus.survey.navigation import read_navigation

    n = 100_000
    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "nav.csv"
        df = pd.DataFrame(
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
        )
        df.to_csv(p, index=False)
        base = best_of(lambda: pd.read_csv(p))
        ours = best_of(lambda: read_navigation(p))
    return {
        "name": "navigation_read",
        "rows": n,
        "seconds": ours,
        "baseline": "pandas.read_csv without validation",
        "baseline_seconds": base,
        "overhead_ratio": ours / base,
    }


BENCHMARKS = [bench_pose_interpolation, bench_navigation_read]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("bench-results"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for bench in BENCHMARKS:
        result = bench()
        result["machine"] = {"python": platform.python_version(), "cpu": platform.processor()}
        (args.out / f"{result['name']}.json").write_text(json.dumps(result, indent=2))
        print(json.dumps(result))


if __name__ == "__main__":
    main()
