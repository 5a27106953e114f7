"""The individuals' sizes in the catalogue (schema version 2, issue 31), on both back ends:
stored as the run's individuals.parquet has them, an old catalogue (version 1, no size
columns) upgraded in place when it is opened, a newer one refused saying what to do."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sqlalchemy as sa
from test_catalogue import _empty_catalogue
from typer.testing import CliRunner

from conftest import TAXA
from reefcensus.aggregate.sizes import INDIVIDUAL_SIZE_COLUMNS
from reefcensus.catalogue import Catalogue, CatalogueError
from reefcensus.catalogue.schema import SCHEMA_VERSION
from reefcensus.cli import app


@pytest.fixture(scope="module")
def sized_run(tmp_path_factory) -> Path:
    """One tiny simulated survey through the pipeline (its urchins sized from their boxes
    in the mosaic)."""
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.pipeline.run import run_pipeline
    from reefcensus.simulate.world import simulate_world

    root = tmp_path_factory.mktemp("sized-run")
    world = simulate_world(root / "world", "tiny", seed=5, show_progress=False)
    toml = Path(world["outputs"]["survey"])
    cfg = PipelineConfig.model_validate(
        {
            "detections": {"path": str(toml.parent / "truth" / "boxes_coco.json")},
            "aggregate": {"default": "stationary"},
            "quadrats": {"grid_m": 1.0},
            "complexity": {"sizes_m": [0.5], "step_m": 0.1},
            "sdm": None,
            "export": {"taxa": TAXA},
        }
    )
    run_pipeline(toml, root / "run", cfg, show_progress=False)
    return root / "run"


@pytest.fixture(params=["geopackage", "postgis"])
def url(request, tmp_path):
    with _empty_catalogue(request.param, tmp_path, request) as u:
        yield u


def _as_version_1(url: str) -> None:
    """The catalogue as schema version 1 wrote it: no size columns, ``schema_version`` 1."""
    with Catalogue.open(url, create=False) as cat, cat.backend.transaction() as conn:
        for column in INDIVIDUAL_SIZE_COLUMNS:
            conn.execute(sa.text(f'ALTER TABLE individuals DROP COLUMN "{column}"'))
        info = cat.backend.tables["info"]
        conn.execute(sa.update(info).where(info.c.key == "schema_version").values(value="1"))


def _version(cat: Catalogue) -> str:
    info = cat.backend.tables["info"]
    with cat.backend.engine.connect() as conn:
        return conn.execute(
            sa.select(info.c.value).where(info.c.key == "schema_version")
        ).scalar_one()


def _sizes(cat: Catalogue) -> pd.DataFrame:
    ind = pd.DataFrame(cat.table("individuals").drop(columns="geometry"))
    return ind.set_index("individual_id")[INDIVIDUAL_SIZE_COLUMNS].sort_index()


def test_sizes_are_stored_as_the_run_has_them_and_an_old_catalogue_is_upgraded(sized_run, url):
    truth = pd.read_parquet(sized_run / "individuals.parquet").set_index("individual_id")
    truth = truth[INDIVIDUAL_SIZE_COLUMNS].sort_index()
    assert np.isfinite(truth["size_m"]).sum() >= 5  # the urchins have sizes
    with Catalogue.open(url) as cat:
        cat.add(sized_run, site="Reef", year=2024)
        stored = _sizes(cat)
    pd.testing.assert_frame_equal(stored, truth, check_dtype=False)
    _as_version_1(url)
    result = CliRunner().invoke(app, ["catalogue", "list", "-c", url])
    assert result.exit_code == 0, result.output
    assert "upgraded: schema 1 -> 2: individuals' sizes" in result.stderr
    assert "Reef  2024" in result.stdout  # the survey is still there
    with Catalogue.open(url) as cat:
        assert cat.upgraded == [] and _version(cat) == SCHEMA_VERSION == "2"
        old = _sizes(cat)
        assert len(old) == len(truth) and old["size_m"].isna().all()  # added before: none
        cat.remove(1)
        cat.add(sized_run, site="Reef", year=2024)  # added again: its sizes
        pd.testing.assert_frame_equal(_sizes(cat), truth, check_dtype=False)


def test_a_catalogue_of_a_newer_schema_is_refused_saying_to_upgrade_reefcensus(url):
    with Catalogue.open(url) as cat, cat.backend.transaction() as conn:
        info = cat.backend.tables["info"]
        conn.execute(sa.update(info).where(info.c.key == "schema_version").values(value="3"))
    with pytest.raises(CatalogueError, match=r"schema version '3'.*upgrade reefcensus"):
        Catalogue.open(url)
