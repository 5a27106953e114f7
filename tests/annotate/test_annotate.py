"""The annotation tool: the store (add, move, delete, label, undo, redo, export), every HTTP
endpoint with its bad requests, and durability when the server is killed between clicks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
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
        ({"image_id": "img1", "label": "urchin", "u": "ten", "v": 1}, 400, "'u'.*valid number"),
    ]
    for body, status, text in cases:
        with pytest.raises(AnnotationError, match=text) as e:
            s.add(body)
        assert e.value.status == status
    with pytest.raises(AnnotationError, match="no annotation"):
        s.delete(999)
    assert (tmp_path / "a.json").read_text() == before


def test_exports_coco_and_points(tmp_path):
    from reefcensus.formats.coco import read_coco
    from reefcensus.formats.points import read_point_csv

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
    thread = threading.Thread(target=httpd.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    host, port = httpd.server_address[:2]
    TOKENS[f"http://{host}:{port}"] = httpd.token
    yield f"http://{host}:{port}", store, src
    httpd.shutdown()
    httpd.server_close()


TOKENS: dict[str, str] = {}  # base URL -> the session token of the server there


def call(base, method, path, body=None, raw=None, headers=None, token=True, timeout=10):
    """One HTTP request with the session token (unless ``token`` is False) -> (status, reply)."""
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    hdr = {"Content-Type": "application/json"}
    if token:
        hdr["Authorization"] = f"token {TOKENS[base]}"
    hdr.update(headers or {})
    req = urllib.request.Request(base + path, data=data, method=method, headers=hdr)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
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
    status, written = call(base, "POST", "/api/export?format=points")
    assert status == 200 and Path(written["path"]).read_bytes() == csv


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
        url = line.split("open ")[1].split()[0]
        base = url.split("/?token=")[0]
        TOKENS[base] = url.split("/?token=")[1]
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
    assert s.import_table(det) == (2, 0)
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


# ---------------------------------------------------------------- attacks (issue 16)
# Each probe below is an attack that worked before; each asserts that nothing changed.


def _state(store: AnnotationStore) -> tuple[str, list, list]:
    return store.path.read_text(), store.listing(), list(store.undo_stack)


def _two_points(base: str) -> None:
    for u in (10, 20):
        body = {"image_id": "mosaic", "label": "urchin", "u": u, "v": 5}
        assert call(base, "POST", "/api/annotations", body)[0] == 201


def test_cross_site_requests_are_refused(server):
    """Finding 1: a page elsewhere (another site, or another port on 127.0.0.1) sends undo
    ten times and a text/plain POST; a request without the token; a CORS preflight."""
    base, store, _ = server
    _two_points(base)
    before = _state(store)
    port = base.rsplit(":", 1)[1]
    for origin in ("http://attacker.example", "http://127.0.0.1:1", f"http://localhost:{port}9"):
        for _ in range(10):
            status, reply = call(base, "POST", "/api/undo", {}, headers={"Origin": origin})
            assert status == 403 and "origin" in reply["error"]
    for site in ("cross-site", "same-site"):  # what Chromium sends from another page
        assert call(base, "POST", "/api/undo", {}, headers={"Sec-Fetch-Site": site})[0] == 403
    plain = json.dumps({"image_id": "mosaic", "label": "urchin", "u": 1, "v": 1}).encode()
    status, reply = call(
        base, "POST", "/api/annotations", raw=plain, headers={"Content-Type": "text/plain"}
    )
    assert status == 415 and "JSON only" in reply["error"]
    status, reply = call(base, "POST", "/api/undo", {}, token=False)
    assert status == 403 and "token" in reply["error"]
    assert call(base, "GET", "/api/annotations", token=False)[0] == 403
    wrong = {"Authorization": "token " + "x" * 43}
    assert call(base, "POST", "/api/undo", {}, token=False, headers=wrong)[0] == 403
    preflight = urllib.request.Request(
        base + "/api/undo", method="OPTIONS", headers={"Origin": "http://evil.example"}
    )
    with pytest.raises(urllib.error.HTTPError) as e:  # no Access-Control-Allow-*: no CORS
        urllib.request.urlopen(preflight, timeout=10)
    assert e.value.code == 405 and not any(k.startswith("Access-Control") for k in e.value.headers)
    e.value.close()
    assert _state(store) == before
    # the page's own origin, with the token, still works
    status, reply = call(base, "POST", "/api/undo", {}, headers={"Origin": base})
    assert status == 200 and reply == {"done": True}


def test_the_token_goes_from_the_printed_url_into_a_cookie(server):
    base, _, _ = server
    token = TOKENS[base]
    req = urllib.request.Request(f"{base}/?token={token}")
    opener = urllib.request.build_opener(_NoRedirect)
    with pytest.raises(urllib.error.HTTPError) as e:
        opener.open(req, timeout=10)
    assert e.value.code == 302 and e.value.headers["Location"] == "/"
    cookie = e.value.headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    e.value.close()
    name_value = cookie.split(";")[0]
    status, info = call(base, "GET", "/api/info", token=False, headers={"Cookie": name_value})
    assert status == 200 and info["mode"] == "points"
    assert call(base, "GET", f"/?token={token[:-1]}x", token=False)[0] == 403


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args, **kwargs):
        return None


def test_a_forged_host_gets_nothing(server):
    """Finding 2: DNS rebinding: attacker.example resolves to 127.0.0.1, the browser sends
    its own host name (and the token is no help to it, but refuse even with the token)."""
    base, store, _ = server
    _two_points(base)
    port = base.rsplit(":", 1)[1]
    for host in (f"attacker.example:{port}", "attacker.example", f"127.0.0.1.nip.io:{port}"):
        status, reply = call(base, "GET", "/api/annotations", headers={"Host": host})
        assert status == 403 and "host" in reply["error"] and "urchin" not in json.dumps(reply)
        assert call(base, "POST", "/api/undo", {}, headers={"Host": host})[0] == 403
    assert len(store.listing()) == 2
    for host in (f"localhost:{port}", f"127.0.0.1:{port}"):
        assert call(base, "GET", "/api/annotations", headers={"Host": host})[0] == 200


def test_the_page_allows_no_inline_script(server):
    """Finding 3 (server side; the browser test runs the XSS label): a CSP that forbids
    inline script, and a page with none."""
    base, _, _ = server
    req = urllib.request.Request(base + "/", headers={"Authorization": f"token {TOKENS[base]}"})
    with urllib.request.urlopen(req, timeout=10) as r:
        csp, page = r.headers["Content-Security-Policy"], r.read().decode()
    assert "script-src 'self'" in csp and "unsafe-inline" not in csp
    assert "<script>" not in page and "onerror" not in page
    js = call(base, "GET", "/static/annotate.js")[1].decode()
    assert "innerHTML" not in js


def test_fields_are_typed_and_bounded(server):
    """Finding 4: a score that is an object, a huge string, a 400-digit integer, NaN."""
    base, store, _ = server
    _two_points(base)
    before = _state(store)
    point = {"image_id": "mosaic", "label": "urchin", "u": 1, "v": 1}
    bad = [
        ({**point, "score": {"evil": 1}}, "'score'"),
        ({**point, "score": "0.5"}, "'score'"),
        ({**point, "label": "u" * 10_000}, "'label'"),
        ({**point, "u": 10**400}, "'u'"),
        ({**point, "u": True}, "'u'"),
        ({**point, "detection_id": -1}, "'detection_id'"),
        ({**point, "kind": "box"}, "'kind'"),  # unknown fields are refused
        ({"image_id": "mosaic", "label": "urchin", "u": 1}, "point"),
    ]
    for body, field in bad:
        status, reply = call(base, "POST", "/api/annotations", body)
        assert status == 400 and field in reply["error"], (body, reply)
    status, reply = call(base, "POST", "/api/annotations", raw=b'{"u": NaN, "v": 1}')
    assert status == 400
    assert call(base, "PATCH", "/api/annotations/1", {"verdict": {"a": 1}})[0] == 400
    assert call(base, "PATCH", "/api/annotations/" + "9" * 400, {"u": 1, "v": 1})[0] == 400
    assert call(base, "GET", "/crop/" + "9" * 400 + ".png")[0] == 400
    assert _state(store) == before
    # exports still work, also after a restart
    assert call(base, "GET", "/api/export?format=coco")[0] == 200
    again = AnnotationStore(store.path, store.images, store.labels)
    assert len(json.loads(again.export_bytes("coco"))["annotations"]) == 2


def test_an_oversized_body_is_refused_unread(server):
    """Finding 4: a 100 MB body (announced, then sent until the server hangs up)."""
    import http.client

    base, store, _ = server
    _two_points(base)
    before = _state(store)
    host, port = base.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    conn.putrequest("POST", "/api/annotations")
    conn.putheader("Content-Type", "application/json")
    conn.putheader("Authorization", f"token {TOKENS[base]}")
    conn.putheader("Content-Length", str(100_000_000))
    conn.endheaders()
    try:
        conn.send(b'{"image_id": "mosaic", "label": "' + b"u" * 1_000_000)
    except (BrokenPipeError, ConnectionResetError):
        pass  # the server answered and closed without reading 100 MB
    reply = conn.getresponse()
    assert reply.status == 413 and b"at most 65536" in reply.read()
    conn.close()
    assert _state(store) == before
    assert call(base, "GET", "/api/info")[0] == 200  # and it serves the next client


def test_gets_are_cheap_and_change_nothing(server):
    """Finding 5: a huge tile level, a huge sample, and a GET that wrote a file."""
    base, store, _ = server
    _two_points(base)
    before = _state(store)
    files = sorted(store.path.parent.iterdir())
    for path in (
        "/tiles/mosaic/1000000000/1/0.png",  # 2**1e9 was computed before the level was checked
        "/tiles/mosaic/" + "9" * 400 + "/0/0.png",
        "/tiles/mosaic/0/1000000000/0.png",
        "/tiles/mosaic/-1/0/0.png",
    ):
        status, reply = call(base, "GET", path, timeout=3)  # bounded: before, 8.6 s
        assert status == 404, path
    for query in ("n=1000000", "n=0", "n=-5", "seed=-1", "seed=" + "9" * 30, "n=ten"):
        status, reply = call(base, "GET", f"/api/sample?{query}", timeout=3)
        assert status == 400 and reply["error"], query
    assert len(call(base, "GET", "/api/sample?n=1000")[1]) == 1000
    for fmt in ("coco", "points"):
        assert call(base, "GET", f"/api/export?format={fmt}")[0] == 200
    assert sorted(store.path.parent.iterdir()) == files  # GET wrote nothing
    assert _state(store) == before


def test_a_failed_save_is_an_error_and_memory_matches_the_file(tmp_path, world, full_disk_annotate):
    """Finding 6: the disk fills up: the save fails, the click must not stay in memory."""
    folder = Path(world["outputs"]["survey"]).parent
    out = tmp_path / "ann.json"
    proc = full_disk_annotate(folder / "images", out, 3000)
    url = proc.stdout.readline().split("open ")[1].split()[0]
    base, TOKENS[base] = url.split("/?token=")
    results = []
    for k in range(20):
        body = {"image_id": "img_00000", "label": "urchin", "u": 5 + k, "v": 6}
        results.append(call(base, "POST", "/api/annotations", body))
    codes = [r[0] for r in results]
    assert 201 in codes and 507 in codes  # some saved, then the disk was full
    first_fail = codes.index(507)
    assert set(codes[first_fail:]) == {507}
    assert (
        "not saved" in results[first_fail][1]["error"]
        and str(out) in (results[first_fail][1]["error"])
    )
    served = call(base, "GET", "/api/annotations")[1]
    on_disk = json.loads(out.read_text())["annotations"]
    assert served == on_disk and len(on_disk) == first_fail
    for _ in range(3):  # undo and redo near the limit: saved or refused, never half
        for op in ("undo", "redo", "redo"):
            assert call(base, "POST", f"/api/{op}", {})[0] in (200, 507)
            served = call(base, "GET", "/api/annotations")[1]
            assert served == json.loads(out.read_text())["annotations"]
    assert not list(tmp_path.glob(".ann.json.*"))  # no temporary file left behind


def test_importing_the_same_detections_twice_adds_them_once(tmp_path):
    """Finding 7: `annotate --mode verify --import det.csv` run twice."""
    s = _store(tmp_path)
    det = pd.DataFrame(
        {
            "image_id": ["img1", "img1", "img2"],
            "label": ["urchin", "urchin", "lobster"],
            "score": [0.9, 0.4, 0.7],
            "xmin": [1.0, 20.0, 3.0],
            "ymin": [1.0, 20.0, 3.0],
            "xmax": [9.0, 28.0, 3.0],
            "ymax": [9.0, 28.0, 3.0],
            "u": [5.0, 24.0, 3.0],
            "v": [5.0, 24.0, 3.0],
            "detection_id": [7, 8, 9],
        }
    )
    assert s.import_table(det) == (3, 0)
    s.update(next(iter(s.items)), {"verdict": "true"})
    again = _store(tmp_path)
    assert again.import_table(det) == (0, 3)
    assert again.items == s.items
    assert again.import_table(det.drop(columns="detection_id")) == (0, 3)  # keyed on the box
    assert len(_store(tmp_path).items) == 3


# --------------------------------------------------------------------------- hostile clients
def test_a_deeply_nested_body_is_a_400_without_a_traceback(server, capfd):
    base, store, _ = server
    before = store.path.read_text() if store.path.exists() else None
    for raw in (b"[" * 60_000, b'{"a":' * 10_000 + b"1" + b"}" * 10_000, b"[" * 9 + b"]" * 9):
        status, reply = call(base, "POST", "/api/annotations", raw=raw)
        assert status == 400 and "nested" in reply["error"], reply
    # strings may hold any brackets: a flat body with them is an ordinary (422/201) answer
    status, _ = call(
        base,
        "POST",
        "/api/annotations",
        {"image_id": next(iter(store.images)), "label": "urchin", "u": 1, "v": 2, "x": "[[[[[["},
    )
    assert status == 400  # the unknown field, not the nesting
    assert (store.path.read_text() if store.path.exists() else None) == before
    assert "Traceback" not in capfd.readouterr().err


def _raw_request(base: str, path: str, *, linger_reset: bool) -> None:
    """Send a GET and hang up at once without reading the answer (with ``linger_reset``,
    by a TCP reset)."""
    import socket
    import struct

    host, port = base.removeprefix("http://").split(":")
    s = socket.create_connection((host, int(port)), timeout=5)
    if linger_reset:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    token = TOKENS[base]
    head = f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nAuthorization: token {token}\r\n"
    s.sendall(head.encode() + b"\r\n")
    s.close()


def test_clients_that_hang_up_leave_no_traceback(server, capfd):
    base, _, src = server
    (image,) = src.sizes
    for k in range(20):  # a large answer (an export, a tile) to a client already gone
        path = "/api/export?format=coco" if k % 2 else f"/tiles/{image}/0/0/0.png"
        _raw_request(base, path, linger_reset=k % 4 < 2)
    time.sleep(1.0)
    status, _ = call(base, "GET", "/api/info")
    assert status == 200  # still serving
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Exception occurred" not in err, err


def test_connections_beyond_the_cap_get_503_at_once_and_the_server_recovers(server):
    import socket

    from reefcensus.annotate.server import MAX_CONNECTIONS

    base, _, _ = server
    host, port = base.removeprefix("http://").split(":")
    idle = [socket.create_connection((host, int(port)), timeout=5) for _ in range(MAX_CONNECTIONS)]
    try:
        time.sleep(0.5)  # each has its thread now, waiting for a request
        t0 = time.perf_counter()
        extra = socket.create_connection((host, int(port)), timeout=5)
        reply = extra.recv(4096)
        extra.close()
        assert reply.startswith(b"HTTP/1.1 503") and b"Retry-After: 1" in reply, reply
        assert time.perf_counter() - t0 < 2.0  # answered at once, not queued
    finally:
        for s in idle:
            s.close()
    deadline = time.monotonic() + 10
    while True:  # the hung-up connections free their slots
        try:
            status, _ = call(base, "GET", "/api/info")
        except (urllib.error.URLError, ConnectionError):
            status = 503
        if status == 200 or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert status == 200


def test_a_restart_removes_a_killed_servers_temporaries_and_two_servers_are_refused(
    tmp_path, world
):
    folder = Path(world["outputs"]["survey"]).parent
    out = tmp_path / "ann.json"
    left = tmp_path / ".ann.json.x1y2z3w4.json"  # what a kill -9 mid-write leaves
    left.write_text('{"format": "half')
    cmd = [
        sys.executable,
        "-m",
        "reefcensus.cli",
        "annotate",
        str(folder / "images"),
        "-o",
        str(out),
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    first = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        assert "open http://127.0.0.1:" in first.stdout.readline()
        assert not left.exists()
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
        lines = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(lines) == 1, second.stderr
        assert lines[0] == (
            f"error: annotations file {out} is in use by another `reefcensus annotate` "
            f"(process {first.pid}); wait for it to finish or stop it"
        )
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(10)
        first.stdout.close()
        first.stderr.close()
    third = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:  # a killed server's lock does not block the next
        assert "open http://127.0.0.1:" in third.stdout.readline()
    finally:
        third.send_signal(signal.SIGKILL)
        third.wait(10)
        third.stdout.close()
        third.stderr.close()
