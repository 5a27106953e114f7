"""The report of a run (issue 28, item 4): the command it prints repeats the run, the density
to quote, quadrats.gpkg with its densities, tracks of mobile labels only, the individuals
per label, and, in a real browser at 420 px, every interval visible and the per-quadrat
table sortable."""

import html as html_lib
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.report.html import sig
from reefcensus.pipeline.run import run_pipeline


@pytest.fixture(scope="module")
def run(world, tmp_path_factory):
    folder = Path(world["outputs"]["survey"]).parent
    cfg = PipelineConfig.model_validate(
        {
            "detections": {"path": str(folder / "truth" / "boxes_coco.json")},
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "bayes"}},
            "quadrats": {"grid_m": 1.0},
            "complexity": {"sizes_m": [0.3, 0.6], "step_m": 0.05},
            "sdm": {"label": "urchin"},
        }
    )
    out = tmp_path_factory.mktemp("report") / "run"
    record = run_pipeline(world["outputs"]["survey"], out, cfg, show_progress=False)
    return out, record


def _text(out: Path) -> str:
    return html_lib.unescape(re.sub(r"<[^>]+>", "", (out / "report.html").read_text()))


def test_sig_gives_two_significant_digits():
    assert [sig(v) for v in (0.0812, 0.49, 0.0600, 0.1, 12.3, 9.87, 0.0, None)] == [
        "0.081",
        "0.49",
        "0.060",
        "0.10",
        "12",
        "9.9",
        "0",
        "–",
    ]


@pytest.mark.long  # a second whole run, in a new process
def test_the_printed_command_repeats_the_run(run):
    """The "To repeat this run" command, typed as printed in the run folder, makes a new run
    whose every output is byte-identical (run.json aside: it holds times)."""
    out, _ = run
    page = (out / "report.html").read_text()
    commands = [
        html_lib.unescape(c) for c in re.findall(r"<pre>(reefcensus run [^<]*)</pre>", page)
    ]
    assert len(commands) == 1, commands
    argv = shlex.split(commands[0])
    assert argv[3:] == ["--config", "pipeline.toml", "-o", "../repeat-of-this-run"]
    subprocess.run(
        [sys.executable, "-m", "reefcensus", *argv[1:]],
        cwd=out,
        check=True,
        capture_output=True,
    )
    again = out.parent / "repeat-of-this-run"
    names = sorted(p.name for p in out.iterdir() if p.is_file() and p.name != "run.json")
    assert names == sorted(p.name for p in again.iterdir() if p.is_file() and p.name != "run.json")
    assert [n for n in names if (out / n).read_bytes() != (again / n).read_bytes()] == []


def test_one_density_to_quote_in_the_summary(run):
    """The summary quotes one density per label, the abundance estimate over the area
    surveyed, to two significant digits, and the density section says why."""
    out, record = run
    text = _text(out)
    area = record["stages"]["quadrats"]["valid_area_m2"]
    summary = text[text.index("When") : text.index("Abundance")]
    for label, a in record["abundance"].items():
        quoted = f"{label} {sig(a['estimate'] / area)} per m² (95 % {sig(a['low'] / area)}–"
        assert quoted in summary, (quoted, summary)
        assert summary.count(f"{label} ") >= 1
    assert "The density to quote" in text and "the t interval of the quadrat mean" in text


def test_quadrats_gpkg_carries_the_densities(run):
    """Layer ``densities`` of quadrats.gpkg: each quadrat's polygon with each label's count
    and density, the same numbers as densities.csv."""
    import geopandas as gpd

    out, _ = run
    layer = gpd.read_file(out / "quadrats.gpkg", layer="densities")
    quadrats = gpd.read_file(out / "quadrats.gpkg", layer="quadrats")
    d = pd.read_csv(out / "densities.csv")
    assert len(layer) == len(quadrats) and layer.geometry.equals(quadrats.geometry)
    for label, g in d.groupby("label"):
        by_id = layer.set_index("quadrat_id")
        g = g.set_index("quadrat_id")
        assert (by_id.loc[g.index, f"{label}_count"] == g["count"]).all()
        assert (by_id.loc[g.index, f"{label}_per_m2"] - g["density_per_m2"]).abs().max() < 1e-12


def test_tracks_only_for_mobile_labels(run):
    """The stationary urchins get no track (their detections are one place); lobsters seen
    more than once do."""
    import geopandas as gpd
    import pyogrio

    out, _ = run
    ind = pd.read_parquet(out / "individuals.parquet")
    assert (ind.loc[ind["label"] == "urchin", "n_detections"] > 1).any()  # would have made one
    layers = dict(pyogrio.list_layers(out / "individuals.gpkg"))
    seen_twice = ind[(ind["label"] == "lobster") & (ind["n_detections"] > 1)]
    if len(seen_twice):
        tracks = gpd.read_file(out / "individuals.gpkg", layer="tracks")
        assert set(tracks["label"]) == {"lobster"}
        assert len(tracks) == len(seen_twice)
    else:
        assert "tracks" not in layers


def test_individuals_per_label_and_the_methods(run):
    """A map per label of individuals with ids and p_real; the methods name the navigation
    format, the calibration and the images' overlap."""
    out, record = run
    page = (out / "report.html").read_text()
    text = _text(out)
    for label in record["abundance"]:
        assert f"fig_individuals_{label}.png" in page and (out / f"fig_individuals_{label}.png")
    assert "coloured by p_real" in text
    assert re.search(r"navigation: \S+ \(format \w+", text), text
    assert re.search(r"calibration of camera \w+: \S+ \(format \w+", text)
    m = re.search(r"image overlap: median (\d+)% of an image's ground", text)
    assert m is not None and 0 < int(m.group(1)) < 100


CHROMIUM = "/usr/bin/chromium"


def test_intervals_visible_and_the_table_sorts_at_420_px(run):
    """In headless Chromium at 420 px: every cell of the stacked tables (the abundance and
    density intervals) lies inside the screen, and a click on a header of the per-quadrat
    table sorts its rows by that column (again: the other way)."""
    import shutil

    chromium = shutil.which("chromium") or CHROMIUM
    if not Path(chromium).exists():
        pytest.skip("Debian chromium is not installed (make test installs it where it can)")
    pytest.importorskip("playwright")
    from playwright.sync_api import sync_playwright

    out, _ = run
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=chromium, args=["--headless", "--no-sandbox", "--disable-gpu"]
        )
        page = browser.new_context(viewport={"width": 420, "height": 800}).new_page()
        page.goto((out / "report.html").as_uri(), wait_until="load")
        cells = page.evaluate(
            "[...document.querySelectorAll('table.stack td')].map(td => {"
            " const r = td.getBoundingClientRect();"
            " return [td.dataset.label, td.textContent, r.left, r.right]; })"
        )
        page.click("details summary")
        column = page.evaluate(
            "[...document.querySelectorAll('table.sortable th')].findIndex(th =>"
            " th.textContent.includes('per m²'))"
        )
        th = page.locator("table.sortable th").nth(column)

        def values() -> list[float]:
            return page.evaluate(
                f"[...document.querySelector('table.sortable').tBodies[0].rows]"
                f".map(r => parseFloat(r.cells[{column}].textContent))"
            )

        before = values()
        th.click()
        up = values()
        th.click()
        down = values()
        browser.close()
    intervals = [c for c in cells if "interval" in (c[0] or "") or "CI" in (c[0] or "")]
    assert intervals, cells
    assert [c for c in cells if c[2] < 0 or c[3] > 420] == []
    assert column > 0 and len(before) > 2
    assert up == sorted(before) and down == sorted(before, reverse=True)
