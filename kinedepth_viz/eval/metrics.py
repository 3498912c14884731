"""Metrics of metric depth against ground truth, and the per-frame oracles they are compared with.

Where it sits: after ``pipeline.metric_depth`` (DESIGN.md, "Data flow"), for sources that carry a
ground-truth depth image. Two metrics follow the paper's Table "traj_comparison":

- **keypoint error** (per keypoint γ^i): |Ẑ(γ^i) - Z_gt(γ^i)|, both read at the keypoint pixel of
  the depth images ("using the depth image as ground truth at the pixel coordinates γ^i"). Both are
  read at the *nearest* pixel: bilinear interpolation across the silhouette of the arm would mix
  arm and background into a depth that exists nowhere. Keypoints that are not visible (outside the
  image or self-occluded per the Observation) are skipped, since there the GT pixel shows another
  surface than the keypoint.
- **overall scene error**: mean |Ẑ - Z_gt| over the **task-space region**: the pixels whose GT depth
  back-projects (``PinholeCamera.backproject``) to a base-frame point inside an axis-aligned box
  (``TaskRegion``). The default box is the default simulated table (x in [-0.3, 1.0] m, y in
  [-0.6, 0.6] m, from 1 cm below its top z = 0 up to z = 1.2 m, above the Panda's reach), so it
  holds the robot, the table top and the objects on it and excludes floor, walls and sky.
  Pixels where the prediction is not finite count as missing (reported as ``coverage``), not as
  zero error.

Oracles see the GT of the frame they are scored on (upper bounds, not methods): the least-squares
2nd-order polynomial of metric depth in r on the region (``oracle_poly2``), and the least-squares
scale and shift in disparity 1/Z = a r + b (``oracle_affine``, the MiDaS alignment).

``evaluation`` runs these over a recording (the CLI's ``eval`` and ``fit-table``) and
re-exports every name defined here.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from ..core.camera import PinholeCamera
from ..core.regressors.registry import get_regressor

__all__ = [
    "TaskRegion",
    "box_masks",
    "fit_percent",
    "keypoint_abs_errors",
    "oracle_beta",
    "oracle_depth",
    "r_squared",
    "sample_nearest",
    "scene_abs_error",
]


@dataclasses.dataclass(frozen=True)
class TaskRegion:
    """An axis-aligned box in the robot base frame: the task space of the scene error."""

    lower_base: tuple[float, float, float] = (-0.3, -0.6, -0.01)
    """(3,) minimum corner [x, y, z] in metres (base frame)."""
    upper_base: tuple[float, float, float] = (1.0, 0.6, 1.2)
    """(3,) maximum corner [x, y, z] in metres (base frame)."""

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower_base, dtype=np.float64)
        hi = np.asarray(self.upper_base, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
            raise ValueError(f"region corners must be 3 finite numbers, got {self.lower_base}, {self.upper_base}")
        if not np.all(hi > lo):
            raise ValueError(f"region upper corner {self.upper_base} must exceed lower corner {self.lower_base}")
        object.__setattr__(self, "lower_base", tuple(float(x) for x in lo))
        object.__setattr__(self, "upper_base", tuple(float(x) for x in hi))

    def contains(self, p_base: npt.ArrayLike) -> np.ndarray:
        """(N,) bool: points (N, 3) inside the closed box (NaN points are outside)."""
        p = np.asarray(p_base, dtype=np.float64).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            return np.all((p >= self.lower_base) & (p <= self.upper_base), axis=1)

    def mask(self, camera: PinholeCamera, depth_gt_m: npt.ArrayLike) -> np.ndarray:
        """(H, W) bool: pixels with finite positive GT depth whose 3D point lies in the box."""
        return box_masks(camera, depth_gt_m, [self])[0]


def box_masks(camera: PinholeCamera, depth_gt_m: npt.ArrayLike, boxes: Sequence[TaskRegion]) -> list[np.ndarray]:
    """``TaskRegion.mask`` of each box, from one back-projection of the GT depth."""
    gt = np.asarray(depth_gt_m, dtype=np.float64)
    if gt.shape != (camera.height, camera.width):
        raise ValueError(f"GT depth shape {gt.shape} != camera size {(camera.height, camera.width)}")
    ok = np.isfinite(gt) & (gt > 0)
    rows, cols = np.nonzero(ok)
    uv = np.stack([cols, rows], axis=1).astype(np.float64)
    points = camera.backproject(uv, gt[rows, cols])
    out = []
    for box in boxes:
        m = np.zeros(gt.shape, dtype=bool)
        m[rows, cols] = box.contains(points)
        out.append(m)
    return out


# ------------------------------------------------------------------------------- metrics
def sample_nearest(img: npt.ArrayLike, uv_px: npt.ArrayLike) -> np.ndarray:
    """Values of an (H, W) image at the pixels nearest to (M, 2) ``uv_px``; NaN outside the image.

    Pixel (0, 0) is the centre of the top-left pixel, so the nearest pixel is ``round(u), round(v)``.
    """
    a = np.asarray(img)  # sampled first, converted after: a float64 copy of a 640x480 map costs ~0.5 ms
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    out = np.full(uv.shape[0], np.nan)
    with np.errstate(invalid="ignore"):
        col = np.floor(uv[:, 0] + 0.5)
        row = np.floor(uv[:, 1] + 0.5)
        ok = np.isfinite(uv).all(axis=1) & (col >= 0) & (col < a.shape[1]) & (row >= 0) & (row < a.shape[0])
    out[ok] = a[row[ok].astype(np.int64), col[ok].astype(np.int64)].astype(np.float64)
    return out


def keypoint_abs_errors(
    depth_pred_m: npt.ArrayLike, depth_gt_m: npt.ArrayLike, uv_px: npt.ArrayLike, visible: npt.ArrayLike | None = None
) -> np.ndarray:
    """(M,) |Ẑ(γ^i) - Z_gt(γ^i)| at the nearest pixel of each keypoint (paper Table traj_comparison).

    Args:
        depth_pred_m: (H, W) predicted metric depth.
        depth_gt_m: (H, W) ground-truth metric depth (inf/NaN where nothing).
        uv_px: (M, 2) keypoint pixels γ^i.
        visible: optional (M,) bool; invisible keypoints give NaN.

    Returns:
        (M,) float64 absolute errors in metres; NaN where invisible, outside the image, or either
        depth is not finite.
    """
    pred = np.asarray(depth_pred_m)
    gt = np.asarray(depth_gt_m)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise ValueError(f"prediction {pred.shape} and GT {gt.shape} must be the same (H, W)")
    with np.errstate(invalid="ignore"):  # inf - inf where both images show nothing
        err = np.abs(sample_nearest(pred, uv_px) - sample_nearest(gt, uv_px))
    if visible is not None:
        vis = np.asarray(visible, dtype=bool).reshape(-1)
        if vis.shape != err.shape:
            raise ValueError(f"visible has shape {vis.shape}, expected {err.shape}")
        err[~vis] = np.nan
    err[~np.isfinite(err)] = np.nan
    return err


def scene_abs_error(depth_pred_m: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike) -> tuple[float, float]:
    """Mean absolute depth error over a region, and the fraction of it the prediction covers.

    Args:
        depth_pred_m: (H, W) predicted metric depth (non-finite = no prediction).
        depth_gt_m: (H, W) ground truth.
        mask: (H, W) bool region (e.g. ``TaskRegion.mask``); pixels with non-finite GT are dropped.

    Returns:
        (mae_m, coverage): mean |Ẑ - Z_gt| over region pixels with a finite prediction (NaN if
        none), and that pixel count divided by the region's.
    """
    pred = np.asarray(depth_pred_m, dtype=np.float64)
    gt = np.asarray(depth_gt_m, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    if not (pred.shape == gt.shape == m.shape):
        raise ValueError(f"shapes differ: prediction {pred.shape}, GT {gt.shape}, mask {m.shape}")
    region = m & np.isfinite(gt)
    n = int(region.sum())
    if n == 0:
        return float("nan"), 0.0
    used = region & np.isfinite(pred)
    if not used.any():
        return float("nan"), 0.0
    return float(np.mean(np.abs(pred[used] - gt[used]))), float(used.sum() / n)


def r_squared(pred: npt.ArrayLike, truth: npt.ArrayLike) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot over the finite pairs (NaN if < 2)."""
    p = np.asarray(pred, dtype=np.float64).ravel()
    t = np.asarray(truth, dtype=np.float64).ravel()
    ok = np.isfinite(p) & np.isfinite(t)
    if ok.sum() < 2:
        return float("nan")
    p, t = p[ok], t[ok]
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    if ss_tot == 0.0:
        return float("nan")
    return 1.0 - float(np.sum((t - p) ** 2)) / ss_tot


# ------------------------------------------------------------------------------- oracles


def masked_samples(
    depth_rel: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    rel = np.asarray(depth_rel, dtype=np.float64)
    gt = np.asarray(depth_gt_m, dtype=np.float64)
    m = np.asarray(mask, dtype=bool) & np.isfinite(rel) & np.isfinite(gt) & (gt > 0)
    return rel[m], gt[m]


def oracle_beta(
    depth_rel: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike, family: str = "poly2"
) -> np.ndarray:
    """β of ``family`` fitted by least squares to (r, Z_gt) of the region's pixels.

    poly2: least squares in depth (the best 2nd-order polynomial in the L2 sense); inverse_affine:
    least squares in disparity 1/Z = a r + b (``InverseAffineRegressor.fit``).
    """
    r, z = masked_samples(depth_rel, depth_gt_m, mask)
    return get_regressor(family).fit(r, z)


def oracle_depth(
    depth_rel: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike, family: str = "poly2"
) -> tuple[np.ndarray, np.ndarray]:
    """The oracle's metric depth map (H, W) (β applied to every pixel) and its β."""
    beta = oracle_beta(depth_rel, depth_gt_m, mask, family)
    return get_regressor(family).apply(np.asarray(depth_rel, dtype=np.float64), beta), beta


def fit_percent(rel: npt.ArrayLike, depth_m: npt.ArrayLike, family: str) -> tuple[float, np.ndarray]:
    """Fit percentage of the paper's curve-fit table: 100 R² of Z = f(r, β̂), β̂ least squares.

    Returns:
        (percent, beta). NaN percent if the fit fails (e.g. too few samples, no convergence).
    """
    reg = get_regressor(family)
    r = np.asarray(rel, dtype=np.float64).ravel()
    z = np.asarray(depth_m, dtype=np.float64).ravel()
    try:
        with warnings.catch_warnings():  # a poorly conditioned fit shows in its percentage
            warnings.simplefilter("ignore", np.exceptions.RankWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            beta = reg.fit(r, z)
    except (ValueError, RuntimeError, np.linalg.LinAlgError):
        return float("nan"), np.full(reg.num_params, np.nan)
    with np.errstate(all="ignore"):
        pred = reg.apply(r, beta)
    return 100.0 * r_squared(pred, z), beta


def aligned_abs_rel(
    depth_rel: np.ndarray, depth_gt_m: np.ndarray, mask: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """MiDaS-style evaluation: least-squares scale and shift in disparity, then AbsRel in depth.

    Args:
        depth_rel: (H, W) relative disparity.
        depth_gt_m: (H, W) ground truth depth (inf = no surface, excluded).
        mask: optional (H, W) bool, pixels to evaluate.

    Returns:
        abs_rel: mean |Z_pred - Z| / Z over the evaluated pixels.
        depth_pred_m: (H, W) float64 aligned depth (NaN outside the evaluated pixels).
    """
    z = np.asarray(depth_gt_m, dtype=np.float64)
    valid = np.isfinite(z) & (z > 0)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    r = np.asarray(depth_rel, dtype=np.float64)[valid]
    A = np.stack([r, np.ones_like(r)], axis=1)
    (s, t), *_ = np.linalg.lstsq(A, 1.0 / z[valid], rcond=None)
    # As in the MiDaS evaluation, clamp the aligned disparity so a near-zero value cannot explode.
    disp = np.maximum(s * r + t, 1.0 / (10.0 * z[valid].max()))
    pred = np.full(z.shape, np.nan)
    pred[valid] = 1.0 / disp
    return float(np.mean(np.abs(pred[valid] - z[valid]) / z[valid])), pred
