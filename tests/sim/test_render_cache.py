"""What the renderer keeps between frames changes no pixel, and the MDE's shortcuts no number.

``SimScene.render_partial`` keeps the merge of the resting parts' hits with the room, ``Renderer`` their
shading (``robot/hits.py``). Each frame of a long-lived renderer is compared, pixel by pixel and to the bit,
with the same frame rendered by a renderer built for it alone (nothing kept), along robot poses where the
resting marker is picked up and carried (it leaves the kept frame), and after a camera change. The simulated
MDE's dense segment-gain table and integer channel mean are checked against the computation they replace.
"""

from __future__ import annotations

import numpy as np
import trimesh

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.sim import mde_effects
from kinedepth_viz.sim.render import Renderer
from kinedepth_viz.sim.scene import SimScene


def _poses(panda, n: int) -> np.ndarray:
    """n joint vectors from home towards a reach over the table (the arm sweeps across the image)."""
    q1 = panda.home_q.copy()
    q1[:7] += np.array([0.5, 0.35, -0.3, 0.5, 0.2, -0.3, 0.6])
    return np.linspace(panda.home_q, q1, n)


def _carry(T0: np.ndarray, k: int) -> np.ndarray:
    """The object lifted k cm and turned (never back at its resting pose once k > 0)."""
    T = T0.copy()
    T[:3, :3] = trimesh.transformations.rotation_matrix(0.1 * k, [0, 0, 1])[:3, :3] @ T0[:3, :3]
    T[2, 3] += 0.01 * k
    return T


def test_renderer_frames_equal_frames_rendered_from_scratch(panda, small, scratch) -> None:
    kept = Renderer(SimScene(small, panda))
    marker = small.object("marker")
    sid = kept.scene.object_seg_ids["marker"]
    qs = _poses(panda, 8)
    picked_up = 3
    for i, q in enumerate(qs):
        T = marker.T_base_object() if i < picked_up else _carry(marker.T_base_object(), i - picked_up + 1)
        a = kept.render(q, {"marker": T})
        b = scratch(small, panda).render(q, {"marker": T})
        for f in ("rgb", "depth_m", "seg", "see_through_mask", "behind_depth_m"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"frame {i}: {f}")
        assert (a.seg == sid).any(), f"frame {i}: the marker is in view"
        part = kept.scene.render_partial()
        assert 0 < len(part.pixels) < a.seg.size  # only the moving parts' pixels were cast again
        assert a.see_through_mask.any()  # the glass and the can are shaded each frame
    # the carried marker is cast with the robot, not in the kept frame
    assert "marker" not in kept.scene.mesh_scene._rest_group().members
    # a new camera: everything kept is cast again for it
    cam = kept.scene.camera
    T_bumped = cam.T_cam_base @ trimesh.transformations.rotation_matrix(0.02, [0, 1, 0])
    bumped = PinholeCamera(K=cam.K, width=cam.width, height=cam.height, T_cam_base=T_bumped)
    fresh = scratch(small, panda)
    T = _carry(marker.T_base_object(), 9)
    kept.scene.set_camera(bumped)
    fresh.scene.set_camera(bumped)
    a, b = kept.render(qs[-1], {"marker": T}), fresh.render(qs[-1], {"marker": T})
    assert not np.array_equal(a.depth_m, kept.scene.static_hits().depth_m)
    for f in ("rgb", "depth_m", "seg", "see_through_mask", "behind_depth_m"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"bumped camera: {f}")


def test_segment_gains_dense_table_and_sorted_search_agree() -> None:
    rng = np.random.default_rng(0)
    seg = rng.integers(0, 40, size=(30, 40)).astype(np.int32)
    got = mde_effects.segment_gains(seg, 7, {})
    truth = {int(k): 0.0 if k == 0 else np.random.default_rng([7, 2, int(k)]).standard_normal() for k in np.unique(seg)}
    np.testing.assert_array_equal(got, np.vectorize(truth.get)(seg).astype(np.float32))
    big = seg.copy()
    big[0, 0] = 1 << 20  # beyond the dense table: the sorted search
    got_big = mde_effects.segment_gains(big, 7, {})
    np.testing.assert_array_equal(got_big.ravel()[1:], got.ravel()[1:])
    assert got_big[0, 0] == np.float32(np.random.default_rng([7, 2, 1 << 20]).standard_normal())


def test_textureless_weight_channel_mean_is_numpys() -> None:
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, size=(48, 64, 3)).astype(np.uint8)
    rgb[:, :20] = 255  # saturated and flat stretches too
    got = mde_effects.textureless_weight(rgb, window_px=7, contrast=0.08)
    lum = rgb.astype(np.float32).mean(axis=2) / 255.0  # the formula it replaces
    import cv2

    mean = cv2.blur(lum, (7, 7))
    var = np.maximum(cv2.blur(lum * lum, (7, 7)) - mean * mean, 0.0)
    np.testing.assert_array_equal(got, np.clip(1.0 - np.sqrt(var) / 0.08, 0.0, 1.0).astype(np.float32))
