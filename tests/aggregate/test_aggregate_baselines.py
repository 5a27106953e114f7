"""Stone Soup baselines and tracking metrics (issue 14) on tiny surveys with a known answer."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("stonesoup")
pytest.importorskip("motmetrics")

from reefcensus.aggregate.baselines import (
    compare_on_seeds,
    stonesoup_gmphd,
    stonesoup_jpda,
    tracking_metrics,
)
from reefcensus.errors import InputError, MissingDependencyError
from reefcensus.simulate.pointprocess import (
    PointProcessConfig,
    simulate_point_process,
)

# Three slow individuals (start >= 2.5 m apart), each detected 3-4 times on a three-line
# lawnmower; P_D = 1, no false positives, no localisation noise.
CLEAN = PointProcessConfig(
    region_x_m=8.0,
    region_y_m=3.3,
    n_individuals=3,
    density_per_m2=None,
    sigma2_m2_per_s=0.001,
    p_detect=1.0,
    false_positives_per_image=0.0,
    localisation_noise_m=0.0,
)
PARAMS = {
    "sigma2_m2_per_s": 0.001,
    "p_detect": 1.0,
    "false_alarms_per_image": 0.0,
    "birth_density_per_m2": 3 / (8.0 * 3.3),
    "region": (8.0, 3.3),
}


@pytest.fixture(scope="module")
def clean():
    survey = simulate_point_process(CLEAN, seed=7)
    counts = survey.detections["individual_id"].value_counts()
    assert len(counts) == 3 and (counts >= 2).all()  # the precondition of the exact answers
    return survey


@pytest.mark.parametrize("rule", ["mass", "mean"])
def test_gmphd_counts_each_individual_once(clean, rule):
    out = stonesoup_gmphd(clean.detections, clean.footprints, **PARAMS, detection_probability=rule)
    assert out["distinct_estimate"] == 3
    assert out["distinct_estimate_min2"] == 3
    assert out["cardinality_final"] == pytest.approx(3.0, abs=0.05)
    assert out["cardinality_max"] >= out["cardinality_final"] - 1e-9
    assert out["n_scans"] == len(clean.footprints)


@pytest.mark.parametrize("rule", ["mass", "mean"])
def test_jpda_confirms_each_individual_and_takes_every_detection(clean, rule):
    out = stonesoup_jpda(clean.detections, clean.footprints, **PARAMS, detection_probability=rule)
    assert out["confirmed_tracks"] == out["distinct_estimate"] == 3
    a = out["assignments"]
    assert list(a.columns) == ["detection_id", "track_id"]
    assert sorted(a["detection_id"]) == sorted(clean.detections["detection_id"])
    m = tracking_metrics(clean.detections, a)
    assert m["idf1"] == pytest.approx(1.0)
    assert m["ari"] == pytest.approx(1.0)
    assert m["num_switches"] == 0 and m["num_false_positives"] == 0


def test_baselines_are_deterministic(clean):
    a = stonesoup_jpda(clean.detections, clean.footprints, **PARAMS)
    b = stonesoup_jpda(clean.detections, clean.footprints, **PARAMS)
    pd.testing.assert_frame_equal(a["assignments"], b["assignments"])
    p = stonesoup_gmphd(clean.detections, clean.footprints, **PARAMS)
    q = stonesoup_gmphd(clean.detections, clean.footprints, **PARAMS)
    p.pop("runtime_s"), q.pop("runtime_s")
    assert p == q


def test_metrics_take_an_aggregate_result(clean):
    from reefcensus.aggregate import aggregate

    result = aggregate(clean.detections, "dbscan", eps_m=0.5, min_samples=2, keep_noise=False)
    m = tracking_metrics(clean.detections, result.assignments)  # detection_id is object here
    assert m["idf1"] == pytest.approx(1.0) and m["ari"] == pytest.approx(1.0)


def _truth(rows: list[tuple[int, float, int]]) -> pd.DataFrame:
    d, t, ind = zip(*rows, strict=True)
    return pd.DataFrame({"detection_id": d, "timestamp": t, "individual_id": ind})


# A at t = 0, 1; B at t = 2, 3; C at t = 0, 1 (beside A)
ABC = _truth([(0, 0.0, 0), (1, 1.0, 0), (2, 2.0, 1), (3, 3.0, 1), (4, 0.0, 2), (5, 1.0, 2)])


def test_metrics_of_the_true_partition():
    m = tracking_metrics(ABC, ABC[["detection_id", "individual_id"]])
    assert m["idf1"] == pytest.approx(1.0)
    assert m["mota"] == pytest.approx(1.0)
    assert m["ari"] == pytest.approx(1.0)
    if importlib.util.find_spec("trackeval") is not None:
        assert m["hota"] == m["deta"] == m["assa"] == pytest.approx(1.0)


def test_metrics_of_one_wrong_merge():
    # A and B given to one individual (h0), C right (h1).
    merged = pd.DataFrame({"detection_id": range(6), "track_id": [0, 0, 0, 0, 1, 1]})
    m = tracking_metrics(ABC, merged)
    # IDF1: h0 <-> A (2 IDTP), h1 <-> C (2); B's two detections are IDFP and IDFN:
    # 2 * 4 / (6 + 6) = 2/3
    assert m["idf1"] == pytest.approx(2 / 3)
    # ARI: pairs together in both = 3 (A, B, C), in truth = 3, in the merge = 6 + 1 = 7,
    # of C(6, 2) = 15 pairs: (3 - 3*7/15) / ((3 + 7)/2 - 3*7/15) = 1.6 / 3.6 = 4/9
    assert m["ari"] == pytest.approx(4 / 9)
    # frame by frame every detection is matched and B never had another hypothesis: MOTA 1
    assert m["mota"] == pytest.approx(1.0)


def test_metrics_count_kept_false_positives_and_rejected_detections():
    truth = _truth([(0, 0.0, 0), (1, 1.0, 0), (2, 1.0, -1)])
    kept = pd.DataFrame({"detection_id": [0, 1, 2], "individual_id": [5, 5, 5]})
    m = tracking_metrics(truth, kept)
    assert m["num_false_positives"] == 1
    assert m["idf1"] == pytest.approx(2 * 2 / (2 + 3))
    assert m["ari"] == pytest.approx(0.0)  # one pair right out of three, as chance would give
    rejected = pd.DataFrame({"detection_id": [1], "individual_id": [5]})  # 0 and 2 rejected
    m = tracking_metrics(truth, rejected)
    assert m["num_misses"] == 1 and m["num_false_positives"] == 0
    assert m["ari"] == pytest.approx(0.0)


# A and B seen in frames 0-3 (detections 0-3 and 4-7), a false positive (8) in frame 3.
# The method: h0 = A0 A1, h1 = A2 A3 B0 (A split, and B0 joined to A's second half),
# h2 = B1 B2 and the false positive; B3 rejected.
AB = _truth([(i, float(i), 0) for i in range(4)] + [(4 + i, float(i), 1) for i in range(4)])
AB = pd.concat([AB, _truth([(8, 3.0, -1)])], ignore_index=True)
AB_METHOD = pd.DataFrame(
    {"detection_id": [0, 1, 2, 3, 4, 5, 6, 8], "track_id": [0, 0, 1, 1, 1, 2, 2, 2]}
)


def test_hota_of_a_split_and_a_merge_by_hand():
    pytest.importorskip("trackeval")
    m = tracking_metrics(AB, AB_METHOD)
    # detection: TP = the 7 real detections kept, FN = B3, FP = the false positive
    deta = 7 / (7 + 1 + 1)
    # association, per TP, TPA / (TPA + FNA + FPA) of its (truth, hypothesis) pair:
    # (A, h0): 2 / (2 + 2 + 0), twice; (A, h1): 2 / (2 + 2 + 1), twice;
    # (B, h1): 1 / (1 + 3 + 2), once; (B, h2): 2 / (2 + 2 + 1), twice
    assa = (2 * (2 / 4) + 2 * (2 / 5) + 1 * (1 / 6) + 2 * (2 / 5)) / 7  # = 83 / 210
    assert m["deta"] == pytest.approx(deta)
    assert m["assa"] == pytest.approx(83 / 210) and assa == pytest.approx(83 / 210)
    assert m["hota"] == pytest.approx(np.sqrt(deta * assa))
    # IDF1: the best one-to-one pairing is A-h0 (or A-h1) and B-h2, 4 IDTP of 8 + 8 detections
    assert m["idf1"] == pytest.approx(2 * 4 / 16)
    assert m["idf1_trackeval"] == pytest.approx(2 * 4 / 16)


@pytest.fixture(scope="module")
def lobster_dbscan():
    from reefcensus.aggregate import aggregate

    det = simulate_point_process("lobster", seed=0).detections
    return det, aggregate(det, "dbscan", eps_m=0.5, min_samples=2, keep_noise=False)


def test_trackeval_and_motmetrics_agree_on_idf1(lobster_dbscan):
    pytest.importorskip("trackeval")
    det, result = lobster_dbscan
    m = tracking_metrics(det, result.assignments)
    assert 0.3 < m["idf1"] < 0.95  # a survey with switches, misses and kept false alarms
    assert m["num_false_positives"] > 0 and m["num_misses"] > 0 and m["num_switches"] > 0
    assert m["idf1_trackeval"] == pytest.approx(m["idf1"], abs=1e-12)
    # DetA from the detections alone: real ones kept / (real ones + false alarms kept)
    kept = det["detection_id"].isin(result.assignments["detection_id"].astype(np.int64))
    real = det["individual_id"] >= 0
    assert m["deta"] == pytest.approx((kept & real).sum() / (real.sum() + (kept & ~real).sum()))
    assert 0 < m["assa"] < 1
    assert m["hota"] == pytest.approx(np.sqrt(m["deta"] * m["assa"]))


def test_perfect_association_has_hota_one(lobster_dbscan):
    pytest.importorskip("trackeval")
    det, _ = lobster_dbscan
    truth = det.loc[det["individual_id"] >= 0, ["detection_id", "individual_id"]]
    m = tracking_metrics(det, truth)
    assert m["hota"] == m["deta"] == m["assa"] == pytest.approx(1.0)
    assert m["idf1"] == m["idf1_trackeval"] == pytest.approx(1.0)


def test_hota_is_nan_without_trackeval(monkeypatch):
    for name in ("trackeval", "trackeval.metrics"):  # import trackeval... -> ImportError
        monkeypatch.setitem(sys.modules, name, None)
    m = tracking_metrics(AB, AB_METHOD)
    assert all(np.isnan(m[k]) for k in ("hota", "deta", "assa", "idf1_trackeval"))
    assert m["idf1"] == pytest.approx(0.5)  # motmetrics' part still there


def test_compare_on_seeds_reports_truth_and_both_baselines():
    table = compare_on_seeds("fig5.12", [0])
    survey = simulate_point_process("fig5.12", seed=0)
    real = survey.detections.loc[survey.detections["individual_id"] >= 0, "individual_id"]
    assert table.loc[0, "truth"] == real.nunique()
    assert table.loc[0, "truth_2plus"] == int((real.value_counts() >= 2).sum())
    for col in ("gmphd_distinct", "gmphd_card_final", "jpda_confirmed", "jpda_idf1", "jpda_s"):
        assert np.isfinite(table.loc[0, col])
    if importlib.util.find_spec("trackeval") is not None:
        assert 0 < table.loc[0, "jpda_hota"] <= 1


def test_detection_without_a_footprint_is_an_input_error(clean):
    det = clean.detections.copy()
    det.loc[0, "timestamp"] += 0.5
    with pytest.raises(InputError, match="no footprint"):
        stonesoup_gmphd(det, clean.footprints, **PARAMS)


def test_unknown_detection_probability_rule(clean):
    with pytest.raises(InputError, match="detection_probability"):
        stonesoup_gmphd(clean.detections, clean.footprints, **PARAMS, detection_probability="x")
    with pytest.raises(InputError, match="p_detect"):
        stonesoup_jpda(clean.detections, clean.footprints, **{**PARAMS, "p_detect": 0.0})


def test_missing_extra_names_it(monkeypatch, clean):
    monkeypatch.setitem(sys.modules, "stonesoup", None)  # import stonesoup -> ImportError
    with pytest.raises(MissingDependencyError, match=r"reefcensus\[bench\]"):
        stonesoup_jpda(clean.detections, clean.footprints, **PARAMS)


def test_calibration_carries_hota_to_the_summary_and_the_printed_table(tmp_path):
    pytest.importorskip("trackeval")
    from typer.testing import CliRunner

    from reefcensus.aggregate import aggregate
    from reefcensus.aggregate.experiments import (
        CALIBRATION_BASE,
        calibration,
        calibration_summary,
        nominal_model,
    )
    from reefcensus.aggregate.motion import RandomWalkModel
    from reefcensus.cli import app

    table = calibration(
        seeds=(0,), presets=("fig5.12",), methods=("raw", "exact"), show_progress=False
    )
    exact = table.set_index("method").loc["exact (thesis score)"]
    model = nominal_model("fig5.12")  # the exact row's model, as calibration builds it
    det = simulate_point_process("fig5.12", seed=0, **CALIBRATION_BASE["fig5.12"]).detections
    thesis = RandomWalkModel(
        sigma2_m2_per_s=model.sigma2_m2_per_s,
        footprint_area_m2=model.footprint_area_m2,
        density_per_m2=model.density_per_m2,
    )
    direct = tracking_metrics(det, aggregate(det, "exact", model=thesis, k=1).assignments)
    assert exact["hota"] == pytest.approx(direct["hota"])
    summary = calibration_summary(table).set_index("method")
    assert summary.loc["exact (thesis score)", "hota"] == pytest.approx(direct["hota"])
    assert np.isnan(summary.loc["raw count", "hota"])  # the raw count has no partition

    r = CliRunner().invoke(
        app,
        [
            "experiment",
            "calibration",
            "--seeds",
            "1",
            "--presets",
            "fig5.12",
            "--methods",
            "raw,exact",
            "--output",
            str(tmp_path / "cal"),
        ],
    )
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    header = next(line for line in lines if "method" in line)
    assert header.split()[-2:] == ["ari", "hota"]
    row = next(line for line in lines if "exact (thesis score)" in line)
    assert float(row.split()[-1]) == pytest.approx(direct["hota"], abs=5e-4)
    assert max(len(line) for line in lines if "wrote" not in line) <= 140
