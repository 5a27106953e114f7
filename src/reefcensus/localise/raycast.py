"""Ray casting onto the reef mesh: one interface, two backends.

``RayCaster.first_hit(origins, directions)`` returns, for every ray, the first triangle it
hits (or ``-1``): ``t`` (distance along the unit direction, m), ``triangle_id``, the
barycentric coordinates of the hit and the hit point.  Misses are reported, never dropped.

- ``embree``: Intel Embree through ``embreex``, the rays split over the cores (Embree
  releases the GIL).  Embree works in float32, so the mesh is
  shifted to a local origin (its minimum corner) in float64 first: survey coordinates in UTM
  (~1e6 m) would otherwise lose ~0.5 m.  Embree's float32 distance is refined in float64
  against the hit triangle's plane, so hit points ``o + t d`` lie on the triangle to float64
  precision; barycentric weights are Embree's (float32, ~1e-7).
- ``numpy``: Möller–Trumbore over all triangles in chunks; exact, dependency-free, and only
  practical for small meshes (it is the fallback when embreex is missing).
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from itertools import pairwise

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
    def _cast(
        self, origins: NDArray, directions: NDArray
    ) -> tuple[NDArray[np.int64], NDArray, NDArray]:
        """For unit rays: ``(triangle_id (-1 for none), t, barycentric (n, 3))``."""

    def first_hit(self, origins: ArrayLike, directions: ArrayLike) -> Hits:
        """First hits of rays ``origins + t * directions`` (t > 0); shapes (n, 3)."""
        d = np.asarray(directions, dtype=float)
        o = np.atleast_2d(np.asarray(origins, dtype=float))
        d = np.atleast_2d(d)
        if o.shape != d.shape or o.shape[1:] != (3,):
            raise ValueError(
                f"origins and directions must both be (n, 3), got {o.shape}, {d.shape}"
            )
        norm = np.sqrt(np.einsum("ij,ij->i", d, d))
        d = d / norm[:, None]
        n = len(o)
        ok = np.isfinite(norm) & (norm > 0) & np.isfinite(o).all(axis=1)
        if ok.all():
            tri, t, bary = self._cast(o, d)
        else:
            tri = np.full(n, -1, dtype=np.int64)
            t = np.full(n, np.nan)
            bary = np.full((n, 3), np.nan)
            if ok.any():
                tri[ok], t[ok], bary[ok] = self._cast(o[ok], d[ok])
        miss = tri < 0
        t = np.where(miss, np.nan, t)
        bary[miss] = np.nan
        point = o + t[:, None] * d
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

    def _cast(
        self, origins: NDArray, directions: NDArray
    ) -> tuple[NDArray[np.int64], NDArray, NDArray]:
        tri_id = self._first_triangle(origins, directions)
        t = np.full(len(origins), np.nan)
        bary = np.full((len(origins), 3), np.nan)
        h = tri_id >= 0
        if h.any():
            t[h], bary[h] = _intersect(
                origins[h], directions[h], self.vertices[self.faces[tri_id[h]]]
            )
        return tri_id, t, bary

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
        # float64 triangle planes, to refine Embree's float32 distances: n . x = plane_d
        tri = self.vertices[self.faces]
        self._normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self._plane_d = np.einsum("ij,ij->i", self._normals, tri[:, 0] - self.offset)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(
            self._scene,
            (self.vertices - self.offset).astype(np.float32),
            self.faces.astype(np.int32),
        )

    #: rays per thread chunk; Embree releases the GIL, so chunks run on all cores
    chunk_rays: int = 250_000

    def _run(self, o: NDArray, d: NDArray) -> dict:
        n = len(o)
        workers = min(os.cpu_count() or 1, max(1, n // self.chunk_rays))
        if workers <= 1:
            return self._scene.run(o, d, output=1)
        from concurrent.futures import ThreadPoolExecutor

        bounds = np.linspace(0, n, workers + 1).astype(int)

        def part(ab: tuple[int, int]) -> dict:
            return self._scene.run(o[ab[0] : ab[1]], d[ab[0] : ab[1]], output=1)

        with ThreadPoolExecutor(workers) as pool:
            parts = list(pool.map(part, pairwise(bounds.tolist())))
        return {k: np.concatenate([p[k] for p in parts]) for k in ("u", "v", "tfar", "primID")}

    def _cast(
        self, origins: NDArray, directions: NDArray
    ) -> tuple[NDArray[np.int64], NDArray, NDArray]:
        o = np.ascontiguousarray(origins - self.offset, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        r = self._run(o, d)
        u = r["u"].astype(float)
        v = r["v"].astype(float)
        # Embree: hit = (1 - u - v) v0 + u v1 + v v2; t along the unit ray (float32, ~1e-7 m)
        bary = np.column_stack([1.0 - u - v, u, v])
        tri = r["primID"].astype(np.int64)
        t = r["tfar"].astype(float)
        h = np.flatnonzero(tri >= 0)
        if h.size:  # exact float64 distance to the hit triangle's plane
            nrm = self._normals[tri[h]]
            denom = np.einsum("ij,ij->i", nrm, directions[h])
            with np.errstate(divide="ignore", invalid="ignore"):
                exact = (
                    self._plane_d[tri[h]] - np.einsum("ij,ij->i", nrm, origins[h] - self.offset)
                ) / denom
            t[h] = np.where(np.isfinite(exact) & (np.abs(exact - t[h]) < 1e-3), exact, t[h])
        return tri, t, bary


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
