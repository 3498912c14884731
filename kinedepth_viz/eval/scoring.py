"""The one per-frame scoring loop: step every estimator through a sequence of frames, fit the oracles,
score every prediction against the ground truth.

Used by ``benchmark.run_trajectory`` (simulated frames, every frame scored) and
``recording_eval.evaluate_recording`` (a recording's frames, the first ``skip_frames`` stepped but not
scored). Per scored frame and method: the keypoint error |Ẑ(γ^i) - Z_gt(γ^i)| at the M keypoints
(``metrics.keypoint_abs_errors``), the predicted depth there, and the scene error and coverage over the
``TaskRegion`` (``metrics.scene_abs_error``); the same error over the regions of ``parts.REGIONS``
(robot, table and objects pixels of the task region and room pixels of the image, by the frame's
segmentation; task-region pixels inside and
outside the depth span of the visible keypoints; the ``parts.WORKSPACE`` box); and the estimator's NIS
yᵀ S⁻¹ y with its n (``BetaEstimate.nis`` / ``num_used``) where it ran a Kalman update. The aggregation
over frames belongs to the callers (``summary``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from .metrics import TaskRegion, box_masks, keypoint_abs_errors, oracle_depth, sample_nearest, scene_abs_error
from .parts import REGIONS, WORKSPACE, part_masks, span_masks

__all__ = ["FrameSnapshot", "MethodTrace", "Scores", "score_frames"]


@dataclasses.dataclass(frozen=True)
class MethodTrace:
    """One method's scores on each scored frame (NaN where nothing could be scored)."""

    scene_error_m: np.ndarray
    """(T,) float64: mean |Ẑ - Z_gt| over the frame's task-region pixels, metres."""
    coverage: np.ndarray
    """(T,) float64: fraction of the task-region pixels with a finite prediction."""
    keypoint_error_m: np.ndarray
    """(T, M) float64: |Ẑ - Z_gt| at each keypoint pixel where the keypoint is visible, metres."""
    keypoint_pred_m: np.ndarray
    """(T, M) float64: the predicted depth at each visible keypoint's pixel, metres."""
    seconds: float
    """Time spent predicting (estimator step + metric-depth map, or the oracle's fit), seconds."""
    predicted_frames: int
    """Frames it predicted: every stepped frame for an estimator, the scored ones for an oracle."""
    final_beta: tuple[float, ...] | None
    """Regressor parameters of its last prediction (None: an oracle that never had pixels to fit)."""
    region_error_m: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Region of ``parts.REGIONS`` -> (T,) mean |Ẑ - Z_gt| over its pixels, metres (NaN: no pixels, or
    the parts without a segmentation)."""
    nis: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    """(T,) NIS yᵀ S⁻¹ y of the frame's Kalman update (NaN: no update, or an estimator without one)."""
    nis_dof: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(T,) n, the keypoints that entered that update (0 where no NIS)."""


@dataclasses.dataclass(frozen=True)
class FrameSnapshot:
    """What the loop saw on one frame (the benchmark's correlation figure is drawn from it)."""

    frame: Any
    """The frame (``depth_rel``, ``depth_gt_m``, ``camera``, ``index``)."""
    mask: np.ndarray
    """(H, W) bool: the frame's task-region pixels."""
    sources: dict[str, Any]
    """Observation source name -> the frame's ``Observation``."""
    betas: dict[str, tuple[str, list[float]]]
    """Method -> (regressor family, β) of its prediction on this frame, in scoring order."""


@dataclasses.dataclass(frozen=True)
class Scores:
    """The loop's output: per-frame scores of every method over the scored frames."""

    frames: int
    """Frames stepped."""
    scored_frames: int
    """Frames scored (T): the frames after ``skip_frames``."""
    keypoint_gt_m: np.ndarray
    """(T, M) float64: the GT depth at each visible keypoint's pixel, metres (NaN: not visible)."""
    methods: dict[str, MethodTrace]
    """Estimators in the order given, then the oracles."""
    snapshot: FrameSnapshot | None
    """The frame asked for by ``snapshot_at`` (None if not asked or not reached)."""
    region_pixels: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Region of ``parts.REGIONS`` (and ``"task"``, the task region) -> (T,) its pixels with finite GT,
    as a fraction of the image's pixels."""


def score_frames(
    frames: Iterable[Any],
    observer: Any,
    estimators: Mapping[str, tuple[Any, str]],
    *,
    num_keypoints: int,
    oracles: Mapping[str, str] | None = None,
    region: TaskRegion | None = None,
    skip_frames: int = 0,
    snapshot_at: int | None = None,
    seg_parts: Mapping[int, str] | None = None,
    workspace: TaskRegion | None = None,
) -> Scores:
    """Reset every estimator, step it through ``frames`` and score each frame from ``skip_frames`` on.

    Args:
        frames: the frames in order (``q``, ``camera``, ``depth_rel``, ``depth_gt_m``).
        observer: ``observe.sources.ObservationSources`` giving each frame's observations.
        estimators: method name -> (estimator, the observation source it steps on).
        num_keypoints: M, the keypoints scored (those of ``observer``'s ``keypoints`` source).
        oracles: oracle name -> regressor family fitted to each scored frame's own GT (default: none).
        region: task-space box of the scene error (default ``TaskRegion()``).
        skip_frames: leading frames stepped but not scored (the online estimators' warm-up).
        snapshot_at: the 0-based position in ``frames`` of a scored frame to keep as ``Scores.snapshot``.
        seg_parts: segmentation id -> part (``parts.seg_parts``); None, or a frame without ``seg``:
            the parts' errors are NaN.
        workspace: the workspace box (default ``parts.WORKSPACE``).

    Returns:
        ``Scores``, arrays over the scored frames.
    """
    from ..core.pipeline import metric_depth

    oracles = {} if oracles is None else dict(oracles)
    region = TaskRegion() if region is None else region
    workspace = WORKSPACE if workspace is None else workspace
    names = [*estimators, *oracles]
    for est, _ in estimators.values():
        est.reset()
    scene: dict[str, list[float]] = {m: [] for m in names}
    cover: dict[str, list[float]] = {m: [] for m in names}
    kp_err: dict[str, list[np.ndarray]] = {m: [] for m in names}
    kp_pred: dict[str, list[np.ndarray]] = {m: [] for m in names}
    kp_gt: list[np.ndarray] = []
    reg_err: dict[str, dict[str, list[float]]] = {m: {r: [] for r in REGIONS} for m in names}
    reg_px: dict[str, list[float]] = {r: [] for r in ("task", *REGIONS)}
    nis: dict[str, list[float]] = {m: [] for m in names}
    nis_dof: dict[str, list[int]] = {m: [] for m in names}
    step_nis: dict[str, tuple[float, int]] = {}
    seconds = dict.fromkeys(names, 0.0)
    predicted = dict.fromkeys(names, 0)
    final_beta: dict[str, tuple[float, ...]] = {}
    snapshot = None
    n = 0
    for i, frame in enumerate(frames):
        n += 1
        sources = observer.observe(frame.q, frame.camera, frame.depth_rel)
        preds: dict[str, np.ndarray] = {}
        betas: dict[str, tuple[str, list[float]]] = {}
        for m, (est, source) in estimators.items():
            t0 = time.perf_counter()
            estimate = est.step(sources[source])
            map_rel = getattr(est, "map_rel", None)  # an anchored estimator's fused map (core.fusion)
            preds[m], _ = metric_depth(frame.depth_rel if map_rel is None else map_rel(frame.depth_rel), estimate)
            seconds[m] += time.perf_counter() - t0
            predicted[m] += 1
            betas[m] = (estimate.family, [float(b) for b in estimate.mean])
            final_beta[m] = tuple(betas[m][1])
            ok = estimate.nis is not None and estimate.num_used > 0
            step_nis[m] = (float(estimate.nis), int(estimate.num_used)) if ok else (float("nan"), 0)
        if i < skip_frames:
            continue
        mask, ws_mask = box_masks(frame.camera, frame.depth_gt_m, [region, workspace])
        for m, family in oracles.items():
            t0 = time.perf_counter()
            try:
                preds[m], beta = oracle_depth(frame.depth_rel, frame.depth_gt_m, mask, family)
                betas[m] = (family, [float(b) for b in beta])
                final_beta[m] = tuple(betas[m][1])
            except ValueError:  # an empty region: nothing to fit
                preds[m] = np.full(frame.depth_rel.shape, np.nan)
            seconds[m] += time.perf_counter() - t0
            predicted[m] += 1
        obs = sources["keypoints"]
        gt = np.where(obs.visible, sample_nearest(frame.depth_gt_m, obs.uv_px), np.nan)
        kp_gt.append(np.where(np.isfinite(gt), gt, np.nan))
        gt_ok = np.isfinite(frame.depth_gt_m)
        masks = {r: rm & gt_ok for r, rm in _region_masks(frame, mask, ws_mask, kp_gt[-1], seg_parts).items()}
        reg_px["task"].append(float((mask & gt_ok).sum()) / mask.size)
        for r, rm in masks.items():
            reg_px[r].append(float(rm.sum()) / mask.size)
        for m in names:
            kp_err[m].append(keypoint_abs_errors(preds[m], frame.depth_gt_m, obs.uv_px, obs.visible))
            kp_pred[m].append(np.where(obs.visible, sample_nearest(preds[m], obs.uv_px), np.nan))
            mae, cov = scene_abs_error(preds[m], frame.depth_gt_m, mask)
            scene[m].append(mae)
            cover[m].append(cov)
            with np.errstate(invalid="ignore"):  # inf - inf outside every region
                err = np.abs(preds[m].astype(np.float64) - frame.depth_gt_m)
            ok = np.isfinite(err)
            for r, rm in masks.items():  # = scene_abs_error(preds[m], GT, rm)[0], one error image for all
                used = rm & ok
                reg_err[m][r].append(float(err[used].mean()) if used.any() else float("nan"))
            v, d = step_nis.get(m, (float("nan"), 0))
            nis[m].append(v)
            nis_dof[m].append(d)
        if i == snapshot_at:
            snapshot = FrameSnapshot(frame, mask, sources, betas)
    M = num_keypoints

    def rows(x: list[np.ndarray]) -> np.ndarray:
        return np.array(x, dtype=np.float64).reshape(-1, M)

    def arr(x: list[float]) -> np.ndarray:
        return np.array(x, dtype=np.float64)

    methods = {
        m: MethodTrace(
            arr(scene[m]),
            arr(cover[m]),
            rows(kp_err[m]),
            rows(kp_pred[m]),
            seconds[m],
            predicted[m],
            final_beta.get(m),
            {r: arr(v) for r, v in reg_err[m].items()},
            arr(nis[m]),
            np.array(nis_dof[m], dtype=np.int64),
        )
        for m in names
    }
    return Scores(n, max(0, n - skip_frames), rows(kp_gt), methods, snapshot, {r: arr(v) for r, v in reg_px.items()})


def _region_masks(
    frame: Any, task: np.ndarray, workspace: np.ndarray, keypoint_gt_m: np.ndarray, seg_parts: Mapping[int, str] | None
) -> dict[str, np.ndarray]:
    """The masks of ``parts.REGIONS`` on one frame (the parts empty without a segmentation)."""
    seg = getattr(frame, "seg", None)
    if seg is None or seg_parts is None:
        parts = part_masks(np.zeros(task.shape, dtype=np.int32), {})
    else:
        parts = part_masks(seg, seg_parts, task)
    return {**parts, **span_masks(frame.depth_gt_m, task, keypoint_gt_m), "workspace": workspace}
