"""The catalogue of many surveys, against both back ends with the same tests: a GeoPackage file
and a real PostgreSQL + PostGIS server (a throw-away cluster, see ``postgres_url`` in
conftest.py).  Three simulated surveys of two sites in two years, run once per session."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import shapely

from conftest import TAXA  # shared by the export and catalogue tests
from reefcensus.catalogue import Catalogue, CatalogueError
from reefcensus.catalogue.runs import run_fingerprint
from reefcensus.errors import InputError

#: (site, year, seed, urchin density m^-2): two sites, two years, three surveys
SURVEYS = [("North Point", 2023, 1, 0.8), ("North Point", 2024, 2, 2.0), ("Kelp Bay", 2023, 3, 1.4)]


@pytest.fixture(scope="session")
def runs(tmp_path_factory) -> list[dict]:
    """Three tiny simulated surveys, each through ``reefcensus run``, with the true urchins as
    the 'manual' counts; the first names its site and date in survey.toml."""
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.pipeline.run import run_pipeline
    from reefcensus.simulate.world import simulate_world

    out = []
    root = tmp_path_factory.mktemp("catalogue-runs")
    for k, (site, year, seed, density) in enumerate(SURVEYS):
        world = simulate_world(
            root / f"world{k}",
            "tiny",
            seed=seed,
            show_progress=False,
            urchin_density_per_m2=density,
        )
        toml = Path(world["outputs"]["survey"])
        if k == 0:
            text = toml.read_text().replace(
                "[survey]\n", f'[survey]\nsite = "{site}"\ndate = {year}-11-14\n', 1
            )
            toml.write_text(text)
        detections = toml.parent / "truth" / "boxes_coco.json"
        if k == 2:  # reviewed detections: every third marked false (the annotation tool's points)
            from reefcensus.survey import read_annotations

            det = read_annotations(detections).table[["image_id", "u", "v", "label", "score"]]
            det["verified"] = ["false" if i % 3 == 0 else "true" for i in range(len(det))]
            detections = root / "reviewed.csv"
            det.to_csv(detections, index=False)
        cfg = PipelineConfig.model_validate(
            {
                "detections": {"path": str(detections)},
                "aggregate": {"default": "stationary"},
                "quadrats": {"grid_m": 1.0},
                "complexity": {"sizes_m": [0.5], "step_m": 0.1},
                "sdm": None,
                "export": {"taxa": TAXA},
            }
        )
        run_dir = root / f"run{k}"
        run_pipeline(toml, run_dir, cfg, show_progress=False)
        tracks = pd.read_csv(toml.parent / "truth" / "tracks.csv")
        manual = tracks[(tracks["label"] == "urchin") & tracks["timestamp"].isna()]
        manual_path = root / f"manual{k}.csv"
        manual[["x", "y", "label"]].to_csv(manual_path, index=False)
        out.append(
            {
                "dir": run_dir,
                "toml": toml,
                "site": site,
                "year": year,
                "manual": manual_path,
                # the first survey's site and year come from its survey.toml
                "args": {} if k == 0 else {"site": site, "year": year},
            }
        )
    return out


@contextmanager
def _empty_catalogue(kind: str, folder: Path, request):
    """A fresh, empty catalogue URL: a GeoPackage path, or a new database on the server."""
    if kind == "geopackage":
        yield str(folder / "catalogue.gpkg")
        return
    import psycopg
    import sqlalchemy as sa

    server = request.getfixturevalue("postgres_url")
    name = f"reefcensus_test_{os.getpid()}_{abs(hash(request.node.nodeid)) % 10**8}"
    admin = sa.make_url(server).set(drivername="postgresql")
    dsn = admin.render_as_string(hide_password=False)
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}"')
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield admin.set(database=name).render_as_string(hide_password=False)
    finally:
        with psycopg.connect(dsn, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=["geopackage", "postgis"])
def catalogue_url(request, tmp_path):
    """An empty catalogue on each back end, for the tests that change it."""
    with _empty_catalogue(request.param, tmp_path, request) as url:
        yield url


@pytest.fixture(scope="module", params=["geopackage", "postgis"])
def filled(request, runs, tmp_path_factory):
    """A catalogue on each back end holding the three surveys (with manual urchin counts),
    shared by the tests that only read it: ``(url, [add results])``."""
    with _empty_catalogue(request.param, tmp_path_factory.mktemp("filled"), request) as url:
        with Catalogue.open(url) as cat:
            added = add_all(cat, runs)
        yield url, added


def add_all(cat: Catalogue, runs: list[dict], *, manual: bool = True) -> list[dict]:
    return [cat.add(r["dir"], manual=r["manual"] if manual else None, **r["args"]) for r in runs]


def snapshot(cat: Catalogue) -> dict[str, list]:
    """Every row of every table (geometries as WKB), for before/after comparisons."""
    from reefcensus.catalogue.schema import TABLES

    out = {}
    for name, spec in TABLES.items():
        df = cat.table(name)
        if name == "surveys":
            df = df.drop(columns="added_at")
        if spec.geometry is not None:
            wkb = shapely.to_wkb(df.geometry.values)
            df = pd.DataFrame(df.drop(columns="geometry")).assign(geometry=wkb)
        out[name] = df.astype(object).where(df.notna(), None).values.tolist()
    return out


def hand_table(runs: list[dict]) -> pd.DataFrame:
    """The per-quadrat table assembled by hand from the runs' densities.csv files."""
    parts = []
    for r in runs:
        d = pd.read_csv(r["dir"] / "densities.csv", dtype={"quadrat_id": str})
        parts.append(d.assign(site=r["site"], year=r["year"]))
    return pd.concat(parts, ignore_index=True)


# --------------------------------------------------------------------------- adding, listing
def test_three_surveys_of_two_sites_in_two_years_go_in(runs, filled):
    from pyproj import CRS

    from reefcensus.crs import world_to_lonlat
    from reefcensus.survey import load_survey

    url, added = filled
    with Catalogue.open(url) as cat:
        assert [a["added"] for a in added] == [True, True, True]
        listed = cat.surveys()
        assert sorted(zip(listed["site"], listed["year"], strict=True)) == sorted(
            (r["site"], r["year"]) for r in runs
        )
        first = listed[listed["survey_id"] == added[0]["survey_id"]].iloc[0]
        assert first["date"] == "2023-11-14" and first["crs"] == "EPSG:32755"
        for a, r in zip(added, runs, strict=True):
            ind = pd.read_parquet(r["dir"] / "individuals.parquet")
            assert a["rows"]["individuals"] == len(ind)
            assert a["rows"]["detections"] == len(pd.read_parquet(r["dir"] / "detections.parquet"))
            # image footprints (cast at the add: stationary runs cast none), each holding its
            # vehicle's position (the camera looks down)
            images = load_survey(r["toml"]).images
            foot = cat.table("images", survey_id=a["survey_id"])
            assert 0 < a["rows"]["images"] == len(foot) <= len(images)
            f = foot.merge(images[["image_id", "x", "y"]], on="image_id")
            lon, lat = world_to_lonlat(f["x"], f["y"], CRS.from_epsg(32755))
            assert len(f) == len(foot) and shapely.contains_xy(f.geometry.values, lon, lat).all()
            row = listed[listed["survey_id"] == a["survey_id"]].iloc[0]
            assert row["individuals"] == ind["label"].value_counts().to_dict()
            rec = json.loads((r["dir"] / "run.json").read_text())
            (stored,) = [s for s in cat.survey_records() if s["survey_id"] == a["survey_id"]]
            assert stored["config"] == rec["config"] and stored["seed"] == rec["seed"]
            assert stored["versions"]["reefcensus"] == rec["versions"]["reefcensus"]
            assert stored["fingerprints"] == {k: v["fingerprint"] for k, v in rec["stages"].items()}
        # geometry in the catalogue's CRS (WGS84), the survey's coordinates kept
        ind = cat.table("individuals")
        assert ind.crs.to_epsg() == 4326
        lon, lat = world_to_lonlat(ind["x"], ind["y"], CRS.from_epsg(32755))
        assert np.allclose(ind.geometry.x, lon, atol=1e-9)
        assert np.allclose(ind.geometry.y, lat, atol=1e-9)


def test_densities_and_the_anova_equal_those_of_the_hand_assembled_table(runs, filled):
    from reefcensus.analyse.quadrats import anova_site_year, compare_counts, mean_se
    from reefcensus.catalogue.analysis import catalogue_stats

    hand = hand_table(runs)
    with Catalogue.open(filled[0]) as cat:
        table = cat.quadrat_table()
        summary = cat.density_summary()
        stats = catalogue_stats(cat)
    assert len(table) == len(hand)
    for label in ("urchin", "lobster"):
        h = hand[hand["label"] == label]
        expect = anova_site_year(h, "density_per_m2", "site", "year")
        # one site x year cell was not surveyed: the additive model
        assert expect.attrs["model"] == "y ~ C(site) + C(year)"
        got = pd.DataFrame(stats["labels"][label]["anova"]).set_index("term")
        assert stats["labels"][label]["anova_model"] == expect.attrs["model"]
        for col in ("sum_sq", "df", "F", "PR(>F)"):
            np.testing.assert_allclose(
                got[col].to_numpy(float), expect[col].to_numpy(float), rtol=1e-12, equal_nan=True
            )
        ms = mean_se(h, "density_per_m2", ["site", "year"])
        s = summary[summary["label"] == label].merge(ms, on=["site", "year"])
        assert len(s) == 3
        np.testing.assert_allclose(s["mean_x"], s["mean_y"], rtol=1e-12)
        np.testing.assert_allclose(s["se_x"], s["se_y"], rtol=1e-12)
        assert (s["low"] < s["mean_x"]).all() and (s["mean_x"] < s["high"]).all()
    # the urchins the simulator placed more densely are denser in the catalogue
    u = summary[summary["label"] == "urchin"].set_index(["site", "year"])["mean"]
    assert u[("North Point", 2024)] > u[("North Point", 2023)]
    # automated vs manual: the run's individuals against the true urchins per quadrat
    manual = []
    for r in runs:
        import geopandas as gpd

        from reefcensus.analyse.quadrats import count_in_quadrats

        q = gpd.read_file(r["dir"] / "quadrats.gpkg", layer="quadrats")
        manual.append(count_in_quadrats(q, pd.read_csv(r["manual"]))["count"])
    auto = hand[hand["label"] == "urchin"]["count"].to_numpy(float)
    expect = compare_counts(auto, np.concatenate(manual).astype(float))
    got = stats["labels"]["urchin"]["automated_vs_manual"]
    assert got["n"] == expect["n"] == len(auto)
    assert got["t"] == pytest.approx(expect["t"], rel=1e-9)
    assert "automated_vs_manual" not in stats["labels"]["lobster"]  # no manual lobsters


def test_adding_a_run_twice_changes_nothing(runs, catalogue_url):
    with Catalogue.open(catalogue_url) as cat:
        first = add_all(cat, runs[:2])
        before = snapshot(cat)
        again = cat.add(runs[1]["dir"], manual=runs[1]["manual"], **runs[1]["args"])
        assert again["added"] is False and again["survey_id"] == first[1]["survey_id"]
        assert snapshot(cat) == before
        with pytest.raises(CatalogueError, match=r"already survey .* remove it first"):
            cat.add(runs[1]["dir"], site="Elsewhere", year=2024)
        assert snapshot(cat) == before
    with Catalogue.open(catalogue_url) as cat:  # and across sessions
        assert cat.add(runs[0]["dir"], manual=runs[0]["manual"])["added"] is False
        assert snapshot(cat) == before


_ADD = """
import sys
from reefcensus.catalogue import Catalogue
cat = Catalogue.open(sys.argv[1])
cat.add(sys.argv[2], site=sys.argv[3], year=int(sys.argv[4]), show_progress=True)
print("committed", flush=True)
"""


def test_an_add_killed_halfway_leaves_the_catalogue_as_before(runs, catalogue_url):
    with Catalogue.open(catalogue_url) as cat:
        add_all(cat, runs[:2])
        before = snapshot(cat)
    r = runs[2]
    env = {**os.environ, "REEFCENSUS_CATALOGUE_TABLE_DELAY_S": "30", "COLUMNS": "200"}
    cmd = [sys.executable, "-c", _ADD, catalogue_url, str(r["dir"]), r["site"], str(r["year"])]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = []
        assert proc.stderr is not None
        # the survey row and its images are written, in the transaction, and the add waits
        # before the detections: killed there
        for line in proc.stderr:
            seen.append(line)
            if "images:" in line:
                break
        assert seen and "images:" in seen[-1], seen
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    with Catalogue.open(catalogue_url) as cat:
        assert snapshot(cat) == before
        done = cat.add(r["dir"], **r["args"])  # nothing is left locked or half-written
        assert done["added"] is True and len(cat.surveys()) == 3


def test_remove_takes_a_survey_and_all_its_rows(runs, catalogue_url):
    with Catalogue.open(catalogue_url) as cat:
        add_all(cat, runs[:1])
        alone = snapshot(cat)
        second = cat.add(runs[1]["dir"], manual=runs[1]["manual"], **runs[1]["args"])
        out = cat.remove(second["fingerprint"][:10])
        assert out["survey_id"] == second["survey_id"]
        assert out["rows"]["individuals"] == second["rows"]["individuals"]
        assert snapshot(cat) == alone
        with pytest.raises(CatalogueError, match="no survey 999"):
            cat.remove(999)


# --------------------------------------------------------------------------- queries
def test_individuals_inside_a_polygon_and_detections_by_verification(runs, filled):
    from pyproj import CRS

    url, added = filled
    with Catalogue.open(url) as cat:
        # a polygon over part of the plots, in the surveys' UTM zone
        ind0 = pd.read_parquet(runs[0]["dir"] / "individuals.parquet")
        x0, y0 = ind0["x"].min(), ind0["y"].min()
        poly = shapely.Polygon([(x0, y0), (x0 + 3, y0), (x0 + 1, y0 + 2.5), (x0, y0 + 2)])
        got = cat.individuals_within(poly, crs=CRS.from_epsg(32755))
        expect = set()
        for a, r in zip(added, runs, strict=True):
            ind = pd.read_parquet(r["dir"] / "individuals.parquet")
            inside = shapely.contains_xy(poly, ind["x"], ind["y"])
            expect |= {(a["survey_id"], int(i)) for i in ind.loc[inside, "individual_id"]}
        assert 0 < len(expect) < sum(a["rows"]["individuals"] for a in added)
        assert set(zip(got["survey_id"], got["individual_id"], strict=True)) == expect
        assert set(got["site"]) <= {"North Point", "Kelp Bay"}
        urchins = cat.individuals_within(poly, crs="EPSG:32755", label="urchin")
        assert set(urchins["label"]) == {"urchin"} and len(urchins) <= len(got)
        by = cat.detections_by_verification()
        for k, (a, r) in enumerate(zip(added, runs, strict=True)):
            det = pd.read_parquet(r["dir"] / "detections.parquet")
            n = by[by["survey_id"] == a["survey_id"]].set_index(["label", "verification"])["n"]
            if k < 2:  # not reviewed
                status = pd.Series("unverified", index=det.index)
            else:  # the third survey's detections were reviewed: every third one false
                status = det["verified"].map({"true": "verified", "false": "rejected"})
                assert set(status) == {"verified", "rejected"}
            expect = det.groupby([det["label"], status]).size()
            assert n.to_dict() == expect.to_dict()
        rejected = cat.detections_by_verification("rejected")
        assert set(rejected["survey_id"]) == {added[2]["survey_id"]}


def test_verification_status_comes_from_the_review_marks():
    from reefcensus.catalogue.runs import _verification

    det = pd.DataFrame({"verified": [True, False, None, True]})
    assert _verification(det).tolist() == ["verified", "rejected", "unverified", "verified"]
    det = pd.DataFrame({"verdict": ["false", "TRUE", None, "maybe"]})
    assert _verification(det).tolist() == ["rejected", "verified", "unverified", "unverified"]


# --------------------------------------------------------------------------- QGIS / GDAL
def test_layers_are_readable_by_gdal(filled):
    import pyogrio

    catalogue_url = filled[0]
    with Catalogue.open(catalogue_url) as cat:
        counts = {n: len(cat.table(n)) for n in ("surveys", "images", "individuals", "quadrats")}
        ind = cat.table("individuals")
    if not catalogue_url.startswith("postgresql"):
        layers = dict(pyogrio.list_layers(catalogue_url))
        assert layers["individuals"] == "Point" and layers["surveys"] == "Polygon"
        assert layers["densities"] is None  # an attribute table
        for name, n in counts.items():
            df = pyogrio.read_dataframe(catalogue_url, layer=name)
            assert len(df) == n and df.crs.to_epsg() == 4326, name
            info = pyogrio.read_info(catalogue_url, layer=name)
            assert info["capabilities"]["fast_spatial_filter"], name  # the R*Tree index
        x0, y0, x1, y1 = ind.total_bounds
        half = (x0, y0, (x0 + x1) / 2, y1)
        sub = pyogrio.read_dataframe(catalogue_url, layer="individuals", bbox=half)
        expect = ind.cx[half[0] : half[2], half[1] : half[3]]
        assert 0 < len(sub) == len(expect) < len(ind)
        return
    import sqlalchemy as sa

    u = sa.make_url(catalogue_url)
    pg = f"PG:host={u.host} port={u.port} dbname={u.database} user={u.username}"
    if shutil.which("ogrinfo") is None:
        if "PostgreSQL" not in pyogrio.list_drivers():
            pytest.skip("neither ogrinfo nor a GDAL with the PostgreSQL driver to check with")
        for name, n in counts.items():
            assert len(pyogrio.read_dataframe(pg, layer=name)) == n
        return
    for name, n in counts.items():
        out = subprocess.run(
            ["ogrinfo", "-ro", "-so", pg, name], capture_output=True, text=True, check=True
        ).stdout
        assert f"Feature Count: {n}" in out, out
        assert 'ID["EPSG",4326]' in out and "Geometry Column = geom" in out, out


# --------------------------------------------------------------------------- outputs
def test_darwin_core_archive_of_the_catalogue_reads_back_with_every_occurrence(
    runs, filled, tmp_path
):
    DwCAReader = pytest.importorskip("dwca.read").DwCAReader
    from reefcensus.catalogue.darwin_core import export_darwin_core
    from reefcensus.report.darwin_core import EMOF, OBIS_REQUIRED

    DWC = "http://rs.tdwg.org/dwc/terms/"
    url, added = filled
    with Catalogue.open(url) as cat:
        result = export_darwin_core(cat, tmp_path / "dwca.zip", navigation_accuracy_m=0.25)
    n_ind = sum(a["rows"]["individuals"] for a in added)
    assert result["events"] == 3 and result["occurrences"] == n_ind
    with DwCAReader(str(tmp_path / "dwca.zip")) as arch:
        assert arch.descriptor.core.type == DWC + "Event"
        events = list(arch)
        assert arch.metadata is not None
        occ = {e.id: [o.data for o in e.extensions if o.rowtype != EMOF] for e in events}
        mof = [o.data for e in events for o in e.extensions if o.rowtype == EMOF]
        data = {e.id: e.data for e in events}
    assert len(events) == 3 and sum(len(v) for v in occ.values()) == n_ind
    sites = sorted(d[DWC + "locality"] for d in data.values())
    assert sites == sorted(r["site"] for r in runs)
    for eid, rows in occ.items():
        ev = data[eid]
        assert ev[DWC + "samplingProtocol"] and "images" in ev[DWC + "samplingEffort"]
        assert float(ev[DWC + "sampleSizeValue"]) > 0
        footprint = shapely.wkt.loads(ev[DWC + "footprintWKT"])
        for row in rows:
            for term in OBIS_REQUIRED:
                assert row[DWC + term], term
            assert row[DWC + "occurrenceID"].startswith(eid + ":individual:")
            p = shapely.Point(
                float(row[DWC + "decimalLongitude"]), float(row[DWC + "decimalLatitude"])
            )
            assert footprint.buffer(1e-5).contains(p)
    ids = [r[DWC + "occurrenceID"] for rows in occ.values() for r in rows]
    assert len(set(ids)) == len(ids)
    # the sized individuals' eMoF rows (schema 2), as the run folders have their sizes
    sizes = [pd.read_parquet(r["dir"] / "individuals.parquet")["size_m"] for r in runs]
    sized = sorted(round(float(v), 4) for s in sizes for v in s if np.isfinite(v))
    assert result["measurements"] == len(mof) == len(sized) > 0
    assert sorted(float(m[DWC + "measurementValue"]) for m in mof) == sized
    assert {m[DWC + "occurrenceID"] for m in mof} <= set(ids)


def test_stats_outputs_and_the_report_show_each_site_over_the_years(filled, tmp_path):
    from reefcensus.catalogue.analysis import catalogue_stats, write_catalogue_report

    with Catalogue.open(filled[0]) as cat:
        stats = catalogue_stats(cat, label="urchin", output=tmp_path / "stats")
        page = write_catalogue_report(cat, tmp_path / "report").read_text()
    assert list(stats["labels"]) == ["urchin"]
    assert (tmp_path / "stats" / "trend_urchin.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "stats" / "anova_urchin.csv").exists()
    summary = pd.read_csv(tmp_path / "stats" / "summary.csv")
    assert len(summary) == 3 and set(summary["label"]) == {"urchin"}
    for site in ("North Point", "Kelp Bay"):
        assert site in page
    for label in ("urchin", "lobster"):
        assert f"series_{label}.png" in page
        assert (tmp_path / "report" / f"series_{label}.png").read_bytes()[:4] == b"\x89PNG"
    assert "95 % interval" in page


# --------------------------------------------------------------------------- bad input
def test_bad_catalogues_and_runs_are_refused_with_the_reason(runs, tmp_path, catalogue_url):
    with pytest.raises(CatalogueError, match=r"expected a GeoPackage path ending in \.gpkg"):
        Catalogue.open(tmp_path / "catalogue.txt")
    with pytest.raises(
        CatalogueError, match=r"cannot connect to postgresql://nobody@127\.0\.0\.1:1/x"
    ):
        Catalogue.open("postgresql://nobody@127.0.0.1:1/x").surveys()
    with Catalogue.open(catalogue_url) as cat:
        with pytest.raises(InputError, match=r"run\.json: file not found"):
            cat.add(tmp_path)
        with pytest.raises(InputError, match="no site"):
            cat.add(runs[1]["dir"])  # its survey.toml names no site
        bad = tmp_path / "manual.csv"
        bad.write_text("x,y,label\n1.0,oops,urchin\n")
        with pytest.raises(InputError, match=r"manual\.csv, line 2, field 'x/y'"):
            cat.add(runs[1]["dir"], site="A", year=2024, manual=bad)
        assert cat.surveys().empty
    with pytest.raises(CatalogueError, match="is in EPSG:4326, not EPSG:32755"):
        Catalogue.open(catalogue_url, crs="EPSG:32755")
    other = runs[0]["dir"] / "quadrats.gpkg"  # a GeoPackage, but not a catalogue
    before = other.read_bytes()
    with pytest.raises(CatalogueError, match="is not a reefcensus catalogue"):
        Catalogue.open(other)
    assert other.read_bytes() == before


def test_a_catalogue_in_a_projected_crs(runs, tmp_path):
    url = str(tmp_path / "utm.gpkg")
    with Catalogue.open(url, crs="EPSG:32755") as cat:
        cat.add(runs[2]["dir"], **runs[2]["args"])
        ind = cat.table("individuals")
    assert ind.crs.to_epsg() == 32755
    np.testing.assert_allclose(ind.geometry.x, ind["x"], atol=1e-6)
    with Catalogue.open(url) as cat:  # it keeps its CRS
        assert cat.crs.to_epsg() == 32755


# --------------------------------------------------------------------------- command line
def test_the_commands_add_list_query_stats_report_export_remove(runs, catalogue_url, tmp_path):
    from typer.testing import CliRunner

    from reefcensus.catalogue.analysis import catalogue_stats
    from reefcensus.cli import app

    runner = CliRunner()

    def cli(*args):
        r = runner.invoke(app, [str(a) for a in args])
        return r.exit_code, r.stdout, r.stderr

    c = ("--catalogue", catalogue_url)
    for r in runs:
        extra = [x for k, v in r["args"].items() for x in (f"--{k}", v)]
        code, out, err = cli("catalogue", "add", r["dir"], *extra, "--manual", r["manual"], *c)
        assert code == 0, err
        assert "added" in out
    code, out, _ = cli("catalogue", "add", runs[0]["dir"], *c, "--json")
    assert code == 0 and json.loads(out)["added"] is False
    code, out, _ = cli("catalogue", "list", *c, "--json")
    surveys = json.loads(out)["surveys"]
    assert code == 0 and len(surveys) == 3
    assert {(s["site"], s["year"]) for s in surveys} == {(r["site"], r["year"]) for r in runs}
    code, out, _ = cli("catalogue", "query", "densities", "--label", "urchin", *c, "--json")
    rows = json.loads(out)["rows"]
    assert code == 0 and len(rows) == 3 and all(r["low"] < r["mean"] < r["high"] for r in rows)
    code, out, _ = cli("catalogue", "query", "detections", "--verification", "unverified", *c)
    assert code == 0 and "unverified" in out
    ind = pd.read_parquet(runs[2]["dir"] / "individuals.parquet")
    box = shapely.box(*shapely.MultiPoint(ind[["x", "y"]].to_numpy()).bounds).buffer(0.01)
    code, out, _ = cli(
        "catalogue",
        "query",
        "individuals",
        "--polygon",
        box.wkt,
        "--crs",
        "EPSG:32755",
        *c,
        "--json",
    )
    assert code == 0 and len(json.loads(out)["rows"]) >= len(ind)
    code, out, _ = cli("stats", "--catalogue", catalogue_url, "-o", tmp_path / "s", "--json")
    assert code == 0
    got = json.loads(out)
    with Catalogue.open(catalogue_url) as cat:
        expect = catalogue_stats(cat)
    for label in ("urchin", "lobster"):
        assert got["labels"][label]["anova"] == expect["labels"][label]["anova"]
    assert (tmp_path / "s" / "trend_urchin.png").exists()
    code, out, _ = cli("report", "--catalogue", catalogue_url, "-o", tmp_path / "r")
    assert code == 0 and (tmp_path / "r" / "report.html").exists()
    code, out, _ = cli("catalogue", "export", "-o", tmp_path / "dwca.zip", *c, "--json")
    assert code == 0 and json.loads(out)["events"] == 3
    sid = surveys[0]["survey_id"]
    code, out, _ = cli("catalogue", "remove", sid, *c, "--json")
    assert code == 0 and json.loads(out)["survey_id"] == sid
    code, _, err = cli("catalogue", "remove", sid, *c)
    assert code == 2 and f"no survey '{sid}'" in err
    code, _, err = cli("catalogue", "list", "--catalogue", tmp_path / "none.gpkg")
    assert code == 2 and "does not exist" in err and not (tmp_path / "none.gpkg").exists()
    code, _, err = cli("stats")
    assert code == 2 and "--catalogue" in err


# --------------------------------------------------------------------------- reading a run
def test_a_run_folder_as_tables_complexity_and_cover_per_quadrat(runs, tmp_path):
    """Each complexity band's mean over a quadrat's cells (hand-computed from the raster),
    and the cover of a run that segmented (its cover_quadrats.csv) on the quadrats."""
    import geopandas as gpd
    import rasterio

    from reefcensus.catalogue.runs import read_run

    run = tmp_path / "run"
    shutil.copytree(runs[2]["dir"], run)
    q = gpd.read_file(run / "quadrats.gpkg", layer="quadrats")
    cover = pd.DataFrame(
        {"quadrat_id": q["quadrat_id"], "valid_pixels": 100, "cover": np.linspace(0, 1, len(q))}
    )
    cover.to_csv(run / "cover_quadrats.csv", index=False)
    tables = read_run(run, site="Kelp Bay", year=2023).tables
    got = tables["quadrats"].set_index("quadrat_id")["cover"]
    assert got.to_dict() == pytest.approx(cover.set_index("quadrat_id")["cover"].to_dict())
    cx = tables["complexity"]
    with rasterio.open(run / "complexity.tif") as ds:
        band = ds.read(1)
        rows, cols = np.indices(band.shape)
        xs, ys = rasterio.transform.xy(ds.transform, rows.ravel(), cols.ravel())
        metric = ds.descriptions[0]
    xs, ys, vals = np.asarray(xs), np.asarray(ys), band.ravel().astype(float)
    for quad in q.itertuples(index=False):
        inside = shapely.contains_xy(quad.geometry, xs, ys) & np.isfinite(vals)
        (value,) = cx[(cx["quadrat_id"] == quad.quadrat_id) & (cx["metric"] == metric)]["value"]
        assert value == pytest.approx(vals[inside].mean(), rel=1e-12), quad.quadrat_id


@pytest.fixture(scope="module")
def quick_runs(runs, tmp_path_factory) -> list[dict]:
    """Copies of the three runs with their image footprints cast into footprints.parquet
    (as a bayes run writes them, and run.json lists), so that an add reads the run folder
    alone and does not load the survey: the tests that add many times stay quick."""
    from reefcensus.localise.footprints import image_footprints
    from reefcensus.survey import load_survey

    root = tmp_path_factory.mktemp("quick-runs")
    out = []
    for k, r in enumerate(runs):
        run = root / f"run{k}"
        shutil.copytree(r["dir"], run)
        image_footprints(load_survey(r["toml"])).to_parquet(run / "footprints.parquet")
        _record(run, lambda d: d["stages"]["aggregate"]["outputs"].append("footprints.parquet"))
        out.append({**r, "dir": run})
    return out


# --------------------------------------------------------------------------- concurrency
#: one process imports what an add needs once, then forks one process per command line;
#: they wait for the go file and run their commands at once (each its stdout and stderr in
#: OUT/out<k>, OUT/err<k>); it prints their exit codes
_FORK_COMMANDS = """
import json, os, sys, time
import geoalchemy2, geopandas, psycopg, pyogrio, reefcensus.catalogue.store
from reefcensus.cli import main
folder, commands = sys.argv[1], json.loads(sys.argv[2])
go = os.path.join(folder, "go")
pids = []
for k, args in enumerate(commands):
    pid = os.fork()
    if pid == 0:
        for fd, name in ((1, "out"), (2, "err")):
            f = os.open(os.path.join(folder, f"{name}{k}"), os.O_WRONLY | os.O_CREAT, 0o644)
            os.dup2(f, fd)
        while not os.path.exists(go):
            time.sleep(0.001)
        sys.argv = ["reefcensus", *args]
        code = 0
        try:
            main()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else int(e.code is not None)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    pids.append(pid)
open(os.path.join(folder, "ready"), "w").close()
print(json.dumps([os.waitstatus_to_exitcode(os.waitpid(p, 0)[1]) for p in pids]))
"""


def run_at_once(commands: list[list[str]], folder: Path) -> list[tuple[int, str, str]]:
    """The ``reefcensus`` command lines, each in its own process, let go at once:
    ``[(exit code, stdout, stderr)]``."""
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-c", _FORK_COMMANDS, str(folder), json.dumps(commands)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (folder / "ready").exists() and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.01)
        (folder / "go").touch()
        out, err = proc.communicate(timeout=180)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    return [
        (code, (folder / f"out{k}").read_text(), (folder / f"err{k}").read_text())
        for k, code in enumerate(json.loads(out))
    ]


def _concurrent_adds(url: str, dirs: list[Path], folder: Path) -> list[tuple[int, dict, str]]:
    """``reefcensus catalogue add DIR --json`` for each of ``dirs`` at once:
    ``[(exit code, the JSON result or {}, stderr)]``."""
    commands = [
        ["catalogue", "add", str(d), "--site", "S", "--year", "2023", "-c", url, "--json"]
        for d in dirs
    ]
    return [
        (code, json.loads(out) if code == 0 else {}, err)
        for code, out, err in run_at_once(commands, folder / "procs")
    ]


@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing"])
def test_concurrent_adds_keep_each_run_exactly_once(quick_runs, catalogue_url, tmp_path, existing):
    """Six processes add at once: the three runs, each twice, into a catalogue that does not
    exist yet (they race to create it: the GeoPackage's layers, PostGIS's extension and
    tables) or into an existing one.  Every add succeeds and each run is there once."""
    if existing:
        Catalogue.open(catalogue_url).close()
    # the same runs under the same site and year: copies of the folders, so that each add
    # reads its own files
    dirs = []
    for k, r in enumerate(quick_runs * 2):
        d = tmp_path / f"run{k}"
        shutil.copytree(r["dir"], d)
        dirs.append(d)
    results = _concurrent_adds(catalogue_url, dirs, tmp_path)
    assert [code for code, _, _ in results] == [0] * 6, [e for _, _, e in results]
    assert all("Traceback" not in e for _, _, e in results)
    fps = [res["fingerprint"] for _, res, _ in results]
    assert sorted(res["added"] for _, res, _ in results) == [False] * 3 + [True] * 3
    expect = {}
    for r in quick_runs:
        record = json.loads((r["dir"] / "run.json").read_text())
        expect[run_fingerprint(record, r["dir"])[0]] = pd.read_parquet(
            r["dir"] / "individuals.parquet"
        )
    assert sorted(fps) == sorted([*expect] * 2)
    with Catalogue.open(catalogue_url) as cat:
        listed = cat.surveys()
        assert sorted(listed["fingerprint"]) == sorted(expect)  # each run exactly once
        for fp, ind in expect.items():  # and whole: every individual of it
            (row,) = listed[listed["fingerprint"] == fp].to_dict("records")
            assert row["individuals"] == ind["label"].value_counts().to_dict()


# --------------------------------------------------------------------------- damaged runs
def _cli(*args) -> tuple[int, str, str]:
    from typer.testing import CliRunner

    from reefcensus.cli import app

    r = CliRunner().invoke(app, [str(a) for a in args])
    return r.exit_code, r.stdout, r.stderr


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _record(run: Path, change) -> None:
    rec = json.loads((run / "run.json").read_text())
    change(rec)
    (run / "run.json").write_text(json.dumps(rec))


#: (what, the file the error must name, how the run folder is damaged)
DAMAGED = [
    (
        "truncated individuals",
        "individuals.parquet",
        lambda r: _truncate(r / "individuals.parquet"),
    ),
    (
        "garbage localised",
        "localised.parquet",
        lambda r: (r / "localised.parquet").write_bytes(b"PAR1 garbage" * 50),
    ),
    (
        "a count that is not a number",
        "densities.csv",
        lambda r: (r / "densities.csv").write_text(
            "quadrat_id,label,count,density_per_m2\nq1,urchin,many,0.5\n"
        ),
    ),
    (
        "densities without a column",
        "densities.csv",
        lambda r: (r / "densities.csv").write_text("quadrat_id,label\nq1,urchin\n"),
    ),
    (
        "densities cut mid-line",
        "densities.csv",
        lambda r: (r / "densities.csv").write_bytes((r / "densities.csv").read_bytes()[:-9]),
    ),
    (
        "densities cut at a line",
        "densities.csv",
        lambda r: (r / "densities.csv").write_text(
            "".join((r / "densities.csv").read_text().splitlines(keepends=True)[:-1])
        ),
    ),
    ("densities empty", "densities.csv", lambda r: (r / "densities.csv").write_text("")),
    (
        "a count changed",
        "densities.csv",
        lambda r: (r / "densities.csv").write_text(
            (r / "densities.csv").read_text().replace(",0,0.0,", ",5,5.0,", 1)
        ),
    ),
    (
        "stages as a list",
        "run.json",
        lambda r: _record(r, lambda d: d.update(stages=list(d["stages"]))),
    ),
    ("config a string", "run.json", lambda r: _record(r, lambda d: d.update(config="x"))),
    ("seed a string", "run.json", lambda r: _record(r, lambda d: d.update(seed="zero"))),
    ("run.json not JSON", "run.json", lambda r: (r / "run.json").write_text('{"stages": ')),
    ("no detections.parquet", "detections.parquet", lambda r: (r / "detections.parquet").unlink()),
    ("truncated complexity", "complexity.tif", lambda r: _truncate(r / "complexity.tif")),
    ("truncated quadrats", "quadrats.gpkg", lambda r: _truncate(r / "quadrats.gpkg")),
    (
        "truncated individuals layer",
        "individuals.gpkg",
        lambda r: _truncate(r / "individuals.gpkg"),
    ),
]


@pytest.mark.parametrize("name, culprit, damage", DAMAGED, ids=[d[0] for d in DAMAGED])
def test_a_damaged_run_is_refused_naming_the_file_and_creates_no_catalogue(
    quick_runs, tmp_path, name, culprit, damage
):
    run = tmp_path / "run"
    shutil.copytree(quick_runs[2]["dir"], run)
    damage(run)
    url = tmp_path / "catalogue.gpkg"
    code, out, err = _cli("catalogue", "add", run, "--site", "Kelp Bay", "--year", 2023, "-c", url)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), err
    assert str(run / culprit) in lines[0], lines[0]
    assert out == "" and not url.exists()  # nothing added, no catalogue made for it


def test_a_run_missing_a_file_is_not_added_under_the_whole_runs_fingerprint(
    runs, catalogue_url, tmp_path
):
    """A run without its detections.parquet was added with 0 detections under the intact
    run's fingerprint, and the intact run then refused as already there."""
    run = tmp_path / "run"
    shutil.copytree(runs[2]["dir"], run)
    (run / "detections.parquet").unlink()
    with Catalogue.open(catalogue_url) as cat:
        with pytest.raises(InputError, match=r"detections\.parquet: file not found"):
            cat.add(run, **runs[2]["args"])
        done = cat.add(runs[2]["dir"], **runs[2]["args"])
        assert done["added"] is True
        assert done["rows"]["detections"] == len(
            pd.read_parquet(runs[2]["dir"] / "detections.parquet")
        )


def test_bad_command_arguments_are_one_error_line(runs, catalogue_url, tmp_path):
    c = ("-c", catalogue_url)
    # a failed add (no site) makes no catalogue
    code, _, err = _cli("catalogue", "add", runs[1]["dir"], "-c", tmp_path / "new.gpkg")
    assert code == 2 and "no site" in err and not (tmp_path / "new.gpkg").exists()
    code, _, err = _cli(
        "catalogue", "add", runs[2]["dir"], *(f"--{k}={v}" for k, v in runs[2]["args"].items()), *c
    )
    assert code == 0, err
    with Catalogue.open(catalogue_url) as cat:
        before = snapshot(cat)
    box = "POLYGON ((0 0, 1 0, 1 1, 0 0))"
    for args, says in (
        (("query", "individuals", "--polygon", box, "--crs", "EPSG:99999999"), "EPSG:99999999"),
        (("remove", ""), "empty survey key"),
        (("remove", "  "), "empty survey key"),
        (("add", runs[0]["dir"], "--crs", "EPSG:99999999", "--site", "X"), "EPSG:99999999"),
    ):
        code, _, err = _cli("catalogue", *args, *c)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), err
        assert says in lines[0] and "Traceback" not in err
    with Catalogue.open(catalogue_url) as cat:
        assert snapshot(cat) == before


# --------------------------------------------------------------------------- property
#: examples of the property test below (derandomized: the same ones every run;
#: REEFCENSUS_FUZZ_RANDOM=1 draws new ones)
DAMAGE_EXAMPLES = int(os.environ.get("REEFCENSUS_DAMAGE_EXAMPLES", "30"))


@pytest.fixture(scope="module")
def damage_bench(runs, quick_runs, tmp_path_factory):
    """A run folder to damage (the third survey's, with footprints.parquet: no example loads
    the survey), a catalogue holding the two other surveys, and the rows the intact run
    adds."""
    root = tmp_path_factory.mktemp("damage")
    run = root / "run"
    shutil.copytree(quick_runs[2]["dir"], run)
    base = root / "base.gpkg"
    with Catalogue.open(base) as cat:
        add_all(cat, runs[:2], manual=False)
    trial = root / "trial.gpkg"
    shutil.copyfile(base, trial)
    code, out, err = _cli(
        "catalogue", "add", run, "--site", "K", "--year", 2023, "-c", trial, "--json"
    )
    assert code == 0, err
    return run, base, json.loads(out)["rows"]


def _wrong_types():
    from hypothesis import strategies as st

    return st.sampled_from([[], ["x"], "x", 7, 1.5, True, {}, {"a": 1}, None])


def _damage(data, run: Path) -> tuple[str, Path, bytes | None]:
    """Draw a file of ``run`` and a way to damage it; apply it.  Returns (how, the file,
    its bytes before: None when it was not there)."""
    from hypothesis import strategies as st

    names = sorted(p.name for p in run.iterdir() if p.is_file())
    path = run / data.draw(st.sampled_from(names), label="file")
    before = path.read_bytes()
    kinds = ["truncate", "flip", "delete"] + (["json type"] * 3 if path.name == "run.json" else [])
    how = data.draw(st.sampled_from(kinds), label="how")
    if how == "truncate":
        n = data.draw(st.integers(0, max(0, len(before) - 1)), label="keep bytes")
        path.write_bytes(before[:n])
    elif how == "flip":
        buf = bytearray(before)
        for _ in range(data.draw(st.integers(1, 4), label="flips")):
            at = data.draw(st.integers(0, len(buf) - 1), label="at")
            buf[at] ^= data.draw(st.integers(1, 255), label="xor")
        path.write_bytes(bytes(buf))
    elif how == "delete":
        path.unlink()
    else:  # a field of run.json (top level, a stage's record or one of its fields)
        rec = json.loads(before)
        stage = data.draw(st.sampled_from(sorted(rec["stages"])), label="stage")
        where = data.draw(
            st.sampled_from(
                [*(["top"] * 2), "stage", "stage.fingerprint", "stage.outputs", "versions"]
            ),
            label="where",
        )
        value = data.draw(_wrong_types(), label="value")
        if where == "top":
            key = data.draw(st.sampled_from(sorted(rec)), label="key")
            rec[key] = value
        elif where == "stage":
            rec["stages"][stage] = value
        elif where == "versions":
            rec["versions"]["reefcensus"] = value
        else:
            rec["stages"][stage][where.split(".")[1]] = value
        path.write_text(json.dumps(rec))
        how = f"json type ({where})"
    return how, path, before


def test_any_damage_to_a_run_is_refused_naming_the_file_or_the_whole_run_goes_in(damage_bench):
    """Each example damages one file of a run folder (truncated, bytes flipped, deleted, or a
    run.json field of the wrong type) and adds it to a catalogue: either the whole run goes
    in (every table's rows), or one ``error:`` line names the damaged file and the catalogue
    is byte for byte as it was.  Never a traceback, never part of a run."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    run, base, whole = damage_bench
    trial = base.with_name("example.gpkg")
    seen: dict[str, int] = {}

    @settings(
        max_examples=DAMAGE_EXAMPLES,
        deadline=None,
        database=None,
        derandomize=os.environ.get("REEFCENSUS_FUZZ_RANDOM") != "1",
        suppress_health_check=list(HealthCheck),
    )
    @given(st.data())
    def case(data) -> None:
        shutil.copyfile(base, trial)
        how, path, before = _damage(data, run)
        try:
            code, out, err = _cli(
                "catalogue", "add", run, "--site", "K", "--year", 2023, "-c", trial, "--json"
            )
        finally:
            path.write_bytes(before)
        assert "Traceback" not in err, err
        if code == 0:
            assert json.loads(out)["rows"] == whole, (how, path.name)
            seen["added whole"] = seen.get("added whole", 0) + 1
            return
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (how, err)
        assert str(path) in lines[0], (how, lines[0])
        assert trial.read_bytes() == base.read_bytes(), (how, path.name)
        seen["refused"] = seen.get("refused", 0) + 1
        seen[f"refused: {how.split(' (')[0]}"] = seen.get(f"refused: {how.split(' (')[0]}", 0) + 1

    case()
    print("damage examples:", json.dumps(seen, sort_keys=True))  # pytest -s shows the tally
    assert seen.get("refused", 0) > 0  # the examples damage what the catalogue reads


def test_a_user_who_may_not_create_postgis_is_told_in_one_line(request):
    """Without PostGIS in the database and without the right to create it, the first add
    says so in one line (the server's DETAIL/HINT lines left out) and creates nothing."""
    import psycopg
    import sqlalchemy as sa

    with _empty_catalogue("postgis", Path("."), request) as url:
        u = sa.make_url(url)
        role = f"reefcensus_user_{os.getpid()}"
        with psycopg.connect(u.render_as_string(hide_password=False), autocommit=True) as conn:
            conn.execute(f'DROP ROLE IF EXISTS "{role}"')
            conn.execute(f'CREATE ROLE "{role}" LOGIN')
            conn.execute(f'GRANT ALL ON DATABASE "{u.database}" TO "{role}"')
            conn.execute(f'GRANT ALL ON SCHEMA public TO "{role}"')
        try:
            code, _, err = _cli("catalogue", "list", "-c", u.set(username=role))
            assert code == 2 and "does not exist" in err
            with pytest.raises(CatalogueError) as exc:
                Catalogue.open(u.set(username=role).render_as_string(hide_password=False))
            text = str(exc.value)
            assert "\n" not in text and "ask the database owner" in text, text
            assert "permission denied to create extension" in text, text
            with psycopg.connect(u.render_as_string(hide_password=False)) as conn:
                assert conn.execute(
                    "SELECT count(*) FROM pg_extension WHERE extname = 'postgis'"
                ).fetchone() == (0,)
        finally:
            with psycopg.connect(u.render_as_string(hide_password=False), autocommit=True) as conn:
                conn.execute(f'DROP OWNED BY "{role}"')
                conn.execute(f'DROP ROLE IF EXISTS "{role}"')
