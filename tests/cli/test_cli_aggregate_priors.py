"""``reefcensus aggregate`` with the bayes priors derived from the survey's own evidence:
``--false-alarm-prior from-verdicts --verdicts FILE`` and ``--p-detect-prior from-stationary
--survey SURVEY.toml`` give the priors that the library (and the pipeline) derive from the same
inputs, and every way of getting them wrong is one ``error:`` line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from conftest import one_error_line  # shared by the CLI tests
from reefcensus.cli import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _verdict_file(path: Path, verdicts: dict[str, list[str | None]]) -> Path:
    """An annotation file of ``reefcensus annotate --mode verify``: per label, one imported
    detection per entry of ``verdicts[label]`` (numbered from 0 across the labels), marked
    with that verdict (None: unverified)."""
    rows = [(label, verdict) for label, marks in verdicts.items() for verdict in marks]
    return _judged(path, [(label, k, verdict) for k, (label, verdict) in enumerate(rows)])


def _judged(path: Path, rows: list[tuple[str, int, str | None]]) -> Path:
    """An annotation file with the verdict on each ``(label, detection_id, verdict)`` (None:
    unverified), as ``reefcensus annotate --mode verify`` saves them."""
    from reefcensus.annotate.store import AnnotationStore

    store = AnnotationStore(path, {"img1": (640, 480)}, sorted({r[0] for r in rows}))
    for k, (label, detection_id, verdict) in enumerate(rows):
        a = store.add(
            {
                "image_id": "img1",
                "label": label,
                "u": 5.0 + k % 600,
                "v": 5.0,
                "detection_id": int(detection_id),
            }
        )
        if verdict is not None:
            store.update(a["id"], {"verdict": verdict})
    return path


@pytest.fixture(scope="module")
def lobsters(tmp_path_factory):
    """A simulated lobster survey (101 detections, 33 of them false alarms, 1,653 images) as a
    localised table with three detections not on the reef (status miss), its footprints, and
    verdicts on a random sample of 40 detections by a person who knows the truth."""
    from reefcensus.simulate.pointprocess import simulate_point_process

    d = tmp_path_factory.mktemp("lobsters")
    sim = simulate_point_process("lobster", seed=2)
    det = sim.detections.assign(label="lobster", status="hit")
    det.loc[[5, 6, 7], "status"] = "miss"
    det.to_csv(d / "loc.csv", index=False)
    sim.footprints.to_csv(d / "foot.csv", index=False)
    rng = np.random.default_rng(0)
    sample = det.iloc[rng.choice(len(det), 40, replace=False)]
    marks = ["false" if fa else "true" for fa in sample["is_false_positive"]]
    _verdict_file(d / "verified.json", {"lobster": [*marks, "skip", None]})
    truth = int(det.loc[det.individual_id >= 0, "individual_id"].nunique())
    n_false = marks.count("false")
    return {
        "dir": d,
        "n_true": 40 - n_false,
        "n_false": n_false,
        "usable": len(det) - 3,
        "images": len(sim.footprints),
        "truth": truth,
    }


def test_false_alarm_prior_from_verdicts_end_to_end(lobsters):
    from reefcensus.aggregate.evidence import false_alarm_prior_from_verdicts

    d = lobsters["dir"]
    r = run(
        "aggregate",
        d / "loc.csv",
        "--footprints",
        d / "foot.csv",
        "--false-alarm-prior",
        "from-verdicts",
        "--verdicts",
        d / "verified.json",
        "--sweeps",
        400,
        "--json",
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    # by hand: 40 verdicts, skips and the unverified ignored; 98 usable detections (3 miss)
    expected = false_alarm_prior_from_verdicts(
        lobsters["n_true"],
        lobsters["n_false"],
        detections=lobsters["usable"],
        images=lobsters["images"],
    )
    lob = out["labels"]["lobster"]
    derived = lob["false_alarm_prior"]
    assert derived["from"] == "verification verdicts"
    assert derived["gamma"] == pytest.approx(list(expected.params))
    assert derived["verified_true"] + derived["verified_false"] == 40
    assert (derived["detections"], derived["images"]) == (98, 1653)
    assert derived["mean"] == pytest.approx(expected.mean)
    assert derived["interval_95"] == pytest.approx(list(expected.interval()))
    assert lob["priors"]["false_alarms_gamma"] == pytest.approx(list(expected.params))  # used
    assert out["abundance_low_95"] <= lobsters["truth"] <= out["abundance_high_95"]
    assert f"false-alarm prior of 'lobster' from verdicts ({lobsters['n_true']} true" in r.stderr
    # the prior is about the survey's rate: 33 of 101 detections false in 1,653 images
    assert 0.005 < derived["mean"] < 0.05


def test_verdicts_route_errors(lobsters, tmp_path):
    d = lobsters["dir"]
    base = ["aggregate", d / "loc.csv", "--footprints", d / "foot.csv"]
    one_error_line(run(*base, "--false-alarm-prior", "from-verdicts"), "--verdicts")
    one_error_line(run(*base, "--verdicts", d / "verified.json"), "--verdicts", "from-verdicts")
    fa = [*base, "--false-alarm-prior", "from-verdicts", "--verdicts"]
    urchins = _verdict_file(tmp_path / "urchins.json", {"urchin": ["true", "false"]})
    one_error_line(run(*fa, urchins), str(urchins), "'lobster'")
    unverified = _verdict_file(tmp_path / "unverified.json", {"lobster": [None, "skip"]})
    one_error_line(run(*fa, unverified), str(unverified), "no verdict")
    (tmp_path / "bad.json").write_text("{not json")
    one_error_line(run(*fa, tmp_path / "bad.json"), str(tmp_path / "bad.json"), "JSON")
    one_error_line(run(*fa, tmp_path / "nope.json"), str(tmp_path / "nope.json"))
    one_error_line(run(*fa, tmp_path), str(tmp_path), "folder")
    one_error_line(run(*fa, d / "foot.csv"), str(d / "foot.csv"), "JSON")  # a wrong kind
    line = one_error_line(run(*base, "--false-alarm-prior", "from-stationary"))
    assert "--false-alarm-prior" in line and "from-verdicts" in line
    # a prior is of the bayes method only: not silently ignored by another
    exact = ["aggregate", d / "loc.csv", "--method", "exact", "--false-alarm-prior"]
    one_error_line(run(*exact, "from-verdicts", "--verdicts", d / "verified.json"), "bayes")


def _pipeline_tables(world, folder: Path, keep_urchins: float):
    """The tiny world's true detections, localised as the pipeline leaves them: the mosaic's
    urchins and the raw images' lobsters in ``localised.csv``, the raw images' urchins (kept
    with probability ``keep_urchins``: a detector of that P_D) set aside in
    ``detections_rejected.csv``, written as the pipeline writes it (boxes, no ``u, v``)."""
    from reefcensus.localise.survey import localise
    from reefcensus.report.writers import write_rejected
    from reefcensus.survey import load_survey, read_annotations

    truth = Path(world["outputs"]["survey"]).parent / "truth"
    raw = read_annotations(truth / "boxes_coco.json").table
    rng = np.random.default_rng(3)
    urchin = (raw["label"] == "urchin").to_numpy()
    mosaic = pd.read_csv(truth / "mosaic_points.csv")
    det = pd.concat(
        [
            mosaic[["image_id", "u", "v", "label"]].assign(source="mosaic"),
            raw.loc[~urchin, ["image_id", "timestamp", "u", "v", "label"]].assign(source="image"),
        ],
        ignore_index=True,
    )
    det["detection_id"] = np.arange(len(det))
    loc = localise(det, load_survey(world["outputs"]["survey"]))
    loc.to_csv(folder / "localised.csv", index=False)
    kept = urchin & (rng.random(len(raw)) < keep_urchins)
    aside = raw[kept].assign(source="image", reason="label not detected in the image")
    write_rejected(aside, folder / "detections_rejected.csv")  # as the pipeline: boxes, no u, v
    return loc, int(kept.sum()), len(mosaic)


def test_p_detect_prior_from_stationary_is_the_pipelines(world, tmp_path):
    """The same localised table and set-aside urchins: the command and the pipeline's
    aggregation derive the very same P_D prior (urchins of the mosaic reprojected into the
    raw images on the survey's mesh), and the command casts the same footprints."""
    from reefcensus.pipeline.config import AggregateSection
    from reefcensus.pipeline.stages.aggregate import aggregate_by_label
    from reefcensus.survey import load_survey

    survey_toml = Path(world["outputs"]["survey"])
    loc, n_aside, n_mosaic = _pipeline_tables(world, tmp_path, keep_urchins=0.7)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (tmp_path / "detections_rejected.csv").rename(run_dir / "detections_rejected.csv")
    ac = AggregateSection(
        p_detect_prior="from-stationary", methods={"urchin": "unique"}, sweeps=200
    )
    piped = aggregate_by_label(loc, load_survey(survey_toml), ac, run_dir, seed=0)
    expected = json.loads(json.dumps(piped["by_label"]["lobster"]["p_detect_prior"]))
    r = run(
        "aggregate",
        tmp_path / "localised.csv",
        "--survey",
        survey_toml,
        "--p-detect-prior",
        "from-stationary",
        "--stationary",
        run_dir / "detections_rejected.csv",
        "--sweeps",
        200,
        "--json",
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    got = out["labels"]["lobster"]["p_detect_prior"]
    assert got == expected and got["from"] == "stationary targets"
    assert got["mosaic_targets"] == n_mosaic and got["raw_detections"] == n_aside
    assert 0 < got["detected"] < got["views"]  # a detector that misses some views
    assert out["labels"]["lobster"]["priors"]["p_detect_beta"] == pytest.approx(got["beta"])
    assert set(out["labels"]) == {"lobster"}  # the urchins are evidence, not aggregated
    footprints = pd.read_parquet(run_dir / "footprints.parquet")
    assert f"image footprints cast from {survey_toml}: {len(footprints)} images" in r.stderr
    assert f"P_D prior from {n_mosaic} 'urchin' of the mosaic" in r.stderr
    assert f"{n_mosaic} 'urchin' rows of the table are evidence of P_D" in r.stderr
    # the stationary detections in the table itself give the same as in --stationary
    both = pd.concat([loc, pd.read_csv(run_dir / "detections_rejected.csv")], ignore_index=True)
    both.drop(columns="reason").to_csv(tmp_path / "both.csv", index=False)
    r = run(
        "aggregate",
        tmp_path / "both.csv",
        "--survey",
        survey_toml,
        "--p-detect-prior",
        "from-stationary",
        "--sweeps",
        200,
        "--json",
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["labels"]["lobster"]["p_detect_prior"] == expected


def test_stationary_route_errors(world, tmp_path):
    survey_toml = Path(world["outputs"]["survey"])
    loc, _, _ = _pipeline_tables(world, tmp_path, keep_urchins=1.0)
    table = tmp_path / "localised.csv"
    aside = tmp_path / "detections_rejected.csv"
    base = ["aggregate", table, "--p-detect-prior", "from-stationary"]
    one_error_line(run(*base), "--survey")
    with_survey = [*base, "--survey", survey_toml]
    # the raw images' urchins not given: every view would count as a miss
    one_error_line(run(*with_survey), str(table), "raw-image detection of 'urchin'")
    one_error_line(
        run(*with_survey, "--stationary", aside, "--stationary-label", "clam"),
        str(table),
        "no 'clam' was found in the mosaic",
    )
    one_error_line(run(*with_survey, "--stationary", tmp_path / "nope.csv"), "nope.csv")
    one_error_line(run(*base, "--survey", tmp_path / "nope.toml"), "nope.toml")
    one_error_line(run(*base, "--survey", tmp_path), str(tmp_path), "folder")
    one_error_line(run(*with_survey, "--stationary", survey_toml), str(survey_toml))
    one_error_line(run("aggregate", table, "--stationary", aside), "--stationary")
    one_error_line(
        run(*with_survey, "--stationary", aside, "--stationary-weight", 0), "--stationary-weight"
    )
    urchins_only = tmp_path / "urchins.csv"
    loc[loc["label"] == "urchin"].to_csv(urchins_only, index=False)
    one_error_line(
        run(
            "aggregate",
            urchins_only,
            "--p-detect-prior",
            "from-stationary",
            "--survey",
            survey_toml,
            "--stationary",
            aside,
        ),
        str(urchins_only),
        "no detections left",
    )


def test_scores_from_verdicts_fit_the_verified_detections_scores(lobsters, tmp_path):
    """``--scores-from-verdicts``: the score model is the one fitted to the scores of the
    detections judged true and false (matched on detection_id), said on stderr and recorded
    in the JSON; without --verdicts or with another method, one error line; with too few
    false verdicts, a warning (tests/test_score_verdicts.py)."""
    from reefcensus.aggregate.evidence import score_model_from_verdicts

    d = lobsters["dir"]
    det = pd.read_csv(d / "loc.csv")
    sample = det.iloc[np.random.default_rng(1).choice(len(det), 40, replace=False)]
    pairs = zip(sample["detection_id"], sample["is_false_positive"], strict=True)
    _judged(tmp_path / "v.json", [("lobster", i, "false" if fa else "true") for i, fa in pairs])
    args = ["aggregate", d / "loc.csv", "--footprints", d / "foot.csv", "--sweeps", 200]
    res = run(*args, "--verdicts", tmp_path / "v.json", "--scores-from-verdicts", "--json")
    assert res.exit_code == 0, res.output
    fa = sample["is_false_positive"].to_numpy(bool)
    want = score_model_from_verdicts(sample["score"][~fa], sample["score"][fa])
    got = json.loads(res.stdout)["labels"]["lobster"]["score_model"]
    np.testing.assert_allclose(got["true_beta"], want.true_beta, rtol=1e-9)
    np.testing.assert_allclose(got["false_beta"], want.false_beta, rtol=1e-9)
    assert got["verified_false"] == int(fa.sum()) >= 5
    assert "scores of 'lobster' from verdicts" in res.stderr

    one_error_line(run(*args, "--scores-from-verdicts"), "--verdicts")
    _judged(tmp_path / "few.json", [("lobster", i, "true") for i in sample["detection_id"][:8]])
    few = run(*args, "--verdicts", tmp_path / "few.json", "--scores-from-verdicts")
    assert few.exit_code == 0, few.output  # too few false: the scores unused, said
    assert "warning: scores of 'lobster' not calibrated" in few.stderr  # test_score_verdicts
    one_error_line(
        run(
            *args, "--method", "dbscan", "--verdicts", tmp_path / "v.json", "--scores-from-verdicts"
        ),
        "--scores-from-verdicts",
    )


def test_pipeline_scores_from_verdicts_is_the_commands(world, tmp_path):
    """``[aggregate] scores_from_verdicts = true``: the pipeline's aggregation fits the same
    score model as the command to the same localised lobsters (the survey's true ones, scored
    Beta(5, 2), and copies 5 m away as false alarms, scored Beta(2, 3)) and the same
    verdicts, and records it for the label."""
    from reefcensus.pipeline.config import AggregateSection
    from reefcensus.pipeline.stages.aggregate import aggregate_by_label
    from reefcensus.survey import load_survey

    survey_toml = Path(world["outputs"]["survey"])
    loc, _, _ = _pipeline_tables(world, tmp_path, keep_urchins=0.0)
    rng = np.random.default_rng(4)
    lob = loc[loc["label"] == "lobster"].copy()
    lob["score"] = rng.beta(5, 2, len(lob))
    fake = lob.iloc[:10].assign(x=lambda d: d["x"] + 5.0, score=rng.beta(2, 3, 10))
    fake["detection_id"] = loc["detection_id"].max() + 1 + np.arange(10)
    table = pd.concat([lob, fake], ignore_index=True)
    table.to_csv(tmp_path / "lobsters.csv", index=False)
    verified = [("lobster", i, "true") for i in lob["detection_id"][:12]]
    verified += [("lobster", i, "false") for i in fake["detection_id"][:8]]
    _judged(tmp_path / "v.json", verified)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    ac = AggregateSection(scores_from_verdicts=True, verdicts=tmp_path / "v.json", sweeps=200)
    piped = aggregate_by_label(table, load_survey(survey_toml), ac, run_dir, seed=0)
    expected = json.loads(json.dumps(piped["by_label"]["lobster"]["score_model"]))
    assert expected["verified_true"] == 12 and expected["verified_false"] == 8
    pd.read_parquet(run_dir / "footprints.parquet").to_csv(tmp_path / "foot.csv", index=False)
    r = run(
        "aggregate",
        tmp_path / "lobsters.csv",
        "--footprints",
        tmp_path / "foot.csv",
        "--verdicts",
        tmp_path / "v.json",
        "--scores-from-verdicts",
        "--sweeps",
        200,
        "--json",
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["labels"]["lobster"]["score_model"] == expected


def test_density_known_and_sigma2_learnt_from_the_command_line():
    """``--no-learn-density`` takes ``--density`` as known (it was not passed on before), and
    so does ``--sigma2`` σ² (and ``--localisation-sd`` the localisation error); without them
    both are learnt, and ``--learn-sigma2`` learns σ² from ``--sigma2``: given half the
    preset's true σ² (0.0094), the posterior moves towards the truth."""
    base = ["aggregate", "--preset", "lobster", "--seed", 4, "--sweeps", 300, "--json"]
    r = run(*base, "--no-learn-density", "--density-per-m2", 0.05, "--sigma2-m2-per-s", 0.0094)
    assert r.exit_code == 0, r.output
    lab = json.loads(r.stdout)["labels"]["individual"]
    assert lab["density_per_m2_mean"] == pytest.approx(0.05)
    assert "sigma2_m2_per_s_mean" not in lab and "localisation_sd_m_mean" in lab
    r = run(*base, "--localisation-sd-m", 0.05)
    assert r.exit_code == 0, r.output
    lab = json.loads(r.stdout)["labels"]["individual"]
    assert "sigma2_m2_per_s_mean" in lab and "localisation_sd_m_mean" not in lab
    r = run(*base, "--learn-sigma2", "--sigma2-m2-per-s", 0.0047)
    assert r.exit_code == 0, r.output
    lab = json.loads(r.stdout)["labels"]["individual"]
    lo, hi = lab["sigma2_m2_per_s_95"]
    assert 0.0047 < lab["sigma2_m2_per_s_mean"] and lo <= 0.0094 <= hi * 1.0001
    assert lab["priors"]["sigma2_range_factor"] == [0.01, 100.0]
