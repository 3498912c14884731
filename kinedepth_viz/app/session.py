"""The app's viser-free core: replay a recording through the estimator, one ``FrameResult`` per frame.

``ReplaySession`` owns the recording, the robot, the keypoint projector and the live estimator.
The server loop asks it for ``result(i)``; the viser layer only draws what comes back. Observations
do not depend on the estimator (keypoint projection is kinematic), so ``ObservationCache`` computes
each frame's once and shares it with the background re-run (``tuning.py``).

A frame whose files cannot be read (``FrameError``) is skipped alone wherever it is met (the frame
shown, the live estimator's catch-up, the re-run): ``bad_frames`` logs it once and counts it, and
``result`` raises its ``FrameError`` for the loop to skip; no estimator steps on it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..core.errors import one_line
from ..core.types import BetaEstimate, Frame, Observation
from ..eval.metrics import TaskRegion
from ..io.recording.bad_frames import BadFrames
from ..io.recording.meta import FALLBACK_FPS, FrameError
from ..observe.support_plane import concat_observations
from . import views
from .anchor import AnchorInputs, AnchorRun
from .config import DEPTH_RANGE_PERCENTILES, DisplayConfig, EstimatorConfig, build_estimator
from .frame_data import STAGES, FrameCache, FrameResult, cached_errors, frame_cache, keypoint_depths
from .opening import open_session
from .pixels import RayGrid, metric_maps, rel_above_floor
from .plane_obs import NO_PLANE_MESSAGE, PlaneObservations, check_observations
from .reader import FrameReader
from .readout import read_picks
from .second import SecondMethod, switch_second
from .surface_obs import SurfaceObservations

log = logging.getLogger(__name__)


class SessionError(ValueError):
    """A recording the app cannot replay (one-line reason)."""


SIGMA_RANGE_M = (0.0, 0.1)
ERROR_RANGE_M = (0.0, 0.1)


class ReplaySession:
    """Replays a recording: frames -> observations -> live estimator -> ``FrameResult``.

    Use ``ReplaySession.open(path)``; it fails with ``SessionError`` (one line) before any server
    starts. Thread-safety: ``result`` and ``set_config`` are called by the loop thread only; the
    observation cache may be filled concurrently by the re-run thread.
    """

    def __init__(
        self,
        recording: Any,
        robot: Any,
        spec: Any,
        projector: Any,
        config: EstimatorConfig,
        plane: Any | None = None,
        *,
        reader: Any | None = None,
    ) -> None:
        self.recording = recording
        self.meta = recording.meta
        self.robot = robot
        self.spec = spec
        self.projector = projector
        self.camera = self.meta.camera
        self.has_gt = bool(self.meta.has_gt)
        self.region = TaskRegion()
        self.grid = RayGrid(self.camera)
        self._cache: list[FrameCache | None] = [None] * len(recording)
        self._cache_lock = threading.Lock()
        self.reader = FrameReader(recording) if reader is None else reader
        self.bad_frames = BadFrames(log)
        """Frames found unreadable so far (each logged once, never stepped)."""
        self.plane_obs = None if plane is None else PlaneObservations(robot, plane)
        self.observation_choices = ("keypoints",) + (("keypoints+plane",) if plane is not None else ())
        """The sources a user picks from (the Observations control)."""
        self.sources = (*self.observation_choices, "surface") + (("plane",) if plane is not None else ())
        """Every source this session serves (a preset may fix one of these)."""
        self._surface: SurfaceObservations | None = None  # built on first use (a ray caster of the robot)
        self.anchor_inputs = AnchorInputs(robot, capacity=len(recording))
        self._anchor = self.anchor_inputs.run()  # the live estimator's (used when config.anchor)
        self.config = check_observations(config.clamped(), self.sources)
        self.estimator = build_estimator(self.config)
        self.estimator.reset()
        self._baseline = build_estimator(EstimatorConfig(method="affine", regressor=self.config.regressor))
        self._est_index = -1  # last frame the live estimator consumed
        self._est_at_index: BetaEstimate | None = None  # its estimate (None: the step failed)
        self._last_estimate: BetaEstimate | None = None
        self.depth_range_m, self.rel_range = self._ranges()
        self._display_stride = DisplayConfig().stride(self.camera)  # the re-run keeps display frames at this stride
        self._auto_range: tuple[float, float] | None = None  # the depth colours' auto range (views.settled_range)
        self.second: SecondMethod | None = None
        self._second_error: tuple[str, str] | None = None  # (method, why it cannot run)

    # ----------------------------------------------------------------- construction
    open = staticmethod(open_session)
    """``opening.open_session``: open and validate a recording (``SessionError`` in one line before any server)."""

    def __len__(self) -> int:
        return len(self.recording)

    @property
    def fps(self) -> float:
        fps = float(self.meta.fps)
        return fps if math.isfinite(fps) and fps > 0 else FALLBACK_FPS

    def frame(self, i: int) -> Frame:
        """Frame ``i`` of the recording (``FrameReader.frame``). Raises FrameError for a bad frame."""
        return self._read(i, self.reader.frame)

    def _read(self, i: int, read: Callable[[int], Frame]) -> Frame:
        """``read(i)``, or frame ``i``'s FrameError (recorded in ``bad_frames`` the first time)."""
        err = self.bad_frames.get(i)
        if err is not None:
            raise err
        try:
            return read(i)
        except FrameError as e:
            self.bad_frames.add(e)
            raise

    def close(self) -> None:
        """Stop the read-ahead worker."""
        self.reader.close()

    def _ranges(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Fixed colour ranges of the metric and relative depth views, from the first good frame."""
        for i in range(max(1, len(self))):  # a live session (no length) has the frame just pushed
            try:
                return views.colour_ranges(self.frame(i), self.camera)
            except FrameError:
                continue
        raise ValueError(f"none of its {len(self)} frames can be read")

    # ----------------------------------------------------------------- observations
    def cached(self, i: int, frame: Frame | None = None) -> FrameCache:
        """The estimator-independent data of frame ``i`` (computed once)."""
        c = self._cache[i]
        if c is not None:
            return c
        if frame is None or (self.has_gt and frame.depth_gt_m is None):
            frame = self.frame(i)  # the cache needs the GT samples
            self.reader.keep_shown(i, frame, self._display_stride)  # what playback will draw (the re-run reads all)
        c = frame_cache(frame, self.projector, self.grid, self.region, self.anchor_inputs)
        with self._cache_lock:
            self._cache[i] = c
        return c

    # ----------------------------------------------------------------- estimator
    def set_config(self, config: EstimatorConfig) -> None:
        """Switch estimator settings; the live estimator restarts and catches up on the next frame."""
        config = check_observations(config.clamped(), self.sources)
        if config == self.config:
            return
        estimator = build_estimator(config)  # may raise: keep the old one then
        self.config, self.estimator = config, estimator
        self._baseline = build_estimator(EstimatorConfig(method="affine", regressor=config.regressor))
        self.reset()

    def estimator_obs(
        self, i: int, source: str | None = None, frame: Frame | None = None, *, anchor: AnchorRun | None = None
    ) -> Observation:
        """What the estimator observes at frame ``i`` for ``source`` (default: the config's); with
        ``anchor``, the frame's fit by that run's anchor attached (steps it: once per frame and run)."""
        cache = self.cached(i, frame)
        obs = cache.obs
        src = source or self.config.observations

        def load() -> Frame:
            return frame if frame is not None else self._read(i, self.reader.frame_light)

        if src == "surface":
            with self._cache_lock:
                if self._surface is None:
                    self._surface = SurfaceObservations(self.robot)
            obs = self._surface.observe(i, load)
        elif src != "keypoints":
            if self.plane_obs is None:
                raise ValueError(NO_PLANE_MESSAGE)
            plane = self.plane_obs.observe(i, load)
            obs = plane if src == "plane" else concat_observations(obs, plane)
        return obs if anchor is None else anchor.attach(i, obs, cache)

    @property
    def live_anchor(self) -> AnchorRun | None:
        """The live estimator's anchor when the config anchors, else None."""
        return self._anchor if self.config.anchor else None

    def reset(self) -> None:
        """Restart the live estimator from its prior (Algorithm 1, lines 1-6)."""
        self.estimator.reset()
        self._anchor.reset()
        if getattr(self, "second", None) is not None:
            self.second.reset()
        self._est_index = -1
        self._est_at_index = None
        self._last_estimate = None

    def _estimate_through(self, i: int, frame: Frame) -> BetaEstimate | None:
        """The live estimate after frame ``i``; steps in frame order (restarts on a backward jump).

        Asking again for the frame just consumed (a display change while paused) returns its
        estimate without a step: a restart from frame 0 would cost a hybrid ~20 ms per frame.
        """
        if i == self._est_index:
            return self._est_at_index
        if i < self._est_index:
            self.reset()
        for j in range(self._est_index + 1, i):  # catch up on skipped frames (cached observations)
            try:
                obs = self.estimator_obs(j, anchor=self.live_anchor)
            except FrameError:
                continue  # a bad frame: nothing to step on (logged once by bad_frames)
            self._last_estimate = self._safe_step(obs, j) or self._last_estimate
        self._est_index = i - 1
        est = self._safe_step(self.estimator_obs(i, frame=frame, anchor=self.live_anchor), i)
        self._est_index, self._est_at_index = i, est
        if est is not None:
            self._last_estimate = est
        return est

    def _safe_step(self, obs: Observation, i: int) -> BetaEstimate | None:
        try:
            est = self.estimator.step(obs)
        except Exception:
            log.exception("frame %d: estimator step failed; frame skipped", i)
            return None
        if not (np.all(np.isfinite(est.mean)) and np.all(np.isfinite(est.cov))):
            log.warning("frame %d: non-finite estimate ignored", i)
            return None
        return est

    # ----------------------------------------------------------------- one frame
    def result(self, i: int, display: DisplayConfig | None = None) -> FrameResult:
        """Compute everything the app shows for frame ``i`` (steps the live estimator).

        Raises FrameError for a frame that cannot be read (the live estimator does not step on it).

        Metric depth and σ are computed on the pixel grid the cloud uses (every ``stride``-th pixel,
        ``stride`` chosen so the cloud has at most ``max_points``): the display never needs more, and
        it keeps a 640x480 frame cheap. Keypoint depths use the full-resolution pixel nearest γ^i,
        as ``eval.metrics.keypoint_abs_errors`` does.
        """
        t0 = time.perf_counter()
        display = (display or DisplayConfig()).clamped(has_gt=self.has_gt)
        need_gt = self.has_gt and (display.show_gt_cloud or display.color_mode == "error" or bool(display.picks))
        cam = self.camera
        stride = self._display_stride = display.stride(cam)
        # Once the frame's observations are cached, playback needs only its display frame (reader.DisplayFrame);
        # GT views and picks (a pick reads the full-resolution map) need the frame.
        light = not need_gt and i < len(self._cache) and self._cache[i] is not None
        shown = self.reader.shown(i, stride) if light and not display.picks else None
        frame = None
        if shown is None:
            frame = self._read(i, lambda j: self.reader.frame_ahead(j, full=not light))
            shown = self.reader.keep_shown(i, frame, stride)
        marks = [t0, time.perf_counter()]  # the ends of the STAGES (per-stage timings for the benchmark)
        cache = self.cached(i, frame)
        obs = cache.obs
        marks.append(time.perf_counter())
        est = self._estimate_through(i, frame)
        marks.append(time.perf_counter())
        use = est if est is not None else self._last_estimate
        rel = shown.rel
        depth_m, sigma_m = metric_maps(rel, use)
        gt_full = None if frame is None else frame.depth_gt_m
        gt = None if gt_full is None else np.asarray(gt_full, dtype=np.float32)[::stride, ::stride]
        rgb = shown.rgb
        marks.append(time.perf_counter())

        # Metric cloud, coloured by the chosen mode (indices into the strided maps).
        max_d = display.max_depth_m
        surface = rel_above_floor(rel) if display.hide_rel_floor else None
        pts, idx = self.grid.points_flat(depth_m, stride, max_depth_m=max_d, valid=surface)
        rgb_flat = rgb.reshape(-1, 3)
        cmap = display.colormap
        if display.depth_auto:
            drange = self._auto_range = views.settled_range(
                self._auto_range, views.depth_range(depth_m, DEPTH_RANGE_PERCENTILES)
            )
        else:
            drange = (display.depth_min_m, display.depth_max_m)
        ranges = {"depth": drange, "sigma": SIGMA_RANGE_M, "error": ERROR_RANGE_M}
        colors = views.cloud_colors(display.color_mode, idx, depth_m, sigma_m, gt, rgb_flat, ranges, cmap)

        gt_pts = gt_cols = None
        if display.show_gt_cloud and gt is not None:
            gt_pts, gidx = self.grid.points_flat(gt, stride, max_depth_m=max_d)
            gt_cols = np.take(rgb_flat, gidx, axis=0)

        base_pts = self._baseline_cloud(obs, rel, stride, max_d, surface) if display.show_baseline_cloud else None
        marks.append(time.perf_counter())

        # Keypoints: kinematic (FK) vs back-projected from the estimated depth at γ^i.
        kp_kin = cache.kp_base if cache.kp_base is not None else self.projector.keypoints_base(shown.q)
        z_kp = keypoint_depths(cache, use)
        kp_est = np.full_like(kp_kin, np.nan)
        ok = obs.visible & np.isfinite(z_kp)
        if obs.uv_px is not None and ok.any():
            kp_est[ok] = self.camera.backproject(obs.uv_px[ok], z_kp[ok])
        kp_err, scene_err = cached_errors(cache, z_kp, use)
        readouts, dist = ((), None)
        if display.picks:  # frame is not None: picks are read at full resolution
            rel_full = np.asarray(frame.depth_rel, dtype=np.float32)
            readouts, dist = read_picks(display.picks, display.pick_mode, rel_full, gt_full, use, cam)
        why = self.set_second(display.second_method)
        second = (
            {"second_error": why}
            if self.second is None
            else self.second.frame_fields(i, frame, display.show_second_cloud, rel, stride, max_d, surface, obs, cache)
        )
        plane_obs = self.plane_obs.get(i) if "plane" in self.config.observations and self.plane_obs else None
        marks.append(time.perf_counter())

        return FrameResult(
            index=i,
            t=shown.t,
            q=shown.q,
            rgb=shown.panel_rgb,
            rgb_scale=shown.panel_scale,
            obs=obs,
            estimate=est,
            stride=stride,
            depth_rel=rel,
            depth_m=depth_m,
            sigma_m=sigma_m,
            depth_gt_m=gt,
            cloud_points=pts,
            cloud_colors=np.ascontiguousarray(colors, dtype=np.uint8),
            gt_points=gt_pts,
            gt_colors=gt_cols,
            baseline_points=base_pts,
            kp_kinematic=kp_kin,
            kp_estimated=kp_est,
            kp_error_m=kp_err,
            scene_error_m=scene_err,
            compute_s=time.perf_counter() - t0,
            plane_points=PlaneObservations.points(plane_obs, self.camera),
            anchor=self._anchor.fit_at(i) if self.config.anchor else None,
            cloud_index=idx,
            depth_range_m=drange,
            readouts=readouts,
            distance=dist,
            stages=dict(zip(STAGES, np.diff(marks).tolist())),
            **second,
        )

    def set_second(self, method: str) -> str | None:
        """Run ``method`` side by side from now on ("none": stop). Returns None, or why it cannot run (one line)."""
        self.second, self._second_error, why = switch_second(self, self.second, self._second_error, method)
        return why

    def _baseline_cloud(
        self, obs: Observation, rel: np.ndarray, stride: int, max_depth_m: float, valid: np.ndarray | None
    ) -> np.ndarray | None:
        """The naive per-frame affine alignment's cloud (estimator "affine"), for comparison."""
        try:
            self._baseline.reset()
            d, _ = metric_maps(rel, self._baseline.step(obs))
        except Exception as e:
            log.warning("baseline failed: %s", one_line(e))
            return None
        p, _ = self.grid.points_flat(np.asarray(d, dtype=np.float32), stride, max_depth_m=max_depth_m, valid=valid)
        return p

    # ----------------------------------------------------------------- 2D views
    def images(
        self, res: FrameResult, *, width: int = 320, colormap: str = "turbo", depth_range_m: tuple | None = None
    ) -> dict[str, np.ndarray]:
        """The 2D views (uint8 RGB, at most ``width`` wide): relative depth and σ with fixed ranges, metric depth
        over ``depth_range_m`` (default: the frame's, ``res.depth_range_m``), all in ``colormap``."""
        lo_hi = res.depth_range_m if depth_range_m is None else depth_range_m
        out = {
            "rgb": views.rgb_with_keypoints(
                res.rgb, res.obs.uv_px, res.obs.visible, width=width, rgb_scale=res.rgb_scale
            ),
            "rel": views.colormap_image(res.depth_rel, *self.rel_range, colormap=colormap, width=width),
            "metric": views.colormap_image(res.depth_m, *lo_hi, colormap=colormap, width=width),
            "sigma": views.colormap_image(res.sigma_m, *SIGMA_RANGE_M, colormap=colormap, width=width),
        }
        return out
