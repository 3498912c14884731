"""Tests of the paper's loop as issue 12 asks for it: rates with Wilson intervals (against SciPy), compliant
contact with the table (against forward kinematics), goals re-lifted with the current β, the end-effector
keypoints in the β update, and the bad inputs of a run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import binomtest

from kinedepth_viz.eval.intervals import wilson_interval
from kinedepth_viz.pickplace import run as pickplace_run
from kinedepth_viz.pickplace.config import EE_KEYPOINTS, TaskConfig
from kinedepth_viz.pickplace.control import DifferentialIK
from kinedepth_viz.pickplace.episode import Episode
from kinedepth_viz.pickplace.report import target_lines
from kinedepth_viz.pickplace.run import trial_placements
from kinedepth_viz.pickplace.schema import PickPlaceMethod, PickPlaceResult, TrialResult
from kinedepth_viz.pickplace.task import TIP_BELOW_TCP_M, grasp_check

# the tests run the task's loop at the fast default camera; the task's own camera is 640x480
FAST = TaskConfig(camera_preset="kinect_320x240")


@pytest.mark.parametrize(("k", "n"), [(0, 1), (0, 25), (1, 25), (12, 25), (24, 25), (25, 25), (90, 100), (3, 7)])
def test_wilson_interval_matches_scipy(k: int, n: int) -> None:
    lo, hi = wilson_interval(k, n)
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert lo == pytest.approx(ref.low, abs=1e-9) and hi == pytest.approx(ref.high, abs=1e-9)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_interval_rejects_impossible_counts() -> None:
    for k, n in ((1, 0), (-1, 5), (6, 5)):
        with pytest.raises(ValueError, match="successes"):
            wilson_interval(k, n)


def _tcp_down(p: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # hand x along base x, z down
    T[:3, 3] = p
    return T


def test_compliant_grasp_fails_only_beyond_the_commanded_penetration() -> None:
    """The hand stopped on the table (tips at the top): the grasp holds the rod unless the command pressed
    more than ``max_penetration_m`` into the table."""
    r, top = 0.01, 0.0
    marker = np.array([0.5, 0.0, top + r])
    T = _tcp_down((0.5, 0.0, top + TIP_BELOW_TCP_M))  # tips touching the top
    kw = dict(radius=r, length=0.13, table_top_z=top, max_penetration_m=0.02)
    axis = np.array([1.0, 0.0, 0.0])
    assert grasp_check(T, marker, axis, commanded_penetration_m=0.015, **kw).success
    assert grasp_check(T, marker, axis, commanded_penetration_m=0.025, **kw).reason == "table_collision"
    # the rigid model (no commanded penetration) judges the tips' own height only
    assert grasp_check(T, marker, axis, **kw).success


def test_the_hand_stops_on_the_table_and_the_command_is_recorded() -> None:
    """A joint step that would push the fingertips 3 cm into the table ends with the tips on the top (FK),
    and the commanded depth below it is what ``penetration_m`` keeps."""
    placement, seed = trial_placements(1, 0)[0]
    ep = Episode("oracle", placement, seed, FAST)
    dik = DifferentialIK(ep.robot, "panda_hand_tcp", q_home=ep.q.copy())
    q_cmd = ep.q.copy()
    for _ in range(100):  # straight down with the task's own IK until FK puts the tips 3 cm into the table
        dz = ep.top_z - 0.03 - ep._tip_z(q_cmd)[0]
        if abs(dz) < 1e-5:
            break
        q_cmd = dik.step(q_cmd, np.array([0.0, 0.0, dz]))
    assert ep._tip_z(q_cmd)[0] == pytest.approx(ep.top_z - 0.03, abs=1e-4)
    q = ep._stop_on_table(q_cmd)
    assert ep._tip_z(q)[0] == pytest.approx(ep.top_z, abs=1e-3)
    assert ep.penetration_m == pytest.approx(0.03, abs=1e-4)
    # a step that stays above the table is left alone
    assert np.array_equal(ep._stop_on_table(ep.q), ep.q)


def test_goal_is_relifted_with_the_current_beta_while_the_marker_is_hidden() -> None:
    """eq. compute_goal every step: with the marker's last r_g kept, a new β_t moves the goal along the
    marker pixel's ray to f(r_g, β_t) (plus the axis offset), and the mean-3D rule would not have moved it."""
    placement, seed = trial_placements(1, 0)[0]
    ep = Episode("kf", placement, seed, FAST)
    for _ in range(3):
        ep._frame()
    assert ep.marker_r is not None
    g0 = ep.goal_marker.copy()
    ep.beta = ep.beta * 1.1  # a new β_t (10 % deeper everywhere for poly2)
    ep._relift_goals()
    g1 = ep.goal_marker
    uv0, z0 = ep.camera.project(g0[None])
    uv1, z1 = ep.camera.project(g1[None])
    np.testing.assert_allclose(uv1, uv0, atol=1e-6)  # on the same pixel ray
    z_surface = float(ep.regressor.apply(np.array([ep.marker_r]), ep.beta)[0])
    assert z1[0] - z0[0] == pytest.approx(z_surface / 1.1 * 0.1, rel=1e-6)  # the surface moved by 10 %


def test_the_end_effector_keypoints_join_the_beta_update() -> None:
    placement, seed = trial_placements(1, 0)[0]
    with_ee = Episode("kf", placement, seed, FAST)
    without = Episode("kf", placement, seed, dataclasses.replace(FAST, ee_in_update=False))
    with_ee._frame()
    without._frame()
    n = len(without.obs.depth_m)
    assert len(with_ee.obs.depth_m) == n + len(EE_KEYPOINTS)
    # the added rows are the hand housing keypoints: their observed depth is the rendered hand's surface
    ob = with_ee.ee.observe(with_ee.q, with_ee.camera)
    np.testing.assert_allclose(with_ee.obs.depth_m[n:], ob.depth_m, rtol=1e-9)


def test_a_run_without_visible_placements_is_one_clear_error(monkeypatch) -> None:
    monkeypatch.setattr(pickplace_run, "placement_visible", lambda p: False)
    with pytest.raises(ValueError, match="no placement with marker and cup in the camera's view"):
        trial_placements(1, 0)


def _trials(successes: list[bool]) -> PickPlaceMethod:
    per = tuple(
        TrialResult(trial=k, config=("easy", "intermediate", "hard")[k % 3], success=s, grasp=s, place=s,
                    reason="ok" if s else "lateral", steps=1, wall_s=0.1)
        for k, s in enumerate(successes)
    )  # fmt: skip
    rate = round(float(np.mean(successes)), 4)
    by = {
        c: round(float(np.mean([t.success for t in per if t.config == c])), 4) for c in ("easy", "intermediate", "hard")
    }
    return PickPlaceMethod(rate, by, len(per), rate, 1.0 if any(successes) else None, None, None, per)


def test_target_needs_the_rate_its_interval_and_the_margin_over_affine() -> None:
    n = 100
    best = _trials([k >= 5 for k in range(n)])  # 95 %: interval 88.8-97.8 %
    task = TaskConfig()
    close = PickPlaceResult({"kf": best, "affine": _trials([k >= 20 for k in range(n)])}, n, 0, (), task, 1.0)
    far = PickPlaceResult({"kf": best, "affine": _trials([k >= 40 for k in range(n)])}, n, 0, (), task, 1.0)
    assert target_lines(close)[0].endswith("-> not met")  # 95 % but only 15 points above affine
    assert "+35 points against `affine`" in target_lines(far)[0] and target_lines(far)[0].endswith("-> met")
    small = PickPlaceResult(
        {"kf": _trials([True] * 10), "affine": _trials([False] * 10)}, 10, 0, (), task, 1.0
    )  # 10/10: interval 72-100 %, below the 80 % floor
    assert target_lines(small)[0].endswith("-> not met")
    js = far.methods["kf"].to_json()
    assert js["success_ci95"] == [round(x, 4) for x in wilson_interval(95, 100)]
    assert PickPlaceMethod.from_json(js) == far.methods["kf"]


def test_mde_overrides_reach_the_episode_and_survive_the_json(tmp_path) -> None:
    """``pick-place --mde-set``: the trial's simulated depth model has the numbers, the JSON records them."""
    from kinedepth_viz.cli.main import run
    from kinedepth_viz.pickplace.schema import _plain, _tuples

    placement, seed = trial_placements(1, 0)[0]
    cfg = dataclasses.replace(FAST, mde_overrides=(("detail_std", 0.0), ("segment_scale_std", 0.0)))
    ep = Episode("kf", placement, seed, cfg)
    default = Episode("kf", placement, seed, FAST)
    assert default.mde.params.detail_std > 0 and default.mde.params.segment_scale_std > 0  # the calibrated profile
    assert ep.mde.params.detail_std == 0.0 and ep.mde.params.segment_scale_std == 0.0
    assert dataclasses.replace(ep.mde.params, detail_std=0, segment_scale_std=0) == dataclasses.replace(
        default.mde.params, detail_std=0, segment_scale_std=0
    )  # nothing else changed
    assert TaskConfig(**_tuples(_plain(cfg))) == cfg
    # A bad key is refused before any trial runs, and no JSON is left behind.
    out = tmp_path / "pp.json"
    assert run(["pick-place", "--trials", "1", "--json", str(out), "--mde-set", "no_such_key=1"]) == 2
    assert not out.exists()
