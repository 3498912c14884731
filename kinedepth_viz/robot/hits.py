"""What camera rays see: :class:`RayHits` (one render) and :class:`PartialHits` (a render as a kept frame plus
the pixels that changed).

``raycast.MeshScene.render_partial`` gives a :class:`PartialHits`: the hits of the parts at rest, cast once
and kept (``base``), and the hits of the pixels the moving parts may cover (``pixels``, ``hits``). Everything
outside ``pixels`` shows what ``base`` shows, so consumers can keep their own per-pixel work on ``base``
(``sim.scene.SimScene`` merges it with the room once, ``sim.render.Renderer`` shades it once) and redo only
``pixels`` per frame; :meth:`PartialHits.full` assembles the whole frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class RayHits:
    """What each pixel ray of one render sees (H', W' = image size divided by ``stride``).

    The shapes are those of ``MeshScene.render``; inside a :class:`PartialHits` the same fields hold one row per
    ray instead, (N,) and (N, 3) for N rays.
    """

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

    def read_only(self) -> RayHits:
        """The same hits with every array marked read-only (hits kept and shared between renders)."""
        for f in _ARRAYS:
            getattr(self, f).setflags(write=False)
        return self

    def rows(self, index: np.ndarray) -> RayHits:
        """The rows ``index`` (K,) of flat hits (one row per ray), as new arrays."""
        return dataclasses.replace(self, **{f: getattr(self, f)[index] for f in _ARRAYS})

    def flat(self) -> RayHits:
        """These hits with one row per ray (views of (H', W', ...) arrays, row-major)."""
        return dataclasses.replace(
            self, **{f: getattr(self, f).reshape((-1, *getattr(self, f).shape[2:])) for f in _ARRAYS}
        )


_ARRAYS = ("depth_m", "seg", "normal_base", "point_base", "part_index", "color", "uv_px")


@dataclasses.dataclass(frozen=True)
class PartialHits:
    """One render: a kept frame (``base``) and the new hits of the pixels that may differ from it."""

    base: RayHits
    """Flat hits (one row per pixel, row-major) of the parts at rest. Kept between renders (the same object
    while they and the camera stay): read-only."""
    shape: tuple[int, int]
    """(H', W') of the frame."""
    pixels: np.ndarray
    """(K,) int64 sorted flat pixel indices whose hits are in ``hits``; every other pixel shows ``base``."""
    hits: RayHits
    """Flat hits (K rows) of ``pixels``: ``base`` there, or a moving part nearer than it."""

    def image(self, field: str) -> np.ndarray:
        """One field of :class:`RayHits` (e.g. ``"depth_m"``) for the whole frame, (H', W', ...) (a new array)."""
        a = getattr(self.base, field).copy()
        a[self.pixels] = getattr(self.hits, field)
        return a.reshape((*self.shape, *a.shape[1:]))

    def full(self) -> RayHits:
        """The whole frame as (H', W', ...) arrays (new arrays): ``base`` with ``pixels`` replaced."""
        return RayHits(**{f: self.image(f) for f in _ARRAYS}, part_names=self.hits.part_names)

    def rows(self, index: np.ndarray) -> RayHits:
        """Flat hits of the pixels ``index`` (sorted flat indices that include ``pixels``), as new arrays."""
        return dataclasses.replace(self.base, **self.columns(index, _ARRAYS))

    def columns(self, index: np.ndarray, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
        """Some fields of :meth:`rows` (field name -> new array), for a consumer that reads only those."""
        at = np.searchsorted(index, self.pixels)
        out = {}
        for f in fields:
            out[f] = getattr(self.base, f)[index]
            out[f][at] = getattr(self.hits, f)
        return out
