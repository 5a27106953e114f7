"""The annotation page in a real browser: headless Debian Chromium driven by Playwright clicks
three points, switches label, draws a box, reloads, and finds all of them."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]


@pytest.fixture
def page_server(tmp_path, world):
    from reefcensus.annotate.server import Source, make_server
    from reefcensus.annotate.store import AnnotationStore

    if not Path(CHROMIUM).exists():
        pytest.skip("Debian chromium is not installed (make test installs it where it can)")
    pytest.importorskip("playwright")
    folder = Path(world["outputs"]["survey"]).parent
    src = Source(folder / "mosaic.tif")
    store = AnnotationStore(tmp_path / "ann.json", src.sizes, ["urchin", "lobster"])
    httpd = make_server(src, store, mode="points")
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    host, port = httpd.server_address[:2]
    yield f"http://{host}:{port}/", store
    httpd.shutdown()
    httpd.server_close()


def test_click_points_switch_label_draw_a_box_and_reload(page_server, tmp_path):
    from playwright.sync_api import sync_playwright

    url, store = page_server
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        page = browser.new_page(viewport={"width": 900, "height": 700})
        page.goto(url)
        page.wait_for_function("document.getElementById('label').textContent === 'urchin'")
        page.wait_for_function("viewer && viewer.world.getItemCount() === 1")
        canvas = page.locator("#view")
        box = canvas.bounding_box()
        assert box is not None
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2  # the image's centre
        for dx, dy in ((-150, -150), (-50, -100), (50, -120)):
            page.mouse.click(cx + dx, cy + dy)
            page.wait_for_function("document.getElementById('status').textContent === 'saved'")
            page.evaluate("document.getElementById('status').textContent = ''")
        page.keyboard.press("2")  # lobster
        page.wait_for_function("document.getElementById('label').textContent === 'lobster'")
        page.mouse.move(cx + 60, cy + 60)
        page.keyboard.down("Shift")  # shift-drag draws a box; a plain drag pans
        page.mouse.down()
        page.mouse.move(cx + 110, cy + 100, steps=5)
        page.mouse.up()
        page.keyboard.up("Shift")
        page.wait_for_function("document.getElementById('status').textContent === 'saved'")
        page.reload()
        page.wait_for_function("document.getElementById('label').textContent === 'urchin'")
        page.wait_for_function("document.querySelectorAll('.ann').length === 4")
        items = page.evaluate("fetch('/api/annotations').then(r => r.json())")
        page.keyboard.press("r")  # a random place to annotate next
        page.wait_for_function(
            "document.getElementById('status').textContent === 'random sample 1'"
        )
        page.wait_for_timeout(300)  # let the tiles arrive for the screenshot
        page.screenshot(path=str(tmp_path / "annotate.png"))
        browser.close()
    kinds = sorted((a["kind"], a["label"]) for a in items)
    assert kinds == [("box", "lobster")] + [("point", "urchin")] * 3
    assert len(store.items) == 4  # and on disk
    assert (tmp_path / "annotate.png").stat().st_size > 10_000
