"""Ground-truth rendering of a :class:`SimScene`: RGB, metric depth and segmentation per frame.

Depth and segmentation come straight from exact ray casting (``raycast.MeshScene``): depth is the
camera z of the first surface hit, inf where the ray leaves the scene. RGB is shaded from the hit
normals: Lambert from a fixed key light plus a camera headlight and an ambient term, on the
part's face colour; the table gets a procedural texture computed from the hit point (checker or
wood grain plus per-centimetre value noise) so optical flow has features to track. Reflective
objects add a sharp Blinn-Phong highlight and a tinted environment reflection; transparent ones
are blended with what lies behind them (``SimScene.cast_behind``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .scene import SimScene

_BACKGROUND_TOP = np.array([0.55, 0.60, 0.68])
_BACKGROUND_BOTTOM = np.array([0.78, 0.79, 0.80])


@dataclasses.dataclass(frozen=True)
class RenderedFrame:
    """One rendered frame (H, W = camera size)."""

    rgb: np.ndarray
    """(H, W, 3) uint8 shaded colour image (sRGB)."""
    depth_m: np.ndarray
    """(H, W) float32 ground-truth camera-z depth, metres; inf where nothing is hit."""
    seg: np.ndarray
    """(H, W) int32 segmentation ids (``SimScene.seg_labels``); 0 = background."""
    see_through_mask: np.ndarray
    """(H, W) bool: pixels showing a transparent or reflective object."""
    behind_depth_m: np.ndarray | None
    """(H, W) float32 depth with see-through objects removed (= depth_m elsewhere); None if none."""


def _hash01(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Deterministic per-cell value noise in [0, 1) from integer cell coordinates."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) / 65536.0


def table_albedo(p_base: np.ndarray, scene: SimScene) -> np.ndarray:
    """(N, 3) linear albedo of the table at base-frame points (N, 3)."""
    t = scene.scenario.table
    s = t.texture_scale_m
    x, y = p_base[:, 0], p_base[:, 1]
    c1, c2 = np.asarray(t.color, np.float32) ** 2.2, np.asarray(t.color2, np.float32) ** 2.2  # sRGB -> linear
    if t.texture == "checker":
        w = ((np.floor(x / s) + np.floor(y / s)) % 2).astype(np.float32)
    else:  # wood: rings of a log along y, warped by a low-frequency wobble
        r = np.hypot(x - 0.11, 0.45 * (y % (7 * s)) + 0.05 * np.sin(x * 23.0)) / s
        w = (0.5 + 0.5 * np.sin(2 * np.pi * r + 1.5 * np.sin(y * 9.0))).astype(np.float32) ** 2
    cell = 0.01  # 1 cm value noise: fine, trackable texture inside each square
    noise = _hash01(np.floor(x / cell), np.floor(y / cell))
    albedo = c1 * (1 - w[:, None]) + c2 * w[:, None]
    return albedo * (0.85 + 0.3 * noise[:, None])


class Renderer:
    """Renders a :class:`SimScene` from its camera.

    Args:
        scene: the scene (its ``camera`` fixes image size and pose).
        light_dir_base: direction towards the key light, base frame.
        ambient: ambient fraction of the shading, in [0, 1].
    """

    def __init__(self, scene: SimScene, *, light_dir_base: tuple[float, float, float] = (0.3, 0.5, 1.0),
                 ambient: float = 0.3) -> None:
        self.scene = scene
        light = np.asarray(light_dir_base, dtype=np.float64)
        self.light = (light / np.linalg.norm(light)).astype(np.float32)
        self.ambient = float(ambient)
        cam = scene.camera
        rows = np.linspace(0.0, 1.0, cam.height, dtype=np.float32)[:, None, None]
        self._background = np.broadcast_to(
            _BACKGROUND_TOP * (1 - rows) + _BACKGROUND_BOTTOM * rows, (cam.height, cam.width, 3)
        ).astype(np.float32)
        sid = np.zeros(max(scene.seg_labels) + 1, dtype=np.int8)  # 1 transparent, 2 reflective
        for name, mat in scene.materials.items():
            if mat in ("transparent", "reflective") and name in scene.object_seg_ids:
                sid[scene.object_seg_ids[name]] = 1 if mat == "transparent" else 2
        self._material_of_seg = sid

    def render(self, q: np.ndarray, object_poses: dict[str, np.ndarray] | None = None) -> RenderedFrame:
        """Pose the scene at ``q`` (and objects) and render RGB, depth and segmentation."""
        scene, cam = self.scene, self.scene.camera
        scene.set_state(q, object_poses)
        hits = scene.mesh_scene.render(cam)
        seg, depth = hits.seg, hits.depth_m
        hit = seg > 0
        point = hits.point_base[hit]
        normal = hits.normal_base[hit]
        albedo = (hits.color[hit].astype(np.float32) / 255.0) ** 2.2  # sRGB face colours -> linear
        table = seg[hit] == scene.table_seg_id
        albedo[table] = table_albedo(point[table].astype(np.float64), scene)
        to_cam = (cam.position_base[None, :] - point).astype(np.float32)
        to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
        shade = self._shade(normal, to_cam)
        color = albedo * shade[:, None]

        mat = self._material_of_seg[seg[hit]]
        behind_full = None
        see_through = np.zeros(seg.shape, dtype=bool)
        if scene.behind_scene is not None and (mat > 0).any():
            see_through[hit] = mat > 0
            color, behind_full = self._see_through(hits, hit, mat, normal, to_cam, albedo, color, depth)
        image = self._background.copy()
        image[hit] = color
        rgb = np.clip(np.power(np.clip(image, 0, 1), 1 / 2.2) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return RenderedFrame(rgb=rgb, depth_m=depth, seg=seg, see_through_mask=see_through,
                             behind_depth_m=behind_full)

    def _shade(self, normal: np.ndarray, to_cam: np.ndarray) -> np.ndarray:
        key = np.clip(normal @ self.light, 0.0, None)
        head = np.clip(np.einsum("ij,ij->i", normal, to_cam), 0.0, None)  # keeps back-lit faces readable
        return self.ambient + (1 - self.ambient) * (0.75 * key + 0.25 * head)

    def _see_through(self, hits, hit, mat, normal, to_cam, albedo, color, depth):
        scene = self.scene
        idx = np.flatnonzero(mat > 0)
        uv = hits.uv_px[hit][idx]
        d_b, seg_b, p_b = scene.cast_behind(uv)
        # what shows through: table texture or the part's colour, flatly lit (no normals cast)
        behind = np.empty((len(idx), 3), dtype=np.float32)
        behind[:] = _BACKGROUND_BOTTOM
        is_table = seg_b == scene.table_seg_id
        behind[is_table] = table_albedo(p_b[is_table], scene) * 0.9
        other = (seg_b > 0) & ~is_table
        if other.any():
            behind[other] = 0.7 * self._seg_albedo(seg_b[other])
        n, v = normal[idx], to_cam[idx]
        half = v + self.light
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec = np.clip(np.einsum("ij,ij->i", n, half), 0.0, None) ** 60
        transparent = mat[idx] == 1
        out = color.copy()
        glass = 0.25 * color[idx] + 0.75 * behind
        refl = -v + 2 * np.einsum("ij,ij->i", n, v)[:, None] * n  # mirror direction of the view ray
        env = np.where(refl[:, 2:3] > 0, _BACKGROUND_TOP, np.asarray(scene.scenario.table.color) ** 2.2) * 0.8
        metal = 0.35 * color[idx] + 0.65 * albedo[idx] * env
        out[idx] = np.where(transparent[:, None], glass, metal) + spec[:, None] * 0.9
        behind_full = depth.copy()
        rows, cols = np.nonzero(hit)
        behind_full[rows[idx], cols[idx]] = d_b
        return out, behind_full

    def _seg_albedo(self, seg_ids: np.ndarray) -> np.ndarray:
        """Flat linear albedo per seg id (first face colour of its part), for see-through fills."""
        if not hasattr(self, "_albedo_of_seg"):
            lut = np.full((max(self.scene.seg_labels) + 1, 3), 0.5, dtype=np.float32)
            for sid, name in self.scene.seg_labels.items():
                if sid == 0:
                    continue
                obj = next((o for o in self.scene.scenario.objects if o.name == name), None)
                lut[sid] = np.asarray(obj.color) ** 2.2 if obj is not None else 0.8
            self._albedo_of_seg = lut
        return self._albedo_of_seg[seg_ids]
