"""Figures a person would rather look at than read."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
from rasterio.enums import Resampling

from reefcensus.formats.geotiff import open_raster


def read_decimated(raster_path, bands: list[int], *, max_pixels: int = 1000, masked=False):
    """Bands of a raster read at most ``max_pixels`` on a side (averaged, never whole), and
    its extent ``(left, right, bottom, top)`` for matplotlib."""
    with open_raster(raster_path) as ds:
        scale = max(1.0, max(ds.width, ds.height) / max_pixels)
        shape = (int(ds.height / scale), int(ds.width / scale))
        data = ds.read(
            bands, out_shape=(len(bands), *shape), masked=masked, resampling=Resampling.average
        )
        extent = (ds.bounds.left, ds.bounds.right, ds.bounds.bottom, ds.bounds.top)
    return data, extent


#: every map's size: 600 x 552 px, which a 420 px phone screen shows with 10 pt text still
#: readable (a larger figure in inches would shrink its text further)
MAP_SIZE_IN, MAP_DPI = (5.0, 4.6), 120

#: where a map's furniture goes: north arrow top left, scale bar bottom left, legend top right
NORTH_ARROW_XY = (0.06, 0.94)


def add_north_arrow(ax, *, xy: tuple[float, float] = NORTH_ARROW_XY) -> None:
    """A small arrow labelled N pointing up the map: grid north, the survey CRS's y axis
    (Northing), in axes coordinates so it stays put whatever the extent."""
    import matplotlib.patheffects as pe

    halo = [pe.withStroke(linewidth=2.5, foreground="white")]
    ax.annotate(
        "N",
        xy=xy,
        xytext=(xy[0], xy[1] - 0.11),
        xycoords="axes fraction",
        textcoords="axes fraction",
        ha="center",
        va="top",
        fontsize=9,
        fontweight="bold",
        path_effects=halo,
        arrowprops={"facecolor": "black", "edgecolor": "white", "width": 2.5, "headwidth": 8},
        zorder=10,
    )


def decorate_map(ax, *, title: str | None = None) -> None:
    """What makes a plot of the world frame a map: axes in metres (Easting, Northing) with
    plain ticks, equal scale, a scale bar (matplotlib-scalebar; the survey CRS is always in
    metres, :func:`reefcensus.crs.parse_crs` checks it) and a north arrow."""
    from matplotlib_scalebar.scalebar import ScaleBar

    ax.set_xlabel("Easting (m)")
    ax.set_ylabel("Northing (m)")
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.tick_params(axis="x", labelrotation=30)
    ax.add_artist(
        ScaleBar(
            1.0,
            "m",
            location="lower left",
            box_alpha=0.75,
            length_fraction=0.25,
            font_properties={"size": 8},
        )
    )
    add_north_arrow(ax)
    if title is not None:
        ax.set_title(title)


def plot_survey_overview(survey, path: str | PathLike[str], *, max_pixels: int = 1200) -> Path:
    """The vehicle track (image positions) over the mosaic, or over the DEM when there is no
    mosaic; the raster is read decimated, never whole.  Returns the PNG path."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=MAP_SIZE_IN, dpi=MAP_DPI)
    raster = survey.mosaic_path or survey.dem_path
    if raster is not None:
        with open_raster(raster) as ds:
            bands = [1, 2, 3] if ds.count >= 3 else [1]
        data, extent = read_decimated(raster, bands, max_pixels=max_pixels, masked=True)
        if len(bands) == 3:
            rgb = np.moveaxis(data.filled(0), 0, -1).astype(float)
            rgb = rgb / max(1.0, float(np.percentile(rgb, 99.5)))
            ax.imshow(rgb.clip(0, 1), extent=extent, interpolation="nearest")
        else:
            im = ax.imshow(data[0], extent=extent, cmap="viridis", interpolation="nearest")
            fig.colorbar(im, ax=ax, label="elevation (m)", shrink=0.8)
    img = survey.images
    if len(img):
        ax.plot(img["x"], img["y"], "-", color="white", lw=0.8, alpha=0.8, label="vehicle track")
        sc = ax.scatter(
            img["x"],
            img["y"],
            c=img["timestamp"] - img["timestamp"].min(),
            s=6,
            cmap="plasma",
            zorder=3,
            label="image positions (colour: time)",
        )
        fig.colorbar(sc, ax=ax, label="time since start (s)", shrink=0.8)
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    decorate_map(
        ax,
        title=f"{survey.name}: {len(img)} images",
    )
    return save_figure(fig, path)


def write_raster_preview(
    raster_path: str | PathLike[str], path: str | PathLike[str], *, max_pixels: int = 1000
) -> Path:
    """A PNG preview of an RGB GeoTIFF (read decimated, never whole)."""
    import cv2

    data, _ = read_decimated(raster_path, [1, 2, 3], max_pixels=max_pixels)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.moveaxis(data, 0, -1)[..., ::-1])
    return path


def write_frame_with_boxes(
    image_path: str | PathLike[str], boxes, path: str | PathLike[str], *, scale: int = 2
) -> Path:
    """A raw frame with boxes drawn: ``boxes`` rows have ``xmin, ymin, xmax, ymax, label``
    (reefcensus pixel convention)."""
    import cv2

    img = cv2.imread(str(image_path))
    if img is None:
        raise FileNotFoundError(image_path)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    colours = {"urchin": (255, 255, 0), "lobster": (0, 220, 255)}
    for b in boxes.itertuples(index=False):
        p0 = (int((b.xmin + 0.5) * scale), int((b.ymin + 0.5) * scale))
        p1 = (int((b.xmax + 0.5) * scale), int((b.ymax + 0.5) * scale))
        colour = colours.get(b.label, (255, 255, 255))
        cv2.rectangle(img, p0, p1, colour, 1)
        cv2.putText(
            img,
            str(b.label),
            (p0[0], max(10, p0[1] - 3)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            colour,
            1,
            cv2.LINE_AA,
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


def survey_hypotheses(hypotheses):
    """Survey-level hypotheses from per-group ones: the best of every group, and each
    alternative of one group with the best of all others (score and total abundance)."""
    import pandas as pd

    best = hypotheses[hypotheses["rank"] == 0].set_index(["label", "group"])
    total_score, total_n = float(best["score"].sum()), int(best["abundance"].sum())
    key = list(zip(hypotheses["label"], hypotheses["group"], strict=True))
    base_s = best["score"].reindex(key).to_numpy()
    base_n = best["abundance"].reindex(key).to_numpy()
    alt = pd.DataFrame(
        {
            "score": total_score - base_s + hypotheses["score"].to_numpy(),
            "abundance": total_n - base_n + hypotheses["abundance"].to_numpy(),
            "best": hypotheses["rank"].to_numpy() == 0,
        }
    )
    alt = alt[~alt["best"]]
    top = pd.DataFrame({"score": [total_score], "abundance": [total_n], "best": [True]})
    return pd.concat([top, alt], ignore_index=True).sort_values(
        "score", ascending=False, ignore_index=True
    )


def plot_hypotheses(hypotheses, path: str | PathLike[str]) -> Path:
    """Hypothesis score against abundance for the whole survey (thesis Fig. 5.15): the best
    hypothesis (ringed) and its neighbours that change one group's association."""
    plt = pyplot()

    sh = survey_hypotheses(hypotheses)
    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=120)
    ax.scatter(sh["abundance"], sh["score"], s=14, alpha=0.6, label="hypotheses")
    b = sh.iloc[0]
    ax.scatter(
        [b["abundance"]],
        [b["score"]],
        s=90,
        facecolors="none",
        edgecolors="k",
        label=f"best: {int(b['abundance'])} individuals",
    )
    from matplotlib.ticker import MaxNLocator

    # whole numbers only; MaxNLocator falls back to fractions with < 2 integers in view
    lo, hi = int(sh["abundance"].min()), int(sh["abundance"].max())
    ax.set_xlim(lo - 1, hi + 1)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("abundance (individuals)")
    ax.set_ylabel("hypothesis score (log-likelihood ratio)")
    ax.legend(loc="best")
    return save_figure(fig, path)


def plot_abundance_posterior(pmf, meta: dict, path: str | PathLike[str], truth=None) -> Path:
    """The abundance posterior (bars), its 95 % interval (shaded), mean and MAP (lines)."""
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.bar(pmf["abundance"], pmf["probability"], width=0.8, color="#4c72b0", label="posterior")
    lo, hi = meta["abundance_low_95"], meta["abundance_high_95"]
    ax.axvspan(lo - 0.5, hi + 0.5, color="#4c72b0", alpha=0.12, label=f"95 % interval {lo}-{hi}")
    ax.axvline(
        meta["abundance_mean"], color="k", lw=1.2, label=f"mean {meta['abundance_mean']:.1f}"
    )
    if "abundance_map" in meta:
        ax.axvline(
            meta["abundance_map"],
            color="k",
            ls=":",
            lw=1.2,
            label=f"MAP association {meta['abundance_map']}",
        )
    if truth is not None:
        ax.axvline(truth, color="#c44e52", lw=2, label=f"truth {truth}")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("abundance (distinct individuals detected)")
    ax.set_ylabel("posterior probability")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def plot_raster(
    tif: Path,
    path: Path,
    title: str,
    label: str,
    points=None,
    *,
    points_label: str = "points",
    band: int = 1,
) -> Path:
    """One band of a GeoTIFF as a map with a colour bar (``label``: what and its unit), the
    band's description after ``title`` (e.g. the quadrat size of a rugosity band), optional
    points on top (``(n, 2)`` x, y, in the legend as ``points_label``), a scale bar and a
    north arrow (PNG)."""
    plt = pyplot()
    import rasterio

    with rasterio.open(tif) as ds:
        data = ds.read(band, masked=True)
        b = ds.bounds
        description = ds.descriptions[band - 1]
    fig, ax = plt.subplots(figsize=MAP_SIZE_IN, dpi=MAP_DPI)
    im = ax.imshow(data, extent=(b.left, b.right, b.bottom, b.top), cmap="viridis")
    if points is not None and len(points):
        ax.scatter(
            points[:, 0],
            points[:, 1],
            s=8,
            c="w",
            edgecolors="k",
            linewidths=0.4,
            label=f"{points_label} ({len(points)})",
        )
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    fig.colorbar(im, ax=ax, label=label, shrink=0.8)
    decorate_map(
        ax,
        title=description
        if description and description.startswith(title)
        else (f"{title}: {description}" if description else title),
    )
    return save_figure(fig, path)


def plot_quadrat_density(
    quadrats,
    path: str | PathLike[str],
    *,
    label: str,
    background: str | PathLike[str] | None = None,
    max_pixels: int = 800,
) -> Path:
    """Quadrats coloured by the density of ``label`` (individuals m⁻², colour bar from 0)
    over the decimated mosaic in grey.

    ``quadrats`` is a GeoDataFrame of the quadrat polygons with ``density_per_m2`` and
    ``count``; quadrats with no individual are drawn too (density 0)."""
    from matplotlib.colors import Normalize

    plt = pyplot()
    fig, ax = plt.subplots(figsize=MAP_SIZE_IN, dpi=MAP_DPI)
    if background is not None:
        data, extent = read_decimated(background, [1, 2, 3], max_pixels=max_pixels, masked=True)
        grey = data.filled(0).astype(float).mean(axis=0)
        top = max(1.0, float(np.percentile(grey, 99.5)))
        ax.imshow(grey / top, extent=extent, cmap="gray", vmin=0, vmax=1, alpha=0.6)
    dens = quadrats["density_per_m2"].to_numpy(float)
    norm = Normalize(vmin=0, vmax=max(float(np.nanmax(dens)) if len(dens) else 0.0, 1e-9))
    quadrats.plot(
        column="density_per_m2",
        ax=ax,
        cmap="magma_r",
        norm=norm,
        alpha=0.8,
        edgecolor="k",
        linewidth=0.3,
    )
    sm = plt.cm.ScalarMappable(norm=norm, cmap="magma_r")
    fig.colorbar(sm, ax=ax, label=f"{label} density (individuals m$^{{-2}}$)", shrink=0.8)
    if len(quadrats):
        side = float(np.sqrt(quadrats["area_m2"].iloc[0]))
        size = f"{len(quadrats)} quadrats of {side:g} m"
    else:
        size = "no quadrats"
    decorate_map(ax, title=f"{label}: density in {size}")
    return save_figure(fig, path)


def plot_individuals_map(
    localised,
    individuals,
    path: str | PathLike[str],
    *,
    mosaic_path: str | PathLike[str] | None = None,
    max_pixels: int = 800,
) -> Path:
    """Localised detections (dots, ``status == 'hit'``) and the individuals they were
    aggregated into (rings), one colour per label, over the decimated mosaic."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=MAP_SIZE_IN, dpi=MAP_DPI)
    if mosaic_path is not None:
        data, extent = read_decimated(mosaic_path, [1, 2, 3], max_pixels=max_pixels)
        ax.imshow(np.moveaxis(data, 0, -1), extent=extent)
    hit = localised[localised["status"] == "hit"]
    colours = {"urchin": "cyan", "lobster": "orange"}
    for label, g in hit.groupby("label"):
        ax.scatter(
            g["x"],
            g["y"],
            s=4,
            alpha=0.5,
            c=colours.get(str(label), "w"),
            label=f"{label} detections ({len(g)})",
        )
    for label, g in individuals.groupby("label"):
        ax.scatter(
            g["x"],
            g["y"],
            s=30,
            facecolors="none",
            edgecolors=colours.get(str(label), "w"),
            label=f"{label} individuals ({len(g)})",
        )
    if len(hit) or len(individuals):
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    decorate_map(ax, title="localised detections and individuals")
    return save_figure(fig, path)


def save_figure(fig, path) -> Path:
    """Lay out, write atomically (creating the folder) and close a figure; returns its path."""
    import matplotlib.pyplot as plt

    from reefcensus.fileio import atomic_path

    path = Path(path)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_detection_map(
    mosaic_path: str | PathLike[str],
    detections,
    path: str | PathLike[str],
    *,
    truth=None,
    max_pixels: int = 1200,
    title: str | None = None,
) -> Path:
    """Detections (``x, y, label, score`` in the mosaic CRS) over the decimated mosaic,
    with the truth as open circles when given."""
    plt = pyplot()
    data, extent = read_decimated(mosaic_path, [1, 2, 3], max_pixels=max_pixels)
    fig, ax = plt.subplots(figsize=MAP_SIZE_IN, dpi=MAP_DPI)
    ax.imshow(np.moveaxis(data, 0, -1), extent=extent, interpolation="nearest")
    colours = {"urchin": "yellow", "lobster": "cyan"}
    for label, g in detections.groupby("label"):
        ax.scatter(
            g["x"],
            g["y"],
            s=14,
            marker="s",
            facecolors="none",
            edgecolors=colours.get(str(label), "magenta"),
            linewidths=1.0,
            label=f"{label}: {len(g)} detected",
        )
    if truth is not None and len(truth):
        ax.scatter(
            truth["x"],
            truth["y"],
            s=40,
            facecolors="none",
            edgecolors="red",
            linewidths=0.6,
            label=f"truth: {len(truth)}",
        )
    if len(detections) or (truth is not None and len(truth)):
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    decorate_map(
        ax,
        title=title or f"{len(detections)} detections on {Path(mosaic_path).name}",
    )
    return save_figure(fig, path)


def plot_roc(roc: dict, path: str | PathLike[str], *, title: str = "ROC of verified detections"):
    """ROC curve with the threshold nearest (FPR=0, TPR=1) marked (thesis Fig. 5.4)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.8, 4.5), dpi=120)
    ax.plot(roc["fpr"], roc["tpr"], "-", color="C0", label=f"AUC {roc['auc']:.3f}")
    ax.plot([0, 1], [0, 1], ":", color="grey", lw=0.8)
    ax.plot(
        [roc["best_fpr"]],
        [roc["best_tpr"]],
        "o",
        color="C3",
        label=f"threshold {roc['best_threshold']:.2f} (nearest (0, 1))",
    )
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{title}\n{roc['n_true']} true, {roc['n_false']} false")
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, path)


def plot_precision_recall(result: dict, path: str | PathLike[str]) -> Path:
    """Precision-recall curves at IoU 0.5, one per class, with the AP in the legend."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.8, 4.5), dpi=120)
    for label, (recall, precision) in result["pr"].items():
        ax.plot(recall, precision, "-", label=f"{label}: AP {result['per_class'][label]:.3f}")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.set_title(f"precision-recall at IoU 0.5 (mAP {result['map']:.3f})")
    ax.legend(loc="lower left", fontsize=8)
    return save_figure(fig, path)


def plot_iou_vs_cover(
    scores, path: str | PathLike[str], *, window: int = 10, low_cover: float | None = None
) -> Path:
    """IoU per test tile against its true cover, with a ``window``-tile moving average and
    its standard error band, one colour per model (thesis Fig. 6.8); a dotted line at
    ``low_cover`` (a fraction, e.g. :data:`reefcensus.segment.evaluate.LOW_COVER`) when given."""
    from reefcensus.stats import moving_average

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
    for k, (name, g) in enumerate(scores.groupby("model", sort=False)):
        m = moving_average(g, window)
        colour = f"C{k}"
        ax.scatter(m["cover"] * 100, m["iou"], s=8, alpha=0.35, color=colour)
        ax.plot(m["cover"] * 100, m["iou_mean"], "-", color=colour, label=str(name))
        ax.fill_between(
            m["cover"] * 100,
            m["iou_mean"] - m["iou_se"],
            m["iou_mean"] + m["iou_se"],
            color=colour,
            alpha=0.2,
            lw=0,
        )
    if low_cover is not None:
        ax.axvline(
            low_cover * 100, color="grey", ls=":", lw=0.8, label=f"{100 * low_cover:g} % cover"
        )
    ax.set_xlabel("true cover in the tile (%)")
    ax.set_ylabel("IoU")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"IoU against cover ({window}-tile moving mean ± SE)")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_cover_overlay(
    mosaic_path: str | PathLike[str],
    mask_path: str | PathLike[str],
    path: str | PathLike[str],
    *,
    max_pixels: int = 1000,
    title: str = "predicted cover",
) -> Path:
    """The mosaic with the predicted mask (class 1) overlaid in magenta."""
    from matplotlib.patches import Patch

    plt = pyplot()
    rgb, extent = read_decimated(mosaic_path, [1, 2, 3], max_pixels=max_pixels)
    with open_raster(mask_path, require_crs=False) as ds:
        m = ds.read(1, out_shape=rgb.shape[1:], resampling=Resampling.nearest)
    fig, ax = plt.subplots(figsize=MAP_SIZE_IN, dpi=MAP_DPI)
    ax.imshow(np.moveaxis(rgb, 0, -1), extent=extent, interpolation="nearest")
    overlay = np.zeros((*m.shape, 4), np.float32)
    overlay[m == 1] = (1.0, 0.0, 1.0, 0.45)
    ax.imshow(overlay, extent=extent, interpolation="nearest")
    valid = m != 255
    cover = float((m[valid] == 1).mean()) if valid.any() else float("nan")
    ax.legend(
        handles=[Patch(facecolor=(1.0, 0.0, 1.0, 0.45), label="predicted cover (class 1)")],
        loc="upper right",
        fontsize=7,
        framealpha=0.8,
    )
    decorate_map(
        ax,
        title=f"{title}: {100 * cover:.1f} % of the surveyed area",
    )
    return save_figure(fig, path)


def plot_trend(summary, site: str, year: str, path: Path, *, interval: bool = False) -> Path:
    """Thesis Fig. 4.8: the mean per site over the years, bars +/- 1 SE (``mean, se``) or,
    with ``interval``, the interval ``low .. high`` (where it is NaN, no bar)."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    years = sorted(summary[year].unique())
    n_sites = summary[site].nunique()
    for k, (name, g) in enumerate(summary.groupby(site)):
        g = g.sort_values(year)
        dodge = 0.06 * (k - (n_sites - 1) / 2)  # sites side by side, their bars apart
        if interval:
            err = np.nan_to_num(
                np.vstack([g["mean"] - g["low"], g["high"] - g["mean"]]).astype(float)
            )
        else:
            err = g["se"].to_numpy(float)
        ax.errorbar(
            [years.index(v) + dodge for v in g[year]],
            g["mean"],
            yerr=err,
            capsize=3,
            marker="o",
            label=str(name),
        )
    ax.set_xticks(range(len(years)), [str(v) for v in years])
    ax.set_xlabel(year)
    ax.set_ylabel("mean (95 % interval)" if interval else "mean (+/- 1 SE)")
    ax.legend(title=site)
    return save_figure(fig, path)


def plot_presence_random(table, path: Path) -> Path:
    plt = pyplot()

    pres, rand = table.attrs["values"]
    cols = list(pres.columns)
    fig, axes = plt.subplots(1, len(cols), figsize=(3.2 * len(cols), 3), dpi=110, squeeze=False)
    for ax, c in zip(axes[0], cols, strict=True):
        ax.hist(rand[c].dropna(), bins=20, alpha=0.6, density=True, label="random")
        ax.hist(pres[c].dropna(), bins=20, alpha=0.6, density=True, label="presence")
        ax.set_title(c, fontsize=8)
    axes[0][0].legend()
    return save_figure(fig, path)


def plot_robustness(summary, path: Path) -> Path:
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), dpi=110)
    for ax, col, title in (
        (axes[0], "mean_wrong_above_truth", "wrong hypotheses above truth"),
        (axes[1], "top10pct_right_abundance", "top 10 % with the right abundance"),
    ):
        grid = summary.pivot(index="sigma2_factor", columns="density_factor", values=col)
        im = ax.imshow(grid.to_numpy(), origin="lower", cmap="viridis")
        ax.set_xticks(range(len(grid.columns)), [f"{v:g}x" for v in grid.columns])
        ax.set_yticks(range(len(grid.index)), [f"{v:g}x" for v in grid.index])
        ax.set_xlabel("density given / true")
        ax.set_ylabel("sigma^2 given / true")
        ax.set_title(title)
        for (i, j), v in np.ndenumerate(grid.to_numpy()):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax)
    return save_figure(fig, path)
