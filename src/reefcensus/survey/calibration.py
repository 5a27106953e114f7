"""Camera calibration readers: OpenCV YAML/JSON (and ROS camera_info), ACFR ``stereo.calib``,
Agisoft Metashape ``cameras.xml`` (with camera poses, converted into the survey CRS) and
COLMAP text models (``cameras.txt`` with ``images.txt``).

Every reader returns a :class:`ReadResult` of kind ``calibration`` whose ``meta['cameras']``
is a list of :class:`~reefcensus.types.Camera` in the OpenCV pixel convention (origin at the
centre of the top-left pixel).  Readers that also give camera poses (Metashape, COLMAP) put
them in ``table`` (one row per image: ``image, camera_id, x, y, z`` and ``R_world_from_camera``
as a (3, 3) array per row); the other readers return an empty table.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd
from pyproj import CRS
from scipy.spatial.transform import Rotation

from reefcensus.errors import InputError
from reefcensus.frames import rotation_enu_from_ecef, rotation_world_from_enu
from reefcensus.survey.crs import ECEF, WGS84, grid_bearing_of_north, transformer
from reefcensus.survey.tables import ReadResult, Rejects, empty_rejected
from reefcensus.types import Camera

POSE_COLUMNS = ["image", "camera_id", "x", "y", "z", "R_world_from_camera"]


def _result(
    path,
    fmt: str,
    cameras: list[Camera],
    poses: pd.DataFrame | None = None,
    rejected: pd.DataFrame | None = None,
    **meta,
) -> ReadResult:
    table = poses if poses is not None else pd.DataFrame(columns=POSE_COLUMNS)
    return ReadResult(
        table,
        rejected if rejected is not None else empty_rejected(),
        "calibration",
        fmt,
        {"cameras": cameras, **meta},
    )


def _camera(path, camera_id: str, **kwargs) -> Camera:
    try:
        return Camera(camera_id=camera_id, **kwargs)
    except ValueError as exc:
        raise InputError(path, str(exc), field=camera_id) from None


# --------------------------------------------------------------------------- OpenCV / ROS
def _matrix(value, path, name: str) -> np.ndarray:
    """A matrix given as nested lists, a flat list, or ``{rows, cols, data}``."""
    if isinstance(value, dict):
        if "data" not in value:
            raise InputError(
                path, f"{name} has no 'data'", field=name, expected="{rows, cols, data}"
            )
        data = np.asarray(value["data"], dtype=float)
        rows, cols = value.get("rows"), value.get("cols")
        return data.reshape(int(rows), int(cols)) if rows and cols else data
    return np.asarray(value, dtype=float)


def read_opencv_calibration(path: str | PathLike[str], camera_id: str | None = None) -> ReadResult:
    """OpenCV ``FileStorage`` YAML/XML/JSON, ROS ``camera_info`` YAML, or plain JSON.

    Keys: ``camera_matrix`` (3x3), ``distortion_coefficients`` (k1 k2 p1 p2 [k3]) and
    ``image_width`` / ``image_height`` (or ``image_size: [w, h]``).
    """
    path = Path(path)
    camera_id = camera_id or path.stem
    text = path.read_text(encoding="utf-8", errors="replace")
    data: dict
    if (
        text.lstrip().startswith("%YAML")
        or "opencv_storage" in text[:200]
        or "opencv-matrix" in text
    ):
        import cv2

        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
            if not fs.isOpened():
                raise InputError(path, "OpenCV cannot parse this file", expected="OpenCV YAML/XML")
            data = {}
            for key in (
                "camera_matrix",
                "distortion_coefficients",
                "image_width",
                "image_height",
                "image_size",
            ):
                node = fs.getNode(key)
                if node.empty():
                    continue
                if node.isMap() or (node.isSeq() and key != "image_size"):
                    mat = node.mat()
                    data[key] = mat if mat is not None else None
                elif node.isSeq():
                    data[key] = [node.at(i).real() for i in range(node.size())]
                else:
                    data[key] = node.real()
            fs.release()
        except cv2.error as exc:
            raise InputError(
                path,
                f"OpenCV cannot read this calibration: {exc.err}",
                expected="OpenCV YAML/XML with numeric matrices",
            ) from None
    else:
        try:
            if path.suffix.lower() == ".json":
                data = json.loads(text)
            else:
                import yaml

                data = yaml.safe_load(text)
        except Exception as exc:  # json/yaml errors carry positions in their text
            raise InputError(path, f"cannot parse calibration: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(path, "calibration is not a mapping", expected="key: value pairs")
    # ROS spells it 'distortion_coefficents' in some exports; accept both.
    dist_key = next(
        (k for k in ("distortion_coefficients", "distortion_coefficents", "D") if k in data), None
    )
    k_key = next((k for k in ("camera_matrix", "K") if k in data), None)
    if k_key is None:
        raise InputError(
            path, "no camera matrix", field="camera_matrix", expected="camera_matrix: 3x3"
        )
    K = _matrix(data[k_key], path, k_key).reshape(-1)
    if K.size != 9:
        raise InputError(
            path, f"camera matrix has {K.size} values", field=k_key, expected="9 values (3x3)"
        )
    dist = np.zeros(5) if dist_key is None else _matrix(data[dist_key], path, dist_key).ravel()
    if "image_size" in data:
        width, height = (int(v) for v in data["image_size"])
    elif "image_width" in data and "image_height" in data:
        width, height = int(data["image_width"]), int(data["image_height"])
    else:
        raise InputError(
            path,
            "no image size",
            field="image_width",
            expected="image_width and image_height (or image_size: [w, h])",
        )
    cam = _camera(path, camera_id, width=width, height=height, K=K.reshape(3, 3), distortion=dist)
    return _result(path, "opencv", [cam])


# --------------------------------------------------------------------------- ACFR
def read_acfr_calibration(path: str | PathLike[str]) -> ReadResult:
    """ACFR ``stereo.calib``: per camera ``width height``, the 3x3 ``K``, ``k1 k2 p1 p2``,
    a 3x3 ``R`` and a ``t`` (27 numbers; ``%`` starts a comment; words such as camera names
    between the blocks are taken as the next camera's id).

    ``R, t`` place each camera in the rig frame (``X_rig = R X_cam + t``); the first camera
    is normally the identity.  Cameras are named by the words found, else ``left``/``right``.
    """
    path = Path(path)
    numbers: list[tuple[float, int]] = []
    names: dict[int, str] = {}
    for n, raw in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        line = raw.split("%", 1)[0].strip()
        for token in line.replace(",", " ").split():
            try:
                numbers.append((float(token), n))
            except ValueError:
                names[len(numbers) // 27] = token.strip(":[]")
    if not numbers or len(numbers) % 27:
        last_line = numbers[-1][1] if numbers else None
        raise InputError(
            path,
            f"{len(numbers)} numbers, not a whole number of camera blocks",
            line=last_line,
            expected="27 numbers per camera: width height, K (9), k1 k2 p1 p2, R (9), t (3)",
        )
    cameras = []
    default_names = ["left", "right"]
    for i in range(len(numbers) // 27):
        v = np.array([x for x, _ in numbers[27 * i : 27 * (i + 1)]])
        camera_id = names.get(i) or (default_names[i] if i < 2 else f"camera{i}")
        R = v[15:24].reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5):
            raise InputError(
                path,
                f"camera {camera_id}: R is not a rotation",
                line=numbers[27 * i + 15][1],
                field="R",
            )
        cameras.append(
            _camera(
                path,
                camera_id,
                width=int(v[0]),
                height=int(v[1]),
                K=v[2:11].reshape(3, 3),
                distortion=v[11:15],
            )
        )
    rig = {
        c.camera_id: (
            np.array([x for x, _ in numbers[27 * i + 15 : 27 * i + 24]]).reshape(3, 3),
            np.array([x for x, _ in numbers[27 * i + 24 : 27 * i + 27]]),
        )
        for i, c in enumerate(cameras)
    }
    return _result(path, "acfr-stereo-calib", cameras, rig_from_camera=rig)


# --------------------------------------------------------------------------- Metashape
def _floats(elem: ET.Element | None, path, what: str, n: int) -> np.ndarray:
    text = "" if elem is None else (elem.text or "")
    if not text.strip():
        raise InputError(path, f"missing <{what}>", field=what, expected=f"{n} numbers")
    try:
        values = np.array([float(t) for t in text.split()])
    except ValueError:
        raise InputError(
            path,
            f"<{what}> is not numeric: {text[:60]!r}",
            field=what,
            expected=f"{n} numbers",
        ) from None
    if values.size != n:
        raise InputError(
            path, f"<{what}> has {values.size} numbers", field=what, expected=f"{n} numbers"
        )
    return values


def read_metashape_cameras(path: str | PathLike[str], crs: CRS | None = None) -> ReadResult:
    """Agisoft Metashape ``cameras.xml`` export.

    Sensors give ``f, cx, cy`` (principal point as an offset from the image centre, Metashape's
    pixel origin at the top-left *corner*), ``b1, b2`` (affinity, skew), ``k1..k3``, ``p1, p2``.
    Converted to OpenCV: ``fx = f + b1``, ``fy = f``, skew ``b2``,
    ``cx = w/2 + cx - 0.5``, ``cy = h/2 + cy - 0.5`` and ``(p1, p2)_opencv = (p2, p1)_metashape``
    (Metashape's tangential terms are swapped relative to OpenCV's).

    Each aligned camera's ``<transform>`` (camera -> chunk, 4x4) is composed with the chunk's
    ``<transform>`` (rotation, translation, scale: chunk -> ECEF when the chunk is
    georeferenced) and, given ``crs``, converted into the survey CRS with pyproj (positions)
    and the local ENU rotation plus meridian convergence (orientations).  Without a chunk
    transform, or with a local reference, chunk coordinates are taken as world coordinates.
    Cameras without a transform (not aligned) go to the rejected table.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(path, f"not valid XML: {exc}", line=exc.position[0]) from None
    chunk = root.find("chunk")
    if root.tag != "document" or chunk is None:
        raise InputError(
            path,
            f"root <{root.tag}> has no <chunk>",
            expected="a Metashape cameras.xml (<document><chunk>)",
        )
    cameras: dict[str, Camera] = {}
    for sensor in chunk.iter("sensor"):
        sid = sensor.get("id", str(len(cameras)))
        calib = sensor.find("calibration")
        res = (
            calib if calib is not None and calib.find("resolution") is not None else sensor
        ).find("resolution")
        if calib is None or res is None:
            raise InputError(
                path,
                f"sensor {sid} has no calibration",
                field=f"sensor {sid}",
                expected="<calibration> with <resolution>, <f>, <cx>, <cy>",
            )
        w, h = int(res.get("width", 0)), int(res.get("height", 0))

        def val(tag: str, default: float = 0.0, calib: ET.Element = calib) -> float:
            e = calib.find(tag)
            return default if e is None else float(e.text or default)

        if calib.find("f") is None:
            raise InputError(path, f"sensor {sid} calibration has no <f>", field="f")
        for unsupported in ("k4", "p3", "p4"):
            if val(unsupported) != 0:
                raise InputError(
                    path,
                    f"sensor {sid}: <{unsupported}> is not zero",
                    field=unsupported,
                    expected="the k1-k3, p1, p2 Brown model (OpenCV compatible)",
                )
        f, b1, b2 = val("f"), val("b1"), val("b2")
        K = [[f + b1, b2, w / 2 + val("cx") - 0.5], [0, f, h / 2 + val("cy") - 0.5], [0, 0, 1]]
        dist = [val("k1"), val("k2"), val("p2"), val("p1"), val("k3")]
        cameras[sid] = _camera(
            path, sensor.get("label") or f"sensor{sid}", width=w, height=h, K=K, distortion=dist
        )

    rejects = Rejects(path)
    chunk_t = chunk.find("transform")
    s, R_chunk, T_chunk = 1.0, np.eye(3), np.zeros(3)
    if chunk_t is not None:
        if chunk_t.find("rotation") is not None:
            R_chunk = _floats(chunk_t.find("rotation"), path, "rotation", 9).reshape(3, 3)
        if chunk_t.find("translation") is not None:
            T_chunk = _floats(chunk_t.find("translation"), path, "translation", 3)
        if chunk_t.find("scale") is not None:
            s = float(_floats(chunk_t.find("scale"), path, "scale", 1)[0])
    reference = (chunk.findtext("reference") or "").strip()
    georeferenced = chunk_t is not None and reference and not reference.startswith("LOCAL_CS")
    rows = []
    for cam in chunk.iter("camera"):
        label = cam.get("label", cam.get("id", "?"))
        sid = cam.get("sensor_id", next(iter(cameras), "0"))
        if sid not in cameras:
            rejects.add(None, f"camera {label}", f"unknown sensor_id {sid!r}")
            continue
        t = cam.find("transform")
        if t is None:
            rejects.add(None, f"camera {label}", "not aligned (no <transform>)")
            continue
        M = _floats(t, path, f"transform of camera {label}", 16).reshape(4, 4)
        p = s * R_chunk @ M[:3, 3] + T_chunk
        R = R_chunk @ M[:3, :3]
        R = R / np.cbrt(np.linalg.det(R))  # remove any scale left in the 3x3 block
        rows.append({"image": label, "camera_id": cameras[sid].camera_id, "p": p, "R": R})
    poses = pd.DataFrame(columns=POSE_COLUMNS)
    if rows:
        P = np.array([r["p"] for r in rows])
        Rs = np.array([r["R"] for r in rows])
        if georeferenced and crs is not None:
            lon, lat, _ = transformer(ECEF, WGS84).transform(P[:, 0], P[:, 1], P[:, 2])
            x, y, z = transformer(ECEF, crs).transform(P[:, 0], P[:, 1], P[:, 2])
            R_enu = rotation_enu_from_ecef(np.deg2rad(lat), np.deg2rad(lon))
            R_w = rotation_world_from_enu(grid_bearing_of_north(lon, lat, crs)) @ R_enu @ Rs
            P = np.column_stack([x, y, z])
        elif georeferenced:
            raise InputError(
                path,
                "cameras are in ECEF (georeferenced chunk) but no survey CRS is given",
                field="crs",
                expected="[survey] crs",
            )
        else:
            R_w = Rs
        R_w = Rotation.from_matrix(R_w).as_matrix()  # re-orthonormalise
        poses = pd.DataFrame(
            {
                "image": [r["image"] for r in rows],
                "camera_id": [r["camera_id"] for r in rows],
                "x": P[:, 0],
                "y": P[:, 1],
                "z": P[:, 2],
                "R_world_from_camera": list(R_w),
            }
        )
    return _result(
        path,
        "metashape",
        list(cameras.values()),
        poses,
        rejects.frame(),
        georeferenced=bool(georeferenced),
    )


# --------------------------------------------------------------------------- COLMAP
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
    for n, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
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
        cameras[cid] = _camera(path, cid, width=width, height=height, K=K, distortion=dist)
    if not cameras:
        raise InputError(path, "no cameras", expected="lines CAMERA_ID MODEL WIDTH HEIGHT ...")
    images_path = Path(images) if images else path.with_name("images.txt")
    poses = None
    rejects = Rejects(images_path)
    if images_path.exists():
        rows = []
        data_lines = [
            (n, raw.strip())
            for n, raw in enumerate(images_path.read_text(encoding="utf-8").splitlines(), 1)
            if not raw.startswith("#")
        ]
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
                q = [float(v) for v in tok[1:5]]
                t = np.array([float(v) for v in tok[5:8]])
            except ValueError:
                rejects.add(n, "QW..TZ", "pose values are not numbers")
                continue
            if tok[8] not in cameras:
                rejects.add(n, "CAMERA_ID", f"unknown camera {tok[8]!r}")
                continue
            R_cw = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
            c = -R_cw.T @ t
            rows.append(
                {
                    "image": " ".join(tok[9:]),
                    "camera_id": tok[8],
                    "x": c[0],
                    "y": c[1],
                    "z": c[2],
                    "R_world_from_camera": R_cw.T,
                }
            )
        poses = pd.DataFrame(rows, columns=POSE_COLUMNS)
    return _result(path, "colmap", list(cameras.values()), poses, rejects.frame())


def sniff_calibration_format(path: str | PathLike[str]) -> str | None:
    path = Path(path)
    try:
        head = path.read_text(encoding="utf-8", errors="replace")[:4000]
    except OSError:
        return None
    suffix = path.suffix.lower()
    if suffix == ".xml" and "<document" in head and "<chunk" in head:
        return "metashape"
    if suffix == ".calib":
        return "acfr"
    if suffix == ".txt" and ("Camera list" in head or path.name == "cameras.txt"):
        return "colmap"
    if suffix in (".yaml", ".yml", ".xml", ".json") and ("camera_matrix" in head or '"K"' in head):
        return "opencv"
    return None


def read_calibration(
    path: str | PathLike[str],
    format: str = "auto",
    *,
    crs: CRS | None = None,
    camera_id: str | None = None,
) -> ReadResult:
    """Read any supported calibration file (``auto`` sniffs the format)."""
    if not Path(path).exists():
        raise InputError(path, "file not found")
    if format == "auto":
        format = sniff_calibration_format(path) or ""
        if not format:
            raise InputError(
                path,
                "cannot tell the calibration format",
                field="format",
                expected="opencv, acfr, metashape or colmap",
            )
    if format == "opencv":
        return read_opencv_calibration(path, camera_id)
    if format == "acfr":
        return read_acfr_calibration(path)
    if format == "metashape":
        return read_metashape_cameras(path, crs)
    if format == "colmap":
        return read_colmap_cameras(path)
    raise InputError(
        path,
        f"unknown calibration format {format!r}",
        field="format",
        expected="opencv, acfr, metashape or colmap",
    )
