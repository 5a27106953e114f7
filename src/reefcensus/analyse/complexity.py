"""Structural complexity of the reef (thesis 6.2): pure functions, arrays in, numbers out.

From a mesh (``vertices (n, 3)``, ``faces (m, 3)``) in a window, or from a DEM grid:

- surface rugosity: 3D surface area / planar area;
- height range and height standard deviation (area-weighted over the surface);
- slope of the plane of best fit, and the plane-of-best-fit rugosity (Friedman et al. 2012:
  area divided by the area projected on that plane);
- fractal dimension by the height-variation method (``H ∝ L^(3-D)``) and the area method
  (``A(L) ∝ L^(2-D)``), as in the R package habtools;
- DEM rugosity by the surface-area method of Jenness (2004) and by the height-variation
  method of Torres-Pulliza et al. (2020), ``R = mean sqrt(H0^2 / (2 L0^2) + 1)``.

Every window metric has two conventions: ``habtools`` (default; the R package's definitions
and defaults, in :mod:`reefcensus.analyse.habtools`) and ``exact`` (the geometric definitions
here, exact on planes); :func:`dem_window_metrics` and :func:`mesh_metrics` say how they
differ.  :func:`dem_complexity_rasters` maps the same DEM metrics on moving quadrats, on the
DEM's grid; :func:`complexity_rasters` maps mesh metrics from :func:`bin_mesh` sums.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray


# --------------------------------------------------------------------------- mesh
def _clip(poly: NDArray, axis: int, value: float, keep_greater: bool) -> NDArray:
    """Sutherland-Hodgman: clip a planar polygon (k, 3) by the plane ``x[axis] = value``."""
    if len(poly) == 0:
        return poly
    out = []
    inside = (poly[:, axis] >= value) if keep_greater else (poly[:, axis] <= value)
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        ia, ib = inside[i], inside[(i + 1) % len(poly)]
        if ia:
            out.append(a)
        if ia != ib:
            t = (value - a[axis]) / (b[axis] - a[axis])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.empty((0, 3))


def _polygon_area(poly: NDArray) -> float:
    if len(poly) < 3:
        return 0.0
    c = np.cross(poly[1:-1] - poly[0], poly[2:] - poly[0])
    return float(0.5 * np.linalg.norm(c.sum(axis=0)))


def clip_mesh_to_window(
    vertices: ArrayLike, faces: ArrayLike, window: tuple[float, float, float, float]
) -> tuple[NDArray, list[NDArray]]:
    """The triangles inside the vertical prism over ``window`` ``(xmin, ymin, xmax, ymax)``:
    ``(whole triangles (k, 3, 3), clipped polygons)``; the triangles crossing the border are
    clipped exactly (Sutherland-Hodgman)."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    x0, y0, x1, y1 = window
    tri = v[f]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    touch = (hi[:, 0] >= x0) & (lo[:, 0] <= x1) & (hi[:, 1] >= y0) & (lo[:, 1] <= y1)
    inner = touch & (lo[:, 0] >= x0) & (hi[:, 0] <= x1) & (lo[:, 1] >= y0) & (hi[:, 1] <= y1)
    polys = []
    for t in tri[touch & ~inner]:
        p = _clip(t, 0, x0, True)
        p = _clip(p, 0, x1, False)
        p = _clip(p, 1, y0, True)
        p = _clip(p, 1, y1, False)
        if len(p) >= 3:
            polys.append(p)
    return tri[inner], polys


def best_fit_plane(points: ArrayLike, weights: ArrayLike | None = None) -> tuple[NDArray, NDArray]:
    """``(centroid, unit normal with positive z)`` of the least-squares plane."""
    p = np.asarray(points, dtype=float)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=float)
    c = (p * w[:, None]).sum(axis=0) / w.sum()
    cov = ((p - c) * w[:, None]).T @ (p - c)
    normal = np.linalg.eigh(cov)[1][:, 0]
    return c, normal if normal[2] >= 0 else -normal


def mesh_window_metrics(
    vertices: ArrayLike, faces: ArrayLike, window: tuple[float, float, float, float] | None = None
) -> dict:
    """Rugosity, height range/std, slope, plane-of-best-fit rugosity in a window (default:
    the mesh's bounding box).  Triangles straddling the window edge are clipped exactly."""
    v = np.asarray(vertices, dtype=float)
    if window is None:
        window = (v[:, 0].min(), v[:, 1].min(), v[:, 0].max(), v[:, 1].max())
    x0, y0, x1, y1 = window
    planar = (x1 - x0) * (y1 - y0)
    if planar <= 0:
        raise ValueError(f"window {window} has no area")
    whole, polys = clip_mesh_to_window(v, faces, window)
    if len(whole) == 0 and not polys:
        return {
            "surface_area_m2": 0.0,
            "planar_area_m2": planar,
            "rugosity": np.nan,
            "height_range": np.nan,
            "height_std": np.nan,
            "slope_deg": np.nan,
            "rugosity_best_fit_plane": np.nan,
        }
    areas = np.concatenate(
        [
            0.5
            * np.linalg.norm(
                np.cross(whole[:, 1] - whole[:, 0], whole[:, 2] - whole[:, 0]), axis=1
            ),
            np.array([_polygon_area(p) for p in polys]),
        ]
    )
    centroids = np.concatenate(
        [
            whole.mean(axis=1).reshape(-1, 3),
            np.array([p.mean(axis=0) for p in polys]).reshape(-1, 3),
        ]
    )
    zs = np.concatenate([whole[:, :, 2].ravel(), *(p[:, 2] for p in polys)])
    area = float(areas.sum())
    zc = centroids[:, 2]
    mean_z = float((zc * areas).sum() / area) if area > 0 else float(zc.mean())
    std_z = float(np.sqrt((areas * (zc - mean_z) ** 2).sum() / area)) if area > 0 else 0.0
    _, normal = best_fit_plane(centroids, areas if area > 0 else None)
    slope = float(np.degrees(np.arccos(np.clip(normal[2], -1, 1))))
    projected = planar / max(normal[2], 1e-12)  # the window's area on the best-fit plane
    return {
        "surface_area_m2": area,
        "planar_area_m2": planar,
        "rugosity": area / planar,
        "height_range": float(zs.max() - zs.min()),
        "height_std": std_z,
        "slope_deg": slope,
        "rugosity_best_fit_plane": area / projected,
    }


# --------------------------------------------------------------------------- DEM
def jenness_rugosity(dem: ArrayLike, resolution_m: float) -> NDArray[np.float64]:
    """Per-cell surface-area rugosity (Jenness 2004): the eight triangles joining a cell's
    centre to its neighbours' centres, each cut to the part inside the cell (half of every
    edge), summed and divided by the cell's planar area.  Edge cells are NaN."""
    z = np.asarray(dem, dtype=float)
    r = resolution_m
    c = z[1:-1, 1:-1]
    nb = {
        (dy, dx): z[1 + dy : z.shape[0] - 1 + dy, 1 + dx : z.shape[1] - 1 + dx]
        for dy in (-1, 0, 1)
        for dx in (-1, 0, 1)
        if (dy, dx) != (0, 0)
    }
    ring = [(-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1)]

    def half(a, b, planar):
        return 0.5 * np.sqrt(planar**2 + (a - b) ** 2)

    total = np.zeros_like(c)
    for i in range(8):
        p, q = ring[i], ring[(i + 1) % 8]
        dp = r * np.hypot(*p)
        dq = r * np.hypot(*q)
        a = half(c, nb[p], dp)
        b = half(c, nb[q], dq)
        e = half(nb[p], nb[q], r)  # neighbouring ring cells are one cell apart
        s = (a + b + e) / 2
        total += np.sqrt(np.clip(s * (s - a) * (s - b) * (s - e), 0, None))
    out = np.full(z.shape, np.nan)
    out[1:-1, 1:-1] = total / (r * r)
    return out


def hvar_rugosity(dem: ArrayLike, resolution_m: float, L0_m: float) -> float:
    """Height-variation rugosity (Torres-Pulliza et al. 2020): ``mean sqrt(H0^2/(2 L0^2)+1)``
    over non-overlapping L0 x L0 windows, ``H0`` the height range in each."""
    H, L = window_height_ranges(dem, resolution_m, L0_m)
    return float(np.nanmean(np.sqrt(H**2 / (2 * L**2) + 1)))


def window_height_ranges(dem: ArrayLike, resolution_m: float, L_m: float) -> tuple[NDArray, float]:
    """Height ranges in non-overlapping windows of about ``L_m``, and the extent those
    ranges span: ``(k - 1) * resolution`` for ``k`` cell centres (so a plane of slope ``s``
    gives ``H = s L`` exactly)."""
    z = np.asarray(dem, dtype=float)
    k = max(2, round(L_m / resolution_m))
    ny, nx = z.shape[0] // k, z.shape[1] // k
    if ny == 0 or nx == 0:
        raise ValueError(f"window {L_m} m is larger than the DEM")
    blocks = z[: ny * k, : nx * k].reshape(ny, k, nx, k)
    with warnings.catch_warnings():  # windows with no data give NaN, on purpose
        warnings.simplefilter("ignore", RuntimeWarning)
        H = (np.nanmax(blocks, axis=(1, 3)) - np.nanmin(blocks, axis=(1, 3))).ravel()
    return H, (k - 1) * resolution_m


def fractal_dimension_hvar(
    dem: ArrayLike, resolution_m: float, scales_m: ArrayLike | None = None
) -> float:
    """Height-variation fractal dimension: ``D = 3 - b``, ``b`` the slope of log mean height
    range against log window size."""
    z = np.asarray(dem, dtype=float)
    extent = min(z.shape) * resolution_m
    L = np.asarray(
        scales_m if scales_m is not None else extent / 2.0 ** np.arange(1, 6), dtype=float
    )
    L = L[L >= 2 * resolution_m]
    pairs = [window_height_ranges(z, resolution_m, s) for s in L]
    H = np.array([np.nanmean(h) for h, _ in pairs])
    Le = np.array([e for _, e in pairs])
    ok = H > 0
    if ok.sum() < 2:  # too small a DEM for two scales
        return np.nan
    b = np.polyfit(np.log(Le[ok]), np.log(H[ok]), 1)[0]
    return float(3 - b)


def dem_surface_area(dem: ArrayLike, resolution_m: float) -> float:
    """Surface area of the DEM's triangulated surface (two triangles per 2 x 2 cell-centre
    quad)."""
    z = np.asarray(dem, dtype=float)
    r = resolution_m
    a, b, c, d = z[:-1, :-1], z[:-1, 1:], z[1:, :-1], z[1:, 1:]
    n1 = np.stack([-(b - a) * r, -(c - a) * r, np.full(a.shape, r * r)], axis=-1)
    n2 = np.stack([-(d - c) * r, -(d - b) * r, np.full(a.shape, r * r)], axis=-1)
    return float(np.nansum(np.linalg.norm(n1, axis=-1) + np.linalg.norm(n2, axis=-1)) / 2)


def fractal_dimension_area(dem: ArrayLike, resolution_m: float, factors=(1, 2, 4, 8)) -> float:
    """Area fractal dimension: ``D = 2 - b``, ``b`` the slope of log surface area against log
    resolution (the DEM resampled by block means)."""
    z = np.asarray(dem, dtype=float)
    res, areas = [], []
    for f in factors:
        ny, nx = z.shape[0] // f, z.shape[1] // f
        if ny < 3 or nx < 3:
            break
        zz = z[: ny * f, : nx * f].reshape(ny, f, nx, f).mean(axis=(1, 3))
        res.append(resolution_m * f)
        areas.append(
            dem_surface_area(zz, resolution_m * f) / ((ny - 1) * (nx - 1) * (resolution_m * f) ** 2)
        )
    if len(res) < 2:  # too small a DEM for two scales
        return np.nan
    b = np.polyfit(np.log(res), np.log(areas), 1)[0]
    return float(2 - b)


CONVENTIONS = ("habtools", "exact")
DEM_METHODS = ("area", "hvar")
FD_METHODS = ("hvar", "area", "sd")


def _check_convention(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown convention {convention!r}; choose one of {CONVENTIONS}")


def block_mean(dem: ArrayLike, factor: int) -> NDArray[np.float64]:
    """Means of ``factor x factor`` blocks from the top-left corner (partial blocks at the
    right and bottom are dropped): ``(ny // factor, nx // factor)``."""
    z = np.asarray(dem, dtype=float)
    if factor <= 1:
        return z
    ny, nx = z.shape[0] // factor, z.shape[1] // factor
    with warnings.catch_warnings():  # blocks with no data give NaN, on purpose
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(z[: ny * factor, : nx * factor].reshape(ny, factor, nx, factor), (1, 3))


def dem_window_metrics(
    dem: ArrayLike,
    resolution_m: float,
    *,
    method: str = "area",
    L0_m: float | None = None,
    convention: str = "habtools",
    lvec_m: ArrayLike | None = None,
    fd_method: str | None = None,
    origin_m: tuple[float, float] | None = None,
) -> dict:
    """Rugosity, height range and std, slope of the best-fit plane and fractal dimension of a
    DEM window, under one of two conventions.

    ``habtools`` (default) gives the numbers of habtools 1.1.1 (:mod:`.habtools`):
    ``rg(dem, L0, method)``, ``hr(dem)`` and ``fd(dem, method = fd_method, lvec)``, with its
    defaults (``L0``: the DEM's resolution for ``area``, 5 cells for ``hvar``; ``lvec``: its
    default scales).  ``exact`` keeps reefcensus' own geometric definitions, which are exact
    on planes: Jenness rugosity of the interior cells (edge cells have no neighbours, so they
    are left out rather than padded flat) of the DEM block-averaged to ``L0``; height-variation
    rugosity dividing each tile's range by the span of its cell centres, ``(k - 1) res``
    (habtools divides by ``L0 = k res``, so a plane of slope ``s`` reads ``s (k-1)/k``); and
    fractal dimensions from the log of mean ranges (hvar) or block-averaged areas (area).

    Parameters
    ----------
    dem : (ny, nx) float
        Heights, m, row 0 north; NaN for no data.
    resolution_m : float
        Square cell side, m.
    method : {"area", "hvar"}
        Rugosity method.
    L0_m : float, optional
        Grain of the rugosity, m (see above for the defaults).
    convention : {"habtools", "exact"}
    lvec_m : (k,) float, optional
        Scales of the fractal dimension, m.
    fd_method : {"hvar", "area", "sd"}, optional
        Fractal dimension method (default: the rugosity method; ``sd`` is habtools only).
    origin_m : (x_left, y_top), optional
        The window's west and north edges in its CRS, m: with them, habtools' area
        resampling averages by terra's factor bit for bit (see
        :func:`.habtools.resample`).

    Returns
    -------
    dict
        ``rugosity``, ``height_range`` (m), ``height_std`` (m), ``slope_deg``,
        ``fractal_dimension``, and what was used: ``method``, ``fd_method``, ``convention``,
        ``L0_m``, ``lvec_m``.
    """
    from reefcensus.analyse import habtools as ht

    _check_convention(convention)
    if method not in DEM_METHODS:
        raise ValueError(f"unknown method {method!r}; choose 'area' or 'hvar'")
    fd_method = fd_method or method
    if fd_method not in FD_METHODS:
        raise ValueError(f"unknown fractal dimension method {fd_method!r}; choose {FD_METHODS}")
    z = np.asarray(dem, dtype=float)
    r = float(resolution_m)
    ny, nx = z.shape
    yy, xx = np.mgrid[0:ny, 0:nx]
    ok = np.isfinite(z)
    pts = np.column_stack([xx[ok] * r, -yy[ok] * r, z[ok]])
    _, normal = best_fit_plane(pts)
    lvec = None if lvec_m is None else np.sort(np.asarray(lvec_m, dtype=float))
    if convention == "habtools":
        L0 = float(L0_m) if L0_m is not None else (r if method == "area" else 5 * r)
        if method == "area":
            rug = ht.rg_area(z, r, L0, origin_m=origin_m)
        else:
            rug = ht.rg_hvar(z, r, L0)
        if lvec is None:
            lvec = ht.default_lvec(fd_method, z.shape, r)
        if fd_method == "area":
            fd = ht.fd_area(z, r, lvec, origin_m=origin_m)
        else:
            fd = (ht.fd_hvar if fd_method == "hvar" else ht.fd_sd)(z, r, lvec)
    else:
        if method == "area":
            L0 = float(L0_m) if L0_m is not None else r
            f = max(1, round(L0 / r))
            L0 = f * r
            rug = float(np.nanmean(jenness_rugosity(block_mean(z, f), L0)))
        else:
            L0 = float(L0_m) if L0_m is not None else max(r * 4, min(ny, nx) * r / 8)
            rug = hvar_rugosity(z, r, L0)
        if fd_method == "hvar":
            fd = fractal_dimension_hvar(z, r, lvec)
            if lvec is None:
                extent = min(z.shape) * r
                lvec = extent / 2.0 ** np.arange(1, 6)
                lvec = np.sort(lvec[lvec >= 2 * r])
        elif fd_method == "area":
            factors = (1, 2, 4, 8) if lvec is None else tuple(max(1, round(v / r)) for v in lvec)
            fd = fractal_dimension_area(z, r, factors)
            lvec = np.array(factors, dtype=float) * r
        else:
            raise ValueError("fractal dimension method 'sd' exists under convention habtools only")
    return {
        "rugosity": rug,
        "height_range": float(np.nanmax(z) - np.nanmin(z)),
        "height_std": float(np.nanstd(z)),
        "slope_deg": float(np.degrees(np.arccos(np.clip(normal[2], -1, 1)))),
        "fractal_dimension": float(fd),
        "method": method,
        "fd_method": fd_method,
        "convention": convention,
        "L0_m": float(L0),
        "lvec_m": [float(v) for v in lvec],
    }


def mesh_metrics(
    vertices: ArrayLike,
    faces: ArrayLike,
    window: tuple[float, float, float, float] | None = None,
    *,
    convention: str = "habtools",
    lvec_m: ArrayLike | None = None,
) -> dict:
    """Rugosity, height range and fractal dimension of a mesh (or of a window of it).

    ``habtools``: ``rg(mesh) = vcgArea(mesh) / planar(mesh)`` at the mesh's own resolution
    (``planar``: the area of the concave hull of the vertices, concaveman with concavity 1
    and length threshold the mean edge length), ``hr`` the vertices' height range and
    ``fd_cubes``.  A window keeps the triangles wholly inside it.  ``exact``: the surface
    clipped exactly to the window (default: the bounding box) over the window's area, and the
    height-variation dimension of its gridded top surface (:func:`mesh_window_metrics`).

    Returns
    -------
    dict
        ``surface_area_m2``, ``planar_area_m2``, ``rugosity``, ``height_range``,
        ``fractal_dimension``, ``resolution_m``, ``convention`` (``exact`` adds
        ``height_std``, ``slope_deg``, ``rugosity_best_fit_plane``; ``habtools`` adds
        ``lvec_m``).
    """
    from reefcensus.analyse import habtools as ht

    _check_convention(convention)
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    if convention == "exact":
        out = mesh_window_metrics(v, f, window)
        out["fractal_dimension"] = mesh_fractal_dimension(v, f, window)
        out["resolution_m"] = ht.mesh_resolution(v, f)
        out["convention"] = "exact"
        return out
    if window is not None:
        x0, y0, x1, y1 = window
        tri = v[f]
        inside = (
            (tri[:, :, 0] >= x0).all(1)
            & (tri[:, :, 0] <= x1).all(1)
            & (tri[:, :, 1] >= y0).all(1)
            & (tri[:, :, 1] <= y1).all(1)
        )
        f = f[inside]
        if len(f) == 0:
            raise ValueError(f"window {window} holds no whole triangle of the mesh")
        used = np.unique(f)
        remap = np.full(len(v), -1)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
    res = ht.mesh_resolution(v, f)
    area = float(
        0.5
        * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    )
    planar = ht.planar(v, res)
    D, lvec, _ = ht.fd_cubes(v, f, lvec_m)
    return {
        "surface_area_m2": area,
        "planar_area_m2": planar,
        "rugosity": area / planar,
        "height_range": float(v[:, 2].max() - v[:, 2].min()),
        "fractal_dimension": D,
        "resolution_m": res,
        "convention": "habtools",
        "lvec_m": [float(x) for x in np.sort(lvec)],
    }


# --------------------------------------------------------------------------- rasters
RASTER_METRICS = ("rugosity", "height_range", "height_std")


def _window_sum(sat: NDArray, k: int) -> NDArray:
    """Sum over the k x k window centred on each cell from a summed-area table with a zero
    first row and column; NaN where the window leaves the grid."""
    ny, nx = sat.shape[0] - 1, sat.shape[1] - 1
    out = np.full((ny, nx), np.nan)
    lo = k // 2
    hi = k - lo
    r0, r1 = np.arange(ny) - lo, np.arange(ny) + hi
    c0, c1 = np.arange(nx) - lo, np.arange(nx) + hi
    rv = (r0 >= 0) & (r1 <= ny)
    cv = (c0 >= 0) & (c1 <= nx)
    R0, R1 = r0[rv][:, None], r1[rv][:, None]
    C0, C1 = c0[cv][None, :], c1[cv][None, :]
    out[np.ix_(rv, cv)] = sat[R1, C1] - sat[R0, C1] - sat[R1, C0] + sat[R0, C0]
    return out


def _sat(a: NDArray) -> NDArray:
    s = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    s[1:, 1:] = np.cumsum(np.cumsum(a, axis=0), axis=1)
    return s


def bin_mesh(
    vertices: ArrayLike, faces: ArrayLike, bounds: tuple[float, float, float, float], step_m: float
) -> dict[str, NDArray]:
    """Per-cell sums over a ``step_m`` grid from ``(xmin, ymax)`` (row 0 = north): 3D area,
    projected (planar) area, area x z, area x z^2, and the highest and lowest vertex.  Each
    triangle goes to the cell of its centroid, so a quadrat's area is exact up to the
    triangles crossing its border: the error is at most (triangle size / quadrat side) x 4 of
    the quadrat's area, well under 1 % for cm-scale meshes and quadrats of 0.5 m and more."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    x0, y0, x1, y1 = bounds
    nx, ny = int(np.ceil((x1 - x0) / step_m - 1e-9)), int(np.ceil((y1 - y0) / step_m - 1e-9))
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    planar = 0.5 * np.abs(cross[:, 2])
    cen = tri.mean(axis=1)
    col = np.floor((cen[:, 0] - x0) / step_m).astype(np.int64)
    row = np.floor((y1 - cen[:, 1]) / step_m).astype(np.int64)
    ok = (col >= 0) & (col < nx) & (row >= 0) & (row < ny)
    flat = row[ok] * nx + col[ok]

    def total(w: NDArray) -> NDArray:
        return np.bincount(flat, weights=w[ok], minlength=nx * ny).reshape(ny, nx)

    out = {
        "area": total(area),
        "planar": total(planar),
        "az": total(area * cen[:, 2]),
        "az2": total(area * cen[:, 2] ** 2),
    }
    vc = np.floor((v[:, 0] - x0) / step_m).astype(np.int64)
    vr = np.floor((y1 - v[:, 1]) / step_m).astype(np.int64)
    vok = (vc >= 0) & (vc < nx) & (vr >= 0) & (vr < ny)
    zmax = np.full(nx * ny, -np.inf)
    zmin = np.full(nx * ny, np.inf)
    np.maximum.at(zmax, vr[vok] * nx + vc[vok], v[vok, 2])
    np.minimum.at(zmin, vr[vok] * nx + vc[vok], v[vok, 2])
    out["zmax"], out["zmin"] = zmax.reshape(ny, nx), zmin.reshape(ny, nx)
    return out


#: a grid cell counts as inside the surface when its triangles cover at least this share of
#: it (centroid binning of triangles a third of a cell wide already swings coverage by 20 %)
COVERED_SHARE = 0.5


def complexity_rasters(
    bins: dict[str, NDArray], step_m: float, sizes_m: ArrayLike, metric: str = "rugosity"
) -> NDArray:
    """A metric on moving quadrats of each size (centred on every cell), from
    :func:`bin_mesh` sums, with summed-area tables (O(1) per quadrat).

    A quadrat counts only where it lies inside the surface: every cell in it covered
    (projected triangle area at least ``COVERED_SHARE`` of the cell) and inside the grid;
    elsewhere NaN.  Rugosity is the 3D area over the quadrat's area, or over the projected
    area of the same triangles where that is smaller (a cell on the surface's edge, or
    centroid binning leaving a sliver out): clipped and renormalised, so never below 1;
    overhangs project more than the quadrat and keep the quadrat's area.

    Returns
    -------
    (len(sizes), ny, nx) float
    """
    from scipy.ndimage import maximum_filter, minimum_filter

    if metric not in RASTER_METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose one of {RASTER_METRICS}")
    sat_a = _sat(bins["area"])
    sat_p = _sat(bins["planar"])
    sat_z = _sat(bins["az"])
    sat_z2 = _sat(bins["az2"])
    sat_in = _sat((bins["planar"] >= COVERED_SHARE * step_m**2).astype(float))
    layers = []
    for size in np.asarray(sizes_m, dtype=float):
        k = max(1, round(size / step_m))
        a = _window_sum(sat_a, k)
        inside = _window_sum(sat_in, k) >= k * k - 0.5
        if metric == "rugosity":
            with np.errstate(invalid="ignore", divide="ignore"):
                layer = a / np.minimum(_window_sum(sat_p, k), (k * step_m) ** 2)
        elif metric == "height_std":
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = _window_sum(sat_z, k) / a
                layer = np.sqrt(np.clip(_window_sum(sat_z2, k) / a - mean**2, 0, None))
        else:
            # scipy's size-k window spans i - k//2 .. i - k//2 + k - 1, as the SAT window does
            hi = maximum_filter(bins["zmax"], size=k, mode="constant", cval=-np.inf)
            lw = minimum_filter(bins["zmin"], size=k, mode="constant", cval=np.inf)
            layer = np.where(np.isfinite(a), hi - lw, np.nan)
            layer[~np.isfinite(layer)] = np.nan
        layer[~inside] = np.nan
        layers.append(layer)
    return np.stack(layers)


def snapped_bounds(
    bounds: tuple[float, float, float, float], step_m: float
) -> tuple[float, float, float, float]:
    """``bounds`` widened to whole multiples of ``step_m`` in the CRS, so that rasters of one
    step from any mesh share a grid."""
    x0, y0, x1, y1 = bounds
    return (
        float(np.floor(x0 / step_m + 1e-9) * step_m),
        float(np.floor(y0 / step_m + 1e-9) * step_m),
        float(np.ceil(x1 / step_m - 1e-9) * step_m),
        float(np.ceil(y1 / step_m - 1e-9) * step_m),
    )


def _whole(value: float, unit: float, what: str) -> int:
    n = round(value / unit)
    if n < 1 or abs(n * unit - value) > 1e-6 * unit:
        raise ValueError(f"{what} {value:g} m is not a whole number of {unit:g} m")
    return int(n)


def _sp_cells_window_edges(
    z: NDArray, cell_m: float, top: bool, bottom: bool, left: bool, right: bool
) -> NDArray:
    """:func:`.habtools.surface_area_cells` of every cell as if it lay on the named edges of a
    window (the neighbours beyond those edges replaced by the cell's own row / column, as
    ``sp::surfaceArea`` pads a grid)."""
    p = np.pad(z, 1, mode="edge")
    ny, nx = z.shape
    c = z

    def nb(dr: int, dc: int) -> NDArray:
        if (dr == -1 and top) or (dr == 1 and bottom):
            dr = 0
        if (dc == -1 and left) or (dc == 1 and right):
            dc = 0
        v = p[1 + dr : 1 + dr + ny, 1 + dc : 1 + dc + nx]
        return np.where(np.isnan(v), c, v)

    ring = [(-1, -1), (0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1)]
    radial = [cell_m * float(np.hypot(*o)) for o in ring]
    zr = [nb(*o) for o in ring]
    total = np.zeros_like(c)
    for t in range(8):
        l1 = 0.5 * np.sqrt(radial[t] ** 2 + (c - zr[t]) ** 2)
        l2 = 0.5 * np.sqrt(radial[t + 1] ** 2 + (c - zr[t + 1]) ** 2)
        l3 = 0.5 * np.sqrt(cell_m**2 + (zr[t] - zr[t + 1]) ** 2)
        s = (l1 + l2 + l3) / 2
        total += np.sqrt(np.clip(s * (s - l1) * (s - l2) * (s - l3), 0.0, None))
    return total


def _rect_sum(sat: NDArray, r0: NDArray, r1: NDArray, c0: NDArray, c1: NDArray) -> NDArray:
    """Sums over rows ``r0 .. r1 - 1`` and columns ``c0 .. c1 - 1`` (broadcast), 0 if empty."""
    r1 = np.maximum(r1, r0)
    c1 = np.maximum(c1, c0)
    return sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]


def dem_complexity_rasters(
    dem: ArrayLike,
    resolution_m: float,
    step_m: float,
    sizes_m: ArrayLike,
    metric: str = "rugosity",
    *,
    method: str = "area",
    L0_m: float | None = None,
    convention: str = "habtools",
) -> tuple[NDArray, int, float]:
    """A DEM metric on moving quadrats of each size, centred on every cell of a grid of
    ``step_m`` that shares the DEM's origin (``step_m`` a whole number of DEM cells; the
    last partial row/column of blocks is left out).

    Every value is exactly :func:`dem_window_metrics` (same ``method``, ``L0_m``,
    ``convention``) of the DEM cells of its quadrat; a quadrat that leaves the grid or holds a
    cell with no data is NaN.  Rugosity grains: ``L0_m`` (default: the DEM's cell for
    ``area``, 5 cells for ``hvar``) must divide ``step_m`` in whole DEM cells.

    Returns
    -------
    (layers (len(sizes), ny // m, nx // m) float, m = step / resolution, L0_m used)
    """
    from scipy.ndimage import maximum_filter, minimum_filter

    _check_convention(convention)
    if metric not in RASTER_METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose one of {RASTER_METRICS}")
    if method not in DEM_METHODS:
        raise ValueError(f"unknown method {method!r}; choose 'area' or 'hvar'")
    z = np.asarray(dem, dtype=float)
    r = float(resolution_m)
    m = _whole(step_m, r, "step")
    L0 = float(L0_m) if L0_m is not None else (r if method == "area" else 5 * r)
    f0 = _whole(L0, r, "L0")
    if metric == "rugosity" and m % f0:
        raise ValueError(f"step {step_m:g} m is not a whole number of L0 = {L0:g} m")
    by, bx = z.shape[0] // m, z.shape[1] // m
    if by == 0 or bx == 0:
        raise ValueError(f"step {step_m:g} m is larger than the DEM")
    z = z[: by * m, : bx * m]
    finite = _sat(np.isfinite(z).astype(float))
    zz = np.where(np.isfinite(z), z, 0.0)
    rows, cols = np.arange(by)[:, None], np.arange(bx)[None, :]
    # what does not depend on the quadrat size, once
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # blocks with no data: masked
        if metric == "height_range":
            bmax = np.nanmax(z.reshape(by, m, bx, m), axis=(1, 3))
            bmin = np.nanmin(z.reshape(by, m, bx, m), axis=(1, 3))
        elif metric == "height_std":
            sat1, sat2 = _sat(zz), _sat(zz * zz)
        else:
            tables = _rugosity_tables(z, r, f0, L0, method, convention)
    layers = []
    for size in np.asarray(sizes_m, dtype=float):
        k = _whole(size, step_m, "quadrat size")
        r0, c0 = rows - k // 2, cols - k // 2
        inside = (r0 >= 0) & (r0 + k <= by) & (c0 >= 0) & (c0 + k <= bx)
        R0, C0 = np.clip(r0, 0, by - k) * m, np.clip(c0, 0, bx - k) * m  # DEM cells
        R1, C1 = R0 + k * m, C0 + k * m
        full = _rect_sum(finite, R0, R1, C0, C1) >= (k * m) ** 2 - 0.5
        with np.errstate(invalid="ignore", divide="ignore"):
            if metric == "height_range":
                layer = maximum_filter(bmax, size=k) - minimum_filter(bmin, size=k)
            elif metric == "height_std":
                n = (k * m) ** 2
                s1 = _rect_sum(sat1, R0, R1, C0, C1)
                s2 = _rect_sum(sat2, R0, R1, C0, C1)
                layer = np.sqrt(np.clip(s2 / n - (s1 / n) ** 2, 0, None))
            else:
                layer = _dem_rugosity_layer(tables, m, k, f0, L0, R0, C0, method, convention)
        layer = np.where(inside & full, layer, np.nan)
        layers.append(layer)
    return np.stack(layers), m, L0


_SP_EDGES = [
    (False, False, False, False),
    (True, False, False, False),
    (False, True, False, False),
    (False, False, True, False),
    (False, False, False, True),
    (True, False, True, False),
    (True, False, False, True),
    (False, True, True, False),
    (False, True, False, True),
]


def _rugosity_tables(
    z: NDArray, r: float, f0: int, L0: float, method: str, convention: str
) -> dict:
    """Summed-area tables of the grains of ``f0`` DEM cells that every quadrat size reads:
    ``hvar`` the height-variation term, ``exact`` Jenness' cell areas, ``habtools`` the
    sp cell areas as if on each edge (and corner) of a window."""
    if method == "hvar":
        by, bx = z.shape[0] // f0, z.shape[1] // f0
        t = z[: by * f0, : bx * f0].reshape(by, f0, bx, f0)
        h = np.nanmax(t, axis=(1, 3)) - np.nanmin(t, axis=(1, 3))
        span = L0 if convention == "habtools" else max(2, f0) * r - r
        if convention == "exact" and f0 < 2:
            raise ValueError("exact hvar rugosity needs L0 of at least 2 DEM cells")
        g = np.sqrt(h**2 / (2 * span**2) + 1)
        return {"hvar": _sat(np.nan_to_num(g))}
    coarse = block_mean(z, f0)
    if convention == "exact":
        return {"jenness": _sat(np.nan_to_num(jenness_rugosity(coarse, L0)))}
    return {
        edges: _sat(np.nan_to_num(_sp_cells_window_edges(coarse, L0, *edges)))
        for edges in _SP_EDGES
    }


def _dem_rugosity_layer(
    tables: dict,
    m: int,
    k: int,
    f0: int,
    L0: float,
    R0: NDArray,
    C0: NDArray,
    method: str,
    convention: str,
) -> NDArray:
    """Rugosity of the quadrats whose top-left DEM cells are ``(R0, C0)`` (k step cells of
    m DEM cells a side), on grains of ``f0`` DEM cells (``tables``:
    :func:`_rugosity_tables`)."""
    K = k * m // f0  # quadrat side in grains
    g0r, g0c = R0 // f0, C0 // f0
    if method == "hvar":
        return _rect_sum(tables["hvar"], g0r, g0r + K, g0c, g0c + K) / K**2
    if convention == "exact":
        if K < 3:
            return np.full(R0.shape, np.nan)
        jr = tables["jenness"]
        return _rect_sum(jr, g0r + 1, g0r + K - 1, g0c + 1, g0c + K - 1) / (K - 2) ** 2
    if K == 1:  # one grain: sp pads it flat on every side
        return np.ones(R0.shape)
    A = tables
    top, bot, lef, rig = g0r, g0r + K - 1, g0c, g0c + K - 1
    total = (
        _rect_sum(A[False, False, False, False], top + 1, bot, lef + 1, rig)
        + _rect_sum(A[True, False, False, False], top, top + 1, lef + 1, rig)
        + _rect_sum(A[False, True, False, False], bot, bot + 1, lef + 1, rig)
        + _rect_sum(A[False, False, True, False], top + 1, bot, lef, lef + 1)
        + _rect_sum(A[False, False, False, True], top + 1, bot, rig, rig + 1)
        + _rect_sum(A[True, False, True, False], top, top + 1, lef, lef + 1)
        + _rect_sum(A[True, False, False, True], top, top + 1, rig, rig + 1)
        + _rect_sum(A[False, True, True, False], bot, bot + 1, lef, lef + 1)
        + _rect_sum(A[False, True, False, True], bot, bot + 1, rig, rig + 1)
    )
    return total / (K * K * L0 * L0)


def dem_to_mesh(dem: ArrayLike, transform) -> tuple[NDArray, NDArray]:
    """The DEM's cell centres as a triangulated surface (two triangles per quad; cells with
    no data leave holes)."""
    z = np.asarray(dem, dtype=float)
    ny, nx = z.shape
    cols, rows = np.meshgrid(np.arange(nx) + 0.5, np.arange(ny) + 0.5)
    x = transform.c + cols * transform.a + rows * transform.b
    y = transform.f + cols * transform.d + rows * transform.e
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    from reefcensus.formats.mesh import grid_faces

    f = grid_faces(ny, nx)
    good = np.isfinite(v[f][:, :, 2]).all(axis=1)
    return v, f[good]


def mesh_fractal_dimension(
    vertices: ArrayLike, faces: ArrayLike, window: tuple[float, float, float, float] | None = None
) -> float:
    """Height-variation fractal dimension of a mesh: its highest surface sampled on a grid at
    about the mean triangle size, then :func:`fractal_dimension_hvar`."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    if window is None:
        window = (v[:, 0].min(), v[:, 1].min(), v[:, 0].max(), v[:, 1].max())
    tri = v[f]
    mean_area = (
        0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).mean()
    )
    step = max(float(np.sqrt(2 * mean_area)), 1e-6)
    z = bin_mesh(v, f, window, step)["zmax"]
    z[~np.isfinite(z)] = np.nan
    return fractal_dimension_hvar(z, step)
