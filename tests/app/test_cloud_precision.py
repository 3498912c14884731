"""float16 point clouds (``scene_view.cloud_payload``): the error viser's float16 cast adds stays under 1 mm."""

from __future__ import annotations

import numpy as np

from kinedepth_viz.app.scene_view import F16_MAX_EXTENT_M, cloud_payload


def _f16_error(points: np.ndarray) -> tuple[float, str]:
    rel, origin, precision = cloud_payload(points)
    dtype = np.float16 if precision == "float16" else np.float32
    back = rel.astype(dtype).astype(np.float64) + np.asarray(origin)  # what the browser draws (viser casts)
    return float(np.linalg.norm(back - points, axis=1).max()), precision


def test_a_scene_sized_cloud_goes_out_as_float16_within_1_mm():
    rng = np.random.default_rng(0)
    # a table scene 3.6 m across, 1.5 m from the base: coordinates up to ~3.3 m (float16 there: 2 mm steps)
    pts = rng.uniform([-0.3, -1.8, -0.1], [3.3, 1.8, 1.5], (200_000, 3))
    err, precision = _f16_error(pts)
    assert precision == "float16"
    assert err < 1e-3, f"{1e3 * err:.3f} mm"
    assert err <= np.sqrt(3) * 2.0**-11 + 1e-7  # the documented bound
    naive = float(np.linalg.norm(pts.astype(np.float16).astype(np.float64) - pts, axis=1).max())
    assert naive > 1e-3  # without the origin shift float16 would not be good enough here


def test_a_wider_cloud_stays_float32():
    pts = np.array([[0.0, 0.0, 0.0], [2 * F16_MAX_EXTENT_M + 1.0, 0.0, 0.0]])
    err, precision = _f16_error(pts)
    assert precision == "float32" and err < 1e-6


def test_the_origin_is_kept_while_the_points_fit():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1.0, 1.0, (1000, 3)) + [0.5, 0.2, 0.3]
    rel, origin, precision = cloud_payload(pts)
    moved = pts + 0.3  # the next frame, a little shifted: still within 2 m of the same origin
    rel2, origin2, precision2 = cloud_payload(moved, origin)
    assert origin2 == origin and precision2 == "float16"
    np.testing.assert_allclose(rel2 + np.asarray(origin), moved, atol=1e-6)
    far = pts + 10.0  # far away: a new origin
    _, origin3, precision3 = cloud_payload(far, origin)
    assert origin3 != origin and precision3 == "float16"
