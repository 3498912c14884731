"""Ground-truth rendering of a :class:`SimScene`: RGB, metric depth and segmentation per frame.

Depth and segmentation come straight from exact ray casting (``robot.raycast.MeshScene``): depth is the
camera z of the first surface hit, inf where the ray leaves the scene (only without a room). RGB
is shaded from the hit normals: Lambert from the scenario's key light (a lamp with inverse-square
falloff, ``[light]``) plus a camera-side fill and an ambient term, on the part's face colour; the
table, floor, walls and ceiling get procedural textures computed from the hit point
(``room.surface_albedo``), so optical flow has features to track. No shadows. Reflective objects
add a sharp Blinn-Phong highlight and a tinted environment reflection; transparent ones are
blended with what lies behind them (``SimScene.cast_behind``).

Per frame only the pixels the moving parts may cover, and the see-through ones, are cast and shaded
(``SimScene.render_partial``); every other pixel shows the kept frame of the resting parts, shaded once
while they and the camera stay, so each frame equals one rendered from scratch (``tests/sim/test_render_cache.py``).
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np

from ..core.process_cache import ProcessCache
from ..robot.hits import PartialHits, RayHits
from .room import surface_albedo
from .scene import SimScene

_BACKGROUND_TOP = np.array([0.55, 0.60, 0.68])
_BACKGROUND_BOTTOM = np.array([0.78, 0.79, 0.80])
_SRGB_TO_LINEAR = ((np.arange(256) / 255.0) ** 2.2).astype(np.float32)  # uint8 sRGB -> linear
_STATIC_IMAGES: ProcessCache[tuple[np.ndarray, np.ndarray, np.ndarray]] = ProcessCache(4)
"""Process-wide :meth:`Renderer._static_image` results (read-only), keyed by all they depend on: the static
hits (``SimScene.static_key``), the room's and table's textures, the lamp, the ambient term and the textured
seg ids. Each trial of a pick-place worker shades the same table and room from the same camera."""
_SHADED_FIELDS = ("seg", "point_base", "normal_base", "color")  # the fields of RayHits that shading reads


def _to_srgb(linear: np.ndarray) -> np.ndarray:
    """uint8 sRGB of linear colours (..., 3) (gamma 2.2)."""
    return np.clip(np.power(np.clip(linear, 0, 1), 1 / 2.2) * 255.0 + 0.5, 0, 255).astype(np.uint8)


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


class Renderer:
    """Renders a :class:`SimScene` from its camera.

    Args:
        scene: the scene (its ``camera`` fixes image size and pose).
        light_position_base: the key light's position, base frame (None: the scenario's ``light``).
        ambient: ambient fraction of the shading, in [0, 1) (None: the scenario's ``light``).
    """

    def __init__(
        self,
        scene: SimScene,
        *,
        light_position_base: tuple[float, float, float] | None = None,
        ambient: float | None = None,
    ) -> None:
        self.scene = scene
        spec = scene.scenario.light
        self.light_position = np.asarray(
            spec.position if light_position_base is None else light_position_base, dtype=np.float32
        )
        self.ambient = float(spec.ambient if ambient is None else ambient)
        # the lamp's irradiance is 1 at the table centre; 1/r^2 elsewhere, capped near the lamp
        t = scene.scenario.table
        ref = np.array([t.center_xy[0], t.center_xy[1], t.top_z], dtype=np.float32)
        self._ref_dist2 = float(np.sum((self.light_position - ref) ** 2))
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
        self._textured = {
            sid: name for sid, name in scene.seg_labels.items() if name == "table" or name in scene.room_seg_ids
        }
        self._is_textured = np.zeros(len(sid), dtype=bool)
        self._is_textured[list(self._textured)] = True
        env = scene.scenario.room.wall_color if scene.room_seg_ids else _BACKGROUND_TOP
        self._env_up = np.asarray(env, dtype=np.float32) ** 2.2  # what mirrors show above the horizon
        self._static: tuple | None = None  # (camera key, seg, albedo, shaded colour)
        self._kept: tuple | None = None  # (kept hits, their sRGB, their see-through pixels)

    def _albedo_at(self, seg: np.ndarray, point: np.ndarray, albedo: np.ndarray) -> np.ndarray:
        """Replace the colours (N, 3) of textured parts by their procedural albedo at ``point`` (N, 3)."""
        for sid, name in self._textured.items():
            sel = seg == sid
            if sel.any():
                albedo[sel] = surface_albedo(name, point[sel].astype(np.float64), self.scene.scenario)
        return albedo

    def _static_image(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Seg (P,), linear albedo (P, 3) and shaded colour (P, 3) per pixel of the textured parts alone.

        The camera, the lamp and the textured parts (table, room) never move, and a pixel that shows
        one of them in a frame shows the first of them along its ray, so this image, made once per
        camera from ``SimScene.static_hits``, answers every frame; no shadows are cast, so their
        shading is static too.
        """
        cam = self.scene.camera
        key = (cam.K.tobytes(), cam.T_cam_base.tobytes(), cam.width, cam.height)
        if self._static is None or self._static[0] != key:
            sc = self.scene.scenario
            shared = (
                self.scene.static_key(),
                repr((sc.room, sc.table)),
                self.light_position.tobytes(),
                self.ambient,
                self._ref_dist2,
                tuple(self._textured.items()),
            )
            self._static = (key, *_STATIC_IMAGES.get(shared, self._static_arrays))
        return self._static[1:]

    def _static_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_static_image` computed (read-only arrays)."""
        hits = self.scene.static_hits()
        s_seg = hits.seg.ravel()
        ok = np.flatnonzero(s_seg > 0)
        s_alb = np.zeros((len(s_seg), 3), dtype=np.float32)
        s_col = np.zeros((len(s_seg), 3), dtype=np.float32)
        point = hits.point_base.reshape(-1, 3)[ok]
        s_alb[ok] = self._albedo_at(s_seg[ok], point, s_alb[ok])
        s_col[ok] = s_alb[ok] * self._shade(hits.normal_base.reshape(-1, 3)[ok], self._to_cam(point), point)[:, None]
        for a in (s_alb, s_col):
            a.setflags(write=False)
        return s_seg, s_alb, s_col

    def _albedo(self, pixel: np.ndarray, seg: np.ndarray, point: np.ndarray, albedo: np.ndarray) -> np.ndarray:
        """Textured albedo at flat pixel indices ``pixel`` (N,), showing ``seg`` (N,) at ``point`` (N, 3):
        from :meth:`_static_image`, or computed where the pixel's part differs from it (an edge tie)."""
        s_seg, s_alb, _ = self._static_image()
        tex = self._is_textured[seg]
        cached = tex & (s_seg[pixel] == seg)
        albedo[cached] = s_alb[pixel[cached]]
        miss = tex & ~cached
        if miss.any():
            albedo[miss] = self._albedo_at(seg[miss], point[miss], albedo[miss])
        return albedo

    def _to_cam(self, point: np.ndarray) -> np.ndarray:
        """(N, 3) float32 unit directions from points to the camera centre."""
        v = (self.scene.camera.position_base[None, :] - point).astype(np.float32)
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def render(self, q: np.ndarray, object_poses: dict[str, np.ndarray] | None = None) -> RenderedFrame:
        """Pose the scene at ``q`` (and objects) and render RGB, depth and segmentation."""
        scene = self.scene
        scene.set_state(q, object_poses)
        part = scene.render_partial()
        kept_rgb, kept_see_through = self._kept_frame(part)
        # shaded again: the pixels the moving parts may cover, and the see-through ones (what shows
        # through them can move); every other pixel shows the kept frame's surface, shaded the same
        pixel = part.pixels
        if len(kept_see_through):
            mask = np.zeros(len(part.base.seg), dtype=bool)
            mask[pixel], mask[kept_see_through] = True, True
            pixel = np.flatnonzero(mask)
        depth, seg = part.image("depth_m"), part.image("seg")
        shaded = types.SimpleNamespace(**part.columns(pixel, _SHADED_FIELDS))  # what _colors reads
        color, see_flag, behind_full = self._colors(shaded, pixel, depth, see_through=True)
        rgb = kept_rgb.copy()
        rgb[pixel] = _to_srgb(color)
        see_through = np.zeros(seg.size, dtype=bool)
        see_through[pixel] = see_flag
        return RenderedFrame(
            rgb=rgb.reshape(*seg.shape, 3),
            depth_m=depth,
            seg=seg,
            see_through_mask=see_through.reshape(seg.shape),
            behind_depth_m=behind_full,
        )

    def _kept_frame(self, part: PartialHits) -> tuple[np.ndarray, np.ndarray]:
        """sRGB (P, 3) of the kept frame's pixels (``part.base``, shaded once while it stays) and its
        see-through pixels (S,), which are shaded every frame."""
        if self._kept is None or self._kept[0] is not part.base:
            base = part.base
            mat = self._material_of_seg[base.seg]
            keep = np.flatnonzero(mat == 0)
            rgb = np.zeros((len(base.seg), 3), dtype=np.uint8)
            rgb[keep] = _to_srgb(self._colors(base.rows(keep), keep, None, see_through=False)[0])
            self._kept = (base, rgb, np.flatnonzero(mat > 0))
        return self._kept[1], self._kept[2]

    def _colors(
        self, hits: RayHits, pixel: np.ndarray, depth: np.ndarray | None, *, see_through: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Linear colour of the pixels ``pixel`` (K,) (flat indices) showing ``hits`` (K rows).

        Args:
            depth: (H, W) depth of the frame (for the depth behind see-through pixels).
            see_through: shade see-through objects with what lies behind them (else as diffuse).

        Returns:
            (K, 3) float32 linear colour, (K,) bool see-through flag, and the (H, W) depth behind
            see-through objects (None: none among the pixels).
        """
        row = np.flatnonzero(hits.seg > 0)
        pix, seg_hit = pixel[row], hits.seg[row]
        s_seg, _, s_col = self._static_image()
        static = self._is_textured[seg_hit] & (s_seg[pix] == seg_hit)  # shaded once, in s_col
        row_d, pixel_d, seg_d = row[~static], pix[~static], seg_hit[~static]
        point = hits.point_base[row_d]
        normal = hits.normal_base[row_d]
        albedo = _SRGB_TO_LINEAR[hits.color[row_d]]  # face colours
        albedo = self._albedo(pixel_d, seg_d, point, albedo)
        to_cam = self._to_cam(point)
        color = albedo * self._shade(normal, to_cam, point)[:, None]
        mat = self._material_of_seg[seg_d]
        flag, behind_full = np.zeros(len(pixel), dtype=bool), None
        if see_through and self.scene.behind_scene is not None and (mat > 0).any():
            flag[row_d] = mat > 0
            color, behind_full = self._see_through(pixel_d, mat, normal, to_cam, point, albedo, color, depth)
        out = np.empty((len(pixel), 3), dtype=self._background.dtype)  # every row is written once:
        sky = np.flatnonzero(hits.seg <= 0)  # the background where nothing is hit, the colours elsewhere
        out[sky] = self._background.reshape(-1, 3)[pixel[sky]]
        out[row[static]] = s_col[pix[static]]
        out[row_d] = color
        return out, flag, behind_full

    def _to_light(self, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions (N, 3) from points to the lamp and its irradiance (N,), 1 at the table centre."""
        d = self.light_position[None, :] - point
        dist2 = np.einsum("ij,ij->i", d, d)
        return d / np.sqrt(dist2)[:, None], np.minimum(self._ref_dist2 / dist2, 2.0)

    def _shade(self, normal: np.ndarray, to_cam: np.ndarray, point: np.ndarray) -> np.ndarray:
        to_light, irradiance = self._to_light(point)
        key = np.clip(np.einsum("ij,ij->i", normal, to_light), 0.0, None) * irradiance
        head = np.clip(np.einsum("ij,ij->i", normal, to_cam), 0.0, None)  # keeps back-lit faces readable
        return self.ambient + (1 - self.ambient) * (0.75 * key + 0.25 * head)

    def _see_through(self, pixel, mat, normal, to_cam, point, albedo, color, depth):
        scene = self.scene
        idx = np.flatnonzero(mat > 0)
        w = scene.camera.width
        uv = np.stack([pixel[idx] % w, pixel[idx] // w], axis=1).astype(np.float64)
        d_b, seg_b, p_b = scene.cast_behind(uv)
        # what shows through: table texture or the part's colour, flatly lit (no normals cast)
        behind = np.empty((len(idx), 3), dtype=np.float32)
        behind[:] = _BACKGROUND_BOTTOM
        textured = np.isin(seg_b, list(self._textured))
        other = (seg_b > 0) & ~textured
        if other.any():
            behind[other] = 0.7 * self._seg_albedo(seg_b[other])
        if textured.any():
            flat = np.zeros((int(textured.sum()), 3), dtype=np.float32)
            behind[textured] = 0.9 * self._albedo(pixel[idx][textured], seg_b[textured], p_b[textured], flat)
        n, v = normal[idx], to_cam[idx]
        half = v + self._to_light(point[idx])[0]
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec = np.clip(np.einsum("ij,ij->i", n, half), 0.0, None) ** 60
        transparent = mat[idx] == 1
        out = color.copy()
        glass = 0.25 * color[idx] + 0.75 * behind
        refl = -v + 2 * np.einsum("ij,ij->i", n, v)[:, None] * n  # mirror direction of the view ray
        env = np.where(refl[:, 2:3] > 0, self._env_up, np.asarray(scene.scenario.table.color) ** 2.2) * 0.8
        metal = 0.35 * color[idx] + 0.65 * albedo[idx] * env
        out[idx] = np.where(transparent[:, None], glass, metal) + spec[:, None] * 0.9
        behind_full = depth.copy()
        behind_full.ravel()[pixel[idx]] = d_b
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
