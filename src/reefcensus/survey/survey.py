"""The :class:`Survey`: images with poses, cameras, CRS and the paths of mesh, mosaic and DEM."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from pyproj import CRS

from reefcensus.crs import local_crs, parse_crs
from reefcensus.errors import InputError
from reefcensus.formats.calibration import read_calibration
from reefcensus.formats.geotiff import open_raster, raster_summary
from reefcensus.formats.mesh import mesh_summary, read_mesh
from reefcensus.formats.navigation import NavigationReader, Origin, iter_navigation
from reefcensus.formats.tables import (
    REJECTED_COLUMNS,
    ReadResult,
    Rejects,
    empty_rejected,
    numeric_columns,
    read_csv_text,
    reject_wrong_width,
)
from reefcensus.frames import euler_from_rotation_world
from reefcensus.progress import progress
from reefcensus.survey.config import CameraSection, SurveyConfig, load_config
from reefcensus.survey.navigation import (
    interpolate_poses_streamed,
    navigation_to_world,
    outside_span_error,
)
from reefcensus.types import Camera

IMAGE_COLUMNS = [
    "image_id",
    "path",
    "timestamp",
    "camera_id",
    "x",
    "y",
    "z",
    "roll",
    "pitch",
    "heading",
    "altitude",
]


@dataclass(kw_only=True, eq=False)
class Survey:
    """One survey, as described by a ``survey.toml``.

    Attributes
    ----------
    images : DataFrame
        :data:`IMAGE_COLUMNS`: one row per image with a pose (W, radians).
    rejected : DataFrame
        ``file, line, field, reason``: every navigation row or image that could not be used.
    cameras : dict of Camera
    crs : pyproj.CRS
        The world frame W.
    """

    name: str
    config_path: Path | None
    crs: CRS
    cameras: dict[str, Camera]
    images: pd.DataFrame
    rejected: pd.DataFrame
    mesh_path: Path | None = None
    mosaic_path: Path | None = None
    dem_path: Path | None = None
    image_directory: Path | None = None
    notes: list[str] = field(default_factory=list)
    #: what a camera-pose export says of itself: ``reference_check`` (placed cameras against
    #: their GPS references), ``rig`` (placed baselines), ``chunk_transform``
    pose_checks: dict[str, Any] = field(default_factory=dict)
    #: the validated ``survey.toml`` it was read from (none for a survey built in code)
    config: SurveyConfig | None = None

    @cached_property
    def mesh(self):
        """The reef mesh (trimesh), loaded once."""
        if self.mesh_path is None:
            raise InputError(self.config_path, "the survey has no mesh", field="survey.mesh")
        return read_mesh(self.mesh_path)

    @property
    def image_root(self) -> Path:
        """The folder image paths are relative to: ``[images] directory``, else the TOML's."""
        return self.image_directory or (self.config_path.parent if self.config_path else Path())

    def image_files_found(self) -> int:
        base = self.image_root
        paths = self.images["path"].tolist()
        return sum(
            (base / p).exists()
            for p in progress(paths, description="checking image files", enabled=len(paths) > 1000)
        )

    def info(self, *, show_progress: bool = True) -> dict[str, Any]:
        """Summary for ``reefcensus info`` (plain JSON types)."""
        img = self.images
        t = img["timestamp"].dropna()

        def iso(v: float) -> str:
            return datetime.fromtimestamp(v, tz=UTC).isoformat().replace("+00:00", "Z")

        out: dict[str, Any] = {
            "name": self.name,
            "crs": f"EPSG:{self.crs.to_epsg()}" if self.crs.to_epsg() else "local",
            "crs_name": self.crs.name,
            "images": len(img),
            "image_files_found": self.image_files_found(),
            "rejected": len(self.rejected),
            "rejected_reasons": self.rejected["reason"].value_counts().to_dict()
            if len(self.rejected)
            else {},
            "time_span": None
            if t.empty
            else {
                "start": iso(t.min()),
                "end": iso(t.max()),
                "duration_s": float(t.max() - t.min()),
            },
            "extent": None
            if img.empty
            else {
                "xmin": float(img["x"].min()),
                "xmax": float(img["x"].max()),
                "ymin": float(img["y"].min()),
                "ymax": float(img["y"].max()),
                "zmin": float(img["z"].min()),
                "zmax": float(img["z"].max()),
            },
            "cameras": [c.summary() for c in self.cameras.values()],
            "notes": self.notes,
        }
        if self.pose_checks:
            out["pose_checks"] = self.pose_checks
        if self.mesh_path is not None:
            out["mesh"] = {"path": str(self.mesh_path), **mesh_summary(self.mesh_path, self.mesh)}
        for key, p in (("mosaic", self.mosaic_path), ("dem", self.dem_path)):
            if p is not None:
                out[key] = {"path": str(p), **raster_summary(p, show_progress=show_progress)}
        return out


def _resolve(base: Path, p: Path | None, toml: Path, key: str) -> Path | None:
    return None if p is None else _resolve_file(base, p, toml, key)


def _resolve_file(base: Path, p: Path, toml: Path, key: str) -> Path:
    full = p if p.is_absolute() else base / p
    if not full.exists():
        raise InputError(toml, f"file not found: {full}", field=key)
    return full


def _with_extrinsic(cam: Camera, camera_id: str, R, t, toml: Path, index: int) -> Camera:
    try:
        cam = cam.with_extrinsic(R, t)
    except ValueError as exc:
        raise InputError(toml, str(exc), field=f"cameras.{index}.rotation") from None
    return Camera(
        camera_id=camera_id,
        width=cam.width,
        height=cam.height,
        K=cam.K,
        distortion=cam.distortion,
        R_body_from_camera=cam.R_body_from_camera,
        t_body_from_camera=cam.t_body_from_camera,
    )


def _cameras_from_section(
    sec: CameraSection, index: int, base: Path, toml: Path, crs: CRS
) -> tuple[Path, list[tuple[Camera, str]]]:
    """The calibration file of one ``[[cameras]]`` entry and the survey cameras it gives, each
    with the id of its camera in that file: the one named, the only one, or, for a pose
    export (Metashape, COLMAP) with several sensors, one per sensor (ids ``ID-SENSOR``) so
    each image keeps its own sensor's intrinsics."""
    path = _resolve_file(base, sec.calibration, toml, f"cameras.{index}.calibration")
    result = read_calibration(
        path, sec.format, crs=crs, camera_id=sec.id, image_size=sec.image_size, chunk=sec.chunk
    )
    found: list[Camera] = result.meta["cameras"]
    labels: dict[str, str] = result.meta.get("sensor_labels", {})
    rig = result.meta.get("rig_from_camera", {})
    default_R = np.array(sec.rotation, dtype=float) if sec.rotation is not None else None
    t_sec = np.array(sec.translation, dtype=float)
    if sec.name is None and len(found) > 1 and result.format in ("metashape", "colmap"):
        out = []
        for cam in found:
            R = cam.R_body_from_camera if default_R is None else default_R
            t = t_sec
            if cam.camera_id in rig:  # a rig's slave, mounted on the master (the entry's pose)
                R_rig, t_rig = rig[cam.camera_id]
                R, t = R @ R_rig, t + R @ t_rig
            survey_cam = _with_extrinsic(cam, f"{sec.id}-{cam.camera_id}", R, t, toml, index)
            out.append((survey_cam, cam.camera_id))
        return path, out
    if sec.name is not None:
        by_label = [c for c in found if labels.get(c.camera_id) == sec.name]
        match = [c for c in found if c.camera_id == sec.name] or (
            by_label if len(by_label) == 1 else []
        )
        if not match:
            shown = [
                f"{c.camera_id} ({labels[c.camera_id]})" if c.camera_id in labels else c.camera_id
                for c in found
            ]
            raise InputError(
                toml,
                f"no camera {sec.name!r} in {path}"
                + (f" ({len(by_label)} sensors have that label)" if len(by_label) > 1 else ""),
                field=f"cameras.{index}.name",
                expected=f"one of {shown}",
            )
        cam = match[0]
    elif len(found) == 1:
        cam = found[0]
    else:
        raise InputError(
            toml,
            f"{path} holds cameras {[c.camera_id for c in found]}",
            field=f"cameras.{index}.name",
            expected="the name of the one to use",
        )
    if default_R is not None:
        R, t = default_R, t_sec
    else:
        R, t = cam.R_body_from_camera, t_sec
        if cam.camera_id in rig:  # a stereo rig mounted with the default (downward) rotation
            R, t = R @ rig[cam.camera_id][0], t + R @ rig[cam.camera_id][1]
    return path, [(_with_extrinsic(cam, sec.id, R, t, toml, index), cam.camera_id)]


def load_survey(path: str | Path) -> Survey:
    """Read, validate and assemble a survey from its TOML description."""
    toml = Path(path)
    cfg: SurveyConfig = load_config(toml)
    base = toml.parent
    s = cfg.survey
    mesh = _resolve(base, s.mesh, toml, "survey.mesh")
    mosaic = _resolve(base, s.mosaic, toml, "survey.mosaic")
    dem = _resolve(base, s.dem, toml, "survey.dem")
    origin = None
    if (s.origin_latitude is None) != (s.origin_longitude is None):
        raise InputError(
            toml,
            "only one of origin_latitude / origin_longitude is given",
            field="survey.origin_latitude",
            expected="both, in degrees",
        )
    if s.origin_latitude is not None and s.origin_longitude is not None:
        origin = Origin(latitude=s.origin_latitude, longitude=s.origin_longitude)
    if s.crs is not None:
        crs = parse_crs(s.crs, source=toml, field="survey.crs")
    elif origin is not None:
        crs = local_crs(origin.latitude, origin.longitude)
    else:
        raise InputError(
            toml,
            "the survey has no CRS",
            field="survey.crs",
            expected="crs = 'EPSG:...' or origin_latitude/origin_longitude for a local ENU frame",
        )
    for key, raster in (("survey.mosaic", mosaic), ("survey.dem", dem)):
        if raster is not None:
            with open_raster(raster) as ds:
                if CRS.from_user_input(ds.crs.to_wkt()) != crs:
                    raise InputError(
                        raster,
                        f"raster CRS {ds.crs} differs from the survey CRS {crs.name}",
                        field=key,
                        expected="the survey CRS",
                    )
    cameras: dict[str, Camera] = {}
    sources: dict[tuple[Path, str], str] = {}  # (calibration file, its camera id) -> survey id
    for i, sec in enumerate(cfg.cameras):
        if sec.id in cameras:
            raise InputError(toml, f"duplicate camera id {sec.id!r}", field=f"cameras.{i}.id")
        cal_path, found = _cameras_from_section(sec, i, base, toml, crs)
        for cam, source_id in found:
            if cam.camera_id in cameras:
                raise InputError(
                    toml, f"duplicate camera id {cam.camera_id!r}", field=f"cameras.{i}.id"
                )
            cameras[cam.camera_id] = cam
            sources.setdefault((cal_path.resolve(), source_id), cam.camera_id)
    pose_checks: dict[str, Any] = {}
    notes: list[str] = []
    rejected = [empty_rejected()]
    images = pd.DataFrame(columns=IMAGE_COLUMNS)
    nav = cfg.navigation
    if nav is not None:
        nav_path = _resolve_file(base, nav.path, toml, "navigation.path")
        if not cameras:
            raise InputError(
                toml,
                "navigation is given but no camera",
                field="cameras",
                expected="at least one [[cameras]] entry",
            )
        if nav.format in ("metashape", "colmap"):
            images, rej = _images_from_camera_poses(
                nav_path, nav.format, crs, cameras, sources, nav.chunk, notes, pose_checks
            )
            rejected.append(rej)
        else:
            opts = {}
            if nav.format == "csv" or (nav.format == "auto" and nav.columns):
                opts = {
                    "columns": nav.columns,
                    "angles": nav.angles,
                    "time_format": nav.time_format,
                }
            fmt = "csv" if opts and nav.format == "auto" else nav.format
            reader = iter_navigation(nav_path, fmt, **opts)
            try:
                images, rej = _images_table(cfg, base, toml, reader, origin, crs, cameras, notes)
            except InputError as exc:
                raise _with_reasons(exc, reader, nav_path) from None
            rejected.append(reader.rejects.frame())
            rejected.append(rej)
    images, rej = _reject_duplicates(images, toml)
    rejected.append(rej)
    images_dir = (
        _resolve(base, cfg.images.directory, toml, "images.directory")
        if cfg.images.directory
        else None
    )
    return Survey(
        name=s.name,
        config_path=toml,
        config=cfg,
        crs=crs,
        cameras=cameras,
        images=images.reset_index(drop=True)[IMAGE_COLUMNS],
        rejected=pd.concat(
            [r for r in rejected if len(r)] or [empty_rejected()], ignore_index=True
        )[REJECTED_COLUMNS],
        mesh_path=mesh,
        mosaic_path=mosaic,
        dem_path=dem,
        image_directory=images_dir,
        notes=notes,
        pose_checks=pose_checks,
    )


def _images_table(
    cfg: SurveyConfig,
    base: Path,
    toml: Path,
    reader: NavigationReader,
    origin: Origin | None,
    crs: CRS,
    cameras: dict[str, Camera],
    notes: list[str],
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Images with their poses.  With an image list, the navigation is read one piece at a
    time and interpolated at the image times only (a 10^7-row navigation never sits in
    memory); images named in the navigation take the poses of their rows."""
    camera_ids = list(cameras)
    nav_path = reader.path
    assert cfg.navigation is not None
    extrapolate = cfg.navigation.extrapolate
    if cfg.images.list is not None:
        list_path = _resolve_file(base, cfg.images.list, toml, "images.list")
        rejects = Rejects(list_path)
        raw = read_csv_text(list_path)
        name_col = "path" if "path" in raw.columns else "image_id" if "image_id" in raw else None
        if name_col is None or "timestamp" not in raw.columns:
            raise InputError(
                list_path,
                "image list needs columns path (or image_id) and timestamp",
                line=1,
                expected="path,timestamp[,camera_id]",
            )
        keep = reject_wrong_width(raw, rejects)
        values, ok = numeric_columns(
            raw, {"timestamp": "timestamp"}, raw["_line"].to_numpy(), rejects, keep=keep
        )
        keep &= ok
        cams = (
            raw["camera_id"].fillna(camera_ids[0])
            if "camera_id" in raw
            else pd.Series([camera_ids[0]] * len(raw))
        )
        for i in np.flatnonzero(keep & ~cams.isin(camera_ids).to_numpy()):
            rejects.add(
                int(raw["_line"].iloc[i]),
                "camera_id",
                f"unknown camera {cams.iloc[i]!r}; declared: {camera_ids}",
            )
            keep[i] = False
        paths = raw[name_col].astype(str).to_numpy()[keep]
        times = values["timestamp"].to_numpy()[keep]
        lines = raw["_line"].to_numpy()[keep]
        cam_col = cams.to_numpy()[keep]
        if reader.meta["format"] == "acfr-stereo-pose":  # its origin may follow the data
            pieces: Iterable[pd.DataFrame] = [_world(reader.read(), origin, crs, nav_path)]
        else:
            pieces = (navigation_to_world(p, crs, origin=origin, source=nav_path) for p in reader)
    else:
        rejects = Rejects(nav_path)
        nav = _world(reader.read(), origin, crs, nav_path)
        if "image" not in nav:
            raise InputError(
                toml,
                f"{nav_path} names no images",
                field="images.list",
                expected="an image list CSV (path, timestamp)",
            )
        parts = [(nav["image"].to_numpy(), camera_ids[0])]
        if "image_right" in nav:
            if len(camera_ids) > 1:
                parts.append((nav["image_right"].to_numpy(), camera_ids[1]))
            else:
                notes.append(
                    f"{len(nav)} right-camera images in {nav_path.name} not used: "
                    "only one camera is declared"
                )
        paths = np.concatenate([p for p, _ in parts])
        cam_col = np.concatenate([[c] * len(p) for p, c in parts])
        times = np.tile(nav["timestamp"].to_numpy(), len(parts))
        lines = np.full(len(paths), -1)
        pieces = [nav]
    poses, placed, (t0, t1) = interpolate_poses_streamed(
        pieces, times, extrapolate=extrapolate, source=nav_path
    )
    if not extrapolate and not placed.all():
        if cfg.images.missing_pose == "error":
            raise outside_span_error(times, ~placed, t0, t1, nav_path)
        for i in np.flatnonzero(~placed):
            rejects.add(
                int(lines[i]) if lines[i] > 0 else None,
                "timestamp",
                f"no_pose: image {str(paths[i])!r} at t={float(times[i])} is outside the "
                f"navigation span {float(t0)} .. {float(t1)}",
            )
        paths, cam_col, poses = paths[placed], cam_col[placed], poses[placed]
        poses = poses.reset_index(drop=True)
    poses.insert(0, "image_id", [Path(p).stem for p in paths])
    poses.insert(1, "path", paths)
    poses.insert(3, "camera_id", cam_col)
    return poses, rejects.frame()


def _with_reasons(exc: InputError, reader: NavigationReader, nav_path: Path) -> InputError:
    """ "No usable samples" with the first reasons the rows were rejected for, and the command
    that lists them all."""
    rej = reader.rejects.frame()
    if exc.reason != "navigation has no usable samples" or rej.empty:
        return exc
    first = "; ".join(
        f"line {r.line}, {r.field}: {r.reason}" if r.line == r.line else f"{r.field}: {r.reason}"
        for r in rej.head(3).itertuples()
    )
    return InputError(
        nav_path,
        f"navigation has no usable samples: all {len(rej)} rows were rejected (first: {first}; "
        f"`reefcensus inspect {nav_path}` lists them all)",
    )


def _world(result: ReadResult, origin: Origin | None, crs: CRS, path: Path) -> pd.DataFrame:
    use_origin = origin or result.meta.get("origin")
    return navigation_to_world(result.table, crs, origin=use_origin, source=path)


def _images_from_camera_poses(
    path: Path,
    fmt: str,
    crs: CRS,
    cameras: dict[str, Camera],
    sources: dict[tuple[Path, str], str],
    chunk: str | None,
    notes: list[str],
    pose_checks: dict[str, Any],
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Images from a camera-pose export (Metashape, COLMAP): the body pose is the camera pose
    composed with the inverse of the declared extrinsic, so ``R_W<-B R_B<-C`` is exact.

    Each image takes the survey camera made from its own sensor (the ``[[cameras]]`` entry
    whose calibration is this file and names, or expands to, that sensor).  With one declared
    camera from another file every image takes it (a note says so when the export has several
    sensors); otherwise an image whose sensor no entry gives is rejected."""
    result = read_calibration(path, fmt, crs=crs, chunk=chunk)
    for key in ("reference_check", "rig", "chunk_transform", "reprojection"):
        if key in result.meta:
            pose_checks[key] = result.meta[key]
    if "reprojection" in result.meta:  # COLMAP's points reprojected: the reader's own check
        from reefcensus.formats.colmap import reprojection_note

        notes.append(reprojection_note(result.meta["reprojection"]))
    labels: dict[str, str] = result.meta.get("sensor_labels", {})
    rejects = Rejects(path)
    only = next(iter(cameras.values())) if len(cameras) == 1 else None
    fallback_sensors: set[str] = set()
    rows = []
    for rec in result.table.to_dict("records"):
        source_id = str(rec["camera_id"])
        survey_id = sources.get((path.resolve(), source_id))
        if survey_id is not None:
            cam = cameras[survey_id]
        elif only is not None:
            cam = only
            fallback_sensors.add(source_id)
        else:
            shown = f"{source_id} ({labels[source_id]})" if source_id in labels else source_id
            rejects.add(
                None,
                "camera_id",
                f"image {rec['image']!r}: its sensor {shown} has no [[cameras]] entry "
                f"(declared: {list(cameras)})",
            )
            continue
        R_wb = rec["R_world_from_camera"] @ cam.R_body_from_camera.T
        p_b = np.array([rec["x"], rec["y"], rec["z"]]) - R_wb @ cam.t_body_from_camera
        rows.append((rec["image"], cam.camera_id, p_b, R_wb))
    if len(fallback_sensors) > 1 and only is not None:
        notes.append(
            f"{path.name}: the images of its {len(fallback_sensors)} sensors all use the "
            f"intrinsics of camera {only.camera_id!r} (the one declared)"
        )
    if not rows:
        raise InputError(path, "no aligned cameras with poses", expected="camera transforms")
    roll, pitch, heading = euler_from_rotation_world(np.array([r[3] for r in rows]))
    P = np.array([r[2] for r in rows])
    images = pd.DataFrame(
        {
            "image_id": [Path(r[0]).stem for r in rows],
            "path": [r[0] for r in rows],
            "timestamp": np.nan,
            "camera_id": [r[1] for r in rows],
            "x": P[:, 0],
            "y": P[:, 1],
            "z": P[:, 2],
            "roll": roll,
            "pitch": pitch,
            "heading": heading,
            "altitude": np.nan,
        }
    )
    return images, pd.concat(
        [r for r in (result.rejected, rejects.frame()) if len(r)] or [empty_rejected()],
        ignore_index=True,
    )


def _reject_duplicates(images: pd.DataFrame, toml: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    rejects = Rejects(toml)
    dup = images.duplicated(["image_id", "camera_id"], keep="first").to_numpy()
    for i in np.flatnonzero(dup):
        rejects.add(
            None,
            "image_id",
            f"duplicate image_id {images['image_id'].iloc[i]!r} for camera "
            f"{images['camera_id'].iloc[i]!r} (path {images['path'].iloc[i]!r}); "
            "the first is kept",
        )
    bad = images[["x", "y", "z", "roll", "pitch", "heading"]].isna().any(axis=1).to_numpy() & ~dup
    for i in np.flatnonzero(bad):
        rejects.add(None, "pose", f"image {images['image_id'].iloc[i]!r} has a NaN pose")
    return images.loc[~dup & ~bad], rejects.frame()
