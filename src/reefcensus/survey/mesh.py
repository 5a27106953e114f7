"""Reef meshes (PLY/OBJ/...): read with trimesh, validated, summarised; written as
double-precision PLY so that world (UTM) coordinates keep millimetre precision."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
import trimesh

from reefcensus.errors import InputError

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


def read_mesh(path: str | PathLike[str]) -> trimesh.Trimesh:
    """Load a triangle mesh without re-ordering or merging vertices.

    Raises :class:`InputError` for a missing file, a file that holds no triangles, faces
    that index missing vertices, or non-finite vertex coordinates.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found", expected="a mesh file (PLY or OBJ)")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(
            path,
            f"unsupported mesh extension {path.suffix!r}",
            expected=f"one of {list(MESH_SUFFIXES)}",
        )
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise InputError(path, f"cannot read mesh: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, "no triangles in the file", expected="a triangle mesh")
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int(np.flatnonzero(~np.isfinite(mesh.vertices).all(axis=1))[0])
        raise InputError(path, f"vertex {bad} has non-finite coordinates", field="vertex")
    if mesh.faces.max() >= len(mesh.vertices) or mesh.faces.min() < 0:
        raise InputError(path, "faces index vertices that do not exist", field="face")
    return mesh


def coordinate_precision_m(path: str | PathLike[str], mesh: trimesh.Trimesh) -> float:
    """Worst spacing of representable vertex coordinates (m): float32 PLYs at UTM magnitudes
    lose precision (about 0.5 m at 8e6 m)."""
    dtype: type[np.floating] = np.float64
    path = Path(path)
    if path.suffix.lower() == ".ply":
        with open(path, "rb") as fh:
            header = fh.read(2048).split(b"end_header")[0].decode("latin-1")
        if "property float x" in header or "property float32 x" in header:
            dtype = np.float32
    magnitude = float(np.abs(mesh.vertices).max())
    return float(np.spacing(dtype(magnitude)))


def mesh_summary(path: str | PathLike[str], mesh: trimesh.Trimesh | None = None) -> dict:
    mesh = mesh if mesh is not None else read_mesh(path)
    lo, hi = mesh.bounds
    return {
        "triangles": len(mesh.faces),
        "vertices": len(mesh.vertices),
        "surface_area_m2": float(mesh.area),
        "bounds": {"min": lo.tolist(), "max": hi.tolist()},
        "watertight": bool(mesh.is_watertight),
        "coordinate_precision_m": coordinate_precision_m(path, mesh),
    }


def write_mesh_ply(path: str | PathLike[str], vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY with float64 vertices and int32 faces."""
    vertices = np.ascontiguousarray(vertices, dtype="<f8")
    faces = np.asarray(faces, dtype="<i4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment reefcensus\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\n"
        f"property double z\nelement face {len(faces)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    face_rec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["v"] = faces
    with open(path, "wb") as fh:
        fh.write(header)
        fh.write(vertices.tobytes())
        fh.write(face_rec.tobytes())


def grid_faces(ny: int, nx: int) -> np.ndarray:
    """Triangles (two per quad) of a ``ny`` x ``nx`` grid of vertices numbered row by row,
    shape ``(2 (ny - 1) (nx - 1), 3)``."""
    idx = np.arange(ny * nx).reshape(ny, nx)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
