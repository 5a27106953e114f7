"""Shared fixtures: tiny files written per test, the real reference data, the demo survey."""

from __future__ import annotations

from pathlib import Path

import pytest

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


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
