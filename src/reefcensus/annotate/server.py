"""The local annotation server (standard library ``http.server``, loopback only).

Routes (JSON unless stated):

- ``GET /`` the page; ``GET /api/info`` mode, labels, images and their sizes;
- ``GET /tiles/IMAGE/LEVEL/COL/ROW.png`` a 256 px tile of a mosaic or raw image, level 0 at
  full resolution, each level halving it (read by rasterio windows, cached);
- ``GET /api/annotations[?image_id=]``, ``POST /api/annotations`` (add a point or box),
  ``PATCH /api/annotations/ID`` (move, relabel, verify), ``DELETE /api/annotations/ID``;
- ``POST /api/undo``, ``POST /api/redo``;
- ``GET /api/sample?n=40&seed=0`` random images or mosaic locations to annotate (thesis:
  30-50 individuals at random for site fine-tuning);
- ``GET /api/verify/next`` the next detection without a verdict; ``GET /crop/ID.png`` its crop;
- ``GET /api/export?format=coco|points`` writes the export beside the annotations file.

Bad requests get a 4xx with ``{"error": message}`` and change nothing.
"""

from __future__ import annotations

import json
import threading
from functools import lru_cache
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import numpy as np

from reefcensus.annotate.store import AnnotationError, AnnotationStore

TILE = 256


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the file's header only (GDAL), not by decoding the image: a
    survey of thousands of frames opens at once."""
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)  # a plain photo
            with rasterio.open(path) as ds:
                return int(ds.width), int(ds.height)
    except RasterioIOError:
        raise ValueError(f"{path}: cannot read image") from None


class Source:
    """Pixels to annotate: one mosaic GeoTIFF, or a folder of raw images."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            from reefcensus.detect.data import image_files

            self.kind = "images"
            self.files = image_files(self.path)
            self.sizes = {key: _image_size(f) for key, f in self.files.items()}
        else:
            import rasterio

            self.kind = "mosaic"
            with rasterio.open(self.path) as ds:
                if ds.count < 3:
                    raise ValueError(f"{self.path}: {ds.count} band(s), expected an RGB mosaic")
                self.sizes = {self.path.stem: (ds.width, ds.height)}
                self.has_overviews = bool(ds.overviews(1))
        self._lock = threading.Lock()

    def _read_image(self, image_id: str) -> np.ndarray:
        import cv2

        img = cv2.imread(str(self.files[image_id]), cv2.IMREAD_COLOR)
        if img is None:
            raise AnnotationError(f"cannot read image {self.files[image_id]}", status=500)
        return img

    def levels(self, image_id: str) -> int:
        w, h = self.sizes[image_id]
        n = 0
        while max(w, h) / 2**n > TILE:
            n += 1
        return n + 1

    @lru_cache(maxsize=2048)  # noqa: B019 (one Source per server, kept for its lifetime)
    def tile_png(self, image_id: str, level: int, col: int, row: int) -> bytes:
        """PNG of the tile (col, row) at ``level`` (scale 1 / 2**level)."""
        import cv2

        w, h = self.sizes[image_id]
        scale = 2**level
        x0, y0 = col * TILE * scale, row * TILE * scale
        if x0 >= w or y0 >= h or level < 0 or level >= self.levels(image_id):
            raise AnnotationError(f"no tile {level}/{col}/{row} in {image_id}", status=404)
        x1, y1 = min(w, x0 + TILE * scale), min(h, y0 + TILE * scale)
        out_w, out_h = max(1, (x1 - x0) // scale), max(1, (y1 - y0) // scale)
        rgba = np.zeros((out_h, out_w, 4), np.uint8)
        if self.kind == "mosaic":
            import rasterio
            from rasterio.enums import Resampling
            from rasterio.windows import Window

            with self._lock, rasterio.open(self.path) as ds:
                win = Window(x0, y0, x1 - x0, y1 - y0)
                data = ds.read(
                    [1, 2, 3],
                    window=win,
                    out_shape=(3, out_h, out_w),
                    resampling=Resampling.average,
                )
                mask = ds.dataset_mask(window=win, out_shape=(out_h, out_w))
            rgba[..., :3] = np.moveaxis(data, 0, -1)[..., ::-1]
            rgba[..., 3] = mask
        else:
            crop = self._read_image(image_id)[y0:y1, x0:x1]
            rgba[..., :3] = cv2.resize(crop, (out_w, out_h), interpolation=cv2.INTER_AREA)
            rgba[..., 3] = 255
        _, buf = cv2.imencode(".png", rgba)
        return bytes(buf)

    def crop_png(self, image_id: str, box: tuple[float, float, float, float]) -> bytes:
        """The box with as much context again around it, at most 512 px."""
        import cv2

        w, h = self.sizes[image_id]
        x0, y0, x1, y1 = box
        pad = max(x1 - x0, y1 - y0, 16)
        c0, r0 = int(max(0, x0 - pad)), int(max(0, y0 - pad))
        c1, r1 = int(min(w, x1 + pad + 1)), int(min(h, y1 + pad + 1))
        if self.kind == "mosaic":
            import rasterio
            from rasterio.windows import Window

            with self._lock, rasterio.open(self.path) as ds:
                data = ds.read([1, 2, 3], window=Window(c0, r0, c1 - c0, r1 - r0))
            img = np.ascontiguousarray(np.moveaxis(data, 0, -1)[..., ::-1])
        else:
            img = self._read_image(image_id)[r0:r1, c0:c1].copy()
        cv2.rectangle(
            img, (int(x0 - c0), int(y0 - r0)), (int(x1 - c0), int(y1 - r0)), (0, 255, 255), 1
        )
        _, buf = cv2.imencode(".png", img)
        return bytes(buf)


def build_overviews(path: str | Path) -> list[int]:
    """Write GDAL overviews (an external ``.ovr``, the mosaic itself untouched) so that
    zoomed-out tiles of a huge mosaic are read from a small pyramid level, not decimated
    from the whole mosaic.  Returns the decimation factors."""
    import rasterio
    from rasterio.enums import Resampling

    # TIFF_USE_OVR: GDAL writes PATH.ovr beside the mosaic instead of into it
    with rasterio.Env(TIFF_USE_OVR=True), rasterio.open(path, "r+") as ds:
        factors, f = [], 2
        while max(ds.width, ds.height) / f >= TILE:
            factors.append(f)
            f *= 2
        if factors:
            ds.build_overviews(factors, Resampling.average)
    return factors


class _Handler(BaseHTTPRequestHandler):
    server_version = "reefcensus-annotate"
    store: AnnotationStore
    source: Source
    mode: str

    def log_message(self, format, *args) -> None:  # quiet: the terminal shows the URL only
        pass

    # -------------------------------------------------------------- helpers
    def _send(self, status: int, body: bytes, ctype: str = "application/json") -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store" if ctype.endswith("json") else "max-age=3600")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj) -> None:
        self._send(status, json.dumps(obj).encode())

    def _body(self) -> dict:
        n = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(n) if n else b""
        try:
            body = json.loads(raw or b"{}")
        except json.JSONDecodeError as e:
            raise AnnotationError(f"malformed JSON: {e}", status=400) from None
        if not isinstance(body, dict):
            raise AnnotationError("the request body must be a JSON object", status=400)
        return body

    def _route(self, method: str) -> None:
        url = urlparse(self.path)
        parts = [p for p in url.path.split("/") if p]
        query = {k: v[-1] for k, v in parse_qs(url.query).items()}
        try:
            self._dispatch(method, parts, query)
        except AnnotationError as e:
            self._json(e.status, {"error": str(e)})
        except (ValueError, KeyError) as e:
            self._json(400, {"error": f"bad request: {e}"})

    def _dispatch(self, method: str, parts: list[str], query: dict) -> None:
        st, src = self.store, self.source
        if method == "GET" and not parts:
            page = resources.files("reefcensus.annotate") / "static" / "index.html"
            return self._send(200, page.read_bytes(), "text/html; charset=utf-8")
        if method == "GET" and len(parts) == 2 and parts[0] == "static":
            static = resources.files("reefcensus.annotate") / "static"
            names = {p.name for p in static.iterdir()}
            if parts[1] not in names:  # only the shipped files, never a path
                raise AnnotationError(f"no static file {parts[1]!r}", status=404)
            ctype = "text/javascript" if parts[1].endswith(".js") else "text/plain"
            return self._send(200, (static / parts[1]).read_bytes(), ctype)
        if method == "GET" and parts == ["api", "info"]:
            return self._json(
                200,
                {
                    "mode": self.mode,
                    "kind": src.kind,
                    "labels": st.labels,
                    "box_size_px": st.box_size_px,
                    "tile": TILE,
                    "images": [
                        {"id": k, "width": w, "height": h, "levels": src.levels(k)}
                        for k, (w, h) in src.sizes.items()
                    ],
                },
            )
        if parts and parts[0] == "tiles" and method == "GET" and len(parts) == 5:
            image_id, level, col, row = parts[1], parts[2], parts[3], parts[4].removesuffix(".png")
            if image_id not in src.sizes:
                raise AnnotationError(f"unknown image {image_id!r}", status=404)
            return self._send(
                200, src.tile_png(image_id, int(level), int(col), int(row)), "image/png"
            )
        if parts[:2] == ["api", "annotations"]:
            if method == "GET" and len(parts) == 2:
                items = [st.items[k] for k in sorted(st.items)]
                if "image_id" in query:
                    items = [a for a in items if a["image_id"] == query["image_id"]]
                return self._json(200, items)
            if method == "POST" and len(parts) == 2:
                return self._json(201, st.add(self._body()))
            if len(parts) == 3:
                ann_id = int(parts[2])
                if method == "PATCH":
                    return self._json(200, st.update(ann_id, self._body()))
                if method == "DELETE":
                    st.delete(ann_id)
                    return self._json(200, {"deleted": ann_id})
        if method == "POST" and parts == ["api", "undo"]:
            return self._json(200, {"done": st.undo()})
        if method == "POST" and parts == ["api", "redo"]:
            return self._json(200, {"done": st.redo()})
        if method == "GET" and parts == ["api", "sample"]:
            return self._json(200, sample(src, int(query.get("n", 40)), int(query.get("seed", 0))))
        if method == "GET" and parts == ["api", "verify", "next"]:
            todo = [st.items[k] for k in sorted(st.items) if "verdict" not in st.items[k]]
            done = len(st.items) - len(todo)
            return self._json(
                200, {"next": todo[0] if todo else None, "verified": done, "remaining": len(todo)}
            )
        if method == "GET" and len(parts) == 2 and parts[0] == "crop":
            a = st._get(int(parts[1].removesuffix(".png")))
            return self._send(200, src.crop_png(a["image_id"], st.box(a)), "image/png")
        if method == "GET" and parts == ["api", "export"]:
            fmt = query.get("format", "coco")
            suffix = {"coco": ".coco.json", "points": ".points.csv"}.get(fmt)
            if suffix is None:
                raise AnnotationError(f"unknown export format {fmt!r} (coco or points)", 400)
            path = st.path.with_name(st.path.stem + suffix)
            st.export(fmt, path)
            ctype = "application/json" if fmt == "coco" else "text/csv"
            return self._send(200, path.read_bytes(), ctype)
        raise AnnotationError(f"no route {method} /{'/'.join(parts)}", status=404)

    def do_GET(self) -> None:
        self._route("GET")

    def do_POST(self) -> None:
        self._route("POST")

    def do_PATCH(self) -> None:
        self._route("PATCH")

    def do_DELETE(self) -> None:
        self._route("DELETE")


def sample(source: Source, n: int, seed: int) -> list[dict]:
    """``n`` random images (image mode) or random locations of the mosaic, seeded."""
    rng = np.random.default_rng(seed)
    if source.kind == "images":
        keys = sorted(source.sizes)
        pick = rng.choice(len(keys), size=min(n, len(keys)), replace=False)
        return [{"image_id": keys[i]} for i in sorted(pick)]
    ((key, (w, h)),) = source.sizes.items()
    return [
        {"image_id": key, "u": float(rng.uniform(0, w - 1)), "v": float(rng.uniform(0, h - 1))}
        for _ in range(n)
    ]


def make_server(
    source: Source, store: AnnotationStore, *, mode: str = "points", port: int = 0
) -> ThreadingHTTPServer:
    """A server on 127.0.0.1 (a free port when ``port`` is 0); call ``serve_forever``."""
    if mode not in ("points", "boxes", "verify"):
        raise ValueError(f"mode must be points, boxes or verify, got {mode!r}")
    handler = type("Handler", (_Handler,), {"store": store, "source": source, "mode": mode})
    return ThreadingHTTPServer(("127.0.0.1", port), handler)
