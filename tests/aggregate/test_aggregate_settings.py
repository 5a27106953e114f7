"""One settings model per aggregation method, read by the CLI and the pipeline alike (issue
30), and the inputs checked, never clipped (issue 25, items 5 and 6)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from conftest import one_error_line  # shared by the CLI tests
from reefcensus.aggregate.settings import SETTINGS, BayesSettings, readers
from reefcensus.cli import app
from reefcensus.errors import InputError
from reefcensus.pipeline.config import AggregateSection, PipelineConfig


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def lobsters(tmp_path_factory):
    from reefcensus.simulate.pointprocess import simulate_point_process

    d = tmp_path_factory.mktemp("lobsters")
    sim = simulate_point_process("lobster", seed=2)
    sim.detections.assign(status="hit").to_csv(d / "loc.csv", index=False)
    sim.footprints.to_csv(d / "foot.csv", index=False)
    return {"dir": d, "sim": sim}


def test_the_settings_module_imports_pydantic_alone():
    code = (
        "import sys; import reefcensus.aggregate.settings; "
        "print(sorted(m for m in ('numpy', 'pandas', 'numba', 'scipy') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_method_has_a_settings_model_and_the_registry_runs_it():
    from reefcensus.aggregate.aggregate import AGGREGATORS, get_aggregator, list_aggregators

    assert list_aggregators() == sorted(SETTINGS)
    for name, entry in AGGREGATORS.items():
        assert entry.settings is SETTINGS[name] and entry.settings.method == name
    with pytest.raises(InputError, match="unknown aggregation method"):
        get_aggregator("kmeans")
    # every field is documented
    for model in SETTINGS.values():
        for name, info in model.model_fields.items():
            assert info.description, f"{model.__name__}.{name}"


@pytest.mark.parametrize(
    ("args", "flag", "expected"),
    [
        (["--density-per-m2", "0"], "--density-per-m2", "greater than 0"),
        (["--density-per-m2", "-0.03"], "--density-per-m2", "greater than 0"),
        (["--sigma2-m2-per-s", "-1"], "--sigma2-m2-per-s", "greater than 0"),
        (["--sweeps", "0"], "--sweeps", "greater than or equal to 10"),
        (["--p-detect", "1.5"], "--p-detect", "less than or equal to 0.99"),
        (["--p-detect", "0"], "--p-detect", "greater than or equal to 0.02"),
        (["--false-alarms-per-image", "-1"], "--false-alarms-per-image", "greater than or equal"),
        (["--localisation-sd-m", "-0.1"], "--localisation-sd-m", "greater than or equal to 0"),
        (["--gate-max-distance-m", "-2"], "--gate-max-distance-m", "greater than 0"),
        (["--p-detect-prior", "1,-1"], "--p-detect-prior", "greater than 0"),
        (["--stationary-weight", "0.5"], "--stationary-weight", "from-stationary"),
        # options that do nothing for the method chosen
        (["--eps-m", "1"], "--eps-m", "not of --method bayes"),
        (["--keep-noise"], "--keep-noise", "not of --method bayes"),
        (["--k", "3"], "--k", "not of --method bayes"),
        (["--n-scan", "2"], "--n-scan", "not of --method bayes"),
        (["--method", "mht", "--p-detect", "0.8"], "--p-detect", "not of --method mht"),
        (["--method", "dbscan", "--p-detect", "0.8"], "--p-detect", "not of --method dbscan"),
        (["--method", "dbscan", "--eps-m", "0"], "--eps-m", "greater than 0"),
        (["--method", "exact", "--false-alarms-per-image", "0.1"], "--p-detect", "only with"),
        (["--method", "dbscan", "--footprints", "foot.csv"], "--footprints", "dbscan"),
    ],
)
def test_bad_settings_are_one_error_line_naming_the_flag(lobsters, args, flag, expected):
    d = lobsters["dir"]
    args = [str(d / a) if a == "foot.csv" else a for a in args]
    line = one_error_line(run("aggregate", d / "loc.csv", "--footprints", d / "foot.csv", *args))
    assert flag in line and expected in line


def test_bayes_without_footprints_is_refused_with_what_to_do(lobsters):
    d = lobsters["dir"]
    line = one_error_line(run("aggregate", d / "loc.csv"), "--footprints", "--method exact")
    assert "--survey" in line


def _table(tmp_path, det: pd.DataFrame, foot: pd.DataFrame) -> list:
    det.to_csv(tmp_path / "loc.csv", index=False)
    foot.to_csv(tmp_path / "foot.csv", index=False)
    return ["aggregate", tmp_path / "loc.csv", "--footprints", tmp_path / "foot.csv"]


def test_inconsistent_inputs_are_refused_not_counted(lobsters, tmp_path):
    det = pd.read_csv(lobsters["dir"] / "loc.csv")
    foot = pd.read_csv(lobsters["dir"] / "foot.csv")
    # footprints of another place: no detection inside the image taken at its time
    moved = foot.assign(**{c: foot[c] + 500.0 for c in ("xmin", "xmax", "x")})
    one_error_line(run(*_table(tmp_path, det, moved)), "foot.csv", "footprint of the image")
    # ... or of another time
    later = foot.assign(timestamp=foot["timestamp"] + 1e5)
    one_error_line(run(*_table(tmp_path, det, later)), "outside the footprints' time span")
    # millisecond timestamps in both files (UNIX epoch ms)
    t0 = 1.7e9
    ms_det = det.assign(timestamp=(det["timestamp"] + t0) * 1000)
    ms_foot = foot.assign(timestamp=(foot["timestamp"] + t0) * 1000)
    one_error_line(run(*_table(tmp_path, ms_det, ms_foot)), "milliseconds", "divide by 1000")
    # ... and simulated times in ms: an image every 1000 s
    one_error_line(
        run(*_table(tmp_path, det, foot.assign(timestamp=foot["timestamp"] * 1000))),
        "foot.csv",
        "median time between images is 1000 s",
    )
    # duplicated rows: the same detection_id, or identical but for it
    twice = pd.concat([det, det], ignore_index=True)
    one_error_line(run(*_table(tmp_path, twice, foot)), "loc.csv", "detection_id")
    renumbered = twice.assign(detection_id=np.arange(len(twice)))
    one_error_line(run(*_table(tmp_path, renumbered, foot)), "loc.csv", "copies")
    one_error_line(run(*_table(tmp_path, det, pd.concat([foot, foot]))), "foot.csv", "repeat")


def test_the_footprint_area_comes_from_the_footprints(lobsters):
    """bayes takes V from the footprints: --footprint-area-m2 is refused, and the model's V
    is the footprints' median area."""
    from reefcensus.aggregate.priors import footprint_area_m2, walk_model

    d = lobsters["dir"]
    one_error_line(
        run("aggregate", d / "loc.csv", "--footprints", d / "foot.csv", "--footprint-area-m2", 1),
        "--footprint-area-m2",
        "not of --method bayes",
    )
    foot = lobsters["sim"].footprints
    area = float(np.median((foot.xmax - foot.xmin) * (foot.ymax - foot.ymin)))
    assert footprint_area_m2(foot) == pytest.approx(area)
    assert walk_model(BayesSettings(), foot).footprint_area_m2 == pytest.approx(area)
    half = foot.assign(xmax=foot.xmin + (foot.xmax - foot.xmin) / 2)
    assert walk_model(BayesSettings(), half).footprint_area_m2 == pytest.approx(area / 2)


def test_the_pipeline_section_is_made_of_the_method_settings():
    ac = AggregateSection(methods={"urchin": "stationary"}, sigma2_m2_per_s=0.02)
    # each method's own defaults where not given; a shared setting given once
    assert ac.settings_for("bayes").gate_d2 == 13.8 and ac.settings_for("exact").gate_d2 == 9.21
    assert ac.settings_for("bayes").sigma2_m2_per_s == 0.02
    assert ac.settings_for("stationary").stationary_radius_m == 0.15
    # the names are the same everywhere: every section field is a method's setting
    fields = set(AggregateSection.model_fields) - {"default", "methods"}
    assert fields == {f for m in SETTINGS.values() for f in m.model_fields}
    assert all(readers(f) for f in fields)
    # a dumped section (every field set, most to defaults) reads back as itself
    cfg = PipelineConfig(aggregate=ac)
    again = PipelineConfig.model_validate(cfg.model_dump(mode="json"))
    assert again.model_dump(mode="json") == cfg.model_dump(mode="json")


@pytest.mark.parametrize(
    ("section", "field"),
    [
        ({"density_per_m2": 0}, "density_per_m2"),
        ({"sigma2_m2_per_s": -1}, "sigma2_m2_per_s"),
        ({"p_detect": 1.5}, "p_detect"),
        ({"p_detect": 0}, "p_detect"),
        ({"false_alarms_per_image": -1}, "false_alarms_per_image"),
        ({"localisation_sd_m": -1}, "localisation_sd_m"),
        ({"sweeps": 0}, "sweeps"),
        ({"default": "kmeans"}, "default"),
        ({"methods": {"lobster": "kmeans"}}, "methods"),
        # settings no method in use reads
        ({"eps_m": 0.5}, "eps_m"),
        ({"footprint_area_m2": 1.0}, "footprint_area_m2"),
        ({"k": 3, "methods": {"urchin": "stationary"}}, "k"),
        ({"default": "exact", "false_alarms_per_image": 0.1}, "false_alarms_per_image"),
        ({"stationary_weight": 0.5}, "stationary_weight"),
    ],
)
def test_bad_pipeline_settings_name_the_key(tmp_path, section, field):
    import tomli_w

    from reefcensus.pipeline.config import load_pipeline_config

    path = tmp_path / "pipeline.toml"
    path.write_text(tomli_w.dumps({"aggregate": section}))
    with pytest.raises(InputError) as err:
        load_pipeline_config(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_the_pipeline_stage_refuses_duplicated_detections(lobsters, tmp_path):
    """The stage checks its table as the command does, before anything is counted."""
    from reefcensus.pipeline.stages.aggregate import aggregate_by_label

    det = pd.read_csv(lobsters["dir"] / "loc.csv").assign(label="lobster")
    twice = pd.concat([det, det], ignore_index=True)
    with pytest.raises(InputError, match="detection_id"):
        aggregate_by_label(twice, None, AggregateSection(), tmp_path)
    renumbered = twice.assign(detection_id=np.arange(len(twice)))
    with pytest.raises(InputError, match="copies"):
        aggregate_by_label(renumbered, None, AggregateSection(), tmp_path)


def test_the_readme_names_every_setting():
    from pathlib import Path

    from reefcensus.cli.aggregate import _flag

    readme = (Path(__file__).parents[2] / "README.md").read_text(encoding="utf-8")
    for field in {f for m in SETTINGS.values() for f in m.model_fields}:
        assert f"`{_flag(field)}" in readme or f"{_flag(field)}`" in readme, field
