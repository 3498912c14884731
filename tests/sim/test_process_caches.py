"""What one process keeps across trials changes no pixel and no number (docs/pickplace.md, "Time").

A pick-place worker runs many trials; each builds a new ``SimScene`` and ``Renderer`` of the same table and
room seen by the same camera, so their static hits (``sim.scene._STATIC_HITS``), the static image's shading
(``sim.render._STATIC_IMAGES``) and the grid rays (``robot.raycast._GRID_RAYS``) are made once per process,
and the see-through scene's coarse Panda is the process's ``default_robot("collision")``, posed by the rendered
model's FK. Each is compared, to the bit, with the same thing made with every process cache emptied first.
The MDE's in-place factors and the bounding-box corners are checked against the expressions they replace.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from kinedepth_viz.robot import nearest, raycast
from kinedepth_viz.robot.model import default_robot
from kinedepth_viz.sim import mde_effects
from kinedepth_viz.sim.render import Renderer
from kinedepth_viz.sim.scene import SimScene

_FIELDS = ("rgb", "depth_m", "seg", "see_through_mask", "behind_depth_m")


def _qs(panda) -> list[np.ndarray]:
    q1 = panda.home_q.copy()
    q1[:7] += np.array([0.4, 0.3, -0.2, 0.4, 0.2, -0.2, 0.5])
    return list(np.linspace(panda.home_q, q1, 3))


def test_second_trial_renders_as_from_scratch(small, scratch) -> None:
    visual = default_robot("visual")  # as in pick-place: the see-through scene takes the coarse Panda
    first = scratch(small, visual)
    for q in _qs(visual):
        first.render(q)
    # the next trial's scene: the same table, room and camera; its marker moved this time
    T = small.object("marker").T_base_object()
    T[:2, 3] += [0.05, -0.03]
    kept = Renderer(SimScene(small, visual))
    assert kept.scene.static_hits() is first.scene.static_hits()  # served from the process cache
    assert not kept.scene.static_hits().depth_m.flags.writeable
    assert kept.scene._behind_robot is default_robot("collision")
    frames = [kept.render(q, {"marker": T}) for q in _qs(visual)]
    fresh = scratch(small, visual)
    assert fresh.scene.static_hits() is not first.scene.static_hits()
    for i, q in enumerate(_qs(visual)):
        b = fresh.render(q, {"marker": T})
        assert b.see_through_mask.any()
        for f in _FIELDS:
            np.testing.assert_array_equal(getattr(frames[i], f), getattr(b, f), err_msg=f"frame {i}: {f}")


def test_other_table_or_lamp_is_not_served_from_the_cache(panda, small, scratch) -> None:
    q = _qs(panda)[1]
    scratch(small, panda).render(q)  # fills the caches for `small`
    table = dataclasses.replace(small.table, color=(0.3, 0.5, 0.2))
    other = dataclasses.replace(small, table=table)
    a = Renderer(SimScene(other, panda)).render(q)
    b = scratch(other, panda).render(q)
    for f in _FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    scratch(small, panda).render(q)
    lamp = Renderer(SimScene(small, panda), light_position_base=(0.2, 0.9, 2.0)).render(q)
    lamp_fresh = scratch(small, panda)
    lamp_fresh = Renderer(lamp_fresh.scene, light_position_base=(0.2, 0.9, 2.0)).render(q)
    np.testing.assert_array_equal(lamp.rgb, lamp_fresh.rgb)
    assert not np.array_equal(lamp.rgb, scratch(small, panda).render(q).rgb)


def test_content_key_follows_every_part() -> None:
    import trimesh

    def build(shift: float, seg: int = 2) -> raycast.MeshScene:
        s = raycast.MeshScene()
        s.add("a", trimesh.creation.box((1, 1, 1)), seg_id=1)
        T = np.eye(4)
        T[0, 3] = shift
        s.add("b", trimesh.creation.box((1, 1, 1)), seg_id=seg, T_base_part=T)
        return s

    assert build(0.5).content_key() == build(0.5).content_key()
    assert build(0.5).content_key() != build(0.5 + 1e-12).content_key()
    assert build(0.5).content_key() != build(0.5, seg=3).content_key()


def test_the_coarse_panda_shares_the_rendered_models_fk() -> None:
    visual, coarse = default_robot("visual"), default_robot("collision")
    assert visual.urdf_path == coarse.urdf_path
    rng = np.random.default_rng(0)
    for q in visual.random_configuration(rng, 5):
        Tv, Tc = visual.fk(q), coarse.fk(q)
        for link in coarse.link_meshes():
            np.testing.assert_array_equal(Tv[link], Tc[link], err_msg=link)


def test_gain_factor_and_kept_detail_gain_equal_the_plain_expression() -> None:
    rng = np.random.default_rng(1)
    x = (rng.standard_normal((50, 60)) * 0.6).astype(np.float32)
    x[0, :5] = [-0.8, -0.80000001, -1.5, 0.0, np.float32(-0.8) + np.float32(1e-7)]
    truth = np.maximum(1.0 + x, 0.2)
    got = mde_effects.gain_factor(x.copy())
    assert got.dtype == truth.dtype == np.float32
    np.testing.assert_array_equal(got, truth)
    frozen = mde_effects.FrozenErrors(40, 50, seed=3, bias_px=8.0, rho=1.0, detail_px=2.0, rng=np.random.default_rng(0))
    a = frozen.detail_gain(0.035)
    assert frozen.detail_gain(0.035) is a and not a.flags.writeable
    np.testing.assert_array_equal(a, np.maximum(1.0 + 0.035 * frozen.detail, 0.2))
    np.testing.assert_array_equal(frozen.detail_gain(0.01), np.maximum(1.0 + 0.01 * frozen.detail, 0.2))
    frozen.redraw()
    np.testing.assert_array_equal(frozen.detail_gain(0.01), np.maximum(1.0 + 0.01 * frozen.detail, 0.2))


def test_box_corners_in_meshgrid_order() -> None:
    lo, hi = np.array([-0.1, 0.2, -0.3]), np.array([0.4, 0.25, 0.9])
    truth = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), axis=-1).reshape(8, 3)
    np.testing.assert_array_equal(np.where(nearest._CORNER_HI, hi, lo), truth)


def test_mde_shortcuts_equal_the_full_frame_expressions() -> None:
    import cv2

    rng = np.random.default_rng(2)
    d = rng.uniform(0.2, 3.0, (48, 64)).astype(np.float32)
    mask = np.zeros(d.shape, bool)
    mask[10:20, 5:30] = True
    b = rng.uniform(0.3, 4.0, d.shape).astype(np.float32)
    b[12, 6:9] = [np.inf, 0.0, np.nan]
    with np.errstate(divide="ignore"):
        target = np.where(np.isfinite(b) & (b > 0), 1.0 / b, 0.0).astype(np.float32)
    truth = np.where(mask, d + 0.7 * (target - d), d).astype(np.float32)
    got = mde_effects.fill_transparent(d, mask, b, strength=0.7, ring_px=3)
    np.testing.assert_array_equal(got, truth)
    rgb = rng.integers(0, 256, (48, 64, 3)).astype(np.uint8)
    rgb[20:40, 20:50] = 128  # a flat patch
    lum = rgb.astype(np.float32).mean(axis=2) / 255.0
    mean = cv2.blur(lum, (5, 5))
    var = np.maximum(cv2.blur(lum * lum, (5, 5)) - mean * mean, 0.0)
    truth = np.clip(1.0 - np.sqrt(var) / 0.04, 0.0, 1.0).astype(np.float32)
    np.testing.assert_array_equal(mde_effects.textureless_weight(rgb, window_px=5, contrast=0.04), truth)


def test_invertible_shortcut_agrees_with_the_condition_number() -> None:
    import trimesh

    rng = np.random.default_rng(4)
    cases = [trimesh.transformations.random_rotation_matrix(rng.random(3)) for _ in range(20)]
    for c in (np.diag([1.0, 1.0, 1e-9, 1.0]), np.diag([2.0, 0.5, 3.0, 1.0]), np.diag([1.0, 1.0, 0.0, 1.0])):
        cases.append(c)
    for T in cases:
        assert raycast._is_invertible(T) == bool(np.linalg.cond(T[:3, :3]) < 1e8)


def test_near_bias_factor_equals_the_written_out_expression() -> None:
    rng = np.random.default_rng(5)
    d = rng.uniform(0.0, 4.0, (40, 50)).astype(np.float32)
    d[0, :3] = [0.0, 1e-8, np.nan]
    with np.errstate(divide="ignore"):
        zd = 1.0 / np.maximum(d, 1e-6)
    truth = 1.0 + np.minimum(0.04 * np.exp((0.6 - zd) / 0.25), 3.0 * 0.04).astype(np.float32)
    got = mde_effects.near_bias_factor(d, 0.04, 0.6, 0.25)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, truth)
