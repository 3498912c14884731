"""The readout maths (``app.readout``) against closed forms and against sampling β from its covariance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinedepth_viz.app.readout import NO_DEPTH, distance, pick_cloud, pick_image, read_pixel, readout_markdown
from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.pipeline import metric_depth
from kinedepth_viz.core.types import BetaEstimate

W, H = 64, 48
K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])


def identity_camera() -> PinholeCamera:
    return PinholeCamera(K=K, width=W, height=H, T_cam_base=np.eye(4))


def posed_camera() -> PinholeCamera:
    return PinholeCamera.look_at([1.2, -0.4, 0.8], [0.2, 0.1, 0.1], width=W, height=H, fx=50.0)


def test_constant_rel_distance_and_sigma_in_closed_form():
    """Same r at both pixels, Z = a r + b: D = Z |k1 - k2|, σ_D = |k1 - k2| σ_Z (fully correlated, not √2 σ_Z)."""
    cam = identity_camera()
    rel = np.full((H, W), 0.5)
    cov = np.array([[0.04, 0.01], [0.01, 0.02]])
    est = BetaEstimate(mean=np.array([2.0, 0.3]), cov=cov, family="linear")
    a = read_pixel((10, 20), rel, est, cam)
    b = read_pixel((40, 5), rel, est, cam)
    z = 2.0 * 0.5 + 0.3
    sz = math.sqrt(np.array([0.5, 1.0]) @ cov @ np.array([0.5, 1.0]))
    assert a.depth_m == pytest.approx(z) and a.sigma_m == pytest.approx(sz)
    k1 = np.linalg.inv(K) @ [10, 20, 1]
    k2 = np.linalg.inv(K) @ [40, 5, 1]
    np.testing.assert_allclose(a.point_base, z * k1, rtol=1e-12)
    d = distance(a, b, cam, est)
    assert d.distance_m == pytest.approx(z * np.linalg.norm(k1 - k2))
    assert d.sigma_m == pytest.approx(sz * np.linalg.norm(k1 - k2))
    assert d.gt_m is None


def test_depth_and_sigma_match_the_pipeline_maps():
    cam = posed_camera()
    rng = np.random.default_rng(0)
    rel = rng.uniform(0.2, 2.0, (H, W))
    est = BetaEstimate(mean=np.array([0.1, 0.8, 0.4]), cov=np.diag([1e-3, 4e-3, 2e-3]) + 5e-4, family="poly2")
    depth, sigma = metric_depth(rel, est)
    for uv in ((0, 0), (63, 47), (17.4, 30.6)):
        r = read_pixel(uv, rel, est, cam)
        u, v = round(uv[0]), round(uv[1])
        assert r.uv == (u, v)
        assert r.depth_m == pytest.approx(float(depth[v, u]), rel=1e-5)
        assert r.sigma_m == pytest.approx(float(sigma[v, u]), rel=1e-4)
        np.testing.assert_allclose(r.point_base, cam.backproject([[u, v]], [r.depth_m])[0])


def test_distance_sigma_matches_sampling_beta():
    """First-order σ_D against the spread of D over β ~ N(mean, cov) (small cov: linearisation holds)."""
    cam = posed_camera()
    rng = np.random.default_rng(1)
    rel = rng.uniform(0.3, 1.5, (H, W))
    cov = np.array([[4e-6, 1e-6, 0], [1e-6, 9e-6, -2e-6], [0, -2e-6, 1e-5]])
    est = BetaEstimate(mean=np.array([0.2, 0.7, 0.5]), cov=cov, family="poly2")
    pa, pb = (5, 7), (50, 40)
    a, b = read_pixel(pa, rel, est, cam), read_pixel(pb, rel, est, cam)
    d = distance(a, b, cam, est)
    betas = rng.multivariate_normal(est.mean, cov, size=20_000)
    ra, rb = rel[pa[1], pa[0]], rel[pb[1], pb[0]]
    za = betas @ [ra * ra, ra, 1.0]
    zb = betas @ [rb * rb, rb, 1.0]
    p1 = cam.backproject(np.repeat([pa], len(za), 0), za)
    p2 = cam.backproject(np.repeat([pb], len(zb), 0), zb)
    D = np.linalg.norm(p1 - p2, axis=1)
    assert d.distance_m == pytest.approx(float(np.linalg.norm(p1.mean(0) - p2.mean(0))), rel=1e-3)
    assert d.sigma_m == pytest.approx(float(D.std()), rel=0.03)


def test_gt_depth_error_and_gt_distance():
    cam = posed_camera()
    rel = np.full((H, W), 1.0)
    gt = np.full((H, W), 1.5)
    gt[0, 0] = np.nan
    est = BetaEstimate(mean=np.array([1.0, 0.4]), cov=np.eye(2) * 1e-4, family="linear")
    a = read_pixel((3, 4), rel, est, cam, gt)
    b = read_pixel((60, 44), rel, est, cam, gt)
    assert a.gt_m == 1.5 and a.error_m == pytest.approx(1.4 - 1.5)
    d = distance(a, b, cam, est)
    g = cam.backproject([[3, 4], [60, 44]], [1.5, 1.5])
    assert d.gt_m == pytest.approx(float(np.linalg.norm(g[0] - g[1])))
    assert read_pixel((0, 0), rel, est, cam, gt).gt_m is None  # no finite GT there


@pytest.mark.parametrize(
    "uv, rel_value, has_est",
    [((-1, 3), 1.0, True), ((64, 3), 1.0, True), ((3, 48), 1.0, True), ((3, 3), np.nan, True), ((3, 3), 1.0, False)],
)
def test_no_depth_here(uv, rel_value, has_est):
    cam = identity_camera()
    rel = np.full((H, W), rel_value)
    est = BetaEstimate(mean=np.array([1.0, 0.0]), cov=np.eye(2), family="linear") if has_est else None
    assert read_pixel(uv, rel, est, cam) is None
    assert NO_DEPTH in readout_markdown(None)
    assert read_pixel((3, 3), None, est, cam) is None  # before the first frame
    assert read_pixel((float("nan"), 3), rel, est, cam) is None


def test_negative_depth_is_no_depth():
    cam = identity_camera()
    est = BetaEstimate(mean=np.array([-1.0, 0.0]), cov=np.eye(2), family="linear")
    assert read_pixel((3, 3), np.ones((H, W)), est, cam) is None


def test_pick_cloud_takes_the_front_point_on_the_ray():
    pts = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.5, 0.0, 0.5], [0.0, 0.001, 3.0]])
    assert pick_cloud([0, 0, 0], [0, 0, 1], pts) == 1
    assert pick_cloud([0, 0, 0], [0, 0, -1], pts) is None  # behind: the void
    assert pick_cloud([0, 0, 0], [1, 0, 0], pts) is None
    assert pick_cloud([0, 0, 0], [0, 0, 1], np.zeros((0, 3))) is None
    assert pick_cloud([0, 0, 0], [0, 0, 0], pts) is None


def test_pick_image_inverts_the_projection():
    cam = posed_camera()
    plane = 0.15
    for uv in ((0.0, 0.0), (31.5, 23.5), (60.2, 10.7)):
        # a ray from a viewer somewhere else through the point of pixel uv on the plane z_cam = 0.15
        target = cam.backproject([uv], [plane])[0]
        eye = np.array([2.0, 1.0, 1.5])
        got = pick_image(eye, target - eye, cam, plane)
        assert got == pytest.approx(uv, abs=1e-6)
    eye = cam.position_base
    assert pick_image(eye, -(cam.backproject([(10, 10)], [1.0])[0] - eye), cam, plane) is None  # away
    far = cam.backproject([(200.0, 10.0)], [plane])[0]
    assert pick_image([2.0, 1.0, 1.5], far - [2.0, 1.0, 1.5], cam, plane) is None  # off the image
