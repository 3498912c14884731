"""The plots' "Seek to" buttons: the frame where a re-run's curve peaks (viser's plots have no click events)."""

from __future__ import annotations

import numpy as np

from kinedepth_viz.app.config import EstimatorConfig
from kinedepth_viz.app.plots import worst_frame
from kinedepth_viz.app.tuning import TuningResult


def _result(scene, nis, kp=None) -> TuningResult:
    n = len(nis)
    return TuningResult(
        config=EstimatorConfig(),
        t=np.arange(n) / 10.0,
        beta=np.zeros((n, 3)),
        beta_std=np.zeros((n, 3)),
        param_names=("b2", "b1", "b0"),
        kp_error_m=None if kp is None else np.asarray(kp, float),
        scene_error_m=None if scene is None else np.asarray(scene, float),
        nis=np.asarray(nis, float),
        seconds=0.0,
    )


def test_worst_frame_is_the_largest_finite_value() -> None:
    res = _result([0.02, np.nan, 0.09, np.inf, 0.05], [1.0, 7.0, np.nan, 2.0, 3.0], kp=[np.nan, 0.1, 0.0, 0.0, 0.0])
    assert worst_frame(res, "max scene error") == 2  # inf is a frame that could not be scored, not a peak
    assert worst_frame(res, "max NIS") == 1
    assert worst_frame(res, "max keypoint error") == 1


def test_no_curve_or_no_value_seeks_nowhere() -> None:
    assert worst_frame(None, "max NIS") is None
    assert worst_frame(_result(None, [np.nan, np.nan]), "max NIS") is None
    assert worst_frame(_result(None, [1.0, 2.0]), "max scene error") is None  # no ground truth
    assert worst_frame(_result(None, [1.0, 2.0]), "an unknown label") is None
