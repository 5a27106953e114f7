"""Agisoft Metashape ``cameras.xml`` (1.x and 2.x): sensors, and camera poses converted
into the survey CRS (chunk and component transforms composed as Metashape does)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import Counter
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError, ProjError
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


#: The unit of a slave sensor's ``<location>``: the chunk's (component's) internal units, the
#: frame of the camera ``<transform>``s, not metres.  Metashape places a slave camera as
#: ``slave.transform = master.transform @ [sensor.rotation | sensor.location]``, both
#: transforms in the internal frame (PhotogrammetryCommunity/metashape-expert-manual,
#: docs/workflow/camera-calibration/slave-sensor-transform-recipes.md, "The composition
#: rule", checked there on Metashape 2.2.2; camera.transform is in the internal frame of
#: arbitrary scale: docs/topics/scripting/chunk-internal-scale-and-units.md), so the
#: offset is scaled into metres by the similarity that places the master.  Meta's converter
#: for its 9- and 22-camera Eyeful Tower rigs (``metashape_to_krt.py``, tested on exports
#: "with chunk scaling") does the same: it composes ``<rotation>``/``<location>`` with the
#: master's chunk-frame pose and only then scales all translations by ``<scale>``.  The
#: metric offset a user types in (the GUI's "Slave offset") is the sensor's *reference*
#: location, a separate field.  In a chunk without a transform the scale is 1.
SLAVE_LOCATION_UNITS = "chunk internal units"

#: a median distance (m) between the placed cameras and their own ``<reference>`` positions
#: above which a file is refused: its transforms do not put the cameras where its GPS does
REFERENCE_MEDIAN_LIMIT_M = 100.0

_Similarity = tuple[float, np.ndarray, np.ndarray]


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
    return make_camera(path, sid, width=w, height=h, K=K, distortion=dist)


def _rig_offset(sensor: ET.Element, sid: str, path) -> tuple[np.ndarray, np.ndarray]:
    """``(R, location)`` of a slave sensor (one with ``master_id``): the rotation from the
    slave camera frame into the master's and the slave's optical centre in the master camera
    frame, in the chunk's internal units (see :data:`SLAVE_LOCATION_UNITS`); identity parts
    where a child is absent."""
    R, loc = np.eye(3), np.zeros(3)
    if sensor.find("rotation") is not None:
        R = _floats(sensor.find("rotation"), path, f"sensor {sid} rotation", 9).reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise InputError(
                path, f"sensor {sid} <rotation> is not a rotation", field=f"sensor {sid}"
            )
    if sensor.find("location") is not None:
        loc = _floats(sensor.find("location"), path, f"sensor {sid} location", 3)
    return R, loc


def _choose_chunk(root: ET.Element, path, label: str | None) -> ET.Element:
    """The ``<chunk>`` to read: the only one, or the one labelled ``label``."""
    chunks = root.findall("chunk")
    if root.tag != "document" or not chunks:
        raise InputError(
            path,
            f"root <{root.tag}> has no <chunk>",
            expected="a Metashape cameras.xml (<document><chunk>)",
        )
    labels = [c.get("label", f"chunk {i}") for i, c in enumerate(chunks)]
    if label is None:
        if len(chunks) == 1:
            return chunks[0]
        raise InputError(
            path,
            f"the file holds {len(chunks)} chunks: {labels}",
            field="chunk",
            expected="the label of the chunk to read (inspect --chunk, survey.toml chunk = ...)",
        )
    match = [c for c, lab in zip(chunks, labels, strict=True) if lab == label]
    if len(match) != 1:
        found = "no chunk" if not match else f"{len(match)} chunks"
        raise InputError(
            path, f"{found} labelled {label!r}", field="chunk", expected=f"one of {labels}"
        )
    return match[0]


def _same(a: _Similarity, b: _Similarity) -> bool:
    """Whether two similarities are the same numbers (as written again by Metashape)."""
    return bool(
        np.isclose(a[0], b[0], rtol=1e-7)
        and np.allclose(a[1], b[1], rtol=1e-7, atol=1e-9)
        and np.allclose(a[2], b[2], rtol=1e-7, atol=1e-9)
    )


def _place(sim: _Similarity, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World position and rotation of a camera whose ``<transform>`` is ``M`` (camera ->
    component/chunk, rotation part already free of scale) under the similarity ``sim``."""
    s, R, T = sim
    return s * R @ M[:3, 3] + T, R @ M[:3, :3]


def _default_scale(rows: list[dict], chunk_sim: _Similarity) -> float:
    """The scale of a rig whose slaves were all rejected: the masters' (their median), else
    the chunk's."""
    return float(np.median([r["scale"] for r in rows])) if rows else float(chunk_sim[0])


def _rig_meta(
    offsets: dict[str, tuple[np.ndarray, np.ndarray]],
    labels_of: dict[str, str],
    master_of_sensor: dict[str, str],
    baselines: dict[str, list[float]],
    scales: dict[str, list[float]],
    rows: list[dict],
    chunk_sim: _Similarity,
) -> dict:
    """``rig`` (each slave sensor's ``<location>`` in chunk units, the scale into metres, and
    the placed baseline) and ``rig_from_camera`` (each slave's rotation and lever arm in
    metres, slave -> master camera frame)."""
    rig_scale = {  # chunk units -> metres for each slave sensor's offset
        sid: float(np.median(scales[sid])) if sid in scales else _default_scale(rows, chunk_sim)
        for sid in offsets
    }
    rig = [
        {
            "sensor": sid,
            "label": labels_of[sid],
            "master_sensor": master_of_sensor[sid],
            "location_norm": float(np.linalg.norm(offsets[sid][1])),
            "location_units": SLAVE_LOCATION_UNITS,
            "scale": rig_scale[sid],
            "location_norm_m": rig_scale[sid] * float(np.linalg.norm(offsets[sid][1])),
            "placed_baseline_m": float(np.median(baselines[sid])) if sid in baselines else None,
            "pairs": len(baselines.get(sid, [])),
        }
        for sid in offsets
    ]
    lever = {sid: (offsets[sid][0], rig_scale[sid] * offsets[sid][1]) for sid in offsets}
    return {"rig": rig, "rig_from_camera": lever}


def _reference_offsets(
    placed: np.ndarray, refs: np.ndarray, georeferenced: bool, reference_wkt: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """``(distance, horizontal, vertical)`` (m) from each camera's ``<reference>`` (in the
    chunk CRS) to where the transforms place it (ECEF when georeferenced, else the chunk's
    local frame); a reason string when the references cannot be put in that frame."""
    if georeferenced:
        try:
            chunk_crs = CRS.from_wkt(reference_wkt)
            if chunk_crs.is_bound and chunk_crs.source_crs is not None:  # WKT1 TOWGS84
                chunk_crs = chunk_crs.source_crs  # its own datum is what the file uses
            if not chunk_crs.is_compound:  # heights are ellipsoidal unless a VERT_CS says so
                chunk_crs = chunk_crs.to_3d()
            to_ecef = Transformer.from_crs(chunk_crs, ECEF, always_xy=True)
            ref = np.column_stack(to_ecef.transform(refs[:, 0], refs[:, 1], refs[:, 2]))
        except (CRSError, ProjError) as exc:
            return f"the chunk <reference> CRS cannot place the camera references: {exc}"
        if not np.all(np.isfinite(ref)):
            return "the chunk <reference> CRS cannot place the camera references in ECEF"
        lon, lat, _ = transformer(ECEF, WGS84).transform(ref[:, 0], ref[:, 1], ref[:, 2])
        d = placed - ref
        enu = np.einsum("nij,nj->ni", rotation_enu_from_ecef(np.deg2rad(lat), np.deg2rad(lon)), d)
    else:
        enu = placed - refs
    return np.linalg.norm(enu, axis=1), np.hypot(enu[:, 0], enu[:, 1]), enu[:, 2]


def read_metashape_cameras(
    path: str | PathLike[str], crs: CRS | None = None, *, chunk: str | None = None
) -> ReadResult:
    """Agisoft Metashape ``cameras.xml`` export (1.x and 2.x).

    Sensors give ``f, cx, cy`` (principal point as an offset from the image centre, Metashape's
    pixel origin at the top-left *corner*), ``b1, b2`` (affinity, skew), ``k1..k3``, ``p1, p2``.
    Converted to OpenCV: ``fx = f + b1``, ``fy = f``, skew ``b2``,
    ``cx = w/2 + cx - 0.5``, ``cy = h/2 + cy - 0.5`` and ``(p1, p2)_opencv = (p2, p1)_metashape``
    (Metashape's tangential terms are swapped relative to OpenCV's).  Each sensor is one
    camera whose id is the sensor ``id`` (labels repeat: ``meta['sensor_labels']`` keeps them).

    Poses: an aligned camera's ``<transform>`` (camera -> component frame, 4x4) is placed in
    the world by *one* similarity: its component's ``<transform>`` (Metashape 2.x
    ``<components>``: rotation, translation, scale; component -> world, ECEF when the chunk is
    georeferenced) when the component has one, else the chunk's ``<transform>`` (1.x files).
    A 2.x export writes the active component's transform again as the chunk's: composing the
    two would apply the same similarity twice (``meta['chunk_transform']`` says whether the
    chunk transform is such a copy).  A slave camera of a multi-camera rig (``master_id``, no
    transform) is placed from its master: its sensor's ``<location>`` (the slave's optical
    centre in the master camera frame, in chunk units: scaled into metres by the master's
    similarity, :data:`SLAVE_LOCATION_UNITS`) and ``<rotation>`` (slave -> master).  Given
    ``crs``, ECEF is converted into the survey CRS with pyproj (positions) and the local ENU
    rotation plus meridian convergence (orientations); without ``crs`` a georeferenced chunk's
    poses stay in ECEF (``meta['frame']``).  Without a transform, or with a local reference,
    chunk coordinates are taken as world coordinates.  A file with several chunks needs
    ``chunk`` (a chunk label).

    The reader checks itself: the cameras with a GPS ``<reference>`` are compared with where
    the transforms place them (``meta['reference_check']``: median and maximum distance, the
    median horizontal and vertical parts); a median over
    :data:`REFERENCE_MEDIAN_LIMIT_M` is an error.  ``meta['rig']`` gives, for each slave
    sensor, the placed master-slave baseline beside the norm of its ``<location>`` (chunk units,
    and times the scale: metres), to compare with the rig's measured baseline.

    One bad part does not lose the good ones: a camera that is not aligned, whose sensor has
    no (or a broken) calibration, whose transform is not 16 finite numbers or is singular,
    whose component is broken, whose master is not placed, or whose label is not unique goes
    to the rejected table (file, ``camera LABEL``, reason); the other cameras are kept.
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
    chunk_el = _choose_chunk(root, path, chunk)
    rejects = Rejects(path)
    cameras: dict[str, Camera] = {}
    labels_of: dict[str, str] = {}
    bad_sensors: dict[str, str] = {}
    offsets: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    master_of_sensor: dict[str, str] = {}
    for i, sensor in enumerate(chunk_el.iter("sensor")):
        sid = sensor.get("id", str(i))
        if sid in cameras or sid in bad_sensors:
            cameras.pop(sid, None)
            bad_sensors[sid] = f"sensor id {sid!r} is not unique in the file"
            continue
        labels_of[sid] = sensor.get("label") or f"sensor {sid}"
        try:
            cameras[sid] = _metashape_sensor(sensor, sid, path)
            if sensor.get("master_id") is not None and sensor.get("master_id") != sid:
                offsets[sid] = _rig_offset(sensor, sid, path)
                master_of_sensor[sid] = str(sensor.get("master_id"))
        except InputError as exc:
            cameras.pop(sid, None)
            bad_sensors[sid] = _why(exc)
    if not cameras and not bad_sensors:
        raise InputError(path, "no <sensor>", expected="a Metashape cameras.xml with sensors")
    if not cameras:  # nothing good to keep: the file as a whole cannot be used
        sid, reason = next(iter(bad_sensors.items()))
        raise InputError(path, reason, field=f"sensor {sid}")

    components: dict[str, _Similarity | None] = {}  # None: a component without <transform>
    bad_components: dict[str, str] = {}
    member_of: dict[str, str] = {}
    comps_el = chunk_el.find("components")
    for i, comp in enumerate(chunk_el.iter("component")):
        cid = comp.get("id", str(i))
        t = comp.find("transform")
        try:
            components[cid] = None if t is None else _similarity(t, path, f"component {cid}")
        except InputError as exc:
            bad_components[cid] = _why(exc)
        for ids in comp.iter("camera_ids"):
            for cam_id in (ids.text or "").split():
                member_of[cam_id] = cid
    all_components = list(components) + list(bad_components)

    chunk_t = chunk_el.find("transform")
    chunk_sim = _similarity(chunk_t, path, "chunk")
    active = comps_el.get("active_id") if comps_el is not None else None
    active_sim = components.get(active or (all_components[0] if all_components else ""))
    if chunk_t is None:
        chunk_note = "none"
    elif active_sim is None:
        chunk_note = "applied: no component transform"
    elif _same(chunk_sim, active_sim):
        chunk_note = "a copy of the active component's (applied once)"
    else:
        chunk_note = "differs from the active component's: applied only to cameras without one"
    reference = (chunk_el.findtext("reference") or "").strip()
    transformed = chunk_t is not None or any(c is not None for c in components.values())
    georeferenced = transformed and bool(reference) and not reference.startswith("LOCAL_CS")

    cams_el = chunk_el.find("cameras")
    cam_elems = list((cams_el if cams_el is not None else chunk_el).iter("camera"))
    labels = [cam.get("label", cam.get("id", "?")) for cam in cam_elems]
    counts = Counter(labels)
    placed: dict[str, int] = {}  # camera id -> index in rows
    rows: list[dict] = []
    slaves: list[tuple[int, ET.Element, str, str]] = []
    for order, (cam, label) in enumerate(zip(cam_elems, labels, strict=True)):
        where = f"camera {label}"
        if counts[label] > 1:
            rejects.add(None, where, f"camera label {label!r} is not unique in the file")
            continue
        sid = cam.get("sensor_id", next(iter(cameras), next(iter(bad_sensors), "0")))
        if sid in bad_sensors:
            rejects.add(None, where, bad_sensors[sid])
            continue
        if sid not in cameras:
            rejects.add(None, where, f"unknown sensor_id {sid!r}")
            continue
        master = cam.get("master_id")
        if master is not None and master != cam.get("id"):
            slaves.append((order, cam, label, sid))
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
        M[:3, :3] = M[:3, :3] / np.cbrt(det)  # remove any scale left in the 3x3 block
        if det < 0 or not np.allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-4):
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
        comp_sim = components.get(comp_id or "")
        sim = comp_sim if comp_sim is not None else chunk_sim
        p, R = _place(sim, M)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            rejects.add(None, where, "the composed transforms give a non-finite pose")
            continue
        placed[cam.get("id", label)] = len(rows)
        row = {"order": order, "image": label, "camera_id": sid, "p": p, "R": R, "cam": cam}
        rows.append(row | {"scale": sim[0]})
    baselines: dict[str, list[float]] = {}
    scales: dict[str, list[float]] = {}
    for order, cam, label, sid in slaves:
        master = str(cam.get("master_id"))
        if master not in placed:
            known = any(c.get("id") == master for c in cam_elems)
            rejects.add(
                None,
                f"camera {label}",
                f"its master camera (id {master}) is not placed"
                if known
                else f"unknown master_id {master!r}",
            )
            continue
        m = rows[placed[master]]
        R_off, loc = offsets.get(sid, (np.eye(3), np.zeros(3)))
        # loc: chunk units in the master camera frame (SLAVE_LOCATION_UNITS), scaled to metres
        # by the similarity that placed the master
        p = m["p"] + m["scale"] * (m["R"] @ loc)
        placed[cam.get("id", label)] = len(rows)
        R = m["R"] @ R_off
        row = {"order": order, "image": label, "camera_id": sid, "p": p, "R": R, "cam": cam}
        rows.append(row | {"scale": m["scale"]})
        baselines.setdefault(sid, []).append(float(np.linalg.norm(p - m["p"])))
        scales.setdefault(sid, []).append(float(m["scale"]))
    rows.sort(key=lambda r: r["order"])

    meta: dict = {
        "georeferenced": bool(georeferenced),
        "components": len(all_components),
        "chunk_transform": chunk_note,
        "chunk": chunk_el.get("label", ""),
        "sensor_labels": {sid: labels_of[sid] for sid in cameras},
        "sensors_rejected": bad_sensors,
    }
    if offsets:
        meta |= _rig_meta(offsets, labels_of, master_of_sensor, baselines, scales, rows, chunk_sim)
    with_ref = [
        (i, ref)
        for i, r in enumerate(rows)
        if (ref := r["cam"].find("reference")) is not None
        and all(ref.get(k) not in (None, "") for k in ("x", "y", "z"))
    ]
    if with_ref:
        try:
            refs = np.array([[float(ref.get(k)) for k in ("x", "y", "z")] for _, ref in with_ref])
        except ValueError:
            refs = np.full((len(with_ref), 3), np.nan)
        P_ref = np.array([rows[i]["p"] for i, _ in with_ref])
        good = np.all(np.isfinite(refs), axis=1)
        offsets_m = (
            _reference_offsets(P_ref[good], refs[good], georeferenced, reference)
            if good.any()
            else "no camera <reference> holds three finite numbers"
        )
        if isinstance(offsets_m, str):
            meta["reference_check"] = {"cameras": 0, "note": offsets_m}
        else:
            dist, horizontal, vertical = offsets_m
            meta["reference_check"] = {
                "cameras": int(dist.size),
                "median_m": float(np.median(dist)),
                "max_m": float(np.max(dist)),
                "median_horizontal_m": float(np.median(horizontal)),
                "median_vertical_m": float(np.median(vertical)),
            }
            if np.median(dist) > REFERENCE_MEDIAN_LIMIT_M:
                raise InputError(
                    path,
                    f"the {dist.size} cameras with a <reference> are placed a median "
                    f"{np.median(dist):.4g} m (max {np.max(dist):.4g} m) from it",
                    field="camera <reference>",
                    expected=f"a median under {REFERENCE_MEDIAN_LIMIT_M:g} m (the file's "
                    "transforms do not place its cameras where its GPS puts them)",
                )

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
        for bad in np.flatnonzero(~ok):
            rejects.add(
                None, f"camera {rows[bad]['image']}", f"position cannot be placed in {frame}"
            )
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
        path, "metashape", list(cameras.values()), poses, rejects.frame(), frame=frame, **meta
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
        read=lambda path, *, crs=None, chunk=None, **_: read_metashape_cameras(
            path, crs, chunk=chunk
        ),
        description="Agisoft Metashape cameras.xml",
    )
)
