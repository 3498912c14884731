"""KeypointProjector: surface depth o^i (analytic on the test arm, a second ray caster on the
Panda), visibility (occlusion by another link, out of image), sampling of r(γ^i)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector as NumpyIntersector

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.observe.keypoints import KeypointProjector
from kinedepth_viz.observe.rel_sampling import sample_bilinear
from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, load_keypoint_spec
from kinedepth_viz.robot.model import RobotModel


@pytest.fixture(scope="module")
def arm_kp(arm: RobotModel, arm_spec) -> tuple[RobotModel, KeypointProjector]:
    """The shared test arm (tests/conftest.py) with a projector for its keypoint file."""
    return arm, KeypointProjector(arm, arm_spec)


@pytest.fixture(scope="module")
def panda_kp(panda: RobotModel) -> tuple[RobotModel, KeypointProjector]:
    """The shared Panda (tests/conftest.py) with a projector for the default keypoints."""
    return panda, KeypointProjector(panda, load_keypoint_spec(DEFAULT_KEYPOINT_SPEC, link_names=panda.link_names))


def test_sample_bilinear_exact_on_linear_images() -> None:
    h, w = 7, 9
    v, u = np.mgrid[0:h, 0:w]
    img = (0.3 * u - 0.7 * v + 2.0).astype(np.float32)
    rng = np.random.default_rng(0)
    uv = np.stack([rng.uniform(0, w - 1, 50), rng.uniform(0, h - 1, 50)], axis=1)
    np.testing.assert_allclose(sample_bilinear(img, uv), 0.3 * uv[:, 0] - 0.7 * uv[:, 1] + 2.0, atol=1e-5)
    out = sample_bilinear(img, [[-0.6, 3.0], [9.0, 1.0], [np.nan, 1.0], [-0.4, 0.0], [8.4, 6.4]])
    assert np.isnan(out[:3]).all()
    np.testing.assert_allclose(out[3:], [img[0, 0], img[6, 8]])  # half-pixel border: edge value


@pytest.mark.parametrize("rel_sampling", ["interior_nearest", "bilinear"])
def test_arm_surface_depth_is_analytic(arm_kp, rel_sampling: str) -> None:
    robot, default = arm_kp
    kp = KeypointProjector(robot, default.spec, rel_sampling=rel_sampling)
    q = np.zeros(4)  # arm straight up: link1 is the box [-0.04, 0.04]^2 x [0.1, 0.4]
    k = np.array([0.0, 0.0, 0.25])  # link1_mid
    cam = PinholeCamera.look_at([1.0, 0.3, 0.45], k, width=200, height=150, fx=180.0, cx=97.2, cy=77.9)
    obs = kp.observe(q, cam)
    gamma = cam.project(k[None])[0][0]
    np.testing.assert_allclose(obs.uv_proj_px[0], gamma, atol=1e-9)
    if rel_sampling == "bilinear":
        np.testing.assert_array_equal(obs.uv_px, obs.uv_proj_px)
    else:  # a pixel centre near γ
        np.testing.assert_array_equal(obs.uv_px[0], np.round(obs.uv_px[0]))
        assert np.linalg.norm(obs.uv_px[0] - gamma) <= 3.0
    # independent answer: the ray through uv_px enters the box through its face x = +0.04
    c = cam.position_base
    d = cam.rays_cam(obs.uv_px[:1]) @ cam.T_base_cam[:3, :3].T
    p = c + (0.04 - c[0]) / d[0, 0] * d[0]
    assert abs(p[1]) < 0.04 and 0.1 < p[2] < 0.4
    z_face = cam.to_camera(p[None])[0, 2]
    z_kp = cam.to_camera(k[None])[0, 2]
    assert obs.visible[0]
    assert obs.depth_m[0] == pytest.approx(z_face, abs=1e-6)
    assert obs.depth_m[0] < z_kp - 0.03  # nearer than the axis, by about the half-width
    assert kp.depth_tolerance_m.shape == (4,)


def test_arm_occlusion_by_another_link(arm_kp) -> None:
    robot, kp = arm_kp
    q = np.array([0.0, np.pi / 2, np.pi / 2, 0.0])  # link2 horizontal, link3 hanging down in front
    k = kp.keypoints_base(q)[0]  # link1_mid
    T3 = robot.fk(q)["link3"]
    m3 = T3[:3, :3] @ [0.0, 0.0, 0.125] + T3[:3, 3]  # a point on link3's axis
    eye = k + 3.0 * (m3 - k)  # the ray camera -> link1_mid passes through link3's axis
    cam = PinholeCamera.look_at(eye, k, width=120, height=90, fx=100.0)
    obs = kp.observe(q, cam)
    assert not obs.visible[0]
    assert obs.depth_m[0] < cam.to_camera(m3[None])[0, 2]  # the pixel shows link3's surface
    # with link3 swung away, the same view sees link1 again
    q_away = np.array([0.0, np.pi / 2, -np.pi / 2, 0.0])
    assert kp.observe(q_away, cam).visible[0]


def test_out_of_image_and_behind(arm_kp) -> None:
    robot, kp = arm_kp
    q = np.zeros(4)
    side = PinholeCamera.look_at([1.0, 0.0, 0.25], [1.0, 1.0, 0.25], width=64, height=48, fx=50.0)
    obs = kp.observe(q, side, np.zeros((48, 64), np.float32))
    assert not obs.visible.any() and np.isnan(obs.rel).all()
    behind = PinholeCamera.look_at([1.0, 0.0, 0.25], [2.0, 0.0, 0.25], width=64, height=48, fx=50.0)
    obs = kp.observe(q, behind)
    assert not obs.visible.any() and np.isnan(obs.uv_px).all()
    with pytest.raises(ValueError, match="NaN at joint joint2"):
        kp.observe(np.array([0.0, np.nan, 0.0, 0.0]), behind)
    with pytest.raises(ValueError, match="depth_rel shape"):
        kp.observe(q, behind, np.zeros((5, 5)))


def test_panda_surface_depth_matches_second_raycaster(panda_kp) -> None:
    robot, kp = panda_kp
    cam = PinholeCamera.look_at([1.4, 0.8, 1.0], [0.3, 0.0, 0.4], width=320, height=240, fx=280.0)
    v, u = np.mgrid[0:240, 0:320]
    depth_rel = (0.01 * u + 0.02 * v).astype(np.float32)
    rng = np.random.default_rng(2)
    n_visible = 0
    for q in [robot.home_q, *robot.random_configuration(rng, 5)]:
        obs = kp.observe(q, cam, depth_rel)
        z_axis = cam.project(kp.keypoints_base(q))[1]
        vis = obs.visible
        n_visible += vis.sum()
        # the surface is in front of the link origin (which lies inside the arm)
        assert np.all(obs.depth_m[vis] < z_axis[vis])
        np.testing.assert_allclose(obs.rel[vis], 0.01 * obs.uv_px[vis, 0] + 0.02 * obs.uv_px[vis, 1], atol=1e-4)
        assert np.isnan(obs.rel[~vis]).all()
        # a second, independent ray cast (trimesh's numpy ray/triangle code) on the posed meshes
        T = robot.fk(q)
        posed = trimesh.util.concatenate([m.copy().apply_transform(T[n]) for n, m in robot.link_meshes().items()])
        hit = np.isfinite(obs.depth_m)
        d = cam.rays_cam(obs.uv_px[hit]) @ cam.T_base_cam[:3, :3].T
        loc, ray, _ = NumpyIntersector(posed).intersects_location(np.tile(cam.position_base, (len(d), 1)), d)
        ref = np.full(len(d), np.inf)
        np.minimum.at(ref, ray, cam.to_camera(loc)[:, 2])
        np.testing.assert_allclose(obs.depth_m[hit], ref, atol=1e-4)
    assert n_visible >= 20  # most of the 42 keypoints are seen from this viewpoint


def test_projector_rejects_unknown_link(arm_kp) -> None:
    from kinedepth_viz.robot.keypoint_spec import KeypointSpec

    robot, _ = arm_kp
    with pytest.raises(ValueError, match="unknown link"):
        KeypointProjector(robot, (KeypointSpec("x", "nope", np.zeros(3)),))


def test_visual_meshes_keep_every_keypoint_observable(panda) -> None:
    """The enclosing radius comes from the closed collision hulls whatever is ray-cast: the visual
    COLLADA shells are open, and a radius of 0 there would reject every keypoint inside them."""
    from support import DEMO

    from kinedepth_viz.io.recording.reader import Recording

    visual = RobotModel.load(mesh_kind="visual")
    spec = load_keypoint_spec(DEFAULT_KEYPOINT_SPEC, link_names=visual.link_names)
    kp_visual, kp_collision = KeypointProjector(visual, spec), KeypointProjector(panda, spec)
    np.testing.assert_array_equal(kp_visual.enclosing_radius_m, kp_collision.enclosing_radius_m)
    assert np.all(kp_visual.enclosing_radius_m > 0.05)
    rec = Recording.open(DEMO)  # rendered with the visual meshes: o^i is the rendered depth at the pixel used
    seen = np.zeros(len(spec), dtype=bool)
    for i in range(0, len(rec), 15):
        f = rec[i]
        obs = kp_visual.observe(f.q, f.camera, f.depth_rel)
        uv = np.round(obs.uv_px[obs.visible]).astype(int)
        np.testing.assert_allclose(obs.depth_m[obs.visible], f.depth_gt_m[uv[:, 1], uv[:, 0]], atol=1e-3)
        seen |= obs.visible
    assert seen.all()
