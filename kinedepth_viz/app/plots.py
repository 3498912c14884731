"""uPlot charts of a whole-recording re-run: β with ±2σ bands, keypoint/scene error, NIS, and with
static-scene anchoring its per-frame scale s_t, shift d_t and inlier fraction (``core.anchoring.AnchorTrack``)
under a status line on the shown frame's anchoring.

viser 1.1.1's plot handles have no click events, so a plot cannot seek where it is clicked; the "Seek to"
buttons (Replay tab) jump to where a curve peaks (``worst_frame``), the frame one would click.

The curves come from ``tuning.TuningResult`` (the estimator re-run over every frame with the current
settings), so moving a Σ slider redraws the whole history at once. uPlot has no append: each refresh
reassigns ``data``.
"""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as up

from ..core.anchoring import AnchorFit
from .anchor import status_line
from .tuning import TuningResult

MAX_PARAMS = 3
_X = {"x": up.Scale(time=False, auto=True)}
_COLORS = ("#1f77b4", "#d62728", "#2ca02c")


SEEK_TARGETS: dict[str, str] = {
    "max scene error": "scene_error_m",
    "max keypoint error": "kp_error_m",
    "max NIS": "nis",
}
"""The "Seek to" buttons: label -> the ``TuningResult`` curve whose largest value is sought."""


def worst_frame(res: TuningResult | None, target: str) -> int | None:
    """The frame where the re-run's curve ``target`` (a ``SEEK_TARGETS`` label) is largest; None: no such curve
    or no finite value on it."""
    curve = None if res is None or target not in SEEK_TARGETS else getattr(res, SEEK_TARGETS[target])
    if curve is None:
        return None
    a = np.asarray(curve, dtype=np.float64)
    ok = np.isfinite(a)
    return int(np.argmax(np.where(ok, a, -np.inf))) if ok.any() else None


def _now_series() -> up.Series:
    """The cursor: one marker at the frame shown (NaN elsewhere)."""
    return up.Series(label="now", stroke="#000000", width=0, points={"show": True, "size": 9, "fill": "#000000"})


def _at(i: int | None, a: np.ndarray) -> np.ndarray:
    """``a`` NaN everywhere except at index ``i`` (the cursor series of a curve)."""
    out = np.full(len(a), np.nan)
    if i is not None and 0 <= i < len(a):
        out[i] = a[i]
    return out


def _nan_to_none_safe(a: np.ndarray) -> np.ndarray:
    # uPlot draws gaps for NaN (sent as null by viser's float64 path): keep NaN, but no infinities.
    a = np.asarray(a, dtype=np.float64)
    return np.where(np.isfinite(a), a, np.nan)


class Plots:
    """The chart handles, created once inside the "Plots" tab."""

    def __init__(self, server: viser.ViserServer, tab: viser.GuiTabHandle, *, has_gt: bool) -> None:
        gui = server.gui
        x0 = np.array([0.0, 1.0])
        y0 = np.array([np.nan, np.nan])
        self.has_gt = has_gt
        with tab:
            self.beta: list[viser.GuiUplotHandle] = []
            for k in range(MAX_PARAMS):
                self.beta.append(
                    gui.add_uplot(
                        data=(x0, y0, y0, y0, y0),
                        series=(
                            up.Series(label="t [s]"),
                            up.Series(label=f"β[{k}]", stroke=_COLORS[k], width=2),
                            up.Series(label="+2σ", stroke="#999999", width=1),
                            up.Series(label="-2σ", stroke="#999999", width=1),
                            _now_series(),
                        ),
                        bands=(up.Band(series=(2, 3), fill="rgba(120,120,120,0.2)"),),
                        scales=_X,
                        title=f"β[{k}]",
                        aspect=2.0,
                    )
                )
            self.error = gui.add_uplot(
                data=(x0, y0, y0, y0, y0, y0),
                series=(
                    up.Series(label="t [s]"),
                    up.Series(label="keypoint [m]", stroke="#d62728", width=2),
                    up.Series(label="scene [m]", stroke="#1f77b4", width=2),
                    _now_series(),
                    up.Series(label="second: keypoint [m]", stroke="#d62728", width=1, dash=(6, 4)),
                    up.Series(label="second: scene [m]", stroke="#1f77b4", width=1, dash=(6, 4)),
                ),
                scales=_X,
                title="depth error vs GT",
                aspect=2.0,
                visible=has_gt,
            )
            self.nis = gui.add_uplot(
                data=(x0, y0, y0),
                series=(up.Series(label="t [s]"), up.Series(label="NIS", stroke="#9467bd", width=1), _now_series()),
                scales=_X,
                title="NIS",
                aspect=2.0,
            )
            self.second_beta = gui.add_uplot(
                data=(x0, y0, y0, y0),
                series=(
                    up.Series(label="t [s]"),
                    *(up.Series(label=f"β[{k}]", stroke=_COLORS[k], width=2, dash=(6, 4)) for k in range(MAX_PARAMS)),
                ),
                scales=_X,
                title="second method β",
                aspect=2.0,
                visible=False,
            )
            self.anchor_status = gui.add_markdown("", visible=False)
            self.anchor_fit = gui.add_uplot(
                data=(x0, y0, y0),
                series=(
                    up.Series(label="t [s]"),
                    up.Series(label="scale s", stroke="#1f77b4", width=2, scale="s"),
                    up.Series(label="shift d", stroke="#ff7f0e", width=2, scale="d"),
                ),
                scales={**_X, "s": up.Scale(auto=True), "d": up.Scale(auto=True)},
                axes=(up.Axis(), up.Axis(scale="s", label="s"), up.Axis(scale="d", label="d", side=1)),
                title="anchor: r_t = s_t r_ref + d_t",
                aspect=2.0,
                visible=False,
            )
            self.anchor_inliers = gui.add_uplot(
                data=(x0, y0),
                series=(up.Series(label="t [s]"), up.Series(label="inlier fraction", stroke="#2ca02c", width=2)),
                scales={**_X, "y": up.Scale(auto=False, range=(0.0, 1.05))},
                title="anchor: inlier fraction",
                aspect=2.0,
                visible=False,
            )
        self._anchor_summary = ""
        self._anchor_frame: tuple[int, AnchorFit | None] | None = None
        self._res: TuningResult | None = None
        self._second: TuningResult | None = None
        self.cursor: int | None = None
        """The frame the cursor marks (None: none yet)."""

    def worst_frame(self, target: str) -> int | None:
        """``worst_frame`` of the curves shown."""
        return worst_frame(self._res, target)

    def show_cursor(self, i: int) -> None:
        """Move the cursor (a marker on the β, error and NIS curves) to frame ``i``."""
        if i == self.cursor:
            return
        self.cursor = int(i)
        if self._res is not None:
            self.show(self._res)

    def show(self, res: TuningResult) -> None:
        """Redraw every chart from one re-run (with the cursor at ``cursor``)."""
        self._res = res
        i = self.cursor
        t = _nan_to_none_safe(res.t)
        p = res.beta.shape[1]
        for k, h in enumerate(self.beta):
            if k >= p:
                h.visible = False
                continue
            m = _nan_to_none_safe(res.beta[:, k])
            s = _nan_to_none_safe(res.beta_std[:, k])
            name = res.param_names[k] if k < len(res.param_names) else f"β[{k}]"
            h.title = f"β[{k}] ({name})" if name != f"β[{k}]" else name
            h.data = (t, m, m + 2 * s, m - 2 * s, _at(i, m))
            h.visible = True
        if self.has_gt and res.kp_error_m is not None and res.scene_error_m is not None:
            kp = _nan_to_none_safe(res.kp_error_m)
            kp2 = sc2 = np.full(len(t), np.nan)
            sec = self._second
            if sec is not None and sec.kp_error_m is not None and len(sec.t) == len(t):
                kp2, sc2 = _nan_to_none_safe(sec.kp_error_m), _nan_to_none_safe(sec.scene_error_m)
            self.error.data = (t, kp, _nan_to_none_safe(res.scene_error_m), _at(i, kp), kp2, sc2)
        nis = _nan_to_none_safe(res.nis)
        self.nis.data = (t, nis, _at(i, nis))
        track = res.anchor
        for h in (self.anchor_status, self.anchor_fit, self.anchor_inliers):
            h.visible = track is not None
        self._anchor_summary = "" if track is None else f"whole recording: {track.summary()}"
        if track is not None:
            self.anchor_fit.data = (t, _nan_to_none_safe(track.scale), _nan_to_none_safe(track.shift))
            self.anchor_inliers.data = (t, _nan_to_none_safe(track.inlier_frac))
        if self._anchor_frame is not None:
            self.show_anchor(*self._anchor_frame)

    def show_second(self, res: TuningResult | None) -> None:
        """The second method's curves (side by side): its β and, dashed beside the first's, its errors."""
        self._second = res
        self.second_beta.visible = res is not None
        if res is not None:
            t = _nan_to_none_safe(res.t)
            p = res.beta.shape[1]
            cols = [_nan_to_none_safe(res.beta[:, k]) if k < p else np.full(len(t), np.nan) for k in range(MAX_PARAMS)]
            self.second_beta.title = f"second method {res.config.method} β"
            self.second_beta.data = (t, *cols)
        if self._res is not None:
            self.show(self._res)

    def show_anchor(self, i: int, fit: AnchorFit | None) -> None:
        """The status line: frame ``i``'s anchoring (its reason when re-anchored or unavailable)."""
        self._anchor_frame = (i, fit)
        lines = [f"**anchor** frame {i}: {status_line(fit)}" if fit is not None else "**anchor** off"]
        if self._anchor_summary:
            lines.append(self._anchor_summary)
        content = "  \n".join(lines)
        if self.anchor_status.content != content:
            self.anchor_status.content = content
