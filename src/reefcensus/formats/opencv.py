"""OpenCV calibration files (YAML/XML FileStorage or JSON; the tutorial's and the stereo
sample's keys) and ROS ``camera_info`` YAML."""

from __future__ import annotations

import json
from os import PathLike
from pathlib import Path

import numpy as np

from reefcensus.errors import InputError
from reefcensus.formats.calibration import (
    calibration_result,
    make_camera,
    parse_matrix,
    parse_numbers,
)
from reefcensus.formats.registry import Format, register
from reefcensus.formats.tables import (
    ReadResult,
    read_text,
)


def _fs_value(node, path, key: str):
    """A FileStorage node as a numpy array, a list of numbers, a number or a string."""
    import cv2

    try:
        if node.isMap():
            mat = node.mat()
            if mat is None:
                raise InputError(path, "not a matrix", field=key, expected="an opencv-matrix")
            return np.asarray(mat, dtype=float)
        if node.isSeq():
            values = [node.at(i) for i in range(node.size())]
            if any(not v.isReal() and not v.isInt() for v in values):
                raise InputError(path, "sequence holds non-numbers", field=key)
            return [v.real() for v in values]
        if node.isString():
            return node.string()
        return node.real()
    except (cv2.error, SystemError) as exc:
        cause = exc if isinstance(exc, cv2.error) else exc.__cause__
        msg = getattr(cause, "err", None) or str(cause or exc).splitlines()[0]
        raise InputError(
            path,
            f"OpenCV cannot read this value: {msg}",
            field=key,
            expected="a numeric opencv-matrix whose rows x cols match its data",
        ) from None


_KEYS = {  # canonical: spellings seen in the wild (OpenCV samples, tutorial, ROS)
    "camera_matrix": ("camera_matrix", "Camera_Matrix", "K", "M1", "cameraMatrix"),
    "distortion_coefficients": (
        "distortion_coefficients",
        "Distortion_Coefficients",
        "distortion_coefficents",
        "D",
        "D1",
        "dist_coeffs",
        "distCoeffs",
    ),
    "image_width": ("image_width", "image_Width", "imageWidth"),
    "image_height": ("image_height", "image_Height", "imageHeight"),
    "image_size": ("image_size", "imageSize"),
}

#: ROS ``distortion_model`` values read as OpenCV's Brown model.
BROWN_MODELS = ("plumb_bob", "rational_polynomial", "")


def _find(data: dict, canonical: str):
    return next((k for k in _KEYS[canonical] if k in data), None)


def read_opencv_calibration(
    path: str | PathLike[str],
    camera_id: str | None = None,
    *,
    image_size: tuple[int, int] | None = None,
    require_size: bool = True,
) -> ReadResult:
    """OpenCV ``FileStorage`` YAML/XML/JSON, ROS ``camera_info`` YAML, or plain JSON.

    Keys: ``camera_matrix`` (3x3), ``distortion_coefficients`` (k1 k2 p1 p2 [k3]) and
    ``image_width`` / ``image_height`` (or ``image_size: [w, h]``); also the calibration
    tutorial's spellings (``Camera_Matrix``, ``Distortion_Coefficients``, ``image_Width``)
    and the stereo sample's ``M1 D1 M2 D2 [R T]`` (cameras ``left`` and ``right``; ``R, T``
    map left-camera points into the right camera, ``X_r = R X_l + T``, so the rig frame is
    the left camera).  Files without an image size (the stereo sample) need ``image_size``;
    with ``require_size=False`` they give no cameras but ``meta['intrinsics']`` (K and
    distortion per camera, for ``inspect``).
    A ROS ``distortion_model`` other than ``plumb_bob`` / ``rational_polynomial`` (the
    fisheye ``equidistant``) is refused: the camera model is OpenCV's Brown model.
    """
    path = Path(path)
    camera_id = camera_id or path.stem
    text = read_text(path)
    data: dict
    if (
        text.lstrip().startswith("%YAML")
        or "opencv_storage" in text[:200]
        or "opencv-matrix" in text
    ):
        import cv2

        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as exc:  # cv2 raises SystemError over its cv2.error
            cause = exc if isinstance(exc, cv2.error) else exc.__cause__
            msg = getattr(cause, "err", None) or str(cause or exc).splitlines()[0]
            raise InputError(
                path,
                f"OpenCV cannot parse this file: {msg}",
                expected="OpenCV YAML/XML with numeric matrices",
            ) from None
        if not fs.isOpened():
            raise InputError(path, "OpenCV cannot parse this file", expected="OpenCV YAML/XML")
        try:
            root = fs.root()
            if not root.isMap():
                raise InputError(path, "the file's top level is not a mapping", line=1)
            data = {key: _fs_value(fs.getNode(key), path, key) for key in root.keys()}
        except (cv2.error, SystemError) as exc:
            cause = exc if isinstance(exc, cv2.error) else exc.__cause__
            msg = getattr(cause, "err", None) or str(cause or exc).splitlines()[0]
            raise InputError(path, f"OpenCV cannot parse this file: {msg}") from None
        finally:
            fs.release()
    else:
        try:
            if path.suffix.lower() == ".json":
                data = json.loads(text)
            else:
                import yaml

                data = yaml.safe_load(text)
        except Exception as exc:  # json/yaml errors carry positions in their text
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputError(path, f"cannot parse calibration: {first}") from None
    if not isinstance(data, dict):
        raise InputError(path, "calibration is not a mapping", expected="key: value pairs")
    model = data.get("distortion_model", "")
    if not isinstance(model, str) or model.strip().lower() not in BROWN_MODELS:
        raise InputError(
            path,
            f"distortion_model {model!r} is not supported (the fisheye 'equidistant' model "
            "would be read wrongly as plumb_bob)",
            field="distortion_model",
            expected=f"one of {list(BROWN_MODELS[:2])} (OpenCV's Brown model)",
        )
    size = _image_size(data, path, image_size)
    if size is None and not require_size:
        return _intrinsics_only(path, data, camera_id)
    if "M1" in data and "M2" in data:  # OpenCV's stereo_calib sample
        return _opencv_stereo(path, data, size)
    k_key = _find(data, "camera_matrix")
    if k_key is None:
        raise InputError(
            path, "no camera matrix", field="camera_matrix", expected="camera_matrix: 3x3"
        )
    K = parse_matrix(data[k_key], path, k_key).reshape(-1)
    if K.size != 9:
        raise InputError(
            path, f"camera matrix has {K.size} values", field=k_key, expected="9 values (3x3)"
        )
    dist_key = _find(data, "distortion_coefficients")
    dist = np.zeros(5) if dist_key is None else parse_matrix(data[dist_key], path, dist_key).ravel()
    if size is None:
        raise InputError(
            path,
            "no image size",
            field="image_width",
            expected="image_width and image_height (or image_size: [w, h]) in the file, "
            "or image_size = [w, h] in the [[cameras]] entry",
        )
    cam = make_camera(
        path, camera_id, width=size[0], height=size[1], K=K.reshape(3, 3), distortion=dist
    )
    return calibration_result(path, "opencv", [cam])


def _intrinsics_only(path: Path, data: dict, camera_id: str) -> ReadResult:
    """K and distortion of a file that gives no image size (no Camera can be built)."""
    names = (
        [("left", "M1", "D1"), ("right", "M2", "D2")]
        if "M1" in data and "M2" in data
        else [(camera_id, _find(data, "camera_matrix"), _find(data, "distortion_coefficients"))]
    )
    found = []
    for name, k, d in names:
        if k is None:
            raise InputError(path, "no camera matrix", field="camera_matrix")
        K = parse_matrix(data[k], path, k).reshape(-1)
        if K.size != 9:
            raise InputError(path, f"{K.size} values", field=k, expected="9 values (3x3)")
        dist = [] if d is None or d not in data else parse_matrix(data[d], path, d).ravel().tolist()
        found.append(
            {
                "camera_id": name,
                "fx": float(K[0]),
                "fy": float(K[4]),
                "cx": float(K[2]),
                "cy": float(K[5]),
                "distortion": dist,
            }
        )
    fmt = "opencv-stereo" if len(found) == 2 else "opencv"
    return calibration_result(path, fmt, [], intrinsics=found, missing="image size")


def _image_size(data: dict, path, given: tuple[int, int] | None) -> tuple[int, int] | None:
    if given is not None:
        return int(given[0]), int(given[1])
    size_key = _find(data, "image_size")
    w_key, h_key = _find(data, "image_width"), _find(data, "image_height")
    try:
        if size_key is not None:
            values = np.ravel(parse_numbers(data[size_key], path, size_key))
            if values.size != 2:
                raise InputError(
                    path, f"{values.size} values", field=size_key, expected="[width, height]"
                )
            w, h = values
        elif w_key is not None and h_key is not None:
            w, h = parse_numbers(data[w_key], path, w_key), parse_numbers(data[h_key], path, h_key)
        else:
            return None
        if float(w) != int(w) or float(h) != int(h):
            raise ValueError
        return int(w), int(h)
    except (TypeError, ValueError):
        raise InputError(
            path, "image size is not two integers", field=size_key or w_key, expected="pixels"
        ) from None


def _opencv_stereo(path: Path, data: dict, size: tuple[int, int] | None) -> ReadResult:
    if size is None:
        raise InputError(
            path,
            "stereo calibration (M1 D1 M2 D2) gives no image size",
            field="image_size",
            expected="image_size = [w, h] in the [[cameras]] entry (or --image-size)",
        )
    cams = []
    for name, k, d in (("left", "M1", "D1"), ("right", "M2", "D2")):
        K = parse_matrix(data[k], path, k).reshape(-1)
        if K.size != 9:
            raise InputError(path, f"{K.size} values", field=k, expected="9 values (3x3)")
        dist = np.zeros(5) if d not in data else parse_matrix(data[d], path, d).ravel()
        cams.append(
            make_camera(
                path, name, width=size[0], height=size[1], K=K.reshape(3, 3), distortion=dist
            )
        )
    rig: dict[str, tuple[np.ndarray, np.ndarray]] = {"left": (np.eye(3), np.zeros(3))}
    if "R" in data and "T" in data:
        r_flat = parse_matrix(data["R"], path, "R").reshape(-1)
        T = parse_matrix(data["T"], path, "T").reshape(-1)
        if r_flat.size == 3:  # a Rodrigues vector
            import cv2

            r_flat = np.asarray(cv2.Rodrigues(r_flat)[0], dtype=float).reshape(-1)
        if r_flat.size != 9 or T.size != 3:
            raise InputError(path, "R must be 3x3 and T 3 values", field="R")
        R = r_flat.reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5):
            raise InputError(path, "R is not a rotation", field="R")
        rig["right"] = (R.T, -R.T @ T)  # X_l = R^T (X_r - T)
    return calibration_result(path, "opencv-stereo", cams, rig_from_camera=rig)


# --------------------------------------------------------------------------- ACFR


_SNIFF_KEYS = ("camera_matrix", '"K"', "Camera_Matrix", "M1:", "<M1", "distortion_coefficients")


register(
    Format(
        kind="calibration",
        priority=40,
        name="opencv",
        sniff=lambda path, head: (
            head is not None
            and path.suffix.lower() in (".yaml", ".yml", ".xml", ".json")
            and any(k in head for k in _SNIFF_KEYS)
        ),
        read=lambda path, *, camera_id=None, image_size=None, require_size=True, **_: (
            read_opencv_calibration(
                path, camera_id, image_size=image_size, require_size=require_size
            )
        ),
        description="OpenCV YAML/XML/JSON and ROS camera_info",
    )
)
