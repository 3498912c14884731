"""Tests of the marker pick-and-place task: success criteria on hand-made poses, the detector and
goal offset on analytic geometry, the oracle closed loop grasping in an easy placement, and the
CLI writing the documented JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from kinedepth_viz.cli.main import run as cli_run
from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.pickplace import episode as pickplace_episode
from kinedepth_viz.pickplace.config import TaskConfig
from kinedepth_viz.pickplace.episode import Episode
from kinedepth_viz.pickplace.run import placement_visible, run_trial, trial_placements
from kinedepth_viz.pickplace.schema import PickPlaceResult, TrialResult
from kinedepth_viz.pickplace.task import (
    TIP_BELOW_TCP_M,
    axis_point_behind_surface,
    classify,
    detect,
    grasp_check,
    place_check,
)

R_M, L_M = 0.01, 0.13
FAST = TaskConfig(camera_preset="kinect_320x240")
"""The loop at the fast default camera, for the tests whose pixel geometry was written for it."""


def _tcp_down(p: tuple[float, float, float], yaw: float = 0.0) -> np.ndarray:
    """TCP pose pointing down (z = -Z), hand x at azimuth ``yaw``."""
    x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = p
    return T


# ----------------------------------------------------------------------------- criteria
def test_grasp_centred_succeeds() -> None:
    r = grasp_check(
        _tcp_down((0.5, 0.0, 0.014)), np.array([0.5, 0.0, 0.01]), np.array([1.0, 0, 0]), radius=R_M, length=L_M
    )
    assert r.success and r.reason == "ok"
    np.testing.assert_allclose(r.error_tcp_mm, (0.0, 0.0, 4.0), atol=1e-9)


@pytest.mark.parametrize(
    ("offset", "reason"),
    [
        ((0.0, 0.029, 0.0), "ok"),  # 29 mm across: just inside 40 - 10 mm
        ((0.0, 0.031, 0.0), "lateral"),
        ((0.0, -0.031, 0.0), "lateral"),
        ((0.053, 0.0, 0.0), "ok"),  # along the axis: 65 - 11 = 54 mm
        ((0.056, 0.0, 0.0), "along_axis"),
    ],
)
def test_grasp_lateral_and_axial_tolerances(offset: tuple[float, float, float], reason: str) -> None:
    # hand x along base x (the marker's axis), so base offsets map to TCP x, -y directly
    m = np.array([0.5, 0.0, 0.01]) + np.asarray(offset)
    r = grasp_check(_tcp_down((0.5, 0.0, 0.014)), m, np.array([1.0, 0, 0]), radius=R_M, length=L_M)
    assert r.reason == reason


def test_grasp_vertical_window_and_table() -> None:
    m, a = np.array([0.5, 0.0, 0.01]), np.array([1.0, 0, 0])
    # TCP 1 cm above the marker centre: tips (9.5 mm below the TCP) above the centre -> miss
    assert grasp_check(_tcp_down((0.5, 0, 0.02)), m, a, radius=R_M, length=L_M).reason == "vertical"
    # TCP at 9 mm above: tips 0.5 mm below the centre -> ok
    assert grasp_check(_tcp_down((0.5, 0, 0.019)), m, a, radius=R_M, length=L_M).success
    # tips 6 mm into the table
    z_tcp = TIP_BELOW_TCP_M - 0.006
    assert grasp_check(_tcp_down((0.5, 0, z_tcp)), m, a, radius=R_M, length=L_M).reason == "table_collision"


def test_grasp_yaw_limit_is_rod_fit_between_fingers() -> None:
    m = np.array([0.5, 0.0, 0.01])
    limit = math.degrees(math.asin((0.08 - 2 * R_M) / L_M))  # 27.5 deg
    for yaw, ok in ((limit - 1, True), (limit + 1, False)):
        a = np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw)), 0.0])
        r = grasp_check(_tcp_down((0.5, 0, 0.014)), m, a, radius=R_M, length=L_M)
        assert r.success is ok and (ok or r.reason == "yaw")
        assert r.yaw_error_deg == pytest.approx(yaw)


def test_place_check_cases() -> None:
    kw = dict(cup_inner_radius=0.039, rim_z=0.10, marker_radius=R_M)
    assert place_check(np.array([0.3, 0.2, 0.15]), np.array([0.3, 0.2]), **kw).success
    r = place_check(np.array([0.3 + 0.03, 0.2 + 0.03, 0.15]), np.array([0.3, 0.2]), **kw)
    assert not r.success and r.reason == "outside_opening"
    assert r.horizontal_error_mm == pytest.approx(1000 * math.hypot(0.03, 0.03))
    r = place_check(np.array([0.3, 0.2, 0.105]), np.array([0.3, 0.2]), **kw)
    assert r.reason == "below_rim" and r.height_above_rim_mm == pytest.approx(-5.0)


# ----------------------------------------------------------------------------- geometry
def test_detect_centroid_and_axis() -> None:
    seg = np.zeros((40, 60), np.int32)
    seg[20:23, 10:41] = 7  # a horizontal bar, rows 20..22, columns 10..40
    d = detect(seg, 7)
    np.testing.assert_allclose(d.uv_px, (25.0, 21.0))
    assert d.num_px == 3 * 31
    assert abs(d.axis_end_px[1, 1] - d.axis_end_px[0, 1]) < 1e-9  # axis along u
    assert detect(seg, 3) is None


def test_axis_point_behind_surface_on_a_real_cylinder() -> None:
    cam = PinholeCamera.look_at(
        (1.5, 0.6, 1.0), (0.35, 0.0, 0.3), width=320, height=240, fx=260, fy=260, cx=159.5, cy=119.5
    )
    axis_pt, axis_dir, r = np.array([0.5, 0.1, 0.01]), np.array([0.0, 1.0, 0.0]), 0.01
    uv, _ = cam.project(axis_pt[None])
    d = axis_pt - cam.position_base
    d /= np.linalg.norm(d)
    # ray-cylinder entry point, closed form: |(o + t d - c) x a| = r
    o = cam.position_base - axis_pt
    dp, op = d - (d @ axis_dir) * axis_dir, o - (o @ axis_dir) * axis_dir
    A, B, C = dp @ dp, 2 * dp @ op, op @ op - r * r
    t = (-B - math.sqrt(B * B - 4 * A * C)) / (2 * A)
    hit = cam.position_base + t * d
    np.testing.assert_allclose(axis_point_behind_surface(cam, uv[0], hit, axis_dir, r), axis_pt, atol=1e-9)


def test_classify_bands() -> None:
    cam = np.array([1.5, 0.6])
    xy = np.array([0.3, -0.2])  # 1.44 m away
    v = xy - cam
    across = math.atan2(v[1], v[0]) + math.pi / 2
    assert classify(cam, xy, across + math.radians(10)) == "easy"
    assert classify(cam, xy, across + math.radians(50)) == "hard"
    assert classify(cam, xy, across + math.radians(80)) is None
    near = np.array([0.65, 0.25])  # 0.92 m: near the camera, hard even lying across the view
    v = near - cam
    assert classify(cam, near, math.atan2(v[1], v[0]) + math.pi / 2) == "hard"


# ----------------------------------------------------------------------------- closed loop
def test_oracle_closed_loop_grasps_easy_placement() -> None:
    placement, mde_seed = trial_placements(1, 0)[0]
    assert placement.config == "easy"
    res = run_trial("oracle", placement, mde_seed)
    assert res.grasp and res.success, res
    # regression: the state prediction x + u lagged the hand, which stopped 11-13 mm above the axis
    assert -5.5 < res.grasp_error_mm[2] < 7.0
    assert res.state_error_mm_median < 3.0
    assert abs(res.grasp_error_mm[1]) < 10.0  # across the fingers
    assert res.marker_goal_error_mm < 15.0
    # the JSON of a grasped trial: every phase's keys, in the order the episode wrote them
    assert list(res.to_json()) == [
        "grasp",
        "grasp_reason",
        "grasp_error_mm",
        "grasp_yaw_error_deg",
        "marker_goal_error_mm",
        "penetration_mm",
        "depth_diff_m",
        "place",
        "place_reason",
        "release_error_mm",
        "release_height_above_rim_mm",
        "cup_goal_error_mm",
        "cup_image_goal_error_mm",
        "success",
        "reason",
        "steps",
        "state_error_mm_median",
        "stage_s",
        "wall_s",
        "trial",
        "config",
    ]


def test_cli_pick_place_json(tmp_path) -> None:
    out = tmp_path / "pp.json"
    code = cli_run(["pick-place", "--trials", "2", "--method", "oracle", "--json", str(out), "--no-progress"])
    assert code == 0
    text = out.read_text()
    res = json.loads(text)
    # the typed result reads the file back to the same bytes (every JSON output is written by write_json)
    assert json.dumps(PickPlaceResult.from_json(res).to_json(), indent=2, allow_nan=False) + "\n" == text
    m = res["methods"]["oracle"]
    assert m["trials"] == 2 and 0.0 <= m["success_rate"] <= 1.0
    assert set(m["by_config"]) == {"easy", "intermediate", "hard"}
    assert m["by_config"]["hard"] is None  # 2 trials: easy and intermediate only
    assert len(m["per_trial"]) == 2 and {"grasp_error_mm", "release_error_mm", "success"} <= set(m["per_trial"][0])


def test_cli_pick_place_bad_input(tmp_path, capsys) -> None:
    assert cli_run(["pick-place", "--trials", "0", "--json", str(tmp_path / "x.json")]) == 2
    assert cli_run(["pick-place", "--method", "nope", "--trials", "1", "--json", str(tmp_path / "x.json")]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_trial_json_has_the_keys_of_the_phases_reached() -> None:
    """A trial without detection and one without a grasp: their JSON keys as ``Episode.run`` writes them,
    and ``from_json`` inverts ``to_json``."""
    lost = TrialResult(
        trial=3, config="hard", success=False, grasp=False, place=False, reason="not_detected", steps=6, wall_s=0.5
    )
    assert not lost.detected
    assert list(lost.to_json()) == ["success", "grasp", "place", "reason", "steps", "wall_s", "trial", "config"]
    missed = TrialResult(
        trial=0,
        config="easy",
        success=False,
        grasp=False,
        place=False,
        reason="lateral",
        steps=40,
        wall_s=1.0,
        grasp_reason="lateral",
        grasp_error_mm=(1.0, 9.0, 2.0),
        grasp_yaw_error_deg=3.0,
        marker_goal_error_mm=4.0,
        place_reason="no_grasp",
        state_error_mm_median=2.5,
    )
    assert list(missed.to_json()) == [
        "grasp",
        "grasp_reason",
        "grasp_error_mm",
        "grasp_yaw_error_deg",
        "marker_goal_error_mm",
        "depth_diff_m",
        "place",
        "place_reason",
        "release_error_mm",
        "success",
        "reason",
        "steps",
        "state_error_mm_median",
        "wall_s",
        "trial",
        "config",
    ]
    for t in (lost, missed):
        assert TrialResult.from_json(t.to_json()) == t
    with pytest.raises(ValueError, match="unknown trial field"):
        TrialResult.from_json({**lost.to_json(), "new_key": 1})


# ----------------------------------------------------------------------------- fixed bugs
def test_placement_visibility_resamples_hidden_marker() -> None:
    raw = trial_placements(25, 0, check_visible=False)
    hidden = [k for k, (p, _) in enumerate(raw) if not placement_visible(p)]
    assert hidden and len(hidden) < len(raw)  # seed 0 draws markers hidden behind the glass or the arm
    checked = trial_placements(25, 0)
    assert all(placement_visible(p) for p, _ in checked)
    for k, (p, seed) in enumerate(checked):  # visible placements are drawn exactly as without the check
        assert (k in hidden) != ((p, seed) == raw[k])


def test_goal_below_floor_slides_along_its_pixel_ray() -> None:
    placement, mde_seed = trial_placements(1, 0)[0]
    ep = Episode("oracle", placement, mde_seed, FAST)
    cam = ep.camera
    uv = np.array([[150.0, 160.0]])
    deep = cam.backproject(uv, np.array([3.0]))[0]  # far beyond the table: below the floor
    assert deep[2] < ep.top_z
    ep.goal_marker = deep
    g = ep._goal_tcp_marker(0.0)
    assert g[2] == pytest.approx(ep.top_z + TIP_BELOW_TCP_M + 0.002)
    np.testing.assert_allclose(cam.project(g[None])[0], uv, atol=1e-6)  # same pixel as the goal
    g_up = ep._goal_tcp_marker(0.1)
    np.testing.assert_allclose(g_up - g, (0.0, 0.0, 0.1), atol=1e-12)
    ep.goal_marker = deep + np.array([0.0, 0.0, 1.0])  # above the floor: unchanged
    np.testing.assert_allclose(ep._goal_tcp_marker(0.0), ep.goal_marker, atol=1e-12)


# ----------------------------------------------------------------------- image-space approach
def _episode(method: str) -> Episode:
    placement, mde_seed = trial_placements(1, 0)[0]
    return Episode(method, placement, mde_seed, FAST)


def test_method_suffix_selects_final_approach() -> None:
    assert _episode("oracle+image").cfg.final_approach == "image_diff"
    assert _episode("oracle+table").cfg.final_approach == "image_table"
    assert _episode("oracle").cfg.final_approach == "cartesian"
    with pytest.raises(ValueError, match="unknown method"):
        from kinedepth_viz.pickplace.run import run_pick_place

        run_pick_place(trials=1, methods=["oracle+nope"], progress=False)


def test_plane_preset_observes_the_table_plane_in_the_loop() -> None:
    """A support-plane preset gets its plane samples in pick-and-place too (not the keypoints alone), and
    their depths are the rendered table's where the table is what the pixel shows."""
    from kinedepth_viz.eval.metrics import sample_nearest
    from kinedepth_viz.observe.sources import PLANE_SAMPLER_OPTIONS

    ep = _episode("kf_disparity_kp_plane")
    assert ep.obs_kind == "keypoints+plane"  # what _frame feeds the estimator
    ep._frame()
    obs = ep.observer.observe(ep.q, ep.camera, ep.rel)
    m = len(obs["keypoints"].depth_m)
    both = obs["keypoints+plane"]
    assert len(both.depth_m) == m + PLANE_SAMPLER_OPTIONS["num_samples"]
    vis = both.visible[m:]
    uv, z = both.uv_px[m:][vis], both.depth_m[m:][vis]
    table = ep.seg[uv[:, 1].astype(int), uv[:, 0].astype(int)] == ep.scene.table_seg_id
    assert table.mean() > 0.8  # the rest: objects standing on the table
    np.testing.assert_allclose(z[table], sample_nearest(ep.depth_gt, uv[table]), rtol=1e-4)


def test_image_goal_depth_difference_cancels_a_common_shift() -> None:
    """f + b at every pixel (a shift error of β) leaves the image_diff goal unchanged: only the
    difference f(marker) - f(γ^x) enters, added to the hand's kinematic surface depth."""
    goals = []
    for b in (0.0, 0.08):
        ep = _episode("oracle+image")
        gt = ep._depth
        ep._depth = lambda uv, gt=gt, b=b: gt(uv) + b  # type: ignore[method-assign]
        ep.final = True
        ep._frame()
        assert ep.depth_diff is not None and ep.ee_f is not None
        goals.append(ep._goal_image(0.0))
    np.testing.assert_allclose(goals[0], goals[1], atol=1e-9)
    # and the goal is on the marker's pixel ray (its projection is the detector's pixel)
    uv, _ = ep.camera.project(goals[1][None])
    np.testing.assert_allclose(uv[0], ep.marker_px, atol=1e-6)


def test_image_goal_stays_put_while_the_marker_is_hidden(monkeypatch) -> None:
    """The image_diff goal is fused as an absolute marker depth: when the marker is hidden (no new
    difference) and the hand moves, the goal must not move with the hand. The first version added the
    stored difference to the hand's *current* kinematic depth, so the descent chased its own goal
    (seed 0, kf+image trials 3, 13, 19, 23 ended 0.1-0.4 m off). With GT depth the unclamped goal is
    the marker's axis (checked against the simulator's marker pose)."""
    ep = _episode("oracle+image")
    ep.final = True
    ep._frame()
    assert ep.marker_f is not None and ep.marker_z is not None
    monkeypatch.setattr(pickplace_episode, "MARKER_ABOVE_TABLE_TOL_M", 1.0)
    ep.top_z -= 0.3  # move the fingertip floor (and the table ceiling) out of the way: no clamping
    g0 = ep._goal_image(0.0)
    np.testing.assert_allclose(g0, ep.T_marker[:3, 3], atol=0.004)  # the marker axis, from its pixel + depth
    ep.marker_f = None  # marker hidden from now on (as under the closing hand)
    ep.q = ep.q.copy()
    ep.q[1] += 0.15  # the hand moves (about 0.1 m)
    ep._update_state()
    assert ep.ee_f is not None
    np.testing.assert_allclose(ep._goal_image(0.0), g0, atol=1e-9)


def test_image_goal_above_the_known_table_falls_back_to_the_table(monkeypatch) -> None:
    """A depth difference that puts the marker far above the table it lies on (here: f 0.1 m too small
    at the marker's pixels only, as the MDE did next to the hand) is rejected: the goal is the marker
    ray's point at the fingertip floor, as for ``+table``."""
    ep = _episode("oracle+image")
    gt = ep._depth

    def biased(uv: np.ndarray) -> np.ndarray:
        ij = np.clip(np.round(uv).astype(int), 0, [ep.seg.shape[1] - 1, ep.seg.shape[0] - 1])
        return gt(uv) - 0.1 * (ep.seg[ij[:, 1], ij[:, 0]] == ep.marker_id)

    ep._depth = biased  # type: ignore[method-assign]
    ep.final = True
    ep._frame()
    floor = ep.top_z + TIP_BELOW_TCP_M + 0.002
    g = ep._goal_image(0.0)
    assert g[2] == pytest.approx(floor)
    np.testing.assert_allclose(ep.camera.project(g[None])[0][0], ep.marker_px, atol=1e-6)
    monkeypatch.setattr(pickplace_episode, "MARKER_ABOVE_TABLE_TOL_M", 1.0)  # without the check:
    assert ep._goal_image(0.0)[2] > floor + 0.03  # the biased difference goal is well above the table


def test_image_table_goal_and_pixel_servo_converges() -> None:
    """Hand-made case: goal pixel chosen by hand, no depth; the FK-TCP pixel servo ends on that pixel
    at the fingertip floor height (the ray meets the known table plane)."""
    ep = _episode("oracle+table")
    T0 = ep.robot.fk(ep.q)["panda_hand_tcp"]
    floor = ep.top_z + TIP_BELOW_TCP_M + 0.002
    target = np.array([0.5, 0.12, floor])  # reachable, at the fingertip-floor height
    ep.marker_px = ep.camera.project(target[None])[0][0]
    g = ep._goal_image(0.0)
    np.testing.assert_allclose(g, target, atol=1e-9)  # the ray meets the table plane, slid to the floor
    np.testing.assert_allclose(ep.camera.project(g[None])[0][0], ep.marker_px, atol=1e-6)
    from kinedepth_viz.pickplace.control import DifferentialIK

    z = np.array([0.0, 0.0, -1.0])
    x = T0[:3, 0] - (T0[:3, 0] @ z) * z
    x /= np.linalg.norm(x)
    ep.R_des = np.stack([x, np.cross(z, x), z], axis=1)
    ep.dik = DifferentialIK(ep.robot, "panda_hand_tcp", q_home=ep.q.copy())
    ep.x_hat = ep._tcp_fk()
    ep.final = True
    for _ in range(60):
        ep._act(ep._goal_image(0.0))
    uv, _ = ep.camera.project(ep._tcp_fk()[None])
    assert np.linalg.norm(uv[0] - ep.marker_px) < 0.5
    assert ep._tcp_fk()[2] == pytest.approx(floor, abs=2e-3)  # the descent tolerance (tol_descend_m)


def test_oracle_closed_loop_with_image_approach() -> None:
    placement, mde_seed = trial_placements(1, 0)[0]
    res = run_trial("oracle+image", placement, mde_seed)
    assert res.grasp and res.success, res
    assert abs(res.grasp_error_mm[1]) < 10.0
    assert -5.5 < res.grasp_error_mm[2] < 9.5


def test_cup_axis_on_table_from_a_rendered_silhouette() -> None:
    """Hand-made placing geometry: a cylinder of radius R standing on z = 0, rasterised analytically
    (a pixel is the cup's where its ray hits the solid cylinder below its height); the bottom-contour
    fit on the table plane recovers the axis to ~1 px at the table (no depth used)."""
    from kinedepth_viz.pickplace.task import cup_axis_on_table

    cam = PinholeCamera.look_at([1.5, 0.6, 1.0], [0.5, 0.0, 0.0], width=320, height=240, fx=260.0)
    axis, R, H = np.array([0.55, -0.1]), 0.045, 0.10
    vv, uu = np.mgrid[0:240, 0:320]
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)
    o = cam.position_base
    d = cam.backproject(uv, np.ones(len(uv))) - o
    # ray-cylinder (infinite) intersection, then the hit height within [0, H]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    w = o[:2] - axis
    b = 2 * (d[:, :2] @ w)
    c = w @ w - R**2
    disc = b**2 - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    z = o[2] + t * d[:, 2]
    hit = (disc > 0) & (z >= 0) & (z <= H)
    seg = np.where(hit, 7, 0).reshape(240, 320)
    got = cup_axis_on_table(cam, seg, 7, table_z=0.0, radius=R)
    assert got is not None
    assert np.linalg.norm(got - axis) < 0.004
    assert cup_axis_on_table(cam, np.zeros_like(seg), 7, table_z=0.0, radius=R) is None


def test_oracle_closed_loop_with_image_place() -> None:
    placement, mde_seed = trial_placements(1, 0)[0]
    res = run_trial("oracle+tablecup", placement, mde_seed)
    assert res.success, res
    assert res.cup_image_goal_error_mm < 20.0
    assert _episode("kf+tablecup").cfg.place_approach == "image_table"
    assert _episode("kf+table").cfg.place_approach == "cartesian"  # old behaviour kept


def test_marker_yaw_on_table_from_pixels_and_the_known_table() -> None:
    """The marker's yaw from its pixels cast onto the known axis-height plane (no depth) matches the
    simulator's marker axis within 2 deg on a rendered frame; the suffix +tablecup selects it."""
    from kinedepth_viz.pickplace.task import marker_yaw_on_table

    for k in (0, 1):  # two placements (easy, intermediate)
        placement, mde_seed = trial_placements(k + 1, 0)[k]
        ep = Episode("oracle+tablecup", placement, mde_seed, TaskConfig())
        assert ep.cfg.marker_yaw == "table"
        ep._frame()
        yaw = marker_yaw_on_table(ep.camera, ep.seg, ep.marker_id, plane_z=ep.top_z + ep.marker.size[0])
        a = ep.T_marker[:3, 2]
        err = abs((yaw - math.atan2(a[1], a[0]) + math.pi / 2) % math.pi - math.pi / 2)
        assert math.degrees(err) < 2.0
        assert ep.marker_yaw == pytest.approx(yaw)  # the episode uses it (first frame: no running mean yet)
    assert marker_yaw_on_table(ep.camera, np.zeros_like(ep.seg), ep.marker_id, plane_z=ep.top_z) is None
    assert _episode("kf+image").cfg.marker_yaw == "regressor"  # other suffixes keep the regressor's yaw
