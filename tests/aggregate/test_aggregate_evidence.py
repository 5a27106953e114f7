"""Priors from the survey's own evidence: P_D from stationary targets seen in k images and
detected in m, false alarms per image from verification verdicts, each against a simulated
truth."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from reefcensus.aggregate.evidence import (
    false_alarm_prior_from_verdicts,
    intra_class_correlation,
    p_detect_prior_from_views,
)
from reefcensus.localise.views import detected_views


def _targets(rng, n_targets, p_detect, concentration=None):
    """Views and detections of stationary targets: 3-15 views each; each target's own
    detection probability is ``p_detect`` or, with ``concentration``, drawn from a Beta of
    that mean (some targets half hidden, some in plain view)."""
    k = rng.integers(3, 16, n_targets)
    if concentration is None:
        p = np.full(n_targets, p_detect)
    else:
        p = rng.beta(p_detect * concentration, (1 - p_detect) * concentration, n_targets)
    return k, rng.binomial(k, p)


def test_p_detect_prior_recovers_the_true_detection_probability():
    rng = np.random.default_rng(0)
    k, m = _targets(rng, 300, 0.72)
    prior = p_detect_prior_from_views(k, m)
    assert prior.mean == pytest.approx(0.72, abs=0.02)
    lo, hi = prior.interval()
    assert lo < 0.72 < hi and hi - lo < 0.06
    assert prior.evidence["intra_class_correlation"] < 0.05  # independent views: ~0
    assert prior.evidence["views"] == k.sum() and prior.evidence["detected"] == m.sum()


def test_correlated_views_widen_the_prior_so_that_it_still_covers_the_truth():
    """Targets differ (each its own P_D, Beta of concentration 4: ICC 1 / 5): pooling every
    view as independent gives an interval that misses the mean P_D far more often than 5 %;
    the design effect keeps the 95 % interval honest."""
    from scipy import stats

    rng = np.random.default_rng(1)
    covered, pooled_covered, icc = 0, 0, []
    reps = 300
    for _ in range(reps):
        k, m = _targets(rng, 60, 0.72, concentration=4.0)
        prior = p_detect_prior_from_views(k, m)
        lo, hi = prior.interval()
        covered += lo < 0.72 < hi
        plo, phi = stats.beta(1 + m.sum(), 1 + (k - m).sum()).ppf([0.025, 0.975])
        pooled_covered += plo < 0.72 < phi
        icc.append(prior.evidence["intra_class_correlation"])
    assert covered / reps >= 0.9
    assert pooled_covered / reps < 0.85
    assert np.mean(icc) == pytest.approx(1 / 5, abs=0.03)


def test_the_weight_discounts_evidence_from_another_class():
    rng = np.random.default_rng(2)
    k, m = _targets(rng, 100, 0.6)
    full = p_detect_prior_from_views(k, m)
    half = p_detect_prior_from_views(k, m, weight=0.5)
    assert half.mean == pytest.approx(full.mean, abs=0.01)
    assert sum(half.params) - 2 == pytest.approx((sum(full.params) - 2) / 2)


def test_intra_class_correlation_of_identical_and_of_independent_clusters():
    k = np.full(50, 10)
    assert intra_class_correlation(k, np.where(np.arange(50) < 25, 10, 0)) == pytest.approx(1.0)
    rng = np.random.default_rng(3)
    assert intra_class_correlation(k, rng.binomial(k, 0.5)) < 0.05
    assert intra_class_correlation(np.array([5]), np.array([3])) == 0.0


def test_p_detect_prior_rejects_impossible_counts():
    with pytest.raises(ValueError, match="detected <= views"):
        p_detect_prior_from_views([3, 4], [4, 1])
    with pytest.raises(ValueError, match="weight"):
        p_detect_prior_from_views([3], [1], weight=0)


def test_detected_views_count_each_view_and_detection_once():
    """Views of 40 targets over 30 images (pixel positions from the reprojection); the
    detector finds each view with P_D 0.7 within 4 px, adds clutter far from any target and
    sometimes a second box on a found target: the counts give back P_D."""
    rng = np.random.default_rng(4)
    rows = []
    for p in range(40):
        for img in rng.choice(30, rng.integers(4, 12), replace=False):
            rows.append((p, f"img{img:03d}", *rng.uniform(50, 950, 2)))
    views = pd.DataFrame(rows, columns=["point_id", "image_id", "u", "v"])
    seen = rng.random(len(views)) < 0.7
    hits = views[seen]
    dets = [hits.assign(u=hits["u"] + rng.normal(0, 2, len(hits)), v=hits["v"] + 1.0)]
    twice = hits.sample(frac=0.2, random_state=0)
    dets.append(twice.assign(u=twice["u"] + 3.0))  # a second box on the same target
    clutter = pd.DataFrame(
        {"image_id": [f"img{i:03d}" for i in rng.integers(0, 30, 50)], "u": 2000.0, "v": 2000.0}
    )
    det = pd.concat([*dets, clutter], ignore_index=True)[["image_id", "u", "v"]]
    counts = detected_views(views, det, max_px=8.0)
    assert len(counts) == 40 and counts["views"].sum() == len(views)
    assert counts["detected"].sum() == seen.sum()  # duplicates and clutter never count
    prior = p_detect_prior_from_views(counts["views"], counts["detected"])
    assert prior.mean == pytest.approx(0.7, abs=0.06)


def _verification(rng, n_images, true_per_image, false_per_image, n_verified):
    """A survey's detections of one label (true and false alarms) and the verdicts on a
    random sample of them."""
    n_true = rng.poisson(true_per_image * n_images)
    n_false = rng.poisson(false_per_image * n_images)
    is_false = np.r_[np.zeros(n_true, bool), np.ones(n_false, bool)]
    sample = rng.choice(len(is_false), min(n_verified, len(is_false)), replace=False)
    verdict_false = is_false[sample]
    return len(is_false), int((~verdict_false).sum()), int(verdict_false.sum())


def test_false_alarm_prior_recovers_the_true_rate_when_every_detection_is_verified():
    rng = np.random.default_rng(5)
    n_images = 3000
    d, t, f = _verification(rng, n_images, 1.0, 0.04, 10**9)
    prior = false_alarm_prior_from_verdicts(t, f, detections=d, images=n_images)
    assert prior.mean == pytest.approx(0.04, rel=0.15)
    assert prior.evidence["precision_mean"] == pytest.approx(1 / 1.04, abs=0.01)


def test_false_alarm_prior_from_a_sample_covers_the_true_rate():
    """400 of some 3,100 detections verified, 300 surveys: the Gamma's 95 % interval holds
    the true rate (0.04 per image) in about 95 % of them and its mean is close on average."""
    rng = np.random.default_rng(6)
    n_images, reps, covered, means = 3000, 300, 0, []
    for _ in range(reps):
        d, t, f = _verification(rng, n_images, 1.0, 0.04, 400)
        prior = false_alarm_prior_from_verdicts(t, f, detections=d, images=n_images)
        lo, hi = prior.interval()
        covered += lo < 0.04 < hi
        means.append(prior.mean)
    assert covered / reps >= 0.9
    assert np.mean(means) == pytest.approx(0.04, rel=0.1)


def test_verdict_counts_read_from_the_annotation_file(tmp_path):
    from reefcensus.annotate.store import AnnotationStore, verdict_counts

    store = AnnotationStore(tmp_path / "a.json", {"img1": (100, 100)}, ["lobster", "urchin"])
    verdicts = ["true", "true", "false", "skip", None]
    for i, verdict in enumerate(verdicts):
        a = store.add(
            {"image_id": "img1", "label": "lobster", "u": 5.0 + i, "v": 5.0, "detection_id": i}
        )
        if verdict:
            store.update(a["id"], {"verdict": verdict})
    store.add({"image_id": "img1", "label": "urchin", "u": 50.0, "v": 50.0})  # drawn by hand
    counts = verdict_counts(tmp_path / "a.json").set_index("label")
    assert counts.loc["lobster"].to_dict() == {"true": 2, "false": 1, "skip": 1, "unverified": 1}
    assert "urchin" not in counts.index
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match=r"bad\.json"):
        verdict_counts(tmp_path / "bad.json")


def test_stationary_targets_reprojected_into_the_images_give_back_the_detectors_p_detect():
    """A flat seafloor, 150 images 2 m above it and 25 urchins: each urchin is projected into
    every image by hand, detected there with P_D 0.75 (2 px of noise); with clutter added,
    the counts from the reprojection and the derived prior give P_D back."""
    import trimesh

    from reefcensus.localise import camera_poses, make_raycaster, project
    from reefcensus.localise.views import stationary_view_counts
    from reefcensus.survey.survey import IMAGE_COLUMNS
    from reefcensus.types import Camera

    rng = np.random.default_rng(7)
    cam = Camera(
        camera_id="c",
        width=640,
        height=480,
        K=[[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]],
        distortion=(0, 0, 0, 0, 0),
    )
    xy = rng.uniform(-3, 3, (150, 2))
    heading = rng.uniform(0, 2 * np.pi, 150)
    rows = [
        (f"i{k:02d}", f"i{k:02d}.png", float(k), "c", x, y, 2.0, 0.0, 0.0, h, 2.0)
        for k, ((x, y), h) in enumerate(zip(xy, heading, strict=True))
    ]
    ims = pd.DataFrame(rows, columns=IMAGE_COLUMNS)
    urchins = np.column_stack([rng.uniform(-3, 3, (25, 2)), np.zeros(25)])
    half = 50.0
    floor = trimesh.Trimesh(
        [[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]],
        [[0, 1, 2], [0, 2, 3]],
        process=False,
    )
    R, centres = camera_poses(ims, {"c": cam})
    dets, n_trials, n_found = [], 0, 0
    for k in range(len(ims)):
        uv, _, ok = project(cam, R[k], centres[k], urchins)
        inner = ok & (uv[:, 0] > 19.5) & (uv[:, 0] < 619.5) & (uv[:, 1] > 19.5) & (uv[:, 1] < 459.5)
        hit = inner & (rng.random(len(urchins)) < 0.75)
        n_trials += inner.sum()
        n_found += hit.sum()
        noisy = uv[hit] + rng.normal(0, 2, (hit.sum(), 2))
        dets.append(pd.DataFrame({"image_id": ims.image_id[k], "u": noisy[:, 0], "v": noisy[:, 1]}))
        dets.append(pd.DataFrame({"image_id": [ims.image_id[k]], "u": [5.0], "v": [5.0]}))
    counts = stationary_view_counts(
        urchins, pd.concat(dets), ims, {"c": cam}, raycaster=make_raycaster(floor), max_px=20.0
    )
    assert counts["views"].sum() == n_trials and counts["detected"].sum() == n_found
    prior = p_detect_prior_from_views(counts["views"], counts["detected"])
    assert n_trials > 200
    assert prior.mean == pytest.approx(0.75, abs=0.06)


def _thinned_detections(world, tmp_path, keep_urchins):
    """The simulated survey's true detections as a point CSV: urchins in the mosaic, lobsters
    in the raw images, and the raw images' urchins kept with probability ``keep_urchins``
    (a detector of that P_D)."""
    from reefcensus.survey import read_annotations

    folder = Path(world["outputs"]["survey"]).parent / "truth"
    raw = read_annotations(folder / "boxes_coco.json").table
    rng = np.random.default_rng(11)
    urchin = (raw["label"] == "urchin").to_numpy()
    kept = ~urchin | (rng.random(len(raw)) < keep_urchins)
    mosaic = pd.read_csv(folder / "mosaic_points.csv")
    rows = pd.concat(
        [
            mosaic[["image_id", "u", "v", "label"]].assign(source="mosaic"),
            raw.loc[kept, ["image_id", "u", "v", "label"]].assign(source="image"),
        ],
        ignore_index=True,
    )
    path = tmp_path / "detections.csv"
    rows.to_csv(path, index=False)
    return path, int(urchin.sum()), int((urchin & kept).sum())


def test_pipeline_p_detect_prior_from_the_mosaic_urchins(world, tmp_path):
    """Through the pipeline's own geometry: the mosaic urchins, localised and reprojected
    into the raw images (occlusion on the survey's mesh), are the raw images' true urchins
    (those away from the border); a detector that finds all of them gets every view
    detected, one that finds none gets none."""
    from reefcensus.aggregate.evidence import p_detect_prior_from_stationary
    from reefcensus.localise.survey import localise
    from reefcensus.survey import load_survey, read_annotations

    survey = load_survey(world["outputs"]["survey"])
    cams = survey.cameras
    found = {}
    for keep in (1.0, 0.0):
        path, _, _ = _thinned_detections(world, tmp_path, keep)
        det = read_annotations(path).table
        det["detection_id"] = np.arange(len(det))
        prior = p_detect_prior_from_stationary(
            localise(det, survey), survey, label="urchin", max_px=20.0, convention="zyx-body"
        )
        found[keep] = prior.evidence
    truth = read_annotations(Path(world["outputs"]["survey"]).parent / "truth" / "boxes_coco.json")
    t = truth.table[truth.table["label"] == "urchin"]
    cam = cams[survey.images["camera_id"].iloc[0]]
    inner = t["u"].between(19.5, cam.width - 20.5) & t["v"].between(19.5, cam.height - 20.5)
    assert found[1.0]["detected"] == found[1.0]["views"]
    assert abs(found[1.0]["views"] - int(inner.sum())) <= 2
    assert found[0.0]["detected"] == 0 and found[0.0]["views"] == found[1.0]["views"]


def test_pipeline_config_of_the_evidence_priors():
    from reefcensus.pipeline.config import AggregateSection

    with pytest.raises(ValueError, match="needs verdicts"):
        AggregateSection(false_alarm_prior="from-verdicts")
    ok = AggregateSection(false_alarm_prior="from-verdicts", verdicts="a.json")
    assert ok.p_detect_prior == (1.0, 1.0)
    with pytest.raises(ValueError):
        AggregateSection(p_detect_prior="from-somewhere")
    with pytest.raises(ValueError, match="scores_from_verdicts = true needs verdicts"):
        AggregateSection(scores_from_verdicts=True)
    assert AggregateSection(scores_from_verdicts=True, verdicts="a.json").scores_from_verdicts


def test_pipeline_false_alarm_prior_from_an_annotation_file(tmp_path):
    """Verdicts on 60 lobster detections (57 true, 3 false): 5 % of the survey's 400
    lobster detections in 1,000 images are false alarms, 0.02 per image; a label without
    verdicts is a clear error naming the file."""
    from reefcensus.aggregate.evidence import false_alarm_prior_from_annotations
    from reefcensus.annotate.store import AnnotationStore
    from reefcensus.errors import ReefcensusError

    store = AnnotationStore(tmp_path / "v.json", {"img1": (640, 480)}, ["lobster"])
    for i in range(60):
        a = store.add(
            {"image_id": "img1", "label": "lobster", "u": float(i), "v": 5.0, "detection_id": i}
        )
        store.update(a["id"], {"verdict": "false" if i < 3 else "true"})
    prior = false_alarm_prior_from_annotations(
        tmp_path / "v.json", "lobster", detections=400, images=1000
    )
    assert prior.evidence["verified_false"] == 3 and prior.evidence["verified_true"] == 57
    assert prior.mean == pytest.approx((4 / 62) * 0.4)  # Beta(1 + 57, 1 + 3): 1 - precision
    with pytest.raises(ReefcensusError, match=r"v\.json.*urchin"):
        false_alarm_prior_from_annotations(tmp_path / "v.json", "urchin", detections=10, images=10)


def test_calibration_with_a_p_detect_prior_from_urchins_learns_p_detect_closer_to_truth():
    """fig5.12 surveys (35 images, ~6 detections, true P_D 0.8): with the flat prior the
    data cannot pin P_D down; the Beta prior that 100 urchins' views give puts it near the
    truth on every survey."""
    from reefcensus.aggregate.experiments import calibration

    table = calibration(
        seeds=(0, 1, 2),
        presets=("fig5.12",),
        methods=("bayes", "bayes-urchins"),
        sweeps=600,
        show_progress=False,
    )
    learnt = table.pivot(index="seed", columns="method", values="p_detect_learnt")
    flat = learnt["bayes (P_D, false alarms learnt)"]
    urchins = learnt["bayes (P_D prior from 100 urchins' views)"]
    assert (abs(urchins - 0.8) < 0.05).all()
    assert (abs(urchins - 0.8) < abs(flat - 0.8)).all()


def test_score_model_recovers_the_detectors_score_distributions():
    """Scores of 3,000 verified true (Beta(5, 2)) and false (Beta(2, 3)) detections: the
    fitted Betas are the true ones, and the log ratio is ln f_true - ln f_false, clipped."""
    from scipy import stats

    from reefcensus.aggregate.evidence import SCORE_LOG_RATIO_MAX, score_model_from_verdicts

    rng = np.random.default_rng(8)
    m = score_model_from_verdicts(rng.beta(5, 2, 3000), rng.beta(2, 3, 3000))
    np.testing.assert_allclose(m.true_beta, (5, 2), rtol=0.1)
    np.testing.assert_allclose(m.false_beta, (2, 3), rtol=0.1)
    s = np.array([0.3, 0.6, 0.85, np.nan, 1.0, 0.0])
    r = m.log_ratio(s)
    exact = stats.beta.logpdf(s[:3], *m.true_beta) - stats.beta.logpdf(s[:3], *m.false_beta)
    np.testing.assert_allclose(r[:3], exact, rtol=1e-12)
    assert r[0] < 0 < r[2]  # a low score speaks for a false alarm, a high one for a real one
    assert r[3] == 0.0  # no score: no evidence
    assert abs(r[4]) <= SCORE_LOG_RATIO_MAX and abs(r[5]) <= SCORE_LOG_RATIO_MAX


def test_score_model_needs_verdicts_of_both_kinds():
    from reefcensus.aggregate.evidence import score_model_from_verdicts

    with pytest.raises(ValueError, match="at least 5 verified true and 5 verified false"):
        score_model_from_verdicts([0.9] * 20, [0.2, 0.3])
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        score_model_from_verdicts([0.9] * 5 + [1.5], [0.2] * 6)


def test_detection_verdicts_read_each_detection(tmp_path):
    from reefcensus.annotate.store import AnnotationStore, detection_verdicts

    store = AnnotationStore(tmp_path / "v.json", {"img": (640, 480)}, ["lobster"])
    for k, verdict in enumerate(["true", "false", None]):
        a = store.add(
            {"image_id": "img", "label": "lobster", "u": 10.0 + k, "v": 10.0, "detection_id": 7 + k}
        )
        if verdict:
            store.update(a["id"], {"verdict": verdict})
    store.add({"image_id": "img", "label": "lobster", "u": 50.0, "v": 50.0})  # drawn by hand
    got = detection_verdicts(tmp_path / "v.json")
    assert got.to_dict("list") == {
        "detection_id": [7, 8, 9],
        "label": ["lobster"] * 3,
        "verdict": ["true", "false", "unverified"],
    }


def test_the_report_says_a_derived_prior_with_its_numbers():
    """The report's methods name a prior derived from the survey's evidence by its numbers
    and its source (it printed the keyword's letters as a tuple before)."""
    from reefcensus.pipeline.stages.aggregate import prior_text

    assert prior_text("Beta", [1.0, 1.0], None) == "prior Beta(1.0, 1.0)"
    derived = {"from": "stationary targets", "beta": [105.9, 4.4], "mean": 0.96}
    got = prior_text("Beta", "from-stationary", derived)
    assert got == "prior Beta(105.9, 4.4) from-stationary (stationary targets)"
    got = prior_text("Gamma(shape, rate)", "from-verdicts", {"from": "v", "gamma": [11.73, 603.1]})
    assert got == "prior Gamma(shape, rate)(11.73, 603.1) from-verdicts (v)"
