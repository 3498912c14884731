"""Side by side: a second method stepped on the same frames as the first (no viser here).

``SecondMethod`` is the second live estimator of a ``ReplaySession``: its own estimator (any preset, its
defaults), its own static-scene anchor run when it anchors, the session's cached observations for its
source. It steps in frame order like the first (restarting on a backward jump, catching up on skipped
frames), on the session's compute thread.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from ..core.errors import one_line
from ..core.types import BetaEstimate, Frame
from ..io.recording.meta import FrameError
from .config import EstimatorConfig, build_estimator, fit_regressor
from .frame_data import cached_errors, keypoint_depths
from .pixels import metric_maps

log = logging.getLogger(__name__)

NONE = "none"
"""The second-method choice that turns side by side off."""


class SecondMethod:
    """A second live estimator over a session's frames."""

    def __init__(self, session: Any, method: str) -> None:
        """Raises ValueError: the session cannot run this preset (e.g. a plane source without a support plane)."""
        from .plane_obs import check_observations

        self.config = check_observations(fit_regressor(EstimatorConfig(method=method).clamped()), session.sources)
        self.method = method
        self._session = session
        self.estimator = build_estimator(self.config)
        self._anchor = session.anchor_inputs.run() if self.config.anchor else None
        self.reset()

    def reset(self) -> None:
        self.estimator.reset()
        if self._anchor is not None:
            self._anchor.reset()
        self._index = -1
        self._at_index: BetaEstimate | None = None
        self.last: BetaEstimate | None = None

    def _step(self, i: int, frame: Frame | None) -> BetaEstimate | None:
        obs = self._session.estimator_obs(i, self.config.observations, frame, anchor=self._anchor)
        try:
            est = self.estimator.step(obs)
        except Exception:
            log.exception("frame %d: second method %s failed; frame skipped", i, self.method)
            return None
        return est if np.all(np.isfinite(est.mean)) and np.all(np.isfinite(est.cov)) else None

    def estimate_through(self, i: int, frame: Frame | None) -> BetaEstimate | None:
        """The estimate after frame ``i`` (the last good one if this frame's step failed)."""
        if i == self._index:
            return self._at_index or self.last
        if i < self._index:
            self.reset()
        for j in range(self._index + 1, i):
            try:
                self.last = self._step(j, None) or self.last
            except FrameError:
                continue
        est = self._step(i, frame)
        self._index, self._at_index = i, est
        self.last = est or self.last
        return self.last

    def frame_fields(
        self,
        i: int,
        frame: Frame | None,
        with_cloud: bool,
        rel: np.ndarray,
        stride: int,
        max_depth_m: float,
        valid: np.ndarray | None,
        obs: Any,
        cache: Any,
    ) -> dict[str, Any]:
        """The ``FrameResult`` fields of this method for frame ``i`` (steps it): its β, cloud (the first's pixels
        and cuts: ``rel`` strided by ``stride``, ``valid``), and errors on the first's cached GT samples."""
        est = self.estimate_through(i, frame)
        out: dict[str, Any] = {"second_method": self.method, "second_estimate": est}
        if est is None:
            return out
        s = self._session
        if with_cloud:
            d2, _ = metric_maps(rel, est)
            out["second_points"] = s.grid.points_flat(d2, stride, max_depth_m=max_depth_m, valid=valid)[0]
        z_kp = keypoint_depths(cache, est)
        out["second_kp_error_m"], out["second_scene_error_m"] = cached_errors(cache, z_kp, est)
        return out


def switch_second(
    session: Any, current: SecondMethod | None, error: tuple[str, str] | None, method: str
) -> tuple[SecondMethod | None, tuple[str, str] | None, str | None]:
    """(second method, remembered refusal, why it cannot run) after asking for ``method`` ("none": off).

    The current one is kept when it is already ``method``; a refused method is not rebuilt every frame.
    """
    if method == NONE:
        return None, None, None
    if current is not None and current.method == method:
        return current, None, None
    if error is not None and error[0] == method:
        return None, error, error[1]
    try:
        return SecondMethod(session, method), None, None
    except ValueError as e:
        why = one_line(e)
        return None, (method, why), why
