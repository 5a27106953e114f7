"""The whole pipeline.toml checked before stage 1 (issue 28): a misspelt label, sizes in cm,
σ² in cm²/s and a zero or negative size are one error at second zero, and nothing is
written."""

from __future__ import annotations

from pathlib import Path

import pytest

from reefcensus.errors import InputError
from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.run import run_pipeline


def _cfg(world, **sections) -> PipelineConfig:
    folder = Path(world["outputs"]["survey"]).parent
    base = {
        "detections": {"path": str(folder / "truth" / "boxes_coco.json")},
        "aggregate": {"methods": {"urchin": "stationary", "lobster": "bayes"}},
        "complexity": {"sizes_m": [0.3, 0.6]},
        "quadrats": {"grid_m": 1.0},
    }
    for k, v in sections.items():
        base[k] = {**base.get(k, {}), **v}
    return PipelineConfig.model_validate(base)


def _refused(world, tmp_path, cfg, match: str) -> None:
    out = tmp_path / "out"
    with pytest.raises(InputError, match=match):
        run_pipeline(world["outputs"]["survey"], out, cfg, show_progress=False)
    assert not out.exists()  # refused before anything was written


def test_a_misspelt_label_in_the_methods_is_refused(world, tmp_path):
    cfg = _cfg(world, aggregate={"methods": {"urchins": "stationary", "lobster": "bayes"}})
    _refused(world, tmp_path, cfg, r"aggregate\.methods\.urchins.*did you mean 'urchin'")


def test_a_label_a_detections_file_lacks_is_a_warning_and_a_near_miss_an_error(world):
    from reefcensus.pipeline.checks import check_labels

    cfg = _cfg(world, sdm={"label": "kelp"})
    (f,) = check_labels(cfg, {"urchin", "lobster"}, "detections file d.json")
    assert f.level == "warning" and "'kelp'" in f.message and "its count is 0" in f.message
    (f,) = check_labels(cfg, {"urchin", "lobster"}, "detector demo", detector=True)
    assert f.level == "error"
    (f,) = check_labels(_cfg(world, sdm={"label": "lobsters"}), {"urchin", "lobster"}, "file")
    assert f.level == "error" and "did you mean 'lobster'" in f.message


def test_complexity_sizes_in_cm(world, tmp_path):
    cfg = _cfg(world, complexity={"sizes_m": [30, 60]})
    _refused(world, tmp_path, cfg, r"complexity\.sizes_m \[30\.0, 60\.0\].*cm\?")


def test_a_grid_in_cm(world, tmp_path):
    _refused(world, tmp_path, _cfg(world, quadrats={"grid_m": 250}), r"grid_m = 250 m.*cm\?")


def test_sigma2_in_cm2_per_s(world, tmp_path):
    cfg = _cfg(world, aggregate={"sigma2_m2_per_s": 94.0})
    _refused(world, tmp_path, cfg, r"sigma2_m2_per_s = 94.*cm²/s")


@pytest.mark.parametrize(
    "section,value",
    [("quadrats", {"grid_m": 0}), ("quadrats", {"grid_m": -2.5}), ("complexity", {"sizes_m": [0]})],
)
def test_zero_and_negative_sizes_are_refused_when_the_config_is_read(world, section, value):
    with pytest.raises(ValueError, match="greater than 0"):
        _cfg(world, **{section: value})
