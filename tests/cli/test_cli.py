import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reefcensus import __version__
from reefcensus.cli import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_version():
    r = run("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"reefcensus {__version__}"


def test_info_json(demo_survey):
    r = run("info", demo_survey, "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["crs"] == "EPSG:32755" and info["images"] == 18
    assert info["mesh"]["triangles"] == 12486
    assert info["cameras"][0]["camera_id"] == "down"


def test_info_text(demo_survey):
    r = run("info", demo_survey)
    assert r.exit_code == 0
    assert "12486 triangles" in r.stdout and "EPSG:32755" in r.stdout


def test_inspect_every_kind(demo_survey, real_data):
    folder = demo_survey.parent
    expected = {
        folder / "navigation.csv": ("navigation", "oplab"),
        folder / "stereo_pose_est.data": ("navigation", "acfr-stereo-pose"),
        folder / "camera.yaml": ("calibration", "opencv"),
        folder / "truth" / "boxes_coco.json": ("annotations", "coco"),
        folder / "mesh.ply": ("mesh", "ply"),
        folder / "dem.tif": ("raster", "geotiff"),
        real_data / "mcap_coral_colony.ply": ("mesh", "ply"),
        real_data / "horseshoe_dem.tif": ("raster", "geotiff"),
    }
    for path, (kind, fmt) in expected.items():
        r = run("inspect", path, "--json")
        assert r.exit_code == 0, r.output
        out = json.loads(r.stdout)
        assert (out["kind"], out["format"]) == (kind, fmt)
        if kind == "navigation":
            assert out["rows"] == 18 and out["rejected"] == 0
        if kind == "calibration":
            assert out["cameras"][0]["width"] == 160
        if kind == "mesh":
            assert out["triangles"] > 0
        if kind == "raster":
            assert out["width"] > 0 and out["height"] > 0 and out["crs"]
    coral = json.loads(run("inspect", real_data / "mcap_coral_colony.ply", "--json").stdout)
    assert coral["triangles"] == 10939


def test_inspect_annotations_reports_rejected(write):
    p = write("points.csv", "image_id,u,v,label\na,1,2,urchin\nb,x,2,urchin\n")
    out = json.loads(run("inspect", p, "--json").stdout)
    assert (out["kind"], out["format"], out["rows"], out["rejected"]) == (
        "annotations",
        "points",
        1,
        1,
    )
    assert out["rejected_examples"][0]["line"] == 3


def test_bad_file_exits_2_with_message(write):
    p = write("survey.toml", "[survey]\ncrs = 'EPSG:4326'\n")
    r = run("info", p)
    assert r.exit_code == 2
    assert "not projected" in r.stderr and "survey.crs" in r.stderr
    assert r.stdout == ""


@pytest.mark.long  # the whole demo, minutes (the README's demo block too): make test-long
def test_demo_command(tmp_path):
    r = run("demo", tmp_path / "d", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["survey_toml"].endswith("survey.toml") and out["images"] > 100
    assert set(out["localised"]) == {"hit"}  # every detection lands on the reef
    lob = out["summary"]["lobster"]
    true_lobsters = 9  # the demo survey (seed 0) has 9 lobsters
    assert lob["abundance_low_95"] <= true_lobsters <= lob["abundance_high_95"]
    assert out["validation"]["per_class"]["urchin"] > 0.7
    assert Path(out["report"]).exists()
    for png in out["figures"].values():
        assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_info_plot_writes_png(demo_survey, tmp_path):
    png = tmp_path / "overview.png"
    r = run("info", demo_survey, "--plot", png, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["plot"] == str(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_text_output_keeps_brackets(write):
    # column names such as 'depth [m]' must not be eaten as terminal markup
    header = (
        "relative_path,northing [m],easting [m],depth [m],roll [deg],pitch [deg],"
        "heading [deg],altitude [m],timestamp [s],latitude [deg],longitude [deg]\n"
    )
    p = write(
        "nav.csv",
        header
        + "a.png,1,2,n/a,0,0,0,2,100,-14.6,145.4\n"
        + "b.png,1,2,3,0,0,0,2,101,-14.6,145.4\n",
    )
    r = run("inspect", p)
    assert r.exit_code == 0 and "depth [m]" in r.stdout


def test_views_localise_and_check_attitude_on_the_demo(demo_survey, tmp_path):
    import geopandas as gpd
    import numpy as np

    from reefcensus.localise import make_raycaster
    from reefcensus.survey import load_survey

    survey = load_survey(demo_survey)
    rc = make_raycaster(survey.mesh)
    lo, hi = survey.mesh.bounds
    top = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] + 5]
    target = rc.first_hit([top], [[0, 0, -1]]).point[0]  # a point on the reef
    r = run("views", demo_survey, "--point", ",".join(map(str, target)), "--json")
    assert r.exit_code == 0, r.output
    seen = json.loads(r.stdout)
    assert seen["views"] >= 2  # the lawnmower overlaps: several images see every point
    rows = ["image_id,u,v,label,track_id"] + [
        f"{v['image_id']},{v['u']},{v['v']},urchin,7" for v in seen["images"]
    ]
    dets = tmp_path / "dets.csv"
    dets.write_text("\n".join(rows) + "\n")
    out = tmp_path / "loc.gpkg"
    r = run("localise", demo_survey, dets, "-o", out, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["status"]["hit"] == seen["views"]
    back = gpd.read_file(out, layer="localised")
    assert back.crs.to_epsg() == 32755
    err = np.hypot(back.geometry.x - target[0], back.geometry.y - target[1])
    assert err.max() < 1e-6  # every view localises back onto the same reef point
    r = run("check-attitude", demo_survey, dets, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["best"] == "zyx-body"


def test_simulate_detections(tmp_path):
    import pandas as pd

    r = run(
        "simulate", "detections", "--preset", "lobster", "--seed", "3", "-o", tmp_path, "--json"
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    det = pd.read_csv(out["outputs"]["detections"])
    assert len(det) == out["detections"] and out["individuals"] > 0 and out["images"] > 1000
    again = tmp_path / "again"
    run("simulate", "detections", "--preset", "lobster", "--seed", "3", "-o", again)
    assert (again / "detections.csv").read_bytes() == (tmp_path / "detections.csv").read_bytes()
    assert run("simulate", "detections", "--preset", "nope").exit_code == 2


def test_simulate_survey_then_info(tmp_path):
    r = run(
        "simulate",
        "survey",
        "--preset",
        "tiny",
        "--seed",
        "2",
        "-o",
        tmp_path / "s",
        "--stereo-baseline",
        "0.12",
        "--json",
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    for key in ("detections", "individuals", "images", "outputs"):
        assert key in out
    info = json.loads(run("info", out["outputs"]["survey"], "--json").stdout)
    assert info["images"] == out["images"] == info["image_files_found"]
    assert [c["camera_id"] for c in info["cameras"]] == ["down", "right"]


def test_aggregate_preset_table51():
    r = run("aggregate", "--preset", "table5.1", "--method", "mht", "--n-scan", "0", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert (out["tracks_built"], out["hypotheses"], out["abundance"]) == (13, 19, 3)
    assert sorted(out["best"]["tracks"]) == [[0, 1], [2, 3], [4, 5]]


def test_aggregate_a_localised_table(tmp_path):
    import geopandas as gpd
    import pandas as pd

    from reefcensus.simulate.pointprocess import simulate_point_process

    det = simulate_point_process("lobster", seed=2).detections
    det.assign(status="hit").to_csv(tmp_path / "loc.csv", index=False)
    r = run(
        "aggregate",
        tmp_path / "loc.csv",
        "--method",
        "exact",
        "-o",
        tmp_path / "ind.gpkg",
        "--plot",
        tmp_path / "h.png",
        "--crs",
        "EPSG:32755",
        "--json",
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    ind = gpd.read_file(tmp_path / "ind.gpkg", layer="individuals")
    assert len(ind) == out["abundance"] and ind.crs.to_epsg() == 32755
    assign = pd.read_csv(tmp_path / "ind_assignments.csv")
    assert sorted(assign.detection_id) == sorted(det.detection_id)  # every detection placed
    assert (tmp_path / "h.png").read_bytes()[:4] == b"\x89PNG"
    bad = run("aggregate", tmp_path / "loc.csv", "--method", "kmeans")
    assert bad.exit_code == 2 and "unknown aggregation method" in bad.stderr


@pytest.mark.long  # two experiments over simulated surveys: make test-long
def test_experiments_write_tables_and_plots(tmp_path):
    import pandas as pd

    r = run("experiment", "robustness", "--runs", "3", "-o", tmp_path / "rob", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    summary = pd.read_csv(out["outputs"]["summary"])
    assert len(summary) == 9 and (summary.runs == 3).all()
    assert Path(out["outputs"]["plot"]).read_bytes()[:4] == b"\x89PNG"
    r = run("experiment", "accuracy", "--seeds", "1", "-o", tmp_path / "acc", "--json")
    assert r.exit_code == 0, r.output
    acc = pd.read_csv(json.loads(r.stdout)["outputs"]["runs"])
    assert set(acc.method) == {
        "raw count",
        "dbscan 0.5 m",
        "mht (thesis)",
        "exact MAP",
        "exact + observation model",
    }
    lob = acc[acc.preset == "lobster"].set_index("method")
    assert abs(lob.loc["exact + observation model", "error_vs_detected"]) < abs(
        lob.loc["exact MAP", "error_vs_detected"]
    )


def test_aggregate_with_the_observation_model():
    r = run(
        "aggregate",
        "--preset",
        "lobster",
        "--seed",
        "1",
        "--method",
        "exact",
        "--p-detect",
        "0.8",
        "--false-alarms-per-image",
        "0.02",
        "--json",
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["observation_model"] and out["rejected"] > 20 and out["abundance"] < 35


def _strict_json(text):
    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_aggregate_bayes_from_a_table_with_footprints(tmp_path):
    from reefcensus.simulate.pointprocess import simulate_point_process

    sim = simulate_point_process("lobster", seed=2)
    sim.detections.assign(status="hit").to_csv(tmp_path / "loc.csv", index=False)
    sim.footprints.to_csv(tmp_path / "foot.csv", index=False)
    truth = sim.detections.loc[sim.detections.individual_id >= 0, "individual_id"].nunique()
    r = run(
        "aggregate",
        tmp_path / "loc.csv",
        "--footprints",
        tmp_path / "foot.csv",
        "-o",
        tmp_path / "ind.gpkg",
        "--crs",
        "EPSG:32755",
        "--plot",
        tmp_path / "post.png",
        "--json",
    )
    assert r.exit_code == 0, r.output
    out = _strict_json(r.stdout)
    assert out["method"] == "bayes"  # auto: footprints are known
    assert out["abundance_low_95"] <= truth <= out["abundance_high_95"]
    assert 0.6 < out["labels"]["individual"]["p_detect_mean"] < 0.95
    pmf = __import__("pandas").read_csv(tmp_path / "ind_abundance_pmf.csv")
    assert abs(pmf.probability.sum() - 1) < 1e-9
    assert (tmp_path / "post.png").read_bytes()[:4] == b"\x89PNG"
    # without footprints, bayes (the default) refuses and says what to give; exact is a choice
    for args in ([], ["--method", "bayes"]):
        bad = run("aggregate", tmp_path / "loc.csv", *args)
        assert bad.exit_code == 2 and "--footprints" in bad.stderr
        assert "--method exact" in bad.stderr
    r = run("aggregate", tmp_path / "loc.csv", "--method", "exact", "--json")
    assert r.exit_code == 0 and _strict_json(r.stdout)["method"] == "exact"
    bad = run("aggregate", "--preset", "lobster", "--p-detect-prior", "1")
    assert bad.exit_code == 2 and "--p-detect-prior" in bad.stderr
