"""``RobotMask``: the FK silhouette contains every pixel the renderer shows of the robot (ground truth from
the simulator's segmentation), stays close to it, and its grid version agrees with the full one."""

from __future__ import annotations

import numpy as np
import pytest

from kinedepth_viz.observe.robot_mask import RobotMask


@pytest.fixture(scope="module")
def frames():
    from kinedepth_viz.sim.generate import Simulation
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    sim = Simulation(with_overrides(default_scenario(), frames=3, seed=5, width=160, height=120))
    robot_ids = [i for i, name in sim.scene.seg_labels.items() if name in set(sim.robot.link_names)]
    items, states = [], []
    for f in sim:
        items.append((f, np.isin(f.seg, robot_ids)))
        states.append(sim.mde.last_state)  # the depth model's hidden affine map of this frame
    return sim, items, states


def test_mask_contains_the_rendered_robot_and_little_else(frames) -> None:
    sim, items, _ = frames
    mask_of = RobotMask(sim.robot)
    for f, robot in items:
        mask = mask_of(f.q, f.camera)
        assert robot.sum() > 100
        assert mask[robot].all()  # no robot pixel missed
        assert mask.sum() < 3.0 * robot.sum() + 2000  # hulls + a 2 % margin, not the whole image


def test_grid_mask_matches_the_full_mask_at_the_grid_pixels(frames) -> None:
    sim, items, _ = frames
    mask_of = RobotMask(sim.robot)
    f, robot = items[1]
    full = mask_of(f.q, f.camera)
    grid = mask_of(f.q, f.camera, stride=4)
    sub = full[2::4, 2::4]
    assert grid.shape == sub.shape
    assert grid[robot[2::4, 2::4]].all()
    # the grid's margin is rounded up to whole cells: it contains the full mask's samples, and not much more
    assert grid[sub].all()
    assert grid.sum() < 2.5 * sub.sum()


def test_bad_margin_is_refused(frames) -> None:
    with pytest.raises(ValueError, match="margin_frac"):
        RobotMask(frames[0].robot, margin_frac=0.7)


def test_anchored_source_attaches_the_frame_alignment(frames) -> None:
    """``anchor=True``: the keypoints' observation carries an anchor fitted outside the FK silhouette;
    on the simulator's frames the fitted scale/shift match the depth model's hidden per-frame affine
    map relative to the first frame (the simulator's own record of it)."""
    from kinedepth_viz.observe.sources import ObservationSources
    from kinedepth_viz.robot.keypoint_spec import load_keypoint_spec

    sim, items, states = frames
    spec = load_keypoint_spec(sim.keypoints_path(), link_names=sim.robot.link_names)
    src = ObservationSources(sim.robot, spec, {"keypoints"}, anchor=True)
    fits = []
    for f, _ in items:
        obs = src.observe(f.q, f.camera, f.depth_rel)
        fits.append(obs["keypoints"].anchor)
    assert [a.status for a in fits] == ["reference", "anchored", "anchored"]
    assert all(a.inlier_frac > 0.8 for a in fits[1:])
    # r_t = S_t D + T_t and r_0 = S_0 D + T_0 give r_t = (S_t / S_0) r_0 + T_t - (S_t / S_0) T_0
    s0, t0 = states[0].scale, states[0].shift
    for a, st in zip(fits[1:], states[1:]):
        ratio = st.scale / s0
        assert a.scale == pytest.approx(ratio, rel=0.01)
        assert a.shift == pytest.approx(st.shift - ratio * t0, abs=0.02)
