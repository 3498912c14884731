"""Pinhole camera: projection against hand-computed values, round trips (property tests)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinedepth_viz.core.camera import PinholeCamera


def _camera() -> PinholeCamera:
    return PinholeCamera.look_at((1.3, 0.0, 0.8), (0.4, 0.0, 0.2), width=320, height=240, fx=300.0)


def test_project_matches_hand_computation() -> None:
    # Camera at the origin looking down +x of the base: camera z = base x, camera x = -base y.
    cam = PinholeCamera.look_at((0, 0, 0), (1, 0, 0), width=640, height=480, fx=500, cx=320, cy=240)
    uv, z = cam.project([[2.0, -0.4, 0.2]])
    # p_cam = (0.4, -0.2, 2.0): u = 500*0.4/2 + 320, v = 500*(-0.2)/2 + 240.
    np.testing.assert_allclose(z, [2.0], atol=1e-12)
    np.testing.assert_allclose(uv, [[420.0, 190.0]], atol=1e-9)


def test_look_at_centre_pixel_sees_target() -> None:
    cam = _camera()
    uv, z = cam.project([[0.4, 0.0, 0.2]])
    np.testing.assert_allclose(uv, [[159.5, 119.5]], atol=1e-9)  # pixel-centre convention
    np.testing.assert_allclose(z, [np.linalg.norm([0.9, 0.0, 0.6])], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(u=st.floats(-0.5, 319.4), v=st.floats(-0.5, 239.4), depth=st.floats(0.05, 20.0))
def test_backproject_project_round_trip(u: float, v: float, depth: float) -> None:
    cam = _camera()
    p = cam.backproject([[u, v]], [depth])
    uv, z = cam.project(p)
    np.testing.assert_allclose(uv, [[u, v]], atol=1e-7)
    np.testing.assert_allclose(z, [depth], rtol=1e-12)


def test_depth_to_points_round_trip_and_mask() -> None:
    cam = _camera()
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 2.0, size=(240, 320)).astype(np.float32)
    depth[0, 0] = np.inf
    depth[1, 1] = np.nan
    p, idx = cam.depth_to_points(depth)
    assert len(p) == 240 * 320 - 2
    uv, z = cam.project(p)
    np.testing.assert_allclose(uv, idx[:, ::-1], atol=1e-6)
    np.testing.assert_allclose(z, depth[idx[:, 0], idx[:, 1]], rtol=1e-6)
    p2, idx2 = cam.depth_to_points(depth, stride=4, mask=depth > 1.0)
    assert np.all(idx2 % 4 == 0) and np.all(depth[idx2[:, 0], idx2[:, 1]] > 1.0)


def test_scaled_keeps_rays() -> None:
    cam = _camera()
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (160, 120)
    # Corner of the top-left pixel stays at the same ray: (-0.5, -0.5) in both images.
    np.testing.assert_allclose(cam.rays_cam([[-0.5, -0.5]]), half.rays_cam([[-0.5, -0.5]]), atol=1e-12)


def test_in_image_and_behind_camera() -> None:
    cam = _camera()
    uv, z = cam.project([[3.0, 0.0, 1.5]])  # behind the camera
    assert z[0] < 0 and np.all(np.isnan(uv))
    inside = cam.in_image([[0, 0], [319.4, 239.4], [-0.6, 10], [10, 240.0], [np.nan, 3]])
    assert inside.tolist() == [True, True, False, False, False]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"K": np.eye(2)}, "K must have shape"),
        ({"T_cam_base": np.diag([1.0, 1.0, -1.0, 1.0])}, "proper rotation"),
        ({"width": 0}, "image size"),
        ({"K": np.array([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]])}, "finite"),
    ],
)
def test_invalid_camera_rejected(kwargs: dict, message: str) -> None:
    base = {"K": _camera().K, "width": 320, "height": 240, "T_cam_base": np.eye(4)}
    base.update(kwargs)
    with pytest.raises(ValueError, match=message):
        PinholeCamera(**base)
