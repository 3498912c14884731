"""One static embree BVH over triangles fixed in their own frame, and exact first hits of rays.

:class:`TriangleBvh` is the building block of ``raycast.MeshScene``: a rigid part (a robot link)
keeps one BVH in its own frame for its whole life, and a cast moves the rays into that frame
instead of moving the triangles into the base frame. A rigid transform keeps lengths, so the ray
parameter t of a hit is the same in both frames and hits of several parts can be compared
directly.

Embree (embreex) finds the first triangle each ray hits, in float32; the hit is then recomputed
in float64 as the ray / triangle-plane intersection, so t is exact to float64 for the triangle
mesh. Vertices are stored relative to their bounding-box centre, which keeps float32 rounding
small.
"""

from __future__ import annotations

import itertools
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

_WORKERS = max(1, min(8, os.cpu_count() or 1))
_SPLIT_RAYS = 20000  # below this, one embree call beats the thread hand-off
_POOL: ThreadPoolExecutor | None = None


def _pool() -> ThreadPoolExecutor:
    """One shared pool for the embree queries (created on first use)."""
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="raycast")
    return _POOL


class TriangleBvh:
    """Triangles in one frame with their embree BVH and float64 copies for exact hits.

    Args:
        vertices: (V, 3) float64 vertex positions in the BVH's frame, metres.
        faces: (F, 3) int vertex indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"need (V, 3) vertices and (F, 3) faces, F > 0; got {v.shape} and {f.shape}")
        self.lo = v.min(axis=0)
        """(3,) lower corner of the vertices' bounding box, BVH frame."""
        self.hi = v.max(axis=0)
        """(3,) upper corner of the vertices' bounding box, BVH frame."""
        self.tri = v[f]
        """(F, 3, 3) float64 triangles, BVH frame."""
        n = np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.normals = np.where(norm > 0, n / norm, 0.0)
        """(F, 3) float64 unit face normals (right-hand winding), BVH frame; 0 for degenerate faces."""
        self._shift = 0.5 * (self.lo + self.hi)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, (v - self._shift).astype(np.float32), f.astype(np.int32))

    def __len__(self) -> int:
        return len(self.tri)

    def _first_faces(self, origin32: np.ndarray, unit32: np.ndarray, dist32: np.ndarray) -> np.ndarray:
        """Index of the first triangle each ray hits within ``dist32`` (-1: none). Rays are split
        over threads: embreex releases the GIL, so 2 cores halve the time."""
        n = len(unit32)
        if n < _SPLIT_RAYS or _WORKERS == 1:
            return self._scene.run(origin32, unit32, dists=dist32)
        bounds = np.linspace(0, n, _WORKERS + 1).astype(int)
        chunks = [slice(a, b) for a, b in itertools.pairwise(bounds)]
        run = self._scene.run
        return np.concatenate(list(_pool().map(lambda c: run(origin32[c], unit32[c], dists=dist32[c]), chunks)))

    def first_hits(
        self,
        origin: np.ndarray,
        dirs: np.ndarray,
        *,
        max_t: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hits of rays ``origin + t dirs``, t > 0, in the BVH's frame.

        Args:
            origin: (3,) float64 common ray origin.
            dirs: (N, 3) float64 ray directions (any non-zero length; t is in units of it).
            max_t: (N,) float64 optional bound: a ray ignores surfaces beyond it (inf: none). The
                bound is widened by a float32 margin, so a hit near it may still be returned;
                compare the returned t to decide.

        Returns:
            rows: (K,) indices of the rays that hit; face: (K,) int64 triangle index; t: (K,)
            float64 ray parameter of the hit (exact ray / triangle-plane intersection).
        """
        if len(dirs) == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e, np.zeros(0)
        length = np.linalg.norm(dirs, axis=1)
        unit32 = (dirs / length[:, None]).astype(np.float32)
        origin32 = np.empty_like(unit32)
        origin32[:] = (origin - self._shift).astype(np.float32)
        if max_t is None:
            dist32 = np.full(len(dirs), np.inf, dtype=np.float32)
        else:
            # embree measures along the unit ray; the margin covers its float32 rounding
            dist32 = (max_t * length * (1.0 + 1e-5) + 1e-6).astype(np.float32)
        first = self._first_faces(origin32, unit32, dist32)
        rows = np.flatnonzero(first >= 0)
        face = first[rows].astype(np.int64)
        nrm = self.normals[face]
        d = dirs[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.einsum("ij,ij->i", nrm, self.tri[face, 0] - origin) / np.einsum("ij,ij->i", nrm, d)
        ok = np.isfinite(t) & (t > 0)
        return rows[ok], face[ok], t[ok]
