"""Attitude conventions: how a navigation file's (roll, pitch, heading) become the camera's
orientation in W.  Picked by name; ``zyx-body`` is the default (DESIGN.md section 3).

- ``zyx-body``: the angles are the vehicle body's (FRD) from NED,
  ``R_NED<-B = Rz(heading) Ry(pitch) Rx(roll)``; ``R_W<-C = R_W<-NED R_NED<-B R_B<-C``.
- ``acfr-camera-xyz-extrinsic``: ACFR stereo files give the *camera's* XYZ Euler angles from
  NED; as rotations about the fixed NED axes x, then y, then z (``Rz Ry Rx``, scipy ``"xyz"``).
  The camera extrinsic rotation is then not applied (the angles already are the camera's).
- ``acfr-camera-xyz-intrinsic``: the same angles about the moving axes x, y', z''
  (``Rx Ry Rz``, scipy ``"XYZ"``).
- ``thesis-literal``: the matrices as printed in the thesis, two Z rotations and one X
  rotation (``Rz(heading) Rx(pitch) Rz(roll)``) applied to the body, kept so the thesis
  can be compared; it does not match the thesis's own text.

Which one a data set follows is an empirical question: :func:`compare_conventions` (in
``localise.survey.localise``) localises repeat views of the same targets under each and reports the
spread; the tightest wins.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from reefcensus.errors import ReefcensusError
from reefcensus.frames import R_WORLD_FROM_NED
from reefcensus.types import Camera


def _stack(roll: ArrayLike, pitch: ArrayLike, heading: ArrayLike, order: str) -> NDArray:
    r, p, h = (np.ravel(np.asarray(a, dtype=float)) for a in (roll, pitch, heading))
    angles = {
        "ZYX": np.column_stack([h, p, r]),
        "xyz": np.column_stack([r, p, h]),
        "XYZ": np.column_stack([r, p, h]),
        "ZXZ": np.column_stack([h, p, r]),
    }[order]
    return Rotation.from_euler(order, angles).as_matrix()


def _body(order: str) -> Callable[..., NDArray]:
    def f(roll, pitch, heading, camera: Camera) -> NDArray:
        return R_WORLD_FROM_NED @ _stack(roll, pitch, heading, order) @ camera.R_body_from_camera

    return f


def _camera(order: str) -> Callable[..., NDArray]:
    def f(roll, pitch, heading, camera: Camera) -> NDArray:
        return R_WORLD_FROM_NED @ _stack(roll, pitch, heading, order)

    return f


#: name -> function(roll, pitch, heading, camera) -> R_W<-C, shape (n, 3, 3)
CONVENTIONS: dict[str, Callable[..., NDArray]] = {
    "zyx-body": _body("ZYX"),
    "acfr-camera-xyz-extrinsic": _camera("xyz"),
    "acfr-camera-xyz-intrinsic": _camera("XYZ"),
    "thesis-literal": _body("ZXZ"),
}


def rotation_world_from_camera(
    roll: ArrayLike,
    pitch: ArrayLike,
    heading: ArrayLike,
    camera: Camera,
    convention: str = "zyx-body",
) -> NDArray[np.float64]:
    """``R_W<-C`` for arrays of angles (radians) under a named convention, shape (n, 3, 3)."""
    try:
        f = CONVENTIONS[convention]
    except KeyError:
        raise ReefcensusError(
            f"unknown attitude convention {convention!r}; choose one of {sorted(CONVENTIONS)}"
        ) from None
    return f(roll, pitch, heading, camera)


def camera_poses(
    images, cameras: dict[str, Camera], convention: str = "zyx-body"
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Camera orientations and centres in W for rows of the images table.

    ``R_W<-C`` from the convention; centre ``c = p_B + R_W<-B t_B<-C`` with
    ``R_W<-B = R_W<-C R_B<-C^T`` (for the camera-frame conventions too, so the lever arm
    keeps its meaning).  Returns ``(R (n, 3, 3), centres (n, 3))``.
    """
    n = len(images)
    R = np.empty((n, 3, 3))
    centres = np.empty((n, 3))
    cam_ids = np.asarray(images["camera_id"])
    for cam_id in np.unique(cam_ids):
        rows = np.flatnonzero(cam_ids == cam_id)
        cam = cameras[cam_id]
        sub = images.iloc[rows]
        Rc = rotation_world_from_camera(sub["roll"], sub["pitch"], sub["heading"], cam, convention)
        R_wb = Rc @ cam.R_body_from_camera.T
        R[rows] = Rc
        centres[rows] = sub[["x", "y", "z"]].to_numpy(float) + R_wb @ cam.t_body_from_camera
    return R, centres
