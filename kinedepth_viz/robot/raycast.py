"""Exact ray casting of posed triangle meshes: ground-truth depth, segmentation and normals.

Used for (a) the keypoint surface depth o^i (``keypoints.py``: the depth of what the pixel at γ^i
shows) and (b) the simulator's renderer (RGB + depth + segmentation). General: a :class:`MeshScene`
is any set of named meshes with poses and integer segmentation ids; :func:`add_robot` /
:func:`update_robot` put one part per robot link into it.

Embree (trimesh's ``RayMeshIntersector`` over embreex) finds the first triangle each ray hits, in
float32; the hit is then recomputed in float64 as the ray / triangle-plane intersection, so depths
are exact to float64 for the triangle mesh. The combined BVH is rebuilt only when a part was
added, removed or moved since the last cast.
"""

from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from ..core.camera import PinholeCamera

if TYPE_CHECKING:
    from .model import RobotModel

_DEFAULT_COLOR = np.array([180, 180, 180], dtype=np.uint8)
_WORKERS = max(1, min(8, os.cpu_count() or 1))
_POOL: ThreadPoolExecutor | None = None


def _pool() -> ThreadPoolExecutor:
    """One shared pool for the embree queries (created on first use)."""
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="raycast")
    return _POOL


@dataclasses.dataclass(frozen=True)
class RayHits:
    """What each pixel ray of one render sees (H', W' = image size divided by ``stride``)."""

    depth_m: np.ndarray
    """(H', W') float32 camera-frame z of the first hit, metres; inf where the ray hits nothing."""
    seg: np.ndarray
    """(H', W') int32 segmentation id of the part hit; 0 = background."""
    normal_base: np.ndarray
    """(H', W', 3) float32 unit face normal at the hit in the base frame, facing the camera; 0 where no hit."""
    point_base: np.ndarray
    """(H', W', 3) float32 hit point in the base frame, metres; NaN where no hit."""
    part_index: np.ndarray
    """(H', W') int32 index into ``part_names`` of the part hit; -1 where no hit."""
    part_names: tuple[str, ...]
    """Names of the scene's parts at the time of the render, indexed by ``part_index``."""
    color: np.ndarray
    """(H', W', 3) uint8 unshaded colour of the face hit (part colour or mesh face colour); 0 where no hit."""
    uv_px: np.ndarray
    """(H', W', 2) float64 pixel coordinates (u, v) of each ray (full-resolution pixel grid)."""


@dataclasses.dataclass
class _Part:
    vertices: np.ndarray  # (V, 3) float64, part frame
    faces: np.ndarray  # (F, 3) int64
    face_colors: np.ndarray  # (F, 3) uint8
    seg_id: int
    T_base_part: np.ndarray  # (4, 4) float64


def _face_colors(mesh: trimesh.Trimesh, color: npt.ArrayLike | None) -> np.ndarray:
    n = len(mesh.faces)
    if color is not None:
        c = np.asarray(color)
        if c.shape != (3,) or np.any(c < 0) or np.any(c > 255):
            raise ValueError(f"color must be 3 values in 0..255, got {color!r}")
        return np.tile(c.astype(np.uint8), (n, 1))
    try:  # meshes loaded from files carry materials or colours; keep them for the RGB renderer
        visual = mesh.visual
        if visual.kind == "texture":
            visual = visual.to_color()
        if visual.kind in ("face", "vertex"):
            fc = np.asarray(visual.face_colors)[:, :3]
            if fc.shape == (n, 3):
                return fc.astype(np.uint8)
    except Exception:  # any odd visual: fall back to grey, colour is cosmetic
        pass
    return np.tile(_DEFAULT_COLOR, (n, 1))


def _check_T(T: npt.ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise ValueError(f"part {name!r}: T_base_part must be a finite (4, 4) matrix, got shape {arr.shape}")
    return arr


class MeshScene:
    """Named triangle meshes with poses and segmentation ids, cast against camera rays."""

    def __init__(self) -> None:
        self._parts: dict[str, _Part] = {}
        self._dirty = True
        self._intersector: RayMeshIntersector | None = None
        self._tri: np.ndarray | None = None  # (F, 3, 3) posed triangles, base frame
        self._normals: np.ndarray | None = None  # (F, 3) unit face normals, base frame
        self._face_part: np.ndarray | None = None  # (F,) part index
        self._face_seg: np.ndarray | None = None
        self._face_color: np.ndarray | None = None
        self._names: tuple[str, ...] = ()
        self._ray_cache: tuple | None = None

    # ----------------------------------------------------------------- editing
    def add(
        self,
        name: str,
        mesh: trimesh.Trimesh,
        *,
        seg_id: int,
        T_base_part: npt.ArrayLike = np.eye(4),
        color: npt.ArrayLike | None = None,
    ) -> None:
        """Add a part. ``mesh`` is in the part frame; ``seg_id`` > 0 (0 is background).

        Args:
            color: (3,) uint8 RGB for every face; None keeps the mesh's own colours (or grey).
        """
        if name in self._parts:
            raise ValueError(f"part {name!r} already exists")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"part {name!r}: mesh must be a non-empty trimesh.Trimesh")
        if int(seg_id) <= 0:
            raise ValueError(f"part {name!r}: seg_id must be > 0 (0 is background), got {seg_id}")
        self._parts[name] = _Part(
            vertices=np.asarray(mesh.vertices, dtype=np.float64).copy(),
            faces=np.asarray(mesh.faces, dtype=np.int64).copy(),
            face_colors=_face_colors(mesh, color),
            seg_id=int(seg_id),
            T_base_part=_check_T(T_base_part, name),
        )
        self._dirty = True

    def set_pose(self, name: str, T_base_part: npt.ArrayLike) -> None:
        """Move a part (the BVH is rebuilt at the next cast only if the pose changed)."""
        part = self._get(name)
        T = _check_T(T_base_part, name)
        if not np.array_equal(T, part.T_base_part):
            part.T_base_part = T
            self._dirty = True

    def set_poses(self, poses: dict[str, npt.ArrayLike]) -> None:
        """Move several parts: name -> (4, 4) ``T_base_part``."""
        for name, T in poses.items():
            self.set_pose(name, T)

    def remove(self, name: str) -> None:
        """Remove a part."""
        self._get(name)
        del self._parts[name]
        self._dirty = True

    @property
    def names(self) -> tuple[str, ...]:
        """Part names in insertion order (``RayHits.part_index`` indexes this)."""
        return tuple(self._parts)

    def pose(self, name: str) -> np.ndarray:
        """(4, 4) current ``T_base_part`` of a part (a copy)."""
        return self._get(name).T_base_part.copy()

    def seg_id(self, name: str) -> int:
        """Segmentation id of a part."""
        return self._get(name).seg_id

    def _get(self, name: str) -> _Part:
        try:
            return self._parts[name]
        except KeyError:
            raise KeyError(f"no part {name!r} in the scene (parts: {list(self._parts)})") from None

    # ----------------------------------------------------------------- casting
    def _build(self) -> None:
        if not self._dirty:
            return
        if not self._parts:
            self._intersector = None
            self._names = ()
            self._dirty = False
            return
        verts, faces, fpart, fseg, fcol = [], [], [], [], []
        offset = 0
        for i, part in enumerate(self._parts.values()):
            T = part.T_base_part
            verts.append(part.vertices @ T[:3, :3].T + T[:3, 3])
            faces.append(part.faces + offset)
            offset += len(part.vertices)
            fpart.append(np.full(len(part.faces), i, dtype=np.int32))
            fseg.append(np.full(len(part.faces), part.seg_id, dtype=np.int32))
            fcol.append(part.face_colors)
        v = np.concatenate(verts)
        f = np.concatenate(faces)
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            n = np.where(norm > 0, n / norm, 0.0)
        mesh = trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False)
        # scale_to_box=False: the float64 re-intersection below fixes precision; no rescaling needed
        self._intersector = RayMeshIntersector(mesh, scale_to_box=False)
        self._tri, self._normals = tri, n
        self._face_part = np.concatenate(fpart)
        self._face_seg = np.concatenate(fseg)
        self._face_color = np.concatenate(fcol)
        self._names = tuple(self._parts)
        self._dirty = False

    def _embree_first(self, origin: np.ndarray, dirs_unit32: np.ndarray) -> np.ndarray:
        """Index of the first triangle each ray hits (-1: none). Rays are split over threads:
        embreex releases the GIL, so 2 cores halve the time."""
        wrap = self._intersector._scene  # trimesh's cached embree scene (vertices shifted by wrap.origin)
        o32 = np.empty_like(dirs_unit32)
        o32[:] = ((origin - wrap.origin) * wrap.scale).astype(np.float32)
        n = len(dirs_unit32)
        if n < 20000 or _WORKERS == 1:
            return wrap.scene.run(o32, dirs_unit32)
        bounds = np.linspace(0, n, _WORKERS + 1).astype(int)
        chunks = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]
        return np.concatenate(list(_pool().map(lambda c: wrap.scene.run(o32[c], dirs_unit32[c]), chunks)))

    def _rays(self, camera: PinholeCamera, uv: np.ndarray | None, stride: int):
        """(grid or None, base-frame directions with camera z = 1, their float32 unit versions).
        Full-image rays are cached for the last camera, since renders usually repeat one camera."""
        key = None
        grid = None
        if uv is None:
            key = (camera.K.tobytes(), camera.T_cam_base.tobytes(), camera.width, camera.height, stride)
            if self._ray_cache is not None and self._ray_cache[0] == key:
                return self._ray_cache[1]
            grid = camera.pixel_grid(stride)
            uv = grid.reshape(-1, 2)
        d_base = camera.rays_cam(uv) @ camera.T_base_cam[:3, :3].T
        unit32 = np.ascontiguousarray(d_base / np.linalg.norm(d_base, axis=1, keepdims=True), dtype=np.float32)
        out = (grid, d_base, unit32)
        if key is not None:
            self._ray_cache = (key, out)
        return out

    def _cast_rays(self, camera: PinholeCamera, d_base: np.ndarray, unit32: np.ndarray):
        """First hits of rays from the camera centre along ``d_base`` (N, 3) (camera z = 1).

        Returns:
            rows: (K,) indices of the rays that hit; tri: (K,) triangle index; t: (K,) camera-z depth.
        """
        self._build()
        if self._intersector is None or len(d_base) == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e, np.zeros(0)
        origin = camera.position_base
        first = self._embree_first(origin, unit32)
        rows = np.flatnonzero(first >= 0)
        tri = first[rows].astype(np.int64)
        nrm = self._normals[tri]
        denom = np.einsum("ij,ij->i", nrm, d_base[rows])
        with np.errstate(divide="ignore", invalid="ignore"):
            # float64 ray / triangle-plane intersection; the direction's camera z is 1, so t is the depth
            t = np.einsum("ij,ij->i", nrm, self._tri[tri, 0] - origin) / denom
        ok = np.isfinite(t) & (t > 0)
        return rows[ok], tri[ok], t[ok]

    def render(self, camera: PinholeCamera, *, stride: int = 1) -> RayHits:
        """Cast one ray per ``stride``-th pixel (through pixel centres) and return what each sees."""
        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        grid, d_base, unit32 = self._rays(camera, None, int(stride))
        h, w = grid.shape[:2]
        n = h * w
        rows, tri, t = self._cast_rays(camera, d_base, unit32)
        depth = np.full(n, np.inf, dtype=np.float32)
        seg = np.zeros(n, dtype=np.int32)
        part = np.full(n, -1, dtype=np.int32)
        normal = np.zeros((n, 3), dtype=np.float32)
        point = np.full((n, 3), np.nan, dtype=np.float32)
        color = np.zeros((n, 3), dtype=np.uint8)
        if len(rows):
            d_hit = d_base[rows]
            depth[rows] = t
            seg[rows] = self._face_seg[tri]
            part[rows] = self._face_part[tri]
            color[rows] = self._face_color[tri]
            nrm = self._normals[tri]
            # the ray points away from the camera, so a camera-facing normal has n . d < 0
            nrm = np.where((np.einsum("ij,ij->i", nrm, d_hit) > 0)[:, None], -nrm, nrm)
            normal[rows] = nrm
            point[rows] = camera.position_base + t[:, None] * d_hit
        return RayHits(
            depth_m=depth.reshape(h, w),
            seg=seg.reshape(h, w),
            normal_base=normal.reshape(h, w, 3),
            point_base=point.reshape(h, w, 3),
            part_index=part.reshape(h, w),
            part_names=self._names,
            color=color.reshape(h, w, 3),
            uv_px=grid,
        )

    def _cast_uv(self, camera: PinholeCamera, uv_px: npt.ArrayLike):
        uv = np.asarray(uv_px, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv_px must have shape (N, 2), got {uv.shape}")
        good = np.flatnonzero(np.isfinite(uv).all(axis=1))
        _, d_base, unit32 = self._rays(camera, uv[good], 1)
        rows, tri, t = self._cast_rays(camera, d_base, unit32)
        return len(uv), good[rows], tri, t, d_base[rows]

    def cast(self, camera: PinholeCamera, uv_px: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast the rays through a few pixels.

        Args:
            uv_px: (N, 2) pixel coordinates (sub-pixel allowed; need not lie in the image; NaN rows: no hit).

        Returns:
            depth_m: (N,) float64 camera z of the first hit (inf: no hit).
            seg: (N,) int32 segmentation id (0: no hit).
            point_base: (N, 3) float64 hit points (NaN: no hit).
        """
        n, rows, tri, t, d = self._cast_uv(camera, uv_px)
        depth = np.full(n, np.inf)
        seg = np.zeros(n, dtype=np.int32)
        point = np.full((n, 3), np.nan)
        if len(rows):
            depth[rows] = t
            seg[rows] = self._face_seg[tri]
            point[rows] = camera.position_base + t[:, None] * d
        return depth, seg, point

    def cast_parts(self, camera: PinholeCamera, uv_px: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`cast`, returning (depth_m (N,), part index (N,) int64 into ``names``, -1: no hit)."""
        n, rows, tri, t, _ = self._cast_uv(camera, uv_px)
        depth = np.full(n, np.inf)
        part = np.full(n, -1, dtype=np.int64)
        if len(rows):
            depth[rows] = t
            part[rows] = self._face_part[tri]
        return depth, part


# --------------------------------------------------------------------- robots in a scene
def robot_seg_ids(robot: RobotModel, *, seg_id_base: int = 1) -> dict[str, int]:
    """Segmentation id of each robot link with geometry: ``seg_id_base + index in robot.link_names``.

    The mapping is stable for a given URDF (links without geometry keep their slot unused).
    """
    meshes = robot.link_meshes()
    return {name: seg_id_base + i for i, name in enumerate(robot.link_names) if name in meshes}


def add_robot(
    scene: MeshScene,
    robot: RobotModel,
    q: npt.ArrayLike,
    *,
    seg_id_base: int = 1,
    prefix: str = "",
    color: npt.ArrayLike | None = None,
) -> dict[str, int]:
    """Add one part per robot link with geometry, posed at configuration ``q`` (J,).

    Part names are ``prefix + link name``; seg ids follow :func:`robot_seg_ids`.

    Returns:
        part name -> seg id.
    """
    T = robot.fk(q)
    if next(iter(T.values())).ndim != 2:
        raise ValueError("add_robot takes one configuration q of shape (J,)")
    ids = robot_seg_ids(robot, seg_id_base=seg_id_base)
    meshes = robot.link_meshes()
    out = {}
    for link, sid in ids.items():
        scene.add(prefix + link, meshes[link], seg_id=sid, T_base_part=T[link], color=color)
        out[prefix + link] = sid
    return out


def update_robot(scene: MeshScene, robot: RobotModel, q: npt.ArrayLike, *, prefix: str = "") -> None:
    """Move the robot's parts (added by :func:`add_robot` with the same ``prefix``) to ``q`` (J,)."""
    T = robot.fk(q)
    if next(iter(T.values())).ndim != 2:
        raise ValueError("update_robot takes one configuration q of shape (J,)")
    scene.set_poses({prefix + link: T[link] for link in robot.link_meshes()})
