"""``reefcensus sdm`` fits what the pipeline's ``sdm`` stage fits (one code path,
:mod:`reefcensus.analyse.habitat_models`): presences weighted by the table's p_real, the
point-process model's coefficients with intervals, the settings named as in ``[sdm]``."""

import json

import numpy as np
import pandas as pd
from test_ppm import TRUE_B, false_individuals, world
from typer.testing import CliRunner

from reefcensus.cli import app

runner = CliRunner()
SETTINGS = {"label": "lobster", "min_distance_m": 0.3, "max_distance_m": 1.5, "draws": 20}


def _survey(folder):
    """A run folder (``complexity.tif``, ``individuals.parquet``) of real animals (p_real
    0.97) and false alarms in poor habitat (p_real 0.03), and the same individuals as CSV."""
    folder.mkdir()
    real = world(folder / "complexity.tif", seed=6)
    fake = false_individuals(folder / "complexity.tif", seed=6)
    xy = np.vstack([real, fake])
    p_real = np.r_[np.full(len(real), 0.97), np.full(len(fake), 0.03)]
    table = pd.DataFrame({"x": xy[:, 0], "y": xy[:, 1], "label": "lobster", "p_real": p_real})
    table.to_parquet(folder / "individuals.parquet")
    table.to_csv(folder / "individuals.csv", index=False)
    return table


def _command(folder, *extra):
    args = ["sdm", "--presences", str(folder / "individuals.csv")]
    args += ["--covariates", str(folder / "complexity.tif"), "--label", "lobster"]
    args += ["--min-distance-m", "0.3", "--max-distance-m", "1.5", "--draws", "20", *extra]
    return runner.invoke(app, args)


def test_the_command_weighs_by_p_real_as_the_stage_does(tmp_path):
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.pipeline.stage import Context
    from reefcensus.pipeline.stages import sdm

    folder = tmp_path / "run"
    table = _survey(folder)
    cfg = PipelineConfig.model_validate({"sdm": SETTINGS})
    ctx = Context(folder, None, tmp_path / "s.toml", cfg, tmp_path, {})  # type: ignore[arg-type]
    stage = sdm.run(ctx)
    r = _command(folder, "--json")
    assert r.exit_code == 0, r.output
    found = json.loads(r.stdout)
    assert found["weighted_by"] == stage["weighted_by"] == "p_real"
    assert np.isclose(found["expected_real"], table["p_real"].sum())
    assert found["ppm"]["coefficients"] == stage["ppm"]["coefficients"]
    assert found["auc_mean"] == stage["auc_mean"]
    (c,) = found["ppm"]["coefficients"]
    assert c["low"] < TRUE_B < c["high"] and c["per_sd_certain"] < TRUE_B - 0.4
    assert found["comparison"]["maxent_draws"] == 20
    text = _command(folder)
    assert text.exit_code == 0, text.output
    assert "presences weighted by p_real" in text.stdout
    assert f"rugosity: b {c['per_sd']:.2f} ({c['low']:.2f} to {c['high']:.2f})" in text.stdout


def test_no_weights_counts_every_individual_as_real(tmp_path):
    folder = tmp_path / "run"
    _survey(folder)
    weighted = json.loads(_command(folder, "--json").stdout)
    r = _command(folder, "--json", "--no-weights")
    assert r.exit_code == 0, r.output
    found = json.loads(r.stdout)
    assert found["weighted_by"].startswith("none (--no-weights")
    (c,) = found["ppm"]["coefficients"]
    (w,) = weighted["ppm"]["coefficients"]
    assert np.isclose(c["per_sd"], w["per_sd_certain"]) and c["per_sd"] < TRUE_B - 0.4
    assert found["expected_real"] == found["n_presence"]


def test_a_setting_out_of_range_names_its_flag(tmp_path):
    folder = tmp_path / "run"
    _survey(folder)
    r = _command(folder, "--draws", "-1")
    assert r.exit_code == 2
    assert "error: --draws: " in r.stderr and "greater than or equal to 0" in r.stderr
