"""The detect commands end to end on the tiny simulated survey, with the bundled checkpoint."""

from __future__ import annotations

import json

import pandas as pd
import pytest

pytest.importorskip("torch")

from typer.testing import CliRunner

from reefcensus.cli import app
from reefcensus.detect.model import bundled_checkpoints, load_checkpoint

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_the_demo_checkpoint_ships_with_the_package():
    r = run("detect", "checkpoints", "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["demo"]["labels"] == ["lobster", "urchin"]
    assert "demo" in bundled_checkpoints()


def test_predict_mosaic_writes_a_geopackage_and_a_map(world, tmp_path):
    import geopandas as gpd

    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    out = tmp_path / "det.gpkg"
    r = run(
        "detect",
        "predict",
        "demo",
        "--mosaic",
        f"{folder}/mosaic.tif",
        "-o",
        out,
        "--plot",
        tmp_path / "map.png",
        "--score-threshold",
        "0.05",
        "--json",
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    layer = gpd.read_file(out, layer="detections")
    assert len(layer) == summary["detections"] > 0
    assert layer.crs.to_epsg() == 32755
    assert (tmp_path / "map.png").stat().st_size > 10_000


def test_predict_survey_images_then_evaluate(world, tmp_path):
    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    det = tmp_path / "det.csv"
    r = run(
        "detect",
        "predict",
        "demo",
        "--survey",
        world["outputs"]["survey"],
        "-o",
        det,
        "--score-threshold",
        "0.05",
    )
    assert r.exit_code == 0, r.output
    table = pd.read_csv(det)
    assert set(table["image_id"]) <= {f"img_{k:05d}" for k in range(18)}
    assert table["timestamp"].notna().all()  # taken from the survey's images
    r = run(
        "detect",
        "evaluate",
        det,
        "--truth",
        f"{folder}/truth/boxes_coco.json",
        "--roc-plot",
        tmp_path / "roc.png",
        "--pr-plot",
        tmp_path / "pr.png",
        "--json",
    )
    assert r.exit_code == 0, r.output
    ev = json.loads(r.stdout)
    assert 0 <= ev["map50"] <= 1 and 0 <= ev["auc"] <= 1
    assert ev["n_true"] + ev["n_false"] == len(table)
    assert (tmp_path / "roc.png").exists() and (tmp_path / "pr.png").exists()


def test_train_then_finetune_from_the_command_line(world, tmp_path):
    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    ck = tmp_path / "ck.pt"
    r = run(
        "detect",
        "train",
        "--images",
        f"{folder}/images",
        "--annotations",
        f"{folder}/truth/boxes_coco.json",
        "--backbone",
        "mobilenet_v2",
        "--epochs",
        "1",
        "--max-steps",
        "2",
        "--val-fraction",
        "0",
        "-o",
        ck,
        "--json",
    )
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["steps"] == 2 and s["labels"] == ["lobster", "urchin"]
    _, spec, meta = load_checkpoint(ck, device="cpu")
    assert meta["train_config"]["max_steps"] == 2 and spec.backbone == "mobilenet_v2"
    ck2 = tmp_path / "ck2.pt"
    r = run(
        "detect",
        "finetune",
        ck,
        "--mosaic",
        f"{folder}/mosaic.tif",
        "--mosaic-annotations",
        f"{folder}/truth/mosaic_points.csv",
        "--box-size-m",
        "0.2",
        "--max-steps",
        "1",
        "-o",
        ck2,
        "--json",
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["init"].startswith("checkpoint:")


def test_detect_errors_say_what_to_do(world, tmp_path):
    folder = world["outputs"]["survey"].rsplit("/", 1)[0]
    r = run(
        "detect",
        "train",
        "--mosaic",
        f"{folder}/mosaic.tif",
        "--mosaic-annotations",
        f"{folder}/truth/mosaic_points.csv",
        "-o",
        tmp_path / "x.pt",
    )
    assert r.exit_code == 2
    assert "points without a box size" in r.output and "--box-size" in r.output
    r = run("detect", "predict", "nosuch", "--images", f"{folder}/images", "-o", tmp_path / "d.csv")
    assert r.exit_code == 2 and "no such checkpoint" in r.output
    r = run("detect", "predict", "demo", "-o", tmp_path / "d.csv")
    assert r.exit_code == 2 and "exactly one of" in r.output


def test_temporal_filter_command(tmp_path):
    rows = [(f"im{k}", float(k), "lobster", 1.0, 2.0, "hit", "image") for k in range(4)]
    rows.append(("im2", 2.0, "lobster", 9.0, 9.0, "hit", "image"))
    df = pd.DataFrame(
        rows, columns=["image_id", "timestamp", "label", "x", "y", "status", "source"]
    )
    df.to_parquet(tmp_path / "loc.parquet")
    r = run("detect", "filter", tmp_path / "loc.parquet", "-o", tmp_path / "kept.csv", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert (s["in"], s["kept"], s["rejected"]) == (5, 4, 1)
    assert "confirmed in fewer" in pd.read_csv(tmp_path / "kept_rejected.csv")["reason"].iloc[0]


@pytest.mark.long  # detection on a dask cluster: make test-long
def test_dask_detection_equals_serial(world):
    pytest.importorskip("dask.distributed")
    from reefcensus.detect.predict import predict_images, predict_images_dask
    from reefcensus.survey import load_survey

    s = load_survey(world["outputs"]["survey"])
    images = s.images.iloc[:6]
    base = s.image_directory or s.config_path.parent
    serial = predict_images("demo", images, base=base, score_threshold=0.1, show_progress=False)
    parallel = predict_images_dask(
        "demo", images, base=base, workers=2, chunk_images=2, score_threshold=0.1
    )
    assert len(serial) > 0
    # the same rows; a worker runs torch on one thread, so float32 sums may round apart
    pd.testing.assert_frame_equal(serial, parallel, check_exact=False, rtol=1e-5, atol=1e-3)
