"""Simulator scene, renderer and trajectories, checked against geometry computed another way."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, load_keypoint_spec
from kinedepth_viz.sim.render import Renderer
from kinedepth_viz.sim.scenario import default_scenario, with_overrides
from kinedepth_viz.sim.scenario_parse import parse_scenario
from kinedepth_viz.sim.scenario_spec import ObjectSpec
from kinedepth_viz.sim.scene import SimScene, object_mesh
from kinedepth_viz.sim.trajectories import ee_link, min_jerk, pick_place_trajectory, random_trajectory, solve_ik


@pytest.fixture(scope="module")
def scenario():
    return default_scenario()


@pytest.fixture(scope="module")
def sim(panda, scenario):
    scene = SimScene(scenario, panda)
    renderer = Renderer(scene)
    q = np.array([0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.6, 0.03])
    return scene, renderer, q, renderer.render(q)


def test_sphere_lands_on_its_projection(panda, scenario):
    """A 2 cm sphere: silhouette centroid within 0.1 px of camera.project, depth within 0.1 mm."""
    centre = np.array([0.75, 0.25, 0.15])
    ball = ObjectSpec(name="ball", kind="sphere", size=(0.02,), position=tuple(centre))
    cam_spec = dataclasses.replace(
        scenario.camera,
        width=640,
        height=480,
        fx=520.0,
        fy=520.0,
        cx=319.5,
        cy=239.5,
        eye=(1.5, 0.6, 1.0),
        target=(0.35, 0.0, 0.3),
    )  # the ball 1.4 m away, near the axis
    scene = SimScene(dataclasses.replace(scenario, objects=(ball,), camera=cam_spec), panda)
    scene.set_state(panda.home_q)
    cam = scene.camera
    hits = scene.mesh_scene.render(cam)
    sid = scene.object_seg_ids["ball"]
    mask = hits.seg == sid
    assert mask.sum() > 150
    v, u = np.nonzero(mask)
    uv_true, z_true = cam.project(centre[None])
    assert abs(u.mean() - uv_true[0, 0]) < 0.3 and abs(v.mean() - uv_true[0, 1]) < 0.3  # pixel-count centroid
    # Coverage centroid from 8x8 rays per pixel (the renderer's ray model at sub-pixel positions).
    # The image of a sphere is an ellipse whose centre is offset from the projected centre by
    # O(r^2 / z^2) * offset; at 2 cm and 1.4 m that is < 0.01 px.
    half = np.sqrt(mask.sum() / np.pi) + 3
    g = np.arange(-half, half, 1 / 8) + 1 / 16
    uu, vv = np.meshgrid(uv_true[0, 0] + g, uv_true[0, 1] + g)
    sub = np.stack([uu.ravel(), vv.ravel()], axis=1)
    _, seg, _ = scene.mesh_scene.cast(cam, sub)
    centroid = sub[seg == sid].mean(axis=0)
    assert np.all(np.abs(centroid - uv_true[0]) < 0.1), centroid - uv_true[0]
    # Depth at the pixel nearest the centre vs the analytic ray-sphere intersection.
    pu, pv = np.round(uv_true[0]).astype(int)
    ray = cam.rays_cam([[pu, pv]])[0]  # z = 1: the ray parameter is the depth
    c_cam = cam.to_camera(centre[None])[0]
    b, cc = ray @ c_cam, c_cam @ c_cam - 0.02**2
    t = (b - np.sqrt(b * b - (ray @ ray) * cc)) / (ray @ ray)
    assert abs(hits.depth_m[pv, pu] - t) < 1e-4  # icosphere facets: < 0.04 mm near the centre
    assert abs(z_true[0] - 0.02 - hits.depth_m[pv, pu]) < 2e-3


def test_table_pixels_lie_on_the_table_plane(sim, scenario):
    scene, _, _, frame = sim
    cam = scene.camera
    mask = frame.seg == scene.table_seg_id
    assert mask.mean() > 0.2
    p, _ = cam.depth_to_points(frame.depth_m, mask=mask)
    t = scenario.table
    on_top = np.abs(p[:, 2] - t.top_z) < 1e-3  # mm
    # the rest must be the box's visible side faces (its front edge is in view)
    lo = np.array([t.center_xy[0] - t.size[0] / 2, t.center_xy[1] - t.size[1] / 2, t.top_z - t.size[2]])
    hi = np.array([t.center_xy[0] + t.size[0] / 2, t.center_xy[1] + t.size[1] / 2, t.top_z])
    inside = np.all((p >= lo - 1e-3) & (p <= hi + 1e-3), axis=1)
    on_face = np.any((np.abs(p - lo) < 1e-3) | (np.abs(p - hi) < 1e-3), axis=1)
    assert np.all(inside & on_face)
    assert on_top.mean() > 0.9
    assert np.median(np.abs(p[on_top, 2] - t.top_z)) < 1e-6  # exact ray casting, float32 depth


def test_robot_pixels_lie_on_fk_posed_meshes(sim, panda):
    """Back-projected robot pixels are within 2 mm of their link's mesh posed by FK (trimesh proximity)."""
    scene, _, q, frame = sim
    cam = scene.camera
    T = panda.fk(q)
    meshes = panda.link_meshes()
    rng = np.random.default_rng(0)
    checked = 0
    for sid, link in scene.seg_labels.items():
        if link not in meshes:
            continue
        rows, cols = np.nonzero(frame.seg == sid)
        if len(rows) == 0:
            continue
        pick = rng.choice(len(rows), size=min(60, len(rows)), replace=False)
        uv = np.stack([cols[pick], rows[pick]], axis=1).astype(np.float64)
        p = cam.backproject(uv, frame.depth_m[rows[pick], cols[pick]])
        posed = meshes[link].copy()
        posed.apply_transform(T[link])
        _, dist, _ = trimesh.proximity.closest_point(posed, p)
        assert dist.max() < 2e-3, f"{link}: {dist.max() * 1e3:.2f} mm"
        checked += 1
    assert checked >= 5


def test_render_outputs_and_see_through(sim, scenario):
    scene, renderer, q, frame = sim
    h, w = scene.camera.height, scene.camera.width
    assert frame.rgb.shape == (h, w, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_m.dtype == np.float32 and frame.seg.dtype == np.int32
    assert np.all(np.isinf(frame.depth_m[frame.seg == 0])) and np.all(np.isfinite(frame.depth_m[frame.seg > 0]))
    names = {scene.seg_labels[s] for s in np.unique(frame.seg)}
    assert {"table", "panda_hand", "cup", "marker", "floor", "wall_back", "shelf"} <= names
    assert "background" not in names  # the room closes every ray
    ids = [scene.object_seg_ids[o.name] for o in scenario.objects if o.material != "diffuse"]
    np.testing.assert_array_equal(frame.see_through_mask, np.isin(frame.seg, ids))
    assert frame.see_through_mask.any()
    m = frame.see_through_mask
    # glass and can stand on the table: what is behind them is farther
    assert np.all(frame.behind_depth_m[m] > frame.depth_m[m])
    np.testing.assert_array_equal(frame.behind_depth_m[~m], frame.depth_m[~m])
    # the table texture varies (features for optical flow) and rendering is deterministic
    assert frame.rgb[frame.seg == scene.table_seg_id].mean(axis=1).std() > 8  # brightness varies
    np.testing.assert_array_equal(renderer.render(q).rgb, frame.rgb)


def test_cup_is_open(scenario):
    cup = object_mesh(scenario.object("cup"))
    radius, height, wall = scenario.object("cup").size
    ray = trimesh.ray.ray_triangle.RayMeshIntersector(cup)
    # a vertical ray down the middle hits the inside of the bottom, not a lid
    loc, _, _ = ray.intersects_location([[0, 0, 1.0]], [[0, 0, -1.0]], multiple_hits=False)
    assert np.isclose(loc[0, 2], -0.5 * height + wall, atol=1e-9)
    assert np.isclose(cup.bounds[1, 0], radius, atol=1e-3) and np.isclose(cup.bounds[1, 2], 0.5 * height)


def test_random_trajectory_within_limits_and_in_view(panda, scenario):
    cam = scenario.camera.to_camera()
    spec = scenario.trajectory
    tr = random_trajectory(panda, cam, np.random.default_rng(3), num_frames=150, fps=15.0, spec=spec)
    lim = panda.joint_limits
    assert tr.q.shape == (150, panda.num_joints)
    assert np.all(tr.q >= lim[:, 0] - 1e-12) and np.all(tr.q <= lim[:, 1] + 1e-12)
    np.testing.assert_allclose(tr.t, np.arange(150) / 15.0)
    T = panda.fk(tr.q)
    uv, z = cam.project(T[ee_link(panda)][:, :3, 3])
    assert np.all(cam.in_image(uv, spec.margin_px)) and np.all(z > 0)
    for link in panda.link_names[1:]:
        assert np.all(T[link][:, 2, 3] > scenario.table.top_z + spec.min_link_height_m)
    # not just the hand: with the default camera every keypoint's link stays in the image
    for kp in load_keypoint_spec(DEFAULT_KEYPOINT_SPEC):
        uv, z = cam.project(T[kp.link][:, :3, 3])
        assert np.all(cam.in_image(uv)) and np.all(z > 0), kp.link
    # smooth: joint speeds bounded by the min-jerk peak speed, and it actually moves
    speed = np.abs(np.diff(tr.q[:, :7], axis=0)) * 15.0
    assert speed.max() <= spec.max_joint_speed * 1.01 and speed.max() > 0.1
    assert len(tr.waypoints) >= 3
    # same seed, same trajectory
    tr2 = random_trajectory(panda, cam, np.random.default_rng(3), num_frames=150, fps=15.0, spec=spec)
    np.testing.assert_array_equal(tr.q, tr2.q)


def test_min_jerk_end_points_and_zero_end_velocity():
    q0, q1 = np.array([0.0, 1.0]), np.array([2.0, -1.0])
    tau = np.array([0.0, 1e-4, 0.5, 1 - 1e-4, 1.0])
    q = min_jerk(q0, q1, tau)
    np.testing.assert_allclose(q[0], q0)
    np.testing.assert_allclose(q[-1], q1)
    np.testing.assert_allclose(q[2], 0.5 * (q0 + q1))
    assert np.all(np.abs(q[1] - q0) < 1e-9) and np.all(np.abs(q[3] - q1) < 1e-9)  # s'(0) = s'(1) = 0


def test_ik_and_pick_place_reach_above_the_marker(panda, scenario):
    target = np.eye(4)
    target[:3, :3] = np.diag([1.0, -1.0, -1.0])  # pointing down
    target[:3, 3] = [0.5, 0.1, 0.2]
    q, err = solve_ik(panda, target, panda.home_q)
    assert err < 1e-3
    T = panda.fk(q)["panda_hand_tcp"]
    assert np.allclose(T[:3, 2], [0, 0, -1], atol=1e-2)

    tr = pick_place_trajectory(panda, scenario, np.random.default_rng(0), num_frames=200, fps=15.0)
    lim = panda.joint_limits
    assert np.all(tr.q >= lim[:, 0] - 1e-12) and np.all(tr.q <= lim[:, 1] + 1e-12)
    np.testing.assert_allclose(tr.q[0], panda.home_q)
    marker = scenario.object("marker")
    tcp = panda.fk(tr.waypoints[2])["panda_hand_tcp"][:3, 3]  # pre-grasp
    np.testing.assert_allclose(tcp[:2], marker.position[:2], atol=3e-3)
    assert tcp[2] > marker.position[2] + 0.5 * scenario.trajectory.approach_height_m
    # the marker is carried: it ends over the cup
    end = tr.object_poses["marker"][-1][:3, 3]
    cup = scenario.object("cup").position
    assert np.linalg.norm(end[:2] - np.asarray(cup[:2])) < 0.01
    np.testing.assert_allclose(tr.object_poses["marker"][0], marker.T_base_object())


def test_infeasible_camera_gives_clear_error(panda, scenario):
    away = parse_scenario("[camera]\neye = [1.5, 0.6, 1.0]\ntarget = [5.0, 5.0, 1.0]\n").camera.to_camera()
    with pytest.raises(ValueError, match="in view"):
        random_trajectory(
            panda, away, np.random.default_rng(0), num_frames=10, fps=15.0, spec=scenario.trajectory, max_tries=3
        )


# --------------------------------------------------------------------------- the room
@pytest.fixture(scope="module")
def small_room_frames(panda, scenario):
    """Frames 0, 10, 20 of the default recording at 80x60 (same lens, a quarter of the size)."""
    from kinedepth_viz.sim.generate import Simulation

    sim = Simulation(with_overrides(scenario, frames=21, width=80, height=60), robot=panda)
    return sim, [sim.frame(i) for i in range(21)][::10]


def test_default_camera_sees_a_surface_at_almost_every_pixel(small_room_frames, panda, scenario):
    sim, frames = small_room_frames
    for f in frames:
        assert np.mean(~np.isfinite(f.depth_gt_m)) < 0.05
        assert np.mean(f.seg == 0) < 0.05
    # without the room the same camera sees mostly void: the room is what fills it
    bare = dataclasses.replace(sim.scenario, room=dataclasses.replace(scenario.room, enabled=False))
    frame = Renderer(SimScene(bare, panda)).render(sim.trajectory.q[0])
    assert np.mean(~np.isfinite(frame.depth_m)) > 0.3


def _plane_depth(cam, uv: np.ndarray, normal, offset: float) -> np.ndarray:
    """Camera-z depth where the rays through pixels uv (N, 2) meet the plane normal . p = offset."""
    d_cam = np.c_[(uv - cam.K[:2, 2]) / np.diag(cam.K)[:2], np.ones(len(uv))]  # z = 1
    d_base = d_cam @ cam.T_base_cam[:3, :3].T
    o = cam.T_base_cam[:3, 3]
    return (offset - np.asarray(normal) @ o) / (d_base @ np.asarray(normal))


def test_room_depth_is_the_ray_plane_intersection(small_room_frames, scenario):
    """Floor and wall pixels: rendered depth = analytic ray/plane intersection (float32 rounding)."""
    sim, frames = small_room_frames
    cam, room, labels = sim.camera, scenario.room, sim.scene.seg_labels
    planes = {
        "floor": ((0, 0, 1), room.floor_z),
        "wall_back": ((1, 0, 0), room.back_wall_x),
        "wall_right": ((0, 1, 0), room.side_walls_y[0]),
        "wall_left": ((0, 1, 0), room.side_walls_y[1]),
        "ceiling": ((0, 0, 1), room.ceiling_z),
        "wall_front": ((1, 0, 0), room.front_wall_x),
    }
    seen = set()
    for f in frames:
        for sid, name in labels.items():
            if name not in planes:
                continue
            rows, cols = np.nonzero(f.seg == sid)
            if len(rows) == 0:
                continue
            seen.add(name)
            uv = np.stack([cols, rows], axis=1).astype(np.float64)
            expected = _plane_depth(cam, uv, *planes[name])
            got = f.depth_gt_m[rows, cols].astype(np.float64)
            np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6, err_msg=name)
    assert {"floor", "wall_back"} <= seen


def test_textures_vary_and_room_parts_are_lit(small_room_frames):
    sim, frames = small_room_frames
    f, labels = frames[0], sim.scene.seg_labels
    by_name = {name: f.rgb[f.seg == sid] for sid, name in labels.items() if (f.seg == sid).sum() > 30}
    assert by_name["table"].mean(axis=1).std() > 8  # wood grain: brightness varies, not a flat colour
    assert 0 < by_name["wall_back"].std(axis=0).max() < 20  # painted wall: low contrast, not flat
    for name in ("floor", "wall_back", "table"):
        assert 40 < by_name[name].mean() < 250, name  # neither black nor blown out


def test_camera_that_sees_no_robot_is_refused_before_rendering(panda):
    from kinedepth_viz.sim.scenario_spec import ScenarioError

    away = parse_scenario("[camera]\neye = [1.4, 0.2, 0.5]\ntarget = [3.0, 1.0, 0.5]\n")
    with pytest.raises(ScenarioError, match=r"camera\.target: the camera sees no robot"):
        SimScene(away, panda)


def test_room_merged_by_depth_equals_one_scene_with_everything(small_room_frames, panda):
    """The static room is cast once and merged per pixel; casting one scene that holds it all agrees."""
    from kinedepth_viz.robot.raycast import MeshScene, add_robot
    from kinedepth_viz.sim.room import room_parts
    from kinedepth_viz.sim.scene import table_mesh

    sim, _ = small_room_frames
    scene = sim.scene
    q = sim.trajectory.q[5]
    scene.set_state(q)
    merged = scene.render_hits()
    one = MeshScene()
    add_robot(one, panda, q)
    table, T_table = table_mesh(sim.scenario)
    one.add("table", table, seg_id=scene.table_seg_id, T_base_part=T_table)
    for part in room_parts(sim.scenario):
        one.add(part.name, part.mesh, seg_id=scene.room_seg_ids[part.name])
    for obj in sim.scenario.objects:
        one.add(obj.name, object_mesh(obj), seg_id=scene.object_seg_ids[obj.name], T_base_part=obj.T_base_object())
    full = one.render(sim.camera)
    np.testing.assert_array_equal(merged.seg, full.seg)
    np.testing.assert_array_equal(merged.depth_m, full.depth_m)
    np.testing.assert_array_equal(merged.normal_base, full.normal_base)
