"""The label check before stage 1 is cheap (issue 28, review): a rerun reads the labels the
detections stage found in ``.state/labels.json`` while the input's content is the one they
were found in (a detector's labels come from its checkpoint's spec, no model built: the
detector cases of ``test_pipeline_checks.py``)."""

from __future__ import annotations

import json
from pathlib import Path

from reefcensus.pipeline.checks import LABELS_CACHE, detection_labels
from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.run import run_pipeline
from reefcensus.pipeline.stages.detections import STAGE as DETECTIONS


def _cfg(path: Path) -> PipelineConfig:
    return PipelineConfig.model_validate(
        {
            "detections": {"path": str(path)},
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "bayes"}},
            "quadrats": {"grid_m": None},
            "complexity": {"sizes_m": [0.3]},
            "sdm": None,
        }
    )


def test_a_rerun_reads_the_labels_found_while_the_file_is_unchanged(world, tmp_path):
    coco = json.loads(
        (Path(world["outputs"]["survey"]).parent / "truth" / "boxes_coco.json").read_text()
    )
    path = tmp_path / "detections.json"
    path.write_text(json.dumps(coco))
    cfg, out = _cfg(path), tmp_path / "run"
    run_pipeline(world["outputs"]["survey"], out, cfg, show_progress=False, stages=[DETECTIONS])
    state = out / ".state"
    cache = json.loads((state / LABELS_CACHE).read_text())
    assert set(cache["labels"]) == {c["name"] for c in coco["categories"]} == {"urchin", "lobster"}
    # what the check reads on a rerun is the remembered set (here marked to tell it apart)
    (state / LABELS_CACHE).write_text(json.dumps({**cache, "labels": ["remembered"]}))
    assert detection_labels(cfg, tmp_path, state=state)[0] == {"remembered"}
    # the file changed (its categories renamed): read again, the remembered set ignored
    for c in coco["categories"]:
        c["name"] = c["name"].upper()
    path.write_text(json.dumps(coco))
    assert detection_labels(cfg, tmp_path, state=state)[0] == {"URCHIN", "LOBSTER"}
