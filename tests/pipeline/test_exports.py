"""Exports other tools can trust (issue 20): each checked with an independent reader --
pycocotools for COCO, a VIAME parser written from the documented column order, pyarrow for
the Parquet schemas, python-dwca-reader for the Darwin Core Archive."""

from __future__ import annotations

import contextlib
import io
import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from conftest import TAXA  # shared by the export and catalogue tests
from reefcensus.formats import read_annotations
from reefcensus.formats.coco import read_coco_images, write_coco
from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.run import run_pipeline
from reefcensus.report.writers import write_parquet
from reefcensus.survey import load_survey

NAV_ACCURACY_M = 0.25


def coco_ap(truth_path: Path, annotations: list[dict]) -> float:
    """AP@[.5:.95] of ``annotations`` against a COCO truth file, with the ids as written."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(truth_path))
        ev = COCOeval(gt, gt.loadRes(annotations), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return float(ev.stats[0])


@pytest.fixture(scope="module")
def truth(world) -> Path:
    return Path(world["outputs"]["truth"]) / "boxes_coco.json"


@pytest.fixture(scope="module")
def run(world, truth, tmp_path_factory) -> Path:
    """A run on the truth boxes with every export."""
    out = tmp_path_factory.mktemp("run")
    cfg = PipelineConfig.model_validate(
        {
            "detections": {"path": str(truth)},
            "aggregate": {"methods": {"urchin": "stationary", "lobster": "exact"}},
            "quadrats": {"grid_m": 1.0},
            "complexity": {"sizes_m": [0.6], "step_m": 0.1},
            "sdm": None,
            "export": {
                "formats": ["coco", "viame", "dwc"],
                "taxa": TAXA,
                "navigation_accuracy_m": NAV_ACCURACY_M,
            },
        }
    )
    run_pipeline(world["outputs"]["survey"], out, cfg, show_progress=False)
    return out


# --------------------------------------------------------------------------- COCO
def test_coco_export_of_a_coco_file_evaluates_against_it_at_ap_1(truth, tmp_path):
    r = read_annotations(truth)
    out = write_coco(r.table, tmp_path / "out.json", images=read_coco_images(truth))
    doc, src = json.loads(out.read_text()), json.loads(truth.read_text())
    assert coco_ap(truth, doc["annotations"]) == pytest.approx(1.0)
    assert doc["categories"] == src["categories"]  # urchin 1, lobster 2, as in the source
    assert doc["images"] == src["images"]  # every image, with or without boxes, with sizes
    # without the source's images, the sizes come from the table and ids are still kept
    alone = json.loads(write_coco(r.table, tmp_path / "b.json").read_text())
    assert coco_ap(truth, alone["annotations"]) == pytest.approx(1.0)
    assert all({"width", "height"} <= set(im) for im in alone["images"])


def test_run_exports_coco_with_every_survey_image(run, truth, world):
    doc = json.loads((run / "coco.json").read_text())
    survey = load_survey(world["outputs"]["survey"])
    src = json.loads(truth.read_text())
    assert coco_ap(truth, doc["annotations"]) == pytest.approx(1.0)
    assert {c["name"]: c["id"] for c in doc["categories"]} == {"urchin": 1, "lobster": 2}
    assert len(doc["images"]) == len(survey.images) == len(src["images"])
    cam = next(iter(survey.cameras.values()))
    assert {(im["width"], im["height"]) for im in doc["images"]} == {(cam.width, cam.height)}
    assert {im["id"]: im["file_name"] for im in doc["images"]} == {
        im["id"]: im["file_name"] for im in src["images"]
    }


# --------------------------------------------------------------------------- VIAME
def parse_viame(path: Path) -> pd.DataFrame:
    """VIAME CSV by its documented columns: 1 track id, 2 image, 3 frame, 4-7 TL_x TL_y
    BR_x BR_y, 8 confidence, 9 length, then species/confidence pairs; '#' lines are
    comments."""
    rows = []
    for line in path.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        c = line.split(",")
        rows.append(
            {
                "track": int(c[0]),
                "image": c[1],
                "frame": int(c[2]),
                "box": tuple(float(v) for v in c[3:7]),
                "species": c[9],
            }
        )
    return pd.DataFrame(rows)


def test_viame_frames_are_survey_indices_and_tracks_are_individuals(run, world):
    v = parse_viame(run / "viame.csv")
    survey = load_survey(world["outputs"]["survey"])
    index = {p: k for k, p in enumerate(survey.images["path"].astype(str))}
    assert len(v) > 0
    assert (v["frame"] == v["image"].map(index)).all()
    assert v["frame"].nunique() < len(survey.images)  # not every image: a real check
    det = pd.read_parquet(run / "detections.parquet")
    ind = pd.read_parquet(run / "individuals.parquet")
    owner = {int(d): int(r.individual_id) for r in ind.itertuples() for d in r.detection_ids}
    det["track"] = det["detection_id"].map(owner)
    det["image"] = det["image_id"].map(survey.images.set_index("image_id")["path"])
    det["box"] = [tuple(np.round(b + 0.5, 3)) for b in det[["xmin", "ymin", "xmax", "ymax"]].values]
    merged = v.merge(det, on=["image", "box"], suffixes=("", "_pipeline"))
    assert len(merged) == len(v)
    assert (merged["track"] == merged["track_pipeline"]).all()
    assert (merged["species"] == merged["label"]).all()
    assert len(v) == det["track"].notna().sum()


# --------------------------------------------------------------------------- Parquet
def test_run_parquet_tables_have_concrete_types(run):
    for name in ("detections", "localised", "individuals"):
        schema = pq.read_schema(run / f"{name}.parquet")
        nulls = [f.name for f in schema if pa.types.is_null(f.type)]
        assert not nulls, (name, nulls)
    det = pq.read_schema(run / "detections.parquet")
    assert det.field("tile_id").type == pa.string()  # all null here: raw-image detections
    assert det.field("detection_id").type == pa.int64()
    ind = pq.read_schema(run / "individuals.parquet")
    assert ind.field("detection_ids").type == pa.list_(pa.int64())


def test_an_empty_table_keeps_its_schema(tmp_path):
    from reefcensus.report.schemas import SCHEMAS

    cols = {c: pd.Series([], dtype=object) for c, _ in SCHEMAS["detections"]}
    empty = pd.DataFrame(cols | {"extra": pd.Series([], dtype=object)})
    schema = pq.read_schema(write_parquet(empty, tmp_path / "d.parquet", table="detections"))
    assert [(f.name, f.type) for f in schema][:-1] == SCHEMAS["detections"]
    assert schema.field("extra").type == pa.string()


# --------------------------------------------------------------------------- Darwin Core
def test_darwin_core_archive_reads_back_with_what_obis_requires(run, world):
    DwCAReader = pytest.importorskip("dwca.read").DwCAReader
    from shapely import wkt
    from shapely.geometry import Point

    from reefcensus.report.darwin_core import OBIS_REQUIRED

    DWC = "http://rs.tdwg.org/dwc/terms/"
    ind = pd.read_parquet(run / "individuals.parquet")
    with DwCAReader(str(run / "dwca.zip")) as arch:
        assert arch.descriptor.core.type == DWC + "Event"
        events = list(arch)
        assert len(events) == 1
        event = events[0].data
        # the occurrences (the sizes are the eMoF extension beside them)
        occ = [o.data for o in events[0].extensions if o.rowtype == DWC + "Occurrence"]
        assert arch.metadata is not None  # eml.xml parsed
    assert len(occ) == len(ind)
    for row in occ:
        for term in OBIS_REQUIRED:
            assert row[DWC + term], term
    ids = [o[DWC + "occurrenceID"] for o in occ]
    sid = event[DWC + "eventID"]
    assert len(set(ids)) == len(ids) and all(i.startswith(sid + ":individual:") for i in ids)
    assert sorted(int(i.rsplit(":", 1)[1]) for i in ids) == sorted(ind["individual_id"])
    names = {o[DWC + "scientificName"] for o in occ}
    assert names == {"Centrostephanus rodgersii", "Jasus edwardsii"}
    assert {o[DWC + "occurrenceStatus"] for o in occ} == {"present"}
    unc = np.array([float(o[DWC + "coordinateUncertaintyInMeters"]) for o in occ])
    assert (unc >= NAV_ACCURACY_M - 1e-9).all() and (unc > NAV_ACCURACY_M).any()
    footprint = wkt.loads(event[DWC + "footprintWKT"])
    for o in occ:
        p = Point(float(o[DWC + "decimalLongitude"]), float(o[DWC + "decimalLatitude"]))
        assert footprint.buffer(1e-5).contains(p)
    start, end = event[DWC + "eventDate"].split("/")
    assert start <= min(o[DWC + "eventDate"] for o in occ) <= end
    assert float(event[DWC + "sampleSizeValue"]) > 0
    assert all(o[DWC + "associatedMedia"] for o in occ)


def test_a_survey_id_makes_occurrence_ids_differ_between_surveys(run, world, tmp_path):
    from reefcensus.pipeline.config import ExportSection
    from reefcensus.pipeline.export import export_run

    a = export_run(run, "dwc", tmp_path / "a.zip", options=ExportSection(taxa=TAXA))
    b = export_run(
        run, "dwc", tmp_path / "b.zip", options=ExportSection(taxa=TAXA, dataset_id="site-b-2024")
    )
    assert a["event_id"] != b["event_id"] == "site-b-2024"
    again = export_run(run, "dwc", tmp_path / "c.zip", options=ExportSection(taxa=TAXA))
    assert again["event_id"] == a["event_id"]  # stable: the same survey gives the same id


def test_darwin_core_needs_a_taxon_for_every_label(run, tmp_path):
    from reefcensus.errors import InputError
    from reefcensus.pipeline.config import ExportSection
    from reefcensus.pipeline.export import export_run

    with pytest.raises(InputError, match=r"no taxon for label\(s\) \['lobster'\]"):
        export_run(
            run, "dwc", tmp_path / "x.zip", options=ExportSection(taxa={"urchin": TAXA["urchin"]})
        )
    with pytest.raises(ValueError, match="scientificNameID"):
        ExportSection(taxa={"urchin": {"scientificName": "x", "scientificNameID": "urchin"}})


# --------------------------------------------------------------------------- command
def test_export_command_writes_each_format(run, tmp_path):
    from typer.testing import CliRunner

    from reefcensus.cli import app

    for fmt, name in (("coco", "coco.json"), ("viame", "viame.csv"), ("dwc", "dwca.zip")):
        res = CliRunner().invoke(
            app, ["export", str(run), "--format", fmt, "-o", str(tmp_path / name), "--json"]
        )
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout)["format"] == fmt
    # the command and the pipeline's [export] stage write the same tables
    for name in ("coco.json", "viame.csv"):
        assert (tmp_path / name).read_bytes() == (run / name).read_bytes()
    with zipfile.ZipFile(tmp_path / "dwca.zip") as a, zipfile.ZipFile(run / "dwca.zip") as b:
        for name in ("meta.xml", "event.txt", "occurrence.txt"):
            assert a.read(name) == b.read(name)
    res = CliRunner().invoke(app, ["export", str(run), "--format", "kml", "-o", "x"])
    assert res.exit_code != 0 and "kml" in res.output


# --------------------------------------------------------------------------- rejected tables
def test_rejected_tables_have_their_documented_columns(run, tmp_path):
    from reefcensus.report.schemas import REJECTED_COLUMNS
    from reefcensus.report.writers import write_rejected

    for name in ("detections_rejected.csv", "aggregate_rejected.csv"):
        assert pd.read_csv(run / name).columns.tolist() == REJECTED_COLUMNS[name]
    # a reader's rejected input rows and the detector's rejected detections share one table
    reader = pd.DataFrame({"file": ["a.json"], "line": [3], "field": ["bbox"], "reason": ["x"]})
    detector = pd.DataFrame(
        {"detection_id": [7], "source": ["mosaic"], "label": ["urchin"], "reason": ["masked"]}
    )
    back = pd.read_csv(
        write_rejected(pd.concat([reader, detector]), tmp_path / "detections_rejected.csv")
    )
    assert back.columns.tolist() == REJECTED_COLUMNS["detections_rejected.csv"]
    assert back["reason"].tolist() == ["x", "masked"] and back["line"].iloc[0] == 3


# --------------------------------------------------------------------------- GeoPackages
def test_geopackages_are_version_1_2_and_tracks_cover_multi_detection_individuals(run):
    import sqlite3

    import pyogrio

    for path in sorted(run.glob("*.gpkg")):
        with contextlib.closing(sqlite3.connect(path)) as db:
            assert db.execute("pragma user_version").fetchone()[0] == 10200, path.name
            assert db.execute("pragma application_id").fetchone()[0] == 0x47504B47  # "GPKG"
    ind = pyogrio.read_dataframe(run / "individuals.gpkg", layer="individuals")
    tracks = pyogrio.read_dataframe(run / "individuals.gpkg", layer="tracks")
    # as the README says: a track for every individual of a mobile label seen at least twice,
    # none otherwise (urchins are counted as stationary in this run: one place, not a path)
    mobile = ind["label"] != "urchin"
    assert sorted(tracks["individual_id"]) == sorted(
        ind.loc[mobile & (ind["n_detections"] >= 2), "individual_id"]
    )
    assert (ind.loc[~mobile, "n_detections"] >= 2).any(), "no urchin to leave out"
    assert (ind["n_detections"] == 1).any() and len(tracks) > 0


def test_the_readme_lists_every_file_a_run_writes(run):
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    table = readme.split("What a run writes", 1)[1].split("\n\n", 2)[1]  # the table itself
    written = sorted(p.name for p in run.iterdir() if not p.name.startswith("."))
    listed = re.findall(r"`([^`]+)`", table)
    patterns = [  # `fig_density_<label>.png`: one file per label
        re.compile(re.escape(n).replace(re.escape("<label>"), r"[\w.-]+") + "$") for n in listed
    ]
    missing = [name for name in written if not any(pt.match(name) for pt in patterns)]
    assert not missing and "fig_overview.png" in written and "coco.json" in written


def test_the_darwin_core_archive_is_the_same_to_the_byte(run, tmp_path, monkeypatch):
    """Two identical runs gave different dwca.zip files (each zip entry carried the time
    of writing): the entries carry SOURCE_DATE_EPOCH, else 1980-01-01, and the EML's
    pubDate SOURCE_DATE_EPOCH's day where it is set."""
    from reefcensus.pipeline.config import ExportSection
    from reefcensus.pipeline.export import export_run

    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    with zipfile.ZipFile(run / "dwca.zip") as z:
        # meta, eml, events, occurrences and the sizes (eMoF)
        assert [i.date_time for i in z.infolist()] == [(1980, 1, 1, 0, 0, 0)] * 5
        assert {i.external_attr >> 16 for i in z.infolist()} == {0o644}
    for name in ("once.zip", "twice.zip"):
        export_run(run, "dwc", tmp_path / name, options=ExportSection(taxa=TAXA))
    assert (tmp_path / "once.zip").read_bytes() == (tmp_path / "twice.zip").read_bytes()
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")  # 2023-11-14 22:13:20 UTC
    for name in ("a.zip", "b.zip"):
        export_run(run, "dwc", tmp_path / name, options=ExportSection(taxa=TAXA))
    assert (tmp_path / "a.zip").read_bytes() == (tmp_path / "b.zip").read_bytes()
    with zipfile.ZipFile(tmp_path / "a.zip") as z:
        assert {i.date_time for i in z.infolist()} == {(2023, 11, 14, 22, 13, 20)}
        assert "<pubDate>2023-11-14</pubDate>" in z.read("eml.xml").decode()


def test_sizes_reach_the_individuals_the_report_and_the_darwin_core_archive(run):
    """Issue 31: every individual's size in individuals.gpkg, its eMoF row in dwca.zip (read
    back with python-dwca-reader), its label's histogram in the report."""
    DwCAReader = pytest.importorskip("dwca.read").DwCAReader
    import geopandas as gpd

    from reefcensus.report.darwin_core import EMOF

    DWC = "http://rs.tdwg.org/dwc/terms/"
    gpkg = gpd.read_file(run / "individuals.gpkg", layer="individuals")
    for col in ("size_m", "size_lo_m", "size_hi_m", "size_coverage", "n_sized"):
        assert col in gpkg.columns, col
    sized = gpkg[np.isfinite(gpkg["size_m"])]
    assert len(sized) > 0 and (sized["size_m"] > 0.05).all() and (sized["size_m"] < 1).all()
    multi = sized[sized["n_sized"] >= 2]
    assert ((multi["size_lo_m"] <= multi["size_m"]) & (multi["size_m"] <= multi["size_hi_m"])).all()
    with DwCAReader(str(run / "dwca.zip")) as arch:
        event = next(iter(arch))
        mof = [e.data for e in event.extensions if e.rowtype == EMOF]
        occ = {e.data[DWC + "occurrenceID"] for e in event.extensions if e.rowtype != EMOF}
    assert len(mof) == len(sized)
    by_id = {int(m[DWC + "occurrenceID"].rsplit(":", 1)[1]): m for m in mof}
    for r in sized.itertuples(index=False):
        m = by_id[int(r.individual_id)]
        assert m[DWC + "occurrenceID"] in occ
        assert float(m[DWC + "measurementValue"]) == pytest.approx(r.size_m, abs=1e-4)
        assert m[DWC + "measurementUnit"] == "m"
        want = "body length" if r.label == "lobster" else "diameter"
        assert m[DWC + "measurementType"] == want
    html = (run / "report.html").read_text(encoding="utf-8")
    assert "id='sizes'" in html or 'id="sizes"' in html
    for label in set(sized["label"]):
        assert (run / f"fig_sizes_{label}.png").exists()
