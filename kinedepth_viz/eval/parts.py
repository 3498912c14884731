"""Where the scene error comes from: the pixel sets it is split into, and the χ² band of the NIS.

The paper's "overall scene error" (``metrics.scene_abs_error`` over the ``TaskRegion``) is one number
over a region that holds the arm, the table and the objects, of which most pixels lie outside the
depth range the keypoints measure (issue 11). ``scoring.score_frames`` also scores these regions,
each as a mean |Ẑ - Z_gt| over its pixels with finite GT and a finite prediction:

- **parts** (``SCENE_PARTS``), by the frame's segmentation ``seg``: ``robot`` (the robot's links),
  ``table`` (the table box) and ``objects`` (the scenario's objects) are those labels' pixels **inside
  the task region**, so that they split the task-region scene error by what each pixel shows (its
  pixel-weighted mean on a frame); ``room`` (floor, walls, ceiling and table legs:
  ``sim.scenario_spec.ROOM_PARTS``) is those labels' pixels over the **whole image**, which lie
  outside the task region: what extrapolating the frame's regressor to the rest of the view costs.
  Clutter objects outside the task region (the default scene's shelf and crate) are in no part.
  Labels come from the recording's ``seg_labels`` (or the simulator's); any other non-background
  label counts as an object. Background (id 0) is no part.
- **span** (``SPAN_PARTS``): the task-region pixels whose GT depth lies inside (``in_span``) or
  outside (``out_of_span``) [min, max] of the GT depth at the frame's visible keypoints (the depths
  the estimator was shown). No visible keypoint: no span, both NaN.
- **workspace**: the box ``WORKSPACE`` (the reach of the arm in front of its base), beside the task
  region, whose number (``scene_error_m``) is unchanged.

``nis_band`` gives the central χ²_n interval that the NIS yᵀ S⁻¹ y of a consistent Kalman update
with n scalar measurements falls in with the given probability.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import numpy.typing as npt

from ..sim.scenario_spec import ROOM_PARTS
from .metrics import TaskRegion

__all__ = [
    "IN_TASK_REGION",
    "REGIONS",
    "SCENE_PARTS",
    "SPAN_PARTS",
    "WORKSPACE",
    "nis_band",
    "part_masks",
    "seg_parts",
    "span_masks",
]

SCENE_PARTS: tuple[str, ...] = ("robot", "table", "objects", "room")
"""Segmentation parts of the scene error."""
IN_TASK_REGION: tuple[str, ...] = ("robot", "table", "objects")
"""The parts counted inside the task region only (``room`` is counted over the whole image)."""
SPAN_PARTS: tuple[str, ...] = ("in_span", "out_of_span")
"""Task-region pixels inside / outside the depth span of the frame's visible keypoints."""
REGIONS: tuple[str, ...] = (*SCENE_PARTS, *SPAN_PARTS, "workspace")
"""Every region scored beside the task region, in report order."""

WORKSPACE = TaskRegion(lower_base=(0.0, -0.7, -0.01), upper_base=(0.9, 0.7, 1.0))
"""The arm's workspace in front of its base (base frame, metres). Why this box: the Panda's maximum
reach is 0.855 m (Franka datasheet), so x in [0, 0.9] is the reach in front of the base (x = 0 is the
base axis, the camera looks from +x) with a few cm for the fingers; |y| <= 0.7 is that reach to the
sides, cut where the table (|y| <= 0.6) and what stands on it end; z from 1 cm below the default table
top (z = 0, the same tolerance as ``TaskRegion``) to 1.0 m, the height the hand works at above the
table. Unlike the task region it leaves out what lies behind the base (x < 0) and the air above
1 m. Chosen from the robot's data sheet and the default scene before any error was looked at."""


def seg_parts(seg_labels: Mapping[int, str], robot_links: Iterable[str]) -> dict[int, str]:
    """Segmentation id -> its part (``SCENE_PARTS``); ids of no part (background) are left out.

    Args:
        seg_labels: id -> label, as a recording's ``meta.seg_labels`` or ``SimScene.seg_labels``.
        robot_links: the robot's link names (labels of the robot's pixels).
    """
    links = set(robot_links)
    out: dict[int, str] = {}
    for sid, label in seg_labels.items():
        if int(sid) == 0 or label == "background":
            continue
        if label in links:
            out[int(sid)] = "robot"
        elif label == "table":
            out[int(sid)] = "table"
        elif label in ROOM_PARTS:
            out[int(sid)] = "room"
        else:
            out[int(sid)] = "objects"
    return out


def part_masks(
    seg: npt.ArrayLike, parts: Mapping[int, str], task: npt.ArrayLike | None = None
) -> dict[str, np.ndarray]:
    """(H, W) bool mask of each of ``SCENE_PARTS`` in a segmentation image (ids not in ``parts``: none).

    ``task``: the (H, W) task-region mask the parts of ``IN_TASK_REGION`` are cut to (None: not cut).
    """
    s = np.asarray(seg)
    if s.ndim != 2:
        raise ValueError(f"segmentation must be (H, W), got shape {s.shape}")
    cut = np.ones(s.shape, dtype=bool) if task is None else np.asarray(task, dtype=bool)
    if cut.shape != s.shape:
        raise ValueError(f"task mask {cut.shape} and segmentation {s.shape} differ")
    ids = {name: [sid for sid, p in parts.items() if p == name] for name in SCENE_PARTS}
    out = {name: np.isin(s, ids[name]) if ids[name] else np.zeros(s.shape, dtype=bool) for name in SCENE_PARTS}
    return {name: m & cut if name in IN_TASK_REGION else m for name, m in out.items()}


def span_masks(depth_gt_m: npt.ArrayLike, region: npt.ArrayLike, keypoint_gt_m: npt.ArrayLike) -> dict[str, np.ndarray]:
    """The region's pixels inside / outside [min, max] of the keypoints' GT depth (``SPAN_PARTS``).

    Args:
        depth_gt_m: (H, W) GT depth.
        region: (H, W) bool, e.g. the task region.
        keypoint_gt_m: (M,) GT depth at the keypoints, NaN where not visible.

    Returns:
        {"in_span", "out_of_span"} -> (H, W) bool; both empty where no keypoint depth is finite.
    """
    gt = np.asarray(depth_gt_m, dtype=np.float64)
    reg = np.asarray(region, dtype=bool) & np.isfinite(gt)
    kp = np.asarray(keypoint_gt_m, dtype=np.float64).ravel()
    kp = kp[np.isfinite(kp)]
    if kp.size == 0:
        empty = np.zeros(gt.shape, dtype=bool)
        return {"in_span": empty, "out_of_span": empty.copy()}
    with np.errstate(invalid="ignore"):
        inside = reg & (gt >= kp.min()) & (gt <= kp.max())
    return {"in_span": inside, "out_of_span": reg & ~inside}


def nis_band(dof: npt.ArrayLike, probability: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi): the central ``probability`` interval of χ²_n for each n in ``dof`` (NaN where n < 1).

    Divide by n for the band of NIS/n (whose mean is 1 for a consistent filter).
    """
    from scipy.stats import chi2

    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must lie in (0, 1), got {probability}")
    n = np.asarray(dof, dtype=np.float64)
    ok = n >= 1
    lo, hi = np.full(n.shape, np.nan), np.full(n.shape, np.nan)
    tail = 0.5 * (1.0 - probability)
    lo[ok] = chi2.ppf(tail, n[ok])
    hi[ok] = chi2.ppf(1.0 - tail, n[ok])
    return lo, hi
