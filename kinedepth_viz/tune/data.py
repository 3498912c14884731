"""What a tuning trial reads of a recording, computed once: the keypoint observations and the scene samples.

Σ0, Σt and Σo change only the estimator, never what it observes, so a recording is observed once
(``observe.sources.ObservationSources``, the ``keypoints`` source: r(γ^i), o^i and visibility at the M
keypoints of each frame) and every trial replays those arrays. With ground truth, each frame also keeps
(r, Z_gt) at every ``scene_stride``-th pixel of the task region (``eval.metrics.TaskRegion``), what
the ``gt`` objective scores; without it (a real recording) only the self-supervised objectives run.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..core.types import Observation

__all__ = ["TuneRecording", "load_recording", "observe_frames"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class TuneRecording:
    """One recording's observations, as every trial replays them."""

    name: str
    """The recording's folder (or a label for frames simulated in memory)."""
    rel: np.ndarray
    """(T, M) float64 relative depth r(γ^i) at each keypoint."""
    depth_m: np.ndarray
    """(T, M) float64 kinematic depth o^i of each keypoint, metres."""
    visible: np.ndarray
    """(T, M) bool: the keypoint is in the image and not hidden."""
    scene_rel: tuple[np.ndarray, ...] | None = None
    """Per frame, (K_t,) float64 r at the task region's sampled pixels with finite GT; None: no GT."""
    scene_gt_m: tuple[np.ndarray, ...] | None = None
    """Per frame, (K_t,) float64 GT depth at those pixels, metres; None: no GT."""

    def observation(self, t: int, *, hide: int | None = None) -> Observation:
        """Frame ``t``'s ``Observation``; ``hide``: that keypoint marked not visible (held out)."""
        visible = self.visible[t]
        if hide is not None:
            visible = visible.copy()
            visible[hide] = False
        return Observation(self.rel[t], self.depth_m[t], visible)

    @property
    def frames(self) -> int:
        """T, the frames."""
        return self.rel.shape[0]

    @property
    def has_gt(self) -> bool:
        """Whether the ``gt`` objective can score it."""
        return self.scene_rel is not None

    def valid(self) -> np.ndarray:
        """(T, M) bool: the entries an estimator uses (``Observation.valid``)."""
        with np.errstate(invalid="ignore"):
            return self.visible & np.isfinite(self.rel) & np.isfinite(self.depth_m) & (self.depth_m > 0)


def observe_frames(
    frames: Iterable[Any], robot: Any, spec: Any, *, name: str, scene_stride: int = 2, with_gt: bool = True
) -> TuneRecording:
    """Observe ``frames`` (``q``, ``camera``, ``depth_rel``, optional ``depth_gt_m``) at the keypoints.

    Args:
        frames: the frames in order (a recording, or ``sim.generate.Simulation``).
        robot: the ``RobotModel``. spec: its keypoint spec.
        name: the recording's label.
        scene_stride: keep every n-th row and column of the task region for the ``gt`` objective.
        with_gt: keep the scene samples when the frames have GT.

    Raises:
        ValueError: no frame, or no keypoint visible with a finite depth in any frame ("nothing to tune on").
    """
    from ..eval.metrics import TaskRegion, masked_samples
    from ..observe.sources import ObservationSources

    observer = ObservationSources(robot, spec, {"keypoints"})
    region = TaskRegion()
    rel, depth, visible, s_rel, s_gt = [], [], [], [], []
    gt_ok = with_gt
    for frame in frames:
        obs = observer.observe(frame.q, frame.camera, frame.depth_rel)["keypoints"]
        rel.append(obs.rel)
        depth.append(obs.depth_m)
        visible.append(obs.visible)
        if gt_ok and frame.depth_gt_m is not None:
            mask = region.mask(frame.camera, frame.depth_gt_m)
            k = slice(None, None, scene_stride)
            r, z = masked_samples(frame.depth_rel[k, k], frame.depth_gt_m[k, k], mask[k, k])
            s_rel.append(r)
            s_gt.append(z)
        else:
            gt_ok = False
    if not rel:
        raise ValueError(f"{name}: no frame to tune on")
    rec = TuneRecording(
        name,
        np.array(rel, dtype=np.float64),
        np.array(depth, dtype=np.float64),
        np.array(visible, dtype=bool),
        tuple(s_rel) if gt_ok else None,
        tuple(s_gt) if gt_ok else None,
    )
    if not rec.valid().any():
        raise ValueError(f"{name}: no keypoint is visible in any of its {rec.frames} frames: nothing to tune on")
    return rec


def load_recording(data: str | Path, *, max_frames: int | None = None, scene_stride: int = 2) -> TuneRecording:
    """Open a recording folder and observe it (``observe_frames``); frames that cannot be read are skipped.

    Raises:
        ValueError / RecordingError: not a recording, no relative depth, or nothing to tune on.
    """
    from ..io.recording.bad_frames import BadFrames, good_frames
    from ..io.recording.reader import Recording, align_joint_order
    from ..robot.model import robot_with_keypoints

    rec = Recording.open(data)
    if not rec.meta.has_rel:
        raise ValueError(f"{data}: recording has no relative depth (needed to tune)")
    robot, spec = robot_with_keypoints(rec.meta.robot, rec.meta.keypoints_toml, recording=str(data))
    align_joint_order(rec, robot.actuated_joint_names, str(data))
    n = len(rec) if max_frames is None else min(len(rec), max_frames)
    frames = good_frames(rec, range(n), BadFrames(log))
    return observe_frames(frames, robot, spec, name=str(data), scene_stride=scene_stride, with_gt=rec.meta.has_gt)
