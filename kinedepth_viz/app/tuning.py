"""Interactive tuning: re-run an estimator over the whole recording in a background thread.

A new request cancels the one running (checked between frames). Each run uses its own estimator
instance and the session's cached observations (per source: ``ReplaySession.estimator_obs``), so
playback goes on meanwhile; with anchoring, each run has its own ``anchor.AnchorRun``, which sees the
frames in order, once. The result holds the curves the plots show: β with its std, keypoint and
scene error, NIS, and the anchoring's s_t, d_t and inlier fraction. A frame that cannot be read is
skipped (the session's ``bad_frames`` logs it once): no estimator steps on it and its row stays NaN.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from ..core.anchoring import AnchorFit, AnchorTrack
from ..io.recording.meta import FrameError
from .config import EstimatorConfig, build_estimator
from .pixels import keypoint_error
from .session import ReplaySession

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class TuningResult:
    """One complete re-run of ``config`` over all T frames."""

    config: EstimatorConfig
    t: np.ndarray
    """(T,) timestamps, seconds."""
    beta: np.ndarray
    """(T, P) β after each frame (NaN before the first good step, and at frames that cannot be read)."""
    beta_std: np.ndarray
    """(T, P) marginal std of β from its covariance P."""
    param_names: tuple[str, ...]
    kp_error_m: np.ndarray | None
    """(T,) mean keypoint depth error vs GT, None without GT."""
    scene_error_m: np.ndarray | None
    """(T,) mean scene depth error vs GT on a strided pixel subset, None without GT."""
    nis: np.ndarray
    """(T,) normalised innovation squared (NaN where none)."""
    seconds: float
    """Wall time of the run."""
    anchor: AnchorTrack | None = None
    """The run's per-frame static-scene anchoring (``config.anchor``), None without it."""
    skipped: tuple[int, ...] = ()
    """Frames that could not be read, skipped (no step, nothing scored)."""


class Tuner:
    """Runs ``TuningResult`` computations in one daemon thread; the newest request wins."""

    def __init__(self, session: ReplaySession, *, on_progress: Callable[[float], None] | None = None) -> None:
        self._session = session
        self._on_progress = on_progress
        self._cond = threading.Condition()
        self._pending: EstimatorConfig | None = None
        self._generation = 0
        self._result: TuningResult | None = None
        self._result_generation = -1
        self._busy = False
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="kinedepth-tuner", daemon=True)
        self._thread.start()

    def submit(self, config: EstimatorConfig) -> int:
        """Ask for a re-run of ``config``; cancels a running one. Returns the request's generation."""
        with self._cond:
            self._generation += 1
            self._pending = config.clamped()
            self._cond.notify_all()
            return self._generation

    def latest(self) -> tuple[int, TuningResult | None]:
        """(generation, result) of the newest finished run."""
        with self._cond:
            return self._result_generation, self._result

    @property
    def busy(self) -> bool:
        with self._cond:
            return self._busy or self._pending is not None

    def wait(self, generation: int, timeout: float = 60.0) -> TuningResult | None:
        """Block until the run of ``generation`` (or a newer one) has finished."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._result_generation < generation and not self._stop:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._result

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)

    # ----------------------------------------------------------------- worker
    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                config, generation = self._pending, self._generation
                self._pending = None
                self._busy = True
            try:
                result = self._rerun(config, generation)
            except Exception:
                log.exception("re-run of %s failed", config)
                result = None
            with self._cond:
                self._busy = False
                if result is not None and generation == self._generation:
                    self._result, self._result_generation = result, generation
                elif result is None and generation == self._generation:
                    self._result_generation = generation  # finished (failed): do not keep waiters hanging
                self._cond.notify_all()

    def _cancelled(self, generation: int) -> bool:
        with self._cond:
            return self._stop or generation != self._generation

    def _rerun(self, config: EstimatorConfig, generation: int) -> TuningResult | None:
        from ..core.regressors.registry import get_regressor

        t0 = time.perf_counter()
        s = self._session
        n = len(s)
        estimator = build_estimator(config)
        estimator.reset()
        # β's family comes from the estimator (the affine baselines ignore the regressor choice).
        reg = get_regressor(getattr(estimator, "family", config.regressor))
        p = int(reg.num_params)
        beta = np.full((n, p), np.nan)
        beta_std = np.full((n, p), np.nan)
        nis = np.full(n, np.nan)
        kp_err = np.full(n, np.nan) if s.has_gt else None
        scene_err = np.full(n, np.nan) if s.has_gt else None
        times = s.recording.timestamps() if hasattr(s.recording, "timestamps") else np.arange(n) / s.fps
        anchor = s.anchor_inputs.run() if config.anchor else None
        fits: list[AnchorFit | None] = [None] * n  # None where the frame's observation failed
        last = None
        skipped: list[int] = []
        report_every = max(1, n // 50)
        for i in range(n):
            if self._cancelled(generation):
                return None
            try:
                c = s.cached(i)
            except FrameError:
                skipped.append(i)
                continue  # logged once by the session's bad_frames
            try:  # the config's source (keypoints+plane: the plane samples too); scored at the keypoints
                obs = s.estimator_obs(i, config.observations, anchor=anchor)
                fits[i] = obs.anchor
                est = estimator.step(obs)
                if np.all(np.isfinite(est.mean)):
                    last = est
            except Exception as e:
                log.warning("re-run frame %d: %s", i, e)
            if last is not None:
                beta[i], beta_std[i] = last.mean[:p], last.std[:p]
                if last is not None and last.nis is not None:
                    nis[i] = float(last.nis)
                if kp_err is not None and scene_err is not None:
                    z = np.asarray(reg.apply(c.obs.rel, last.mean), dtype=np.float64)
                    e = keypoint_error(z, c.gt_at_kp_m, c.obs.visible) if c.gt_at_kp_m is not None else z * np.nan
                    kp_err[i] = float(np.nanmean(e)) if np.isfinite(e).any() else np.nan
                    zs = np.asarray(reg.apply(c.rel_sub, last.mean), dtype=np.float64)
                    es = np.abs(zs - c.gt_sub_m)
                    es = es[np.isfinite(es)]
                    scene_err[i] = float(es.mean()) if es.size else np.nan
            if self._on_progress is not None and (i % report_every == 0 or i == n - 1):
                self._on_progress((i + 1) / n)
        names = tuple(getattr(reg, "param_names", ())) or tuple(f"β[{k}]" for k in range(p))
        return TuningResult(
            config=config,
            t=np.asarray(times, dtype=np.float64)[:n],
            beta=beta,
            beta_std=beta_std,
            param_names=names,
            kp_error_m=kp_err,
            scene_error_m=scene_err,
            nis=nis,
            seconds=time.perf_counter() - t0,
            anchor=None if anchor is None else AnchorTrack.from_fits(fits),
            skipped=tuple(skipped),
        )
