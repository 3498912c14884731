"""One static embree BVH over triangles fixed in their own frame, and exact first hits of rays.

:class:`TriangleBvh` is the building block of ``raycast.MeshScene``: a rigid part (a robot link)
keeps one BVH in its own frame for its whole life, and a cast moves the rays into that frame
instead of moving the triangles into the base frame. The ray parameter t of a hit is the same in
both frames (an affine map takes ``o + t d`` to ``o' + t d'``), so hits of several parts can be
compared directly.

Embree (embreex) finds the first triangle each ray hits, in float32; the hit is then recomputed
in float64 as the ray / triangle-plane intersection, so t is exact to float64 for the triangle
mesh. Vertices are stored relative to their bounding-box centre, which keeps float32 rounding
small.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh


def _threads() -> int:
    """Threads for the embree queries: the cores (at most 8), or fewer where ``OMP_NUM_THREADS`` says so (each
    process of a local worker pool gets 1: its siblings hold the other cores, and handing rays to a second
    thread then only costs). A ray's hit does not depend on how the rays are split."""
    n = max(1, min(8, os.cpu_count() or 1))
    try:
        omp = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        omp = 0
    return min(n, omp) if omp > 0 else n


_WORKERS = _threads()
_SPLIT_RAYS = 4096  # below this, one embree call beats the thread hand-off
_POOL: ThreadPoolExecutor | None = None
_SHARED: dict[bytes, TriangleBvh] = {}  # TriangleBvh.shared: digest of the triangles -> BVH
_SHARED_LOCK = threading.Lock()
_SHARED_SIZE = 128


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
        self.plane_offset = np.einsum("ij,ij->i", self.normals, self.tri[:, 0])
        """(F,) float64 n . v0 of each face's plane n . p = offset."""
        self._shift = 0.5 * (self.lo + self.hi)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, (v - self._shift).astype(np.float32), f.astype(np.int32))

    @classmethod
    def shared(cls, vertices: np.ndarray, faces: np.ndarray) -> TriangleBvh:
        """A BVH of these triangles, built once per process for equal vertices and faces (a BVH never
        changes, so scenes holding the same rigid part, e.g. one robot link in every trial, share it)."""
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        f = np.ascontiguousarray(faces, dtype=np.int64)
        h = hashlib.blake2b(digest_size=16)
        for a in (v, f):
            h.update(repr(a.shape).encode())
            h.update(a.tobytes())
        key = h.digest()
        with _SHARED_LOCK:
            bvh = _SHARED.pop(key, None)
        if bvh is None:
            bvh = cls(v, f)
        with _SHARED_LOCK:
            _SHARED[key] = bvh  # most recent last
            while len(_SHARED) > _SHARED_SIZE:
                _SHARED.pop(next(iter(_SHARED)))
        return bvh

    def __len__(self) -> int:
        return len(self.tri)

    def first_faces(self, origin: np.ndarray, unit32: np.ndarray, max_dist32: np.ndarray | None = None) -> np.ndarray:
        """Index of the first triangle each ray ``origin + s unit32``, s > 0, hits (embree, float32).

        Args:
            origin: (3,) float64 common ray origin, BVH frame.
            unit32: (N, 3) float32 unit ray directions, BVH frame.
            max_dist32: (N,) float32 optional bound on s: surfaces beyond it are ignored.

        Returns:
            (N,) int32 triangle index, -1 where the ray hits nothing. Rays are split over threads
            (embreex releases the GIL, so 2 cores halve the time).
        """
        n = len(unit32)
        if n == 0:
            return np.zeros(0, dtype=np.int32)
        origin32 = np.broadcast_to((origin - self._shift).astype(np.float32), (n, 3))
        if max_dist32 is None:
            max_dist32 = np.full(n, np.inf, dtype=np.float32)
        run = self._scene.run
        if n < _SPLIT_RAYS or _WORKERS == 1:
            return run(origin32, unit32, dists=max_dist32)
        bounds = np.linspace(0, n, _WORKERS + 1).astype(int)
        chunks = [slice(a, b) for a, b in itertools.pairwise(bounds)]
        return np.concatenate(list(_pool().map(lambda c: run(origin32[c], unit32[c], dists=max_dist32[c]), chunks)))

    def plane_hits(self, face: np.ndarray, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact float64 hits of the rays ``origin + t dirs`` (K,) on the planes of ``face`` (K,).

        Returns:
            t: (K,) ray parameter (NaN or inf where a ray runs parallel to the plane; <= 0: behind).
            normal: (K, 3) unit face normals turned towards the ray origin (n . dir <= 0), BVH frame.
        """
        nrm = self.normals[face]
        along = np.einsum("ij,ij->i", nrm, dirs)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.plane_offset[face] - nrm @ origin) / along
        return t, nrm * np.where(along > 0, -1.0, 1.0)[:, None]
