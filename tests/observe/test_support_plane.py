"""SupportPlaneSampler: ray / plane depth against an analytic camera and against the simulator's
rendered GT depth and segmentation (table pixels exact, robot pixels excluded), the robust
pre-filter on a synthetic line with outliers, and the benchmark's ``plane`` observation source."""

from __future__ import annotations

import numpy as np
import pytest

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.types import Observation
from kinedepth_viz.eval.benchmark import run_trajectory
from kinedepth_viz.eval.metrics import sample_nearest
from kinedepth_viz.observe.support_plane import (
    SupportPlaneSampler,
    concat_observations,
    plane_depth,
    robust_plane_inliers,
)
from kinedepth_viz.presets import METHODS
from kinedepth_viz.robot.model import RobotModel
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.scenario import default_scenario, with_overrides


def _down_camera(height_m: float) -> PinholeCamera:
    """A camera at (0.3, 0, height) looking straight down (image plane parallel to z = const)."""
    return PinholeCamera.look_at(
        (0.3, 0.0, height_m),
        (0.3, 0.0, 0.0),
        width=64,
        height=48,
        fx=50.0,
        fy=50.0,
        cx=31.5,
        cy=23.5,
        up_base=(1.0, 0.0, 0.0),
    )


def test_plane_depth_analytic_down_camera() -> None:
    cam = _down_camera(1.2)
    uv = np.array([[31.5, 23.5], [0.0, 0.0], [63.0, 47.0], [10.0, 40.0]])
    depth, p = plane_depth(cam, uv, 0.1)
    # image plane parallel to the table: camera z of every plane point is the height difference
    np.testing.assert_allclose(depth, 1.1, atol=1e-12)
    np.testing.assert_allclose(p[:, 2], 0.1, atol=1e-12)
    np.testing.assert_allclose(p[0, :2], [0.3, 0.0], atol=1e-12)
    # a plane above the camera is behind it along these rays
    assert np.all(np.isnan(plane_depth(cam, uv, 1.5)[0]))


def test_plane_depth_round_trips_through_projection() -> None:
    cam = PinholeCamera.look_at(
        (1.5, 0.6, 1.0),
        (0.35, 0.0, 0.3),
        width=320,
        height=240,
        fx=260.0,
        fy=260.0,
        cx=159.5,
        cy=119.5,
        up_base=(0.0, 0.0, 1.0),
    )
    rng = np.random.default_rng(0)
    x = np.stack([rng.uniform(-0.3, 1.0, 50), rng.uniform(-0.6, 0.6, 50), np.full(50, 0.02)], axis=1)
    uv, z = cam.project(x)
    depth, p = plane_depth(cam, uv, 0.02)
    np.testing.assert_allclose(depth, z, rtol=1e-10)
    np.testing.assert_allclose(p, x, atol=1e-10)


@pytest.fixture(scope="module")
def sim_frames() -> tuple[Simulation, list]:
    sim = Simulation(with_overrides(default_scenario(), frames=3, seed=7, width=160, height=120))
    return sim, list(sim)


def test_samples_match_rendered_gt_and_exclude_the_robot(sim_frames) -> None:
    sim, frames = sim_frames
    labels = sim.scene.seg_labels
    table = next(k for k, v in labels.items() if v == "table")
    robot_ids = {k for k, v in labels.items() if v in sim.robot.link_names}
    objects = {k for k, v in labels.items() if v not in sim.robot.link_names and v not in ("table", "background")}
    sampler = SupportPlaneSampler(sim.robot, num_samples=10_000, stride=1, robot_margin_px=0.0, reject_k=None)
    near_robot = 0
    for f in frames:
        obs = sampler.observe(f.q, f.camera, f.depth_rel)
        v = obs.visible
        assert v.sum() > 1000
        seg = sample_nearest(f.seg, obs.uv_px[v]).astype(int)
        gt = sample_nearest(f.depth_gt_m, obs.uv_px[v])
        assert not set(np.unique(seg)) & robot_ids  # never a pixel the renderer shows as robot
        assert set(np.unique(seg)) <= {table} | objects
        on_table = seg == table
        assert on_table.mean() > 0.8
        np.testing.assert_allclose(obs.depth_m[v][on_table], gt[on_table], rtol=1e-5)  # float32 GT
        # objects stand on the plane, so they are nearer than the plane behind them
        assert np.all(gt[~on_table] < obs.depth_m[v][~on_table] + 1e-5)
        np.testing.assert_allclose(obs.rel[v], sample_nearest(f.depth_rel, obs.uv_px[v]), rtol=1e-6)
        # the robot's pixels that lie over the rectangle: all excluded, and a margin removes more
        wide = SupportPlaneSampler(sim.robot, num_samples=10_000, stride=1, robot_margin_px=4.0, reject_k=None)
        near_robot += obs.visible.sum() - wide.observe(f.q, f.camera, f.depth_rel).visible.sum()
    assert near_robot > 0


def test_fixed_length_padding_and_region(sim_frames) -> None:
    sim, frames = sim_frames
    f = frames[0]
    obs = SupportPlaneSampler(sim.robot, num_samples=50, reject_k=None, rng=1).observe(f.q, f.camera, f.depth_rel)
    assert obs.num_keypoints == 50 and obs.visible.sum() == 50
    small = SupportPlaneSampler(
        sim.robot, region_xy_m=(0.6, 0.7, 0.0, 0.1), edge_margin_m=0.0, num_samples=500, stride=1, reject_k=None
    )
    o = small.observe(f.q, f.camera, f.depth_rel)
    assert o.num_keypoints == 500 and 0 < o.visible.sum() < 500
    assert np.all(np.isnan(o.depth_m[~o.visible])) and np.all(o.valid == o.visible)
    p = f.camera.backproject(o.uv_px[o.visible], o.depth_m[o.visible])
    assert np.all((p[:, 0] >= 0.6) & (p[:, 0] <= 0.7) & (p[:, 1] >= 0.0) & (p[:, 1] <= 0.1))
    annulus = SupportPlaneSampler(sim.robot, min_radius_m=0.4, max_radius_m=0.6, num_samples=300, reject_k=None)
    oa = annulus.observe(f.q, f.camera, f.depth_rel)
    pa = f.camera.backproject(oa.uv_px[oa.visible], oa.depth_m[oa.visible])
    r = np.hypot(pa[:, 0], pa[:, 1])
    assert oa.visible.any() and np.all((r >= 0.4 - 1e-9) & (r <= 0.6 + 1e-9))
    no_map = SupportPlaneSampler(sim.robot, num_samples=20).observe(f.q, f.camera)
    assert np.all(np.isnan(no_map.rel)) and not no_map.valid.any()


def test_robust_pre_filter_drops_one_sided_outliers() -> None:
    rng = np.random.default_rng(2)
    z = rng.uniform(0.8, 2.5, 200)
    rel = 2.5 / z + 0.3 + rng.normal(0.0, 0.01, 200)  # r = a/Z + b with 1 % noise
    bad = np.zeros(200, dtype=bool)
    bad[:20] = True
    rel[bad] += 0.5  # "objects": nearer than the plane
    keep = robust_plane_inliers(rel, z, 3.0)
    assert not keep[bad].any() and keep[~bad].mean() > 0.95
    assert robust_plane_inliers(rel[:2], z[:2], 3.0).all()  # too few to fit: all kept


def test_concat_observations() -> None:
    a = Observation(rel=[1.0, 2.0], depth_m=[1.0, 0.5], visible=[True, False], uv_px=[[1, 2], [3, 4]])
    b = Observation(rel=[3.0], depth_m=[0.4])
    c = concat_observations(a, b)
    np.testing.assert_array_equal(c.rel, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(c.visible, [True, False, True])
    assert np.isnan(c.uv_px[2]).all() and c.uv_px[1, 1] == 4
    with pytest.raises(ValueError):
        concat_observations()


def test_bad_arguments(panda: RobotModel) -> None:
    robot = panda
    for kw in (
        dict(region_xy_m=(0.0, 0.05, 0.0, 1.0)),
        dict(num_samples=0),
        dict(min_radius_m=0.5, max_radius_m=0.4),
        dict(reject_k=0.0),
        dict(top_z=float("nan")),
    ):
        with pytest.raises(ValueError):
            SupportPlaneSampler(robot, **kw)


def test_benchmark_plane_sources_run_and_use_the_plane() -> None:
    assert METHODS["kf_disparity_plane"].observation == "plane"
    assert METHODS["kf_disparity_kp_plane"].observation == "keypoints+plane"
    assert "plane z = top_z" in METHODS["kf_disparity_plane"].description
    names = ["kf_disparity_slow", "kf_disparity_plane", "kf_disparity_kp_plane"]
    res = run_trajectory(5, names, frames=3, width=96, height=72)
    scene = {m: t.scene_error_m for m, t in res.scores.methods.items()}
    for m in names:
        assert np.all(np.isfinite(scene[m]))
    # the plane presets see different observations than the keypoint-only filter
    assert not np.allclose(scene["kf_disparity_plane"], scene["kf_disparity_slow"])
