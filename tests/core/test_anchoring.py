"""Static-scene anchoring (``core.anchoring.StaticAnchor``) against analytic truth.

Frames are built as r_t = s_t · r0 + d_t (+ noise) from a known reference field r0, so the true (s_t, d_t)
are known exactly; the tests check recovery, robustness to what moves, re-anchoring after a camera
bump and its quantile bridge to the old reference, per-pixel replacement after a scene change, no drift over a long static run, and the
"cannot anchor" reasons.
"""

from __future__ import annotations

import numpy as np
import pytest

from kinedepth_viz.core.anchoring import AnchorConfig, StaticAnchor

H, W = 120, 160


def field(seed: int = 0) -> np.ndarray:
    """A disparity-like reference: a smooth ramp (floor to wall) plus fine texture."""
    rng = np.random.default_rng(seed)
    v = np.linspace(0.0, 1.0, H)[:, None]
    u = np.linspace(0.0, 1.0, W)[None, :]
    return 0.6 + 0.8 * v + 0.1 * np.sin(7 * u) + 0.02 * rng.standard_normal((H, W))


def frame(r0: np.ndarray, s: float, d: float, rng: np.random.Generator, noise: float = 0.004) -> np.ndarray:
    return s * r0 + d + noise * rng.standard_normal(r0.shape)


def test_recovers_scale_and_shift_and_ignores_the_excluded_robot() -> None:
    rng = np.random.default_rng(1)
    r0 = field()
    anchor = StaticAnchor()
    assert anchor.update(frame(r0, 1.0, 0.0, rng)).status == "reference"
    robot = np.zeros((H, W), bool)
    robot[30:90, 60:100] = True
    for s, d in [(1.05, 0.02), (0.93, -0.04), (1.2, 0.1)]:
        r = frame(r0, s, d, rng)
        r[robot] = rng.uniform(0, 3, robot.sum())  # the arm moved there: nothing like the reference
        fit = anchor.update(r, robot)
        assert fit.status == "anchored"
        assert fit.scale == pytest.approx(s, rel=2e-3) and fit.shift == pytest.approx(d, abs=3e-3)
        assert fit.inlier_frac > 0.95 and fit.epoch == 0
        # the reported uncertainty covers the actual error (a few sigma)
        assert abs(fit.scale - s) < 6 * np.sqrt(fit.cov[0, 0]) + 1e-9


def test_robust_to_a_moving_region_it_was_not_told_about() -> None:
    rng = np.random.default_rng(2)
    r0 = field()
    anchor = StaticAnchor()
    anchor.update(frame(r0, 1.0, 0.0, rng))
    r = frame(r0, 1.1, 0.05, rng)
    r[10:60, 20:80] += 0.8  # a person walked in front: 15 % of the image much nearer
    fit = anchor.update(r)
    assert fit.status == "anchored"
    assert fit.scale == pytest.approx(1.1, rel=5e-3) and fit.shift == pytest.approx(0.05, abs=6e-3)
    assert 0.75 < fit.inlier_frac < 0.9


def test_a_camera_bump_reanchors_and_the_new_reference_then_holds() -> None:
    rng = np.random.default_rng(3)
    r0 = field()
    anchor = StaticAnchor()
    for _ in range(5):
        anchor.update(frame(r0, 1.0, 0.0, rng))
    bumped = np.roll(field(seed=7), 9, axis=1)  # the view slid sideways and the fine texture changed
    fit = anchor.update(frame(bumped, 1.0, 0.0, rng))
    assert fit.status == "reanchored" and fit.epoch == 1 and "camera moved" in fit.reason
    assert (fit.scale, fit.shift) == (1.0, 0.0)
    assert fit.bridge is not None and fit.bridge[0] == pytest.approx(1.0, rel=0.01)  # no jump: (1, 0)
    fit = anchor.update(frame(bumped, 0.9, 0.03, rng))
    assert fit.status == "anchored" and fit.epoch == 1
    assert fit.scale == pytest.approx(0.9, rel=3e-3)


def test_a_bump_with_a_depth_model_jump_bridges_the_old_reference_by_quantiles() -> None:
    """The moved view's pixels no longer correspond, but the static scene's histogram does: the bridge
    recovers the depth model's jump (s, d) at the bump frame from the quantiles."""
    rng = np.random.default_rng(8)
    r0 = field()
    anchor = StaticAnchor()
    for _ in range(5):
        anchor.update(frame(r0, 1.0, 0.0, rng))
    bumped = np.roll(field(seed=7), 4, axis=1)
    fit = anchor.update(frame(bumped, 1.3, -0.1, rng))
    assert fit.status == "reanchored" and fit.bridge is not None
    s, d = fit.bridge
    assert s == pytest.approx(1.3, rel=0.01) and d == pytest.approx(-0.1, abs=0.015)
    # an anchored frame has no bridge
    assert anchor.update(frame(bumped, 1.3, -0.1, rng)).bridge is None


def test_a_scene_with_another_depth_distribution_has_no_bridge() -> None:
    rng = np.random.default_rng(9)
    anchor = StaticAnchor()
    anchor.update(frame(field(), 1.0, 0.0, rng))
    v = np.linspace(0.0, 1.0, H)[:, None] * np.ones((1, W))
    fit = anchor.update(frame(0.6 + 0.8 * (1 - v) ** 4, 1.0, 0.0, rng))  # not an affine map of the old histogram
    assert fit.status == "reanchored" and fit.bridge is None


def test_a_moved_object_is_replaced_in_the_reference_after_change_frames() -> None:
    rng = np.random.default_rng(4)
    r0 = field()
    cfg = AnchorConfig(change_frames=3, refresh_rate=0.0)
    anchor = StaticAnchor(cfg)
    anchor.update(frame(r0, 1.0, 0.0, rng))
    moved = r0.copy()
    moved[40:70, 40:80] += 0.5  # an object now stands here, for good
    resid = []
    for _ in range(6):
        fit = anchor.update(frame(moved, 1.05, 0.01, rng))
        assert fit.status == "anchored"
        resid.append(fit.inlier_frac)
    # before the replacement the patch is an outlier; after it, the patch agrees again
    assert resid[0] < 0.95 and resid[-1] > 0.98
    ref = anchor._ref  # the grid of the reference (tests may look inside)
    patch = anchor.grid(np.pad(np.ones((30, 40)), ((40, H - 70), (40, W - 80))).astype(bool))
    assert np.allclose(ref[patch], anchor.grid(moved)[patch], atol=0.02)


def test_no_drift_over_a_long_static_run_with_refresh() -> None:
    """The reference is refreshed every frame but never chained: the scale stays put (a chained
    frame-to-frame fit decays by regression dilution)."""
    rng = np.random.default_rng(5)
    r0 = field()
    anchor = StaticAnchor(AnchorConfig(refresh_rate=0.05))
    anchor.update(frame(r0, 1.0, 0.0, rng, noise=0.01))
    fits = [anchor.update(frame(r0, 1.0, 0.0, rng, noise=0.01)) for _ in range(400)]
    scales = np.array([f.scale for f in fits])
    shifts = np.array([f.shift for f in fits])
    assert np.all(np.abs(scales[-100:] - 1.0) < 4e-3) and np.all(np.abs(shifts[-100:]) < 4e-3)
    assert abs(scales[-100:].mean() - 1.0) < 1e-3


@pytest.mark.parametrize(
    "rel, exclude, why",
    [
        (np.full((H, W), np.nan), None, "not finite anywhere"),
        (field(), np.ones((H, W), bool), "% of the image is static"),
    ],
)
def test_cannot_anchor_says_why(rel, exclude, why) -> None:
    fit = StaticAnchor().update(rel, exclude)
    assert fit.status == "unavailable" and not fit.usable and why in fit.reason
    assert np.isnan(fit.scale)


def test_bad_config_and_shapes_are_one_line_errors() -> None:
    with pytest.raises(ValueError, match="min_inlier_frac=1.5"):
        AnchorConfig(min_inlier_frac=1.5)
    with pytest.raises(ValueError, match="exclude mask"):
        StaticAnchor().update(field(), np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="2-D"):
        StaticAnchor().update(np.zeros(5))
