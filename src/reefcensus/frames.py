"""Frame conventions (DESIGN.md section 3), as small pure functions.

- World W: survey CRS, x = Easting, y = Northing, z = Up (metres).
- NED: x = North, y = East, z = Down.  ``R_W<-NED`` swaps x and y and negates z.
- Body B = FRD (forward, starboard, down).  ``R_NED<-B = Rz(heading) Ry(pitch) Rx(roll)``,
  heading clockwise from north.  In scipy terms this is the intrinsic ``"ZYX"`` sequence with
  angles ``(heading, pitch, roll)``.
- Camera C: OpenCV (x right, y down, z along the optical axis).

All angles are radians here; degrees exist only at file boundaries.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

#: Rotation taking NED vectors to world (ENU-like) vectors: swap x/y, negate z.
R_WORLD_FROM_NED: NDArray[np.float64] = np.array(
    [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]
)

#: ``R_B<-C`` of a downward-looking camera whose image top points to the bow
#: (columns are the camera x, y, z axes in the body frame).
R_BODY_FROM_DOWNWARD_CAMERA: NDArray[np.float64] = np.array(
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
)


def rotation_ned_from_body(roll: ArrayLike, pitch: ArrayLike, heading: ArrayLike) -> Rotation:
    """``R_NED<-B = Rz(heading) Ry(pitch) Rx(roll)`` for arrays of angles in radians."""
    angles = np.column_stack([np.ravel(heading), np.ravel(pitch), np.ravel(roll)]).astype(float)
    return Rotation.from_euler("ZYX", angles)


def euler_from_rotation_ned(rotation: Rotation) -> tuple[NDArray, NDArray, NDArray]:
    """Inverse of :func:`rotation_ned_from_body`: ``(roll, pitch, heading)``, heading in
    [0, 2 pi)."""
    zyx = np.atleast_2d(rotation.as_euler("ZYX"))
    heading = np.mod(zyx[:, 0], 2 * np.pi)
    return zyx[:, 2], zyx[:, 1], heading


def rotation_world_from_body(
    roll: ArrayLike, pitch: ArrayLike, heading: ArrayLike
) -> NDArray[np.float64]:
    """``R_W<-B = R_W<-NED R_NED<-B``, shape (n, 3, 3)."""
    return R_WORLD_FROM_NED @ rotation_ned_from_body(roll, pitch, heading).as_matrix()


def euler_from_rotation_world(
    r_world_from_body: ArrayLike,
) -> tuple[NDArray, NDArray, NDArray]:
    """``(roll, pitch, heading)`` of body frames given ``R_W<-B`` matrices, shape (n, 3, 3)."""
    r_ned = R_WORLD_FROM_NED.T @ np.asarray(r_world_from_body, dtype=float)
    return euler_from_rotation_ned(Rotation.from_matrix(r_ned))


def ned_to_world(north: ArrayLike, east: ArrayLike, down: ArrayLike) -> NDArray[np.float64]:
    """Vectors in NED to world axes, shape (n, 3): ``(east, north, -down)``."""
    return np.column_stack([np.ravel(east), np.ravel(north), -np.ravel(down)]).astype(float)


def rotation_world_from_enu(grid_bearing_of_north: ArrayLike) -> NDArray[np.float64]:
    """Rotate local ENU (true north) vectors into grid axes, shape (n, 3, 3).

    ``grid_bearing_of_north`` is the angle, clockwise from grid north, at which true north
    points in the projected CRS (the meridian convergence, radians).
    """
    beta = np.ravel(np.asarray(grid_bearing_of_north, dtype=float))
    c, s = np.cos(beta), np.sin(beta)
    out = np.zeros((beta.size, 3, 3))
    out[:, 0, 0], out[:, 0, 1] = c, s
    out[:, 1, 0], out[:, 1, 1] = -s, c
    out[:, 2, 2] = 1.0
    return out


def rotation_enu_from_ecef(latitude_rad: ArrayLike, longitude_rad: ArrayLike) -> NDArray:
    """Rows are the east, north and up unit vectors in ECEF, shape (n, 3, 3)."""
    lat = np.ravel(np.asarray(latitude_rad, dtype=float))
    lon = np.ravel(np.asarray(longitude_rad, dtype=float))
    sl, cl, sp, cp = np.sin(lon), np.cos(lon), np.sin(lat), np.cos(lat)
    out = np.empty((lat.size, 3, 3))
    out[:, 0] = np.column_stack([-sl, cl, np.zeros_like(lat)])
    out[:, 1] = np.column_stack([-sp * cl, -sp * sl, cp])
    out[:, 2] = np.column_stack([cp * cl, cp * sl, sp])
    return out
