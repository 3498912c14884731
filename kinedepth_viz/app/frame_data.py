"""What a replay session hands out per frame: the estimator-independent ``FrameCache`` a whole-recording
re-run reuses (``frame_cache`` computes it), and the ``FrameResult`` the app draws."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..core.anchoring import AnchorFit
from ..core.types import BetaEstimate, Frame, Observation
from ..eval.metrics import TaskRegion, sample_nearest
from .pixels import RayGrid, keypoint_error, metric_maps, region_samples

SCENE_STRIDE = 8
"""Pixel stride of the cached (rel, GT) samples used for the scene error of whole-recording re-runs."""


@dataclasses.dataclass(frozen=True)
class FrameCache:
    """What one frame contributes to a whole-recording re-run (estimator-independent)."""

    obs: Observation
    """The frame's keypoint observation."""
    gt_at_kp_m: np.ndarray | None
    """(M,) ground-truth depth at the keypoint pixels (NaN outside / not visible), if GT exists."""
    rel_at_kp: np.ndarray | None
    """(M,) float32 relative depth at the pixel nearest each γ^i (``sample_nearest``); None: no pixels."""
    rel_sub: np.ndarray
    """(K,) relative depth at a strided pixel subset with finite GT (or all, without GT)."""
    gt_sub_m: np.ndarray | None
    """(K,) ground-truth depth at those pixels, if GT exists."""
    kp_base: np.ndarray | None = None
    """(M, 3) keypoints at their kinematic positions (FK), base frame; None: compute when needed."""
    anchor_rel: np.ndarray | None = None
    """(h, w) relative depth on the static-scene anchoring grid (``anchor.AnchorInputs.grid``)."""
    q: np.ndarray | None = None
    """(J,) the frame's joint angles (the robot's silhouette for the anchoring)."""
    camera: Any = None
    """The frame's ``PinholeCamera``."""


STAGES: tuple[str, ...] = ("read", "observe", "estimate", "depth", "cloud", "rest")
"""Stages of ``ReplaySession.result``: frame read, observations, estimator step, metric depth and σ, the cloud
(points, colours, GT/baseline clouds), the rest (keypoints, errors, picks, the second method). The app adds
"images" (2D views, compute thread) and "send" (assigning to viser, loop thread)."""


@dataclasses.dataclass(frozen=True)
class FrameResult:
    """Everything the app shows for one frame."""

    index: int
    t: float
    q: np.ndarray
    """(J,) joint angles, actuated order."""
    rgb: np.ndarray
    """(h, w, 3) uint8 camera image for the 2D panel, at most ``reader.PANEL_WIDTH`` wide."""
    rgb_scale: float
    """Pixels of ``rgb`` per image pixel (a keypoint at image pixel u is drawn at about u * rgb_scale)."""
    obs: Observation
    estimate: BetaEstimate | None
    """None when the estimator failed on this frame."""
    stride: int
    """Pixel stride of the maps below (and of the cloud) relative to the full image."""
    depth_rel: np.ndarray
    """(H', W') float32 relative depth, every ``stride``-th pixel."""
    depth_m: np.ndarray
    """(H', W') float32 metric depth from β (NaN where the regressor is undefined)."""
    sigma_m: np.ndarray
    """(H', W') float32 predicted std of ``depth_m``."""
    depth_gt_m: np.ndarray | None
    """(H', W') float32 ground truth, if known."""
    cloud_points: np.ndarray
    """(N, 3) float32 metric point cloud, base frame, N <= ``DisplayConfig.max_points``."""
    cloud_colors: np.ndarray
    """(N, 3) uint8 colours in the chosen mode."""
    gt_points: np.ndarray | None
    gt_colors: np.ndarray | None
    baseline_points: np.ndarray | None
    """(N', 3) float32 cloud of the per-frame affine baseline, if requested."""
    kp_kinematic: np.ndarray
    """(M, 3) keypoints at their kinematic positions (FK), base frame."""
    kp_estimated: np.ndarray
    """(M, 3) keypoints back-projected with the estimated metric depth (NaN where unknown)."""
    kp_error_m: np.ndarray | None
    """(M,) |Z(γ^i) - GT(γ^i)| (NaN where unknown); None without GT."""
    scene_error_m: float | None
    """Mean |Z - GT| over the task-space region (``eval.metrics.TaskRegion``), the cached
    ``SCENE_STRIDE`` samples (as the re-run's plot); None without GT."""
    compute_s: float
    """Seconds spent computing this result."""
    plane_points: np.ndarray | None = None
    """(N, 3) float32 base-frame support-plane samples the estimator observed (keypoints+plane only)."""
    anchor: AnchorFit | None = None
    """This frame's alignment to the static reference (anchoring on), None otherwise."""
    cloud_index: np.ndarray | None = None
    """(N,) flat indices of the cloud's points into the strided maps (a picked point -> its pixel)."""
    depth_range_m: tuple[float, float] = (0.0, 3.0)
    """The depth colour range this frame was drawn with (auto percentiles or the user's min/max)."""
    readouts: tuple[Any, ...] = ()
    """``readout.PixelReadout`` (None: no depth here) of each pick of the display, re-lifted with this frame's β."""
    distance: Any = None
    """``readout.Distance`` between the two picks (ruler mode, both with depth), else None."""
    second_method: str | None = None
    """Side by side: the second method's name (None: off, or it cannot run; see ``second_error``)."""
    second_estimate: Any = None
    """Its β (``BetaEstimate``) after this frame, None before its first good step."""
    second_points: np.ndarray | None = None
    """(N, 3) float32 its metric cloud (same pixels and cuts as the first's)."""
    second_kp_error_m: np.ndarray | None = None
    second_scene_error_m: float | None = None
    second_error: str | None = None
    """Why the second method does not run (one line), else None."""
    stages: dict[str, float] = dataclasses.field(default_factory=dict)
    """Seconds per stage of ``STAGES`` spent computing this result."""


def frame_cache(frame: Frame, projector: Any, grid: RayGrid, region: TaskRegion, anchor_inputs: Any) -> FrameCache:
    """Frame ``frame``'s ``FrameCache``: its keypoint observation (``projector``), the GT at the keypoints
    and the (rel, GT) samples of the task region every ``SCENE_STRIDE`` pixels, its anchoring grid."""
    obs = projector.observe(frame.q, frame.camera, frame.depth_rel)
    rel = np.asarray(frame.depth_rel, dtype=np.float32)
    gt_kp = gt_sub = None
    if frame.depth_gt_m is not None:
        gt_kp = sample_nearest(frame.depth_gt_m, obs.uv_px) if obs.uv_px is not None else None
        r, c = region_samples(grid, frame.depth_gt_m, SCENE_STRIDE, region)
        rel_sub, gt_sub = rel[r, c], np.asarray(frame.depth_gt_m, dtype=np.float32)[r, c]
    else:
        rel_sub = rel[::SCENE_STRIDE, ::SCENE_STRIDE]
    return FrameCache(
        obs=obs,
        gt_at_kp_m=gt_kp,
        rel_at_kp=None if obs.uv_px is None else sample_nearest(rel, obs.uv_px),
        rel_sub=rel_sub.ravel(),
        gt_sub_m=gt_sub,
        kp_base=projector.keypoints_base(frame.q),
        anchor_rel=anchor_inputs.grid(frame.depth_rel),
        q=np.asarray(frame.q),
        camera=frame.camera,
    )


def keypoint_depths(cache: FrameCache, estimate: BetaEstimate | None) -> np.ndarray:
    """(M,) float64 metric depth at the pixel nearest each γ^i with ``estimate`` (NaN where unknown)."""
    r = cache.rel_at_kp
    if r is None:
        return np.full(len(cache.obs.visible), np.nan)
    return metric_maps(r.reshape(1, -1), estimate)[0].ravel().astype(np.float64)


def cached_errors(cache: FrameCache, z_kp: np.ndarray, estimate: BetaEstimate | None) -> tuple[Any, Any]:
    """(keypoint errors (M,), scene error) of ``estimate`` on the frame's cached GT samples (None without GT):
    the same pixels as the re-run's plots, no GT decode."""
    kp_err = scene_err = None
    if cache.gt_at_kp_m is not None:
        kp_err = keypoint_error(z_kp, cache.gt_at_kp_m, cache.obs.visible)
    if cache.gt_sub_m is not None:
        zs = metric_maps(cache.rel_sub.reshape(1, -1), estimate)[0].ravel()  # metric_depth wants a 2D map
        with np.errstate(invalid="ignore"):
            e = np.abs(zs - cache.gt_sub_m)
        e = e[np.isfinite(e)]
        scene_err = float(e.mean()) if e.size else float("nan")
    return kp_err, scene_err
