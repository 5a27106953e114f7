"""reefcensus run: stages chained, rows accounted for, resume after kill -9, dask = serial."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from reefcensus.pipeline.run import PipelineConfig, run_pipeline


def config(world, **localise) -> PipelineConfig:
    folder = Path(world["outputs"]["survey"]).parent
    return PipelineConfig.model_validate(
        {
            "detections": {"path": str(folder / "truth" / "boxes_coco.json")},
            "localise": {"chunk_size": 5, **localise},
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "bayes"}},
            "quadrats": {"grid_m": 1.0},
            "complexity": {"sizes_m": [0.3, 0.6], "step_m": 0.05},
            "sdm": {"label": "urchin"},
        }
    )


@pytest.fixture(scope="module")
def serial_run(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    record = run_pipeline(world["outputs"]["survey"], out, config(world), show_progress=False)
    return out, record


def test_every_stage_accounts_for_its_rows(serial_run):
    out, record = serial_run
    for name, info in record["stages"].items():
        if "rows_in" in info:
            assert info["rows_in"] == info["rows_out"] + info["rejected"], name
    assert (out / "report.html").exists() and (out / "run.json").exists()
    run = json.loads((out / "run.json").read_text())
    assert run["versions"]["reefcensus"] and run["seed"] == 0
    html = (out / "report.html").read_text()
    for fig in (
        "fig_overview.png",
        "fig_individuals.png",
        "fig_hypotheses.png",
        "fig_complexity.png",
    ):
        assert fig in html and (out / fig).read_bytes()[:4] == b"\x89PNG"


def test_abundance_of_the_simulated_lobsters_is_within_its_interval(serial_run, world):
    from reefcensus.pipeline.report import _truth_counts

    _, record = serial_run
    truth = _truth_counts(Path(world["outputs"]["survey"]).parent)
    lob = record["summary"]["lobster"]
    assert lob["method"] == "bayes"
    assert lob["abundance_low_95"] <= truth["lobster"] <= lob["abundance_high_95"]
    assert 0.5 < lob["p_detect_mean"] < 1.0
    out = serial_run[0]
    foot = pd.read_parquet(out / "footprints.parquet")
    # the camera looks down: each footprint holds its vehicle's position
    from reefcensus.survey import load_survey

    images = load_survey(world["outputs"]["survey"]).images
    f = foot.merge(images[["image_id", "x", "y"]], on="image_id")
    assert len(f) == len(foot) > 0
    assert ((f.xmin < f.x) & (f.x < f.xmax) & (f.ymin < f.y) & (f.y < f.ymax)).all()
    post = pd.read_csv(out / "abundance_posterior.csv")
    assert abs(post.loc[post.label == "lobster", "probability"].sum() - 1) < 1e-9


def test_resume_after_kill_gives_identical_outputs(serial_run, world, tmp_path):
    ref, _ = serial_run
    cfg = tmp_path / "pipeline.toml"
    folder = Path(world["outputs"]["survey"]).parent
    cfg.write_text(f"""
[detections]
path = "{folder / "truth" / "boxes_coco.json"}"
[localise]
chunk_size = 5
[aggregate]
methods = {{ urchin = "stationary", lobster = "bayes" }}
[quadrats]
grid_m = 1.0
[complexity]
sizes_m = [0.3, 0.6]
step_m = 0.05
[sdm]
label = "urchin"
""")
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "reefcensus.cli",
        "run",
        world["outputs"]["survey"],
        "-o",
        str(out),
        "--config",
        str(cfg),
    ]
    env = {**os.environ, "REEFCENSUS_UNIT_DELAY_S": "0.3"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = out / ".state" / "localise"
    deadline = time.time() + 120
    while time.time() < deadline and not (
        parts.exists() and len(list(parts.glob("*.parquet"))) >= 2
    ):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(list(parts.glob("*.parquet")))
    assert done_before >= 2 and not (out / "localised.parquet").exists()  # killed mid-stage
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for name in ("localised.parquet", "individuals.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(out / name), pd.read_parquet(ref / name))
    record = json.loads((out / "run.json").read_text())
    assert record["stages"]["detections"]["resumed"] is True
    # same seed and inputs, killed and resumed: every output byte-identical to the
    # uninterrupted run's (issue 16, item 11: the SDM raster differed by 1.7e-3 and the
    # GeoPackages by their write time), run.json aside (it holds times)
    names = sorted(p.name for p in ref.iterdir() if p.is_file() and p.name != "run.json")
    assert names == sorted(p.name for p in out.iterdir() if p.is_file() and p.name != "run.json")
    assert [n for n in names if (ref / n).read_bytes() != (out / n).read_bytes()] == []


def test_dask_run_equals_serial(serial_run, world, tmp_path):
    ref, _ = serial_run
    run_pipeline(
        world["outputs"]["survey"], tmp_path, config(world, workers=2), show_progress=False
    )
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "localised.parquet"), pd.read_parquet(ref / "localised.parquet")
    )


def test_errors_name_the_stage(world, tmp_path):
    from reefcensus.errors import ReefcensusError

    with pytest.raises(ReefcensusError, match=r"stage detections: .*give \[detections\] path"):
        run_pipeline(world["outputs"]["survey"], tmp_path, PipelineConfig(), show_progress=False)


def detector_config(**detections) -> PipelineConfig:
    return PipelineConfig.model_validate(
        {
            "detections": {
                "checkpoint": "demo",
                "score_threshold": 0.3,
                "chunk_images": 5,
                "confirm_k": 1,
                **detections,
            },
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "exact"}},
            "quadrats": {"grid_m": 1.0},
            "complexity": {"sizes_m": [0.3, 0.6], "step_m": 0.05},
            "sdm": None,
            "segment": {"checkpoint": "demo-kelp", "tile_size": 64, "overlap_px": 16},
        }
    )


@pytest.fixture(scope="module")
def detector_run(world, tmp_path_factory):
    pytest.importorskip("torch")
    out = tmp_path_factory.mktemp("detector-run")
    record = run_pipeline(world["outputs"]["survey"], out, detector_config(), show_progress=False)
    return out, record


def test_detector_pipeline_accounts_for_every_detection(detector_run):
    out, record = detector_run
    st = record["stages"]
    for name in ("detections", "localise", "confirm", "aggregate"):
        info = st[name]
        assert info["rows_in"] == info["rows_out"] + info["rejected"], name
    det = pd.read_parquet(out / "detections.parquet")
    rej = pd.read_csv(out / "detections_rejected.csv")
    assert set(det.loc[det["source"] == "mosaic", "label"]) <= {"urchin"}
    assert set(det.loc[det["source"] == "image", "label"]) <= {"lobster"}
    assert len(rej) == 0 or rej["reason"].str.contains("not detected in the").all()
    assert (det["score"] >= 0.3).all()
    assert st["confirm"]["rows_in"] == st["localise"]["rows_in"]
    html = (out / "report.html").read_text()
    for fig in ("fig_detections.png", "fig_cover.png", "fig_pr.png", "fig_iou_cover.png"):
        assert fig in html and (out / fig).exists()
    run = json.loads((out / "run.json").read_text())
    assert 0 <= run["validation"]["map50"] <= 1
    assert 0 <= run["validation_segment"]["iou"] <= 1
    assert run["versions"]["torch"] != "not installed"
    assert not (out / ".state" / "segment" / "scratch").exists()  # scratch removed on success


def test_detector_units_resume(detector_run, world, tmp_path):
    import shutil

    out, _ = detector_run
    shutil.copytree(out, tmp_path / "again")
    (tmp_path / "again" / ".state" / "detections.json").unlink()
    parts = sorted((tmp_path / "again" / ".state" / "detections").glob("img-*.parquet"))
    assert len(parts) >= 3
    parts[-1].unlink()  # an interrupted run: the last unit was not written
    again = run_pipeline(
        world["outputs"]["survey"], tmp_path / "again", detector_config(), show_progress=False
    )
    assert again["stages"]["detections"]["resumed"] is False
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "again" / "detections.parquet"),
        pd.read_parquet(out / "detections.parquet"),
    )


def test_a_rerun_resumes_every_stage_and_keeps_the_validation(detector_run, world, tmp_path):
    """What `reefcensus demo` prints a second time (the detector against the truth) comes
    from the resumed report stage's record."""
    import shutil

    out, record = detector_run
    shutil.copytree(out, tmp_path / "again")
    again = run_pipeline(
        world["outputs"]["survey"], tmp_path / "again", detector_config(), show_progress=False
    )
    assert all(st["resumed"] for st in again["stages"].values())
    assert again["validation"] == record["validation"]
    assert again["validation_segment"] == record["validation_segment"]
    assert again["summary"] == record["summary"]


def test_detections_path_and_checkpoint_are_exclusive(world, tmp_path):
    from reefcensus.errors import ReefcensusError

    cfg = detector_config(path="x.json")
    with pytest.raises(ReefcensusError, match="both a detections path and a detector"):
        run_pipeline(world["outputs"]["survey"], tmp_path, cfg, show_progress=False)
    cfg = detector_config(image_labels=["octopus"])
    with pytest.raises(ReefcensusError, match="no labels \\['octopus'\\]"):
        run_pipeline(world["outputs"]["survey"], tmp_path / "b", cfg, show_progress=False)


def test_detector_on_dask_equals_serial(detector_run, world, tmp_path):
    pytest.importorskip("dask.distributed")
    out, _ = detector_run
    run_pipeline(
        world["outputs"]["survey"],
        tmp_path,
        detector_config(workers=2, chunk_images=6),
        show_progress=False,
    )
    # the same rows; a worker runs torch on one thread, so float32 sums may round apart
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "detections.parquet"),
        pd.read_parquet(out / "detections.parquet"),
        check_exact=False,
        rtol=1e-5,
        atol=1e-3,
    )


# ---------------------------------------------------------------- resume after a change (issue 16)


def test_a_changed_chunk_size_after_a_kill_never_mixes_units(serial_run, world, tmp_path):
    """Killed after three localise units of 5 detections, resumed with chunk_size 2: each
    detection once, rows balanced, the same outputs as an uninterrupted run."""
    import shutil

    from reefcensus.pipeline.stages import STAGES

    ref, _ = serial_run
    out = tmp_path / "run"
    shutil.copytree(ref, out)
    # what kill -9 after the third unit leaves: the detections stage done, three parts
    later = [s for s in STAGES if s.name != "detections"]
    for s in later:
        (out / ".state" / f"{s.name}.json").unlink(missing_ok=True)
        for name in s.outputs:
            (out / name).unlink(missing_ok=True)
    for part in sorted((out / ".state" / "localise").glob("part-*.parquet"))[3:]:
        part.unlink()
    (out / "run.json").unlink()
    record = run_pipeline(
        world["outputs"]["survey"], out, config(world, chunk_size=2), show_progress=False
    )
    loc = pd.read_parquet(out / "localised.parquet")
    assert not loc["detection_id"].duplicated().any()
    for name in ("localised.parquet", "individuals.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(out / name), pd.read_parquet(ref / name))
    for name, info in record["stages"].items():
        if "rows_in" in info:
            assert info["rows_in"] == info["rows_out"] + info["rejected"], name
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["localise"]["chunk_size"] == 2
    assert run["stages"]["detections"]["resumed"] is True
    assert run["stages"]["localise"]["resumed"] is False
    assert run["stages"]["localise"]["units"] == len(list((out / ".state/localise").glob("p*")))


def test_a_shortened_detections_file_is_not_resumed(world, tmp_path):
    """The same detections path with fewer detections: every stage that depends on it is
    recomputed (the complexity rasters, which do not, are resumed)."""
    folder = Path(world["outputs"]["survey"]).parent
    coco = json.loads((folder / "truth" / "boxes_coco.json").read_text())
    path = tmp_path / "detections.json"
    path.write_text(json.dumps(coco))
    cfg = PipelineConfig.model_validate(
        {
            "detections": {"path": str(path)},
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "stationary"}},
            "complexity": {"sizes_m": [0.3], "step_m": 0.1},
            "sdm": None,
        }
    )
    out = tmp_path / "run"
    first = run_pipeline(world["outputs"]["survey"], out, cfg, show_progress=False)
    n = first["stages"]["detections"]["rows_out"]
    coco["annotations"] = coco["annotations"][: n // 2]
    path.write_text(json.dumps(coco))
    again = run_pipeline(world["outputs"]["survey"], out, cfg, show_progress=False)
    st = again["stages"]
    assert st["detections"]["recomputed"] == "input files changed"
    assert st["detections"]["rows_in"] == n // 2
    for name in ("localise", "aggregate", "quadrats", "report"):
        assert st[name]["resumed"] is False and "upstream" in st[name]["recomputed"], name
    assert st["complexity"]["resumed"] is True
    assert len(pd.read_parquet(out / "localised.parquet")) == n // 2
    assert st["aggregate"]["rows_in"] == n // 2


def test_fallbacks_and_skips_are_said_and_recorded(world, tmp_path, capsys):
    """A survey without a mesh is localised on a flat seafloor: one line on stderr and a
    note in run.json (the report lists them), as for every stage skipped."""
    folder = Path(world["outputs"]["survey"]).parent
    text = (folder / "survey.toml").read_text()
    no_mesh = folder / "survey-no-mesh.toml"  # beside the original: its paths still resolve
    no_mesh.write_text("\n".join(ln for ln in text.splitlines() if not ln.startswith("mesh ")))
    cfg = PipelineConfig.model_validate(
        {
            "detections": {"path": str(folder / "truth" / "boxes_coco.json")},
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "stationary"}},
            "complexity": {"sizes_m": [0.3], "step_m": 0.1},
            "sdm": None,
        }
    )
    record = run_pipeline(no_mesh, tmp_path / "run", cfg, show_progress=True)
    err = capsys.readouterr().err
    notes = {(n["stage"], n["note"].split(":")[0]) for n in record["notes"]}
    assert ("localise", "the survey has no mesh") in notes
    assert "[localise] note: the survey has no mesh" in err
    skipped = [n for n in record["notes"] if n["note"].startswith("skipped")]
    assert {n["stage"] for n in skipped} >= {"segment"}  # no [segment] checkpoint
    assert "[segment] skipped: no [segment] checkpoint" in err
    assert "done in 0.0 s" not in err.split("[segment]")[1].splitlines()[0]
    saved = json.loads((tmp_path / "run" / "run.json").read_text())
    assert saved["notes"] == record["notes"]
