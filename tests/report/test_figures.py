"""report/figures.py: maps carry axis labels in metres, a scale bar of the right length and a
north arrow; abundance axes have whole-number ticks."""

import numpy as np
import pandas as pd
import pytest


def test_a_map_has_units_a_true_scale_bar_and_a_north_arrow(tmp_path):
    import geopandas as gpd
    from matplotlib_scalebar.scalebar import ScaleBar
    from shapely.geometry import box

    from reefcensus.report.figures import plot_quadrat_density, pyplot

    captured = {}
    plt = pyplot()
    real_save = plt.Figure.savefig

    def keep(fig, *a, **k):  # look at the figure as it is written
        captured["fig"] = fig
        return real_save(fig, *a, **k)

    q = gpd.GeoDataFrame(
        {
            "quadrat_id": ["a", "b"],
            "area_m2": [4.0, 4.0],
            "count": [0, 3],
            "density_per_m2": [0.0, 0.75],
        },
        geometry=[box(500000, 6000000, 500002, 6000002), box(500002, 6000000, 500004, 6000002)],
        crs="EPSG:32755",
    )
    mp = pytest.MonkeyPatch()
    mp.setattr(plt.Figure, "savefig", keep)
    try:
        path = plot_quadrat_density(q, tmp_path / "d.png", label="urchin")
    finally:
        mp.undo()
    assert path.read_bytes()[:4] == b"\x89PNG"
    fig = captured["fig"]
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("Easting (m)", "Northing (m)")
    assert ax.get_title() == "urchin: density in 2 quadrats of 2 m"
    bars = [a for a in ax.artists if isinstance(a, ScaleBar)]
    assert len(bars) == 1 and bars[0].dx == 1.0 and bars[0].units == "m"  # 1 CRS unit = 1 m
    arrows = [t for t in ax.texts if t.get_text() == "N" and getattr(t, "arrow_patch", None)]
    assert len(arrows) == 1
    tip, tail = arrows[0].xy, arrows[0].xyann
    assert tip[0] == tail[0] and tip[1] > tail[1]  # points up the map: grid north
    colourbar = fig.axes[1]
    assert "individuals m$^{-2}$" in colourbar.get_ylabel()
    assert colourbar.get_ylim() == pytest.approx((0.0, 0.75))


def test_hypotheses_have_whole_number_abundance_ticks(tmp_path):
    from reefcensus.report.figures import plot_hypotheses, pyplot

    plt = pyplot()
    hyp = pd.DataFrame(
        {"label": "lobster", "group": 0, "rank": [0], "score": [96.7], "abundance": [7]}
    )
    captured = {}
    real_save = plt.Figure.savefig
    mp = pytest.MonkeyPatch()
    mp.setattr(
        plt.Figure,
        "savefig",
        lambda f, *a, **k: (captured.setdefault("f", f), real_save(f, *a, **k)),
    )
    try:
        plot_hypotheses(hyp, tmp_path / "h.png")
    finally:
        mp.undo()
    ticks = captured["f"].axes[0].get_xticks()
    assert len(ticks) >= 2 and np.allclose(ticks, np.round(ticks))
