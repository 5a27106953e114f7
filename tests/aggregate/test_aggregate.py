import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reefcensus.aggregate import RandomWalkModel, UniformSpeedModel, aggregate
from reefcensus.aggregate.exact import chains, k_best, map_successors
from reefcensus.aggregate.links import gated_links
from reefcensus.aggregate.mht import TooManyHypotheses, track_group
from reefcensus.aggregate.motion import sigma_from_speed_quantile
from reefcensus.simulate.pointprocess import simulate_point_process, table51_detections

T51 = RandomWalkModel(sigma2_m2_per_s=0.1, footprint_area_m2=1.0, density_per_m2=0.6)


def test_sigma_from_speed_quantile():
    s = sigma_from_speed_quantile(0.19, 0.95)
    assert s == pytest.approx(0.097, abs=5e-4)
    assert s**2 == pytest.approx(0.0094, abs=5e-5)


def test_link_score_by_hand():
    # D0 -> D1 of Table 5.1: dt 1 s, displacement (0.157, 0.071), sigma^2 0.1, V 1
    ds, ok = T51.link(1.0, 0.157, 0.071)
    d2 = (0.157**2 + 0.071**2) / 0.1
    assert ok and ds == pytest.approx(np.log(1 / (2 * np.pi)) - 0.5 * np.log(0.01) - d2 / 2)
    assert T51.new_track_score == pytest.approx(np.log(0.6))
    _, ok = T51.link(1.0, 2.5, 0.0)  # beyond the 2 m gate
    assert not ok
    _, ok = UniformSpeedModel(max_speed_m_per_s=0.2).link([1.0, 1.0], [0.15, 0.3], [0.0, 0.0])
    assert ok.tolist() == [True, False]


def test_table51_mht_reproduces_the_thesis():
    d = table51_detections()
    r = aggregate(d, "mht", model=T51, n_scan=None)
    assert r.meta["tracks_built"] == 13 and len(r.hypotheses) == 19
    best = json.loads(r.hypotheses["tracks"].iloc[0])
    assert sorted(best) == [[0, 1], [2, 3], [4, 5]]
    assert r.abundance == 3
    assert r.hypotheses["score"].is_monotonic_decreasing
    # tracks of at most two detections: the 16 hypotheses the thesis reports
    r16 = aggregate(d, "mht", model=T51, n_scan=None, max_track_length=2)
    assert len(r16.hypotheses) == 16 and r16.abundance == 3


def test_table51_exact_and_k_best_agree_with_mht():
    d = table51_detections()
    mht = aggregate(d, "mht", model=T51, n_scan=None)
    exact = aggregate(d, "exact", model=T51, k=19)
    np.testing.assert_allclose(exact.hypotheses["score"], mht.hypotheses["score"])
    assert exact.hypotheses["abundance"].tolist() == mht.hypotheses["abundance"].tolist()
    pd.testing.assert_frame_equal(
        exact.individuals[["x", "y", "n_detections"]], mht.individuals[["x", "y", "n_detections"]]
    )


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 7), st.integers(0, 10_000))
def test_murty_k_best_equals_mis_enumeration(n, seed):
    rng = np.random.default_rng(seed)
    det = pd.DataFrame(
        {
            "detection_id": np.arange(n),
            "timestamp": np.sort(rng.choice(8, n)),
            "x": rng.uniform(0, 1.5, n),
            "y": rng.uniform(0, 1.5, n),
        }
    )
    model = RandomWalkModel(sigma2_m2_per_s=0.2, footprint_area_m2=1.0, density_per_m2=0.5)
    links = gated_links(det, model)
    tracks, scored = track_group(
        det.timestamp.to_numpy(float),
        links.src,
        links.dst,
        links.ds,
        model.new_track_score,
        n_scan=None,
    )
    best_k = k_best(n, links.src, links.dst, links.w, len(scored) + 5)
    murty = sorted((n * model.new_track_score + s for s, _ in best_k), reverse=True)
    mis = [s for s, _ in scored]
    assert len(murty) == len(mis)  # every partition exactly once
    np.testing.assert_allclose(murty, mis, atol=1e-9)
    succ = map_successors(n, links.src, links.dst, links.w)
    assert sorted(map(sorted, chains(succ))) == sorted(
        sorted(list(tracks[i].detections)) for i in scored[0][1]
    ) or np.isclose(scored[0][0], scored[1][0])  # ties may pick either


def test_groups_are_solved_apart():
    d = table51_detections()
    far = d.assign(detection_id=d.detection_id + 10, x=d.x + 100.0)
    r = aggregate(pd.concat([d, far], ignore_index=True), "exact", model=T51, k=3)
    assert r.abundance == 6
    assert r.hypotheses.groupby("group").size().tolist() == [3, 3]


def test_rejected_rows_keep_their_reason():
    d = table51_detections()
    d["status"] = ["hit", "miss", "hit", "hit", "no_pose", "hit"]
    d.loc[2, "x"] = np.nan
    r = aggregate(d, "exact", model=T51)
    assert dict(zip(r.rejected.detection_id, r.rejected.reason, strict=True)) == {
        1: "status miss",
        2: "no position",
        4: "status no_pose",
    }
    assert sorted(r.assignments.detection_id) == [0, 3, 5]


def test_dbscan_and_stationary():
    pts = pd.DataFrame(
        {
            "detection_id": range(7),
            "label": "urchin",
            "x": [0, 0.05, 0.02, 5, 5.04, 9, 20],
            "y": [0, 0.02, 0.04, 5, 5, 9, 20],
        }
    )
    r = aggregate(pts, "dbscan", eps_m=0.1, min_samples=2)
    assert r.abundance == 4 and r.meta["keep_noise"] is True
    assert sorted(r.individuals.n_detections) == [1, 1, 2, 3]
    dropped = aggregate(pts, "dbscan", eps_m=0.1, min_samples=2, keep_noise=False)
    assert dropped.abundance == 2 and len(dropped.rejected) == 2
    assert set(dropped.rejected.reason) == {"dbscan noise (keep_noise=False)"}
    st_ = aggregate(pts, "stationary", radius_m=0.1)
    assert st_.abundance == 4 and (st_.individuals.method == "stationary").all()
    assert aggregate(pts, "unique").abundance == 7


def test_caps_give_a_clear_error():
    s = simulate_point_process("fig5.12", seed=1, n_individuals=12, p_detect=1.0)
    loose = RandomWalkModel(
        sigma2_m2_per_s=0.5,
        footprint_area_m2=1.0,
        density_per_m2=0.5,
        gate_d2=100,
        gate_max_distance_m=5,
    )
    # the tracker itself stops with a clear error ...
    from reefcensus.aggregate.links import gated_links

    det = s.detections.sort_values("timestamp").reset_index(drop=True)
    lk = gated_links(det, loose)
    with pytest.raises(TooManyHypotheses, match=r"group .* max_tracks=50.*method='exact'"):
        track_group(
            det["timestamp"].to_numpy(), lk.src, lk.dst, lk.ds, lk.new_track_score, max_tracks=50
        )
    # ... and the mht method solves such a group by the exact MAP instead, and says so
    r = aggregate(s.detections, "mht", model=loose, max_tracks=50)
    assert r.meta["fallbacks"] and "max_tracks=50" in r.meta["fallbacks"][0]["reason"]
    exact = aggregate(s.detections, "exact", model=loose, k=1, posterior=False)
    assert r.abundance == exact.abundance


def test_lobster_survey_exact_and_mht_finish_and_count_sensibly():
    s = simulate_point_process("lobster", seed=5)
    model = RandomWalkModel()  # the lobster defaults: sigma^2 0.0094, V 1.6 x 1.3, 0.03 m^-2
    exact = aggregate(s.detections, "exact", model=model)
    seen = s.detections.loc[~s.detections.is_false_positive, "individual_id"].nunique()
    assert len(s.detections) > 100
    assert exact.abundance < len(s.detections)  # repeat detections are merged
    assert seen * 0.7 <= exact.abundance <= seen * 2.5 + 5
    mht = aggregate(s.detections, "mht", model=model, n_scan=5)  # no manual split needed
    assert mht.abundance == pytest.approx(exact.abundance, rel=0.2)


def test_posterior_exact_enumeration_and_mcmc_agree():
    from reefcensus.aggregate.posterior import convolve, group_abundance_pmf, summarise

    d = table51_detections()
    links = gated_links(d, T51)
    lo, pmf, how = group_abundance_pmf(6, links.src, links.dst, links.w)
    assert how == "exact" and lo == 3 and pmf.sum() == pytest.approx(1.0)
    # by hand: P(h) ∝ exp(sum of link weights) over the 19 hypotheses
    scored = track_group(
        d.timestamp.to_numpy(float),
        links.src,
        links.dst,
        links.ds,
        T51.new_track_score,
        n_scan=None,
    )[1]
    by_hand = np.zeros(4)
    for s, tr in scored:
        by_hand[len(tr) - 3] += np.exp(s)
    np.testing.assert_allclose(pmf, by_hand / by_hand.sum())
    lo2, pmf2, how2 = group_abundance_pmf(
        6,
        links.src,
        links.dst,
        links.w,
        walk_max_links=0,
        enumerate_max=0,
        sweeps=20000,
        rng=np.random.default_rng(1),
    )
    assert how2 == "mcmc" and lo2 == 3
    lo4, pmf4, how4 = group_abundance_pmf(6, links.src, links.dst, links.w, walk_max_links=0)
    assert how4 == "exact" and lo4 == 3  # Murty's enumeration gives the same distribution
    np.testing.assert_allclose(pmf4, pmf)
    np.testing.assert_allclose(pmf2[:3], pmf[:3], atol=0.02)
    lo3, total = convolve([(lo, pmf), (lo, pmf)])
    assert lo3 == 6 and summarise(lo3, total)["abundance_mean"] == pytest.approx(
        2 * float((np.arange(3, 3 + len(pmf)) * pmf).sum())
    )


def test_exact_reports_the_posterior():
    r = aggregate(table51_detections(), "exact", model=T51)
    assert r.meta["abundance_low_95"] <= r.abundance <= r.meta["abundance_high_95"]
    assert r.abundance_pmf.probability.sum() == pytest.approx(1.0)


def test_false_alarm_option_is_chosen_jointly():
    from reefcensus.aggregate.exact import map_with_false_alarms

    # three detections: 0 -> 1 is a strong link; 2 is alone
    src, dst, link = np.array([0]), np.array([1]), np.array([4.0])
    birth = np.array([-1.0, -1.0, -1.0])
    end = np.array([-0.5, -0.5, -0.5])
    succ, alarm, total = map_with_false_alarms(3, src, dst, link, birth, end)
    assert succ.tolist() == [1, -1, -1] and alarm.tolist() == [False, False, True]
    assert total == pytest.approx(-1.0 + 4.0 - 0.5)  # birth(0) + link + end(1); 2 is an FA
    # a weak link is not worth two real detections: both become false alarms
    succ, alarm, total = map_with_false_alarms(3, src, dst, np.array([1.0]), birth, end)
    assert alarm.tolist() == [True, True, True] and total == 0.0
    # a lone detection with a positive singleton score stays an individual
    succ, alarm, _ = map_with_false_alarms(
        1, src[:0], dst[:0], link[:0], np.array([2.0]), np.array([-0.5])
    )
    assert not alarm[0]


def test_observation_model_stops_the_over_count():
    from reefcensus.aggregate.observation import ObservationModel

    errors_thesis, errors_obs = [], []
    for seed in range(3):
        s = simulate_point_process("lobster", seed=seed)
        d = s.detections
        seen = d.loc[~d.is_false_positive, "individual_id"].nunique()
        obs = ObservationModel(p_detect=0.8, false_alarms_per_image=0.02, footprints=s.footprints)
        r = aggregate(d, "exact", observation=obs)
        fa = set(r.rejected.detection_id)
        fp = set(d.detection_id[d.is_false_positive])
        assert len(fa & fp) >= 0.85 * len(fp)  # the false positives are found
        assert sorted(set(r.assignments.detection_id) | fa) == sorted(d.detection_id)
        errors_obs.append(r.abundance - seen)
        errors_thesis.append(aggregate(d, "exact").abundance - seen)
    assert np.abs(errors_obs).max() <= 0.25 * 25
    assert np.mean(errors_thesis) > 20  # the thesis score counts every false positive


def test_observation_model_without_footprints_keeps_the_thesis_links():
    from reefcensus.aggregate.observation import ObservationModel

    d = table51_detections()
    obs = ObservationModel(p_detect=1.0, false_alarms_per_image=1e-9)  # ~no false alarms
    r = aggregate(d, "exact", model=T51, observation=obs)
    assert sorted(r.individuals.detection_ids.tolist()) == [[0, 1], [2, 3], [4, 5]]
    assert len(r.rejected) == 0


def test_track_score_gate_drops_weak_tracks():
    d = table51_detections()
    full = aggregate(d, "mht", model=T51, n_scan=None)
    gated = aggregate(d, "mht", model=T51, n_scan=None, track_score_gate=0.3)
    # S - S_new = sum dS: 0.32, 0.44, 0.44 for the true pairs; the others are negative
    assert gated.meta["tracks_built"] == 6 + 3
    assert gated.abundance == full.abundance == 3


def test_birth_density_raster_changes_new_track_scores(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    from reefcensus.aggregate.links import gated_links as links_of
    from reefcensus.aggregate.observation import ObservationModel, association_weights

    p = tmp_path / "rho.tif"
    data = np.full((1, 10, 10), 0.03, dtype="float32")
    data[0, :, 5:] = 0.3  # ten times denser east of x = 5
    with rasterio.open(
        p,
        "w",
        driver="GTiff",
        width=10,
        height=10,
        count=1,
        dtype="float32",
        crs="EPSG:32755",
        transform=from_origin(0, 10, 1, 1),
    ) as ds:
        ds.write(data)
    det = pd.DataFrame(
        {"detection_id": [0, 1], "timestamp": [0.0, 1.0], "x": [2.0, 8.0], "y": [5.0, 5.0]}
    )
    m = RandomWalkModel()
    lk = links_of(det, m)
    obs = ObservationModel(p_detect=0.8, false_alarms_per_image=0.02, birth_density_raster=str(p))
    birth, _, _ = association_weights(det, lk.src, lk.dst, lk.ds, m, obs)
    assert birth[1] - birth[0] == pytest.approx(np.log(10.0), abs=1e-5)
