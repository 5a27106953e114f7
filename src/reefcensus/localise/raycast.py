"""Ray casting onto the reef mesh: one interface, two backends.

``RayCaster.first_hit(origins, directions)`` returns, for every ray, the first triangle it
hits (or ``-1``): ``t`` (distance along the unit direction, m), ``triangle_id``, the
barycentric coordinates of the hit and the hit point.  Misses are reported, never dropped.

- ``embree``: Intel Embree through ``embreex``.  Embree works in float32, so the mesh is
  shifted to a local origin (its minimum corner) in float64 first: survey coordinates in UTM
  (~1e6 m) would otherwise lose ~0.5 m.  Hit points are recomputed in float64 from the
  barycentric coordinates, so they lie exactly on the triangle.
- ``numpy``: Möller–Trumbore over all triangles in chunks; exact, dependency-free, and only
  practical for small meshes (it is the fallback when embreex is missing).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class Hits:
    """First hits of n rays (NaN / -1 where a ray misses).

    Attributes
    ----------
    t : (n,) float, metres along the unit direction
    triangle_id : (n,) int, -1 for a miss
    barycentric : (n, 3) float, weights of the triangle's three vertices
    point : (n, 3) float, in W
    """

    t: NDArray[np.float64]
    triangle_id: NDArray[np.int64]
    barycentric: NDArray[np.float64]
    point: NDArray[np.float64]

    @property
    def hit(self) -> NDArray[np.bool_]:
        return self.triangle_id >= 0


class RayCaster(ABC):
    """First-hit ray casting against one mesh (build once, query many times)."""

    name: str = "base"

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        self.vertices = np.asarray(mesh.vertices, dtype=float)
        self.faces = np.asarray(mesh.faces, dtype=np.int64)

    @abstractmethod
    def _first_triangle(self, origins: NDArray, directions: NDArray) -> NDArray[np.int64]:
        """Index of the first triangle hit by each (unit) ray, -1 for none."""

    def first_hit(self, origins: ArrayLike, directions: ArrayLike) -> Hits:
        """First hits of rays ``origins + t * directions`` (t > 0); shapes (n, 3)."""
        o = np.atleast_2d(np.asarray(origins, dtype=float))
        d = np.atleast_2d(np.asarray(directions, dtype=float))
        if o.shape != d.shape or o.shape[1:] != (3,):
            raise ValueError(
                f"origins and directions must both be (n, 3), got {o.shape}, {d.shape}"
            )
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        d = d / np.where(norm > 0, norm, np.nan)
        n = len(o)
        tri = np.full(n, -1, dtype=np.int64)
        ok = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1)
        if ok.any():
            tri[ok] = self._first_triangle(o[ok], d[ok])
        t = np.full(n, np.nan)
        bary = np.full((n, 3), np.nan)
        point = np.full((n, 3), np.nan)
        h = tri >= 0
        if h.any():
            # exact intersection in float64 with the chosen triangle (Möller–Trumbore)
            th, b = _intersect(o[h], d[h], self.vertices[self.faces[tri[h]]])
            t[h], bary[h] = th, b
            point[h] = o[h] + th[:, None] * d[h]
        return Hits(t, tri, bary, point)


def _intersect(o: NDArray, d: NDArray, tri: NDArray) -> tuple[NDArray, NDArray]:
    """Ray-triangle distances and barycentric weights, row by row (no culling)."""
    v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - v0
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = np.einsum("ij,ij->i", d, q) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
    return t, np.column_stack([1 - u - v, u, v])


class NumpyRayCaster(RayCaster):
    """Brute-force Möller–Trumbore; exact, slow on large meshes (O(rays x triangles))."""

    name = "numpy"

    def __init__(self, mesh: trimesh.Trimesh, *, chunk_elements: int = 4_000_000) -> None:
        super().__init__(mesh)
        self.chunk_elements = chunk_elements

    def _first_triangle(self, origins: NDArray, directions: NDArray) -> NDArray[np.int64]:
        tri = self.vertices[self.faces]
        v0 = tri[:, 0]
        e1, e2 = tri[:, 1] - v0, tri[:, 2] - v0
        out = np.full(len(origins), -1, dtype=np.int64)
        step = max(1, self.chunk_elements // max(1, len(tri)))
        eps = 1e-12
        for a in range(0, len(origins), step):
            o, d = origins[a : a + step, None, :], directions[a : a + step, None, :]
            p = np.cross(d, e2[None])
            det = np.einsum("rtk,tk->rt", p, e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                s = o - v0[None]
                u = np.einsum("rtk,rtk->rt", s, p) * inv
                q = np.cross(s, e1[None])
                v = np.einsum("rtk,rtk->rt", np.broadcast_to(d, q.shape), q) * inv
                t = np.einsum("rtk,tk->rt", q, e2) * inv
                valid = (np.abs(det) > eps) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
            t = np.where(valid, t, np.inf)
            best = np.argmin(t, axis=1)
            found = np.isfinite(t[np.arange(len(best)), best])
            out[a : a + step] = np.where(found, best, -1)
        return out


class EmbreeRayCaster(RayCaster):
    """Intel Embree (embreex), on the mesh shifted to a local origin for float32 precision."""

    name = "embree"

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        super().__init__(mesh)
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.offset = self.vertices.min(axis=0)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(
            self._scene,
            (self.vertices - self.offset).astype(np.float32),
            self.faces.astype(np.int32),
        )

    def _first_triangle(self, origins: NDArray, directions: NDArray) -> NDArray[np.int64]:
        o = np.ascontiguousarray(origins - self.offset, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        return np.asarray(self._scene.run(o, d), dtype=np.int64)


def embree_available() -> bool:
    try:
        import embreex  # noqa: F401
    except ImportError:
        return False
    return True


#: backend name -> class
RAYCASTERS: dict[str, type[RayCaster]] = {"embree": EmbreeRayCaster, "numpy": NumpyRayCaster}


def make_raycaster(mesh: trimesh.Trimesh, backend: str = "auto") -> RayCaster:
    """A ray caster for ``mesh``: ``auto`` picks Embree when embreex imports, else numpy."""
    if backend == "auto":
        backend = "embree" if embree_available() else "numpy"
    try:
        cls = RAYCASTERS[backend]
    except KeyError:
        raise ValueError(
            f"unknown ray-casting backend {backend!r}; choose one of {['auto', *RAYCASTERS]}"
        ) from None
    return cls(mesh)
