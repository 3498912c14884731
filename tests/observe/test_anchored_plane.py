"""Anchoring maps every observed r of a frame into reference coordinates the same way, keypoints and
support-plane pixels alike, and the ``*_plane_anchored`` presets are the plane presets, anchored.

Truth computed another way: the observation transformed by hand, r' = (r - d_t) / s_t on every entry,
stepped through the un-anchored estimator; the anchored estimator's inner state must equal it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinedepth_viz.core.anchoring import AnchorFit
from kinedepth_viz.core.estimators.anchored import AnchoredEstimator, reparametrize
from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.types import Observation
from kinedepth_viz.eval.report import EXTRA_ASSUMPTIONS
from kinedepth_viz.observe.support_plane import concat_observations
from kinedepth_viz.presets import METHODS, make_method, needs_anchor

KP_PLANE = dict(METHODS["kf_disparity_kp_plane"].options)


def _fit(s: float, d: float) -> AnchorFit:
    cov = np.array([[1e-6, 2e-7], [2e-7, 1e-6]])
    return AnchorFit(s, d, cov, "anchored", 0, inlier_frac=1.0, residual=0.0, static_frac=1.0)


def _frames(T: int = 25, seed: int = 0):
    """Keypoints (7, one hidden) and plane pixels (64, a few gross outliers for the Huber weight) whose
    r carries a per-frame scale s_t and shift d_t of the depth model."""
    rng = np.random.default_rng(seed)
    for _ in range(T):
        s, d = float(np.exp(0.1 * rng.standard_normal())), float(0.05 * rng.standard_normal())
        z_kp, z_pl = rng.uniform(0.7, 1.3, 7), rng.uniform(1.0, 2.0, 64)
        r_pl = s * (0.4 / z_pl + 0.2) + d + 0.002 * rng.standard_normal(64)
        r_pl[:3] += 0.3  # outliers
        kp = Observation(
            rel=s * (0.4 / z_kp + 0.2) + d, depth_m=z_kp, visible=np.arange(7) != 2, uv_px=rng.uniform(0, 100, (7, 2))
        )
        plane = Observation(rel=r_pl, depth_m=z_pl, uv_px=rng.uniform(0, 100, (64, 2)))
        yield concat_observations(kp, plane), s, d


def test_plane_and_keypoint_entries_get_the_same_transform() -> None:
    anchored = AnchoredEstimator(make_estimator("kf_disparity", **KP_PLANE))
    by_hand = make_estimator("kf_disparity", **KP_PLANE)
    kp_only = make_estimator("kf_disparity", **KP_PLANE)  # a wrapper that mapped only the keypoints' r
    differs = False
    for obs, s, d in _frames():
        out = anchored.step(dataclasses.replace(obs, anchor=_fit(s, d)))
        ref = by_hand.step(dataclasses.replace(obs, rel=(obs.rel - d) / s))
        assert np.allclose(anchored.inner.beta, ref.mean, rtol=1e-12, atol=0)
        assert np.allclose(anchored.inner.beta_cov, ref.cov, rtol=1e-12, atol=1e-18)
        assert np.allclose(out.mean, reparametrize("inverse_affine", s, d) @ ref.mean, rtol=1e-12)
        half = obs.rel.copy()
        half[:7] = (half[:7] - d) / s
        differs |= not np.allclose(kp_only.step(dataclasses.replace(obs, rel=half)).mean, ref.mean, rtol=1e-3)
    assert differs  # the plane entries matter: mapping only the keypoints is another estimate


@pytest.mark.parametrize(
    ("name", "base"),
    [
        ("kf_disparity_kp_plane_anchored", "kf_disparity_kp_plane"),
        ("kf_disparity_plane_anchored", "kf_disparity_plane"),
    ],
)
def test_plane_anchored_presets_are_the_plane_presets_anchored(name: str, base: str) -> None:
    spec, plain = METHODS[name], METHODS[base]
    assert spec.anchored and not plain.anchored and needs_anchor([name])
    assert (spec.estimator, spec.options, spec.observation) == (plain.estimator, plain.options, plain.observation)
    assert "beyond the paper" in spec.description and "plane z = top_z" in spec.description
    assert EXTRA_ASSUMPTIONS[name] == EXTRA_ASSUMPTIONS[base]  # never reported as a keypoints-only method
    est, source = make_method(name)
    assert isinstance(est, AnchoredEstimator) and source == plain.observation
    for k, v in plain.options:
        assert getattr(est.inner.config, k) == v


def test_recorded_plane_pixels_are_mapped_like_the_keypoints(tiny_sim_recording) -> None:
    """On a simulated recording: the ``keypoints+plane`` observation carries the same anchor as the keypoints,
    and the anchored preset's inner state equals the un-anchored filter on the by-hand mapped observation."""
    from kinedepth_viz.io.recording.reader import Recording, align_joint_order
    from kinedepth_viz.observe.sources import ObservationSources
    from kinedepth_viz.robot.model import robot_with_keypoints
    from kinedepth_viz.sim.scenario import recording_support_plane

    rec = Recording.open(tiny_sim_recording)
    robot, spec = robot_with_keypoints(rec.meta.robot, rec.meta.keypoints_toml)
    align_joint_order(rec, robot.actuated_joint_names, "tiny")
    plane = recording_support_plane(rec.meta.scenario_toml)
    observer = ObservationSources(robot, spec, ["keypoints+plane"], plane=plane, anchor=True)
    anchored, _ = make_method("kf_disparity_kp_plane_anchored")
    by_hand, _ = make_method("kf_disparity_kp_plane")
    m = len(spec)
    for frame in rec:
        obs = observer.observe(frame.q, frame.camera, frame.depth_rel)
        both, kp = obs["keypoints+plane"], obs["keypoints"]
        fit = both.anchor
        assert fit is kp.anchor and fit.usable
        assert both.num_keypoints > m + 10 and np.array_equal(both.rel[:m], kp.rel, equal_nan=True)
        anchored.step(both)
        ref = by_hand.step(dataclasses.replace(both, rel=(both.rel - fit.shift) / fit.scale, anchor=None))
        assert np.allclose(anchored.inner.beta, ref.mean, rtol=1e-12, atol=0)
    assert anchored.num_unanchored == 0


def test_every_plane_preset_is_reported_with_its_assumption() -> None:
    """The results page calls a method "keypoints only, as the paper" unless it is in EXTRA_ASSUMPTIONS: every
    preset that observes the table plane (anchored, fused, any later one) must be there."""
    plane = {name for name, spec in METHODS.items() if spec.observation in ("plane", "keypoints+plane")}
    assert {"kf_disparity_kp_plane_anchored_fused", "kf_disparity_plane_anchored_fused"} <= plane
    assert plane <= set(EXTRA_ASSUMPTIONS)
    assert all(EXTRA_ASSUMPTIONS[name] == "assumes the known table plane" for name in plane)
