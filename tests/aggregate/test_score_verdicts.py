"""Issue 25, item 4: ``--scores-from-verdicts`` (pipeline: ``scores_from_verdicts = true``)
with fewer than 5 verified true or 5 verified false detections of a label: that label's
scores are not used (as without the option), a ``warning:`` says so on stderr and in the
pipeline's notes, and its record says what was dropped; the command and the pipeline do the
same thing, and 5 of each still fit the score model."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from reefcensus.aggregate.evidence import SCORE_MODEL_MIN_EACH, score_models_from_annotations
from reefcensus.cli import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def judged(path: Path, rows: list[tuple[str, int, str]]) -> Path:
    """An annotation file of ``annotate --mode verify`` with ``(label, detection_id,
    verdict)`` rows."""
    from reefcensus.annotate.store import AnnotationStore

    store = AnnotationStore(path, {"img1": (640, 480)}, sorted({r[0] for r in rows}))
    for k, (label, detection_id, verdict) in enumerate(rows):
        a = store.add(
            {"image_id": "img1", "label": label, "u": 5.0 + k, "v": 5.0,
             "detection_id": int(detection_id)}
        )  # fmt: skip
        store.update(a["id"], {"verdict": verdict})
    return path


@pytest.fixture(scope="module")
def lobsters(tmp_path_factory):
    """A simulated lobster survey (localised table with scores, footprints)."""
    from reefcensus.simulate.pointprocess import simulate_point_process

    d = tmp_path_factory.mktemp("lobsters")
    sim = simulate_point_process("lobster", seed=2)
    det = sim.detections.assign(label="lobster", status="hit")
    det.to_csv(d / "loc.csv", index=False)
    sim.footprints.to_csv(d / "foot.csv", index=False)
    return d, det


def _verdicts(det: pd.DataFrame, path: Path, n_true: int, n_false: int) -> Path:
    real = det[~det["is_false_positive"].astype(bool)]["detection_id"][:n_true]
    fake = det[det["is_false_positive"].astype(bool)]["detection_id"][:n_false]
    rows = [("lobster", i, "true") for i in real] + [("lobster", i, "false") for i in fake]
    return judged(path, rows)


@pytest.mark.parametrize("kind", ["false", "true"])
@pytest.mark.parametrize("n", [0, 1, 4, 5])
def test_fewer_than_five_of_a_kind_drop_the_score_model_and_say_why(lobsters, tmp_path, n, kind):
    _, det = lobsters
    n_true, n_false = (10, n) if kind == "false" else (n, 10)
    path = _verdicts(det, tmp_path / "v.json", n_true, n_false)
    models, dropped = score_models_from_annotations(det, path)
    if n >= SCORE_MODEL_MIN_EACH:
        assert set(models) == {"lobster"} and not dropped
        ev = models["lobster"].evidence
        assert (ev["verified_true"], ev["verified_false"]) == (n_true, n_false)
    else:
        assert not models
        assert dropped["lobster"]["verified_true"] == n_true
        assert dropped["lobster"]["verified_false"] == n_false
        assert f"got {n_true} and {n_false}" in dropped["lobster"]["dropped"]


def test_the_command_warns_and_counts_as_without_the_option(lobsters, tmp_path):
    """4 verified false: exit 0, one warning on stderr, the record says what was dropped,
    and the count is the one without ``--scores-from-verdicts`` (same seed); 5: the score
    model is fitted."""
    d, det = lobsters
    args = ["aggregate", d / "loc.csv", "--footprints", d / "foot.csv", "--sweeps", 150]
    plain = run(*args, "--json")
    assert plain.exit_code == 0, plain.output
    few = _verdicts(det, tmp_path / "few.json", 20, 4)
    r = run(*args, "--verdicts", few, "--scores-from-verdicts", "--json")
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    warning = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
    assert warning == [
        "warning: scores of 'lobster' not calibrated (--scores-from-verdicts): 20 verified "
        "true and 4 verified false with a score, 5 of each needed; its detections are weighed "
        "alike, their scores unused (as without the option)"
    ]
    got, want = json.loads(r.stdout), json.loads(plain.stdout)
    record = got["labels"]["lobster"]["score_model"]
    assert record["dropped"].endswith("(got 20 and 4)") and record["note"] == warning[0]
    assert got["abundance_mean"] == want["abundance_mean"]
    enough = _verdicts(det, tmp_path / "enough.json", 20, 5)
    r5 = run(*args, "--verdicts", enough, "--scores-from-verdicts", "--json")
    assert r5.exit_code == 0, r5.output
    fitted = json.loads(r5.stdout)["labels"]["lobster"]["score_model"]
    assert fitted["verified_false"] == 5 and "dropped" not in fitted
    assert "not calibrated" not in r5.stderr


def test_the_pipeline_does_the_same_and_notes_it(world, tmp_path):
    """The pipeline's aggregation with ``scores_from_verdicts = true`` and 1 verified false:
    the label's record and the stage's notes carry the command's warning, under the
    pipeline's name for the setting."""
    from reefcensus.localise.survey import localise
    from reefcensus.pipeline.config import AggregateSection
    from reefcensus.pipeline.stages.aggregate import aggregate_by_label
    from reefcensus.survey import load_survey, read_annotations

    survey = load_survey(world["outputs"]["survey"])
    truth = Path(world["outputs"]["survey"]).parent / "truth"
    raw = read_annotations(truth / "boxes_coco.json").table
    det = raw.loc[raw["label"] == "lobster", ["image_id", "timestamp", "u", "v", "label"]]
    det = det.assign(source="image", detection_id=np.arange(len(det)))
    loc = localise(det, survey)
    loc["score"] = np.random.default_rng(0).beta(5, 2, len(loc))
    ids = loc["detection_id"].to_numpy()
    rows = [("lobster", i, "true") for i in ids[:6]] + [("lobster", int(ids[6]), "false")]
    judged(tmp_path / "v.json", rows)
    out = tmp_path / "run"
    out.mkdir()
    ac = AggregateSection(scores_from_verdicts=True, verdicts=tmp_path / "v.json", sweeps=100)
    found = aggregate_by_label(loc, survey, ac, out, seed=0)
    record = found["by_label"]["lobster"]["score_model"]
    assert (record["verified_true"], record["verified_false"]) == (6, 1)
    want = (
        "warning: scores of 'lobster' not calibrated (aggregate.scores_from_verdicts): 6 "
        "verified true and 1 verified false with a score, 5 of each needed"
    )
    assert record["note"].startswith(want)
    assert any(want in note for note in found["notes"])
