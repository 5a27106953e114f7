"""reefcensus: counts and maps of reef animals and habitat from image surveys.

The package is laid out as the data flow (see DESIGN.md):
``survey`` (read + validate) -> ``detect`` -> ``localise`` -> ``aggregate`` -> ``analyse``,
with ``segment``, ``simulate`` and ``report`` beside them. ``types`` holds the small data
classes shared by every stage, ``frames`` the coordinate-frame conventions.
"""

import os
from importlib.metadata import PackageNotFoundError, version

# OpenMP threads (torch's) sleep while they wait instead of spinning: with two processes on
# two cores, spinning tripled the detector's CPU time (benchmarks/bench_detect.py,
# test_omp_wait_policy).  Set before torch is imported; a policy the user has set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

try:
    __version__ = version("reefcensus")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
