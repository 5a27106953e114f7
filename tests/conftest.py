"""Shared fixtures: tiny files written per test, the real reference data, the demo survey."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

#: real files written by other software, shipped with the tests (sources: SOURCES.md there)
REAL = Path(__file__).resolve().parent / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL.exists():
        pytest.skip(f"real reference data not found at {REAL}")
    return REAL


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> dict:
    """A small rendered survey (the ``tiny`` preset), shared by the tests that only read it."""
    from reefcensus.simulate.world import simulate_world

    return simulate_world(tmp_path_factory.mktemp("world"), "tiny", seed=0, show_progress=False)


@pytest.fixture(scope="session")
def demo_survey(world) -> Path:
    return Path(world["outputs"]["survey"])


@pytest.fixture
def write(tmp_path):
    """``write(name, text)`` -> path of a new file in the test's folder."""

    def _write(name: str, text: str) -> Path:
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
        return p

    return _write


_FULL_DISK_SERVER = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
from reefcensus.cli import main
sys.argv = ["reefcensus", *sys.argv[2:]]
main()
"""


@pytest.fixture
def full_disk_annotate():
    """``start(source, out, limit_bytes)`` -> a ``reefcensus annotate`` process that cannot
    write a file over ``limit_bytes`` (RLIMIT_FSIZE: a real failing write, as on a full
    disk); its first stdout line is the URL.  Killed at the end of the test."""
    procs: list[subprocess.Popen] = []

    def start(source: Path, out: Path, limit_bytes: int) -> subprocess.Popen:
        cmd = [sys.executable, "-c", _FULL_DISK_SERVER, str(limit_bytes)]
        cmd += ["annotate", str(source), "-o", str(out)]
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONDONTWRITEBYTECODE": "1"}
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env))
        return procs[-1]

    yield start
    for proc in procs:
        proc.kill()
        proc.wait(10)
        if proc.stdout:
            proc.stdout.close()
