"""Agisoft Metashape ``cameras.xml`` (1.x and 2.x): sensors, and camera poses converted
into the survey CRS (chunk and component transforms composed as Metashape does)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd
from pyproj import CRS
from scipy.spatial.transform import Rotation

from reefcensus.crs import ECEF, WGS84, grid_bearing_of_north, transformer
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
)
from reefcensus.frames import rotation_enu_from_ecef, rotation_world_from_enu
from reefcensus.types import Camera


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
    if not np.all(np.isfinite(values)):
        raise InputError(path, f"<{what}> holds non-finite numbers", field=what)
    return values


def _why(exc: InputError) -> str:
    """An error's reason and what was expected, for a rejected table's ``reason``."""
    return exc.reason + (f" (expected {exc.expected})" if exc.expected else "")


def _similarity(t: ET.Element | None, path, what: str) -> tuple[float, np.ndarray, np.ndarray]:
    """``(scale, R, T)`` of a Metashape ``<transform>`` with rotation/translation/scale
    children (a chunk's or a component's); identity parts where a child is absent."""
    s, R, T = 1.0, np.eye(3), np.zeros(3)
    if t is None:
        return s, R, T
    if t.find("rotation") is not None:
        R = _floats(t.find("rotation"), path, f"{what} rotation", 9).reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise InputError(path, f"{what} rotation is not a rotation", field=f"{what} rotation")
    if t.find("translation") is not None:
        T = _floats(t.find("translation"), path, f"{what} translation", 3)
    if t.find("scale") is not None:
        s = float(_floats(t.find("scale"), path, f"{what} scale", 1)[0])
        if not s > 0:
            raise InputError(path, f"{what} scale {s:g} is not positive", field=f"{what} scale")
    return s, R, T


def _metashape_sensor(sensor: ET.Element, sid: str, path) -> Camera:
    calib = sensor.find("calibration")
    res = (calib if calib is not None and calib.find("resolution") is not None else sensor).find(
        "resolution"
    )
    if calib is None or res is None:
        raise InputError(
            path,
            f"sensor {sid} has no calibration",
            field=f"sensor {sid}",
            expected="<calibration> with <resolution>, <f>, <cx>, <cy>",
        )
    try:
        w, h = int(res.get("width", 0)), int(res.get("height", 0))
    except ValueError:
        raise InputError(
            path, f"sensor {sid}: resolution is not whole pixels", field="resolution"
        ) from None

    def val(tag: str, default: float = 0.0) -> float:
        e = calib.find(tag)
        if e is None:
            return default
        try:
            v = float(e.text or default)
        except ValueError:
            raise InputError(
                path, f"sensor {sid}: <{tag}> is not a number: {e.text!r}", field=tag
            ) from None
        if not np.isfinite(v):
            raise InputError(path, f"sensor {sid}: <{tag}> is not finite", field=tag)
        return v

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
    return make_camera(
        path, sensor.get("label") or f"sensor{sid}", width=w, height=h, K=K, distortion=dist
    )


def read_metashape_cameras(path: str | PathLike[str], crs: CRS | None = None) -> ReadResult:
    """Agisoft Metashape ``cameras.xml`` export (1.x and 2.x).

    Sensors give ``f, cx, cy`` (principal point as an offset from the image centre, Metashape's
    pixel origin at the top-left *corner*), ``b1, b2`` (affinity, skew), ``k1..k3``, ``p1, p2``.
    Converted to OpenCV: ``fx = f + b1``, ``fy = f``, skew ``b2``,
    ``cx = w/2 + cx - 0.5``, ``cy = h/2 + cy - 0.5`` and ``(p1, p2)_opencv = (p2, p1)_metashape``
    (Metashape's tangential terms are swapped relative to OpenCV's).

    Poses compose as Metashape does: each aligned camera's ``<transform>`` (camera ->
    component, 4x4), its component's ``<transform>`` (Metashape 2.x ``<components>``:
    rotation, translation, scale; component -> chunk) and the chunk's ``<transform>`` (chunk
    -> ECEF when the chunk is georeferenced).  Given ``crs``, ECEF is converted into the
    survey CRS with pyproj (positions) and the local ENU rotation plus meridian convergence
    (orientations); without ``crs`` a georeferenced chunk's poses stay in ECEF
    (``meta['frame']``).  Without a chunk transform, or with a local reference, chunk
    coordinates are taken as world coordinates.

    One bad part does not lose the good ones: a camera that is not aligned, whose sensor has
    no (or a broken) calibration, whose transform is not 16 finite numbers or is singular,
    whose component is broken, or whose label is not unique goes to the rejected table
    (file, ``camera LABEL``, reason); the other cameras are kept.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(path, f"not valid XML: {exc}", line=exc.position[0]) from None
    except (LookupError, ValueError) as exc:  # e.g. an unknown encoding in the declaration
        raise InputError(path, f"not valid XML: {exc}", line=1) from None
    except OSError as exc:
        raise InputError(path, f"cannot read file: {exc.strerror}") from None
    chunk = root.find("chunk")
    if root.tag != "document" or chunk is None:
        raise InputError(
            path,
            f"root <{root.tag}> has no <chunk>",
            expected="a Metashape cameras.xml (<document><chunk>)",
        )
    rejects = Rejects(path)
    cameras: dict[str, Camera] = {}
    bad_sensors: dict[str, str] = {}
    for sensor in chunk.iter("sensor"):
        sid = sensor.get("id", str(len(cameras) + len(bad_sensors)))
        try:
            cameras[sid] = _metashape_sensor(sensor, sid, path)
        except InputError as exc:
            bad_sensors[sid] = _why(exc)
    if not cameras and not bad_sensors:
        raise InputError(path, "no <sensor>", expected="a Metashape cameras.xml with sensors")
    if not cameras:  # nothing good to keep: the file as a whole cannot be used
        sid, reason = next(iter(bad_sensors.items()))
        raise InputError(path, reason, field=f"sensor {sid}")

    components: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}
    bad_components: dict[str, str] = {}
    member_of: dict[str, str] = {}
    for comp in chunk.iter("component"):
        cid = comp.get("id", str(len(components) + len(bad_components)))
        try:
            components[cid] = _similarity(comp.find("transform"), path, f"component {cid}")
        except InputError as exc:
            bad_components[cid] = _why(exc)
        for ids in comp.iter("camera_ids"):
            for cam_id in (ids.text or "").split():
                member_of[cam_id] = cid
    all_components = list(components) + list(bad_components)

    s, R_chunk, T_chunk = _similarity(chunk.find("transform"), path, "chunk")
    chunk_t = chunk.find("transform")
    reference = (chunk.findtext("reference") or "").strip()
    georeferenced = chunk_t is not None and bool(reference) and not reference.startswith("LOCAL_CS")
    labels = [cam.get("label", cam.get("id", "?")) for cam in chunk.iter("camera")]
    repeated = {lab for lab in labels if labels.count(lab) > 1}
    rows = []
    for cam, label in zip(chunk.iter("camera"), labels, strict=True):
        where = f"camera {label}"
        if label in repeated:
            rejects.add(None, where, f"camera label {label!r} is not unique in the file")
            continue
        sid = cam.get("sensor_id", next(iter(cameras), next(iter(bad_sensors), "0")))
        if sid in bad_sensors:
            rejects.add(None, where, bad_sensors[sid])
            continue
        if sid not in cameras:
            rejects.add(None, where, f"unknown sensor_id {sid!r}")
            continue
        t = cam.find("transform")
        if t is None:
            rejects.add(None, where, "not aligned (no <transform>)")
            continue
        try:
            M = _floats(t, path, f"transform of camera {label}", 16).reshape(4, 4)
        except InputError as exc:
            rejects.add(None, where, _why(exc))
            continue
        det = np.linalg.det(M[:3, :3])
        if not np.isfinite(det) or abs(det) < 1e-12:
            rejects.add(None, where, f"transform is singular (det {det:.3g})")
            continue
        R_cam = M[:3, :3] / np.cbrt(det)  # remove any scale left in the 3x3 block
        if det < 0 or not np.allclose(R_cam @ R_cam.T, np.eye(3), atol=1e-4):
            rejects.add(None, where, "transform's 3x3 block is not a rotation")
            continue
        comp_id = cam.get("component_id") or member_of.get(cam.get("id", ""))
        if comp_id is None and len(all_components) == 1:
            comp_id = all_components[0]
        if comp_id is not None and comp_id in bad_components:
            rejects.add(None, where, bad_components[comp_id])
            continue
        if comp_id is not None and comp_id not in components:
            rejects.add(None, where, f"unknown component_id {comp_id!r}")
            continue
        s_c, R_c, T_c = components.get(comp_id or "", (1.0, np.eye(3), np.zeros(3)))
        p_chunk = s_c * R_c @ M[:3, 3] + T_c
        p = s * R_chunk @ p_chunk + T_chunk
        R = R_chunk @ R_c @ R_cam
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            rejects.add(None, where, "the composed transforms give a non-finite pose")
            continue
        rows.append({"image": label, "camera_id": cameras[sid].camera_id, "p": p, "R": R})
    poses = pd.DataFrame(columns=POSE_COLUMNS)
    frame = "chunk"
    if rows:
        P = np.array([r["p"] for r in rows])
        Rs = np.array([r["R"] for r in rows])
        if georeferenced and crs is not None:
            lon, lat, _ = transformer(ECEF, WGS84).transform(P[:, 0], P[:, 1], P[:, 2])
            x, y, z = transformer(ECEF, crs).transform(P[:, 0], P[:, 1], P[:, 2])
            R_enu = rotation_enu_from_ecef(np.deg2rad(lat), np.deg2rad(lon))
            R_w = rotation_world_from_enu(grid_bearing_of_north(lon, lat, crs)) @ R_enu @ Rs
            P = np.column_stack([x, y, z])
            frame = crs.name
        elif georeferenced:
            R_w = Rs
            frame = "ECEF (EPSG:4978): give a survey CRS to convert"
        else:
            R_w = Rs
        ok = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(R_w), axis=(1, 2))
        for i in np.flatnonzero(~ok):
            rejects.add(None, f"camera {rows[i]['image']}", f"position cannot be placed in {frame}")
        rows = [r for r, good in zip(rows, ok, strict=True) if good]
        P, R_w = P[ok], R_w[ok]
    if rows:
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
    return calibration_result(
        path,
        "metashape",
        list(cameras.values()),
        poses,
        rejects.frame(),
        georeferenced=bool(georeferenced),
        frame=frame,
        components=len(components) + len(bad_components),
        sensors_rejected=bad_sensors,
    )


# --------------------------------------------------------------------------- COLMAP


register(
    Format(
        kind="calibration",
        priority=10,
        name="metashape",
        sniff=lambda path, head: (
            head is not None
            and path.suffix.lower() == ".xml"
            and "<document" in head
            and "<chunk" in head
        ),
        read=lambda path, *, crs=None, **_: read_metashape_cameras(path, crs),
        description="Agisoft Metashape cameras.xml",
    )
)
