"""Exact ray casting of posed triangle meshes: ground-truth depth, segmentation and normals.

Used for (a) the keypoint surface depth o^i (``keypoints.py``: the depth of what the pixel at γ^i
shows) and (b) the simulator's renderer (RGB + depth + segmentation). General: a :class:`MeshScene`
is any set of named meshes with poses and integer segmentation ids; :func:`add_robot` /
:func:`update_robot` put one part per robot link into it.

Moving a part costs nothing: a part added with ``moving=True`` (every robot link) keeps one
static BVH in its own frame (``bvh.TriangleBvh``), and a cast carries the rays into each part's
frame by the inverse of its pose (the ray parameter t is unchanged by an affine map). The
other parts (table, objects at rest) share one BVH in the base frame; one of them that is moved
leaves it for a BVH of its own, so that BVH is rebuilt once, not at every pose. A cast
(``nearest.nearest_hits``) visits the BVHs one by one, only with the rays whose pixels fall in
the image of the BVH's posed bounding box, and keeps each ray's nearest hit. A render keeps the
shared BVH's hits while it and the camera stay and casts only the moving parts' rays
(:meth:`MeshScene.render_partial`, ``hits.PartialHits``). The result equals one cast against all
triangles posed in the base frame (``MeshScene(bvh="merged")``; ``tests/robot/test_raycast.py`` and
``tests/robot/test_partial_hits.py`` compare them pixel by pixel).
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt
import trimesh

from ..core.camera import PinholeCamera
from ..core.process_cache import ProcessCache
from .bvh import TriangleBvh
from .hits import PartialHits, RayHits
from .nearest import BvhGroup, NearestHits, PixelRays, group_rays, nearest_hits, union_rays

if TYPE_CHECKING:
    from .model import RobotModel

_DEFAULT_COLOR = np.array([180, 180, 180], dtype=np.uint8)
_GRID_RAYS: ProcessCache[PixelRays] = ProcessCache(4)  # process-wide: (camera, stride) -> read-only grid rays


@dataclasses.dataclass
class _Part:
    vertices: np.ndarray  # (V, 3) float64, part frame
    faces: np.ndarray  # (F, 3) int64
    face_colors: np.ndarray  # (F, 3) uint8
    seg_id: int
    T_base_part: np.ndarray  # (4, 4) float64
    moving: bool  # added as moving, or moved since: own BVH in the part frame (unless "merged")
    invertible: bool  # T_base_part can carry the rays into the part frame (not a flattening)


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


def _is_invertible(T: np.ndarray) -> bool:
    # a rotation (every link and placed object): R^T R within 1e-3 of I puts each singular value within 0.2 % of
    # 1 (Gershgorin), so cond < 1e8 holds without the SVD
    R = T[:3, :3]
    return bool(np.abs(R.T @ R - np.eye(3)).max() < 1e-3 or np.linalg.cond(R) < 1e8)


class MeshScene:
    """Named triangle meshes with poses and segmentation ids, cast against camera rays.

    Args:
        bvh: ``"per_part"`` (default): moving parts keep a BVH in their own frame (module doc).
            ``"merged"``: every part goes into the one base-frame BVH, rebuilt whenever any part
            moves; same results, slow for a moving robot (the reference in tests and benchmarks).
    """

    def __init__(self, *, bvh: Literal["per_part", "merged"] = "per_part") -> None:
        if bvh not in ("per_part", "merged"):
            raise ValueError(f"bvh must be 'per_part' or 'merged', got {bvh!r}")
        self._merged = bvh == "merged"
        self._parts: dict[str, _Part] = {}
        self._rest: BvhGroup | None = None  # the resting parts' shared base-frame BVH
        self._rest_dirty = True
        self._rest_version = 0  # counts the rebuilds of _rest
        self._rest_hits: tuple | None = None  # (key, NearestHits, flat RayHits) of _rest for the grid rays
        self._own: dict[str, BvhGroup] = {}  # moving part -> its part-frame group
        self._ray_cache: tuple | None = None

    # ----------------------------------------------------------------- editing
    def add(
        self,
        name: str,
        mesh: trimesh.Trimesh,
        *,
        seg_id: int,
        T_base_part: npt.ArrayLike | None = None,
        color: npt.ArrayLike | None = None,
        moving: bool = False,
    ) -> None:
        """Add a part. ``mesh`` is in the part frame; ``seg_id`` > 0 (0 is background).

        Args:
            color: (3,) uint8 RGB for every face; None keeps the mesh's own colours (or grey).
            moving: True for a part that will move often (a robot link): it gets a BVH of its
                own at once. A resting part (False) that is moved later gets one then. A part
                posed by a transform that flattens it (a zero scale) stays in the shared BVH.
        """
        if name in self._parts:
            raise ValueError(f"part {name!r} already exists")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"part {name!r}: mesh must be a non-empty trimesh.Trimesh")
        if int(seg_id) <= 0:
            raise ValueError(f"part {name!r}: seg_id must be > 0 (0 is background), got {seg_id}")
        T = _check_T(np.eye(4) if T_base_part is None else T_base_part, name)
        part = _Part(
            vertices=np.asarray(mesh.vertices, dtype=np.float64).copy(),
            faces=np.asarray(mesh.faces, dtype=np.int64).copy(),
            face_colors=_face_colors(mesh, color),
            seg_id=int(seg_id),
            T_base_part=T,
            moving=bool(moving),
            invertible=_is_invertible(T),
        )
        self._parts[name] = part
        self._rest_dirty |= not self._has_own_bvh(part)

    def set_pose(self, name: str, T_base_part: npt.ArrayLike) -> None:
        """Move a part (a no-op if the pose is unchanged)."""
        part = self._get(name)
        T = _check_T(T_base_part, name)
        if np.array_equal(T, part.T_base_part):
            return
        was_own = self._has_own_bvh(part)
        part.T_base_part, part.invertible, part.moving = T, _is_invertible(T), True
        # a resting part leaves the shared BVH, which is rebuilt once without it (or with it at
        # its new pose where it cannot have its own: "merged", or a pose that flattens it)
        self._rest_dirty |= not (was_own and self._has_own_bvh(part))

    def set_poses(self, poses: dict[str, npt.ArrayLike]) -> None:
        """Move several parts: name -> (4, 4) ``T_base_part``."""
        for name, T in poses.items():
            self.set_pose(name, T)

    def remove(self, name: str) -> None:
        """Remove a part."""
        part = self._get(name)
        del self._parts[name]
        self._own.pop(name, None)
        self._rest_dirty |= not self._has_own_bvh(part)

    def copy(self, *, bvh: Literal["per_part", "merged"] = "per_part") -> MeshScene:
        """A new scene with the same parts, poses and ids, cast with the ``bvh`` strategy."""
        out = MeshScene(bvh=bvh)
        out._parts = {name: dataclasses.replace(p) for name, p in self._parts.items()}
        return out

    @property
    def names(self) -> tuple[str, ...]:
        """Part names in insertion order (``RayHits.part_index`` indexes this)."""
        return tuple(self._parts)

    def content_key(self) -> bytes:
        """Digest of every part (name, seg id, pose, mesh, colours) and the BVH strategy: equal keys, equal casts."""
        h = hashlib.blake2b(str(self._merged).encode(), digest_size=20)
        for name, p in self._parts.items():
            h.update(repr((name, p.seg_id, p.vertices.shape, p.faces.shape)).encode())
            for a in (p.T_base_part, p.vertices, p.faces, p.face_colors):
                h.update(np.ascontiguousarray(a).tobytes())
        return h.digest()

    def pose(self, name: str) -> np.ndarray:
        """(4, 4) current ``T_base_part`` of a part (a copy)."""
        return self._get(name).T_base_part.copy()

    def seg_id(self, name: str) -> int:
        """Segmentation id of a part."""
        return self._get(name).seg_id

    def _has_own_bvh(self, part: _Part) -> bool:
        return part.moving and part.invertible and not self._merged

    def _get(self, name: str) -> _Part:
        try:
            return self._parts[name]
        except KeyError:
            raise KeyError(f"no part {name!r} in the scene (parts: {list(self._parts)})") from None

    # ----------------------------------------------------------------- casting
    def _rest_group(self) -> BvhGroup | None:
        """The resting parts' shared base-frame BVH, rebuilt if a part joined or left it."""
        if self._rest_dirty:
            rest = [(n, p) for n, p in self._parts.items() if not self._has_own_bvh(p)]
            self._rest = None
            if rest:
                verts, faces, offset = [], [], 0
                for _, p in rest:
                    verts.append(p.vertices @ p.T_base_part[:3, :3].T + p.T_base_part[:3, 3])
                    faces.append(p.faces + offset)
                    offset += len(p.vertices)
                self._rest = BvhGroup(
                    bvh=TriangleBvh(np.concatenate(verts), np.concatenate(faces)),
                    members=tuple(n for n, _ in rest),
                    face_owner=np.concatenate([np.full(len(p.faces), i, np.int32) for i, (_, p) in enumerate(rest)]),
                    face_color=np.concatenate([p.face_colors for _, p in rest]),
                )
            self._rest_version += 1
            self._rest_dirty = False
        return self._rest

    def _own_groups(self) -> list[tuple[BvhGroup, np.ndarray]]:
        """(part-frame BVH, ``T_base_part``) of every part with its own BVH, building new ones."""
        out = []
        for name, p in self._parts.items():
            if self._has_own_bvh(p):
                if name not in self._own:
                    self._own[name] = BvhGroup(
                        TriangleBvh.shared(p.vertices, p.faces),
                        (name,),
                        np.zeros(len(p.faces), np.int32),
                        p.face_colors,
                    )
                out.append((self._own[name], p.T_base_part))
        return out

    def _seg_of(self, part: np.ndarray) -> np.ndarray:
        """Segmentation ids of part indices (-1: 0, the background)."""
        lut = np.array([p.seg_id for p in self._parts.values()] + [0], dtype=np.int32)
        return lut[part]  # -1 picks the trailing 0

    def _grid_rays(self, camera: PinholeCamera, stride: int) -> PixelRays:
        """Rays of every ``stride``-th pixel, cached for the last camera (renders repeat one camera)."""
        key = (camera.K.tobytes(), camera.T_cam_base.tobytes(), camera.width, camera.height, stride)
        if self._ray_cache is None or self._ray_cache[0] != key:
            # shared by every scene of the process (each trial's scenes ask for the same)
            self._ray_cache = (key, _GRID_RAYS.get(key, lambda: _read_only_grid(camera, stride)))
        return self._ray_cache[1]

    def _nearest(self, camera: PinholeCamera, rays: PixelRays) -> NearestHits:
        """Nearest hits of any rays over all BVHs."""
        rest, own = self._rest_group(), self._own_groups()
        index = {name: i for i, name in enumerate(self._parts)}
        return nearest_hits(camera, rays, own + ([(rest, None)] if rest is not None else []), index)

    def _hits(self, camera: PinholeCamera, rays: PixelRays, near: NearestHits, rows: np.ndarray | None) -> RayHits:
        """Flat :class:`RayHits` of ``near``, the hits of the grid rays ``rows`` (None: all of them)."""
        hit = near.part >= 0
        d = rays.d_base if rows is None else rays.d_base[rows]
        point = np.full((len(near.t), 3), np.nan, dtype=np.float32)
        point[hit] = camera.position_base + near.t[hit, None] * d[hit]
        return RayHits(
            depth_m=near.t.astype(np.float32),
            seg=self._seg_of(near.part),
            normal_base=near.normal_base.astype(np.float32),
            point_base=point,
            part_index=near.part,
            part_names=self.names,
            color=near.color,
            uv_px=rays.uv if rows is None else rays.uv[rows],
        )

    def render_partial(self, camera: PinholeCamera, *, stride: int = 1) -> PartialHits:
        """:meth:`render` as the resting parts' frame and the pixels the moving parts may cover.

        The resting parts' hits (``PartialHits.base``) are cast once and kept while neither they nor
        the camera change (a part joining or leaving them, or a new camera, casts them again); each
        call casts only the moving parts, against the rays in their posed boxes' image rectangles,
        starting from those hits. ``PartialHits.full()`` equals a cast of everything, pixel by pixel.
        """
        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        rays = self._grid_rays(camera, int(stride))
        rest, own = self._rest_group(), self._own_groups()
        index = {name: i for i, name in enumerate(self._parts)}
        key = (self._ray_cache[0], self._rest_version, self.names)
        if self._rest_hits is None or self._rest_hits[0] != key:
            near = nearest_hits(camera, rays, [(rest, None)] if rest is not None else [], index)
            self._rest_hits = (key, near, self._hits(camera, rays, near, None).read_only())
        _, rest_near, base = self._rest_hits
        sets = group_rays(camera, rays, own)
        only = union_rays(len(rays.d_base), sets)
        start = NearestHits(rest_near.t[only], rest_near.part[only], rest_near.color[only], rest_near.normal_base[only])
        near = nearest_hits(camera, rays, own, index, start=start, only=only, ray_sets=sets)
        return PartialHits(base=base, shape=rays.shape, pixels=only, hits=self._hits(camera, rays, near, only))

    def render(self, camera: PinholeCamera, *, stride: int = 1) -> RayHits:
        """Cast one ray per ``stride``-th pixel (through pixel centres) and return what each sees."""
        return self.render_partial(camera, stride=stride).full()

    def _cast_uv(self, camera: PinholeCamera, uv_px: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(depth (N,) inf: no hit, part index (N,) -1: no hit, base-frame ray directions (N, 3))."""
        uv = np.asarray(uv_px, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv_px must have shape (N, 2), got {uv.shape}")
        good = np.isfinite(uv).all(axis=1)
        rays = PixelRays.through(camera, uv[good])
        near = self._nearest(camera, rays)
        depth = np.full(len(uv), np.inf)
        part = np.full(len(uv), -1, dtype=np.int32)
        d = np.full((len(uv), 3), np.nan)
        depth[good], part[good], d[good] = near.t, near.part, rays.d_base
        return depth, part, d

    def cast(self, camera: PinholeCamera, uv_px: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast the rays through a few pixels.

        Args:
            uv_px: (N, 2) pixel coordinates (sub-pixel allowed; need not lie in the image; NaN rows: no hit).

        Returns:
            depth_m: (N,) float64 camera z of the first hit (inf: no hit).
            seg: (N,) int32 segmentation id (0: no hit).
            point_base: (N, 3) float64 hit points (NaN: no hit).
        """
        depth, part, d = self._cast_uv(camera, uv_px)
        hit = part >= 0
        point = np.full((len(depth), 3), np.nan)
        point[hit] = camera.position_base + depth[hit, None] * d[hit]
        return depth, self._seg_of(part), point

    def cast_parts(self, camera: PinholeCamera, uv_px: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`cast`, returning (depth_m (N,), part index (N,) int64 into ``names``, -1: no hit)."""
        depth, part, _ = self._cast_uv(camera, uv_px)
        return depth, part.astype(np.int64)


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
    """Add one part per robot link with geometry (``moving=True``), posed at configuration ``q`` (J,).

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
        scene.add(prefix + link, meshes[link], seg_id=sid, T_base_part=T[link], color=color, moving=True)
        out[prefix + link] = sid
    return out


def update_robot(scene: MeshScene, robot: RobotModel, q: npt.ArrayLike, *, prefix: str = "") -> None:
    """Move the robot's parts (added by :func:`add_robot` with the same ``prefix``) to ``q`` (J,)."""
    T = robot.fk(q)
    if next(iter(T.values())).ndim != 2:
        raise ValueError("update_robot takes one configuration q of shape (J,)")
    scene.set_poses({prefix + link: T[link] for link in robot.link_meshes()})


def _read_only_grid(camera: PinholeCamera, stride: int) -> PixelRays:
    rays = PixelRays.grid(camera, stride)
    for a in (rays.uv, rays.d_base, rays.length, rays.unit32):
        a.setflags(write=False)
    return rays
