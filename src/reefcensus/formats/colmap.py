"""COLMAP text models: ``cameras.txt`` with ``images.txt``."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from reefcensus.errors import InputError
from reefcensus.formats.calibration import (
    POSE_COLUMNS,
    calibration_result,
    make_camera,
)
from reefcensus.formats.registry import Format, register
from reefcensus.formats.tables import (
    ReadResult,
    Rejects,
    read_head,
    read_text,
)
from reefcensus.types import Camera

_COLMAP_MODELS = {  # name: parameter names
    "SIMPLE_PINHOLE": ["f", "cx", "cy"],
    "PINHOLE": ["fx", "fy", "cx", "cy"],
    "SIMPLE_RADIAL": ["f", "cx", "cy", "k1"],
    "RADIAL": ["f", "cx", "cy", "k1", "k2"],
    "OPENCV": ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"],
    "FULL_OPENCV": ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"],
}


def read_colmap_cameras(
    path: str | PathLike[str], images: str | PathLike[str] | None = None
) -> ReadResult:
    """COLMAP text model: ``cameras.txt`` and, beside it or given, ``images.txt``.

    COLMAP puts the pixel origin at the top-left corner, so ``cx, cy`` lose 0.5.  Image poses
    are world-to-camera (``QW QX QY QZ TX TY TZ``); camera centres are ``-R^T t``.  The
    reconstruction frame is taken as the world frame (georegister the model first).
    """
    path = Path(path)
    cameras: dict[str, Camera] = {}
    for n, raw in enumerate(read_text(path).splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 4:
            raise InputError(
                path,
                f"camera line has {len(tok)} fields",
                line=n,
                expected="CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]",
            )
        cid, model = tok[0], tok[1]
        if model not in _COLMAP_MODELS:
            raise InputError(
                path,
                f"camera model {model!r} is not supported",
                line=n,
                field="MODEL",
                expected=f"one of {sorted(_COLMAP_MODELS)}",
            )
        names = _COLMAP_MODELS[model]
        try:
            width, height = int(tok[2]), int(tok[3])
            params = dict(zip(names, (float(t) for t in tok[4:]), strict=True))
            if not all(np.isfinite(list(params.values()))):
                raise ValueError("non-finite parameter")
        except ValueError as exc:
            raise InputError(
                path,
                f"bad camera parameters: {exc}",
                line=n,
                field="PARAMS",
                expected=f"{len(names)} numbers: {' '.join(names)}",
            ) from None
        if any(params.get(k, 0.0) != 0.0 for k in ("k4", "k5", "k6")):
            raise InputError(
                path,
                "rational distortion k4-k6 is not supported",
                line=n,
                field="PARAMS",
                expected="k4 = k5 = k6 = 0",
            )
        fx = params.get("fx", params.get("f"))
        fy = params.get("fy", params.get("f"))
        K = [[fx, 0, params["cx"] - 0.5], [0, fy, params["cy"] - 0.5], [0, 0, 1]]
        dist = [params.get(k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3")]
        cameras[cid] = make_camera(path, cid, width=width, height=height, K=K, distortion=dist)
    if not cameras:
        raise InputError(path, "no cameras", expected="lines CAMERA_ID MODEL WIDTH HEIGHT ...")
    images_path = Path(images) if images else path.with_name("images.txt")
    poses = None
    rejects = Rejects(images_path)
    if images_path.exists():
        rows = []
        data_lines = [
            (n, raw.strip())
            for n, raw in enumerate(read_text(images_path).splitlines(), 1)
            if not raw.startswith("#")
        ]
        seen: set[str] = set()
        # Image lines alternate with their 2D-point lines (which may be empty).
        for n, line in data_lines[0::2]:
            tok = line.split()
            if len(tok) < 10:
                rejects.add(
                    n,
                    None,
                    f"{len(tok)} fields, expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME",
                )
                continue
            try:
                q = np.array([float(v) for v in tok[1:5]])
                t = np.array([float(v) for v in tok[5:8]])
            except ValueError:
                rejects.add(n, "QW..TZ", "pose values are not numbers")
                continue
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
                rejects.add(n, "QW..TZ", "pose values are not finite")
                continue
            norm = float(np.linalg.norm(q))
            if not 1e-6 < norm < 1e6:
                rejects.add(n, "QW QX QY QZ", f"quaternion of norm {norm:.3g} is not a rotation")
                continue
            if tok[8] not in cameras:
                rejects.add(n, "CAMERA_ID", f"unknown camera {tok[8]!r}")
                continue
            name = " ".join(tok[9:])
            if name in seen:
                rejects.add(n, "NAME", f"image {name!r} is listed twice")
                continue
            seen.add(name)
            R_cw = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
            c = -R_cw.T @ t
            rows.append(
                {
                    "image": name,
                    "camera_id": tok[8],
                    "x": c[0],
                    "y": c[1],
                    "z": c[2],
                    "R_world_from_camera": R_cw.T,
                }
            )
        poses = pd.DataFrame(rows, columns=POSE_COLUMNS)
    return calibration_result(path, "colmap", list(cameras.values()), poses, rejects.frame())


def _sniff(path: Path, head: str | None) -> bool:
    return (
        head is not None
        and path.suffix.lower() == ".txt"
        and (
            "Camera list" in head
            or "Image list" in head
            or path.name in ("cameras.txt", "images.txt")
        )
    )


def _read(path: str | PathLike[str], **_) -> ReadResult:
    """``images.txt`` is read with the ``cameras.txt`` beside it."""
    p = Path(path)
    if p.name == "images.txt" or "Image list" in (read_head(p) or "")[:400]:
        return read_colmap_cameras(p.with_name("cameras.txt"), images=p)
    return read_colmap_cameras(p)


register(
    Format(
        kind="calibration",
        priority=30,
        name="colmap",
        sniff=_sniff,
        read=_read,
        description="COLMAP cameras.txt / images.txt",
    )
)
