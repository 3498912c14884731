"""The package's limits on its inputs, in one place: each a constant and the check that enforces it.

Everything whose size an input decides is checked against these before memory is allocated for it:
an image's size (a camera, a scenario, a recording's ``meta.json`` and each frame file's header, read
before the file is decoded), the frames of a recording, scenario or benchmark trajectory, the
keypoints of one observation, and the covariances Σ0, Σt, Σo (variances beyond ``MAX_VARIANCE``
overflow a Kalman update in float64). Metadata values have ranges outside which they cannot describe
a camera or a depth image. The README's "Limits" section states the same numbers for users.

Every check raises ``LimitError`` (a ValueError) with one line naming what it checked and the limit.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

MAX_IMAGE_SIDE_PX = 8192
"""Largest image width or height, pixels."""
MAX_IMAGE_PIXELS = 4096 * 4096
"""Most pixels in one image (16 Mpx; 64 MiB per float32 map)."""
MIN_SIM_IMAGE_SIDE_PX = 16
"""Smallest image width or height the simulator renders (smaller leaves no task region to score)."""
MAX_FRAMES = 100_000
"""Most frames of one recording, scenario or benchmark trajectory (55 min at 30 fps)."""
MAX_KEYPOINTS = 16384
"""Most entries (keypoints, support-plane samples) in one observation, or keypoints in a spec; with a
scalar or diagonal Σo no estimator builds an M x M matrix, so memory grows linearly up to it."""
MAX_VARIANCE = 1e6
"""Largest magnitude of an entry of Σ0, Σt, Σo (variances, in β's or m² units)."""
DEPTH_UNIT_RANGE_M = (1e-6, 1.0)
"""Range of a recording's ``depth_gt_unit_m``, metres per ground-truth depth code."""
FPS_RANGE_HZ = (1e-3, 1000.0)
"""Range of a frame rate, Hz."""


class LimitError(ValueError):
    """A value outside one of the package's limits (one-line message naming it and the limit)."""


def check_image_size(width: int, height: int, what: str = "image", *, min_side: int = 1) -> None:
    """Each side in ``min_side``..``MAX_IMAGE_SIDE_PX`` and at most ``MAX_IMAGE_PIXELS`` pixels."""
    if not (min_side <= width <= MAX_IMAGE_SIDE_PX and min_side <= height <= MAX_IMAGE_SIDE_PX):
        raise LimitError(
            f"{what}: image size {width}x{height} px outside the limits (each side {min_side}..{MAX_IMAGE_SIDE_PX} px)"
        )
    if width * height > MAX_IMAGE_PIXELS:
        raise LimitError(
            f"{what}: image size {width}x{height} px = {width * height / 2**20:.1f} Mpx beyond the limit of "
            f"{MAX_IMAGE_PIXELS / 2**20:g} Mpx"
        )


def check_frame_count(n: int, what: str = "frames") -> None:
    """``n`` frames, at most ``MAX_FRAMES``."""
    if n > MAX_FRAMES:
        raise LimitError(f"{what}: {n} beyond the limit of {MAX_FRAMES} frames")


def check_keypoint_count(m: int, what: str = "observation") -> None:
    """``m`` keypoints, at most ``MAX_KEYPOINTS``."""
    if m > MAX_KEYPOINTS:
        raise LimitError(f"{what}: {m} keypoints beyond the limit of {MAX_KEYPOINTS}")


def check_variance(value: npt.ArrayLike, name: str) -> None:
    """Every entry of a covariance (scalar, diagonal or matrix) has magnitude <= ``MAX_VARIANCE``."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.size and not np.all(np.abs(arr) <= MAX_VARIANCE):  # NaN fails too
        worst = float(np.nanmax(np.abs(arr))) if not np.all(np.isnan(arr)) else float("nan")
        raise LimitError(f"{name}: entry {worst:.3g} beyond the limit |Σ| <= {MAX_VARIANCE:g}")


def check_range(value: float, bounds: tuple[float, float], name: str, unit: str = "") -> float:
    """``value`` as a float, finite and within ``bounds`` (inclusive)."""
    v = float(value)
    lo, hi = bounds
    if not (math.isfinite(v) and lo <= v <= hi):
        raise LimitError(f"{name}: {value!r} outside {lo:g}..{hi:g}{unit}")
    return v
