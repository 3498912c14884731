"""The app's server loop: replay a recording at its frame rate and draw each frame in the browser.

``App`` wires a ``ReplaySession`` (viser-free core) to one viser server: scene nodes, controls,
plots and the background re-run. GUI callbacks only write ``AppState``. A frame that fails is logged
and skipped; the loop keeps going. A frame that cannot be read (``FrameError``) costs that frame only:
the session logs it once, the loop counts it (``frames_skipped``) and the numbers panel shows how
many of the recording's frames were skipped.

Pipelining: every call into the session (estimator step, metric depth, cloud, 2D views) runs on
one compute thread, in order; the loop thread only draws. While it sends frame i, the compute
thread already works on frame i + 1 (numpy, OpenCV and torch release the GIL, so the two cores
overlap). A guess that turns out wrong (seek, display change) is discarded and recomputed.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import viser

from ..core.errors import one_line
from ..io.recording.meta import FrameError
from .client_guard import ClientGuard
from .config import DisplayConfig, EstimatorConfig
from .frame_data import FrameResult
from .gui import Controls
from .measure import MeasureMixin
from .numbers import StageStats, anchored_note, numbers_markdown
from .plots import Plots
from .scene_view import SceneView
from .session import ReplaySession
from .state import AppState, apply_settings
from .tuning import Tuner
from .views import colormap_image, frustum_thumbnail

log = logging.getLogger(__name__)

CURSOR_PERIOD_S = 0.25
"""While playing, the plots' cursor moves at most this often."""
IMAGE_EVERY = 2
"""While playing, the 2D views and the frustum image are refreshed every this many frames."""


class App(MeasureMixin):
    """One running app: a viser server showing a replay session."""

    def __init__(
        self,
        session: ReplaySession,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        config: EstimatorConfig | None = None,
        display: DisplayConfig | None = None,
        image_width: int = 320,
        robot_meshes: str = "visual",
        torch_threads: int | None = 1,
        settings_path: str | Path | None = None,
    ) -> None:
        """Start the server and build the scene and controls.

        Args:
            settings_path: the settings file the "Save settings" button writes (``app.settings``; None: no button).
            torch_threads: torch intra-op threads (process-wide; None leaves torch's default). The
                LSTM is small: one thread steps it faster than two on 2 cores (47 vs 55 ms per
                hybrid step measured) and leaves the other core to drawing.
        """
        if torch_threads is not None:
            import torch

            torch.set_num_threads(int(torch_threads))
        self.session = session
        self.state = AppState(
            len(session), config or session.config, (display or DisplayConfig()).clamped(has_gt=session.has_gt)
        )
        session.set_config(self.state.config)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.guard = ClientGuard(self.server)
        try:
            self.server.gui.configure_theme(show_share_button=False, control_width="large")
            self.server.gui.set_panel_label("KineDepth-Viz")
            self.scene = SceneView(self.server, session, robot_meshes=robot_meshes)
            self.controls = Controls(self.server, session, self.state, on_seek_to=self._seek_to)
            self.plots = Plots(self.server, self.controls.plots_tab, has_gt=session.has_gt)
            self.tuner = Tuner(session, on_progress=self._on_progress)
            self.tuner2 = Tuner(session)  # the second method's curves (side by side)
        except Exception:
            self.guard.close()
            self.server.stop()
            raise
        self._image_width = image_width
        # The one thread that touches the session (estimator, caches): see the module docstring.
        self._compute = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kinedepth-compute")
        self._ahead: tuple[tuple, Future] | None = None
        self.image_every = IMAGE_EVERY
        self._stop = threading.Event()
        self._running = threading.Event()
        self._done = threading.Event()
        self._loop_thread: threading.Thread | None = None
        # The first whole-recording re-run starts now (it also fills the observation cache).
        self._config_version = self.state.snapshot().config_version
        self._rerun_started = time.perf_counter()
        self.tuner.submit(self.state.config)
        self._plot_generation = -1
        self._second_submitted = "none"
        self._second_generation = -1
        self._shown: tuple | None = None
        self._fps = 0.0
        self._dt_avg = 0.0
        self._last_shown: float | None = None
        self.frames_shown = 0
        self.stages = StageStats()
        """Per-stage compute and send times of the frames shown (``stages.ms()``: means in ms)."""
        self.frames_failed = 0
        self.frames_skipped = 0
        """Frames the loop skipped because they cannot be read (each time it met one)."""
        self.last_result: FrameResult | None = None
        self._missed_click = False
        self._cursor_at = 0.0
        self._bar_key: tuple | None = None
        self.settings_path = None if settings_path is None else Path(settings_path)
        self._wire_scene()

    @property
    def port(self) -> int:
        return self.server.get_port()

    def error_views_visible(self) -> bool:
        """Whether any ground-truth error view is shown (False for a recording without GT)."""
        return bool(self.plots.error.visible or self.controls.show_gt.visible)

    # ----------------------------------------------------------------- loop
    def run(self, *, max_frames: int | None = None, stop_event: threading.Event | None = None) -> None:
        """Run the loop until ``stop()``, ``stop_event`` or ``max_frames`` frames shown."""
        self._loop_thread = threading.current_thread()
        self._running.set()
        self._done.clear()
        try:
            self._run(max_frames, stop_event)
        finally:
            self._done.set()
            self._running.clear()

    def _run(self, max_frames: int | None, stop_event: threading.Event | None) -> None:
        next_time = time.perf_counter()
        while not self._stop.is_set() and not (stop_event is not None and stop_event.is_set()):
            if max_frames is not None and self.frames_shown + self.frames_failed + self.frames_skipped >= max_frames:
                break
            self.controls.keep_in_range()
            snap = self.state.snapshot()
            self._apply_config(snap)
            key = (snap.frame, snap.display, snap.config_version)
            # One message window per loop pass: every update of a frame (cloud, robot, panels, plots) reaches
            # the client together, and the websocket thread is woken once, not once per GUI handle (each
            # wake-up costs a GIL hand-over, ~1 ms a frame at 640x480 when they were separate).
            with self.server.atomic():
                if snap.playing or key != self._shown:
                    nxt = self._predict_next(snap) if snap.playing else None
                    self._show_frame(snap.frame, snap.display, key=key, next_key=nxt)
                    self._shown = key
                self._refresh_plots()
                self._refresh_second(snap.display.second_method)
            period = 1.0 / (self.session.fps * snap.speed)
            if snap.playing:
                self.state.advance(snap.frame)
                next_time = max(next_time + period, time.perf_counter() - period)
                delay = next_time - time.perf_counter()
            else:
                next_time = time.perf_counter()
                delay = 0.02
            if delay > 0:
                self._stop.wait(delay)

    def stop(self) -> None:
        """End the loop, the re-run thread and the server."""
        self._stop.set()
        if self._running.is_set() and threading.current_thread() is not self._loop_thread:
            self._done.wait(timeout=10.0)  # let the loop finish its frame before the server goes
        try:
            self._compute.shutdown(wait=True, cancel_futures=True)
            self.tuner.stop()
            self.controls.autotune.close()
            self.tuner2.stop()
            self.session.close()
        finally:
            self.server.stop()
            self.guard.close()

    # ----------------------------------------------------------------- steps
    def _apply_config(self, snap) -> None:
        if snap.config_version == self._config_version:
            return
        self._config_version = snap.config_version
        self._ahead = None  # computed with the old settings
        # on the compute thread: after any frame still computing
        rejected = self._compute.submit(apply_settings, self.session, self.state, snap).result()
        if rejected is not None:
            log.error("estimator settings rejected: %s", rejected)
            self.controls.rerun_info.content = f"**settings rejected:** {rejected}"
            self.controls.show_config(self.state.config)
            return
        self.controls.progress.value = 0.0
        self.controls.progress.visible = True
        self.controls.rerun_info.content = (
            f"re-running `{snap.config.method}` on `{snap.config.observations}`{anchored_note(snap.config)} "
            f"over {len(self.session)} frames..."
        )
        self._rerun_started = time.perf_counter()
        self.tuner.submit(snap.config)

    def _seek_to(self, target: str) -> None:
        """Pause at the frame where the plotted curve ``target`` peaks (the "Seek to" buttons; none: nothing)."""
        i = self.plots.worst_frame(target)
        if i is not None:
            self.state.set_playing(False)
            self.state.seek(i)

    def _on_progress(self, fraction: float) -> None:
        self.controls.progress.value = float(np.clip(100.0 * fraction, 0.0, 100.0))

    def _refresh_second(self, method: str) -> None:
        """Side by side: re-run the second method over the recording when it changes, plot it when done."""
        from .config import fit_regressor

        if method != self._second_submitted:
            self._second_submitted = method
            if method == "none":
                self._second_generation = -2  # a run still going is ignored
                self.plots.show_second(None)
            else:
                self._second_generation = self.tuner2.submit(fit_regressor(EstimatorConfig(method=method)))
            return
        if method == "none":
            return
        generation, res = self.tuner2.latest()
        if res is not None and generation == self._second_generation and res.config.method == method:
            self._second_generation = -2  # shown
            try:
                self.plots.show_second(res)
            except Exception as e:
                log.warning("second plot failed: %s", one_line(e))

    def _refresh_plots(self) -> None:
        generation, res = self.tuner.latest()
        if res is None or generation == self._plot_generation:
            return
        self._plot_generation = generation
        try:
            self.plots.show(res)
        except Exception as e:
            log.warning("plot refresh failed: %s", one_line(e))
        self.controls.progress.visible = False
        took = time.perf_counter() - getattr(self, "_rerun_started", time.perf_counter())
        self.controls.rerun_info.content = (
            f"re-run `{res.config.method}`/`{res.config.regressor}` on `{res.config.observations}`"
            f"{anchored_note(res.config)}: "
            f"{res.seconds:.2f} s compute, "
            f"{took:.2f} s to plot" + (f"; {len(res.skipped)} unreadable frames skipped" if res.skipped else "")
        )

    def _predict_next(self, snap) -> tuple | None:
        """The key of the frame playback shows next, if nothing changes (None at a stop)."""
        nxt = snap.frame + 1
        if nxt >= len(self.session):
            if not snap.loop:
                return None
            nxt = 0
        return (nxt, snap.display, snap.config_version)

    def _work(self, i: int, display: DisplayConfig, with_images: bool) -> tuple:
        """Compute thread: everything frame ``i`` needs, ready to assign."""
        res = self.session.result(i, display)
        poses = (self.scene.robot_poses(res.q), self.scene.cloud_payload(res.cloud_points))
        t_img = time.perf_counter()
        imgs = frustum = None
        # Only what is on screen is encoded: the 2D views while "Update views" is ticked (viser tells the server
        # nothing about which tab is open), the frustum's image while the camera is shown.
        if with_images and display.live_images:
            imgs = self.session.images(res, width=self._image_width, colormap=display.colormap)
        if with_images and display.show_frustum:
            if display.camera_image == "depth":
                frustum = colormap_image(res.depth_m, *res.depth_range_m, colormap=display.colormap, width=160)
            else:
                frustum = frustum_thumbnail(res.rgb)
        return res, imgs, frustum, poses, time.perf_counter() - t_img

    def _submit(self, key: tuple) -> Future:
        i, display, _ = key
        # While playing, the 2D views and the frustum image go out every ``image_every``-th frame
        # (JPEG encoding and resizing are a third of a 640x480 frame); paused, always.
        with_images = key[0] % max(1, self.image_every) == 0 or not self.state.playing
        return self._compute.submit(self._work, i, display, with_images)

    def _show_frame(
        self, i: int, display: DisplayConfig, *, key: tuple | None = None, next_key: tuple | None = None
    ) -> None:
        t0 = time.perf_counter()
        key = key or (i, display, self._config_version)
        ahead, self._ahead = self._ahead, None
        try:
            fut = ahead[1] if ahead is not None and ahead[0] == key else self._submit(key)
            res, imgs, frustum, poses, images_s = fut.result()
            if next_key is not None:  # start the next frame before drawing this one
                self._ahead = (next_key, self._submit(next_key))
            t_draw = time.perf_counter()
            disp = display.clamped(has_gt=self.session.has_gt)
            self.scene.update(
                res,
                disp,
                frustum_image=frustum,
                robot_poses=poses[0],
                cloud=poses[1],
                second=res.second_points,
                second_visible=disp.show_second_cloud,
            )
            c = self.controls
            if imgs is not None:
                c.img_rgb.image = imgs["rgb"]
                c.img_rel.image = imgs["rel"]
                c.img_metric.image = imgs["metric"]
                c.img_sigma.image = imgs["sigma"]
            c.frame.value = float(i)  # sliders hold floats (gui.Controls); the callback ignores it (client is None)
            self._show_measure(res, disp)
        except FrameError:
            self.frames_skipped += 1  # logged once by the session's bad_frames
            if next_key is not None and self._ahead is None:  # the next frame still computes ahead
                self._ahead = (next_key, self._submit(next_key))
            return
        except Exception:
            self.frames_failed += 1
            log.exception("frame %d failed; skipped", i)
            return
        now = time.perf_counter()
        # Frame rate from the interval between shown frames (compute overlaps drawing).
        dt = now - (self._last_shown if self._last_shown is not None else t0)
        self._last_shown = now
        # Average the interval, not the rate: one catch-up frame right after another would add
        # ~1000 fps to an average of rates.
        self._dt_avg = 0.9 * self._dt_avg + 0.1 * dt if self._dt_avg else dt
        self._fps = 1.0 / max(self._dt_avg, 1e-6)
        self.frames_shown += 1
        self.stages.add(res.stages, images=images_s, send=now - t_draw)
        self.last_result = res
        self.controls.numbers.content = numbers_markdown(
            res, res.compute_s, now - t_draw, self._fps, len(self.session), len(self.session.bad_frames)
        )
        self.plots.show_anchor(i, res.anchor)
        # The plots' cursor: every frame when paused, ~4 times a second while playing (each move resends the curves).
        if not self.state.playing or now - self._cursor_at >= CURSOR_PERIOD_S:
            self._cursor_at = now
            try:
                self.plots.show_cursor(i)
            except Exception as e:
                log.warning("plot cursor failed: %s", one_line(e))
