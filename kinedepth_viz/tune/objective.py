"""The tuner's objectives: how good one setting of Σ0, Σt, Σo is on one recording (docs/tuning.md).

``score_recording`` replays a ``data.TuneRecording`` through the estimator the setting makes and
returns three numbers:

- ``heldout_m``, the leave-one-keypoint-out error (no ground truth): at each frame t and each valid
  keypoint i, the filter is predicted from its state after t-1 and updated with the frame's other
  keypoints only; that β̂_t^(-i) predicts the depth at r_t^i, scored against the kinematic depth o_t^i:
  e_t^i = |f(r_t^i; β̂_t^(-i)) - o_t^i|, and ``heldout_m`` is the mean over all (t, i). The filter
  itself then steps with every keypoint; the held-out branches are discarded.
- ``nis_calibration`` = |mean_t(NIS_t / n_t) - 1| over the frames with an update (no ground truth):
  the innovations are as large as the filter's S says when the mean NIS per degree of freedom is 1.
- ``scene_error_m``, the GT scene error (simulator recordings): the mean over frames of the mean
  |f(r; β̂_t) - Z_gt| over the task region's sampled pixels.

The methods it tunes are the Kalman presets that observe the keypoints (``TUNABLE_ESTIMATORS``); the
setting replaces the preset's Σ0, Σt and Σo and keeps its other options.
"""

from __future__ import annotations

import copy
import dataclasses
import warnings
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from ..core.regressors.registry import get_regressor
from ..presets import METHODS, MethodSpec
from .data import TuneRecording

__all__ = [
    "OBJECTIVES",
    "PARAMS",
    "TUNABLE_ESTIMATORS",
    "RecordingScore",
    "check_tunable",
    "make_tuned",
    "score_recording",
]

Objective = Literal["heldout", "nis", "gt"]
OBJECTIVES: tuple[str, ...] = ("heldout", "nis", "gt")
"""``heldout``: leave-one-keypoint-out error; ``nis``: NIS calibration; ``gt``: GT scene error."""
PARAMS: tuple[str, ...] = ("sigma0", "sigma_t", "sigma_o")
"""The tuned options: Σ0, Σt, Σo, each a scalar times I."""
TUNABLE_ESTIMATORS: tuple[str, ...] = ("kf", "kf_disparity")
"""Estimators whose presets ``tune`` accepts (Kalman filters: Σ0, Σt, Σo and a NIS)."""


def check_tunable(method: str, extra: Mapping[str, MethodSpec] | None = None) -> MethodSpec:
    """The preset ``method`` (of ``presets.METHODS`` or ``extra``) if ``tune`` can tune it.

    Raises:
        ValueError: unknown, not a Kalman filter on the keypoints, or anchored.
    """
    specs = {**METHODS, **(extra or {})}
    if method not in specs:
        raise ValueError(f"unknown method {method!r}; valid: {', '.join(tunable_methods())}")
    spec = specs[method]
    if spec.estimator not in TUNABLE_ESTIMATORS or spec.observation != "keypoints" or spec.anchored:
        raise ValueError(
            f"{method!r} cannot be tuned (tune takes the Kalman presets on the keypoints): {', '.join(tunable_methods())}"
        )
    return spec


def tunable_methods() -> tuple[str, ...]:
    """The presets of ``presets.METHODS`` that ``check_tunable`` accepts."""
    return tuple(
        m
        for m, s in METHODS.items()
        if s.estimator in TUNABLE_ESTIMATORS and s.observation == "keypoints" and not s.anchored
    )


def make_tuned(spec: MethodSpec, params: Mapping[str, float]) -> MethodSpec:
    """``spec`` with Σ0, Σt, Σo of ``params`` replacing its own (its other options kept)."""
    opts = {k: v for k, v in spec.options if k not in params}
    opts.update({k: float(params[k]) for k in PARAMS if k in params})
    desc = ", ".join(f"{k}={params[k]:.3g}" for k in PARAMS if k in params)
    return dataclasses.replace(spec, options=tuple(opts.items()), description=f"{spec.description}; tuned {desc}")


@dataclasses.dataclass(frozen=True)
class RecordingScore:
    """One setting scored on one recording (None: not computed, or nothing to score)."""

    heldout_m: float | None
    """Mean leave-one-keypoint-out error |f(r_t^i; β̂_t^(-i)) - o_t^i|, metres."""
    heldout_count: int
    """The (t, i) pairs it averages."""
    nis_per_dof: float | None
    """mean_t NIS_t / n_t over the frames with an update."""
    scene_error_m: float | None
    """Mean over frames of the GT scene error, metres; None without GT."""

    @property
    def nis_calibration(self) -> float | None:
        """|mean(NIS/n) - 1|."""
        return None if self.nis_per_dof is None else abs(self.nis_per_dof - 1.0)

    def value(self, objective: str) -> float | None:
        """The number ``objective`` minimises."""
        return {"heldout": self.heldout_m, "nis": self.nis_calibration, "gt": self.scene_error_m}[objective]

    def to_json(self) -> dict[str, Any]:
        """JSON dict."""
        return {
            "heldout_m": self.heldout_m,
            "heldout_count": self.heldout_count,
            "nis_per_dof": self.nis_per_dof,
            "nis_calibration": self.nis_calibration,
            "scene_error_m": self.scene_error_m,
        }


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def score_recording(rec: TuneRecording, spec: MethodSpec, *, heldout: bool = True, gt: bool = True) -> RecordingScore:
    """Replay ``rec`` through the estimator of ``spec`` (``make_tuned``'s) and score it (module docstring).

    Args:
        rec: the observed recording.
        spec: the method with the setting to score.
        heldout: compute the leave-one-keypoint-out error (M extra updates per frame).
        gt: compute the GT scene error when ``rec`` has GT.
    """
    from ..core.estimators.registry import make_estimator

    est = make_estimator(spec.estimator, **dict(spec.options))
    reg = get_regressor(est.family)
    valid = rec.valid()
    errs: list[float] = []
    nis_n: list[float] = []
    scene: list[float] = []
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        for t in range(rec.frames):
            if heldout:
                idx = np.flatnonzero(valid[t])
                if idx.size:
                    pred = _held_out_predictions(est, rec, t, idx, reg)
                    errs.extend(np.abs(pred - rec.depth_m[t, idx]).tolist())
            b = est.step(rec.observation(t))
            if b.nis is not None and b.num_used > 0:
                nis_n.append(b.nis / b.num_used)
            if gt and rec.has_gt:
                z = reg.apply(rec.scene_rel[t], b.mean).astype(np.float32)
                e = np.abs(z.astype(np.float64) - rec.scene_gt_m[t])
                e = e[np.isfinite(e)]
                scene.append(float(e.mean()) if e.size else np.nan)
    e = np.asarray(errs, dtype=np.float64)
    # a diverged filter predicts NaN/inf: the worst score, never a silently smaller mean
    held = float(np.mean(np.where(np.isfinite(e), e, 1e3))) if e.size else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        s = float(np.nanmean(scene)) if scene else float("nan")
    return RecordingScore(
        None if held is None else _finite(held),
        int(e.size),
        _finite(float(np.mean(nis_n))) if nis_n else None,
        _finite(s) if scene else None,
    )


def _held_out_predictions(est: Any, rec: TuneRecording, t: int, idx: np.ndarray, reg: Any) -> np.ndarray:
    """(len(idx),) depth predicted at each keypoint of ``idx`` by a step on frame ``t`` without it.

    The estimator's state is restored after each branch: ``set_state`` (the Kalman filters, whose
    state is β and P) or, for any other estimator, a deep copy per branch.
    """
    out = np.empty(idx.size)
    if hasattr(est, "set_state"):
        mean, cov = est.beta, est.beta_cov
        for j, i in enumerate(idx):
            b = est.step(rec.observation(t, hide=int(i)))
            out[j] = float(reg.apply(rec.rel[t, i : i + 1], b.mean)[0])
            est.set_state(mean, cov)
    else:
        for j, i in enumerate(idx):
            b = copy.deepcopy(est).step(rec.observation(t, hide=int(i)))
            out[j] = float(reg.apply(rec.rel[t, i : i + 1], b.mean)[0])
    return out
