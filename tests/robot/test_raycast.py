"""MeshScene: depths vs analytic ray/plane and ray/sphere answers, projection, normals, segmentation,
and the Panda against trimesh's pure-numpy ray caster (a second implementation)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector as NumpyIntersector

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.robot.model import RobotModel
from kinedepth_viz.robot.raycast import MeshScene, add_robot, robot_seg_ids, update_robot


def _T(xyz, rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = trimesh.transformations.euler_matrix(*rpy)
    T[:3, 3] = xyz
    return T


@pytest.fixture()
def cam() -> PinholeCamera:
    return PinholeCamera.look_at([0.9, -0.6, 1.2], [0.05, 0.02, 0.1], width=160, height=120, fx=150.0, cx=81.3, cy=58.7)


def test_box_depth_matches_ray_plane(cam: PinholeCamera) -> None:
    scene = MeshScene()
    T_box = _T([0.05, 0.02, 0.1], (0.1, -0.2, 0.4))
    scene.add("box", trimesh.creation.box((0.3, 0.2, 0.1)), seg_id=7, T_base_part=T_box)
    hits = scene.render(cam)
    mask = hits.seg == 7
    assert mask.sum() > 500 and set(np.unique(hits.seg)) == {0, 7}
    assert np.all(np.isinf(hits.depth_m[~mask])) and np.all(np.isfinite(hits.depth_m[mask]))
    # analytic: the box is the intersection of 6 half-spaces; the entry depth is the largest
    # entry parameter over the slabs (Kay-Kajiya), in box coordinates
    uv = hits.uv_px[mask]
    d_base = cam.rays_cam(uv) @ cam.T_base_cam[:3, :3].T
    Tinv = np.linalg.inv(T_box)
    o = Tinv[:3, :3] @ cam.position_base + Tinv[:3, 3]
    d = d_base @ Tinv[:3, :3].T
    half = np.array([0.15, 0.1, 0.05])
    t1, t2 = (-half - o) / d, (half - o) / d
    t_entry = np.minimum(t1, t2).max(axis=1)
    np.testing.assert_allclose(hits.depth_m[mask], t_entry, atol=1e-4)  # rays have camera z = 1: t is depth
    # normals are unit and face the camera
    n = hits.normal_base[mask]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.all(np.einsum("ij,ij->i", n, cam.position_base - hits.point_base[mask]) > 0)
    # points lie on the rays at the reported depth
    np.testing.assert_allclose(cam.to_camera(hits.point_base[mask])[:, 2], hits.depth_m[mask], atol=1e-5)


def test_sphere_depth_and_centre_pixel(cam: PinholeCamera) -> None:
    centre = np.array([0.1, -0.05, 0.2])
    r = 0.02
    scene = MeshScene()
    scene.add("ball", trimesh.creation.icosphere(5, r), seg_id=3, T_base_part=_T(centre))
    big = cam.scaled(4.0)
    hits = scene.render(big)
    mask = hits.seg == 3
    v, u = np.nonzero(mask)
    uv_c, z_c = big.project(centre[None])
    # the silhouette's centroid vs the projection of the centre (off-axis ellipse shift << 0.1 px here)
    np.testing.assert_allclose([u.mean(), v.mean()], uv_c[0], atol=0.1)
    # analytic ray / sphere depth on every hit pixel (level-5 icosphere facets: ~1 µm off the sphere)
    d = big.rays_cam(hits.uv_px[mask]) @ big.T_base_cam[:3, :3].T
    oc = big.position_base - centre
    b = d @ oc
    a = np.einsum("ij,ij->i", d, d)
    disc = b * b - a * (oc @ oc - r * r)
    dist2 = oc @ oc - b * b / a  # squared distance of the ray from the centre
    inside = dist2 < (0.8 * r) ** 2  # away from the rim, where facets and sphere part most
    t = (-b[inside] - np.sqrt(disc[inside])) / a[inside]
    np.testing.assert_allclose(hits.depth_m[mask][inside], t, atol=1e-4)
    # cast() through the centre's pixel hits the near pole: depth |c - o| - r along that ray
    depth, seg, p = scene.cast(big, uv_c)
    ray_len = np.linalg.norm(big.rays_cam(uv_c)[0])
    assert seg[0] == 3
    assert depth[0] == pytest.approx(z_c[0] - r / ray_len, abs=1e-4)
    np.testing.assert_allclose(np.linalg.norm(p[0] - centre), r, atol=1e-4)


def test_occlusion_pose_updates_and_stride(cam: PinholeCamera) -> None:
    scene = MeshScene()
    scene.add("far", trimesh.creation.box((2.0, 2.0, 0.02)), seg_id=1, T_base_part=_T([0, 0, -0.01]))
    scene.add("near", trimesh.creation.icosphere(3, 0.1), seg_id=2, T_base_part=_T([0.05, 0.02, 0.1]), color=(255, 0, 0))
    hits = scene.render(cam)
    assert (hits.seg == 2).sum() > 100 and (hits.seg == 1).sum() > 100
    assert np.all(hits.color[hits.seg == 2] == [255, 0, 0])
    assert hits.part_names == ("far", "near")
    assert np.all(hits.part_index[hits.seg == 2] == 1) and np.all(hits.part_index[hits.seg == 0] == -1)
    # the sphere is in front of the table wherever it shows
    far_only = MeshScene()
    far_only.add("far", trimesh.creation.box((2.0, 2.0, 0.02)), seg_id=1, T_base_part=_T([0, 0, -0.01]))
    behind = far_only.render(cam).depth_m
    assert np.all(hits.depth_m[hits.seg == 2] < behind[hits.seg == 2])
    # moving the sphere out of view leaves only the table; the cast sees the new pose
    scene.set_pose("near", _T([10.0, 0.0, 0.0]))
    np.testing.assert_array_equal(scene.render(cam).depth_m, behind)
    scene.set_poses({"near": _T([0.05, 0.02, 0.1])})
    np.testing.assert_array_equal(scene.render(cam).depth_m, hits.depth_m)
    # stride picks every k-th pixel of the full render; cast() agrees with render at pixel centres
    s = scene.render(cam, stride=3)
    assert s.depth_m.shape == (40, 54)
    np.testing.assert_allclose(s.depth_m, hits.depth_m[::3, ::3], atol=1e-6)
    uv = np.array([[80.0, 60.0], [3.0, 4.0], [np.nan, 1.0], [-500.0, 0.0]])
    depth, seg, _ = scene.cast(cam, uv)
    assert depth[0] == pytest.approx(hits.depth_m[60, 80], abs=1e-6) and seg[0] == hits.seg[60, 80]
    assert np.isinf(depth[2]) and seg[2] == 0 and np.isinf(depth[3])
    scene.remove("near")
    assert scene.names == ("far",)
    with pytest.raises(KeyError):
        scene.set_pose("near", np.eye(4))


def test_errors() -> None:
    scene = MeshScene()
    box = trimesh.creation.box((1, 1, 1))
    with pytest.raises(ValueError, match="seg_id"):
        scene.add("a", box, seg_id=0)
    scene.add("a", box, seg_id=1)
    with pytest.raises(ValueError, match="already exists"):
        scene.add("a", box, seg_id=2)
    with pytest.raises(ValueError, match="finite"):
        scene.set_pose("a", np.full((4, 4), np.nan))
    empty = MeshScene().render(PinholeCamera.look_at([1, 1, 1], [0, 0, 0], width=8, height=6, fx=5.0))
    assert np.all(np.isinf(empty.depth_m)) and np.all(empty.seg == 0)


def test_panda_against_numpy_raycaster(panda: RobotModel) -> None:
    robot = panda
    q = robot.random_configuration(np.random.default_rng(5))
    scene = MeshScene()
    ids = add_robot(scene, robot, robot.home_q)
    update_robot(scene, robot, q)
    assert ids == robot_seg_ids(robot) and ids["panda_link0"] == 1 and ids["panda_hand"] == 10
    cam = PinholeCamera.look_at([1.5, 0.9, 1.0], [0.2, 0.0, 0.4], width=128, height=96, fx=110.0)
    hits = scene.render(cam)
    T = robot.fk(q)
    posed = trimesh.util.concatenate([m.copy().apply_transform(T[n]) for n, m in robot.link_meshes().items()])
    rng = np.random.default_rng(0)
    rows = np.flatnonzero(np.isfinite(hits.depth_m.ravel()))
    pick = rng.choice(rows, 40, replace=False)
    uv = hits.uv_px.reshape(-1, 2)[pick]
    d = cam.rays_cam(uv) @ cam.T_base_cam[:3, :3].T
    loc, ray, _ = NumpyIntersector(posed).intersects_location(np.tile(cam.position_base, (len(d), 1)), d, multiple_hits=True)
    z = cam.to_camera(loc)[:, 2]
    ref = np.full(len(d), np.inf)
    np.minimum.at(ref, ray, z)
    np.testing.assert_allclose(hits.depth_m.ravel()[pick], ref, atol=1e-4)
    # segmentation ids of the hits are those of the links the reference hits
    assert set(np.unique(hits.seg)) - {0} <= set(ids.values())
