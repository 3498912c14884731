"""``MeshScene.render_partial``: the resting parts' hits kept between renders change no pixel; FK of one q and
link BVHs kept per process change no number.

A long-lived scene is compared, to the bit, with ``copy()`` (the same parts, nothing kept) and with one merged
BVH, along robot poses where a resting part is picked up (it leaves the shared BVH), one is removed and one added.
"""

from __future__ import annotations

import numpy as np
import trimesh

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.robot.bvh import TriangleBvh
from kinedepth_viz.robot.raycast import MeshScene, add_robot, update_robot

FIELDS = ("depth_m", "seg", "normal_base", "point_base", "part_index", "color", "uv_px")


def _poses(panda, n: int) -> np.ndarray:
    """n joint vectors from home towards a reach over the table (the arm sweeps across the image)."""
    q1 = panda.home_q.copy()
    q1[:7] += np.array([0.5, 0.35, -0.3, 0.5, 0.2, -0.3, 0.6])
    return np.linspace(panda.home_q, q1, n)


def _scene(robot, bvh: str = "per_part") -> MeshScene:
    scene = MeshScene(bvh=bvh)
    add_robot(scene, robot, robot.home_q)
    T_table = trimesh.transformations.translation_matrix([0.5, 0.0, -0.025])
    scene.add("table", trimesh.creation.box((1.6, 1.2, 0.05)), seg_id=100, T_base_part=T_table)
    for i in range(3):
        T = trimesh.transformations.translation_matrix([0.5, -0.25 + 0.25 * i, 0.04])
        scene.add(f"ball{i}", trimesh.creation.icosphere(2, 0.04), seg_id=101 + i, T_base_part=T, color=(200, 0, 0))
    return scene


def test_mesh_scene_partial_render_equals_a_fresh_cast(panda) -> None:
    """Long-lived scene vs ``copy()`` (the same parts, nothing kept) and vs one merged BVH, to the bit."""
    cam = PinholeCamera.look_at([1.6, 0.9, 0.9], [0.3, 0.0, 0.3], width=120, height=90, fx=110.0)
    scene = _scene(panda)
    qs = _poses(panda, 7)
    for i, q in enumerate(qs):
        update_robot(scene, panda, q)
        if i == 2:  # a resting ball is picked up: it leaves the shared BVH
            scene.set_pose("ball1", trimesh.transformations.translation_matrix([0.45, 0.0, 0.3]))
        if i == 4:
            scene.remove("ball2")
        if i == 5:
            scene.add(
                "box",
                trimesh.creation.box((0.1, 0.1, 0.1)),
                seg_id=120,
                T_base_part=trimesh.transformations.translation_matrix([0.55, 0.35, 0.05]),
            )
        part = scene.render_partial(cam)
        got = scene.render(cam)
        fresh = scene.copy().render(cam)
        merged = scene.copy(bvh="merged").render(cam)
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(got, f), getattr(fresh, f), err_msg=f"step {i}: {f}")
            np.testing.assert_array_equal(getattr(part.full(), f), getattr(got, f), err_msg=f"step {i}: {f}")
        np.testing.assert_array_equal(got.seg, merged.seg)
        np.testing.assert_array_equal(got.depth_m, merged.depth_m)
        assert got.part_names == fresh.part_names == scene.names
        outside = np.setdiff1d(np.arange(got.seg.size), part.pixels)
        np.testing.assert_array_equal(got.seg.ravel()[outside], part.base.seg[outside])
        assert len(part.pixels) < got.seg.size
    assert (got.seg == 120).any() and not (got.seg == 103).any()  # the added box shows, the removed ball not


def test_fk_of_one_q_is_kept_as_copies(panda) -> None:
    rng = np.random.default_rng(3)
    qs = panda.random_configuration(rng, 12)
    first = panda.fk(qs[0])
    batch = panda.fk(qs[0][None])  # the batched path is never kept
    for name, T in first.items():
        np.testing.assert_array_equal(T, batch[name][0])
    first["panda_link7"][:] = 0.0  # a caller's change reaches no later call
    again = panda.fk(qs[0])
    np.testing.assert_array_equal(again["panda_link7"], batch["panda_link7"][0])
    for q in qs[1:]:  # more than the kept configurations: the first is computed again, the same
        panda.fk(q)
    np.testing.assert_array_equal(panda.fk(qs[0])["panda_hand_tcp"], batch["panda_hand_tcp"][0])


def test_shared_bvh_is_one_per_triangle_set() -> None:
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    a = TriangleBvh.shared(box.vertices, box.faces)
    assert TriangleBvh.shared(box.vertices.copy(), box.faces.copy()) is a
    other = TriangleBvh.shared(box.vertices * 2, box.faces)
    assert other is not a
    np.testing.assert_array_equal(other.hi, 2 * a.hi)


def test_first_faces_do_not_depend_on_the_thread_split(monkeypatch) -> None:
    from kinedepth_viz.robot import bvh as bvh_module

    sphere = trimesh.creation.icosphere(3, 0.3)
    bvh = TriangleBvh(sphere.vertices, sphere.faces)
    rng = np.random.default_rng(2)
    d = rng.normal(size=(20000, 3)) + np.array([0.0, 0.0, 4.0])
    unit = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    origin = np.array([0.0, 0.0, -2.0])
    monkeypatch.setattr(bvh_module, "_WORKERS", 1)
    one = bvh.first_faces(origin, unit)
    monkeypatch.setattr(bvh_module, "_WORKERS", 3)
    three = bvh.first_faces(origin, unit)
    assert (one >= 0).sum() > 1000
    np.testing.assert_array_equal(one, three)
