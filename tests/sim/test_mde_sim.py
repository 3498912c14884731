"""Tests of the simulated MDE against an analytic tabletop scene (exact ray-primitive depth)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.eval.metrics import aligned_abs_rel, fit_percent
from kinedepth_viz.sim.mde_effects import thin_parts
from kinedepth_viz.sim.mde_profiles import HARSH, PROFILE_NAMES, resolve_profile
from kinedepth_viz.sim.mde_sim import MdeErrorParams, MdeParamError, SimulatedMde
from kinedepth_viz.sim.scenario_parse import parse_scenario
from kinedepth_viz.sim.scenario_spec import ScenarioError

# ----------------------------------------------------------------------------- analytic scene
SEG_TABLE, SEG_WALL, SEG_FLOOR, SEG_GLASS, SEG_POLE = 1, 2, 3, 5, 7


def _hit_box(o: np.ndarray, d: np.ndarray, lo, hi) -> np.ndarray:
    """Slab method: ray parameter of the first hit of an axis-aligned box (inf on a miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.asarray(lo) - o) / d
        t2 = (np.asarray(hi) - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmin > 0)
    return np.where(hit, tmin, np.inf)


def _hit_cylinder(o: np.ndarray, d: np.ndarray, cx: float, cy: float, r: float, z0: float, z1: float) -> np.ndarray:
    """First hit of a closed vertical cylinder (side + top cap; the bottom is never seen from above)."""
    ox, oy = o[0] - cx, o[1] - cy
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    c = ox**2 + oy**2 - r**2
    disc = b**2 - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
        zs = o[2] + t_side * d[:, 2]
        t_side = np.where((disc >= 0) & (t_side > 0) & (zs >= z0) & (zs <= z1), t_side, np.inf)
        t_cap = (z1 - o[2]) / d[:, 2]
    px, py = o[0] + t_cap * d[:, 0] - cx, o[1] + t_cap * d[:, 1] - cy
    t_cap = np.where((t_cap > 0) & (px**2 + py**2 <= r**2), t_cap, np.inf)
    return np.minimum(t_side, t_cap)


def tabletop_camera(width: int = 320, height: int = 240) -> PinholeCamera:
    return PinholeCamera.look_at((1.3, 0.0, 0.8), (0.4, 0.0, 0.2), width=width, height=height, fx=300.0 * width / 320)


def tabletop_scene(camera: PinholeCamera, *, exclude: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Exact camera-z depth (inf = sky) and segment ids of a table with objects, a wall and a pole.

    ``exclude`` drops primitives by segment id (the scene "behind" them).
    """
    uv = camera.pixel_grid().reshape(-1, 2)
    # Rays with camera z = 1, so the ray parameter of a hit IS the camera-z depth.
    rays = camera.rays_cam(uv) @ camera.T_base_cam[:3, :3].T
    o = camera.position_base
    prims = [
        (SEG_TABLE, _hit_box(o, rays, (-0.3, -0.7, -0.05), (1.1, 0.7, 0.0))),
        (SEG_WALL, _hit_box(o, rays, (-0.7, -1.5, -0.75), (-0.6, 1.5, 0.3))),
        (SEG_FLOOR, _hit_box(o, rays, (-0.6, -1.5, -0.8), (3.0, 1.5, -0.75))),
        (4, _hit_box(o, rays, (0.39, -0.26, 0.0), (0.51, -0.14, 0.12))),
        (6, _hit_box(o, rays, (0.15, 0.12, 0.0), (0.25, 0.28, 0.2))),
        (8, _hit_cylinder(o, rays, 0.8, -0.3, 0.035, 0.0, 0.1)),
        (SEG_POLE, _hit_cylinder(o, rays, 0.35, -0.42, 0.007, 0.0, 0.5)),
        (SEG_GLASS, _hit_cylinder(o, rays, 0.65, 0.15, 0.04, 0.0, 0.12)),
    ]
    prims = [(s, t) for s, t in prims if s not in exclude]
    ts = np.stack([t for _, t in prims])
    first = np.argmin(ts, axis=0)
    depth = ts[first, np.arange(ts.shape[1])]
    seg = np.array([s for s, _ in prims])[first]
    seg[~np.isfinite(depth)] = 0
    shape = (camera.height, camera.width)
    return depth.reshape(shape).astype(np.float32), seg.reshape(shape).astype(np.int32)


def tabletop_rgb(seg: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 image of the tabletop: a flat colour per segment, an 8 px checker on the table."""
    rows, cols = np.indices(seg.shape)
    grey = 60 + (seg * 37) % 160
    checker = ((rows // 8 + cols // 8) % 2) * 80
    value = np.where(seg == SEG_TABLE, 90 + checker, grey).astype(np.uint8)
    return np.repeat(value[..., None], 3, axis=2)


@pytest.fixture(scope="module")
def scene():
    cam = tabletop_camera()
    depth, seg = tabletop_scene(cam)
    behind, _ = tabletop_scene(cam, exclude=(SEG_GLASS,))
    return cam, depth, seg, behind


# ----------------------------------------------------------------------------- tests
def test_scene_is_sane(scene):
    _, depth, seg, _ = scene
    on_table = seg == SEG_TABLE
    assert 0.5 < depth[on_table].min() and depth[on_table].max() < 2.5
    assert (seg == SEG_POLE).sum() > 100 and (seg == SEG_GLASS).sum() > 100
    assert np.isinf(depth).any()  # some sky above the wall


def test_ideal_is_exactly_affine_in_disparity(scene):
    _, depth, _, _ = scene
    mde = SimulatedMde(MdeErrorParams.ideal(scale_init=3.0, shift_init=0.2), seed=0)
    for _ in range(3):
        out = mde.predict(depth)
        st = mde.last_state
        assert st.scale == pytest.approx(3.0, rel=1e-12) and st.shift == 0.2
        expected = np.where(np.isfinite(depth), 3.0 / depth, 0.0) + 0.2
        np.testing.assert_allclose(out, expected, rtol=1e-6, atol=1e-6)


def test_ideal_with_walk_follows_last_state(scene):
    _, depth, _, _ = scene
    params = dataclasses.replace(MdeErrorParams.ideal(), log_scale_walk_std=0.05, shift_walk_std=0.05, jump_prob=0.2)
    mde = SimulatedMde(params, seed=3)
    valid = np.isfinite(depth)
    for _ in range(10):
        out = mde.predict(depth)
        st = mde.last_state
        np.testing.assert_allclose(out[valid], st.scale / depth[valid] + st.shift, rtol=1e-5)


@pytest.mark.parametrize("profile", PROFILE_NAMES)
def test_output_finite_nonnegative_and_deterministic(scene, profile):
    _, depth, seg, behind = scene
    params = resolve_profile(profile)
    kwargs = dict(seg=seg, transparent_mask=seg == SEG_GLASS, behind_depth_m=behind, rgb=tabletop_rgb(seg))
    a, b = SimulatedMde(params, seed=7), SimulatedMde(params, seed=7)
    outs_a = [a.predict(depth, **kwargs) for _ in range(5)]
    outs_b = [b.predict(depth, **kwargs) for _ in range(5)]
    for x, y in zip(outs_a, outs_b):
        assert x.dtype == np.float32 and x.shape == depth.shape
        assert np.all(np.isfinite(x)) and np.all(x >= 0)
        np.testing.assert_array_equal(x, y)
    a.reset()
    np.testing.assert_array_equal(a.predict(depth, **kwargs), outs_a[0])
    c = SimulatedMde(params, seed=8)
    assert not np.array_equal(c.predict(depth, **kwargs), outs_a[0])
    # Raw range like DA-V2: no surface reads one far value, the workspace of order 1..10.
    valid = np.isfinite(depth)
    sky = outs_a[0][~valid]
    assert np.median(sky) < 1.3 and 1.0 < np.median(outs_a[0][valid]) < 10.0
    if params.void_depth_m > 0:  # a uniform backdrop: one value, below the surfaces next to it
        assert np.ptp(sky) == 0 and sky[0] < np.percentile(outs_a[0][valid], 1)


def test_harsh_abs_rel_after_alignment(scene):
    """MiDaS evaluation (disparity LSQ) of the harsh profile: between DA-V2's NYUv2 0.045 and KITTI 0.074."""
    _, depth, seg, behind = scene
    mask = seg == SEG_GLASS
    errs = []
    # Many seeds, few frames each: the bias field drifts slowly, so frames of one seed are correlated.
    for seed in range(12):
        mde = SimulatedMde(resolve_profile("harsh"), seed=seed)
        for _ in range(4):
            out = mde.predict(depth, seg=seg, transparent_mask=mask, behind_depth_m=behind)
            errs.append(aligned_abs_rel(out, depth)[0])
    assert 0.04 <= np.mean(errs) <= 0.075, np.mean(errs)
    assert np.all(np.array(errs) < 0.15)


def test_scale_shift_random_walk_statistics():
    p = dataclasses.replace(
        resolve_profile("harsh"),
        log_scale_walk_std=0.02,
        shift_walk_std=0.01,
        jump_prob=0.02,
        affine_reversion_frames=0.0,
    )
    mde = SimulatedMde(p, seed=5, image_size=(24, 32))
    z = np.ones((24, 32), np.float32)
    states = []
    for _ in range(4000):
        mde.predict(z)
        states.append(mde.last_state)
    log_s = np.log([s.scale for s in states])
    shift = np.array([s.shift for s in states])
    jumped = np.array([s.jumped for s in states])[1:]
    ds, dt = np.diff(log_s)[~jumped], np.diff(shift)[~jumped]
    assert np.std(ds) == pytest.approx(0.02, rel=0.05)
    # The shift reflects at 0; ignore steps near it.
    assert np.std(dt[shift[1:][~jumped] > 0.05]) == pytest.approx(0.01, rel=0.05)
    n = len(jumped)
    assert abs(jumped.sum() - 0.02 * n) < 4 * np.sqrt(0.02 * n)
    # Jumps are visible as large steps: most jump frames exceed 3 walk sigmas.
    big = np.abs(np.diff(log_s)) > 3 * 0.02
    assert big[jumped].mean() > 0.6 and big[~jumped].mean() < 0.01


def test_mean_reversion_keeps_scale_bounded():
    mde = SimulatedMde(MdeErrorParams(), seed=2, image_size=(8, 8))
    z = np.ones((8, 8), np.float32)
    scales = []
    for _ in range(3000):
        mde.predict(z)
        scales.append(mde.last_state.scale)
    assert 0.5 < np.median(scales) / 2.5 < 2.0
    assert np.all(np.array(scales) > 0)


def test_transparent_gets_background_depth(scene):
    _, depth, seg, behind = scene
    mask = seg == SEG_GLASS
    p = dataclasses.replace(MdeErrorParams.ideal())
    p_tr = dataclasses.replace(p, transparent_strength=1.0)
    given = SimulatedMde(p_tr, seed=0).predict(depth, transparent_mask=mask, behind_depth_m=behind)
    np.testing.assert_allclose(given[mask], 2.5 / behind[mask] + 0.3, rtol=1e-5)
    # Without a behind-depth the plane under the glass (the table) is fitted from its surroundings;
    # the table is a plane, so this is the exact depth behind the glass where the table is behind it.
    planar = SimulatedMde(p_tr, seed=0).predict(depth, transparent_mask=mask)
    table_behind = mask & (tabletop_scene(tabletop_camera(), exclude=(SEG_GLASS,))[1] == SEG_TABLE)
    np.testing.assert_allclose(planar[table_behind], 2.5 / behind[table_behind] + 0.3, rtol=1e-3)
    # With all default effects, the glass reads much nearer to the background than to the glass.
    full = SimulatedMde(resolve_profile("harsh"), seed=1).predict(
        depth, seg=seg, transparent_mask=mask, behind_depth_m=behind
    )
    # Align on the rest of the scene, then read the glass's depth with the same alignment.
    valid = np.isfinite(depth) & (seg != SEG_GLASS)
    A = np.stack([full[valid], np.ones(valid.sum())], axis=1)
    (s, t), *_ = np.linalg.lstsq(A, 1.0 / depth[valid], rcond=None)
    with np.errstate(invalid="ignore"):  # inf - inf in the sky
        inner = mask & np.isfinite(behind) & (np.abs(behind - depth) > 0.05)
    assert inner.sum() > 100
    z_glass = 1.0 / (s * full[inner] + t)
    assert np.median(np.abs(z_glass - behind[inner])) < 0.3 * np.median(np.abs(depth[inner] - behind[inner]))


def test_thin_pole_partly_vanishes(scene):
    cam, depth, seg, _ = scene
    pole = seg == SEG_POLE
    behind_pole, _ = tabletop_scene(cam, exclude=(SEG_POLE,))
    for use_seg in (True, False):
        p = dataclasses.replace(MdeErrorParams.ideal(), thin_strength=0.7, thin_kernel_frac=0.025)
        out = SimulatedMde(p, seed=0).predict(depth, seg=seg if use_seg else None)
        d_true = 2.5 / depth[pole] + 0.3
        d_behind = 2.5 / behind_pole[pole] + 0.3
        # Fraction of the way, in disparity, from the pole to what lies behind it (0.7 configured).
        moved = (d_true - out[pole]) / (d_true - d_behind)
        assert np.median(moved) == pytest.approx(0.7, abs=0.1)
        assert (moved > 0.3).mean() > 0.8  # most of the 4-5 px wide pole smears into the background
        off_pole = np.isfinite(depth) & ~pole
        changed = np.abs(out[off_pole] - (2.5 / depth[off_pole] + 0.3)) > 1e-4
        assert changed.mean() < 0.01  # the rest of the scene is (almost) untouched


def test_quadratic_beats_linear_fit_of_depth_from_r(scene):
    """Paper's curve-fit table: Z = b2 r^2 + b1 r + b0 fits better than linear over 0.5-2 m."""
    _, depth, seg, behind = scene
    mde = SimulatedMde(MdeErrorParams(), seed=4)
    r = mde.predict(depth, seg=seg, transparent_mask=seg == SEG_GLASS, behind_depth_m=behind)
    band = np.isfinite(depth) & (depth > 0.5) & (depth < 2.0)
    x, y = r[band].astype(np.float64), depth[band].astype(np.float64)

    def r2(deg: int) -> float:
        res = y - np.polyval(np.polyfit(x, y, deg), x)
        return 1.0 - res.var() / y.var()

    assert r2(2) > r2(1) + 0.02
    assert r2(2) > 0.9


@pytest.mark.parametrize("seed", [0, 1])
def test_thin_parts_equals_per_segment_binary_opening(seed):
    rng = np.random.default_rng(seed)
    # Blocky random labels plus thin lines: a mix of thick and thin parts.
    seg = np.kron(rng.integers(0, 5, (8, 10)), np.ones((7, 7), np.int32))[:50, :64].copy()
    seg[10, :] = 7
    seg[:, 30:32] = 9
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5))
    expected = np.zeros(seg.shape, bool)
    for sid in np.unique(seg):
        m = (seg == sid).astype(np.uint8)
        expected |= (m > 0) & (cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel) == 0)
    np.testing.assert_array_equal(thin_parts(seg, kernel), expected)
    assert expected[10, 3:20].all() and expected.any()


def _multiplicative_field(params: MdeErrorParams, frames: int, size=(120, 160)) -> np.ndarray:
    """(frames, H, W) relative disparity error of a flat unit-depth wall (only that effect on)."""
    mde = SimulatedMde(params, seed=9, image_size=size)
    z = np.ones(size, np.float32)
    rel = []
    for _ in range(frames):
        out = mde.predict(z)
        st = mde.last_state
        rel.append((out - st.shift) / st.scale - 1.0)
    return np.stack(rel)


def test_bias_field_amplitude_and_drift():
    # Fast drift (tau = 1 frame) for many nearly independent samples of the amplitude.
    p = dataclasses.replace(
        MdeErrorParams.ideal(), bias_field_amp=0.05, bias_field_corr_frac=0.3, bias_field_tau_frames=1.0
    )
    rel = _multiplicative_field(p, 150)
    assert np.std(rel) == pytest.approx(0.05, rel=0.1)
    assert abs(np.mean(rel)) < 0.005
    # Slow drift: frame-to-frame correlation exp(-1/tau); smooth in space (lag 20 px still correlated).
    p = dataclasses.replace(
        MdeErrorParams.ideal(), bias_field_amp=0.05, bias_field_corr_frac=0.3, bias_field_tau_frames=20.0
    )
    rel = _multiplicative_field(p, 200)
    assert np.corrcoef(rel[:-1].ravel(), rel[1:].ravel())[0, 1] == pytest.approx(np.exp(-1 / 20), abs=0.02)
    assert np.corrcoef(rel[:, :, :-20].ravel(), rel[:, :, 20:].ravel())[0, 1] > 0.7
    # tau = 0 freezes the field.
    frozen = _multiplicative_field(dataclasses.replace(p, bias_field_tau_frames=0.0), 3)
    np.testing.assert_allclose(frozen[0], frozen[2], atol=1e-6)


def test_noise_amplitude_and_correlation():
    rel = _multiplicative_field(dataclasses.replace(MdeErrorParams.ideal(), noise_std=0.05), 20)
    assert np.std(rel) == pytest.approx(0.05, rel=0.1)
    assert abs(np.mean(rel)) < 0.005
    # Fresh every frame, correlated over ~noise_corr_frac * short side = 1.8 px here.
    assert abs(np.corrcoef(rel[:-1].ravel(), rel[1:].ravel())[0, 1]) < 0.05
    lag1 = np.corrcoef(rel[:, :, :-1].ravel(), rel[:, :, 1:].ravel())[0, 1]
    lag20 = np.corrcoef(rel[:, :, :-20].ravel(), rel[:, :, 20:].ravel())[0, 1]
    assert lag1 > 0.7 and abs(lag20) < 0.05


def test_gamma_and_near_bias_closed_form():
    z = np.array([[0.3, 0.5, 0.8, 1.0, 1.5, 2.0, np.inf]], np.float32)
    d = np.where(np.isfinite(z), 1.0 / z, 0.0)
    p = dataclasses.replace(MdeErrorParams.ideal(), gamma=1.1, gamma_ref_depth_m=1.0)
    out = SimulatedMde(p, seed=0, image_size=z.shape).predict(z)
    np.testing.assert_allclose(out, 2.5 * d**1.1 + 0.3, rtol=1e-5)
    # Near objects worse than far: bias = frac * exp(-(Z - ref) / decay), capped at 3 frac.
    p = dataclasses.replace(MdeErrorParams.ideal(), near_bias_frac=0.04, near_bias_ref_m=0.5, near_bias_decay_m=0.3)
    out = SimulatedMde(p, seed=0, image_size=z.shape).predict(z)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_err = ((out - 0.3) / 2.5) / d - 1.0
    expected = np.minimum(0.04 * np.exp(-(z[0, :-1] - 0.5) / 0.3), 0.12)
    np.testing.assert_allclose(rel_err[0, :-1], expected, rtol=1e-4, atol=1e-6)
    assert out[0, -1] == pytest.approx(0.3)  # sky keeps the shift
    assert np.all(np.diff(rel_err[0, :-1]) <= 0)


def test_bad_inputs_raise():
    with pytest.raises(ValueError):
        MdeErrorParams(thin_strength=1.5)
    with pytest.raises(ValueError):
        MdeErrorParams(gamma=0.1)
    with pytest.raises(ValueError):
        MdeErrorParams(noise_std=-0.1)
    mde = SimulatedMde(MdeErrorParams(), seed=0, image_size=(4, 5))
    with pytest.raises(ValueError, match="image_size"):
        mde.predict(np.ones((5, 4), np.float32))
    with pytest.raises(ValueError, match="transparent_mask"):
        mde.predict(np.ones((4, 5), np.float32), transparent_mask=np.ones((2, 2), bool))


# ----------------------------------------------------------------------------- profiles
# The model before the calibration, field by field (what `harsh` must stay).
PREVIOUS_DEFAULTS = dict(
    scale_init=2.5,
    shift_init=0.3,
    log_scale_walk_std=0.01,
    shift_walk_std=0.01,
    affine_reversion_frames=300.0,
    jump_prob=0.01,
    jump_log_scale_std=0.15,
    jump_shift_std=0.15,
    gamma=1.05,
    gamma_ref_depth_m=1.0,
    near_bias_frac=0.04,
    near_bias_ref_m=0.5,
    near_bias_decay_m=0.3,
    bias_field_amp=0.09,
    bias_field_corr_frac=0.3,
    bias_field_tau_frames=150.0,
    patch_px=14.0,
    network_short_side_px=518.0,
    head_upsample=4.0,
    thin_kernel_frac=0.025,
    thin_strength=0.7,
    thin_rel_threshold=0.02,
    transparent_strength=1.0,
    transparent_ring_px=4,
    noise_std=0.025,
    noise_corr_frac=0.015,
)
NEW_EFFECTS_OFF = dict(
    flicker_log_scale_std=0.0,
    flicker_shift_std=0.0,
    segment_scale_std=0.0,
    textureless_gain=0.0,
    detail_std=0.0,
    void_depth_m=0.0,
)
# The float32 output of the model before the calibration (3 frames, seed 123, 128x96 tabletop with seg, glass
# mask and behind-depth). It was a sha256 of the bytes until 2026-12-23, when the same code (b05ca3a, whose
# CI had passed) gave another hash on another machine (AMD EPYC; numpy, opencv 5.0 / 5.1 all tried): float
# results differ in the last bits between CPUs. The array is that machine's output, equal to the bit for
# b05ca3a and for this code; a change of the model moves values by far more than the tolerance below.
PREVIOUS_OUTPUT = Path(__file__).parent / "data" / "harsh_previous_output.npz"


def test_harsh_is_the_previous_model():
    harsh = resolve_profile("harsh")
    for key, value in {**PREVIOUS_DEFAULTS, **NEW_EFFECTS_OFF}.items():
        assert getattr(harsh, key) == value, key
    assert set(HARSH) == {f.name for f in dataclasses.fields(MdeErrorParams)}
    # Bit for bit: the previous code's output (the new effects draw from their own random streams).
    cam = tabletop_camera(128, 96)
    depth, seg = tabletop_scene(cam)
    behind, _ = tabletop_scene(cam, exclude=(SEG_GLASS,))
    mde = SimulatedMde(harsh, seed=123, image_size=(96, 128))
    out = np.stack(
        [
            mde.predict(depth, seg=seg, transparent_mask=seg == SEG_GLASS, behind_depth_m=behind, rgb=tabletop_rgb(seg))
            for _ in range(3)
        ]
    )
    assert out.dtype == np.float32
    with np.load(PREVIOUS_OUTPUT, allow_pickle=False) as f:
        np.testing.assert_allclose(out, f["output"], rtol=1e-5, atol=1e-6)


def test_calibrated_is_the_default_and_keys_override_the_profile():
    assert resolve_profile() == MdeErrorParams() == parse_scenario("").mde
    harsh = parse_scenario('[mde]\nprofile = "harsh"\n').mde
    assert harsh == resolve_profile("harsh")
    mixed = parse_scenario('[mde]\nprofile = "harsh"\ngamma = 1.0\nbias_field_amp = 0\n').mde
    assert mixed == dataclasses.replace(harsh, gamma=1.0, bias_field_amp=0.0)
    assert parse_scenario("[mde]\nnoise_std = 0.02\n").mde == dataclasses.replace(MdeErrorParams(), noise_std=0.02)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[mde]\nprofile = "soft"\n', "bad.toml: mde.profile: must be one of 'calibrated', 'harsh', got 'soft'"),
        ("[mde]\nprofile = 1\n", "bad.toml: mde.profile: must be a string"),
        ("[mde]\nthin_strength = 1.5\n", "bad.toml: mde.thin_strength: must be in [0, 1], got 1.5"),
        ('[mde]\nprofile = "harsh"\ndetail_std = -0.1\n', "bad.toml: mde.detail_std: must be in [0, 1]"),
        ("[mde]\nvoid_depth_m = -3\n", "bad.toml: mde.void_depth_m: must be >= 0"),
        ("[mde]\nhead_upsample = 0\n", "bad.toml: mde.head_upsample: must be > 0"),
        ("[mde]\ntransparent_ring_px = 2.5\n", "bad.toml: mde.transparent_ring_px: must be an integer"),
        ("[mde]\nflicker = 0.1\n", "bad.toml: mde.flicker: unknown key"),
    ],
)
def test_bad_profile_or_parameter_names_the_key(text, message):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(text, source="bad.toml")
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_resolve_profile_errors_name_the_key():
    with pytest.raises(MdeParamError) as exc:
        resolve_profile("soft")
    assert exc.value.key == "profile"
    with pytest.raises(MdeParamError) as exc:
        resolve_profile("calibrated", {"gama": 1.0})
    assert exc.value.key == "gama" and "unknown" in str(exc.value)
    with pytest.raises(MdeParamError) as exc:
        resolve_profile("calibrated", {"segment_scale_std": 0.9})
    assert exc.value.key == "segment_scale_std"


# ----------------------------------------------------------------------------- calibrated profile
def test_calibrated_abs_rel_in_range_and_poly2_beats_linear(scene):
    """Calibrated: AbsRel after disparity alignment in 0.02-0.06 (DA-V2-Large NYUv2 0.045), and the
    paper's quadratic fits depth from r better than a line on every frame (curve-fit table)."""
    _, depth, seg, behind = scene
    kwargs = dict(seg=seg, transparent_mask=seg == SEG_GLASS, behind_depth_m=behind, rgb=tabletop_rgb(seg))
    band = np.isfinite(depth) & (depth > 0.5) & (depth < 2.0)
    errs, gaps = [], []
    for seed in range(6):
        mde = SimulatedMde(MdeErrorParams(), seed=seed)
        for _ in range(3):
            out = mde.predict(depth, **kwargs)
            errs.append(aligned_abs_rel(out, depth)[0])
            p2 = fit_percent(out[band], depth[band], "poly2")[0]
            gaps.append(p2 - fit_percent(out[band], depth[band], "linear")[0])
            assert 90.0 < p2 < 99.5
    assert 0.02 <= np.mean(errs) <= 0.06, np.mean(errs)
    assert min(gaps) > 1.0, gaps


def test_calibrated_static_error_is_frozen_but_for_the_global_affine(scene):
    """On a static scene the spatial error is a function of the content: with the fresh per-frame
    noise off, every frame is the first one up to its own scale and shift, exactly."""
    _, depth, seg, behind = scene
    kwargs = dict(seg=seg, transparent_mask=seg == SEG_GLASS, behind_depth_m=behind, rgb=tabletop_rgb(seg))
    valid = np.isfinite(depth)
    mde = SimulatedMde(dataclasses.replace(MdeErrorParams(), noise_std=0.0), seed=2)
    spatial = []
    for _ in range(40):
        out = mde.predict(depth, **kwargs)
        st = mde.last_state
        spatial.append((out[valid].astype(np.float64) - st.shift) / st.scale)
    for x in spatial[1:]:
        np.testing.assert_allclose(x, spatial[0], rtol=1e-5, atol=1e-6)
    # ... while that frozen error is a real error, not the truth.
    rel_err = spatial[0] / (1.0 / depth[valid]) - 1.0
    assert np.std(rel_err) > 0.02

    # With the noise on, what is left after one affine fit to frame 0 is the noise, far below the
    # spatial error; the harsh profile's drifting field leaves several times more after 40 frames.
    def residual(params) -> tuple[float, float]:
        m = SimulatedMde(params, seed=2)
        outs = [m.predict(depth, **kwargs)[valid].astype(np.float64) for _ in range(40)]
        A = np.stack([outs[-1], np.ones_like(outs[-1])], axis=1)
        coef, *_ = np.linalg.lstsq(A, outs[0], rcond=None)
        err0 = np.polyval(np.polyfit(outs[0], 1.0 / depth[valid], 1), outs[0]) * depth[valid] - 1.0
        return float(np.std(A @ coef - outs[0]) / np.mean(outs[0])), float(np.std(err0))

    calibrated_left, calibrated_spatial = residual(MdeErrorParams())
    harsh_left, _ = residual(resolve_profile("harsh"))
    assert calibrated_left < 0.02 < calibrated_spatial and calibrated_left < 0.5 * calibrated_spatial
    assert harsh_left > 2 * calibrated_left


def test_calibrated_flicker_and_jumps():
    """Per-frame flicker that does not accumulate, a slow walk under it, and rare jumps."""
    p = dataclasses.replace(MdeErrorParams(), log_scale_walk_std=0.0, shift_walk_std=0.0, jump_prob=0.0)
    mde = SimulatedMde(p, seed=4, image_size=(8, 8))
    z = np.ones((8, 8), np.float32)
    log_s = []
    for _ in range(2000):
        mde.predict(z)
        log_s.append(math.log(mde.last_state.scale))
    flicker = np.array(log_s[1:]) - math.log(p.scale_init)
    assert np.std(flicker) == pytest.approx(p.flicker_log_scale_std, rel=0.1)
    assert abs(np.corrcoef(flicker[:-1], flicker[1:])[0, 1]) < 0.1  # fresh every frame
    jumps = []
    mde = SimulatedMde(MdeErrorParams(), seed=4, image_size=(8, 8))
    for _ in range(2000):
        mde.predict(z)
        jumps.append(mde.last_state.jumped)
    assert 5 <= sum(jumps) <= 40  # jump_prob 0.01 over 2000 frames


def test_segment_error_follows_the_segment():
    """The per-segment error is one number per id: the same wherever and whenever the id is seen."""
    p = dataclasses.replace(MdeErrorParams.ideal(), segment_scale_std=0.05)
    z = np.full((20, 30), 2.0, np.float32)
    seg = np.zeros((20, 30), np.int32)
    seg[:, :15], seg[:, 15:] = 3, 4
    moved = np.roll(seg, 7, axis=1)
    mde = SimulatedMde(p, seed=5, image_size=z.shape)
    a, b = mde.predict(z, seg=seg), mde.predict(z, seg=moved)
    for k in (3, 4):
        assert np.ptp(a[seg == k]) < 1e-6 and b[moved == k][0] == pytest.approx(a[seg == k][0], rel=1e-6)
    assert abs(a[seg == 3][0] - a[seg == 4][0]) > 1e-4  # two objects, two errors


def test_textureless_surfaces_wobble_more():
    """The frozen wobble is (1 + textureless_gain) times stronger where the image is flat."""
    p = dataclasses.replace(
        MdeErrorParams.ideal(), bias_field_amp=0.05, bias_field_tau_frames=0.0, textureless_gain=1.0
    )
    z = np.ones((120, 160), np.float32)
    rows, cols = np.indices(z.shape)
    textured = np.where((rows + cols) % 2 == 0, 60, 200).astype(np.uint8)  # contrast in every window
    flat = np.full(z.shape, 128, np.uint8)
    rgb = np.repeat(np.where(cols < 80, textured, flat)[..., None], 3, axis=2)
    out = SimulatedMde(p, seed=6, image_size=z.shape).predict(z, rgb=rgb)
    plain = SimulatedMde(p, seed=6, image_size=z.shape).predict(z)
    err_rgb, err_plain = (out - 0.3) / 2.5 - 1.0, (plain - 0.3) / 2.5 - 1.0
    inner = (slice(10, 110), slice(10, 70)), (slice(10, 110), slice(90, 150))
    np.testing.assert_allclose(err_rgb[inner[0]], err_plain[inner[0]], atol=1e-6)  # textured: gain off
    np.testing.assert_allclose(err_rgb[inner[1]], 2.0 * err_plain[inner[1]], rtol=1e-4, atol=1e-6)  # flat: x2
