"""The numbers panel of the app: one frame's β, errors, anchoring and the second method's numbers (markdown)."""

from __future__ import annotations

import numpy as np

from .anchor import status_line
from .config import EstimatorConfig
from .frame_data import FrameResult


def anchored_note(config: EstimatorConfig) -> str:
    return ", anchored to the static scene" if config.anchor else ""


def numbers_markdown(res: FrameResult, compute_s: float, draw_s: float, fps: float, n: int, skipped: int) -> str:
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
    lines.extend(second_lines(res))
    return "\n".join(lines)


def second_lines(res: FrameResult) -> list[str]:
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


class StageStats:
    """Sums of per-stage seconds over the frames shown (``FrameResult.stages`` plus the app's "images", "send")."""

    def __init__(self) -> None:
        self._sum: dict[str, float] = {}
        self.frames = 0

    def add(self, stages: dict[str, float], **more: float) -> None:
        self.frames += 1
        for k, v in {**stages, **more}.items():
            self._sum[k] = self._sum.get(k, 0.0) + float(v)

    def ms(self) -> dict[str, float]:
        """Mean milliseconds per frame of each stage."""
        return {k: 1e3 * v / max(self.frames, 1) for k, v in self._sum.items()}
