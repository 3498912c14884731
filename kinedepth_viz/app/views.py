"""Pixels for the app: point-cloud colours and the 2D views (RGB + keypoints, colour-mapped depth).

Fixed colour ranges (chosen once per session, ``colour_ranges``) keep colours comparable from frame to frame.
No viser here; everything returns uint8 numpy arrays.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

_LUT_CACHE: dict[int | str, np.ndarray] = {}
COLORMAP_IDS = {"turbo": cv2.COLORMAP_TURBO, "viridis": cv2.COLORMAP_VIRIDIS, "inferno": cv2.COLORMAP_INFERNO}
"""Colour-map names of ``config.COLORMAPS`` -> OpenCV ids ("grey" is the identity ramp)."""


def colormap_lut(colormap: int | str = cv2.COLORMAP_TURBO) -> np.ndarray:
    """(256, 3) uint8 RGB colours of an OpenCV colour map (its id, or a name of ``config.COLORMAPS``)."""
    if colormap not in _LUT_CACHE:
        if colormap == "grey":
            lut = np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, axis=1)
        else:
            cid = COLORMAP_IDS[colormap] if isinstance(colormap, str) else colormap
            lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cid)[:, 0][:, ::-1]
        _LUT_CACHE[colormap] = np.ascontiguousarray(lut)
    return _LUT_CACHE[colormap]


def _to_index(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    scale = np.float32(255.0 / max(hi - lo, 1e-12))
    v = np.asarray(values, dtype=np.float32) - np.float32(lo)  # one temporary, then in place
    v *= scale
    np.nan_to_num(v, copy=False, nan=0.0, posinf=255.0, neginf=0.0)  # NaN -> lo, +inf -> hi
    np.clip(v, 0, 255, out=v)
    return v.astype(np.uint8)


def map_colors(values: np.ndarray, lo: float, hi: float, colormap: int | str = cv2.COLORMAP_TURBO) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 RGB through a colour map over the fixed range [lo, hi]."""
    return np.take(colormap_lut(colormap), _to_index(values, lo, hi), axis=0)


def cloud_colors(
    mode: str,
    idx: np.ndarray,
    depth_m: np.ndarray,
    sigma_m: np.ndarray,
    gt_m: np.ndarray | None,
    rgb_flat: np.ndarray,
    ranges: dict[str, tuple[float, float]],
    colormap: int | str,
) -> np.ndarray:
    """(N, 3) uint8 colours of the cloud's points (``idx`` into the flattened maps) for a colour ``mode``.

    "depth", "sigma" and "error" (|depth - GT|; the image's colour when there is no GT) go through the
    colour map over ``ranges[mode]``; anything else is the image's colour.
    """
    if mode == "depth":
        return map_colors(np.take(depth_m.reshape(-1), idx), *ranges["depth"], colormap)
    if mode == "sigma":
        return map_colors(np.take(sigma_m.reshape(-1), idx), *ranges["sigma"], colormap)
    if mode == "error" and gt_m is not None:
        err = np.abs(np.take(depth_m.reshape(-1), idx) - np.take(gt_m.reshape(-1), idx))
        return map_colors(err, *ranges["error"], colormap)
    return np.take(rgb_flat, idx, axis=0)


def colormap_image(
    values: np.ndarray, lo: float, hi: float, *, colormap: int | str = cv2.COLORMAP_TURBO, width: int | None = None
) -> np.ndarray:
    """(H, W) values -> (H', W', 3) uint8 RGB, non-finite pixels black, resized to ``width``."""
    values = np.asarray(values, dtype=np.float32)
    if width is not None and values.shape[1] > width:
        h = max(1, round(values.shape[0] * width / values.shape[1]))
        values = cv2.resize(values, (width, h), interpolation=cv2.INTER_NEAREST)
    img = np.take(colormap_lut(colormap), _to_index(values, lo, hi), axis=0)
    img[~np.isfinite(values)] = 0
    return img


def rgb_with_keypoints(
    rgb: np.ndarray,
    uv_px: np.ndarray | None,
    visible: np.ndarray | None,
    *,
    width: int | None = None,
    rgb_scale: float = 1.0,
) -> np.ndarray:
    """The camera image with each keypoint drawn: green = used, grey = not visible.

    Args:
        rgb: (H, W, 3) uint8.
        uv_px: (M, 2) keypoint pixels of the full image, or None.
        visible: (M,) bool or None.
        width: resize so the image is at most this wide.
        rgb_scale: pixels of ``rgb`` per full-image pixel (``rgb`` may be a reduced copy).
    """
    img = np.ascontiguousarray(rgb)
    s = float(rgb_scale)
    if width is not None and img.shape[1] > width:
        s *= width / img.shape[1]
        img = cv2.resize(img, (width, max(1, round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    else:
        img = img.copy()
    if uv_px is None:
        return img
    vis = np.ones(len(uv_px), dtype=bool) if visible is None else np.asarray(visible, dtype=bool)
    radius = max(2, round(4 * max(s, 0.5)))
    for i, (uv, ok) in enumerate(zip(uv_px, vis)):
        if not np.all(np.isfinite(uv)):
            continue
        c = (int(round((uv[0] + 0.5) * s - 0.5)), int(round((uv[1] + 0.5) * s - 0.5)))
        color = (40, 220, 60) if ok else (150, 150, 150)
        cv2.circle(img, c, radius, color, thickness=-1 if ok else 1, lineType=cv2.LINE_AA)
        cv2.putText(
            img, str(i), (c[0] + radius + 1, c[1] - radius), cv2.FONT_HERSHEY_SIMPLEX, 0.35, color, 1, cv2.LINE_AA
        )
    return img


PERCENTILE_SAMPLES = 20_000
"""Depths the auto range's percentiles are taken over (an even subsample beyond it): a 2 % quantile of
20k samples is within ~0.2 % (binomial std sqrt(0.02 * 0.98 / 20k)) of the full map's, at a fraction of the sort."""

RANGE_SETTLE = 0.1
"""The auto range is kept until one of its ends moves by more than this fraction of its span."""


def depth_range(depth_m: np.ndarray, percentiles: tuple[float, float]) -> tuple[float, float]:
    """(lo, hi) percentiles of the finite positive depths of a map ((0, 1) if none; hi > lo)."""
    d = np.asarray(depth_m, dtype=np.float32).reshape(-1)
    d = d[np.isfinite(d) & (d > 0)]
    if not d.size:
        return 0.0, 1.0
    if d.size > PERCENTILE_SAMPLES:
        d = d[:: d.size // PERCENTILE_SAMPLES]
    lo, hi = (float(x) for x in np.percentile(d, percentiles))
    return lo, max(hi, lo + 1e-3)


def settled_range(
    previous: tuple[float, float] | None, new: tuple[float, float], *, settle: float = RANGE_SETTLE
) -> tuple[float, float]:
    """``previous`` while ``new`` is within ``settle`` of its span at both ends, else ``new``.

    Frame-to-frame percentile jitter would otherwise recolour the whole cloud and redraw the colour
    bar every frame; a real change (the arm reaching far, another scene) moves the range at once.
    """
    if previous is None:
        return new
    tol = settle * (previous[1] - previous[0])
    if abs(new[0] - previous[0]) > tol or abs(new[1] - previous[1]) > tol:
        return new
    return previous


def colour_bar(lo: float, hi: float, colormap: int | str, *, width: int = 320, height: int = 44) -> np.ndarray:
    """(height, width, 3) uint8: the colour ramp over [lo, hi] metres with five labelled ticks."""
    bar_h = height // 2
    ramp = np.take(colormap_lut(colormap), np.linspace(0, 255, width).astype(np.uint8), axis=0)
    img = np.full((height, width, 3), 255, np.uint8)
    img[:bar_h] = ramp[None]
    for k in range(5):
        x = int(round(k * (width - 1) / 4))
        cv2.line(img, (x, bar_h), (x, bar_h + 4), (0, 0, 0), 1)
        text = f"{lo + k * (hi - lo) / 4:.2f}" + (" m" if k == 4 else "")
        size = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.35, 1)[0][0]
        tx = min(max(x - size // 2, 0), width - size)
        cv2.putText(img, text, (tx, height - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    return img


FRUSTUM_IMAGE_WIDTH = 160
"""Width in pixels of the RGB thumbnail drawn in the camera frustum."""


def frustum_thumbnail(rgb: np.ndarray) -> np.ndarray:
    """The frame's RGB shrunk to ``FRUSTUM_IMAGE_WIDTH`` (aspect kept) for the camera frustum."""
    h, w = rgb.shape[:2]
    width = FRUSTUM_IMAGE_WIDTH
    return cv2.resize(rgb, (width, max(1, round(width * h / w))), interpolation=cv2.INTER_AREA)


def colour_ranges(frame: Any, camera: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """Fixed colour ranges (metric depth in metres, relative depth) of the views, from one frame: the
    99th GT percentile (without GT: 2.5 x the camera's distance from the base) and r's 1st-99th."""
    depth = (0.0, max(1.0, 2.5 * float(np.linalg.norm(camera.position_base))))
    if frame.depth_gt_m is not None:
        d = frame.depth_gt_m[np.isfinite(frame.depth_gt_m)]
        if d.size:
            depth = (0.0, float(np.percentile(d, 99)) * 1.05)
    r = np.asarray(frame.depth_rel, dtype=np.float64)
    r = r[np.isfinite(r)]
    lo, hi = (float(np.percentile(r, 1)), float(np.percentile(r, 99))) if r.size else (0.0, 1.0)
    return depth, (lo, hi if hi > lo else lo + 1.0)
