"""A survey that checks itself: the common mistakes of units, signs and offsets, caught before
the first stage instead of turning into wrong results.

Each check compares two things the survey says about the same fact (the vehicle's depth and
altitude against the seafloor under it; the declared angle unit against the angles' spread;
the calibration's image size against the images) and returns a :class:`Finding` with the
numbers: a ``warning`` where the survey may still be right, an ``error`` where the result
would be wrong.  ``reefcensus info`` prints them, ``reefcensus run`` stops on an error before
stage 1 and records the warnings as notes, and :func:`check_survey` is the Python API.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from reefcensus.errors import InputError

if TYPE_CHECKING:
    from reefcensus.survey.survey import Survey

#: a lever arm (camera centre in the body frame) over this is a warning, over the second an error
LEVER_ARM_WARN_M, LEVER_ARM_ERROR_M = 3.0, 20.0
#: images farther than this from every mapped extent count as outside it
EXTENT_MARGIN_M = 5.0
#: the vehicle this far below the seafloor under it (median) is an error
BELOW_SEAFLOOR_M = 1.0
#: depth minus altitude this far (median) from the seafloor height is a warning
SEAFLOOR_MISMATCH_M = 3.0

_ISO = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(?::\d{2}(?:[.,]\d+)?)?(Z|[+-]\d{2}:?\d{2})?")


@dataclass(frozen=True)
class Finding:
    """One result of a check: ``level`` (``warning`` or ``error``), the check's name, the
    message with its numbers, and the survey field or file it is about."""

    level: Literal["warning", "error"]
    check: str
    message: str
    field: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def check_survey(survey: Survey, *, output_dir: str | Path | None = None) -> list[Finding]:
    """Every check of this module on ``survey`` (and, given ``output_dir``, that a run's
    outputs will not be mixed with the survey's inputs)."""
    cfg = survey.config  # the survey.toml as load_survey read it (not parsed again)
    if cfg is None and survey.config_path is not None:
        from reefcensus.survey.config import load_config

        cfg = load_config(survey.config_path)
    found: list[Finding] = []
    found += check_lever_arms(survey)
    found += check_extent(survey)
    found += check_seafloor(survey)
    found += check_image_files(survey)
    if cfg is not None:
        found += check_above_water(survey, depth_based=_depth_based(cfg, survey.config_path))
        found += check_attitude_units(survey, declared=_declared_angles(cfg))
        found += check_iso_times(survey, cfg)
        found += check_image_sizes(survey, cfg)
    if output_dir is not None:
        found += check_output_dir(survey, Path(output_dir))
    return found


def raise_first_error(findings: list[Finding], source: str | Path | None) -> None:
    """An :class:`InputError` for the first error of ``findings`` (naming how many more)."""
    errors = [f for f in findings if f.level == "error"]
    if errors:
        more = f" (and {len(errors) - 1} more: `reefcensus info` lists them)" if errors[1:] else ""
        raise InputError(source, errors[0].message + more, field=errors[0].field)


# --------------------------------------------------------------------------- the checks
def check_lever_arms(survey: Survey) -> list[Finding]:
    """A camera centre metres from the vehicle's reference point is a lever arm given in mm
    or cm (``[0, 0, 150]`` for 150 mm is 150 m)."""
    out = []
    for i, cam in enumerate(survey.cameras.values()):
        arm = float(np.linalg.norm(cam.t_body_from_camera))
        if arm > LEVER_ARM_WARN_M:
            level: Literal["warning", "error"] = "error" if arm > LEVER_ARM_ERROR_M else "warning"
            out.append(
                Finding(
                    level,
                    "lever_arm",
                    f"camera {cam.camera_id!r} sits {arm:.3g} m from the vehicle's reference "
                    "point (translation in metres expected; a value in mm or cm?)",
                    f"cameras.{i}.translation",
                )
            )
    return out


def _extents(survey: Survey) -> dict[str, tuple[float, float, float, float]]:
    """(xmin, ymin, xmax, ymax) of the mosaic, DEM and mesh in W."""
    from reefcensus.formats.geotiff import open_raster

    out = {}
    for name, path in (("mosaic", survey.mosaic_path), ("DEM", survey.dem_path)):
        if path is not None:
            with open_raster(path) as ds:
                b = ds.bounds
                out[name] = (float(b.left), float(b.bottom), float(b.right), float(b.top))
    if survey.mesh_path is not None:
        lo, hi = np.asarray(survey.mesh.bounds, dtype=float)
        out["mesh"] = (lo[0], lo[1], hi[0], hi[1])
    return out


def check_extent(survey: Survey) -> list[Finding]:
    """Image positions inside the mosaic, DEM or mesh: images far from every mapped extent
    mean a wrong origin (its latitude's sign), CRS or easting/northing swap."""
    img = survey.images
    extents = _extents(survey)
    if img.empty or not extents:
        return []
    xy = img[["x", "y"]].to_numpy(float)
    dist = np.full(len(xy), np.inf)
    for x0, y0, x1, y1 in extents.values():
        dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0)
        dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0)
        dist = np.minimum(dist, np.hypot(dx, dy))
    outside = dist > EXTENT_MARGIN_M
    if not outside.any():
        return []
    names = " / ".join(extents)
    if outside.all():
        return [
            Finding(
                "error",
                "extent",
                f"none of the {len(img)} images lies within {EXTENT_MARGIN_M:g} m of the "
                f"{names} extent; the nearest is {_km(dist.min())} away, the median "
                f"{_km(float(np.median(dist)))} (a wrong origin latitude/longitude sign, CRS, "
                "or easting/northing swapped?)",
                "survey.origin_latitude",
            )
        ]
    return [
        Finding(
            "warning",
            "extent",
            f"{int(outside.sum())} of {len(img)} images lie more than {EXTENT_MARGIN_M:g} m "
            f"outside the {names} extent (up to {_km(dist.max())}); their detections will "
            "not be localised",
        )
    ]


def _km(metres: float) -> str:
    return f"{metres / 1000:,.0f} km" if metres >= 10_000 else f"{metres:,.1f} m"


def _seafloor_under(survey: Survey, xy: np.ndarray) -> np.ndarray:
    """Seafloor height (W z) under each position: the DEM where there is one, else the
    mesh's first hit straight down; NaN where neither has data."""
    if survey.dem_path is not None:
        from reefcensus.formats.geotiff import open_raster

        with open_raster(survey.dem_path) as ds:
            z = np.array([v[0] for v in ds.sample([tuple(p) for p in xy], indexes=1)], float)
            if ds.nodata is not None:
                z[z == ds.nodata] = np.nan
            b = ds.bounds
            inside = (
                (xy[:, 0] >= b.left)
                & (xy[:, 0] <= b.right)
                & (xy[:, 1] >= b.bottom)
                & (xy[:, 1] <= b.top)
            )
            z[~inside] = np.nan
            return z
    if survey.mesh_path is not None:
        from reefcensus.localise.raycast import make_raycaster

        top = float(np.asarray(survey.mesh.bounds)[1, 2]) + 1.0
        origins = np.column_stack([xy, np.full(len(xy), top)])
        directions = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
        hits = make_raycaster(survey.mesh).first_hit(origins, directions)
        return np.where(hits.hit, hits.point[:, 2], np.nan)
    return np.full(len(xy), np.nan)


def check_seafloor(survey: Survey) -> list[Finding]:
    """The vehicle above the seafloor under it, and its depth minus altitude on that seafloor:
    a flipped depth sign or a DEM stored as positive depth puts the vehicle under the reef."""
    img = survey.images
    if img.empty or (survey.dem_path is None and survey.mesh_path is None):
        return []
    sample = img.iloc[np.linspace(0, len(img) - 1, min(len(img), 500)).astype(int)]
    floor = _seafloor_under(survey, sample[["x", "y"]].to_numpy(float))
    ok = np.isfinite(floor)
    if not ok.any():
        return []
    z = sample["z"].to_numpy(float)[ok]
    floor = floor[ok]
    clearance = float(np.median(z - floor))
    source = "DEM" if survey.dem_path is not None else "mesh"
    if clearance < -BELOW_SEAFLOOR_M:
        return [
            Finding(
                "error",
                "seafloor",
                f"the vehicle is a median {-clearance:.2f} m below the seafloor under it "
                f"(vehicle z {np.median(z):.2f} m, {source} {np.median(floor):.2f} m): is the "
                "depth's sign flipped, or the DEM stored as positive depth instead of height?",
                "navigation",
            )
        ]
    alt = sample["altitude"].to_numpy(float)[ok]
    has_alt = np.isfinite(alt)
    if has_alt.sum() >= max(3, len(alt) // 2):
        gap = float(np.median(z[has_alt] - alt[has_alt] - floor[has_alt]))
        if abs(gap) > SEAFLOOR_MISMATCH_M:
            return [
                Finding(
                    "warning",
                    "seafloor",
                    f"the vehicle's depth minus its altitude puts the seafloor a median "
                    f"{gap:+.2f} m from the {source} under it (clearance {clearance:.2f} m, "
                    f"altitude {np.median(alt[has_alt]):.2f} m): a depth sign, a vertical "
                    "datum or a DEM unit that differs?",
                    "navigation",
                )
            ]
    return []


def _depth_based(cfg: Any, toml: Path | None) -> bool:
    """Whether the navigation gives depth (z = -depth), so that z > 0 is above the water."""
    nav = cfg.navigation
    if nav is None or toml is None:
        return False
    if nav.format in ("oplab", "acfr"):
        return True
    if nav.format == "csv" or nav.columns:
        if "depth" in nav.columns:
            return True
        path = nav.path if nav.path.is_absolute() else toml.parent / nav.path
        try:
            with open(path, encoding="utf-8", errors="replace") as f:
                header = f.readline()
        except OSError:
            return False
        return "depth" in [c.strip().lower() for c in header.split(",")]
    return False


def check_above_water(survey: Survey, *, depth_based: bool) -> list[Finding]:
    """A depth-based navigation whose vehicle is above the water surface (z > 0): the depth's
    sign is flipped (an AUV reports depth as positive down)."""
    img = survey.images
    if not depth_based or img.empty:
        return []
    z = float(np.median(img["z"].to_numpy(float)))
    if z <= 0.5:
        return []
    return [
        Finding(
            "error",
            "seafloor",
            f"the vehicle is a median {z:.2f} m above the water surface (depth {-z:.2f} m): "
            "is the depth's sign flipped? (depth is positive down)",
            "navigation",
        )
    ]


def _declared_angles(cfg: Any) -> str | None:
    nav = cfg.navigation
    if nav is None:
        return None
    if nav.format == "csv" or nav.columns:
        return str(nav.angles)
    return "degrees" if nav.format == "oplab" else None  # oplab's columns say [deg]


def check_attitude_units(survey: Survey, *, declared: str | None) -> list[Finding]:
    """Angles whose spread does not fit the declared unit: radians read as degrees leave
    every attitude within ~6 degrees; degrees read as radians give pitches of radians."""
    img = survey.images
    if declared is None or len(img) < 10:
        return []
    roll = np.abs(img["roll"].to_numpy(float))
    pitch = np.abs(img["pitch"].to_numpy(float))
    heading = img["heading"].to_numpy(float)
    span = float(np.ptp(np.unwrap(heading)))
    if declared == "degrees" and max(roll.max(), pitch.max()) < np.radians(0.2) and span < 0.11:
        return [
            Finding(
                "warning",
                "angles",
                f"angles declared in degrees span at most {np.degrees(span):.2f} degrees of "
                f"heading and {np.degrees(max(roll.max(), pitch.max())):.3f} of roll/pitch: "
                "radians read as degrees? (write the file's angles in degrees, or declare "
                '[navigation] angles = "radians" for a CSV)',
                "navigation.angles",
            )
        ]
    if declared == "radians" and float(np.median(np.maximum(roll, pitch))) > 0.5:
        return [
            Finding(
                "error",
                "angles",
                f"angles declared in radians give a median roll/pitch of "
                f"{np.degrees(np.median(np.maximum(roll, pitch))):.0f} degrees: degrees read "
                'as radians? (set [navigation] angles = "degrees")',
                "navigation.angles",
            )
        ]
    return []


def check_iso_times(survey: Survey, cfg: Any) -> list[Finding]:
    """ISO 8601 times without an offset are read as UTC: say so (a local time would shift
    every pose by hours)."""
    nav = cfg.navigation
    if nav is None or survey.config_path is None:
        return []
    path = nav.path if nav.path.is_absolute() else survey.config_path.parent / nav.path
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            head = [f.readline() for _ in range(20)]
    except OSError:
        return []
    stamps = [m for line in head[1:] for m in _ISO.finditer(line)]
    naive = [m.group(0) for m in stamps if m.group(1) is None]
    if not naive:
        return []
    return [
        Finding(
            "warning",
            "iso_times",
            f"{path.name}: ISO 8601 times without an offset (e.g. {naive[0]!r}) are read as "
            "UTC; add 'Z' or the offset (e.g. '+10:00') if they are local times",
            "navigation.path",
        )
    ]


def check_image_files(survey: Survey) -> list[Finding]:
    """Image files the survey lists that are not there (only a detector run on the raw
    images needs them; localising a detections file does not)."""
    img = survey.images
    if img.empty or "path" not in img:
        return []
    found = survey.image_files_found()
    if found == len(img):
        return []
    base = survey.image_root
    missing = next(p for p in img["path"].astype(str) if not (base / p).exists())
    return [
        Finding(
            "warning",
            "image_files",
            f"{len(img) - found} of {len(img)} listed image files are not under {base} "
            f"(first: {missing!r}); the detector cannot run on them",
            "images.directory",
        )
    ]


def check_image_sizes(survey: Survey, cfg: Any) -> list[Finding]:
    """A ``[[cameras]] image_size`` that differs from the calibration's own, and images
    whose size differs from their camera's calibration."""
    from reefcensus.formats.calibration import read_calibration

    out: list[Finding] = []
    assert survey.config_path is not None
    base = survey.config_path.parent
    for i, sec in enumerate(cfg.cameras):
        cam = survey.cameras.get(sec.id)
        if cam is None:
            continue
        if sec.image_size is not None:
            path = sec.calibration if sec.calibration.is_absolute() else base / sec.calibration
            try:
                own = read_calibration(path, sec.format, crs=survey.crs, require_size=False)
            except (InputError, OSError):
                own = None
            sizes = {
                (c.width, c.height)
                for c in (own.meta.get("cameras", []) if own is not None else [])
                if c.width and c.height
            }
            given = (int(sec.image_size[0]), int(sec.image_size[1]))
            if sizes and given not in sizes:
                file_size = sorted(sizes)[0]
                swapped = " (width and height swapped?)" if given[::-1] in sizes else ""
                out.append(
                    Finding(
                        "error",
                        "image_size",
                        f"image_size {list(given)} differs from the calibration's "
                        f"{list(file_size)} in {path.name}{swapped}",
                        f"cameras.{i}.image_size",
                    )
                )
        size = _first_image_size(survey, sec.id)
        if size is not None and size != (cam.width, cam.height):
            swapped = (
                " (width and height swapped?)" if size[::-1] == (cam.width, cam.height) else ""
            )
            out.append(
                Finding(
                    "error",
                    "image_size",
                    f"camera {sec.id!r}'s images are {size[0]} x {size[1]} px but its "
                    f"calibration is for {cam.width} x {cam.height}{swapped}",
                    f"cameras.{i}.image_size",
                )
            )
    return out


def _first_image_size(survey: Survey, camera_id: str) -> tuple[int, int] | None:
    img = survey.images
    rows = img[img["camera_id"] == camera_id]["path"].astype(str)
    base = survey.image_root
    for rel in rows.head(20):
        p = base / rel
        if p.is_file():
            try:
                from PIL import Image

                with Image.open(p) as im:
                    return int(im.width), int(im.height)
            except (OSError, ImportError, ValueError):
                return None
    return None


def check_output_dir(survey: Survey, out: Path) -> list[Finding]:
    """A run's outputs never go into the survey's own folder or an input's folder (25 output
    files would mix with the inputs, and a rerun could overwrite them)."""
    out = out.resolve()
    inputs: dict[str, Path] = {}
    if survey.config_path is not None:
        inputs["the survey's folder"] = survey.config_path.resolve().parent
    for name, p in (
        ("the mesh's folder", survey.mesh_path),
        ("the mosaic's folder", survey.mosaic_path),
        ("the DEM's folder", survey.dem_path),
    ):
        if p is not None:
            inputs[name] = Path(p).resolve().parent
    for name, folder in inputs.items():
        if out == folder:
            return [_out_error(out, f"is {name}")]
    if survey.image_directory is not None:
        images = Path(survey.image_directory).resolve()
        if images not in inputs.values() and (out == images or images in out.parents):
            return [_out_error(out, "is inside the image directory")]
    return []


def _out_error(out: Path, why: str) -> Finding:
    return Finding(
        "error",
        "output_dir",
        f"the output folder {out} {why}: the run's files would mix with the survey's inputs",
        None,
    )
