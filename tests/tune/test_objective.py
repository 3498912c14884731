"""Tests of the tuner's objectives (``tune.objective``) and of what it observes (``tune.data``).

The leave-one-keypoint-out error and the NIS are checked against a Kalman filter written out here
with filterpy (predict, update on the other keypoints, predict the held-out one); the GT scene error
and the keypoint observations against ``eval.recording_eval.evaluate_recording`` on the same
recording (a second code path through the scoring loop).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from support import synthetic_tune_recording as synthetic

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.eval.recording_eval import evaluate_recording
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.presets import METHODS
from kinedepth_viz.robot.model import robot_with_keypoints
from kinedepth_viz.tune.data import TuneRecording, load_recording, observe_frames
from kinedepth_viz.tune.objective import check_tunable, make_tuned, score_recording


def _filterpy_scores(rec: TuneRecording, sigma0: float, sigma_t: float, sigma_o: float) -> tuple[float, float]:
    """(mean leave-one-out error, mean NIS/n) of the paper's poly2 KF written with filterpy."""

    def fresh(x, P):
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.x, kf.P, kf.F, kf.Q = x.copy(), P.copy(), np.eye(3), sigma_t * np.eye(3)
        return kf

    x, P = np.array([[0.0], [1.0], [0.0]]), sigma0 * np.eye(3)
    errs, nis = [], []
    for t in range(rec.frames):
        idx = np.flatnonzero(rec.visible[t])
        H = np.stack([rec.rel[t] ** 2, rec.rel[t], np.ones(rec.rel.shape[1])], axis=1)
        for i in idx:
            kf = fresh(x, P)
            kf.predict()
            others = idx[idx != i]
            if others.size:
                kf.dim_z = others.size
                kf.update(rec.depth_m[t, others][:, None], R=sigma_o * np.eye(others.size), H=H[others])
            errs.append(abs(float(H[i] @ kf.x[:, 0]) - rec.depth_m[t, i]))
        kf = fresh(x, P)
        kf.predict()
        if idx.size:
            kf.dim_z = idx.size
            kf.update(rec.depth_m[t, idx][:, None], R=sigma_o * np.eye(idx.size), H=H[idx])
            y = kf.y
            nis.append(float((y.T @ np.linalg.solve(kf.S, y))[0, 0]) / idx.size)
        x, P = kf.x.copy(), kf.P.copy()
    return float(np.mean(errs)), float(np.mean(nis))


@pytest.mark.parametrize("sigmas", [(1.0, 0.5, 0.03), (0.1, 1e-4, 1e-3), (10.0, 1e-7, 1e-5)])
def test_heldout_and_nis_match_a_filterpy_kalman_filter(sigmas) -> None:
    rec = synthetic(1)
    s0, st, so = sigmas
    score = score_recording(rec, make_tuned(METHODS["kf"], dict(sigma0=s0, sigma_t=st, sigma_o=so)))
    held, nis = _filterpy_scores(rec, s0, st, so)
    assert score.heldout_count == int(rec.visible.sum())
    assert score.heldout_m == pytest.approx(held, rel=1e-7)
    assert score.nis_per_dof == pytest.approx(nis, rel=1e-7)
    assert score.nis_calibration == pytest.approx(abs(nis - 1.0), rel=1e-7)
    assert score.scene_error_m is None  # no GT


def test_heldout_prefers_the_true_noise_level() -> None:
    """On data with 1 cm noise and a slow β, a matched filter beats the paper's Σ (which follows each frame)."""
    rec = synthetic(2, frames=30)
    matched = score_recording(rec, make_tuned(METHODS["kf"], dict(sigma0=1.0, sigma_t=1e-4, sigma_o=1e-4)))
    paper = score_recording(rec, make_tuned(METHODS["kf"], dict(sigma0=1.0, sigma_t=0.5, sigma_o=0.03)))
    assert matched.heldout_m < paper.heldout_m
    assert matched.nis_calibration < paper.nis_calibration  # σ_o² = 1e-4 is the noise's variance


def test_gt_scene_error_and_observations_agree_with_the_evaluation(tiny_sim_recording) -> None:
    rec = load_recording(tiny_sim_recording, scene_stride=1)
    ev = evaluate_recording(tiny_sim_recording, ["kf"], oracles=False)
    score = score_recording(rec, METHODS["kf"])
    assert score.scene_error_m == pytest.approx(ev.methods["kf"].scene_error_m, rel=1e-5)
    assert rec.frames == ev.frames and rec.has_gt
    counts = rec.valid().sum(axis=0)
    assert tuple(int(c) for c in counts) == ev.methods["kf"].keypoint_frames


def test_make_tuned_keeps_the_other_options() -> None:
    spec = make_tuned(METHODS["kf_disparity_gated"], dict(sigma0=0.2, sigma_t=3e-6, sigma_o=0.01))
    opts = dict(spec.options)
    assert (opts["sigma0"], opts["sigma_t"], opts["sigma_o"]) == (0.2, 3e-6, 0.01)
    assert opts["gate"] == 9.0 and opts["noise_model"] == "relative"
    assert check_tunable("kf_disparity_gated") is METHODS["kf_disparity_gated"]
    for bad in ("lstm", "kf_surface", "kf_anchored", "oracle_poly2", "nope"):
        with pytest.raises(ValueError, match="cannot be tuned|unknown method"):
            check_tunable(bad)


def test_recording_without_visible_keypoints(tiny_plane_recording, panda) -> None:
    rec = Recording.open(tiny_plane_recording)
    robot, spec = robot_with_keypoints(rec.meta.robot, rec.meta.keypoints_toml, recording=str(tiny_plane_recording))
    cam = rec[0].camera
    away = PinholeCamera.look_at(
        [1.6, 0.6, 0.9], [4.0, 3.0, 0.9], width=cam.width, height=cam.height, fx=float(cam.K[0, 0])
    )  # looking away from the robot
    frames = [dataclasses.replace(rec[i], camera=away) for i in range(3)]
    with pytest.raises(ValueError, match=r"^away: no keypoint is visible in any of its 3 frames: nothing to tune on$"):
        observe_frames(frames, robot, spec, name="away")
