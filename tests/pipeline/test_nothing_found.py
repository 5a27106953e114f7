"""Nothing found is a result (issue 28): a dive where the detector found nothing, a label
with no detection, and the tiny survey with default settings all give counts (0 with its
interval where nothing was found) and a report, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.run import run_pipeline


def _coco(world, tmp_path, keep_label: str | None) -> Path:
    """The tiny survey's true boxes, all of them removed or all but one label's."""
    src = Path(world["outputs"]["survey"]).parent / "truth" / "boxes_coco.json"
    coco = json.loads(src.read_text())
    ids = {c["id"] for c in coco["categories"] if c["name"] == keep_label}
    coco["annotations"] = [a for a in coco["annotations"] if a["category_id"] in ids]
    out = tmp_path / "detections.json"
    out.write_text(json.dumps(coco))
    return out


def _run(world, tmp_path, detections: Path, **sections) -> dict:
    cfg = PipelineConfig.model_validate(
        {"detections": {"path": str(detections)}, "quadrats": {"grid_m": 1.0}, **sections}
    )
    return run_pipeline(world["outputs"]["survey"], tmp_path / "run", cfg, show_progress=False)


METHODS = {"aggregate": {"methods": {"urchin": "stationary", "lobster": "bayes"}}}


def test_an_empty_coco_file_counts_zero_with_an_interval(world, tmp_path):
    record = _run(world, tmp_path, _coco(world, tmp_path, None), **METHODS)
    for label in ("urchin", "lobster"):
        s = record["summary"][label]
        assert s["abundance"] == 0 and s["abundance_low_95"] == 0
        assert s["abundance_high_95"] == pytest.approx(3.689, abs=1e-3)  # Poisson, 0 seen
        assert "nothing found" in s["note"]
    dens = pd.read_csv(tmp_path / "run" / "densities.csv")
    assert set(dens["label"]) == {"urchin", "lobster"} and (dens["count"] == 0).all()
    html = (tmp_path / "run" / "report.html").read_text()
    assert "nothing found" in html
    warnings = [n["note"] for n in record["notes"] if n["stage"] == "survey"]
    assert any("'lobster'" in w and "its count is 0" in w for w in warnings)


def test_an_empty_points_csv_and_no_labels_still_write_the_report(world, tmp_path):
    empty = tmp_path / "detections.csv"
    empty.write_text("image_id,u,v,label\n")
    record = _run(world, tmp_path, empty)
    assert record["summary"] == {}
    assert (tmp_path / "run" / "report.html").exists()
    assert list(pd.read_csv(tmp_path / "run" / "densities.csv").columns)[-1] == "label"


@pytest.mark.long  # a whole run with every method: make test-long
def test_a_label_with_no_detection_is_counted_as_zero_beside_the_others(world, tmp_path):
    record = _run(world, tmp_path, _coco(world, tmp_path, "urchin"), **METHODS)
    assert record["summary"]["lobster"]["abundance"] == 0
    assert record["summary"]["urchin"]["abundance"] > 0


@pytest.mark.long  # a whole run with the default settings: make test-long
def test_the_tiny_survey_with_default_settings_ends_with_a_report(world, tmp_path):
    src = Path(world["outputs"]["survey"]).parent / "truth" / "boxes_coco.json"
    cfg = PipelineConfig.model_validate({"detections": {"path": str(src)}})
    record = run_pipeline(world["outputs"]["survey"], tmp_path / "run", cfg, show_progress=False)
    assert (tmp_path / "run" / "report.html").exists()
    skipped = {n["stage"]: n["note"] for n in record["notes"] if "skipped" in n["note"]}
    assert "sdm" in skipped  # too small for its pseudo-absences: said, not a crash
