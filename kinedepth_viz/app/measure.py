"""The app's measuring and settings interaction: scene clicks -> picks (readout, ruler), View from camera, Save settings.

``MeasureMixin`` is part of ``server.App`` (which provides ``server``, ``scene``, ``controls``, ``state``,
``session``, ``last_result`` and ``settings_path``). A click only writes the picks into ``AppState``'s display;
the loop re-lifts them every frame (``session.ReplaySession._readouts``) and ``_measure_markdown`` shows them.
The maths is ``readout`` (no viser).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import viser

from ..core.errors import one_line
from .config import DisplayConfig
from .frame_data import FrameResult
from .readout import NO_DEPTH, distance_markdown, pick_cloud, pick_image, readout_markdown
from .views import colour_bar

log = logging.getLogger(__name__)


class MeasureMixin:
    """Clicks, picks and settings of ``server.App``."""

    _missed_click: bool = False
    _bar_key: tuple | None = None

    def _show_measure(self, res: FrameResult, disp: DisplayConfig) -> None:
        """The readout panel (while there are picks or a missed click) and the colour bar (when its range moves)."""
        c = self.controls
        if disp.picks or self._missed_click:
            md = self._measure_markdown(res, disp)
            if c.readout.content != md:
                c.readout.content = md
        bar = (disp.colormap, *np.round(np.asarray(res.depth_range_m) / 0.05))  # 5 cm steps: redrawn seldom
        if bar != self._bar_key:
            self._bar_key = bar
            c.colour_bar.image = colour_bar(*res.depth_range_m, disp.colormap)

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
