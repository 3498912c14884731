"""MeshScene: depths vs analytic ray/plane and ray/sphere answers, projection, normals, segmentation,
the Panda against trimesh's pure-numpy ray caster (a second implementation), and the per-part BVHs
(rays carried into each link's frame) against one cast on all triangles posed in the base frame."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector as EmbreeIntersector
from trimesh.ray.ray_triangle import RayMeshIntersector as NumpyIntersector

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.robot import bvh as bvh_module
from kinedepth_viz.robot import raycast as raycast_module
from kinedepth_viz.robot.bvh import TriangleBvh
from kinedepth_viz.robot.model import RobotModel
from kinedepth_viz.robot.nearest import image_rect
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
    scene.add(
        "near", trimesh.creation.icosphere(3, 0.1), seg_id=2, T_base_part=_T([0.05, 0.02, 0.1]), color=(255, 0, 0)
    )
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
    loc, ray, _ = NumpyIntersector(posed).intersects_location(
        np.tile(cam.position_base, (len(d), 1)), d, multiple_hits=True
    )
    z = cam.to_camera(loc)[:, 2]
    ref = np.full(len(d), np.inf)
    np.minimum.at(ref, ray, z)
    np.testing.assert_allclose(hits.depth_m.ravel()[pick], ref, atol=1e-4)
    # segmentation ids of the hits are those of the links the reference hits
    assert set(np.unique(hits.seg)) - {0} <= set(ids.values())


# ----------------------------------------------------------------- per-part BVHs vs posed triangles
def _workspace(robot: RobotModel, q: np.ndarray, **kw) -> MeshScene:
    """The Panda at q on a table, with a cup-sized cylinder and a ball resting on it."""
    scene = MeshScene(**kw)
    add_robot(scene, robot, robot.home_q)
    update_robot(scene, robot, q)
    scene.add("table", trimesh.creation.box((1.3, 1.2, 0.05)), seg_id=50, T_base_part=_T([0.35, 0.0, -0.025]))
    scene.add("cup", trimesh.creation.cylinder(0.045, 0.1, sections=32), seg_id=51, T_base_part=_T([0.45, -0.28, 0.05]))
    scene.add("ball", trimesh.creation.icosphere(3, 0.04), seg_id=52, T_base_part=_T([0.5, 0.25, 0.04]))
    return scene


def _posed_reference(scene: MeshScene, meshes: dict[str, trimesh.Trimesh], cam: PinholeCamera, uv: np.ndarray):
    """Depth, seg id and camera-facing normal of the first hit through ``uv`` on one mesh of every
    part posed in the base frame, cast by trimesh (embree first triangle, float64 plane hit)."""
    tris, seg = [], []
    for name in scene.names:
        m = meshes[name]
        T = scene.pose(name)
        tris.append(np.asarray(m.vertices)[np.asarray(m.faces)] @ T[:3, :3].T + T[:3, 3])
        seg.append(np.full(len(m.faces), scene.seg_id(name)))
    tri = np.concatenate(tris)
    posed = trimesh.Trimesh(vertices=tri.reshape(-1, 3), faces=np.arange(3 * len(tri)).reshape(-1, 3), process=False)
    d = cam.rays_cam(uv) @ cam.T_base_cam[:3, :3].T
    face, ray, loc = EmbreeIntersector(posed).intersects_id(
        np.tile(cam.position_base, (len(d), 1)), d, multiple_hits=False, return_locations=True
    )
    depth = np.full(len(d), np.inf)
    ids = np.zeros(len(d), dtype=np.int64)
    normal = np.zeros((len(d), 3))
    depth[ray] = cam.to_camera(loc)[:, 2]
    ids[ray] = np.concatenate(seg)[face]
    n = posed.face_normals[face]
    normal[ray] = np.where((np.einsum("ij,ij->i", n, d[ray]) > 0)[:, None], -n, n)
    return depth, ids, normal, tri


def _normal_is_of_a_face_at(n: np.ndarray, p: np.ndarray, tri: np.ndarray, tol: float = 1e-6) -> bool:
    """Whether ``n`` is (up to sign) the normal of a triangle that contains the point ``p``."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    nrm = np.cross(e1, e2)
    area2 = np.linalg.norm(nrm, axis=1)
    ok = area2 > 0
    nrm, e1, e2, v0, area2 = nrm[ok] / area2[ok, None], e1[ok], e2[ok], tri[ok, 0], area2[ok]
    w = p - v0
    on_plane = np.abs(np.einsum("ij,ij->i", w, nrm)) < tol
    # barycentric coordinates of p's projection onto each plane
    b1 = np.einsum("ij,ij->i", np.cross(w, e2), nrm) / area2
    b2 = np.einsum("ij,ij->i", np.cross(e1, w), nrm) / area2
    slack = tol / np.sqrt(area2)
    inside = on_plane & (b1 >= -slack) & (b2 >= -slack) & (b1 + b2 <= 1 + slack)
    return bool(np.any(np.abs(nrm[inside] @ n) > 1 - 1e-6))


@pytest.mark.parametrize("mesh_kind", ["visual", "collision"])
def test_per_part_bvhs_match_posed_triangles(mesh_kind: str) -> None:
    """Random poses, every pixel (silhouette edges included), from afar and from inside the
    workspace (where part boxes straddle the camera plane and are not culled)."""
    robot = RobotModel.load(mesh_kind=mesh_kind)
    meshes = dict(robot.link_meshes())
    meshes.update(
        table=trimesh.creation.box((1.3, 1.2, 0.05)),
        cup=trimesh.creation.cylinder(0.045, 0.1, sections=32),
        ball=trimesh.creation.icosphere(3, 0.04),
    )
    far = PinholeCamera.look_at([1.5, 0.6, 1.0], [0.35, 0.0, 0.3], width=160, height=120, fx=130.0)
    near = PinholeCamera.look_at([0.35, 0.3, 0.45], [0.3, -0.2, 0.25], width=120, height=90, fx=70.0)
    rng = np.random.default_rng(11)
    scene = None
    for q in robot.random_configuration(rng, 3):
        if scene is None:
            scene = _workspace(robot, q)
        update_robot(scene, robot, q)
        for cam in (far, near):
            hits = scene.render(cam)
            uv = hits.uv_px.reshape(-1, 2)
            depth, seg, normal, tri = _posed_reference(scene, meshes, cam, uv)
            np.testing.assert_array_equal(hits.seg.ravel(), seg)
            hit = np.isfinite(depth)
            np.testing.assert_array_equal(np.isfinite(hits.depth_m.ravel()), hit)
            # float64 depths through cast(): equal up to embree picking another triangle within float32
            d64, s64, _ = scene.cast(cam, uv[hit])
            np.testing.assert_allclose(d64, depth[hit], rtol=0, atol=1e-6)
            np.testing.assert_array_equal(s64, seg[hit])
            # normals: equal, except where the ray meets two faces at once (a shared edge); there
            # the normal given must be the normal of a face through the hit point
            n = hits.normal_base.reshape(-1, 3)
            differ = np.flatnonzero(np.abs(n - normal).max(axis=1) > 1e-5)
            assert len(differ) <= 1e-3 * hit.sum()
            p = hits.point_base.reshape(-1, 3).astype(np.float64)
            for i in differ:
                assert _normal_is_of_a_face_at(n[i].astype(np.float64), p[i], tri, tol=1e-5)
            # the comparison covered silhouette pixels: robot next to non-robot
            robot_px = (hits.seg > 0) & (hits.seg < 50)
            edge = robot_px[:, 1:] != robot_px[:, :-1]
            assert edge.sum() > 50
    # the near camera sees parts whose box straddles its plane (the uncullable case)
    assert any(image_rect(near, m.bounds[0], m.bounds[1], scene.pose(name)) is None for name, m in meshes.items())


def test_merged_bvh_is_the_same_scene() -> None:
    """bvh="merged" (one base-frame BVH rebuilt at every pose) and copy() give the same answers."""
    robot = RobotModel.load()
    rng = np.random.default_rng(2)
    q0, q1 = robot.random_configuration(rng, 2)
    scene = _workspace(robot, q0)
    merged = scene.copy(bvh="merged")
    assert merged.names == scene.names
    cam = PinholeCamera.look_at([1.5, 0.6, 1.0], [0.35, 0.0, 0.3], width=96, height=72, fx=80.0)
    for q in (q0, q1):
        update_robot(scene, robot, q)
        update_robot(merged, robot, q)
        a, b = scene.render(cam, stride=2), merged.render(cam, stride=2)
        np.testing.assert_array_equal(a.seg, b.seg)
        np.testing.assert_array_equal(a.part_index, b.part_index)
        np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-6)
    uv = np.array([[48.0, 30.0], [np.nan, 3.0], [-40.0, 20.0], [95.5, 71.5], [20.25, 60.75]])
    for x, y in zip(scene.cast(cam, uv), merged.cast(cam, uv)):
        np.testing.assert_allclose(x, y, atol=1e-6)
    np.testing.assert_array_equal(scene.cast_parts(cam, uv)[1], merged.cast_parts(cam, uv)[1])
    with pytest.raises(ValueError, match="bvh"):
        MeshScene(bvh="octree")


def test_moved_object_leaves_the_shared_bvh() -> None:
    """An object at rest that is moved (carried by the gripper) shows at its new pose, the one it
    left shows what is behind it, and removing it or the robot leaves the rest intact."""
    robot = RobotModel.load()
    q = robot.random_configuration(np.random.default_rng(4))
    scene = _workspace(robot, q)
    cam = PinholeCamera.look_at([1.5, 0.6, 1.0], [0.35, 0.0, 0.3], width=128, height=96, fx=105.0)
    before = scene.render(cam)
    cup_px = before.seg == 51
    assert cup_px.sum() > 20
    T_new = _T([0.3, 0.0, 0.3], (0.4, 0.1, 0.0))  # lifted into the air and tilted
    scene.set_pose("cup", T_new)
    after = scene.render(cam)
    fresh = _workspace(robot, q)
    fresh.set_pose("cup", T_new)
    fresh = fresh.copy(bvh="merged")
    ref = fresh.render(cam)
    np.testing.assert_array_equal(after.seg, ref.seg)
    np.testing.assert_allclose(after.depth_m, ref.depth_m, atol=1e-6)
    assert not np.array_equal(after.seg == 51, cup_px)
    assert np.all(np.isin(after.seg[cup_px & (after.seg != 51)], [50, *range(1, 12)]))  # table or robot behind
    # moving it again needs no rebuild of the shared BVH and stays exact
    T_again = _T([0.32, 0.05, 0.28])
    scene.set_pose("cup", T_again)
    fresh.set_pose("cup", T_again)
    np.testing.assert_allclose(scene.render(cam).depth_m, fresh.render(cam).depth_m, atol=1e-6)
    scene.remove("cup")
    fresh.remove("cup")
    for name in robot_seg_ids(robot):
        scene.remove(name)
        fresh.remove(name)
    a, b = scene.render(cam), fresh.render(cam)
    np.testing.assert_array_equal(a.seg, b.seg)
    assert set(np.unique(a.seg)) == {0, 50, 52} and a.part_names == ("table", "ball")


def test_image_rect_holds_every_projected_vertex() -> None:
    robot = RobotModel.load()
    cam = PinholeCamera.look_at([1.5, 0.6, 1.0], [0.35, 0.0, 0.3], width=320, height=240, fx=260.0)
    q = robot.random_configuration(np.random.default_rng(8))
    T = robot.fk(q)
    for name, m in robot.link_meshes().items():
        rect = image_rect(cam, m.bounds[0], m.bounds[1], T[name])
        assert rect is not None
        uv, z = cam.project(np.asarray(m.vertices) @ T[name][:3, :3].T + T[name][:3, 3])
        assert np.all(z > 0)
        assert np.all((uv[:, 0] >= rect[0]) & (uv[:, 0] <= rect[1]) & (uv[:, 1] >= rect[2]) & (uv[:, 1] <= rect[3]))
    # a box wholly behind the camera has an empty rectangle and is never hit
    behind = _T(cam.position_base - 0.5 * cam.T_base_cam[:3, 2])
    rect = image_rect(cam, np.full(3, -0.1), np.full(3, 0.1), behind)
    assert rect[0] > rect[1]
    scene = MeshScene()
    scene.add("behind", trimesh.creation.box((0.2, 0.2, 0.2)), seg_id=1, T_base_part=behind, moving=True)
    assert not scene.render(cam, stride=8).seg.any()
    assert scene.cast(cam, np.array([[160.0, 120.0]]))[1][0] == 0


def test_scaled_and_flattened_poses_are_exact(cam: PinholeCamera) -> None:
    """A scaled pose carries the rays into the part frame like a rigid one (an affine map keeps
    the ray parameter; normals map by the inverse transpose); a flattening one cannot, and the
    part is cast in the base frame instead."""
    for scale in ([2.0, 1.0, 0.5], [1.5, 1.5, 0.0]):
        S = _T([0.05, 0.02, 0.1], (0.3, 0.2, 0.1)) @ np.diag([*scale, 1.0])
        scene = MeshScene()
        scene.add("ball", trimesh.creation.icosphere(3, 0.05), seg_id=1, T_base_part=_T([0.3, 0.3, 0.0]), moving=True)
        scene.render(cam)
        scene.set_pose("ball", S)
        ref = MeshScene()
        ref.add("ball", trimesh.creation.icosphere(3, 0.05).apply_transform(S), seg_id=1)
        a, b = scene.render(cam), ref.render(cam)
        assert (b.seg == 1).sum() > 100
        np.testing.assert_array_equal(a.seg, b.seg)
        np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-6)
        hit = b.seg == 1
        if scale[2] > 0:
            np.testing.assert_allclose(a.normal_base[hit], b.normal_base[hit], atol=1e-5)


def test_new_poses_build_no_bvh(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each link's BVH is built once: a new robot pose (or a resting object put back where it
    was) builds none, which is what makes the visual meshes cheap to re-pose."""
    built = []

    class CountingBvh(TriangleBvh):
        def __init__(self, vertices, faces):
            built.append(len(faces))
            super().__init__(vertices, faces)

    monkeypatch.setattr(raycast_module, "TriangleBvh", CountingBvh)
    monkeypatch.setattr(bvh_module, "_SHARED", {})  # none shared from earlier tests (TriangleBvh.shared)
    robot = RobotModel.load()
    qs = robot.random_configuration(np.random.default_rng(6), 4)
    scene = _workspace(robot, qs[0])
    cam = PinholeCamera.look_at([1.5, 0.6, 1.0], [0.35, 0.0, 0.3], width=64, height=48, fx=52.0)
    scene.render(cam)
    assert len(built) == len(robot_seg_ids(robot)) + 1  # one per link, one for table + objects
    built.clear()
    for q in qs[1:]:
        update_robot(scene, robot, q)
        scene.set_pose("ball", scene.pose("ball"))
        scene.render(cam)
    assert built == []
