"""The goal-weighted methods (``pickplace.config.GOAL_WEIGHTED``, beyond the paper): the keypoint weights against
the distance to the goal pixel's ray computed in the camera frame, and a whole episode whose estimator is handed
weights that grow for the keypoints near the goal as the hand approaches it."""

from __future__ import annotations

import numpy as np
import pytest

from kinedepth_viz.pickplace.config import EE_KEYPOINTS, GOAL_WEIGHTED, TaskConfig, pick_method_names
from kinedepth_viz.pickplace.episode import Episode
from kinedepth_viz.pickplace.perception import goal_weights
from kinedepth_viz.pickplace.run import trial_placements

FAST = TaskConfig(camera_preset="kinect_320x240")
ELL = FAST.goal_weight_length_m


def ray_distance_in_camera_frame(camera, p_base: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """|p × d| / |d| with p in the camera frame and d = K^-1 (u, v, 1): the distance from the pixel's ray."""
    p = camera.to_camera(p_base)
    d = np.linalg.solve(camera.K, np.r_[uv, 1.0])
    return np.linalg.norm(np.cross(p, d), axis=1) / np.linalg.norm(d)


def expected(camera, p_base: np.ndarray, uv: np.ndarray) -> np.ndarray:
    d = ray_distance_in_camera_frame(camera, p_base, uv)
    return np.where(d < 3 * ELL, np.exp(-0.5 * (d / ELL) ** 2), np.exp(-4.5))


def test_goal_weights_are_the_gaussian_of_the_distance_from_the_goal_ray() -> None:
    placement, seed = trial_placements(1, 0)[0]
    ep = Episode("kf_disparity_anchored_goal", placement, seed, FAST)
    cam = ep.camera
    rng = np.random.default_rng(0)
    uv = np.array([cam.width * 0.4, cam.height * 0.6])
    on_ray = cam.backproject(np.tile(uv, (5, 1)), rng.uniform(0.5, 2.0, 5))
    near = on_ray + rng.normal(0, 0.1, (5, 3))
    far = on_ray + rng.normal(0, 1.0, (5, 3))
    p = np.concatenate([on_ray, near, far])
    w = goal_weights(p, cam, uv, ELL)
    np.testing.assert_allclose(w, expected(cam, p, uv), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(w[:5], 1.0, atol=1e-9)  # on the ray
    assert w.min() == pytest.approx(np.exp(-4.5), rel=1e-9)  # far away: the floor
    with pytest.raises(ValueError, match="goal weight length"):
        goal_weights(p, cam, uv, 0.0)


def test_the_episode_hands_the_estimator_weights_that_grow_near_the_goal() -> None:
    """A whole trial of ``kf_disparity_anchored_goal``: each observation the estimator gets carries the weights
    of its keypoints' FK positions (this step's q) from the marker's ray, and the hand's keypoints gain weight
    as the hand approaches the marker while the base keypoint stays at the floor."""
    assert set(GOAL_WEIGHTED) <= set(pick_method_names())
    placement, seed = trial_placements(1, 0)[0]
    ep = Episode("kf_disparity_anchored_goal", placement, seed, FAST)
    seen: list[tuple[np.ndarray, object, bool, np.ndarray | None]] = []
    step = ep.estimator.step

    def recording_step(obs):
        seen.append((ep.q.copy(), obs, ep.held is not None, None if ep.marker_px is None else ep.marker_px.copy()))
        return step(obs)

    ep.estimator.step = recording_step
    ep.run()
    pre_grasp = [s for s in seen if not s[2]]
    assert len(pre_grasp) > 20
    n_ee = len(EE_KEYPOINTS)
    for q, obs, _, marker_px in pre_grasp[1:]:  # from the second frame on the goal is the marker's running pixel
        p = ep.observer.projector.keypoints_base(q)
        np.testing.assert_allclose(obs.weight, expected(ep.camera, p, marker_px), rtol=1e-9, atol=1e-12)
    first, last = pre_grasp[0][1].weight, pre_grasp[-1][1].weight
    assert first is not None  # the first frame already uses this frame's detection
    assert last[-n_ee:].max() > 0.3 and last[-n_ee:].max() > 10 * first[-n_ee:].max()
    assert last[0] == pytest.approx(np.exp(-4.5))  # the base link stays at the floor
    assert np.all(last[-n_ee:] > last[:2].max())  # near the goal the hand dominates the far arm


def test_the_base_method_gets_no_weights() -> None:
    placement, seed = trial_placements(1, 0)[0]
    ep = Episode("kf_disparity_anchored", placement, seed, FAST)
    ep._frame()
    assert ep.obs.weight is None and ep.goal_weighted is None


def test_relative_weights_with_every_keypoint_far_are_the_base_update_bit_for_bit() -> None:
    """``_rel``: the warm-up at home has every keypoint beyond 3ℓ of the marker's ray, so all weights are 1 and
    β is the base preset's exactly (the absolute weights give Σo / 0.011 there)."""
    placement, seed = trial_placements(1, 0)[0]
    base = Episode("kf_disparity_anchored", placement, seed, FAST)
    rel = Episode("kf_disparity_anchored_goal_rel", placement, seed, FAST)
    absolute = Episode("kf_disparity_anchored_goal", placement, seed, FAST)
    for _ in range(3):
        for ep in (base, rel, absolute):
            ep._frame()
        assert np.array_equal(rel.obs.weight, np.ones(len(rel.obs.weight)))
        assert np.array_equal(rel.beta, base.beta)
        np.testing.assert_allclose(absolute.obs.weight, np.exp(-4.5))
    assert not np.allclose(absolute.beta, base.beta, rtol=1e-3)
