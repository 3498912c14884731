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
from ..eval.metrics import sample_nearest
from ..io.recording.meta import FrameError
from .config import EstimatorConfig, build_estimator, fit_regressor
from .pixels import keypoint_error, metric_maps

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

    def estimate_through(self, i: int, frame: Frame) -> BetaEstimate | None:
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
        frame: Frame,
        with_cloud: bool,
        rel_full: np.ndarray,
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
        if cache.gt_at_kp_m is not None and obs.uv_px is not None:
            m = len(obs.uv_px)
            z = metric_maps(sample_nearest(rel_full, obs.uv_px).reshape(1, m), est)[0].reshape(m)
            out["second_kp_error_m"] = keypoint_error(z, cache.gt_at_kp_m, obs.visible)
        if cache.gt_sub_m is not None:
            zs = metric_maps(cache.rel_sub.reshape(1, -1), est)[0].ravel()
            with np.errstate(invalid="ignore"):
                e = np.abs(zs - cache.gt_sub_m)
            e = e[np.isfinite(e)]
            out["second_scene_error_m"] = float(e.mean()) if e.size else float("nan")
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
