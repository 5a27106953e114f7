"""Sizes from boxes (issue 31): hand-computed geometry (a box of known pixels at a known
range and focal length), the ellipse identity behind the size, the order-statistic interval,
the error paths, and the rendered simulator's truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rasterio
from rasterio.transform import Affine, from_origin
from scipy.stats import binom

from reefcensus.aggregate.sizes import individual_sizes, median_interval
from reefcensus.errors import InputError
from reefcensus.localise import localise_images, make_raycaster, project
from reefcensus.localise.attitude import camera_poses
from reefcensus.localise.sizes import (
    ground_sample_distance,
    image_extents,
    mosaic_extents,
    pinhole_extent_m,
    size_from_extents,
)
from reefcensus.survey.survey import IMAGE_COLUMNS
from reefcensus.types import Camera

F = 500.0
K = [[F, 0.0, 319.5], [0.0, F, 239.5], [0.0, 0.0, 1.0]]
STRONG = [-0.35, 0.15, 0.001, -0.0015, -0.03]


def camera(dist=(0, 0, 0, 0, 0)) -> Camera:
    return Camera(camera_id="c", width=640, height=480, K=K, distortion=dist)


def flat(z=0.0, half=50.0):
    import trimesh

    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


def images(z=2.0, pitch=0.0):
    row = ("i0", "i0.png", 0.0, "c", 0.0, 0.0, z, 0.0, pitch, 0.0, z)
    return pd.DataFrame([dict(zip(IMAGE_COLUMNS, row, strict=True))], columns=IMAGE_COLUMNS)


def boxes(b) -> pd.DataFrame:
    b = np.atleast_2d(np.asarray(b, dtype=float))
    return pd.DataFrame(
        {
            "detection_id": np.arange(len(b)),
            "image_id": "i0",
            "source": "image",
            "label": "urchin",
            "xmin": b[:, 0],
            "ymin": b[:, 1],
            "xmax": b[:, 2],
            "ymax": b[:, 3],
            "u": (b[:, 0] + b[:, 2]) / 2,
            "v": (b[:, 1] + b[:, 3]) / 2,
        }
    )


# --------------------------------------------------------------------------- raw images
def test_a_box_at_a_known_range_with_a_known_focal_length_has_the_pinhole_size():
    # nadir camera 2 m over a flat seabed: a 100 x 50 px box at the principal point is
    # 100 * 2 / 500 = 0.4 m by 50 * 2 / 500 = 0.2 m
    det = boxes([269.5, 214.5, 369.5, 264.5])
    ims, cams = images(z=2.0), {"c": camera()}
    loc = localise_images(det, ims, cams, raycaster=make_raycaster(flat()))
    assert loc["range_m"][0] == pytest.approx(2.0)
    ext = image_extents(det, loc["z"], ims, cams)
    np.testing.assert_allclose(ext[0], [0.4, 0.2], rtol=1e-9)
    np.testing.assert_allclose(pinhole_extent_m([100, 50], loc["range_m"][0], F), [0.4, 0.2])


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), STRONG])
def test_an_off_axis_disc_is_measured_on_the_seabed_through_the_distortion(dist):
    """A disc of 0.3 m on the seabed, 0.9 m off the axis of a camera 2 m up: its box (the
    distorted image of its outline) measures 0.3 m; the pinhole rule with the slant range
    measures it long."""
    cam = camera(dist)
    ims = images(z=2.0)
    R, c = camera_poses(ims, {"c": cam}, "zyx-body")
    ring = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    centre = np.array([0.9, 0.5])
    outline = np.column_stack(
        [centre + 0.15 * np.column_stack([np.cos(ring), np.sin(ring)]), np.zeros(720)]
    )
    uv, _, inside = project(cam, R[0], c[0], outline)
    assert inside.all()
    det = boxes([*uv.min(axis=0), *uv.max(axis=0)])
    loc = localise_images(det, ims, {"c": cam}, raycaster=make_raycaster(flat()))
    w, h = image_extents(det, loc["z"], ims, {"c": cam})[0]
    tol = 1e-3 if dist == (0, 0, 0, 0, 0) else 0.02  # strong barrel: 1.1 % long
    assert float(size_from_extents(w, h)) == pytest.approx(0.3, rel=tol)
    box_px = np.hypot(*(uv.max(axis=0) - uv.min(axis=0))) / np.sqrt(2)
    pinhole = pinhole_extent_m(box_px, loc["range_m"][0], F)
    if dist == (0, 0, 0, 0, 0):
        assert pinhole > 0.3 * 1.05  # the slant range over-sizes by 1 / cos(off-axis angle)


def test_no_range_or_no_box_gives_no_size_and_a_bad_focal_length_is_an_error():
    ims, cams = images(z=2.0), {"c": camera()}
    det = boxes([[269.5, 214.5, 369.5, 264.5], [0.0, 0.0, 10.0, 10.0]])
    ext = image_extents(det, [0.0, np.nan], ims, cams)  # the second ray missed: no hit z
    assert np.isfinite(ext[0]).all() and np.isnan(ext[1]).all()
    no_box = det.drop(columns=["xmin", "ymin", "xmax", "ymax"])
    assert np.isnan(image_extents(no_box, [0.0, 0.0], ims, cams)).all()
    assert np.isnan(pinhole_extent_m(10, np.nan, F))
    with pytest.raises(InputError, match="focal"):
        pinhole_extent_m(10, 2.0, 0.0)


# --------------------------------------------------------------------------- size from a box
@pytest.mark.parametrize("heading_deg", [0, 17, 45, 90, 133])
def test_the_box_of_an_ellipse_gives_its_length_whatever_its_heading(heading_deg):
    a, b = 0.15, 0.05  # a lobster 0.3 m long, a third as wide
    t = np.deg2rad(heading_deg)
    w = 2 * np.sqrt((a * np.cos(t)) ** 2 + (b * np.sin(t)) ** 2)
    h = 2 * np.sqrt((a * np.sin(t)) ** 2 + (b * np.cos(t)) ** 2)
    assert float(size_from_extents(w, h, b / a)) == pytest.approx(0.3, rel=1e-12)
    # an aspect of 0.25 or 0.4 instead of the true 1/3 moves it by less than 5 %
    for wrong in (0.25, 0.4):
        assert abs(float(size_from_extents(w, h, wrong)) / 0.3 - 1) < 0.05
    with pytest.raises(InputError, match="aspect"):
        size_from_extents(w, h, 0.0)


# --------------------------------------------------------------------------- mosaic
def test_mosaic_boxes_times_the_ground_sample_distance():
    det = pd.DataFrame({"xmin": [10.0], "ymin": [4.0], "xmax": [30.0], "ymax": [14.0]})
    np.testing.assert_allclose(mosaic_extents(det, from_origin(0, 0, 0.01, 0.02))[0], [0.2, 0.2])
    turned = Affine.rotation(30) * Affine.scale(0.005, -0.005)  # a rotated transform
    assert ground_sample_distance(turned) == pytest.approx((0.005, 0.005))
    with pytest.raises(InputError, match="ground sample distance"):
        ground_sample_distance(Affine.identity(), "m.tif")


def test_a_mosaic_without_georeferencing_is_one_clear_error(tmp_path, world):
    from reefcensus.localise.sizes import add_sizes
    from reefcensus.survey import load_survey

    survey = load_survey(world["outputs"]["survey"])
    bare = tmp_path / "bare.tif"
    with rasterio.open(bare, "w", driver="GTiff", width=8, height=8, count=1, dtype="uint8") as ds:
        ds.write(np.ones((1, 8, 8), dtype="uint8"))
    survey.mosaic_path = bare
    det = boxes([1.0, 1.0, 3.0, 3.0]).assign(source="mosaic", image_id="mosaic")
    loc = det[["detection_id", "source", "label"]].assign(status="hit", z=0.0)
    with pytest.raises(InputError) as exc:
        add_sizes(loc, det, survey)
    assert "bare.tif" in str(exc.value)


# --------------------------------------------------------------------------- individuals
def test_the_median_interval_is_the_order_statistics_binomial_coverage():
    x = np.arange(10, 0, -1) / 10  # 1.0 .. 0.1, unsorted on purpose
    med, lo, hi, cov = median_interval(x)
    # j = 2: 1 - 2 P(B(10, .5) <= 1) = 1 - 22/1024 >= 95 %; j = 3 covers 89 %
    assert (med, lo, hi) == pytest.approx((0.55, 0.2, 0.9))
    assert cov == pytest.approx(1 - 22 / 1024)
    _, lo3, hi3, cov3 = median_interval([0.3, 0.1, 0.2])
    assert (lo3, hi3, cov3) == pytest.approx((0.1, 0.3, 0.75))  # the range, 1 - 2^(1-3)
    one = median_interval([0.25, np.nan])
    assert one[0] == 0.25 and np.isnan(one[1:]).all()
    assert np.isnan(median_interval([])).all()
    # 40 values: the largest j with 1 - 2 P(B(40, .5) < j) >= 95 % (the 14th from each end)
    j = max(k for k in range(1, 21) if 1 - 2 * binom.cdf(k - 1, 40, 0.5) >= 0.95)
    _, lo40, hi40, _ = median_interval(np.arange(40.0))
    assert (lo40, hi40) == (j - 1, 40 - j) and j == 14


def test_individual_sizes_take_the_median_of_their_detections():
    loc = pd.DataFrame({"detection_id": [0, 1, 2, 3, 4], "size_m": [0.2, 0.22, np.nan, 0.3, 0.24]})
    ind = pd.DataFrame({"individual_id": [0, 1, 2], "detection_ids": [[0, 1, 4], [3], [2]]})
    out = individual_sizes(ind, loc)
    assert out["n_sized"].tolist() == [3, 1, 0]
    assert out["size_m"][0] == pytest.approx(0.22) and out["size_m"][1] == 0.3
    assert out["size_lo_m"][0] == 0.2 and out["size_hi_m"][0] == 0.24
    assert np.isnan(out["size_lo_m"][1]) and np.isnan(out["size_m"][2])


# --------------------------------------------------------------------------- simulator truth
def test_truth_boxes_of_the_rendered_survey_give_the_true_sizes(world):
    """The perfect detector: the truth's own boxes, localised on the rendered survey's mesh
    and mosaic, give each animal's true size (lobsters: body length, within 10 % per
    individual; urchins in the mosaic within 5 %)."""
    from reefcensus.formats import read_annotations
    from reefcensus.localise.survey import localise
    from reefcensus.simulate.sizes import size_errors
    from reefcensus.survey import load_survey

    root = Path(world["outputs"]["survey"]).parent
    survey = load_survey(root / "survey.toml")
    det = read_annotations(root / "truth" / "boxes_coco.json", "auto").table
    det["detection_id"] = np.arange(len(det))
    pts = pd.read_csv(root / "truth" / "mosaic_points.csv")
    half = pts["size_px"] / 2
    mos = pd.DataFrame(
        {
            "detection_id": len(det) + np.arange(len(pts)),
            "source": "mosaic",
            "image_id": "mosaic",
            "label": pts["label"],
            "xmin": pts["u"] - half,
            "ymin": pts["v"] - half,
            "xmax": pts["u"] + half,
            "ymax": pts["v"] + half,
            "u": pts["u"],
            "v": pts["v"],
        }
    )
    both = pd.concat([det, mos], ignore_index=True)
    errors = size_errors(localise(both, survey), both, root / "truth")
    per = errors.groupby(["source", "label", "individual_id"])[["size_m", "true_size_m"]].median()
    rel = (per["size_m"] / per["true_size_m"] - 1).abs().groupby(level=[0, 1]).median()
    assert rel[("image", "lobster")] <= 0.10
    assert rel[("mosaic", "urchin")] <= 0.05
    assert rel[("image", "urchin")] <= 0.05
    n = errors.groupby(["source", "label"]).size()
    assert n[("image", "lobster")] >= 5 and n[("mosaic", "urchin")] >= 5


def test_the_aggregate_command_gives_each_individual_the_median_of_its_sizes(tmp_path):
    import geopandas as gpd
    from typer.testing import CliRunner

    from reefcensus.cli import app
    from reefcensus.simulate.pointprocess import simulate_point_process

    det = simulate_point_process("lobster", seed=2).detections
    rng = np.random.default_rng(5)
    det = det.assign(status="hit", size_m=0.3 * (1 + 0.05 * rng.standard_normal(len(det))))
    det.to_csv(tmp_path / "loc.csv", index=False)
    args = ["aggregate", str(tmp_path / "loc.csv"), "--method", "exact", "--crs", "EPSG:32755"]
    r = CliRunner().invoke(app, [*args, "-o", str(tmp_path / "ind.gpkg")])
    assert r.exit_code == 0, r.output
    ind = gpd.read_file(tmp_path / "ind.gpkg", layer="individuals")
    size = det.set_index("detection_id")["size_m"]
    for row in ind.itertuples(index=False):
        ids = json.loads(row.detection_ids)
        assert row.n_sized == len(ids)
        assert row.size_m == pytest.approx(float(np.median(size.loc[ids])))
