"""The app on a live source: each frame as it arrives, through the replay core, into the same views.

``LiveSession`` is a ``ReplaySession`` fed one frame at a time (``push``): the per-frame work
(observation, estimator step, metric cloud, 2D views) is the replay's, unchanged. What live input
lacks is handled here: no seek (the frame slider, step buttons, speed and loop are hidden), no
whole-recording re-run (the Plots tab says so), no ground truth. ``serve_live`` runs the loop.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import one_line
from ..core.types import BetaEstimate, Frame
from ..eval.metrics import sample_nearest
from ..io.recording.journal import RecordedSource, live_writer
from ..robot.urdf import PANDA
from .anchor import status_line
from .config import DisplayConfig, EstimatorConfig
from .frame_data import FrameCache, FrameResult
from .reader import DisplayFrame
from .session import ReplaySession, SessionError
from .state import apply_settings
from .views import frustum_thumbnail

log = logging.getLogger(__name__)

__all__ = ["LiveApp", "LiveSession", "serve_live"]


class _LiveRecording:
    """The ``recording`` a ReplaySession holds: only ``meta`` (frames arrive through ``push``)."""

    def __init__(self, meta: Any) -> None:
        self.meta = meta

    def __len__(self) -> int:
        return 0


class _PushedFrameReader:
    """A live session's frame reader: whatever index is asked for, the frame just pushed."""

    def __init__(self, session: LiveSession) -> None:
        self._session = session

    def frame(self, i: int) -> Frame:
        return self._session._current

    def frame_light(self, i: int) -> Frame:
        return self._session._current

    def frame_ahead(self, i: int, *, full: bool = True) -> Frame:
        return self._session._current

    def shown(self, i: int, stride: int) -> None:
        return None  # each frame is seen once: nothing to keep

    def keep_shown(self, i: int, frame: Frame, stride: int) -> DisplayFrame:
        return DisplayFrame.of(frame, stride)

    def close(self) -> None:
        pass


class LiveSession(ReplaySession):
    """A ReplaySession whose frames are pushed one by one, in time order, never revisited.

    Observations are not cached (each frame is seen once) and a reset restarts the estimator at
    the next pushed frame, with no catch-up over past frames.
    """

    def __init__(self, meta: Any, first: Frame, robot: Any, spec: Any, projector: Any, config: EstimatorConfig) -> None:
        self._current = first
        self._last_cache: tuple[int, FrameCache] | None = None
        super().__init__(_LiveRecording(meta), robot, spec, projector, config, reader=_PushedFrameReader(self))
        self.frames_pushed = 0

    @staticmethod
    def create(
        meta: Any,
        first: Frame,
        *,
        robot: str = PANDA,
        keypoints: str | Path | None = None,
        config: EstimatorConfig | None = None,
        mesh_kind: str = "visual",
    ) -> LiveSession:
        """Load the robot and keypoint spec; ``first`` fixes the colour range of the relative depth view.

        Args:
            meta: the source's ``meta`` (``camera``, ``fps``, ``has_gt``).
            first: a frame of the source (with ``depth_rel``).
            robot: ``PANDA`` ("panda") or a URDF path.
            keypoints: keypoint spec TOML (default: the Panda's; required with a URDF).

        Raises:
            SessionError: robot or keypoint spec unusable (one line).
        """
        from ..observe.keypoints import KeypointProjector
        from ..robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, load_keypoint_spec
        from ..robot.model import RobotModel

        if first.depth_rel is None:
            raise SessionError("live frames need depth_rel (give the source a model)")
        if keypoints is None and robot not in ("", PANDA):
            raise SessionError("a URDF robot needs its keypoint spec (keypoints=FILE)")
        try:
            model = RobotModel.from_name(robot, mesh_kind=mesh_kind)
            spec = load_keypoint_spec(Path(keypoints or DEFAULT_KEYPOINT_SPEC), link_names=tuple(model.link_names))
            projector = KeypointProjector(model, spec)
            return LiveSession(meta, first, model, spec, projector, config or EstimatorConfig())
        except SessionError:
            raise
        except Exception as e:
            raise SessionError(f"robot/keypoints: {one_line(e)}") from None

    # ReplaySession reads frames by index; live, the only frame is the one just pushed.
    def frame(self, i: int) -> Frame:
        return self._current

    def cached(self, i: int, frame: Frame | None = None) -> FrameCache:
        if self._last_cache is not None and self._last_cache[0] == i:
            return self._last_cache[1]
        frame = frame if frame is not None else self._current
        obs = self.projector.observe(frame.q, frame.camera, frame.depth_rel)
        rel = np.asarray(frame.depth_rel, dtype=np.float32)
        c = FrameCache(
            obs=obs,
            gt_at_kp_m=None,
            rel_at_kp=None if obs.uv_px is None else sample_nearest(rel, obs.uv_px),
            rel_sub=rel[::8, ::8].ravel(),
            gt_sub_m=None,
            anchor_rel=self.anchor_inputs.grid(frame.depth_rel),
            q=np.asarray(frame.q),
            camera=frame.camera,
        )
        self._last_cache = (i, c)
        return c

    def _estimate_through(self, i: int, frame: Frame) -> BetaEstimate | None:
        # One step per pushed frame: past frames are gone, so there is nothing to catch up on.
        est = self._safe_step(self.estimator_obs(i, "keypoints", frame, anchor=self.live_anchor), i)
        self._est_index = i
        if est is not None:
            self._last_estimate = est
        return est

    def push(self, frame: Frame, display: DisplayConfig | None = None) -> FrameResult:
        """Step the estimator on ``frame`` and compute what the app shows for it."""
        self._current = frame
        self.frames_pushed += 1
        return self.result(frame.index, display)


class LiveApp:
    """A viser server showing a live source: the replay app's scene and controls, no seek."""

    def __init__(
        self,
        session: LiveSession,
        source: Any,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        display: DisplayConfig | None = None,
        image_width: int = 320,
        robot_meshes: str = "visual",
        on_frame: Any = None,
    ) -> None:
        import viser

        from .client_guard import ClientGuard
        from .gui import Controls
        from .scene_view import SceneView
        from .state import AppState

        self.session, self.source = session, source
        self.state = AppState(1, session.config, (display or DisplayConfig()).clamped(has_gt=False))
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.guard = ClientGuard(self.server)
        try:
            self.server.gui.configure_theme(show_share_button=False, control_width="large")
            self.server.gui.set_panel_label("KineDepth-Viz (live)")
            self.scene = SceneView(self.server, session, robot_meshes=robot_meshes)
            self.controls = c = Controls(self.server, session, self.state)
            for h in (c.frame, c.steps, c.speed, c.loop):  # no seek on a live source
                h.visible = False
            c.play.label = "Pause / resume"
            c.rerun_info.content = "live source: no whole-recording re-run"
            with c.plots_tab:
                self.server.gui.add_markdown("Live source: the plots need a whole recording (replay one with `serve`).")
        except Exception:
            self.guard.close()
            self.server.stop()
            raise
        self._image_width = image_width
        self._on_frame = on_frame
        self._stop = threading.Event()
        self._config_version = self.state.snapshot().config_version
        self._fps = 0.0
        self.frames_shown = 0
        self.frames_failed = 0
        self.last_result: FrameResult | None = None

    @property
    def port(self) -> int:
        return self.server.get_port()

    def run(self, *, max_frames: int | None = None, stop_event: threading.Event | None = None) -> None:
        """Show frames until the source ends, ``stop()``, ``stop_event`` or ``max_frames`` frames.

        While paused the source is not read (a camera's driver may drop or buffer frames meanwhile).
        """
        while not self._stop.is_set() and not (stop_event is not None and stop_event.is_set()):
            if max_frames is not None and self.frames_shown + self.frames_failed >= max_frames:
                break
            self.controls.keep_in_range()
            snap = self.state.snapshot()
            self._apply_config(snap)
            if not snap.playing:
                self._stop.wait(0.05)
                continue
            frame = self.source.read()
            if frame is None:
                log.info("live source ended after %d frames", self.frames_shown)
                break
            self._show(frame, snap.display)

    def _apply_config(self, snap: Any) -> None:
        if snap.config_version == self._config_version:
            return
        self._config_version = snap.config_version
        rejected = apply_settings(self.session, self.state, snap)
        if rejected is not None:
            self.controls.rerun_info.content = f"**settings rejected:** {rejected}"
            self.controls.show_config(self.state.config)

    def _show(self, frame: Frame, display: DisplayConfig) -> None:
        t0 = time.perf_counter()
        try:
            res = self.session.push(frame, display)
            imgs = self.session.images(res, width=self._image_width)
            self.scene.update(res, display.clamped(has_gt=False), frustum_image=frustum_thumbnail(res.rgb))
            c = self.controls
            c.img_rgb.image, c.img_rel.image = imgs["rgb"], imgs["rel"]
            c.img_metric.image, c.img_sigma.image = imgs["metric"], imgs["sigma"]
        except Exception:
            self.frames_failed += 1
            log.exception("live frame %d failed; skipped", frame.index)
            return
        dt = time.perf_counter() - t0
        self._fps = 0.9 * self._fps + 0.1 / max(dt, 1e-6) if self._fps else 1.0 / max(dt, 1e-6)
        self.frames_shown += 1
        self.last_result = res
        if self._on_frame is not None:
            self._on_frame(res)
        lines = [f"**live frame** {res.index}, t = {res.t:.2f} s  ", f"**frame time** {1e3 * dt:.1f} ms  "]
        if res.estimate is not None:
            b = ", ".join(f"{x:.4g}" for x in res.estimate.mean)
            lines.append(f"**β** [{b}], keypoints used {res.estimate.num_used}  ")
        if res.anchor is not None:
            lines.append(f"**anchor** {status_line(res.anchor)}")
        self.controls.numbers.content = "\n".join(lines)

    def stop(self) -> None:
        """End the loop and the server (the source is closed by ``serve_live``)."""
        self._stop.set()
        try:
            self.session.close()
        finally:
            self.server.stop()
            self.guard.close()


def serve_live(
    source: Any,
    *,
    method: str = "kf",
    host: str = "127.0.0.1",
    port: int = 8080,
    robot: str = PANDA,
    keypoints: str | Path | None = None,
    max_frames: int | None = None,
    on_start: Any = None,
    on_frame: Any = None,
    record: str | Path | None = None,
    force: bool = False,
    record_source: str = "",
) -> LiveApp:
    """Serve the app on a live source until Ctrl-C, the end of the source, or ``max_frames``.

    Args:
        source: anything with ``read() -> Frame | None`` and ``meta`` (``kinedepth_viz.io.live.LiveSource``);
            closed at the end if it has ``close()``.
        method: estimator name (``app.config.METHODS``).
        robot, keypoints: the robot (``PANDA`` or a URDF path) and its keypoint spec TOML.
        max_frames: stop after this many frames (tests, benchmarks).
        on_start: called with the ``LiveApp`` once the server is up (e.g. to print or open the URL).
        on_frame: called with each shown frame's ``FrameResult`` (its ``estimate`` is the β the app shows).
        record: write every frame read (RGB, q, t, the model's ``depth_rel`` as float32, the camera) as a
            recording there (``io.recording.journal.JournaledWriter``): into ``<record>.partial``, renamed to
            ``record`` on a clean stop (Ctrl-C, ``stop()``, end of the source, ``max_frames``); after an
            error the partial folder is kept for ``recover_partial`` (``serve --data <record>.partial --recover``).
        force: replace an existing recording (or unfinished ``.partial``) at ``record``.
        record_source: free text stored as the recording's ``meta.source`` (the command line).

    Returns:
        The stopped app (counters ``frames_shown``/``frames_failed``, ``last_result``).

    Raises:
        SessionError: unknown method, a source with no frame, robot/keypoints unusable.
    """
    from ..presets import check_method
    from .config import METHODS

    try:
        check_method(method, METHODS, error=SessionError)
        first = source.read()
        if first is None:
            raise SessionError("live source gave no frame")
        session = LiveSession.create(
            source.meta, first, robot=robot, keypoints=keypoints, config=EstimatorConfig(method=method)
        )
        frames: Any = _Prepend(first, source)
        writer = None
        if record is not None:
            writer = live_writer(
                record, session.camera, session.fps, session.robot, robot, keypoints, force=force, source=record_source
            )
            frames = RecordedSource(frames, writer)  # each frame written as read, before the session uses it
        try:
            app = LiveApp(session, frames, host=host, port=port, on_frame=on_frame)
        except BaseException:
            if writer is not None:
                writer.abort()
            raise
    except BaseException:
        if hasattr(source, "close"):
            source.close()
        raise
    clean = False
    try:
        if on_start is not None:
            on_start(app)
        app.run(max_frames=max_frames)
        clean = True
    except KeyboardInterrupt:
        clean = True
    finally:
        app.stop()
        if hasattr(source, "close"):
            source.close()
        if writer is not None:
            writer.finish(clean)
    return app


class _Prepend:
    """``source`` with one frame already read put back in front."""

    def __init__(self, first: Frame, source: Any) -> None:
        self._first: Frame | None = first
        self._source = source
        self.meta = source.meta

    def read(self) -> Frame | None:
        if self._first is not None:
            frame, self._first = self._first, None
            return frame
        return self._source.read()
