"""Static-scene anchoring in the app: one ``StaticAnchor`` per estimator run, fed from the frame cache.

What the anchor reads of a frame does not depend on the estimator, so it is computed once per
session: the relative depth on the anchoring grid (``FrameCache.anchor_rel``) and the robot's FK
silhouette on that grid (``AnchorInputs.exclude``, ``observe.robot_mask.RobotMask``). Each run of the
estimator, the live one (``ReplaySession``) and every whole-recording re-run (``tuning.Tuner``), owns
an ``AnchorRun``: a ``StaticAnchor`` that sees the frames of that run in order, each once, and is
reset with the run, exactly as the benchmark's ``anchored`` source (``observe.sources``) does.
A run's per-frame (s_t, d_t, inlier fraction, status) for the plots is a ``core.anchoring.AnchorTrack``.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Any

import numpy as np

from ..core.anchoring import AnchorConfig, AnchorFit, StaticAnchor
from ..core.types import Observation
from .frame_data import FrameCache

ANCHOR_CONFIG = AnchorConfig()
"""The app's anchoring options: those of the ``*_anchored`` presets."""


class AnchorInputs:
    """Per session: the anchoring grid and, per frame, the robot's silhouette on it (computed once).

    Args:
        robot: the session's ``RobotModel`` (the mask uses its collision meshes' convex hulls).
        capacity: masks of frames ``0 .. capacity - 1`` are kept (a recording's length; 0 for a live
            source, whose frames are seen once).
    """

    def __init__(self, robot: Any, *, capacity: int, config: AnchorConfig = ANCHOR_CONFIG) -> None:
        self.config = config
        self._geometry = StaticAnchor(config)  # only its grid geometry is used, never updated
        self._robot = robot
        self._capacity = int(capacity)
        self._robot_mask: Any = None  # built on first use: convex hulls of every link
        self._excludes: dict[int, np.ndarray] = {}
        self._lock = threading.Lock()

    def grid(self, rel: np.ndarray) -> np.ndarray:
        """(h, w) relative depth at the grid's pixels (``StaticAnchor.grid``), a copy in ``rel``'s dtype."""
        return np.array(self._geometry.grid(rel))

    def exclude(self, i: int, cache: FrameCache) -> np.ndarray:
        """(h, w) bool: the grid pixels where the robot may be seen at frame ``i``."""
        with self._lock:
            mask = self._excludes.get(i)
            if mask is None and self._robot_mask is None:
                from ..observe.robot_mask import RobotMask

                self._robot_mask = RobotMask(self._robot)
        if mask is None:
            cam = cache.camera
            mask = self._robot_mask(cache.q, cam, stride=self._geometry.stride(cam.height, cam.width))
            if 0 <= i < self._capacity:
                with self._lock:
                    self._excludes[i] = mask
        return mask

    def run(self) -> AnchorRun:
        """A fresh anchor for one estimator run."""
        return AnchorRun(self)


class AnchorRun:
    """One estimator run's static anchor: feed it the run's frames in order, each once; ``reset`` with the run."""

    def __init__(self, inputs: AnchorInputs) -> None:
        self._inputs = inputs
        self.anchor = StaticAnchor(inputs.config)
        self.last: tuple[int, AnchorFit] | None = None
        """(frame index, fit) of the last frame seen."""

    def reset(self) -> None:
        """Forget the reference (the run starts again)."""
        self.anchor.reset()
        self.last = None

    def fit(self, i: int, cache: FrameCache) -> AnchorFit:
        """Align frame ``i`` (its cached grid samples) to the reference; updates the reference."""
        grid = cache.anchor_rel
        if grid is None or cache.q is None or cache.camera is None:
            raise ValueError(f"frame {i}: no anchoring inputs in the frame cache")
        fit = self.anchor.update_grid(grid, self._inputs.exclude(i, cache))
        self.last = (i, fit)
        return fit

    def attach(self, i: int, obs: Observation, cache: FrameCache) -> Observation:
        """``obs`` with frame ``i``'s fit as its ``anchor`` (for ``AnchoredEstimator``)."""
        return dataclasses.replace(obs, anchor=self.fit(i, cache))

    def fit_at(self, i: int) -> AnchorFit | None:
        """The fit of frame ``i`` if it is the last one seen, else None."""
        return self.last[1] if self.last is not None and self.last[0] == i else None


def status_line(fit: AnchorFit | None) -> str:
    """One line on a frame's anchoring ("" without one), e.g. "re-anchored: alignment failed: 12 % inliers ..."."""
    if fit is None:
        return ""
    if fit.status == "reference":
        return f"reference (epoch {fit.epoch}): s = 1, d = 0"
    if fit.status == "anchored":
        return f"anchored: s = {fit.scale:.4g}, d = {fit.shift:.4g}, {100 * fit.inlier_frac:.0f} % inliers"
    what = "re-anchored" if fit.status == "reanchored" else fit.status
    return f"{what}: {fit.reason}" if fit.reason else what
