"""Per-pixel helpers of the replay core: metric depth maps, cached base-frame rays, the no-surface mask,
error samples.

No viser here. ``RayGrid`` back-projects a depth map sampled every ``stride``-th pixel with rays
computed once per recording (the camera is fixed); ``metric_maps`` gives metric depth and σ from β.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.pipeline import metric_depth
from ..core.types import BetaEstimate
from ..eval.metrics import TaskRegion


def keypoint_error(depth_at_kp_m: np.ndarray, gt_at_kp_m: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(M,) |Ẑ(γ^i) - Z_gt(γ^i)| from values already sampled at the keypoint pixels.

    The same metric as ``eval.metrics.keypoint_abs_errors`` (paper Table I columns γ^i), NaN where a
    keypoint is not visible or either depth is not finite.
    """
    with np.errstate(invalid="ignore"):
        err = np.abs(np.asarray(depth_at_kp_m, dtype=np.float64) - gt_at_kp_m)
    return np.where(visible & np.isfinite(err), err, np.nan)


class RayGrid:
    """Per-pixel ray directions in the base frame for a fixed camera, cached per stride.

    ``PinholeCamera.depth_to_points`` recomputes K⁻¹ rays for every call; the recording's camera is
    fixed, so the app computes them once (with ``rays_cam``) and back-projects by one multiply-add:
    p_base = R_base_cam (z ray) + t = z (R_base_cam ray) + t.
    """

    def __init__(self, camera: Any) -> None:
        self._camera = camera
        self._dirs: dict[int, np.ndarray] = {}
        self._t = camera.T_base_cam[:3, 3].astype(np.float32)

    def dirs(self, stride: int) -> np.ndarray:
        """(H', W', 3) float32 base-frame directions with camera z = 1."""
        if stride not in self._dirs:
            grid = self._camera.pixel_grid(stride)
            rays = self._camera.rays_cam(grid.reshape(-1, 2)) @ self._camera.T_base_cam[:3, :3].T
            self._dirs[stride] = rays.reshape(grid.shape[0], grid.shape[1], 3).astype(np.float32)
        return self._dirs[stride]

    def points_flat(
        self, depth_m: np.ndarray, stride: int, *, max_depth_m: float = math.inf, valid: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Back-project a depth map already sampled at every ``stride``-th pixel.

        Args:
            depth_m: (H', W') = ``full[::stride, ::stride]``; non-finite or <= 0 pixels are dropped.
            max_depth_m: pixels deeper than this (camera z) are dropped too.
            valid: (H', W') bool, False drops the pixel too.

        Returns:
            p_base (N, 3) float32 and the kept pixels' flat indices (N,) into ``depth_m``.
        """
        dirs = self.dirs(stride)
        d = np.asarray(depth_m, dtype=np.float32)
        if d.shape != dirs.shape[:2]:
            raise ValueError(f"depth map {d.shape} does not match the stride-{stride} grid {dirs.shape[:2]}")
        with np.errstate(invalid="ignore"):
            keep = (d > 0) & (d <= max_depth_m) if math.isfinite(max_depth_m) else np.isfinite(d) & (d > 0)
        if valid is not None:
            keep &= valid
        idx = np.flatnonzero(keep)
        # np.take on flat arrays: ~3x faster than fancy indexing with (rows, cols) at 77k points.
        p = np.take(dirs.reshape(-1, 3), idx, axis=0)
        p *= np.take(d.reshape(-1), idx)[:, None]
        p += self._t
        return p, idx

    def points(
        self, depth_m: np.ndarray, stride: int, *, max_depth_m: float = math.inf
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``points_flat`` with (rows, cols) indices into ``depth_m`` instead of flat ones."""
        p, idx = self.points_flat(depth_m, stride, max_depth_m=max_depth_m)
        rows, cols = np.divmod(idx, np.asarray(depth_m).shape[1])
        return p, rows, cols


REL_FLOOR_FRACTION = 0.005
"""Pixels within this fraction of the frame's relative-depth range above its minimum are "floor"."""


def rel_above_floor(rel: np.ndarray) -> np.ndarray:
    """(H, W) bool: False where the relative depth sits at its per-frame minimum (the far limit).

    A depth model gives pixels with no surface in range (background, sky) its smallest disparity,
    the same value for all of them (the simulated model does exactly this; its value changes from
    frame to frame with the affine ambiguity). The regressor maps that floor to one depth, a flat
    wall of points that can sit inside the table's depth range, where no depth cut removes it.
    """
    r = np.asarray(rel, dtype=np.float32)
    lo, hi = float(np.nanmin(r)), float(np.nanmax(r))
    with np.errstate(invalid="ignore"):
        return r > lo + REL_FLOOR_FRACTION * max(hi - lo, 1e-12)


def region_samples(
    grid: RayGrid, depth_gt_m: np.ndarray, stride: int, region: TaskRegion
) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution (rows, cols) of every ``stride``-th pixel whose GT point lies in the task-space region."""
    p, rows, cols = grid.points(np.asarray(depth_gt_m)[::stride, ::stride], stride)
    keep = region.contains(p)
    return rows[keep] * stride, cols[keep] * stride


def metric_maps(rel: np.ndarray, estimate: BetaEstimate | None) -> tuple[np.ndarray, np.ndarray]:
    """(depth_m, sigma_m) float32 maps of ``rel`` (NaN everywhere without an estimate)."""
    if estimate is None:
        nan = np.full(rel.shape, np.nan, np.float32)
        return nan, nan.copy()
    depth_m, sigma_m = metric_depth(rel, estimate)
    return np.asarray(depth_m, dtype=np.float32), np.asarray(sigma_m, dtype=np.float32)
