"""The annotation page in a real browser: headless Debian Chromium driven by Playwright clicks
three points, switches label, draws a box, reloads, and finds all of them; and the attacks of
issue 16 run in the same browser: a page on another loopback origin, a forged host name (DNS
rebinding), an imported label that carries script, a disk that fills up."""

from __future__ import annotations

import json
import shutil
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pandas as pd
import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    # DNS rebinding without DNS: the attacker's name resolves to loopback in this browser only
    "--host-resolver-rules=MAP attacker.example 127.0.0.1",
]


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed (make test installs it where it can)")
    pytest.importorskip("playwright")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


def serve(httpd: ThreadingHTTPServer):
    threading.Thread(target=httpd.serve_forever, args=(0.05,), daemon=True).start()
    return httpd


def annotate_server(tmp_path: Path, source: Path, mode: str = "points", detections=None):
    from reefcensus.annotate.server import Source, make_server
    from reefcensus.annotate.store import AnnotationStore

    src = Source(source)
    store = AnnotationStore(tmp_path / "ann.json", src.sizes, ["urchin", "lobster"])
    if detections is not None:
        store.import_table(detections)
    return serve(make_server(src, store, mode=mode)), store


@pytest.fixture
def page_server(tmp_path, world, browser):
    folder = Path(world["outputs"]["survey"]).parent
    httpd, store = annotate_server(tmp_path, folder / "mosaic.tif")
    yield httpd, store
    httpd.shutdown()
    httpd.server_close()


def _open(browser, url: str, console: list[str] | None = None):
    page = browser.new_context(viewport={"width": 900, "height": 700}).new_page()
    if console is not None:
        page.on("console", lambda m: console.append(m.text))
    page.goto(url)
    return page


def test_click_points_switch_label_draw_a_box_and_reload(page_server, browser, tmp_path):
    httpd, store = page_server
    console: list[str] = []
    page = _open(browser, httpd.url, console)
    assert "token" not in page.url  # moved into a cookie
    page.wait_for_function("() => document.getElementById('label').textContent === 'urchin'")
    page.wait_for_function("() => viewer && viewer.world.getItemCount() === 1")
    canvas = page.locator("#view")
    box = canvas.bounding_box()
    assert box is not None
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2  # the image's centre
    for dx, dy in ((-150, -150), (-50, -100), (50, -120)):
        page.mouse.click(cx + dx, cy + dy)
        page.wait_for_function("() => document.getElementById('status').textContent === 'saved'")
        page.evaluate("document.getElementById('status').textContent = ''")
    page.keyboard.press("2")  # lobster
    page.wait_for_function("() => document.getElementById('label').textContent === 'lobster'")
    page.mouse.move(cx + 60, cy + 60)
    page.keyboard.down("Shift")  # shift-drag draws a box; a plain drag pans
    page.mouse.down()
    page.mouse.move(cx + 110, cy + 100, steps=5)
    page.mouse.up()
    page.keyboard.up("Shift")
    page.wait_for_function("() => document.getElementById('status').textContent === 'saved'")
    page.reload()
    page.wait_for_function("() => document.getElementById('label').textContent === 'urchin'")
    page.wait_for_function("() => document.querySelectorAll('.ann').length === 4")
    items = page.evaluate("fetch('/api/annotations').then(r => r.json())")
    page.keyboard.press("r")  # a random place to annotate next
    page.wait_for_function(
        "() => document.getElementById('status').textContent === 'random sample 1'"
    )
    page.wait_for_timeout(300)  # let the tiles arrive for the screenshot
    page.screenshot(path=str(tmp_path / "annotate.png"))
    page.context.close()
    kinds = sorted((a["kind"], a["label"]) for a in items)
    assert kinds == [("box", "lobster")] + [("point", "urchin")] * 3
    assert len(store.items) == 4  # and on disk
    assert (tmp_path / "annotate.png").stat().st_size > 10_000
    assert not [m for m in console if "Content Security Policy" in m]  # the page obeys its CSP


ATTACK = """<!doctype html><html><body><script>
const T = "http://127.0.0.1:%(port)d", seen = [];
async function probe(name, url, opts) {  // a rejected fetch is fine: the request went out
  try { const r = await fetch(url, opts); seen.push(name + " " + r.type); }
  catch (e) { seen.push(name + " rejected"); } }
(async () => {
  for (let i = 0; i < 10; i++)
    await probe("undo", T + "/api/undo", {method: "POST", mode: "no-cors", credentials: "include"});
  await probe("add", T + "/api/annotations", {method: "POST", mode: "no-cors",
    credentials: "include", headers: {"Content-Type": "text/plain"},
    body: JSON.stringify({image_id: "mosaic", label: "urchin", u: 3, v: 3})});
  await probe("read", T + "/api/annotations", {credentials: "include"});
  document.title = "done " + seen.join(",");
})();
</script></body></html>"""


def test_a_page_on_another_loopback_origin_changes_nothing(page_server, browser):
    """Finding 1 in Chromium: the annotator has the page open (so the browser holds the
    cookie, which 127.0.0.1 on any port gets), then opens a page on 127.0.0.1:OTHER."""
    httpd, store = page_server
    page = _open(browser, httpd.url)
    page.wait_for_function("() => document.getElementById('label').textContent === 'urchin'")
    for u in (10, 20):
        page.evaluate(
            "u => fetch('/api/annotations', {method: 'POST', headers: {'Content-Type': "
            "'application/json'}, body: JSON.stringify({image_id: 'mosaic', label: 'urchin', "
            "u, v: 5})}).then(r => r.status)",
            u,
        )
    before = (store.path.read_text(), list(store.undo_stack))
    assert len(store.items) == 2
    html = (ATTACK % {"port": httpd.server_address[1]}).encode()

    class Attacker(BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(html)

        def log_message(self, *args):
            pass

    evil = serve(ThreadingHTTPServer(("127.0.0.1", 0), Attacker))
    try:
        bad = page.context.new_page()
        bad.goto(f"http://127.0.0.1:{evil.server_address[1]}/")
        bad.wait_for_function("() => document.title.startsWith('done')", timeout=10_000)
        title = bad.title()
    finally:
        evil.shutdown()
        evil.server_close()
    assert "read rejected" in title  # no CORS: a reply is never readable there
    assert (store.path.read_text(), list(store.undo_stack)) == before
    assert len(store.items) == 2 and store.redo_stack == []
    page.context.close()


def test_a_rebound_host_name_gets_nothing(page_server, browser):
    """Finding 2 in Chromium: attacker.example resolves to 127.0.0.1 (DNS rebinding)."""
    httpd, _ = page_server
    port = httpd.server_address[1]
    page = browser.new_context().new_page()
    for path in (f"/?token={httpd.token}", "/api/annotations", "/api/info"):
        reply = page.goto(f"http://attacker.example:{port}{path}")
        assert reply is not None and reply.status == 403 and "host" in reply.text()
    page.context.close()


def test_an_imported_label_is_shown_as_text_and_runs_nothing(tmp_path, world, browser):
    """Finding 3: a detection labelled ``urchin<img src=x onerror=...>`` in verify mode."""
    folder = Path(world["outputs"]["survey"]).parent
    evil = 'urchin<img src=x onerror="window.pwned = 1">'
    det = pd.DataFrame(
        {
            "image_id": ["mosaic"],
            "label": [evil],
            "score": [0.9],
            **{k: [v] for k, v in dict(xmin=10.0, ymin=10.0, xmax=30.0, ymax=30.0).items()},
            "u": [20.0],
            "v": [20.0],
            "detection_id": [1],
        }
    )
    httpd, _ = annotate_server(tmp_path, folder / "mosaic.tif", "verify", det)
    console: list[str] = []
    try:
        page = _open(browser, httpd.url, console)
        page.wait_for_function("() => document.querySelector('#verify p') !== null")
        page.wait_for_function("() => document.querySelector('#verify img').complete")
        assert page.evaluate("window.pwned") is None
        assert page.evaluate("document.querySelector('#verify .label').textContent") == evil
        assert page.evaluate("document.querySelectorAll('#verify img').length") == 1  # the crop
        page.keyboard.press("t")
        page.wait_for_function(
            "() => document.querySelector('#verify p').textContent.startsWith('All')"
        )
        page.context.close()
    finally:
        httpd.shutdown()
        httpd.server_close()
    assert not [m for m in console if "Content Security Policy" in m]


def test_a_full_disk_shows_an_error_and_draws_only_what_is_saved(
    tmp_path, world, browser, full_disk_annotate
):
    """Finding 6 in Chromium: clicks until the annotations file cannot grow; the page says
    so and draws exactly what the file holds."""
    folder = Path(world["outputs"]["survey"]).parent
    out = tmp_path / "ann.json"
    proc = full_disk_annotate(folder / "images", out, 2500)
    url = proc.stdout.readline().split("open ")[1].split()[0]
    page = _open(browser, url)
    page.wait_for_function("() => viewer && viewer.world.getItemCount() === 1")
    box = page.locator("#view").bounding_box()
    assert box is not None
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    status = ""
    for k in range(30):
        page.mouse.click(cx - 150 + 10 * k, cy)
        page.wait_for_function("() => document.getElementById('status').textContent !== ''")
        status = page.evaluate("document.getElementById('status').textContent")
        if status != "saved":
            break
        page.evaluate("document.getElementById('status').textContent = ''")
    assert "not saved" in status and str(out) in status
    saved = json.loads(out.read_text())["annotations"]
    n = len(saved)
    assert n >= 2
    page.wait_for_function(f"() => document.querySelectorAll('.ann').length === {n}")
    page.wait_for_timeout(200)  # nothing more is drawn later
    assert page.evaluate("document.querySelectorAll('.ann').length") == n
    page.context.close()
