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

from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.run import run_pipeline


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
    from reefcensus.pipeline.report.context import truth_counts

    _, record = serial_run
    truth = truth_counts(Path(world["outputs"]["survey"]).parent)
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


@pytest.mark.long  # kills and reruns the pipeline: make test-long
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


@pytest.mark.long  # the pipeline on a dask cluster: make test-long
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
    # found before stage 1, naming the key and the detector's labels
    with pytest.raises(ReefcensusError, match=r"image_labels'.*'octopus'.*\['lobster', 'urchin'\]"):
        run_pipeline(world["outputs"]["survey"], tmp_path / "b", cfg, show_progress=False)


@pytest.mark.long  # the detector pipeline on a dask cluster: make test-long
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


def test_report_pipeline_toml_repeats_the_run(serial_run):
    """The settings written beside the report read back as the run's own (issue 17: a reader
    can repeat the analysis from the page)."""
    from reefcensus.pipeline.config import load_pipeline_config

    out, record = serial_run
    cfg, _ = load_pipeline_config(out / "pipeline.toml")
    assert cfg.model_dump(mode="json") == record["config"]
    page = (out / "report.html").read_text()
    assert "--config pipeline.toml" in page and "href='pipeline.toml'" in page


def test_report_gives_methods_intervals_and_caveats(detector_run):
    """Every abundance has an interval, computed as the page says; densities have CIs; the
    caveats name what was set aside; the methods hold the settings that made the counts."""
    import html as html_lib
    import re

    from reefcensus.pipeline.report.html import sig
    from reefcensus.stats import mean_interval

    out, record = detector_run
    page = html_lib.unescape(re.sub(r"<[^>]+>", "", (out / "report.html").read_text()))
    run = json.loads((out / "run.json").read_text())
    cfg = record["config"]
    # methods and parameters
    for text in (
        "Methods and parameters",
        f"score threshold: {cfg['detections']['score_threshold']:g}",
        "EPSG:32755",
        f"sha256 {record['stages']['detections']['checkpoint_sha256']}",
        f"{cfg['quadrats']['grid_m']:g} m squares",
        f"detections within {cfg['aggregate']['stationary_radius_m']:g} m are one",
        run["versions"]["numpy"],
    ):
        assert text in page, text
    area = record["stages"]["quadrats"]["valid_area_m2"]
    assert f"{area:.1f} m²" in page
    # urchins (stationary, in the mosaic): the detector's measured rates say what it means
    m = run["validation"]["by_label"]["urchin"]
    assert m["true_positives"] + m["false_positives"] == m["detections"]
    assert f"found {m['true_positives']} of {m['truth']} true individuals" in page
    if m["true_positives"] == 0:  # the tiny world's detector finds no real urchin
        assert f"matched none of the {m['truth']} true urchins" in page
    for s in record["summary"].values():
        if s["method"] != "stationary":  # exact: no interval of its own, so the count's
            assert "exact Poisson 95 % interval of the count" in page
            assert f"σ² {cfg['aggregate']['sigma2_m2_per_s']:g} m² s⁻¹" in page
    assert str(record["stages"]["detections"]["checkpoint"]) not in page  # a hash, no path
    assert re.search(r"<td class='n'[^>]*>–</td>", (out / "report.html").read_text()) is None
    assert set(run["abundance"]) == set(record["summary"])  # and the same in run.json
    assert all(a["low"] <= a["count"] <= a["high"] for a in run["abundance"].values())
    # density: the t interval of the quadrat densities
    d = pd.read_csv(out / "densities.csv")
    r = mean_interval(d.loc[d["label"] == "urchin", "density_per_m2"])
    assert f"{sig(r['low'])} – {sig(r['high'])}" in page
    for label in d["label"].unique():
        assert f"fig_density_{label}.png" in page and (out / f"fig_density_{label}.png").exists()
    # caveats: the rejected urchins in raw images, in plain words, with their number
    rej = pd.read_csv(out / "detections_rejected.csv")
    n_urchin_images = int(((rej["label"] == "urchin") & (rej["source"] == "image")).sum())
    if n_urchin_images:
        assert f"{n_urchin_images} urchin detections in the raw images were set aside" in page
    assert "bundled 'demo' checkpoint, trained on simulated surveys" in page
    assert "recall" in page and "precision" in page
    # the detector's scores, with the threshold they were kept at
    assert "fig_scores.png" in (out / "report.html").read_text()
    assert f"and the score threshold {cfg['detections']['score_threshold']:g}" in page


CHROMIUM = "/usr/bin/chromium"


@pytest.mark.parametrize("which", ["serial_run", "detector_run"])
def test_report_in_a_real_browser(which, request):
    """The report in headless Chromium, served over HTTP: no console error, every image
    loads, every link resolves, every figure has a caption, and the page fits a 420 px
    phone screen without scrolling sideways."""
    import shutil
    import threading
    from functools import partial
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    chromium = shutil.which("chromium") or CHROMIUM
    if not Path(chromium).exists():
        pytest.skip("Debian chromium is not installed (make test installs it where it can)")
    pytest.importorskip("playwright")
    from playwright.sync_api import sync_playwright

    out, _ = request.getfixturevalue(which)

    class Quiet(SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), partial(Quiet, directory=str(out)))
    threading.Thread(target=httpd.serve_forever, args=(0.05,), daemon=True).start()
    url = f"http://127.0.0.1:{httpd.server_address[1]}/report.html"
    errors: list[str] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=chromium, args=["--headless", "--no-sandbox", "--disable-gpu"]
            )
            page = browser.new_context(viewport={"width": 420, "height": 800}).new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("response", lambda r: errors.append(r.url) if r.status >= 400 else None)
            page.on("requestfailed", lambda r: errors.append(r.url))
            page.goto(url, wait_until="load")
            widths = page.evaluate(
                "[document.body.scrollWidth, document.documentElement.scrollWidth]"
            )
            images = page.evaluate(
                "[...document.images].map(i => [i.getAttribute('src'), i.naturalWidth,"
                " !!i.closest('figure'), i.closest('figure') &&"
                " (i.closest('figure').querySelector('figcaption') || {}).textContent])"
            )
            links = page.evaluate("[...document.links].map(a => a.getAttribute('href'))")
            figures = page.evaluate(
                "[...document.querySelectorAll('figure')].map(f =>"
                " (f.querySelector('figcaption') || {textContent: ''}).textContent.trim())"
            )
            viewport = page.evaluate(
                "document.querySelector('meta[name=viewport]').getAttribute('content')"
            )
            status = {h: page.request.get(url.rsplit("/", 1)[0] + "/" + h).status for h in links}
            browser.close()
    finally:
        httpd.shutdown()
        httpd.server_close()
    assert errors == []
    assert widths[0] <= 420 and widths[1] <= 420, widths
    assert "width=device-width" in viewport
    assert len(images) >= 8
    assert [src for src, w, in_fig, cap in images if w == 0 or not in_fig or not cap] == []
    assert figures and all(figures)
    assert all(not h.startswith(("/", "http", "file:")) for h in links)  # relative links
    assert {h: s for h, s in status.items() if s != 200} == {}
    on_disk = {p.name for p in out.iterdir() if p.is_file()}
    assert on_disk <= set(links), on_disk - set(links)  # every output file is linked
    for name in ("quadrats.gpkg", "densities.csv", "complexity.tif", "individuals.gpkg"):
        assert name in links


def test_report_corrects_a_mosaic_count_by_the_measured_rates():
    """A label counted in the mosaic with a measured precision and recall gets the corrected
    estimate and interval of reefcensus.stats.corrected_count; the bayes label keeps its
    posterior interval; a label nobody measured gets the count's Poisson interval."""
    from reefcensus.pipeline.report.sections.abundance import abundance_rows
    from reefcensus.stats import corrected_count, poisson_interval

    by_label = {
        "urchin": {"method": "stationary", "abundance": 49},
        "lobster": {
            "method": "bayes",
            "abundance": 7,
            "abundance_mean": 7.3,
            "abundance_low_95": 6,
            "abundance_high_95": 10,
        },
        "clam": {"method": "stationary", "abundance": 10},
    }
    measured = {
        "urchin": {
            "source": "mosaic",
            "detections": 51,
            "true_positives": 46,
            "false_positives": 5,
            "truth": 50,
            "false_negatives": 4,
        }
    }
    rows = {r["label"]: r for r in abundance_rows(by_label, measured, 100.0, 0)}
    c = corrected_count(49, true_positives=46, false_positives=5, false_negatives=4, seed=0)
    u = rows["urchin"]
    assert (u["estimate"], u["low"], u["high"]) == (c["estimate"], c["low"], c["high"])
    assert u["estimate"] == pytest.approx(49 * (46 / 51) / (46 / 50))
    assert u["low"] <= 50 <= u["high"]  # the simulated truth behind these numbers
    assert u["density"] == pytest.approx(u["estimate"] / 100.0)
    assert (rows["lobster"]["low"], rows["lobster"]["high"]) == (6.0, 10.0)
    assert (rows["clam"]["low"], rows["clam"]["high"]) == poisson_interval(10)
    assert "Poisson" in rows["clam"]["how"] and "precision 0.902" in u["how"]


def test_fallbacks_and_skips_are_said_and_recorded(world, tmp_path, capsys):
    """A survey without a mesh is localised on a flat seafloor: one line on stderr and a
    note in run.json (the report lists them), as for every stage skipped."""
    import tomllib

    import tomli_w

    folder = Path(world["outputs"]["survey"]).parent
    doc = tomllib.loads((folder / "survey.toml").read_text())
    del doc["survey"]["mesh"]
    for section, key in (("survey", "mosaic"), ("survey", "dem"), ("navigation", "path")):
        doc[section][key] = str(folder / doc[section][key])  # the shared world stays as it is
    doc["images"]["directory"] = str(folder / doc["images"]["directory"])
    for cam in doc["cameras"]:
        cam["calibration"] = str(folder / cam["calibration"])
    no_mesh = tmp_path / "survey-no-mesh.toml"
    no_mesh.write_text(tomli_w.dumps(doc))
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
    page = (tmp_path / "run" / "report.html").read_text()  # and the report's caveats say so
    caveats = page.split("id='caveats'")[1].split("<h2")[0]
    assert "Fallback in localise: the survey has no mesh" in caveats
    assert "Stage segment skipped: no [segment] checkpoint" in caveats


def _burrows(ctx) -> dict:
    """A toy stage: octopus burrows 'counted' as the survey's images with an even index."""
    n = int((ctx.survey.images.reset_index().index % 2 == 0).sum())
    ctx.write_csv(pd.DataFrame({"burrows": [n]}), ctx.out / "burrows.csv")
    return {"rows_in": n, "rows_out": n, "rejected": 0, "burrows": n}


def test_a_new_stage_and_a_new_section_are_one_line_each(serial_run, world, tmp_path):
    """Issue 30: a stage is its module and one line in the list of stages (its outputs'
    descriptions reach the report's list of files, its methods text the methods, and the
    report reads it without being told); a report section is its module and one line in the
    list of sections."""
    import shutil

    from reefcensus.pipeline.report import ReportContext, Section, write_report
    from reefcensus.pipeline.report.sections import SECTIONS
    from reefcensus.pipeline.stage import Methods, Stage
    from reefcensus.pipeline.stages import STAGES
    from reefcensus.survey import load_survey

    burrows = Stage(
        name="burrows",
        run=_burrows,
        config=lambda cfg: {},
        outputs={"burrows.csv": "octopus burrows counted by hand"},
        methods=Methods(
            "Analysis",
            lambda ctx: [("burrows", f"{ctx.record('burrows')['burrows']} burrows by hand")],
        ),
    )
    stages = [*STAGES[:-1], burrows, STAGES[-1]]  # the one line in STAGES
    out = tmp_path / "run"
    shutil.copytree(serial_run[0], out)
    survey_toml = world["outputs"]["survey"]
    record = run_pipeline(survey_toml, out, config(world), show_progress=False, stages=stages)
    st = record["stages"]
    n = st["burrows"]["burrows"]
    assert n == (len(load_survey(survey_toml).images) + 1) // 2 > 0
    # nothing else recomputed
    assert all(info["resumed"] for name, info in st.items() if name not in ("burrows", "report"))
    assert st["report"]["recomputed"] == "upstream stage(s) burrows changed"
    assert "burrows" in st["report"]["fingerprint_parts"]["upstream"]
    page = (out / "report.html").read_text()
    files = page.split("id='files'")[1]
    assert "<a href='burrows.csv'>burrows.csv</a></td><td>octopus burrows counted" in files
    methods = page.split("id='methods'")[1].split("<h2")[0]
    analysis = methods.split("<h3>Analysis</h3>")[1].split("<h3>")[0]
    assert f"<li><b>burrows</b>: {n} burrows by hand</li>" in analysis
    assert "m squares on a regular grid" in analysis  # beside the quadrats stage's own text

    # a section: its module (here a function) and one line in the list of sections
    survey = load_survey(survey_toml)
    ctx = ReportContext(
        out=out,
        survey=survey,
        survey_toml=Path(survey_toml),
        config=config(world),
        records=st,
        stages=tuple(stages),
    )
    gone = Section(name="nothing", title="Nothing here", render=lambda ctx: None)
    toy = Section(
        name="burrows",
        title="Burrows",
        render=lambda ctx: (
            f"<p>{ctx.record('burrows')['burrows']} burrows in {ctx.survey.name}</p>"
        ),
    )
    result = write_report(ctx, [*SECTIONS[:-1], toy, gone, SECTIONS[-1]])
    page = result.path.read_text()
    assert f"<h2 id='burrows'>Burrows</h2><p>{n} burrows in {survey.name}</p>" in page
    assert page.index("id='burrows'") > page.index("id='methods'")
    assert page.index("id='burrows'") < page.index("id='files'")
    assert "Nothing here" not in page
    assert set(result.record["abundance"]) == set(st["aggregate"]["by_label"])


def test_every_output_file_is_described_by_its_stage(serial_run):
    """The report's list of files takes each file's description from the stage that wrote
    it (``Stage.outputs``): every stage output in the run folder has its own words."""
    import html

    from reefcensus.pipeline.stages import STAGES

    out, _ = serial_run
    files = (out / "report.html").read_text().split("id='files'")[1]
    written = 0
    for stage in STAGES:
        assert stage.outputs and all(stage.outputs.values()), stage.name
        for name, what in stage.outputs.items():
            if (out / name).exists():
                written += 1
                assert f"<a href='{name}'>{name}</a></td><td>{html.escape(what)}</td>" in files
    assert written >= 10
    assert "the run record: settings, package versions" in files  # run.json, the runner's
