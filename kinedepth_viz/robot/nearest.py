"""The nearest hit of camera rays over several posed BVHs (``raycast.MeshScene``'s inner loop).

Each BVH (:class:`BvhGroup`) is static in its own frame and posed by ``T_base_group``.
:func:`nearest_hits` carries the rays into each group's frame by the inverse pose (an affine map
keeps the ray parameter t, so hits in different frames compare directly), keeps each ray's
nearest hit, and maps the winning faces back to parts, colours and base-frame normals. Two
exact savings: a group is only cast against the rays whose pixels fall inside the image
rectangle of its posed bounding box (:func:`image_rect`), for a pixel grid only those inside the
box's image itself (:func:`image_hull`, :func:`group_rays`), and each ray ignores surfaces beyond
the nearest hit found so far. With ``only`` the result holds just the rays some group is cast
against (:func:`union_rays`), for a render that keeps the rest (``raycast.MeshScene.render_partial``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..core.camera import PinholeCamera
from .bvh import TriangleBvh

_RECT_MARGIN_PX = 1.0  # widens each rectangle against rounding at its border


@dataclasses.dataclass(frozen=True)
class BvhGroup:
    """One BVH of a scene: a single part in its own frame, or several parts in a shared frame."""

    bvh: TriangleBvh
    """The triangles, in the group's frame."""
    members: tuple[str, ...]
    """Names of the parts in the group; ``face_owner`` indexes this."""
    face_owner: np.ndarray
    """(F,) int32 member of each face."""
    face_color: np.ndarray
    """(F, 3) uint8 colour of each face."""


@dataclasses.dataclass(frozen=True)
class PixelRays:
    """Rays from the camera centre through pixels."""

    uv: np.ndarray
    """(N, 2) float64 pixel coordinates (u, v)."""
    d_base: np.ndarray
    """(N, 3) float64 base-frame directions with camera z = 1, so a ray's t is the depth."""
    length: np.ndarray
    """(N,) float64 norm of ``d_base``: distance along a ray per metre of depth."""
    unit32: np.ndarray
    """(N, 3) float32 unit base-frame directions (what embree is given)."""
    shape: tuple[int, int] | None = None
    """(H', W') when the rays are a row-major pixel grid with pixel (i, j) at (stride j, stride i)."""
    stride: int = 1
    """Step of that grid, pixels."""

    @classmethod
    def through(cls, camera: PinholeCamera, uv_px: np.ndarray) -> PixelRays:
        """Rays through arbitrary pixels (N, 2)."""
        d = camera.rays_cam(uv_px) @ camera.T_base_cam[:3, :3].T
        length = np.linalg.norm(d, axis=1)
        return cls(uv=uv_px, d_base=d, length=length, unit32=(d / length[:, None]).astype(np.float32))

    @classmethod
    def grid(cls, camera: PinholeCamera, stride: int) -> PixelRays:
        """Rays through every ``stride``-th pixel of the image."""
        grid = camera.pixel_grid(stride)
        rays = cls.through(camera, grid.reshape(-1, 2))
        return dataclasses.replace(rays, shape=grid.shape[:2], stride=stride)

    def in_rect(self, rect: tuple[float, float, float, float] | None) -> np.ndarray | None:
        """Indices of the rays whose pixel lies in ``rect`` (u0, u1, v0, v1); None: all of them."""
        if rect is None:
            return None
        u0, u1, v0, v1 = rect
        if u0 > u1 or v0 > v1:
            return np.zeros(0, dtype=np.int64)
        if self.shape is None:
            u, v = self.uv[:, 0], self.uv[:, 1]
            return np.flatnonzero((u >= u0) & (u <= u1) & (v >= v0) & (v <= v1))
        (h, w), s = self.shape, self.stride
        j0, j1 = max(0, math.ceil(u0 / s)), min(w - 1, math.floor(u1 / s))
        i0, i1 = max(0, math.ceil(v0 / s)), min(h - 1, math.floor(v1 / s))
        if j0 > j1 or i0 > i1:
            return np.zeros(0, dtype=np.int64)
        if (i0, j0, i1, j1) == (0, 0, h - 1, w - 1):
            return None
        return (np.arange(i0, i1 + 1)[:, None] * w + np.arange(j0, j1 + 1)[None, :]).ravel()


@dataclasses.dataclass(frozen=True)
class NearestHits:
    """The nearest hit of each of N rays."""

    t: np.ndarray
    """(N,) float64 ray parameter of the hit (the camera-z depth for :class:`PixelRays`); inf: no hit."""
    part: np.ndarray
    """(N,) int32 index of the part hit, as given by ``part_index``; -1: no hit."""
    color: np.ndarray
    """(N, 3) uint8 colour of the face hit; 0: no hit."""
    normal_base: np.ndarray
    """(N, 3) float64 unit normal of the face hit, base frame, facing the camera; 0: no hit."""


_CORNER_HI = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=bool)
"""Which corners take ``hi`` per axis: the order of ``np.meshgrid(*zip(lo, hi), indexing="ij")``."""


def _corners_cam(camera: PinholeCamera, lo: np.ndarray, hi: np.ndarray, T_base_box: np.ndarray | None) -> np.ndarray:
    """(8, 3) camera-frame corners of the box [lo, hi] posed by ``T_base_box``."""
    corners = np.where(_CORNER_HI, np.asarray(hi), np.asarray(lo))
    if T_base_box is not None:
        corners = corners @ T_base_box[:3, :3].T + T_base_box[:3, 3]
    return camera.to_camera(corners)


def _pixels(camera: PinholeCamera, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) pixel coordinates of camera-frame points in front of the camera."""
    K = camera.K
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    return K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]


def image_rect(
    camera: PinholeCamera, lo: np.ndarray, hi: np.ndarray, T_base_box: np.ndarray | None
) -> tuple[float, float, float, float] | None:
    """(u0, u1, v0, v1) pixel rectangle holding the image of the box [lo, hi] posed by ``T_base_box``.

    Exact bound: the image of a convex set in front of the camera is the convex hull of its
    corners' images. None when the box straddles the camera plane (no bound); an empty rectangle
    when it lies wholly behind it (a ray has camera z = t > 0).
    """
    return _rect_of(camera, _corners_cam(camera, lo, hi, T_base_box))


def _rect_of(camera: PinholeCamera, p: np.ndarray) -> tuple[float, float, float, float] | None:
    """:func:`image_rect` of the camera-frame corners ``p`` (8, 3)."""
    if np.all(p[:, 2] <= 0):
        return math.inf, -math.inf, math.inf, -math.inf
    if not np.all(p[:, 2] > 1e-9):
        return None
    u, v = _pixels(camera, p)
    m = _RECT_MARGIN_PX
    return float(u.min()) - m, float(u.max()) + m, float(v.min()) - m, float(v.max()) + m


def _hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Convex hull of a few 2D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(set(points))
    if len(pts) < 3:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    upper: list = []
    for pt in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], pt) <= 0:
            lower.pop()
        lower.append(pt)
    for pt in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], pt) <= 0:
            upper.pop()
        upper.append(pt)
    return lower[:-1] + upper[:-1]


def image_hull(
    camera: PinholeCamera, lo: np.ndarray, hi: np.ndarray, T_base_box: np.ndarray | None
) -> np.ndarray | None:
    """(E, 2) pixel corners (u, v), counter-clockwise, of the image of the box [lo, hi] posed by ``T_base_box``.

    Exact: that image is the convex hull of the corners' images, the box wholly in front of the camera. None
    where no bound applies (the box straddles the camera plane, or the hull is degenerate).
    """
    return _hull_of(camera, _corners_cam(camera, lo, hi, T_base_box))


def _hull_of(camera: PinholeCamera, p: np.ndarray) -> np.ndarray | None:
    """:func:`image_hull` of the camera-frame corners ``p`` (8, 3)."""
    if not np.all(p[:, 2] > 1e-9):
        return None
    u, v = _pixels(camera, p)
    hull = np.array(_hull(list(zip(u.tolist(), v.tolist()))))
    return hull if len(hull) >= 3 else None


def _rows_in_hull(rays: PixelRays, idx: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """The grid rays of ``idx`` (a rectangle of whole rows, row-major) whose pixels lie within
    ``_RECT_MARGIN_PX`` of the convex polygon ``hull`` (E, 2): per row, the interval of u the polygon's
    half-planes leave (a convex polygon cuts a row in one interval)."""
    (_, w), s, m = rays.shape, rays.stride, _RECT_MARGIN_PX
    a, e = hull, np.roll(hull, -1, axis=0) - hull  # edges a -> a + e, counter-clockwise in (u, v)
    length = np.hypot(e[:, 0], e[:, 1])
    i0, i1 = idx[0] // w, idx[-1] // w
    j0, j1 = idx[0] % w, idx[-1] % w
    rows = np.arange(i0, i1 + 1)
    v = (s * rows)[:, None].astype(np.float64)
    # inside edge k (within m): e0 (v - a1) - e1 (u - a0) >= -m |e|, a bound on u where e1 != 0
    c = m * length + e[:, 0] * (v - a[:, 1])  # (R, E)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = a[:, 0] + c / e[:, 1]
    u_lo = np.max(np.where(e[:, 1] < 0, bound, -np.inf), axis=1)
    u_hi = np.min(np.where(e[:, 1] > 0, bound, np.inf), axis=1)
    flat_ok = np.all((e[:, 1] != 0) | (c >= 0), axis=1)
    # one more pixel on each side: the interval is a superset of the per-pixel test whatever the rounding
    lo = np.maximum(j0, np.ceil(u_lo / s) - 1).astype(np.int64)
    hi = np.minimum(j1, np.floor(u_hi / s) + 1).astype(np.int64)
    keep = flat_ok & (lo <= hi)
    rows, lo, hi = rows[keep], lo[keep], hi[keep]
    n = hi - lo + 1
    start = np.repeat(rows * w + lo - np.concatenate([[0], np.cumsum(n)[:-1]]), n)
    return start + np.arange(int(n.sum()))


def group_rays(
    camera: PinholeCamera, rays: PixelRays, groups: list[tuple[BvhGroup, np.ndarray | None]]
) -> list[np.ndarray | None]:
    """Indices of the rays each group is cast against (None: all): those in the image rectangle of its posed
    box (:func:`image_rect`); for a pixel grid, only the rows' stretches inside the box's image
    (:func:`image_hull`)."""
    out: list[np.ndarray | None] = []
    for g, T in groups:
        corners = _corners_cam(camera, g.bvh.lo, g.bvh.hi, T)  # one pose of the corners for both bounds
        idx = rays.in_rect(_rect_of(camera, corners))
        if rays.shape is not None and idx is not None and len(idx):
            hull = _hull_of(camera, corners)
            if hull is not None:
                idx = _rows_in_hull(rays, idx, hull)
        out.append(idx)
    return out


def union_rays(n: int, ray_sets: list[np.ndarray | None]) -> np.ndarray:
    """(K,) sorted indices of the rays in any of ``ray_sets`` (of ``n`` rays; None stands for all)."""
    if any(s is None for s in ray_sets):
        return np.arange(n)
    mask = np.zeros(n, dtype=bool)
    for s in ray_sets:
        mask[s] = True
    return np.flatnonzero(mask)


def nearest_hits(
    camera: PinholeCamera,
    rays: PixelRays,
    groups: list[tuple[BvhGroup, np.ndarray | None]],
    part_index: dict[str, int],
    *,
    start: NearestHits | None = None,
    only: np.ndarray | None = None,
    ray_sets: list[np.ndarray | None] | None = None,
) -> NearestHits:
    """The nearest hit of each ray over all groups.

    Args:
        camera: the camera the rays start from.
        rays: the N rays.
        groups: (group, ``T_base_group`` (4, 4) affine with an invertible 3x3 block, or None for
            the base frame) per BVH.
        part_index: part name -> the index reported in ``NearestHits.part``.
        start: hits of the same rays on other groups (not changed); the result is the nearer.
            With ``only``: the hits of the rays ``only`` (K rows).
        only: (K,) sorted ray indices holding every ray a group is cast against (``group_rays``);
            the result has K rows, row k for ray ``only[k]``. Each group sees the same rays, in
            the same order, as without ``only``, so the rows equal those of the full result.
        ray_sets: each group's rays, as :func:`group_rays` gives them (None: computed here).
    """
    n = len(rays.d_base) if only is None else len(only)
    sets = group_rays(camera, rays, groups) if ray_sets is None else ray_sets
    if start is None:
        best_t = np.full(n, np.inf)
        part = np.full(n, -1, dtype=np.int32)
        color = np.zeros((n, 3), dtype=np.uint8)
        normal = np.zeros((n, 3))
    else:
        best_t, part, color, normal = start.t.copy(), start.part.copy(), start.color.copy(), start.normal_base.copy()
    c = camera.position_base
    for (g, T), idx in zip(groups, sets, strict=True):
        if idx is not None and len(idx) == 0:
            continue
        sel = slice(None) if idx is None else idx
        if only is None:
            out = idx  # result rows of the group's rays (None: all)
        else:
            out = np.searchsorted(only, np.arange(len(rays.d_base)) if idx is None else idx)
        osel = slice(None) if out is None else out
        d = rays.d_base[sel]
        if T is None:
            origin, A_inv, u32, length = c, None, rays.unit32[sel], rays.length[sel]
        else:  # p_group = A^-1 (p_base - p): an affine map keeps the ray parameter t
            A_inv = np.linalg.inv(T[:3, :3])
            origin, d = A_inv @ (c - T[:3, 3]), d @ A_inv.T
            length = np.linalg.norm(d, axis=1)
            u32 = (d / length[:, None]).astype(np.float32)
        # embree's bound: best_t along the unit ray, widened to cover its float32 rounding, so
        # that no hit nearer than best_t is cut off
        bound = (best_t[osel] * length * (1.0 + 1e-5) + 1e-6).astype(np.float32)
        first = g.bvh.first_faces(origin, u32, bound)
        rows = np.flatnonzero(first >= 0)
        ray = rows if out is None else out[rows]
        face = first[rows].astype(np.int64)
        t, nrm = g.bvh.plane_hits(face, origin, d[rows])  # float64, exact
        better = np.isfinite(t) & (t > 0) & (t < best_t[ray])
        ray, t, face, nrm = ray[better], t[better], face[better], nrm[better]
        best_t[ray] = t
        part[ray] = np.array([part_index[m] for m in g.members], dtype=np.int32)[g.face_owner[face]]
        color[ray] = g.face_color[face]
        if A_inv is not None:  # normals map by A^-T; n . d keeps its sign, so they still face the camera
            nrm = nrm @ A_inv
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        normal[ray] = nrm
    return NearestHits(t=best_t, part=part, color=color, normal_base=normal)
