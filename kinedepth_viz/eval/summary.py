"""From per-frame scores to a method's ``schema_scores.ScoreBreakdown``: medians, parts, NIS.

Used by ``benchmark`` (one ``scoring.MethodTrace`` per trajectory, spread over trajectories) and
``recording_eval`` (one trace, spread over frames). A region's error on a frame is NaN where it had no
pixel (e.g. no object in view); such frames are left out of its statistics, and a statistic with
nothing to summarise is None.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np

from .parts import REGIONS, nis_band
from .schema_scores import ErrorStats, NisStats, ScoreBreakdown, finite_or_none
from .scoring import MethodTrace

__all__ = ["error_stats", "method_breakdown", "nis_stats"]


def _finite(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64).ravel()
    return x[np.isfinite(x)]


def error_stats(
    per_trajectory: Sequence[np.ndarray],
    pixel_fraction: Sequence[np.ndarray] | None = None,
    *,
    std_over: Literal["trajectories", "frames"] = "trajectories",
) -> ErrorStats:
    """Summary of a per-frame error given as one (T_k,) array per trajectory (NaN: not scored there).

    ``std_over``: the spread reported as ``std_m``: of the trajectory means (a benchmark) or of the
    frames (a recording).
    """
    if std_over not in ("trajectories", "frames"):
        raise ValueError(f"std_over must be 'trajectories' or 'frames', got {std_over!r}")
    traj = np.array([f.mean() if f.size else np.nan for f in map(_finite, per_trajectory)], dtype=np.float64)
    traj = traj[np.isfinite(traj)]
    frames = _finite(
        np.concatenate([np.asarray(x, dtype=np.float64).ravel() for x in per_trajectory])
        if len(per_trajectory)
        else np.zeros(0)
    )
    spread = traj if std_over == "trajectories" else frames
    px = None
    if pixel_fraction is not None and len(pixel_fraction):
        allpx = _finite(np.concatenate([np.asarray(x, dtype=np.float64).ravel() for x in pixel_fraction]))
        px = float(allpx.mean()) if allpx.size else None

    def stat(x: np.ndarray, f) -> float | None:
        return finite_or_none(f(x)) if x.size else None

    return ErrorStats(
        mean_m=stat(traj, np.mean),
        std_m=stat(spread, np.std),
        trajectory_median_m=stat(traj, np.median),
        frame_median_m=stat(frames, np.median),
        frame_p90_m=stat(frames, lambda x: np.percentile(x, 90)),
        frames=int(frames.size),
        pixel_fraction=px,
    )


def nis_stats(nis: Sequence[np.ndarray], dof: Sequence[np.ndarray], *, band: float = 0.95) -> NisStats | None:
    """NIS/n and the fraction inside the central ``band`` interval of χ²_n over every update.

    Args:
        nis: per trajectory, (T_k,) NIS of each frame (NaN: no update).
        dof: per trajectory, (T_k,) n of that update.

    Returns:
        None where no frame had an update with n >= 1 (an estimator that reports no NIS).
    """
    v = np.concatenate([np.asarray(x, dtype=np.float64).ravel() for x in nis]) if len(nis) else np.zeros(0)
    n = np.concatenate([np.asarray(x, dtype=np.float64).ravel() for x in dof]) if len(dof) else np.zeros(0)
    if v.shape != n.shape:
        raise ValueError(f"nis {v.shape} and dof {n.shape} differ in length")
    ok = np.isfinite(v) & (n >= 1)
    if not ok.any():
        return None
    v, n = v[ok], n[ok]
    lo, hi = nis_band(n, band)
    per_dof = v / n
    return NisStats(
        updates=int(v.size),
        mean_dof=float(n.mean()),
        mean_nis_per_dof=finite_or_none(per_dof.mean()),
        median_nis_per_dof=finite_or_none(np.median(per_dof)),
        in_band_fraction=float(np.mean((v >= lo) & (v <= hi))),
        band=band,
    )


def method_breakdown(
    traces: Sequence[MethodTrace],
    region_pixels: Sequence[Mapping[str, np.ndarray]],
    *,
    std_over: Literal["trajectories", "frames"] = "trajectories",
) -> ScoreBreakdown:
    """One method's ``ScoreBreakdown`` from its traces (one per trajectory) and each trajectory's
    ``Scores.region_pixels``."""

    def px(r: str) -> list[np.ndarray]:
        return [p[r] for p in region_pixels if r in p]

    regions = {
        r: error_stats(
            [t.region_error_m.get(r, np.full(t.scene_error_m.shape, np.nan)) for t in traces], px(r), std_over=std_over
        )
        for r in REGIONS
    }
    kp = np.concatenate([t.keypoint_error_m for t in traces], axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a keypoint never visible: all-NaN -> None
        kp_med = np.nanmedian(kp, axis=0) if kp.shape[0] else np.full(kp.shape[1], np.nan)
    return ScoreBreakdown(
        scene=error_stats([t.scene_error_m for t in traces], px("task"), std_over=std_over),
        regions=regions,
        keypoint_frame_median_m=tuple(finite_or_none(x) for x in kp_med),
        nis=nis_stats([t.nis for t in traces], [t.nis_dof for t in traces]),
    )
