"""The annotation page's tile latency on a 30,000 x 30,000 px mosaic."""

from __future__ import annotations

import os
import time
from pathlib import Path

from synthetic import write_mosaic


def test_annotate_tiles(benchmark, tmp_path):
    """The zoomed-out (top-level) tile against a full-resolution tile, without and with
    GDAL overviews (cold reads: a new Source each time)."""
    from reefcensus.annotate.server import Source, build_overviews

    def latency(path: str, level: int, col: int, row: int) -> float:
        src = Source(path)
        t0 = time.perf_counter()
        src.tile_png(Path(path).stem, level, col, row)
        return time.perf_counter() - t0

    big = str(tmp_path / "big.tif")
    write_mosaic(big, 30_000, 30_000, data=(14_336, 15_872, 0, 30_000))
    top = Source(big).levels("big") - 1
    full = latency(big, 0, 60, 56)
    top_no = latency(big, top, 0, 0)
    factors = benchmark.pedantic(lambda: build_overviews(big), rounds=1)
    full_ov, top_ov = latency(big, 0, 60, 56), latency(big, top, 0, 0)
    benchmark.extra_info.update(
        levels=top + 1,
        full_resolution_tile_s=full,
        top_level_tile_no_overviews_s=top_no,
        ratio_top_to_full_no_overviews=top_no / full,
        overview_factors=factors,
        full_resolution_tile_with_overviews_s=full_ov,
        top_level_tile_with_overviews_s=top_ov,
        ratio_top_to_full_with_overviews=top_ov / full_ov,
        load_average_1min=round(os.getloadavg()[0], 2),
    )
