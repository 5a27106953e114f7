"""The rendered survey world: physics, truth, determinism, and that the readers accept it."""

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rasterio

from reefcensus.formats import read_annotations
from reefcensus.localise import compare_conventions, localise
from reefcensus.simulate.world import PRESETS, make_terrain, place_fauna, rugosity, simulate_world
from reefcensus.survey import load_survey


def digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_same_seed_gives_byte_identical_files(world, tmp_path):
    first = Path(world["outputs"]["survey"]).parent
    again = simulate_world(tmp_path / "again", "tiny", seed=0, show_progress=False)
    assert digest(first) == digest(Path(again["outputs"]["survey"]).parent)
    other = simulate_world(tmp_path / "other", "tiny", seed=1, show_progress=False)
    assert (
        digest(first)["mosaic.tif"] != digest(Path(other["outputs"]["survey"]).parent)["mosaic.tif"]
    )


def test_reuse_keeps_a_finished_survey_and_only_that(world, tmp_path):
    import shutil

    from reefcensus.simulate.world import rendered_world

    first = Path(world["outputs"]["survey"]).parent
    copy = tmp_path / "copy"
    shutil.copytree(first, copy)  # copy2: the files' times kept
    times = {p: p.stat().st_mtime_ns for p in copy.rglob("*") if p.is_file()}
    kept = simulate_world(copy, "tiny", seed=0, show_progress=False, reuse=True)
    assert kept["reused"] is True
    assert {k: kept[k] for k in ("images", "urchins", "lobsters", "triangles")} == {
        k: world[k] for k in ("images", "urchins", "lobsters", "triangles")
    }
    assert kept["outputs"]["survey"] == str(copy / "survey.toml")
    assert {p: p.stat().st_mtime_ns for p in copy.rglob("*") if p.is_file()} == times
    cfg = PRESETS["tiny"]
    assert rendered_world(copy, "tiny", cfg, 0) is not None
    assert rendered_world(copy, "tiny", cfg, 1) is None  # another seed
    assert rendered_world(copy, "demo", cfg, 0) is None  # another preset
    assert rendered_world(copy, "tiny", replace(cfg, altitude_m=2.5), 0) is None  # settings
    (copy / "mosaic.tif").unlink()
    assert rendered_world(copy, "tiny", cfg, 0) is None  # a file missing
    (copy / "simulation.json").unlink()  # written last: an interrupted render has none
    assert rendered_world(first, "tiny", cfg, 0) is not None
    assert rendered_world(copy, "tiny", cfg, 0) is None


def truth(world):
    folder = Path(world["outputs"]["survey"]).parent
    coco = json.loads((folder / "truth" / "boxes_coco.json").read_text())
    return folder, coco, pd.read_csv(folder / "truth" / "tracks.csv")


def test_truth_boxes_hold_the_projected_individual_and_it_is_rendered_there(world):
    import cv2

    folder, coco, _ = truth(world)
    files = {im["id"]: im["file_name"] for im in coco["images"]}
    assert len(coco["annotations"]) > 10
    dark = 0
    urchins = [a for a in coco["annotations"] if a["category_id"] == 1]
    for a in coco["annotations"]:
        x, y, w, h = a["bbox"]
        u, v = a["centre_uv"]
        assert x - 1 <= u + 0.5 <= x + w + 1 and y - 1 <= v + 0.5 <= y + h + 1
    for a in urchins:
        img = cv2.imread(str(folder / files[a["image_id"]])).astype(float)
        u, v = (round(c) for c in a["centre_uv"])
        if 0 <= u < img.shape[1] and 0 <= v < img.shape[0]:
            dark += img[v, u].sum() < 0.8 * np.median(img.sum(axis=2))
    assert dark >= 0.9 * len(urchins)  # the urchin's dark body is where its box says


def test_mosaic_pixel_of_an_urchin_is_inside_the_urchin(world):
    folder, _, tracks = truth(world)
    urchins = tracks[tracks.label == "urchin"]
    ledges = pd.read_csv(folder / "truth" / "ledges.csv")
    open_sky = ~np.any(
        [
            (urchins.x.between(r.xmin, r.xmax) & urchins.y.between(r.ymin, r.ymax))
            for r in ledges.itertuples()
        ],
        axis=0,
    )
    with rasterio.open(folder / "mosaic.tif") as ds:
        values = np.array(list(ds.sample(zip(urchins.x, urchins.y, strict=True))))
    body = np.abs(values - [28, 18, 34]).max(axis=1) < 25
    assert body[open_sky].mean() > 0.9
    assert open_sky.sum() >= 5


def test_hidden_lobsters_are_not_in_the_frames(world):
    folder, coco, tracks = truth(world)
    ledges = pd.read_csv(folder / "truth" / "ledges.csv")
    lob = tracks[tracks.label == "lobster"]
    under = np.any(
        [
            (
                lob.x.between(r.xmin + 0.02, r.xmax - 0.02)
                & lob.y.between(r.ymin + 0.02, r.ymax - 0.02)
            )
            for r in ledges.itertuples()
        ],
        axis=0,
    )
    times = {im["id"]: im["file_name"] for im in coco["images"]}
    poses = pd.read_csv(folder / "truth" / "poses.csv").set_index("path")
    seen = {
        (a["individual_id"], poses.loc[times[a["image_id"]], "timestamp"])
        for a in coco["annotations"]
    }
    hidden = lob[under]
    assert len(hidden) > 0
    assert not any((r.individual_id, r.timestamp) in seen for r in hidden.itertuples())


def test_density_rises_with_rugosity():
    cfg = PRESETS["demo"]
    rng = np.random.default_rng(0)
    terrain = make_terrain(cfg, rng)
    urchins, _ = place_fauna(cfg, terrain, rng, np.array([0.0]))
    rug = rugosity(terrain.ground, cfg.dem_resolution_m)
    res = cfg.dem_resolution_m
    rows = ((cfg.size_m - urchins.y) / res).astype(int).clip(0, rug.shape[0] - 1)
    cols = (urchins.x / res).astype(int).clip(0, rug.shape[1] - 1)
    assert rug[rows, cols].mean() > rug.mean() + 0.5 * rug.std() / np.sqrt(len(urchins))


def test_kelp_mask_and_quadrat_counts(world):
    folder, _, tracks = truth(world)
    with (
        rasterio.open(folder / "truth" / "kelp_mask.tif") as k,
        rasterio.open(folder / "mosaic.tif") as m,
    ):
        assert (k.transform, k.crs, k.shape) == (m.transform, m.crs, m.shape)
        cover = k.read(1).mean()
    assert cover == pytest.approx(PRESETS["tiny"].kelp_cover, abs=0.12)
    q = pd.read_csv(folder / "truth" / "quadrat_counts.csv")
    assert q.urchins.sum() == (tracks.label == "urchin").sum()


def test_localising_the_truth_finds_the_individuals(world):
    folder, _coco, tracks = truth(world)
    survey = load_survey(folder / "survey.toml")
    det = read_annotations(folder / "truth" / "boxes_coco.json").table
    centre = np.array(det["centre_uv"].tolist())
    det["u"], det["v"] = centre[:, 0], centre[:, 1]
    loc = localise(det, survey)
    assert (loc.status == "hit").all()
    urch = tracks[tracks.label == "urchin"].set_index("individual_id")
    is_u = det.label == "urchin"
    err = np.hypot(
        loc.x[is_u].to_numpy() - urch.loc[det.individual_id[is_u], "x"].to_numpy(),
        loc.y[is_u].to_numpy() - urch.loc[det.individual_id[is_u], "y"].to_numpy(),
    )
    assert err.max() < 0.005  # navigation is written to 10 um, the mesh is the terrain


def test_navigation_conventions_are_recognised(world, tmp_path):
    """oplab holds vehicle angles (zyx-body); the ACFR file the camera's XYZ angles."""
    folder, _, _ = truth(world)
    det = read_annotations(folder / "truth" / "boxes_coco.json").table
    det = det[det.label == "urchin"].reset_index(drop=True)  # they stay put between frames
    centre = np.array(det["centre_uv"].tolist())
    det["u"], det["v"] = centre[:, 0], centre[:, 1]
    oplab = compare_conventions(det, load_survey(folder / "survey.toml"), group="individual_id")
    assert oplab.convention[0] == "zyx-body" and oplab.mean_spread_m[0] < 0.002
    acfr_toml = folder / "survey_acfr.toml"
    acfr_toml.write_text(
        (folder / "survey.toml")
        .read_text()
        .replace(
            'path = "navigation.csv"\nformat = "oplab"',
            'path = "stereo_pose_est.data"\nformat = "acfr"',
        )
    )
    acfr = compare_conventions(det, load_survey(acfr_toml), group="individual_id")
    assert acfr.convention[0] == "acfr-camera-xyz-extrinsic"
    assert acfr.mean_spread_m[0] < 0.002 < acfr.mean_spread_m[1]


def test_stereo_rig_survey(tmp_path):
    """A stereo rig: ACFR stereo.calib for both cameras, an image list; the right camera's
    truth localises onto the same urchins as the left's."""
    out = simulate_world(
        tmp_path / "stereo", "tiny", seed=3, stereo_baseline_m=0.1, show_progress=False
    )
    folder = Path(out["outputs"]["survey"]).parent
    survey = load_survey(folder / "survey.toml")
    assert set(survey.cameras) == {"down", "right"} and len(survey.images) == out["images"]
    np.testing.assert_allclose(survey.cameras["right"].t_body_from_camera, [0, 0.1, 0], atol=1e-12)
    det = read_annotations(folder / "truth" / "boxes_coco.json").table
    det = det[det.label == "urchin"].reset_index(drop=True)
    centre = np.array(det["centre_uv"].tolist())
    det["u"], det["v"] = centre[:, 0], centre[:, 1]
    assert det.image_id.str.endswith("_R").any() and (~det.image_id.str.endswith("_R")).any()
    loc = localise(det, survey)
    tracks = pd.read_csv(folder / "truth" / "tracks.csv").set_index("individual_id")
    err = np.hypot(
        loc.x - tracks.loc[det.individual_id, "x"].to_numpy(),
        loc.y - tracks.loc[det.individual_id, "y"].to_numpy(),
    )
    assert (loc.status == "hit").all() and err.max() < 0.005
