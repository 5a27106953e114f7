"""The annotation tool: the store (add, move, delete, label, undo, redo, export), every HTTP
endpoint with its bad requests, and durability when the server is killed between clicks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import pandas as pd
import pytest

from reefcensus.annotate.server import Source, make_server
from reefcensus.annotate.store import AnnotationError, AnnotationStore


def _store(tmp_path, **kw) -> AnnotationStore:
    return AnnotationStore(
        tmp_path / "a.json", {"img1": (100, 80), "img2": (50, 50)}, ["urchin", "lobster"], **kw
    )


def test_store_operations_undo_redo_and_persistence(tmp_path):
    s = _store(tmp_path)
    p = s.add({"image_id": "img1", "label": "urchin", "u": 10, "v": 20})
    b = s.add(
        {"image_id": "img2", "label": "lobster", "xmin": 1, "ymin": 2, "xmax": 11, "ymax": 12}
    )
    assert b["kind"] == "box" and b["u"] == 6 and b["v"] == 7
    s.update(p["id"], {"u": 12, "v": 22})
    s.update(p["id"], {"label": "lobster"})
    s.delete(b["id"])
    assert set(s.items) == {p["id"]} and s.items[p["id"]]["label"] == "lobster"
    assert s.undo() and b["id"] in s.items  # delete undone
    assert s.undo() and s.items[p["id"]]["label"] == "urchin"  # relabel undone
    assert s.redo() and s.items[p["id"]]["label"] == "lobster"
    again = _store(tmp_path)  # a restarted server reads everything back, undo included
    assert again.items == s.items and again.undo() and again.items[p["id"]]["label"] == "urchin"


def test_store_rejects_bad_input_and_writes_nothing(tmp_path):
    s = _store(tmp_path)
    s.add({"image_id": "img1", "label": "urchin", "u": 1, "v": 1})
    before = (tmp_path / "a.json").read_text()
    cases = [
        ({"image_id": "nope", "label": "urchin", "u": 1, "v": 1}, 404, "unknown image"),
        ({"image_id": "img1", "label": "octopus", "u": 1, "v": 1}, 422, "unknown label"),
        ({"image_id": "img1", "label": "urchin", "u": 150, "v": 1}, 422, "outside"),
        (
            {"image_id": "img1", "label": "urchin", "xmin": 5, "ymin": 5, "xmax": 200, "ymax": 9},
            422,
            "outside the 100 x 80 px image",
        ),
        ({"image_id": "img1", "label": "urchin", "u": "ten", "v": 1}, 400, "must be a number"),
    ]
    for body, status, text in cases:
        with pytest.raises(AnnotationError, match=text) as e:
            s.add(body)
        assert e.value.status == status
    with pytest.raises(AnnotationError, match="no annotation"):
        s.delete(999)
    assert (tmp_path / "a.json").read_text() == before


def test_exports_coco_and_points(tmp_path):
    from reefcensus.survey.annotations import read_coco, read_point_csv

    s = _store(tmp_path, box_size_px=10)
    s.add({"image_id": "img1", "label": "urchin", "u": 30, "v": 40})
    s.add({"image_id": "img2", "label": "lobster", "xmin": 1, "ymin": 2, "xmax": 11, "ymax": 12})
    coco = read_coco(s.export("coco", tmp_path / "a.coco.json")).table.sort_values("label")
    assert coco[["xmin", "ymin", "xmax", "ymax"]].round(6).values.tolist() == [
        [1, 2, 11, 12],
        [25, 35, 35, 45],
    ]  # the point got the one-click box size
    pts = read_point_csv(s.export("points", tmp_path / "a.csv")).table
    assert sorted(zip(pts["u"], pts["v"], strict=True)) == [(6.0, 7.0), (30.0, 40.0)]


@pytest.fixture
def server(tmp_path, world):
    folder = Path(world["outputs"]["survey"]).parent
    src = Source(folder / "mosaic.tif")
    store = AnnotationStore(tmp_path / "ann.json", src.sizes, ["urchin", "lobster"])
    httpd = make_server(src, store, mode="points")
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    host, port = httpd.server_address[:2]
    yield f"http://{host}:{port}", store, src
    httpd.shutdown()
    httpd.server_close()


def call(base, method, path, body=None, raw=None):
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    req = urllib.request.Request(
        base + path, data=data, method=method, headers={"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            content = r.read()
            return r.status, (
                json.loads(content)
                if r.headers["Content-Type"].startswith("application/json")
                else content
            )
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_every_endpoint(server):
    base, _, _ = server
    status, info = call(base, "GET", "/api/info")
    assert status == 200 and info["kind"] == "mosaic" and info["images"][0]["id"] == "mosaic"
    assert base.startswith("http://127.0.0.1:")
    status, page = call(base, "GET", "/")
    assert status == 200 and b"reefcensus annotate" in page
    status, png = call(base, "GET", "/tiles/mosaic/0/0/0.png")
    assert status == 200 and png[:4] == b"\x89PNG"
    status, a = call(
        base,
        "POST",
        "/api/annotations",
        {"image_id": "mosaic", "label": "urchin", "u": 50, "v": 60},
    )
    assert status == 201 and a["kind"] == "point"
    status, box = call(
        base,
        "POST",
        "/api/annotations",
        {"image_id": "mosaic", "label": "lobster", "xmin": 10, "ymin": 10, "xmax": 30, "ymax": 20},
    )
    assert status == 201
    assert call(base, "PATCH", f"/api/annotations/{a['id']}", {"u": 55, "v": 65})[1]["u"] == 55
    assert call(base, "PATCH", f"/api/annotations/{a['id']}", {"label": "lobster"})[0] == 200
    assert call(base, "DELETE", f"/api/annotations/{box['id']}")[0] == 200
    assert call(base, "POST", "/api/undo")[1] == {"done": True}
    assert call(base, "POST", "/api/redo")[1] == {"done": True}
    status, items = call(base, "GET", "/api/annotations?image_id=mosaic")
    assert [i["id"] for i in items] == [a["id"]]
    assert len(call(base, "GET", "/api/sample?n=5&seed=1")[1]) == 5
    status, nxt = call(base, "GET", "/api/verify/next")
    assert nxt["next"]["id"] == a["id"] and nxt["remaining"] == 1
    assert call(base, "PATCH", f"/api/annotations/{a['id']}", {"verdict": "true"})[0] == 200
    assert call(base, "GET", "/api/verify/next")[1]["next"] is None
    assert call(base, "GET", f"/crop/{a['id']}.png")[1][:4] == b"\x89PNG"
    status, coco = call(base, "GET", "/api/export?format=coco")
    assert status == 200 and len(coco["annotations"]) == 1
    status, csv = call(base, "GET", "/api/export?format=points")
    assert b"verified" in csv and b"True" in csv


def test_bad_requests_get_4xx_and_change_nothing(server):
    base, store, _ = server
    call(
        base, "POST", "/api/annotations", {"image_id": "mosaic", "label": "urchin", "u": 1, "v": 1}
    )
    before = store.path.read_text()
    cases = [
        ("POST", "/api/annotations", {"image_id": "other", "label": "urchin", "u": 1, "v": 1}, 404),
        (
            "POST",
            "/api/annotations",
            {
                "image_id": "mosaic",
                "label": "urchin",
                "xmin": 0,
                "ymin": 0,
                "xmax": 9999,
                "ymax": 5,
            },
            422,
        ),
        ("PATCH", "/api/annotations/77", {"u": 1, "v": 1}, 404),
        ("GET", "/tiles/mosaic/0/99/99.png", None, 404),
        ("GET", "/api/export?format=xml", None, 400),
        ("GET", "/api/nothing", None, 404),
    ]
    for method, path, body, code in cases:
        status, reply = call(base, method, path, body)
        assert status == code and reply["error"], (path, reply)
    status, reply = call(base, "POST", "/api/annotations", raw=b"{not json")
    assert status == 400 and "malformed JSON" in reply["error"]
    assert store.path.read_text() == before


def test_a_click_survives_killing_the_server(tmp_path, world):
    folder = Path(world["outputs"]["survey"]).parent
    out = tmp_path / "ann.json"
    cmd = [
        sys.executable,
        "-m",
        "reefcensus.cli",
        "annotate",
        str(folder / "images"),
        "-o",
        str(out),
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    try:
        line = proc.stdout.readline()
        base = line.split("open ")[1].split("/ ")[0]
        status, a = call(
            base,
            "POST",
            "/api/annotations",
            {"image_id": "img_00000", "label": "urchin", "u": 5, "v": 6},
        )
        assert status == 201
    finally:
        proc.send_signal(signal.SIGKILL)  # between two clicks
        proc.wait(10)
        proc.stdout.close()
    saved = json.loads(out.read_text())
    assert [(x["u"], x["v"]) for x in saved["annotations"]] == [(5.0, 6.0)]
    store = AnnotationStore(out, {"img_00000": (160, 128)}, ["urchin"])
    assert list(store.items) == [a["id"]]


def test_detections_import_for_verification(tmp_path):
    s = _store(tmp_path)
    det = pd.DataFrame(
        {
            "image_id": ["img1", "img1"],
            "label": ["urchin", "urchin"],
            "score": [0.9, 0.4],
            "xmin": [1.0, 20.0],
            "ymin": [1.0, 20.0],
            "xmax": [9.0, 28.0],
            "ymax": [9.0, 28.0],
            "u": [5.0, 24.0],
            "v": [5.0, 24.0],
            "detection_id": [7, 8],
        }
    )
    assert s.import_table(det) == 2
    assert sorted(a["detection_id"] for a in s.items.values()) == [7, 8]
    assert _store(tmp_path).items == s.items


def test_overviews_are_written_beside_the_mosaic(tmp_path):
    import numpy as np
    import rasterio
    from rasterio.transform import from_origin

    from reefcensus.annotate.server import build_overviews

    path = tmp_path / "m.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=1100,
        height=600,
        count=3,
        dtype="uint8",
        crs="EPSG:32755",
        transform=from_origin(0, 0, 1, 1),
    ) as ds:
        ds.write(np.full((3, 600, 1100), 120, np.uint8))
    assert build_overviews(path) == [2, 4]  # 1100 / 8 < 256
    assert Path(str(path) + ".ovr").exists()
    src = Source(path)
    assert src.has_overviews
    png = src.tile_png("m", 2, 0, 0)
    import cv2

    tile = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert tile.shape == (150, 256, 4) and (tile[..., 0] == 120).all()


def test_static_files_are_only_the_shipped_ones(server):
    base, _, _ = server
    status, js = call(base, "GET", "/static/openseadragon.min.js")
    assert status == 200 and b"OpenSeadragon" in js[:2000]
    assert call(base, "GET", "/static/..%2F..%2Fstore.py")[0] == 404
    assert call(base, "GET", "/static/secret.txt")[0] == 404
