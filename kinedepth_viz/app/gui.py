"""The control panel: playback, estimator, display, live numbers and 2D views.

Callbacks only write ``AppState`` (tiny, thread-safe); the server loop reads it and owns the
estimator. Values the loop pushes back into a control (the frame slider during playback) arrive with
``event.client is None`` and are ignored, so they never feed back into the state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from .autotune import AutoTunePanel
from .config import (
    CAMERA_IMAGES,
    COLOR_MODES,
    COLORMAPS,
    LOG10_RANGES,
    MAX_DEPTH_RANGE_M,
    METHODS,
    PICK_MODES,
    TAU_RANGE,
    EstimatorConfig,
    fixed_controls,
    preset_markdown,
    supported_regressors,
)
from .plane_obs import NO_PLANE_MESSAGE
from .plots import SEEK_TARGETS
from .session import ReplaySession
from .sliders import in_range, pow10, variances_markdown
from .state import AppState

HELP_PATH = Path(__file__).resolve().parents[2] / "static" / "help.md"


def _from_user(event: viser.GuiEvent) -> bool:
    return event.client is not None


class Controls:
    """All GUI handles of the app, wired to an ``AppState``."""

    def __init__(
        self,
        server: viser.ViserServer,
        session: ReplaySession,
        state: AppState,
        *,
        on_seek_to: Callable[[str], None] = lambda target: None,
    ) -> None:
        """``on_seek_to(target)``: what a "Seek to" button does (target: a ``plots.SEEK_TARGETS`` label)."""
        gui = server.gui
        self._on_seek_to = on_seek_to
        self._state = state
        self._session = session
        cfg = state.config
        disp = state.display
        n = len(session)
        tabs = gui.add_tab_group()

        # ------------------------------------------------------------- playback
        with tabs.add_tab("Replay", viser.Icon.PLAYER_PLAY):
            self.play = gui.add_button("Play / pause", icon=viser.Icon.PLAYER_PAUSE)
            self.frame = gui.add_slider("Frame", min=0, max=max(n - 1, 1), step=1, initial_value=0.0)
            self.steps = gui.add_button_group("Step", options=("-10", "-1", "+1", "+10"))
            # viser's plots take no clicks: these pause where a curve of the Plots tab peaks (plots.worst_frame).
            self.seek_to = gui.add_button_group(
                "Seek to", options=tuple(k for k in SEEK_TARGETS if session.has_gt or k == "max NIS")
            )
            self.speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
            self.loop = gui.add_checkbox("Loop", initial_value=True)
            self.numbers = gui.add_markdown("*starting...*")
            with gui.add_folder("Estimator"):
                self.method = gui.add_dropdown(
                    "Method",
                    METHODS,
                    initial_value=cfg.method,
                    hint="Every preset of the registry (presets.METHODS): an estimator with fixed options, "
                    "an observation source and anchoring; controls a preset fixes are disabled",
                )
                self.preset_info = gui.add_markdown(preset_markdown(cfg.method))
                self.anchor = gui.add_checkbox(
                    "Anchor to static scene",
                    initial_value=cfg.anchor,
                    hint="Align each frame's relative depth to a reference of the static scene (outside the "
                    "robot's silhouette) and estimate β in its coordinates: the depth model's per-frame scale "
                    "and shift drop out. Regressors poly2, linear, inverse_affine only",
                )
                fams = supported_regressors(cfg.method)
                self.regressor = gui.add_dropdown(
                    "Regressor",
                    fams,
                    initial_value=cfg.regressor if cfg.regressor in fams else fams[0],
                    hint="Only the families the method runs with",
                )
                choices = getattr(session, "observation_choices", ("keypoints",))
                self.observations = gui.add_dropdown(
                    "Observations",
                    choices,
                    initial_value=cfg.observations if cfg.observations in choices else choices[0],
                    hint="keypoints: the M robot keypoints (the paper); keypoints+plane: also 64 pixels of the "
                    "support plane the robot stands on, depth from geometry (errors scored at the keypoints)",
                )
                self.observations_note = gui.add_markdown(
                    "" if "keypoints+plane" in choices else f"*{NO_PLANE_MESSAGE}*"
                )
                self.sigma0 = self._log_slider(
                    gui, "Σ0", "sigma0", cfg.sigma0, "log10 of the variance Σ0 of the initial β"
                )
                self.sigma_t = self._log_slider(
                    gui, "Σt", "sigma_t", cfg.sigma_t, "log10 of the variance Σt of the process noise (per frame)"
                )
                self.sigma_o = self._log_slider(
                    gui, "Σo", "sigma_o", cfg.sigma_o, "log10 of the variance Σo of the observation noise (m²)"
                )
                self.lstm_lr = self._log_slider(
                    gui, "LSTM lr", "lstm_lr", cfg.lstm_lr, "log10 of the LSTM learning rate"
                )
                self.variances = gui.add_markdown(variances_markdown(cfg))
                self.tau = gui.add_slider(
                    "τ",
                    min=TAU_RANGE[0],
                    max=TAU_RANGE[1],
                    step=1,
                    initial_value=float(cfg.tau),
                    hint="LSTM optimisation steps per frame",
                )
                self.reset = gui.add_button("Reset estimator", icon=viser.Icon.REFRESH)
            with gui.add_folder("Side by side"):
                self.second_method = gui.add_dropdown(
                    "Second method",
                    ("none", *METHODS),
                    initial_value=disp.second_method,
                    hint="Run a second preset (its defaults) on the same frames: its cloud in blue, its numbers "
                    "below the first's, its error and β curves in the Plots tab",
                )
                self.show_second = gui.add_checkbox("Second cloud", initial_value=disp.show_second_cloud)
                self.second_info = gui.add_markdown("")
                self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
                self.rerun_info = gui.add_markdown("")
            self.autotune = AutoTunePanel(server, session, state, self)

        # ------------------------------------------------------------- display
        with tabs.add_tab("Display", viser.Icon.EYE):
            modes = COLOR_MODES if session.has_gt else tuple(m for m in COLOR_MODES if m != "error")
            self.color_mode = gui.add_dropdown("Colour", modes, initial_value=disp.color_mode)
            self.point_size = gui.add_slider(
                "Point size", min=0.001, max=0.03, step=0.001, initial_value=disp.point_size
            )
            self.max_points = gui.add_slider(
                "Max points", min=1_000, max=100_000, step=1_000, initial_value=float(disp.max_points)
            )
            self.max_depth = gui.add_slider(
                "Max depth (m)",
                min=MAX_DEPTH_RANGE_M[0],
                max=MAX_DEPTH_RANGE_M[1],
                step=0.1,
                initial_value=disp.max_depth_m,
                hint="Drop cloud points farther from the camera (depth) than this: pixels with no surface "
                "(background) still get a regressed depth",
            )
            self.hide_floor = gui.add_checkbox(
                "Hide no-surface pixels",
                initial_value=disp.hide_rel_floor,
                hint="Drop pixels at the relative depth's per-frame minimum (the depth model's far limit: "
                "background with no surface); they would form a flat wall of points",
            )
            self.show_cloud = gui.add_checkbox("Metric cloud", initial_value=disp.show_cloud)
            self.show_gt = gui.add_checkbox("GT cloud", initial_value=disp.show_gt_cloud, visible=session.has_gt)
            self.show_baseline = gui.add_checkbox("Affine baseline cloud", initial_value=disp.show_baseline_cloud)
            self.show_robot = gui.add_checkbox("Robot", initial_value=disp.show_robot)
            self.show_keypoints = gui.add_checkbox("Keypoints", initial_value=disp.show_keypoints)
            self.show_frustum = gui.add_checkbox("Camera", initial_value=disp.show_frustum)
            self.camera_image = gui.add_dropdown(
                "Camera image",
                CAMERA_IMAGES,
                initial_value=disp.camera_image,
                hint="What the camera frustum shows; a click on it reads that pixel",
            )
            self.view_camera = gui.add_button("View from camera", icon=viser.Icon.CAMERA)
            with gui.add_folder("Depth colours"):
                self.colormap = gui.add_dropdown(
                    "Colormap",
                    COLORMAPS,
                    initial_value=disp.colormap,
                    hint="Depth, σ and error colours: views and cloud",
                )
                self.depth_auto = gui.add_checkbox(
                    "Auto range",
                    initial_value=disp.depth_auto,
                    hint="Depth colour range from the frame's 2nd-98th percentiles; off: the min/max sliders",
                )
                self.depth_min = gui.add_slider(
                    "Depth min (m)", min=0.0, max=MAX_DEPTH_RANGE_M[1], step=0.05, initial_value=disp.depth_min_m
                )
                self.depth_max = gui.add_slider(
                    "Depth max (m)", min=0.0, max=MAX_DEPTH_RANGE_M[1], step=0.05, initial_value=disp.depth_max_m
                )
                self.colour_bar = gui.add_image(np.full((44, 320, 3), 255, np.uint8), label="depth (m)", format="png")
            self.save_settings = gui.add_button("Save settings", icon=viser.Icon.DEVICE_FLOPPY, visible=False)
            self.settings_info = gui.add_markdown("")

        # ------------------------------------------------------------- measure
        with tabs.add_tab("Measure", viser.Icon.RULER):
            self.pick_mode = gui.add_dropdown(
                "Click",
                PICK_MODES,
                initial_value=disp.pick_mode,
                hint="readout: a click on the cloud or the camera image reads that pixel's depth; ruler: two "
                "clicks give the 3D distance (picks are pixels, re-lifted every frame with its β)",
            )
            self.readout = gui.add_markdown("*click the metric cloud or the camera image*")
            self.clear_picks = gui.add_button("Clear picks", icon=viser.Icon.TRASH)

        # ------------------------------------------------------------- 2D views
        with tabs.add_tab("Images", viser.Icon.PHOTO):
            self.live_images = gui.add_checkbox(
                "Update views",
                initial_value=disp.live_images,
                hint="Encode and send these views every frame; off they cost nothing (the browser does not tell "
                "the server which tab is open)",
            )
            blank = np.zeros((24, 32, 3), dtype=np.uint8)
            self.img_rgb = gui.add_image(blank, label="RGB + keypoints", format="jpeg")
            self.img_rel = gui.add_image(blank, label="relative depth", format="jpeg")
            lo, hi = session.depth_range_m
            self.img_metric = gui.add_image(blank, label=f"metric depth [{lo:.1f}, {hi:.1f}] m", format="jpeg")
            self.img_sigma = gui.add_image(blank, label="σ [0, 0.1] m", format="jpeg")

        self.plots_tab = tabs.add_tab("Plots", viser.Icon.CHART_LINE)
        with tabs.add_tab("Help", viser.Icon.HELP):
            gui.add_markdown(HELP_PATH.read_text() if HELP_PATH.is_file() else "See the README.")
        self._sliders = (
            self.frame,
            self.speed,
            self.sigma0,
            self.sigma_t,
            self.sigma_o,
            self.lstm_lr,
            self.tau,
            self.point_size,
            self.max_points,
            self.max_depth,
            self.depth_min,
            self.depth_max,
        )
        self._wire()
        self.show_method(cfg)

    def keep_in_range(self) -> None:
        """Clamp every slider back into its range; the loop calls this each turn. The callbacks clamp too,
        but viser runs none for a client it has not registered (no camera message yet), nor for a value
        equal to the current one, so a forged value could otherwise stay."""
        for handle in self._sliders:
            in_range(handle)

    @staticmethod
    def _log_slider(gui: viser.GuiApi, label: str, key: str, value: float, hint: str) -> viser.GuiSliderHandle:
        lo, hi = LOG10_RANGES[key]
        v = min(max(math.log10(value), lo), hi)
        return gui.add_slider(
            label,
            min=lo,
            max=hi,
            step=0.1,
            initial_value=round(v, 1),
            hint=f"{hint}: the slider shows log10, e.g. -1.5 = 10^-1.5 ≈ 0.032",
        )

    def _wire(self) -> None:
        st = self._state

        @self.play.on_click
        def _(_: viser.GuiEvent) -> None:
            st.toggle_playing()

        @self.frame.on_update
        def _(e: viser.GuiEvent) -> None:
            frame = in_range(self.frame)
            if _from_user(e):
                st.set_playing(False)
                st.seek(frame)

        self.seek_to.on_click(lambda _: self._on_seek_to(self.seek_to.value))

        @self.steps.on_click
        def _(_: viser.GuiEvent) -> None:
            try:
                st.step(int(self.steps.value))
            except ValueError:
                pass

        self.speed.on_update(lambda _: st.set_speed(in_range(self.speed)))
        self.loop.on_update(lambda _: st.set_loop(self.loop.value))
        self.method.on_update(lambda _: self._set_method(self.method.value))
        self.anchor.on_update(lambda _: st.update_config(anchor=bool(self.anchor.value)))
        self.regressor.on_update(lambda _: st.update_config(regressor=self.regressor.value))
        self.observations.on_update(lambda _: st.update_config(observations=self.observations.value))
        for handle, key in (
            (self.sigma0, "sigma0"),
            (self.sigma_t, "sigma_t"),
            (self.sigma_o, "sigma_o"),
            (self.lstm_lr, "lstm_lr"),
        ):
            handle.on_update(lambda _, h=handle, k=key: self._set_log(k, in_range(h)))
        self.tau.on_update(lambda _: st.update_config(tau=int(in_range(self.tau))))
        self.reset.on_click(lambda _: st.request_reset())

        self.color_mode.on_update(lambda _: st.update_display(color_mode=self.color_mode.value))
        self.colormap.on_update(lambda _: st.update_display(colormap=self.colormap.value))
        self.camera_image.on_update(lambda _: st.update_display(camera_image=self.camera_image.value))
        self.depth_auto.on_update(lambda _: st.update_display(depth_auto=bool(self.depth_auto.value)))
        self.depth_min.on_update(lambda _: st.update_display(depth_min_m=float(in_range(self.depth_min))))
        self.depth_max.on_update(lambda _: st.update_display(depth_max_m=float(in_range(self.depth_max))))
        self.pick_mode.on_update(lambda _: st.update_display(pick_mode=self.pick_mode.value, picks=()))
        self.clear_picks.on_click(lambda _: st.update_display(picks=()))
        self.live_images.on_update(lambda _: st.update_display(live_images=bool(self.live_images.value)))
        self.second_method.on_update(lambda _: st.update_display(second_method=self.second_method.value))
        self.show_second.on_update(lambda _: st.update_display(show_second_cloud=bool(self.show_second.value)))
        self.point_size.on_update(lambda _: st.update_display(point_size=in_range(self.point_size)))
        self.max_points.on_update(lambda _: st.update_display(max_points=int(in_range(self.max_points))))
        self.max_depth.on_update(lambda _: st.update_display(max_depth_m=float(in_range(self.max_depth))))
        for handle, field in (
            (self.hide_floor, "hide_rel_floor"),
            (self.show_cloud, "show_cloud"),
            (self.show_gt, "show_gt_cloud"),
            (self.show_baseline, "show_baseline_cloud"),
            (self.show_robot, "show_robot"),
            (self.show_keypoints, "show_keypoints"),
            (self.show_frustum, "show_frustum"),
        ):
            handle.on_update(lambda _, h=handle, f=field: st.update_display(**{f: bool(h.value)}))

    def show_config(self, cfg: EstimatorConfig) -> None:
        """Put the choices of ``cfg`` back into their controls (after the session rejected a change).

        The callbacks this fires write the same values back: no change, nothing re-runs.
        """
        for handle, value in (
            (self.method, cfg.method),
            (self.regressor, cfg.regressor),
            (self.observations, cfg.observations),
            (self.anchor, cfg.anchor),
        ):
            if handle.value != value:
                handle.value = value
        self.show_method(cfg)

    def _set_method(self, method: str) -> None:
        """A method change: offer only its families, disable what the preset fixes, then apply.

        The families are the method's own (anchored only if the preset anchors): ticking "Anchor" on a family
        that cannot be anchored is refused in one line, as before, rather than changing the family unasked.
        """
        from ..presets import METHODS as PRESETS

        if method not in METHODS:
            return
        old = self._state.config
        fams = supported_regressors(method)
        reg = self.regressor.value if self.regressor.value in fams else fams[0]
        # leaving an anchored preset for one that does not anchor: anchoring off (the preset had forced it)
        anchor = False if PRESETS[old.method].anchored and not PRESETS[method].anchored else old.anchor
        cfg = self._state.update_config(method=method, anchor=anchor, regressor=reg)
        self.show_method(cfg)

    def show_method(self, cfg: EstimatorConfig) -> None:
        """Show ``cfg``'s preset: its fixed options, its regressor families, fixed controls disabled."""
        fams = supported_regressors(cfg.method)
        if tuple(self.regressor.options) != fams:
            self.regressor.options = fams
        if self.regressor.value != cfg.regressor and cfg.regressor in fams:
            self.regressor.value = cfg.regressor
        self.preset_info.content = preset_markdown(cfg.method)
        fixed = fixed_controls(cfg.method)
        for handle, key in (
            (self.sigma0, "sigma0"),
            (self.sigma_t, "sigma_t"),
            (self.sigma_o, "sigma_o"),
            (self.lstm_lr, "lstm_lr"),
            (self.tau, "tau"),
        ):
            handle.disabled = key in fixed
        from ..presets import METHODS as PRESETS

        spec = PRESETS[cfg.method]
        self.anchor.disabled = spec.anchored
        if self.anchor.value != cfg.anchor:
            self.anchor.value = cfg.anchor
        self.observations.disabled = spec.observation != "keypoints"

    def _set_log(self, key: str, log10_value: float) -> None:
        cfg = self._state.update_config(**{key: pow10(log10_value)})
        self.variances.content = variances_markdown(cfg)
