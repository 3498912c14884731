"""Temporal fusion of the static pixels (``core.fusion.StaticFusion``) against truth computed another way.

Frames are r_t = s_t · r0 · (1 + e_t) + d_t (the simulator's noise is multiplicative) with a known noise-free reference r0, known (s_t, d_t) and fresh
white noise e_t of std σ, so the fused r' of a pixel static for n frames must be the mean of n noise draws
(error σ/√n, the mean's own formula), a changed pixel must restart from its new value, and a pixel the
anchoring does not call static (the robot) must keep this frame's r.
"""

from __future__ import annotations

import numpy as np
import pytest

from kinedepth_viz.core.anchoring import AnchorFit, StaticAnchor
from kinedepth_viz.core.estimators.anchored import AnchoredEstimator
from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.fusion import FusionConfig, StaticFusion

H, W, STRIDE = 64, 96, 4
SIGMA = 0.01


def reference() -> np.ndarray:
    v = np.linspace(0.0, 1.0, H)[:, None]
    u = np.linspace(0.0, 1.0, W)[None, :]
    return (0.8 + 0.6 * v + 0.1 * np.sin(5 * u)).astype(np.float32)


def fit_of(s: float, d: float, static: np.ndarray, status: str = "anchored", epoch: int = 0) -> AnchorFit:
    return AnchorFit(s, d, np.zeros((2, 2)), status, epoch, static=static)  # type: ignore[arg-type]


def affine(t: int) -> tuple[float, float]:
    return 1.0 + 0.05 * np.sin(0.7 * t), 0.03 * np.cos(1.3 * t)


def test_a_static_pixel_converges_to_the_noise_free_value_as_sigma_over_sqrt_n() -> None:
    rng = np.random.default_rng(0)
    r0 = reference()
    grid = np.ones((H // STRIDE, W // STRIDE), bool)
    fusion = StaticFusion(FusionConfig(frames=1000, erode_cells=0, change_k=1e6))  # no change test here
    noise_sum = np.zeros((H, W))
    n = 40
    for t in range(n):
        s, d = affine(t)
        e = SIGMA * rng.standard_normal((H, W))
        noise_sum += e
        out = fusion.update(s * r0 * (1 + e) + d, fit_of(s, d, grid, "reference" if t == 0 else "anchored"), STRIDE)
    fused = (out - d) / s
    # the same thing computed another way: the noise-free reference plus the mean of the draws
    np.testing.assert_allclose(fused, r0 * (1 + noise_sum / n), atol=2e-5)
    rms = float(np.sqrt(np.mean((fused / r0 - 1) ** 2)))
    assert rms == pytest.approx(SIGMA / np.sqrt(n), rel=0.05)
    assert fusion.count is not None and np.all(fusion.count == n) and fusion.fused_frac == 1.0


def test_memory_caps_the_weight_at_one_over_frames() -> None:
    r0 = reference()
    grid = np.ones((H // STRIDE, W // STRIDE), bool)
    fusion = StaticFusion(FusionConfig(frames=4, erode_cells=0, change_k=1e6))
    values = [0.0, 0.0, 0.0, 0.0, 0.01, 0.01]
    for t, v in enumerate(values):
        out = fusion.update(r0 + v, fit_of(1.0, 0.0, grid, "reference" if t == 0 else "anchored"), STRIDE)
    # mean of the first 4, then two exponential steps of weight 1/4 towards 0.01
    expect = 0.0
    for v in values[4:]:
        expect += 0.25 * (v - expect)
    np.testing.assert_allclose(out - r0, expect, atol=1e-5)


def test_robot_pixels_keep_this_frames_r_and_restart_when_static_again() -> None:
    rng = np.random.default_rng(1)
    r0 = reference()
    grid = np.ones((H // STRIDE, W // STRIDE), bool)
    robot = grid.copy()
    robot[4:8, 6:12] = False  # the arm's cells (the anchoring's static grid excludes them)
    fusion = StaticFusion(FusionConfig(erode_cells=1, change_k=1e6))  # one cell of erosion: tested here
    for t in range(10):
        r = r0 + SIGMA * rng.standard_normal((H, W)).astype(np.float32)
        out = fusion.update(
            r, fit_of(1.0, 0.0, grid if t < 3 else robot, "reference" if t == 0 else "anchored"), STRIDE
        )
    # the arm's pixels and one eroded cell around them: this frame's own r, count 0
    arm = np.zeros((H, W), bool)
    arm[3 * STRIDE : 9 * STRIDE, 5 * STRIDE : 13 * STRIDE] = True
    np.testing.assert_array_equal(out[arm], r[arm])
    assert fusion.count is not None and np.all(fusion.count[arm] == 0)
    far = np.zeros((H, W), bool)
    far[:8, :] = True
    assert np.all(fusion.count[far] == 10)
    # the arm leaves: its pixels restart from this frame's value, then fuse again
    r = r0 + 0.5  # anything: a restarted pixel takes it as is
    out = fusion.update(r, fit_of(1.0, 0.0, grid), STRIDE)
    np.testing.assert_array_equal(out[arm], r[arm])
    assert np.all(fusion.count[arm] == 1)


def test_a_pixel_that_changes_restarts_from_its_new_value() -> None:
    rng = np.random.default_rng(2)
    r0 = reference()
    grid = np.ones((H // STRIDE, W // STRIDE), bool)
    fusion = StaticFusion(FusionConfig(frames=1000, erode_cells=0))
    moved = np.zeros((H, W), bool)
    moved[20:30, 40:60] = True  # an object was moved there at frame 20: +0.2 (20 sigma)
    for t in range(30):
        r = r0 + SIGMA * rng.standard_normal((H, W)).astype(np.float32) + np.where(moved & (t >= 20), 0.2, 0.0)
        out = fusion.update(r, fit_of(1.0, 0.0, grid, "reference" if t == 0 else "anchored"), STRIDE)
        if t == 20:
            np.testing.assert_array_equal(out[moved], r[moved].astype(np.float32))
            assert np.all(fusion.count[moved] == 1)
            # a 4-sigma test on Gaussian noise restarts a few static pixels by chance: rarely
            assert np.mean(fusion.count[~moved] == 21) > 0.99
    # 10 frames after the change: the mean of the 10 new values, not of the old ones
    assert fusion.count is not None and np.mean(fusion.count[moved] == 10) > 0.99
    assert np.abs(np.mean(out[moved] - (r0[moved] + 0.2))) < 3 * SIGMA / np.sqrt(10 * moved.sum()) + 1e-3


def test_a_new_reference_and_an_unavailable_frame_reset_everything() -> None:
    r0 = reference()
    grid = np.ones((H // STRIDE, W // STRIDE), bool)
    fusion = StaticFusion(FusionConfig(erode_cells=0))
    for t in range(5):
        fusion.update(r0, fit_of(1.0, 0.0, grid, "reference" if t == 0 else "anchored"), STRIDE)
    assert np.all(fusion.count == 5)
    bumped = r0 + 0.3
    out = fusion.update(bumped, fit_of(1.0, 0.0, grid, "reanchored", epoch=1), STRIDE)
    np.testing.assert_array_equal(out, bumped)
    assert np.all(fusion.count == 1)
    nan = float("nan")
    unavailable = AnchorFit(nan, nan, np.full((2, 2), nan), "unavailable", 1)
    out = fusion.update(bumped, unavailable, STRIDE)
    np.testing.assert_array_equal(out, bumped)
    assert fusion.count is None


def test_with_the_anchor_static_grid_excludes_the_robot_and_the_estimator_fuses_only_when_asked() -> None:
    rng = np.random.default_rng(3)
    r0 = reference()
    anchor = StaticAnchor()
    robot = np.zeros((H, W), bool)
    robot[20:44, 30:60] = True
    plain = AnchoredEstimator(make_estimator("kf_disparity"))
    fused = AnchoredEstimator(make_estimator("kf_disparity"), fusion=FusionConfig(frames=1000, change_k=1e6))
    from kinedepth_viz.core.types import Observation

    noise = []
    for t in range(30):
        s, d = affine(t)
        e = SIGMA * rng.standard_normal((H, W))
        noise.append(e)
        r = s * r0 * (1 + e) + d
        r[robot] = rng.uniform(0.5, 2.0, robot.sum())  # the arm: nothing static
        fit = anchor.update(r, robot)
        assert fit.static is not None and not fit.static[anchor.grid(robot)].any()
        obs = Observation(rel=np.array([1.0, 1.2]), depth_m=np.array([1.0, 0.9]), anchor=fit)
        for est in (plain, fused):
            est.step(obs)
        assert plain.map_rel(r) is r
        out = fused.map_rel(r)
    np.testing.assert_array_equal(out[robot], r[robot].astype(np.float32))
    # far from the arm: the mean of the 30 frames (in reference coordinates, mapped back with the anchor's fit)
    far = np.zeros((H, W), bool)
    far[:12, :] = True
    err_fused = (out - d) / s - r0
    err_raw = (r - d) / s - r0
    ratio = np.sqrt(np.mean(err_fused[far] ** 2)) / np.sqrt(np.mean(err_raw[far] ** 2))
    assert ratio == pytest.approx(1 / np.sqrt(30), rel=0.15)  # 30 frames: σ/√30 of the raw σ


def test_fused_presets_are_benchmark_only():
    """The app and pick-and-place draw single frames' r, so they do not offer a ``*_fused`` preset
    (it would run its un-fused base under another name); the benchmark does."""
    from kinedepth_viz.app.config import METHODS as APP_METHODS
    from kinedepth_viz.pickplace.config import pick_method_names
    from kinedepth_viz.presets import METHODS, default_methods

    fused = {name for name, spec in METHODS.items() if spec.fusion is not None}
    assert fused == {
        "kf_disparity_anchored_fused",
        "kf_disparity_plane_anchored_fused",
        "kf_disparity_kp_plane_anchored_fused",
    }
    assert fused <= set(default_methods())
    assert not fused & set(APP_METHODS)
    assert not fused & set(pick_method_names())
    assert {name[: -len("_fused")] for name in fused} <= set(APP_METHODS) & set(pick_method_names())
