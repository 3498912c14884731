"""Where r is read at a keypoint (``observe.rel_sampling``): with a perfect depth model (r = 1/Z of a
rendered frame, a sharp depth step at the robot's outline) the default rule gives r = 1/o^i exactly
while bilinear sampling at γ^i is off at an edge keypoint; the chosen pixel is the one a brute-force
search over a full render finds; a keypoint with no interior pixel near γ^i is not visible."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.observe.keypoints import KeypointProjector
from kinedepth_viz.observe.rel_sampling import InteriorPixelFinder, sample_bilinear, sample_pixel
from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, KeypointSpec, load_keypoint_spec
from kinedepth_viz.robot.model import RobotModel
from kinedepth_viz.robot.raycast import MeshScene, add_robot, update_robot


def _render_with_wall(robot: RobotModel, q: np.ndarray, cam: PinholeCamera, wall_m: float) -> tuple:
    """Full-resolution render of the robot in front of a wall at camera z = ``wall_m``."""
    scene = MeshScene()
    add_robot(scene, robot, robot.home_q)
    update_robot(scene, robot, q)
    T = cam.T_base_cam.copy()  # the wall faces the camera
    T[:3, 3] = cam.T_base_cam[:3, :3] @ [0.0, 0.0, wall_m] + cam.T_base_cam[:3, 3]
    scene.add("wall", trimesh.creation.box(extents=[50.0, 50.0, 0.01]), seg_id=1000, T_base_part=T)
    return scene.render(cam)


def test_sample_pixel_reads_the_nearest_centre() -> None:
    img = np.arange(12, dtype=np.float32).reshape(3, 4)
    out = sample_pixel(img, [[0.0, 0.0], [1.49, 0.51], [3.4, 2.4], [-0.5, 0.0], [-0.51, 0.0], [4.0, 1.0], [np.nan, 1]])
    np.testing.assert_array_equal(out[:4], [0.0, 5.0, 11.0, 0.0])
    assert np.isnan(out[4:]).all()
    with pytest.raises(ValueError):
        sample_pixel(np.zeros(3), [[0.0, 0.0]])


def test_perfect_depth_model_edge_keypoint(arm) -> None:
    """A keypoint 1 mm inside link1's side face: γ^i falls next to the outline, in front of a wall
    1 m behind. r = 1/Z exactly: the new rule reads r where o^i is measured; bilinear mixes the wall in."""
    spec = (KeypointSpec("edge", "link1", np.array([0.0, 0.039, 0.15])),)
    q = np.zeros(4)
    cam = PinholeCamera.look_at([1.0, 0.0, 0.25], [0.0, 0.0, 0.25], width=64, height=48, fx=180.0, cx=31.3, cy=23.5)
    hits = _render_with_wall(arm, q, cam, wall_m=2.0)
    rel = (1.0 / hits.depth_m).astype(np.float32)
    new = KeypointProjector(arm, spec).observe(q, cam, rel)
    old = KeypointProjector(arm, spec, rel_sampling="bilinear").observe(q, cam, rel)
    assert new.visible[0] and old.visible[0]
    # the new rule: r and o^i at the same pixel; o^i is what the render shows there
    assert new.rel[0] * new.depth_m[0] == pytest.approx(1.0, abs=1e-6)
    assert new.depth_m[0] == pytest.approx(sample_pixel(hits.depth_m, new.uv_px)[0], abs=1e-6)
    # bilinear at γ^i: a pixel next to γ^i shows the wall, so r mixes the arm's 1/Z with the wall's
    corners = np.floor(old.uv_px[0]) + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    assert (sample_pixel(hits.depth_m, corners) > 1.9).any()
    err_old = abs(1.0 / old.rel[0] - old.depth_m[0])
    assert err_old > 0.05  # centimetres of error from a perfect depth model
    assert abs(1.0 / new.rel[0] - new.depth_m[0]) < 1e-6
    np.testing.assert_allclose(old.rel, sample_bilinear(rel, old.uv_proj_px))
    np.testing.assert_array_equal(old.uv_px, old.uv_proj_px)  # bilinear: read at γ^i itself


def test_perfect_depth_model_panda_every_visible_keypoint(panda: RobotModel) -> None:
    robot = panda
    spec = load_keypoint_spec(DEFAULT_KEYPOINT_SPEC, link_names=robot.link_names)
    new, old = KeypointProjector(robot, spec), KeypointProjector(robot, spec, rel_sampling="bilinear")
    cam = PinholeCamera.look_at([1.4, 0.8, 1.0], [0.3, 0.0, 0.4], width=320, height=240, fx=280.0)
    rng = np.random.default_rng(2)
    n = 0
    for q in [robot.home_q, *robot.random_configuration(rng, 5)]:
        hits = _render_with_wall(robot, q, cam, wall_m=3.0)
        rel = (1.0 / hits.depth_m).astype(np.float32)
        a, b = new.observe(q, cam, rel), old.observe(q, cam, rel)
        v = a.visible
        n += v.sum()
        assert not (v & ~b.visible).any()  # the rule only removes keypoints
        np.testing.assert_allclose(a.rel[v] * a.depth_m[v], 1.0, atol=1e-6)
        np.testing.assert_allclose(a.depth_m[v], sample_pixel(hits.depth_m, a.uv_px[v]), rtol=1e-6)
        np.testing.assert_array_equal(a.uv_px[v], np.round(a.uv_px[v]))
        assert np.all(np.linalg.norm(a.uv_px[v] - a.uv_proj_px[v], axis=1) <= 3.0)
        np.testing.assert_array_equal(a.uv_px[~v], a.uv_proj_px[~v])
        assert np.isnan(a.rel[~v]).all()
    assert n >= 20


def _brute_force_pixel(
    hits, allowed: frozenset[str], uv: np.ndarray, z: float, tol: float, radius: float, e: int, edge: float
):
    """The nearest qualifying pixel centre by scanning the full render (row-major ties)."""
    depth = hits.depth_m.astype(np.float64)
    h, w = depth.shape
    own = np.isin(np.array(hits.part_names + ("",))[hits.part_index], sorted(allowed)) & (hits.part_index >= 0)
    best, best_d = None, np.inf
    for row in range(h):
        for col in range(w):
            dist = np.hypot(col - uv[0], row - uv[1])
            if dist > radius or dist >= best_d or not own[row, col] or abs(z - depth[row, col]) > tol:
                continue
            if row < e or col < e or row + e >= h or col + e >= w:
                continue
            win = depth[row - e : row + e + 1, col - e : col + e + 1]
            if np.isfinite(win).all() and win.max() - win.min() <= edge:
                best, best_d = (col, row), dist
    return best


def test_chosen_pixel_matches_brute_force_over_a_render(panda: RobotModel) -> None:
    robot = panda
    spec = load_keypoint_spec(DEFAULT_KEYPOINT_SPEC, link_names=robot.link_names)
    kp = KeypointProjector(robot, spec)
    old = KeypointProjector(robot, spec, rel_sampling="bilinear")
    cam = PinholeCamera.look_at([1.2, -0.7, 0.9], [0.3, 0.0, 0.4], width=160, height=120, fx=150.0)
    scene = MeshScene()
    add_robot(scene, robot, robot.home_q)
    checked = 0
    for q in [robot.home_q, *robot.random_configuration(np.random.default_rng(5), 3)]:
        update_robot(scene, robot, q)
        hits = scene.render(cam)  # the robot alone: what the projector's rays see
        a, b = kp.observe(q, cam), old.observe(q, cam)
        z = cam.project(kp.keypoints_base(q))[1]
        for i in np.flatnonzero(b.visible):  # rules 1-3 hold; rule 4 decides
            ref = _brute_force_pixel(
                hits, robot.rigid_neighbours(spec[i].link), a.uv_proj_px[i], z[i], kp.depth_tolerance_m[i], 3.0, 1, 0.03
            )
            assert a.visible[i] == (ref is not None)
            if ref is not None:
                np.testing.assert_array_equal(a.uv_px[i], ref)
                assert a.depth_m[i] == pytest.approx(float(hits.depth_m[ref[1], ref[0]]), rel=1e-6)
            checked += 1
    assert checked >= 10


def test_keypoint_without_interior_pixel_is_not_visible(arm) -> None:
    """From 6 m away link1 (8 cm wide) covers one pixel column: no pixel with a 3x3 robot window."""
    spec = (KeypointSpec("link1_mid", "link1", np.array([0.0, 0.0, 0.15])),)
    q = np.zeros(4)
    cam = PinholeCamera.look_at([6.0, 0.0, 0.25], [0.0, 0.0, 0.25], width=64, height=48, fx=100.0, cx=32.0, cy=24.0)
    rel = np.ones((48, 64), np.float32)
    old = KeypointProjector(arm, spec, rel_sampling="bilinear").observe(q, cam, rel)
    new = KeypointProjector(arm, spec).observe(q, cam, rel)
    thin = KeypointProjector(arm, spec, interior_erode_px=0).observe(q, cam, rel)
    assert old.visible[0] and thin.visible[0]  # the ray through γ^i does hit link1
    assert not new.visible[0] and np.isnan(new.rel[0])
    np.testing.assert_array_equal(new.uv_px, new.uv_proj_px)  # no pixel chosen: γ^i
    np.testing.assert_array_equal(thin.uv_px[0], [32.0, 24.0])


def test_bad_options(arm) -> None:
    spec = (KeypointSpec("link1_mid", "link1", np.array([0.0, 0.0, 0.15])),)
    with pytest.raises(ValueError, match="rel_sampling"):
        KeypointProjector(arm, spec, rel_sampling="nearest")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="radius_px"):
        KeypointProjector(arm, spec, interior_radius_px=0.5)
    with pytest.raises(ValueError, match="erode_px"):
        InteriorPixelFinder(erode_px=-1)
    with pytest.raises(ValueError, match="edge_depth_m"):
        InteriorPixelFinder(edge_depth_m=0.0)
