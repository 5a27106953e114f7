"""Pinhole camera with Brown distortion (k1 k2 p1 p2 k3, OpenCV order), in numpy.

Pixels follow OpenCV: ``(u, v) = (column, row)``, origin at the centre of the top-left pixel,
so an image of width ``w`` covers ``-0.5 <= u < w - 0.5``.  Normalised coordinates are
``(x, y) = (X/Z, Y/Z)`` in the camera frame (x right, y down, z forward).

OpenCV is used only as a cross-check in the tests; ``undistort`` here iterates Newton's
method to a round-trip error far below OpenCV's default (5 fixed-point iterations).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefcensus.types import Camera


def distort_normalised(xy: ArrayLike, distortion: ArrayLike) -> NDArray[np.float64]:
    """Apply Brown distortion to normalised points, shape (n, 2) -> (n, 2)."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    k1, k2, p1, p2, k3 = np.asarray(distortion, dtype=float)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.column_stack([xd, yd])


def undistort_normalised(
    xy_distorted: ArrayLike, distortion: ArrayLike, *, tol: float = 1e-14, max_iter: int = 50
) -> NDArray[np.float64]:
    """Invert :func:`distort_normalised` by Newton's method with the analytic Jacobian.

    Converges quadratically; stops when every residual is below ``tol`` (normalised units,
    i.e. ~1e-11 px for f ~ 1000 px) or after ``max_iter`` iterations.  Compiled (numba,
    cached on disk after the first call): the same iterations as
    :func:`undistort_normalised_numpy`, point by point, a tenth of its time.
    """
    target = np.atleast_2d(np.asarray(xy_distorted, dtype=float))
    k = np.asarray(distortion, dtype=float)
    if not np.any(k):
        return target.copy()
    return _newton_undistort(np.ascontiguousarray(target), k, tol, max_iter)


def _newton_kernel():
    import numba as nb

    @nb.njit(cache=True, nogil=True)
    def newton(target, k, tol, max_iter):  # pragma: no cover - compiled
        k1, k2, p1, p2, k3 = k[0], k[1], k[2], k[3], k[4]
        out = target.copy()
        # all points iterate together, as in the numpy version: the same number of steps
        for _ in range(max_iter):
            worst = 0.0
            for i in range(target.shape[0]):
                x, y = out[i, 0], out[i, 1]
                xx, yy, xy2 = x * x, y * y, 2 * x * y
                r2 = xx + yy
                radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                rx = x * radial + p1 * xy2 + p2 * (r2 + 2 * xx) - target[i, 0]
                ry = y * radial + p1 * (r2 + 2 * yy) + p2 * xy2 - target[i, 1]
                worst = max(worst, abs(rx), abs(ry))
            if worst < tol:
                break
            for i in range(target.shape[0]):
                x, y = out[i, 0], out[i, 1]
                xx, yy, xy2 = x * x, y * y, 2 * x * y
                r2 = xx + yy
                radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                rx = x * radial + p1 * xy2 + p2 * (r2 + 2 * xx) - target[i, 0]
                ry = y * radial + p1 * (r2 + 2 * yy) + p2 * xy2 - target[i, 1]
                dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)
                j11 = radial + 2 * xx * dradial + 2 * p1 * y + 6 * p2 * x
                j12 = xy2 * dradial + 2 * p1 * x + 2 * p2 * y
                j22 = radial + 2 * yy * dradial + 6 * p1 * y + 2 * p2 * x
                det = j11 * j22 - j12 * j12
                out[i, 0] = x - (j22 * rx - j12 * ry) / det
                out[i, 1] = y - (j11 * ry - j12 * rx) / det
        return out

    return newton


def _newton_undistort(target, k, tol, max_iter):
    global _NEWTON
    if _NEWTON is None:
        _NEWTON = _newton_kernel()
    return _NEWTON(target, k, float(tol), int(max_iter))


_NEWTON = None


def undistort_normalised_numpy(
    xy_distorted: ArrayLike, distortion: ArrayLike, *, tol: float = 1e-14, max_iter: int = 50
) -> NDArray[np.float64]:
    """:func:`undistort_normalised` in numpy (the reference the compiled one is tested
    against)."""
    target = np.atleast_2d(np.asarray(xy_distorted, dtype=float))
    k1, k2, p1, p2, k3 = np.asarray(distortion, dtype=float)
    if not np.any([k1, k2, p1, p2, k3]):
        return target.copy()
    tx, ty = target[:, 0], target[:, 1]
    x, y = tx.copy(), ty.copy()
    for _ in range(max_iter):
        # distortion, residual and Jacobian in one pass over (x, y): no (n, 2) temporaries
        xx, yy, xy2 = x * x, y * y, 2 * x * y
        r2 = xx + yy
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        rx = x * radial + p1 * xy2 + p2 * (r2 + 2 * xx) - tx
        ry = y * radial + p1 * (r2 + 2 * yy) + p2 * xy2 - ty
        if max(np.max(np.abs(rx)), np.max(np.abs(ry))) < tol:
            break
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
        j11 = radial + 2 * xx * dradial + 2 * p1 * y + 6 * p2 * x
        j12 = xy2 * dradial + 2 * p1 * x + 2 * p2 * y
        j22 = radial + 2 * yy * dradial + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j12  # the Jacobian is symmetric
        x = x - (j22 * rx - j12 * ry) / det
        y = y - (j11 * ry - j12 * rx) / det
    return np.column_stack([x, y])


def pixels_to_normalised(camera: Camera, uv: ArrayLike) -> NDArray[np.float64]:
    """Distorted pixels -> undistorted normalised coordinates, shape (n, 2)."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    K = camera.K
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    return undistort_normalised(np.column_stack([xd, yd]), camera.distortion)


def normalised_to_pixels(camera: Camera, xy: ArrayLike) -> NDArray[np.float64]:
    """Undistorted normalised coordinates -> distorted pixels, shape (n, 2)."""
    d = distort_normalised(xy, camera.distortion)
    K = camera.K
    return np.column_stack(
        [K[0, 0] * d[:, 0] + K[0, 1] * d[:, 1] + K[0, 2], K[1, 1] * d[:, 1] + K[1, 2]]
    )


def undistort_pixels(camera: Camera, uv: ArrayLike) -> NDArray[np.float64]:
    """Distorted pixels -> the pixels an ideal (distortion-free) camera with K would see."""
    xy = pixels_to_normalised(camera, uv)
    K = camera.K
    return np.column_stack(
        [K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]]
    )


def pixel_to_ray(camera: Camera, uv: ArrayLike) -> NDArray[np.float64]:
    """Unit ray directions in the camera frame through (distorted) pixels, shape (n, 3)."""
    xy = pixels_to_normalised(camera, uv)
    rays = np.column_stack([xy, np.ones(len(xy))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def in_image(camera: Camera, uv: ArrayLike) -> NDArray[np.bool_]:
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    return (
        (uv[:, 0] >= -0.5)
        & (uv[:, 0] < camera.width - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] < camera.height - 0.5)
    )


def project(
    camera: Camera,
    R_world_from_camera: ArrayLike,
    centre_world: ArrayLike,
    points_world: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Project world points into one camera.

    Parameters
    ----------
    R_world_from_camera : (3, 3) float
    centre_world : (3,) float
        Camera centre in W.
    points_world : (n, 3) float

    Returns
    -------
    uv : (n, 2) float
        Distorted pixels (NaN behind the camera).
    in_front : (n,) bool
        Point has positive depth along the optical axis.
    in_image : (n,) bool
        In front and inside the image.
    """
    pts = np.atleast_2d(np.asarray(points_world, dtype=float))
    R = np.asarray(R_world_from_camera, dtype=float)
    pc = (pts - np.asarray(centre_world, dtype=float)) @ R  # = R^T (p - c), row-wise
    front = pc[:, 2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = pc[:, :2] / np.where(front, pc[:, 2], np.nan)[:, None]
    uv = normalised_to_pixels(camera, xy)
    return uv, front, front & in_image(camera, np.nan_to_num(uv, nan=-1e9))
