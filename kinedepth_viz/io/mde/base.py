"""What every relative-depth model shares: the ``RelativeDepthModel`` protocol and Depth Anything V2's
official pre- and post-processing (``DepthAnythingV2.image2tensor`` / ``infer_image``, ``util/transform.py``):

1. RGB uint8 -> float, /255;
2. resize with cubic interpolation keeping the aspect ratio so that both sides are >= 518 and
   multiples of 14 (``Resize(518, 518, keep_aspect_ratio=True, ensure_multiple_of=14,
   resize_method='lower_bound')``); a model exported with fixed spatial axes is fed its own size;
3. normalise with the ImageNet mean/std, HWC -> CHW float32, batch of 1;
4. the network output (1, h, w) is resized bilinearly (``align_corners=True``, as the official
   ``F.interpolate`` call) back to the image size.

The output is affine-invariant disparity (larger = nearer), named ``depth_rel``.
"""

from __future__ import annotations

import time
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
INPUT_SIZE = 518
"""Target lower bound of the network input's sides (the official ``input_size``)."""
PATCH = 14
"""ViT patch size: the network input's sides must be multiples of it."""


@runtime_checkable
class RelativeDepthModel(Protocol):
    """Anything that maps an RGB image to relative depth (disparity, larger = nearer)."""

    @property
    def cache_key(self) -> str:
        """Short string identifying the model's weights (used as the cache folder name)."""
        ...

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (H, W) float32 relative depth."""
        ...


def official_input_size(height: int, width: int, *, target: int = INPUT_SIZE, multiple: int = PATCH) -> tuple[int, int]:
    """Network input size (h_in, w_in) for an image, per the official ``Resize`` rule.

    ``lower_bound`` with ``keep_aspect_ratio``: one scale ``max(target/h, target/w)`` for both sides,
    then each side rounded to the nearest multiple (numpy's round, half to even), and rounded up
    instead when rounding would fall below ``target``.

    Args:
        height: image height in pixels.
        width: image width in pixels.
        target: lower bound of both sides.
        multiple: both sides are multiples of it.

    Returns:
        (h_in, w_in) in pixels.
    """
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got {height}x{width}")
    scale = max(target / height, target / width)

    def constrain(x: float) -> int:
        y = int(np.round(x / multiple) * multiple)
        if y < target:
            y = int(np.ceil(x / multiple) * multiple)
        return y

    return constrain(scale * height), constrain(scale * width)


def official_preprocess(rgb: np.ndarray, h_in: int, w_in: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (1, 3, h_in, w_in) float32 network input, as the official ``image2tensor``.

    Args:
        rgb: the image.
        h_in: network input height (``official_input_size``, or a fixed-size model's own).
        w_in: network input width.

    Returns:
        The normalised input, C-contiguous.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    # Cubic resize overshoots, so it runs on floats (as the official code, after /255). float64 as
    # there: OpenCV's float32 cubic path differs by up to ~0.01 grey levels, for ~2 ms less at
    # 640x480. Scaling and normalisation are affine per channel and commute with the resize (its
    # weights sum to 1), so they are folded into one multiply-add after it.
    img = rgb.astype(np.float64)
    if (h_in, w_in) != rgb.shape[:2]:
        img = cv2.resize(img, (w_in, h_in), interpolation=cv2.INTER_CUBIC)
    std = np.asarray(IMAGENET_STD, dtype=np.float64)
    gain = 1.0 / (255.0 * std)
    offset = -np.asarray(IMAGENET_MEAN, dtype=np.float64) / std
    chw = np.empty((1, 3, h_in, w_in), dtype=np.float32)
    for c in range(3):
        chw[0, c] = img[:, :, c] * gain[c] + offset[c]
    return chw


def resize_align_corners(d: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize of a (h, w) map with ``align_corners=True`` (torch's F.interpolate).

    cv2.resize uses half-pixel centres (align_corners=False) and cv2.remap quantises the
    sub-pixel weights to 1/32, so neither reproduces the official postprocessing; this separable
    gather is exact and costs about as much.
    """
    h, w = d.shape
    if (h, w) == (height, width):
        return d.astype(np.float32, copy=True)

    def axis(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if n_out == 1 or n_in == 1:
            src = np.zeros(n_out, dtype=np.float64)
        else:
            src = np.arange(n_out, dtype=np.float64) * ((n_in - 1) / (n_out - 1))
        i0 = np.clip(np.floor(src).astype(np.intp), 0, max(n_in - 2, 0))
        i1 = np.minimum(i0 + 1, n_in - 1)
        return i0, i1, (src - i0).astype(np.float32)

    y0, y1, wy = axis(h, height)
    x0, x1, wx = axis(w, width)
    d = d.astype(np.float32, copy=False)
    rows = d[y0] * (1.0 - wy)[:, None] + d[y1] * wy[:, None]
    return rows[:, x0] * (1.0 - wx) + rows[:, x1] * wx


def timed_stages(model: Any, rgb: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    """Run a backend's ``preprocess`` -> ``infer`` -> ``postprocess`` on one image and time each stage.

    Returns:
        (relative depth at the image size, {"preprocess", "inference", "postprocess", "total"} in ms).
    """
    t0 = time.perf_counter()
    x = model.preprocess(rgb)
    t1 = time.perf_counter()
    out = model.infer(x)
    t2 = time.perf_counter()
    depth_rel = model.postprocess(out, rgb.shape[:2])
    t3 = time.perf_counter()
    ms = {"preprocess": t1 - t0, "inference": t2 - t1, "postprocess": t3 - t2, "total": t3 - t0}
    return depth_rel, {k: v * 1e3 for k, v in ms.items()}
