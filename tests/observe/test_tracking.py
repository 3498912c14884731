"""Tests of the Lucas-Kanade keypoint refinement against known synthetic motion and closed forms."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from kinedepth_viz.observe.keypoints import KeypointProjector
from kinedepth_viz.observe.rel_sampling import sample_bilinear, sample_pixel
from kinedepth_viz.observe.tracking import LKKeypointTracker, RefinedKeypointProjector

W, H = 320, 240
PTS = np.array([[100.0, 100.0], [160.5, 120.25], [200.0, 80.0], [60.0, 180.0]])


def _texture(seed: int = 0) -> np.ndarray:
    """Smooth random texture: strong gradients everywhere (band-limited, so subpixel shifts are exact)."""
    rng = np.random.default_rng(seed)
    small = (rng.random((H // 4, W // 4)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC), (0, 0), 1.0)


def _shift(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    """The image content moved by (du, dv) pixels: a point at u moves to u + du."""
    M = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


MOTIONS = [(0.3, 0.7), (1.25, -0.4), (2.6, 1.1), (-3.3, 0.2), (0.05, -2.45)]


@pytest.mark.parametrize("kinematic_guess", [False, True])
def test_recovers_known_subpixel_translation(kinematic_guess: bool) -> None:
    base = _texture()
    tr = LKKeypointTracker()
    uv, ok = tr.step(np.stack([base] * 3, axis=-1), PTS)
    np.testing.assert_array_equal(uv, PTS)  # first frame: the prediction, nothing tracked yet
    assert not ok.any()
    total = np.zeros(2)
    for du, dv in MOTIONS:
        total += (du, dv)
        # without the kinematic guess the prediction stays static (wrong by the motion, but within
        # max_offset_px), so the motion must come from the image
        pred = PTS + total if kinematic_guess else PTS
        uv, ok = tr.step(_shift(base, *total), pred)
        assert ok.all()
        np.testing.assert_allclose(uv, PTS + total, atol=0.1)
        assert np.all(tr.last_fb_error_px < 0.1)


def test_uniform_region_is_rejected_and_falls_back_to_prediction() -> None:
    base = _texture()
    base[:, 240:] = 128  # uniform right part
    pts = np.array([[100.0, 100.0], [280.0, 120.0]])
    tr = LKKeypointTracker()
    tr.step(base, pts)
    img = _shift(base, 1.5, 0.5)
    img[:, 235:] = 128
    pred = pts + [1.0, 0.0]  # kinematics slightly wrong, so the fallback is distinguishable
    uv, ok = tr.step(img, pred)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(uv[0], pts[0] + [1.5, 0.5], atol=0.1)
    np.testing.assert_array_equal(uv[1], pred[1])


def test_occluded_point_is_rejected() -> None:
    base = _texture()
    # max_offset_px=5: a textured occluder can give a false match that is consistent backwards
    # (forward-backward error ~0.8 px here) but lies 15 px from where kinematics puts the point
    tr = LKKeypointTracker(max_offset_px=5.0)
    tr.step(base, PTS)
    img = base.copy()
    img[60:140, 60:140] = 90  # a uniform occluder covers the first point's window
    img[50:110, 170:230] = _texture(seed=5)[50:110, 170:230]  # a textured one covers the third
    pred = PTS + 0.25
    uv, ok = tr.step(img, pred)
    assert ok.tolist() == [False, True, False, True]
    np.testing.assert_array_equal(uv[~ok], pred[~ok])
    np.testing.assert_allclose(uv[ok], PTS[ok], atol=0.1)  # the static ones stay put


def test_outside_nan_and_entering_points() -> None:
    base = _texture()
    pred0 = np.array([[100.0, 100.0], [-30.0, 50.0], [np.nan, np.nan], [318.5, 120.0]])
    tr = LKKeypointTracker()
    uv, ok = tr.step(base, pred0)
    np.testing.assert_array_equal(uv, pred0)
    img1 = _shift(base, 1.0, 0.0)
    pred1 = np.array([[101.0, 100.0], [40.0, 50.0], [np.nan, np.nan], [330.0, 120.0]])
    uv, ok = tr.step(img1, pred1)
    # 1: was outside, now inside: not tracked this frame, takes the prediction, tracked next frame
    # 2: NaN stays NaN; 3: within border_px of the edge before, outside after: prediction
    assert ok.tolist() == [True, False, False, False]
    np.testing.assert_array_equal(uv[1:], pred1[1:])
    uv, ok = tr.step(_shift(base, 2.0, 0.0), pred1 + [1.0, 0.0])
    assert ok[:2].tolist() == [True, True] and not ok[2:].any()
    np.testing.assert_allclose(uv[:2], [[102.0, 100.0], [41.0, 50.0]], atol=0.1)
    assert np.isnan(uv[2]).all()


def test_far_track_is_rejected_by_max_offset() -> None:
    base = _texture()
    tr = LKKeypointTracker(max_offset_px=3.0)
    tr.step(base, PTS)
    pred = PTS.copy()
    pred[0] += [5.0, 0.0]  # kinematics says 5 px elsewhere: the (correct, static) flow is rejected
    uv, ok = tr.step(base, pred)
    assert ok.tolist() == [False, True, True, True]
    np.testing.assert_array_equal(uv[0], pred[0])


@pytest.mark.parametrize("gain", [0.0, 0.2, 1.0])
def test_anchor_gain_decays_offset_geometrically(gain: float) -> None:
    # static image, flow started on the true points, kinematics offset by a constant d: the refined
    # point's offset from the kinematic one decays as (1 - g)^t (module doc)
    base = _texture()
    d = np.array([4.0, -3.0])
    tr = LKKeypointTracker(anchor_gain=gain)
    tr.reset(uv_init_px=PTS)
    uv, _ = tr.step(base, PTS + d)
    np.testing.assert_array_equal(uv, PTS)
    for t in range(1, 6):
        uv, ok = tr.step(base, PTS + d)
        assert ok.all()
        np.testing.assert_allclose(uv - (PTS + d), np.tile(-d * (1 - gain) ** t, (len(PTS), 1)), atol=0.05)


def test_trackable_mask_and_reset() -> None:
    base = _texture()
    tr = LKKeypointTracker()
    tr.step(base, PTS)
    pred = PTS + 0.5
    uv, ok = tr.step(base, pred, trackable=np.array([True, False, True, True]))
    assert ok.tolist() == [True, False, True, True]
    np.testing.assert_array_equal(uv[1], pred[1])
    tr.reset()
    uv, ok = tr.step(base, pred)
    np.testing.assert_array_equal(uv, pred)
    assert not ok.any()


def test_deterministic() -> None:
    base = _texture()
    seq = [_shift(base, 0.7 * k, -0.3 * k) for k in range(4)]
    outs = []
    for _ in range(2):
        tr = LKKeypointTracker(win_size=15, max_level=2)
        outs.append([tr.step(img, PTS + [0.5 * k, 0.0]) for k, img in enumerate(seq)])
    for (u1, o1), (u2, o2) in zip(*outs):
        np.testing.assert_array_equal(u1, u2)
        np.testing.assert_array_equal(o1, o2)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        LKKeypointTracker(win_size=4)
    with pytest.raises(ValueError):
        LKKeypointTracker(anchor_gain=1.5)
    tr = LKKeypointTracker()
    with pytest.raises(ValueError):
        tr.step(_texture(), PTS[:, 0])
    tr.step(_texture(), PTS)
    with pytest.raises(ValueError, match="without reset"):
        tr.step(_texture()[:100], PTS)


@pytest.fixture(scope="module")
def sim_frames():
    from kinedepth_viz.robot.keypoint_spec import load_keypoint_spec
    from kinedepth_viz.sim.generate import Simulation
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    sim = Simulation(with_overrides(default_scenario(), frames=3, seed=0))
    spec = load_keypoint_spec(sim.keypoints_path(), link_names=sim.robot.link_names)
    return KeypointProjector(sim.robot, spec), list(sim), KeypointProjector(sim.robot, spec, rel_sampling="bilinear")


def test_refined_projector_keeps_kinematic_depth_and_resamples_rel(sim_frames) -> None:
    projector, frames, _ = sim_frames
    ref = RefinedKeypointProjector(projector, LKKeypointTracker())
    ref.reset()
    for k, f in enumerate(frames):
        kin = projector.observe(f.q, f.camera, f.depth_rel)
        obs = ref.observe(f.q, f.camera, f.depth_rel, rgb=f.rgb)
        np.testing.assert_array_equal(obs.depth_m, kin.depth_m)  # o^i: the kinematic surface depth
        assert not (obs.visible & ~kin.visible).any()
        if k == 0:  # nothing to track yet: exactly the kinematic observation
            np.testing.assert_array_equal(obs.uv_px, kin.uv_px)
            np.testing.assert_array_equal(obs.rel, kin.rel)
        v = obs.visible
        # the projector's pixel moved by the tracker's correction of γ, read without interpolation
        np.testing.assert_array_equal(obs.rel[v], sample_pixel(f.depth_rel, obs.uv_px[v]))
        shift = obs.uv_proj_px[v] - kin.uv_proj_px[v]
        np.testing.assert_array_equal(obs.uv_px[v], np.floor(kin.uv_px[v] + shift + 0.5))
        assert np.isnan(obs.rel[~v]).all()
        np.testing.assert_array_equal(obs.uv_px[~ref.last_ok], kin.uv_px[~ref.last_ok])
        np.testing.assert_array_equal(obs.uv_proj_px[~ref.last_ok], kin.uv_proj_px[~ref.last_ok])
    with pytest.raises(ValueError):
        ref.observe(frames[0].q, frames[0].camera, frames[0].depth_rel, rgb=frames[0].rgb[:10])


def test_refined_projector_bilinear_reads_at_the_refined_pixel(sim_frames) -> None:
    _, frames, bil = sim_frames
    ref = RefinedKeypointProjector(bil, LKKeypointTracker())
    ref.reset()
    for f in frames:
        obs = ref.observe(f.q, f.camera, f.depth_rel, rgb=f.rgb)
        v = obs.visible
        np.testing.assert_array_equal(obs.uv_px, obs.uv_proj_px)
        np.testing.assert_allclose(obs.rel[v], sample_bilinear(f.depth_rel, obs.uv_px[v]))
