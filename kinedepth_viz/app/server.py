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
from .anchor import status_line
from .client_guard import ClientGuard
from .config import DisplayConfig, EstimatorConfig
from .frame_data import FrameResult
from .gui import Controls
from .plots import Plots
from .readout import NO_DEPTH, distance_markdown, pick_cloud, pick_image, readout_markdown
from .scene_view import SceneView
from .session import ReplaySession
from .state import AppState, apply_settings
from .tuning import Tuner
from .views import colormap_image, colour_bar, frustum_thumbnail

log = logging.getLogger(__name__)

CURSOR_PERIOD_S = 0.25
"""While playing, the plots' cursor moves at most this often."""
IMAGE_EVERY = 2
"""While playing, the 2D views and the frustum image are refreshed every this many frames."""


class App:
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
            self.controls = Controls(self.server, session, self.state)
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

    # ----------------------------------------------------------------- clicks
    def _wire_scene(self) -> None:
        @self.server.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            try:
                self.click(event.ray_origin, event.ray_direction)
            except Exception as e:  # a click never takes the app down
                log.warning("click ignored: %s", one_line(e))
                self._missed_click = True
                self.controls.readout.content = f"**{NO_DEPTH}**"

        if self.settings_path is not None:
            self.controls.save_settings.visible = True

            @self.controls.save_settings.on_click
            def _(_: viser.GuiEvent) -> None:
                self.save_settings()

        @self.controls.view_camera.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.controls.show_frustum.value = False  # from the camera its image would fill the view
                self.scene.view_from_camera(event.client)

    def save_settings(self) -> Path | None:
        """Write the current settings to ``settings_path`` (atomically); the panel says where, or why not."""
        from ..io.outputs import write_atomic
        from .settings import to_json

        if self.settings_path is None:
            return None
        try:
            write_atomic(self.settings_path, to_json(self.state.config, self.state.display))
        except OSError as e:
            self.controls.settings_info.content = f"**settings not saved:** {one_line(e)}"
            return None
        self.controls.settings_info.content = f"settings saved to `{self.settings_path}`"
        return self.settings_path

    def pixel_at(self, origin, direction) -> tuple[int, int] | None:
        """The full-resolution pixel a click ray picks in the shown frame: the camera image (frustum shown) or
        the metric cloud (shown), whichever is nearer along the ray; None: no depth here."""
        res = self.last_result
        if res is None:
            return None
        disp = self.state.display
        cam = self.session.camera
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        d = d / max(float(np.linalg.norm(d)), 1e-12)
        hits: list[tuple[float, tuple[int, int]]] = []
        if disp.show_frustum:
            px = pick_image(o, d, cam, self.scene.image_depth_m)
            if px is not None:
                p_hit = cam.backproject(np.array([px]), np.array([self.scene.image_depth_m]))[0]
                hits.append((float((p_hit - o) @ d), (int(round(px[0])), int(round(px[1])))))
        if disp.show_cloud and res.cloud_index is not None:
            k = pick_cloud(o, d, res.cloud_points, radius_m=0.5 * disp.point_size)
            if k is not None:
                row, col = divmod(int(res.cloud_index[k]), res.depth_m.shape[1])
                hits.append((float((res.cloud_points[k] - o) @ d), (col * res.stride, row * res.stride)))
        return min(hits)[1] if hits else None

    def click(self, origin, direction) -> tuple[int, int] | None:
        """A click in the scene: read the picked pixel (readout) or add a ruler end; the loop re-lifts picks."""
        uv = self.pixel_at(origin, direction)
        self._missed_click = uv is None
        disp = self.state.display
        if uv is None:
            if disp.pick_mode == "readout":
                self.state.update_display(picks=())
            self.controls.readout.content = self._measure_markdown(self.last_result, disp)
            return None
        picks = (uv,) if disp.pick_mode == "readout" or len(disp.picks) >= 2 else (*disp.picks, uv)
        self.state.update_display(picks=picks)
        return uv

    def _measure_markdown(self, res: FrameResult | None, disp: DisplayConfig) -> str:
        lines = [f"**{NO_DEPTH}** (last click)"] if self._missed_click else []
        reads = res.readouts if res is not None and res.readouts and disp.picks else ()
        frame = None if res is None else res.index
        if disp.pick_mode == "ruler":
            for k, r in enumerate(reads):
                lines.append(f"**{'AB'[k]}** " + readout_markdown(r, frame=frame))
            lines.append(distance_markdown(None if res is None else res.distance, len(reads)))
        elif reads:
            lines.append(readout_markdown(reads[-1], frame=frame))
        if not lines:
            lines.append("*click the metric cloud or the camera image (Display: Camera)*")
        return "\n\n".join(lines)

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
            f"re-running `{snap.config.method}` on `{snap.config.observations}`{_anchored(snap.config)} "
            f"over {len(self.session)} frames..."
        )
        self._rerun_started = time.perf_counter()
        self.tuner.submit(snap.config)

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
            f"{_anchored(res.config)}: "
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
        poses = self.scene.robot_poses(res.q)
        imgs = frustum = None
        if with_images:
            imgs = self.session.images(res, width=self._image_width, colormap=display.colormap)
            if display.camera_image == "depth":
                frustum = colormap_image(res.depth_m, *res.depth_range_m, colormap=display.colormap, width=160)
            else:
                frustum = frustum_thumbnail(res.rgb)
        return res, imgs, frustum, poses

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
            res, imgs, frustum, poses = fut.result()
            if next_key is not None:  # start the next frame before drawing this one
                self._ahead = (next_key, self._submit(next_key))
            t_draw = time.perf_counter()
            disp = display.clamped(has_gt=self.session.has_gt)
            self.scene.update(
                res,
                disp,
                frustum_image=frustum,
                robot_poses=poses,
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
            if disp.picks or self._missed_click:
                md = self._measure_markdown(res, disp)
                if c.readout.content != md:
                    c.readout.content = md
            bar = (disp.colormap, round(res.depth_range_m[0], 2), round(res.depth_range_m[1], 2))
            if bar != self._bar_key:
                self._bar_key = bar
                c.colour_bar.image = colour_bar(*res.depth_range_m, disp.colormap)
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
        self.last_result = res
        self.controls.numbers.content = _numbers_markdown(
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


def _anchored(config: EstimatorConfig) -> str:
    return ", anchored to the static scene" if config.anchor else ""


def _numbers_markdown(res: FrameResult, compute_s: float, draw_s: float, fps: float, n: int, skipped: int) -> str:
    lines = [
        f"**frame** {res.index + 1}/{n}, t = {res.t:.2f} s  ",
        f"**compute** {1e3 * compute_s:.1f} ms, **draw** {1e3 * draw_s:.1f} ms, {fps:.0f} fps  ",
    ]
    if skipped:
        lines.append(f"**skipped** {skipped} unreadable frame{'s' if skipped > 1 else ''} (see the log)  ")
    if res.estimate is not None:
        b = ", ".join(f"{x:.4g}" for x in res.estimate.mean)
        nis = "-" if res.estimate.nis is None else f"{res.estimate.nis:.2f}"
        lines.append(f"**β** [{b}], keypoints used {res.estimate.num_used}, NIS {nis}  ")
    else:
        lines.append("**β** estimator failed on this frame (previous β shown)  ")
    if res.anchor is not None:
        lines.append(f"**anchor** {status_line(res.anchor)}  ")
    if res.scene_error_m is not None:
        lines.append(f"**scene error** {100 * res.scene_error_m:.1f} cm  ")
    if res.kp_error_m is not None:
        cells = " ".join("-" if not np.isfinite(e) else f"{100 * e:.1f}" for e in res.kp_error_m)
        lines.append(f"**keypoint error (cm)** {cells}  ")
    lines.extend(_second_lines(res))
    return "\n".join(lines)


def _second_lines(res: FrameResult) -> list[str]:
    """The second method's numbers (side by side), beside the first's."""
    if res.second_error is not None:
        return [f"**second method** cannot run: {res.second_error}"]
    if res.second_method is None:
        return []
    est = res.second_estimate
    if est is None:
        return [f"**second** `{res.second_method}`: no estimate yet"]
    b = ", ".join(f"{x:.4g}" for x in est.mean)
    lines = [f"**second** `{res.second_method}` β [{b}]  "]
    if res.second_scene_error_m is not None:
        lines.append(f"**second scene error** {100 * res.second_scene_error_m:.1f} cm  ")
    if res.second_kp_error_m is not None and np.isfinite(res.second_kp_error_m).any():
        lines.append(f"**second keypoint error (mean)** {100 * np.nanmean(res.second_kp_error_m):.1f} cm")
    return lines


def serve(
    data: str | Path,
    *,
    method: str = "kf",
    host: str = "127.0.0.1",
    port: int = 8080,
    source: object | None = None,
    support_plane: object | None = None,
    settings: str | Path | None = None,
) -> None:
    """Open ``data`` (fails before any server starts) and serve the app until Ctrl-C.

    ``source``: frames to replay instead of the recording at ``data`` (see ``ReplaySession.open``).
    ``support_plane``: the ``observe.sources.SupportPlane`` offered as keypoints+plane (None: not offered).
    ``settings``: a settings file (``app.settings``) to start from if it exists (its method wins over
    ``method``), and that "Save settings" writes.
    """
    from ..io.outputs import check_output
    from ..presets import check_method
    from .config import METHODS, fit_regressor
    from .session import SessionError
    from .settings import load

    check_method(method, METHODS, error=SessionError)
    config, display = fit_regressor(EstimatorConfig(method=method)), None
    if settings is not None:
        check_output(settings, flag="--settings", inputs={"--data": data}, force=True)
        if Path(settings).exists():
            config, display = load(settings, has_gt=True)
    session = ReplaySession.open(data, config=config, source=source, support_plane=support_plane)
    if display is not None:
        display = display.clamped(has_gt=session.has_gt)
    app = App(session, host=host, port=port, config=session.config, display=display, settings_path=settings)
    print(f"KineDepth-Viz: http://{host}:{app.port} ({len(session)} frames, {session.fps:g} fps)", flush=True)
    if session.plane_obs is not None:
        pl = session.plane_obs.plane
        print(
            f"support plane z = {pl.top_z:g} m over x, y = {pl.region_xy_m}: Observations keypoints+plane offered",
            flush=True,
        )
    try:
        app.run()
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
