import numpy as np
import pandas as pd
import pytest

from reefcensus.simulate.pointprocess import (
    PRESETS,
    random_walk,
    simulate_point_process,
    table51_detections,
)


def test_random_walk_variance_is_sigma2_t():
    rng = np.random.default_rng(0)
    times = np.array([0.0, 1.0, 3.0, 10.0])
    walk = random_walk(np.zeros((20000, 2)), times, 0.1, rng)
    for k, t in enumerate(times[1:], start=1):
        var = walk[k].var(axis=0)
        np.testing.assert_allclose(var, 0.1 * t, rtol=0.05)  # SE of a variance: ~1 % here


def test_borders_reflect_and_absorb():
    rng = np.random.default_rng(1)
    times = np.arange(50.0)
    walk = random_walk(np.full((500, 2), 0.5), times, 0.5, rng, region=(1.0, 1.0))
    assert np.nanmin(walk) >= 0 and np.nanmax(walk) <= 1
    gone = random_walk(
        np.full((500, 2), 0.5),
        times,
        0.5,
        np.random.default_rng(1),
        region=(1.0, 1.0),
        border="absorb",
    )
    dead = np.isnan(gone[:, :, 0])
    assert dead[-1].mean() > 0.9
    assert (np.diff(dead.astype(int), axis=0) >= 0).all()  # once absorbed, gone for good


def test_detections_lie_in_their_footprints():
    s = simulate_point_process("lobster", seed=3)
    m = s.detections.merge(s.footprints, on="image_id", suffixes=("", "_img"))
    inside = (
        (m.x >= m.xmin - 0.3)
        & (m.x <= m.xmax + 0.3)
        & (m.y >= m.ymin - 0.3)
        & (m.y <= m.ymax + 0.3)
    )  # localisation noise is 0.05 m
    assert inside.all()
    fp = m[m.is_false_positive]
    assert ((fp.x >= fp.xmin) & (fp.x <= fp.xmax)).all()
    assert (s.detections.timestamp.to_numpy() == m.timestamp_img.to_numpy()).all()


def test_observation_model_rates():
    s = simulate_point_process(
        "lobster", seed=4, p_detect=0.5, false_positives_per_image=0.2, localisation_noise_m=0.0
    )
    det = s.detections
    fp = det.is_false_positive
    assert fp.sum() / len(s.footprints) == pytest.approx(0.2, abs=0.05)
    # every true detection sits exactly on its individual's track at that time
    true = det[~fp].merge(s.tracks, on=["individual_id", "timestamp"], suffixes=("", "_t"))
    np.testing.assert_allclose(true[["x", "y"]], true[["x_t", "y_t"]].to_numpy())
    # detection probability: detections / (individual, image) pairs in view
    tr = s.tracks.merge(s.footprints, on="timestamp")
    fx, fy = PRESETS["lobster"].footprint_x_m / 2, PRESETS["lobster"].footprint_y_m / 2
    in_view = ((tr.x_x - tr.x_y).abs() <= fx) & ((tr.y_x - tr.y_y).abs() <= fy)
    assert len(true) / in_view.sum() == pytest.approx(0.5, abs=0.08)


def test_same_seed_same_survey():
    a = simulate_point_process("fig5.12", seed=7)
    b = simulate_point_process("fig5.12", seed=7)
    c = simulate_point_process("fig5.12", seed=8)
    pd.testing.assert_frame_equal(a.detections, b.detections)
    pd.testing.assert_frame_equal(a.tracks, b.tracks)
    assert not a.tracks.equals(c.tracks)


def test_presets_match_the_thesis():
    t = PRESETS["table5.1"]
    assert (t.region_x_m, t.region_y_m, t.n_individuals, t.sigma2_m2_per_s) == (5, 1, 3, 0.1)
    s = simulate_point_process("table5.1", seed=0)
    assert s.footprints.timestamp.diff().dropna().eq(1.0).all()
    assert s.footprints.x.diff().dropna().round(9).eq(0.6).all()
    lob = simulate_point_process("lobster", seed=0)
    assert lob.summary()["individuals"] == pytest.approx(27, abs=16)  # Poisson(0.03 * 900)
    fig = simulate_point_process("fig5.12", seed=0).footprints
    assert (fig.x.iloc[0], fig.y.iloc[0]) == (0.5, 0.5)  # starts bottom-left
    assert fig.y.iloc[-1] == fig.y.max()  # ends on the top line


def test_table51_exact():
    d = table51_detections()
    assert d.timestamp.tolist() == [0, 1, 2, 3, 5, 6]
    assert d[["x", "y"]].to_numpy().tolist()[0] == [0.800, 0.752]
    assert d[["x", "y"]].to_numpy().tolist()[5] == [3.843, 0.006]
    assert d.groupby("individual_id").detection_id.apply(list).tolist() == [[0, 1], [2, 3], [4, 5]]


def test_start_positions_from_a_density_raster():
    raster = np.zeros((4, 4))
    raster[0, 3] = 1.0  # only the top-right cell
    s = simulate_point_process(
        "fig5.12",
        seed=2,
        n_individuals=200,
        start_density=(raster, (0, 0, 4, 4)),
        sigma2_m2_per_s=0.0,
    )
    first = s.tracks[s.tracks.timestamp == 0]
    assert first.x.between(3, 4).all() and first.y.between(3, 4).all()
