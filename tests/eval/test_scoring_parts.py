"""Tests of the scene error in parts, the medians and the NIS (``eval.parts``, ``eval.summary``,
``eval.report_parts``, the breakdown in ``scoring`` / ``benchmark`` / ``recording_eval``).

Truth is computed another way: synthetic frames whose error per part is a constant by construction, a
span split on a constructed example, medians of hand-sized lists, and the NIS of the project's Kalman
filter on a linear-Gaussian simulation (mean NIS/n ≈ 1, checked step by step against filterpy).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.types import BetaEstimate, Frame, Observation
from kinedepth_viz.eval.metrics import TaskRegion
from kinedepth_viz.eval.parts import REGIONS, WORKSPACE, nis_band, seg_parts, span_masks
from kinedepth_viz.eval.report_parts import breakdown_lines
from kinedepth_viz.eval.schema import BenchmarkResult
from kinedepth_viz.eval.schema_recording import RecordingEvaluation
from kinedepth_viz.eval.scoring import score_frames
from kinedepth_viz.eval.summary import error_stats, method_breakdown, nis_stats

W, H = 12, 8
LABELS = {0: "background", 1: "link_a", 2: "link_b", 3: "table", 4: "floor", 5: "wall_back", 10: "cup"}
OFFSET = {"robot": 0.1, "table": -0.2, "objects": 0.3, "room": 0.4}
"""The prediction's error on each part, by construction."""


class _Identity:
    """An estimator whose metric depth is its relative depth (poly2 β = [0, 1, 0]), with a given NIS."""

    def __init__(self, nis: list[float | None]) -> None:
        self.nis, self.k = nis, 0

    def reset(self) -> None:
        self.k = 0

    def step(self, obs: Observation) -> BetaEstimate:
        nis = self.nis[self.k]
        self.k += 1
        return BetaEstimate(np.array([0.0, 1.0, 0.0]), np.eye(3), "poly2", nis=nis, num_used=0 if nis is None else 3)


class _Observer:
    """Three visible keypoints: two on the robot (GT 1.0 m), one on the table (GT 1.5 m)."""

    def observe(self, q, camera, depth_rel):
        uv = np.array([[1.0, 3.0], [2.0, 5.0], [5.0, 4.0]])
        return {"keypoints": Observation(rel=np.ones(3), depth_m=np.ones(3), visible=np.ones(3, bool), uv_px=uv)}


def _synthetic_frame(index: int = 0) -> Frame:
    """Columns 0-3 robot (two links) at 1.0 m, 4-7 table at 1.5 m, 8-9 a cup at 2.5 m, 10-11 the room at
    4.0 m (floor in the top rows, back wall below) with one background pixel (no GT)."""
    gt = np.empty((H, W))
    seg = np.empty((H, W), dtype=np.int32)
    gt[:, 0:4], seg[:4, 0:4], seg[4:, 0:4] = 1.0, 1, 2
    gt[:, 4:8], seg[:, 4:8] = 1.5, 3
    gt[:, 8:10], seg[:, 8:10] = 2.5, 10
    gt[:, 10:12], seg[:4, 10:12], seg[4:, 10:12] = 4.0, 4, 5
    gt[0, 11], seg[0, 11] = np.inf, 0
    parts = seg_parts(LABELS, ["link_a", "link_b"])
    rel = gt + np.vectorize(lambda s: OFFSET.get(parts.get(int(s), ""), 0.0))(seg)
    K = np.array([[10.0, 0, W / 2], [0, 10.0, H / 2], [0, 0, 1]])
    cam = PinholeCamera(K, W, H, np.eye(4))  # camera frame = base frame: a pixel's base z is its depth
    return Frame(
        index=index,
        t=0.0,
        rgb=np.zeros((H, W, 3), np.uint8),
        q=np.zeros(7),
        camera=cam,
        depth_rel=rel,
        depth_gt_m=gt,
        seg=seg,
    )


def test_seg_parts_classifies_labels() -> None:
    assert seg_parts(LABELS, ["link_a", "link_b"]) == {
        1: "robot",
        2: "robot",
        3: "table",
        4: "room",
        5: "room",
        10: "objects",
    }


def test_part_errors_span_and_workspace_known_by_construction() -> None:
    task = TaskRegion((-100.0, -100.0, 0.0), (100.0, 100.0, 3.0))  # z = depth: robot, table, cup; not the room
    workspace = TaskRegion((-100.0, -100.0, 1.2), (100.0, 100.0, 3.0))  # the table and the cup
    frames = [_synthetic_frame(0), _synthetic_frame(1)]
    sc = score_frames(
        frames,
        _Observer(),
        {"id": (_Identity([2.7, None]), "keypoints")},
        num_keypoints=3,
        region=task,
        seg_parts=seg_parts(LABELS, ["link_a", "link_b"]),
        workspace=workspace,
    )
    t = sc.methods["id"]
    for part, off in OFFSET.items():
        np.testing.assert_allclose(t.region_error_m[part], abs(off), atol=1e-6, err_msg=part)
    # robot (32 px), table (32) and cup (16) split the task region's error: their pixel-weighted mean
    np.testing.assert_allclose(t.scene_error_m, (32 * 0.1 + 32 * 0.2 + 16 * 0.3) / 80, atol=1e-6)
    # span [1.0, 1.5] m: robot and table inside, the cup outside (the room is not in the task region)
    np.testing.assert_allclose(t.region_error_m["in_span"], (32 * 0.1 + 32 * 0.2) / 64, atol=1e-6)
    np.testing.assert_allclose(t.region_error_m["out_of_span"], 0.3, atol=1e-6)
    np.testing.assert_allclose(t.region_error_m["workspace"], (32 * 0.2 + 16 * 0.3) / 48, atol=1e-6)
    px = {r: v[0] * W * H for r, v in sc.region_pixels.items()}
    assert px == pytest.approx(
        {
            "task": 80,
            "robot": 32,
            "table": 32,
            "objects": 16,
            "room": 15,
            "in_span": 64,
            "out_of_span": 16,
            "workspace": 48,
        }
    )
    # robot, table and objects are cut to the task region, the room is not
    small = TaskRegion((-100.0, -100.0, 0.0), (100.0, 100.0, 2.0))
    cut = score_frames(
        frames[:1],
        _Observer(),
        {"id": (_Identity([None]), "keypoints")},
        num_keypoints=3,
        region=small,
        seg_parts=seg_parts(LABELS, ["link_a", "link_b"]),
        workspace=workspace,
    )
    assert np.isnan(cut.methods["id"].region_error_m["objects"][0])
    assert cut.methods["id"].region_error_m["room"][0] == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_array_equal(t.nis, [2.7, np.nan])
    np.testing.assert_array_equal(t.nis_dof, [3, 0])
    b = method_breakdown([t], [sc.region_pixels], std_over="frames")
    assert b.regions["robot"].mean_m == pytest.approx(0.1, abs=1e-6) and b.regions["robot"].frames == 2
    assert b.nis.updates == 1 and b.nis.mean_nis_per_dof == pytest.approx(0.9)
    # without a segmentation the parts are not scored (None), the span and workspace still are
    sc2 = score_frames(
        frames,
        _Observer(),
        {"id": (_Identity([None, None]), "keypoints")},
        num_keypoints=3,
        region=task,
        workspace=workspace,
    )
    b2 = method_breakdown([sc2.methods["id"]], [sc2.region_pixels])
    assert b2.regions["robot"].mean_m is None and b2.regions["robot"].frames == 0
    assert b2.regions["in_span"].mean_m == pytest.approx(0.15, abs=1e-6) and b2.nis is None


def test_span_masks_constructed_example() -> None:
    gt = np.array([[1.0, 1.2, 1.4, 1.6, 1.8, np.inf, 1.3]])
    region = np.array([[True, True, True, True, True, True, False]])
    m = span_masks(gt, region, np.array([1.6, np.nan, 1.2]))
    np.testing.assert_array_equal(m["in_span"], [[False, True, True, True, False, False, False]])
    np.testing.assert_array_equal(m["out_of_span"], [[True, False, False, False, True, False, False]])
    none = span_masks(gt, region, np.array([np.nan, np.nan]))
    assert not none["in_span"].any() and not none["out_of_span"].any()


def test_robot_offset_on_a_simulated_frame() -> None:
    """A real rendered frame, the prediction offset by 5 cm on the robot's pixels only (found by the
    ray caster's own link ids): the robot part's error is 5 cm, every other part's 0; the task region's
    error is 5 cm times the robot's share of it."""
    from kinedepth_viz.robot.raycast import robot_seg_ids
    from kinedepth_viz.sim.generate import Simulation
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    sim = Simulation(with_overrides(default_scenario(), frames=1, seed=2, width=96, height=72))
    f = next(iter(sim))
    robot = np.isin(f.seg, list(robot_seg_ids(sim.robot).values()))
    assert robot.any()
    f = Frame(
        index=0,
        t=0.0,
        rgb=f.rgb,
        q=f.q,
        camera=f.camera,
        depth_rel=f.depth_gt_m + 0.05 * robot,
        depth_gt_m=f.depth_gt_m,
        seg=f.seg,
    )
    sc = score_frames(
        [f],
        _Observer(),
        {"id": (_Identity([None]), "keypoints")},
        num_keypoints=3,
        seg_parts=seg_parts(sim.scene.seg_labels, sim.robot.link_names),
    )
    e = {r: float(v[0]) for r, v in sc.methods["id"].region_error_m.items()}
    assert e["robot"] == pytest.approx(0.05, abs=1e-5)
    assert e["table"] == pytest.approx(0.0, abs=1e-6) and e["objects"] == pytest.approx(0.0, abs=1e-6)
    assert e["room"] == pytest.approx(0.0, abs=1e-6)
    task = TaskRegion().mask(f.camera, f.depth_gt_m)
    assert sc.region_pixels["robot"][0] == pytest.approx((robot & task).mean())
    assert sc.methods["id"].scene_error_m[0] == pytest.approx(0.05 * (robot & task).sum() / task.sum(), rel=1e-5)


def test_medians_and_tail_by_hand() -> None:
    s = error_stats([np.array([0.1, 0.1, 0.1, 1.0]), np.array([0.2, np.nan, 0.2])])
    assert s.mean_m == pytest.approx((0.325 + 0.2) / 2) and s.std_m == pytest.approx(0.0625)
    assert s.trajectory_median_m == pytest.approx(0.2625)
    assert s.frame_median_m == pytest.approx(0.15) and s.frame_p90_m == pytest.approx(0.6) and s.frames == 6
    assert error_stats([np.array([0.1, 0.3])], std_over="frames").std_m == pytest.approx(0.1)
    # a tail: one trajectory of 20 goes 3 m wrong; the mean moves to 20 cm, the medians stay at 5 cm
    tail = error_stats([np.full(10, 0.05)] * 19 + [np.full(10, 3.0)])
    assert tail.mean_m == pytest.approx(0.1975) and tail.trajectory_median_m == pytest.approx(0.05)
    assert tail.frame_median_m == pytest.approx(0.05)
    assert error_stats([np.full(3, np.nan)]).mean_m is None


def test_nis_band_against_chi2_samples() -> None:
    rng = np.random.default_rng(0)
    for n in (1, 3, 7):
        lo, hi = nis_band([n])
        x = (rng.standard_normal((200_000, n)) ** 2).sum(axis=1)  # χ²_n by its definition
        assert np.mean((x >= lo[0]) & (x <= hi[0])) == pytest.approx(0.95, abs=0.003)
    assert np.isnan(nis_band([0])[0][0])


def test_nis_of_a_consistent_kalman_filter_is_one_per_dof() -> None:
    """β walks as the filter's motion model says, keypoints observe it with the filter's Σo: NIS ~ χ²_n."""
    from filterpy.kalman import KalmanFilter

    from kinedepth_viz.core.estimators.kalman import KalmanConfig, KalmanEstimator

    rng = np.random.default_rng(1)
    beta0, s0, q, so, n, T = np.array([0.0, 1.0, 3.0]), 1e-2, 1e-5, 0.01, 6, 1500
    est = KalmanEstimator(KalmanConfig(sigma0=s0, sigma_t=q, sigma_o=so, beta0=tuple(beta0)))
    ref = KalmanFilter(dim_x=3, dim_z=n)
    ref.x, ref.P, ref.Q, ref.F = beta0.copy(), s0 * np.eye(3), q * np.eye(3), np.eye(3)
    beta = beta0 + np.sqrt(s0) * rng.standard_normal(3)
    nis, dof, ref_nis = [], [], []
    for _ in range(T):
        beta = beta + np.sqrt(q) * rng.standard_normal(3)
        r = rng.uniform(0.5, 2.0, n)
        Hm = np.stack([r * r, r, np.ones(n)], axis=1)
        o = Hm @ beta + np.sqrt(so) * rng.standard_normal(n)
        e = est.step(Observation(rel=r, depth_m=o))
        nis.append(e.nis)
        dof.append(e.num_used)
        ref.predict()
        ref.update(o, R=so * np.eye(n), H=Hm)
        ref_nis.append(float(ref.y @ ref.SI @ ref.y))
    np.testing.assert_allclose(nis, ref_nis, rtol=1e-6)
    st = nis_stats([np.array(nis)], [np.array(dof)])
    assert st.updates == T and st.mean_dof == n
    assert st.mean_nis_per_dof == pytest.approx(1.0, abs=0.06)  # std of the mean: sqrt(2 / (n T)) = 0.015
    assert st.in_band_fraction == pytest.approx(0.95, abs=0.02)
    assert nis_stats([np.array([np.nan, np.nan])], [np.array([0, 0])]) is None


# ----------------------------------------------------------------------------- results, JSON, report
@pytest.fixture(scope="module")
def small() -> BenchmarkResult:
    from kinedepth_viz.eval.benchmark import run_benchmark

    return run_benchmark(["kf", "lsq", "kf_disparity_slow"], trajectories=2, seed=5, frames=3, width=96, height=72)


def test_benchmark_breakdown(small: BenchmarkResult) -> None:
    assert small.config.workspace == WORKSPACE
    for m, v in small.methods.items():
        b = v.breakdown
        assert set(b.regions) == set(REGIONS)
        assert b.scene.mean_m == pytest.approx(v.scene_error_m, rel=1e-12)
        assert b.scene.std_m == pytest.approx(v.scene_error_std_m, rel=1e-12)
        per = [x for x in v.per_trajectory_scene_error_m if x is not None]
        assert b.scene.trajectory_median_m == pytest.approx(float(np.median(per)), rel=1e-12)
        # in and out of the span partition the task region's pixels
        px = b.regions["in_span"].pixel_fraction + b.regions["out_of_span"].pixel_fraction
        assert px == pytest.approx(b.scene.pixel_fraction, rel=1e-12)
        assert b.regions["robot"].frames == 6 and b.regions["robot"].mean_m is not None
        assert (b.nis is None) == (m not in ("kf", "kf_disparity_slow")), m
    assert small.methods["kf"].breakdown.nis.mean_dof > 0
    assert BenchmarkResult.from_json(small.to_json()) == small


def test_old_json_still_reads_and_renders(small: BenchmarkResult) -> None:
    from kinedepth_viz.eval.report import markdown_report

    old = json.loads(json.dumps(small.to_json()))
    del old["config"]["workspace"]
    for v in old["methods"].values():
        del v["breakdown"]
    res = BenchmarkResult.from_json(old)
    assert res.to_json() == old and res.config.workspace is None
    assert all(v.breakdown is None for v in res.methods.values())
    assert "no breakdown" in markdown_report(res)
    new = markdown_report(small)
    assert "## Scene error by part (cm)" in new and "## Filter consistency: NIS / n" in new
    assert "| lsq | – | – | – (reports no NIS) | – | – |" in new
    kf = small.methods["kf"].breakdown
    assert f"| kf | {small.methods['kf'].breakdown.nis.updates} | " in new
    assert f"{100 * kf.regions['robot'].mean_m:.1f} ± {100 * kf.regions['robot'].std_m:.1f}" in new
    assert len([ln for ln in breakdown_lines(small) if ln.startswith("| kf |")]) == 3


def test_eval_cli_breakdown_round_trip(tmp_path) -> None:
    from kinedepth_viz.cli.main import run
    from kinedepth_viz.sim.generate import generate
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    rec = generate(
        tmp_path / "rec", with_overrides(default_scenario(), frames=3, seed=4, width=96, height=72), progress=False
    )
    out = tmp_path / "eval.json"
    assert run(["eval", "--data", str(rec), "--method", "kf", "lsq", "--json", str(out), "--no-progress"]) == 0
    d = json.loads(out.read_text())
    res = RecordingEvaluation.from_json(d)
    assert res.to_json() == d and res.workspace == WORKSPACE
    kf = res.methods["kf"]
    assert kf.breakdown.scene.mean_m == pytest.approx(kf.scene_error_m, rel=1e-9)
    assert kf.breakdown.scene.std_m == pytest.approx(kf.scene_error_std_m, rel=1e-9)
    assert kf.breakdown.regions["robot"].frames == 3 and kf.breakdown.nis.updates == 3
    assert res.methods["lsq"].breakdown.nis is None
    old = {**d, "methods": {m: {k: x for k, x in v.items() if k != "breakdown"} for m, v in d["methods"].items()}}
    del old["workspace"]
    assert RecordingEvaluation.from_json(old).to_json() == old
